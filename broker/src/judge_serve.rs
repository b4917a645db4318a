//! `askact judge-serve`: an OpenAI-compatible chat server answered by the exact oracle, with
//! knobs for latency, concurrency, errors, malformed replies and usefulness noise. It reads
//! the episode context back out of the machine-readable block the broker's prompt embeds.
//!
//! Tests and the broker benchmark use it; it runs the LLM reward path without a GPU; and its
//! flip-noise knob is a way to study how accurate an LLM judge has to be.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use axum::body::Bytes;
use axum::extract::State;
use axum::http::{HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::Router;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use crate::judge::cache::prompt_key;
use crate::prompt::extract_context;

/// Response header carrying the server-side time of a request (arrival to reply), so a
/// client can tell its own overhead from the server's.
pub const SERVICE_TIME_HEADER: &str = "x-askact-service-us";

#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct JudgeServeConfig {
    /// Listen address; port 0 picks a free port.
    pub addr: SocketAddr,
    /// The one model name `/v1/models` lists.
    pub model: String,
    /// Added to every request (models an LLM's generation time).
    pub latency_ms: u64,
    /// Requests served at once; more wait in a queue (as vLLM's scheduler does). 0 = no limit.
    pub concurrency: usize,
    /// Probability of an HTTP 500 reply.
    pub error_rate: f64,
    /// Probability of a 200 reply whose content is not a valid verdict.
    pub malformed_rate: f64,
    /// Probability that a question's usefulness is reported flipped. Decided per prompt, so
    /// one question always gets the same (possibly wrong) verdict, as a greedy LLM's would.
    pub flip_rate: f64,
    pub seed: u64,
    /// Tokio worker threads.
    pub worker_threads: usize,
}

impl Default for JudgeServeConfig {
    fn default() -> Self {
        JudgeServeConfig {
            addr: SocketAddr::from(([127, 0, 0, 1], 8000)),
            model: "askact-oracle".to_string(),
            latency_ms: 0,
            concurrency: 64,
            error_rate: 0.0,
            malformed_rate: 0.0,
            flip_rate: 0.0,
            seed: 0,
            worker_threads: 1,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum JudgeServeError {
    #[error("judge-serve {knob} = {value} is not a probability in [0, 1]")]
    BadRate { knob: &'static str, value: f64 },
    #[error("judge-serve needs at least one worker thread")]
    NoWorkers,
    #[error("cannot start the judge-serve runtime: {0}")]
    Runtime(std::io::Error),
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("judge-serve stopped with an error: {0}")]
    Serve(std::io::Error),
}

/// Request counters, served at `GET /askact/stats`.
#[derive(Serialize, Deserialize, Clone, Debug, Default, PartialEq, Eq)]
pub struct ServeStats {
    pub requests: u64,
    pub answered: u64,
    pub errors_injected: u64,
    pub malformed_injected: u64,
    pub flipped: u64,
    pub bad_requests: u64,
    pub max_in_flight: u64,
}

#[derive(Default)]
struct Counters {
    requests: AtomicU64,
    answered: AtomicU64,
    errors_injected: AtomicU64,
    malformed_injected: AtomicU64,
    flipped: AtomicU64,
    bad_requests: AtomicU64,
    in_flight: AtomicUsize,
    max_in_flight: AtomicUsize,
}

struct ServeState {
    cfg: JudgeServeConfig,
    timer: PreciseTimer,
    limit: Option<tokio::sync::Semaphore>,
    faults: Mutex<ChaCha8Rng>,
    counters: Counters,
}

/// Wakes tasks at their deadline to within the OS timer slack (tens of µs). Tokio's timer
/// wheel has 1 ms ticks and rounds sleeps up, which made a "20 ms" server take 21 ms and
/// its capacity 5% lower than configured.
struct PreciseTimer {
    shared: Arc<(Mutex<TimerQueue>, std::sync::Condvar)>,
}

#[derive(Default)]
struct TimerQueue {
    heap: std::collections::BinaryHeap<std::cmp::Reverse<TimerEntry>>,
    next_seq: u64,
    shutdown: bool,
}

struct TimerEntry {
    deadline: Instant,
    seq: u64,
    wake: tokio::sync::oneshot::Sender<()>,
}

impl PartialEq for TimerEntry {
    fn eq(&self, other: &Self) -> bool {
        (self.deadline, self.seq) == (other.deadline, other.seq)
    }
}
impl Eq for TimerEntry {}
impl PartialOrd for TimerEntry {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for TimerEntry {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        (self.deadline, self.seq).cmp(&(other.deadline, other.seq))
    }
}

fn lock_queue(queue: &Mutex<TimerQueue>) -> std::sync::MutexGuard<'_, TimerQueue> {
    queue
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

impl PreciseTimer {
    fn start() -> PreciseTimer {
        let shared = Arc::new((Mutex::new(TimerQueue::default()), std::sync::Condvar::new()));
        let thread_shared = Arc::clone(&shared);
        let spawned = std::thread::Builder::new()
            .name("judge-serve-timer".to_string())
            .spawn(move || {
                let (queue, signal) = &*thread_shared;
                let mut q = lock_queue(queue);
                while !q.shutdown {
                    let now = Instant::now();
                    while q.heap.peek().is_some_and(|top| top.0.deadline <= now) {
                        if let Some(std::cmp::Reverse(entry)) = q.heap.pop() {
                            let _ = entry.wake.send(());
                        }
                    }
                    q = match q.heap.peek().map(|top| top.0.deadline - now) {
                        Some(wait) => signal
                            .wait_timeout(q, wait)
                            .map(|(guard, _)| guard)
                            .unwrap_or_else(|e| e.into_inner().0),
                        None => signal
                            .wait(q)
                            .unwrap_or_else(std::sync::PoisonError::into_inner),
                    };
                }
            });
        if let Err(err) = spawned {
            // Without the thread every sleep falls back to tokio's timer (see sleep_until).
            tracing::warn!(%err, "cannot start the judge-serve timer thread");
            lock_queue(&shared.0).shutdown = true;
        }
        PreciseTimer { shared }
    }

    async fn sleep_until(&self, deadline: Instant) {
        let (tx, rx) = tokio::sync::oneshot::channel();
        let queued = {
            let mut q = lock_queue(&self.shared.0);
            if q.shutdown {
                false
            } else {
                let seq = q.next_seq;
                q.next_seq += 1;
                q.heap.push(std::cmp::Reverse(TimerEntry {
                    deadline,
                    seq,
                    wake: tx,
                }));
                true
            }
        };
        if queued {
            self.shared.1.notify_one();
            let _ = rx.await;
        } else {
            tokio::time::sleep_until(deadline.into()).await;
        }
    }
}

impl Drop for PreciseTimer {
    fn drop(&mut self) {
        lock_queue(&self.shared.0).shutdown = true;
        self.shared.1.notify_one();
    }
}

fn check_rate(knob: &'static str, value: f64) -> Result<(), JudgeServeError> {
    if (0.0..=1.0).contains(&value) {
        Ok(())
    } else {
        Err(JudgeServeError::BadRate { knob, value })
    }
}

/// Runs the server until Ctrl-C / SIGTERM, calling `on_bound` with the bound address first
/// (the CLI prints it, so `--port 0` is usable from scripts and tests).
pub fn serve(
    cfg: JudgeServeConfig,
    on_bound: impl FnOnce(SocketAddr),
) -> Result<(), JudgeServeError> {
    check_rate("error_rate", cfg.error_rate)?;
    check_rate("malformed_rate", cfg.malformed_rate)?;
    check_rate("flip_rate", cfg.flip_rate)?;
    if cfg.worker_threads == 0 {
        return Err(JudgeServeError::NoWorkers);
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(cfg.worker_threads)
        .thread_name("judge-serve")
        .enable_all()
        .build()
        .map_err(JudgeServeError::Runtime)?;
    runtime.block_on(async move {
        let listener = tokio::net::TcpListener::bind(cfg.addr)
            .await
            .map_err(|source| JudgeServeError::Bind {
                addr: cfg.addr,
                source,
            })?;
        let addr = listener.local_addr().map_err(JudgeServeError::Serve)?;
        tracing::info!(%addr, latency_ms = cfg.latency_ms, concurrency = cfg.concurrency,
            error_rate = cfg.error_rate, malformed_rate = cfg.malformed_rate,
            flip_rate = cfg.flip_rate, "judge-serve listening");
        on_bound(addr);
        axum::serve(listener, router(cfg))
            .with_graceful_shutdown(shutdown_signal())
            .await
            .map_err(JudgeServeError::Serve)
    })
}

/// The `askact judge-serve` role: [`serve`], logging the bound address.
pub fn run(cfg: JudgeServeConfig) -> Result<(), JudgeServeError> {
    serve(cfg, |_| {})
}

async fn shutdown_signal() {
    let ctrl_c = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        let mut term =
            match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
                Ok(term) => term,
                Err(err) => {
                    tracing::warn!(%err, "cannot watch SIGTERM; stop judge-serve with Ctrl-C");
                    let _ = ctrl_c.await;
                    return;
                }
            };
        tokio::select! {
            _ = ctrl_c => {}
            _ = term.recv() => {}
        }
    }
    #[cfg(not(unix))]
    {
        let _ = ctrl_c.await;
    }
    tracing::info!("judge-serve stopping");
}

/// The axum app (public so tests can serve it in process).
pub fn router(cfg: JudgeServeConfig) -> Router {
    let state = Arc::new(ServeState {
        timer: PreciseTimer::start(),
        limit: (cfg.concurrency > 0).then(|| tokio::sync::Semaphore::new(cfg.concurrency)),
        faults: Mutex::new(ChaCha8Rng::seed_from_u64(cfg.seed)),
        counters: Counters::default(),
        cfg,
    });
    Router::new()
        .route("/v1/chat/completions", post(chat_completions))
        .route("/v1/models", get(models))
        .route("/askact/stats", get(stats))
        .with_state(state)
}

async fn models(State(state): State<Arc<ServeState>>) -> Response {
    axum::Json(json!({
        "object": "list",
        "data": [{"id": state.cfg.model, "object": "model", "created": 0, "owned_by": "askact"}]
    }))
    .into_response()
}

async fn stats(State(state): State<Arc<ServeState>>) -> Response {
    let c = &state.counters;
    let get = |a: &AtomicU64| a.load(Ordering::Relaxed);
    axum::Json(ServeStats {
        requests: get(&c.requests),
        answered: get(&c.answered),
        errors_injected: get(&c.errors_injected),
        malformed_injected: get(&c.malformed_injected),
        flipped: get(&c.flipped),
        bad_requests: get(&c.bad_requests),
        max_in_flight: c.max_in_flight.load(Ordering::Relaxed) as u64,
    })
    .into_response()
}

fn error_reply(status: StatusCode, message: &str) -> Response {
    (
        status,
        axum::Json(json!({"error": {"message": message, "type": "askact_judge_serve"}})),
    )
        .into_response()
}

/// All message text of the request, in order (string or content-part array forms).
fn prompt_text(request: &Value) -> Option<String> {
    let messages = request.get("messages")?.as_array()?;
    let mut text = String::new();
    for message in messages {
        match message.get("content") {
            Some(Value::String(s)) => text.push_str(s),
            Some(Value::Array(parts)) => {
                for part in parts {
                    if let Some(s) = part.get("text").and_then(Value::as_str) {
                        text.push_str(s);
                    }
                }
            }
            _ => {}
        }
        text.push('\n');
    }
    Some(text)
}

enum Fault {
    None,
    Error,
    Malformed(usize),
}

const MALFORMED_REPLIES: [&str; 4] = [
    "I think the question is useful.",
    "{\"answer\": \"yes\", \"useful\":",
    "{\"answer\": \"yes\"}",
    "{\"reply\": 3, \"useful\": \"maybe\"}",
];

fn draw_fault(state: &ServeState) -> Fault {
    let (error_rate, malformed_rate) = (state.cfg.error_rate, state.cfg.malformed_rate);
    if error_rate == 0.0 && malformed_rate == 0.0 {
        return Fault::None;
    }
    let mut rng = state
        .faults
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    if rng.random_bool(error_rate) {
        Fault::Error
    } else if rng.random_bool(malformed_rate) {
        Fault::Malformed(rng.random_range(0..MALFORMED_REPLIES.len()))
    } else {
        Fault::None
    }
}

struct InFlight<'a>(&'a Counters);

impl<'a> InFlight<'a> {
    fn enter(counters: &'a Counters) -> InFlight<'a> {
        let now = counters.in_flight.fetch_add(1, Ordering::Relaxed) + 1;
        counters.max_in_flight.fetch_max(now, Ordering::Relaxed);
        InFlight(counters)
    }
}

impl Drop for InFlight<'_> {
    fn drop(&mut self) {
        self.0.in_flight.fetch_sub(1, Ordering::Relaxed);
    }
}

async fn chat_completions(State(state): State<Arc<ServeState>>, body: Bytes) -> Response {
    let arrived = Instant::now();
    let counters = &state.counters;
    counters.requests.fetch_add(1, Ordering::Relaxed);
    let _permit = match &state.limit {
        Some(limit) => match limit.acquire().await {
            Ok(permit) => Some(permit),
            Err(_) => return error_reply(StatusCode::SERVICE_UNAVAILABLE, "shutting down"),
        },
        None => None,
    };
    let _in_flight = InFlight::enter(counters);
    if state.cfg.latency_ms > 0 {
        // Service time starts when a slot is free; the queue wait comes on top.
        let served_from = Instant::now();
        state
            .timer
            .sleep_until(served_from + Duration::from_millis(state.cfg.latency_ms))
            .await;
    }
    let mut response = reply(&state, &body);
    let service_us = arrived.elapsed().as_micros().to_string();
    if let Ok(value) = HeaderValue::from_str(&service_us) {
        response.headers_mut().insert(SERVICE_TIME_HEADER, value);
    }
    response
}

fn reply(state: &ServeState, body: &[u8]) -> Response {
    let counters = &state.counters;
    let bad_request = |message: String| {
        counters.bad_requests.fetch_add(1, Ordering::Relaxed);
        tracing::debug!(%message, "judge-serve rejected a request");
        error_reply(StatusCode::BAD_REQUEST, &message)
    };
    let request: Value = match serde_json::from_slice(body) {
        Ok(v) => v,
        Err(err) => return bad_request(format!("request body is not JSON: {err}")),
    };
    let Some(text) = prompt_text(&request) else {
        return bad_request("request has no messages array".to_string());
    };
    let ctx = match extract_context(&text) {
        Ok(ctx) => ctx,
        Err(err) => return bad_request(err.to_string()),
    };
    let content = match draw_fault(state) {
        Fault::Error => {
            counters.errors_injected.fetch_add(1, Ordering::Relaxed);
            return error_reply(StatusCode::INTERNAL_SERVER_ERROR, "injected failure");
        }
        Fault::Malformed(which) => {
            counters.malformed_injected.fetch_add(1, Ordering::Relaxed);
            MALFORMED_REPLIES[which].to_string()
        }
        Fault::None => {
            let mut verdict = sim::oracle_judge(&ctx);
            if state.cfg.flip_rate > 0.0 {
                let key = prompt_key(&[&text]);
                let mut rng =
                    ChaCha8Rng::seed_from_u64(state.cfg.seed ^ (key as u64) ^ ((key >> 64) as u64));
                if rng.random_bool(state.cfg.flip_rate) {
                    verdict.useful = !verdict.useful;
                    counters.flipped.fetch_add(1, Ordering::Relaxed);
                }
            }
            json!({"answer": verdict.answer, "useful": verdict.useful}).to_string()
        }
    };
    counters.answered.fetch_add(1, Ordering::Relaxed);
    let prompt_tokens = text.len() / 4;
    let completion_tokens = content.len() / 4;
    axum::Json(json!({
        "id": format!("askact-{}", counters.requests.load(Ordering::Relaxed)),
        "object": "chat.completion",
        "created": 0,
        "model": state.cfg.model,
        "choices": [{
            "index": 0,
            "message": {"role": "assistant", "content": content},
            "finish_reason": "stop"
        }],
        "usage": {
            "prompt_tokens": prompt_tokens,
            "completion_tokens": completion_tokens,
            "total_tokens": prompt_tokens + completion_tokens
        }
    }))
    .into_response()
}

/// A `judge-serve` child process (the real binary), killed when dropped. Tests and the
/// broker benchmark start their servers with it.
pub struct JudgeServeProcess {
    child: std::process::Child,
    pub addr: SocketAddr,
}

#[derive(Debug, thiserror::Error)]
pub enum SpawnJudgeServeError {
    #[error("cannot start {exe}: {source}")]
    Spawn {
        exe: std::path::PathBuf,
        source: std::io::Error,
    },
    #[error("judge-serve exited before printing its address (status {status:?})")]
    NoAddress {
        status: Option<std::process::ExitStatus>,
    },
    #[error("judge-serve printed {line:?} instead of its address")]
    BadAddress { line: String },
}

impl JudgeServeProcess {
    /// The command-line flags of `askact judge-serve` for `cfg`.
    pub fn args(cfg: &JudgeServeConfig) -> Vec<String> {
        vec![
            "judge-serve".into(),
            "--host".into(),
            cfg.addr.ip().to_string(),
            "--port".into(),
            cfg.addr.port().to_string(),
            "--model".into(),
            cfg.model.clone(),
            "--latency-ms".into(),
            cfg.latency_ms.to_string(),
            "--concurrency".into(),
            cfg.concurrency.to_string(),
            "--error-rate".into(),
            cfg.error_rate.to_string(),
            "--malformed-rate".into(),
            cfg.malformed_rate.to_string(),
            "--flip-rate".into(),
            cfg.flip_rate.to_string(),
            "--seed".into(),
            cfg.seed.to_string(),
            "--worker-threads".into(),
            cfg.worker_threads.to_string(),
        ]
    }

    /// Starts `exe judge-serve ...` and waits for the address on its first stdout line.
    pub fn spawn(
        exe: &std::path::Path,
        cfg: &JudgeServeConfig,
    ) -> Result<JudgeServeProcess, SpawnJudgeServeError> {
        use std::io::BufRead;
        let mut command = std::process::Command::new(exe);
        if std::env::var_os("RUST_LOG").is_none() {
            // Many servers logging every start drown the parent's own output.
            command.env("RUST_LOG", "warn");
        }
        let mut child = command
            .args(Self::args(cfg))
            .stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::inherit())
            .spawn()
            .map_err(|source| SpawnJudgeServeError::Spawn {
                exe: exe.to_path_buf(),
                source,
            })?;
        let mut line = String::new();
        let read = child
            .stdout
            .take()
            .map(|out| std::io::BufReader::new(out).read_line(&mut line));
        if !matches!(read, Some(Ok(n)) if n > 0) {
            let _ = child.kill();
            let status = child.wait().ok();
            return Err(SpawnJudgeServeError::NoAddress { status });
        }
        let text = line.trim().trim_start_matches("http://");
        match text.parse::<SocketAddr>() {
            Ok(addr) => Ok(JudgeServeProcess { child, addr }),
            Err(_) => {
                let _ = child.kill();
                let _ = child.wait();
                Err(SpawnJudgeServeError::BadAddress { line })
            }
        }
    }

    pub fn url(&self) -> String {
        format!("http://{}", self.addr)
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Kills the server at once (SIGKILL), as a crash would.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for JudgeServeProcess {
    fn drop(&mut self) {
        self.kill();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::prompt::{build_prompt, parse_chat_response, request_body, PromptOptions};

    fn state(cfg: JudgeServeConfig) -> ServeState {
        ServeState {
            timer: PreciseTimer::start(),
            limit: None,
            faults: Mutex::new(ChaCha8Rng::seed_from_u64(cfg.seed)),
            counters: Counters::default(),
            cfg,
        }
    }

    async fn body_of(response: Response) -> Vec<u8> {
        axum::body::to_bytes(response.into_body(), 1 << 20)
            .await
            .unwrap()
            .to_vec()
    }

    fn request_for(question: &str, embed: bool) -> Vec<u8> {
        let mut ctx = crate::fixtures::two_bowls_context();
        ctx.question = question.to_string();
        let prompt = build_prompt(
            &ctx,
            &PromptOptions {
                embed_context: embed,
            },
        );
        let body = request_body(
            "m",
            &prompt,
            crate::prompt::StructuredOutput::Vllm,
            &Default::default(),
        );
        serde_json::to_vec(&body).unwrap()
    }

    #[tokio::test]
    async fn answers_with_the_oracle() {
        let state = state(JudgeServeConfig::default());
        let response = reply(
            &state,
            &request_for("Is the red bowl the target object?", true),
        );
        assert_eq!(response.status(), StatusCode::OK);
        let verdict = parse_chat_response(&body_of(response).await).unwrap();
        let mut ctx = crate::fixtures::two_bowls_context();
        ctx.question = "Is the red bowl the target object?".into();
        assert_eq!(verdict, sim::oracle_judge(&ctx));
    }

    #[tokio::test]
    async fn missing_context_block_is_a_bad_request() {
        let state = state(JudgeServeConfig::default());
        let response = reply(&state, &request_for("q", false));
        assert_eq!(response.status(), StatusCode::BAD_REQUEST);
        let text = String::from_utf8(body_of(response).await).unwrap();
        assert!(text.contains("embed_context"), "{text}");
        assert_eq!(reply(&state, b"not json").status(), StatusCode::BAD_REQUEST);
        assert_eq!(state.counters.bad_requests.load(Ordering::Relaxed), 2);
    }

    #[tokio::test]
    async fn flips_are_deterministic_per_prompt() {
        let cfg = JudgeServeConfig {
            flip_rate: 0.5,
            seed: 3,
            ..JudgeServeConfig::default()
        };
        let a = state(cfg.clone());
        let b = state(cfg);
        for question in crate::fixtures::QUESTIONS {
            let body = request_for(question, true);
            let va = parse_chat_response(&body_of(reply(&a, &body)).await).unwrap();
            let vb = parse_chat_response(&body_of(reply(&b, &body)).await).unwrap();
            assert_eq!(va, vb);
        }
        let flipped = a.counters.flipped.load(Ordering::Relaxed);
        assert!(flipped > 0 && flipped < 8, "flipped {flipped} of 8");
    }

    #[tokio::test]
    async fn malformed_replies_do_not_parse() {
        let state = state(JudgeServeConfig {
            malformed_rate: 1.0,
            ..JudgeServeConfig::default()
        });
        for _ in 0..8 {
            let response = reply(
                &state,
                &request_for("Is the red bowl the target object?", true),
            );
            assert_eq!(response.status(), StatusCode::OK);
            assert!(parse_chat_response(&body_of(response).await).is_err());
        }
    }

    #[test]
    fn rates_are_checked() {
        let cfg = JudgeServeConfig {
            flip_rate: 1.5,
            ..JudgeServeConfig::default()
        };
        assert!(matches!(
            serve(cfg, |_| {}),
            Err(JudgeServeError::BadRate {
                knob: "flip_rate",
                ..
            })
        ));
    }
}
