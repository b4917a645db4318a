//! `askact bench-learner`: inference steps/s and PPO-update seconds for a policy
//! config at several batch sizes, and the cost of trie-gathered against
//! full-vocabulary logits per decoded token — each ratio measured in the same run.

use std::sync::Arc;
use std::time::Instant;

use serde::Serialize;
use tch::{Device, Kind, Tensor};

use crate::agent::{full_log_probs, gathered_log_probs, Observation};
use crate::policy::PolicyConfig;
use crate::ppo;
use crate::tokenizer::Tokenizer;
use crate::train::{EnvError, StepFeedback, TrainError, Trainer, TrainerConfig, VecEnv};

/// A stand-in home for timing: a realistic action list (skills over ~12
/// receptacles and ~10 objects plus question templates), random frames, 8-step
/// episodes. Rewards are random; only the cost matters.
#[derive(Debug)]
pub struct SyntheticEnv {
    n: usize,
    step: usize,
    image_size: i64,
    actions: Vec<String>,
    frames: Vec<Tensor>,
}

pub fn synthetic_actions() -> Vec<String> {
    let recs = [
        "kitchen counter",
        "coffee table",
        "sofa",
        "fridge",
        "tv stand",
        "bathroom sink",
        "dining table",
        "left chair",
        "bookshelf",
        "bedroom drawer",
        "kitchen cabinet",
        "side table",
    ];
    let objs = [
        "red cup",
        "blue cup",
        "large bowl",
        "small bowl",
        "green plate",
        "yellow mug",
        "black remote",
        "white vase",
        "red apple",
        "toy car",
    ];
    let mut out = Vec::new();
    for r in recs {
        out.push(format!("nav({r})"));
        out.push(format!("place({r})"));
        out.push(format!("ask(Is the target object on the {r}?)"));
    }
    for o in objs {
        out.push(format!("pick({o})"));
        out.push(format!("ask(Is the {o} the target object?)"));
    }
    out.push("ask(Is the target object small?)".into());
    out.push("ask(Is the target object large?)".into());
    out.push("stop()".into());
    out
}

impl SyntheticEnv {
    pub fn new(n: usize, image_size: i64) -> Self {
        let frames = crate::policy::with_torch_rng(0, || {
            (0..8)
                .map(|_| {
                    Tensor::randint(256, [3, image_size, image_size], (Kind::Uint8, Device::Cpu))
                })
                .collect()
        });
        Self {
            n,
            step: 0,
            image_size,
            actions: synthetic_actions(),
            frames,
        }
    }
}

impl VecEnv for SyntheticEnv {
    fn n_envs(&self) -> usize {
        self.n
    }

    fn observe(&mut self) -> Result<Vec<Observation>, EnvError> {
        let _ = self.image_size;
        Ok((0..self.n)
            .map(|b| Observation {
                reset: self.step.is_multiple_of(8),
                instruction: "Bring the cup to the coffee table.".into(),
                frame: Some(self.frames[(self.step + b) % self.frames.len()].shallow_clone()),
                feedback: (self.step % 3 == 2).then(|| "yes".to_string()),
                valid_actions: self.actions.clone(),
                perception: None,
            })
            .collect())
    }

    fn step(&mut self, _actions: &[String]) -> Result<Vec<StepFeedback>, EnvError> {
        self.step += 1;
        let done = self.step.is_multiple_of(8);
        Ok((0..self.n)
            .map(|b| StepFeedback {
                reward: ((self.step + b) % 5) as f32 * 0.1,
                done,
                truncated: false,
                success: false,
            })
            .collect())
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct BatchResult {
    pub batch: usize,
    pub inference_steps_per_s: f64,
    pub decode_tokens_per_step: f64,
    pub rollout_env_steps: usize,
    pub ppo_update_s: f64,
    /// The same update with `ppo.minibatch_by_env` (episodes packed into rows).
    pub ppo_update_packed_s: f64,
    /// ppo_update_s ÷ ppo_update_packed_s.
    pub packed_speedup: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct LogitsResult {
    pub batch: usize,
    pub vocab: i64,
    pub allowed_tokens: usize,
    pub gathered_us_per_token: f64,
    pub full_vocab_us_per_token: f64,
    /// full ÷ gathered (goal ≥ 10).
    pub speedup: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    pub config: String,
    pub device: String,
    pub threads: i32,
    pub batches: Vec<BatchResult>,
    pub logits: Vec<LogitsResult>,
}

/// Runs the whole bench on the CPU (or `device`).
pub fn run(
    policy: &PolicyConfig,
    tokenizer: Arc<Tokenizer>,
    batches: &[usize],
    rollout_len: usize,
    device: Device,
) -> Result<BenchReport, TrainError> {
    let mut results = Vec::new();
    let mut logits = Vec::new();
    for &batch in batches {
        let mut cfg = TrainerConfig {
            policy: policy.clone(),
            ..Default::default()
        };
        cfg.ppo.rollout_len = rollout_len;
        let mut trainer = Trainer::new(cfg, tokenizer.clone(), batch, device)?;
        let mut env = SyntheticEnv::new(batch, policy.image_size);
        // Warm-up rollout (allocator, first-call costs) before timing.
        let _ = trainer.collect(&mut env)?;
        let start = Instant::now();
        let (steps, next_values, _) = trainer.collect(&mut env)?;
        let rollout_s = start.elapsed().as_secs_f64();
        let tokens: usize = steps.iter().map(|s| s.record.tokens.len()).sum();
        let (adv, ret) = ppo::compute_gae(&steps, batch, &next_values, 0.99, 0.95);
        // Warm-up update, so neither timed one pays the first call's costs.
        trainer.update_on(&steps, &adv, &ret, ppo::Objective::Ppo)?;
        let start = Instant::now();
        trainer.update_on(&steps, &adv, &ret, ppo::Objective::Ppo)?;
        let update_s = start.elapsed().as_secs_f64();
        // The same update with an env's steps kept together and packed into one
        // decoder row per episode (`ppo.minibatch_by_env`).
        trainer.cfg.ppo.minibatch_by_env = true;
        let start = Instant::now();
        trainer.update_on(&steps, &adv, &ret, ppo::Objective::Ppo)?;
        let packed_s = start.elapsed().as_secs_f64();
        results.push(BatchResult {
            batch,
            inference_steps_per_s: steps.len() as f64 / rollout_s,
            decode_tokens_per_step: tokens as f64 / steps.len().max(1) as f64,
            rollout_env_steps: steps.len(),
            ppo_update_s: update_s,
            ppo_update_packed_s: packed_s,
            packed_speedup: update_s / packed_s.max(1e-12),
        });
        logits.push(logits_cost(&trainer, batch, &tokenizer));
    }
    Ok(BenchReport {
        config: policy.name.clone(),
        device: format!("{device:?}"),
        threads: tch::get_num_threads(),
        batches: results,
        logits,
    })
}

/// Per decoded token: gathered rows for the widest allowed set of the trie vs
/// the full-vocabulary projection + log-softmax.
fn logits_cost(trainer: &Trainer, batch: usize, tokenizer: &Tokenizer) -> LogitsResult {
    let _guard = tch::no_grad_guard();
    let policy = &trainer.policy;
    let lm_head = policy.language_model.lm_head_weight();
    let d = policy.hidden_size();
    // The widest decision of the synthetic home's trie (the worst case for gathering).
    let allowed: Vec<u32> = trainer
        .agent
        .trie_for(policy, &synthetic_actions())
        .ok()
        .and_then(|t| t.branching_sets().into_iter().max_by_key(Vec::len))
        .unwrap_or_else(|| tokenizer.encode("nav(").unwrap_or_default());
    let hidden = Tensor::randn([batch as i64, d], (Kind::Float, policy.device));
    let a = allowed.len() as i64;
    let ids_row: Vec<i64> = allowed.iter().map(|&t| i64::from(t)).collect();
    let ids = Tensor::from_slice(&ids_row)
        .to_device(policy.device)
        .unsqueeze(0)
        .expand([batch as i64, a], false)
        .contiguous();
    let valid = Tensor::ones([batch as i64, a], (Kind::Bool, policy.device));
    let time = |f: &dyn Fn() -> Tensor| {
        let _ = f();
        let mut reps = 0u32;
        let start = Instant::now();
        while reps < 5 || start.elapsed().as_secs_f64() < 0.5 {
            let out = f();
            let _ = out.sum(Kind::Float).double_value(&[]);
            reps += 1;
        }
        start.elapsed().as_secs_f64() * 1e6 / f64::from(reps) / batch as f64
    };
    let gathered = time(&|| gathered_log_probs(&hidden, lm_head, &ids, &valid));
    let full = time(&|| full_log_probs(&hidden, lm_head));
    LogitsResult {
        batch,
        vocab: lm_head.size()[0],
        allowed_tokens: allowed.len(),
        gathered_us_per_token: gathered,
        full_vocab_us_per_token: full,
        speedup: full / gathered,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bench_reports_every_batch_and_a_logits_ratio() {
        tch::set_num_threads(1);
        let tok = Arc::new(Tokenizer::load_default(None).expect("run `make setup`"));
        let mut cfg = PolicyConfig::tiny();
        cfg.image_size = 32;
        let report = run(&cfg, tok, &[2], 2, Device::Cpu).unwrap();
        assert_eq!(report.batches.len(), 1);
        assert!(report.batches[0].inference_steps_per_s > 0.0);
        assert!(report.batches[0].decode_tokens_per_step >= 2.0);
        assert!(report.batches[0].ppo_update_packed_s > 0.0);
        assert!(report.batches[0].packed_speedup.is_finite());
        assert!(report.logits[0].allowed_tokens > 1);
        assert!(report.logits[0].speedup > 0.0);
    }
}

#[cfg(test)]
mod profile {
    use super::*;

    /// Where PPO-update time goes (manual: `-- --ignored --nocapture profile`).
    #[test]
    #[ignore]
    fn profile_update() {
        tch::set_num_threads(1);
        let tok = Arc::new(Tokenizer::load_default(None).unwrap());
        let cfg = TrainerConfig::default();
        let mut trainer = Trainer::new(cfg, tok, 8, Device::Cpu).unwrap();
        let mut env = SyntheticEnv::new(8, 64);
        let (steps, _, _) = trainer.collect(&mut env).unwrap();
        let recs: Vec<&crate::agent::ActionRecord> =
            steps.iter().take(96).map(|s| &s.record).collect();
        let t = Instant::now();
        let (lp, _, v) = crate::agent::evaluate(&trainer.policy, &recs).unwrap();
        let fwd = t.elapsed().as_secs_f64();
        let t = Instant::now();
        (lp.sum(Kind::Float) + v.sum(Kind::Float)).backward();
        let bwd = t.elapsed().as_secs_f64();
        let t = Instant::now();
        trainer.adam.clip_grad_norm(0.2);
        let clip = t.elapsed().as_secs_f64();
        let t = Instant::now();
        trainer.adam.step();
        let step = t.elapsed().as_secs_f64();
        let k = trainer.policy.cfg.visual_tokens_per_frame();
        let max_len = recs
            .iter()
            .map(|r| crate::policy::segments_len(&r.context, k))
            .max()
            .unwrap();
        println!("96 rows (max ctx {max_len}): forward {fwd:.3}s backward {bwd:.3}s clip {clip:.3}s adam {step:.3}s");
    }
}
