//! Frames and the visibility set agree on generated episodes: the objects `sim::Env` says the
//! camera sees are the ones the renderer draws, step after step of the scripted expert.
//!
//! The two are different models of one view, so a documented tolerance applies at the edges:
//! - sim ray-casts six sample points of each object's box (centre, base, four top corners at
//!   70 %); the renderer rasterises the real mesh. An object whose sliver peeks past an
//!   occluder or the frame edge, with no sample point in view, has a few pixels but is not in
//!   the set; one whose only visible sample lies where the mesh does not reach (a plate's
//!   box corner) is in the set with no pixels.
//! - sim sees no farther than `max_view_distance_m`; the renderer draws to its far plane.
//! - A held object is drawn in the gripper but is never in the visibility set.
//!
//! So the test asserts: an object sim calls hidden (and within range, not held) covers at
//! most `EDGE_PIXELS` pixels; an object sim calls visible covers at least one pixel, except
//! for at most 5 % (sample-versus-mesh cases); and most visible objects are clearly drawn.
//!
//! Measured on these 24 episodes (222 frames, seed 11): 325 objects in both, 0 in the set
//! without pixels, 2 drawn but not in the set (21 px and 1 px, both slivers at the frame
//! edge). Before the renderer drew a strip behind closed cabinet doors, contents showed
//! through the seam between the leaves (up to 49 px), which this test caught.

use render::{RenderConfig, Renderer};
use scene_view::scene_view;
use sim::{SimConfig, Split};

/// At 240 × 320 a sliver this small is an edge effect, not a visible object.
const EDGE_PIXELS: u32 = 40;

#[derive(Debug, Default)]
struct Tally {
    frames: usize,
    both: usize,
    /// In the set and drawn with more than `EDGE_PIXELS` pixels.
    clearly: usize,
    neither: usize,
    /// In the set, no pixels.
    sim_only: Vec<String>,
    /// Pixels but not in the set: (what, pixels).
    render_only: Vec<(String, u32)>,
    beyond_range: usize,
}

#[test]
fn visibility_set_matches_rendered_pixels_on_generated_episodes() {
    let sim_cfg = SimConfig::default();
    let width = 320;
    let height = (width as f32 * sim_cfg.aspect_h_over_w).round() as u32;
    let render_cfg = RenderConfig {
        hfov_deg: sim_cfg.hfov_deg,
        ..RenderConfig::default().with_resolution(height, width)
    };
    let mut renderer = Renderer::new(&render_cfg).expect("CPU adapter");
    let mut tally = Tally::default();
    for split in [Split::Train, Split::UnseenScenes, Split::UnseenTasks] {
        let episodes = sim::generate_episodes(split, 8, 11, &sim_cfg).expect("episodes");
        for spec in &episodes {
            let mut env = sim::Env::new(spec, &sim_cfg).expect("env");
            for step in 0..24 {
                check_frame(
                    &env,
                    &sim_cfg,
                    &mut renderer,
                    &mut tally,
                    &spec.episode_id,
                    step,
                );
                let action = env.expert_action();
                let outcome = env.step_with_oracle(&action);
                if outcome.done || outcome.truncated {
                    break;
                }
            }
        }
    }
    eprintln!("{tally:#?}");
    let visible = tally.both + tally.sim_only.len();
    assert!(tally.frames >= 40, "{tally:?}");
    assert!(visible >= 30, "too few visible objects to judge: {tally:?}");
    assert!(
        tally.render_only.iter().all(|(_, px)| *px <= EDGE_PIXELS),
        "objects sim calls hidden are drawn: {:?}",
        tally.render_only
    );
    assert!(tally.clearly * 2 >= visible, "{tally:?}");
    // Sample points where the mesh does not reach: allowed, but rare.
    assert!(
        tally.sim_only.len() * 20 <= visible,
        "{} of {visible} visible objects have no pixels: {:?}",
        tally.sim_only.len(),
        tally.sim_only
    );
}

fn check_frame(
    env: &sim::Env,
    sim_cfg: &SimConfig,
    renderer: &mut Renderer,
    tally: &mut Tally,
    episode: &str,
    step: usize,
) {
    let world = env.world();
    let scene = scene_view(world);
    let pixels = renderer.object_pixel_counts(&scene).expect("render");
    let visible = env.visible_objects();
    tally.frames += 1;
    let eye = world.camera.eye_m;
    for (index, object) in world.objects.iter().enumerate() {
        if object.held {
            continue;
        }
        let in_set = visible.contains(&(index as u32));
        let px = pixels
            .iter()
            .find(|p| p.object_id == object.id)
            .map_or(0, |p| p.pixels);
        let what = format!("{episode} step {step}: {} ({px} px)", object.name);
        match (in_set, px > 0) {
            (true, true) => {
                tally.both += 1;
                tally.clearly += usize::from(px > EDGE_PIXELS);
            }
            (false, false) => tally.neither += 1,
            (true, false) => tally.sim_only.push(what),
            (false, true) => {
                let d = object.position_m;
                let dist =
                    ((d[0] - eye[0]).powi(2) + (d[1] - eye[1]).powi(2) + (d[2] - eye[2]).powi(2))
                        .sqrt();
                if dist > sim_cfg.max_view_distance_m {
                    tally.beyond_range += 1;
                } else {
                    tally.render_only.push((what, px));
                }
            }
        }
    }
}
