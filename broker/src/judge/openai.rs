//! The OpenAI-compatible judge: a pool of `/v1/chat/completions` servers with
//! least-outstanding routing, bounded in-flight requests per server, per-request timeouts,
//! retries with backoff on another server, ejection of failing servers with probing back,
//! and a prompt cache.

use std::sync::atomic::{AtomicBool, AtomicU32, AtomicUsize, Ordering};
use std::sync::{Arc, Weak};
use std::time::{Duration, Instant};

use sim::{JudgeContext, Verdict};
use tokio::sync::{Semaphore, SemaphorePermit};

use super::cache::{prompt_key, CacheOpenError, PromptCache};
use super::{
    elapsed_us, FallbackPolicy, JudgeBackend, JudgeCounters, JudgeFuture, JudgeOutcome, JudgeStats,
    OpenAiConfig, VerdictSource,
};
use crate::prompt::{build_prompt, parse_chat_response, request_body, VerdictParseError};

#[derive(Debug, thiserror::Error)]
pub enum OpenAiConnectError {
    #[error("the judge server list is empty (set judge.openai.servers)")]
    NoServers,
    #[error("judge server URL {url:?} must start with http:// or https://")]
    BadUrl { url: String },
    #[error("judge.openai.{field} must be at least 1")]
    Zero { field: &'static str },
    #[error("cannot build the HTTP client: {0}")]
    Client(String),
    #[error("no judge server is reachable: {}", .failures.join("; "))]
    NoServerReachable { failures: Vec<String> },
    #[error("judge.openai.model is empty and {server} lists no model")]
    NoModel { server: String },
    #[error(transparent)]
    Cache(#[from] CacheOpenError),
}

/// One attempt's failure.
#[derive(Debug, thiserror::Error)]
pub enum AttemptError {
    #[error("no healthy judge server")]
    NoServer,
    #[error("{server}: timed out")]
    Timeout { server: String },
    #[error("{server}: cannot connect: {reason}")]
    Connect { server: String, reason: String },
    #[error("{server}: HTTP {status}")]
    Status { server: String, status: u16 },
    #[error("{server}: {reason}")]
    Transport { server: String, reason: String },
    #[error("{server}: unparseable reply: {source}")]
    Parse {
        server: String,
        source: VerdictParseError,
    },
}

struct Server {
    /// `http://host:port/v1`, without a trailing slash.
    base: String,
    permits: Semaphore,
    /// Requests routed here and not yet finished (queued on `permits` or in flight).
    outstanding: AtomicUsize,
    healthy: AtomicBool,
    consecutive_failures: AtomicU32,
}

/// Holds a server's slot; routing load drops when it does.
struct Lease<'a> {
    index: usize,
    server: &'a Server,
    _permit: SemaphorePermit<'a>,
}

impl Drop for Lease<'_> {
    fn drop(&mut self) {
        self.server.outstanding.fetch_sub(1, Ordering::Relaxed);
    }
}

struct Inner {
    cfg: OpenAiConfig,
    model: String,
    servers: Vec<Server>,
    client: reqwest::Client,
    cache: Option<PromptCache>,
    counters: Arc<JudgeCounters>,
}

/// The OpenAI-compatible judge backend (see the module docs).
pub struct OpenAiJudge {
    inner: Arc<Inner>,
    prober: tokio::task::JoinHandle<()>,
}

impl Drop for OpenAiJudge {
    fn drop(&mut self) {
        self.prober.abort();
    }
}

fn normalize_base(url: &str) -> Result<String, OpenAiConnectError> {
    let trimmed = url.trim().trim_end_matches('/');
    if !(trimmed.starts_with("http://") || trimmed.starts_with("https://")) {
        return Err(OpenAiConnectError::BadUrl {
            url: url.to_string(),
        });
    }
    Ok(if trimmed.ends_with("/v1") {
        trimmed.to_string()
    } else {
        format!("{trimmed}/v1")
    })
}

fn classify(server: &str, err: &reqwest::Error) -> AttemptError {
    let server = server.to_string();
    if err.is_timeout() {
        AttemptError::Timeout { server }
    } else if err.is_connect() {
        AttemptError::Connect {
            server,
            reason: root_cause(err),
        }
    } else {
        AttemptError::Transport {
            server,
            reason: root_cause(err),
        }
    }
}

fn root_cause(err: &(dyn std::error::Error + 'static)) -> String {
    let mut current = err;
    while let Some(next) = current.source() {
        current = next;
    }
    current.to_string()
}

/// GET `/v1/models`; returns the first model id listed (if any).
async fn probe(
    client: &reqwest::Client,
    base: &str,
    timeout: Duration,
) -> Result<Option<String>, AttemptError> {
    let response = client
        .get(format!("{base}/models"))
        .timeout(timeout)
        .send()
        .await
        .map_err(|err| classify(base, &err))?;
    let status = response.status();
    if !status.is_success() {
        return Err(AttemptError::Status {
            server: base.to_string(),
            status: status.as_u16(),
        });
    }
    let body = response.bytes().await.map_err(|err| classify(base, &err))?;
    let listed = serde_json::from_slice::<serde_json::Value>(&body)
        .ok()
        .and_then(|v| {
            v.pointer("/data/0/id")
                .and_then(|id| id.as_str())
                .map(str::to_string)
        });
    Ok(listed)
}

impl OpenAiJudge {
    /// Checks every server (`GET /v1/models`); fails when none answers. Servers that do not
    /// answer start out of the pool and are probed back.
    pub async fn connect(cfg: &OpenAiConfig) -> Result<OpenAiJudge, OpenAiConnectError> {
        if cfg.servers.is_empty() {
            return Err(OpenAiConnectError::NoServers);
        }
        for (field, value) in [
            ("concurrency_per_server", cfg.concurrency_per_server as u64),
            ("max_attempts", u64::from(cfg.max_attempts)),
            ("eject_after_failures", u64::from(cfg.eject_after_failures)),
            ("request_timeout_ms", cfg.request_timeout_ms),
            ("probe_interval_ms", cfg.probe_interval_ms),
        ] {
            if value == 0 {
                return Err(OpenAiConnectError::Zero { field });
            }
        }
        let bases = cfg
            .servers
            .iter()
            .map(|s| normalize_base(s))
            .collect::<Result<Vec<_>, _>>()?;
        let mut builder = reqwest::Client::builder()
            .connect_timeout(Duration::from_millis(cfg.connect_timeout_ms.max(1)))
            .pool_max_idle_per_host(cfg.concurrency_per_server * 2)
            .tcp_nodelay(true);
        if !cfg.api_key.is_empty() {
            let mut headers = reqwest::header::HeaderMap::new();
            let value = reqwest::header::HeaderValue::from_str(&format!("Bearer {}", cfg.api_key))
                .map_err(|err| OpenAiConnectError::Client(format!("api_key: {err}")))?;
            headers.insert(reqwest::header::AUTHORIZATION, value);
            builder = builder.default_headers(headers);
        }
        let client = builder
            .build()
            .map_err(|err| OpenAiConnectError::Client(root_cause(&err)))?;

        let probe_timeout = Duration::from_millis(cfg.connect_timeout_ms.max(1) * 2);
        let mut probes = tokio::task::JoinSet::new();
        for (i, base) in bases.iter().enumerate() {
            let (client, base) = (client.clone(), base.clone());
            probes.spawn(async move { (i, probe(&client, &base, probe_timeout).await) });
        }
        let mut results: Vec<Option<Result<Option<String>, AttemptError>>> =
            (0..bases.len()).map(|_| None).collect();
        while let Some(joined) = probes.join_next().await {
            if let Ok((i, result)) = joined {
                results[i] = Some(result);
            }
        }
        let mut failures = Vec::new();
        let mut listed_model = None;
        let mut healthy = Vec::with_capacity(bases.len());
        for (base, result) in bases.iter().zip(results) {
            match result {
                Some(Ok(model)) => {
                    if listed_model.is_none() {
                        listed_model = Some((base.clone(), model));
                    }
                    healthy.push(true);
                }
                Some(Err(err)) => {
                    failures.push(err.to_string());
                    healthy.push(false);
                }
                None => {
                    failures.push(format!("{base}: probe task failed"));
                    healthy.push(false);
                }
            }
        }
        let Some((first_base, first_model)) = listed_model else {
            return Err(OpenAiConnectError::NoServerReachable { failures });
        };
        for failure in &failures {
            tracing::warn!(%failure, "judge server unreachable at start; it will be probed");
        }
        let model = if cfg.model.is_empty() {
            first_model.ok_or(OpenAiConnectError::NoModel { server: first_base })?
        } else {
            cfg.model.clone()
        };
        let cache = match (&cfg.cache.enabled, &cfg.cache.path) {
            (false, _) => None,
            (true, None) => Some(PromptCache::in_memory(cfg.cache.max_entries)),
            (true, Some(path)) => Some(PromptCache::with_file(path, cfg.cache.max_entries)?),
        };
        let servers = bases
            .into_iter()
            .zip(healthy)
            .map(|(base, healthy)| Server {
                base,
                permits: Semaphore::new(cfg.concurrency_per_server),
                outstanding: AtomicUsize::new(0),
                healthy: AtomicBool::new(healthy),
                consecutive_failures: AtomicU32::new(0),
            })
            .collect::<Vec<_>>();
        tracing::info!(
            servers = servers.len(),
            healthy = servers
                .iter()
                .filter(|s| s.healthy.load(Ordering::Relaxed))
                .count(),
            %model,
            structured = ?cfg.structured_output,
            "judge server pool ready"
        );
        let inner = Arc::new(Inner {
            cfg: cfg.clone(),
            model,
            servers,
            client,
            cache,
            counters: Arc::new(JudgeCounters::default()),
        });
        let prober = tokio::spawn(probe_loop(Arc::downgrade(&inner)));
        Ok(OpenAiJudge { inner, prober })
    }

    pub fn model(&self) -> &str {
        &self.inner.model
    }

    pub(crate) fn counters(&self) -> &JudgeCounters {
        &self.inner.counters
    }

    /// Servers currently in the pool.
    pub fn healthy_servers(&self) -> usize {
        self.inner
            .servers
            .iter()
            .filter(|s| s.healthy.load(Ordering::Relaxed))
            .count()
    }

    pub(crate) async fn judge_with(&self, ctx: &JudgeContext) -> JudgeOutcome {
        let inner = &self.inner;
        let started = Instant::now();
        JudgeCounters::bump(&inner.counters.requests);
        let prompt = build_prompt(ctx, &inner.cfg.prompt);
        let structured = format!("{:?}", inner.cfg.structured_output);
        let key = prompt_key(&[&inner.model, &structured, &prompt.system, &prompt.user]);
        if let Some(verdict) = inner.cache.as_ref().and_then(|c| c.get(key)) {
            return inner.finish(started, verdict, VerdictSource::Cache, 0, None);
        }
        let body = request_body(
            &inner.model,
            &prompt,
            inner.cfg.structured_output,
            &inner.cfg.sampling,
        );
        // Serialised once, sent by every attempt.
        let body = serde_json::to_vec(&body).unwrap_or_default();
        let mut tried: Vec<usize> = Vec::new();
        let mut last_error = AttemptError::NoServer;
        let mut attempts = 0;
        while attempts < inner.cfg.max_attempts {
            if attempts > 0 {
                JudgeCounters::bump(&inner.counters.retries);
                tokio::time::sleep(inner.backoff(attempts)).await;
            }
            attempts += 1;
            let result = match inner.lease(&tried).await {
                Some(lease) => {
                    JudgeCounters::bump(&inner.counters.attempts);
                    tried.push(lease.index);
                    let result = inner.attempt(lease.server, &body).await;
                    inner.report(lease.index, &result);
                    result
                }
                None => {
                    JudgeCounters::bump(&inner.counters.no_server_available);
                    Err(AttemptError::NoServer)
                }
            };
            match result {
                Ok(verdict) => {
                    if let Some(cache) = &inner.cache {
                        cache.insert(key, &verdict);
                    }
                    return inner.finish(started, verdict, VerdictSource::Llm, attempts, None);
                }
                Err(err) => {
                    tracing::debug!(attempt = attempts, %err, "judge attempt failed");
                    last_error = err;
                }
            }
        }
        let reason = last_error.to_string();
        let verdict = match inner.cfg.fallback {
            FallbackPolicy::Oracle => {
                JudgeCounters::bump(&inner.counters.fallbacks_to_oracle);
                sim::oracle_judge(ctx)
            }
            FallbackPolicy::NotUseful => Verdict {
                answer: inner.cfg.fallback_answer.clone(),
                useful: false,
            },
        };
        tracing::warn!(
            attempts,
            %reason,
            policy = ?inner.cfg.fallback,
            question = %ctx.question,
            "judge request fell back"
        );
        inner.finish(
            started,
            verdict,
            VerdictSource::Fallback,
            attempts,
            Some(reason),
        )
    }
}

impl Inner {
    fn finish(
        &self,
        started: Instant,
        verdict: Verdict,
        source: VerdictSource,
        attempts: u32,
        fallback_reason: Option<String>,
    ) -> JudgeOutcome {
        let outcome = JudgeOutcome {
            verdict,
            source,
            fallback_reason,
            latency_us: elapsed_us(started),
            attempts,
            oracle: None,
        };
        self.counters.record(&outcome);
        outcome
    }

    fn backoff(&self, attempt: u32) -> Duration {
        let shift = attempt.saturating_sub(1).min(16);
        let ms = self
            .cfg
            .backoff_initial_ms
            .saturating_mul(1 << shift)
            .min(self.cfg.backoff_max_ms);
        Duration::from_millis(ms)
    }

    /// Routes to the healthy server with the fewest outstanding requests, preferring
    /// servers this request has not tried, and waits for one of its slots.
    async fn lease(&self, tried: &[usize]) -> Option<Lease<'_>> {
        let pick = |allow_tried: bool| {
            self.servers
                .iter()
                .enumerate()
                .filter(|(i, s)| {
                    s.healthy.load(Ordering::Relaxed) && (allow_tried || !tried.contains(i))
                })
                .min_by_key(|(_, s)| s.outstanding.load(Ordering::Relaxed))
                .map(|(i, _)| i)
        };
        let index = pick(false).or_else(|| pick(true))?;
        let server = &self.servers[index];
        server.outstanding.fetch_add(1, Ordering::Relaxed);
        match server.permits.acquire().await {
            Ok(permit) => Some(Lease {
                index,
                server,
                _permit: permit,
            }),
            Err(_) => {
                // The semaphore is never closed; treat it as no server if it ever is.
                server.outstanding.fetch_sub(1, Ordering::Relaxed);
                None
            }
        }
    }

    async fn attempt(&self, server: &Server, body: &[u8]) -> Result<Verdict, AttemptError> {
        let base = &server.base;
        let response = self
            .client
            .post(format!("{base}/chat/completions"))
            .header(reqwest::header::CONTENT_TYPE, "application/json")
            .timeout(Duration::from_millis(self.cfg.request_timeout_ms))
            .body(body.to_vec())
            .send()
            .await
            .map_err(|err| classify(base, &err))?;
        let status = response.status();
        if !status.is_success() {
            return Err(AttemptError::Status {
                server: base.clone(),
                status: status.as_u16(),
            });
        }
        let bytes = response.bytes().await.map_err(|err| classify(base, &err))?;
        parse_chat_response(&bytes).map_err(|source| AttemptError::Parse {
            server: base.clone(),
            source,
        })
    }

    /// Counts the attempt and updates the server's health. A reply that does not parse
    /// says nothing about the server's health (the model wrote it), so it only counts.
    fn report(&self, index: usize, result: &Result<Verdict, AttemptError>) {
        let server = &self.servers[index];
        let counters = &self.counters;
        match result {
            Ok(_) => {
                server.consecutive_failures.store(0, Ordering::Relaxed);
                return;
            }
            Err(AttemptError::Parse { .. }) => {
                JudgeCounters::bump(&counters.parse_failures);
                return;
            }
            Err(AttemptError::Timeout { .. }) => JudgeCounters::bump(&counters.timeouts),
            Err(AttemptError::Connect { .. }) => JudgeCounters::bump(&counters.connect_errors),
            Err(AttemptError::Status { .. } | AttemptError::Transport { .. }) => {
                JudgeCounters::bump(&counters.http_errors)
            }
            Err(AttemptError::NoServer) => return,
        }
        let failures = server.consecutive_failures.fetch_add(1, Ordering::Relaxed) + 1;
        if failures >= self.cfg.eject_after_failures
            && server.healthy.swap(false, Ordering::Relaxed)
        {
            JudgeCounters::bump(&counters.ejections);
            tracing::warn!(server = %server.base, failures, "judge server left the pool");
        }
    }
}

async fn probe_loop(inner: Weak<Inner>) {
    loop {
        let Some(interval_ms) = inner.upgrade().map(|i| i.cfg.probe_interval_ms) else {
            return;
        };
        tokio::time::sleep(Duration::from_millis(interval_ms)).await;
        let Some(inner) = inner.upgrade() else {
            return;
        };
        let timeout = Duration::from_millis(inner.cfg.connect_timeout_ms.max(1) * 2);
        for server in inner
            .servers
            .iter()
            .filter(|s| !s.healthy.load(Ordering::Relaxed))
        {
            if probe(&inner.client, &server.base, timeout).await.is_ok() {
                server.consecutive_failures.store(0, Ordering::Relaxed);
                server.healthy.store(true, Ordering::Relaxed);
                JudgeCounters::bump(&inner.counters.readmissions);
                tracing::info!(server = %server.base, "judge server is back in the pool");
            }
        }
    }
}

impl JudgeBackend for OpenAiJudge {
    fn judge<'a>(&'a self, ctx: &'a JudgeContext) -> JudgeFuture<'a> {
        Box::pin(self.judge_with(ctx))
    }

    fn stats(&self) -> JudgeStats {
        self.inner.counters.snapshot()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base_urls_normalise() {
        assert_eq!(
            normalize_base("http://127.0.0.1:8000/").unwrap(),
            "http://127.0.0.1:8000/v1"
        );
        assert_eq!(normalize_base("https://h/v1").unwrap(), "https://h/v1");
        assert!(matches!(
            normalize_base("127.0.0.1:8000"),
            Err(OpenAiConnectError::BadUrl { .. })
        ));
    }

    #[test]
    fn unreachable_pool_is_a_clear_error() {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        // A port that was just free: nothing listens there.
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let cfg = OpenAiConfig {
            servers: vec![format!("http://127.0.0.1:{port}")],
            connect_timeout_ms: 200,
            ..OpenAiConfig::default()
        };
        let err = rt.block_on(OpenAiJudge::connect(&cfg)).err().unwrap();
        assert!(
            matches!(err, OpenAiConnectError::NoServerReachable { .. }),
            "{err}"
        );
        assert!(
            err.to_string().contains(&format!("127.0.0.1:{port}")),
            "{err}"
        );
        let empty = OpenAiConfig {
            servers: vec![],
            ..OpenAiConfig::default()
        };
        assert!(matches!(
            rt.block_on(OpenAiJudge::connect(&empty)).err().unwrap(),
            OpenAiConnectError::NoServers
        ));
    }
}
