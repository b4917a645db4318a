//! Policies that need no model, so the transport can be tested and benchmarked without
//! tch: a seeded random policy and a scripted one that follows the privileged hint.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::{ActionOut, BatchEntry, Gather, GatherError};

/// Chooses one action string per env of a step.
pub trait Policy {
    fn act(&mut self, entry: &BatchEntry<'_>) -> String;
}

impl Gather {
    /// One full step with a model-free policy: wait, act on every env, publish.
    pub fn step_with(&mut self, policy: &mut dyn Policy) -> Result<usize, GatherError> {
        let n = self.wait_step()?;
        let actions: Vec<ActionOut> = self
            .batch()
            .iter()
            .map(|entry| ActionOut {
                actor_id: entry.actor_id,
                env_id: entry.env_id,
                action: policy.act(entry),
                ..ActionOut::default()
            })
            .collect();
        self.publish_actions(&actions)?;
        Ok(n)
    }
}

/// Uniform over a fixed action vocabulary, for smoke runs and benches of the gather (not
/// `sim::expert::RandomPolicy`, which draws from an env's valid actions).
#[derive(Debug, Clone)]
pub struct VocabularyPolicy {
    rng: ChaCha8Rng,
    vocabulary: Vec<String>,
}

impl VocabularyPolicy {
    pub fn new(seed: u64) -> VocabularyPolicy {
        let vocabulary = [
            "nav(kitchen counter)",
            "nav(coffee table)",
            "pick(red cup)",
            "place(coffee table)",
            "open(fridge)",
            "ask(Is the red cup the target object?)",
            "stop()",
        ];
        VocabularyPolicy {
            rng: ChaCha8Rng::seed_from_u64(seed),
            vocabulary: vocabulary.iter().map(|s| s.to_string()).collect(),
        }
    }
}

impl Policy for VocabularyPolicy {
    fn act(&mut self, _entry: &BatchEntry<'_>) -> String {
        let i = self.rng.random_range(0..self.vocabulary.len());
        self.vocabulary[i].clone()
    }
}

/// Follows the scripted expert's hint that the actor puts into every observation.
#[derive(Debug, Clone, Default)]
pub struct ScriptedPolicy;

impl Policy for ScriptedPolicy {
    fn act(&mut self, entry: &BatchEntry<'_>) -> String {
        entry
            .header
            .hint()
            .map(str::to_string)
            .unwrap_or_else(|_| "stop()".to_string())
    }
}
