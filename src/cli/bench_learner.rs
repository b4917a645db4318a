//! `askact bench-learner`: the learner's inference and PPO-update throughput, and
//! trie-gathered vs full-vocabulary logits, measured in one run.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Policy config: `tiny` or `llava-ov-0.5b`.
    #[arg(long, default_value = "tiny")]
    pub config: String,
    /// Env batch sizes to measure.
    #[arg(long, value_delimiter = ',', default_value = "8,24")]
    pub batch: Vec<usize>,
    /// Steps per env per rollout.
    #[arg(long, default_value_t = 24)]
    pub rollout_len: usize,
    /// Timed rounds (one rollout plus one PPO update) per path.
    #[arg(long, default_value_t = 4)]
    pub rounds: usize,
    /// Also time the earlier learner path (dense embedding gradients, a decoder row
    /// per step) in the same rounds, and print the speedup.
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    pub baseline: bool,
    /// Intra-op threads for torch.
    #[arg(long, default_value_t = 1)]
    pub threads: i32,
    /// Run on CUDA when available.
    #[arg(long)]
    pub cuda: bool,
    /// A tokenizer.json other than the Qwen2 one from setup.
    #[arg(long)]
    pub tokenizer: Option<PathBuf>,
    /// Also write the report as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    tch::set_num_threads(args.threads);
    let device = if args.cuda {
        tch::Device::cuda_if_available()
    } else {
        tch::Device::Cpu
    };
    let mut candidate = learner::train::TrainerConfig {
        policy: learner::policy::PolicyConfig::named(&args.config)?,
        ..Default::default()
    };
    candidate.ppo.rollout_len = args.rollout_len;
    // The CPU configs' learner path (configs/default.toml, configs/small.toml).
    candidate.ppo.minibatch_by_env = true;
    candidate.ppo.lazy_embedding = true;
    let spec = learner::bench::BenchSpec {
        baseline: args.baseline.then(|| candidate.todays_path()),
        candidate,
        batches: args.batch.clone(),
        actions: learner::bench::synthetic_actions(),
        rounds: args.rounds,
        shape: learner::bench::EpisodeShape::default(),
    };
    let tokenizer = Arc::new(learner::tokenizer::Tokenizer::load_default(
        args.tokenizer.as_deref(),
    )?);
    let report =
        learner::bench::run(&spec, tokenizer, device).context("running the learner bench")?;
    println!(
        "learner bench: config {}, {} thread(s), device {device:?}, 1024² sgemm {:.1} GFLOP/s",
        report.config, report.threads, report.matmul_gflops
    );
    println!(
        "{:>6} {:>9} {:>10} {:>10} {:>10} {:>11} {:>7} {:>9} {:>9}",
        "batch",
        "path",
        "steps/s",
        "rollout s",
        "update s",
        "MFLOP/step",
        "MFU",
        "tok/step",
        "speedup"
    );
    for b in &report.batches {
        let rows = std::iter::once(("this", &b.candidate, b.speedup))
            .chain(b.baseline.iter().map(|p| ("earlier", p, None)));
        for (name, p, speedup) in rows {
            println!(
                "{:>6} {:>9} {:>10.1} {:>10.3} {:>10.3} {:>11.1} {:>6.1}% {:>9.2} {:>9}",
                b.batch,
                name,
                p.steps_per_s,
                p.rollout_s,
                p.update_s,
                p.flops_per_env_step / 1e6,
                p.mfu * 100.0,
                p.decode_tokens_per_step,
                speedup.map_or(String::new(), |x| format!("{x:.2}x"))
            );
        }
    }
    println!(
        "logits per decoded token (vocab {}):",
        report.logits.first().map_or(0, |l| l.vocab)
    );
    println!(
        "{:>6} {:>8} {:>14} {:>14} {:>8}",
        "batch", "allowed", "gathered us", "full us", "ratio"
    );
    for l in &report.logits {
        println!(
            "{:>6} {:>8} {:>14.2} {:>14.2} {:>7.1}x",
            l.batch,
            l.allowed_tokens,
            l.gathered_us_per_token,
            l.full_vocab_us_per_token,
            l.speedup
        );
    }
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
