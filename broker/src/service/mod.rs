//! The `askact broker` role: serves the iceoryx2 judge request–response service to the
//! actors, answering each request exactly once through the configured judge, and
//! subscribes to the obs and action services to write MCAP episode logs.
//!
//! Threads: the service loop owns every iceoryx2 port (they are single-threaded); judging
//! runs on a tokio runtime; a small wake thread turns finished verdicts into an event on
//! the broker's inbox so the loop sleeps in its WaitSet instead of polling. Logging costs
//! the loop one frame copy: samples are released at once and the MCAP thread compresses.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use serde::{Deserialize, Serialize};
use shm_schema::judge::{judge_flags, JudgeActiveRequest};
use shm_schema::services::{inbox_event, InboxNotifier, InboxService};
use shm_schema::{
    announce_kind, obs_flags, ActionService, ActionSubscriber, JudgeRequestHeader,
    JudgeResponseHeader, Transport, TransportConfig,
};
use sim::{JudgeContext, Verdict};

use crate::judge::{
    build_judge, JudgeBackend, JudgeBuildError, JudgeConfig, JudgeMode, JudgeOutcome, JudgeStats,
    VerdictSource,
};
mod judge;
mod log_tap;

use crate::mcap_log::{
    EpisodeLogger, EpisodeMeta, JudgeRecord, LogEvent, LoggerStartError, LoggerStats,
    McapLogConfig, StepRecord,
};

#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct BrokerConfig {
    #[serde(skip_serializing_if = "TransportConfig::is_default")]
    pub transport: TransportConfig,
    pub judge: JudgeConfig,
    pub mcap: McapLogConfig,
    /// An evaluation run: every episode counts as eval for `mcap.all_eval`.
    pub eval: bool,
    /// Hash of the resolved run config, stored in every episode log.
    pub config_hash: String,
    /// Tokio worker threads for judging (HTTP clients are cheap; one is enough here).
    pub worker_threads: usize,
    /// Log the judge counters this often; 0 = only at exit.
    pub stats_interval_s: u64,
    /// Write [`BrokerSummary`] as JSON here, periodically and at exit.
    pub stats_path: Option<PathBuf>,
    /// How long to wait for in-flight verdicts at shutdown before answering the rest
    /// with a fallback.
    pub shutdown_grace_ms: u64,
    /// A request unanswered this long is answered with a fallback (a hung backend must not
    /// hang an env); 0 = derived from the judge's timeouts.
    pub request_deadline_ms: u64,
    /// The loop wakes at least this often (deadlines, stats), not a busy poll.
    pub tick_ms: u64,
    /// The actors' world config: episode logs regenerate each episode's spec from it
    /// (`askact train` copies the run's `[sim]` section here). Left out of written
    /// configs while it is the default.
    #[serde(skip_serializing_if = "is_default_sim")]
    pub sim: sim::SimConfig,
}

fn is_default_sim(cfg: &sim::SimConfig) -> bool {
    *cfg == sim::SimConfig::default()
}

impl Default for BrokerConfig {
    fn default() -> Self {
        BrokerConfig {
            transport: TransportConfig::default(),
            judge: JudgeConfig::default(),
            mcap: McapLogConfig::default(),
            eval: false,
            config_hash: String::new(),
            worker_threads: 1,
            stats_interval_s: 30,
            stats_path: None,
            shutdown_grace_ms: 5_000,
            request_deadline_ms: 0,
            tick_ms: 250,
            sim: sim::SimConfig::default(),
        }
    }
}

/// What the broker did, written to `stats_path` and returned by [`run`].
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Eq, Default)]
pub struct BrokerSummary {
    pub requests_received: u64,
    pub responses_sent: u64,
    /// Requests whose header or context JSON was unreadable (answered with a fallback).
    pub bad_requests: u64,
    /// Requests answered with a fallback because the judge missed the deadline.
    pub deadline_fallbacks: u64,
    /// Requests answered with a fallback at shutdown.
    pub shutdown_fallbacks: u64,
    /// Responses that could not be sent (the actor went away).
    pub response_errors: u64,
    /// Verdicts that arrived after their request had been answered by a fallback.
    pub late_verdicts: u64,
    pub judge: JudgeStats,
    pub logger: Option<LoggerStats>,
    pub obs_received: u64,
    pub actions_received: u64,
}

#[derive(Debug, thiserror::Error)]
pub enum BrokerError {
    #[error("broker transport: {0}")]
    Transport(#[from] shm_schema::TransportError),
    #[error("broker service: {0}")]
    Service(#[from] shm_schema::OpenServiceError),
    #[error("broker port: {0}")]
    Port(#[from] shm_schema::PortError),
    #[error("broker: {what}: {reason}")]
    Io { what: &'static str, reason: String },
    #[error("broker judge: {0}")]
    Judge(#[from] JudgeBuildError),
    #[error("broker MCAP logger: {0}")]
    Logger(#[from] LoggerStartError),
    #[error("broker settings: {0}")]
    Settings(String),
}

fn io(what: &'static str, reason: impl std::fmt::Debug) -> BrokerError {
    BrokerError::Io {
        what,
        reason: format!("{reason:?}"),
    }
}

struct Pending {
    request: JudgeActiveRequest,
    header: JudgeRequestHeader,
    received: Instant,
}

struct Completion {
    token: u64,
    outcome: JudgeOutcome,
}

/// Per-env state of the logging subscriber.
#[derive(Default)]
struct EnvLog {
    actor_instance: u64,
    episode_id: u64,
    logging: bool,
    /// The episode's K, from its first observation.
    k: u32,
    steps: u64,
    return_sum: f64,
    questions: u32,
    useful_questions: u32,
    judge_fallbacks: u32,
    /// (actor instance, seq) of the last obs seen, to drop a resent copy.
    last_seen: Option<(u64, u64)>,
}

struct ActorPorts {
    _service: ActionService,
    actions: ActionSubscriber,
}

struct Notifiers {
    by_actor: HashMap<u32, (InboxService, InboxNotifier)>,
}

impl Notifiers {
    fn notify(&mut self, transport: &Transport, actor_id: u32) {
        let ports = match self.by_actor.entry(actor_id) {
            std::collections::hash_map::Entry::Occupied(entry) => entry.into_mut(),
            std::collections::hash_map::Entry::Vacant(entry) => {
                let name = transport.names().actor_inbox(actor_id);
                let opened = transport
                    .inbox_service(&name)
                    .map_err(|e| e.to_string())
                    .and_then(|service| {
                        transport
                            .inbox_notifier(&service, &name)
                            .map(|n| (service, n))
                            .map_err(|e| e.to_string())
                    });
                match opened {
                    Ok(ports) => entry.insert(ports),
                    Err(err) => {
                        tracing::warn!(actor_id, %err, "cannot notify the actor's inbox");
                        return;
                    }
                }
            }
        };
        let _ = ports
            .1
            .notify_with_custom_event_id(EventId::new(inbox_event::JUDGE_RESPONSE));
    }
}

/// The fixed verdict of a request the broker could not judge.
fn unjudged(reason: &str) -> Verdict {
    Verdict {
        answer: format!("Sorry, I can't answer that ({reason})."),
        useful: false,
    }
}

/// Actions remembered per env until their obs arrives (a few steps of slack).
const ACTIONS_KEPT_PER_ENV: usize = 16;

fn fallback_record(verdict: Verdict, latency_us: u64) -> JudgeRecord {
    JudgeRecord {
        verdict,
        source: VerdictSource::Fallback,
        fallback: true,
        latency_us,
        round_trip_us: 0,
    }
}

/// Runs the broker until SIGTERM/SIGINT.
pub fn run(cfg: BrokerConfig) -> Result<BrokerSummary, BrokerError> {
    if cfg.worker_threads == 0 {
        return Err(BrokerError::Settings(
            "worker_threads must be at least 1".into(),
        ));
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(cfg.worker_threads)
        .thread_name("broker-judge")
        .enable_all()
        .build()
        .map_err(|e| io("starting the judge runtime", e))?;
    let judge = runtime.block_on(build_judge(&cfg.judge))?;
    tracing::info!(mode = ?cfg.judge.mode, "broker judge ready");
    let transport = Transport::new(&cfg.transport, "broker")?;
    let result = serve(&cfg, &transport, &runtime, &judge);
    // Dropping the runtime drops any judge task still holding a wake sender, which ends
    // the wake thread.
    runtime.shutdown_timeout(Duration::from_millis(500));
    let result = result.map(|(summary, wake_thread)| {
        if wake_thread.join().is_err() {
            tracing::warn!("the broker wake thread panicked");
        }
        summary
    });
    if let Err(err) = transport.close() {
        tracing::warn!(%err, "sweeping iceoryx2 resources at exit failed");
    }
    result
}

fn deadline(cfg: &BrokerConfig) -> Duration {
    if cfg.request_deadline_ms > 0 {
        return Duration::from_millis(cfg.request_deadline_ms);
    }
    match cfg.judge.mode {
        JudgeMode::Oracle => Duration::from_secs(10),
        JudgeMode::OpenAi | JudgeMode::Both => {
            let o = &cfg.judge.openai;
            let per_attempt = o.request_timeout_ms + o.backoff_max_ms;
            Duration::from_millis(per_attempt * u64::from(o.max_attempts) + 5_000)
        }
    }
}

fn write_stats(path: &Option<PathBuf>, summary: &BrokerSummary) {
    let Some(path) = path else { return };
    let text = serde_json::to_string_pretty(summary).unwrap_or_default();
    let tmp = path.with_extension("tmp");
    // Write-then-rename so a reader never sees half a file.
    if let Err(err) = std::fs::write(&tmp, text).and_then(|()| std::fs::rename(&tmp, path)) {
        tracing::warn!(path = %path.display(), %err, "cannot write broker stats");
    }
}

struct Loop<'a> {
    cfg: &'a BrokerConfig,
    transport: &'a Transport,
    runtime: &'a tokio::runtime::Runtime,
    judge: &'a Arc<dyn JudgeBackend>,
    pending: HashMap<u64, Pending>,
    next_token: u64,
    done_tx: mpsc::Sender<Completion>,
    done_rx: mpsc::Receiver<Completion>,
    wake_tx: mpsc::Sender<()>,
    notifiers: Notifiers,
    summary: BrokerSummary,
    logger: Option<EpisodeLogger>,
    envs: HashMap<(u32, u32), EnvLog>,
    /// Recent action texts per env, by the `seq` of the obs they answer.
    actions: HashMap<(u32, u32), std::collections::BTreeMap<u64, String>>,
    /// Verdicts sent to each logged env, oldest first, until the obs that carries the
    /// answer arrives: the next question's verdict can come before that obs is read.
    last_judge: HashMap<(u32, u32), std::collections::VecDeque<JudgeRecord>>,
    actor_ports: HashMap<u32, ActorPorts>,
    bad_request_logs: u32,
}

fn serve(
    cfg: &BrokerConfig,
    transport: &Transport,
    runtime: &tokio::runtime::Runtime,
    judge: &Arc<dyn JudgeBackend>,
) -> Result<(BrokerSummary, std::thread::JoinHandle<()>), BrokerError> {
    let names = transport.names().clone();
    let judge_service = transport.judge_service()?;
    let server = transport.judge_server(&judge_service)?;
    let inbox_name = names.broker_inbox();
    let inbox = transport.inbox_service(&inbox_name)?;
    let listener = transport.inbox_listener(&inbox, &inbox_name)?;
    let logging = cfg.mcap.enabled;
    let obs_service = if logging {
        Some(transport.obs_service()?)
    } else {
        None
    };
    let obs = match &obs_service {
        Some(service) => Some(transport.obs_subscriber(service)?),
        None => None,
    };
    let announce_service = if logging {
        Some(transport.announce_service()?)
    } else {
        None
    };
    let announces = match &announce_service {
        Some(service) => Some(transport.announce_subscriber(service)?),
        None => None,
    };
    let logger = if logging {
        Some(EpisodeLogger::spawn(cfg.mcap.clone(), cfg.sim.clone())?)
    } else {
        None
    };
    let (wake_tx, wake_rx) = mpsc::channel::<()>();
    let wake_thread = spawn_wake_thread(&cfg.transport, wake_rx)?;
    let (done_tx, done_rx) = mpsc::channel();
    let mut state = Loop {
        cfg,
        transport,
        runtime,
        judge,
        pending: HashMap::new(),
        next_token: 0,
        done_tx,
        done_rx,
        wake_tx,
        notifiers: Notifiers {
            by_actor: HashMap::new(),
        },
        summary: BrokerSummary::default(),
        logger,
        envs: HashMap::new(),
        actions: HashMap::new(),
        last_judge: HashMap::new(),
        actor_ports: HashMap::new(),
        bad_request_logs: 0,
    };
    let waitset = WaitSetBuilder::new()
        .create::<shm_schema::Ipc>()
        .map_err(|e| io("creating the waitset", e))?;
    let _guard = waitset
        .attach_notification(&listener)
        .map_err(|e| io("attaching the inbox", e))?;
    let tick = Duration::from_millis(cfg.tick_ms.max(1));
    let request_deadline = deadline(cfg);
    let mut last_stats = Instant::now();
    tracing::info!(
        judge = %names.judge(),
        logging,
        mcap_dir = %cfg.mcap.dir.display(),
        "broker serving"
    );
    write_stats(&cfg.stats_path, &state.summary);
    let mut stopping = false;
    loop {
        while let Some(request) = server
            .receive()
            .map_err(|e| io("receiving judge requests", e))?
        {
            state.accept(request);
        }
        state.answer_finished();
        if let Some(announces) = &announces {
            while let Some(sample) = announces
                .receive()
                .map_err(|e| io("receiving announces", e))?
            {
                let announce = *sample.payload();
                drop(sample);
                state.on_announce(announce.actor_id, announce.kind);
            }
        }
        // Actions before obs: an obs's step record needs the action that led to it.
        state.drain_actions()?;
        if let Some(obs) = &obs {
            while let Some(sample) = obs.receive().map_err(|e| io("receiving obs", e))? {
                state.summary.obs_received += 1;
                let header = *sample.user_header();
                // The one copy logging costs the loop, only for logged episodes; the
                // sample goes back to the actor right after.
                let frame = state
                    .wants_frame(&header)
                    .then(|| sample.payload().to_vec());
                drop(sample);
                // The action that led to this obs reached our action queue before the actor
                // saw it; it may have come in after the drain above.
                if state.is_logging(&header) && !state.knows_action_for(&header) {
                    state.drain_actions()?;
                }
                state.on_obs(&header, frame);
            }
        }
        state.expire(request_deadline);
        if cfg.stats_interval_s > 0
            && last_stats.elapsed() >= Duration::from_secs(cfg.stats_interval_s)
        {
            last_stats = Instant::now();
            state.refresh_stats();
            tracing::info!(stats = ?state.summary.judge, in_flight = state.pending.len(), "broker stats");
            write_stats(&cfg.stats_path, &state.summary);
        }
        if stopping {
            break;
        }
        let result = waitset
            .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, tick)
            .map_err(|e| io("waiting", e))?;
        let _ = listener.try_wait(|_| {});
        if transport.stop_requested(result) {
            // One more pass: requests and frames that arrived before the signal are served.
            tracing::info!(
                in_flight = state.pending.len(),
                wait = ?result,
                "broker stopping: SIGINT or SIGTERM"
            );
            stopping = true;
        }
    }
    state.drain_at_shutdown(Duration::from_millis(cfg.shutdown_grace_ms));
    let logger = state.logger.take();
    state.refresh_stats();
    state.summary.logger = logger.map(EpisodeLogger::close);
    let summary = state.summary.clone();
    drop(state);
    write_stats(&cfg.stats_path, &summary);
    tracing::info!(?summary, "broker stopped");
    Ok((summary, wake_thread))
}

/// Notifies the broker's own inbox when verdicts are ready (iceoryx2 ports are
/// single-threaded, so this thread has its own node).
fn spawn_wake_thread(
    settings: &TransportConfig,
    wake_rx: mpsc::Receiver<()>,
) -> Result<std::thread::JoinHandle<()>, BrokerError> {
    let settings = settings.clone();
    let (ready_tx, ready_rx) = mpsc::channel();
    let thread = std::thread::Builder::new()
        .name("broker-wake".to_string())
        .spawn(move || {
            let ports = Transport::new(&settings, "broker-wake")
                .map_err(|e| e.to_string())
                .and_then(|transport| {
                    let name = transport.names().broker_inbox();
                    let service = transport.inbox_service(&name).map_err(|e| e.to_string())?;
                    let notifier = transport
                        .inbox_notifier(&service, &name)
                        .map_err(|e| e.to_string())?;
                    Ok((transport, service, notifier))
                });
            let (_transport, _service, notifier) = match ports {
                Ok(ports) => {
                    let _ = ready_tx.send(Ok(()));
                    ports
                }
                Err(err) => {
                    let _ = ready_tx.send(Err(err));
                    return;
                }
            };
            while wake_rx.recv().is_ok() {
                // Coalesce: one event wakes the loop for every verdict ready by now.
                while wake_rx.try_recv().is_ok() {}
                let _ =
                    notifier.notify_with_custom_event_id(EventId::new(inbox_event::JUDGE_RESPONSE));
            }
        })
        .map_err(|e| io("starting the wake thread", e))?;
    match ready_rx.recv() {
        Ok(Ok(())) => Ok(thread),
        Ok(Err(reason)) => Err(BrokerError::Io {
            what: "opening the wake notifier",
            reason,
        }),
        Err(_) => Err(io("opening the wake notifier", "the thread ended")),
    }
}
