//! The env logic benchmark (no rendering): steps per second on one core.
//!
//! Method: generate episodes, record the expert's action strings once, then replay
//! them through `Env::step_with_oracle` (parse, preconditions, ray casts on camera
//! moves, oracle answers, reward). Env construction (scene, placement, physics settle)
//! is timed separately; "with resets" counts both, and the report gives the ratio.
//! Settled object poses are memoised per episode, so replayed resets are warm; the
//! cold build cost (physics settle included) is measured once per episode with
//! `settle_steps + 1`, which misses that cache by construction.

use std::time::Instant;

use serde::Serialize;

use crate::config::SimConfig;
use crate::env::{Env, EnvBuildError};
use crate::episode::Split;
use crate::generate::{generate_episodes, GenerateError};
use crate::metrics::{rollout, BuiltinPolicy};

#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error(transparent)]
    Generate(#[from] GenerateError),
    #[error(transparent)]
    Build(#[from] EnvBuildError),
}

#[derive(Serialize, Clone, Debug, PartialEq)]
pub struct EnvBenchReport {
    pub episodes: usize,
    pub steps: u64,
    pub rounds: u32,
    pub step_seconds: f64,
    pub build_seconds: f64,
    pub steps_per_second: f64,
    pub builds_per_second: f64,
    pub steps_per_second_with_resets: f64,
    /// steps_per_second / steps_per_second_with_resets.
    pub reset_overhead_ratio: f64,
    pub mean_episode_steps: f64,
    /// Env construction with the physics settle not cached.
    pub cold_builds_per_second: f64,
}

/// Runs the benchmark on the calling thread.
pub fn bench_env(
    split: Split,
    episodes: usize,
    rounds: u32,
    seed: u64,
    cfg: &SimConfig,
) -> Result<EnvBenchReport, BenchError> {
    let specs = generate_episodes(split, episodes, seed, cfg)?;
    let mut trajectories = Vec::with_capacity(specs.len());
    for s in &specs {
        trajectories.push(rollout(s, cfg, BuiltinPolicy::Expert)?.1);
    }
    let mut cold_cfg = cfg.clone();
    cold_cfg.settle_steps += 1;
    let t_cold = Instant::now();
    for s in &specs {
        std::hint::black_box(Env::new(s, &cold_cfg)?);
    }
    let cold_seconds = t_cold.elapsed().as_secs_f64();
    let mut steps = 0u64;
    let mut step_seconds = 0.0;
    let mut build_seconds = 0.0;
    for _ in 0..rounds.max(1) {
        for (spec, actions) in specs.iter().zip(&trajectories) {
            let t0 = Instant::now();
            let mut env = Env::new(spec, cfg)?;
            let t1 = Instant::now();
            for a in actions {
                std::hint::black_box(env.step_with_oracle(a));
            }
            let t2 = Instant::now();
            build_seconds += (t1 - t0).as_secs_f64();
            step_seconds += (t2 - t1).as_secs_f64();
            steps += actions.len() as u64;
        }
    }
    let builds = specs.len() as f64 * rounds.max(1) as f64;
    let sps = steps as f64 / step_seconds.max(1e-9);
    let with_resets = steps as f64 / (step_seconds + build_seconds).max(1e-9);
    Ok(EnvBenchReport {
        episodes: specs.len(),
        steps,
        rounds: rounds.max(1),
        step_seconds,
        build_seconds,
        steps_per_second: sps,
        builds_per_second: builds / build_seconds.max(1e-9),
        steps_per_second_with_resets: with_resets,
        reset_overhead_ratio: sps / with_resets.max(1e-9),
        mean_episode_steps: steps as f64 / builds.max(1.0),
        cold_builds_per_second: specs.len() as f64 / cold_seconds.max(1e-9),
    })
}
