//! What an actor needs from one env: reset, step, answer an ask, render in place. The
//! synthetic env is a seeded stand-in (deterministic frames and a short scripted task)
//! used by tests and the transport bench until the real world and renderer are wired in.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Result of a completed step.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StepInfo {
    pub reward: f32,
    /// The additive parts of `reward`.
    pub terms: sim::RewardTerms,
    pub done: bool,
    pub truncated: bool,
    pub success: bool,
    pub valid: bool,
    /// The user's answer when the action was `ask(...)`.
    pub answer: Option<String>,
    /// The judge's usefulness verdict when the action was `ask(...)`.
    pub useful: Option<bool>,
}

/// What identifies the episode an env is playing, exactly enough to rebuild it: the
/// spec is entry `pool_index` of `generate_episodes(split, pool_size, pool_seed, sim)`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EpisodeIdentity {
    /// `shm_schema::episode_split` value (`NONE` for an env without a spec).
    pub split: u32,
    pub pool_seed: u64,
    pub pool_size: u32,
    pub pool_index: u32,
    /// `shm_schema::fnv1a64` of the spec's JSON.
    pub spec_hash: u64,
    pub k: u32,
    pub question_budget: u32,
    pub max_episode_steps: u32,
}

/// What `step` did: finished, or waiting for the judge's verdict on a question.
#[derive(Debug, Clone, PartialEq)]
pub enum EnvStep {
    Done(StepInfo),
    /// JSON of the judge context (`sim::JudgeContext` for the real world).
    NeedsJudge(Vec<u8>),
}

/// One env an actor runs.
pub trait ActorEnv {
    /// Starts a fresh episode from `seed`.
    fn reset(&mut self, episode_id: u64, seed: u64);
    fn instruction(&self) -> String;
    /// Privileged: the scripted expert's next action.
    fn expert_hint(&self) -> String;
    /// Writes proprioception into `out`; returns how many values were written.
    fn proprio(&self, out: &mut [f32]) -> usize;
    fn step(&mut self, action: &str) -> EnvStep;
    /// Finishes a step that returned [`EnvStep::NeedsJudge`] with the verdict JSON.
    fn complete_ask(&mut self, verdict_json: &[u8]) -> StepInfo;
    /// The exact in-process oracle's verdict JSON for a context (no broker).
    fn oracle_verdict(&self, context_json: &[u8]) -> Vec<u8>;
    /// Renders the current view as `height × width × 3` RGB into `frame`.
    fn render_into(&mut self, frame: &mut [u8]);
    fn episode_step(&self) -> u32;
    /// The spec identity of the current episode (default: an env without a spec).
    fn episode_identity(&self) -> EpisodeIdentity {
        EpisodeIdentity::default()
    }
    /// What the policy is shown besides the frame, for the state the frame shows
    /// (default: nothing, and the learner falls back to its own action list).
    fn policy_view(&self) -> PolicyView {
        PolicyView::default()
    }
}

/// An env's valid actions, expert label and text view, as they go on the wire.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PolicyView {
    /// Indices into the world's action space (`sim::action_space::global_actions`).
    pub valid_actions: Vec<u16>,
    /// `shm_schema::action_space_hash` of that space.
    pub space_hash: u64,
    /// Valid actions that had no index in the action space (left out of the list).
    pub unindexed: usize,
    /// The expert's action's index, if the env has an expert whose action is indexed.
    pub expert_action: Option<u32>,
    pub text: Option<String>,
}

/// A seeded stand-in env: the expert's plan is `nav`, `ask`, `pick`, `stop`; following
/// it succeeds, anything else burns steps until the step limit truncates the episode.
#[derive(Debug, Clone)]
pub struct SyntheticEnv {
    seed: u64,
    episode_step: u32,
    plan_index: usize,
    max_steps: u32,
    colour: [u8; 3],
    question: Option<String>,
}

const PLAN: [&str; 4] = [
    "nav(kitchen counter)",
    "ask(Is the red cup the target object?)",
    "pick(red cup)",
    "stop()",
];

impl SyntheticEnv {
    pub fn new(max_steps: u32) -> SyntheticEnv {
        SyntheticEnv {
            seed: 0,
            episode_step: 0,
            plan_index: 0,
            max_steps: max_steps.max(1),
            colour: [0; 3],
            question: None,
        }
    }

    fn outcome(&mut self, action: &str) -> StepInfo {
        self.episode_step += 1;
        let on_plan = PLAN.get(self.plan_index) == Some(&action);
        if on_plan {
            self.plan_index += 1;
        }
        let success = on_plan && self.plan_index == PLAN.len();
        let truncated = !success && self.episode_step >= self.max_steps;
        let terms = sim::RewardTerms {
            success: if success { 10.0 } else { 0.0 },
            step: if success { 0.0 } else { -0.01 },
            ..sim::RewardTerms::default()
        };
        StepInfo {
            reward: terms.total(),
            terms,
            done: success || truncated,
            truncated,
            success,
            valid: on_plan,
            answer: None,
            useful: None,
        }
    }
}

impl ActorEnv for SyntheticEnv {
    fn reset(&mut self, _episode_id: u64, seed: u64) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        self.seed = seed;
        self.episode_step = 0;
        self.plan_index = 0;
        self.colour = [rng.random(), rng.random(), rng.random()];
        self.question = None;
    }

    fn instruction(&self) -> String {
        "Bring the cup to the coffee table.".to_string()
    }

    fn expert_hint(&self) -> String {
        PLAN.get(self.plan_index).unwrap_or(&"stop()").to_string()
    }

    fn proprio(&self, out: &mut [f32]) -> usize {
        let values = [self.episode_step as f32, self.plan_index as f32, 0.0];
        let n = values.len().min(out.len());
        out[..n].copy_from_slice(&values[..n]);
        n
    }

    fn step(&mut self, action: &str) -> EnvStep {
        if let Some(question) = action
            .strip_prefix("ask(")
            .and_then(|q| q.strip_suffix(')'))
        {
            self.question = Some(question.to_string());
            let context = serde_json::json!({ "question": question, "seed": self.seed });
            return EnvStep::NeedsJudge(context.to_string().into_bytes());
        }
        EnvStep::Done(self.outcome(action))
    }

    fn complete_ask(&mut self, verdict_json: &[u8]) -> StepInfo {
        let answer = serde_json::from_slice::<serde_json::Value>(verdict_json)
            .ok()
            .and_then(|v| v.get("answer").and_then(|a| a.as_str()).map(str::to_string))
            .unwrap_or_else(|| "I don't know.".to_string());
        let question = self.question.take().unwrap_or_default();
        let mut info = self.outcome(&format!("ask({question})"));
        info.answer = Some(answer);
        info.useful = Some(false);
        info
    }

    fn oracle_verdict(&self, _context_json: &[u8]) -> Vec<u8> {
        br#"{"answer":"yes","useful":true}"#.to_vec()
    }

    fn render_into(&mut self, frame: &mut [u8]) {
        // Deterministic and cheap (memset speed): colour bands shifted by the step.
        let shift = self.episode_step as usize;
        for (i, chunk) in frame.chunks_mut(3 * 64).enumerate() {
            let band = ((i + shift) % 3) as u8;
            let c = [
                self.colour[0].wrapping_add(band),
                self.colour[1],
                self.colour[2].wrapping_sub(band),
            ];
            for px in chunk.chunks_mut(3) {
                let n = px.len();
                px.copy_from_slice(&c[..n]);
            }
        }
    }

    fn episode_step(&self) -> u32 {
        self.episode_step
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn following_the_hint_succeeds() {
        let mut env = SyntheticEnv::new(20);
        env.reset(0, 7);
        let mut last = StepInfo::default();
        for _ in 0..PLAN.len() {
            let hint = env.expert_hint();
            last = match env.step(&hint) {
                EnvStep::Done(info) => info,
                EnvStep::NeedsJudge(ctx) => {
                    let verdict = env.oracle_verdict(&ctx);
                    env.complete_ask(&verdict)
                }
            };
        }
        assert!(last.success && last.done);
    }

    #[test]
    fn frames_are_deterministic_per_seed() {
        let mut a = SyntheticEnv::new(5);
        let mut b = SyntheticEnv::new(5);
        a.reset(0, 1);
        b.reset(0, 1);
        let (mut fa, mut fb) = (vec![0u8; 300], vec![0u8; 300]);
        a.render_into(&mut fa);
        b.render_into(&mut fb);
        assert_eq!(fa, fb);
        b.reset(0, 2);
        b.render_into(&mut fb);
        assert_ne!(fa, fb);
    }

    #[test]
    fn wrong_actions_truncate() {
        let mut env = SyntheticEnv::new(3);
        env.reset(0, 1);
        let mut info = StepInfo::default();
        for _ in 0..3 {
            if let EnvStep::Done(i) = env.step("nav(nowhere)") {
                info = i;
            }
        }
        assert!(info.truncated && info.done && !info.success);
    }
}
