//! The synchronous training loop: `rollout_len` batched policy steps over a
//! `VecEnv`, then one PPO update. Owns the model, optimizer, RNGs and counters —
//! everything a checkpoint must hold.

use std::collections::BTreeMap;
use std::sync::Arc;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::nn::VarStore;
use tch::Device;

use crate::agent::{ActError, Agent, AgentConfig, Observation};
use crate::optim::Adam;
use crate::policy::{Policy, PolicyConfig, PolicyConfigError};
use crate::ppo::{self, PpoConfig, Transition, UpdateError, UpdateStats};
use crate::tokenizer::{EncodeError, Tokenizer};

mod collect;
mod overlap;

use collect::Collector;
pub use overlap::OverlapStats;

/// Matrices this tall are the token embedding (no other weight comes close).
const LAZY_MIN_ROWS: i64 = 65_536;

/// What an env reports after one action.
#[derive(Debug, Clone, Default)]
pub struct StepFeedback {
    pub reward: f32,
    pub done: bool,
    pub truncated: bool,
    pub success: bool,
}

fn is_zero_usize(x: &usize) -> bool {
    *x == 0
}

impl TrainerConfig {
    /// Env steps per env in the rollout that update `u` trains on.
    pub fn rollout_len_at(&self, u: u64) -> usize {
        if u < self.warm_start_updates && self.warm_start_rollout_len > 0 {
            self.warm_start_rollout_len
        } else {
            self.ppo.rollout_len
        }
    }

    /// The update count at which `total_env_steps` env steps are reached, from update
    /// `update` at `global_step`, with `n_envs` envs (cloning and PPO rollouts may differ
    /// in length).
    pub fn updates_for_steps(
        &self,
        total_env_steps: u64,
        update: u64,
        global_step: u64,
        n_envs: usize,
    ) -> u64 {
        let per = |u: u64| (n_envs * self.rollout_len_at(u)).max(1) as u64;
        let mut left = total_env_steps.saturating_sub(global_step);
        let cloning = self.warm_start_updates.saturating_sub(update);
        let cloning_steps = cloning.saturating_mul(per(update));
        if left <= cloning_steps {
            return update + left.div_ceil(per(update));
        }
        left -= cloning_steps;
        let after = update + cloning;
        after + left.div_ceil(per(after))
    }
}

#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// The set of envs behind the batch changed mid-rollout (an actor joined, left or
    /// restarted): the rollout is dropped and collection starts again.
    #[error("env batch changed ({envs} envs now)")]
    BatchChanged { envs: usize },
    #[error("env batch failed: {0}")]
    Failed(String),
    /// A stop was requested (SIGINT/SIGTERM) while waiting on the envs: the rollout in
    /// flight is dropped and the run ends with a checkpoint.
    #[error("stop requested while waiting on the envs")]
    Interrupted,
}

/// A batch of envs stepped in lock-step (in-process sims, the toy task, or the
/// actors behind the gather loop).
pub trait VecEnv {
    fn n_envs(&self) -> usize;
    /// Observations for the next decision; calling it again before `step` returns
    /// the same ones. After an episode ends, the env has already reset and the
    /// observation has `reset = true`.
    fn observe(&mut self) -> Result<Vec<Observation>, EnvError>;
    /// The final observation of each env whose last step was truncated (for
    /// bootstrapping); None where it was not, or where the env cannot say.
    fn final_observations(&mut self) -> Vec<Option<Observation>> {
        (0..self.n_envs()).map(|_| None).collect()
    }
    fn step(&mut self, actions: &[String]) -> Result<Vec<StepFeedback>, EnvError>;
    /// The paper's question metrics of each env whose episode the last `step` ended,
    /// where the env knows K and which questions were useful; empty where it cannot say.
    fn episode_scores(&mut self) -> Vec<Option<EpisodeScore>> {
        Vec::new()
    }
    /// What a privileged expert would do now in each env (for a cloning warm
    /// start); None where the env has no expert.
    fn expert_actions(&self) -> Option<Vec<String>> {
        None
    }
    /// The source's own running counters (frames per actor, cut episodes, actors
    /// that died), logged with every update under `env/`; empty where it has none.
    fn counters(&self) -> BTreeMap<String, f64> {
        BTreeMap::new()
    }
}

/// ARS and QR of one finished episode (paper §5 metrics).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeScore {
    pub ars: f64,
    pub qr: f64,
}

impl EpisodeScore {
    /// ARS = success / (1 + |q_relevant − K| + q_irrelevant); QR = asked / max(K, 1).
    pub fn new(success: bool, k: u32, asked: u32, useful: u32) -> Self {
        let useful = useful.min(asked);
        Self {
            ars: sim::score::ars(success, k, useful, asked - useful),
            qr: sim::score::question_ratio(asked, k),
        }
    }
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainerConfig {
    pub policy: PolicyConfig,
    pub ppo: PpoConfig,
    pub agent: AgentConfig,
    pub seed: u64,
    /// The first this many updates clone the env's expert (log-likelihood of
    /// its actions, plus the value loss) instead of PPO: a warm start standing
    /// in for the pretrained MLLM the paper fine-tunes. 0 = PPO from the start.
    pub warm_start_updates: u64,
    /// Env steps per env in each cloning update's rollout (0 = `ppo.rollout_len`), so
    /// a run can clone on short rollouts and run PPO on long ones (rung 2: 8 and 64).
    #[serde(skip_serializing_if = "is_zero_usize")]
    pub warm_start_rollout_len: usize,
    /// Minibatches per epoch of a cloning update (0 = `ppo.num_minibatches`), so a PPO
    /// setting does not also change the cloning.
    #[serde(skip_serializing_if = "is_zero_usize")]
    pub warm_start_num_minibatches: usize,
    /// `ppo.value_grad_to_trunk` while cloning (None = PPO's). Rung 3 clones only with it
    /// off: the value loss of its long, many-subgoal episodes swamped the label NLL in
    /// the shared trunk (docs/experiments/2026-12-25-l3-the-value-loss-blocks-cloning.md).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub warm_start_value_grad_to_trunk: Option<bool>,
    /// Then this many updates train only the value head on the policy's own
    /// returns (the cloned critic learnt the expert's), before PPO.
    pub value_warmup_updates: u64,
    /// Adam's learning rate while cloning (None = `ppo.learning_rate`).
    pub warm_start_learning_rate: Option<f64>,
    /// If set, the cloning learning rate falls linearly to this over the warm start
    /// (a constant rate kept the held-out success swinging by ±10 points between evaluations).
    pub warm_start_final_learning_rate: Option<f64>,
    /// Whose actions the warm start executes.
    pub warm_start_mode: WarmStart,
    /// With `dagger`: the expert alone acts (plain cloning) for this many
    /// updates; then the share of steps it acts on falls linearly from 1 to 0
    /// over `dagger_beta_updates` updates (0 = at once), and the policy acts.
    pub dagger_start_update: u64,
    pub dagger_beta_updates: u64,
    /// Keep Adam's moments across the phase switches (cloning → critic → PPO)
    /// instead of starting each phase with a fresh Adam.
    pub keep_adam_moments: bool,
    /// Collect the next rollout while the update runs, with a copy of the weights from
    /// before that update (a policy exactly one update stale; see `train::overlap`).
    /// Off: collect, then update (the paper's synchronous DD-PPO).
    pub overlap_collection: bool,
    /// Keep subnormal floats. Off (the default), the learner's threads flush them to zero
    /// (`denormal::flush_denormals`): x86 computes on them in a slow path, and values
    /// below 1.2e-38 make no difference to training.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub keep_denormals: bool,
}

impl TrainerConfig {
    /// The learner path askact had before the throughput work, for the bench's
    /// baseline: each env's trie rebuilt at every step, a decoder forward per decoded
    /// token, dense embedding gradients with dense Adam on them, and a decoder row per
    /// step of shuffled minibatches (the defaults of `configs/default.toml` then).
    pub fn todays_path(&self) -> Self {
        let mut cfg = self.clone();
        cfg.agent.cache_tries = false;
        cfg.agent.feed_forced_runs = false;
        cfg.ppo.sparse_embedding_grad = false;
        cfg.ppo.lazy_embedding = false;
        cfg.ppo.minibatch_by_env = false;
        cfg.ppo.bucket_min_fill = 0.0;
        cfg.keep_denormals = true;
        cfg
    }

    /// The update settings for `objective`: PPO's, with the cloning minibatch count and
    /// value-gradient setting when cloning.
    pub fn ppo_for(&self, objective: ppo::Objective) -> std::borrow::Cow<'_, PpoConfig> {
        let minibatches = Some(self.warm_start_num_minibatches).filter(|&n| n > 0);
        let cloning = objective == ppo::Objective::Clone;
        if !cloning || (minibatches.is_none() && self.warm_start_value_grad_to_trunk.is_none()) {
            return std::borrow::Cow::Borrowed(&self.ppo);
        }
        let mut cfg = self.ppo.clone();
        cfg.num_minibatches = minibatches.unwrap_or(cfg.num_minibatches);
        cfg.value_grad_to_trunk = self
            .warm_start_value_grad_to_trunk
            .unwrap_or(cfg.value_grad_to_trunk);
        std::borrow::Cow::Owned(cfg)
    }

    /// The cloning learning rate at update `u` (< `warm_start_updates`).
    pub fn warm_start_lr(&self, u: u64) -> f64 {
        let start = self
            .warm_start_learning_rate
            .unwrap_or(self.ppo.learning_rate);
        match self.warm_start_final_learning_rate {
            Some(end) if self.warm_start_updates > 1 => {
                let t = u as f64 / (self.warm_start_updates - 1) as f64;
                start + (end - start) * t.min(1.0)
            }
            _ => start,
        }
    }
}

/// How the warm-start updates collect their data.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WarmStart {
    /// The expert acts and its actions are cloned (states the expert visits).
    #[default]
    Clone,
    /// DAgger (Ross et al. 2011): a mixture of expert and policy acts, and
    /// every step is labelled with the expert's action in that state, so the
    /// policy also learns to recover from its own mistakes.
    Dagger,
}

/// Who acts while collecting, and whether steps get expert labels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Steering {
    /// Probability that a step executes the expert's action.
    pub expert_share: f64,
    /// Record the expert's action as each step's label.
    pub label: bool,
}

impl Steering {
    pub const POLICY: Steering = Steering {
        expert_share: 0.0,
        label: false,
    };
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Counters {
    pub update: u64,
    pub global_step: u64,
    pub episodes: u64,
}

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error(transparent)]
    Config(#[from] PolicyConfigError),
    #[error(transparent)]
    Tokenizer(#[from] EncodeError),
    #[error(transparent)]
    Act(#[from] ActError),
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error(transparent)]
    Update(#[from] UpdateError),
    #[error("env batch has {got} envs, the trainer was built for {expected}")]
    EnvCount { got: usize, expected: usize },
    #[error("warm_start_updates is {updates}, but this env source has no expert to clone")]
    NoExpert { updates: u64 },
    /// Copying the weights into the KL reference or the acting copy failed.
    #[error("cannot copy the policy's weights into a frozen copy: {0}")]
    WeightCopy(String),
    #[error(
        "overlap_collection collects every rollout at ppo.rollout_len ({ppo}); \
         warm_start_rollout_len {warm} would differ"
    )]
    OverlapRolloutLen { warm: usize, ppo: usize },
    #[error(
        "the bench's paths would time rollouts of {candidate} and {baseline} steps per env; \
         a ratio needs the same work"
    )]
    BenchShape { candidate: usize, baseline: usize },
}

/// Episode outcomes seen during one rollout.
#[derive(Debug, Clone, Default, Serialize)]
pub struct RolloutStats {
    pub episodes: usize,
    pub successes: usize,
    pub mean_return: f64,
    pub mean_length: f64,
    pub steps: usize,
    /// Tokens per decision's context (visual tokens included) plus its action: what the
    /// update's cost grows with, so benches can compare workloads.
    pub mean_context_tokens: f64,
    pub sps: f64,
    /// Means over the finished episodes whose env reports [`EpisodeScore`]s.
    pub ars: Option<f64>,
    pub qr: Option<f64>,
    /// Share of the policy's own (unforced) actions equal to the expert's
    /// label; None without labels.
    pub expert_agreement: Option<f64>,
    /// Where the rollout's wall time went, in seconds.
    pub perf: RolloutPerf,
}

/// Seconds of one rollout by phase (`perf/*` scalars).
#[derive(Debug, Clone, Default, Serialize)]
pub struct RolloutPerf {
    /// The policy choosing actions (tries, batched decoder steps, sampling).
    pub act_s: f64,
    /// CPU seconds of the learner's thread in `act_s` (below it: waiting for a core).
    pub act_cpu_s: f64,
    /// `observe` and `step` of the env source (sim, actors behind the gather).
    pub env_s: f64,
    /// Values of final and next observations (bootstrapping).
    pub bootstrap_s: f64,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct IterationStats {
    pub rollout: RolloutStats,
    pub update: UpdateStats,
    pub counters: Counters,
    /// Env steps over wall time since this trainer started (CleanRL's `SPS`: rollouts,
    /// updates, evaluations and checkpoints all count); `rollout.sps` is the rollout alone.
    pub sps: f64,
    /// Seconds of the whole iteration (rollout and update).
    pub iteration_s: f64,
    /// CPU seconds of the calling thread in the iteration (with `overlap_collection`, the
    /// collecting thread's; the update's own is `update.perf.cpu_s`).
    pub iteration_cpu_s: f64,
    /// The update's phase: "clone" (the expert acts and is cloned), "critic" (the
    /// value head alone) or "ppo". While cloning, the rollout's success is the expert's.
    pub phase: &'static str,
    /// With `overlap_collection`: the staleness and where the overlapped time went.
    pub overlap: Option<OverlapStats>,
    /// The env source's counters after this iteration ([`VecEnv::counters`]).
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub env: BTreeMap<String, f64>,
}

fn phase_name(objective: ppo::Objective) -> &'static str {
    match objective {
        ppo::Objective::Clone => "clone",
        ppo::Objective::Value => "critic",
        ppo::Objective::Ppo => "ppo",
    }
}

pub struct Trainer {
    pub cfg: TrainerConfig,
    pub vs: VarStore,
    pub policy: Policy,
    pub adam: Adam,
    pub agent: Agent,
    /// Action sampling.
    pub sample_rng: ChaCha8Rng,
    /// Minibatch shuffling.
    pub shuffle_rng: ChaCha8Rng,
    pub counters: Counters,
    episode_return: Vec<f64>,
    episode_len: Vec<u64>,
    /// When the first iteration began, and the step count then (a resume starts the
    /// clock anew): the origin of CleanRL's SPS.
    clock: Option<(std::time::Instant, u64)>,
    /// A frozen copy of the policy PPO started from, for `ppo.ref_kl_coef`; taken at
    /// the first PPO update and kept in checkpoints, so a resumed run keeps its anchor.
    pub(crate) reference: Option<(VarStore, Policy)>,
    /// With `overlap_collection`: the weights that collect while an update runs, the
    /// rollout they collected for the next update, and how often the bound held one back.
    acting: Option<(VarStore, Policy)>,
    pending: Option<overlap::Pending>,
    overlap_blocked: u64,
}

impl std::fmt::Debug for Trainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Trainer")
            .field("cfg", &self.cfg)
            .field("counters", &self.counters)
            .finish()
    }
}

impl Trainer {
    /// Fresh weights from `cfg.seed` (same seed → same bytes).
    pub fn new(
        cfg: TrainerConfig,
        tokenizer: Arc<Tokenizer>,
        n_envs: usize,
        device: Device,
    ) -> Result<Self, TrainError> {
        let warm = cfg.warm_start_rollout_len;
        if cfg.overlap_collection && warm > 0 && warm != cfg.ppo.rollout_len {
            return Err(TrainError::OverlapRolloutLen {
                warm,
                ppo: cfg.ppo.rollout_len,
            });
        }
        let vs = VarStore::new(device);
        let mut policy = Policy::build_seeded(&vs.root(), &cfg.policy, cfg.seed as i64)?;
        policy
            .language_model
            .set_sparse_grads(cfg.ppo.sparse_embedding_grad);
        let mut adam = Adam::new(&vs, cfg.ppo.learning_rate, cfg.ppo.adam_eps);
        if cfg.ppo.lazy_embedding {
            adam.lazy_min_rows = Some(LAZY_MIN_ROWS);
        }
        let agent = Agent::new(&policy, tokenizer, n_envs, cfg.agent.clone())?;
        Ok(Self {
            sample_rng: ChaCha8Rng::seed_from_u64(cfg.seed),
            shuffle_rng: ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x5eed_5eed),
            vs,
            policy,
            adam,
            agent,
            counters: Counters::default(),
            episode_return: vec![0.0; n_envs],
            episode_len: vec![0; n_envs],
            clock: None,
            reference: None,
            acting: None,
            pending: None,
            overlap_blocked: 0,
            cfg,
        })
    }

    /// The collection error an overlapped iteration kept for the next call, when the run
    /// ends before that call (a stop, or the last update).
    pub fn take_pending_error(&mut self) -> Option<TrainError> {
        match self.pending.take() {
            Some(overlap::Pending {
                rollout: Err(e), ..
            }) => Some(e),
            other => {
                self.pending = other;
                None
            }
        }
    }

    /// Re-sizes the per-env episode bookkeeping (after the agent was rebuilt).
    pub fn resize_envs(&mut self, n: usize) {
        self.episode_return = vec![0.0; n];
        self.episode_len = vec![0; n];
        // A rollout of the old batch cannot be trained with the new agent's contexts; a
        // failed collection's error is kept for the next call.
        self.pending = self.pending.take().filter(|p| p.rollout.is_err());
    }

    /// One rollout of `rollout_len` steps; returns the transitions (time-major)
    /// and the bootstrap values of the observations after the last step.
    pub fn collect(
        &mut self,
        env: &mut dyn VecEnv,
    ) -> Result<(Vec<Transition>, Vec<f32>, RolloutStats), TrainError> {
        self.collect_as(env, Steering::POLICY)
    }

    /// [`Trainer::collect`], with the env's expert acting or labelling as
    /// `steer` says.
    pub(crate) fn collect_as(
        &mut self,
        env: &mut dyn VecEnv,
        steer: Steering,
    ) -> Result<(Vec<Transition>, Vec<f32>, RolloutStats), TrainError> {
        let mut collector = Collector {
            cfg: &self.cfg,
            rollout_len: self.cfg.rollout_len_at(self.counters.update),
            agent: &mut self.agent,
            sample_rng: &mut self.sample_rng,
            episode_return: &mut self.episode_return,
            episode_len: &mut self.episode_len,
            counters: &mut self.counters,
        };
        collector.collect(&self.policy, env, steer)
    }

    /// Collects one rollout and runs the PPO update on it.
    pub fn iterate(&mut self, env: &mut dyn VecEnv) -> Result<IterationStats, TrainError> {
        // Per iteration, not once: two trainers may take turns on one thread (the bench).
        crate::denormal::flush_denormals(!self.cfg.keep_denormals);
        if self.cfg.overlap_collection {
            return self.iterate_overlapped(env);
        }
        let begun = std::time::Instant::now();
        let cpu_begun = crate::cputime::thread_cpu_s();
        let (started, steps_then) = *self.clock.get_or_insert((begun, self.counters.global_step));
        let u = self.counters.update;
        let (steps, next_values, rollout) = self.collect_as(env, self.steer_at(u))?;
        let objective = self.prepare_update(u)?;
        let n = self.agent.n_envs();
        let (adv, ret) = ppo::compute_gae(
            &steps,
            n,
            &next_values,
            self.cfg.ppo.gamma,
            self.cfg.ppo.gae_lambda,
        );
        let update = self.update_on(&steps, &adv, &ret, objective)?;
        self.counters.update += 1;
        Ok(IterationStats {
            rollout,
            update,
            counters: self.counters,
            sps: self.counters.global_step.saturating_sub(steps_then) as f64
                / started.elapsed().as_secs_f64().max(1e-9),
            iteration_s: begun.elapsed().as_secs_f64(),
            iteration_cpu_s: crate::cputime::thread_cpu_s() - cpu_begun,
            phase: phase_name(objective),
            overlap: None,
            env: BTreeMap::new(),
        })
    }

    /// What update `u` trains: cloning, the critic alone, or PPO.
    fn objective_at(&self, u: u64) -> ppo::Objective {
        if u < self.cfg.warm_start_updates {
            ppo::Objective::Clone
        } else if u < self.cfg.warm_start_updates + self.cfg.value_warmup_updates {
            ppo::Objective::Value
        } else {
            ppo::Objective::Ppo
        }
    }

    /// Who acts in the rollout that update `u` trains on.
    fn steer_at(&self, u: u64) -> Steering {
        match (self.objective_at(u), self.cfg.warm_start_mode) {
            (ppo::Objective::Clone, WarmStart::Clone) => Steering {
                expert_share: 1.0,
                label: false,
            },
            (ppo::Objective::Clone, WarmStart::Dagger) => Steering {
                expert_share: self.dagger_beta(u),
                label: true,
            },
            (objective, _) => Steering {
                expert_share: 0.0,
                label: objective == ppo::Objective::Ppo && self.cfg.ppo.bc_coef > 0.0,
            },
        }
    }

    /// Sets Adam up for update `u` (a fresh Adam at each phase, the phase's rate) and
    /// takes the KL reference at the first PPO update; returns what `u` trains.
    fn prepare_update(&mut self, u: u64) -> Result<ppo::Objective, TrainError> {
        let objective = self.objective_at(u);
        let ends_warm = self.cfg.warm_start_updates + self.cfg.value_warmup_updates;
        if u > 0
            && (u == self.cfg.warm_start_updates || u == ends_warm)
            && !self.cfg.keep_adam_moments
        {
            self.adam.reset_moments();
        }
        self.adam.lr = if objective == ppo::Objective::Clone {
            self.cfg.warm_start_lr(u)
        } else if objective == ppo::Objective::Ppo && self.cfg.ppo.lr_warmup_updates > 0 {
            let into = (u - ends_warm + 1) as f64 / self.cfg.ppo.lr_warmup_updates as f64;
            self.cfg.ppo.learning_rate * into.min(1.0)
        } else {
            self.cfg.ppo.learning_rate
        };
        if objective == ppo::Objective::Ppo
            && self.cfg.ppo.ref_kl_coef > 0.0
            && self.reference.is_none()
        {
            self.reference = Some(self.frozen_copy()?);
        }
        Ok(objective)
    }

    /// The policy's weights now, in a VarStore of their own that nothing trains.
    pub(crate) fn frozen_copy(&self) -> Result<(VarStore, Policy), TrainError> {
        let mut vs = VarStore::new(self.policy.device);
        // Seeded, so building it leaves libtorch's global generator alone.
        let policy = Policy::build_seeded(&vs.root(), &self.cfg.policy, 0)?;
        tch::no_grad(|| vs.copy(&self.vs)).map_err(|e| TrainError::WeightCopy(e.to_string()))?;
        vs.freeze();
        Ok((vs, policy))
    }

    /// The share of steps the expert acts on in DAgger update `u`.
    fn dagger_beta(&self, u: u64) -> f64 {
        let start = self.cfg.dagger_start_update;
        if u < start {
            return 1.0;
        }
        let over = self.cfg.dagger_beta_updates;
        let since = u - start;
        if since >= over {
            0.0
        } else {
            1.0 - since as f64 / over as f64
        }
    }

    /// One update of `objective` on `steps`, with this trainer's optimiser,
    /// config and shuffling.
    pub fn update_on(
        &mut self,
        steps: &[Transition],
        advantages: &[f32],
        returns: &[f32],
        objective: ppo::Objective,
    ) -> Result<UpdateStats, UpdateError> {
        ppo::update(
            &self.policy,
            &mut self.adam,
            steps,
            advantages,
            returns,
            &self.cfg.ppo_for(objective),
            objective,
            self.reference.as_ref().map(|(_, p)| p),
            &mut self.shuffle_rng,
        )
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::toy::NavToy;

    /// Parsed once per test binary: tokenizer.json is 7 MB, and dozens of tests use it.
    pub(crate) fn tokenizer() -> Arc<Tokenizer> {
        static TOKENIZER: std::sync::OnceLock<Arc<Tokenizer>> = std::sync::OnceLock::new();
        TOKENIZER
            .get_or_init(|| {
                Arc::new(
                    Tokenizer::load_default(None)
                        .expect("run `make setup` for the Qwen2 tokenizer"),
                )
            })
            .clone()
    }

    /// Credit assignment over two steps: the first action is only paid
    /// through the value of the second state (GAE with a bootstrap), so a sign
    /// or indexing error in the multi-step maths keeps this near chance (1/9).
    #[test]
    fn ppo_learns_the_two_step_fetch_toy_task() {
        tch::set_num_threads(1);
        let n_envs = 8;
        let mut trainer = Trainer::new(toy_config(0), tokenizer(), n_envs, Device::Cpu).unwrap();
        let mut env = crate::toy::FetchToy::new(n_envs, 3, 7);
        let mut curve = Vec::new();
        for _ in 0..150 {
            let stats = trainer.iterate(&mut env).unwrap();
            curve.push(stats.rollout.successes as f64 / stats.rollout.episodes.max(1) as f64);
            let n = curve.len();
            if n >= 5 && curve[n - 5..].iter().sum::<f64>() / 5.0 >= 0.85 {
                break;
            }
        }
        let n = curve.len();
        eprintln!(
            "fetch success per update: {curve:?} ({} env steps)",
            trainer.counters.global_step
        );
        assert!(
            curve[..3].iter().sum::<f64>() / 3.0 < 0.3,
            "starts near chance: {curve:?}"
        );
        let last5 = curve[n - 5..].iter().sum::<f64>() / 5.0;
        assert!(
            last5 >= 0.85,
            "success {last5} after {} steps",
            trainer.counters.global_step
        );
    }

    pub(crate) fn toy_config(seed: u64) -> TrainerConfig {
        let mut cfg = TrainerConfig {
            seed,
            ..Default::default()
        };
        cfg.ppo.rollout_len = 8;
        cfg.ppo.learning_rate = 1e-3;
        cfg.ppo.max_grad_norm = 0.5;
        cfg
    }

    /// PPO correctness: chance (1/6) to ≥ 95% success on the one-step nav task.
    #[test]
    fn episode_score_follows_the_paper() {
        // K = 1, one useful question: perfect.
        assert_eq!(EpisodeScore::new(true, 1, 1, 1).ars, 1.0);
        // One useful and one irrelevant question: 1 / (1 + 0 + 1).
        assert_eq!(EpisodeScore::new(true, 1, 2, 1).ars, 0.5);
        // No question where one was needed: 1 / (1 + 1).
        let s = EpisodeScore::new(true, 1, 0, 0);
        assert_eq!((s.ars, s.qr), (0.5, 0.0));
        // Failure scores 0 whatever was asked; QR counts questions over max(K, 1).
        let s = EpisodeScore::new(false, 0, 3, 0);
        assert_eq!((s.ars, s.qr), (0.0, 3.0));
    }

    #[test]
    fn ppo_learns_the_nav_toy_task() {
        ppo_learns_the_nav_toy_task_with(toy_config(0));
    }

    /// The same with the ratio over whole actions (`ppo.action_logprob = "action_sum"`).
    #[test]
    fn ppo_on_whole_action_log_probs_learns_the_nav_toy_task() {
        let mut cfg = toy_config(0);
        cfg.ppo.action_logprob = ppo::ActionLogprob::ActionSum;
        ppo_learns_the_nav_toy_task_with(cfg);
    }

    /// `target_kl` ends an update after the epoch that passed it; `lr_warmup_updates`
    /// ramps PPO's rate linearly from the phase's first update.
    #[test]
    fn target_kl_stops_epochs_and_the_ppo_rate_warms_up() {
        tch::set_num_threads(1);
        let mut cfg = toy_config(0);
        cfg.ppo.update_epochs = 3;
        cfg.ppo.lr_warmup_updates = 4;
        let lr = cfg.ppo.learning_rate;
        let mut trainer = Trainer::new(cfg.clone(), tokenizer(), 4, Device::Cpu).unwrap();
        let mut env = NavToy::new(4, 1);
        let first = trainer.iterate(&mut env).unwrap().update;
        assert_eq!(first.epochs, 3);
        assert!((first.learning_rate - lr / 4.0).abs() < 1e-12);
        let second = trainer.iterate(&mut env).unwrap().update;
        assert!((second.learning_rate - lr / 2.0).abs() < 1e-12);
        cfg.ppo.target_kl = Some(0.0);
        let mut trainer = Trainer::new(cfg, tokenizer(), 4, Device::Cpu).unwrap();
        let stopped = trainer.iterate(&mut env).unwrap().update;
        assert!(stopped.approx_kl > 0.0);
        assert_eq!(stopped.epochs, 1);
    }

    /// A fresh Adam per phase unless `keep_adam_moments`: after a critic update and a
    /// PPO update, the kept moments hold both steps and differ from the reset ones.
    #[test]
    fn adam_moments_reset_at_the_phase_switch_unless_kept() {
        tch::set_num_threads(1);
        let moments = |keep: bool| -> f64 {
            let mut cfg = toy_config(0);
            cfg.value_warmup_updates = 1;
            cfg.keep_adam_moments = keep;
            let mut trainer = Trainer::new(cfg, tokenizer(), 4, Device::Cpu).unwrap();
            let mut env = NavToy::new(4, 1);
            trainer.iterate(&mut env).unwrap();
            trainer.iterate(&mut env).unwrap();
            trainer
                .adam
                .slots
                .iter()
                .filter(|s| s.name.starts_with("value_head."))
                .map(|s| s.exp_avg_sq.sum(tch::Kind::Double).double_value(&[]))
                .sum()
        };
        let (reset, kept) = (moments(false), moments(true));
        assert!(kept > reset, "kept {kept} vs reset {reset}");
    }

    /// `ref_kl_coef` holds PPO near the policy it started from: the KL to the frozen
    /// copy is finite and >= 0, and a large weight keeps it below a negligible one's.
    #[test]
    fn the_reference_kl_pulls_ppo_back_toward_its_start() {
        tch::set_num_threads(1);
        let last_kl = |coef: f64| -> f64 {
            let mut cfg = toy_config(0);
            cfg.ppo.ref_kl_coef = coef;
            cfg.ppo.update_epochs = 3;
            let mut trainer = Trainer::new(cfg, tokenizer(), 4, Device::Cpu).unwrap();
            let mut env = NavToy::new(4, 1);
            let mut kl = 0.0;
            for _ in 0..6 {
                kl = trainer.iterate(&mut env).unwrap().update.ref_kl;
                assert!(kl.is_finite() && kl >= 0.0, "ref_kl {kl}");
            }
            kl
        };
        let (loose, held) = (last_kl(1e-9), last_kl(30.0));
        assert!(loose > 0.0, "the policy moved away from its start");
        assert!(held < loose, "held {held} vs loose {loose}");
    }

    /// With `value_grad_to_trunk = false` the value loss trains the value head alone.
    #[test]
    fn the_value_loss_can_stop_at_the_value_head() {
        tch::set_num_threads(1);
        let moved = |to_trunk: bool| -> (f64, f64) {
            let mut cfg = toy_config(0);
            cfg.ppo.ent_coef = 0.0;
            cfg.ppo.value_grad_to_trunk = to_trunk;
            let mut trainer = Trainer::new(cfg, tokenizer(), 4, Device::Cpu).unwrap();
            let mut env = NavToy::new(4, 1);
            let (steps, _, _) = trainer.collect(&mut env).unwrap();
            let before: Vec<(String, tch::Tensor)> = trainer
                .vs
                .variables()
                .into_iter()
                .map(|(k, v)| (k, v.detach().copy()))
                .collect();
            // Zero advantages: no policy gradient, only the value loss (returns of 5).
            let zeros = vec![0f32; steps.len()];
            let returns = vec![5f32; steps.len()];
            trainer
                .update_on(&steps, &zeros, &returns, ppo::Objective::Ppo)
                .unwrap();
            let now = trainer.vs.variables();
            let (mut head, mut trunk) = (0.0, 0.0);
            for (name, old) in &before {
                let d = (&now[name] - old)
                    .abs()
                    .sum(tch::Kind::Double)
                    .double_value(&[]);
                if name.starts_with("value_head.") {
                    head += d;
                } else {
                    trunk += d;
                }
            }
            (head, trunk)
        };
        let (head, trunk) = moved(false);
        assert!(head > 0.0 && trunk == 0.0, "head {head} trunk {trunk}");
        let (head, trunk) = moved(true);
        assert!(head > 0.0 && trunk > 0.0, "head {head} trunk {trunk}");
    }

    pub(crate) fn ppo_learns_the_nav_toy_task_with(cfg: TrainerConfig) {
        tch::set_num_threads(1);
        let n_envs = 8;
        let mut trainer = Trainer::new(cfg, tokenizer(), n_envs, Device::Cpu).unwrap();
        let mut env = NavToy::new(n_envs, 7);
        let mut curve = Vec::new();
        for _ in 0..80 {
            let stats = trainer.iterate(&mut env).unwrap();
            let rate = stats.rollout.successes as f64 / stats.rollout.episodes as f64;
            curve.push(rate);
            let n = curve.len();
            if n >= 3 && curve[n - 3..].iter().sum::<f64>() / 3.0 >= 0.95 {
                break;
            }
        }
        eprintln!(
            "success per update: {curve:?} ({} env steps)",
            trainer.counters.global_step
        );
        assert!(curve[0] < 0.5, "starts near chance: {curve:?}");
        let n = curve.len();
        let last3 = curve[n - 3..].iter().sum::<f64>() / 3.0;
        assert!(
            last3 >= 0.95,
            "success {last3} after {} steps: {curve:?}",
            trainer.counters.global_step
        );
    }

    /// Fails one `step` call, once, after `fail_after` good ones, with `error` (as a
    /// gather does when its batch changes or a stop reaches it).
    pub(crate) struct FailsOnce {
        pub inner: NavToy,
        pub fail_after: usize,
        pub steps: usize,
        pub error: Option<EnvError>,
    }

    impl VecEnv for FailsOnce {
        fn n_envs(&self) -> usize {
            self.inner.n_envs()
        }
        fn observe(&mut self) -> Result<Vec<Observation>, EnvError> {
            self.inner.observe()
        }
        fn step(&mut self, actions: &[String]) -> Result<Vec<StepFeedback>, EnvError> {
            self.steps += 1;
            if self.steps == self.fail_after + 1 {
                if let Some(error) = self.error.take() {
                    return Err(error);
                }
            }
            self.inner.step(actions)
        }
    }

    #[test]
    fn a_rollout_dropped_midway_does_not_count_its_steps() {
        tch::set_num_threads(1);
        let n_envs = 4;
        let cfg = toy_config(0);
        let rollout_len = cfg.ppo.rollout_len;
        let mut trainer = Trainer::new(cfg, tokenizer(), n_envs, Device::Cpu).unwrap();
        let mut env = FailsOnce {
            inner: NavToy::new(n_envs, 3),
            fail_after: rollout_len / 2,
            steps: 0,
            error: Some(EnvError::BatchChanged { envs: 0 }),
        };
        assert!(trainer.collect(&mut env).is_err());
        assert_eq!(trainer.counters.global_step, 0);
        assert_eq!(trainer.counters.episodes, 0);
        let (transitions, _, stats) = trainer.collect(&mut env).unwrap();
        assert_eq!(transitions.len(), rollout_len * n_envs);
        assert_eq!(trainer.counters.global_step, (rollout_len * n_envs) as u64);
        assert_eq!(trainer.counters.episodes, stats.episodes as u64);
    }

    #[test]
    fn cloning_may_keep_the_value_loss_off_the_trunk_while_ppo_does_not() {
        let mut cfg = TrainerConfig::default();
        assert!(cfg.ppo.value_grad_to_trunk);
        let clone = |c: &TrainerConfig| c.ppo_for(ppo::Objective::Clone).value_grad_to_trunk;
        assert!(clone(&cfg));
        cfg.warm_start_value_grad_to_trunk = Some(false);
        assert!(!clone(&cfg));
        assert!(cfg.ppo_for(ppo::Objective::Ppo).value_grad_to_trunk);
        assert_eq!(
            cfg.ppo_for(ppo::Objective::Clone).num_minibatches,
            cfg.ppo.num_minibatches
        );
    }

    #[test]
    fn the_cloning_learning_rate_anneals_linearly_when_asked() {
        let mut cfg = TrainerConfig {
            warm_start_updates: 5,
            warm_start_learning_rate: Some(1e-3),
            ..TrainerConfig::default()
        };
        assert_eq!(cfg.warm_start_lr(4), 1e-3);
        cfg.warm_start_final_learning_rate = Some(1e-4);
        let lrs: Vec<f64> = (0..5).map(|u| cfg.warm_start_lr(u)).collect();
        assert!(
            (lrs[0] - 1e-3).abs() < 1e-12 && (lrs[4] - 1e-4).abs() < 1e-12,
            "{lrs:?}"
        );
        assert!((lrs[2] - 5.5e-4).abs() < 1e-12, "{lrs:?}");
        assert!(lrs.windows(2).all(|w| w[1] < w[0]), "{lrs:?}");
    }
}
