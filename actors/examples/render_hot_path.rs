//! The actor's per-frame render work, before and after caching: `cargo run -p actors
//! --example render_hot_path [frames]`.
//!
//! "rebuild": every frame builds a fresh `SceneView` (allocating every name) and renders in
//! slot 0, so envs taking turns re-upload each other's static geometry (the old actor).
//! "cached": each env keeps its episode's view, updates poses in place and renders in its own
//! slot (what `SimEnv::render_into` does now). Both render the same recorded world states,
//! in alternating rounds; CPU time is the whole process's (lavapipe threads included).

use render::bench::process_cpu_s;
use render::{RenderConfig, Renderer, SceneView};
use scene_view::{scene_view, update_scene_view};
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let frames: usize = std::env::args()
        .nth(1)
        .map(|f| f.parse())
        .transpose()?
        .unwrap_or(960);
    let envs = 4;
    let cfg = sim::SimConfig::default();
    // Recorded world states: each env plays its own episode with the scripted expert.
    let mut tracks: Vec<Vec<sim::World>> = Vec::new();
    for spec in sim::generate_episodes(sim::Split::Train, envs, 3, &cfg)? {
        let mut env = sim::Env::new(&spec, &cfg)?;
        let mut track = vec![env.world().clone()];
        for _ in 0..32 {
            let action = env.expert_action();
            let outcome = env.step_with_oracle(&action);
            track.push(env.world().clone());
            if outcome.done || outcome.truncated {
                break;
            }
        }
        tracks.push(track);
    }
    let world_at = |frame: usize| {
        let env = frame % envs;
        let track = &tracks[env];
        (env, &track[(frame / envs) % track.len()])
    };

    // The conversion alone, in microseconds.
    let n = 2000;
    let start = Instant::now();
    for i in 0..n {
        std::hint::black_box(scene_view(world_at(i).1));
    }
    let build_us = start.elapsed().as_secs_f64() * 1e6 / n as f64;
    let mut views: Vec<SceneView> = tracks.iter().map(|t| scene_view(&t[0])).collect();
    let start = Instant::now();
    for i in 0..n {
        let (env, world) = world_at(i);
        update_scene_view(&mut views[env], world);
        std::hint::black_box(&views[env]);
    }
    let update_us = start.elapsed().as_secs_f64() * 1e6 / n as f64;

    let mut renderer = Renderer::new(&RenderConfig::preset("224x224")?)?;
    let mut frame = vec![0u8; renderer.frame_bytes()];
    let cpu = || process_cpu_s().unwrap_or(0.0);
    let (mut rebuild_s, mut cached_s) = (0.0, 0.0);
    let (mut rebuild_uploads, mut cached_uploads) = (0, 0);
    let rounds = 4;
    for round in 0..rounds {
        let range = round * frames / rounds..(round + 1) * frames / rounds;
        let t = cpu();
        for i in range.clone() {
            let scene = scene_view(world_at(i).1);
            let stats = renderer.render_into(&scene, &mut frame)?;
            rebuild_uploads += usize::from(stats.static_uploaded);
        }
        rebuild_s += cpu() - t;
        let t = cpu();
        for i in range {
            let (env, world) = world_at(i);
            update_scene_view(&mut views[env], world);
            let stats = renderer.render_into_slot(1 + env, &views[env], &mut frame)?;
            cached_uploads += usize::from(stats.static_uploaded);
        }
        cached_s += cpu() - t;
    }
    println!(
        "{envs} envs taking turns, {frames} frames each way, 224x224 on {}",
        renderer.adapter_name()
    );
    println!("SceneView build: {build_us:.1} us/frame, in-place update: {update_us:.2} us/frame");
    println!(
        "rebuild + slot 0: {:.3} CPU-ms/frame, {rebuild_uploads} static re-uploads",
        rebuild_s * 1e3 / frames as f64
    );
    println!(
        "cached + own slot: {:.3} CPU-ms/frame, {cached_uploads} static re-uploads",
        cached_s * 1e3 / frames as f64
    );
    println!("speedup {:.2}x", rebuild_s / cached_s.max(1e-9));
    Ok(())
}
