//! Turns a [`SceneView`] into GPU instances: each room, receptacle kind and object category
//! is a small composite of primitive meshes with its own transform and colour.
//!
//! Instances are split into a static part (rooms, furniture bodies: uploaded once per scene)
//! and a dynamic part (objects and the moving doors and drawers: rewritten every frame).

use bytemuck::{Pod, Zeroable};

use crate::math::{camera_axes, Affine};
use crate::meshes::Mesh;
use crate::scene::{ObjectView, ReceptacleView, RoomView, SceneView};

/// Tag value written to the id buffer for pixels not covered by an object or receptacle.
pub const TAG_NONE: u32 = 0;
/// Receptacle tags are `TAG_RECEPTACLE_BIT | receptacle index`; object tags `object index + 1`.
pub const TAG_RECEPTACLE_BIT: u32 = 0x8000_0000;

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

fn receptacle_body(r: &ReceptacleView, p: &mut Parts) {
    let (hx, hy, hz) = half_extents(r);
    let rgb = r.rgb;
    match r.kind.as_str() {
        "table" | "desk" | "coffee_table" | "dining_table" => {
            let top = if r.kind == "coffee_table" { 0.06 } else { 0.04 };
            p.cuboid([-hx, -hy, hz - top], [hx, hy, hz], rgb);
            let leg = 0.035_f32.min(hx * 0.3).min(hy * 0.3);
            let legs = shade(rgb, 0.75);
            for sx in [-1.0, 1.0] {
                for sy in [-1.0, 1.0] {
                    let cx = sx * (hx - leg * 1.5);
                    let cy = sy * (hy - leg * 1.5);
                    p.cuboid(
                        [cx - leg, cy - leg, -hz],
                        [cx + leg, cy + leg, hz - top],
                        legs,
                    );
                }
            }
            if r.kind == "desk" {
                p.cuboid(
                    [-hx + 0.05, hy * 0.3, -hz * 0.1],
                    [hx - 0.05, hy - 0.05, hz - top],
                    legs,
                );
            }
        }
        "chair" => {
            let seat_z = -hz + (2.0 * hz) * 0.5;
            p.cuboid([-hx, -hy, seat_z - 0.05], [hx, hy, seat_z], rgb);
            let legs = shade(rgb, 0.7);
            let leg = 0.02_f32.min(hx * 0.2);
            for sx in [-1.0, 1.0] {
                for sy in [-1.0, 1.0] {
                    let cx = sx * (hx - leg * 1.5);
                    let cy = sy * (hy - leg * 1.5);
                    p.cuboid(
                        [cx - leg, cy - leg, -hz],
                        [cx + leg, cy + leg, seat_z - 0.05],
                        legs,
                    );
                }
            }
            p.cuboid([-hx, -hy, seat_z], [-hx + 0.04, hy, hz], shade(rgb, 0.9));
        }
        "sofa" => {
            let height = 2.0 * hz;
            let base_top = -hz + 0.45 * height;
            let seat_top = -hz + 0.58 * height;
            let arm_top = -hz + 0.72 * height;
            let back_depth = (0.45 * hx).min(0.25);
            let arm = (0.12 * hy).clamp(0.08, 0.18);
            p.cuboid([-hx, -hy, -hz + 0.06], [hx, hy, base_top], rgb);
            p.cuboid(
                [-hx, -hy, -hz + 0.06],
                [-hx + back_depth, hy, hz],
                shade(rgb, 0.92),
            );
            for sy in [-1.0, 1.0] {
                let (y0, y1) = if sy < 0.0 {
                    (-hy, -hy + arm)
                } else {
                    (hy - arm, hy)
                };
                p.cuboid([-hx, y0, -hz + 0.06], [hx, y1, arm_top], shade(rgb, 0.88));
            }
            // Two or three seat cushions, a little lighter, with a visible gap.
            let inner = 2.0 * (hy - arm);
            let count = (inner / 0.7).round().clamp(1.0, 3.0) as usize;
            let width = inner / count as f32;
            for i in 0..count {
                let y0 = -hy + arm + i as f32 * width + 0.01;
                p.cuboid(
                    [-hx + back_depth, y0, base_top],
                    [hx, y0 + width - 0.02, seat_top],
                    shade(rgb, 1.18),
                );
            }
            for sx in [-1.0, 1.0] {
                for sy in [-1.0, 1.0] {
                    let cx = sx * (hx - 0.05);
                    let cy = sy * (hy - 0.05);
                    p.cuboid(
                        [cx - 0.025, cy - 0.025, -hz],
                        [cx + 0.025, cy + 0.025, -hz + 0.06],
                        DARK_TRIM,
                    );
                }
            }
        }
        "tv_stand" => {
            p.cuboid([-hx, -hy, -hz + 0.05], [hx, hy, hz], rgb);
            for sx in [-1.0, 1.0] {
                for sy in [-1.0, 1.0] {
                    let cx = sx * (hx - 0.04);
                    let cy = sy * (hy - 0.04);
                    p.cuboid(
                        [cx - 0.02, cy - 0.02, -hz],
                        [cx + 0.02, cy + 0.02, -hz + 0.05],
                        DARK_TRIM,
                    );
                }
            }
            let panel = shade(rgb, 1.35);
            p.cuboid(
                [hx, -hy + 0.03, -hz + 0.09],
                [hx + 0.01, -0.015, hz - 0.05],
                panel,
            );
            p.cuboid(
                [hx, 0.015, -hz + 0.09],
                [hx + 0.01, hy - 0.03, hz - 0.05],
                panel,
            );
            // The television at the back of the top.
            let screen_w = hy * 0.85;
            let screen_h = (screen_w * 1.1).min(0.6);
            p.cuboid(
                [-hx + 0.03, -0.05, hz],
                [-hx + 0.08, 0.05, hz + 0.08],
                DARK_TRIM,
            );
            p.cuboid(
                [-hx + 0.05, -screen_w, hz + 0.08],
                [-hx + 0.09, screen_w, hz + 0.08 + screen_h],
                [22, 22, 26],
            );
            p.cuboid(
                [-hx + 0.09, -screen_w + 0.02, hz + 0.1],
                [-hx + 0.092, screen_w - 0.02, hz + 0.06 + screen_h],
                [34, 44, 66],
            );
        }
        "cabinet" | "fridge" => hollow_box_body(r, p, hx, hy, hz),
        "drawer" | "nightstand" | "dresser" => {
            // Carcass set back by the front thickness, drawer fronts are dynamic or static.
            p.cuboid([-hx, -hy, -hz + 0.04], [hx - 0.02, hy, hz], rgb);
            p.cuboid(
                [-hx + 0.02, -hy + 0.02, -hz],
                [hx - 0.04, hy - 0.02, -hz + 0.04],
                DARK_TRIM,
            );
            if !r.articulated {
                drawer_fronts(r, p, hx, hy, hz, false);
            }
        }
        "counter" | "sink" => {
            let top = 0.04;
            p.cuboid([-hx, -hy, -hz + 0.1], [hx - 0.03, hy, hz - top], rgb);
            p.cuboid([-hx, -hy, -hz], [hx - 0.08, hy, -hz + 0.1], DARK_TRIM);
            let stone = if r.kind == "sink" {
                [190, 190, 194]
            } else {
                [206, 200, 188]
            };
            p.cuboid([-hx, -hy, hz - top], [hx, hy, hz], stone);
            let doors = ((2.0 * hy) / 0.6).round().max(1.0) as usize;
            let door_w = 2.0 * hy / doors as f32;
            let door_rgb = shade(rgb, 1.12);
            for i in 0..doors {
                let y0 = -hy + i as f32 * door_w + 0.012;
                let y1 = y0 + door_w - 0.024;
                p.cuboid(
                    [hx - 0.03, y0, -hz + 0.12],
                    [hx - 0.01, y1, hz - top - 0.02],
                    door_rgb,
                );
                let knob_y = if i % 2 == 0 { y1 - 0.05 } else { y0 + 0.05 };
                p.cuboid(
                    [hx - 0.01, knob_y - 0.01, hz - top - 0.2],
                    [hx + 0.01, knob_y + 0.01, hz - top - 0.08],
                    METAL,
                );
            }
            if r.kind == "sink" {
                let bx = (hx * 0.55).min(0.25);
                let by = (hy * 0.6).min(0.35);
                p.cuboid([-bx * 0.6, -by, hz], [bx, by, hz + 0.005], [120, 124, 130]);
                p.cuboid(
                    [-bx * 0.6 + 0.03, -by + 0.03, hz + 0.005],
                    [bx - 0.03, by - 0.03, hz + 0.007],
                    [86, 90, 96],
                );
                let fx = -hx + 0.08;
                p.upright(Mesh::Cylinder, [fx, 0.0], hz, hz + 0.28, 0.018, METAL);
                p.add(
                    Mesh::Cylinder,
                    Affine::translation([fx + 0.09, 0.0, hz + 0.28])
                        .then(&Affine::rotation_y(std::f32::consts::FRAC_PI_2))
                        .then(&Affine::scale([0.015, 0.015, 0.1])),
                    METAL,
                );
            }
        }
        "shelf" | "bookshelf" => {
            let t = 0.025;
            let wood = rgb;
            p.cuboid([-hx, -hy, -hz], [-hx + t, hy, hz], shade(wood, 0.8));
            p.cuboid([-hx, -hy, -hz], [hx, -hy + t, hz], wood);
            p.cuboid([-hx, hy - t, -hz], [hx, hy, hz], wood);
            let boards = ((2.0 * hz) / 0.4).round().clamp(2.0, 6.0) as usize;
            for i in 0..=boards {
                let z = -hz + i as f32 * (2.0 * hz - t) / boards as f32;
                p.cuboid([-hx, -hy, z], [hx, hy, z + t], shade(wood, 1.08));
            }
        }
        "bed" => {
            let height = 2.0 * hz;
            let frame_top = -hz + 0.45 * height;
            p.cuboid([-hx, -hy, -hz], [hx, hy, frame_top], rgb);
            p.cuboid(
                [-hx + 0.03, -hy + 0.03, frame_top],
                [hx - 0.03, hy - 0.03, hz],
                [235, 232, 224],
            );
            p.cuboid([-hx - 0.05, -hy, -hz], [-hx, hy, hz + 0.5], shade(rgb, 0.8));
            p.cuboid(
                [-hx + 0.1, -hy * 0.8, hz],
                [-hx + 0.4, hy * 0.8, hz + 0.1],
                [245, 245, 245],
            );
            p.cuboid(
                [-hx * 0.1, -hy - 0.01, hz - 0.12],
                [hx + 0.01, hy + 0.01, hz + 0.02],
                shade(rgb, 1.4),
            );
        }
        _ => p.cuboid([-hx, -hy, -hz], [hx, hy, hz], rgb),
    }
    if matches!(r.kind.as_str(), "cabinet" | "fridge") && !r.articulated {
        doors(r, p, hx, hy, hz, false);
    }
}

/// Cabinets and fridges: an open-fronted carcass with a darker interior and shelves, so that an
/// open door reveals something.
fn hollow_box_body(r: &ReceptacleView, p: &mut Parts, hx: f32, hy: f32, hz: f32) {
    let t = 0.03;
    let front = hx - 0.025;
    let shell = r.rgb;
    let inside = if r.kind == "fridge" {
        [205, 215, 222]
    } else {
        INTERIOR
    };
    let base = if r.kind == "fridge" {
        -hz + 0.05
    } else {
        -hz + 0.08
    };
    p.cuboid([-hx, -hy, base], [-hx + t, hy, hz], shell);
    p.cuboid([-hx, -hy, base], [front, -hy + t, hz], shell);
    p.cuboid([-hx, hy - t, base], [front, hy, hz], shell);
    p.cuboid([-hx, -hy, hz - t], [front, hy, hz], shell);
    p.cuboid([-hx, -hy, base], [front, hy, base + t], shell);
    p.cuboid(
        [-hx + t, -hy + t, base + t],
        [-hx + t + 0.002, hy - t, hz - t],
        inside,
    );
    p.cuboid(
        [-hx + t, -hy + t, -hz],
        [front - 0.04, hy - t, base],
        DARK_TRIM,
    );
    let shelves = if r.kind == "fridge" { 3 } else { 1 };
    for i in 1..=shelves {
        let z = base + i as f32 * (hz - base) * 2.0 / (shelves as f32 + 1.0) - (hz - base) * 0.0;
        let z = z.min(hz - 0.1);
        p.cuboid(
            [-hx + t, -hy + t, z],
            [front - 0.03, hy - t, z + 0.015],
            inside,
        );
    }
}

/// Height (in the receptacle frame) between a fridge's lower door and its freezer door: 68%
/// of the way from the doors' base to the top. The doors and the seam strip both use it.
fn fridge_split(base: f32, hz: f32) -> f32 {
    base + (hz - base) * 0.68
}

/// Door leaves for cabinets (two, hinged at the outer edges) and fridges (freezer + main door,
/// hinged on the right). Open doors swing out by about 100 degrees.
fn doors(r: &ReceptacleView, p: &mut Parts, hx: f32, hy: f32, hz: f32, open: bool) {
    let thickness = 0.025;
    let angle = if open { 1.75 } else { 0.0 };
    let fridge = r.kind == "fridge";
    let base = if fridge { -hz + 0.05 } else { -hz + 0.08 };
    let door_rgb = if fridge {
        shade(r.rgb, 0.97)
    } else {
        shade(r.rgb, 1.1)
    };
    // (hinge y, door width sign towards the free edge, z0, z1)
    let leaves: Vec<(f32, f32, f32, f32)> = if fridge {
        let split = fridge_split(base, hz);
        vec![(hy, -1.0, base, split - 0.01), (hy, -1.0, split + 0.01, hz)]
    } else {
        vec![(-hy, 1.0, base, hz), (hy, -1.0, base, hz)]
    };
    let width_each = if fridge { 2.0 * hy } else { hy };
    for (hinge_y, towards, z0, z1) in leaves {
        // Door in hinge frame: spans local y from 0 to towards·width, x from -thickness to 0.
        let swing = if towards > 0.0 { -angle } else { angle };
        let hinge = Affine::translation([hx, hinge_y, 0.0]).then(&Affine::rotation_z(swing));
        let w = width_each - 0.006;
        let (ya, yb) = if towards > 0.0 {
            (0.003, w)
        } else {
            (-w, -0.003)
        };
        let leaf_min = [-thickness, ya, z0 + 0.005];
        let leaf_max = [0.0, yb, z1 - 0.005];
        let centre = [
            (leaf_min[0] + leaf_max[0]) * 0.5,
            (leaf_min[1] + leaf_max[1]) * 0.5,
            (leaf_min[2] + leaf_max[2]) * 0.5,
        ];
        let half = [
            (leaf_max[0] - leaf_min[0]) * 0.5,
            (leaf_max[1] - leaf_min[1]) * 0.5,
            (leaf_max[2] - leaf_min[2]) * 0.5,
        ];
        p.add(
            Mesh::Cube,
            hinge
                .then(&Affine::translation(centre))
                .then(&Affine::scale(half)),
            door_rgb,
        );
        // Handle near the free edge, on the outside face.
        let handle_y = towards * (w - 0.06);
        let (hz0, hz1) = if fridge {
            (z0 + (z1 - z0) * 0.3, z0 + (z1 - z0) * 0.7)
        } else {
            (z1 - 0.25_f32.min((z1 - z0) * 0.4), z1 - 0.08)
        };
        let handle_rgb = if fridge { [110, 112, 118] } else { METAL };
        p.add(
            Mesh::Cube,
            hinge
                .then(&Affine::translation([0.02, handle_y, (hz0 + hz1) * 0.5]))
                .then(&Affine::scale([0.012, 0.012, (hz1 - hz0) * 0.5])),
            handle_rgb,
        );
    }
    if !open {
        // A dark strip just behind the seam between closed leaves: the seam still shows, the
        // contents do not (sim's visibility treats a closed cabinet as solid).
        let (strip_min, strip_max) = if fridge {
            let split = fridge_split(base, hz);
            (
                [hx - 0.03, -hy, split - 0.02],
                [hx - 0.025, hy, split + 0.02],
            )
        } else {
            ([hx - 0.03, -0.015, base], [hx - 0.025, 0.015, hz])
        };
        p.cuboid(strip_min, strip_max, DARK_TRIM);
    }
}

/// Chest-of-drawers fronts; when open the top drawer slides out as a box.
fn drawer_fronts(r: &ReceptacleView, p: &mut Parts, hx: f32, hy: f32, hz: f32, open: bool) {
    let count = ((2.0 * hz) / 0.25).round().clamp(1.0, 5.0) as usize;
    let z0 = -hz + 0.05;
    let pitch = (hz - z0) / count as f32;
    let front_rgb = shade(r.rgb, 1.12);
    for i in 0..count {
        let top = hz - i as f32 * pitch - 0.006;
        let bottom = top - pitch + 0.012;
        let out = if open && i == 0 {
            (2.0 * hx) * 0.7
        } else {
            0.0
        };
        let x = hx + out;
        p.cuboid(
            [x - 0.025, -hy + 0.01, bottom],
            [x, hy - 0.01, top],
            front_rgb,
        );
        p.cuboid(
            [x, -0.06, (top + bottom) * 0.5 - 0.012],
            [x + 0.02, 0.06, (top + bottom) * 0.5 + 0.012],
            METAL,
        );
        if out > 0.0 {
            // The pulled-out drawer: sides, bottom and back, and the dark slot it came out of.
            let depth = 2.0 * hx - 0.06;
            let x_back = x - 0.025 - depth;
            let (y0, y1) = (-hy + 0.04, hy - 0.04);
            p.cuboid(
                [x_back, y0, bottom],
                [x - 0.025, y0 + 0.015, top - 0.02],
                shade(r.rgb, 0.95),
            );
            p.cuboid(
                [x_back, y1 - 0.015, bottom],
                [x - 0.025, y1, top - 0.02],
                shade(r.rgb, 0.95),
            );
            p.cuboid(
                [x_back, y0, bottom],
                [x - 0.025, y1, bottom + 0.012],
                shade(r.rgb, 0.8),
            );
            p.cuboid(
                [x_back, y0, bottom],
                [x_back + 0.015, y1, top - 0.02],
                shade(r.rgb, 0.95),
            );
            p.cuboid(
                [hx - 0.02, -hy + 0.01, bottom],
                [hx - 0.015, hy - 0.01, top],
                DARK_TRIM,
            );
        }
    }
}

fn receptacle_moving_parts(r: &ReceptacleView, p: &mut Parts) {
    if !r.articulated {
        return;
    }
    let (hx, hy, hz) = half_extents(r);
    match r.kind.as_str() {
        "cabinet" | "fridge" => doors(r, p, hx, hy, hz, r.is_open),
        "drawer" | "nightstand" | "dresser" => drawer_fronts(r, p, hx, hy, hz, r.is_open),
        _ => {}
    }
}

fn object_parts(scene: &SceneView, o: &ObjectView, index: usize, out: &mut InstanceList) {
    let scale = if o.scale.is_finite() && o.scale > 0.0 {
        o.scale
    } else {
        1.0
    };
    let world_from_object = if o.held {
        // In the gripper: ahead of and below the eye, turned with the camera.
        let cam = &scene.camera;
        let (forward, _, up) = camera_axes(cam.yaw, cam.pitch);
        let at = [
            cam.eye[0] + 0.55 * forward[0] - 0.32 * up[0],
            cam.eye[1] + 0.55 * forward[1] - 0.32 * up[1],
            cam.eye[2] + 0.55 * forward[2] - 0.32 * up[2],
        ];
        Affine::trs(at, cam.yaw + o.yaw, [scale; 3])
    } else {
        Affine::trs(o.position, o.yaw, [scale; 3])
    };
    let mut p = Parts {
        out,
        world_from_local: world_from_object,
        tag: index as u32 + 1,
    };
    let c = o.rgb;
    let dark = shade(c, 0.72);
    let light = shade(c, 1.15);
    let upright_ring = Affine::rotation_x(std::f32::consts::FRAC_PI_2);
    match o.category.as_str() {
        "cup" | "mug" => {
            p.add(
                Mesh::Frustum,
                Affine::translation([0.0, 0.0, 0.05])
                    .then(&Affine::rotation_x(std::f32::consts::PI))
                    .then(&Affine::scale([0.045, 0.045, 0.05])),
                c,
            );
            p.add(
                Mesh::Torus,
                Affine::translation([0.045, 0.0, 0.055])
                    .then(&upright_ring)
                    .then(&Affine::scale([0.027, 0.027, 0.08])),
                dark,
            );
        }
        "bowl" => {
            p.upright(Mesh::Cylinder, [0.0, 0.0], 0.0, 0.012, 0.04, dark);
            p.add(
                Mesh::Bowl,
                Affine::translation([0.0, 0.0, 0.07]).then(&Affine::scale([0.09, 0.09, 0.065])),
                c,
            );
        }
        "plate" => {
            p.upright(Mesh::Cylinder, [0.0, 0.0], 0.0, 0.014, 0.12, c);
            p.add(
                Mesh::Torus,
                Affine::translation([0.0, 0.0, 0.014]).then(&Affine::scale([0.11, 0.11, 0.05])),
                dark,
            );
        }
        "casserole" | "pot" => {
            p.upright(Mesh::Cylinder, [0.0, 0.0], 0.0, 0.1, 0.12, c);
            p.upright(Mesh::Cylinder, [0.0, 0.0], 0.1, 0.115, 0.125, dark);
            p.ellipsoid([0.0, 0.0, 0.125], [0.02, 0.02, 0.018], dark);
            for sy in [-1.0, 1.0] {
                p.cuboid([-0.025, sy * 0.12, 0.075], [0.025, sy * 0.15, 0.09], dark);
            }
        }
        "cushion" | "pillow" => {
            p.ellipsoid([0.0, 0.0, 0.07], [0.2, 0.2, 0.07], c);
            p.cuboid([-0.15, -0.15, 0.02], [0.15, 0.15, 0.115], light);
        }
        "dumbbell" => {
            let along_y = Affine::rotation_x(std::f32::consts::FRAC_PI_2);
            p.add(
                Mesh::Cylinder,
                Affine::translation([0.0, 0.0, 0.055])
                    .then(&along_y)
                    .then(&Affine::scale([0.014, 0.014, 0.13])),
                METAL,
            );
            for sy in [-1.0, 1.0] {
                p.add(
                    Mesh::Cylinder,
                    Affine::translation([0.0, sy * 0.1, 0.055])
                        .then(&along_y)
                        .then(&Affine::scale([0.055, 0.055, 0.03])),
                    c,
                );
            }
        }
        "jug" | "pitcher" => {
            p.upright(Mesh::Frustum, [0.0, 0.0], 0.0, 0.2, 0.07, c);
            p.upright(Mesh::Cylinder, [0.0, 0.0], 0.2, 0.23, 0.04, c);
            p.add(
                Mesh::Frustum,
                Affine::translation([0.045, 0.0, 0.215])
                    .then(&Affine::rotation_y(1.2))
                    .then(&Affine::scale([0.02, 0.02, 0.03])),
                c,
            );
            p.add(
                Mesh::Torus,
                Affine::translation([-0.06, 0.0, 0.13])
                    .then(&upright_ring)
                    .then(&Affine::scale([0.04, 0.055, 0.1])),
                dark,
            );
        }
        "towel" => {
            p.cuboid([-0.13, -0.09, 0.0], [0.13, 0.09, 0.022], c);
            p.cuboid([-0.13, -0.09, 0.022], [0.08, 0.09, 0.04], light);
            p.cuboid([-0.135, -0.09, 0.0], [-0.13, 0.09, 0.04], dark);
        }
        "hat" | "cap" => {
            p.upright(Mesh::Cylinder, [0.0, 0.0], 0.0, 0.008, 0.16, c);
            p.add(
                Mesh::Bowl,
                Affine::translation([0.0, 0.0, 0.008])
                    .then(&Affine::rotation_x(std::f32::consts::PI))
                    .then(&Affine::scale([0.09, 0.09, 0.1])),
                c,
            );
            p.upright(Mesh::Cylinder, [0.0, 0.0], 0.008, 0.03, 0.092, dark);
        }
        "shoe" => {
            let sole = if c.iter().map(|&v| v as u32).sum::<u32>() < 200 {
                [225, 225, 225]
            } else {
                DARK_TRIM
            };
            p.cuboid([-0.14, -0.045, 0.0], [0.14, 0.045, 0.018], sole);
            p.cuboid([-0.02, -0.042, 0.018], [0.12, 0.042, 0.055], c);
            p.ellipsoid([0.11, 0.0, 0.035], [0.035, 0.042, 0.025], c);
            p.cuboid([-0.14, -0.044, 0.018], [-0.02, 0.044, 0.1], c);
            p.cuboid([-0.13, -0.03, 0.07], [-0.03, 0.03, 0.101], dark);
        }
        "toy" | "teddy" => {
            p.ellipsoid([0.0, 0.0, 0.065], [0.055, 0.06, 0.065], c);
            p.ellipsoid([0.0, 0.0, 0.16], [0.045, 0.045, 0.045], c);
            for sy in [-1.0, 1.0] {
                p.ellipsoid([0.0, sy * 0.035, 0.2], [0.016, 0.016, 0.016], dark);
                p.ellipsoid([0.035, sy * 0.05, 0.02], [0.03, 0.022, 0.02], dark);
                p.ellipsoid([0.01, sy * 0.06, 0.09], [0.018, 0.03, 0.018], dark);
            }
            p.ellipsoid([0.04, 0.0, 0.155], [0.014, 0.018, 0.013], light);
        }
        "vase" => {
            p.ellipsoid([0.0, 0.0, 0.095], [0.075, 0.075, 0.095], c);
            p.add(
                Mesh::Frustum,
                Affine::translation([0.0, 0.0, 0.22])
                    .then(&Affine::rotation_x(std::f32::consts::PI))
                    .then(&Affine::scale([0.05, 0.05, 0.06])),
                c,
            );
            p.add(
                Mesh::Torus,
                Affine::translation([0.0, 0.0, 0.28]).then(&Affine::scale([0.05, 0.05, 0.08])),
                dark,
            );
        }
        "teapot" | "kettle" => {
            p.ellipsoid([0.0, 0.0, 0.075], [0.095, 0.095, 0.075], c);
            p.upright(Mesh::Cylinder, [0.0, 0.0], 0.14, 0.155, 0.05, dark);
            p.ellipsoid([0.0, 0.0, 0.165], [0.016, 0.016, 0.016], dark);
            p.add(
                Mesh::Frustum,
                Affine::translation([0.11, 0.0, 0.1])
                    .then(&Affine::rotation_y(0.8))
                    .then(&Affine::scale([0.022, 0.022, 0.05])),
                c,
            );
            p.add(
                Mesh::Torus,
                Affine::translation([-0.1, 0.0, 0.085])
                    .then(&upright_ring)
                    .then(&Affine::scale([0.045, 0.05, 0.1])),
                dark,
            );
        }
        "basket" => {
            let (hx, hy, h, t) = (0.16, 0.12, 0.13, 0.012);
            p.cuboid([-hx, -hy, 0.0], [hx, hy, t], dark);
            p.cuboid([-hx, -hy, 0.0], [hx, -hy + t, h], c);
            p.cuboid([-hx, hy - t, 0.0], [hx, hy, h], c);
            p.cuboid([-hx, -hy, 0.0], [-hx + t, hy, h], c);
            p.cuboid([hx - t, -hy, 0.0], [hx, hy, h], c);
            p.add(
                Mesh::Torus,
                Affine::translation([0.0, 0.0, h])
                    .then(&upright_ring)
                    .then(&Affine::scale([0.14, 0.12, 0.04])),
                dark,
            );
        }
        _ => p.cuboid([-0.05, -0.05, 0.0], [0.05, 0.05, 0.1], c),
    }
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
