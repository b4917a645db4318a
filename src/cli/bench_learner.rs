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
    let policy = learner::policy::PolicyConfig::named(&args.config)?;
    let tokenizer = Arc::new(learner::tokenizer::Tokenizer::load_default(
        args.tokenizer.as_deref(),
    )?);
    let report = learner::bench::run(&policy, tokenizer, &args.batch, args.rollout_len, device)
        .context("running the learner bench")?;
    println!(
        "learner bench: config {}, {} thread(s), device {device:?}",
        report.config, report.threads
    );
    println!(
        "{:>6} {:>14} {:>12} {:>14} {:>16} {:>8}",
        "batch", "infer steps/s", "tokens/step", "PPO update s", "packed update s", "ratio"
    );
    for b in &report.batches {
        println!(
            "{:>6} {:>14.1} {:>12.2} {:>14.3} {:>16.3} {:>7.2}x",
            b.batch,
            b.inference_steps_per_s,
            b.decode_tokens_per_step,
            b.ppo_update_s,
            b.ppo_update_packed_s,
            b.packed_speedup
        );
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
