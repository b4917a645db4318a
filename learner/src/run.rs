//! `askact learner`: the learner process role. Trains the policy with PPO on the
//! envs of a source — the actors behind `gather::Gather` (the real
//! system), or the in-crate toy task (a smoke test) — writing TensorBoard events,
//! a JSONL log and checkpoints into the run directory.

use std::path::PathBuf;
use std::sync::Arc;

use serde::{Deserialize, Serialize};
use tch::Device;

use crate::agent::Agent;
use crate::checkpoint;
use crate::gather_env::GatherEnv;
use crate::metrics::{Metrics, MetricsError};
use crate::sim_source::{SimSourceConfig, SimSourceError, SimVecEnv};
use crate::tokenizer::{Tokenizer, TokenizerLoadError};
use crate::toy::NavToy;
use crate::train::{EnvError, TrainError, Trainer, TrainerConfig, VecEnv};
use crate::weights::SaveWeightsError;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GatherSourceConfig {
    pub gather: gather::GatherConfig,
    /// The action strings the grammar allows for frames that list no valid actions
    /// (empty = the world's whole action space, `sim::action_space`); actions invalid
    /// in a scene are counted no-ops, as the sim defines. Sim actors list each
    /// episode's own on the wire.
    pub valid_actions: Vec<String>,
    /// The actors' world (`askact train` copies `[sim]` here). Left out of written
    /// configs while it is the default, so a run's config.toml shows the world once.
    #[serde(skip_serializing_if = "is_default_sim")]
    pub sim: sim::SimConfig,
    /// The first step waits up to `expect_actors_s` for this many actors (`askact train`
    /// sets `train.actors`), so training starts on the whole batch, not on whichever actor
    /// came up first; 0 = start with whoever is there.
    pub expect_actors: u32,
    pub expect_actors_s: u64,
    /// Evaluate greedily in process, on held-out episodes of this world, every this
    /// many updates (0 = never during training): TensorBoard's `eval/success_rate`.
    pub eval_every: u64,
    pub eval_episodes: usize,
    pub eval_split: sim::Split,
    pub eval_seed: u64,
}

fn is_default_sim(cfg: &sim::SimConfig) -> bool {
    *cfg == sim::SimConfig::default()
}

impl GatherSourceConfig {
    /// The table the wire's action indices point into (the actors list the same space
    /// from the same `[sim]`), and the valid actions of a frame that lists none.
    pub fn action_tables(
        &self,
    ) -> Result<(Vec<String>, Vec<String>), sim::action_space::ActionSpaceError> {
        let space = sim::action_space::global_actions(&self.sim)?;
        let fallback = if self.valid_actions.is_empty() {
            space.clone()
        } else {
            self.valid_actions.clone()
        };
        Ok((space, fallback))
    }

    /// The in-process source that evaluates on this world.
    fn eval_source(&self) -> SimSourceConfig {
        SimSourceConfig {
            sim: self.sim.clone(),
            eval_every: self.eval_every,
            eval_episodes: self.eval_episodes,
            eval_split: self.eval_split,
            eval_seed: self.eval_seed,
            ..SimSourceConfig::default()
        }
    }
}

impl Default for GatherSourceConfig {
    fn default() -> Self {
        Self {
            gather: gather::GatherConfig::default(),
            valid_actions: Vec::new(),
            sim: sim::SimConfig::default(),
            expect_actors: 0,
            expect_actors_s: 120,
            eval_every: 0,
            eval_episodes: 50,
            eval_split: sim::Split::UnseenScenes,
            eval_seed: 1,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum EnvSource {
    /// The actors over iceoryx2.
    Gather(GatherSourceConfig),
    /// The one-step nav toy task, in process.
    Toy { n_envs: usize, seed: u64 },
    /// Real `sim::Env`s and the wgpu renderer, in process.
    Sim(SimSourceConfig),
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LearnerConfig {
    pub trainer: TrainerConfig,
    pub source: EnvSource,
    pub run_dir: PathBuf,
    /// Stop after this many PPO updates (0 = until stopped).
    pub total_updates: u64,
    /// When set, replaces `total_updates`: run until this many env steps (counted from
    /// the run's first update, across resumes) at the current env steps per update.
    /// `askact train` sets it from `train.total_steps`, since a resumed checkpoint may have
    /// run at another number of env steps per update (0 = `total_updates` only).
    #[serde(skip_serializing_if = "is_zero")]
    pub total_env_steps: u64,
    /// Checkpoint every this many updates (0 = only at the end).
    pub checkpoint_every: u64,
    /// Keep the newest this many checkpoints and the best held-out one (0 = keep all).
    pub keep_checkpoints: usize,
    /// Spread each checkpoint's write over about this many ms (0 = at once): lets a test
    /// kill a run in the middle of a write.
    #[serde(skip_serializing_if = "is_zero")]
    pub checkpoint_write_ms: u64,
    /// Resume from this checkpoint.
    pub resume: Option<PathBuf>,
    /// A tokenizer.json other than the Qwen2 one from setup.
    pub tokenizer: Option<PathBuf>,
    /// Use CUDA when present.
    pub cuda: bool,
    /// libtorch's CPU threads (0 = its default: `$OMP_NUM_THREADS`, else one
    /// per core). Learners sharing a machine want 1 each: two processes at one
    /// per core each ran 10-20x slower here, in OpenMP's spin-waits.
    pub threads: usize,
    /// Stop the run after this many PPO updates in a row were skipped for a non-finite
    /// loss or gradient (0 = never): past that, the rollouts would train nothing.
    pub max_nonfinite_updates: u64,
}

// Off-by-default bounds stay out of the serialized config, so config hashes stand.
fn is_zero(x: &u64) -> bool {
    *x == 0
}

impl Default for LearnerConfig {
    fn default() -> Self {
        Self {
            trainer: TrainerConfig::default(),
            source: EnvSource::Toy { n_envs: 8, seed: 0 },
            run_dir: PathBuf::from("runs/learner"),
            total_updates: 50,
            total_env_steps: 0,
            checkpoint_every: 25,
            keep_checkpoints: 5,
            checkpoint_write_ms: 0,
            resume: None,
            tokenizer: None,
            cuda: true,
            threads: 0,
            max_nonfinite_updates: 5,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Tokenizer(#[from] TokenizerLoadError),
    #[error(transparent)]
    Train(#[from] TrainError),
    #[error(transparent)]
    Metrics(#[from] MetricsError),
    #[error(transparent)]
    Checkpoint(#[from] checkpoint::CheckpointLoadError),
    #[error(transparent)]
    Save(#[from] SaveWeightsError),
    #[error(transparent)]
    Gather(#[from] gather::GatherError),
    #[error(transparent)]
    ActionSpace(#[from] sim::action_space::ActionSpaceError),
    #[error(transparent)]
    Sim(#[from] SimSourceError),
    #[error(transparent)]
    GatherEnv(#[from] crate::gather_env::GatherEnvError),
    #[error("{skipped} PPO updates in a row were non-finite (the last at update {update}: {last}); stopping (learner.max_nonfinite_updates)")]
    NonFinite {
        skipped: u64,
        update: u64,
        last: String,
    },
}

/// Final counters of a run.
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    pub updates: u64,
    pub env_steps: u64,
    pub last_checkpoint: Option<PathBuf>,
}

/// Written into the run directory once the learner is subscribed to the actors.
pub const READY_FILE: &str = "learner.ready";

pub fn run(cfg: LearnerConfig) -> Result<RunSummary, RunError> {
    let device = if cfg.cuda {
        Device::cuda_if_available()
    } else {
        Device::Cpu
    };
    let tokenizer = Arc::new(Tokenizer::load_default(cfg.tokenizer.as_deref())?);
    let threads = set_threads(cfg.threads);
    tracing::info!(
        ?device,
        policy = %cfg.trainer.policy.name,
        threads,
        "learner starting"
    );
    match &cfg.source {
        EnvSource::Toy { n_envs, seed } => {
            let mut env = NavToy::new(*n_envs, *seed);
            train(&cfg, tokenizer, device, &mut env, None)
        }
        EnvSource::Sim(s) => {
            let size = u32::try_from(cfg.trainer.policy.image_size).unwrap_or(64);
            let mut env = SimVecEnv::train(s, size)?;
            let eval = if s.eval_every > 0 {
                Some(SimVecEnv::eval(s, size)?)
            } else {
                None
            };
            train(&cfg, tokenizer, device, &mut env, eval)
        }
        EnvSource::Gather(g) => {
            let (space, fallback) = g.action_tables()?;
            tracing::info!(actions = space.len(), "action space");
            let mut gather = gather::Gather::new(g.gather.clone())?;
            gather.set_frame_checks(frame_checks(&space, cfg.trainer.warm_start_updates > 0));
            // Subscribed now: tell the launcher it may start the actors (frames sent
            // before a subscriber exists are not replayed to it).
            let ready = cfg.run_dir.join(READY_FILE);
            if let Err(e) = std::fs::write(&ready, b"ready\n") {
                tracing::warn!(path = %ready.display(), "cannot write the ready marker: {e}");
            }
            let eval = if g.eval_every > 0 {
                let size = u32::try_from(cfg.trainer.policy.image_size).unwrap_or(64);
                Some(SimVecEnv::eval(&g.eval_source(), size)?)
            } else {
                None
            };
            let here = wait_for_actors(&mut gather, g.expect_actors, g.expect_actors_s)?;
            if here < g.expect_actors {
                tracing::warn!(
                    here,
                    expect = g.expect_actors,
                    within_s = g.expect_actors_s,
                    "not every actor joined; training starts with those here"
                );
            }
            let mut env = GatherEnv::new(gather, space, fallback, cfg.trainer.policy.image_size)?;
            train(&cfg, tokenizer, device, &mut env, eval)
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum EvalCheckpointError {
    #[error("evaluation needs `source.kind = \"sim\"` (the in-process world)")]
    NotSim,
    #[error(transparent)]
    Run(#[from] RunError),
}

/// Greedy success of a checkpoint (file, or directory: the newest) on the sim
/// source's evaluation split, with the same action space and inputs as training.
pub fn evaluate_checkpoint(
    cfg: &LearnerConfig,
    checkpoint_path: &std::path::Path,
) -> Result<crate::sim_source::EvalSummary, EvalCheckpointError> {
    let EnvSource::Sim(s) = &cfg.source else {
        return Err(EvalCheckpointError::NotSim);
    };
    let tokenizer =
        Arc::new(Tokenizer::load_default(cfg.tokenizer.as_deref()).map_err(RunError::from)?);
    let size = u32::try_from(cfg.trainer.policy.image_size).unwrap_or(64);
    let mut env = SimVecEnv::eval(s, size).map_err(RunError::from)?;
    let mut trainer = Trainer::new(
        cfg.trainer.clone(),
        tokenizer.clone(),
        env.n_envs(),
        Device::Cpu,
    )
    .map_err(RunError::from)?;
    checkpoint::load(&mut trainer, &latest_checkpoint(checkpoint_path)).map_err(RunError::from)?;
    let summary = crate::sim_source::evaluate(
        &trainer.policy,
        tokenizer,
        &mut env,
        true,
        &trainer.cfg.agent,
        0,
    )
    .map_err(|e| RunError::Train(TrainError::from(e)))?;
    Ok(summary)
}

/// The update count to stop at: `total_updates`, or with `total_env_steps` the updates
/// done plus those the remaining env steps need ([`TrainerConfig::updates_for_steps`]).
fn updates_to_run(cfg: &LearnerConfig, trainer: &Trainer, n_envs: usize) -> u64 {
    if cfg.total_env_steps == 0 {
        return cfg.total_updates;
    }
    trainer.cfg.updates_for_steps(
        cfg.total_env_steps,
        trainer.counters.update,
        trainer.counters.global_step,
        n_envs,
    )
}

/// `given` may be a checkpoint file, a directory of them or a run directory (the newest
/// wins).
fn latest_checkpoint(given: &std::path::Path) -> PathBuf {
    if !given.is_dir() {
        return given.to_path_buf();
    }
    // A run directory stands for its checkpoints directory.
    let dir = given.join("checkpoints");
    let dir = if dir.is_dir() {
        dir
    } else {
        given.to_path_buf()
    };
    crate::retention::newest(&dir).unwrap_or_else(|| dir.join("checkpoint-missing.safetensors"))
}

fn train(
    cfg: &LearnerConfig,
    tokenizer: Arc<Tokenizer>,
    device: Device,
    env: &mut dyn VecEnv,
    mut eval_env: Option<SimVecEnv>,
) -> Result<RunSummary, RunError> {
    let mut trainer = Trainer::new(cfg.trainer.clone(), tokenizer.clone(), env.n_envs(), device)?;
    if let Some(given) = &cfg.resume {
        let path = &latest_checkpoint(given);
        checkpoint::load(&mut trainer, path)?;
        tracing::info!(path = %path.display(), update = trainer.counters.update, "resumed");
    }
    std::fs::create_dir_all(&cfg.run_dir).map_err(|e| SaveWeightsError::Write {
        path: cfg.run_dir.clone(),
        reason: e.to_string(),
    })?;
    std::fs::create_dir_all(cfg.run_dir.join("checkpoints")).map_err(|e| {
        SaveWeightsError::Write {
            path: cfg.run_dir.join("checkpoints"),
            reason: e.to_string(),
        }
    })?;
    for partial in crate::retention::remove_partial(&cfg.run_dir.join("checkpoints")) {
        tracing::warn!(path = %partial.display(), "removed a partial checkpoint write");
    }
    let eval_every = match &cfg.source {
        EnvSource::Sim(s) => s.eval_every,
        EnvSource::Gather(g) => g.eval_every,
        EnvSource::Toy { .. } => 0,
    };
    // A resume runs again what came after its checkpoint: the log keeps each update once.
    let resumed_at = cfg.resume.as_ref().map(|_| crate::metrics::ResumePoint {
        update: trainer.counters.update,
        global_step: trainer.counters.global_step,
        eval_again: eval_every > 0,
    });
    let mut metrics = Metrics::create_at(&cfg.run_dir.join("tb"), resumed_at)?;
    // SIGINT/SIGTERM (from the launcher or a person) end the run after the current
    // update, with a checkpoint, rather than losing it.
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        if let Err(e) = signal_hook::flag::register(sig, Arc::clone(&stop)) {
            tracing::warn!("cannot watch signal {sig}: {e}");
        }
    }
    let mut last_checkpoint = None;
    let save = |trainer: &Trainer| -> Result<PathBuf, RunError> {
        let path = cfg
            .run_dir
            .join("checkpoints")
            .join(crate::retention::file_name(trainer.counters.update));
        let spread = std::time::Duration::from_millis(cfg.checkpoint_write_ms);
        checkpoint::save_spread(trainer, &path, serde_json::Value::Null, spread)?;
        tracing::info!(path = %path.display(), "checkpoint written");
        crate::retention::prune(&cfg.run_dir.join("checkpoints"), cfg.keep_checkpoints);
        Ok(path)
    };
    let mut evaluate = |trainer: &Trainer, metrics: &mut Metrics| -> Result<(), RunError> {
        let Some(eval_env) = eval_env.as_mut() else {
            return Ok(());
        };
        let started = std::time::Instant::now();
        let summary = crate::sim_source::evaluate(
            &trainer.policy,
            tokenizer.clone(),
            eval_env,
            true,
            &trainer.cfg.agent,
            0,
        )
        .map_err(TrainError::from)?;
        tracing::info!(
            update = trainer.counters.update,
            steps = trainer.counters.global_step,
            split = %summary.split,
            episodes = summary.episodes,
            success = summary.success_rate,
            length = summary.mean_length,
            secs = started.elapsed().as_secs_f64(),
            "held-out eval"
        );
        metrics.record_eval(
            trainer.counters.global_step,
            trainer.counters.update,
            &summary,
        )?;
        remember_if_best(
            &cfg.run_dir.join("checkpoints"),
            trainer.counters.update,
            &summary,
        );
        // Each evaluation's episodes, action beside expert action, for reading failures.
        let traces = cfg
            .run_dir
            .join("eval")
            .join(format!("traces-{:06}.json", trainer.counters.update));
        let written = std::fs::create_dir_all(cfg.run_dir.join("eval"))
            .and_then(|()| {
                serde_json::to_vec_pretty(&summary.traces).map_err(std::io::Error::other)
            })
            .and_then(|bytes| std::fs::write(&traces, bytes));
        if let Err(e) = written {
            tracing::warn!(path = %traces.display(), "cannot write eval traces: {e}");
        }
        Ok(())
    };
    if eval_every > 0 {
        evaluate(&trainer, &mut metrics)?;
    }
    let (mut nonfinite_in_a_row, mut nonfinite_total) = (0u64, 0u64);
    let total_updates = updates_to_run(cfg, &trainer, env.n_envs());
    while total_updates == 0 || trainer.counters.update < total_updates {
        if stop.load(std::sync::atomic::Ordering::Relaxed) {
            tracing::info!("stop requested: checkpointing");
            break;
        }
        if env.n_envs() != trainer.agent.n_envs() {
            // Actors joined or left: a fresh agent for the new batch (their contexts restart).
            tracing::info!(envs = env.n_envs(), "env batch changed size");
            trainer.agent = Agent::new(
                &trainer.policy,
                tokenizer.clone(),
                env.n_envs(),
                cfg.trainer.agent.clone(),
            )
            .map_err(TrainError::from)?;
            trainer.resize_envs(env.n_envs());
        }
        let stats = match trainer.iterate(env) {
            Ok(stats) => {
                nonfinite_in_a_row = 0;
                stats
            }
            Err(TrainError::Update(e)) => {
                // The weights are still finite, so go on, up to the configured limit.
                nonfinite_in_a_row += 1;
                nonfinite_total += 1;
                tracing::error!(
                    error = %e,
                    update = trainer.counters.update,
                    in_a_row = nonfinite_in_a_row,
                    total = nonfinite_total,
                    "PPO update skipped"
                );
                if cfg.max_nonfinite_updates > 0 && nonfinite_in_a_row >= cfg.max_nonfinite_updates
                {
                    return Err(RunError::NonFinite {
                        skipped: nonfinite_in_a_row,
                        update: trainer.counters.update,
                        last: e.to_string(),
                    });
                }
                continue;
            }
            Err(TrainError::Env(EnvError::Interrupted)) => {
                // Only the rollout in flight is lost; the checkpoint below keeps the rest.
                tracing::info!("stop requested while collecting: checkpointing");
                break;
            }
            Err(TrainError::Env(e @ EnvError::BatchChanged { .. })) => {
                tracing::warn!(error = %e, "rollout dropped");
                continue;
            }
            Err(e) => return Err(e.into()),
        };
        let mut stats = stats;
        stats.env = env.counters();
        metrics.record(&stats)?;
        tracing::info!(
            update = stats.counters.update,
            steps = stats.counters.global_step,
            success = stats.rollout.successes as f64 / stats.rollout.episodes.max(1) as f64,
            value_loss = stats.update.value_loss,
            sps = stats.sps,
            rollout_sps = stats.rollout.sps,
            "update"
        );
        if cfg.checkpoint_every > 0 && trainer.counters.update % cfg.checkpoint_every == 0 {
            last_checkpoint = Some(save(&trainer)?);
        }
        // After a stop, the checkpoint comes first; a resume evaluates it again.
        let stopping = stop.load(std::sync::atomic::Ordering::Relaxed);
        if eval_every > 0 && trainer.counters.update % eval_every == 0 && !stopping {
            evaluate(&trainer, &mut metrics)?;
        }
    }
    if last_checkpoint.is_none()
        || cfg.checkpoint_every == 0
        || trainer.counters.update % cfg.checkpoint_every != 0
    {
        last_checkpoint = Some(save(&trainer)?);
    }
    // An env failure beside the last update is reported once that update is saved.
    match trainer.take_pending_error() {
        None | Some(TrainError::Env(EnvError::Interrupted | EnvError::BatchChanged { .. })) => {}
        Some(e) => return Err(e.into()),
    }
    Ok(RunSummary {
        updates: trainer.counters.update,
        env_steps: trainer.counters.global_step,
        last_checkpoint,
    })
}

/// Names this update's checkpoint (if there is one) the best when its held-out success
/// beats the best so far, so that pruning keeps it.
fn remember_if_best(dir: &std::path::Path, update: u64, summary: &crate::sim_source::EvalSummary) {
    let file = dir.join(crate::retention::file_name(update));
    let beaten = crate::retention::read_best(dir).is_none_or(|b| summary.success_rate > b.success);
    if file.is_file() && beaten {
        let best = crate::retention::Best {
            update,
            success: summary.success_rate,
        };
        if let Err(e) = crate::retention::write_best(dir, best) {
            tracing::warn!(dir = %dir.display(), "cannot record the best checkpoint: {e}");
        }
    }
}

/// Sets libtorch's CPU threads to `threads` (0 = leave its default); the count in force.
pub fn set_threads(threads: usize) -> i32 {
    if threads > 0 {
        tch::set_num_threads(i32::try_from(threads).unwrap_or(i32::MAX));
    }
    tch::get_num_threads()
}

/// What the learner's gather refuses: frames from another action space, indices outside
/// it, and (in a run that clones) frames without an expert label or with one they do not
/// offer.
pub fn frame_checks(space: &[String], require_expert: bool) -> gather::FrameChecks {
    gather::FrameChecks {
        action_space: u32::try_from(space.len()).unwrap_or(u32::MAX),
        action_space_hash: shm_schema::action_space_hash(space),
        require_expert,
        max_refused_in_a_row: 16,
    }
}

/// Waits, without stepping, until `expect` actors are in the batch or `within_s` has
/// passed; the actors present.
pub fn wait_for_actors(
    gather: &mut gather::Gather,
    expect: u32,
    within_s: u64,
) -> Result<u32, RunError> {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(within_s);
    loop {
        gather.wait_step()?;
        let mut ids: Vec<u32> = gather.batch().iter().map(|e| e.actor_id).collect();
        ids.sort_unstable();
        ids.dedup();
        let here = ids.len() as u32;
        if here >= expect || std::time::Instant::now() > deadline {
            return Ok(here);
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::agent::Observation;
    use crate::train::StepFeedback;

    /// The nav toy with every reward NaN: each PPO update has a non-finite loss.
    struct NanRewards(NavToy);

    impl VecEnv for NanRewards {
        fn n_envs(&self) -> usize {
            self.0.n_envs()
        }
        fn observe(&mut self) -> Result<Vec<Observation>, EnvError> {
            self.0.observe()
        }
        fn step(&mut self, actions: &[String]) -> Result<Vec<StepFeedback>, EnvError> {
            let mut fb = self.0.step(actions)?;
            for f in &mut fb {
                f.reward = f32::NAN;
            }
            Ok(fb)
        }
    }

    #[test]
    fn non_finite_updates_stop_the_run_after_the_limit() {
        tch::set_num_threads(1);
        let dir = tempfile::tempdir().unwrap();
        let mut cfg = LearnerConfig {
            run_dir: dir.path().to_path_buf(),
            total_updates: 50,
            max_nonfinite_updates: 3,
            cuda: false,
            ..Default::default()
        };
        cfg.trainer.ppo.rollout_len = 2;
        let tok = Arc::new(Tokenizer::load_default(None).expect("run `make setup`"));
        let mut env = NanRewards(NavToy::new(2, 0));
        let err = train(&cfg, tok, Device::Cpu, &mut env, None).unwrap_err();
        assert!(
            matches!(
                err,
                RunError::NonFinite {
                    skipped: 3,
                    update: 0,
                    ..
                }
            ),
            "{err}"
        );
        assert!(err.to_string().contains("update 0"), "{err}");
    }

    #[test]
    fn toy_run_writes_metrics_and_a_resumable_checkpoint() {
        tch::set_num_threads(1);
        let dir = tempfile::tempdir().unwrap();
        let mut cfg = LearnerConfig {
            source: EnvSource::Toy { n_envs: 4, seed: 1 },
            run_dir: dir.path().to_path_buf(),
            total_updates: 2,
            checkpoint_every: 1,
            cuda: false,
            ..Default::default()
        };
        cfg.trainer.ppo.rollout_len = 3;
        let summary = run(cfg.clone()).unwrap();
        assert_eq!(summary.updates, 2);
        assert_eq!(summary.env_steps, 2 * 3 * 4);
        let ckpt = summary.last_checkpoint.unwrap();
        assert!(ckpt.ends_with("checkpoint-000002.safetensors"));
        let lines = std::fs::read_to_string(dir.path().join("tb/metrics.jsonl")).unwrap();
        assert_eq!(lines.lines().count(), 2);
        assert!(lines.contains("\"policy_loss\""));
        let tb = std::fs::read_dir(dir.path().join("tb"))
            .unwrap()
            .filter_map(Result::ok)
            .any(|e| {
                e.file_name()
                    .to_string_lossy()
                    .starts_with("events.out.tfevents.")
            });
        assert!(tb);
        // Resume continues the counters.
        cfg.resume = Some(ckpt);
        cfg.total_updates = 3;
        let summary = run(cfg.clone()).unwrap();
        assert_eq!(summary.updates, 3);
        assert_eq!(summary.env_steps, 3 * 3 * 4);
        // An env-step bound holds across a change of rollout length: 36 steps done, 4 x 6
        // per update now, so 60 steps are one more update (an update bound would say 15).
        cfg.resume = summary.last_checkpoint;
        cfg.total_updates = 0;
        cfg.total_env_steps = 60;
        cfg.trainer.ppo.rollout_len = 6;
        let summary = run(cfg).unwrap();
        assert_eq!(summary.updates, 4);
        assert_eq!(summary.env_steps, 36 + 24);
    }

    #[test]
    fn the_world_vocabulary_round_trips_through_the_trie() {
        let tok = Tokenizer::load_default(None).expect("run `make setup`");
        let actions = sim::action_space::global_actions(&sim::SimConfig::default()).unwrap();
        let trie = crate::trie::ActionTrie::build(
            &tok,
            &actions,
            crate::trie::ActionText::Call,
            crate::tokenizer::IM_END_ID,
            None,
            0,
        )
        .unwrap();
        assert_eq!(trie.actions().len(), actions.len());
        for (action, seq) in trie.actions().iter().zip(trie.sequences()) {
            let body: Vec<u32> = seq
                .iter()
                .copied()
                .filter(|&t| t != crate::tokenizer::IM_END_ID)
                .collect();
            assert_eq!(&tok.decode(&body).unwrap(), action);
        }
    }
}
