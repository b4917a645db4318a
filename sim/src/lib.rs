//! The Ask-to-Act world: procedural homes, the seven task types with exact K, the
//! oracle user, skills, reward (paper eq. 3) and the SR/ARS/QR metrics.

pub mod action_space;
pub mod bench;
pub mod catalog;
pub mod config;
pub mod dataset;
pub mod env;
pub mod episode;
pub mod expert;
pub mod generate;
pub mod identity;
pub mod judge;
pub mod metrics;
pub mod oracle;
pub mod physics;
pub mod question;
pub mod scene;
pub mod score;
pub mod solver;
pub mod stats;
pub mod view;
pub mod world;

#[cfg(test)]
mod fuzz_tests;

pub use config::{BudgetMode, RewardConfig, SimConfig};
pub use env::{
    Action, Env, EnvBuildError, EpisodeMetrics, Proprio, RewardTerms, StepOutcome, StepResult,
};
pub use episode::{EpisodeSpec, Goal, ObjectSpec, PreferenceSpec, Split, TaskType};
pub use generate::{generate_episodes, GenerateError};
pub use identity::{spec_hash, split_code, split_of_code};
pub use judge::{
    Hypothesis, JudgeContext, OracleObject, OracleState, QaTurn, Slot, SlotKind, TargetMeta,
    Verdict,
};
pub use oracle::oracle_judge;
pub use world::{Camera, World, WorldObject};

/// Object ids as used by `Env::visible_objects`.
pub type ObjectId = u32;
