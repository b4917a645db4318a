//! `askact bench-broker`: judge-request throughput and added latency of the broker against
//! `judge-serve` processes, with a direct-HTTP baseline measured in the same run.

use anyhow::Context;
use broker::bench::{run as run_bench, BrokerBenchConfig, PhaseReport};

#[derive(Debug, clap::Args)]
pub struct Args {
    #[arg(long, default_value_t = 4)]
    pub servers: usize,
    #[arg(long, default_value_t = 20)]
    pub latency_ms: u64,
    /// Requests each server serves at once.
    #[arg(long, default_value_t = 8)]
    pub concurrency: usize,
    /// Closed-loop clients; 0 = servers × concurrency.
    #[arg(long, default_value_t = 0)]
    pub clients: usize,
    #[arg(long, default_value_t = 1.0)]
    pub warmup_s: f64,
    #[arg(long, default_value_t = 5.0)]
    pub measure_s: f64,
    #[arg(long, default_value_t = 2)]
    pub worker_threads: usize,
    /// Also write the report as JSON here.
    #[arg(long)]
    pub json: Option<std::path::PathBuf>,
}

fn row(name: &str, p: &PhaseReport) -> String {
    format!(
        "{name:<8} {:>9.1} {:>8} {:>8.2} {:>8.2} {:>8.2} {:>8.2}",
        p.req_per_s, p.failures, p.p50_ms, p.p90_ms, p.p99_ms, p.max_ms
    )
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = BrokerBenchConfig {
        exe: std::env::current_exe().context("locating the askact binary")?,
        servers: args.servers,
        latency_ms: args.latency_ms,
        concurrency: args.concurrency,
        clients: args.clients,
        warmup_s: args.warmup_s,
        measure_s: args.measure_s,
        worker_threads: args.worker_threads,
    };
    let report = run_bench(cfg).context("broker benchmark")?;
    let c = &report.config;
    println!(
        "broker benchmark: {} judge-serve servers x concurrency {} at {} ms = capacity {:.0} req/s",
        c.servers, c.concurrency, c.latency_ms, report.capacity_req_per_s
    );
    println!(
        "method: closed-loop clients ({}), {:.1} s warm-up, {:.1} s measured per phase; \
         baseline = plain HTTP to the same servers in the same run",
        if c.clients == 0 {
            c.servers * c.concurrency
        } else {
            c.clients
        },
        c.warmup_s,
        c.measure_s
    );
    println!(
        "{:<8} {:>9} {:>8} {:>8} {:>8} {:>8} {:>8}",
        "phase", "req/s", "failed", "p50 ms", "p90 ms", "p99 ms", "max ms"
    );
    println!("{}", row("direct", &report.direct));
    println!("{}", row("broker", &report.broker));
    println!(
        "broker throughput: {:.1}% of capacity (goal >= 95%), {:.1}% of direct; direct {:.1}% of capacity",
        100.0 * report.broker_fraction_of_capacity,
        100.0 * report.broker_fraction_of_direct,
        100.0 * report.direct_fraction_of_capacity
    );
    println!(
        "added latency: p50 {:+.2} ms, p99 {:+.2} ms (goal p99 <= 2 ms)",
        report.added_p50_ms, report.added_p99_ms
    );
    if let Some(path) = args.json {
        let text = serde_json::to_string_pretty(&report)?;
        std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
