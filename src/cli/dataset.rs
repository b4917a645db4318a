//! `askact dataset generate|stats`: episode files for the Ask-to-Act world.

use std::path::PathBuf;

use anyhow::Context;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub command: DatasetCommand,
}

#[derive(Debug, clap::Subcommand)]
pub enum DatasetCommand {
    /// Generate episodes as JSON Lines (gzipped if FILE ends in .gz).
    Generate {
        /// train, unseen_scenes or unseen_tasks.
        #[arg(long)]
        split: sim::Split,
        #[arg(long, default_value_t = 1000)]
        episodes: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long)]
        out: PathBuf,
    },
    /// Counts per task type, K histogram, instance-count histogram.
    Stats {
        file: PathBuf,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = sim::SimConfig::default();
    match args.command {
        DatasetCommand::Generate {
            split,
            episodes,
            seed,
            out,
        } => {
            let specs = sim::generate_episodes(split, episodes, seed, &cfg)
                .with_context(|| format!("generating {episodes} {} episodes", split.as_str()))?;
            sim::dataset::write_episodes(&out, &specs)?;
            eprintln!("wrote {} episodes to {}", specs.len(), out.display());
        }
        DatasetCommand::Stats { file, json } => {
            let specs = sim::dataset::read_episodes(&file, None)?;
            let stats = sim::stats::DatasetStats::from_episodes(&specs);
            if json {
                println!("{}", serde_json::to_string_pretty(&stats)?);
            } else {
                print!("{}", stats.to_text());
            }
        }
    }
    Ok(())
}
