//! PPO with GAE, following CleanRL's `ppo.py` maths: clipped surrogate, clipped
//! value loss, entropy bonus, global grad-norm clipping, advantages not normalised
//! (as the paper). Truncated episodes bootstrap from the value of their final
//! observation.

use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

use crate::agent::{evaluate_scored, evaluate_with, ActionRecord};
pub use crate::evaluate::ContextLmActions;
use crate::optim::Adam;
use crate::policy::{EmbedError, Policy};

/// Defaults are the paper's hyper-parameter table (CleanRL's for what it omits).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoConfig {
    pub gamma: f64,
    pub gae_lambda: f64,
    pub clip_coef: f64,
    pub clip_vloss: bool,
    pub vf_coef: f64,
    /// Not in the paper's table; CleanRL's default.
    pub ent_coef: f64,
    pub max_grad_norm: f64,
    pub learning_rate: f64,
    pub adam_eps: f64,
    pub update_epochs: usize,
    pub num_minibatches: usize,
    /// Steps per env per rollout.
    pub rollout_len: usize,
    /// Rows per forward/backward inside a minibatch (gradient accumulation);
    /// 0 = the whole minibatch at once.
    pub micro_batch: usize,
    /// Update the token embedding lazily (only rows with a gradient; see
    /// `optim::Adam::lazy_min_rows`). Not in the paper; off by default.
    pub lazy_embedding: bool,
    /// Token-embedding and LM-head rows give sparse gradients (`layers::rows_of`), so
    /// the 151,646-row vocabulary costs an update only the rows it touched. Exact: the
    /// same gradients. Not a hyper-parameter; off only to measure the dense baseline.
    pub sparse_embedding_grad: bool,
    /// Normalise advantages per minibatch (CleanRL's `norm_adv`). The paper's
    /// table leaves them unnormalised, so off by default.
    pub norm_adv: bool,
    /// Weight of an expert-cloning term added to PPO's loss: the negative
    /// log-likelihood of the expert's action in the policy's own states
    /// ([`ActionRecord::label`]), as in kickstarting (Schmitt et al. 2018).
    /// Not in the paper; 0 = off.
    pub bc_coef: f64,
    /// Cloning maximises each action's whole log-likelihood (the sum over its
    /// tokens) instead of the length-normalised mean PPO uses. With the mean,
    /// the one real choice in "ask What color is the cup?" (the category, one
    /// of 8 tokens) weighs about a third of the one in "nav sofa". Not in the
    /// paper.
    pub clone_sum_tokens: bool,
    /// Minibatches take whole env segments of the rollout (shuffled by env, in
    /// time order within one) instead of shuffled steps, as CleanRL's recurrent
    /// PPO does. An env's steps extend each other's contexts, so the update packs
    /// them into one decoder row each (`agent::evaluate`): the same loss, at a
    /// fraction of the tokens. Not in the paper; off by default.
    pub minibatch_by_env: bool,
    /// Weight of an auxiliary next-token loss on the contexts' text (instruction,
    /// text lines, answers, the past actions `context_lm_actions` names), as in
    /// the language-model pretraining the paper's MLLM had: the repeated instruction can be predicted only by copying
    /// it, the skill that naming the instruction's object needs. Cloning and PPO
    /// updates; not the value phase. Not in the paper; 0 = off.
    pub context_lm_coef: f64,
    /// Which past actions the context LM predicts: `all` (default, as before the
    /// option), `expert` (only those the expert chose: all of them while the expert
    /// acts, none in PPO), or `none`. With the policy acting, `all` also clones its
    /// own sampled actions. Not in the paper.
    pub context_lm_actions: ContextLmActions,
    /// Bootstrap an episode cut by the step limit from V(final observation)
    /// (the time limit is not part of the task). Off: the limit ends the
    /// episode like a failure, with no value after it.
    pub bootstrap_truncated: bool,
    /// What PPO's probability ratio compares (see [`ActionLogprob`]).
    pub action_logprob: ActionLogprob,
    /// Stop an update's epochs early once an epoch's mean approximate KL passes
    /// this (CleanRL's `target_kl`). Not in the paper; None = never.
    pub target_kl: Option<f64>,
    /// The PPO learning rate rises linearly from 0 over this many updates after
    /// the cloning and critic phases (a fresh Adam takes large first steps). Not
    /// in the paper; 0 = the full rate at once.
    pub lr_warmup_updates: u64,
    /// The value loss trains the trunk it shares with the policy (CleanRL's shared
    /// network). Off: its gradient stops at the value head, so returns of 10-20 and a
    /// poor critic cannot move the features the policy acts on. Not in the paper.
    pub value_grad_to_trunk: bool,
    /// Weight of a KL penalty toward the policy PPO started from (the SFT policy), on
    /// the taken actions, as RLHF fine-tuning keeps a policy near its reference. Not in
    /// the paper; 0 = off.
    pub ref_kl_coef: f64,
    /// Which per-sample estimate of that KL the loss takes (see [`RefKlEstimator`]).
    #[serde(skip_serializing_if = "RefKlEstimator::is_k3")]
    pub ref_kl_estimator: RefKlEstimator,
    /// The update decodes its rows in buckets of similar length: a row joins a bucket
    /// while it is at least this fraction of the bucket's longest, so short episodes are
    /// not padded to the longest one (`Policy::forward_rows_bucketed`). Not a
    /// hyper-parameter: the same loss up to float rounding. 0 = one padded batch, the
    /// path before this option, kept to measure against.
    pub bucket_min_fill: f64,
}

/// The per-sample KL term toward the reference, with r = π_ref(a) / π(a) on a taken
/// action a. Both estimate KL(π ‖ π_ref) (Schulman 2020); as losses their gradients
/// differ.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RefKlEstimator {
    /// r − 1 − log r. Its gradient, (1 − r)·∇log π, is that of the reverse KL(π_ref ‖ π)
    /// and grows with r: an action the policy has made 50× less likely than the
    /// reference did pulls back with weight 49.
    #[default]
    K3,
    /// ½ (log r)². Its gradient, −log r·∇log π, is the score-function estimate of
    /// ∇KL(π ‖ π_ref), and grows only with log r.
    K2,
}

impl RefKlEstimator {
    fn is_k3(&self) -> bool {
        *self == Self::K3
    }

    /// The mean term over samples, from log r `[N]` (r = π_ref / π); >= 0 per sample.
    pub fn term(self, logr: &Tensor) -> Tensor {
        match self {
            Self::K3 => (logr.exp() - 1.0 - logr).mean(Kind::Float),
            Self::K2 => (logr.square() * 0.5).mean(Kind::Float),
        }
    }
}

/// Which log-probability of an action PPO's ratio and clip act on.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActionLogprob {
    /// The mean over the action's tokens, forced ones (log-prob 0) included: an
    /// action of m tokens with one real choice lets that choice's ratio move by
    /// e^(clip·m) before the clip bites.
    #[default]
    TokenMean,
    /// The action's whole log-probability (the sum over its tokens): the ratio is
    /// π_new(a)/π_old(a), as PPO defines it for one action.
    ActionSum,
}

impl Default for PpoConfig {
    fn default() -> Self {
        Self {
            gamma: 0.99,
            gae_lambda: 0.95,
            clip_coef: 0.2,
            clip_vloss: true,
            vf_coef: 0.5,
            ent_coef: 0.01,
            max_grad_norm: 0.2,
            learning_rate: 2.5e-4,
            adam_eps: 1e-5,
            update_epochs: 2,
            num_minibatches: 2,
            rollout_len: 24,
            micro_batch: 0,
            lazy_embedding: false,
            sparse_embedding_grad: true,
            norm_adv: false,
            bc_coef: 0.0,
            clone_sum_tokens: false,
            minibatch_by_env: false,
            context_lm_coef: 0.0,
            context_lm_actions: ContextLmActions::All,
            bootstrap_truncated: true,
            action_logprob: ActionLogprob::TokenMean,
            target_kl: None,
            lr_warmup_updates: 0,
            value_grad_to_trunk: true,
            bucket_min_fill: crate::evaluate::DEFAULT_BUCKET_MIN_FILL,
            ref_kl_coef: 0.0,
            ref_kl_estimator: RefKlEstimator::K3,
        }
    }
}

/// One env step as PPO sees it.
#[derive(Debug, Clone)]
pub struct Transition {
    pub record: ActionRecord,
    pub reward: f32,
    /// The episode ended after this step (terminated or truncated).
    pub done: bool,
    /// It ended by the step limit, not by the task: bootstrap.
    pub truncated: bool,
    /// V(final observation) for a truncated step (0 otherwise).
    pub bootstrap_value: f32,
}

/// GAE over a `[T][B]` rollout stored time-major (`index = t * n_envs + b`).
/// `next_values[b]` is V of the observation after the last step.
pub fn compute_gae(
    steps: &[Transition],
    n_envs: usize,
    next_values: &[f32],
    gamma: f64,
    lambda: f64,
) -> (Vec<f32>, Vec<f32>) {
    let n = steps.len();
    let t_len = n / n_envs.max(1);
    let mut adv = vec![0f32; n];
    for b in 0..n_envs {
        let mut last_gae = 0f64;
        for t in (0..t_len).rev() {
            let s = &steps[t * n_envs + b];
            let next_value = if t + 1 == t_len {
                f64::from(next_values[b])
            } else {
                f64::from(steps[(t + 1) * n_envs + b].record.value)
            };
            let mut reward = f64::from(s.reward);
            if s.truncated {
                reward += gamma * f64::from(s.bootstrap_value);
            }
            let nonterminal = if s.done { 0.0 } else { 1.0 };
            let delta = reward + gamma * next_value * nonterminal - f64::from(s.record.value);
            last_gae = delta + gamma * lambda * nonterminal * last_gae;
            adv[t * n_envs + b] = last_gae as f32;
        }
    }
    let returns = adv
        .iter()
        .zip(steps)
        .map(|(a, s)| a + s.record.value)
        .collect();
    (adv, returns)
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct UpdateStats {
    pub policy_loss: f64,
    pub value_loss: f64,
    pub entropy: f64,
    pub old_approx_kl: f64,
    pub approx_kl: f64,
    pub clipfrac: f64,
    pub explained_variance: f64,
    pub grad_norm: f64,
    /// The expert-label NLL (cloning, or PPO's `bc_coef` term); 0 without labels.
    pub bc_loss: f64,
    /// Cloning's label NLL (per token) by the label's skill.
    pub bc_by_skill: SkillNll,
    /// The auxiliary next-token NLL of the contexts' text (`context_lm_coef`); 0 when off.
    pub context_lm_loss: f64,
    /// The KL estimate to the reference policy (`ref_kl_coef`), k3 whatever
    /// `ref_kl_estimator` the loss uses; 0 when off.
    pub ref_kl: f64,
    pub learning_rate: f64,
    pub minibatch_steps: usize,
    /// Epochs run (fewer than `update_epochs` when `target_kl` stopped the update).
    pub epochs: usize,
    /// Where the update's wall time went, in seconds.
    pub perf: UpdatePerf,
}

/// The action grammar's skills, as the labels' text starts (`nav(`, …).
pub const SKILLS: [&str; 7] = ["nav", "pick", "place", "open", "close", "ask", "stop"];

/// A label NLL summed and counted by skill ([`SKILLS`]'s order), over an update's
/// epochs and minibatches: which skill a cloning loss that does not fall comes from.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct SkillNll {
    pub sum: [f64; SKILLS.len()],
    pub count: [u64; SKILLS.len()],
}

impl SkillNll {
    /// Counts `nll` under the skill `label` starts with; a label of no skill is left out.
    pub fn add(&mut self, label: &str, nll: f64) {
        let skill = SKILLS
            .iter()
            .position(|s| label.strip_prefix(s).is_some_and(|r| r.starts_with('(')));
        if let Some(k) = skill {
            self.sum[k] += nll;
            self.count[k] += 1;
        }
    }

    /// The mean NLL of skill `k`, and its share of the labels; None without labels of it.
    pub fn mean_and_share(&self, k: usize) -> Option<(f64, f64)> {
        let total: u64 = self.count.iter().sum();
        let n = *self.count.get(k)?;
        (n > 0).then(|| (self.sum[k] / n as f64, n as f64 / total as f64))
    }
}

/// Seconds of one update by phase (`perf/*` scalars).
#[derive(Debug, Clone, Default, Serialize)]
pub struct UpdatePerf {
    /// Re-evaluating the minibatches' actions (vision, decoder, LM-head rows) and the loss.
    pub forward_s: f64,
    pub backward_s: f64,
    /// Gradient norm, clipping, Adam and zeroing the gradients.
    pub optimizer_s: f64,
    /// CPU seconds of the updating thread over the whole update (below the wall time of
    /// forward, backward and optimizer: waiting for a core).
    pub cpu_s: f64,
    /// Decoder rows fed (after prefix packing), their real tokens, and the positions
    /// decoded with padding, summed over minibatches and epochs (reference and label
    /// passes not counted).
    pub rows: usize,
    pub tokens: i64,
    pub padded_tokens: i64,
}

#[derive(Debug, thiserror::Error)]
pub enum UpdateError {
    #[error("non-finite {what} ({value}) in epoch {epoch} minibatch {minibatch}; update stopped, weights kept from the last finite step")]
    NonFinite {
        what: &'static str,
        value: f64,
        epoch: usize,
        minibatch: usize,
    },
    #[error("empty rollout")]
    Empty,
    #[error(transparent)]
    Embed(#[from] EmbedError),
}

fn scalar(t: &Tensor) -> f64 {
    t.double_value(&[])
}

/// Runs the PPO epochs over one rollout. On a non-finite loss or gradient it
/// zeroes the gradients and returns an error before any optimizer step, so the
/// weights stay finite.
/// What the policy term of the loss is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Objective {
    /// Clipped PPO on the advantages.
    Ppo,
    /// Behaviour cloning: the negative log-likelihood of each step's label
    /// (the expert's action in that state; the taken action where unlabelled).
    /// The value loss is the same as PPO's.
    Clone,
    /// The value loss alone, through the value head only (fitting the critic
    /// to a new policy's returns without moving that policy).
    Value,
}

#[allow(clippy::too_many_arguments)] // each is one distinct input of the update
pub fn update(
    policy: &Policy,
    adam: &mut Adam,
    steps: &[Transition],
    advantages: &[f32],
    returns: &[f32],
    cfg: &PpoConfig,
    objective: Objective,
    reference: Option<&Policy>,
    rng: &mut ChaCha8Rng,
) -> Result<UpdateStats, UpdateError> {
    let n = steps.len();
    if n == 0 {
        return Err(UpdateError::Empty);
    }
    let cpu_begun = crate::cputime::thread_cpu_s();
    let device = policy.device;
    let mb_size = n.div_ceil(cfg.num_minibatches.max(1));
    let micro = if cfg.micro_batch == 0 {
        mb_size
    } else {
        cfg.micro_batch
    };
    let mut order: Vec<usize> = (0..n).collect();
    let mut acc = UpdateStats {
        learning_rate: adam.lr,
        ..Default::default()
    };
    let mut n_mb = 0usize;
    // The reference's log-prob of each taken action, filled in the first epoch.
    let reference = reference.filter(|_| objective == Objective::Ppo && cfg.ref_kl_coef > 0.0);
    let mut ref_logp: Vec<f32> = vec![f32::NAN; n];
    // With `minibatch_by_env`: each env's steps in time order, by ascending env id.
    let env_groups: Vec<Vec<usize>> = if cfg.minibatch_by_env {
        let mut envs: Vec<usize> = steps.iter().map(|s| s.record.env).collect();
        envs.sort_unstable();
        envs.dedup();
        envs.iter()
            .map(|&e| (0..n).filter(|&i| steps[i].record.env == e).collect())
            .collect()
    } else {
        Vec::new()
    };
    for epoch in 0..cfg.update_epochs {
        let (mut epoch_kl, mut epoch_mb) = (0f64, 0usize);
        if cfg.minibatch_by_env {
            let mut groups: Vec<usize> = (0..env_groups.len()).collect();
            groups.shuffle(rng);
            order.clear();
            order.extend(groups.iter().flat_map(|&g| env_groups[g].iter().copied()));
        } else {
            order.shuffle(rng);
        }
        for (mb_idx, mb) in order.chunks(mb_size).enumerate() {
            let t = std::time::Instant::now();
            adam.zero_grad();
            acc.perf.optimizer_s += t.elapsed().as_secs_f64();
            let mut mb_stats = [0f64; 9];
            let (adv_mean, adv_scale) = if cfg.norm_adv {
                let m = mb.len() as f64;
                let mean = mb.iter().map(|&i| f64::from(advantages[i])).sum::<f64>() / m;
                let var = mb
                    .iter()
                    .map(|&i| (f64::from(advantages[i]) - mean).powi(2))
                    .sum::<f64>()
                    / (m - 1.0).max(1.0);
                (mean as f32, (1.0 / (var.sqrt() + 1e-8)) as f32)
            } else {
                (0.0, 1.0)
            };
            for chunk in mb.chunks(micro) {
                let t = std::time::Instant::now();
                let weight = chunk.len() as f64 / mb.len() as f64;
                // Cloning trains on each step's label; only labelled steps need a copy.
                let relabelled: Vec<Option<ActionRecord>> = chunk
                    .iter()
                    .map(|&i| match objective {
                        Objective::Clone => steps[i].record.relabelled(),
                        Objective::Ppo | Objective::Value => None,
                    })
                    .collect();
                let records: Vec<&ActionRecord> = chunk
                    .iter()
                    .zip(&relabelled)
                    .map(|(&i, r)| r.as_ref().unwrap_or(&steps[i].record))
                    .collect();
                let pick = |v: &dyn Fn(usize) -> f32| -> Tensor {
                    Tensor::from_slice(&chunk.iter().map(|&i| v(i)).collect::<Vec<f32>>())
                        .to_device(device)
                };
                let old_logp = pick(&|i| steps[i].record.logprob);
                let old_value = pick(&|i| steps[i].record.value);
                let adv = pick(&|i| (advantages[i] - adv_mean) * adv_scale);
                let ret = pick(&|i| returns[i]);
                let value_only = objective == Objective::Value;
                let scored = evaluate_scored(
                    policy,
                    &records,
                    value_only || !cfg.value_grad_to_trunk,
                    (cfg.context_lm_coef > 0.0 && !value_only).then_some(cfg.context_lm_actions),
                    cfg.bucket_min_fill,
                )?;
                acc.perf.rows += scored.rows;
                acc.perf.tokens += scored.tokens;
                acc.perf.padded_tokens += scored.padded_tokens;
                let (new_logp, entropy, new_value, context_lm) = (
                    scored.logprob,
                    scored.entropy,
                    scored.value,
                    scored.context_lm,
                );
                if objective == Objective::Clone {
                    // A float [N] tensor converts; were it not, this update logs no split.
                    let nll = Vec::<f32>::try_from(&new_logp.detach().to_device(tch::Device::Cpu))
                        .unwrap_or_default();
                    for (r, lp) in records.iter().zip(nll) {
                        acc.bc_by_skill.add(&r.text, -f64::from(lp));
                    }
                }
                let token_scale = |logp: Tensor| match cfg.action_logprob {
                    ActionLogprob::TokenMean => logp,
                    ActionLogprob::ActionSum => {
                        logp * pick(&|i| steps[i].record.tokens.len().max(1) as f32)
                    }
                };
                // The loss term, and its k3 value for the log whatever the loss uses.
                let (ref_kl, ref_kl_logged) = match reference {
                    Some(reference) => {
                        if chunk.iter().any(|&i| ref_logp[i].is_nan()) {
                            let (lp, _, _) = tch::no_grad(|| {
                                evaluate_with(reference, &records, true, cfg.bucket_min_fill)
                            })?;
                            // A float [N] tensor converts; were it not, the NaNs left in
                            // place would stop the update as a non-finite loss.
                            let lp = Vec::<f32>::try_from(&lp.to_device(tch::Device::Cpu))
                                .unwrap_or_default();
                            for (&i, v) in chunk.iter().zip(lp) {
                                ref_logp[i] = v;
                            }
                        }
                        let logr = token_scale(pick(&|i| ref_logp[i]) - &new_logp);
                        let term = cfg.ref_kl_estimator.term(&logr);
                        let logged = match cfg.ref_kl_estimator {
                            RefKlEstimator::K3 => scalar(&term),
                            RefKlEstimator::K2 => {
                                scalar(&tch::no_grad(|| RefKlEstimator::K3.term(&logr)))
                            }
                        };
                        (term, logged)
                    }
                    None => (new_logp.zeros_like().mean(Kind::Float), 0.0),
                };
                let bc_loss = match objective {
                    Objective::Clone if cfg.clone_sum_tokens => {
                        // Undo the mean over tokens: the action's summed log-prob.
                        let tokens: Vec<f32> = records
                            .iter()
                            .map(|r| r.tokens.len().max(1) as f32)
                            .collect();
                        let tokens = Tensor::from_slice(&tokens).to_device(device);
                        -(&new_logp * tokens).mean(Kind::Float)
                    }
                    Objective::Clone => -new_logp.mean(Kind::Float),
                    Objective::Ppo if cfg.bc_coef > 0.0 => {
                        label_nll(policy, &records, &new_logp, cfg.bucket_min_fill)?
                            .unwrap_or_else(|| new_logp.zeros_like().mean(Kind::Float))
                    }
                    _ => new_logp.zeros_like().mean(Kind::Float),
                };
                // ActionSum undoes the mean over tokens on both sides.
                let logratio = token_scale(&new_logp - &old_logp);
                let ratio = logratio.exp();
                let (old_kl, kl, clipfrac) = tch::no_grad(|| {
                    (
                        scalar(&(-&logratio).mean(Kind::Float)),
                        scalar(&((&ratio - 1.0) - &logratio).mean(Kind::Float)),
                        scalar(
                            &(&ratio - 1.0)
                                .abs()
                                .gt(cfg.clip_coef)
                                .to_kind(Kind::Float)
                                .mean(Kind::Float),
                        ),
                    )
                });
                let pg1 = -&adv * &ratio;
                let pg2 = -&adv * ratio.clamp(1.0 - cfg.clip_coef, 1.0 + cfg.clip_coef);
                let pg_loss = match objective {
                    Objective::Ppo => pg1.maximum(&pg2).mean(Kind::Float),
                    Objective::Clone => bc_loss.shallow_clone(),
                    Objective::Value => new_logp.zeros_like().mean(Kind::Float),
                };

                let v_unclipped = (&new_value - &ret).square();
                let v_loss = if cfg.clip_vloss {
                    let v_clipped =
                        &old_value + (&new_value - &old_value).clamp(-cfg.clip_coef, cfg.clip_coef);
                    0.5 * v_unclipped
                        .maximum(&(v_clipped - &ret).square())
                        .mean(Kind::Float)
                } else {
                    0.5 * v_unclipped.mean(Kind::Float)
                };
                let ent = entropy.mean(Kind::Float);
                let loss = match objective {
                    Objective::Value => cfg.vf_coef * &v_loss,
                    Objective::Clone => &pg_loss - cfg.ent_coef * &ent + cfg.vf_coef * &v_loss,
                    Objective::Ppo => {
                        &pg_loss - cfg.ent_coef * &ent
                            + cfg.vf_coef * &v_loss
                            + cfg.bc_coef * &bc_loss
                            + cfg.ref_kl_coef * &ref_kl
                    }
                };
                let (loss, context_lm) = match context_lm {
                    Some(lm) => (loss + cfg.context_lm_coef * &lm, scalar(&lm)),
                    None => (loss, 0.0),
                };
                let loss_value = scalar(&loss);
                if !loss_value.is_finite() {
                    adam.zero_grad();
                    return Err(UpdateError::NonFinite {
                        what: "loss",
                        value: loss_value,
                        epoch,
                        minibatch: mb_idx,
                    });
                }
                acc.perf.forward_s += t.elapsed().as_secs_f64();
                let t = std::time::Instant::now();
                (loss * weight).backward();
                acc.perf.backward_s += t.elapsed().as_secs_f64();
                for (slot, v) in mb_stats.iter_mut().zip([
                    scalar(&pg_loss),
                    scalar(&v_loss),
                    scalar(&ent),
                    old_kl,
                    kl,
                    clipfrac,
                    scalar(&bc_loss),
                    context_lm,
                    ref_kl_logged,
                ]) {
                    *slot += v * weight;
                }
            }
            let t = std::time::Instant::now();
            let grad_norm = adam.clip_grad_norm(cfg.max_grad_norm);
            if !grad_norm.is_finite() {
                adam.zero_grad();
                return Err(UpdateError::NonFinite {
                    what: "gradient norm",
                    value: grad_norm,
                    epoch,
                    minibatch: mb_idx,
                });
            }
            if objective == Objective::Value {
                adam.step_where(|name| name.starts_with("value_head."));
            } else {
                adam.step();
            }
            acc.perf.optimizer_s += t.elapsed().as_secs_f64();
            n_mb += 1;
            acc.policy_loss += mb_stats[0];
            acc.value_loss += mb_stats[1];
            acc.entropy += mb_stats[2];
            acc.old_approx_kl += mb_stats[3];
            acc.approx_kl += mb_stats[4];
            acc.clipfrac += mb_stats[5];
            acc.bc_loss += mb_stats[6];
            acc.context_lm_loss += mb_stats[7];
            acc.ref_kl += mb_stats[8];
            acc.grad_norm += grad_norm;
            epoch_kl += mb_stats[4];
            epoch_mb += 1;
        }
        acc.epochs = epoch + 1;
        let kl = epoch_kl / epoch_mb.max(1) as f64;
        if objective == Objective::Ppo && cfg.target_kl.is_some_and(|target| kl > target) {
            break;
        }
    }
    adam.zero_grad();
    let k = n_mb.max(1) as f64;
    acc.policy_loss /= k;
    acc.value_loss /= k;
    acc.entropy /= k;
    acc.old_approx_kl /= k;
    acc.approx_kl /= k;
    acc.clipfrac /= k;
    acc.bc_loss /= k;
    acc.context_lm_loss /= k;
    acc.ref_kl /= k;
    acc.grad_norm /= k;
    acc.minibatch_steps = n_mb;
    acc.explained_variance = explained_variance(
        &steps.iter().map(|s| s.record.value).collect::<Vec<_>>(),
        returns,
    );
    acc.perf.cpu_s = crate::cputime::thread_cpu_s() - cpu_begun;
    Ok(acc)
}

/// Mean NLL of the labels of the labelled `records`, given `taken_logp` (the
/// taken actions' log-probs, with gradient): a label equal to the taken action
/// reuses its log-prob, the others are evaluated in one more forward. None when
/// no record has a label.
fn label_nll(
    policy: &Policy,
    records: &[&ActionRecord],
    taken_logp: &Tensor,
    min_fill: f64,
) -> Result<Option<Tensor>, EmbedError> {
    let device = policy.device;
    let same: Vec<i64> = (0..records.len())
        .filter(|&i| records[i].label_taken() == Some(true))
        .map(|i| i as i64)
        .collect();
    let other: Vec<ActionRecord> = records
        .iter()
        .filter(|r| r.label_taken() == Some(false))
        .filter_map(|r| r.relabelled())
        .collect();
    if same.is_empty() && other.is_empty() {
        return Ok(None);
    }
    let mut parts = Vec::new();
    if !same.is_empty() {
        parts.push(taken_logp.index_select(0, &Tensor::from_slice(&same).to_device(device)));
    }
    if !other.is_empty() {
        let refs: Vec<&ActionRecord> = other.iter().collect();
        parts.push(evaluate_with(policy, &refs, true, min_fill)?.0);
    }
    Ok(Some(-Tensor::cat(&parts, 0).mean(Kind::Float)))
}

/// 1 − Var[returns − values] / Var[returns] (NaN when returns are constant).
pub fn explained_variance(values: &[f32], returns: &[f32]) -> f64 {
    let var = |xs: &mut dyn Iterator<Item = f64>| {
        let v: Vec<f64> = xs.collect();
        let mean = v.iter().sum::<f64>() / v.len().max(1) as f64;
        v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / v.len().max(1) as f64
    };
    let var_y = var(&mut returns.iter().map(|&r| f64::from(r)));
    let var_diff = var(&mut returns.iter().zip(values).map(|(&r, &v)| f64::from(r - v)));
    if var_y == 0.0 {
        f64::NAN
    } else {
        1.0 - var_diff / var_y
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trie::Allowed;

    #[test]
    fn the_k3_term_pulls_back_a_suppressed_action_with_weight_r_and_k2_with_log_r() {
        // The policy made one taken action 50x less likely than the reference did.
        let grad = |est: RefKlEstimator| {
            let logp = Tensor::from_slice(&[-(50f32.ln())]).set_requires_grad(true);
            let logr = -&logp; // log pi_ref = 0
            est.term(&logr).backward();
            logp.grad().double_value(&[0])
        };
        let (k3, k2) = (grad(RefKlEstimator::K3), grad(RefKlEstimator::K2));
        assert!((k3 + 49.0).abs() < 1e-3, "k3 gradient {k3}");
        assert!((k2 + 50f64.ln()).abs() < 1e-4, "k2 gradient {k2}");
        // Both vanish where the policy is the reference.
        let zero = Tensor::zeros([3], (Kind::Float, tch::Device::Cpu));
        for est in [RefKlEstimator::K3, RefKlEstimator::K2] {
            assert!(est.term(&zero).double_value(&[]).abs() < 1e-9);
        }
    }

    fn step(value: f32, reward: f32, done: bool, truncated: bool, bootstrap: f32) -> Transition {
        Transition {
            record: ActionRecord {
                env: 0,
                context: Vec::new(),
                tokens: vec![1],
                allowed: vec![Allowed::Subset(vec![1])],
                logprob: 0.0,
                entropy: 0.0,
                value,
                text: String::new(),
                label: None,
                expert: false,
            },
            reward,
            done,
            truncated,
            bootstrap_value: bootstrap,
        }
    }

    #[test]
    fn skill_nll_counts_by_the_labels_skill() {
        let mut s = SkillNll::default();
        s.add("nav(sofa)", 1.0);
        s.add("nav(table)", 3.0);
        s.add("ask(Is the cup clutter?)", 0.5);
        // Neither a skill nor a skill's prefix followed by '(' ("navigate").
        s.add("navigate(sofa)", 9.0);
        s.add("free text", 9.0);
        assert_eq!(s.mean_and_share(0), Some((2.0, 2.0 / 3.0)));
        assert_eq!(s.mean_and_share(5), Some((0.5, 1.0 / 3.0)));
        assert_eq!(s.mean_and_share(1), None);
        assert_eq!(s.mean_and_share(99), None);
    }

    #[test]
    fn gae_matches_a_hand_computation() {
        // One env, three steps; the episode terminates after step 1.
        let steps = vec![
            step(0.5, 1.0, false, false, 0.0),
            step(0.2, 0.0, true, false, 0.0),
            step(0.1, 2.0, false, false, 0.0),
        ];
        let (g, l) = (0.9, 0.8);
        let (adv, ret) = compute_gae(&steps, 1, &[0.3], g, l);
        let d2 = 2.0 + g * 0.3 - 0.1;
        let d1 = 0.0 - 0.2;
        let d0 = 1.0 + g * 0.2 - 0.5;
        let a1 = d1;
        let a0 = d0 + g * l * a1;
        for (got, want) in adv.iter().zip([a0, a1, d2]) {
            assert!((f64::from(*got) - want).abs() < 1e-6, "{adv:?}");
        }
        assert!((ret[0] - (a0 as f32 + 0.5)).abs() < 1e-6);
    }

    #[test]
    fn truncation_bootstraps_from_the_final_value() {
        let steps = vec![step(0.0, 1.0, true, true, 10.0)];
        let (adv, _) = compute_gae(&steps, 1, &[123.0], 0.99, 0.95);
        // Next-rollout value ignored (episode over), final-obs value used.
        assert!((adv[0] - (1.0 + 0.99 * 10.0)).abs() < 1e-5);
        let terminated = vec![step(0.0, 1.0, true, false, 10.0)];
        let (adv, _) = compute_gae(&terminated, 1, &[123.0], 0.99, 0.95);
        assert!((adv[0] - 1.0).abs() < 1e-6);
    }

    #[test]
    fn explained_variance_is_one_for_a_perfect_critic() {
        assert!((explained_variance(&[1.0, 2.0, 3.0], &[1.0, 2.0, 3.0]) - 1.0).abs() < 1e-12);
    }
}
