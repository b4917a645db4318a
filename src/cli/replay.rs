//! `askact replay FILE.mcap --info`: what an episode log holds (channels, schemas,
//! message counts, metadata), also for files torn by a crash.

use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// An episode log written by the broker (`RUN_DIR/episodes/*.mcap`).
    pub file: PathBuf,
    /// Channels, schemas and message counts; also what a bare `replay FILE` prints.
    #[arg(long)]
    pub info: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    // --info is the one view there is, so it is also the default.
    let _ = args.info;
    let summary = broker::mcap_log::summarize(&args.file)?;
    println!("{summary}");
    Ok(())
}
