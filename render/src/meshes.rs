//! The primitive meshes every receptacle and object is assembled from, built once per device
//! into one vertex and one index buffer. All are unit sized: they span [-1, 1] on each axis, so
//! an instance's scale is its half extent.

use bytemuck::{Pod, Zeroable};

#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct Vertex {
    pub position: [f32; 3],
    pub normal: [f32; 3],
}

/// The primitive shapes. The discriminant is the mesh's index in [`MeshLibrary::ranges`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Mesh {
    /// [-1, 1]³ with flat faces.
    Cube,
    /// Radius 1 around z, z in [-1, 1], capped.
    Cylinder,
    /// Radius 1.
    Sphere,
    /// Capped frustum around z: radius 1 at z = -1, [`FRUSTUM_TOP_RADIUS`] at z = 1.
    Frustum,
    /// Open lower hemisphere shell, radius 1, z in [-1, 0], faces on both sides (bowls, hats).
    Bowl,
    /// Ring around z in the xy plane: centre radius 1, tube radius [`TORUS_TUBE_RADIUS`].
    Torus,
    // The same curved shapes with fewer segments, drawn for instances that cover only a few
    // pixels (`RenderConfig::lod_px`; see [`Mesh::coarse`]). Scenes never name them.
    CylinderCoarse,
    SphereCoarse,
    FrustumCoarse,
    BowlCoarse,
    TorusCoarse,
}

pub const MESH_COUNT: usize = 11;
pub const FRUSTUM_TOP_RADIUS: f32 = 0.55;
pub const TORUS_TUBE_RADIUS: f32 = 0.22;
/// Meshes span [-1, 1] on each axis but the torus (1.22): a transform's column length times
/// this bounds an instance's extent along that column.
pub const MESH_EXTENT_MARGIN: f32 = 1.25;
// Objects cover a few dozen pixels at training resolutions; coarse meshes keep lavapipe's
// per-triangle setup cost down.
const SEGMENTS: u16 = 10;
/// Segments of the coarse variants. An N-gon strays from its circle by R(1 − cos(π/N)):
/// 0.13 R at 6, so under a pixel while the radius R is under ~7.5 px.
pub const COARSE_SEGMENTS: u16 = 6;

impl Mesh {
    pub const ALL: [Mesh; MESH_COUNT] = [
        Mesh::Cube,
        Mesh::Cylinder,
        Mesh::Sphere,
        Mesh::Frustum,
        Mesh::Bowl,
        Mesh::Torus,
        Mesh::CylinderCoarse,
        Mesh::SphereCoarse,
        Mesh::FrustumCoarse,
        Mesh::BowlCoarse,
        Mesh::TorusCoarse,
    ];

    pub fn index(self) -> usize {
        self as usize
    }

    pub fn is_coarse_variant(self) -> bool {
        matches!(
            self,
            Mesh::CylinderCoarse
                | Mesh::SphereCoarse
                | Mesh::FrustumCoarse
                | Mesh::BowlCoarse
                | Mesh::TorusCoarse
        )
    }

    /// The same shape with fewer triangles (a cube is already minimal).
    pub fn coarse(self) -> Mesh {
        match self {
            Mesh::Cylinder => Mesh::CylinderCoarse,
            Mesh::Sphere => Mesh::SphereCoarse,
            Mesh::Frustum => Mesh::FrustumCoarse,
            Mesh::Bowl => Mesh::BowlCoarse,
            Mesh::Torus => Mesh::TorusCoarse,
            other => other,
        }
    }
}

/// Where a mesh lives inside the shared buffers.
#[derive(Clone, Copy, Debug, Default)]
pub struct MeshRange {
    pub first_index: u32,
    pub index_count: u32,
    pub base_vertex: i32,
    /// Every triangle's three vertices share one normal (boxes), so flat shading draws the
    /// same pixels as interpolated shading, for less per-pixel work.
    pub faceted: bool,
}

/// All primitive meshes, concatenated.
#[derive(Debug)]
pub struct MeshLibrary {
    pub vertices: Vec<Vertex>,
    pub indices: Vec<u16>,
    pub ranges: [MeshRange; MESH_COUNT],
}

struct Builder {
    vertices: Vec<Vertex>,
    indices: Vec<u16>,
    /// Segments around each curved surface and disc.
    segments: u16,
}

impl Builder {
    fn vertex(&mut self, position: [f32; 3], normal: [f32; 3]) -> u16 {
        self.vertices.push(Vertex { position, normal });
        // Meshes are built from fixed segment counts well below u16::MAX vertices.
        (self.vertices.len() - 1) as u16
    }

    fn quad(&mut self, a: u16, b: u16, c: u16, d: u16) {
        self.indices.extend_from_slice(&[a, b, c, a, c, d]);
    }

    /// A grid of (rings + 1) × (segments + 1) vertices from `point(u, v)` with u, v in [0, 1].
    fn surface(&mut self, rings: u16, point: impl Fn(f32, f32) -> ([f32; 3], [f32; 3])) {
        let start = self.vertices.len() as u16;
        let segments = self.segments;
        for ring in 0..=rings {
            for seg in 0..=segments {
                let (p, n) = point(seg as f32 / segments as f32, ring as f32 / rings as f32);
                self.vertex(p, n);
            }
        }
        let stride = segments + 1;
        // A ring that collapses to a point (a sphere's or bowl's pole) would give each of
        // its quads one zero-area triangle: no pixels, but lavapipe still sets it up.
        let collapsed = |ring: u16| {
            let p = |seg: u16| self.vertices[(start + ring * stride + seg) as usize].position;
            (1..=segments).all(|seg| {
                let (a, b) = (p(0), p(seg));
                (0..3).all(|k| (a[k] - b[k]).abs() < 1e-6)
            })
        };
        let collapsed: Vec<bool> = (0..=rings).map(collapsed).collect();
        for ring in 0..rings {
            for seg in 0..segments {
                let a = start + ring * stride + seg;
                let (b, c, d) = (a + 1, a + 1 + stride, a + stride);
                if !collapsed[ring as usize] {
                    self.indices.extend_from_slice(&[a, b, c]);
                }
                if !collapsed[ring as usize + 1] {
                    self.indices.extend_from_slice(&[a, c, d]);
                }
            }
        }
    }

    fn disc(&mut self, z: f32, radius: f32, up: bool) {
        let normal = [0.0, 0.0, if up { 1.0 } else { -1.0 }];
        let centre = self.vertex([0.0, 0.0, z], normal);
        let first = self.vertices.len() as u16;
        let segments = self.segments;
        for seg in 0..segments {
            let angle = seg as f32 / segments as f32 * std::f32::consts::TAU;
            self.vertex([radius * angle.cos(), radius * angle.sin(), z], normal);
        }
        for seg in 0..segments {
            let a = first + seg;
            let b = first + (seg + 1) % segments;
            if up {
                self.indices.extend_from_slice(&[centre, a, b]);
            } else {
                self.indices.extend_from_slice(&[centre, b, a]);
            }
        }
    }
}

fn cube(b: &mut Builder) {
    // (normal, tangent u, tangent v) per face, u × v = normal so faces wind outwards.
    let faces: [([f32; 3], [f32; 3], [f32; 3]); 6] = [
        ([1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]),
        ([-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]),
        ([0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]),
        ([0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]),
        ([0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]),
        ([0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]),
    ];
    for (n, u, v) in faces {
        let corner = |su: f32, sv: f32| {
            [
                n[0] + su * u[0] + sv * v[0],
                n[1] + su * u[1] + sv * v[1],
                n[2] + su * u[2] + sv * v[2],
            ]
        };
        let a = b.vertex(corner(-1.0, -1.0), n);
        let bb = b.vertex(corner(1.0, -1.0), n);
        let c = b.vertex(corner(1.0, 1.0), n);
        let d = b.vertex(corner(-1.0, 1.0), n);
        b.quad(a, bb, c, d);
    }
}

fn frustum(b: &mut Builder, top_radius: f32) {
    // Side normal tilts outwards-up by the slope of the side.
    let slope = (1.0 - top_radius) / 2.0;
    let norm = (1.0 + slope * slope).sqrt();
    b.surface(1, |u, v| {
        let angle = u * std::f32::consts::TAU;
        let (s, c) = angle.sin_cos();
        let radius = 1.0 + (top_radius - 1.0) * v;
        (
            [radius * c, radius * s, -1.0 + 2.0 * v],
            [c / norm, s / norm, slope / norm],
        )
    });
    b.disc(1.0, top_radius, true);
    b.disc(-1.0, 1.0, false);
}

fn sphere(b: &mut Builder, rings: u16) {
    b.surface(rings, |u, v| {
        let theta = u * std::f32::consts::TAU;
        let phi = -std::f32::consts::FRAC_PI_2 + v * std::f32::consts::PI;
        let p = [phi.cos() * theta.cos(), phi.cos() * theta.sin(), phi.sin()];
        (p, p)
    });
}

fn bowl(b: &mut Builder, rings: u16) {
    // Outside and inside as separate surfaces, so the open shell survives back-face culling.
    for inside in [false, true] {
        let start = b.indices.len();
        b.surface(rings, |u, v| {
            let theta = u * std::f32::consts::TAU;
            let phi = -std::f32::consts::FRAC_PI_2 + v * std::f32::consts::FRAC_PI_2;
            let p = [phi.cos() * theta.cos(), phi.cos() * theta.sin(), phi.sin()];
            let n = if inside { [-p[0], -p[1], -p[2]] } else { p };
            (p, n)
        });
        if inside {
            for tri in b.indices[start..].chunks_exact_mut(3) {
                tri.swap(1, 2);
            }
        }
    }
}

fn torus(b: &mut Builder, rings: u16) {
    b.surface(rings, |u, v| {
        let theta = u * std::f32::consts::TAU;
        let phi = v * std::f32::consts::TAU;
        let (st, ct) = theta.sin_cos();
        let (sp, cp) = phi.sin_cos();
        let ring = 1.0 + TORUS_TUBE_RADIUS * cp;
        (
            [ring * ct, ring * st, TORUS_TUBE_RADIUS * sp],
            [cp * ct, cp * st, sp],
        )
    });
}

impl MeshLibrary {
    pub fn build() -> MeshLibrary {
        let new = |segments| Builder {
            vertices: Vec::new(),
            indices: Vec::new(),
            segments,
        };
        let mut b = new(SEGMENTS);
        let mut ranges = [MeshRange::default(); MESH_COUNT];
        for mesh in Mesh::ALL {
            let first_vertex = b.vertices.len();
            let first_index = b.indices.len();
            let segments = if mesh.is_coarse_variant() {
                COARSE_SEGMENTS
            } else {
                SEGMENTS
            };
            let mut local = new(segments);
            match mesh {
                Mesh::Cube => cube(&mut local),
                Mesh::Cylinder | Mesh::CylinderCoarse => frustum(&mut local, 1.0),
                Mesh::Sphere => sphere(&mut local, 6),
                Mesh::SphereCoarse => sphere(&mut local, 3),
                Mesh::Frustum | Mesh::FrustumCoarse => frustum(&mut local, FRUSTUM_TOP_RADIUS),
                Mesh::Bowl => bowl(&mut local, 4),
                Mesh::BowlCoarse => bowl(&mut local, 2),
                Mesh::Torus => torus(&mut local, 5),
                Mesh::TorusCoarse => torus(&mut local, 3),
            }
            let faceted = local.indices.chunks_exact(3).all(|t| {
                let normal = |i: u16| local.vertices[i as usize].normal;
                normal(t[0]) == normal(t[1]) && normal(t[1]) == normal(t[2])
            });
            b.vertices.extend_from_slice(&local.vertices);
            b.indices.extend_from_slice(&local.indices);
            ranges[mesh.index()] = MeshRange {
                first_index: first_index as u32,
                index_count: (b.indices.len() - first_index) as u32,
                base_vertex: first_vertex as i32,
                faceted,
            };
        }
        MeshLibrary {
            vertices: b.vertices,
            indices: b.indices,
            ranges,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_boxes_are_faceted() {
        let lib = MeshLibrary::build();
        for mesh in Mesh::ALL {
            assert_eq!(
                lib.ranges[mesh.index()].faceted,
                mesh == Mesh::Cube,
                "{mesh:?}"
            );
        }
    }

    #[test]
    fn every_mesh_has_triangles_and_valid_indices() {
        let lib = MeshLibrary::build();
        assert!(lib.vertices.len() < u16::MAX as usize);
        for mesh in Mesh::ALL {
            let r = lib.ranges[mesh.index()];
            assert!(
                r.index_count > 0 && r.index_count.is_multiple_of(3),
                "{mesh:?}"
            );
            let next_base = Mesh::ALL
                .iter()
                .map(|m| lib.ranges[m.index()].base_vertex)
                .filter(|&b| b > r.base_vertex)
                .min()
                .unwrap_or(lib.vertices.len() as i32);
            for &i in &lib.indices[r.first_index as usize..(r.first_index + r.index_count) as usize]
            {
                assert!((i as i32) < next_base - r.base_vertex, "{mesh:?} index {i}");
            }
        }
    }

    #[test]
    fn coarse_variants_have_fewer_triangles_and_cubes_none() {
        let lib = MeshLibrary::build();
        assert_eq!(Mesh::Cube.coarse(), Mesh::Cube);
        for mesh in [
            Mesh::Cylinder,
            Mesh::Sphere,
            Mesh::Frustum,
            Mesh::Bowl,
            Mesh::Torus,
        ] {
            let coarse = mesh.coarse();
            assert_ne!(coarse, mesh);
            assert_eq!(coarse.coarse(), coarse, "{coarse:?} is already coarse");
            let (full, low) = (lib.ranges[mesh.index()], lib.ranges[coarse.index()]);
            assert!(
                2 * low.index_count <= full.index_count + full.index_count / 4,
                "{mesh:?}: {} coarse indices against {}",
                low.index_count,
                full.index_count
            );
        }
    }

    /// Each triangle of `mesh` as its three corners.
    fn triangles(lib: &MeshLibrary, mesh: Mesh) -> Vec<[[f32; 3]; 3]> {
        let r = lib.ranges[mesh.index()];
        let idx = &lib.indices[r.first_index as usize..(r.first_index + r.index_count) as usize];
        let p = |i: u16| lib.vertices[(r.base_vertex + i as i32) as usize].position;
        idx.chunks(3).map(|t| [p(t[0]), p(t[1]), p(t[2])]).collect()
    }

    /// (b − a) × (c − a): the face normal, twice the area long.
    fn face_normal([a, b, c]: [[f32; 3]; 3]) -> [f32; 3] {
        let e1 = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        let e2 = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
        [
            e1[1] * e2[2] - e1[2] * e2[1],
            e1[2] * e2[0] - e1[0] * e2[2],
            e1[0] * e2[1] - e1[1] * e2[0],
        ]
    }

    /// Poles give no zero-area triangles: each one costs lavapipe setup for no pixels.
    #[test]
    fn no_mesh_has_degenerate_triangles() {
        let lib = MeshLibrary::build();
        for mesh in Mesh::ALL {
            for tri in triangles(&lib, mesh) {
                let n = face_normal(tri);
                let area2 = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
                assert!(area2 > 1e-4, "{mesh:?}: triangle {tri:?} has area {area2}");
            }
        }
    }

    #[test]
    fn cube_faces_wind_outwards() {
        let lib = MeshLibrary::build();
        for tri in triangles(&lib, Mesh::Cube) {
            let [a, b, c] = tri;
            let n = face_normal(tri);
            let centroid = [
                (a[0] + b[0] + c[0]) / 3.0,
                (a[1] + b[1] + c[1]) / 3.0,
                (a[2] + b[2] + c[2]) / 3.0,
            ];
            let outward = n[0] * centroid[0] + n[1] * centroid[1] + n[2] * centroid[2];
            assert!(outward > 0.0);
        }
    }
}
