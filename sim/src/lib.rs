//! The Ask-to-Act world: procedural homes, the seven task types with exact K, the
//! oracle user, skills, reward (paper eq. 3) and the SR/ARS/QR metrics.

pub mod catalog;
pub mod judge;
pub mod oracle;
pub mod question;
pub mod solver;

pub use judge::{oracle_judge, Hypothesis, JudgeContext, OracleObject, OracleState, QaTurn, Slot, SlotKind, TargetMeta, Verdict};
