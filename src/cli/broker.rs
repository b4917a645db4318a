//! `askact broker`: the reward-broker role (judge service for the actors, MCAP episode logs).

use std::path::PathBuf;

use ::broker::judge::JudgeMode;
use ::broker::mcap_log::FrameFormat;
use ::broker::BrokerConfig;
use anyhow::Context;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// A TOML file holding a `BrokerConfig` (flags below override it).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// iceoryx2 prefix of the run.
    #[arg(long)]
    pub prefix: Option<String>,
    #[arg(long)]
    pub run_id: Option<String>,
    /// oracle, openai or both.
    #[arg(long, value_parser = parse_mode)]
    pub judge: Option<JudgeMode>,
    /// An OpenAI-compatible server base URL (repeat for several).
    #[arg(long = "server")]
    pub servers: Vec<String>,
    /// Directory of the MCAP episode logs.
    #[arg(long)]
    pub mcap_dir: Option<PathBuf>,
    /// Log every Nth episode (0 = none).
    #[arg(long)]
    pub log_every: Option<u64>,
    /// No MCAP logging (the broker then subscribes to nothing).
    #[arg(long)]
    pub no_mcap: bool,
    /// How frames are logged: raw (foxglove.RawImage) or png (foxglove.CompressedImage).
    #[arg(long, value_parser = parse_frame_format)]
    pub frame_format: Option<FrameFormat>,
    /// Leave wall-clock fields (judge latencies) out of the logs, so identical runs log
    /// identical bytes.
    #[arg(long)]
    pub no_wall_clock: bool,
    /// Write the broker's counters as JSON here.
    #[arg(long)]
    pub stats: Option<PathBuf>,
}

fn parse_frame_format(text: &str) -> Result<FrameFormat, String> {
    serde_json::from_value(serde_json::Value::String(text.to_string()))
        .map_err(|_| format!("unknown frame format {text:?} (raw, png)"))
}

fn parse_mode(text: &str) -> Result<JudgeMode, String> {
    serde_json::from_value(serde_json::Value::String(text.to_string()))
        .map_err(|_| format!("unknown judge mode {text:?} (oracle, openai, both)"))
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let mut cfg = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            toml::from_str::<BrokerConfig>(&text)
                .with_context(|| format!("parsing {} as a broker config", path.display()))?
        }
        None => BrokerConfig::default(),
    };
    if let Some(prefix) = args.prefix {
        cfg.transport.prefix = prefix;
    }
    if let Some(run_id) = args.run_id {
        cfg.transport.run_id = run_id;
    }
    if let Some(mode) = args.judge {
        cfg.judge.mode = mode;
    }
    if !args.servers.is_empty() {
        cfg.judge.openai.servers = args.servers;
    }
    if let Some(dir) = args.mcap_dir {
        cfg.mcap.dir = dir;
    }
    if let Some(n) = args.log_every {
        cfg.mcap.every_nth_episode = n;
    }
    if args.no_mcap {
        cfg.mcap.enabled = false;
    }
    if let Some(format) = args.frame_format {
        cfg.mcap.frame_format = format;
    }
    if args.no_wall_clock {
        cfg.mcap.wall_clock_fields = false;
    }
    if let Some(stats) = args.stats {
        cfg.stats_path = Some(stats);
    }
    let summary = ::broker::run(cfg).context("broker")?;
    tracing::info!(
        requests = summary.requests_received,
        answered = summary.responses_sent,
        fallbacks = summary.judge.fallbacks,
        "broker done"
    );
    Ok(())
}
