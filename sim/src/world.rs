//! The public geometry of one episode's world, for renderers (z-up, metres, yaw about +z).

use serde::{Deserialize, Serialize};

use crate::catalog::Size;
use crate::scene::{Receptacle, Room, Wall};

/// One object instance.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct WorldObject {
    pub id: u32,
    /// What the agent calls it: "red cup", or "small red cup" when a same-coloured
    /// instance of another size exists.
    pub name: String,
    pub category: String,
    pub colour: String,
    pub rgb: [u8; 3],
    pub size: Size,
    pub scale: f32,
    /// Centre of the object's box.
    pub position_m: [f32; 3],
    pub half_extents_m: [f32; 3],
    pub yaw_rad: f32,
    pub held: bool,
    /// Receptacle index it is on or in (the last one while held).
    pub receptacle: usize,
    /// Resting place in the receptacle's local frame: x, y, height of centre above surface.
    pub local_m: [f32; 3],
}

/// The robot's camera.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    pub eye_m: [f32; 3],
    pub yaw_rad: f32,
    /// Negative looks down.
    pub pitch_rad: f32,
}

impl Camera {
    pub fn forward(&self) -> [f32; 3] {
        let (sp, cp) = self.pitch_rad.sin_cos();
        let (sy, cy) = self.yaw_rad.sin_cos();
        [cp * cy, cp * sy, sp]
    }
}

/// Everything a renderer needs.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct World {
    pub rooms: Vec<Room>,
    pub walls: Vec<Wall>,
    pub receptacles: Vec<Receptacle>,
    pub objects: Vec<WorldObject>,
    pub camera: Camera,
    /// Robot base: x, y, yaw.
    pub base_pose: [f32; 3],
    pub holding: Option<u32>,
}

impl World {
    /// World position of an object resting at `local_m` on receptacle `r`.
    pub fn rest_position(r: &Receptacle, local_m: [f32; 3]) -> [f32; 3] {
        let xy = r.local_to_world_xy([local_m[0], local_m[1]]);
        let front = r.front();
        let slide = r.open_offset_m();
        [
            xy[0] + front[0] * slide,
            xy[1] + front[1] * slide,
            r.surface_z_m + local_m[2],
        ]
    }

    /// Recomputes the positions of the objects on receptacle `ri` (after open/close).
    pub fn refresh_receptacle(&mut self, ri: usize) {
        let r = &self.receptacles[ri];
        for o in self
            .objects
            .iter_mut()
            .filter(|o| !o.held && o.receptacle == ri)
        {
            o.position_m = World::rest_position(r, o.local_m);
        }
    }

    /// Where the held object is drawn: in front of the robot at gripper height.
    pub fn held_position(&self) -> [f32; 3] {
        let [x, y, yaw] = self.base_pose;
        [x + 0.45 * yaw.cos(), y + 0.45 * yaw.sin(), 0.9]
    }
}
