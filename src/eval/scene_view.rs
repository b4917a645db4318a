//! Converts a `sim::World` into the renderer's plain-data `SceneView` (for the
//! Set-of-Marks baseline, which sends the robot's frame to a vision model).

use render::scene::WallView;
use render::{CameraView, ObjectView, ReceptacleView, RoomView, SceneView};
use sim::World;

/// Both are z-up metres. Sim receptacles face local +y, the renderer's face local +x, so the
/// yaw turns by a quarter and the x/y half extents swap. Sim object positions are box
/// centres; the renderer wants the base.
pub fn scene_view(world: &World) -> SceneView {
    let rooms = world
        .rooms
        .iter()
        .map(|r| {
            let mut v = RoomView::with_default_colours(&r.name, r.min_xy_m, r.max_xy_m);
            v.wall_height = r.wall_height_m;
            v
        })
        .collect();
    let receptacles = world
        .receptacles
        .iter()
        .map(|r| ReceptacleView {
            name: r.name.clone(),
            kind: r.kind.clone(),
            centre: r.current_centre_m(),
            half_extents: [
                r.half_extents_m[1],
                r.half_extents_m[0],
                r.half_extents_m[2],
            ],
            yaw: r.yaw_rad + std::f32::consts::FRAC_PI_2,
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
