//! The one conversion from the world's state (`sim::World`) to what the renderer draws
//! (`render::SceneView`), so frames and the visibility set describe the same scene.

use render::scene::{CameraView, ObjectView, ReceptacleView, RoomView, SceneView, WallView};

/// Sim receptacles face local +y; the renderer's meshes face local +x.
const SIM_TO_RENDER_YAW_RAD: f32 = std::f32::consts::FRAC_PI_2;

pub fn scene_view(world: &sim::World) -> SceneView {
    let rooms = world
        .rooms
        .iter()
        .map(|room| {
            let mut view = RoomView::with_default_colours(&room.name, room.min_xy_m, room.max_xy_m);
            view.wall_height = room.wall_height_m;
            view
        })
        .collect();
    let receptacles = world
        .receptacles
        .iter()
        .map(|r| ReceptacleView {
            name: r.name.clone(),
            kind: r.kind.clone(),
            centre: r.centre_m,
            // The frames differ by a quarter turn, so width and depth swap.
            half_extents: [
                r.half_extents_m[1],
                r.half_extents_m[0],
                r.half_extents_m[2],
            ],
            yaw: r.yaw_rad + SIM_TO_RENDER_YAW_RAD,
            articulated: r.articulated,
            is_open: r.is_open,
            rgb: r.rgb,
        })
        .collect();
    let objects = world
        .objects
        .iter()
        .map(|o| ObjectView {
            id: o.id,
            category: o.category.clone(),
            rgb: o.rgb,
            scale: o.scale,
            // Sim positions are box centres; render meshes stand on their base.
            position: [
                o.position_m[0],
                o.position_m[1],
                o.position_m[2] - o.half_extents_m[2],
            ],
            yaw: o.yaw_rad,
            held: o.held,
        })
        .collect();
    let walls = world
        .walls
        .iter()
        .map(|w| WallView {
            centre: w.centre_m,
            half_extents: w.half_extents_m,
        })
        .collect();
    SceneView {
        rooms,
        walls,
        receptacles,
        objects,
        camera: CameraView {
            eye: world.camera.eye_m,
            yaw: world.camera.yaw_rad,
            pitch: world.camera.pitch_rad,
        },
    }
}
