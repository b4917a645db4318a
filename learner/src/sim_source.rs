//! The real world in process: a vector of `sim::Env`s drawn by one wgpu renderer,
//! with each episode's own valid actions for the grammar, and greedy evaluation of
//! a policy on held-out episodes.

use std::sync::Arc;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tch::Tensor;

use crate::agent::{Agent, AgentConfig, Observation};
use crate::policy::Policy;
use crate::tokenizer::Tokenizer;
use crate::train::{EnvError, StepFeedback, VecEnv};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimSourceConfig {
    pub n_envs: usize,
    /// Seeds the training pool and the episode draws.
    pub seed: u64,
    /// Training episodes generated up front; resets draw from them at random.
    pub pool_size: usize,
    pub sim: sim::SimConfig,
    /// Evaluate greedily every this many updates (0 = never during training).
    pub eval_every: u64,
    pub eval_episodes: usize,
    pub eval_split: sim::Split,
    pub eval_seed: u64,
}

/// The expert a warm start clones (`sim.view.expert`).
pub use sim::view::Expert;

impl Default for SimSourceConfig {
    fn default() -> Self {
        Self {
            n_envs: 8,
            seed: 0,
            pool_size: 512,
            sim: sim::SimConfig::default(),
            eval_every: 0,
            eval_episodes: 50,
            eval_split: sim::Split::UnseenScenes,
            eval_seed: 1,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum SimSourceError {
    #[error("generating {split:?} episodes: {reason}")]
    Generate { split: sim::Split, reason: String },
    #[error("the {split:?} episode pool is empty (pool_size or eval_episodes is 0)")]
    EmptyPool { split: sim::Split },
    #[error("building episode {episode_id}: {reason}")]
    Build { episode_id: String, reason: String },
    #[error("starting the renderer: {0}")]
    Renderer(String),
    #[error("n_envs is 0")]
    NoEnvs,
}

/// Where each env's next episode comes from.
enum Draw {
    /// Uniformly from the pool (training).
    Random(Box<ChaCha8Rng>),
    /// Env i plays pool[i] once (evaluation); later resets replay it, uncounted.
    Fixed,
}

pub struct SimVecEnv {
    pool: Vec<sim::EpisodeSpec>,
    cfg: sim::SimConfig,
    envs: Vec<sim::Env>,
    /// The episode each env plays (pool index).
    playing: Vec<usize>,
    renderer: render::Renderer,
    image_size: u32,
    frame: Vec<u8>,
    draw: Draw,
    fresh: Vec<bool>,
    /// Each env's episode view (where its robot has been, for the explorer).
    views: Vec<sim::view::EpisodeView>,
    answers: Vec<Option<String>>,
    current: Option<Vec<Observation>>,
    finals: Vec<Option<Observation>>,
}

impl std::fmt::Debug for SimVecEnv {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimVecEnv")
            .field("envs", &self.envs.len())
            .field("pool", &self.pool.len())
            .finish()
    }
}

fn build(spec: &sim::EpisodeSpec, cfg: &sim::SimConfig) -> Result<sim::Env, SimSourceError> {
    sim::Env::new(spec, cfg).map_err(|e| SimSourceError::Build {
        episode_id: spec.episode_id.clone(),
        reason: e.to_string(),
    })
}

fn generate(
    split: sim::Split,
    n: usize,
    seed: u64,
    cfg: &sim::SimConfig,
) -> Result<Vec<sim::EpisodeSpec>, SimSourceError> {
    let pool =
        sim::generate_episodes(split, n, seed, cfg).map_err(|e| SimSourceError::Generate {
            split,
            reason: e.to_string(),
        })?;
    if pool.is_empty() {
        return Err(SimSourceError::EmptyPool { split });
    }
    Ok(pool)
}

impl SimVecEnv {
    /// The text shown after env `b`'s frame, if any is configured.
    fn text_view(&self, b: usize) -> Option<String> {
        self.views[b].text(&self.envs[b], &self.cfg)
    }

    /// Training envs over a pool of `cfg.pool_size` train episodes.
    pub fn train(cfg: &SimSourceConfig, image_size: u32) -> Result<Self, SimSourceError> {
        let pool = generate(sim::Split::Train, cfg.pool_size, cfg.seed, &cfg.sim)?;
        let rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xd0a5_eed5);
        Self::new(
            pool,
            cfg,
            image_size,
            cfg.n_envs,
            Draw::Random(Box::new(rng)),
        )
    }

    /// One env per held-out episode, each played once from its start.
    pub fn eval(cfg: &SimSourceConfig, image_size: u32) -> Result<Self, SimSourceError> {
        let pool = generate(cfg.eval_split, cfg.eval_episodes, cfg.eval_seed, &cfg.sim)?;
        let n = pool.len();
        Self::new(pool, cfg, image_size, n, Draw::Fixed)
    }

    fn new(
        pool: Vec<sim::EpisodeSpec>,
        cfg: &SimSourceConfig,
        image_size: u32,
        n_envs: usize,
        mut draw: Draw,
    ) -> Result<Self, SimSourceError> {
        if n_envs == 0 {
            return Err(SimSourceError::NoEnvs);
        }
        let render_cfg = render::RenderConfig {
            height: image_size,
            width: image_size,
            hfov_deg: cfg.sim.hfov_deg,
            ..render::RenderConfig::default()
        };
        let renderer = render::Renderer::new(&render_cfg)
            .map_err(|e| SimSourceError::Renderer(e.to_string()))?;
        let mut envs = Vec::with_capacity(n_envs);
        let mut playing = Vec::with_capacity(n_envs);
        for i in 0..n_envs {
            let idx = match &mut draw {
                Draw::Random(rng) => rng.random_range(0..pool.len()),
                Draw::Fixed => i % pool.len(),
            };
            envs.push(build(&pool[idx], &cfg.sim)?);
            playing.push(idx);
        }
        Ok(Self {
            pool,
            cfg: cfg.sim.clone(),
            fresh: vec![true; n_envs],
            views: envs.iter().map(sim::view::EpisodeView::new).collect(),
            answers: vec![None; n_envs],
            finals: (0..n_envs).map(|_| None).collect(),
            envs,
            playing,
            renderer,
            image_size,
            frame: vec![0; (image_size * image_size * 3) as usize],
            draw,
            current: None,
        })
    }

    /// The episode env `b` plays now.
    pub fn spec(&self, b: usize) -> &sim::EpisodeSpec {
        &self.pool[self.playing[b]]
    }

    /// The action space of env `b` now: its valid actions over the receptacles
    /// the generator may use, with the configured skills.
    pub fn actions(&self, b: usize) -> Vec<String> {
        sim::view::EpisodeView::actions(&self.envs[b], &self.cfg)
    }

    fn observation(&mut self, b: usize, reset: bool) -> Result<Observation, EnvError> {
        let view = scene_view::scene_view(self.envs[b].world());
        self.renderer
            .render_into(&view, &mut self.frame)
            .map_err(|e| EnvError::Failed(format!("render failed: {e}")))?;
        let s = i64::from(self.image_size);
        let pixels = Tensor::from_slice(&self.frame).view([s, s, 3]);
        Ok(Observation {
            reset,
            instruction: self.envs[b].instruction().to_owned(),
            frame: Some(pixels),
            feedback: if reset { None } else { self.answers[b].clone() },
            valid_actions: self.actions(b),
            perception: self.text_view(b),
        })
    }

    /// Starts every env's episode afresh (with `Draw::Fixed`, the same episode
    /// again), so an evaluation never begins where the last one stopped.
    pub fn restart_all(&mut self) -> Result<(), EnvError> {
        for b in 0..self.envs.len() {
            self.reset_env(b)?;
        }
        self.current = None;
        self.finals = (0..self.envs.len()).map(|_| None).collect();
        Ok(())
    }

    fn reset_env(&mut self, b: usize) -> Result<(), EnvError> {
        let idx = match &mut self.draw {
            Draw::Random(rng) => rng.random_range(0..self.pool.len()),
            Draw::Fixed => self.playing[b],
        };
        self.envs[b] =
            build(&self.pool[idx], &self.cfg).map_err(|e| EnvError::Failed(e.to_string()))?;
        self.playing[b] = idx;
        self.fresh[b] = true;
        self.views[b] = sim::view::EpisodeView::new(&self.envs[b]);
        self.answers[b] = None;
        Ok(())
    }
}

impl VecEnv for SimVecEnv {
    fn n_envs(&self) -> usize {
        self.envs.len()
    }

    fn expert_actions(&self) -> Option<Vec<String>> {
        Some(
            (0..self.envs.len())
                .map(|b| self.views[b].expert_action(&self.envs[b], &self.cfg))
                .collect(),
        )
    }

    fn observe(&mut self) -> Result<Vec<Observation>, EnvError> {
        if self.current.is_none() {
            let mut obs = Vec::with_capacity(self.envs.len());
            for b in 0..self.envs.len() {
                obs.push(self.observation(b, self.fresh[b])?);
            }
            self.current = Some(obs);
        }
        let held = self
            .current
            .as_ref()
            .map(|obs| obs.iter().map(Observation::shallow_clone).collect());
        held.ok_or_else(|| EnvError::Failed("no observation".into()))
    }

    fn final_observations(&mut self) -> Vec<Option<Observation>> {
        std::mem::take(&mut self.finals)
    }

    fn step(&mut self, actions: &[String]) -> Result<Vec<StepFeedback>, EnvError> {
        if actions.len() != self.envs.len() {
            return Err(EnvError::Failed(format!(
                "{} actions for {} envs",
                actions.len(),
                self.envs.len()
            )));
        }
        self.current = None;
        self.finals = (0..self.envs.len()).map(|_| None).collect();
        let mut out = Vec::with_capacity(actions.len());
        for (b, action) in actions.iter().enumerate() {
            let o = self.envs[b].step_with_oracle(action);
            self.views[b].after_step(&self.envs[b]);
            self.fresh[b] = false;
            self.answers[b] = o.answer.clone();
            if o.truncated {
                self.finals[b] = Some(self.observation(b, false)?);
            }
            if o.done {
                self.reset_env(b)?;
            }
            out.push(StepFeedback {
                reward: o.reward,
                done: o.done,
                truncated: o.truncated,
                success: o.success,
            });
        }
        Ok(out)
    }
}

/// Held-out success of a policy: one greedy (or sampled) episode per env.
#[derive(Debug, Clone, Default, Serialize)]
pub struct EvalSummary {
    pub split: String,
    pub episodes: usize,
    pub successes: usize,
    pub success_rate: f64,
    pub mean_length: f64,
    /// (task type, episodes, successes)
    pub by_task: Vec<(String, usize, usize)>,
    /// Share of the policy's actions equal to what the explorer expert would do
    /// in the same state (None when that expert was not consulted).
    pub expert_agreement: Option<f64>,
    /// Every episode's actions beside the expert's, for reading failures.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub traces: Vec<EpisodeTrace>,
}

/// One evaluated episode, step by step.
#[derive(Debug, Clone, serde::Serialize)]
pub struct EpisodeTrace {
    pub instruction: String,
    pub task_type: String,
    pub success: bool,
    /// (the policy's action, the expert's action in that state)
    pub steps: Vec<(String, String)>,
}

/// Plays every episode of `env` (built by `SimVecEnv::eval`) once.
pub fn evaluate(
    policy: &Policy,
    tokenizer: Arc<Tokenizer>,
    env: &mut SimVecEnv,
    greedy: bool,
    agent_cfg: &AgentConfig,
    seed: u64,
) -> Result<EvalSummary, EnvError> {
    let n = env.n_envs();
    let mut agent = Agent::new(
        policy,
        tokenizer,
        n,
        AgentConfig {
            free_question_prefix: None,
            greedy,
            ..agent_cfg.clone()
        },
    )
    .map_err(|e| EnvError::Failed(e.to_string()))?;
    // Envs that finished early in the last evaluation went on into a replay of
    // their episode; every evaluation starts from the episodes' first step.
    env.restart_all()?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut result: Vec<Option<(bool, u32)>> = vec![None; n];
    let mut lengths = vec![0u32; n];
    let mut traces: Vec<EpisodeTrace> = Vec::with_capacity(n);
    // Every episode ends by the sim's step limit at the latest.
    for _ in 0..=env.cfg.max_steps {
        if result.iter().all(Option::is_some) {
            break;
        }
        let obs = env.observe()?;
        if traces.is_empty() {
            traces = (0..n)
                .map(|b| EpisodeTrace {
                    instruction: obs[b].instruction.clone(),
                    task_type: env.pool[b % env.pool.len()].task_type.as_str().to_owned(),
                    success: false,
                    steps: Vec::new(),
                })
                .collect();
        }
        let expert: Vec<String> = (0..n)
            .map(|b| env.views[b].explorer_action(&env.envs[b], &env.cfg))
            .collect();
        let actions: Vec<String> = agent
            .act(policy, &obs, &mut rng)
            .map_err(|e| EnvError::Failed(e.to_string()))?
            .into_iter()
            .map(|r| r.text)
            .collect();
        let feedback = env.step(&actions)?;
        for (b, fb) in feedback.iter().enumerate() {
            if result[b].is_some() {
                continue;
            }
            tracing::debug!(env = b, action = %actions[b], reward = fb.reward, "eval step");
            traces[b]
                .steps
                .push((actions[b].clone(), expert[b].clone()));
            traces[b].success = fb.success;
            lengths[b] += 1;
            if fb.done {
                result[b] = Some((fb.success, lengths[b]));
            }
        }
    }
    let mut by_task: Vec<(String, usize, usize)> = Vec::new();
    let mut successes = 0;
    let mut total_len = 0u64;
    for (b, r) in result.iter().enumerate() {
        let (ok, len) = r.unwrap_or((false, lengths[b]));
        successes += usize::from(ok);
        total_len += u64::from(len);
        let t = env.pool[b % env.pool.len()].task_type.as_str().to_owned();
        match by_task.iter_mut().find(|e| e.0 == t) {
            Some(e) => {
                e.1 += 1;
                e.2 += usize::from(ok);
            }
            None => by_task.push((t, 1, usize::from(ok))),
        }
    }
    Ok(EvalSummary {
        split: env
            .pool
            .first()
            .map(|s| s.split.as_str().to_owned())
            .unwrap_or_default(),
        episodes: n,
        successes,
        success_rate: successes as f64 / n.max(1) as f64,
        mean_length: total_len as f64 / n.max(1) as f64,
        by_task,
        expert_agreement: {
            let all = traces.iter().flat_map(|t| &t.steps);
            let (same, total) = all.fold((0usize, 0usize), |(s, t), (a, e)| {
                (s + usize::from(a == e), t + 1)
            });
            (total > 0).then(|| same as f64 / total as f64)
        },
        traces,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The small world of `configs/small.toml`, with tiny frames.
    fn small() -> SimSourceConfig {
        let text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../configs/small.toml"
        ))
        .unwrap();
        let cfg: crate::LearnerConfig = toml::from_str(&text).unwrap();
        match cfg.source {
            crate::run::EnvSource::Sim(mut s) => {
                s.n_envs = 3;
                s.pool_size = 12;
                s.eval_episodes = 4;
                s
            }
            other => panic!("configs/small.toml has source {other:?}"),
        }
    }

    /// The expert's plan stays inside the restricted action space, frames are
    /// real renders, answers come back as feedback, and a solved episode resets.
    #[test]
    fn expert_plays_the_small_world_through_the_vec_env() {
        tch::set_num_threads(1);
        let cfg = small();
        let mut env = SimVecEnv::train(&cfg, 32).unwrap();
        let mut solved = [false; 3];
        let first_attribute = (0..3).any(|b| env.spec(b).task_type == sim::TaskType::Attribute);
        let mut asked = false;
        let mut ended = [true; 3];
        for _ in 0..cfg.sim.max_steps {
            let obs = env.observe().unwrap();
            let mut actions = Vec::new();
            for (b, o) in obs.iter().enumerate() {
                // A new episode starts exactly after one ended, without stale answers.
                assert_eq!(o.reset, ended[b], "env {b}");
                assert!(!o.reset || o.feedback.is_none());
                let frame = o.frame.as_ref().unwrap();
                assert_eq!(frame.size(), [32, 32, 3]);
                assert!(frame.to_kind(tch::Kind::Float).std(true).double_value(&[]) > 1.0);
                for a in &o.valid_actions {
                    assert!(
                        cfg.sim
                            .view
                            .action_prefixes
                            .iter()
                            .any(|p| a.starts_with(p.as_str())),
                        "{a}"
                    );
                }
                let expert = env.envs[b].expert_action();
                assert!(
                    solved[b] || o.valid_actions.contains(&expert),
                    "expert {expert:?} not in {:?}",
                    o.valid_actions
                );
                if o.feedback.is_some() {
                    asked = true;
                }
                actions.push(expert);
            }
            for (b, fb) in env.step(&actions).unwrap().iter().enumerate() {
                ended[b] = fb.done;
                if fb.done && !solved[b] {
                    assert!(fb.success, "env {b} ended without success");
                    solved[b] = true;
                }
            }
            if solved.iter().all(|&s| s) {
                break;
            }
        }
        assert!(solved.iter().all(|&s| s), "{solved:?}");
        // The expert asks in attribute tasks; the answer comes back as feedback.
        assert!(!first_attribute || asked);
    }

    /// The state line names where the robot stands and what it holds, and it
    /// changes with the expert's nav and pick; without the flag it is absent.
    #[test]
    fn state_text_follows_the_robot() {
        let mut cfg = small();
        cfg.sim.view.perception_text = true;
        cfg.sim.view.state_text = true;
        let mut env = SimVecEnv::train(&cfg, 16).unwrap();
        let first = env.observe().unwrap();
        let text = first[0].perception.clone().unwrap();
        assert!(text.starts_with("Seen: "), "{text}");
        assert!(
            text.ends_with("\nYou are at no receptacle, holding nothing."),
            "{text}"
        );
        let (mut navs, mut picks) = (0, 0);
        let mut last: Option<String> = None;
        for _ in 0..cfg.sim.max_steps {
            let o = env.observe().unwrap().swap_remove(0);
            if o.reset && last.is_some() {
                break;
            }
            let text = o.perception.unwrap();
            let world = env.envs[0].world();
            let arg = |a: &str, skill: &str| {
                a.strip_prefix(skill)
                    .and_then(|a| a.strip_suffix(')'))
                    .map(str::to_owned)
            };
            if let Some(r) = last.as_deref().and_then(|a| arg(a, "nav(")) {
                assert!(text.contains(&format!("You are at the {r},")), "{text}");
                navs += 1;
            }
            if let Some(obj) = last.as_deref().and_then(|a| arg(a, "pick(")) {
                assert!(world.holding.is_some());
                assert!(text.ends_with(&format!("holding {obj}.")), "{text}");
                picks += 1;
            }
            let actions = env.expert_actions().unwrap();
            last = Some(actions[0].clone());
            env.step(&actions).unwrap();
        }
        assert!(navs > 0 && picks > 0, "navs {navs}, picks {picks}");
        cfg.sim.view.state_text = false;
        cfg.sim.view.perception_text = false;
        let mut plain = SimVecEnv::train(&cfg, 16).unwrap();
        assert!(plain.observe().unwrap()[0].perception.is_none());
    }

    /// The search line is the explorer's queue: while it searches, it goes to
    /// the first name there, and a receptacle once reached leaves the line.
    #[test]
    fn search_text_lists_the_explorers_queue() {
        let mut cfg = small();
        cfg.sim.view.perception_text = false;
        cfg.sim.view.state_text = false;
        cfg.sim.view.search_text = true;
        let mut env = SimVecEnv::train(&cfg, 16).unwrap();
        let mut searched = 0;
        for _ in 0..3 * cfg.sim.max_steps {
            let obs = env.observe().unwrap();
            let actions = env.expert_actions().unwrap();
            for (b, (o, a)) in obs.iter().zip(&actions).enumerate() {
                let text = o.perception.as_deref().unwrap();
                let queue = text.strip_prefix("Not searched yet: ").unwrap();
                let queue = queue.strip_suffix('.').unwrap();
                let names: Vec<&str> = queue.split(", ").collect();
                let e = &env.envs[b];
                if let Some(at) = e.at() {
                    assert!(!names.contains(&e.world().receptacles[at].name.as_str()));
                }
                let searching = e.world().holding.is_none()
                    && !e.relevant_objects().into_iter().any(|i| e.seen(i));
                if searching && a.starts_with("nav(") && queue != "nothing" {
                    assert_eq!(format!("nav({})", names[0]), *a, "{text}");
                    searched += 1;
                }
            }
            env.step(&actions).unwrap();
        }
        assert!(searched > 0);
    }

    #[test]
    fn evaluation_counts_every_held_out_episode_once() {
        tch::set_num_threads(1);
        let cfg = small();
        let mut policy_cfg = crate::policy::PolicyConfig::tiny();
        policy_cfg.image_size = 32;
        let vs = tch::nn::VarStore::new(tch::Device::Cpu);
        let policy = Policy::build(&vs.root(), &policy_cfg).unwrap();
        let tok = Arc::new(Tokenizer::load_default(None).unwrap());
        let mut env = SimVecEnv::eval(&cfg, 32).unwrap();
        assert!(env.pool.iter().all(|s| s.split == sim::Split::UnseenScenes));
        let out = evaluate(&policy, tok, &mut env, true, &AgentConfig::default(), 0).unwrap();
        assert_eq!(out.episodes, 4);
        assert_eq!(out.by_task.iter().map(|t| t.1).sum::<usize>(), 4);
        assert!(out.successes <= 4);
        assert!(out.mean_length >= 1.0 && out.mean_length <= f64::from(cfg.sim.max_steps));
        assert_eq!(out.split, "unseen_scenes");
    }

    /// An eval env whose episodes ended early ran on into replays of them;
    /// `restart_all` (which every evaluation begins with) puts each back at
    /// its first step, frame for frame.
    #[test]
    fn restart_all_starts_each_eval_episode_from_its_first_step() {
        let cfg = small();
        let mut env = SimVecEnv::eval(&cfg, 16).unwrap();
        let first = env.observe().unwrap();
        let first_expert = env.expert_actions().unwrap();
        for _ in 0..cfg.sim.max_steps {
            let actions = env.expert_actions().unwrap();
            env.step(&actions).unwrap();
        }
        let later = env.observe().unwrap();
        assert!(later.iter().any(|o| !o.reset), "no env is mid-episode");
        env.restart_all().unwrap();
        let again = env.observe().unwrap();
        assert_eq!(env.expert_actions().unwrap(), first_expert);
        for (a, b) in again.iter().zip(&first) {
            assert!(a.reset);
            assert_eq!(a.instruction, b.instruction);
            assert_eq!(a.perception, b.perception);
            assert!(a.frame.as_ref().unwrap().equal(b.frame.as_ref().unwrap()));
        }
    }

    /// Episodes cut by the step limit bootstrap from V(final obs) by default,
    /// and end like failures (no value after them) without it.
    #[test]
    fn the_step_limit_bootstraps_only_when_asked() {
        let (mut cfg, mut trainer, _) = small_trainer(Default::default());
        cfg.sim.max_steps = 2;
        let mut env = SimVecEnv::train(&cfg, 16).unwrap();
        let (steps, _, _) = trainer.collect(&mut env).unwrap();
        let cut: Vec<&crate::ppo::Transition> = steps.iter().filter(|s| s.truncated).collect();
        assert!(
            !cut.is_empty(),
            "a random policy solved every episode in 2 steps"
        );
        assert!(cut.iter().any(|s| s.bootstrap_value != 0.0));
        trainer.cfg.ppo.bootstrap_truncated = false;
        let (steps, _, _) = trainer.collect(&mut env).unwrap();
        assert!(steps.iter().any(|s| s.truncated));
        assert!(steps.iter().all(|s| s.bootstrap_value == 0.0));
    }

    /// A trainer on 16-pixel frames and 6-step rollouts over the small world.
    fn small_trainer(
        mut tcfg: crate::train::TrainerConfig,
    ) -> (SimSourceConfig, crate::train::Trainer, SimVecEnv) {
        tch::set_num_threads(1);
        let cfg = small();
        tcfg.policy.image_size = 16;
        tcfg.ppo.rollout_len = 6;
        let tok = Arc::new(Tokenizer::load_default(None).unwrap());
        let trainer = crate::train::Trainer::new(tcfg, tok, cfg.n_envs, tch::Device::Cpu).unwrap();
        let env = SimVecEnv::train(&cfg, 16).unwrap();
        (cfg, trainer, env)
    }

    /// One rollout with the expert acting, and its GAE advantages and returns.
    fn expert_rollout(
        trainer: &mut crate::train::Trainer,
        env: &mut SimVecEnv,
        n_envs: usize,
    ) -> (Vec<crate::ppo::Transition>, Vec<f32>, Vec<f32>) {
        let expert = crate::train::Steering {
            expert_share: 1.0,
            label: false,
        };
        let (steps, next, _) = trainer.collect_as(env, expert).unwrap();
        let (adv, ret) = crate::ppo::compute_gae(&steps, n_envs, &next, 0.99, 0.95);
        (steps, adv, ret)
    }

    /// `clone_sum_tokens` clones each action's summed token log-prob; without it
    /// the length-normalised mean. Measured at lr 0, so both see the same weights.
    #[test]
    fn clone_loss_sums_the_tokens_when_asked() {
        let mut tcfg = crate::train::TrainerConfig::default();
        tcfg.ppo.learning_rate = 0.0;
        let (cfg, mut trainer, mut env) = small_trainer(tcfg);
        let (steps, adv, ret) = expert_rollout(&mut trainer, &mut env, cfg.n_envs);
        let records: Vec<&crate::agent::ActionRecord> = steps.iter().map(|s| &s.record).collect();
        let (logp, _, _) =
            tch::no_grad(|| crate::agent::evaluate(&trainer.policy, &records)).unwrap();
        let logp: Vec<f32> = Vec::<f32>::try_from(&logp).unwrap();
        let n = logp.len() as f64;
        let mean = -logp.iter().map(|&l| f64::from(l)).sum::<f64>() / n;
        let summed = -logp
            .iter()
            .zip(&records)
            .map(|(&l, r)| f64::from(l) * r.tokens.len() as f64)
            .sum::<f64>()
            / n;
        assert!(records.iter().any(|r| r.tokens.len() > 2));
        let got_mean = trainer
            .update_on(&steps, &adv, &ret, crate::ppo::Objective::Clone)
            .unwrap()
            .bc_loss;
        trainer.cfg.ppo.clone_sum_tokens = true;
        let got_sum = trainer
            .update_on(&steps, &adv, &ret, crate::ppo::Objective::Clone)
            .unwrap()
            .bc_loss;
        assert!(
            (got_mean - mean).abs() < 1e-4 * mean.abs().max(1.0),
            "{got_mean} vs {mean}"
        );
        assert!(
            (got_sum - summed).abs() < 1e-4 * summed.abs().max(1.0),
            "{got_sum} vs {summed}"
        );
        assert!(summed > 1.5 * mean, "{summed} vs {mean}");
    }

    /// `minibatch_by_env` changes which steps share a minibatch (and packs an env's
    /// steps into one decoder row), not the loss: at lr 0 both give the same.
    #[test]
    fn minibatches_by_env_give_the_same_loss() {
        let mut tcfg = crate::train::TrainerConfig::default();
        tcfg.ppo.learning_rate = 0.0;
        let (cfg, mut trainer, mut env) = small_trainer(tcfg);
        let (steps, adv, ret) = expert_rollout(&mut trainer, &mut env, cfg.n_envs);
        let mut losses = Vec::new();
        for by_env in [false, true] {
            trainer.cfg.ppo.minibatch_by_env = by_env;
            for objective in [crate::ppo::Objective::Clone, crate::ppo::Objective::Ppo] {
                let s = trainer.update_on(&steps, &adv, &ret, objective).unwrap();
                losses.push([s.policy_loss, s.value_loss, s.entropy]);
            }
        }
        for (shuffled, by_env) in losses[..2].iter().zip(&losses[2..]) {
            for (a, b) in shuffled.iter().zip(by_env) {
                assert!(
                    (a - b).abs() < 1e-5 * a.abs().max(1.0),
                    "{shuffled:?} vs {by_env:?}"
                );
            }
        }
    }

    /// `context_lm_coef` adds a next-token loss on the contexts' text; training on
    /// it lowers it, and without it no such loss is computed.
    #[test]
    fn context_lm_loss_is_reported_and_falls_when_trained() {
        let mut tcfg = crate::train::TrainerConfig::default();
        tcfg.ppo.learning_rate = 3e-3;
        tcfg.ppo.minibatch_by_env = true;
        let (cfg, mut trainer, mut env) = small_trainer(tcfg);
        let (steps, adv, ret) = expert_rollout(&mut trainer, &mut env, cfg.n_envs);
        let off = trainer
            .update_on(&steps, &adv, &ret, crate::ppo::Objective::Clone)
            .unwrap();
        assert_eq!(off.context_lm_loss, 0.0);
        trainer.cfg.ppo.context_lm_coef = 1.0;
        let first = trainer
            .update_on(&steps, &adv, &ret, crate::ppo::Objective::Clone)
            .unwrap()
            .context_lm_loss;
        // Near ln(distinct tokens) at the start: dozens of candidates.
        assert!(first > 2.0, "{first}");
        let mut last = first;
        for _ in 0..5 {
            last = trainer
                .update_on(&steps, &adv, &ret, crate::ppo::Objective::Clone)
                .unwrap()
                .context_lm_loss;
        }
        assert!(last < 0.8 * first, "context NLL {first} -> {last}");
    }

    /// The warm start acts as the expert (so its rollouts succeed) and makes the
    /// expert's actions likelier; then PPO takes over.
    #[test]
    fn warm_start_clones_the_expert_then_hands_over_to_ppo() {
        let (cfg, mut trainer, mut env) = small_trainer(crate::train::TrainerConfig {
            warm_start_updates: 3,
            ..Default::default()
        });
        // Cloning raises the likelihood of the expert's actions on one rollout.
        let (steps, adv, ret) = expert_rollout(&mut trainer, &mut env, cfg.n_envs);
        let before: f32 = steps.iter().map(|s| s.record.logprob).sum();
        for _ in 0..3 {
            trainer
                .update_on(&steps, &adv, &ret, crate::ppo::Objective::Clone)
                .unwrap();
        }
        let records: Vec<&crate::agent::ActionRecord> = steps.iter().map(|s| &s.record).collect();
        let (logp, _, v0) =
            tch::no_grad(|| crate::agent::evaluate(&trainer.policy, &records)).unwrap();
        let after = logp.sum(tch::Kind::Float).double_value(&[]) as f32;
        assert!(after > before, "expert log-likelihood {before} -> {after}");
        // Fitting the critic alone moves the values, not the policy.
        trainer
            .update_on(&steps, &adv, &ret, crate::ppo::Objective::Value)
            .unwrap();
        let (logp2, _, v1) =
            tch::no_grad(|| crate::agent::evaluate(&trainer.policy, &records)).unwrap();
        assert!(logp2.equal(&logp), "the value phase moved the policy");
        assert!(!v1.equal(&v0), "the value phase did not move the values");
        // The warm-start updates act as the expert: every finished episode succeeds.
        for _ in 0..3 {
            let stats = trainer.iterate(&mut env).unwrap();
            assert_eq!(stats.rollout.successes, stats.rollout.episodes);
        }
        assert!(trainer.counters.episodes > 0);
        // PPO from here: the policy's own actions, so not every episode succeeds.
        let ppo = trainer.iterate(&mut env).unwrap();
        assert_eq!(ppo.counters.update, 4);
        assert!(ppo.update.approx_kl.is_finite());
    }

    /// Cloning updates collect `warm_start_rollout_len` steps per env, PPO updates
    /// `ppo.rollout_len`, and the env-step budget counts each at its own length.
    #[test]
    fn cloning_and_ppo_rollouts_may_differ_in_length() {
        let mut tcfg = crate::train::TrainerConfig {
            warm_start_updates: 2,
            warm_start_rollout_len: 2,
            ..Default::default()
        };
        // small_trainer's PPO rollout length.
        tcfg.ppo.rollout_len = 6;
        let (cfg, mut trainer, mut env) = small_trainer(tcfg.clone());
        let n = cfg.n_envs;
        let lens: Vec<usize> = (0..3)
            .map(|_| trainer.iterate(&mut env).unwrap().rollout.steps / n)
            .collect();
        assert_eq!(lens, [2, 2, 6]);
        assert_eq!(trainer.counters.global_step, (10 * n) as u64);
        // 2 cloning updates of 2 steps then PPO updates of 6, per env.
        let total = |per_env: usize| (per_env * n) as u64;
        assert_eq!(tcfg.updates_for_steps(total(4), 0, 0, n), 2);
        assert_eq!(tcfg.updates_for_steps(total(3), 0, 0, n), 2);
        assert_eq!(tcfg.updates_for_steps(total(16), 0, 0, n), 4);
        assert_eq!(tcfg.updates_for_steps(total(17), 0, 0, n), 5);
        // From a checkpoint after the cloning, or midway through PPO.
        assert_eq!(tcfg.updates_for_steps(total(16), 2, total(4), n), 4);
        assert_eq!(tcfg.updates_for_steps(total(16), 3, total(10), n), 4);
        let one_len = crate::train::TrainerConfig {
            warm_start_rollout_len: 0,
            ..tcfg
        };
        assert_eq!(one_len.updates_for_steps(total(16), 0, 0, n), 3);
    }

    /// Cloning updates split their batch into `warm_start_num_minibatches`, PPO updates
    /// into `ppo.num_minibatches`.
    #[test]
    fn cloning_may_use_its_own_minibatch_count() {
        let mut tcfg = crate::train::TrainerConfig {
            warm_start_updates: 1,
            warm_start_num_minibatches: 1,
            ..Default::default()
        };
        tcfg.ppo.num_minibatches = 2;
        let epochs = tcfg.ppo.update_epochs;
        let (_, mut trainer, mut env) = small_trainer(tcfg);
        let steps: Vec<usize> = (0..2)
            .map(|_| trainer.iterate(&mut env).unwrap().update.minibatch_steps)
            .collect();
        assert_eq!(steps, [epochs, 2 * epochs]);
    }

    /// DAgger: the policy acts and every step is labelled with the explorer's
    /// action in that state; cloning the labels makes them likelier, and the
    /// PPO cloning term (`bc_coef`) reports their NLL.
    #[test]
    fn dagger_labels_the_policys_own_states_with_the_expert() {
        let (cfg, mut trainer, mut env) = small_trainer(crate::train::TrainerConfig {
            warm_start_updates: 2,
            warm_start_mode: crate::train::WarmStart::Dagger,
            ..Default::default()
        });
        // Forced and labelled by the same expert: the label is, token for token and
        // allowed set for allowed set, what decoding it recorded.
        let both = crate::train::Steering {
            expert_share: 1.0,
            label: true,
        };
        let (forced, _, _) = trainer.collect_as(&mut env, both).unwrap();
        for s in &forced {
            let label = s.record.label.as_ref().expect("every step labelled");
            assert_eq!(label.tokens, s.record.tokens);
            assert_eq!(label.allowed, s.record.allowed);
            assert_eq!(label.text, s.record.text);
        }
        // The untrained policy acting: labelled everywhere, often disagreeing.
        let own = crate::train::Steering {
            expert_share: 0.0,
            label: true,
        };
        let (steps, next, stats) = trainer.collect_as(&mut env, own).unwrap();
        assert!(steps.iter().all(|s| s.record.label.is_some()));
        let agreement = stats.expert_agreement.unwrap();
        assert!(
            agreement < 1.0,
            "a random policy agreed with the expert everywhere"
        );
        let relabelled: Vec<crate::agent::ActionRecord> =
            steps.iter().filter_map(|s| s.record.relabelled()).collect();
        let refs: Vec<&crate::agent::ActionRecord> = relabelled.iter().collect();
        let label_ll = |t: &crate::train::Trainer| {
            tch::no_grad(|| crate::agent::evaluate(&t.policy, &refs))
                .unwrap()
                .0
                .sum(tch::Kind::Float)
                .double_value(&[])
        };
        let before = label_ll(&trainer);
        let (adv, ret) = crate::ppo::compute_gae(&steps, cfg.n_envs, &next, 0.99, 0.95);
        for _ in 0..3 {
            let stats = trainer
                .update_on(&steps, &adv, &ret, crate::ppo::Objective::Clone)
                .unwrap();
            // Every label has a skill, and each epoch counts every step once.
            let counted: u64 = stats.bc_by_skill.count.iter().sum();
            assert_eq!(counted, (steps.len() * stats.epochs) as u64);
        }
        let after = label_ll(&trainer);
        assert!(after > before, "label log-likelihood {before} -> {after}");
        // PPO's cloning term: off by default, the labels' NLL when on.
        let off = trainer
            .update_on(&steps, &adv, &ret, crate::ppo::Objective::Ppo)
            .unwrap();
        assert_eq!(off.bc_loss, 0.0);
        trainer.cfg.ppo.bc_coef = 0.5;
        let on = trainer
            .update_on(&steps, &adv, &ret, crate::ppo::Objective::Ppo)
            .unwrap();
        assert!(on.bc_loss > 0.0 && on.bc_loss.is_finite(), "{}", on.bc_loss);
        // A warm-start iteration in DAgger mode with beta 0: the policy acts.
        let it = trainer.iterate(&mut env).unwrap();
        assert!(it.rollout.expert_agreement.is_some());
    }

    #[test]
    fn warm_start_without_an_expert_is_a_clear_error() {
        let tcfg = crate::train::TrainerConfig {
            warm_start_updates: 1,
            ..Default::default()
        };
        let tok = Arc::new(Tokenizer::load_default(None).unwrap());
        let mut trainer = crate::train::Trainer::new(tcfg, tok, 2, tch::Device::Cpu).unwrap();
        let err = trainer
            .iterate(&mut crate::toy::NavToy::new(2, 0))
            .unwrap_err();
        assert!(err.to_string().contains("no expert"), "{err}");
    }

    /// The explorer needs no privileged knowledge before it sees a target, yet
    /// still solves nearly every small-world episode within the step limit.
    #[test]
    fn the_explorer_expert_solves_the_small_world() {
        let mut cfg = small();
        cfg.n_envs = 8;
        cfg.pool_size = 64;
        let mut env = SimVecEnv::train(&cfg, 16).unwrap();
        let (mut episodes, mut successes, mut searched) = (0usize, 0usize, 0usize);
        for _ in 0..60 {
            let obs = env.observe().unwrap();
            let actions = env.expert_actions().unwrap();
            for (b, (o, a)) in obs.iter().zip(&actions).enumerate() {
                assert!(
                    o.valid_actions.contains(a),
                    "{a} not in {:?}",
                    o.valid_actions
                );
                let e = &env.envs[b];
                if a != &e.expert_action() {
                    searched += 1;
                    assert!(!e.relevant_objects().into_iter().any(|i| e.seen(i)));
                }
            }
            for fb in env.step(&actions).unwrap() {
                if fb.done {
                    episodes += 1;
                    successes += usize::from(fb.success);
                }
            }
        }
        let rate = successes as f64 / episodes as f64;
        eprintln!("explorer: {successes}/{episodes}, {searched} search steps");
        assert!(searched > 0, "the explorer searched somewhere");
        assert!(rate >= 0.9, "explorer success {rate}");
    }

    /// The random baseline of the learning curve: uniformly random valid actions
    /// on the training pool. `cargo test -p learner --lib random_baseline -- --ignored --nocapture`
    #[test]
    #[ignore = "a measurement (about 10 s); prints the random policy's success rate"]
    fn random_baseline_of_the_small_world() {
        let mut cfg = small();
        cfg.n_envs = 16;
        cfg.pool_size = 512;
        let mut env = SimVecEnv::train(&cfg, 16).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (mut episodes, mut successes, mut ret) = (0usize, 0usize, 0f64);
        for _ in 0..400 {
            let obs = env.observe().unwrap();
            let actions: Vec<String> = obs
                .iter()
                .map(|o| o.valid_actions[rng.random_range(0..o.valid_actions.len())].clone())
                .collect();
            for fb in env.step(&actions).unwrap() {
                ret += f64::from(fb.reward);
                if fb.done {
                    episodes += 1;
                    successes += usize::from(fb.success);
                }
            }
        }
        let rate = successes as f64 / episodes as f64;
        eprintln!(
            "random policy: {successes}/{episodes} successes ({rate:.3}), return per episode {:.2}",
            ret / episodes as f64
        );
        assert!(rate < 0.2, "the small world is not trivial: {rate}");
    }
}
