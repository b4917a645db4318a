//! `askact learner`: the learner process role. Trains the policy with PPO on the
//! envs of a source — the actors behind `actors::gather::Gather` (the real
//! system), or the in-crate toy task (a smoke test) — writing TensorBoard events,
//! a JSONL log and checkpoints into the run directory.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::Arc;

use serde::{Deserialize, Serialize};
use shm_schema::obs_flags;
use tch::{Device, Kind, Tensor};

use crate::agent::{Agent, Observation};
use crate::checkpoint;
use crate::metrics::{Metrics, MetricsError};
use crate::sim_source::{SimSourceConfig, SimSourceError, SimVecEnv};
use crate::tokenizer::{Tokenizer, TokenizerLoadError};
use crate::toy::NavToy;
use crate::train::{
    EnvError, EpisodeScore, StepFeedback, TrainError, Trainer, TrainerConfig, VecEnv,
};
use crate::weights::SaveWeightsError;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GatherSourceConfig {
    pub gather: actors::gather::GatherConfig,
    /// The action strings the grammar allows where an env's own are unknown (empty =
    /// the world's whole vocabulary, `sim::action_space`); actions invalid in a scene
    /// are counted no-ops, as the sim defines.
    pub valid_actions: Vec<String>,
    /// Give each env its own episode's valid actions: the learner rebuilds the actor's
    /// episode from the header's pool identity and replays the header's actions on a
    /// shadow `sim::Env` (the world is deterministic, answers do not change it).
    pub per_episode_actions: bool,
    /// The actors' world (`askact train` copies `[sim]` here).
    pub sim: sim::SimConfig,
}

impl Default for GatherSourceConfig {
    fn default() -> Self {
        Self {
            gather: actors::gather::GatherConfig::default(),
            valid_actions: Vec::new(),
            per_episode_actions: true,
            sim: sim::SimConfig::default(),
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
    /// Checkpoint every this many updates (0 = only at the end).
    pub checkpoint_every: u64,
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

impl Default for LearnerConfig {
    fn default() -> Self {
        Self {
            trainer: TrainerConfig::default(),
            source: EnvSource::Toy { n_envs: 8, seed: 0 },
            run_dir: PathBuf::from("runs/learner"),
            total_updates: 50,
            checkpoint_every: 25,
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
    Gather(#[from] actors::gather::GatherError),
    #[error(transparent)]
    ActionSpace(#[from] sim::action_space::ActionSpaceError),
    #[error(transparent)]
    Sim(#[from] SimSourceError),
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
    if cfg.threads > 0 {
        tch::set_num_threads(i32::try_from(cfg.threads).unwrap_or(i32::MAX));
    }
    tracing::info!(
        ?device,
        policy = %cfg.trainer.policy.name,
        threads = tch::get_num_threads(),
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
            // An empty list means the world's fixed vocabulary (the paper's predefined
            // skills plus templated questions): the fallback for envs whose own
            // episode the learner cannot rebuild.
            let valid_actions = if g.valid_actions.is_empty() {
                sim::action_space::global_actions(&g.sim)?
            } else {
                g.valid_actions.clone()
            };
            tracing::info!(actions = valid_actions.len(), "action vocabulary");
            let gather = actors::gather::Gather::new(g.gather.clone())?;
            // Subscribed now: tell the launcher it may start the actors (frames sent
            // before a subscriber exists are not replayed to it).
            let ready = cfg.run_dir.join(READY_FILE);
            if let Err(e) = std::fs::write(&ready, b"ready\n") {
                tracing::warn!(path = %ready.display(), "cannot write the ready marker: {e}");
            }
            let shadow_sim = g.per_episode_actions.then(|| g.sim.clone());
            let mut env = GatherEnv::new(
                gather,
                valid_actions,
                shadow_sim,
                cfg.trainer.policy.image_size,
            )?;
            train(&cfg, tokenizer, device, &mut env, None)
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

/// `given` may be a checkpoint file or a directory of them (the newest wins).
fn latest_checkpoint(given: &std::path::Path) -> PathBuf {
    if !given.is_dir() {
        return given.to_path_buf();
    }
    let mut files: Vec<PathBuf> = std::fs::read_dir(given)
        .map(|entries| {
            entries
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| {
                    p.file_name().and_then(|n| n.to_str()).is_some_and(|n| {
                        n.starts_with("checkpoint-") && n.ends_with(".safetensors")
                    })
                })
                .collect()
        })
        .unwrap_or_default();
    files.sort();
    files
        .pop()
        .unwrap_or_else(|| given.join("checkpoint-missing.safetensors"))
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
    let mut metrics = Metrics::create(&cfg.run_dir.join("tb"))?;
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
        let path = cfg.run_dir.join("checkpoints").join(format!(
            "checkpoint-{:06}.safetensors",
            trainer.counters.update
        ));
        checkpoint::save(trainer, &path, serde_json::Value::Null)?;
        tracing::info!(path = %path.display(), "checkpoint written");
        Ok(path)
    };
    let eval_every = match &cfg.source {
        EnvSource::Sim(s) => s.eval_every,
        _ => 0,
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
    while cfg.total_updates == 0 || trainer.counters.update < cfg.total_updates {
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
            Err(TrainError::Env(e)) if e.0.contains(BATCH_CHANGED) => {
                tracing::warn!(error = %e, "rollout dropped");
                continue;
            }
            Err(e) => return Err(e.into()),
        };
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
        if eval_every > 0 && trainer.counters.update % eval_every == 0 {
            evaluate(&trainer, &mut metrics)?;
        }
    }
    if last_checkpoint.is_none()
        || cfg.checkpoint_every == 0
        || trainer.counters.update % cfg.checkpoint_every != 0
    {
        last_checkpoint = Some(save(&trainer)?);
    }
    Ok(RunSummary {
        updates: trainer.counters.update,
        env_steps: trainer.counters.global_step,
        last_checkpoint,
    })
}

const BATCH_CHANGED: &str = "env batch changed";

/// The actors' envs as a `VecEnv`: one `wait_step` per step; reward and episode
/// flags of an action arrive in the header of the next observation.
pub struct GatherEnv {
    gather: actors::gather::Gather,
    valid_actions: Vec<String>,
    image_size: i64,
    /// (actor, env) → slot, fixed while the batch keeps its composition.
    keys: Vec<(u32, u32)>,
    instructions: HashMap<(u32, u32), String>,
    current: Option<Vec<Observation>>,
    feedback: Vec<StepFeedback>,
    /// Questions of each env's running episode, for ARS/QR.
    tallies: HashMap<(u32, u32), QuestionTally>,
    scores: Vec<Option<EpisodeScore>>,
    shadows: Option<Shadows>,
}

/// The learner's copies of the actors' episodes, kept only to know each env's valid
/// actions. An env whose episode cannot be rebuilt falls back to the global list.
struct Shadows {
    sim: sim::SimConfig,
    /// (split code, pool seed, pool size) → the pool, as the actor generated it.
    pools: HashMap<(u32, u64, u32), Vec<sim::EpisodeSpec>>,
    envs: HashMap<(u32, u32), sim::Env>,
    /// Why the last rebuild failed, reported once per distinct reason.
    reported: std::collections::HashSet<String>,
}

impl Shadows {
    /// Follows env `key` to the observation `h` and returns its valid actions.
    fn follow(&mut self, key: (u32, u32), h: &shm_schema::ObsHeader) -> Option<Vec<String>> {
        if h.flags & obs_flags::EPISODE_START != 0 {
            self.envs.remove(&key);
            match self.rebuild(h) {
                Ok(env) => {
                    self.envs.insert(key, env);
                }
                Err(reason) => {
                    if self.reported.insert(reason.clone()) {
                        tracing::warn!(%reason, "no per-episode actions; using the global list");
                    }
                    return None;
                }
            }
        } else if let Some(env) = self.envs.get_mut(&key) {
            let action = h.action().ok()?;
            if let sim::StepResult::NeedsJudge(_) = env.step(action) {
                let verdict = sim::Verdict {
                    answer: h.answer().unwrap_or_default().to_owned(),
                    useful: h.flags & obs_flags::QUESTION_USEFUL != 0,
                };
                env.complete_ask(&verdict);
            }
        }
        let actions = self.envs.get(&key)?.valid_actions();
        (!actions.is_empty()).then_some(actions)
    }

    fn rebuild(&mut self, h: &shm_schema::ObsHeader) -> Result<sim::Env, String> {
        let split = actors::env_source::split_of_code(h.split)
            .ok_or_else(|| format!("env without an episode spec (split code {})", h.split))?;
        let pool_key = (h.split, h.pool_seed, h.pool_size);
        if !self.pools.contains_key(&pool_key) {
            let pool = sim::generate_episodes(split, h.pool_size as usize, h.pool_seed, &self.sim)
                .map_err(|e| format!("regenerating the actor's pool: {e}"))?;
            self.pools.insert(pool_key, pool);
        }
        let spec = self
            .pools
            .get(&pool_key)
            .and_then(|pool| pool.get(h.pool_index as usize))
            .ok_or_else(|| format!("pool entry {} of {}", h.pool_index, h.pool_size))?;
        if actors::env_source::spec_hash(spec) != h.spec_hash {
            return Err("the rebuilt episode differs from the actor's (is [sim] the same?)".into());
        }
        sim::Env::new(spec, &self.sim).map_err(|e| format!("building the episode: {e}"))
    }
}

/// K of an env's running episode (from its first observation) and its questions so far.
#[derive(Debug, Clone, Copy, Default)]
struct QuestionTally {
    k: u32,
    asked: u32,
    useful: u32,
}

impl std::fmt::Debug for GatherEnv {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GatherEnv")
            .field("keys", &self.keys)
            .finish()
    }
}

impl GatherEnv {
    pub fn new(
        mut gather: actors::gather::Gather,
        valid_actions: Vec<String>,
        per_episode: Option<sim::SimConfig>,
        image_size: i64,
    ) -> Result<Self, RunError> {
        gather.wait_step()?;
        let mut env = Self {
            gather,
            valid_actions,
            image_size,
            keys: Vec::new(),
            instructions: HashMap::new(),
            current: None,
            feedback: Vec::new(),
            tallies: HashMap::new(),
            scores: Vec::new(),
            shadows: per_episode.map(|sim| Shadows {
                sim,
                pools: HashMap::new(),
                envs: HashMap::new(),
                reported: std::collections::HashSet::new(),
            }),
        };
        env.keys = env
            .gather
            .batch()
            .iter()
            .map(|e| (e.actor_id, e.env_id))
            .collect();
        env.read_batch().map_err(TrainError::from)?;
        Ok(env)
    }

    /// Turns the gathered batch into observations and the feedback of the last action.
    fn read_batch(&mut self) -> Result<(), EnvError> {
        let batch = self.gather.batch();
        let keys: Vec<(u32, u32)> = batch.iter().map(|e| (e.actor_id, e.env_id)).collect();
        if keys != self.keys {
            self.keys = keys;
            self.current = None;
            return Err(EnvError(format!(
                "{BATCH_CHANGED} ({} envs now)",
                self.keys.len()
            )));
        }
        let mut obs = Vec::with_capacity(batch.len());
        let mut feedback = Vec::with_capacity(batch.len());
        let mut scores = Vec::with_capacity(batch.len());
        for entry in &batch {
            let h = entry.header;
            let key = (entry.actor_id, entry.env_id);
            let has = |flag: u32| h.flags & flag != 0;
            // The action, flags and answer are the step that led here; K is the episode
            // the frame shows, which is already the next one on an episode's last obs.
            let tally = self.tallies.entry(key).or_default();
            if h.action().is_ok_and(|a| a.starts_with("ask(")) {
                tally.asked += 1;
                tally.useful += u32::from(has(obs_flags::QUESTION_USEFUL));
            }
            scores.push(has(obs_flags::DONE).then(|| {
                EpisodeScore::new(has(obs_flags::SUCCESS), tally.k, tally.asked, tally.useful)
            }));
            if has(obs_flags::EPISODE_START) {
                *tally = QuestionTally {
                    k: h.k,
                    ..QuestionTally::default()
                };
            }
            if has(obs_flags::EPISODE_START) {
                let text = h.instruction().map_err(|e| EnvError(e.to_string()))?;
                self.instructions.insert(key, text.to_owned());
            }
            let frame = frame_tensor(entry.rgb, h.height, h.width, self.image_size)?;
            obs.push(Observation {
                reset: has(obs_flags::EPISODE_START),
                instruction: self.instructions.get(&key).cloned().unwrap_or_default(),
                frame: Some(frame),
                feedback: if has(obs_flags::HAS_ANSWER) && !has(obs_flags::EPISODE_START) {
                    Some(h.answer().map_err(|e| EnvError(e.to_string()))?.to_owned())
                } else {
                    None
                },
                valid_actions: self
                    .shadows
                    .as_mut()
                    .and_then(|shadows| shadows.follow(key, h))
                    .unwrap_or_else(|| self.valid_actions.clone()),
                perception: None,
            });
            feedback.push(StepFeedback {
                reward: h.reward,
                done: has(obs_flags::DONE),
                truncated: has(obs_flags::TRUNCATED),
                success: has(obs_flags::SUCCESS),
            });
        }
        self.current = Some(obs);
        self.feedback = feedback;
        self.scores = scores;
        Ok(())
    }
}

/// RGB `H×W×3` bytes → uint8 `[3, S, S]`, resized when the actor renders another size.
fn frame_tensor(rgb: &[u8], height: u32, width: u32, size: i64) -> Result<Tensor, EnvError> {
    let (h, w) = (i64::from(height), i64::from(width));
    if rgb.len() as i64 != h * w * 3 {
        return Err(EnvError(format!(
            "frame of {} bytes for {h}×{w}×3",
            rgb.len()
        )));
    }
    // One copy out of shared memory: the sample is released when the actions go out,
    // and stored contexts keep the frame for the PPO update.
    let t = Tensor::from_slice(rgb).view([h, w, 3]).permute([2, 0, 1]);
    if h == size && w == size {
        return Ok(t.contiguous());
    }
    let resized = t
        .unsqueeze(0)
        .to_kind(Kind::Float)
        .upsample_bilinear2d([size, size], false, None, None)
        .squeeze_dim(0)
        .round()
        .clamp(0.0, 255.0)
        .to_kind(Kind::Uint8);
    Ok(resized)
}

impl VecEnv for GatherEnv {
    fn n_envs(&self) -> usize {
        self.keys.len()
    }

    fn observe(&mut self) -> Result<Vec<Observation>, EnvError> {
        if self.current.is_none() {
            self.gather
                .wait_step()
                .map_err(|e| EnvError(e.to_string()))?;
            self.read_batch()?;
        }
        // Observations are rebuilt from the held batch so repeated calls agree.
        let current = self
            .current
            .as_ref()
            .map(|obs| obs.iter().map(Observation::shallow_clone).collect());
        current.ok_or_else(|| EnvError("no batch".into()))
    }

    fn step(&mut self, actions: &[String]) -> Result<Vec<StepFeedback>, EnvError> {
        let outs: Vec<actors::gather::ActionOut> = self
            .keys
            .iter()
            .zip(actions)
            .map(|(&(actor_id, env_id), action)| actors::gather::ActionOut {
                actor_id,
                env_id,
                action: action.clone(),
                ..Default::default()
            })
            .collect();
        self.gather
            .publish_actions(&outs)
            .map_err(|e| EnvError(e.to_string()))?;
        self.current = None;
        self.gather
            .wait_step()
            .map_err(|e| EnvError(e.to_string()))?;
        self.read_batch()?;
        Ok(std::mem::take(&mut self.feedback))
    }

    fn episode_scores(&mut self) -> Vec<Option<EpisodeScore>> {
        std::mem::take(&mut self.scores)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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

    /// The learner's shadow of an actor's episode offers exactly the actor's valid
    /// actions at every step, questions included, from the header alone.
    #[test]
    fn shadow_envs_follow_the_actors_episodes_exactly() {
        let cfg = sim::SimConfig::default();
        let pool = sim::generate_episodes(sim::Split::Train, 6, 7, &cfg).unwrap();
        let mut shadows = Shadows {
            sim: cfg.clone(),
            pools: HashMap::new(),
            envs: HashMap::new(),
            reported: std::collections::HashSet::new(),
        };
        let mut asked = 0;
        for (index, spec) in pool.iter().enumerate() {
            let mut env = sim::Env::new(spec, &cfg).unwrap();
            let mut h = shm_schema::ObsHeader {
                flags: obs_flags::EPISODE_START,
                split: actors::env_source::split_code(sim::Split::Train),
                pool_seed: 7,
                pool_size: 6,
                pool_index: index as u32,
                spec_hash: actors::env_source::spec_hash(spec),
                ..Default::default()
            };
            assert_eq!(shadows.follow((0, 1), &h), Some(env.valid_actions()));
            for _ in 0..30 {
                let action = env.expert_action();
                let (done, verdict) = match env.step(&action) {
                    sim::StepResult::Done(o) => (o.done, None),
                    sim::StepResult::NeedsJudge(ctx) => {
                        let verdict = sim::oracle_judge(&ctx);
                        (env.complete_ask(&verdict).done, Some(verdict))
                    }
                };
                if done {
                    break;
                }
                h.flags = 0;
                shm_schema::write_text(&mut h.action, &mut h.action_len, &action);
                if let Some(v) = verdict {
                    asked += 1;
                    shm_schema::write_text(&mut h.answer, &mut h.answer_len, &v.answer);
                    if v.useful {
                        h.flags |= obs_flags::QUESTION_USEFUL;
                    }
                }
                assert_eq!(
                    shadows.follow((0, 1), &h),
                    Some(env.valid_actions()),
                    "episode {index} after {action}"
                );
            }
        }
        assert!(asked > 0, "the expert asked no question in 6 episodes");
        // An episode that does not rebuild (another world) falls back, and says why once.
        let mut h = shm_schema::ObsHeader {
            flags: obs_flags::EPISODE_START,
            split: actors::env_source::split_code(sim::Split::Train),
            pool_seed: 7,
            pool_size: 6,
            spec_hash: 1,
            ..Default::default()
        };
        assert_eq!(shadows.follow((0, 2), &h), None);
        h.flags = 0;
        assert_eq!(shadows.follow((0, 2), &h), None);
        assert_eq!(shadows.reported.len(), 1);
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
        let summary = run(cfg).unwrap();
        assert_eq!(summary.updates, 3);
        assert_eq!(summary.env_steps, 3 * 3 * 4);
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

    #[test]
    fn frames_are_resized_to_the_policy_input() {
        let rgb = vec![200u8; 6 * 4 * 3];
        let t = frame_tensor(&rgb, 6, 4, 8).unwrap();
        assert_eq!(t.size(), [3, 8, 8]);
        assert_eq!(t.kind(), Kind::Uint8);
        assert_eq!(t.int64_value(&[0, 3, 3]), 200);
        assert!(frame_tensor(&rgb, 5, 4, 8).is_err());
    }
}
