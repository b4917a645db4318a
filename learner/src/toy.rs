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

fn one_action_per_env(actions: &[String], n_envs: usize) -> Result<(), EnvError> {
    if actions.len() == n_envs {
        Ok(())
    } else {
        Err(EnvError::Failed(format!(
            "{} actions for {} envs",
            actions.len(),
            n_envs
        )))
    }
}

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
        one_action_per_env(actions, self.targets.len())?;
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

pub const OBJECTS: [&str; 6] = [
    "red cup",
    "blue bowl",
    "green towel",
    "toy car",
    "book",
    "apple",
];

/// A two-step task for checking credit assignment across steps: `nav` to the
/// named receptacle (no reward), then `pick` the named object. Only the pair
/// pays 1, so the first step learns from the value bootstrap alone.
#[derive(Debug)]
pub struct FetchToy {
    targets: Vec<(usize, usize)>,
    at_target: Vec<Option<bool>>,
    /// Receptacles and objects in play (the first this many of each list).
    choices: usize,
    rng: ChaCha8Rng,
}

impl FetchToy {
    /// `choices` (at most 6) receptacles and as many objects: chance is 1/choices².
    pub fn new(n_envs: usize, choices: usize, seed: u64) -> Self {
        let mut env = Self {
            targets: vec![(0, 0); n_envs],
            at_target: vec![None; n_envs],
            choices: choices.clamp(1, RECEPTACLES.len().min(OBJECTS.len())),
            rng: ChaCha8Rng::seed_from_u64(seed),
        };
        for b in 0..n_envs {
            env.draw(b);
        }
        env
    }

    fn draw(&mut self, b: usize) {
        self.targets[b] = (
            self.rng.random_range(0..self.choices),
            self.rng.random_range(0..self.choices),
        );
        self.at_target[b] = None;
    }
}

impl VecEnv for FetchToy {
    fn n_envs(&self) -> usize {
        self.targets.len()
    }

    fn observe(&mut self) -> Result<Vec<Observation>, EnvError> {
        Ok(self
            .targets
            .iter()
            .zip(&self.at_target)
            .map(|(&(r, o), at)| Observation {
                reset: at.is_none(),
                instruction: format!("Pick up the {} at the {}.", OBJECTS[o], RECEPTACLES[r]),
                frame: None,
                feedback: None,
                perception: None,
                valid_actions: match at {
                    None => RECEPTACLES[..self.choices]
                        .iter()
                        .map(|r| format!("nav({r})"))
                        .collect(),
                    Some(_) => OBJECTS[..self.choices]
                        .iter()
                        .map(|o| format!("pick({o})"))
                        .collect(),
                },
            })
            .collect())
    }

    fn step(&mut self, actions: &[String]) -> Result<Vec<StepFeedback>, EnvError> {
        one_action_per_env(actions, self.targets.len())?;
        let mut out = Vec::with_capacity(actions.len());
        for (b, a) in actions.iter().enumerate() {
            let (r, o) = self.targets[b];
            match self.at_target[b] {
                None => {
                    self.at_target[b] = Some(*a == format!("nav({})", RECEPTACLES[r]));
                    out.push(StepFeedback {
                        reward: 0.0,
                        done: false,
                        truncated: false,
                        success: false,
                    });
                }
                Some(at) => {
                    let success = at && *a == format!("pick({})", OBJECTS[o]);
                    out.push(StepFeedback {
                        reward: f32::from(u8::from(success)),
                        done: true,
                        truncated: false,
                        success,
                    });
                    self.draw(b);
                }
            }
        }
        Ok(out)
    }
}
