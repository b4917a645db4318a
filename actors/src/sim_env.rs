//! The real env: an Ask-to-Act world (`sim::Env`) drawn by the wgpu renderer, which one
//! actor shares between its envs (one GPU/lavapipe context per process).

use std::cell::{Cell, RefCell};
use std::rc::Rc;

use render::{RenderConfig, Renderer, SceneView};
use sim::{EpisodeSpec, SimConfig, Split, StepResult};

use crate::env_source::{ActorEnv, EnvStep, EpisodeIdentity, PolicyView, StepInfo};
use scene_view::{scene_view, update_scene_view};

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
    #[error("listing the world's action space: {0}")]
    ActionSpace(String),
}

/// Episodes and the renderer an actor's envs share.
pub struct SimShared {
    pool: Vec<EpisodeSpec>,
    pool_seed: u64,
    cfg: SimConfig,
    renderer: RefCell<Renderer>,
    /// The world's action space (the same list the learner decodes over).
    actions: sim::view::ActionIndex,
    space_hash: u64,
    /// The next env's renderer slot.
    next_slot: Cell<usize>,
}

impl SimShared {
    /// Generates `pool_size` training episodes from `seed` and starts a renderer.
    pub fn new(
        seed: u64,
        pool_size: usize,
        height: u32,
        width: u32,
        cfg: &SimConfig,
    ) -> Result<Rc<SimShared>, SimEnvError> {
        let cfg = cfg.clone();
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
        let space = sim::action_space::global_actions(&cfg)
            .map_err(|e| SimEnvError::ActionSpace(e.to_string()))?;
        Ok(Rc::new(SimShared {
            pool,
            pool_seed: seed,
            cfg,
            renderer: RefCell::new(renderer),
            actions: sim::view::ActionIndex::new(&space),
            space_hash: shm_schema::action_space_hash(&space),
            next_slot: Cell::new(0),
        }))
    }
}

pub struct SimEnv {
    shared: Rc<SimShared>,
    env: sim::Env,
    /// Where the robot has been this episode (for the explorer and the search line).
    view: sim::view::EpisodeView,
    /// The context of the question in flight (fallback when a verdict is unreadable).
    asking: Option<sim::JudgeContext>,
    identity: EpisodeIdentity,
    /// This env's renderer slot: its scene's static geometry stays uploaded between frames
    /// even though the actor's envs take turns on one renderer.
    render_slot: usize,
    /// This episode's scene, built on the first frame; later frames only update poses.
    scene: Option<SceneView>,
}

impl SimEnv {
    pub fn new(shared: Rc<SimShared>) -> Result<SimEnv, SimEnvError> {
        let env = sim::Env::new(&shared.pool[0], &shared.cfg)
            .map_err(|e| SimEnvError::Build(e.to_string()))?;
        let render_slot = shared.next_slot.get();
        shared.next_slot.set(render_slot + 1);
        Ok(SimEnv {
            view: sim::view::EpisodeView::new(&env),
            shared,
            env,
            asking: None,
            identity: EpisodeIdentity::default(),
            render_slot,
            scene: None,
        })
    }
}

fn info(outcome: sim::StepOutcome) -> StepInfo {
    StepInfo {
        reward: outcome.reward,
        terms: outcome.terms,
        done: outcome.done,
        truncated: outcome.truncated,
        success: outcome.success,
        valid: outcome.valid,
        answer: outcome.answer,
        useful: None,
    }
}

impl ActorEnv for SimEnv {
    fn reset(&mut self, _episode_id: u64, seed: u64) {
        let pool_index = (seed % self.shared.pool.len() as u64) as usize;
        let spec = &self.shared.pool[pool_index];
        match sim::Env::new(spec, &self.shared.cfg) {
            Ok(env) => {
                self.env = env;
                self.identity = EpisodeIdentity {
                    split: sim::split_code(spec.split),
                    pool_seed: self.shared.pool_seed,
                    pool_size: self.shared.pool.len() as u32,
                    pool_index: pool_index as u32,
                    spec_hash: sim::spec_hash(spec),
                    k: self.env.k(),
                    question_budget: self.env.budget(),
                    max_episode_steps: self.shared.cfg.max_steps,
                };
            }
            Err(err) => {
                tracing::error!(%err, "could not build an episode; replaying the previous one")
            }
        }
        self.view = sim::view::EpisodeView::new(&self.env);
        self.asking = None;
        self.scene = None;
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
        let result = self.env.step(action);
        self.view.after_step(&self.env);
        match result {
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
        let mut step = info(self.env.complete_ask(&verdict));
        step.useful = Some(verdict.useful);
        step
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
        let world = self.env.world();
        let scene = match &mut self.scene {
            Some(scene) => {
                update_scene_view(scene, world);
                scene
            }
            None => self.scene.insert(scene_view(world)),
        };
        let rendered =
            self.shared
                .renderer
                .borrow_mut()
                .render_into_slot(self.render_slot, scene, frame);
        if let Err(err) = rendered {
            tracing::error!(%err, "render failed; sending a black frame");
            frame.fill(0);
        }
    }

    fn episode_step(&self) -> u32 {
        self.env.steps()
    }

    fn episode_identity(&self) -> EpisodeIdentity {
        self.identity
    }

    fn policy_view(&self) -> PolicyView {
        let cfg = &self.shared.cfg;
        let index = &self.shared.actions;
        let mut view = PolicyView {
            expert_action: index.get(&self.view.expert_action(&self.env, cfg)),
            text: self.view.text(&self.env, cfg),
            space_hash: self.shared.space_hash,
            ..PolicyView::default()
        };
        for action in sim::view::EpisodeView::actions(&self.env, cfg) {
            match index.get(&action).and_then(|i| u16::try_from(i).ok()) {
                Some(i) => view.valid_actions.push(i),
                None => view.unindexed += 1,
            }
        }
        view
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The indices on the wire name exactly the episode's shown actions and the
    /// explorer's label, through a whole expert-played episode.
    #[test]
    fn the_policy_view_indexes_the_shown_actions_and_the_expert() {
        let mut cfg = SimConfig::default();
        cfg.generation.max_rooms = 2;
        cfg.view.action_prefixes = vec!["nav(".into(), "pick(".into(), "place(".into()];
        cfg.view.state_text = true;
        let space = sim::action_space::global_actions(&cfg).unwrap();
        let shared = SimShared::new(5, 4, 16, 16, &cfg).unwrap();
        let mut env = SimEnv::new(shared).unwrap();
        for seed in 0..2 {
            env.reset(seed, seed);
            for _ in 0..cfg.max_steps {
                let view = env.policy_view();
                assert_eq!(view.unindexed, 0);
                let shown: Vec<String> = view
                    .valid_actions
                    .iter()
                    .map(|&i| space[usize::from(i)].clone())
                    .collect();
                assert_eq!(shown, sim::view::EpisodeView::actions(&env.env, &cfg));
                let expert = space[view.expert_action.unwrap() as usize].clone();
                assert_eq!(expert, env.view.expert_action(&env.env, &cfg));
                assert!(view.text.unwrap().starts_with("You are "));
                let done = match env.step(&expert) {
                    EnvStep::Done(info) => info.done,
                    EnvStep::NeedsJudge(ctx) => {
                        let verdict = env.oracle_verdict(&ctx);
                        env.complete_ask(&verdict).done
                    }
                };
                if done {
                    break;
                }
            }
        }
    }
}
