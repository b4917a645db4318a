//! `askact actor`: one env-actor process (M envs publishing frames over iceoryx2).

use actors::{ActorConfig, EnvKind, JudgeMode};
use anyhow::Context;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// TOML file with an ActorConfig; flags below override it.
    #[arg(long)]
    pub config: Option<std::path::PathBuf>,
    /// iceoryx2 prefix isolating the run's shared memory.
    #[arg(long)]
    pub prefix: Option<String>,
    #[arg(long)]
    pub run_id: Option<String>,
    #[arg(long)]
    pub actor_id: Option<u32>,
    #[arg(long)]
    pub envs: Option<u32>,
    #[arg(long)]
    pub height: Option<u32>,
    #[arg(long)]
    pub width: Option<u32>,
    #[arg(long)]
    pub seed: Option<u64>,
    #[arg(long, value_enum)]
    pub judge: Option<JudgeArg>,
    /// The real world + renderer, or the cheap synthetic stand-in.
    #[arg(long, value_enum)]
    pub env: Option<EnvArg>,
    /// Stop after this many env steps in total.
    #[arg(long)]
    pub max_steps: Option<u64>,
    #[arg(long)]
    pub max_actors: Option<usize>,
    #[arg(long)]
    pub max_envs_per_actor: Option<usize>,
    /// The Qwen2 tokenizer.json whose token ids go on the wire (default: the one
    /// `scripts/setup` writes to assets/qwen2/).
    #[arg(long)]
    pub tokenizer: Option<std::path::PathBuf>,
    /// Claim this wire layout version (test hook for the mismatch check).
    #[arg(long, hide = true)]
    pub fake_layout_version: Option<u32>,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum EnvArg {
    Sim,
    Synthetic,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum JudgeArg {
    Broker,
    Oracle,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let mut cfg: ActorConfig = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))?
        }
        None => ActorConfig::default(),
    };
    if let Ok(v) = std::env::var(crate::supervise::RESTARTS_ENV) {
        cfg.restarts = v
            .parse()
            .with_context(|| format!("{}={v} is not a count", crate::supervise::RESTARTS_ENV))?;
    }
    if let Some(v) = args.prefix {
        cfg.transport.prefix = v;
    }
    if let Some(v) = args.run_id {
        cfg.transport.run_id = v;
    }
    if let Some(v) = args.max_actors {
        cfg.transport.max_actors = v;
    }
    if let Some(v) = args.max_envs_per_actor {
        cfg.transport.max_envs_per_actor = v;
    }
    if let Some(v) = args.actor_id {
        cfg.actor_id = v;
    }
    if let Some(v) = args.envs {
        cfg.n_envs = v;
    }
    if let Some(v) = args.height {
        cfg.height = v;
    }
    if let Some(v) = args.width {
        cfg.width = v;
    }
    if let Some(v) = args.seed {
        cfg.seed = v;
    }
    if let Some(v) = args.max_steps {
        cfg.max_steps = Some(v);
    }
    if let Some(v) = args.tokenizer {
        cfg.tokenizer = Some(v);
    }
    if let Some(v) = args.fake_layout_version {
        cfg.layout_version_override = Some(v);
    }
    if let Some(e) = args.env {
        cfg.env = match e {
            EnvArg::Sim => EnvKind::Sim,
            EnvArg::Synthetic => EnvKind::Synthetic,
        };
    }
    if let Some(j) = args.judge {
        cfg.judge = match j {
            JudgeArg::Broker => JudgeMode::Broker,
            JudgeArg::Oracle => JudgeMode::Oracle,
        };
    }
    let actor_id = cfg.actor_id;
    let summary = actors::run(cfg).with_context(|| format!("actor {actor_id}"))?;
    println!("{}", serde_json::to_string(&summary)?);
    Ok(())
}
