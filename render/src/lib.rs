//! Headless wgpu renderer of the robot's egocentric RGB frames, writing rows straight
//! into caller-provided buffers (the loaned shared-memory samples).
//!
//! [`Renderer`] draws [`scene::SceneView`]s (plain data, no `sim` types) with one device,
//! pipelines built once and per-env instance buffers whose static part is uploaded once per
//! scene. See [`renderer`] for the copies a frame costs.

pub mod assemble;
pub mod bench;
pub mod config;
mod host_target;
pub mod math;
pub mod meshes;
pub mod overlay;
pub mod png_out;
pub mod renderer;
pub mod scene;

pub use config::{BackendChoice, RenderConfig, RgbPack, UnknownPreset, PRESETS};
pub use overlay::Mark;
pub use renderer::{
    count_object_pixels, ObjectPixels, PixelOwner, RenderError, RenderStats, Renderer,
    RendererInitError,
};
/// lavapipe draws on one worker thread per core unless `LP_NUM_THREADS` says otherwise.
/// askact scales rendering by processes (actors, one renderer each), and per process the
/// workers only add hand-offs: with `LP_NUM_THREADS=0` (draw on the calling thread) the same
/// frames took 1.3x less CPU time in `askact bench-render` here. Sets that default unless
/// the variable is already set; returns whether it did. Call it first thing in `main`, while
/// the process has one thread (the environment is not safe to change once others run).
pub fn prefer_single_threaded_lavapipe() -> bool {
    if std::env::var_os("LP_NUM_THREADS").is_some() {
        return false;
    }
    std::env::set_var("LP_NUM_THREADS", "0");
    true
}

pub use scene::{CameraView, ObjectView, ReceptacleView, RoomView, SceneView, WallView};
