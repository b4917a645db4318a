//! The one conversion from the world's state (`sim::World`) to what the renderer draws
//! (`render::SceneView`), so frames and the visibility set describe the same scene.
//!
//! [`scene_view`] builds a view (allocating every name string); [`update_scene_view`] brings a
//! view built earlier in the same episode up to date in place, without allocating, which is
//! what the actor does every frame.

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
        .map(|r| {
            let mut view = ReceptacleView {
                name: r.name.clone(),
                kind: r.kind.clone(),
                centre: [0.0; 3],
                half_extents: [0.0; 3],
                yaw: 0.0,
                articulated: false,
                is_open: false,
                rgb: [0; 3],
            };
            set_receptacle(&mut view, r);
            view
        })
        .collect();
    let objects = world
        .objects
        .iter()
        .map(|o| {
            let mut view = ObjectView {
                id: 0,
                category: o.category.clone(),
                rgb: [0; 3],
                scale: 1.0,
                position: [0.0; 3],
                yaw: 0.0,
                held: false,
            };
            set_object(&mut view, o);
            view
        })
        .collect();
    SceneView {
        rooms,
        walls: world.walls.iter().map(wall_view).collect(),
        receptacles,
        objects,
        camera: camera_view(&world.camera),
    }
}

/// Updates `view` (built by [`scene_view`] from an earlier state of the same episode) to
/// `world` in place: camera, object poses, held flags, doors and walls. The strings (names,
/// kinds, categories) and room colours are kept, since they never change within an episode;
/// if the room, wall, receptacle or object counts differ the view is rebuilt.
pub fn update_scene_view(view: &mut SceneView, world: &sim::World) {
    let same_shape = view.rooms.len() == world.rooms.len()
        && view.walls.len() == world.walls.len()
        && view.receptacles.len() == world.receptacles.len()
        && view.objects.len() == world.objects.len();
    if !same_shape {
        *view = scene_view(world);
        return;
    }
    for (v, room) in view.rooms.iter_mut().zip(&world.rooms) {
        v.min_xy = room.min_xy_m;
        v.max_xy = room.max_xy_m;
        v.wall_height = room.wall_height_m;
    }
    for (v, w) in view.walls.iter_mut().zip(&world.walls) {
        *v = wall_view(w);
    }
    for (v, r) in view.receptacles.iter_mut().zip(&world.receptacles) {
        set_receptacle(v, r);
    }
    for (v, o) in view.objects.iter_mut().zip(&world.objects) {
        set_object(v, o);
    }
    view.camera = camera_view(&world.camera);
}

/// Everything but the strings.
fn set_receptacle(view: &mut ReceptacleView, r: &sim::scene::Receptacle) {
    view.centre = r.centre_m;
    // The frames differ by a quarter turn, so width and depth swap.
    view.half_extents = [
        r.half_extents_m[1],
        r.half_extents_m[0],
        r.half_extents_m[2],
    ];
    view.yaw = r.yaw_rad + SIM_TO_RENDER_YAW_RAD;
    view.articulated = r.articulated;
    view.is_open = r.is_open;
    view.rgb = r.rgb;
}

/// Everything but the category string.
fn set_object(view: &mut ObjectView, o: &sim::WorldObject) {
    view.id = o.id;
    view.rgb = o.rgb;
    view.scale = o.scale;
    // Sim positions are box centres; render meshes stand on their base.
    view.position = [
        o.position_m[0],
        o.position_m[1],
        o.position_m[2] - o.half_extents_m[2],
    ];
    view.yaw = o.yaw_rad;
    view.held = o.held;
}

fn wall_view(w: &sim::scene::Wall) -> WallView {
    WallView {
        centre: w.centre_m,
        half_extents: w.half_extents_m,
    }
}

fn camera_view(camera: &sim::Camera) -> CameraView {
    CameraView {
        eye: camera.eye_m,
        yaw: camera.yaw_rad,
        pitch: camera.pitch_rad,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn updating_in_place_matches_a_fresh_view_through_an_episode() {
        let cfg = sim::SimConfig::default();
        let mut changed_frames = 0;
        for spec in sim::generate_episodes(sim::Split::Train, 3, 5, &cfg).unwrap() {
            let mut env = sim::Env::new(&spec, &cfg).unwrap();
            let mut cached = scene_view(env.world());
            for _ in 0..30 {
                let action = env.expert_action();
                let outcome = env.step_with_oracle(&action);
                let before = cached.clone();
                update_scene_view(&mut cached, env.world());
                let fresh = scene_view(env.world());
                assert_eq!(cached, fresh, "{} after {action}", spec.episode_id);
                changed_frames += usize::from(before != fresh);
                if outcome.done || outcome.truncated {
                    break;
                }
            }
        }
        // The expert moves, picks and opens things: the update had real work to do.
        assert!(changed_frames >= 10, "{changed_frames}");
    }
}
