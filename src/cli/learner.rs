//! `askact learner`: the learner process role (PPO on the actors' envs, the
//! in-process sim world, or the toy task with `--toy`), and `--eval-checkpoint`
//! for held-out success of a trained checkpoint on the sim world.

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
    /// Do not train: evaluate this checkpoint (file or directory) greedily on the
    /// sim source's evaluation split and print the summary as JSON.
    #[arg(long)]
    pub eval_checkpoint: Option<PathBuf>,
    /// With --eval-checkpoint: this many episodes (default: the config's eval_episodes).
    #[arg(long)]
    pub eval_episodes: Option<usize>,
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
    if let Some(path) = &args.eval_checkpoint {
        if let (Some(n), learner::run::EnvSource::Sim(s)) = (args.eval_episodes, &mut cfg.source) {
            s.eval_episodes = n;
        }
        let summary = learner::run::evaluate_checkpoint(&cfg, path)
            .with_context(|| format!("evaluating {}", path.display()))?;
        println!("{}", serde_json::to_string(&summary)?);
        return Ok(());
    }
    let summary = learner::run(cfg).context("learner")?;
    println!("{}", serde_json::to_string(&summary)?);
    Ok(())
}
