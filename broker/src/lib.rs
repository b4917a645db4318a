//! The reward-broker role: judge backends (oracle, OpenAI-compatible HTTP), batching
//! and fault handling, and MCAP episode logs.

pub mod bench;
pub mod fixtures;
pub mod judge;
pub mod judge_serve;
pub mod mcap_log;
pub mod prompt;
pub mod service;

pub use judge::{
    build_judge, BothJudge, JudgeBackend, JudgeConfig, JudgeMode, JudgeOutcome, JudgeStats,
    OpenAiJudge, OracleJudge,
};
pub use judge_serve::JudgeServeConfig;
pub use service::{run, BrokerConfig, BrokerError, BrokerSummary};
