//! The broker benchmark: N `judge-serve` processes with a fixed latency and concurrency,
//! driven first directly (one plain HTTP client per server slot: the baseline) and then
//! through the broker's [`OpenAiJudge`] by the same number of closed-loop clients. Reports
//! throughput against the servers' capacity and the latency the broker adds, measured in
//! the same run on the same servers.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use crate::fixtures::numbered_context;
use crate::judge::{CacheConfig, JudgeBackend, OpenAiConfig, OpenAiJudge, VerdictSource};
use crate::judge_serve::{JudgeServeConfig, JudgeServeProcess, SpawnJudgeServeError};
use crate::prompt::{build_prompt, parse_chat_response, request_body, PromptOptions};

#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct BrokerBenchConfig {
    /// The `askact` binary that serves `judge-serve`.
    pub exe: PathBuf,
    pub servers: usize,
    pub latency_ms: u64,
    pub concurrency: usize,
    /// Closed-loop clients; 0 = one per server slot (servers × concurrency).
    pub clients: usize,
    pub warmup_s: f64,
    pub measure_s: f64,
    /// Tokio worker threads of the benchmark (client and broker) process.
    pub worker_threads: usize,
}

impl Default for BrokerBenchConfig {
    fn default() -> Self {
        BrokerBenchConfig {
            exe: PathBuf::from("askact"),
            servers: 4,
            latency_ms: 20,
            concurrency: 8,
            clients: 0,
            warmup_s: 1.0,
            measure_s: 5.0,
            worker_threads: 2,
        }
    }
}

/// Latency percentiles and throughput of one phase.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct PhaseReport {
    pub requests: u64,
    pub failures: u64,
    pub seconds: f64,
    pub req_per_s: f64,
    pub p50_ms: f64,
    pub p90_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
}

#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct BrokerBenchReport {
    pub config: BrokerBenchConfig,
    /// servers × concurrency / latency.
    pub capacity_req_per_s: f64,
    /// Plain HTTP clients straight to the servers.
    pub direct: PhaseReport,
    /// The same load through the broker.
    pub broker: PhaseReport,
    pub broker_fraction_of_capacity: f64,
    pub direct_fraction_of_capacity: f64,
    /// Broker throughput over direct throughput.
    pub broker_fraction_of_direct: f64,
    pub added_p50_ms: f64,
    pub added_p99_ms: f64,
}

#[derive(Debug, thiserror::Error)]
pub enum BrokerBenchError {
    #[error("bench setting {field} must be positive")]
    NotPositive { field: &'static str },
    #[error(transparent)]
    Spawn(#[from] SpawnJudgeServeError),
    #[error("cannot start the benchmark runtime: {0}")]
    Runtime(std::io::Error),
    #[error("cannot build the HTTP client: {0}")]
    Client(reqwest::Error),
    #[error("the broker cannot reach the benchmark servers: {0}")]
    Connect(#[from] crate::judge::OpenAiConnectError),
}

fn percentile(sorted_us: &[u64], q: f64) -> f64 {
    if sorted_us.is_empty() {
        return 0.0;
    }
    let rank = ((sorted_us.len() as f64 - 1.0) * q).round() as usize;
    sorted_us[rank.min(sorted_us.len() - 1)] as f64 / 1000.0
}

fn phase_report(mut latencies_us: Vec<u64>, failures: u64, seconds: f64) -> PhaseReport {
    latencies_us.sort_unstable();
    PhaseReport {
        requests: latencies_us.len() as u64,
        failures,
        seconds,
        req_per_s: latencies_us.len() as f64 / seconds,
        p50_ms: percentile(&latencies_us, 0.50),
        p90_ms: percentile(&latencies_us, 0.90),
        p99_ms: percentile(&latencies_us, 0.99),
        max_ms: latencies_us.last().map_or(0.0, |&us| us as f64 / 1000.0),
    }
}

/// Shared by a phase's clients: the request counter and the measuring window.
struct Window {
    next_request: AtomicU64,
    measuring: AtomicBool,
    stop: AtomicBool,
}

async fn run_phase<F, Fut>(clients: usize, cfg: &BrokerBenchConfig, one: F) -> PhaseReport
where
    F: Fn(usize, u64) -> Fut + Send + Sync + 'static,
    Fut: std::future::Future<Output = bool> + Send,
{
    let window = Arc::new(Window {
        next_request: AtomicU64::new(0),
        measuring: AtomicBool::new(false),
        stop: AtomicBool::new(false),
    });
    let one = Arc::new(one);
    let mut tasks = tokio::task::JoinSet::new();
    for client in 0..clients {
        let (window, one) = (Arc::clone(&window), Arc::clone(&one));
        tasks.spawn(async move {
            let mut latencies_us = Vec::with_capacity(4096);
            let mut failures = 0u64;
            while !window.stop.load(Ordering::Relaxed) {
                let i = window.next_request.fetch_add(1, Ordering::Relaxed);
                let started = Instant::now();
                let ok = one(client, i).await;
                if window.measuring.load(Ordering::Relaxed) && !window.stop.load(Ordering::Relaxed)
                {
                    if ok {
                        latencies_us.push(started.elapsed().as_micros() as u64);
                    } else {
                        failures += 1;
                    }
                }
            }
            (latencies_us, failures)
        });
    }
    tokio::time::sleep(Duration::from_secs_f64(cfg.warmup_s)).await;
    window.measuring.store(true, Ordering::Relaxed);
    let started = Instant::now();
    tokio::time::sleep(Duration::from_secs_f64(cfg.measure_s)).await;
    window.stop.store(true, Ordering::Relaxed);
    let seconds = started.elapsed().as_secs_f64();
    let mut latencies = Vec::new();
    let mut failures = 0;
    while let Some(joined) = tasks.join_next().await {
        if let Ok((l, f)) = joined {
            latencies.extend(l);
            failures += f;
        }
    }
    phase_report(latencies, failures, seconds)
}

/// One judge request straight to a server, the baseline's unit of work: whether a
/// well-formed reply came back.
async fn direct_request(http: &reqwest::Client, url: &str, i: u64) -> bool {
    let prompt = build_prompt(&numbered_context(i), &PromptOptions::default());
    let body = request_body(
        "askact-oracle",
        &prompt,
        Default::default(),
        &Default::default(),
    );
    let body = serde_json::to_vec(&body).unwrap_or_default();
    let sent = http
        .post(url)
        .header(reqwest::header::CONTENT_TYPE, "application/json")
        .body(body)
        .send()
        .await;
    match sent {
        Ok(response) => match response.bytes().await {
            Ok(bytes) => parse_chat_response(&bytes).is_ok(),
            Err(_) => false,
        },
        Err(_) => false,
    }
}

/// Runs the benchmark (spawns the servers, runs both phases, stops the servers).
pub fn run(cfg: BrokerBenchConfig) -> Result<BrokerBenchReport, BrokerBenchError> {
    for (field, ok) in [
        ("servers", cfg.servers > 0),
        ("latency_ms", cfg.latency_ms > 0),
        ("concurrency", cfg.concurrency > 0),
        ("measure_s", cfg.measure_s > 0.0),
        ("worker_threads", cfg.worker_threads > 0),
    ] {
        if !ok {
            return Err(BrokerBenchError::NotPositive { field });
        }
    }
    let serve_cfg = JudgeServeConfig {
        addr: std::net::SocketAddr::from(([127, 0, 0, 1], 0)),
        latency_ms: cfg.latency_ms,
        concurrency: cfg.concurrency,
        ..JudgeServeConfig::default()
    };
    let servers = (0..cfg.servers)
        .map(|_| JudgeServeProcess::spawn(&cfg.exe, &serve_cfg))
        .collect::<Result<Vec<_>, _>>()?;
    let urls: Vec<String> = servers.iter().map(JudgeServeProcess::url).collect();
    let clients = if cfg.clients == 0 {
        cfg.servers * cfg.concurrency
    } else {
        cfg.clients
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(cfg.worker_threads)
        .thread_name("bench-broker")
        .enable_all()
        .build()
        .map_err(BrokerBenchError::Runtime)?;
    let report = runtime.block_on(async {
        let http = reqwest::Client::builder()
            .pool_max_idle_per_host(cfg.concurrency * 2)
            .tcp_nodelay(true)
            .build()
            .map_err(BrokerBenchError::Client)?;
        let direct_urls: Arc<Vec<String>> = Arc::new(
            urls.iter()
                .map(|u| format!("{u}/v1/chat/completions"))
                .collect(),
        );
        tracing::info!(
            clients,
            servers = cfg.servers,
            "bench phase 1: direct HTTP baseline"
        );
        let direct = run_phase(clients, &cfg, move |client, i| {
            let http = http.clone();
            let urls = Arc::clone(&direct_urls);
            async move { direct_request(&http, &urls[client % urls.len()], i).await }
        })
        .await;

        let judge_cfg = OpenAiConfig {
            servers: urls.clone(),
            concurrency_per_server: cfg.concurrency,
            cache: CacheConfig {
                enabled: false,
                ..CacheConfig::default()
            },
            ..OpenAiConfig::default()
        };
        let judge = Arc::new(OpenAiJudge::connect(&judge_cfg).await?);
        tracing::info!(clients, "bench phase 2: through the broker");
        let phase_judge = Arc::clone(&judge);
        let broker = run_phase(clients, &cfg, move |_, i| {
            let judge = Arc::clone(&phase_judge);
            async move {
                let ctx = numbered_context(i);
                judge.judge(&ctx).await.source == VerdictSource::Llm
            }
        })
        .await;
        let stats = judge.stats();
        tracing::info!(?stats, "broker counters after the benchmark");
        Ok::<_, BrokerBenchError>((direct, broker))
    })?;
    drop(servers);
    let (direct, broker) = report;
    let capacity = cfg.servers as f64 * cfg.concurrency as f64 * 1000.0 / cfg.latency_ms as f64;
    Ok(BrokerBenchReport {
        capacity_req_per_s: capacity,
        broker_fraction_of_capacity: broker.req_per_s / capacity,
        direct_fraction_of_capacity: direct.req_per_s / capacity,
        broker_fraction_of_direct: if direct.req_per_s > 0.0 {
            broker.req_per_s / direct.req_per_s
        } else {
            0.0
        },
        added_p50_ms: broker.p50_ms - direct.p50_ms,
        added_p99_ms: broker.p99_ms - direct.p99_ms,
        direct,
        broker,
        config: cfg,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_pick_ranks() {
        let report = phase_report((1..=100).map(|ms| ms * 1000).collect(), 2, 2.0);
        assert_eq!(report.requests, 100);
        assert_eq!(report.req_per_s, 50.0);
        assert_eq!(report.p50_ms, 51.0);
        assert_eq!(report.p99_ms, 99.0);
        assert_eq!(report.max_ms, 100.0);
        assert_eq!(percentile(&[], 0.5), 0.0);
    }

    #[test]
    fn zero_settings_are_rejected() {
        let cfg = BrokerBenchConfig {
            servers: 0,
            ..BrokerBenchConfig::default()
        };
        assert!(matches!(
            run(cfg),
            Err(BrokerBenchError::NotPositive { field: "servers" })
        ));
    }
}
