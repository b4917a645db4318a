//! `askact bench-learner`: inference steps/s and PPO-update seconds for a policy
//! config at several batch sizes, and the cost of trie-gathered against
//! full-vocabulary logits per decoded token — each ratio measured in the same run.

use std::sync::Arc;
use std::time::Instant;

use serde::Serialize;
use tch::{Device, Kind, Tensor};

use crate::agent::{full_log_probs, gathered_log_probs, Observation};
use crate::ppo;
use crate::tokenizer::Tokenizer;
use crate::train::{EnvError, StepFeedback, TrainError, Trainer, TrainerConfig, VecEnv};

/// A stand-in home for timing: a realistic action list (skills over ~12
/// receptacles and ~10 objects plus question templates), random frames, episodes of
/// `episode_len` steps (8 by default) and an optional text view after each frame.
/// Rewards are random; only the cost matters.
#[derive(Debug)]
pub struct SyntheticEnv {
    n: usize,
    step: usize,
    image_size: i64,
    actions: Vec<String>,
    frames: Vec<Tensor>,
    episode_len: usize,
    view: Option<String>,
}

/// The shape of the synthetic episodes: rung 1 is about `{ episode_len: 8, view: None }`
/// and rung 2 about 22 steps with a seen-objects and a state line.
#[derive(Debug, Clone)]
pub struct EpisodeShape {
    pub episode_len: usize,
    pub view: Option<String>,
}

impl Default for EpisodeShape {
    fn default() -> Self {
        Self {
            episode_len: 8,
            view: None,
        }
    }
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
        Self::with_actions(n, image_size, synthetic_actions())
    }

    /// Every env offers `actions`.
    pub fn with_actions(n: usize, image_size: i64, actions: Vec<String>) -> Self {
        let frames = crate::policy::with_torch_rng(0, || {
            (0..8)
                .map(|_| {
                    Tensor::randint(256, [image_size, image_size, 3], (Kind::Uint8, Device::Cpu))
                })
                .collect()
        });
        Self {
            n,
            step: 0,
            image_size,
            actions,
            frames,
            episode_len: 8,
            view: None,
        }
    }

    /// These envs with episodes of `shape`.
    pub fn shaped(mut self, shape: &EpisodeShape) -> Self {
        self.episode_len = shape.episode_len.max(1);
        self.view = shape.view.clone();
        self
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
                reset: self.step.is_multiple_of(self.episode_len),
                instruction: "Bring the cup to the coffee table.".into(),
                frame: Some(self.frames[(self.step + b) % self.frames.len()].shallow_clone()),
                feedback: (self.step % 3 == 2).then(|| "yes".to_string()),
                valid_actions: self.actions.clone(),
                perception: self.view.clone(),
            })
            .collect())
    }

    fn step(&mut self, _actions: &[String]) -> Result<Vec<StepFeedback>, EnvError> {
        self.step += 1;
        let done = self.step.is_multiple_of(self.episode_len);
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

/// What `run` measures: the candidate learner path, optionally beside a baseline
/// path (today's), on a synthetic batch with the given action list.
#[derive(Debug, Clone)]
pub struct BenchSpec {
    pub candidate: TrainerConfig,
    /// Measured in the same rounds, interleaved (ABBA), so machine drift cancels.
    pub baseline: Option<TrainerConfig>,
    pub batches: Vec<usize>,
    /// The valid actions every env gets (the world's action list, or `synthetic_actions`).
    pub actions: Vec<String>,
    /// Timed iterations (rollout + PPO update) per path and batch, after one warm-up.
    pub rounds: usize,
    pub shape: EpisodeShape,
}

/// One learner path at one batch size: means over the timed rounds.
#[derive(Debug, Clone, Default, Serialize)]
pub struct PathResult {
    /// Env steps over the wall time of rollout plus update (what bounds training).
    pub steps_per_s: f64,
    pub rollout_s: f64,
    pub update_s: f64,
    pub act_s: f64,
    pub bootstrap_s: f64,
    pub update_forward_s: f64,
    pub update_backward_s: f64,
    pub update_optimizer_s: f64,
    pub decode_tokens_per_step: f64,
    /// Model FLOPs (rollout forwards, update forwards and backwards: `policy::flops`).
    pub flops_per_env_step: f64,
    pub achieved_gflops: f64,
    /// achieved ÷ a 1024² sgemm timed in the same run, on the same threads.
    pub mfu: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct BatchResult {
    pub batch: usize,
    pub rollout_env_steps: usize,
    pub candidate: PathResult,
    pub baseline: Option<PathResult>,
    /// Median over rounds of baseline ÷ candidate iteration time.
    pub speedup: Option<f64>,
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
    pub actions: usize,
    /// A 1024×1024 float matmul, the machine's attainable rate for the MFU.
    pub matmul_gflops: f64,
    pub batches: Vec<BatchResult>,
    pub logits: Vec<LogitsResult>,
}

/// One timed iteration (a rollout, then a PPO update on it).
fn time_iteration(trainer: &mut Trainer, env: &mut SyntheticEnv) -> Result<PathResult, TrainError> {
    let flops0 = crate::policy::flops::total();
    let start = Instant::now();
    let (steps, next_values, rollout) = trainer.collect(env)?;
    let rollout_s = start.elapsed().as_secs_f64();
    let flops1 = crate::policy::flops::total();
    let (adv, ret) = ppo::compute_gae(&steps, env.n, &next_values, 0.99, 0.95);
    let t = Instant::now();
    let update = trainer.update_on(&steps, &adv, &ret, ppo::Objective::Ppo)?;
    let update_s = t.elapsed().as_secs_f64();
    // A backward costs about two forwards.
    let flops = (flops1 - flops0) as f64 + 3.0 * (crate::policy::flops::total() - flops1) as f64;
    let n = steps.len().max(1) as f64;
    let tokens: usize = steps.iter().map(|s| s.record.tokens.len()).sum();
    Ok(PathResult {
        steps_per_s: n / (rollout_s + update_s).max(1e-12),
        rollout_s,
        update_s,
        act_s: rollout.perf.act_s,
        bootstrap_s: rollout.perf.bootstrap_s,
        update_forward_s: update.perf.forward_s,
        update_backward_s: update.perf.backward_s,
        update_optimizer_s: update.perf.optimizer_s,
        decode_tokens_per_step: tokens as f64 / n,
        flops_per_env_step: flops / n,
        achieved_gflops: flops / (rollout_s + update_s).max(1e-12) / 1e9,
        mfu: 0.0,
    })
}

/// Means over rounds of the same path (every round steps the same envs the same
/// number of times, so steps/s is steps over the mean iteration time).
fn mean_of(rounds: &[PathResult], matmul_gflops: f64) -> PathResult {
    let k = rounds.len().max(1) as f64;
    let mean = |f: &dyn Fn(&PathResult) -> f64| rounds.iter().map(f).sum::<f64>() / k;
    let (rollout_s, update_s) = (mean(&|r| r.rollout_s), mean(&|r| r.update_s));
    let secs = (rollout_s + update_s).max(1e-12);
    let steps = mean(&|r| r.steps_per_s * (r.rollout_s + r.update_s));
    let flops = mean(&|r| r.flops_per_env_step);
    let gflops = flops * steps / secs / 1e9;
    PathResult {
        steps_per_s: steps / secs,
        rollout_s,
        update_s,
        act_s: mean(&|r| r.act_s),
        bootstrap_s: mean(&|r| r.bootstrap_s),
        update_forward_s: mean(&|r| r.update_forward_s),
        update_backward_s: mean(&|r| r.update_backward_s),
        update_optimizer_s: mean(&|r| r.update_optimizer_s),
        decode_tokens_per_step: mean(&|r| r.decode_tokens_per_step),
        flops_per_env_step: flops,
        achieved_gflops: gflops,
        mfu: gflops / matmul_gflops.max(1e-12),
    }
}

/// GFLOP/s of a 1024² float matmul on `device` (the best of a few repetitions).
pub fn matmul_gflops(device: Device) -> f64 {
    let _guard = tch::no_grad_guard();
    let n = 1024i64;
    let a = Tensor::randn([n, n], (Kind::Float, device));
    let b = Tensor::randn([n, n], (Kind::Float, device));
    let mut best = f64::INFINITY;
    for _ in 0..5 {
        let start = Instant::now();
        let c = a.matmul(&b);
        let _ = c.sum(Kind::Float).double_value(&[]);
        best = best.min(start.elapsed().as_secs_f64());
    }
    2.0 * (n as f64).powi(3) / best / 1e9
}

/// Runs the whole bench on `device`.
pub fn run(
    spec: &BenchSpec,
    tokenizer: Arc<Tokenizer>,
    device: Device,
) -> Result<BenchReport, TrainError> {
    if let Some(b) = &spec.baseline {
        let (candidate, baseline) = (spec.candidate.rollout_len_at(0), b.rollout_len_at(0));
        if candidate != baseline {
            return Err(TrainError::BenchShape {
                candidate,
                baseline,
            });
        }
    }
    let matmul = matmul_gflops(device);
    let mut results = Vec::new();
    let mut logits = Vec::new();
    let image_size = spec.candidate.policy.image_size;
    for &batch in &spec.batches {
        let configs: Vec<&TrainerConfig> = std::iter::once(&spec.candidate)
            .chain(&spec.baseline)
            .collect();
        let mut built = Vec::new();
        for cfg in &configs {
            let mut trainer = Trainer::new((*cfg).clone(), tokenizer.clone(), batch, device)?;
            let mut env = SyntheticEnv::with_actions(batch, image_size, spec.actions.clone())
                .shaped(&spec.shape);
            // Warm-up (allocator, first-call costs) before timing.
            time_iteration(&mut trainer, &mut env)?;
            built.push((trainer, env));
        }
        // Per path, each round's result; rounds alternate the order (ABBA).
        let mut rounds: Vec<Vec<PathResult>> = vec![Vec::new(); built.len()];
        for round in 0..spec.rounds.max(1) {
            let mut order: Vec<usize> = (0..built.len()).collect();
            if round % 2 == 1 {
                order.reverse();
            }
            for i in order {
                let (trainer, env) = &mut built[i];
                rounds[i].push(time_iteration(trainer, env)?);
            }
        }
        let secs = |r: &PathResult| r.rollout_s + r.update_s;
        let speedup = rounds.get(1).map(|base| {
            let mut ratios: Vec<f64> = base
                .iter()
                .zip(&rounds[0])
                .map(|(b, c)| secs(b) / secs(c).max(1e-12))
                .collect();
            ratios.sort_by(f64::total_cmp);
            ratios[ratios.len() / 2]
        });
        logits.push(logits_cost(&built[0].0, batch, &tokenizer));
        results.push(BatchResult {
            batch,
            rollout_env_steps: spec.candidate.ppo.rollout_len * batch,
            candidate: mean_of(&rounds[0], matmul),
            baseline: rounds.get(1).map(|r| mean_of(r, matmul)),
            speedup,
        });
    }
    Ok(BenchReport {
        config: spec.candidate.policy.name.clone(),
        device: format!("{device:?}"),
        threads: tch::get_num_threads(),
        actions: spec.actions.len(),
        matmul_gflops: matmul,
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
    let gathered = time(&|| gathered_log_probs(&hidden, &policy.language_model, &ids, &valid));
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
        let mut candidate = TrainerConfig::default();
        candidate.policy.image_size = 32;
        candidate.ppo.rollout_len = 2;
        let spec = BenchSpec {
            baseline: Some(candidate.todays_path()),
            candidate,
            batches: vec![2],
            actions: synthetic_actions(),
            rounds: 2,
            shape: EpisodeShape::default(),
        };
        let report = run(&spec, tok, Device::Cpu).unwrap();
        assert_eq!(report.batches.len(), 1);
        let b = &report.batches[0];
        assert!(b.candidate.steps_per_s > 0.0);
        assert!(b.candidate.decode_tokens_per_step >= 2.0);
        assert!(b.candidate.flops_per_env_step > 0.0 && b.candidate.mfu > 0.0);
        assert!(b.baseline.as_ref().is_some_and(|p| p.update_s > 0.0));
        assert!(b.speedup.is_some_and(f64::is_finite));
        assert!(report.logits[0].allowed_tokens > 1);
        assert!(report.logits[0].speedup > 0.0);
    }

    #[test]
    fn shaped_episodes_end_at_their_length_and_carry_the_view() {
        let shape = EpisodeShape {
            episode_len: 3,
            view: Some("Seen: red cup on the sofa".into()),
        };
        let mut env = SyntheticEnv::new(2, 8).shaped(&shape);
        let mut ends = Vec::new();
        for _ in 0..6 {
            let obs = env.observe().unwrap();
            assert_eq!(obs[0].perception.as_deref(), shape.view.as_deref());
            ends.push(env.step(&[String::new(), String::new()]).unwrap()[0].done);
        }
        assert_eq!(ends, [false, false, true, false, false, true]);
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
