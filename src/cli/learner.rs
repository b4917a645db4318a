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
    /// Resume from a checkpoint file, or the newest in a directory or run directory.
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
    /// Override one config value, e.g. `--set trainer.ppo.bc_coef=0.5` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let (mut table, origin) = match &args.config {
        Some(path) => crate::config::load_table(Some(path))?,
        None => (toml::Table::new(), "learner defaults".to_owned()),
    };
    for s in &args.set {
        crate::config::apply_set(&mut table, s)?;
    }
    let mut cfg: learner::LearnerConfig = crate::config::resolve(table, &origin)?;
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
    // The run directory keeps the config it ran with (file + --set + flags), as
    // learner.toml: under `askact train`, config.toml there is the whole run's.
    std::fs::create_dir_all(&cfg.run_dir)
        .with_context(|| format!("creating {}", cfg.run_dir.display()))?;
    let resolved = cfg.run_dir.join("learner.toml");
    let text = toml::to_string_pretty(&cfg).context("serialising the resolved config")?;
    std::fs::write(
        &resolved,
        format!("# Resolved learner config ({origin} + --set + flags).\n{text}"),
    )
    .with_context(|| format!("writing {}", resolved.display()))?;
    let summary = learner::run(cfg).context("learner")?;
    println!("{}", serde_json::to_string(&summary)?);
    Ok(())
}
