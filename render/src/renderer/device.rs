//! Opening the renderer: the adapter and device, the pipelines, the mesh buffers.

use super::*;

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

    pub(super) fn with_backends(
        cfg: &RenderConfig,
        backends: wgpu::Backends,
    ) -> Result<Renderer, RendererInitError> {
        Renderer::open(cfg, backends, false)
    }

    /// `force_staging`: take the discrete-GPU readback (copy 1b) even where the packed buffer
    /// could be mapped directly, so tests on lavapipe cover that path too.
    pub(super) fn open(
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
            source: wgpu::ShaderSource::Wgsl(include_str!("../shader.wgsl").into()),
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
}
