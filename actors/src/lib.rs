//! The env-actor role: runs M envs (world + renderer), publishes observation frames
//! in place into loaned iceoryx2 samples, and applies the learner's actions.

pub mod actor;
pub mod env_source;
pub mod sim_env;
pub mod tokens;

pub use actor::{run, ActorConfig, ActorError, ActorSummary, EnvKind, JudgeMode};
pub use env_source::{ActorEnv, EnvStep, StepInfo, SyntheticEnv};
