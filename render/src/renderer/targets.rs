//! Render targets: the texture array layers, or the host-mapped colour images, sized to
//! the batch.

use super::*;

impl Renderer {
    pub(super) fn ensure_target(&mut self, envs: u32, with_tags: bool) -> Result<(), RenderError> {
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
}
