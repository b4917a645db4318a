// Instanced Lambert shading of the primitive meshes; the tagged variant also writes which
// object or receptacle covers each pixel.

struct Camera {
    clip_from_world: mat4x4<f32>,
};

@group(0) @binding(0) var<uniform> camera: Camera;

struct VertexIn {
    @location(0) position: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) row0: vec4<f32>,
    @location(3) row1: vec4<f32>,
    @location(4) row2: vec4<f32>,
    @location(5) rgba: vec4<f32>,
    @location(6) tag: u32,
};

struct VertexOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) colour: vec3<f32>,
    @location(1) @interpolate(flat) tag: u32,
};

// For meshes whose triangles each have one normal (boxes): their three vertex colours are
// equal, so flat gives the same pixels as interpolating, and lavapipe skips the per-pixel
// interpolation (about a tenth of a frame).
struct FlatOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) @interpolate(flat) colour: vec3<f32>,
    @location(1) @interpolate(flat) tag: u32,
};

// Lighting per vertex: boxes have one normal per face, so this equals per-pixel lighting
// there, and lavapipe's per-pixel cost (the bulk of a frame) shrinks to one interpolation.
fn lit(normal: vec3<f32>, colour: vec3<f32>) -> vec3<f32> {
    let n = normalize(normal);
    let key = normalize(vec3<f32>(0.45, 0.3, 0.84));
    let fill = normalize(vec3<f32>(-0.6, -0.5, 0.2));
    let light = 0.52 + 0.08 * n.z + 0.42 * max(dot(n, key), 0.0) + 0.16 * max(dot(n, fill), 0.0);
    return min(colour * light, vec3<f32>(1.0));
}

fn shade(v: VertexIn) -> VertexOut {
    let p = vec4<f32>(v.position, 1.0);
    let world = vec3<f32>(dot(v.row0, p), dot(v.row1, p), dot(v.row2, p));
    let c0 = vec3<f32>(v.row0.x, v.row1.x, v.row2.x);
    let c1 = vec3<f32>(v.row0.y, v.row1.y, v.row2.y);
    let c2 = vec3<f32>(v.row0.z, v.row1.z, v.row2.z);
    // Cofactor matrix = det · inverse-transpose: right for non-uniform scale after normalising.
    let n = cross(c1, c2) * v.normal.x + cross(c2, c0) * v.normal.y + cross(c0, c1) * v.normal.z;
    var out: VertexOut;
    out.clip = camera.clip_from_world * vec4<f32>(world, 1.0);
    out.colour = lit(n, v.rgba.rgb);
    out.tag = v.tag;
    return out;
}

@vertex
fn vs_main(v: VertexIn) -> VertexOut {
    return shade(v);
}

@vertex
fn vs_flat(v: VertexIn) -> FlatOut {
    let s = shade(v);
    return FlatOut(s.clip, s.colour, s.tag);
}

@fragment
fn fs_colour(in: VertexOut) -> @location(0) vec4<f32> {
    return vec4<f32>(in.colour, 1.0);
}

@fragment
fn fs_colour_flat(in: FlatOut) -> @location(0) vec4<f32> {
    return vec4<f32>(in.colour, 1.0);
}

struct TaggedOut {
    @location(0) colour: vec4<f32>,
    @location(1) tag: u32,
};

@fragment
fn fs_tagged(in: VertexOut) -> TaggedOut {
    return TaggedOut(vec4<f32>(in.colour, 1.0), in.tag);
}

@fragment
fn fs_tagged_flat(in: FlatOut) -> TaggedOut {
    return TaggedOut(vec4<f32>(in.colour, 1.0), in.tag);
}
