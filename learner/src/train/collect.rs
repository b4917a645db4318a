//! Collecting a rollout: the env steps and the acting policy's choices, apart from the
//! weights being trained, so a rollout can be collected while an update runs
//! (`overlap_collection`).

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::{
    Counters, RolloutPerf, RolloutStats, Steering, StepFeedback, TrainError, TrainerConfig, VecEnv,
};
use crate::agent::{ActionRecord, Agent, Observation};
use crate::policy::Policy;
use crate::ppo::Transition;

/// The parts of a trainer that collecting a rollout changes; the weights that act are
/// passed in, so they can be a copy while the trainer's own are being updated.
pub(super) struct Collector<'a> {
    pub cfg: &'a TrainerConfig,
    /// Env steps per env in this rollout ([`TrainerConfig::rollout_len_at`]).
    pub rollout_len: usize,
    pub agent: &'a mut Agent,
    pub sample_rng: &'a mut ChaCha8Rng,
    pub episode_return: &'a mut [f64],
    pub episode_len: &'a mut [u64],
    pub counters: &'a mut Counters,
}

/// Per env, the expert's action where it acts, and the expert's labels.
type Steered = (Vec<Option<String>>, Vec<Option<String>>);

/// A rollout: its transitions (time-major), the values after its last step, its stats.
pub(super) type Rollout = (Vec<Transition>, Vec<f32>, RolloutStats);

impl Collector<'_> {
    /// One rollout of `self.rollout_len` steps with `policy` acting, the env's expert acting or
    /// labelling as `steer` says.
    pub fn collect(
        &mut self,
        policy: &Policy,
        env: &mut dyn VecEnv,
        steer: Steering,
    ) -> Result<Rollout, TrainError> {
        let n = self.agent.n_envs();
        if env.n_envs() != n {
            return Err(TrainError::EnvCount {
                got: env.n_envs(),
                expected: n,
            });
        }
        let start = std::time::Instant::now();
        let mut out = Vec::with_capacity(self.rollout_len * n);
        let mut stats = RolloutStats::default();
        let mut returns = Vec::new();
        let mut lengths = Vec::new();
        let mut scores = Vec::new();
        let (mut agreed, mut labelled) = (0usize, 0usize);
        let mut perf = RolloutPerf::default();
        let timed = std::time::Instant::now;
        for _ in 0..self.rollout_len {
            let t = timed();
            let obs = env.observe()?;
            perf.env_s += t.elapsed().as_secs_f64();
            let (forced, labels) = self.steer(&*env, steer)?;
            let t = timed();
            let cpu = crate::cputime::thread_cpu_s();
            let records = self
                .agent
                .act_as(policy, &obs, self.sample_rng, &forced, &labels)?;
            perf.act_s += t.elapsed().as_secs_f64();
            perf.act_cpu_s += crate::cputime::thread_cpu_s() - cpu;
            for (b, r) in records.iter().enumerate() {
                let own = forced.get(b).is_none_or(Option::is_none);
                if let (true, Some(taken)) = (own, r.label_taken()) {
                    labelled += 1;
                    agreed += usize::from(taken);
                }
            }
            let actions: Vec<String> = records.iter().map(|r| r.text.clone()).collect();
            let t = timed();
            let feedback = env.step(&actions)?;
            scores.extend(env.episode_scores().into_iter().flatten());
            let finals = if feedback.iter().any(|f| f.truncated) {
                env.final_observations()
            } else {
                Vec::new()
            };
            perf.env_s += t.elapsed().as_secs_f64();
            let t = timed();
            let boot = self.bootstrap_values(policy, &records, &feedback, finals)?;
            perf.bootstrap_s += t.elapsed().as_secs_f64();
            for ((record, fb), bootstrap_value) in records.into_iter().zip(&feedback).zip(boot) {
                let b = record.env;
                self.episode_return[b] += f64::from(fb.reward);
                self.episode_len[b] += 1;
                if fb.done {
                    stats.episodes += 1;
                    stats.successes += usize::from(fb.success);
                    returns.push(self.episode_return[b]);
                    lengths.push(self.episode_len[b] as f64);
                    self.episode_return[b] = 0.0;
                    self.episode_len[b] = 0;
                }
                out.push(Transition {
                    record,
                    reward: fb.reward,
                    done: fb.done,
                    truncated: fb.truncated,
                    bootstrap_value,
                });
            }
        }
        let t = timed();
        let next_obs = env.observe()?;
        perf.env_s += t.elapsed().as_secs_f64();
        let t = timed();
        let pairs: Vec<(usize, &Observation)> = next_obs.iter().enumerate().collect();
        let next_values = self.agent.peek_values(policy, &pairs)?;
        perf.bootstrap_s += t.elapsed().as_secs_f64();
        stats.perf = perf;
        let mean = |v: &[f64]| {
            if v.is_empty() {
                0.0
            } else {
                v.iter().sum::<f64>() / v.len() as f64
            }
        };
        stats.mean_return = mean(&returns);
        stats.mean_length = mean(&lengths);
        if !scores.is_empty() {
            let n_scores = scores.len() as f64;
            stats.ars = Some(scores.iter().map(|s| s.ars).sum::<f64>() / n_scores);
            stats.qr = Some(scores.iter().map(|s| s.qr).sum::<f64>() / n_scores);
        }
        stats.expert_agreement = (labelled > 0).then(|| agreed as f64 / labelled as f64);
        stats.steps = out.len();
        let k = policy.cfg.visual_tokens_per_frame();
        let tokens: usize = out
            .iter()
            .map(|t| crate::policy::segments_len(&t.record.context, k) + t.record.tokens.len())
            .sum();
        stats.mean_context_tokens = tokens as f64 / out.len().max(1) as f64;
        stats.sps = out.len() as f64 / start.elapsed().as_secs_f64().max(1e-9);
        // Counted only once the rollout is whole: a rollout the caller drops midway (the
        // gather's batch changed) must not count towards `total_steps`.
        self.counters.global_step += (self.rollout_len * n) as u64;
        self.counters.episodes += stats.episodes as u64;
        Ok((out, next_values, stats))
    }

    /// This step's expert actions where the expert acts (`forced`) and, when it labels,
    /// every env's expert action (`labels`); both empty when `steer` uses no expert.
    fn steer(&mut self, env: &dyn VecEnv, steer: Steering) -> Result<Steered, TrainError> {
        if steer.expert_share <= 0.0 && !steer.label {
            return Ok((Vec::new(), Vec::new()));
        }
        let expert = env.expert_actions().ok_or(TrainError::NoExpert {
            updates: self.cfg.warm_start_updates,
        })?;
        // Draw only for a true mixture, so pure cloning keeps its stream.
        let forced = expert
            .iter()
            .map(|a| {
                let acts = steer.expert_share >= 1.0
                    || (steer.expert_share > 0.0
                        && self.sample_rng.random::<f64>() < steer.expert_share);
                acts.then(|| a.clone())
            })
            .collect();
        let labels = if steer.label {
            expert.into_iter().map(Some).collect()
        } else {
            Vec::new()
        };
        Ok((forced, labels))
    }

    fn bootstrap_values(
        &self,
        policy: &Policy,
        records: &[ActionRecord],
        feedback: &[StepFeedback],
        finals: Vec<Option<Observation>>,
    ) -> Result<Vec<f32>, TrainError> {
        let mut boot = vec![0f32; records.len()];
        if finals.is_empty() || !self.cfg.ppo.bootstrap_truncated {
            return Ok(boot);
        }
        for (b, (fb, fin)) in feedback.iter().zip(finals).enumerate() {
            if !fb.truncated {
                continue;
            }
            boot[b] = match fin {
                // V(final obs): the context as it stands after this action.
                Some(obs) => self
                    .agent
                    .peek_values(policy, &[(b, &obs)])?
                    .first()
                    .copied()
                    .unwrap_or(records[b].value),
                // The env cannot show it: V of the last state is the next best guess.
                None => records[b].value,
            };
        }
        Ok(boot)
    }
}
