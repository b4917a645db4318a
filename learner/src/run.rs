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

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GatherSourceConfig {
    pub gather: actors::gather::GatherConfig,
    /// The action strings the grammar allows. The observation header does not
    /// carry each episode's valid actions yet, so one list serves every env
    /// (actions invalid in a scene are counted no-ops, as the sim defines).
    pub valid_actions: Vec<String>,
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
    tracing::info!(?device, policy = %cfg.trainer.policy.name, "learner starting");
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
            // skills plus templated questions); per-episode lists are not on the wire.
            let valid_actions = if g.valid_actions.is_empty() {
                sim::action_space::global_actions(&sim::SimConfig::default())?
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
            let mut env = GatherEnv::new(gather, valid_actions, cfg.trainer.policy.image_size)?;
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
    let summary = crate::sim_source::evaluate(&trainer.policy, tokenizer, &mut env, true, 0)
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
        let summary =
            crate::sim_source::evaluate(&trainer.policy, tokenizer.clone(), eval_env, true, 0)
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
        Ok(())
    };
    if eval_every > 0 {
        evaluate(&trainer, &mut metrics)?;
    }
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
            Ok(stats) => stats,
            Err(TrainError::Update(e)) => {
                // Reported once here; the weights are still finite, so go on.
                tracing::error!(error = %e, "PPO update skipped");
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
            sps = stats.rollout.sps,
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
                valid_actions: self.valid_actions.clone(),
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
        let current = self.current.as_ref().map(|obs| {
            obs.iter()
                .map(|o| Observation {
                    reset: o.reset,
                    instruction: o.instruction.clone(),
                    frame: o.frame.as_ref().map(Tensor::shallow_clone),
                    feedback: o.feedback.clone(),
                    valid_actions: o.valid_actions.clone(),
                    perception: o.perception.clone(),
                })
                .collect()
        });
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
        let trie =
            crate::trie::ActionTrie::build(&tok, &actions, crate::tokenizer::IM_END_ID, None, 0)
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
