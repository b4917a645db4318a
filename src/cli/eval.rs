//! `askact eval`: SR/ARS/QR of a policy per split and task type, in the paper's Table 1
//! layout, with an optional JSON file of every number.

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::eval::{self, EvalArgs, EvalReport, PolicyChoice, ReactConfig, SplitChoice};

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PolicyArg {
    Random,
    Expert,
    /// The cloning teacher: searches as a policy must, then acts as `expert`.
    Explorer,
    React,
}

#[derive(Debug, clap::Args)]
pub struct Args {
    /// train, unseen_scenes, unseen_tasks, or all (both evaluation splits).
    #[arg(long)]
    pub split: SplitChoice,
    /// Episodes per split.
    #[arg(long, default_value_t = 500)]
    pub episodes: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Write every number (per split, per task type, failures) as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
    #[arg(long, value_enum, default_value_t = PolicyArg::Expert, conflicts_with = "checkpoint")]
    pub policy: PolicyArg,
    /// A checkpoint file, or a directory (its newest checkpoint), instead of --policy.
    /// Give its run's config too (`--config`): the world and `[sim.view]` it was trained with.
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// OpenAI-compatible server for --policy react (base URL or .../v1/chat/completions).
    #[arg(long)]
    pub endpoint: Option<String>,
    /// Model name sent to the endpoint.
    #[arg(long, default_value = "gpt-4o")]
    pub model: String,
    /// zero-shot-full, few-shot-full, few-shot-partial or som-vision.
    #[arg(long, default_value = "few-shot-partial")]
    pub react_variant: eval::ReactVariant,
    /// Seconds per policy request.
    #[arg(long, default_value_t = 60)]
    pub request_timeout_s: u64,
    /// Frame size of som-vision (H x W): 128x128, 224x224 or 480x640.
    #[arg(long, default_value = "480x640")]
    pub frame_size: String,
    /// som-vision: also save every frame sent to the model as PNG in this directory.
    #[arg(long)]
    pub save_frames: Option<PathBuf>,
    /// Retries per policy request (connection errors, timeouts, 429, 5xx).
    #[arg(long, default_value_t = 2)]
    pub max_retries: u32,
    /// World settings (a sim::SimConfig TOML file); defaults otherwise.
    #[arg(long, conflicts_with = "config")]
    pub sim_config: Option<PathBuf>,
    /// An `askact train` config (or a run's config.toml): evaluate on its `[sim]` world.
    #[arg(long)]
    pub config: Option<PathBuf>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let sim_cfg = match (&args.sim_config, &args.config) {
        (Some(path), _) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))?
        }
        (None, Some(path)) => {
            let run: crate::run_config::RunConfig = crate::config::load(Some(path), &[])?;
            run.sim
        }
        (None, None) => sim::SimConfig::default(),
    };
    let policy = match (&args.checkpoint, args.policy) {
        (Some(dir), _) => PolicyChoice::Checkpoint(dir.clone()),
        (None, PolicyArg::Random) => PolicyChoice::Random,
        (None, PolicyArg::Expert) => PolicyChoice::Expert,
        (None, PolicyArg::Explorer) => PolicyChoice::Explorer,
        (None, PolicyArg::React) => {
            let endpoint = args
                .endpoint
                .as_deref()
                .context("--policy react needs --endpoint URL (an OpenAI-compatible server)")?;
            let mut cfg = ReactConfig::new(endpoint, &args.model, args.react_variant);
            cfg.request_timeout_s = args.request_timeout_s;
            cfg.max_retries = args.max_retries;
            cfg.render = render::RenderConfig::preset(&args.frame_size).context("--frame-size")?;
            if let Some(dir) = &args.save_frames {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("creating --save-frames {}", dir.display()))?;
            }
            cfg.frames_dir = args.save_frames.clone();
            cfg.api_key = std::env::var("OPENAI_API_KEY")
                .ok()
                .filter(|k| !k.is_empty());
            PolicyChoice::React(cfg)
        }
    };
    let report = eval::run(EvalArgs {
        split: args.split,
        episodes: args.episodes,
        seed: args.seed,
        policy,
        sim: sim_cfg,
        progress: std::io::stderr().is_terminal(),
    })
    .context("evaluation failed")?;
    print_report(&report)?;
    if let Some(path) = &args.json {
        write_json(path, &report)?;
    }
    Ok(())
}

fn print_report(report: &EvalReport) -> anyhow::Result<()> {
    let text = format!(
        "{} episodes per split, seed {}\n\n{}\n{}\n{}",
        report.episodes_per_split,
        report.seed,
        eval::table::table1(report),
        eval::table::per_task(report),
        eval::table::failures_line(report)
    );
    match std::io::stdout().lock().write_all(text.as_bytes()) {
        // A closed pipe (`| head`) is the reader's choice, not an error.
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => {
            Err(e).context("writing the tables to stdout")
        }
        _ => Ok(()),
    }
}

pub fn write_json(path: &Path, report: &EvalReport) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(report).context("encoding the report as JSON")?;
    std::fs::write(path, text + "\n").with_context(|| format!("writing {}", path.display()))
}

/// The eval table at the end of training (the launcher calls this): plays `episodes`
/// episodes of both evaluation splits with `policy` and prints Table 1 and the
/// per-task table to stdout.
pub fn final_table_for(
    episodes: usize,
    seed: u64,
    sim_cfg: &sim::SimConfig,
    policy: PolicyChoice,
) -> anyhow::Result<EvalReport> {
    let report = eval::run(EvalArgs {
        split: SplitChoice::AllEval,
        episodes,
        seed,
        policy,
        sim: sim_cfg.clone(),
        progress: std::io::stderr().is_terminal(),
    })
    .context("final evaluation failed")?;
    print_report(&report)?;
    Ok(report)
}
