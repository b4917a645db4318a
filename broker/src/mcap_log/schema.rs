//! What a log holds: topics, the log config, the episode and step records and their
//! JSON schemas.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use serde_json::Value;
use sim::Verdict;

use crate::judge::VerdictSource;

pub const FRAME_TOPIC: &str = "/camera/rgb";
pub const STEP_TOPIC: &str = "/episode/step";
pub const EPISODE_TOPIC: &str = "/episode/meta";
pub const FINAL_TOPIC: &str = "/episode/final";
/// Name of the MCAP metadata record holding [`EpisodeMeta`].
pub const METADATA_NAME: &str = "askact.episode";
pub const CAMERA_FRAME_ID: &str = "camera";

/// How frames are stored.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum FrameFormat {
    /// `foxglove.RawImage`, `rgb8`; the chunk compression squeezes it.
    #[default]
    Raw,
    /// `foxglove.CompressedImage` with a PNG per frame (smaller, costs CPU).
    Png,
}

/// Compression of MCAP chunks.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum ChunkCompression {
    #[default]
    Zstd,
    Lz4,
    None,
}

#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct McapLogConfig {
    pub enabled: bool,
    /// Directory the episode files go to.
    pub dir: PathBuf,
    pub frame_format: FrameFormat,
    pub compression: ChunkCompression,
    /// Target uncompressed chunk size (at most `MAX_CHUNK_BYTES / 2`, 128 MiB).
    pub chunk_size_bytes: u64,
    /// Close the current chunk and flush after this many messages (crash-safety bound).
    pub flush_every_messages: u32,
    /// Log every Nth training episode (by episode id); 0 = none.
    pub every_nth_episode: u64,
    /// Log every evaluation episode.
    pub all_eval: bool,
    /// Simulated time between steps, for log times.
    pub step_period_ns: u64,
    /// Frames waiting for the writer thread beyond this many bytes are dropped (counted),
    /// so logging never holds up the receive loop.
    pub max_queued_frame_bytes: usize,
    /// zlib level of PNG frames (0-9).
    pub png_level: u32,
    /// Log judge latencies (wall clock). Off, two identical runs log identical bytes.
    pub wall_clock_fields: bool,
}

impl Default for McapLogConfig {
    fn default() -> Self {
        McapLogConfig {
            enabled: true,
            dir: PathBuf::from("mcap"),
            frame_format: FrameFormat::default(),
            compression: ChunkCompression::default(),
            chunk_size_bytes: 1 << 20,
            flush_every_messages: 16,
            every_nth_episode: 100,
            all_eval: true,
            step_period_ns: 100_000_000,
            max_queued_frame_bytes: 64 << 20,
            png_level: 1,
            wall_clock_fields: true,
        }
    }
}

impl McapLogConfig {
    /// Whether an episode is logged.
    pub fn selects(&self, episode_id: u64, eval: bool) -> bool {
        self.enabled
            && ((eval && self.all_eval)
                || (self.every_nth_episode > 0
                    && episode_id.is_multiple_of(self.every_nth_episode)))
    }

    pub fn log_time_ns(&self, step: u64) -> u64 {
        step.saturating_mul(self.step_period_ns)
    }
}

/// Version of what [`EpisodeMeta`] and [`StepRecord`] hold (2: spec, K, reward terms).
pub const LOG_FORMAT_VERSION: u32 = 2;

/// Everything needed to re-simulate an episode: `sim::Env::new(episode_spec,
/// sim_config)`, drawn at `image_width × image_height`, stepped with the logged actions.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
#[serde(default)]
pub struct EpisodeMeta {
    pub format_version: u32,
    pub run_id: String,
    pub episode_id: u64,
    pub actor_id: u32,
    pub env_id: u32,
    /// The episode seed the actor drew (it picks pool entry `seed % pool_size`).
    pub seed: u64,
    /// `train`, `unseen_scenes`, `unseen_tasks`, or empty for an env without a spec.
    pub split: String,
    pub eval: bool,
    /// The actor's pool: `generate_episodes(split, pool_size, pool_seed, sim_config)`.
    pub pool_seed: u64,
    pub pool_size: u32,
    pub pool_index: u32,
    /// FNV-1a 64 of the spec's JSON as the actor sent it (hex).
    pub spec_hash: String,
    /// How `episode_spec` was obtained: "regenerated" (hash checked), or why it is null.
    pub spec_status: String,
    /// The episode's `sim::EpisodeSpec` as JSON (null when it could not be rebuilt).
    pub episode_spec: Value,
    /// The `sim::SimConfig` the episode runs under.
    pub sim_config: Value,
    pub k: u32,
    pub question_budget: u32,
    pub max_episode_steps: u32,
    /// Hash of the resolved run config (the launcher computes it).
    pub config_hash: String,
    pub image_width: u32,
    pub image_height: u32,
    /// Log time of episode step `s` is `s × step_period_ns`.
    pub step_period_ns: u64,
    pub frame_format: FrameFormat,
}

/// The judge's part of a step record.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct JudgeRecord {
    /// The verdict the env was given (replay answers the question with it again).
    pub verdict: Verdict,
    pub source: VerdictSource,
    pub fallback: bool,
    /// Time the broker spent judging (0 when the actor judged in-process).
    pub latency_us: u64,
    /// The actor's round trip, question sent to verdict read.
    #[serde(default)]
    pub round_trip_us: u64,
}

/// One step of an episode, as logged: the action and what it led to.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
#[serde(default)]
pub struct StepRecord {
    pub episode_id: u64,
    /// Steps taken so far in the episode, this one included (1 for the first action).
    pub step: u64,
    pub action: String,
    pub valid: bool,
    /// The user's answer as the actor sent it (cut at 256 bytes; see `text_truncated`).
    pub answer: Option<String>,
    pub reward: f32,
    /// The additive parts of `reward`.
    pub terms: Option<sim::RewardTerms>,
    pub judge: Option<JudgeRecord>,
    /// Questions the task needs (the episode's K).
    pub k: Option<u32>,
    pub done: bool,
    pub truncated: bool,
    pub success: bool,
    /// Some text field of the observation did not fit and was cut.
    pub text_truncated: bool,
}

pub(super) const STEP_SCHEMA: &str = r#"{
  "$schema": "https://json-schema.org/draft/2020-12/schema",
  "title": "askact.StepRecord",
  "type": "object",
  "properties": {
    "episode_id": {"type": "integer"},
    "step": {"type": "integer"},
    "action": {"type": "string"},
    "valid": {"type": "boolean"},
    "answer": {"type": ["string", "null"]},
    "reward": {"type": "number"},
    "terms": {"type": ["object", "null"], "properties": {
      "success": {"type": "number"},
      "subgoal": {"type": "number"},
      "useful": {"type": "number"},
      "over_budget": {"type": "number"},
      "step": {"type": "number"}
    }},
    "judge": {"type": ["object", "null"], "properties": {
      "verdict": {"type": "object", "properties": {"answer": {"type": "string"}, "useful": {"type": "boolean"}}},
      "source": {"type": "string"},
      "fallback": {"type": "boolean"},
      "latency_us": {"type": "integer"},
      "round_trip_us": {"type": "integer"}
    }},
    "k": {"type": ["integer", "null"]},
    "done": {"type": "boolean"},
    "truncated": {"type": "boolean"},
    "success": {"type": "boolean"},
    "text_truncated": {"type": "boolean"}
  }
}"#;

pub(super) const OBJECT_SCHEMA: &str = r#"{"type": "object"}"#;
