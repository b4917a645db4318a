//! The env-actor role: runs M envs (world + renderer), publishes observation frames
//! in place into loaned iceoryx2 samples, and applies the learner's actions.
//! Also the learner side of the same wire ([`gather::Gather`]) and model-free policies.

pub mod actor;
pub mod env_source;
pub mod frame_checks;
pub mod gather;
pub mod policy;
pub mod scene_view;
pub mod sim_env;
pub mod tokens;

pub use actor::{run, ActorConfig, ActorError, ActorSummary, EnvKind, JudgeMode};
pub use env_source::{ActorEnv, EnvStep, StepInfo, SyntheticEnv};
