//! rapier3d at the two places it is needed: settling objects once at build, and the
//! furniture/wall occluders that visibility ray casts run against.

use rapier3d::prelude::*;

use crate::scene::{Scene, Storage};

/// An object to drop onto a receptacle surface.
#[derive(Clone, Copy, Debug)]
pub struct Drop {
    pub receptacle: usize,
    pub world_xy_m: [f32; 2],
    pub yaw_rad: f32,
    pub half_extents_m: [f32; 3],
}

fn yaw_of(q: &Rotation) -> f32 {
    (2.0 * (q.w * q.z + q.x * q.y)).atan2(1.0 - 2.0 * (q.y * q.y + q.z * q.z))
}

/// `settle`, memoised: an episode replayed (training cycles through its dataset) reuses
/// its settled poses. The key is every input bit, so a hit is exactly what settling gives.
pub fn settle_cached(scene: &Scene, drops: &[Drop], steps: u32) -> Vec<([f32; 3], f32)> {
    use std::collections::HashMap;
    use std::hash::{Hash, Hasher};
    type Cache = std::sync::Mutex<HashMap<Vec<u32>, Vec<([f32; 3], f32)>>>;
    static CACHE: std::sync::OnceLock<Cache> = std::sync::OnceLock::new();
    const MAX_ENTRIES: usize = 16_384;
    let mut key: Vec<u32> = Vec::with_capacity(2 + drops.len() * 7);
    let mut h = std::collections::hash_map::DefaultHasher::new();
    scene.scene_seed.hash(&mut h);
    key.push(h.finish() as u32);
    key.push(steps);
    for d in drops {
        key.push(d.receptacle as u32);
        key.extend(d.world_xy_m.iter().map(|v| v.to_bits()));
        key.push(d.yaw_rad.to_bits());
        key.extend(d.half_extents_m.iter().map(|v| v.to_bits()));
    }
    let cache = CACHE.get_or_init(Default::default);
    if let Some(hit) = cache.lock().ok().and_then(|c| c.get(&key).cloned()) {
        return hit;
    }
    let settled = settle(scene, drops, steps);
    if let Ok(mut c) = cache.lock() {
        if c.len() >= MAX_ENTRIES {
            c.clear();
        }
        c.insert(key, settled.clone());
    }
    settled
}

/// Settles the objects with gravity on flat support slabs (receptacles closed) and
/// returns each object's resting centre and yaw.
pub fn settle(scene: &Scene, drops: &[Drop], steps: u32) -> Vec<([f32; 3], f32)> {
    let mut world = PhysicsWorld::new();
    world.gravity = Vector::new(0.0, 0.0, -9.81);
    let mut used: Vec<usize> = drops.iter().map(|d| d.receptacle).collect();
    used.sort_unstable();
    used.dedup();
    for &ri in &used {
        let r = &scene.receptacles[ri];
        let slab_half_z = 0.02;
        let centre_xy = r.local_to_world_xy(r.surface_offset_m);
        let collider = ColliderBuilder::cuboid(
            r.surface_half_m[0] + 0.05,
            r.surface_half_m[1] + 0.05,
            slab_half_z,
        )
        .translation(Vector::new(
            centre_xy[0],
            centre_xy[1],
            r.surface_z_m - slab_half_z,
        ))
        .rotation(Vector::new(0.0, 0.0, r.yaw_rad))
        .friction(0.9);
        world.insert_collider(collider, None);
    }
    let mut handles = Vec::with_capacity(drops.len());
    for d in drops {
        let r = &scene.receptacles[d.receptacle];
        let [hx, hy, hz] = d.half_extents_m;
        let body = RigidBodyBuilder::dynamic()
            .translation(Vector::new(
                d.world_xy_m[0],
                d.world_xy_m[1],
                r.surface_z_m + hz + 0.004,
            ))
            .rotation(Vector::new(0.0, 0.0, d.yaw_rad));
        let (handle, _) = world.insert(
            body,
            ColliderBuilder::cuboid(hx, hy, hz)
                .friction(0.9)
                .density(400.0),
        );
        handles.push(handle);
    }
    for _ in 0..steps {
        world.step();
    }
    handles
        .iter()
        .zip(drops)
        .map(|(h, d)| {
            let body = &world.bodies[*h];
            let t = body.translation();
            let pos = [t.x, t.y, t.z];
            // A non-finite or fallen result falls back to the drop pose on the surface.
            let r = &scene.receptacles[d.receptacle];
            if pos.iter().all(|v| v.is_finite())
                && (t.z - (r.surface_z_m + d.half_extents_m[2])).abs() < 0.05
            {
                (pos, yaw_of(body.rotation()))
            } else {
                (
                    [
                        d.world_xy_m[0],
                        d.world_xy_m[1],
                        r.surface_z_m + d.half_extents_m[2],
                    ],
                    d.yaw_rad,
                )
            }
        })
        .collect()
}

/// What a furniture collider belongs to (stored in `user_data`).
const TAG_WALL: u128 = u128::MAX;

/// Static occluders: walls and receptacle bodies; the door panel of a "behind the door"
/// receptacle is a separate collider, ignored while that receptacle is open.
pub struct Occluders {
    world: PhysicsWorld,
}

impl std::fmt::Debug for Occluders {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Occluders")
            .field("colliders", &self.world.colliders.len())
            .finish()
    }
}

/// Door tags are receptacle index + 1 with the top bit set; bodies are receptacle index + 1.
const DOOR_BIT: u128 = 1 << 100;

impl Occluders {
    pub fn build(scene: &Scene) -> Occluders {
        let mut world = PhysicsWorld::new();
        for w in &scene.walls {
            let [hx, hy, hz] = w.half_extents_m;
            let c = ColliderBuilder::cuboid(hx, hy, hz)
                .translation(Vector::new(w.centre_m[0], w.centre_m[1], w.centre_m[2]))
                .user_data(TAG_WALL);
            world.insert_collider(c, None);
        }
        for (i, r) in scene.receptacles.iter().enumerate() {
            let tag = i as u128 + 1;
            let [hx, hy, hz] = r.half_extents_m;
            let [cx, cy, cz] = r.centre_m;
            let rot = Vector::new(0.0, 0.0, r.yaw_rad);
            let mut panel = |local: [f32; 3], half: [f32; 3], tag: u128| {
                let xy = r.local_to_world_xy([local[0], local[1]]);
                let c = ColliderBuilder::cuboid(half[0], half[1], half[2])
                    .translation(Vector::new(xy[0], xy[1], cz + local[2]))
                    .rotation(rot)
                    .user_data(tag);
                world.insert_collider(c, None);
            };
            match r.storage {
                // Drawers have no body of their own: closed, their contents are inside the
                // parent counter's box; open, they are out in front of it.
                Storage::Drawer => {}
                Storage::Top if r.kind == "sofa" => {
                    panel([0.0, 0.0, 0.0], [hx, hy, hz], tag);
                    panel([0.0, -hy + 0.1, hz + 0.2], [hx, 0.1, 0.2], tag);
                }
                Storage::Top => panel([0.0, 0.0, 0.0], [hx, hy, hz], tag),
                Storage::Behind => {
                    let t = 0.02;
                    panel([0.0, -hy + t, 0.0], [hx, t, hz], tag);
                    panel([-hx + t, 0.0, 0.0], [t, hy, hz], tag);
                    panel([hx - t, 0.0, 0.0], [t, hy, hz], tag);
                    panel([0.0, 0.0, hz - t], [hx, hy, t], tag);
                    panel([0.0, 0.0, -hz + t], [hx, hy, t], tag);
                    let _ = cx + cy;
                    // The interior shelf the contents stand on.
                    panel([0.0, 0.0, r.surface_z_m - cz - t], [hx, hy, t], tag);
                    panel([0.0, hy - t, 0.0], [hx, t, hz], tag | DOOR_BIT);
                }
            }
        }
        // Queries see nothing before the broad phase is updated once.
        world.detect_collisions(&(), &());
        Occluders { world }
    }

    /// True if nothing blocks the segment from `eye` to `point` (open doors ignored).
    pub fn clear_line(&self, eye: [f32; 3], point: [f32; 3], open: &[bool]) -> bool {
        let d = [point[0] - eye[0], point[1] - eye[1], point[2] - eye[2]];
        let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        if len < 1e-4 {
            return true;
        }
        let dir = Vector::new(d[0] / len, d[1] / len, d[2] / len);
        let ray = Ray::new(Vector::new(eye[0], eye[1], eye[2]), dir);
        let predicate = |_h: ColliderHandle, c: &Collider| {
            let tag = c.user_data;
            if tag != TAG_WALL && tag & DOOR_BIT != 0 {
                let index = (tag & !DOOR_BIT) as usize - 1;
                return !open.get(index).copied().unwrap_or(false);
            }
            true
        };
        let filter = QueryFilter::default().predicate(&predicate);
        // Stop just short of the point: the support surface under it must not count.
        self.world
            .cast_ray(&ray, len - 0.005, true, filter)
            .is_none()
    }
}
