//! MCAP episode logs: camera frames under Foxglove's well-known protobuf schemas
//! (`foxglove.RawImage`, or `foxglove.CompressedImage` as PNG), JSON step records, and
//! episode metadata enough to re-simulate. Files are chunked and indexed, and flushed every
//! few messages so that a crashed writer leaves a file readable up to its last full chunk.
//!
//! One file per episode. Log times are simulated time (step × step period), not wall
//! clock, so the same episode logs to the same bytes (judge latencies are the one
//! wall-clock field; [`McapLogConfig::wall_clock_fields`] turns them off).

pub mod gif;
pub mod png;
pub mod proto;
pub mod replay;

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{mpsc, Arc};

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
    /// Target uncompressed chunk size.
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

const STEP_SCHEMA: &str = r#"{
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

const OBJECT_SCHEMA: &str = r#"{"type": "object"}"#;

#[derive(Debug, thiserror::Error)]
pub enum McapLogError {
    #[error("cannot create {path}: {source}")]
    Create {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("MCAP write to {path} failed: {source}")]
    Mcap {
        path: PathBuf,
        source: mcap::McapError,
    },
    #[error("frame of episode {episode_id} step {step}: {source}")]
    Png {
        episode_id: u64,
        step: u64,
        source: png::PngEncodeError,
    },
    #[error("frame of episode {episode_id} step {step}: {got} bytes for {width}x{height} RGB")]
    FrameSize {
        episode_id: u64,
        step: u64,
        width: u32,
        height: u32,
        got: usize,
    },
}

/// Writes one episode's MCAP file.
pub struct EpisodeWriter {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    frame_channel: u16,
    step_channel: u16,
    final_channel: u16,
    frame_format: FrameFormat,
    png_level: u32,
    flush_every: u32,
    since_flush: u32,
    sequence: u32,
    episode_id: u64,
    last_log_time_ns: u64,
}

/// The file name of an episode's log inside the log directory.
pub fn episode_file_name(meta: &EpisodeMeta) -> String {
    format!(
        "episode-{:08}-a{}-e{}.mcap",
        meta.episode_id, meta.actor_id, meta.env_id
    )
}

impl EpisodeWriter {
    /// Creates `path` and writes the header, schemas, channels and the episode metadata.
    pub fn create(
        path: &Path,
        cfg: &McapLogConfig,
        meta: &EpisodeMeta,
    ) -> Result<EpisodeWriter, McapLogError> {
        let mcap_err = |source| McapLogError::Mcap {
            path: path.to_path_buf(),
            source,
        };
        let file = File::create(path).map_err(|source| McapLogError::Create {
            path: path.to_path_buf(),
            source,
        })?;
        let compression = match cfg.compression {
            ChunkCompression::Zstd => Some(mcap::Compression::Zstd),
            ChunkCompression::Lz4 => Some(mcap::Compression::Lz4),
            ChunkCompression::None => None,
        };
        let mut writer = mcap::WriteOptions::new()
            .profile("")
            .compression(compression)
            .chunk_size(Some(cfg.chunk_size_bytes.max(1)))
            // Single-threaded zstd: deterministic bytes, and no extra threads on 2 cores.
            .compression_threads(0)
            .create(BufWriter::with_capacity(1 << 20, file))
            .map_err(mcap_err)?;
        let (schema_name, descriptor) = match cfg.frame_format {
            FrameFormat::Raw => ("foxglove.RawImage", proto::raw_image_descriptor_set()),
            FrameFormat::Png => (
                "foxglove.CompressedImage",
                proto::compressed_image_descriptor_set(),
            ),
        };
        let no_metadata = BTreeMap::new();
        let frame_schema = writer
            .add_schema(schema_name, "protobuf", &descriptor)
            .map_err(mcap_err)?;
        let step_schema = writer
            .add_schema("askact.StepRecord", "jsonschema", STEP_SCHEMA.as_bytes())
            .map_err(mcap_err)?;
        let object_schema = writer
            .add_schema("askact.Object", "jsonschema", OBJECT_SCHEMA.as_bytes())
            .map_err(mcap_err)?;
        let frame_channel = writer
            .add_channel(frame_schema, FRAME_TOPIC, "protobuf", &no_metadata)
            .map_err(mcap_err)?;
        let step_channel = writer
            .add_channel(step_schema, STEP_TOPIC, "json", &no_metadata)
            .map_err(mcap_err)?;
        let meta_channel = writer
            .add_channel(object_schema, EPISODE_TOPIC, "json", &no_metadata)
            .map_err(mcap_err)?;
        let final_channel = writer
            .add_channel(object_schema, FINAL_TOPIC, "json", &no_metadata)
            .map_err(mcap_err)?;
        // What the file's own settings say about how to read it back.
        let meta = &EpisodeMeta {
            format_version: LOG_FORMAT_VERSION,
            step_period_ns: cfg.step_period_ns,
            frame_format: cfg.frame_format,
            ..meta.clone()
        };
        // Serialising plain data into JSON cannot fail.
        let meta_json = serde_json::to_string(meta).unwrap_or_default();
        let mut fields = BTreeMap::new();
        fields.insert("run_id".to_string(), meta.run_id.clone());
        fields.insert("episode_id".to_string(), meta.episode_id.to_string());
        fields.insert("seed".to_string(), meta.seed.to_string());
        fields.insert("split".to_string(), meta.split.clone());
        fields.insert("pool_index".to_string(), meta.pool_index.to_string());
        fields.insert("spec_hash".to_string(), meta.spec_hash.clone());
        fields.insert("k".to_string(), meta.k.to_string());
        fields.insert("config_hash".to_string(), meta.config_hash.clone());
        fields.insert("episode".to_string(), meta_json.clone());
        writer
            .write_metadata(&mcap::records::Metadata {
                name: METADATA_NAME.to_string(),
                metadata: fields,
            })
            .map_err(mcap_err)?;
        let mut episode = EpisodeWriter {
            path: path.to_path_buf(),
            writer,
            frame_channel,
            step_channel,
            final_channel,
            frame_format: cfg.frame_format,
            png_level: cfg.png_level,
            flush_every: cfg.flush_every_messages.max(1),
            since_flush: 0,
            sequence: 0,
            episode_id: meta.episode_id,
            last_log_time_ns: 0,
        };
        episode.write(meta_channel, 0, meta_json.as_bytes())?;
        // The metadata is what makes a torn file useful; get it to disk at once.
        episode.flush()?;
        Ok(episode)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn mcap_err(&self, source: mcap::McapError) -> McapLogError {
        McapLogError::Mcap {
            path: self.path.clone(),
            source,
        }
    }

    fn write(
        &mut self,
        channel_id: u16,
        log_time_ns: u64,
        data: &[u8],
    ) -> Result<(), McapLogError> {
        self.sequence += 1;
        self.last_log_time_ns = self.last_log_time_ns.max(log_time_ns);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: self.sequence,
            log_time: log_time_ns,
            publish_time: log_time_ns,
        };
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(|e| self.mcap_err(e))?;
        self.since_flush += 1;
        if self.since_flush >= self.flush_every {
            self.flush()?;
        }
        Ok(())
    }

    /// Ends the current chunk and flushes it to the file.
    pub fn flush(&mut self) -> Result<(), McapLogError> {
        self.since_flush = 0;
        self.writer.flush().map_err(|e| self.mcap_err(e))
    }

    /// Logs one RGB frame (`height * width * 3` bytes).
    pub fn write_frame(
        &mut self,
        step: u64,
        log_time_ns: u64,
        width: u32,
        height: u32,
        rgb: &[u8],
    ) -> Result<(), McapLogError> {
        if rgb.len() != width as usize * height as usize * 3 {
            return Err(McapLogError::FrameSize {
                episode_id: self.episode_id,
                step,
                width,
                height,
                got: rgb.len(),
            });
        }
        let message = match self.frame_format {
            FrameFormat::Raw => proto::raw_image(log_time_ns, CAMERA_FRAME_ID, width, height, rgb),
            FrameFormat::Png => {
                let png =
                    png::encode_rgb(width, height, rgb, self.png_level).map_err(|source| {
                        McapLogError::Png {
                            episode_id: self.episode_id,
                            step,
                            source,
                        }
                    })?;
                proto::compressed_image(log_time_ns, CAMERA_FRAME_ID, "png", &png)
            }
        };
        self.write(self.frame_channel, log_time_ns, &message)
    }

    pub fn write_step(
        &mut self,
        log_time_ns: u64,
        record: &StepRecord,
    ) -> Result<(), McapLogError> {
        let json = serde_json::to_vec(record).unwrap_or_default();
        self.write(self.step_channel, log_time_ns, &json)
    }

    /// Writes the final metrics, the summary section and the footer.
    pub fn finish(mut self, final_metrics: &Value) -> Result<PathBuf, McapLogError> {
        let json = serde_json::to_vec(final_metrics).unwrap_or_default();
        let at = self.last_log_time_ns;
        self.write(self.final_channel, at, &json)?;
        self.writer.finish().map_err(|e| self.mcap_err(e))?;
        Ok(self.path.clone())
    }
}

/// Identifies one episode stream: (actor, env, episode).
pub type EpisodeKey = (u32, u32, u64);

/// Work for the logging thread.
pub enum LogEvent {
    /// A new episode; the writer fills the spec from the pool identity in `meta` and
    /// checks it against `spec_hash`. `split` is a `shm_schema::episode_split` value.
    Begin {
        meta: Box<EpisodeMeta>,
        split: u32,
        spec_hash: u64,
    },
    Frame {
        key: EpisodeKey,
        step: u64,
        width: u32,
        height: u32,
        rgb: Vec<u8>,
    },
    Step {
        key: EpisodeKey,
        record: Box<StepRecord>,
    },
    End {
        key: EpisodeKey,
        final_metrics: Value,
    },
}

/// Counters of the logging thread.
#[derive(Default, Debug)]
pub struct LoggerCounters {
    pub episodes_started: AtomicU64,
    pub episodes_finished: AtomicU64,
    pub frames_written: AtomicU64,
    pub frames_dropped: AtomicU64,
    pub steps_written: AtomicU64,
    pub write_errors: AtomicU64,
    pub events_without_episode: AtomicU64,
    queued_frame_bytes: AtomicUsize,
}

/// Snapshot of [`LoggerCounters`].
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Eq, Default)]
pub struct LoggerStats {
    pub episodes_started: u64,
    pub episodes_finished: u64,
    pub frames_written: u64,
    pub frames_dropped: u64,
    pub steps_written: u64,
    pub write_errors: u64,
    pub events_without_episode: u64,
}

impl LoggerCounters {
    pub fn snapshot(&self) -> LoggerStats {
        let get = |c: &AtomicU64| c.load(Ordering::Relaxed);
        LoggerStats {
            episodes_started: get(&self.episodes_started),
            episodes_finished: get(&self.episodes_finished),
            frames_written: get(&self.frames_written),
            frames_dropped: get(&self.frames_dropped),
            steps_written: get(&self.steps_written),
            write_errors: get(&self.write_errors),
            events_without_episode: get(&self.events_without_episode),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum LoggerStartError {
    #[error("cannot create the MCAP directory {path}: {source}")]
    Dir {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot start the MCAP writer thread: {0}")]
    Thread(std::io::Error),
}

/// A writer thread fed through a channel: the receive loop only copies a frame and sends
/// it; PNG encoding, chunk compression and file I/O happen on the thread. Frames beyond
/// [`McapLogConfig::max_queued_frame_bytes`] are dropped and counted; records never are.
pub struct EpisodeLogger {
    tx: Option<mpsc::Sender<LogEvent>>,
    thread: Option<std::thread::JoinHandle<()>>,
    counters: Arc<LoggerCounters>,
    max_queued_frame_bytes: usize,
}

impl EpisodeLogger {
    /// Starts the writer thread. `sim` must be the actors' world config: episode specs
    /// are regenerated from it (on the thread) and checked against the actors' hashes.
    pub fn spawn(
        cfg: McapLogConfig,
        sim: sim::SimConfig,
    ) -> Result<EpisodeLogger, LoggerStartError> {
        std::fs::create_dir_all(&cfg.dir).map_err(|source| LoggerStartError::Dir {
            path: cfg.dir.clone(),
            source,
        })?;
        let (tx, rx) = mpsc::channel();
        let counters = Arc::new(LoggerCounters::default());
        let max_queued_frame_bytes = cfg.max_queued_frame_bytes;
        let thread_counters = Arc::clone(&counters);
        let thread = std::thread::Builder::new()
            .name("mcap-writer".to_string())
            .spawn(move || writer_loop(&cfg, SpecSource::new(sim), &rx, &thread_counters))
            .map_err(LoggerStartError::Thread)?;
        Ok(EpisodeLogger {
            tx: Some(tx),
            thread: Some(thread),
            counters,
            max_queued_frame_bytes,
        })
    }

    /// Queues an event; never blocks. Returns false when a frame was dropped.
    pub fn send(&self, event: LogEvent) -> bool {
        if let LogEvent::Frame { rgb, .. } = &event {
            let queued = self
                .counters
                .queued_frame_bytes
                .fetch_add(rgb.len(), Ordering::Relaxed);
            if queued + rgb.len() > self.max_queued_frame_bytes {
                self.counters
                    .queued_frame_bytes
                    .fetch_sub(rgb.len(), Ordering::Relaxed);
                self.counters.frames_dropped.fetch_add(1, Ordering::Relaxed);
                return false;
            }
        }
        match &self.tx {
            Some(tx) => tx.send(event).is_ok(),
            None => false,
        }
    }

    pub fn stats(&self) -> LoggerStats {
        self.counters.snapshot()
    }

    /// Drains the queue, finishes open episodes (marked incomplete) and joins the thread.
    pub fn close(mut self) -> LoggerStats {
        self.shutdown();
        self.counters.snapshot()
    }

    fn shutdown(&mut self) {
        drop(self.tx.take());
        if let Some(thread) = self.thread.take() {
            if thread.join().is_err() {
                tracing::error!("the MCAP writer thread panicked");
            }
        }
    }
}

impl Drop for EpisodeLogger {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// Pools the actors generated, rebuilt on demand to find an episode's spec.
pub struct SpecSource {
    sim: sim::SimConfig,
    pools: HashMap<(u32, u64, u32), Result<Vec<sim::EpisodeSpec>, String>>,
}

/// Pools kept at once (actors of one run share a few seeds).
const POOLS_KEPT: usize = 16;

impl SpecSource {
    pub fn new(sim: sim::SimConfig) -> SpecSource {
        SpecSource {
            sim,
            pools: HashMap::new(),
        }
    }

    /// Fills `meta`'s spec, sim config and status from its pool identity.
    pub fn fill(&mut self, meta: &mut EpisodeMeta, split_code: u32, spec_hash: u64) {
        meta.sim_config = serde_json::to_value(&self.sim).unwrap_or(Value::Null);
        let Some(split) = actors::env_source::split_of_code(split_code) else {
            meta.spec_status = "the env has no episode spec".into();
            return;
        };
        let key = (split_code, meta.pool_seed, meta.pool_size);
        if !self.pools.contains_key(&key) && self.pools.len() >= POOLS_KEPT {
            self.pools.clear();
        }
        let sim = &self.sim;
        let pool = self.pools.entry(key).or_insert_with(|| {
            sim::generate_episodes(split, meta.pool_size as usize, meta.pool_seed, sim)
                .map_err(|e| e.to_string())
        });
        let spec = match pool {
            Ok(pool) => pool.get(meta.pool_index as usize),
            Err(err) => {
                meta.spec_status = format!("regenerating the pool failed: {err}");
                return;
            }
        };
        let Some(spec) = spec else {
            meta.spec_status = format!(
                "pool index {} is outside the regenerated pool of {}",
                meta.pool_index, meta.pool_size
            );
            return;
        };
        let ours = actors::env_source::spec_hash(spec);
        if ours != spec_hash {
            meta.spec_status = format!(
                "the regenerated spec hashes to {ours:016x}, the actor's to {spec_hash:016x} \
                 (the broker's [sim] config differs from the actor's)"
            );
            return;
        }
        meta.episode_spec = serde_json::to_value(spec).unwrap_or(Value::Null);
        meta.spec_status = "regenerated".into();
    }
}

fn writer_loop(
    cfg: &McapLogConfig,
    mut specs: SpecSource,
    rx: &mpsc::Receiver<LogEvent>,
    counters: &LoggerCounters,
) {
    let mut open: HashMap<EpisodeKey, EpisodeWriter> = HashMap::new();
    let bump = |c: &AtomicU64| {
        c.fetch_add(1, Ordering::Relaxed);
    };
    let report = |err: McapLogError| {
        bump(&counters.write_errors);
        tracing::warn!(%err, "MCAP episode log write failed");
    };
    while let Ok(event) = rx.recv() {
        match event {
            LogEvent::Begin {
                mut meta,
                split,
                spec_hash,
            } => {
                specs.fill(&mut meta, split, spec_hash);
                let key = (meta.actor_id, meta.env_id, meta.episode_id);
                let path = cfg.dir.join(episode_file_name(&meta));
                match EpisodeWriter::create(&path, cfg, &meta) {
                    Ok(writer) => {
                        bump(&counters.episodes_started);
                        if let Some(previous) = open.insert(key, writer) {
                            let _ = previous.finish(&serde_json::json!({"status": "replaced"}));
                        }
                    }
                    Err(err) => report(err),
                }
            }
            LogEvent::Frame {
                key,
                step,
                width,
                height,
                rgb,
            } => {
                counters
                    .queued_frame_bytes
                    .fetch_sub(rgb.len(), Ordering::Relaxed);
                let Some(writer) = open.get_mut(&key) else {
                    bump(&counters.events_without_episode);
                    continue;
                };
                match writer.write_frame(step, cfg.log_time_ns(step), width, height, &rgb) {
                    Ok(()) => bump(&counters.frames_written),
                    Err(err) => report(err),
                }
            }
            LogEvent::Step { key, mut record } => {
                if !cfg.wall_clock_fields {
                    if let Some(judge) = &mut record.judge {
                        judge.latency_us = 0;
                        judge.round_trip_us = 0;
                    }
                }
                let Some(writer) = open.get_mut(&key) else {
                    bump(&counters.events_without_episode);
                    continue;
                };
                match writer.write_step(cfg.log_time_ns(record.step), &record) {
                    Ok(()) => bump(&counters.steps_written),
                    Err(err) => report(err),
                }
            }
            LogEvent::End { key, final_metrics } => {
                let Some(writer) = open.remove(&key) else {
                    bump(&counters.events_without_episode);
                    continue;
                };
                match writer.finish(&final_metrics) {
                    Ok(path) => {
                        bump(&counters.episodes_finished);
                        tracing::debug!(path = %path.display(), "episode log written");
                    }
                    Err(err) => report(err),
                }
            }
        }
    }
    for (_, writer) in open.drain() {
        if let Err(err) = writer.finish(&serde_json::json!({"status": "incomplete"})) {
            report(err);
        }
    }
}

/// One channel of a log, with its message count.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Eq)]
pub struct ChannelSummary {
    pub id: u16,
    pub topic: String,
    pub message_encoding: String,
    pub schema_name: String,
    pub schema_encoding: String,
    pub messages: u64,
}

#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Eq)]
pub struct SchemaSummary {
    pub id: u16,
    pub name: String,
    pub encoding: String,
    pub data_bytes: usize,
}

/// What [`summarize`] found in a file.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Eq)]
pub struct McapSummary {
    /// The file has its summary section and footer (it was closed properly).
    pub complete: bool,
    pub channels: Vec<ChannelSummary>,
    pub schemas: Vec<SchemaSummary>,
    pub messages: u64,
    pub chunks: u64,
    pub start_time_ns: u64,
    pub end_time_ns: u64,
    /// Metadata records by name.
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// For a torn file: why linear reading stopped (after the last full chunk).
    pub stopped_at: Option<String>,
}

impl std::fmt::Display for McapSummary {
    /// The `askact replay --info` view: state, then channels with schemas and counts.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let state = if self.complete {
            "complete (summary and index present)".to_string()
        } else {
            format!(
                "torn, read up to the last whole chunk ({})",
                self.stopped_at.as_deref().unwrap_or("unknown end")
            )
        };
        writeln!(f, "file:     {state}")?;
        writeln!(
            f,
            "messages: {} in {} chunks, log time {:.3} s .. {:.3} s",
            self.messages,
            self.chunks,
            self.start_time_ns as f64 / 1e9,
            self.end_time_ns as f64 / 1e9
        )?;
        writeln!(
            f,
            "{:>4}  {:<16} {:>8}  {:<10} schema",
            "id", "topic", "messages", "encoding"
        )?;
        for c in &self.channels {
            writeln!(
                f,
                "{:>4}  {:<16} {:>8}  {:<10} {} ({})",
                c.id, c.topic, c.messages, c.message_encoding, c.schema_name, c.schema_encoding
            )?;
        }
        for (name, fields) in &self.metadata {
            let keys: Vec<&str> = fields.keys().map(String::as_str).collect();
            writeln!(f, "metadata {name}: {}", keys.join(", "))?;
        }
        Ok(())
    }
}

#[derive(Debug, thiserror::Error)]
pub enum SummarizeError {
    #[error("cannot read {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path} is not an MCAP file: {source}")]
    NotMcap {
        path: PathBuf,
        source: mcap::McapError,
    },
}

/// Channels, schemas and message counts of a log. Uses the summary section when the file
/// has one; otherwise reads linearly up to the last complete chunk (a crashed writer).
pub fn summarize(path: &Path) -> Result<McapSummary, SummarizeError> {
    let buf = std::fs::read(path).map_err(|source| SummarizeError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    if !buf.starts_with(mcap::MAGIC) {
        return Err(SummarizeError::NotMcap {
            path: path.to_path_buf(),
            source: mcap::McapError::BadMagic,
        });
    }
    if let Ok(Some(summary)) = mcap::Summary::read(&buf) {
        if let Some(stats) = &summary.stats {
            let mut metadata = BTreeMap::new();
            for index in &summary.metadata_indexes {
                if let Ok(record) = mcap::read::metadata(&buf, index) {
                    metadata.insert(record.name, record.metadata);
                }
            }
            let mut channels: Vec<ChannelSummary> = summary
                .channels
                .values()
                .map(|c| ChannelSummary {
                    id: c.id,
                    topic: c.topic.clone(),
                    message_encoding: c.message_encoding.clone(),
                    schema_name: c
                        .schema
                        .as_ref()
                        .map(|s| s.name.clone())
                        .unwrap_or_default(),
                    schema_encoding: c
                        .schema
                        .as_ref()
                        .map(|s| s.encoding.clone())
                        .unwrap_or_default(),
                    messages: stats
                        .channel_message_counts
                        .get(&c.id)
                        .copied()
                        .unwrap_or(0),
                })
                .collect();
            channels.sort_by_key(|c| c.id);
            let mut schemas: Vec<SchemaSummary> = summary
                .schemas
                .values()
                .map(|s| SchemaSummary {
                    id: s.id,
                    name: s.name.clone(),
                    encoding: s.encoding.clone(),
                    data_bytes: s.data.len(),
                })
                .collect();
            schemas.sort_by_key(|s| s.id);
            return Ok(McapSummary {
                complete: true,
                channels,
                schemas,
                messages: stats.message_count,
                chunks: u64::from(stats.chunk_count),
                start_time_ns: stats.message_start_time,
                end_time_ns: stats.message_end_time,
                metadata,
                stopped_at: None,
            });
        }
    }
    Ok(summarize_linear(&buf))
}

#[derive(Default)]
struct LinearTally {
    schemas: BTreeMap<u16, SchemaSummary>,
    channels: BTreeMap<u16, ChannelSummary>,
    schema_of: BTreeMap<u16, u16>,
    metadata: BTreeMap<String, BTreeMap<String, String>>,
    messages: u64,
    chunks: u64,
    start: Option<u64>,
    end: u64,
    data_end: bool,
}

impl LinearTally {
    fn add(&mut self, record: mcap::records::Record<'_>) -> Result<(), mcap::McapError> {
        use mcap::records::Record;
        match record {
            Record::Schema { header, data } => {
                self.schemas.insert(
                    header.id,
                    SchemaSummary {
                        id: header.id,
                        name: header.name,
                        encoding: header.encoding,
                        data_bytes: data.len(),
                    },
                );
            }
            Record::Channel(c) => {
                self.schema_of.insert(c.id, c.schema_id);
                self.channels.entry(c.id).or_insert(ChannelSummary {
                    id: c.id,
                    topic: c.topic,
                    message_encoding: c.message_encoding,
                    schema_name: String::new(),
                    schema_encoding: String::new(),
                    messages: 0,
                });
            }
            Record::Message { header, .. } => {
                self.messages += 1;
                self.start = Some(
                    self.start
                        .map_or(header.log_time, |s| s.min(header.log_time)),
                );
                self.end = self.end.max(header.log_time);
                if let Some(c) = self.channels.get_mut(&header.channel_id) {
                    c.messages += 1;
                }
            }
            Record::Chunk { header, data } => {
                // Tally the chunk only when all of it decodes.
                let mut inner = LinearTally {
                    schemas: std::mem::take(&mut self.schemas),
                    channels: std::mem::take(&mut self.channels),
                    schema_of: std::mem::take(&mut self.schema_of),
                    ..LinearTally::default()
                };
                let result = mcap::read::ChunkReader::new(header, &data)
                    .and_then(|mut records| records.try_for_each(|r| r.and_then(|r| inner.add(r))));
                self.schemas = inner.schemas;
                self.channels = inner.channels;
                self.schema_of = inner.schema_of;
                result?;
                self.chunks += 1;
                self.messages += inner.messages;
                if let Some(s) = inner.start {
                    self.start = Some(self.start.map_or(s, |t| t.min(s)));
                }
                self.end = self.end.max(inner.end);
            }
            Record::Metadata(m) => {
                self.metadata.insert(m.name, m.metadata);
            }
            Record::DataEnd(_) => self.data_end = true,
            _ => {}
        }
        Ok(())
    }
}

fn summarize_linear(buf: &[u8]) -> McapSummary {
    let mut tally = LinearTally::default();
    let mut stopped_at = None;
    match mcap::read::LinearReader::new_with_options(
        buf,
        mcap::read::Options::IgnoreEndMagic.into(),
    ) {
        Ok(reader) => {
            for record in reader {
                if let Err(err) = record.and_then(|r| tally.add(r)) {
                    stopped_at = Some(err.to_string());
                    break;
                }
                if tally.data_end {
                    break;
                }
            }
        }
        Err(err) => stopped_at = Some(err.to_string()),
    }
    if stopped_at.is_none() && !tally.data_end {
        stopped_at = Some("the file ends before its data-end record".to_string());
    }
    for (id, channel) in tally.channels.iter_mut() {
        if let Some(schema) = tally.schema_of.get(id).and_then(|s| tally.schemas.get(s)) {
            channel.schema_name = schema.name.clone();
            channel.schema_encoding = schema.encoding.clone();
        }
    }
    McapSummary {
        complete: false,
        channels: tally.channels.into_values().collect(),
        schemas: tally.schemas.into_values().collect(),
        messages: tally.messages,
        chunks: tally.chunks,
        start_time_ns: tally.start.unwrap_or(0),
        end_time_ns: tally.end,
        metadata: tally.metadata,
        stopped_at,
    }
}

#[cfg(test)]
mod tests;
