//! Hidden `askact gather`: the learner's gather loop driven by a model-free policy, to
//! test and benchmark the transport without a model.

use std::io::Write;

use ::gather::policy::{Policy, ScriptedPolicy, VocabularyPolicy};
use ::gather::{Gather, GatherConfig};
use anyhow::Context;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[arg(long)]
    pub prefix: String,
    #[arg(long, default_value = "run")]
    pub run_id: String,
    #[arg(long, value_enum, default_value = "scripted")]
    pub policy: PolicyArg,
    /// Steps to run once `expect_actors` actors have joined.
    #[arg(long, default_value_t = 100)]
    pub steps: u64,
    /// Wait until this many actors have joined before counting steps.
    #[arg(long, default_value_t = 1)]
    pub expect_actors: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long)]
    pub max_actors: Option<usize>,
    #[arg(long)]
    pub max_envs_per_actor: Option<usize>,
    /// Give up when a step is not complete after this many seconds.
    #[arg(long)]
    pub step_timeout_s: Option<u64>,
    /// Print `step N` to stdout every this many steps (tests watch it).
    #[arg(long, default_value_t = 10)]
    pub progress_every: u64,
    /// How the gather waits for frames: block, spin or hybrid.
    #[arg(long, default_value = "block")]
    pub wait: ::gather::WaitMode,
    /// hybrid: microseconds of polling before each step's wait sleeps.
    #[arg(long, default_value_t = 500)]
    pub spin_us: u64,
    /// Write the gather's statistics (sequence records included) as JSON.
    #[arg(long)]
    pub json: Option<std::path::PathBuf>,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum PolicyArg {
    Random,
    Scripted,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let mut cfg = GatherConfig::default();
    cfg.transport.prefix = args.prefix.clone();
    cfg.transport.run_id = args.run_id.clone();
    if let Some(v) = args.max_actors {
        cfg.transport.max_actors = v;
    }
    if let Some(v) = args.max_envs_per_actor {
        cfg.transport.max_envs_per_actor = v;
    }
    cfg.step_timeout_s = args.step_timeout_s;
    cfg.wait = args.wait;
    cfg.spin_us = args.spin_us;
    let mut gather = Gather::new(cfg).context("starting the gather loop")?;
    let mut policy: Box<dyn Policy> = match args.policy {
        PolicyArg::Random => Box::new(VocabularyPolicy::new(args.seed)),
        PolicyArg::Scripted => Box::new(ScriptedPolicy),
    };
    let mut stdout = std::io::stdout();
    writeln!(stdout, "ready")?;
    stdout.flush()?;
    let mut counted = 0;
    let mut live_actors = 0;
    let result = loop {
        if counted >= args.steps {
            break Ok(());
        }
        match gather.step_with(policy.as_mut()) {
            Ok(_) => {}
            // SIGTERM/SIGINT: a normal way to end an open-ended run.
            Err(::gather::GatherError::Terminated) => break Ok(()),
            Err(err) => break Err(err),
        }
        if gather.layout().len() != live_actors {
            live_actors = gather.layout().len();
            writeln!(stdout, "actors {live_actors}")?;
            stdout.flush()?;
        }
        if gather.layout().len() >= args.expect_actors || counted > 0 {
            counted += 1;
            if counted % args.progress_every.max(1) == 0 {
                writeln!(stdout, "step {counted}")?;
                stdout.flush()?;
            }
        }
    };
    let stats = gather.close();
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_vec_pretty(&stats)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    let mut lat: Vec<u64> = stats.latencies_ns.clone();
    lat.sort_unstable();
    let pct = |p: f64| {
        lat.get(((lat.len() as f64 - 1.0) * p) as usize)
            .copied()
            .unwrap_or(0) as f64
            / 1000.0
    };
    eprintln!(
        "gather: {} steps, {} frames, lost {}, duplicates {}, died {}, joined {}, latency p50 {:.1} us p99 {:.1} us",
        stats.steps, stats.frames_accepted, stats.frames_lost, stats.dropped_duplicate, stats.actors_died, stats.actors_joined, pct(0.5), pct(0.99)
    );
    result.context("gather loop")?;
    Ok(())
}
