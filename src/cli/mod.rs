//! Argument parsing and dispatch: one module per subcommand, each calling a library.

use clap::{Parser, Subcommand};

mod actor;
mod bench;
mod bench_broker;
mod bench_chaos;
mod bench_e2e;
mod bench_env;
mod bench_learner;
mod bench_render;
mod bench_report;
mod bench_transport;
mod broker;
mod dataset;
mod episode;
mod eval;
mod gather;
mod judge_serve;
mod learner;
mod play;
mod probe_shm;
mod render;
mod render_scene;
mod replay;
mod tokenize;
mod train;

#[derive(Debug, Parser)]
#[command(
    name = "askact",
    version,
    about = "Training system for robots that ask for help (Ask-to-Act)"
)]
pub struct Cli {
    /// More log output (-v debug, -vv trace); RUST_LOG overrides.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    pub verbose: u8,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Train: start the broker, the learner and N actors, supervise them, print the eval table.
    Train(train::Args),
    /// The reward broker: judges the actors' questions (oracle or OpenAI-compatible servers) and logs episodes to MCAP.
    Broker(broker::Args),
    /// Benchmarks with same-run baselines: one report (Markdown, JSON, SVG plot) for one target or all.
    Bench(bench::Args),
    /// Benchmark the reward broker against judge-serve servers (direct-HTTP baseline in the same run).
    BenchBroker(bench_broker::Args),
    /// Serve an OpenAI-compatible judge answered by the exact oracle (tests, benches, no-GPU runs).
    JudgeServe(judge_serve::Args),
    /// Print the Qwen2 token ids and pieces of a text (debug prompts and action strings).
    Tokenize(tokenize::Args),
    /// Benchmark the learner: inference steps/s, PPO-update seconds, trie vs full-vocab logits.
    BenchLearner(bench_learner::Args),
    /// Evaluate a policy (random, expert, ReAct LLM baselines): SR/ARS/QR in the paper's Table 1 layout.
    Eval(eval::Args),
    /// Run the learner: policy inference for every env and PPO updates.
    Learner(learner::Args),
    /// Run one env-actor process: M envs publishing frames over iceoryx2.
    Actor(actor::Args),
    /// The learner's gather loop with a model-free policy (transport test role).
    #[command(hide = true)]
    Gather(gather::Args),
    /// Benchmark the frame transport against copying baselines.
    BenchTransport(bench_transport::Args),
    /// Generate episode files or print their statistics.
    Dataset(dataset::Args),
    /// Solve one episode: K and an optimal question sequence.
    Episode(episode::Args),
    /// Play one episode in the terminal (you type the actions).
    Play(play::Args),
    /// Env logic steps per second on one core (no rendering).
    BenchEnv(bench_env::Args),
    /// Renderer frames/s per core and CPU-ms/frame, single and batched, readback share.
    BenchRender(bench_render::Args),
    /// Inspect an MCAP episode log: channels, schemas, message counts.
    Replay(replay::Args),
    /// Render what the robot sees in a generated episode to a PNG.
    Render(render::Args),
    /// Render the built-in demo room to a PNG.
    RenderScene(render_scene::Args),
    /// Pass one sample through iceoryx2 shared memory (a setup check and test role).
    #[command(hide = true)]
    ProbeShm(probe_shm::Args),
}

pub fn dispatch(command: Command) -> anyhow::Result<()> {
    match command {
        Command::Train(args) => train::run(args),
        Command::Bench(args) => bench::run(args),
        Command::BenchBroker(args) => bench_broker::run(args),
        Command::Broker(args) => broker::run(args),
        Command::JudgeServe(args) => judge_serve::run(args),
        Command::Tokenize(args) => tokenize::run(args),
        Command::BenchLearner(args) => bench_learner::run(args),
        Command::Learner(args) => learner::run(args),
        Command::Eval(args) => eval::run(args),
        Command::BenchRender(args) => bench_render::run(args),
        Command::RenderScene(args) => render_scene::run(args),
        Command::Render(args) => render::run(args),
        Command::Replay(args) => replay::run(args),
        Command::ProbeShm(args) => probe_shm::run(args),
        Command::Dataset(args) => dataset::run(args),
        Command::Episode(args) => episode::run(args),
        Command::Play(args) => play::run(args),
        Command::BenchEnv(args) => bench_env::run(args),
        Command::Actor(args) => actor::run(args),
        Command::Gather(args) => gather::run(args),
        Command::BenchTransport(args) => bench_transport::run(args),
    }
}

/// The error and its causes on one line, as `{:#}` prints them, less any cause that the message
/// before it already ends with (many library errors end their text with `: {source}`).
pub fn error_report(err: &anyhow::Error) -> String {
    let mut text = String::new();
    let mut last = String::new();
    for cause in err.chain() {
        let message = cause.to_string();
        if !last.is_empty() && last.ends_with(&message) {
            continue;
        }
        if !text.is_empty() {
            text.push_str(": ");
        }
        text.push_str(&message);
        last = message;
    }
    text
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

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, thiserror::Error)]
    #[error("opening the renderer: {source}")]
    struct Quoting {
        source: std::io::Error,
    }

    #[test]
    fn error_report_names_each_cause_once() {
        let io = std::io::Error::other("no adapter");
        let err = anyhow::Error::new(Quoting { source: io }).context("render benchmark");
        assert_eq!(
            format!("{err:#}"),
            "render benchmark: opening the renderer: no adapter: no adapter"
        );
        assert_eq!(
            error_report(&err),
            "render benchmark: opening the renderer: no adapter"
        );
        let plain = anyhow::anyhow!("bad config").context("loading run.toml");
        assert_eq!(error_report(&plain), "loading run.toml: bad config");
        // A cause quoted elsewhere than at the end of its parent's message stays.
        let mid = anyhow::anyhow!("timed out").context("connect timed out twice");
        assert_eq!(error_report(&mid), "connect timed out twice: timed out");
    }
}
