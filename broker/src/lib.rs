//! The reward-broker role: judge backends (oracle, OpenAI-compatible HTTP), batching
//! and fault handling, and MCAP episode logs.

pub mod fixtures;
pub mod judge;
pub mod prompt;
