//! `askact replay FILE.mcap`: an episode log's timeline (the default), `--info` (channels,
//! schemas, counts), `--frames DIR` / `--gif FILE` (what the robot saw) and `--verify`
//! (re-simulate and compare bit for bit). The work is in `broker::mcap_log::replay`.

use std::path::PathBuf;

use anyhow::Context;
use broker::mcap_log::{replay, summarize};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// An episode log written by the broker (`RUN_DIR/episodes/*.mcap`).
    pub file: PathBuf,
    /// Channels, schemas, message counts and metadata (also of a file torn by a crash).
    #[arg(long)]
    pub info: bool,
    /// Write every frame as DIR/frame-SSSS.png (SSSS: the episode step).
    #[arg(long, value_name = "DIR")]
    pub frames: Option<PathBuf>,
    /// Write the frames as one looping GIF.
    #[arg(long, value_name = "FILE")]
    pub gif: Option<PathBuf>,
    /// Re-simulate from the logged spec and actions (questions answered with the logged
    /// verdicts) and check every frame and step record bit for bit; exits non-zero at the
    /// first mismatch, naming the step and field.
    #[arg(long)]
    pub verify: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if args.info {
        let summary = summarize(&args.file)?;
        println!("{summary}");
    }
    let wants_episode = !args.info || args.frames.is_some() || args.gif.is_some() || args.verify;
    if !wants_episode {
        return Ok(());
    }
    let log = replay::read_episode(&args.file)?;
    if !args.info && args.frames.is_none() && args.gif.is_none() && !args.verify {
        print!("{}", replay::timeline(&log));
    }
    if let Some(dir) = &args.frames {
        let paths = replay::export_frames(&log, dir)
            .with_context(|| format!("exporting frames to {}", dir.display()))?;
        println!("wrote {} frames to {}", paths.len(), dir.display());
    }
    if let Some(path) = &args.gif {
        replay::export_gif(&log, path).with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {} frames to {}", log.frames.len(), path.display());
    }
    if args.verify {
        let report =
            replay::verify(&log).with_context(|| format!("verifying {}", args.file.display()))?;
        print!("{report}");
        if let Some(mismatch) = &report.mismatch {
            anyhow::bail!("{} does not reproduce: {mismatch}", args.file.display());
        }
        if let Some(reason) = &report.torn {
            anyhow::bail!(
                "{} is torn ({reason}): {} steps reproduce, the rest is missing",
                args.file.display(),
                report.steps_checked
            );
        }
    }
    Ok(())
}
