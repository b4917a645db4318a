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
use iceoryx2::waitset::WaitSetRunResult;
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
use crate::mcap_log::{
    EpisodeLogger, EpisodeMeta, JudgeRecord, LogEvent, LoggerStartError, LoggerStats,
    McapLogConfig, StepRecord,
};

#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct BrokerConfig {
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
        if matches!(
            result,
            WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt
        ) {
            // One more pass: requests and frames that arrived before the signal are served.
            tracing::info!(in_flight = state.pending.len(), "broker stopping");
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

impl Loop<'_> {
    fn refresh_stats(&mut self) {
        self.summary.judge = self.judge.stats();
        if let Some(logger) = &self.logger {
            self.summary.logger = Some(logger.stats());
        }
    }

    fn accept(&mut self, request: JudgeActiveRequest) {
        self.summary.requests_received += 1;
        let parsed = match shm_schema::decode_judge_request(&request) {
            Ok((header, json)) => {
                let header = *header;
                match serde_json::from_slice::<JudgeContext>(json) {
                    Ok(ctx) => Ok((header, ctx)),
                    Err(err) => Err((Some(header), format!("context JSON: {err}"))),
                }
            }
            Err(err) => Err((None, err.to_string())),
        };
        match parsed {
            Ok((header, ctx)) => {
                let token = self.next_token;
                self.next_token += 1;
                self.pending.insert(
                    token,
                    Pending {
                        request,
                        header,
                        received: Instant::now(),
                    },
                );
                let judge = Arc::clone(self.judge);
                let (done_tx, wake_tx) = (self.done_tx.clone(), self.wake_tx.clone());
                self.runtime.spawn(async move {
                    let outcome = judge.judge(&ctx).await;
                    let _ = done_tx.send(Completion { token, outcome });
                    let _ = wake_tx.send(());
                });
            }
            Err((header, reason)) => {
                self.summary.bad_requests += 1;
                if self.bad_request_logs < 10 {
                    self.bad_request_logs += 1;
                    tracing::warn!(%reason, "unreadable judge request; answered with a fallback");
                }
                let header = header.unwrap_or_else(|| *request.user_header());
                let response = JudgeResponseHeader {
                    flags: judge_flags::FALLBACK,
                    ..JudgeResponseHeader::answering(&header)
                };
                let verdict = unjudged("unreadable request");
                self.respond(&request, response, &verdict);
                self.notifiers.notify(self.transport, header.actor_id);
                self.record_judge(&header, fallback_record(verdict, 0));
            }
        }
    }

    fn respond(
        &mut self,
        request: &JudgeActiveRequest,
        header: JudgeResponseHeader,
        verdict: &Verdict,
    ) {
        let json = serde_json::to_vec(verdict).unwrap_or_default();
        match shm_schema::encode_judge_response(request, header, &json) {
            Ok(()) => self.summary.responses_sent += 1,
            Err(err) => {
                self.summary.response_errors += 1;
                tracing::warn!(actor_id = header.actor_id, env_id = header.env_id, %err, "cannot send a verdict");
            }
        }
    }

    fn answer_finished(&mut self) {
        while let Ok(Completion { token, outcome }) = self.done_rx.try_recv() {
            let Some(pending) = self.pending.remove(&token) else {
                self.summary.late_verdicts += 1;
                continue;
            };
            let mut response = JudgeResponseHeader::answering(&pending.header);
            if outcome.is_fallback() {
                response.flags |= judge_flags::FALLBACK;
            }
            response.latency_us = pending.received.elapsed().as_micros() as u64;
            self.respond(&pending.request, response, &outcome.verdict);
            drop(pending.request);
            self.notifiers
                .notify(self.transport, pending.header.actor_id);
            let record = JudgeRecord {
                verdict: outcome.verdict,
                source: outcome.source,
                fallback: outcome.source == VerdictSource::Fallback,
                latency_us: response.latency_us,
                round_trip_us: 0,
            };
            self.record_judge(&pending.header, record);
        }
    }

    fn record_judge(&mut self, header: &JudgeRequestHeader, record: JudgeRecord) {
        let key = (header.actor_id, header.env_id);
        if self
            .envs
            .get(&key)
            .is_some_and(|e| e.logging && e.episode_id == header.episode_id)
        {
            self.last_judge.entry(key).or_default().push_back(record);
        }
    }

    /// Answers requests the judge has not finished in time with a fallback.
    fn expire(&mut self, deadline: Duration) {
        let late: Vec<u64> = self
            .pending
            .iter()
            .filter(|(_, p)| p.received.elapsed() > deadline)
            .map(|(t, _)| *t)
            .collect();
        for token in late {
            if let Some(pending) = self.pending.remove(&token) {
                self.summary.deadline_fallbacks += 1;
                tracing::warn!(
                    actor_id = pending.header.actor_id,
                    env_id = pending.header.env_id,
                    deadline_ms = deadline.as_millis() as u64,
                    "judge missed the deadline; answered with a fallback"
                );
                self.answer_with_fallback(pending, "the judge timed out");
            }
        }
    }

    fn answer_with_fallback(&mut self, pending: Pending, reason: &str) {
        let response = JudgeResponseHeader {
            flags: judge_flags::FALLBACK,
            latency_us: pending.received.elapsed().as_micros() as u64,
            ..JudgeResponseHeader::answering(&pending.header)
        };
        let verdict = unjudged(reason);
        self.respond(&pending.request, response, &verdict);
        self.notifiers
            .notify(self.transport, pending.header.actor_id);
        self.record_judge(
            &pending.header,
            fallback_record(verdict, response.latency_us),
        );
    }

    fn drain_at_shutdown(&mut self, grace: Duration) {
        let until = Instant::now() + grace;
        while !self.pending.is_empty() {
            let left = until.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            match self.done_rx.recv_timeout(left) {
                Ok(completion) => {
                    // Put it back through the normal path.
                    let _ = self.done_tx.send(completion);
                    self.answer_finished();
                }
                Err(_) => break,
            }
        }
        let rest: Vec<u64> = self.pending.keys().copied().collect();
        for token in rest {
            if let Some(pending) = self.pending.remove(&token) {
                self.summary.shutdown_fallbacks += 1;
                self.answer_with_fallback(pending, "the broker is stopping");
            }
        }
    }

    fn on_announce(&mut self, actor_id: u32, kind: u32) {
        match kind {
            announce_kind::JOIN if !self.actor_ports.contains_key(&actor_id) => {
                let opened = self
                    .transport
                    .action_service(actor_id)
                    .map_err(|e| e.to_string())
                    .and_then(|service| {
                        self.transport
                            .action_subscriber(&service, actor_id)
                            .map(|actions| ActorPorts {
                                _service: service,
                                actions,
                            })
                            .map_err(|e| e.to_string())
                    });
                match opened {
                    Ok(ports) => {
                        tracing::debug!(actor_id, "broker follows the actor's actions");
                        self.actor_ports.insert(actor_id, ports);
                    }
                    Err(err) => {
                        tracing::warn!(actor_id, %err, "cannot subscribe to the actor's actions; its logs lack actions")
                    }
                }
            }
            announce_kind::LEAVE => {
                // Drain what is left, then let go of the port.
                if let Some(ports) = self.actor_ports.remove(&actor_id) {
                    while let Ok(Some(sample)) = ports.actions.receive() {
                        let msg = *sample.payload();
                        drop(sample);
                        self.on_action(&msg);
                    }
                }
            }
            _ => {}
        }
    }

    fn drain_actions(&mut self) -> Result<(), BrokerError> {
        let mut received = Vec::new();
        for ports in self.actor_ports.values() {
            while let Some(sample) = ports
                .actions
                .receive()
                .map_err(|e| io("receiving actions", e))?
            {
                received.push(*sample.payload());
            }
        }
        for msg in &received {
            self.on_action(msg);
        }
        Ok(())
    }

    fn on_action(&mut self, msg: &shm_schema::ActionMsg) {
        self.summary.actions_received += 1;
        if self.logger.is_none() {
            return;
        }
        // Kept for every env: an action can arrive before the obs that starts its episode's
        // log is read (both land in one pass), and it is matched by seq, not by order.
        let recent = self.actions.entry((msg.actor_id, msg.env_id)).or_default();
        recent.insert(msg.obs_seq, msg.action().unwrap_or("").to_string());
        while recent.len() > ACTIONS_KEPT_PER_ENV {
            recent.pop_first();
        }
    }

    /// The text of the action that produced `header`'s obs, forgetting older ones.
    fn take_action(&mut self, header: &shm_schema::ObsHeader) -> Option<String> {
        let recent = self.actions.get_mut(&(header.actor_id, header.env_id))?;
        let answered = header.seq.checked_sub(1)?;
        let text = recent.remove(&answered);
        recent.retain(|&seq, _| seq > answered);
        text
    }

    fn is_logging(&self, header: &shm_schema::ObsHeader) -> bool {
        self.envs
            .get(&(header.actor_id, header.env_id))
            .is_some_and(|e| e.logging)
    }

    fn knows_action_for(&self, header: &shm_schema::ObsHeader) -> bool {
        self.actions
            .get(&(header.actor_id, header.env_id))
            .is_some_and(|recent| {
                header
                    .seq
                    .checked_sub(1)
                    .is_some_and(|answered| recent.contains_key(&answered))
            })
    }

    fn wants_frame(&self, header: &shm_schema::ObsHeader) -> bool {
        let Some(_) = &self.logger else { return false };
        if header.channels != 3
            || header.frame_bytes as u64 != u64::from(header.width) * u64::from(header.height) * 3
        {
            return false;
        }
        if header.has(obs_flags::EPISODE_START) {
            return self.cfg.mcap.selects(header.episode_id, self.cfg.eval);
        }
        self.envs
            .get(&(header.actor_id, header.env_id))
            .is_some_and(|e| {
                e.logging
                    && e.episode_id == header.episode_id
                    && e.actor_instance == header.actor_instance
            })
    }

    fn send(&self, event: LogEvent) {
        if let Some(logger) = &self.logger {
            logger.send(event);
        }
    }

    fn on_obs(&mut self, header: &shm_schema::ObsHeader, frame: Option<Vec<u8>>) {
        if self.logger.is_none() {
            return;
        }
        let key = (header.actor_id, header.env_id);
        let ended = header.has(obs_flags::DONE) || header.has(obs_flags::TRUNCATED);
        let starts = header.has(obs_flags::EPISODE_START);
        let env = self.envs.entry(key).or_default();
        // Actors resend their current obs when a learner joins late or restarts;
        // the broker has logged it already.
        let seen = env
            .last_seen
            .is_some_and(|(inst, seq)| inst == header.actor_instance && seq >= header.seq);
        if header.has(obs_flags::RESENT) && seen {
            return;
        }
        env.last_seen = Some((header.actor_instance, header.seq));
        if env.logging && env.actor_instance != header.actor_instance {
            // The actor restarted mid-episode: close what we had.
            env.logging = false;
            let episode = (key.0, key.1, env.episode_id);
            self.send(LogEvent::End {
                key: episode,
                final_metrics: serde_json::json!({"status": "actor restarted"}),
            });
        }
        let env = self.envs.entry(key).or_default();
        // This obs reports the step that led to it; it belongs to the open episode (when it
        // both ends one episode and starts the next, to the one that ended).
        if env.logging && starts && !ended {
            // Reset by the learner mid-episode: the old log ends here.
            env.logging = false;
            let episode = (key.0, key.1, env.episode_id);
            let final_metrics = serde_json::json!({"status": "reset", "steps": env.steps});
            self.send(LogEvent::End {
                key: episode,
                final_metrics,
            });
        }
        let env = self.envs.entry(key).or_default();
        if env.logging && (!starts || ended) {
            let asked = header.has(obs_flags::HAS_ANSWER);
            let answer = header.answer().unwrap_or("");
            let queue = self.last_judge.get_mut(&key).filter(|_| asked);
            let broker_judge = queue.and_then(|queue| {
                // Skip verdicts whose obs never came (they cannot be this answer's).
                while let Some(record) = queue.pop_front() {
                    if record.verdict.answer == answer {
                        return Some(record);
                    }
                }
                None
            });
            let judge = asked.then(|| {
                let round_trip_us = u64::from(header.judge_latency_us);
                match broker_judge {
                    Some(record) => JudgeRecord {
                        round_trip_us,
                        ..record
                    },
                    // The actor judged in-process (its exact oracle).
                    None => JudgeRecord {
                        verdict: Verdict {
                            answer: header.answer().unwrap_or("").to_string(),
                            useful: header.has(obs_flags::QUESTION_USEFUL),
                        },
                        source: if header.has(obs_flags::JUDGE_FALLBACK) {
                            VerdictSource::Fallback
                        } else {
                            VerdictSource::Oracle
                        },
                        fallback: header.has(obs_flags::JUDGE_FALLBACK),
                        latency_us: 0,
                        round_trip_us,
                    },
                }
            });
            // The obs carries the action it followed; the action stream is only a fallback
            // for actors that do not fill it (it can miss the first actions of a run).
            let streamed = self.take_action(header);
            let action = match header.action() {
                Ok(text) if header.action_len > 0 => text.to_string(),
                _ => streamed.unwrap_or_default(),
            };
            let env = self.envs.entry(key).or_default();
            env.steps += 1;
            env.return_sum += f64::from(header.reward);
            if let Some(j) = &judge {
                env.questions += 1;
                env.useful_questions += u32::from(j.verdict.useful);
                env.judge_fallbacks += u32::from(j.fallback);
            }
            let record = StepRecord {
                episode_id: env.episode_id,
                step: env.steps,
                action,
                valid: header.has(obs_flags::ACTION_VALID),
                answer: header
                    .has(obs_flags::HAS_ANSWER)
                    .then(|| header.answer().unwrap_or("").to_string()),
                reward: header.reward,
                terms: Some(sim::RewardTerms {
                    success: header.terms.success,
                    subgoal: header.terms.subgoal,
                    useful: header.terms.useful,
                    over_budget: header.terms.over_budget,
                    step: header.terms.step,
                }),
                judge,
                k: Some(env.k),
                done: ended,
                truncated: header.has(obs_flags::TRUNCATED),
                success: header.has(obs_flags::SUCCESS),
                text_truncated: header.has(obs_flags::TEXT_TRUNCATED),
            };
            let episode = (key.0, key.1, env.episode_id);
            let final_metrics = ended.then(|| {
                serde_json::json!({
                    "status": "done",
                    "success": header.has(obs_flags::SUCCESS),
                    "truncated": header.has(obs_flags::TRUNCATED),
                    "steps": env.steps,
                    "return": env.return_sum,
                    "k": env.k,
                    "questions": env.questions,
                    "useful_questions": env.useful_questions,
                    "judge_fallbacks": env.judge_fallbacks,
                })
            });
            if ended {
                env.logging = false;
            }
            self.send(LogEvent::Step {
                key: episode,
                record: Box::new(record),
            });
            if let Some(final_metrics) = final_metrics {
                self.send(LogEvent::End {
                    key: episode,
                    final_metrics,
                });
            }
        }
        if starts {
            let selected = frame.is_some();
            let env = self.envs.entry(key).or_default();
            *env = EnvLog {
                actor_instance: header.actor_instance,
                episode_id: header.episode_id,
                logging: selected,
                k: header.k,
                ..EnvLog::default()
            };
            self.last_judge.remove(&key);
            if selected {
                let split = actors::env_source::split_of_code(header.split)
                    .and_then(|s| serde_json::to_value(s).ok())
                    .and_then(|v| v.as_str().map(str::to_string))
                    .unwrap_or_default();
                let meta = EpisodeMeta {
                    run_id: self.transport.names().run_id().to_string(),
                    episode_id: header.episode_id,
                    actor_id: header.actor_id,
                    env_id: header.env_id,
                    seed: header.episode_seed,
                    split,
                    eval: self.cfg.eval,
                    pool_seed: header.pool_seed,
                    pool_size: header.pool_size,
                    pool_index: header.pool_index,
                    spec_hash: format!("{:016x}", header.spec_hash),
                    k: header.k,
                    question_budget: header.question_budget,
                    max_episode_steps: header.max_episode_steps,
                    config_hash: self.cfg.config_hash.clone(),
                    image_width: header.width,
                    image_height: header.height,
                    // The writer thread fills the spec (regenerating the pool is slow).
                    ..EpisodeMeta::default()
                };
                self.send(LogEvent::Begin {
                    meta: Box::new(meta),
                    split: header.split,
                    spec_hash: header.spec_hash,
                });
            }
        }
        if let Some(rgb) = frame {
            self.send(LogEvent::Frame {
                key: (key.0, key.1, header.episode_id),
                step: u64::from(header.episode_step),
                width: header.width,
                height: header.height,
                rgb,
            });
        }
    }
}
