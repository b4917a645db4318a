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

use std::sync::{Arc, Mutex};

use wgpu::util::DeviceExt;

use crate::assemble::{
    dynamic_instances, room_of, static_hash, static_instances, DrawRun, Instance, InstanceList,
    INSTANCE_BYTES, TAG_RECEPTACLE_BIT,
};
use crate::config::{BackendChoice, RenderConfig, RgbPack};
use crate::host_target::{self, HostLayer};
use crate::math::view_projection;
use crate::meshes::{MeshLibrary, MeshRange, Vertex, MESH_COUNT, MESH_EXTENT_MARGIN};
use crate::overlay::{self, Mark};
use crate::scene::SceneView;

pub(crate) const COLOUR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;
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

/// Who covers a pixel of the tag buffer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PixelOwner {
    Nothing,
    /// Index into `SceneView::objects`.
    Object(usize),
    /// Index into `SceneView::receptacles`.
    Receptacle(usize),
}

impl PixelOwner {
    pub fn from_tag(tag: u32) -> PixelOwner {
        if tag == 0 {
            PixelOwner::Nothing
        } else if tag & TAG_RECEPTACLE_BIT != 0 {
            PixelOwner::Receptacle((tag & !TAG_RECEPTACLE_BIT) as usize)
        } else {
            PixelOwner::Object(tag as usize - 1)
        }
    }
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
    /// Picks an adapter (the `backend` config, else `WGPU_BACKEND`, else Vulkan then GL), checks
    /// the resolution against its limits and builds pipelines and mesh buffers.
    pub fn new(cfg: &RenderConfig) -> Result<Renderer, RendererInitError> {
        match cfg.backend {
            BackendChoice::Auto => match wgpu::Backends::from_env() {
                Some(backends) => Renderer::with_backends(cfg, backends),
                // Vulkan first, GL only if that finds nothing: probing GL on a machine
                // without EGL drivers logs errors even when Vulkan works.
                None => match Renderer::with_backends(cfg, wgpu::Backends::VULKAN) {
                    Err(RendererInitError::NoAdapter { .. }) => {
                        Renderer::with_backends(cfg, wgpu::Backends::GL).map_err(|e| match e {
                            RendererInitError::NoAdapter { source, .. } => {
                                RendererInitError::NoAdapter {
                                    backends: "VULKAN, then GL".into(),
                                    source,
                                }
                            }
                            other => other,
                        })
                    }
                    other => other,
                },
            },
            BackendChoice::Vulkan => Renderer::with_backends(cfg, wgpu::Backends::VULKAN),
            BackendChoice::Gl => Renderer::with_backends(cfg, wgpu::Backends::GL),
        }
    }

    fn with_backends(
        cfg: &RenderConfig,
        backends: wgpu::Backends,
    ) -> Result<Renderer, RendererInitError> {
        Renderer::open(cfg, backends, false)
    }

    /// `force_staging`: take the discrete-GPU readback (copy 1b) even where the packed buffer
    /// could be mapped directly, so tests on lavapipe cover that path too.
    fn open(
        cfg: &RenderConfig,
        backends: wgpu::Backends,
        force_staging: bool,
    ) -> Result<Renderer, RendererInitError> {
        cfg.validate().map_err(RendererInitError::InvalidConfig)?;
        let mut instance_desc = wgpu::InstanceDescriptor::new_without_display_handle();
        instance_desc.backends = backends;
        let instance = wgpu::Instance::new(instance_desc);
        let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
            power_preference: wgpu::PowerPreference::HighPerformance,
            force_fallback_adapter: false,
            compatible_surface: None,
            apply_limit_buckets: false,
        }))
        .map_err(|source| RendererInitError::NoAdapter {
            backends: format!("{backends:?}"),
            source,
        })?;
        let info = adapter.get_info();
        let adapter_name = format!("{} ({:?})", info.name, info.backend);
        let limits = adapter.limits();
        let padded = padded_row_bytes(cfg.width);
        let over = |limit_name: &'static str, limit: u64| RendererInitError::ResolutionOverLimit {
            width: cfg.width,
            height: cfg.height,
            limit_name,
            limit,
            adapter: adapter_name.clone(),
        };
        let max_dim = limits.max_texture_dimension_2d;
        if cfg.width > max_dim || cfg.height > max_dim {
            return Err(over("max_texture_dimension_2d", max_dim as u64));
        }
        let frame_staging_bytes = padded as u64 * cfg.height as u64;
        if frame_staging_bytes > limits.max_buffer_size {
            return Err(over("max_buffer_size", limits.max_buffer_size));
        }
        let packed_bytes = packed_frame_bytes(cfg.width, cfg.height);
        let mut rgb_pack = cfg.rgb_pack.resolve(info.device_type);
        if rgb_pack == RgbPack::Direct && !host_target::is_lavapipe(&info) {
            if cfg.rgb_pack == RgbPack::Direct {
                return Err(RendererInitError::DirectUnsupported {
                    adapter: adapter_name,
                    reason: "it is not lavapipe on Vulkan".into(),
                });
            }
            rgb_pack = RgbPack::Cpu;
        }
        let gpu_pack = rgb_pack == RgbPack::Gpu;
        if gpu_pack && packed_bytes > limits.max_storage_buffer_binding_size {
            return Err(over(
                "max_storage_buffer_binding_size",
                limits.max_storage_buffer_binding_size,
            ));
        }
        let frames_per_buffer = |frame_bytes: u64, limit: u64| -> u32 {
            (limit / frame_bytes.max(1)).min(u32::MAX as u64) as u32
        };
        let mut max_envs_per_pass = limits
            .max_texture_array_layers
            .min(frames_per_buffer(
                frame_staging_bytes,
                limits.max_buffer_size,
            ))
            .min(cfg.max_envs_per_pass.max(1));
        if gpu_pack {
            max_envs_per_pass = max_envs_per_pass
                .min(frames_per_buffer(
                    packed_bytes,
                    limits.max_storage_buffer_binding_size,
                ))
                .min(limits.max_compute_workgroups_per_dimension);
        }
        let max_envs_per_pass = max_envs_per_pass.max(1);
        // Map the compute output directly where the device memory is the CPU's; wgpu warns
        // against it on discrete GPUs, which get a device-side copy into a staging buffer.
        let mappable_storage = gpu_pack
            && !force_staging
            && info.device_type != wgpu::DeviceType::DiscreteGpu
            && adapter
                .features()
                .contains(wgpu::Features::MAPPABLE_PRIMARY_BUFFERS);
        let required_features = if mappable_storage {
            wgpu::Features::MAPPABLE_PRIMARY_BUFFERS
        } else {
            wgpu::Features::empty()
        };
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("askact-render"),
            required_features,
            required_limits: limits.clone(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|source| RendererInitError::NoDevice {
            adapter: adapter_name.clone(),
            source,
        })?;
        // wgpu panics on uncaptured errors by default; keep the first one and return it from
        // the next render call instead.
        let device_error: Arc<Mutex<Option<String>>> = Arc::new(Mutex::new(None));
        let sink = Arc::clone(&device_error);
        device.on_uncaptured_error(Arc::new(move |error: wgpu::Error| {
            if let Ok(mut slot) = sink.lock() {
                if slot.is_none() {
                    *slot = Some(error.to_string());
                }
            }
        }));
        if rgb_pack == RgbPack::Direct {
            // Try one layer now (after the error sink is set, so wgpu reports rather than
            // panics), so that a driver that refuses falls back, or errors, here and once.
            let probe = host_target::create_layer(&device, cfg.width, cfg.height, "probe")
                .map(drop)
                .map_err(|e| e.to_string())
                .and_then(
                    |()| match device_error.lock().ok().and_then(|mut e| e.take()) {
                        Some(error) => Err(error),
                        None => Ok(()),
                    },
                );
            if let Err(reason) = probe {
                if cfg.rgb_pack == RgbPack::Direct {
                    return Err(RendererInitError::DirectUnsupported {
                        adapter: adapter_name,
                        reason,
                    });
                }
                tracing::debug!(%reason, "direct readback unavailable; packing from a copy");
                rgb_pack = RgbPack::Cpu;
            }
        }

        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("askact-render-shader"),
            source: wgpu::ShaderSource::Wgsl(include_str!("shader.wgsl").into()),
        });
        let camera_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("camera"),
            entries: &[wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::VERTEX,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: true,
                    min_binding_size: wgpu::BufferSize::new(CAMERA_UNIFORM_BYTES),
                },
                count: None,
            }],
        });
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("askact-render-layout"),
            bind_group_layouts: &[Some(&camera_layout)],
            immediate_size: 0,
        });
        let vertex_attributes = wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3];
        let instance_attributes = wgpu::vertex_attr_array![
            2 => Float32x4, 3 => Float32x4, 4 => Float32x4, 5 => Unorm8x4, 6 => Uint32
        ];
        let buffers = [
            Some(wgpu::VertexBufferLayout {
                array_stride: std::mem::size_of::<Vertex>() as u64,
                step_mode: wgpu::VertexStepMode::Vertex,
                attributes: &vertex_attributes,
            }),
            Some(wgpu::VertexBufferLayout {
                array_stride: INSTANCE_BYTES as u64,
                step_mode: wgpu::VertexStepMode::Instance,
                attributes: &instance_attributes,
            }),
        ];
        let colour_target = Some(wgpu::ColorTargetState {
            format: COLOUR_FORMAT,
            blend: None,
            write_mask: wgpu::ColorWrites::ALL,
        });
        let tag_target = Some(wgpu::ColorTargetState {
            format: TAG_FORMAT,
            blend: None,
            write_mask: wgpu::ColorWrites::ALL,
        });
        let make_pipeline =
            |label: &str, (vs, fs): (&str, &str), targets: &[Option<wgpu::ColorTargetState>]| {
                device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                    label: Some(label),
                    layout: Some(&layout),
                    vertex: wgpu::VertexState {
                        module: &shader,
                        entry_point: Some(vs),
                        compilation_options: Default::default(),
                        buffers: &buffers,
                    },
                    primitive: wgpu::PrimitiveState {
                        topology: wgpu::PrimitiveTopology::TriangleList,
                        // All meshes are closed or two-sided (bowls): culling halves the
                        // rasteriser's work on lavapipe.
                        cull_mode: Some(wgpu::Face::Back),
                        ..Default::default()
                    },
                    depth_stencil: Some(wgpu::DepthStencilState {
                        format: DEPTH_FORMAT,
                        depth_write_enabled: Some(true),
                        depth_compare: Some(wgpu::CompareFunction::Less),
                        stencil: Default::default(),
                        bias: Default::default(),
                    }),
                    multisample: Default::default(),
                    fragment: Some(wgpu::FragmentState {
                        module: &shader,
                        entry_point: Some(fs),
                        compilation_options: Default::default(),
                        targets,
                    }),
                    multiview_mask: None,
                    cache: None,
                })
            };
        let colour_only = std::slice::from_ref(&colour_target);
        let colour_pipelines = [
            make_pipeline("colour", ("vs_main", "fs_colour"), colour_only),
            make_pipeline("colour-flat", ("vs_flat", "fs_colour_flat"), colour_only),
        ];
        let with_tags = [colour_target, tag_target];
        let tagged_pipelines = [
            make_pipeline("tagged", ("vs_main", "fs_tagged"), &with_tags),
            make_pipeline("tagged-flat", ("vs_flat", "fs_tagged_flat"), &with_tags),
        ];

        let meshes = MeshLibrary::build();
        let vertex_buffer = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("mesh-vertices"),
            contents: bytemuck::cast_slice(&meshes.vertices),
            usage: wgpu::BufferUsages::VERTEX,
        });
        let mut indices = meshes.indices.clone();
        // COPY_BUFFER_ALIGNMENT: index data must be a multiple of 4 bytes.
        if indices.len() % 2 == 1 {
            indices.push(0);
        }
        let index_buffer = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("mesh-indices"),
            contents: bytemuck::cast_slice(&indices),
            usage: wgpu::BufferUsages::INDEX,
        });
        let packer = gpu_pack.then(|| build_packer(&device, cfg, mappable_storage));
        let camera_stride = (limits.min_uniform_buffer_offset_alignment as u64)
            .max(CAMERA_UNIFORM_BYTES)
            .next_multiple_of(16);
        let camera_capacity = max_envs_per_pass;
        let (camera_buffer, camera_bind_group) =
            make_camera_buffer(&device, &camera_layout, camera_stride, camera_capacity);
        tracing::info!(
            adapter = %adapter_name,
            width = cfg.width,
            height = cfg.height,
            max_envs_per_pass,
            "renderer ready"
        );
        Ok(Renderer {
            cfg: cfg.clone(),
            adapter_name,
            device,
            queue,
            colour_pipelines,
            tagged_pipelines,
            camera_layout,
            camera_buffer,
            camera_bind_group,
            camera_stride,
            camera_capacity,
            camera_bytes: Vec::new(),
            vertex_buffer,
            index_buffer,
            mesh_ranges: meshes.ranges,
            slots: Vec::new(),
            target: None,
            max_envs_per_pass,
            padded_row_bytes: padded,
            rgb_pack,
            packer,
            packed_frame_bytes: packed_bytes,
            device_error,
            scratch: InstanceList::default(),
            scratch_gpu: Vec::new(),
            scratch_rgb: Vec::new(),
            map_results: Arc::new(Mutex::new(Vec::with_capacity(2))),
        })
    }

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

    fn ensure_target(&mut self, envs: u32, with_tags: bool) -> Result<(), RenderError> {
        let fits = self
            .target
            .as_ref()
            .is_some_and(|t| t.envs >= envs && (!with_tags || t.tags.is_some()));
        if fits {
            return Ok(());
        }
        // Grow to the largest batch seen so far; keep tags once they were asked for.
        let envs = envs.max(self.target.as_ref().map_or(0, |t| t.envs));
        let with_tags = with_tags || self.target.as_ref().is_some_and(|t| t.tags.is_some());
        // Each env renders into its own layer at the same viewport, so a batched frame is
        // bit-identical to a single one (an atlas offset changes rasteriser rounding).
        let size = wgpu::Extent3d {
            width: self.cfg.width,
            height: self.cfg.height,
            depth_or_array_layers: envs,
        };
        let texture = |label: &str, format, usage, size| {
            self.device.create_texture(&wgpu::TextureDescriptor {
                label: Some(label),
                size,
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format,
                usage,
                view_formats: &[],
            })
        };
        let attachment_copy =
            wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC;
        let layer_views = |tex: &wgpu::Texture| -> Vec<wgpu::TextureView> {
            (0..envs)
                .map(|layer| {
                    tex.create_view(&wgpu::TextureViewDescriptor {
                        dimension: Some(wgpu::TextureViewDimension::D2),
                        base_array_layer: layer,
                        array_layer_count: Some(1),
                        ..Default::default()
                    })
                })
                .collect()
        };
        let colour_usage = if self.packer.is_some() {
            attachment_copy | wgpu::TextureUsages::TEXTURE_BINDING
        } else {
            attachment_copy
        };
        let direct = self.rgb_pack == RgbPack::Direct;
        let host = if direct {
            (0..envs)
                .map(|_| {
                    host_target::create_layer(&self.device, size.width, size.height, "colour-host")
                })
                .collect::<Result<Vec<_>, _>>()?
        } else {
            Vec::new()
        };
        let colour = (!direct).then(|| texture("colour-layers", COLOUR_FORMAT, colour_usage, size));
        let depth = texture(
            "depth",
            DEPTH_FORMAT,
            wgpu::TextureUsages::RENDER_ATTACHMENT,
            wgpu::Extent3d {
                depth_or_array_layers: 1,
                ..size
            },
        );
        let staging_bytes = self.padded_row_bytes as u64 * (size.height * envs) as u64;
        let staging = (self.packer.is_none() && !direct).then(|| {
            self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("colour-staging"),
                size: staging_bytes,
                usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            })
        });
        let packed = self
            .packer
            .as_ref()
            .zip(colour.as_ref())
            .map(|(packer, colour)| {
                let packed_bytes = self.packed_frame_bytes * envs as u64;
                let (storage_usage, read_back) = if packer.mappable_storage {
                    (
                        wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::MAP_READ,
                        None,
                    )
                } else {
                    let read_back = self.device.create_buffer(&wgpu::BufferDescriptor {
                        label: Some("packed-rgb-staging"),
                        size: packed_bytes,
                        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                        mapped_at_creation: false,
                    });
                    (
                        wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
                        Some(read_back),
                    )
                };
                let storage = self.device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("packed-rgb"),
                    size: packed_bytes,
                    usage: storage_usage,
                    mapped_at_creation: false,
                });
                let layers = colour.create_view(&wgpu::TextureViewDescriptor {
                    dimension: Some(wgpu::TextureViewDimension::D2Array),
                    ..Default::default()
                });
                let bind_group = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
                    label: Some("pack-rgb"),
                    layout: &packer.layout,
                    entries: &[
                        wgpu::BindGroupEntry {
                            binding: 0,
                            resource: wgpu::BindingResource::TextureView(&layers),
                        },
                        wgpu::BindGroupEntry {
                            binding: 1,
                            resource: storage.as_entire_binding(),
                        },
                        wgpu::BindGroupEntry {
                            binding: 2,
                            resource: packer.params.as_entire_binding(),
                        },
                    ],
                });
                PackedTarget {
                    bind_group,
                    storage,
                    read_back,
                }
            });
        let tags = with_tags.then(|| {
            let tex = texture("tag-layers", TAG_FORMAT, attachment_copy, size);
            let views = layer_views(&tex);
            // R32Uint has the same 4 bytes per pixel as RGBA8, so the same row pitch.
            let buf = self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("tag-staging"),
                size: staging_bytes,
                usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            (tex, views, buf)
        });
        let colour_views = match &colour {
            Some(colour) => layer_views(colour),
            None => host.iter().map(|layer| layer.view.clone()).collect(),
        };
        self.target = Some(Target {
            envs,
            colour_views,
            colour,
            host,
            depth_view: depth.create_view(&Default::default()),
            tags,
            staging,
            packed,
        });
        Ok(())
    }

    /// Swaps the meshes of dynamic parts that project smaller than `lod_px` for their coarse
    /// variants; returns how many. Only objects and moving parts: the static cells are
    /// uploaded once per episode, from any viewpoint.
    fn coarsen_small_parts(&mut self, camera: &crate::scene::CameraView) -> u32 {
        if self.cfg.lod_px <= 0.0 {
            return 0;
        }
        // Pixels per unit of (size / distance) at the image centre.
        let focal_px = 0.5 * self.cfg.width as f32 / (0.5 * self.cfg.hfov_deg.to_radians()).tan();
        let limit = self.cfg.lod_px / focal_px;
        let mut coarse = 0;
        for (mesh, inst) in &mut self.scratch.instances {
            if mesh.coarse() == *mesh {
                continue;
            }
            let r = &inst.rows;
            let d = [
                r[0][3] - camera.eye[0],
                r[1][3] - camera.eye[1],
                r[2][3] - camera.eye[2],
            ];
            let distance = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            let radius = (0..3)
                .map(|c| r[0][c] * r[0][c] + r[1][c] * r[1][c] + r[2][c] * r[2][c])
                .fold(0.0f32, f32::max)
                .sqrt()
                * MESH_EXTENT_MARGIN;
            if radius < limit * distance {
                *mesh = mesh.coarse();
                coarse += 1;
            }
        }
        coarse
    }

    /// Brings slot `slot` up to date with `scene`: static part only when its hash changed,
    /// dynamic part always. Returns (instances drawn, static re-uploaded, coarse instances).
    fn update_slot(&mut self, slot: usize, scene: &SceneView) -> (u32, bool, u32) {
        while self.slots.len() <= slot {
            let buffer = create_instance_buffer(&self.device, INITIAL_SLOT_INSTANCES);
            self.slots.push(Slot {
                instance_buffer: buffer,
                capacity: INITIAL_SLOT_INSTANCES,
                static_hash: None,
                static_count: 0,
                static_runs: Vec::new(),
                cell_runs: Vec::new(),
                dynamic_runs: Vec::new(),
                cell_bounds: Vec::new(),
                visible_cells: Vec::new(),
            });
        }
        let hash = static_hash(scene);
        // Room culling only holds while walls are closed (no explicit walls with door gaps).
        let camera_room = if scene.walls.is_empty() {
            room_of(scene, [scene.camera.eye[0], scene.camera.eye[1]])
        } else {
            None
        };
        self.scratch.clear();
        let frustum = Frustum::new(&scene.camera, &self.cfg);
        dynamic_instances(
            scene,
            camera_room,
            &|centre, radius| frustum.sees(centre, radius),
            &mut self.scratch,
        );
        let coarse = self.coarsen_small_parts(&scene.camera);
        let dynamic_count = self.scratch.len();
        let stale = self.slots[slot].static_hash != Some(hash)
            || self.slots[slot].static_count + dynamic_count > self.slots[slot].capacity;
        if stale {
            let mut cells = static_instances(scene);
            let static_count: usize = cells
                .iter()
                .map(|c| c.furniture.len() + c.shell.len())
                .sum();
            let s = &mut self.slots[slot];
            let needed = static_count + dynamic_count;
            if needed > s.capacity {
                s.capacity = needed.next_power_of_two();
                s.instance_buffer = create_instance_buffer(&self.device, s.capacity);
            }
            s.static_runs.clear();
            s.cell_runs.clear();
            s.cell_bounds.clear();
            self.scratch_gpu.clear();
            // Furniture before the room shell: big walls and floors drawn last are mostly
            // rejected by the depth test before shading.
            for cell in &mut cells {
                let first_run = s.static_runs.len();
                for list in [&mut cell.furniture, &mut cell.shell] {
                    list.sort_into_runs(self.scratch_gpu.len() as u32, &mut s.static_runs);
                    self.scratch_gpu
                        .extend(list.instances.iter().map(|(_, i)| *i));
                }
                s.cell_runs.push(first_run..s.static_runs.len());
                s.cell_bounds.push(cell_bounds(cell));
            }
            s.static_count = static_count;
            s.static_hash = Some(hash);
            if !self.scratch_gpu.is_empty() {
                self.queue.write_buffer(
                    &s.instance_buffer,
                    0,
                    bytemuck::cast_slice(&self.scratch_gpu),
                );
            }
        }
        let s = &mut self.slots[slot];
        s.visible_cells.clear();
        match camera_room {
            Some(room) => s.visible_cells.extend([room + 1, 0]),
            None => s.visible_cells.extend(0..s.cell_runs.len()),
        }
        // Rooms behind the camera or off to the side cost vertex work and clipping for
        // nothing: skip cells whose bounding box lies outside the frustum.
        let bounds = &s.cell_bounds;
        s.visible_cells.retain(|&c| {
            bounds
                .get(c)
                .copied()
                .flatten()
                .is_some_and(|(min, max)| frustum.sees_box(min, max))
        });
        s.dynamic_runs.clear();
        self.scratch
            .sort_into_runs(s.static_count as u32, &mut s.dynamic_runs);
        self.scratch_gpu.clear();
        self.scratch_gpu
            .extend(self.scratch.instances.iter().map(|(_, i)| *i));
        if !self.scratch_gpu.is_empty() {
            self.queue.write_buffer(
                &s.instance_buffer,
                (s.static_count * INSTANCE_BYTES) as u64,
                bytemuck::cast_slice(&self.scratch_gpu),
            );
        }
        let drawn: u32 = s
            .visible_cells
            .iter()
            .flat_map(|&c| s.static_runs[s.cell_runs[c].clone()].iter())
            .chain(s.dynamic_runs.iter())
            .map(|r| r.instance_count)
            .sum();
        (drawn, stale, coarse)
    }

    fn write_cameras(&mut self, scenes: &[SceneView]) {
        let n = scenes.len() as u32;
        if n > self.camera_capacity {
            let (buffer, group) =
                make_camera_buffer(&self.device, &self.camera_layout, self.camera_stride, n);
            self.camera_buffer = buffer;
            self.camera_bind_group = group;
            self.camera_capacity = n;
        }
        let stride = self.camera_stride as usize;
        self.camera_bytes.clear();
        self.camera_bytes.resize(stride * scenes.len(), 0);
        let aspect = self.cfg.width as f32 / self.cfg.height as f32;
        for (i, scene) in scenes.iter().enumerate() {
            let c = &scene.camera;
            let m = view_projection(
                c.eye,
                c.yaw,
                c.pitch,
                self.cfg.hfov_deg.to_radians(),
                aspect,
                self.cfg.near_m,
                self.cfg.far_m,
            );
            let bytes: &[u8] = bytemuck::cast_slice(&m);
            self.camera_bytes[i * stride..i * stride + bytes.len()].copy_from_slice(bytes);
        }
        self.queue
            .write_buffer(&self.camera_buffer, 0, &self.camera_bytes);
    }

    fn render_chunk(
        &mut self,
        scenes: &[SceneView],
        first_slot: usize,
        readback: Readback,
        outs: &mut [&mut [u8]],
        tag_outs: &mut [&mut [u32]],
    ) -> Result<Vec<RenderStats>, RenderError> {
        let _span = tracing::trace_span!("render_chunk", envs = scenes.len()).entered();
        if let Some(error) = self.take_device_error() {
            return Err(RenderError::Device(error));
        }
        let n = scenes.len() as u32;
        let with_tags = readback == Readback::ColourAndTags;
        self.ensure_target(n, with_tags)?;
        let mut stats = Vec::with_capacity(scenes.len());
        for (i, scene) in scenes.iter().enumerate() {
            let (instances, static_uploaded, coarse_instances) =
                self.update_slot(first_slot + i, scene);
            stats.push(RenderStats {
                instances,
                coarse_instances,
                draw_calls: 0,
                triangles: 0,
                static_uploaded,
                marks: Vec::new(),
            });
        }
        self.write_cameras(scenes);
        let Some(target) = self.target.as_ref() else {
            return Err(RenderError::Device("render target missing".into()));
        };
        let (w, h) = (self.cfg.width, self.cfg.height);
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
        let clear = wgpu::Color {
            r: CLEAR_RGB[0],
            g: CLEAR_RGB[1],
            b: CLEAR_RGB[2],
            a: 1.0,
        };
        for (i, stat) in stats.iter_mut().enumerate() {
            let mut attachments = vec![Some(wgpu::RenderPassColorAttachment {
                view: &target.colour_views[i],
                depth_slice: None,
                resolve_target: None,
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Clear(clear),
                    store: wgpu::StoreOp::Store,
                },
            })];
            if with_tags {
                if let Some((_, views, _)) = &target.tags {
                    attachments.push(Some(wgpu::RenderPassColorAttachment {
                        view: &views[i],
                        depth_slice: None,
                        resolve_target: None,
                        ops: wgpu::Operations {
                            load: wgpu::LoadOp::Clear(wgpu::Color::TRANSPARENT),
                            store: wgpu::StoreOp::Store,
                        },
                    }));
                }
            }
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("frame"),
                color_attachments: &attachments,
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &target.depth_view,
                    depth_ops: Some(wgpu::Operations {
                        load: wgpu::LoadOp::Clear(1.0),
                        store: wgpu::StoreOp::Discard,
                    }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            let pipelines = if with_tags {
                &self.tagged_pipelines
            } else {
                &self.colour_pipelines
            };
            pass.set_vertex_buffer(0, self.vertex_buffer.slice(..));
            pass.set_index_buffer(self.index_buffer.slice(..), wgpu::IndexFormat::Uint16);
            let offset = (i as u64 * self.camera_stride) as u32;
            pass.set_bind_group(0, &self.camera_bind_group, &[offset]);
            let slot = &self.slots[first_slot + i];
            pass.set_vertex_buffer(1, slot.instance_buffer.slice(..));
            // Objects first, then furniture, then the room shell (see `update_slot`).
            let static_runs = slot
                .visible_cells
                .iter()
                .flat_map(|&c| slot.static_runs[slot.cell_runs[c].clone()].iter());
            let mut draws = 0u32;
            let mut triangles = 0u32;
            let mut bound: Option<bool> = None;
            for run in slot.dynamic_runs.iter().chain(static_runs) {
                let r = self.mesh_ranges[run.mesh.index()];
                let flat = r.faceted && self.cfg.flat_faceted;
                if bound != Some(flat) {
                    pass.set_pipeline(&pipelines[usize::from(flat)]);
                    bound = Some(flat);
                }
                triangles += r.index_count / 3 * run.instance_count;
                pass.draw_indexed(
                    r.first_index..r.first_index + r.index_count,
                    r.base_vertex,
                    run.first_instance..run.first_instance + run.instance_count,
                );
                draws += 1;
            }
            stat.draw_calls = draws;
            stat.triangles = triangles;
        }
        let rows = h * n;
        let copy_size = wgpu::Extent3d {
            width: w,
            height: h,
            depth_or_array_layers: n,
        };
        let layout = wgpu::TexelCopyBufferLayout {
            offset: 0,
            bytes_per_row: Some(self.padded_row_bytes),
            rows_per_image: Some(h),
        };
        let padded_bytes = self.padded_row_bytes as u64 * rows as u64;
        let packed_bytes = self.packed_frame_bytes * n as u64;
        // The buffer that holds the colour frames once mapped, and the bytes used of it.
        let mut colour: Option<(&wgpu::Buffer, u64)> = None;
        // `RgbPack::Direct`: the colour layers are read where they were drawn, no copy.
        let direct = readback != Readback::None && !target.host.is_empty();
        if readback != Readback::None && !direct {
            match (&target.packed, &self.packer, &target.staging) {
                (Some(packed), Some(packer), _) => {
                    // Copy 1: every layer packed to tight RGB in one dispatch.
                    let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                        label: Some("pack-rgb"),
                        timestamp_writes: None,
                    });
                    pass.set_pipeline(&packer.pipeline);
                    pass.set_bind_group(0, &packed.bind_group, &[]);
                    let groups = (w * h).div_ceil(4).div_ceil(PACK_WORKGROUP);
                    pass.dispatch_workgroups(groups, n, 1);
                    drop(pass);
                    colour = Some(match &packed.read_back {
                        Some(read_back) => {
                            // Copy 1b (discrete GPUs only).
                            encoder.copy_buffer_to_buffer(
                                &packed.storage,
                                0,
                                read_back,
                                0,
                                packed_bytes,
                            );
                            (read_back, packed_bytes)
                        }
                        None => (&packed.storage, packed_bytes),
                    });
                }
                (_, _, Some(staging)) => {
                    let Some(colour_texture) = &target.colour else {
                        return Err(RenderError::Device("colour target missing".into()));
                    };
                    // Copy 1: all layers in one command, layer i lands at i·H rows.
                    encoder.copy_texture_to_buffer(
                        colour_texture.as_image_copy(),
                        wgpu::TexelCopyBufferInfo {
                            buffer: staging,
                            layout,
                        },
                        copy_size,
                    );
                    colour = Some((staging, padded_bytes));
                }
                _ => return Err(RenderError::Device("readback buffers missing".into())),
            }
        }
        let tag_buffer = match &target.tags {
            Some((tex, _, buf)) if with_tags => {
                encoder.copy_texture_to_buffer(
                    tex.as_image_copy(),
                    wgpu::TexelCopyBufferInfo {
                        buffer: buf,
                        layout,
                    },
                    copy_size,
                );
                Some(buf)
            }
            _ => None,
        };
        self.queue.submit(Some(encoder.finish()));
        if colour.is_none() && !direct {
            self.device.poll(wgpu::PollType::wait_indefinitely())?;
            return self.finish(stats);
        }

        let buffers: [Option<(&wgpu::Buffer, u64)>; 2] =
            [colour, tag_buffer.map(|b| (b, padded_bytes))];
        let expected = buffers.iter().flatten().count();
        if let Ok(mut results) = self.map_results.lock() {
            results.clear();
        }
        for (buffer, bytes) in buffers.iter().flatten() {
            let sink = Arc::clone(&self.map_results);
            buffer
                .slice(..*bytes)
                .map_async(wgpu::MapMode::Read, move |result| {
                    if let Ok(mut v) = sink.lock() {
                        v.push(result);
                    }
                });
        }
        let unmap_all = || {
            for (buffer, _) in buffers.iter().flatten() {
                buffer.unmap();
            }
        };
        self.device.poll(wgpu::PollType::wait_indefinitely())?;
        let map_state = self
            .map_results
            .lock()
            .map(|v| (v.len(), v.iter().find_map(|r| r.as_ref().err().cloned())))
            .map_err(|_| RenderError::Map("map callback state poisoned".into()));
        match map_state {
            Ok((done, None)) if done == expected => {}
            Ok((done, None)) => {
                unmap_all();
                return Err(RenderError::Map(format!(
                    "{done} of {expected} readback buffers mapped after waiting"
                )));
            }
            Ok((_, Some(e))) => {
                unmap_all();
                return Err(RenderError::Map(e.to_string()));
            }
            Err(e) => {
                unmap_all();
                return Err(e);
            }
        }
        let padded = self.padded_row_bytes as usize;
        let row_rgba = w as usize * 4;
        let frame_rows = h as usize;
        if direct {
            let _span = tracing::trace_span!("readback_rgb").entered();
            // Copy 1 (the only one): the finished layers, packed into the caller's slices.
            for (layer, out) in target.host.iter().zip(outs.iter_mut()) {
                rgba_rows_to_rgb(layer.bytes(), layer.row_pitch, row_rgba, out, true);
            }
        } else if let Some((colour_buffer, colour_bytes)) = colour {
            let _span = tracing::trace_span!("readback_rgb").entered();
            let view = match colour_buffer.slice(..colour_bytes).get_mapped_range() {
                Ok(v) => v,
                Err(e) => {
                    unmap_all();
                    return Err(RenderError::Map(e.to_string()));
                }
            };
            let src: &[u8] = &view;
            if target.packed.is_some() {
                // Copy 2: the rows are already tight RGB, one memcpy per frame.
                let stride = self.packed_frame_bytes as usize;
                for (i, out) in outs.iter_mut().enumerate() {
                    let frame_bytes = out.len();
                    out.copy_from_slice(&src[i * stride..i * stride + frame_bytes]);
                }
            } else {
                let simd = self.rgb_pack != RgbPack::CpuScalar;
                for (i, out) in outs.iter_mut().enumerate() {
                    let frame = &src[i * frame_rows * padded..(i + 1) * frame_rows * padded];
                    rgba_rows_to_rgb(frame, padded, row_rgba, out, simd);
                }
            }
        }
        if let Some(buf) = tag_buffer {
            let view = match buf.slice(..padded_bytes).get_mapped_range() {
                Ok(view) => view,
                Err(e) => {
                    unmap_all();
                    return Err(RenderError::Map(e.to_string()));
                }
            };
            let src: &[u8] = &view;
            let mut frame_tags = Vec::new();
            for (i, stat) in stats.iter_mut().enumerate() {
                let frame = &src[i * frame_rows * padded..(i + 1) * frame_rows * padded];
                let dst: &mut [u32] = match tag_outs.get_mut(i) {
                    Some(t) => t,
                    None => {
                        frame_tags.resize(w as usize * frame_rows, 0u32);
                        &mut frame_tags
                    }
                };
                for (row, dst_row) in dst.chunks_exact_mut(w as usize).enumerate() {
                    let src_row = &frame[row * padded..row * padded + row_rgba];
                    for (d, s) in dst_row.iter_mut().zip(src_row.chunks_exact(4)) {
                        *d = u32::from_le_bytes([s[0], s[1], s[2], s[3]]);
                    }
                }
                if self.cfg.set_of_marks {
                    if let Some(out) = outs.get_mut(i) {
                        stat.marks =
                            overlay::draw_marks(&scenes[i], dst, w as usize, h as usize, out);
                    }
                }
            }
        }
        unmap_all();
        self.finish(stats)
    }

    fn finish(&self, stats: Vec<RenderStats>) -> Result<Vec<RenderStats>, RenderError> {
        match self.take_device_error() {
            Some(error) => Err(RenderError::Device(error)),
            None => Ok(stats),
        }
    }
}

/// The camera's view volume as side planes, for culling objects on the CPU.
struct Frustum {
    eye: [f32; 3],
    /// Inward unit normals of the left, right, bottom, top planes and the forward axis.
    normals: [[f32; 3]; 5],
}

impl Frustum {
    fn new(camera: &crate::scene::CameraView, cfg: &RenderConfig) -> Frustum {
        let (f, r, u) = crate::math::camera_axes(camera.yaw, camera.pitch);
        let tan_h = (cfg.hfov_deg.to_radians() * 0.5).tan();
        let tan_v = tan_h * cfg.height as f32 / cfg.width as f32;
        let plane = |side: [f32; 3], tan: f32, sign: f32| {
            // Normal of the plane through the eye containing (f + sign·tan·side), pointing in.
            let n = [
                tan * f[0] - sign * side[0],
                tan * f[1] - sign * side[1],
                tan * f[2] - sign * side[2],
            ];
            let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt().max(1e-9);
            [n[0] / len, n[1] / len, n[2] / len]
        };
        Frustum {
            eye: camera.eye,
            normals: [
                plane(r, tan_h, -1.0),
                plane(r, tan_h, 1.0),
                plane(u, tan_v, -1.0),
                plane(u, tan_v, 1.0),
                f,
            ],
        }
    }

    /// Whether any part of the axis-aligned box may be in view (conservative).
    fn sees_box(&self, min: [f32; 3], max: [f32; 3]) -> bool {
        let c = [
            (min[0] + max[0]) * 0.5 - self.eye[0],
            (min[1] + max[1]) * 0.5 - self.eye[1],
            (min[2] + max[2]) * 0.5 - self.eye[2],
        ];
        let e = [
            (max[0] - min[0]) * 0.5,
            (max[1] - min[1]) * 0.5,
            (max[2] - min[2]) * 0.5,
        ];
        self.normals.iter().all(|n| {
            let reach = n[0].abs() * e[0] + n[1].abs() * e[1] + n[2].abs() * e[2];
            n[0] * c[0] + n[1] * c[1] + n[2] * c[2] >= -reach
        })
    }

    fn sees(&self, centre: [f32; 3], radius: f32) -> bool {
        let d = [
            centre[0] - self.eye[0],
            centre[1] - self.eye[1],
            centre[2] - self.eye[2],
        ];
        self.normals
            .iter()
            .all(|n| n[0] * d[0] + n[1] * d[1] + n[2] * d[2] >= -radius)
    }
}

fn build_packer(device: &wgpu::Device, cfg: &RenderConfig, mappable_storage: bool) -> Packer {
    let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some("askact-pack-rgb"),
        source: wgpu::ShaderSource::Wgsl(include_str!("pack.wgsl").into()),
    });
    let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("pack-rgb"),
        entries: &[
            wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::COMPUTE,
                ty: wgpu::BindingType::Texture {
                    sample_type: wgpu::TextureSampleType::Float { filterable: false },
                    view_dimension: wgpu::TextureViewDimension::D2Array,
                    multisampled: false,
                },
                count: None,
            },
            wgpu::BindGroupLayoutEntry {
                binding: 1,
                visibility: wgpu::ShaderStages::COMPUTE,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Storage { read_only: false },
                    has_dynamic_offset: false,
                    min_binding_size: None,
                },
                count: None,
            },
            wgpu::BindGroupLayoutEntry {
                binding: 2,
                visibility: wgpu::ShaderStages::COMPUTE,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: false,
                    min_binding_size: wgpu::BufferSize::new(16),
                },
                count: None,
            },
        ],
    });
    let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some("pack-rgb"),
        bind_group_layouts: &[Some(&layout)],
        immediate_size: 0,
    });
    let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
        label: Some("pack-rgb"),
        layout: Some(&pipeline_layout),
        module: &shader,
        entry_point: Some("pack_rgb"),
        compilation_options: Default::default(),
        cache: None,
    });
    let pixels = cfg.width * cfg.height;
    let words_per_frame = (packed_frame_bytes(cfg.width, cfg.height) / 4) as u32;
    let params: [u32; 4] = [cfg.width, pixels, words_per_frame, 0];
    let params = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some("pack-rgb-params"),
        contents: bytemuck::cast_slice(&params),
        usage: wgpu::BufferUsages::UNIFORM,
    });
    Packer {
        pipeline,
        layout,
        params,
        mappable_storage,
    }
}

/// The world bounding box of a static cell. Meshes span [-1, 1]³ (the torus 1.22 across), so
/// an instance's box has the transform's translation as centre and, with margin, the rows'
/// absolute sums as half extents.
fn cell_bounds(cell: &crate::assemble::StaticCell) -> Option<([f32; 3], [f32; 3])> {
    let mut bounds: Option<([f32; 3], [f32; 3])> = None;
    for (_, instance) in cell.furniture.instances.iter().chain(&cell.shell.instances) {
        let (mut lo, mut hi) = ([0.0f32; 3], [0.0f32; 3]);
        for (axis, row) in instance.rows.iter().enumerate() {
            let half = MESH_EXTENT_MARGIN * (row[0].abs() + row[1].abs() + row[2].abs());
            lo[axis] = row[3] - half;
            hi[axis] = row[3] + half;
        }
        bounds = Some(match bounds {
            None => (lo, hi),
            Some((a, b)) => (
                [a[0].min(lo[0]), a[1].min(lo[1]), a[2].min(lo[2])],
                [b[0].max(hi[0]), b[1].max(hi[1]), b[2].max(hi[2])],
            ),
        });
    }
    bounds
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

/// Padded RGBA rows → tight RGB rows in `out`: copy 2 of 2 on the CPU path (from the mapped
/// staging buffer), the only copy on the direct path (from the render target itself).
/// `simd: false` keeps the portable word loop (the bench's baseline).
pub(crate) fn rgba_rows_to_rgb(
    src: &[u8],
    padded_row: usize,
    row_rgba: usize,
    out: &mut [u8],
    simd: bool,
) {
    let row_rgb = row_rgba / 4 * 3;
    #[cfg(target_arch = "x86_64")]
    let ssse3 = simd && std::arch::is_x86_feature_detected!("ssse3");
    #[cfg(not(target_arch = "x86_64"))]
    let _ = simd;
    #[cfg(target_arch = "x86_64")]
    let mut streamed = false;
    for (src_row, dst_row) in src
        .chunks_exact(padded_row)
        .zip(out.chunks_exact_mut(row_rgb))
    {
        let src_row = &src_row[..row_rgba];
        #[cfg(target_arch = "x86_64")]
        if ssse3 {
            // SAFETY: the CPU supports SSSE3 (checked just above).
            streamed |= unsafe { rgba_row_to_rgb_ssse3(src_row, dst_row) };
            continue;
        }
        rgba_row_to_rgb_words(src_row, dst_row);
    }
    // Streaming stores are weakly ordered: fence them before the frame is published.
    #[cfg(target_arch = "x86_64")]
    if streamed {
        // SAFETY: SSE2 is part of the x86_64 baseline.
        unsafe { std::arch::x86_64::_mm_sfence() };
    }
}

/// Four pixels (16 bytes) become three little-endian words (12 bytes): word loads and stores
/// instead of byte moves. `src` holds `dst.len() / 3` RGBA pixels.
fn rgba_row_to_rgb_words(src: &[u8], dst: &mut [u8]) {
    let mut s4 = src.chunks_exact(16);
    let mut d4 = dst.chunks_exact_mut(12);
    for (s, d) in (&mut s4).zip(&mut d4) {
        let word = |i: usize| u32::from_le_bytes([s[i], s[i + 1], s[i + 2], s[i + 3]]);
        let (p0, p1, p2, p3) = (word(0), word(4), word(8), word(12));
        let w0 = (p0 & 0x00ff_ffff) | (p1 << 24);
        let w1 = ((p1 >> 8) & 0xffff) | (p2 << 16);
        let w2 = ((p2 >> 16) & 0xff) | (p3 << 8);
        d[0..4].copy_from_slice(&w0.to_le_bytes());
        d[4..8].copy_from_slice(&w1.to_le_bytes());
        d[8..12].copy_from_slice(&w2.to_le_bytes());
    }
    for (s, d) in s4
        .remainder()
        .chunks_exact(4)
        .zip(d4.into_remainder().chunks_exact_mut(3))
    {
        d.copy_from_slice(&s[..3]);
    }
}

/// Sixteen RGBA pixels (four 16-byte loads) become 48 RGB bytes (three 16-byte stores): two
/// `pshufb`s and an `or` per store. Where `dst` is 16-byte aligned (frames in the
/// 64-byte-aligned shared-memory samples, widths a multiple of 16) the stores are streaming
/// ones: the frame goes to memory for the learner to read without first pulling each
/// destination line into this core's cache. The caller fences after the last row. Pixels
/// left over after the last whole block take the four-pixel shuffle, then the word loop.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "ssse3")]
fn rgba_row_to_rgb_ssse3(src: &[u8], dst: &mut [u8]) -> bool {
    use std::arch::x86_64::{
        __m128i, _mm_loadu_si128, _mm_or_si128, _mm_setr_epi8, _mm_shuffle_epi8, _mm_storeu_si128,
        _mm_stream_si128,
    };
    let pixels = (dst.len() / 3).min(src.len() / 4);
    // Byte i of each mask picks a source byte for output byte i (-1: zero).
    let a_lo = _mm_setr_epi8(0, 1, 2, 4, 5, 6, 8, 9, 10, 12, 13, 14, -1, -1, -1, -1);
    let b_hi = _mm_setr_epi8(-1, -1, -1, -1, -1, -1, -1, -1, -1, -1, -1, -1, 0, 1, 2, 4);
    let b_lo = _mm_setr_epi8(5, 6, 8, 9, 10, 12, 13, 14, -1, -1, -1, -1, -1, -1, -1, -1);
    let c_hi = _mm_setr_epi8(-1, -1, -1, -1, -1, -1, -1, -1, 0, 1, 2, 4, 5, 6, 8, 9);
    let c_lo = _mm_setr_epi8(
        10, 12, 13, 14, -1, -1, -1, -1, -1, -1, -1, -1, -1, -1, -1, -1,
    );
    let d_hi = _mm_setr_epi8(-1, -1, -1, -1, 0, 1, 2, 4, 5, 6, 8, 9, 10, 12, 13, 14);
    let stream = dst.as_ptr().align_offset(16) == 0;
    let mut i = 0;
    for (s, d) in src[..pixels / 16 * 64]
        .chunks_exact(64)
        .zip(dst.chunks_exact_mut(48))
    {
        // SAFETY: `s` has 64 bytes and `d` 48 (chunks_exact); loads and `storeu` accept any
        // address, and `stream` (16-byte alignment) holds for every block of a row whose
        // start is aligned, since blocks are 48 bytes.
        unsafe {
            let load = |k: usize| _mm_loadu_si128(s.as_ptr().add(16 * k).cast::<__m128i>());
            let (a, b, c, e) = (load(0), load(1), load(2), load(3));
            let out = [
                _mm_or_si128(_mm_shuffle_epi8(a, a_lo), _mm_shuffle_epi8(b, b_hi)),
                _mm_or_si128(_mm_shuffle_epi8(b, b_lo), _mm_shuffle_epi8(c, c_hi)),
                _mm_or_si128(_mm_shuffle_epi8(c, c_lo), _mm_shuffle_epi8(e, d_hi)),
            ];
            for (k, v) in out.into_iter().enumerate() {
                let q = d.as_mut_ptr().add(16 * k).cast::<__m128i>();
                if stream {
                    _mm_stream_si128(q, v);
                } else {
                    _mm_storeu_si128(q, v);
                }
            }
        }
        i += 16;
    }
    while i + 4 <= pixels && 3 * i + 16 <= dst.len() {
        let s = &src[4 * i..4 * i + 16];
        let d = &mut dst[3 * i..3 * i + 16];
        // SAFETY: `s` and `d` are 16-byte slices (bounds-checked above); unaligned loads and
        // stores accept any address.
        unsafe {
            let v = _mm_loadu_si128(s.as_ptr().cast::<__m128i>());
            _mm_storeu_si128(d.as_mut_ptr().cast::<__m128i>(), _mm_shuffle_epi8(v, a_lo));
        }
        i += 4;
    }
    rgba_row_to_rgb_words(&src[4 * i..4 * pixels], &mut dst[3 * i..3 * pixels]);
    stream && pixels >= 16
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
