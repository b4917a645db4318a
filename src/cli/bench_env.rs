//! `askact bench-env --no-render`: env logic steps per second on one core.

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Logic only (the only mode this subcommand has; rendering is benchmarked elsewhere).
    #[arg(long)]
    pub no_render: bool,
    #[arg(long, default_value = "train")]
    pub split: sim::Split,
    #[arg(long, default_value_t = 200)]
    pub episodes: usize,
    #[arg(long, default_value_t = 5)]
    pub rounds: u32,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = sim::SimConfig::default();
    let r = sim::bench::bench_env(args.split, args.episodes, args.rounds, args.seed, &cfg)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        println!(
            "env logic (no render), one thread: {} episodes x {} rounds, {} steps",
            r.episodes, r.rounds, r.steps
        );
        println!("  steps/s            {:>12.0}", r.steps_per_second);
        println!("  env builds/s       {:>12.0}", r.builds_per_second);
        println!(
            "  steps/s w/ resets  {:>12.0}  (ratio {:.2}x)",
            r.steps_per_second_with_resets, r.reset_overhead_ratio
        );
        println!("  mean episode steps {:>12.1}", r.mean_episode_steps);
        println!(
            "  cold env builds/s  {:>12.0}  (physics settle not cached)",
            r.cold_builds_per_second
        );
    }
    Ok(())
}
