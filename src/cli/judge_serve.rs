//! `askact judge-serve`: an OpenAI-compatible judge server answered by the exact oracle,
//! with latency, concurrency and fault knobs (see `broker::judge_serve`).

use std::io::Write;
use std::net::{IpAddr, SocketAddr};

use anyhow::Context;
use broker::judge_serve::{serve, JudgeServeConfig};

#[derive(Debug, clap::Args)]
pub struct Args {
    #[arg(long, default_value = "127.0.0.1")]
    pub host: IpAddr,
    /// 0 picks a free port; the first stdout line is always `http://ADDR`.
    #[arg(long, default_value_t = 8000)]
    pub port: u16,
    #[arg(long, default_value = "askact-oracle")]
    pub model: String,
    /// Added to every request, like an LLM's generation time.
    #[arg(long, default_value_t = 0)]
    pub latency_ms: u64,
    /// Requests served at once (more wait); 0 = no limit.
    #[arg(long, default_value_t = 64)]
    pub concurrency: usize,
    /// Probability of an HTTP 500.
    #[arg(long, default_value_t = 0.0)]
    pub error_rate: f64,
    /// Probability of a reply that is not a valid verdict.
    #[arg(long, default_value_t = 0.0)]
    pub malformed_rate: f64,
    /// Probability that a question's usefulness is flipped (fixed per prompt).
    #[arg(long, default_value_t = 0.0)]
    pub flip_rate: f64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long, default_value_t = 1)]
    pub worker_threads: usize,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = JudgeServeConfig {
        addr: SocketAddr::new(args.host, args.port),
        model: args.model,
        latency_ms: args.latency_ms,
        concurrency: args.concurrency,
        error_rate: args.error_rate,
        malformed_rate: args.malformed_rate,
        flip_rate: args.flip_rate,
        seed: args.seed,
        worker_threads: args.worker_threads,
    };
    serve(cfg, |addr| {
        let mut out = std::io::stdout().lock();
        let _ = writeln!(out, "http://{addr}");
        let _ = out.flush();
    })
    .context("judge-serve")
}
