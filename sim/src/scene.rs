//! Seeded procedural homes: rooms on a grid with doors, and receptacles with the names
//! a user would say. Geometry is z-up, right-handed, metres; yaw is about +z.

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// An axis-aligned room.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct Room {
    pub name: String,
    pub min_xy_m: [f32; 2],
    pub max_xy_m: [f32; 2],
    pub wall_height_m: f32,
}

/// A wall segment (box), with gaps left for doors.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct Wall {
    pub centre_m: [f32; 3],
    pub half_extents_m: [f32; 3],
}

/// Where a receptacle keeps objects.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq)]
#[serde(rename_all = "snake_case")]
pub enum Storage {
    /// On the top surface.
    Top,
    /// Inside a box with a front door (fridge, cabinet): occluded while closed.
    Behind,
    /// A drawer inside its parent body; slides out along the front normal when open.
    Drawer,
}

/// A piece of furniture objects can be on or in.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct Receptacle {
    pub id: u32,
    pub name: String,
    /// "table" "counter" "sofa" "tv_stand" "cabinet" "sink" "fridge" "drawer" "chair" "shelf"
    pub kind: String,
    pub room: usize,
    /// Box centre (closed pose for drawers).
    pub centre_m: [f32; 3],
    pub half_extents_m: [f32; 3],
    /// Yaw of the receptacle frame; its local +y is the front normal (into the room).
    pub yaw_rad: f32,
    pub rgb: [u8; 3],
    pub articulated: bool,
    pub is_open: bool,
    pub storage: Storage,
    /// World z of the support surface objects stand on.
    pub surface_z_m: f32,
    /// Usable half extents of the support surface in the local frame (x, y).
    pub surface_half_m: [f32; 2],
    /// Local-frame offset of the surface centre from the box centre (x, y).
    pub surface_offset_m: [f32; 2],
    /// The robot's base pose for working at this receptacle: x, y, yaw (facing it).
    pub nav_pose: [f32; 3],
    /// A drawer's parent (its counter).
    pub parent: Option<u32>,
    /// How far a drawer slides out when open, metres.
    pub slide_m: f32,
}

impl Receptacle {
    /// Local (x, y) in the receptacle frame to world (x, y).
    pub fn local_to_world_xy(&self, local: [f32; 2]) -> [f32; 2] {
        let (s, c) = self.yaw_rad.sin_cos();
        [
            self.centre_m[0] + c * local[0] - s * local[1],
            self.centre_m[1] + s * local[0] + c * local[1],
        ]
    }
    /// The front normal in world xy.
    pub fn front(&self) -> [f32; 2] {
        let (s, c) = self.yaw_rad.sin_cos();
        [-s, c]
    }
    /// Box centre now: an open drawer is pulled out along its front normal.
    pub fn current_centre_m(&self) -> [f32; 3] {
        let front = self.front();
        let slide = self.open_offset_m();
        [
            self.centre_m[0] + front[0] * slide,
            self.centre_m[1] + front[1] * slide,
            self.centre_m[2],
        ]
    }
    /// Current drawer slide offset (0 unless an open drawer).
    pub fn open_offset_m(&self) -> f32 {
        if self.storage == Storage::Drawer && self.is_open {
            self.slide_m
        } else {
            0.0
        }
    }
}

/// The static part of a home: rooms, walls, receptacles.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct Scene {
    pub scene_seed: u64,
    pub rooms: Vec<Room>,
    pub walls: Vec<Wall>,
    pub receptacles: Vec<Receptacle>,
}

impl Scene {
    pub fn receptacle(&self, name: &str) -> Option<&Receptacle> {
        self.receptacles.iter().find(|r| r.name == name)
    }
    pub fn receptacle_names(&self) -> Vec<String> {
        self.receptacles.iter().map(|r| r.name.clone()).collect()
    }
}

#[derive(Clone, Copy)]
struct Template {
    names: &'static [&'static str],
    kind: &'static str,
    size_m: [f32; 3],
    rgb: [u8; 3],
    storage: Storage,
    against_wall: bool,
    optional: bool,
}

const fn t(
    names: &'static [&'static str],
    kind: &'static str,
    size_m: [f32; 3],
    rgb: [u8; 3],
    storage: Storage,
    against_wall: bool,
    optional: bool,
) -> Template {
    Template {
        names,
        kind,
        size_m,
        rgb,
        storage,
        against_wall,
        optional,
    }
}

const WOOD: [u8; 3] = [150, 110, 70];
const DARK: [u8; 3] = [70, 50, 35];
const LIGHT: [u8; 3] = [205, 185, 150];
const STEEL: [u8; 3] = [190, 192, 195];
const FABRIC: [u8; 3] = [110, 120, 140];

fn room_templates(room: &str) -> Vec<Template> {
    use Storage::*;
    match room {
        "kitchen" => vec![
            t(
                &["kitchen counter"],
                "counter",
                [2.2, 0.6, 0.9],
                LIGHT,
                Top,
                true,
                false,
            ),
            t(&["sink"], "sink", [0.9, 0.6, 0.9], STEEL, Top, true, false),
            t(
                &["fridge"],
                "fridge",
                [0.8, 0.7, 1.8],
                STEEL,
                Behind,
                true,
                false,
            ),
            t(
                &["kitchen cabinet"],
                "cabinet",
                [0.9, 0.45, 0.9],
                WOOD,
                Behind,
                true,
                true,
            ),
            t(
                &["kitchen island"],
                "counter",
                [1.4, 0.8, 0.9],
                LIGHT,
                Top,
                false,
                true,
            ),
        ],
        "living room" => vec![
            t(
                &["sofa"],
                "sofa",
                [2.0, 0.9, 0.45],
                FABRIC,
                Top,
                true,
                false,
            ),
            t(
                &["tv stand"],
                "tv_stand",
                [1.5, 0.45, 0.5],
                DARK,
                Top,
                true,
                false,
            ),
            t(
                &["coffee table"],
                "table",
                [1.0, 0.6, 0.45],
                WOOD,
                Top,
                false,
                false,
            ),
            t(
                &["light table"],
                "table",
                [1.2, 0.5, 0.75],
                LIGHT,
                Top,
                true,
                true,
            ),
            t(
                &["armchair"],
                "chair",
                [0.8, 0.8, 0.45],
                FABRIC,
                Top,
                true,
                true,
            ),
            t(
                &["white shelf"],
                "shelf",
                [1.0, 0.35, 1.1],
                [235, 235, 235],
                Top,
                true,
                true,
            ),
        ],
        "dining room" => vec![
            t(
                &["dark table"],
                "table",
                [1.6, 0.9, 0.75],
                DARK,
                Top,
                false,
                false,
            ),
            t(&["chair"], "chair", [0.5, 0.5, 0.45], WOOD, Top, true, true),
            t(
                &["blue cabinet"],
                "cabinet",
                [1.0, 0.45, 0.9],
                [50, 80, 170],
                Behind,
                true,
                false,
            ),
        ],
        "bedroom" => vec![
            t(
                &["bedside table"],
                "table",
                [0.5, 0.45, 0.55],
                WOOD,
                Top,
                true,
                false,
            ),
            t(
                &["white cabinet"],
                "cabinet",
                [1.0, 0.5, 0.9],
                [235, 235, 235],
                Behind,
                true,
                false,
            ),
            t(
                &["bookshelf"],
                "shelf",
                [0.9, 0.35, 1.1],
                DARK,
                Top,
                true,
                true,
            ),
            t(
                &["bench"],
                "chair",
                [1.2, 0.45, 0.45],
                WOOD,
                Top,
                true,
                true,
            ),
        ],
        _ => vec![
            t(&["desk"], "table", [1.2, 0.6, 0.75], WOOD, Top, true, false),
            t(
                &["office chair"],
                "chair",
                [0.55, 0.55, 0.45],
                [40, 40, 45],
                Top,
                false,
                true,
            ),
            t(
                &["grey cabinet"],
                "cabinet",
                [0.6, 0.5, 0.9],
                [130, 130, 135],
                Behind,
                true,
                true,
            ),
        ],
    }
}

/// Errors building a scene.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SceneError {
    #[error(
        "scene {scene_seed}: could not fit receptacle {name:?} in the {room} after {tries} tries"
    )]
    NoSpace {
        scene_seed: u64,
        name: String,
        room: String,
        tries: usize,
    },
}

const WALL_THICKNESS_M: f32 = 0.1;
const WALL_HEIGHT_M: f32 = 2.6;
const DOOR_WIDTH_M: f32 = 1.0;
/// Door centre from the start of a shared wall.
const DOOR_OFFSET_M: f32 = 1.1;
/// Distance from a receptacle's front to the robot's base centre.
pub const NAV_STANDOFF_M: f32 = 0.65;

/// Generates the home for a scene seed (deterministic).
pub fn generate_scene(scene_seed: u64) -> Result<Scene, SceneError> {
    let mut rng = ChaCha8Rng::seed_from_u64(scene_seed ^ 0x5ce9_e5ee_d000_0001);
    let mut others = vec!["dining room", "bedroom", "office"];
    others.shuffle(&mut rng);
    let extra = rng.random_range(1..=3usize);
    let mut room_names = vec!["kitchen", "living room"];
    room_names.extend(others.into_iter().take(extra));
    room_names.shuffle(&mut rng);
    // Two columns; rows as needed.
    let rows = room_names.len().div_ceil(2);
    let col_w: Vec<f32> = (0..2).map(|_| rng.random_range(4.6..6.0)).collect();
    let row_h: Vec<f32> = (0..rows).map(|_| rng.random_range(4.6..5.6)).collect();
    let mut rooms = Vec::new();
    for (i, name) in room_names.iter().enumerate() {
        let (col, row) = (i % 2, i / 2);
        let x0: f32 = col_w[..col].iter().sum();
        let y0: f32 = row_h[..row].iter().sum();
        rooms.push(Room {
            name: name.to_string(),
            min_xy_m: [x0, y0],
            max_xy_m: [x0 + col_w[col], y0 + row_h[row]],
            wall_height_m: WALL_HEIGHT_M,
        });
    }
    let walls = build_walls(&rooms);
    let mut receptacles = Vec::new();
    for (room_index, room) in rooms.iter().enumerate() {
        place_room(
            scene_seed,
            &mut rng,
            room_index,
            room,
            &rooms,
            &mut receptacles,
        )?;
    }
    Ok(Scene {
        scene_seed,
        rooms,
        walls,
        receptacles,
    })
}

fn shares(a: f32, b: f32) -> bool {
    (a - b).abs() < 1e-3
}

/// Door intervals along each side of a room: (side, start, end) in wall coordinates.
/// Sides: 0 south (y=min), 1 north, 2 west (x=min), 3 east.
fn door_intervals(room: &Room, rooms: &[Room]) -> Vec<(usize, f32, f32)> {
    let mut out = Vec::new();
    for other in rooms {
        if other == room {
            continue;
        }
        let x_overlap = (
            room.min_xy_m[0].max(other.min_xy_m[0]),
            room.max_xy_m[0].min(other.max_xy_m[0]),
        );
        let y_overlap = (
            room.min_xy_m[1].max(other.min_xy_m[1]),
            room.max_xy_m[1].min(other.max_xy_m[1]),
        );
        let door = |lo: f32, origin: f32| {
            (
                lo - origin + DOOR_OFFSET_M - DOOR_WIDTH_M / 2.0,
                lo - origin + DOOR_OFFSET_M + DOOR_WIDTH_M / 2.0,
            )
        };
        if x_overlap.1 - x_overlap.0 > 2.0 {
            let (a, b) = door(x_overlap.0, room.min_xy_m[0]);
            if shares(room.min_xy_m[1], other.max_xy_m[1]) {
                out.push((0, a, b));
            }
            if shares(room.max_xy_m[1], other.min_xy_m[1]) {
                out.push((1, a, b));
            }
        }
        if y_overlap.1 - y_overlap.0 > 2.0 {
            let (a, b) = door(y_overlap.0, room.min_xy_m[1]);
            if shares(room.min_xy_m[0], other.max_xy_m[0]) {
                out.push((2, a, b));
            }
            if shares(room.max_xy_m[0], other.min_xy_m[0]) {
                out.push((3, a, b));
            }
        }
    }
    out
}

fn build_walls(rooms: &[Room]) -> Vec<Wall> {
    let mut walls = Vec::new();
    let h = WALL_HEIGHT_M / 2.0;
    for room in rooms {
        let doors = door_intervals(room, rooms);
        let w = room.max_xy_m[0] - room.min_xy_m[0];
        let d = room.max_xy_m[1] - room.min_xy_m[1];
        for side in 0..4 {
            let length = if side < 2 { w } else { d };
            // Split the side into segments around its doors.
            let mut cuts: Vec<(f32, f32)> = doors
                .iter()
                .filter(|(s, _, _)| *s == side)
                .map(|(_, a, b)| (*a, *b))
                .collect();
            cuts.sort_by(|a, b| a.0.total_cmp(&b.0));
            let mut start = 0.0;
            let mut segments = Vec::new();
            for (a, b) in cuts {
                segments.push((start, a));
                start = b;
            }
            segments.push((start, length));
            for (a, b) in segments {
                if b - a < 0.05 {
                    continue;
                }
                let mid = (a + b) / 2.0;
                let half_len = (b - a) / 2.0;
                let t2 = WALL_THICKNESS_M / 2.0;
                let (centre, half) = match side {
                    0 => (
                        [room.min_xy_m[0] + mid, room.min_xy_m[1], h],
                        [half_len, t2, h],
                    ),
                    1 => (
                        [room.min_xy_m[0] + mid, room.max_xy_m[1], h],
                        [half_len, t2, h],
                    ),
                    2 => (
                        [room.min_xy_m[0], room.min_xy_m[1] + mid, h],
                        [t2, half_len, h],
                    ),
                    _ => (
                        [room.max_xy_m[0], room.min_xy_m[1] + mid, h],
                        [t2, half_len, h],
                    ),
                };
                walls.push(Wall {
                    centre_m: centre,
                    half_extents_m: half,
                });
            }
        }
    }
    walls
}

fn place_room(
    scene_seed: u64,
    rng: &mut ChaCha8Rng,
    room_index: usize,
    room: &Room,
    rooms: &[Room],
    out: &mut Vec<Receptacle>,
) -> Result<(), SceneError> {
    let doors = door_intervals(room, rooms);
    let width = room.max_xy_m[0] - room.min_xy_m[0];
    let depth = room.max_xy_m[1] - room.min_xy_m[1];
    let corner_margin = 0.95;
    // Occupied intervals per side (wall coordinate).
    let mut occupied: [Vec<(f32, f32)>; 4] = Default::default();
    for (side, a, b) in &doors {
        occupied[*side].push((a - 0.2, b + 0.2));
    }
    for template in room_templates(&room.name) {
        if template.optional && rng.random_bool(0.4) {
            continue;
        }
        let name = template.names[rng.random_range(0..template.names.len())].to_string();
        let [sx, sy, sz] = template.size_m;
        let jitter = rng.random_range(0.9..1.1f32);
        let (sx, sy) = (sx * jitter, sy);
        let id = out.len() as u32;
        let (centre_xy, yaw) = if template.against_wall {
            let mut placed = None;
            for _ in 0..40 {
                let side = rng.random_range(0..4usize);
                let length = if side < 2 { width } else { depth };
                let lo = corner_margin + sx / 2.0;
                let hi = length - corner_margin - sx / 2.0;
                if hi <= lo {
                    continue;
                }
                let along = rng.random_range(lo..hi);
                let (a, b) = (along - sx / 2.0 - 0.1, along + sx / 2.0 + 0.1);
                if occupied[side].iter().any(|(x, y)| a < *y && *x < b) {
                    continue;
                }
                occupied[side].push((a, b));
                let inset = WALL_THICKNESS_M / 2.0 + sy / 2.0 + 0.02;
                // Local +y (front) points into the room.
                let (cx, cy, yaw) = match side {
                    0 => (room.min_xy_m[0] + along, room.min_xy_m[1] + inset, 0.0),
                    1 => (
                        room.min_xy_m[0] + along,
                        room.max_xy_m[1] - inset,
                        std::f32::consts::PI,
                    ),
                    2 => (
                        room.min_xy_m[0] + inset,
                        room.min_xy_m[1] + along,
                        -std::f32::consts::FRAC_PI_2,
                    ),
                    _ => (
                        room.max_xy_m[0] - inset,
                        room.min_xy_m[1] + along,
                        std::f32::consts::FRAC_PI_2,
                    ),
                };
                placed = Some(([cx, cy], yaw));
                break;
            }
            match placed {
                Some(p) => p,
                None if template.optional => continue,
                None => {
                    return Err(SceneError::NoSpace {
                        scene_seed,
                        name,
                        room: room.name.clone(),
                        tries: 40,
                    })
                }
            }
        } else {
            let cx = (room.min_xy_m[0] + room.max_xy_m[0]) / 2.0 + rng.random_range(-0.25..0.25);
            let cy = (room.min_xy_m[1] + room.max_xy_m[1]) / 2.0 + rng.random_range(-0.2..0.2);
            // Centre pieces face south: the robot works from their -y side.
            ([cx, cy], std::f32::consts::PI)
        };
        let articulated = template.storage == Storage::Behind;
        let (surface_z, surface_half, surface_offset) = match (template.kind, template.storage) {
            ("sofa", _) => (sz, [sx / 2.0 - 0.15, 0.2], [0.0, 0.15]),
            ("fridge", _) => (1.0, [sx / 2.0 - 0.12, sy / 2.0 - 0.15], [0.0, 0.0]),
            (_, Storage::Behind) => (0.12, [sx / 2.0 - 0.1, sy / 2.0 - 0.1], [0.0, 0.0]),
            _ => (sz, [sx / 2.0 - 0.08, sy / 2.0 - 0.08], [0.0, 0.0]),
        };
        let mut r = Receptacle {
            id,
            name: name.clone(),
            kind: template.kind.to_string(),
            room: room_index,
            centre_m: [centre_xy[0], centre_xy[1], sz / 2.0],
            half_extents_m: [sx / 2.0, sy / 2.0, sz / 2.0],
            yaw_rad: yaw,
            rgb: template.rgb,
            articulated,
            is_open: false,
            storage: template.storage,
            surface_z_m: surface_z,
            surface_half_m: surface_half,
            surface_offset_m: surface_offset,
            nav_pose: [0.0; 3],
            parent: None,
            slide_m: 0.0,
        };
        r.nav_pose = nav_pose_for(&r, 0.0, 0.0);
        out.push(r.clone());
        if template.kind == "counter" && name == "kitchen counter" {
            add_drawers(&r, out);
        }
    }
    Ok(())
}

/// Base pose in front of a receptacle, `lateral_m` along the viewer's left.
fn nav_pose_for(r: &Receptacle, lateral_m: f32, extra_standoff_m: f32) -> [f32; 3] {
    let front = r.front();
    let left = [front[1], -front[0]];
    let reach = r.half_extents_m[1] + NAV_STANDOFF_M + extra_standoff_m;
    let x = r.centre_m[0] + front[0] * reach + left[0] * lateral_m;
    let y = r.centre_m[1] + front[1] * reach + left[1] * lateral_m;
    // Facing the receptacle: along -front.
    [x, y, (-front[1]).atan2(-front[0])]
}

fn add_drawers(counter: &Receptacle, out: &mut Vec<Receptacle>) {
    let front = counter.front();
    let left = [front[1], -front[0]];
    for (label, side) in [("left", 1.0f32), ("right", -1.0f32)] {
        let lateral = side * (counter.half_extents_m[0] - 0.4);
        let depth_in = 0.27;
        let half = [0.26, 0.25, 0.08];
        let cx = counter.centre_m[0]
            + left[0] * lateral
            + front[0] * (counter.half_extents_m[1] - depth_in);
        let cy = counter.centre_m[1]
            + left[1] * lateral
            + front[1] * (counter.half_extents_m[1] - depth_in);
        let mut d = Receptacle {
            id: out.len() as u32,
            name: format!("{label} counter drawer"),
            kind: "drawer".to_string(),
            room: counter.room,
            centre_m: [cx, cy, 0.62],
            half_extents_m: half,
            yaw_rad: counter.yaw_rad,
            rgb: counter.rgb,
            articulated: true,
            is_open: false,
            storage: Storage::Drawer,
            surface_z_m: 0.56,
            surface_half_m: [half[0] - 0.05, half[1] - 0.05],
            surface_offset_m: [0.0, 0.0],
            nav_pose: [0.0; 3],
            parent: Some(counter.id),
            slide_m: 0.5,
        };
        // Stand back far enough to look into the pulled-out drawer.
        d.nav_pose = nav_pose_for(counter, lateral, d.slide_m);
        out.push(d);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scenes_are_deterministic_and_have_core_receptacles() {
        for seed in 0..40 {
            let a = generate_scene(seed).unwrap();
            let b = generate_scene(seed).unwrap();
            assert_eq!(a, b);
            for name in [
                "kitchen counter",
                "left counter drawer",
                "right counter drawer",
                "sofa",
                "tv stand",
                "fridge",
                "sink",
                "coffee table",
            ] {
                assert!(a.receptacle(name).is_some(), "scene {seed} lacks {name}");
            }
            let mut names = a.receptacle_names();
            names.sort();
            let n = names.len();
            names.dedup();
            assert_eq!(n, names.len(), "duplicate receptacle names in scene {seed}");
            assert!(a.rooms.len() >= 3);
        }
    }
}
