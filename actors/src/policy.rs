//! Policies that need no model, so the transport can be tested and benchmarked without
//! tch: a seeded random policy and a scripted one that follows the privileged hint.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::gather::BatchEntry;

/// Chooses one action string per env of a step.
pub trait Policy {
    fn act(&mut self, entry: &BatchEntry<'_>) -> String;
}

/// Uniform over a fixed action vocabulary (the envs' valid actions are not on the wire).
#[derive(Debug, Clone)]
pub struct RandomPolicy {
    rng: ChaCha8Rng,
    vocabulary: Vec<String>,
}

impl RandomPolicy {
    pub fn new(seed: u64) -> RandomPolicy {
        let vocabulary = [
            "nav(kitchen counter)",
            "nav(coffee table)",
            "pick(red cup)",
            "place(coffee table)",
            "open(fridge)",
            "ask(Is the red cup the target object?)",
            "stop()",
        ];
        RandomPolicy {
            rng: ChaCha8Rng::seed_from_u64(seed),
            vocabulary: vocabulary.iter().map(|s| s.to_string()).collect(),
        }
    }
}

impl Policy for RandomPolicy {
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
