//! The actors' envs behind `gather::Gather` as the trainer's `VecEnv`: frames to
//! observations (the one copy out of shared memory), headers to step feedback, and the
//! episode scores the actors' flags carry.

use std::collections::{BTreeMap, HashMap};

use shm_schema::obs_flags;
use tch::Tensor;

use crate::agent::Observation;
use crate::train::{EnvError, EpisodeScore, StepFeedback, VecEnv};

/// Why the actors' envs could not be opened as a `VecEnv`.
#[derive(Debug, thiserror::Error)]
pub enum GatherEnvError {
    #[error(transparent)]
    Gather(#[from] gather::GatherError),
    /// The frames are not the policy's input size (no resize on the hot path).
    #[error("{0}")]
    FrameSize(String),
    #[error("the actors' first batch: {0}")]
    FirstBatch(#[from] EnvError),
}

/// The actors' envs as a `VecEnv`: one `wait_step` per step; reward and episode
/// flags of an action arrive in the header of the next observation.
pub struct GatherEnv {
    gather: gather::Gather,
    /// The world's action space: what the wire's action indices point into.
    space: Vec<String>,
    /// The valid actions of a frame that lists none.
    fallback: Vec<String>,
    /// Each env's expert label for the held batch.
    experts: Vec<Option<String>>,
    image_size: i64,
    /// (actor, env) → slot, fixed while the batch keeps its composition.
    keys: Vec<(u32, u32)>,
    instructions: HashMap<(u32, u32), String>,
    current: Option<Vec<Observation>>,
    feedback: Vec<StepFeedback>,
    /// Questions of each env's running episode, for ARS/QR.
    tallies: HashMap<(u32, u32), QuestionTally>,
    scores: Vec<Option<EpisodeScore>>,
    /// Frames each actor contributed to the batches read (also those of rollouts dropped
    /// when the batch changed).
    frames_by_actor: BTreeMap<u32, u64>,
    /// Steps that ended an episode the actor reset for another reason ([`feedback_of`]),
    /// counted when `step` hands their feedback over (not for a batch's first frames).
    episodes_cut: u64,
    /// The cut steps of the held batch's feedback.
    batch_cuts: u64,
}

/// K of an env's running episode (from its first observation) and its questions so far.
#[derive(Debug, Clone, Copy, Default)]
struct QuestionTally {
    k: u32,
    asked: u32,
    useful: u32,
}

impl std::fmt::Debug for GatherEnv {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GatherEnv")
            .field("keys", &self.keys)
            .finish()
    }
}

impl GatherEnv {
    pub fn new(
        mut gather: gather::Gather,
        space: Vec<String>,
        fallback: Vec<String>,
        image_size: i64,
    ) -> Result<Self, GatherEnvError> {
        gather.wait_step()?;
        // Refused at start, before anything trains: no resize on the hot path.
        if let Some(e) = gather.batch().iter().find(|e| {
            i64::from(e.header.height) != image_size || i64::from(e.header.width) != image_size
        }) {
            return Err(GatherEnvError::FrameSize(frame_size_mismatch(
                e.header.height,
                e.header.width,
                image_size,
            )));
        }
        let mut env = Self {
            gather,
            space,
            fallback,
            experts: Vec::new(),
            image_size,
            keys: Vec::new(),
            instructions: HashMap::new(),
            current: None,
            feedback: Vec::new(),
            tallies: HashMap::new(),
            scores: Vec::new(),
            frames_by_actor: BTreeMap::new(),
            episodes_cut: 0,
            batch_cuts: 0,
        };
        env.keys = env
            .gather
            .batch()
            .iter()
            .map(|e| (e.actor_id, e.env_id))
            .collect();
        env.read_batch()?;
        Ok(env)
    }

    /// The gather back, to close it (its stats say whether an actor died).
    pub fn into_gather(self) -> gather::Gather {
        self.gather
    }

    /// Turns the gathered batch into observations and the feedback of the last action.
    fn read_batch(&mut self) -> Result<(), EnvError> {
        let batch = self.gather.batch();
        let keys: Vec<(u32, u32)> = batch.iter().map(|e| (e.actor_id, e.env_id)).collect();
        if keys != self.keys {
            self.keys = keys;
            self.current = None;
            return Err(EnvError::BatchChanged {
                envs: self.keys.len(),
            });
        }
        let mut obs = Vec::with_capacity(batch.len());
        let mut feedback = Vec::with_capacity(batch.len());
        let mut scores = Vec::with_capacity(batch.len());
        let mut experts = Vec::with_capacity(batch.len());
        let mut cuts = 0u64;
        for entry in &batch {
            let h = entry.header;
            let key = (entry.actor_id, entry.env_id);
            let has = |flag: u32| h.flags & flag != 0;
            // The action, flags and answer are the step that led here; K is the episode
            // the frame shows, which is already the next one on an episode's last obs.
            let tally = self.tallies.entry(key).or_default();
            if h.action().is_ok_and(|a| a.starts_with("ask(")) {
                tally.asked += 1;
                tally.useful += u32::from(has(obs_flags::QUESTION_USEFUL));
            }
            scores.push(has(obs_flags::DONE).then(|| {
                EpisodeScore::new(has(obs_flags::SUCCESS), tally.k, tally.asked, tally.useful)
            }));
            if has(obs_flags::EPISODE_START) {
                *tally = QuestionTally {
                    k: h.k,
                    ..QuestionTally::default()
                };
            }
            if has(obs_flags::EPISODE_START) {
                let text = h
                    .instruction()
                    .map_err(|e| EnvError::Failed(e.to_string()))?;
                self.instructions.insert(key, text.to_owned());
            }
            let frame = frame_tensor(entry.rgb, h.height, h.width, self.image_size)?;
            // The gather refused indices outside the space; `get` keeps that a no-op here.
            let listed = h
                .valid_actions()
                .map_err(|e| EnvError::Failed(e.to_string()))?;
            let valid_actions = if listed.is_empty() {
                self.fallback.clone()
            } else {
                listed
                    .iter()
                    .filter_map(|&i| self.space.get(usize::from(i)).cloned())
                    .collect()
            };
            experts.push(
                h.expert_action()
                    .and_then(|i| self.space.get(i as usize).cloned()),
            );
            let view = h.view().map_err(|e| EnvError::Failed(e.to_string()))?;
            obs.push(Observation {
                reset: has(obs_flags::EPISODE_START),
                instruction: self.instructions.get(&key).cloned().unwrap_or_default(),
                frame: Some(frame),
                feedback: if has(obs_flags::HAS_ANSWER) && !has(obs_flags::EPISODE_START) {
                    Some(
                        h.answer()
                            .map_err(|e| EnvError::Failed(e.to_string()))?
                            .to_owned(),
                    )
                } else {
                    None
                },
                valid_actions,
                perception: (!view.is_empty()).then(|| view.to_owned()),
            });
            *self.frames_by_actor.entry(entry.actor_id).or_default() += 1;
            cuts += u64::from(has(obs_flags::EPISODE_START) && !has(obs_flags::DONE));
            feedback.push(feedback_of(h.flags, h.reward));
        }
        self.current = Some(obs);
        self.feedback = feedback;
        self.batch_cuts = cuts;
        self.scores = scores;
        self.experts = experts;
        Ok(())
    }
}

/// The feedback a frame gives on the action that led to it. A frame that starts an episode
/// without ending one follows a reset the actor made for another reason (a refused frame, a
/// sequence gap, a restart): the action's own outcome was lost with the dropped frame, so
/// the step ends the episode as a truncation (bootstrapped) rather than letting GAE run on
/// into the next episode with a reward of 0.
fn feedback_of(flags: u32, reward: f32) -> StepFeedback {
    let has = |flag: u32| flags & flag != 0;
    let cut = has(obs_flags::EPISODE_START) && !has(obs_flags::DONE);
    StepFeedback {
        reward,
        done: has(obs_flags::DONE) || cut,
        truncated: has(obs_flags::TRUNCATED) || cut,
        success: has(obs_flags::SUCCESS),
    }
}

/// RGB `H×W×3` bytes → uint8 `[S, S, 3]`: the one copy out of shared memory (the sample
/// is released when the actions go out; stored contexts keep the frame for the update).
/// The actors render at the policy's input size; any other size is refused, not resized.
fn frame_tensor(rgb: &[u8], height: u32, width: u32, size: i64) -> Result<Tensor, EnvError> {
    let (h, w) = (i64::from(height), i64::from(width));
    if h != size || w != size {
        return Err(EnvError::Failed(frame_size_mismatch(height, width, size)));
    }
    if rgb.len() as i64 != h * w * 3 {
        return Err(EnvError::Failed(format!(
            "frame of {} bytes for {h}×{w}×3",
            rgb.len()
        )));
    }
    Ok(Tensor::from_slice(rgb).view([h, w, 3]))
}

fn frame_size_mismatch(height: u32, width: u32, size: i64) -> String {
    format!(
        "the actors render {height}×{width} frames but the policy takes {size}×{size}: set \
         actor.height and actor.width to trainer.policy.image_size ({size})"
    )
}

/// A termination request (SIGINT/SIGTERM seen by iceoryx2) is a stop, not a failure.
fn gather_failed(e: gather::GatherError) -> EnvError {
    match e {
        gather::GatherError::Terminated => EnvError::Interrupted,
        other => EnvError::Failed(other.to_string()),
    }
}

impl VecEnv for GatherEnv {
    fn n_envs(&self) -> usize {
        self.keys.len()
    }

    fn observe(&mut self) -> Result<Vec<Observation>, EnvError> {
        if self.current.is_none() {
            self.gather.wait_step().map_err(gather_failed)?;
            self.read_batch()?;
        }
        // Observations are rebuilt from the held batch so repeated calls agree.
        let current = self
            .current
            .as_ref()
            .map(|obs| obs.iter().map(Observation::shallow_clone).collect());
        current.ok_or_else(|| EnvError::Failed("no batch".into()))
    }

    fn step(&mut self, actions: &[String]) -> Result<Vec<StepFeedback>, EnvError> {
        let outs: Vec<gather::ActionOut> = self
            .keys
            .iter()
            .zip(actions)
            .map(|(&(actor_id, env_id), action)| gather::ActionOut {
                actor_id,
                env_id,
                action: action.clone(),
                ..Default::default()
            })
            .collect();
        self.gather.publish_actions(&outs).map_err(gather_failed)?;
        self.current = None;
        self.gather.wait_step().map_err(gather_failed)?;
        self.read_batch()?;
        self.episodes_cut += self.batch_cuts;
        Ok(std::mem::take(&mut self.feedback))
    }

    fn episode_scores(&mut self) -> Vec<Option<EpisodeScore>> {
        std::mem::take(&mut self.scores)
    }

    fn counters(&self) -> BTreeMap<String, f64> {
        let g = self.gather.stats();
        let mut out: BTreeMap<String, f64> = self
            .frames_by_actor
            .iter()
            .map(|(id, n)| (format!("actor{id}_frames"), *n as f64))
            .collect();
        for (name, n) in [
            ("episodes_cut", self.episodes_cut),
            ("actors_joined", g.actors_joined),
            ("actors_died", g.actors_died),
            ("frames_lost", g.frames_lost),
            ("frames_dropped_duplicate", g.dropped_duplicate),
        ] {
            out.insert(name.to_owned(), n as f64);
        }
        out
    }

    /// The actors' expert labels of the held batch (None if any frame has none).
    fn expert_actions(&self) -> Option<Vec<String>> {
        self.experts.iter().cloned().collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frame_that_starts_an_episode_without_ending_one_cuts_the_step() {
        let f = |flags| {
            let fb = feedback_of(flags, 0.5);
            (fb.done, fb.truncated, fb.success)
        };
        assert_eq!(f(0), (false, false, false), "a plain step");
        // An episode's end: the actor reset after it, so the frame also starts the next.
        let done = obs_flags::DONE | obs_flags::EPISODE_START;
        assert_eq!(f(done | obs_flags::SUCCESS), (true, false, true));
        assert_eq!(f(done | obs_flags::TRUNCATED), (true, true, false));
        // A reset for another reason: the episode is cut and bootstrapped, not run on.
        assert_eq!(f(obs_flags::EPISODE_START), (true, true, false));
        assert_eq!(feedback_of(obs_flags::EPISODE_START, 0.5).reward, 0.5);
    }

    #[test]
    fn frames_of_another_size_are_refused_naming_both_sizes() {
        let rgb: Vec<u8> = (0..8 * 8 * 3).map(|i| (i % 251) as u8).collect();
        let t = frame_tensor(&rgb, 8, 8, 8).unwrap();
        assert_eq!(t.size(), [8, 8, 3]);
        assert_eq!(t.kind(), tch::Kind::Uint8);
        // Row-major H×W×3 as rendered: pixel (1, 2), channel 1.
        assert_eq!(t.int64_value(&[1, 2, 1]), i64::from(rgb[(8 + 2) * 3 + 1]));
        let err = frame_tensor(&rgb[..6 * 4 * 3], 6, 4, 8)
            .unwrap_err()
            .to_string();
        assert!(err.contains("6×4") && err.contains("8×8"), "{err}");
        assert!(frame_tensor(&rgb[..10], 8, 8, 8).is_err());
    }
}
