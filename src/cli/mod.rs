//! Argument parsing and dispatch: one module per subcommand, each calling a library.

use clap::{Parser, Subcommand};

mod probe_shm;
mod tokenize;

#[derive(Debug, Parser)]
#[command(name = "askact", version, about = "Training system for robots that ask for help (Ask-to-Act)")]
pub struct Cli {
    /// More log output (-v debug, -vv trace); RUST_LOG overrides.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    pub verbose: u8,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Print the Qwen2 token ids and pieces of a text (debug prompts and action strings).
    Tokenize(tokenize::Args),
    /// Pass one sample through iceoryx2 shared memory (a setup check and test role).
    #[command(hide = true)]
    ProbeShm(probe_shm::Args),
}

pub fn dispatch(command: Command) -> anyhow::Result<()> {
    match command {
        Command::Tokenize(args) => tokenize::run(args),
        Command::ProbeShm(args) => probe_shm::run(args),
    }
}

pub fn init_tracing(verbose: u8) {
    let default = match verbose {
        0 => "info",
        1 => "debug",
        _ => "trace",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    // Logs go to stderr so stdout stays clean for tables and JSON.
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}
