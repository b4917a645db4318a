//! The scripted expert (explore until every relevant object is seen, ask an optimal
//! question sequence, then execute) and a seeded random policy.

use rand::seq::IndexedRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::env::Env;
use crate::solver::next_optimal_question;

fn go_and_open(env: &Env, ri: usize) -> Option<String> {
    let r = &env.world().receptacles[ri];
    if env.at() != Some(ri) {
        return Some(format!("nav({})", r.name));
    }
    if r.articulated && !r.is_open {
        return Some(format!("open({})", r.name));
    }
    None
}

impl Env {
    /// The scripted expert's next action (privileged).
    pub fn expert_action(&self) -> String {
        expert_action(self)
    }
}

pub fn expert_action(env: &Env) -> String {
    let world = env.world();
    if let Some(h) = world.holding {
        let goal = env.goal_of()[h as usize];
        return go_and_open(env, goal)
            .unwrap_or_else(|| format!("place({})", world.receptacles[goal].name));
    }
    // Explore: the receptacle of the first relevant object not seen yet.
    for i in env.relevant_objects() {
        if env.seen(i) {
            continue;
        }
        let ri = world.objects[i].receptacle;
        if env.can_reach(ri) {
            // Looked from its own nav pose with it open and still not seen: give up on it.
            continue;
        }
        if let Some(a) = go_and_open(env, ri) {
            return a;
        }
    }
    if let Some(q) = next_optimal_question(env.oracle_state()) {
        return format!("ask({})", q.to_text());
    }
    for (i, o) in world.objects.iter().enumerate() {
        let goal = env.goal_of()[i];
        if o.receptacle == goal {
            continue;
        }
        return go_and_open(env, o.receptacle).unwrap_or_else(|| format!("pick({})", o.name));
    }
    "stop()".to_string()
}

/// Uniform over `Env::valid_actions`, seeded.
#[derive(Debug)]
pub struct RandomPolicy {
    rng: ChaCha8Rng,
}

impl RandomPolicy {
    pub fn new(seed: u64) -> Self {
        RandomPolicy {
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }
    pub fn act(&mut self, env: &Env) -> String {
        let actions = env.valid_actions();
        actions
            .choose(&mut self.rng)
            .cloned()
            .unwrap_or_else(|| "stop()".to_string())
    }
}
