//! The shared-memory wire contract between askact processes: `#[repr(C)]` message
//! layouts, service names derived from a run id, and one QoS builder per service.
//!
//! Every process opens every service through [`Transport`], so the QoS of a service can
//! never drift between processes (a measured hazard: a subscriber that created the obs
//! service with the defaults — safe overflow on, buffer 2, 2 publishers — silently lost
//! frames of lossless publishers).

pub mod config;
pub mod judge;
pub mod messages;
pub mod names;
pub mod services;
pub mod vocab;

pub use config::{
    iceoryx_config, list_run_files, list_run_resources, sweep_abandoned_runs, sweep_dead_nodes,
    sweep_run_resources, AbandonedReport, ConfigError, SweepReport, ABANDONED_AFTER,
};
pub use judge::{
    decode_judge_request, decode_judge_response, encode_judge_request, encode_judge_response,
    JudgeDecodeError, JudgeEncodeError, JudgeRequestHeader, JudgeResponseHeader,
};
pub use messages::*;
pub use names::{NameError, ServiceNames};
pub use services::*;

/// Bumped whenever any payload layout changes; a process built against another
/// layout refuses to talk (see [`services::OpenServiceError::LayoutMismatch`]).
/// v2: the obs header carries the episode spec identity, K and the reward terms.
/// v3: and the expert's action, the valid actions (indices) and the text view.
pub const LAYOUT_VERSION: u32 = 3;

/// The iceoryx2 service flavour every askact process uses (inter-process, single-threaded ports).
pub type Ipc = iceoryx2::service::ipc::Service;
