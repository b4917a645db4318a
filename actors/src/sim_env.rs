//! The real env: an Ask-to-Act world (`sim::Env`) drawn by the wgpu renderer, which one
//! actor shares between its envs (one GPU/lavapipe context per process).

use std::cell::RefCell;
use std::rc::Rc;

use render::{RenderConfig, Renderer};
use sim::{EpisodeSpec, SimConfig, Split, StepResult};

use crate::env_source::{ActorEnv, EnvStep, StepInfo};
use crate::scene_view::scene_view;

#[derive(Debug, thiserror::Error)]
pub enum SimEnvError {
    #[error("generating the episode pool: {0}")]
    Generate(String),
    #[error("the episode pool is empty")]
    EmptyPool,
    #[error("building the env: {0}")]
    Build(String),
    #[error("starting the renderer: {0}")]
    Renderer(String),
}

/// Episodes and the renderer an actor's envs share.
pub struct SimShared {
    pool: Vec<EpisodeSpec>,
    cfg: SimConfig,
    renderer: RefCell<Renderer>,
}

impl SimShared {
    /// Generates `pool_size` training episodes from `seed` and starts a renderer.
    pub fn new(
        seed: u64,
        pool_size: usize,
        height: u32,
        width: u32,
    ) -> Result<Rc<SimShared>, SimEnvError> {
        let cfg = SimConfig::default();
        let pool = sim::generate_episodes(Split::Train, pool_size.max(1), seed, &cfg)
            .map_err(|e| SimEnvError::Generate(e.to_string()))?;
        if pool.is_empty() {
            return Err(SimEnvError::EmptyPool);
        }
        let render_cfg = RenderConfig {
            height,
            width,
            ..RenderConfig::default()
        };
        let renderer =
            Renderer::new(&render_cfg).map_err(|e| SimEnvError::Renderer(e.to_string()))?;
        Ok(Rc::new(SimShared {
            pool,
            cfg,
            renderer: RefCell::new(renderer),
        }))
    }
}

pub struct SimEnv {
    shared: Rc<SimShared>,
    env: sim::Env,
    /// The context of the question in flight (fallback when a verdict is unreadable).
    asking: Option<sim::JudgeContext>,
}

impl SimEnv {
    pub fn new(shared: Rc<SimShared>) -> Result<SimEnv, SimEnvError> {
        let env = sim::Env::new(&shared.pool[0], &shared.cfg)
            .map_err(|e| SimEnvError::Build(e.to_string()))?;
        Ok(SimEnv {
            shared,
            env,
            asking: None,
        })
    }
}

fn info(outcome: sim::StepOutcome) -> StepInfo {
    StepInfo {
        reward: outcome.reward,
        done: outcome.done,
        truncated: outcome.truncated,
        success: outcome.success,
        valid: outcome.valid,
        answer: outcome.answer,
    }
}

impl ActorEnv for SimEnv {
    fn reset(&mut self, _episode_id: u64, seed: u64) {
        let spec = &self.shared.pool[(seed % self.shared.pool.len() as u64) as usize];
        match sim::Env::new(spec, &self.shared.cfg) {
            Ok(env) => self.env = env,
            Err(err) => {
                tracing::error!(%err, "could not build an episode; replaying the previous one")
            }
        }
        self.asking = None;
    }

    fn instruction(&self) -> String {
        self.env.instruction().to_string()
    }

    fn expert_hint(&self) -> String {
        self.env.expert_action()
    }

    fn proprio(&self, out: &mut [f32]) -> usize {
        let p = self.env.proprio();
        let mut values = Vec::with_capacity(11);
        values.extend_from_slice(&p.joint_positions);
        values.push(if p.holding { 1.0 } else { 0.0 });
        values.extend_from_slice(&p.egomotion);
        let n = values.len().min(out.len());
        out[..n].copy_from_slice(&values[..n]);
        n
    }

    fn step(&mut self, action: &str) -> EnvStep {
        match self.env.step(action) {
            StepResult::Done(outcome) => EnvStep::Done(info(outcome)),
            StepResult::NeedsJudge(ctx) => {
                let json = serde_json::to_vec(&*ctx).unwrap_or_default();
                self.asking = Some(*ctx);
                EnvStep::NeedsJudge(json)
            }
        }
    }

    fn complete_ask(&mut self, verdict_json: &[u8]) -> StepInfo {
        let verdict = match serde_json::from_slice::<sim::Verdict>(verdict_json) {
            Ok(v) => v,
            Err(err) => {
                tracing::warn!(%err, "unreadable verdict; the exact oracle answers instead");
                match &self.asking {
                    Some(ctx) => sim::oracle_judge(ctx),
                    None => sim::Verdict {
                        answer: String::new(),
                        useful: false,
                    },
                }
            }
        };
        self.asking = None;
        info(self.env.complete_ask(&verdict))
    }

    fn oracle_verdict(&self, context_json: &[u8]) -> Vec<u8> {
        let verdict = match serde_json::from_slice::<sim::JudgeContext>(context_json) {
            Ok(ctx) => sim::oracle_judge(&ctx),
            Err(_) => match &self.asking {
                Some(ctx) => sim::oracle_judge(ctx),
                None => sim::Verdict {
                    answer: String::new(),
                    useful: false,
                },
            },
        };
        serde_json::to_vec(&verdict).unwrap_or_default()
    }

    fn render_into(&mut self, frame: &mut [u8]) {
        let scene = scene_view(self.env.world());
        if let Err(err) = self.shared.renderer.borrow_mut().render_into(&scene, frame) {
            tracing::error!(%err, "render failed; sending a black frame");
            frame.fill(0);
        }
    }

    fn episode_step(&self) -> u32 {
        self.env.steps()
    }
}
