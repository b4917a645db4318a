// RGBA render layers -> tight RGB bytes, one frame after another. Each invocation turns four
// pixels (in row-major order) into three little-endian words, so the mapped buffer already
// holds exactly the bytes the caller's RGB frame needs.

struct Params {
    width: u32,
    pixels: u32,
    words_per_frame: u32,
    pad: u32,
};

@group(0) @binding(0) var frames: texture_2d_array<f32>;
@group(0) @binding(1) var<storage, read_write> packed: array<u32>;
@group(0) @binding(2) var<uniform> params: Params;

fn pixel(index: u32, layer: u32) -> u32 {
    if (index >= params.pixels) {
        return 0u;
    }
    let xy = vec2<u32>(index % params.width, index / params.width);
    // Exact: an Rgba8Unorm texel is k/255 and pack4x8unorm rounds it back to k.
    return pack4x8unorm(textureLoad(frames, xy, layer, 0));
}

@compute @workgroup_size(64)
fn pack_rgb(@builtin(global_invocation_id) id: vec3<u32>) {
    let first = id.x * 4u;
    if (first >= params.pixels) {
        return;
    }
    let layer = id.y;
    let p0 = pixel(first, layer);
    let p1 = pixel(first + 1u, layer);
    let p2 = pixel(first + 2u, layer);
    let p3 = pixel(first + 3u, layer);
    let base = layer * params.words_per_frame + id.x * 3u;
    packed[base] = (p0 & 0x00ffffffu) | (p1 << 24u);
    packed[base + 1u] = ((p1 >> 8u) & 0xffffu) | (p2 << 16u);
    packed[base + 2u] = ((p2 >> 16u) & 0xffu) | (p3 << 8u);
}
