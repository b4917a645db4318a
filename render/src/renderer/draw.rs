//! One batch: per-slot instance updates, level of detail, the cameras, the draw and the
//! readback.

use super::*;

impl Renderer {
    /// Swaps the meshes of dynamic parts that project smaller than `lod_px` for their coarse
    /// variants; returns how many. Only objects and moving parts: the static cells are
    /// uploaded once per episode, from any viewpoint.
    pub(super) fn coarsen_small_parts(&mut self, camera: &crate::scene::CameraView) -> u32 {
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
    pub(super) fn update_slot(&mut self, slot: usize, scene: &SceneView) -> (u32, bool, u32) {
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

    pub(super) fn write_cameras(&mut self, scenes: &[SceneView]) {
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

    pub(super) fn render_chunk(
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

    pub(super) fn finish(&self, stats: Vec<RenderStats>) -> Result<Vec<RenderStats>, RenderError> {
        match self.take_device_error() {
            Some(error) => Err(RenderError::Device(error)),
            None => Ok(stats),
        }
    }
}
