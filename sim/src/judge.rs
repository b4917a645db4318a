//! The judge contract: what the broker gets for every `ask(...)` and what it answers.
//!
//! The broker builds an LLM prompt from the first six fields of [`JudgeContext`]; the
//! exact oracle ([`crate::oracle::oracle_judge`]) reads [`OracleState`]. JSON is the wire encoding.

use serde::{Deserialize, Serialize};

use crate::catalog::Size;

/// Everything a judge needs to answer one question of one episode.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct JudgeContext {
    pub instruction: String,
    /// Every receptacle name in the scene.
    pub receptacles: Vec<String>,
    /// Privileged: all object instances per receptacle (current state).
    pub objects_by_receptacle: Vec<(String, Vec<String>)>,
    pub targets: Vec<TargetMeta>,
    pub history: Vec<QaTurn>,
    /// The current question, verbatim.
    pub question: String,
    pub oracle: OracleState,
}

/// Metadata of one object the user wants moved.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct TargetMeta {
    pub name: String,
    pub current_location: String,
    pub target_location: String,
}

/// One question asked earlier in the episode, with the answer given and its judged usefulness.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct QaTurn {
    pub question: String,
    pub answer: String,
    pub useful: bool,
}

/// A judge's reply: the user's answer and whether the question was useful.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct Verdict {
    pub answer: String,
    pub useful: bool,
}

/// What the exact oracle needs: the scene's objects and the user's open unknowns
/// ("slots"), each with the hypotheses that earlier answers have not yet removed.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct OracleState {
    pub objects: Vec<OracleObject>,
    pub receptacles: Vec<String>,
    pub slots: Vec<Slot>,
    /// Destinations the instruction states, per target category.
    pub known_destinations: Vec<(String, String)>,
}

/// One object instance as the user knows it (its location at episode start).
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct OracleObject {
    pub id: u32,
    pub name: String,
    pub category: String,
    pub colour: String,
    pub size: Size,
    pub receptacle: String,
}

/// One unknown of the user's intent.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct Slot {
    pub kind: SlotKind,
    /// The object category the slot is about; questions are routed by category.
    pub category: String,
    pub hypotheses: Vec<Hypothesis>,
    /// Index into `hypotheses` of the user's real intent.
    pub truth: usize,
    /// Indices into `hypotheses` not yet ruled out, ascending.
    pub remaining: Vec<usize>,
}

impl Slot {
    pub fn is_resolved(&self) -> bool {
        self.remaining.len() <= 1
    }
}

#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum SlotKind {
    /// Which instance the user means.
    Target,
    /// Where the user wants every object of the category to go.
    Placement,
    /// Whether the category is clutter on the source receptacle, and where it goes.
    Clutter,
}

#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum Hypothesis {
    Instance(u32),
    Receptacle(String),
    /// Clutter-slot hypothesis: not clutter, stays where it is.
    Keep,
    /// Clutter-slot hypothesis: clutter, goes to this receptacle.
    ClutterTo(String),
}
