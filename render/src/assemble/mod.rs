//! Turns a [`SceneView`] into GPU instances: each room, receptacle kind and object category
//! is a small composite of primitive meshes with its own transform and colour.
//!
//! Instances are split into a static part (rooms, furniture bodies: uploaded once per scene)
//! and a dynamic part (objects and the moving doors and drawers: rewritten every frame).

mod furniture;
mod objects;

use bytemuck::{Pod, Zeroable};

use crate::math::{camera_axes, Affine};
use crate::meshes::Mesh;
use crate::scene::{ObjectView, ReceptacleView, RoomView, SceneView};
use furniture::{receptacle_body, receptacle_moving_parts};
use objects::object_parts;

/// Tag value written to the id buffer for pixels not covered by an object or receptacle.
pub const TAG_NONE: u32 = 0;
/// Receptacle tags are `TAG_RECEPTACLE_BIT | receptacle index`; object tags `object index + 1`.
pub const TAG_RECEPTACLE_BIT: u32 = 0x8000_0000;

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

/// One drawn primitive, laid out as the instance vertex buffer expects.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq)]
pub struct Instance {
    /// World-from-mesh affine transform, three rows.
    pub rows: [[f32; 4]; 3],
    pub rgba: [u8; 4],
    pub tag: u32,
}

pub const INSTANCE_BYTES: usize = std::mem::size_of::<Instance>();
const _: () = assert!(INSTANCE_BYTES == 56);

/// Instances sorted by mesh plus the draw runs over them.
#[derive(Clone, Debug, Default)]
pub struct InstanceList {
    pub instances: Vec<(Mesh, Instance)>,
}

/// A contiguous range of instances sharing one mesh: one instanced draw call.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DrawRun {
    pub mesh: Mesh,
    pub first_instance: u32,
    pub instance_count: u32,
}

impl InstanceList {
    fn push(&mut self, mesh: Mesh, world_from_mesh: Affine, rgb: [u8; 3], tag: u32) {
        self.instances.push((
            mesh,
            Instance {
                rows: world_from_mesh.rows,
                rgba: [rgb[0], rgb[1], rgb[2], 255],
                tag,
            },
        ));
    }

    pub fn clear(&mut self) {
        self.instances.clear();
    }

    /// Sort by mesh (stable, so output stays deterministic) and append the draw runs, offset by
    /// `first_instance`, to `runs`.
    pub fn sort_into_runs(&mut self, first_instance: u32, runs: &mut Vec<DrawRun>) {
        self.instances.sort_by_key(|(mesh, _)| *mesh);
        let mut start = 0usize;
        while start < self.instances.len() {
            let mesh = self.instances[start].0;
            let mut end = start;
            while end < self.instances.len() && self.instances[end].0 == mesh {
                end += 1;
            }
            runs.push(DrawRun {
                mesh,
                first_instance: first_instance + start as u32,
                instance_count: (end - start) as u32,
            });
            start = end;
        }
    }

    pub fn len(&self) -> usize {
        self.instances.len()
    }

    pub fn is_empty(&self) -> bool {
        self.instances.is_empty()
    }
}

fn shade(rgb: [u8; 3], factor: f32) -> [u8; 3] {
    rgb.map(|c| (c as f32 * factor).round().clamp(0.0, 255.0) as u8)
}

const DARK_TRIM: [u8; 3] = [40, 38, 36];
const METAL: [u8; 3] = [170, 172, 178];
const INTERIOR: [u8; 3] = [70, 62, 56];

/// Adds primitives in one local frame (a receptacle's or an object's).
struct Parts<'a> {
    out: &'a mut InstanceList,
    world_from_local: Affine,
    tag: u32,
}

impl Parts<'_> {
    fn add(&mut self, mesh: Mesh, local_from_mesh: Affine, rgb: [u8; 3]) {
        let world = self.world_from_local.then(&local_from_mesh);
        self.out.push(mesh, world, rgb, self.tag);
    }

    /// An axis-aligned box between two local corners.
    fn cuboid(&mut self, min: [f32; 3], max: [f32; 3], rgb: [u8; 3]) {
        let centre = [
            (min[0] + max[0]) * 0.5,
            (min[1] + max[1]) * 0.5,
            (min[2] + max[2]) * 0.5,
        ];
        let half = [
            ((max[0] - min[0]) * 0.5).abs(),
            ((max[1] - min[1]) * 0.5).abs(),
            ((max[2] - min[2]) * 0.5).abs(),
        ];
        self.add(
            Mesh::Cube,
            Affine::translation(centre).then(&Affine::scale(half)),
            rgb,
        );
    }

    /// A z-aligned primitive (cylinder, frustum, ...) with its base at `z0` and top at `z1`.
    fn upright(&mut self, mesh: Mesh, xy: [f32; 2], z0: f32, z1: f32, radius: f32, rgb: [u8; 3]) {
        self.add(
            mesh,
            Affine::translation([xy[0], xy[1], (z0 + z1) * 0.5]).then(&Affine::scale([
                radius,
                radius,
                (z1 - z0) * 0.5,
            ])),
            rgb,
        );
    }

    fn ellipsoid(&mut self, centre: [f32; 3], radii: [f32; 3], rgb: [u8; 3]) {
        self.add(
            Mesh::Sphere,
            Affine::translation(centre).then(&Affine::scale(radii)),
            rgb,
        );
    }
}

/// The room whose floor rectangle contains `xy`, if any (first match).
pub fn room_of(scene: &SceneView, xy: [f32; 2]) -> Option<usize> {
    scene.rooms.iter().position(|r| {
        xy[0] > r.min_xy[0] && xy[0] < r.max_xy[0] && xy[1] > r.min_xy[1] && xy[1] < r.max_xy[1]
    })
}

/// Static instances of one cell: cell 0 holds receptacles in no room, cell `r + 1` room `r`'s
/// shell and the receptacles standing in it. Walls are closed, so from inside a room only its
/// own cell can be seen and the others are skipped at draw time.
#[derive(Debug, Default)]
pub struct StaticCell {
    pub furniture: InstanceList,
    pub shell: InstanceList,
}

/// Everything in the scene that does not change between steps of an episode, per cell.
pub fn static_instances(scene: &SceneView) -> Vec<StaticCell> {
    let mut cells: Vec<StaticCell> = (0..=scene.rooms.len())
        .map(|_| StaticCell::default())
        .collect();
    let closed_walls = scene.walls.is_empty();
    for (r, room) in scene.rooms.iter().enumerate() {
        room_parts(room, closed_walls, &mut cells[r + 1].shell);
    }
    for wall in &scene.walls {
        let room = room_of(scene, [wall.centre[0], wall.centre[1]]);
        let rgb = room.map_or([224, 218, 206], |r| scene.rooms[r].wall_rgb);
        let mut parts = Parts {
            out: &mut cells[room.map_or(0, |r| r + 1)].shell,
            world_from_local: Affine::IDENTITY,
            tag: TAG_NONE,
        };
        let (c, e) = (wall.centre, wall.half_extents.map(f32::abs));
        parts.cuboid(
            [c[0] - e[0], c[1] - e[1], c[2] - e[2]],
            [c[0] + e[0], c[1] + e[1], c[2] + e[2]],
            rgb,
        );
    }
    for (index, receptacle) in scene.receptacles.iter().enumerate() {
        let cell =
            room_of(scene, [receptacle.centre[0], receptacle.centre[1]]).map_or(0, |r| r + 1);
        let mut parts = receptacle_frame(receptacle, index, &mut cells[cell].furniture);
        receptacle_body(receptacle, &mut parts);
    }
    cells
}

/// How far from its centre a receptacle's moving parts may reach: a door swung open (up to
/// 2·hy wide, hinged at a front corner) or a drawer pulled out (by 1.4·hx), with margin for
/// handles and slots; `moving_parts_stay_within_their_culling_sphere` checks the bound.
fn moving_parts_reach(r: &ReceptacleView) -> f32 {
    let (hx, hy, hz) = half_extents(r);
    (hx * hx + hy * hy + hz * hz).sqrt() + 2.5 * hx.max(hy) + 0.1
}

/// Objects and the moving parts of articulated receptacles; with `only_room`, just those in
/// that room (or in no room), plus held objects.
///
/// `in_view(centre, radius)` culls objects and moving parts whose bounding sphere the camera
/// cannot see.
pub fn dynamic_instances(
    scene: &SceneView,
    only_room: Option<usize>,
    in_view: &dyn Fn([f32; 3], f32) -> bool,
    out: &mut InstanceList,
) {
    let shown = |xy: [f32; 2]| match only_room {
        None => true,
        Some(room) => room_of(scene, xy).is_none_or(|r| r == room),
    };
    for (index, receptacle) in scene.receptacles.iter().enumerate() {
        if receptacle.articulated
            && shown([receptacle.centre[0], receptacle.centre[1]])
            && in_view(receptacle.centre, moving_parts_reach(receptacle))
        {
            let mut parts = receptacle_frame(receptacle, index, out);
            receptacle_moving_parts(receptacle, &mut parts);
        }
    }
    for (index, object) in scene.objects.iter().enumerate() {
        // Every category fits in a sphere of 0.25 m around 0.12 m above its base at scale 1.
        let scale = object.scale.abs().max(0.01);
        let centre = [
            object.position[0],
            object.position[1],
            object.position[2] + 0.12 * scale,
        ];
        let seen = shown([object.position[0], object.position[1]]) && in_view(centre, 0.25 * scale);
        if object.held || seen {
            object_parts(scene, object, index, out);
        }
    }
}

/// A hash of everything [`static_instances`] reads, to tell when a slot must be re-uploaded.
pub fn static_hash(scene: &SceneView) -> u64 {
    // FNV-1a over the exact bits: deterministic across runs and platforms.
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |bytes: &[u8]| {
        for &b in bytes {
            h ^= b as u64;
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    };
    for room in &scene.rooms {
        eat(room.name.as_bytes());
        for v in room.min_xy.iter().chain(&room.max_xy) {
            eat(&v.to_bits().to_le_bytes());
        }
        eat(&room.wall_height.to_bits().to_le_bytes());
        eat(&room.floor_rgb);
        eat(&room.wall_rgb);
    }
    eat(&[0xfe]);
    for w in &scene.walls {
        for v in w.centre.iter().chain(&w.half_extents) {
            eat(&v.to_bits().to_le_bytes());
        }
    }
    eat(&[0xff]);
    for r in &scene.receptacles {
        eat(r.kind.as_bytes());
        for v in r.centre.iter().chain(&r.half_extents) {
            eat(&v.to_bits().to_le_bytes());
        }
        eat(&r.yaw.to_bits().to_le_bytes());
        eat(&[r.articulated as u8]);
        eat(&r.rgb);
    }
    h
}

fn room_parts(room: &RoomView, closed_walls: bool, out: &mut InstanceList) {
    let mut parts = Parts {
        out,
        world_from_local: Affine::IDENTITY,
        tag: TAG_NONE,
    };
    let [x0, y0] = room.min_xy;
    let [x1, y1] = room.max_xy;
    let h = room.wall_height.max(0.5);
    let t = 0.05;
    parts.cuboid([x0, y0, -0.02], [x1, y1, 0.0], room.floor_rgb);
    parts.cuboid([x0, y0, h], [x1, y1, h + 0.02], [236, 236, 232]);
    if !closed_walls {
        return;
    }
    let wall = room.wall_rgb;
    let wall_side = shade(wall, 0.97);
    parts.cuboid([x0, y0, 0.0], [x1, y0 + t, h], wall);
    parts.cuboid([x0, y1 - t, 0.0], [x1, y1, h], wall);
    parts.cuboid([x0, y0 + t, 0.0], [x0 + t, y1 - t, h], wall_side);
    parts.cuboid([x1 - t, y0 + t, 0.0], [x1, y1 - t, h], wall_side);
    // Skirting boards give the floor/wall edge contrast.
    let skirting = shade(wall, 0.8);
    let s = 0.08;
    parts.cuboid([x0, y0 + t, 0.0], [x1, y0 + t + 0.015, s], skirting);
    parts.cuboid([x0, y1 - t - 0.015, 0.0], [x1, y1 - t, s], skirting);
    parts.cuboid([x0 + t, y0, 0.0], [x0 + t + 0.015, y1, s], skirting);
    parts.cuboid([x1 - t - 0.015, y0, 0.0], [x1 - t, y1, s], skirting);
}

fn receptacle_frame<'a>(r: &ReceptacleView, index: usize, out: &'a mut InstanceList) -> Parts<'a> {
    Parts {
        out,
        world_from_local: Affine::trs(r.centre, r.yaw, [1.0, 1.0, 1.0]),
        tag: TAG_RECEPTACLE_BIT | index as u32,
    }
}

fn half_extents(r: &ReceptacleView) -> (f32, f32, f32) {
    let [hx, hy, hz] = r.half_extents.map(|v| v.abs().max(0.02));
    (hx, hy, hz)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An articulated receptacle of `kind` and the instances of its moving parts.
    fn moving_parts_of(
        kind: &str,
        centre: [f32; 3],
        half_extents: [f32; 3],
        yaw: f32,
        is_open: bool,
    ) -> (ReceptacleView, InstanceList) {
        let r = ReceptacleView {
            name: kind.into(),
            kind: kind.into(),
            centre,
            half_extents,
            yaw,
            articulated: true,
            is_open,
            rgb: [100, 100, 100],
        };
        let mut out = InstanceList::default();
        let mut parts = receptacle_frame(&r, 0, &mut out);
        receptacle_moving_parts(&r, &mut parts);
        (r, out)
    }

    /// The world-space corners of an instance's [-1, 1]³ box.
    fn corners(m: &[[f32; 4]; 3]) -> impl Iterator<Item = [f32; 3]> + '_ {
        (0..8).map(move |corner| {
            let c = [0, 1, 2].map(|k| if corner >> k & 1 == 1 { 1.0 } else { -1.0 });
            [0, 1, 2].map(|row| m[row][0] * c[0] + m[row][1] * c[1] + m[row][2] * c[2] + m[row][3])
        })
    }

    /// Closed doors and drawers stay on their receptacle's box (handles stand a few cm
    /// proud), and no part is turned inside out by a negative extent. A fridge's lower door
    /// once reached 1.4 times its height, through the ceiling.
    #[test]
    fn closed_moving_parts_stay_on_their_receptacle() {
        for kind in ["cabinet", "fridge", "drawer", "nightstand", "dresser"] {
            for half in [[0.22, 0.5, 0.5], [0.35, 0.4, 0.9], [0.3, 0.3, 0.2]] {
                let (r, out) = moving_parts_of(kind, [0.0, 0.0, half[2]], half, 0.0, false);
                for (_, inst) in &out.instances {
                    let m = &inst.rows;
                    let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
                        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
                        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
                    assert!(det > 0.0, "{kind} {half:?}: a part is inside out");
                    for c in corners(m) {
                        for (axis, h) in half.iter().enumerate() {
                            let p = c[axis] - r.centre[axis];
                            assert!(p.abs() <= h + 0.06, "{kind} {half:?}: axis {axis} at {p}");
                        }
                    }
                }
            }
        }
    }

    /// Every corner of every door, drawer and handle, open or closed, lies within the
    /// sphere that culls them.
    #[test]
    fn moving_parts_stay_within_their_culling_sphere() {
        for kind in ["cabinet", "fridge", "drawer", "nightstand", "dresser"] {
            const SIZES: [f32; 4] = [0.15, 0.3, 0.6, 1.0];
            let halves = SIZES
                .iter()
                .flat_map(|&x| SIZES.iter().flat_map(move |&y| SIZES.map(|z| [x, y, z])));
            for (i, half) in halves.enumerate() {
                let yaw = i as f32 * 0.7;
                for open in [false, true] {
                    let (r, out) = moving_parts_of(kind, [1.0, 2.0, half[2]], half, yaw, open);
                    assert!(!out.is_empty(), "{kind}");
                    let reach = moving_parts_reach(&r);
                    for (_, inst) in &out.instances {
                        let m = &inst.rows;
                        for p in corners(m) {
                            let d = ((p[0] - r.centre[0]).powi(2)
                                + (p[1] - r.centre[1]).powi(2)
                                + (p[2] - r.centre[2]).powi(2))
                            .sqrt();
                            assert!(
                                d <= reach,
                                "{kind} open={open}: corner {d} m out, reach {reach}"
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn runs_cover_all_instances_grouped_by_mesh() {
        let scene = SceneView::demo();
        let mut list = static_instances(&scene).swap_remove(1).furniture;
        let mut runs = Vec::new();
        list.sort_into_runs(0, &mut runs);
        let total: u32 = runs.iter().map(|r| r.instance_count).sum();
        assert_eq!(total as usize, list.len());
        let mut meshes: Vec<Mesh> = runs.iter().map(|r| r.mesh).collect();
        meshes.dedup();
        assert_eq!(meshes.len(), runs.len(), "one run per mesh");
    }

    #[test]
    fn static_hash_ignores_open_state_and_objects() {
        let a = SceneView::demo();
        let mut b = a.clone();
        b.receptacles[1].is_open = !b.receptacles[1].is_open;
        b.objects[0].position[0] += 1.0;
        assert_eq!(static_hash(&a), static_hash(&b));
        b.receptacles[0].centre[0] += 0.1;
        assert_ne!(static_hash(&a), static_hash(&b));
    }

    #[test]
    fn every_category_and_kind_makes_instances() {
        let mut scene = SceneView::demo();
        for cat in [
            "basket",
            "bowl",
            "cup",
            "casserole",
            "cushion",
            "dumbbell",
            "jug",
            "towel",
            "hat",
            "plate",
            "shoe",
            "toy",
            "vase",
            "teapot",
            "unknown",
        ] {
            scene.objects[0].category = cat.to_string();
            let mut list = InstanceList::default();
            dynamic_instances(&scene, None, &|_, _| true, &mut list);
            assert!(list.instances.iter().any(|(_, i)| i.tag == 1), "{cat}");
        }
        for kind in [
            "table", "counter", "sofa", "tv_stand", "cabinet", "sink", "fridge", "drawer", "chair",
            "shelf", "bed", "mystery",
        ] {
            scene.receptacles[0].kind = kind.to_string();
            let cells = static_instances(&scene);
            let tagged = cells
                .iter()
                .flat_map(|c| c.furniture.instances.iter())
                .any(|(_, i)| i.tag == TAG_RECEPTACLE_BIT);
            assert!(tagged, "{kind}");
        }
    }
}
