//! A trivial task for checking PPO end to end: the instruction names a receptacle,
//! the only sensible action is `nav(<that receptacle>)`, episodes last one step and
//! pay 1 for the right one. A correct learner goes from chance to ~100%.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::agent::Observation;
use crate::train::{EnvError, StepFeedback, VecEnv};

pub const RECEPTACLES: [&str; 6] = [
    "kitchen counter",
    "coffee table",
    "sofa",
    "fridge",
    "tv stand",
    "bathroom sink",
];

#[derive(Debug)]
pub struct NavToy {
    targets: Vec<usize>,
    rng: ChaCha8Rng,
    seed: u64,
    episodes: u64,
}

impl NavToy {
    pub fn new(n_envs: usize, seed: u64) -> Self {
        let mut env = Self {
            targets: vec![0; n_envs],
            rng: ChaCha8Rng::seed_from_u64(seed),
            seed,
            episodes: 0,
        };
        env.draw_all();
        env
    }

    /// Rebuilds the env exactly as it was after `episodes` episodes (for resumes).
    pub fn at(n_envs: usize, seed: u64, episodes: u64) -> Self {
        let mut env = Self::new(n_envs, seed);
        while env.episodes < episodes {
            env.draw_all();
        }
        env
    }

    pub fn episodes(&self) -> u64 {
        self.episodes
    }

    fn draw_all(&mut self) {
        for t in &mut self.targets {
            *t = self.rng.random_range(0..RECEPTACLES.len());
        }
        self.episodes += self.targets.len() as u64;
    }

    pub fn seed(&self) -> u64 {
        self.seed
    }

    pub fn actions() -> Vec<String> {
        RECEPTACLES.iter().map(|r| format!("nav({r})")).collect()
    }
}

impl VecEnv for NavToy {
    fn n_envs(&self) -> usize {
        self.targets.len()
    }

    fn observe(&mut self) -> Result<Vec<Observation>, EnvError> {
        Ok(self
            .targets
            .iter()
            .map(|&t| Observation {
                reset: true,
                instruction: format!("Go to the {}.", RECEPTACLES[t]),
                frame: None,
                feedback: None,
                perception: None,
                valid_actions: Self::actions(),
            })
            .collect())
    }

    fn step(&mut self, actions: &[String]) -> Result<Vec<StepFeedback>, EnvError> {
        if actions.len() != self.targets.len() {
            return Err(EnvError(format!(
                "{} actions for {} envs",
                actions.len(),
                self.targets.len()
            )));
        }
        let out = actions
            .iter()
            .zip(&self.targets)
            .map(|(a, &t)| {
                let success = *a == format!("nav({})", RECEPTACLES[t]);
                StepFeedback {
                    reward: f32::from(u8::from(success)),
                    done: true,
                    truncated: false,
                    success,
                }
            })
            .collect();
        self.draw_all();
        Ok(out)
    }
}
