//! The logging thread: episode events in, one file per episode out, with the episode
//! spec resolved from its pool.

use std::collections::{HashMap, HashSet};
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{mpsc, Arc};

use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::schema::*;
use super::writer::*;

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

impl LogEvent {
    fn key(&self) -> EpisodeKey {
        match self {
            LogEvent::Begin { meta, .. } => (meta.actor_id, meta.env_id, meta.episode_id),
            LogEvent::Frame { key, .. }
            | LogEvent::Step { key, .. }
            | LogEvent::End { key, .. } => *key,
        }
    }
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
    /// Episodes whose log failed (a full disk, an I/O error): each is reported once,
    /// closed as far as it got, and its later events are skipped.
    pub episodes_abandoned: AtomicU64,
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
    #[serde(default)]
    pub episodes_abandoned: u64,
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
            episodes_abandoned: get(&self.episodes_abandoned),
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
        let Some(split) = sim::split_of_code(split_code) else {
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
        let ours = sim::spec_hash(spec);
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

/// Whether `event` belongs to an episode whose log was abandoned (its End forgets it).
fn skip_abandoned(
    event: &LogEvent,
    abandoned: &mut HashSet<EpisodeKey>,
    counters: &LoggerCounters,
) -> bool {
    let key = event.key();
    if matches!(event, LogEvent::Begin { .. }) || !abandoned.contains(&key) {
        return false;
    }
    match event {
        LogEvent::Frame { rgb, .. } => {
            counters
                .queued_frame_bytes
                .fetch_sub(rgb.len(), Ordering::Relaxed);
        }
        LogEvent::End { .. } => {
            abandoned.remove(&key);
        }
        _ => {}
    }
    true
}

fn writer_loop(
    cfg: &McapLogConfig,
    mut specs: SpecSource,
    rx: &mpsc::Receiver<LogEvent>,
    counters: &LoggerCounters,
) {
    let mut open: HashMap<EpisodeKey, EpisodeWriter> = HashMap::new();
    // Episodes whose log failed; their later events are expected, not orphans.
    let mut abandoned: HashSet<EpisodeKey> = HashSet::new();
    let bump = |c: &AtomicU64| {
        c.fetch_add(1, Ordering::Relaxed);
    };
    let report = |err: McapLogError| {
        bump(&counters.write_errors);
        tracing::warn!(%err, "MCAP episode log write failed");
    };
    // One failed write ends that episode's log: close it as far as it got (a torn file
    // reads up to its last whole chunk) rather than fail again on every frame.
    let abandon = |writer: Option<EpisodeWriter>, err: McapLogError| {
        report(err);
        bump(&counters.episodes_abandoned);
        if let Some(writer) = writer {
            let _ = writer.finish(&serde_json::json!({"status": "abandoned"}));
        }
    };
    while let Ok(event) = rx.recv() {
        let key = event.key();
        if skip_abandoned(&event, &mut abandoned, counters) {
            continue;
        }
        match event {
            LogEvent::Begin {
                mut meta,
                split,
                spec_hash,
            } => {
                specs.fill(&mut meta, split, spec_hash);
                abandoned.remove(&key);
                if let Some(previous) = open.remove(&key) {
                    let _ = previous.finish(&serde_json::json!({"status": "replaced"}));
                }
                let path = unused_path(&cfg.dir, &episode_file_name(&meta));
                match EpisodeWriter::create(&path, cfg, &meta) {
                    Ok(writer) => {
                        bump(&counters.episodes_started);
                        open.insert(key, writer);
                    }
                    Err(err) => {
                        abandoned.insert(key);
                        abandon(None, err);
                    }
                }
            }
            LogEvent::Frame {
                step,
                width,
                height,
                rgb,
                ..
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
                    Err(err) => {
                        abandoned.insert(key);
                        abandon(open.remove(&key), err);
                    }
                }
            }
            LogEvent::Step { mut record, .. } => {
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
                    Err(err) => {
                        abandoned.insert(key);
                        abandon(open.remove(&key), err);
                    }
                }
            }
            LogEvent::End { final_metrics, .. } => {
                let Some(writer) = open.remove(&key) else {
                    bump(&counters.events_without_episode);
                    continue;
                };
                match writer.finish(&final_metrics) {
                    Ok(path) => {
                        bump(&counters.episodes_finished);
                        tracing::debug!(path = %path.display(), "episode log written");
                    }
                    Err(err) => abandon(None, err),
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
