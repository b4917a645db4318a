//! `askact learner`: the learner process role (PPO on the actors' envs, or the
//! toy task with `--toy`).

use std::path::PathBuf;

use anyhow::Context;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// A TOML file holding a `learner::LearnerConfig` (defaults otherwise).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Run directory (TensorBoard events, metrics.jsonl, checkpoints).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// Stop after this many PPO updates (0 = until stopped).
    #[arg(long)]
    pub updates: Option<u64>,
    /// Train on the in-process nav toy task with this many envs instead.
    #[arg(long)]
    pub toy: Option<usize>,
    /// Resume from a checkpoint.
    #[arg(long)]
    pub resume: Option<PathBuf>,
    /// Stay on the CPU even when CUDA is present.
    #[arg(long)]
    pub cpu: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let mut cfg: learner::LearnerConfig = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))?
        }
        None => learner::LearnerConfig::default(),
    };
    if let Some(dir) = args.run_dir {
        cfg.run_dir = dir;
    }
    if let Some(n) = args.updates {
        cfg.total_updates = n;
    }
    if let Some(n_envs) = args.toy {
        cfg.source = learner::run::EnvSource::Toy {
            n_envs,
            seed: cfg.trainer.seed,
        };
    }
    if args.resume.is_some() {
        cfg.resume = args.resume;
    }
    if args.cpu {
        cfg.cuda = false;
    }
    let summary = learner::run(cfg).context("learner")?;
    println!("{}", serde_json::to_string(&summary)?);
    Ok(())
}
