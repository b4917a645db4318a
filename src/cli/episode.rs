//! `askact episode solve FILE.json`: K and one optimal question sequence.

use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub command: EpisodeCommand,
}

#[derive(Debug, clap::Subcommand)]
pub enum EpisodeCommand {
    /// Print K and an optimal question sequence (with the oracle's answers) for one episode.
    Solve {
        /// A single episode (JSON object; pretty-printed is fine) or a JSON Lines file (first line).
        file: PathBuf,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = sim::SimConfig::default();
    match args.command {
        EpisodeCommand::Solve { file, json } => {
            let spec = sim::dataset::read_single_episode(&file, &cfg)?;
            let env = sim::Env::new(&spec, &cfg)?;
            let per_slot = sim::solver::slot_ks(env.oracle_state())?;
            let sequence = sim::solver::optimal_sequence(env.oracle_state());
            if json {
                let slots: Vec<serde_json::Value> = env
                    .oracle_state()
                    .slots
                    .iter()
                    .zip(&per_slot)
                    .map(|(s, k)| serde_json::json!({"kind": s.kind, "category": s.category, "hypotheses": s.hypotheses.len(), "k": k}))
                    .collect();
                let seq: Vec<serde_json::Value> = sequence
                    .iter()
                    .map(|(q, a)| serde_json::json!({"question": q, "answer": a}))
                    .collect();
                let out = serde_json::json!({"episode_id": spec.episode_id, "k": env.k(), "slots": slots, "questions": seq});
                println!("{}", serde_json::to_string_pretty(&out)?);
            } else {
                println!("episode {}: {}", spec.episode_id, spec.instruction);
                println!("K = {}", env.k());
                for (s, k) in env.oracle_state().slots.iter().zip(&per_slot) {
                    println!(
                        "  slot {:?} {}: {} hypotheses, K {k}",
                        s.kind,
                        s.category,
                        s.hypotheses.len()
                    );
                }
                for (i, (q, a)) in sequence.iter().enumerate() {
                    println!("{}. ask({q})  ->  {a}", i + 1);
                }
            }
        }
    }
    Ok(())
}
