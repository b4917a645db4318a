//! A `VecEnv` recorded once and replayed: `askact bench e2e` times its learner alone on
//! the observations the same learner saw on the real envs, so both stages do the same
//! work (the same texts, frames, valid-action sets and episode boundaries) and only the
//! envs are missing.

use std::collections::BTreeMap;

use crate::agent::Observation;
use crate::train::{EnvError, EpisodeScore, StepFeedback, VecEnv};

/// One decision of a recorded run: what every env showed, the expert's labels, and what
/// the taken actions brought.
struct RecordedStep {
    obs: Vec<Observation>,
    experts: Option<Vec<String>>,
    feedback: Vec<StepFeedback>,
    scores: Vec<Option<EpisodeScore>>,
}

/// The steps a [`RecordingEnv`] saw, and the observation it ended on.
pub struct Recording {
    n_envs: usize,
    steps: Vec<RecordedStep>,
    /// The last observation, which no step followed (the rollout's bootstrap).
    tail: Option<(Vec<Observation>, Option<Vec<String>>)>,
}

impl Recording {
    /// Decisions recorded (each covers every env).
    pub fn steps(&self) -> usize {
        self.steps.len()
    }
}

/// Passes every call to `inner` and keeps what it returned.
pub struct RecordingEnv<'a> {
    inner: &'a mut dyn VecEnv,
    rec: Recording,
}

impl<'a> RecordingEnv<'a> {
    pub fn new(inner: &'a mut dyn VecEnv) -> Self {
        let n_envs = inner.n_envs();
        Self {
            inner,
            rec: Recording {
                n_envs,
                steps: Vec::new(),
                tail: None,
            },
        }
    }

    pub fn finish(self) -> Recording {
        self.rec
    }
}

fn copies(obs: &[Observation]) -> Vec<Observation> {
    obs.iter().map(Observation::shallow_clone).collect()
}

impl VecEnv for RecordingEnv<'_> {
    fn n_envs(&self) -> usize {
        self.inner.n_envs()
    }

    fn observe(&mut self) -> Result<Vec<Observation>, EnvError> {
        let obs = self.inner.observe()?;
        // The labels belong to the held observation, so they are read with it.
        self.rec.tail = Some((copies(&obs), self.inner.expert_actions()));
        Ok(obs)
    }

    fn step(&mut self, actions: &[String]) -> Result<Vec<StepFeedback>, EnvError> {
        let Some((obs, experts)) = self.rec.tail.take() else {
            return Err(EnvError::Failed("recording: step before observe".into()));
        };
        let feedback = self.inner.step(actions)?;
        self.rec.steps.push(RecordedStep {
            obs,
            experts,
            feedback: feedback.clone(),
            scores: Vec::new(),
        });
        Ok(feedback)
    }

    fn episode_scores(&mut self) -> Vec<Option<EpisodeScore>> {
        let scores = self.inner.episode_scores();
        if let Some(last) = self.rec.steps.last_mut() {
            last.scores.clone_from(&scores);
        }
        scores
    }

    fn expert_actions(&self) -> Option<Vec<String>> {
        self.inner.expert_actions()
    }

    fn counters(&self) -> BTreeMap<String, f64> {
        self.inner.counters()
    }
}

/// Replays a [`Recording`] whatever actions it is given. Past the end it starts over,
/// cutting every env's episode there (a truncation, then a reset), as an actor's
/// restart does. Final observations are not replayed (truncations bootstrap from the
/// next one, as with the gathered envs).
pub struct ReplayEnv {
    rec: Recording,
    at: usize,
    /// The next observation starts every env's episode (just wrapped).
    restart: bool,
}

impl ReplayEnv {
    pub fn new(rec: Recording) -> Result<Self, EnvError> {
        if rec.steps.is_empty() {
            return Err(EnvError::Failed(
                "replay: the recording has no steps".into(),
            ));
        }
        Ok(Self {
            rec,
            at: 0,
            restart: false,
        })
    }

    /// The recording back (to replay it again from its start).
    pub fn into_recording(self) -> Recording {
        self.rec
    }

    /// The observation `observe` shows now, and its labels.
    fn held(&self) -> (&[Observation], &Option<Vec<String>>) {
        match self.rec.steps.get(self.at) {
            Some(s) => (&s.obs, &s.experts),
            None => match &self.rec.tail {
                Some((obs, experts)) => (obs, experts),
                // `new` refused an empty recording, so the last step stands in.
                None => {
                    let s = &self.rec.steps[self.rec.steps.len() - 1];
                    (&s.obs, &s.experts)
                }
            },
        }
    }
}

impl VecEnv for ReplayEnv {
    fn n_envs(&self) -> usize {
        self.rec.n_envs
    }

    fn observe(&mut self) -> Result<Vec<Observation>, EnvError> {
        let restart = self.restart;
        Ok(self
            .held()
            .0
            .iter()
            .map(|o| Observation {
                reset: o.reset || restart,
                ..o.shallow_clone()
            })
            .collect())
    }

    fn step(&mut self, _actions: &[String]) -> Result<Vec<StepFeedback>, EnvError> {
        self.restart = false;
        if let Some(s) = self.rec.steps.get(self.at) {
            self.at += 1;
            return Ok(s.feedback.clone());
        }
        self.at = 0;
        self.restart = true;
        Ok(vec![
            StepFeedback {
                done: true,
                truncated: true,
                ..StepFeedback::default()
            };
            self.rec.n_envs
        ])
    }

    fn episode_scores(&mut self) -> Vec<Option<EpisodeScore>> {
        // After `step`, `at` is one past the step just replayed (0 after a wrap).
        match self.at.checked_sub(1).and_then(|i| self.rec.steps.get(i)) {
            Some(s) if !self.restart => s.scores.clone(),
            _ => Vec::new(),
        }
    }

    fn expert_actions(&self) -> Option<Vec<String>> {
        self.held().1.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two envs; env b's episode ends every 2 + b steps; observations count the steps.
    struct Counting {
        t: usize,
    }

    impl VecEnv for Counting {
        fn n_envs(&self) -> usize {
            2
        }
        fn observe(&mut self) -> Result<Vec<Observation>, EnvError> {
            Ok((0..2)
                .map(|b| Observation {
                    reset: self.t.is_multiple_of(2 + b),
                    instruction: format!("step {} env {b}", self.t),
                    frame: None,
                    feedback: None,
                    perception: None,
                    valid_actions: vec!["done".into()],
                })
                .collect())
        }
        fn step(&mut self, _: &[String]) -> Result<Vec<StepFeedback>, EnvError> {
            self.t += 1;
            Ok((0..2)
                .map(|b| StepFeedback {
                    reward: self.t as f32,
                    done: self.t.is_multiple_of(2 + b),
                    ..StepFeedback::default()
                })
                .collect())
        }
        fn expert_actions(&self) -> Option<Vec<String>> {
            Some(vec![format!("label {}", self.t); 2])
        }
    }

    fn texts(obs: &[Observation]) -> Vec<(bool, String)> {
        obs.iter()
            .map(|o| (o.reset, o.instruction.clone()))
            .collect()
    }

    #[test]
    fn a_replay_gives_back_what_was_recorded_then_cuts_and_starts_over() {
        let mut live = Counting { t: 0 };
        let mut want = Vec::new();
        let mut rec = RecordingEnv::new(&mut live);
        for _ in 0..3 {
            let obs = rec.observe().unwrap();
            let experts = rec.expert_actions();
            let fb = rec.step(&["x".into(), "y".into()]).unwrap();
            want.push((texts(&obs), experts, fb));
        }
        let tail = texts(&rec.observe().unwrap());
        let mut replay = ReplayEnv::new(rec.finish()).unwrap();
        for (obs, experts, fb) in &want {
            assert_eq!(&texts(&replay.observe().unwrap()), obs);
            assert_eq!(&replay.expert_actions(), experts);
            let got = replay.step(&["other".into(), "actions".into()]).unwrap();
            let pairs = |f: &[StepFeedback]| -> Vec<(f32, bool)> {
                f.iter().map(|s| (s.reward, s.done)).collect()
            };
            assert_eq!(pairs(&got), pairs(fb));
        }
        // The bootstrap observation, then a cut that ends both episodes.
        assert_eq!(texts(&replay.observe().unwrap()), tail);
        let cut = replay.step(&[]).unwrap();
        assert!(cut.iter().all(|f| f.done && f.truncated && f.reward == 0.0));
        // Starting over: the first step again, every env reset.
        let again = texts(&replay.observe().unwrap());
        assert_eq!(again[0], (true, "step 0 env 0".to_string()));
        assert_eq!(again[1], (true, "step 0 env 1".to_string()));
        replay.step(&[]).unwrap();
        assert_eq!(texts(&replay.observe().unwrap()), want[1].0);
        // Handed back, the recording replays from its start, as recorded.
        let mut fresh = ReplayEnv::new(replay.into_recording()).unwrap();
        assert_eq!(texts(&fresh.observe().unwrap()), want[0].0);
    }

    #[test]
    fn an_empty_recording_is_refused() {
        let mut live = Counting { t: 0 };
        let rec = RecordingEnv::new(&mut live).finish();
        assert!(ReplayEnv::new(rec).is_err());
    }
}
