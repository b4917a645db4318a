//! `askact play`: a terminal REPL for one episode; a person types the actions.

use std::io::{BufRead, IsTerminal, Write};
use std::path::PathBuf;

use anyhow::Context;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Play the first episode of this file instead of a generated one.
    #[arg(long)]
    pub episode: Option<PathBuf>,
    #[arg(long, default_value = "train")]
    pub split: sim::Split,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Which generated episode (task types cycle with the index).
    #[arg(long, default_value_t = 0)]
    pub index: usize,
}

const HELP: &str = "actions: nav(R) pick(O) place(R) open(R) close(R) ask(QUESTION) stop()\n\
commands: :actions (list valid actions)  :expert (the expert's hint)  :obs  :help  :quit";

pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = sim::SimConfig::default();
    let spec = match &args.episode {
        Some(path) => sim::dataset::read_single_episode(path, &cfg)?,
        None => {
            let specs = sim::generate_episodes(args.split, args.index + 1, args.seed, &cfg)
                .context("generating the episode")?;
            specs.into_iter().last().context("no episode generated")?
        }
    };
    let mut env = sim::Env::new(&spec, &cfg)?;
    let interactive = std::io::stdin().is_terminal();
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "episode {} ({}, {}), K = {}, budget {}",
        spec.episode_id,
        spec.split.as_str(),
        spec.task_type.as_str(),
        env.k(),
        env.budget()
    )?;
    writeln!(out, "{HELP}\n")?;
    writeln!(out, "{}", env.observation_text())?;
    let stdin = std::io::stdin();
    let mut lines = stdin.lock().lines();
    while !env.is_done() {
        if interactive {
            write!(out, "> ")?;
            out.flush()?;
        }
        let Some(line) = lines.next() else { break };
        let line = line.context("reading stdin")?;
        let line = line.trim();
        match line {
            "" => continue,
            ":quit" | ":q" => break,
            ":help" => writeln!(out, "{HELP}")?,
            ":obs" => writeln!(out, "{}", env.observation_text())?,
            ":expert" => writeln!(out, "expert: {}", env.expert_action())?,
            ":actions" => {
                for a in env.valid_actions() {
                    writeln!(out, "  {a}")?;
                }
            }
            action => {
                let o = env.step_with_oracle(action);
                writeln!(out, "{}  (reward {:+.3})", o.message, o.reward)?;
                if let Some(a) = &o.answer {
                    writeln!(out, "user: {a}")?;
                }
                if !o.done {
                    writeln!(out, "\n{}", env.observation_text())?;
                }
            }
        }
    }
    let m = env.metrics();
    writeln!(
        out,
        "\nepisode over: success {}  steps {}  return {:.3}",
        m.success, m.steps, m.episode_return
    )?;
    writeln!(
        out,
        "questions {} (relevant {}, irrelevant {}), K {}  ARS {:.3}  QR {:.3}",
        m.questions, m.q_relevant, m.q_irrelevant, m.k, m.ars, m.qr
    )?;
    writeln!(
        out,
        "subgoals {}/{}  invalid actions {}",
        m.subgoals_achieved, m.subgoals_total, m.invalid_actions
    )?;
    Ok(())
}
