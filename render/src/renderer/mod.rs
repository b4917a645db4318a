//! The wgpu renderer: one device, pipelines and mesh buffers built once, one instance buffer
//! per env slot, and batched frames rendered into the layers of one texture array, copied by
//! one command and read back in one map.
//!
//! # Copies per frame
//! [`RgbPack::Auto`] (the default) picks `Direct` on lavapipe, where the compute pass measured
//! slower than the SIMD pack (the device is the CPU as well), and `Gpu` on real GPUs.
//!
//! With [`RgbPack::Direct`] (lavapipe): one copy. Each env draws into its own linear colour
//! image in mapped host memory (`host_target.rs`); once the submission has finished, the CPU
//! packs its rows to RGB straight into the caller's `&mut [u8]` (the loaned shared-memory
//! sample), with streaming stores where the rows are 16-byte aligned.
//!
//! With [`RgbPack::Gpu`]:
//! 1. GPU: a compute pass reads the RGBA render layer and writes tight RGB (three bytes a
//!    pixel, no row padding) into a buffer. A texture cannot be mapped, so some device-side
//!    copy is unavoidable; this one already has the caller's layout. Where the adapter shares
//!    memory with the CPU (lavapipe, integrated GPUs) that buffer is mapped directly
//!    (`MAPPABLE_PRIMARY_BUFFERS`); on a discrete GPU it is copied once more, device-side, into
//!    a mappable staging buffer of the same tight layout (1b).
//! 2. CPU: one `memcpy` of H·W·3 bytes from the mapped buffer into the caller's `&mut [u8]`
//!    (the loaned shared-memory sample).
//!
//! With [`RgbPack::Cpu`] (and `CpuScalar`, the earlier loop, kept as the bench's baseline):
//! 1. GPU: render target → padded RGBA staging buffer (`copy_texture_to_buffer`; rows padded
//!    to 256 bytes, so 224 px × 4 B = 896 B → 1,024 B). On lavapipe a driver memcpy.
//! 2. CPU: mapped staging → the caller's slice, packing RGBA to RGB and dropping the padding
//!    in the same pass (one SSSE3 shuffle per four pixels).
//!
//! Nothing else copies the frame; batching changes how many maps and submits a frame costs
//! (one per batch), not the number of copies. Set-of-Marks and pixel counting read a second
//! (tag) layer back the CPU way; training frames never do.

mod device;
mod draw;
mod frustum;
mod pack;
mod targets;

use std::sync::{Arc, Mutex};

use wgpu::util::DeviceExt;

pub use crate::assemble::PixelOwner;
use crate::assemble::{
    dynamic_instances, room_of, static_hash, static_instances, DrawRun, Instance, InstanceList,
    INSTANCE_BYTES,
};
use crate::config::{BackendChoice, RenderConfig, RgbPack};
use crate::host_target::{self, HostLayer, COLOUR_FORMAT};
use crate::math::view_projection;
use crate::meshes::{MeshLibrary, MeshRange, Vertex, MESH_COUNT, MESH_EXTENT_MARGIN};
use crate::overlay::{self, Mark};
use crate::scene::SceneView;
use frustum::*;
pub(crate) use pack::rgba_rows_to_rgb;
use pack::*;

const TAG_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::R32Uint;
const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;
const CLEAR_RGB: [f64; 3] = [0.78, 0.80, 0.84];
const CAMERA_UNIFORM_BYTES: u64 = 64;
const INITIAL_SLOT_INSTANCES: usize = 512;
/// `pack.wgsl`'s workgroup size: invocations (of four pixels each) per workgroup.
const PACK_WORKGROUP: u32 = 64;

#[derive(Debug, thiserror::Error)]
pub enum RendererInitError {
    #[error(
        "no graphics adapter found for backends {backends}: {source}. On Debian/Ubuntu install \
         the CPU Vulkan driver with `apt-get install mesa-vulkan-drivers libvulkan1`, or choose \
         a backend with WGPU_BACKEND=vulkan or WGPU_BACKEND=gl (render.backend in the config)"
    )]
    NoAdapter {
        backends: String,
        source: wgpu::RequestAdapterError,
    },
    #[error("the adapter {adapter} refused a device: {source}")]
    NoDevice {
        adapter: String,
        source: wgpu::RequestDeviceError,
    },
    #[error(
        "resolution {width}x{height} (W x H) exceeds the device limit {limit_name} = {limit} \
         on {adapter}"
    )]
    ResolutionOverLimit {
        width: u32,
        height: u32,
        limit_name: &'static str,
        limit: u64,
        adapter: String,
    },
    #[error("invalid render config: {0}")]
    InvalidConfig(String),
    #[error(
        "render.rgb_pack = \"direct\" reads lavapipe's render targets in place, and {adapter} \
         cannot: {reason}. Use rgb_pack = \"auto\", which picks a path that works"
    )]
    DirectUnsupported { adapter: String, reason: String },
}

#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error("output buffer for env {env} has {got} bytes, expected {expected} (H*W*3)")]
    OutputSize {
        env: usize,
        expected: usize,
        got: usize,
    },
    #[error("tag buffer for env {env} has {got} entries, expected {expected} (H*W)")]
    TagSize {
        env: usize,
        expected: usize,
        got: usize,
    },
    #[error("{scenes} scenes but {outputs} output buffers")]
    BatchMismatch { scenes: usize, outputs: usize },
    #[error("waiting for the GPU failed: {0}")]
    Poll(#[from] wgpu::PollError),
    #[error("mapping the readback buffer failed: {0}")]
    Map(String),
    #[error("the GPU device reported an error: {0}")]
    Device(String),
    #[error(transparent)]
    HostTarget(#[from] host_target::HostTargetError),
}

/// What one frame cost and showed.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RenderStats {
    pub instances: u32,
    /// Of those, drawn with a coarse mesh (see `RenderConfig::lod_px`).
    pub coarse_instances: u32,
    pub draw_calls: u32,
    /// Triangles submitted (before back-face and frustum clipping on the device).
    pub triangles: u32,
    /// The scene's static part was (re)uploaded for this frame.
    pub static_uploaded: bool,
    /// Set-of-Marks labels drawn on this frame (empty unless enabled).
    pub marks: Vec<Mark>,
}

/// Pixels covered by one object in a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ObjectPixels {
    /// `ObjectView::id`.
    pub object_id: u32,
    pub pixels: u32,
}

/// What a render pass writes and reads back; the bench uses the cheaper modes as baselines.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Readback {
    /// Draw only, no copy and no map: the render-only baseline.
    None,
    Colour,
    ColourAndTags,
}

struct Slot {
    instance_buffer: wgpu::Buffer,
    capacity: usize,
    static_hash: Option<u64>,
    static_count: usize,
    static_runs: Vec<DrawRun>,
    /// Per static cell (see [`crate::assemble::StaticCell`]), its range of `static_runs`.
    cell_runs: Vec<std::ops::Range<usize>>,
    dynamic_runs: Vec<DrawRun>,
    /// World bounding box (min, max) of each static cell; `None` for an empty cell.
    cell_bounds: Vec<Option<([f32; 3], [f32; 3])>>,
    /// This frame's cells to draw: the camera's room and cell 0 (closed walls) or every cell,
    /// less those wholly outside the view frustum.
    visible_cells: Vec<usize>,
}

struct Target {
    envs: u32,
    /// The layered colour target; `None` with `RgbPack::Direct`, which draws into `host`.
    colour: Option<wgpu::Texture>,
    /// One view per env layer.
    colour_views: Vec<wgpu::TextureView>,
    /// `RgbPack::Direct`: one mapped colour target per env.
    host: Vec<HostLayer>,
    /// Shared by all layers: each env's pass clears it.
    depth_view: wgpu::TextureView,
    tags: Option<(wgpu::Texture, Vec<wgpu::TextureView>, wgpu::Buffer)>,
    /// `RgbPack::Cpu`: padded RGBA rows, `envs` frames.
    staging: Option<wgpu::Buffer>,
    /// `RgbPack::Gpu`: the compute pass's output and how it is read.
    packed: Option<PackedTarget>,
}

struct PackedTarget {
    bind_group: wgpu::BindGroup,
    /// Tight RGB frames at `Renderer::packed_frame_bytes` apart; mapped itself when
    /// `read_back` is `None`.
    storage: wgpu::Buffer,
    /// Discrete GPUs: the mappable copy of `storage` (copy 1b).
    read_back: Option<wgpu::Buffer>,
}

/// The RGBA → RGB compute pass, built once per renderer.
struct Packer {
    pipeline: wgpu::ComputePipeline,
    layout: wgpu::BindGroupLayout,
    params: wgpu::Buffer,
    /// The storage buffer itself can be mapped (memory shared with the CPU).
    mappable_storage: bool,
}

/// Renders [`SceneView`]s into caller-provided RGB buffers. Not `Sync`: one per actor thread.
pub struct Renderer {
    cfg: RenderConfig,
    adapter_name: String,
    device: wgpu::Device,
    queue: wgpu::Queue,
    /// Interpolated and flat (for faceted meshes) variants: `[smooth, flat]`.
    colour_pipelines: [wgpu::RenderPipeline; 2],
    tagged_pipelines: [wgpu::RenderPipeline; 2],
    camera_layout: wgpu::BindGroupLayout,
    camera_buffer: wgpu::Buffer,
    camera_bind_group: wgpu::BindGroup,
    camera_stride: u64,
    camera_capacity: u32,
    camera_bytes: Vec<u8>,
    vertex_buffer: wgpu::Buffer,
    index_buffer: wgpu::Buffer,
    mesh_ranges: [MeshRange; MESH_COUNT],
    slots: Vec<Slot>,
    target: Option<Target>,
    max_envs_per_pass: u32,
    padded_row_bytes: u32,
    /// `cfg.rgb_pack` with `Auto` resolved for this adapter.
    rgb_pack: RgbPack,
    packer: Option<Packer>,
    /// Distance between frames in the packed buffer: H·W·3 rounded up to 12-byte groups.
    packed_frame_bytes: u64,
    device_error: Arc<Mutex<Option<String>>>,
    scratch: InstanceList,
    scratch_gpu: Vec<Instance>,
    scratch_rgb: Vec<u8>,
    /// Map callbacks' results, reused across frames.
    map_results: Arc<Mutex<Vec<Result<(), wgpu::BufferAsyncError>>>>,
}

impl std::fmt::Debug for Renderer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Renderer")
            .field("adapter", &self.adapter_name)
            .field("width", &self.cfg.width)
            .field("height", &self.cfg.height)
            .field("slots", &self.slots.len())
            .finish_non_exhaustive()
    }
}

/// Bytes one frame takes in the packed buffer: whole groups of four pixels (three words).
fn packed_frame_bytes(width: u32, height: u32) -> u64 {
    (width as u64 * height as u64).div_ceil(4) * 12
}

fn padded_row_bytes(width: u32) -> u32 {
    let unpadded = width * 4;
    let align = wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
    unpadded.div_ceil(align) * align
}

impl Renderer {
    pub fn config(&self) -> &RenderConfig {
        &self.cfg
    }

    /// The adapter's name and backend, e.g. "llvmpipe (LLVM 19.1.7, 256 bits) (Vulkan)".
    pub fn adapter_name(&self) -> &str {
        &self.adapter_name
    }

    /// Bytes of one RGB frame: H·W·3.
    pub fn frame_bytes(&self) -> usize {
        self.cfg.width as usize * self.cfg.height as usize * 3
    }

    /// The readback path in use (`Auto` resolved for this adapter).
    pub fn rgb_pack(&self) -> RgbPack {
        self.rgb_pack
    }

    /// How many envs share one render pass, copy and map in the batched API.
    pub fn max_envs_per_pass(&self) -> u32 {
        self.max_envs_per_pass
    }

    /// Renders one env (slot 0) into `out` (H·W·3 RGB rows, top row first).
    pub fn render_into(
        &mut self,
        scene: &SceneView,
        out: &mut [u8],
    ) -> Result<RenderStats, RenderError> {
        let mut stats = self.render_batch(std::slice::from_ref(scene), &mut [out])?;
        Ok(stats.pop().unwrap_or_default())
    }

    /// Renders one env into `out` using slot `slot`, so envs that take turns rendering one
    /// frame each keep their own static geometry uploaded (slot 0 is what
    /// [`Self::render_into`] uses). Slots are cheap: one instance buffer each.
    pub fn render_into_slot(
        &mut self,
        slot: usize,
        scene: &SceneView,
        out: &mut [u8],
    ) -> Result<RenderStats, RenderError> {
        let frame_bytes = self.frame_bytes();
        if out.len() != frame_bytes {
            return Err(RenderError::OutputSize {
                env: slot,
                expected: frame_bytes,
                got: out.len(),
            });
        }
        let readback = if self.cfg.set_of_marks {
            Readback::ColourAndTags
        } else {
            Readback::Colour
        };
        let mut stats = self.render_chunk(
            std::slice::from_ref(scene),
            slot,
            readback,
            &mut [out],
            &mut [],
        )?;
        Ok(stats.pop().unwrap_or_default())
    }

    /// Renders many envs; env `i` uses slot `i`, whose static geometry stays uploaded while its
    /// scene's static part is unchanged. `outs[i]` receives env `i`'s frame.
    pub fn render_batch(
        &mut self,
        scenes: &[SceneView],
        outs: &mut [&mut [u8]],
    ) -> Result<Vec<RenderStats>, RenderError> {
        if scenes.len() != outs.len() {
            return Err(RenderError::BatchMismatch {
                scenes: scenes.len(),
                outputs: outs.len(),
            });
        }
        let frame_bytes = self.frame_bytes();
        for (env, out) in outs.iter().enumerate() {
            if out.len() != frame_bytes {
                return Err(RenderError::OutputSize {
                    env,
                    expected: frame_bytes,
                    got: out.len(),
                });
            }
        }
        let readback = if self.cfg.set_of_marks {
            Readback::ColourAndTags
        } else {
            Readback::Colour
        };
        // Per-call bookkeeping (stats, slice headers, map callbacks) allocates a few small
        // Vecs; frame data is never allocated or copied here.
        let mut all = Vec::with_capacity(scenes.len());
        let chunk = self.max_envs_per_pass as usize;
        for (index, (scene_chunk, out_chunk)) in
            scenes.chunks(chunk).zip(outs.chunks_mut(chunk)).enumerate()
        {
            let mut stats =
                self.render_chunk(scene_chunk, index * chunk, readback, out_chunk, &mut [])?;
            all.append(&mut stats);
        }
        Ok(all)
    }

    /// [`Self::render_batch`] into one contiguous buffer of `scenes.len()` frames.
    pub fn render_batch_contiguous(
        &mut self,
        scenes: &[SceneView],
        out: &mut [u8],
    ) -> Result<Vec<RenderStats>, RenderError> {
        let frame_bytes = self.frame_bytes();
        if out.len() != frame_bytes * scenes.len() {
            return Err(RenderError::OutputSize {
                env: 0,
                expected: frame_bytes * scenes.len(),
                got: out.len(),
            });
        }
        // A Vec of slice headers per call (not frame data): negligible next to a frame.
        let mut outs: Vec<&mut [u8]> = out.chunks_exact_mut(frame_bytes).collect();
        self.render_batch(scenes, &mut outs)
    }

    /// Renders one env (slot 0) into `rgb_out` and writes, per pixel, the tag of what covers it
    /// into `tags_out` (H·W entries; decode with [`PixelOwner::from_tag`]).
    pub fn render_with_tags(
        &mut self,
        scene: &SceneView,
        rgb_out: &mut [u8],
        tags_out: &mut [u32],
    ) -> Result<RenderStats, RenderError> {
        let frame_bytes = self.frame_bytes();
        if rgb_out.len() != frame_bytes {
            return Err(RenderError::OutputSize {
                env: 0,
                expected: frame_bytes,
                got: rgb_out.len(),
            });
        }
        let pixels = self.cfg.width as usize * self.cfg.height as usize;
        if tags_out.len() != pixels {
            return Err(RenderError::TagSize {
                env: 0,
                expected: pixels,
                got: tags_out.len(),
            });
        }
        let mut stats = self.render_chunk(
            std::slice::from_ref(scene),
            0,
            Readback::ColourAndTags,
            &mut [rgb_out],
            &mut [tags_out],
        )?;
        Ok(stats.pop().unwrap_or_default())
    }

    /// Pixels per object visible in the frame from `scene.camera`, objects with no pixels left
    /// out, sorted by object id. The check against sim's ray-cast visibility set uses this.
    pub fn object_pixel_counts(
        &mut self,
        scene: &SceneView,
    ) -> Result<Vec<ObjectPixels>, RenderError> {
        let pixels = self.cfg.width as usize * self.cfg.height as usize;
        let mut rgb = std::mem::take(&mut self.scratch_rgb);
        rgb.resize(self.frame_bytes(), 0);
        let mut tags = vec![0u32; pixels];
        let result = self.render_with_tags(scene, &mut rgb, &mut tags);
        self.scratch_rgb = rgb;
        result?;
        Ok(count_object_pixels(scene, &tags))
    }

    /// Draw-only timing baseline for the bench: renders a batch without copying or mapping.
    pub(crate) fn render_batch_without_readback(
        &mut self,
        scenes: &[SceneView],
    ) -> Result<(), RenderError> {
        let chunk = self.max_envs_per_pass as usize;
        for (index, scene_chunk) in scenes.chunks(chunk).enumerate() {
            self.render_chunk(scene_chunk, index * chunk, Readback::None, &mut [], &mut [])?;
        }
        Ok(())
    }

    fn take_device_error(&self) -> Option<String> {
        self.device_error.lock().ok().and_then(|mut e| e.take())
    }
}

fn create_instance_buffer(device: &wgpu::Device, capacity: usize) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("instances"),
        size: (capacity * INSTANCE_BYTES) as u64,
        usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    })
}

fn make_camera_buffer(
    device: &wgpu::Device,
    layout: &wgpu::BindGroupLayout,
    stride: u64,
    capacity: u32,
) -> (wgpu::Buffer, wgpu::BindGroup) {
    let buffer = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("cameras"),
        size: stride * capacity.max(1) as u64,
        usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    let group = device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some("cameras"),
        layout,
        entries: &[wgpu::BindGroupEntry {
            binding: 0,
            resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                buffer: &buffer,
                offset: 0,
                size: wgpu::BufferSize::new(CAMERA_UNIFORM_BYTES),
            }),
        }],
    });
    (buffer, group)
}

/// Object pixel counts from a tag buffer, sorted by object id.
pub fn count_object_pixels(scene: &SceneView, tags: &[u32]) -> Vec<ObjectPixels> {
    let mut counts = vec![0u32; scene.objects.len()];
    for &tag in tags {
        if let PixelOwner::Object(i) = PixelOwner::from_tag(tag) {
            if let Some(c) = counts.get_mut(i) {
                *c += 1;
            }
        }
    }
    let mut out: Vec<ObjectPixels> = counts
        .iter()
        .enumerate()
        .filter(|(_, &c)| c > 0)
        .map(|(i, &pixels)| ObjectPixels {
            object_id: scene.objects[i].id,
            pixels,
        })
        .collect();
    out.sort_by_key(|o| o.object_id);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn simd_and_word_packing_agree_on_every_row_length() {
        let widths = [
            1usize, 3, 4, 5, 7, 8, 15, 16, 17, 20, 31, 32, 33, 53, 224, 640,
        ];
        for w in widths {
            let rows = 3;
            let src: Vec<u8> = (0..w * 4 * rows).map(|i| (i * 37 % 251) as u8).collect();
            let mut expected = vec![0u8; w * 3 * rows];
            for (d, s) in expected.chunks_exact_mut(3).zip(src.chunks_exact(4)) {
                d.copy_from_slice(&s[..3]);
            }
            let mut words = vec![0u8; w * 3 * rows];
            for (d, s) in words.chunks_exact_mut(w * 3).zip(src.chunks_exact(w * 4)) {
                rgba_row_to_rgb_words(s, d);
            }
            assert_eq!(words, expected, "width {w}");
            // Offsets 0 and 16 give 16-byte-aligned rows where w·3 is a multiple of 16
            // (streaming stores); the others take the unaligned stores.
            let mut buffer = vec![0u8; w * 3 * rows + 64];
            let aligned = buffer.as_ptr().align_offset(16);
            for offset in [0, 1, 5, 16] {
                let start = aligned + offset;
                let fast = &mut buffer[start..start + w * 3 * rows];
                fast.fill(0);
                rgba_rows_to_rgb(&src, w * 4, w * 4, fast, true);
                assert_eq!(fast, &expected[..], "width {w}, offset {offset}");
            }
        }
    }

    #[test]
    fn rgba_to_rgb_drops_alpha_and_padding() {
        let w = 7;
        let padded = 32;
        let mut src = vec![0u8; padded * 2];
        for row in 0..2 {
            for x in 0..w {
                let p = row * padded + x * 4;
                src[p..p + 4].copy_from_slice(&[x as u8, 10 + row as u8, 20, 255]);
            }
        }
        let mut out = vec![0u8; w * 3 * 2];
        rgba_rows_to_rgb(&src, padded, w * 4, &mut out, true);
        for row in 0..2 {
            for x in 0..w {
                let p = (row * w + x) * 3;
                assert_eq!(&out[p..p + 3], &[x as u8, 10 + row as u8, 20]);
            }
        }
    }

    #[test]
    fn missing_adapter_names_the_packages_and_backend_choice() {
        // No Metal on Linux: the adapter request fails like on a machine without drivers.
        if cfg!(target_os = "macos") || cfg!(target_os = "ios") {
            return;
        }
        let err = Renderer::with_backends(&RenderConfig::default(), wgpu::Backends::METAL)
            .expect_err("no Metal adapter off Apple platforms");
        let text = err.to_string();
        assert!(matches!(err, RendererInitError::NoAdapter { .. }), "{text}");
        assert!(text.contains("mesa-vulkan-drivers libvulkan1"), "{text}");
        assert!(
            text.contains("WGPU_BACKEND=vulkan") && text.contains("WGPU_BACKEND=gl"),
            "{text}"
        );
    }

    #[test]
    fn frustum_keeps_every_point_the_projection_shows() {
        let cfg = RenderConfig::default().with_resolution(480, 640);
        let camera = crate::scene::CameraView {
            eye: [1.0, 2.0, 1.41],
            yaw: 0.8,
            pitch: -0.4,
        };
        let frustum = Frustum::new(&camera, &cfg);
        let clip = view_projection(
            camera.eye,
            camera.yaw,
            camera.pitch,
            cfg.hfov_deg.to_radians(),
            640.0 / 480.0,
            cfg.near_m,
            cfg.far_m,
        );
        let (mut inside, mut outside) = (0, 0);
        for i in 0..20 {
            for j in 0..20 {
                for k in 0..10 {
                    let p = [-4.0 + 0.5 * i as f32, -3.0 + 0.5 * j as f32, 0.3 * k as f32];
                    let mut c = [0.0f32; 4];
                    for (r, v) in c.iter_mut().enumerate() {
                        *v = clip[0][r] * p[0] + clip[1][r] * p[1] + clip[2][r] * p[2] + clip[3][r];
                    }
                    let shown = c[3] > 0.0 && c[0].abs() <= c[3] && c[1].abs() <= c[3];
                    if shown {
                        inside += 1;
                        assert!(frustum.sees(p, 0.0), "{p:?} is on screen but culled");
                    } else if !frustum.sees(p, 0.0) {
                        outside += 1;
                    }
                }
            }
        }
        assert!(inside > 100 && outside > 100, "{inside} {outside}");
    }

    #[test]
    fn box_culling_keeps_every_box_with_a_point_on_screen() {
        let cfg = RenderConfig::default().with_resolution(480, 640);
        let camera = crate::scene::CameraView {
            eye: [1.0, 2.0, 1.41],
            yaw: -2.3,
            pitch: -0.5,
        };
        let frustum = Frustum::new(&camera, &cfg);
        let clip = view_projection(
            camera.eye,
            camera.yaw,
            camera.pitch,
            cfg.hfov_deg.to_radians(),
            640.0 / 480.0,
            cfg.near_m,
            cfg.far_m,
        );
        let on_screen = |p: [f32; 3]| {
            let mut c = [0.0f32; 4];
            for (r, v) in c.iter_mut().enumerate() {
                *v = clip[0][r] * p[0] + clip[1][r] * p[1] + clip[2][r] * p[2] + clip[3][r];
            }
            c[3] > 0.0 && c[0].abs() <= c[3] && c[1].abs() <= c[3]
        };
        let (mut kept, mut culled) = (0, 0);
        for i in 0..16 {
            for j in 0..16 {
                let min = [-6.0 + 0.8 * i as f32, -5.0 + 0.7 * j as f32, 0.0];
                let max = [min[0] + 0.9, min[1] + 0.4, 0.8 + 0.1 * (i % 5) as f32];
                let mut shown = false;
                for a in 0..=4 {
                    for b in 0..=4 {
                        for c in 0..=4 {
                            let t =
                                |k: usize, v: usize| min[k] + (max[k] - min[k]) * v as f32 / 4.0;
                            shown |= on_screen([t(0, a), t(1, b), t(2, c)]);
                        }
                    }
                }
                let sees = frustum.sees_box(min, max);
                assert!(
                    !shown || sees,
                    "box {min:?}..{max:?} is on screen but culled"
                );
                if sees {
                    kept += 1;
                } else {
                    culled += 1;
                }
            }
        }
        assert!(kept > 20 && culled > 20, "{kept} {culled}");
    }

    #[test]
    fn gpu_pack_through_a_staging_copy_matches_the_cpu_pack() {
        let cfg = |rgb_pack| RenderConfig {
            rgb_pack,
            ..RenderConfig::default().with_resolution(45, 61)
        };
        let mut staged = Renderer::open(&cfg(RgbPack::Gpu), wgpu::Backends::VULKAN, true)
            .expect("CPU Vulkan adapter");
        assert!(staged.packer.as_ref().is_some_and(|p| !p.mappable_storage));
        let mut cpu = Renderer::open(&cfg(RgbPack::Cpu), wgpu::Backends::VULKAN, false)
            .expect("CPU Vulkan adapter");
        let scenes: Vec<SceneView> = (0..2)
            .map(|i| {
                let mut s = SceneView::demo();
                s.camera.yaw -= 0.6 * i as f32;
                s
            })
            .collect();
        let mut a = vec![0u8; staged.frame_bytes() * 2];
        let mut b = vec![0u8; cpu.frame_bytes() * 2];
        staged.render_batch_contiguous(&scenes, &mut a).unwrap();
        cpu.render_batch_contiguous(&scenes, &mut b).unwrap();
        assert!(a == b);
        assert!(a.iter().any(|&v| v != a[0]));
    }

    #[test]
    fn padding_matches_wgpu_alignment() {
        assert_eq!(padded_row_bytes(224), 1024);
        assert_eq!(padded_row_bytes(640), 2560);
        assert_eq!(padded_row_bytes(128), 512);
    }
}
