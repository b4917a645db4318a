//! Headless wgpu renderer of the robot's egocentric RGB frames, writing rows straight
//! into caller-provided buffers (the loaned shared-memory samples).
//!
//! [`Renderer`] draws [`scene::SceneView`]s (plain data, no `sim` types) with one device,
//! pipelines built once and per-env instance buffers whose static part is uploaded once per
//! scene. See [`renderer`] for the copies a frame costs.

pub mod assemble;
pub mod bench;
pub mod config;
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
pub use scene::{CameraView, ObjectView, ReceptacleView, RoomView, SceneView, WallView};
