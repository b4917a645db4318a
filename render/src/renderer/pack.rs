//! RGBA to RGB packing: the GPU compute pass, and the CPU's SIMD and word loops.

use super::*;

pub(super) fn build_packer(
    device: &wgpu::Device,
    cfg: &RenderConfig,
    mappable_storage: bool,
) -> Packer {
    let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some("askact-pack-rgb"),
        source: wgpu::ShaderSource::Wgsl(include_str!("../pack.wgsl").into()),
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
pub(super) fn rgba_row_to_rgb_words(src: &[u8], dst: &mut [u8]) {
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
pub(super) fn rgba_row_to_rgb_ssse3(src: &[u8], dst: &mut [u8]) -> bool {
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
