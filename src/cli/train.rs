//! `askact train`: resolves the config, lays out the run directory, starts the broker,
//! the learner and N actors as children of this binary, supervises them, shows
//! progress, and ends with the eval table.

use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};

use crate::run_config::{self, RunConfig};
use crate::supervise::{ChildSpec, Event, RestartPolicy, Supervisor};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// TOML config; the embedded configs/default.toml when omitted.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override one key, e.g. `--set train.total_steps=2000` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// Continue a run from its last checkpoint (its config.toml is the base).
    #[arg(long, value_name = "RUN_DIR")]
    pub resume: Option<PathBuf>,
    /// Skip the final evaluation table.
    #[arg(long)]
    pub no_eval: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let (cfg, run_dir) = resolve(&args)?;
    let layout = run_config::RunLayout::create(&run_dir)?;
    layout.write_config(&cfg)?;
    let run_id = run_config::fresh_run_id();
    let prefix = run_id.to_lowercase();
    let swept = shm_schema::sweep_run_resources(&prefix).context("cleaning stale shared memory")?;
    tracing::info!(run = %run_id, dir = %run_dir.display(), "starting ({swept:?})");
    let abandoned = shm_schema::sweep_abandoned_runs(shm_schema::ABANDONED_AFTER);
    if abandoned.runs_removed > 0 {
        tracing::info!(
            "removed {} shared-memory files of {} runs killed earlier ({} other runs kept)",
            abandoned.files_removed,
            abandoned.runs_removed,
            abandoned.runs_kept
        );
    }

    let _ = std::fs::remove_file(layout.root.join(learner::run::READY_FILE));
    let exe = std::env::current_exe().context("locating the askact binary")?;
    let mut sup = Supervisor::new(exe);
    let roles =
        run_config::write_role_configs(&cfg, &layout, &run_id, &prefix, args.resume.is_some())?;
    spawn_roles(&mut sup, &cfg, &roles, &layout)?;

    let interrupted = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register(signal_hook::consts::SIGINT, Arc::clone(&interrupted))
        .context("installing the SIGINT handler")?;
    signal_hook::flag::register(signal_hook::consts::SIGTERM, Arc::clone(&interrupted))
        .context("installing the SIGTERM handler")?;

    let mut progress = Progress::new(
        cfg.train.total_steps,
        layout.metrics_path(),
        layout.logs.join("broker_stats.json"),
    );
    let outcome = supervise(&mut sup, &interrupted, &mut progress, &layout);

    // The learner checkpoints on SIGINT; the broker closes its MCAP files on SIGINT.
    let killed = sup.stop(
        &["learner", "actor", "broker"],
        libc::SIGINT,
        Duration::from_secs(20),
    );
    progress.finish();
    let swept =
        shm_schema::sweep_run_resources(&prefix).context("cleaning shared memory at exit")?;
    tracing::debug!("exit sweep: {swept:?}");
    if !killed.is_empty() {
        tracing::warn!("had to SIGKILL: {}", killed.join(", "));
    }
    let restarts = sup.total_restarts();
    match outcome {
        Outcome::Failed(cause) => bail!("training stopped: {cause}"),
        Outcome::Interrupted => {
            eprintln!(
                "interrupted: checkpoint and episode logs are in {}",
                run_dir.display()
            );
            Ok(())
        }
        Outcome::Finished => {
            eprintln!(
                "finished: {} (actor restarts: {restarts})",
                run_dir.display()
            );
            if !args.no_eval {
                final_eval(&cfg, &layout)?;
            }
            Ok(())
        }
    }
}

/// `train.cpu_affinity`'s CPU sets: the learner's, and the broker's and actors'.
fn role_cpus(cfg: &RunConfig) -> (Option<Vec<usize>>, Option<Vec<usize>>) {
    if cfg.train.cpu_affinity == run_config::CpuAffinity::Off {
        return (None, None);
    }
    let allowed = crate::supervise::allowed_cpus();
    // The learner's torch threads: its setting, else libtorch's default.
    let threads = match cfg.learner.threads {
        0 => std::env::var("OMP_NUM_THREADS")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(allowed.len()),
        n => n,
    };
    match crate::supervise::split_cpus(&allowed, threads) {
        Some((learner, others)) => {
            tracing::info!(
                ?learner,
                ?others,
                "train.cpu_affinity = \"split\": CPUs per role"
            );
            (Some(learner), Some(others))
        }
        None => {
            tracing::warn!(
                cpus = allowed.len(),
                "train.cpu_affinity = \"split\" needs two CPUs; every role runs on every CPU"
            );
            (None, None)
        }
    }
}

/// The broker, then the learner (waiting until it is ready), then the actors.
fn spawn_roles(
    sup: &mut Supervisor,
    cfg: &RunConfig,
    roles: &run_config::RoleConfigs,
    layout: &run_config::RunLayout,
) -> anyhow::Result<()> {
    let (learner_cpus, others) = role_cpus(cfg);
    let role_args = |role: &str, file: &Path| -> Vec<std::ffi::OsString> {
        vec![role.into(), "--config".into(), file.as_os_str().to_owned()]
    };
    sup.spawn(ChildSpec {
        name: "broker".into(),
        args: role_args("broker", &roles.broker),
        env: vec![],
        policy: RestartPolicy::Essential,
        log_path: layout.logs.join("broker.log"),
        cpus: others.clone(),
    })?;
    sup.spawn(ChildSpec {
        name: "learner".into(),
        args: role_args("learner", &roles.learner),
        env: vec![],
        policy: RestartPolicy::Essential,
        log_path: layout.logs.join("learner.log"),
        cpus: learner_cpus,
    })?;
    wait_for_learner(sup, layout)?;
    for actor_id in 0..cfg.train.actors {
        let mut a = role_args("actor", &roles.actor);
        a.push("--actor-id".into());
        a.push(actor_id.to_string().into());
        sup.spawn(ChildSpec {
            name: format!("actor-{actor_id}"),
            args: a,
            env: vec![],
            policy: RestartPolicy::Restart {
                max_restarts: cfg.train.max_actor_restarts,
                initial_backoff: Duration::from_millis(cfg.train.restart_backoff_ms),
                max_backoff: Duration::from_secs(10),
            },
            log_path: layout.logs.join(format!("actor-{actor_id}.log")),
            cpus: others.clone(),
        })?;
    }
    Ok(())
}

/// Watches the roles until the learner finishes, an essential role stops or a signal
/// arrives, noting crashes and restarts on the progress line.
fn supervise(
    sup: &mut Supervisor,
    interrupted: &AtomicBool,
    progress: &mut Progress,
    layout: &run_config::RunLayout,
) -> Outcome {
    loop {
        if interrupted.load(Ordering::Relaxed) {
            break Outcome::Interrupted;
        }
        let mut fatal = None;
        for event in sup.poll() {
            match event {
                Event::EssentialExited {
                    name,
                    success,
                    status,
                } => {
                    if name == "learner" && success {
                        fatal.get_or_insert(Outcome::Finished);
                    } else {
                        fatal = Some(Outcome::Failed(format!(
                            "{name} stopped ({status}); see {}",
                            layout.logs.join(format!("{name}.log")).display()
                        )));
                    }
                }
                Event::Crashed { name, status, .. } => {
                    progress.note(&format!("{name} crashed ({status}); restarting"));
                }
                Event::Restarted { name, restarts } => {
                    progress.note(&format!("{name} restarted (restart #{restarts})"));
                }
                Event::GaveUp { name, status } => {
                    progress.note(&format!("{name} gave up after repeated crashes ({status})"));
                }
            }
        }
        progress.restarts = sup.total_restarts();
        progress.refresh();
        if let Some(outcome) = fatal {
            break outcome;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

enum Outcome {
    Finished,
    Interrupted,
    Failed(String),
}

fn resolve(args: &Args) -> anyhow::Result<(RunConfig, PathBuf)> {
    if let Some(dir) = &args.resume {
        let saved = dir.join("config.toml");
        if !saved.is_file() {
            bail!(
                "--resume {}: no config.toml there (is it a run directory?)",
                dir.display()
            );
        }
        let cfg: RunConfig = crate::config::load(Some(&saved), &args.sets)?;
        if let Some(base) = &args.config {
            let asked: RunConfig = crate::config::load(Some(base), &args.sets)?;
            let diff = run_config::incompatible_differences(&cfg, &asked);
            if !diff.is_empty() {
                bail!(
                    "--resume {}: the run was made with a different config:\n  {}",
                    dir.display(),
                    diff.join("\n  ")
                );
            }
        }
        let checkpoints = dir.join("checkpoints");
        let found = learner::retention::checkpoints(&checkpoints).unwrap_or_default();
        if found.is_empty() {
            bail!(
                "--resume {}: nothing to resume, no checkpoint in {} (the run stopped before \
                 its first one); start it again without --resume",
                dir.display(),
                checkpoints.display()
            );
        }
        return Ok((cfg, dir.clone()));
    }
    let cfg: RunConfig = crate::config::load(args.config.as_deref(), &args.sets)?;
    let dir = PathBuf::from(&cfg.run.dir);
    Ok((cfg, dir))
}

/// Follows the learner's `metrics.jsonl` and draws either a bar (terminal) or a plain
/// line every few seconds.
struct Progress {
    bar: Option<indicatif::ProgressBar>,
    metrics_path: PathBuf,
    reader: Option<std::io::BufReader<std::fs::File>>,
    last: Option<serde_json::Value>,
    /// The latest held-out evaluation line (`{"eval": ..}`).
    last_eval: Option<serde_json::Value>,
    last_plain: Instant,
    restarts: u32,
    total: u64,
    /// The broker's periodic stats file (judge requests and latency).
    broker_stats_path: PathBuf,
    judge: Option<(u64, f64)>,
}

impl Progress {
    fn new(total: u64, metrics_path: PathBuf, broker_stats_path: PathBuf) -> Self {
        let bar = std::io::IsTerminal::is_terminal(&std::io::stderr()).then(|| {
            let bar = indicatif::ProgressBar::new(total);
            bar.set_style(
                indicatif::ProgressStyle::with_template(
                    "{elapsed_precise} [{bar:30}] {pos}/{len} steps {msg}",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
                .progress_chars("=> "),
            );
            bar
        });
        Self {
            bar,
            metrics_path,
            reader: None,
            last: None,
            last_eval: None,
            last_plain: Instant::now(),
            restarts: 0,
            total,
            broker_stats_path,
            judge: None,
        }
    }

    fn note(&self, line: &str) {
        match &self.bar {
            Some(bar) => bar.println(line),
            None => eprintln!("{line}"),
        }
    }

    fn refresh(&mut self) {
        if self.reader.is_none() {
            if let Ok(f) = std::fs::File::open(&self.metrics_path) {
                self.reader = Some(std::io::BufReader::new(f));
            }
        }
        if let Some(reader) = self.reader.as_mut() {
            let mut line = String::new();
            loop {
                line.clear();
                match reader.read_line(&mut line) {
                    Ok(0) | Err(_) => break,
                    Ok(_) if !line.ends_with('\n') => {
                        // A half-written line: rewind and read it whole next time.
                        let back = i64::try_from(line.len()).unwrap_or(0);
                        let _ = reader.seek_relative(-back);
                        break;
                    }
                    Ok(_) => {
                        if let Ok(v) = serde_json::from_str::<serde_json::Value>(&line) {
                            if v.get("eval").is_some() {
                                self.last_eval = Some(v);
                            } else {
                                self.last = Some(v);
                            }
                        }
                    }
                }
            }
        }
        if let Some(judge) = read_judge_stats(&self.broker_stats_path) {
            self.judge = Some(judge);
        }
        let summary = self.summary();
        let step = self.step();
        match &self.bar {
            Some(bar) => {
                bar.set_position(step);
                bar.set_message(summary);
            }
            None => {
                if self.last_plain.elapsed() >= Duration::from_secs(10) {
                    self.last_plain = Instant::now();
                    eprintln!("step {step}/{} {summary}", self.total);
                }
            }
        }
    }

    fn field(&self, section: &str, key: &str) -> Option<f64> {
        self.last.as_ref()?.get(section)?.get(key)?.as_f64()
    }

    fn step(&self) -> u64 {
        self.field("counters", "global_step")
            .map_or(0, |v| v as u64)
    }

    /// One line from the learner's latest iteration record.
    fn summary(&self) -> String {
        let mut parts = Vec::new();
        if let Some(phase) = self.last.as_ref().and_then(|l| l.get("phase")?.as_str()) {
            parts.push(phase.to_owned());
        }
        // CleanRL's SPS: env steps over wall time since training started.
        if let Some(sps) = self.last.as_ref().and_then(|l| l.get("sps")?.as_f64()) {
            parts.push(format!("SPS {sps:.0}"));
        }
        if let Some(episodes) = self.field("counters", "episodes") {
            parts.push(format!("episodes {episodes:.0}"));
        }
        if let (Some(ok), Some(n)) = (
            self.field("rollout", "successes"),
            self.field("rollout", "episodes"),
        ) {
            if n > 0.0 {
                parts.push(format!("rollout SR {:.2}", ok / n));
            }
        }
        for (key, label) in [("ars", "ARS"), ("qr", "QR")] {
            if let Some(v) = self.field("rollout", key) {
                parts.push(format!("{label} {v:.2}"));
            }
        }
        if let Some(ret) = self.field("rollout", "mean_return") {
            parts.push(format!("return {ret:.2}"));
        }
        let held_out = self.last_eval.as_ref().and_then(|e| {
            let eval = e.get("eval")?;
            Some((
                eval.get("split")?.as_str()?,
                eval.get("success_rate")?.as_f64()?,
            ))
        });
        if let Some((split, sr)) = held_out {
            parts.push(format!("held-out SR {sr:.2} ({split})"));
        }
        if let Some((asked, latency_ms)) = self.judge {
            parts.push(format!("judged {asked} ({latency_ms:.1} ms)"));
        }
        parts.push(format!("restarts {}", self.restarts));
        parts.join(" | ")
    }

    fn finish(&self) {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
    }
}

/// Questions answered so far and their mean judge latency (ms), from the broker's stats
/// file; `None` until the broker has written one.
fn read_judge_stats(path: &Path) -> Option<(u64, f64)> {
    let text = std::fs::read_to_string(path).ok()?;
    let stats: broker::BrokerSummary = serde_json::from_str(&text).ok()?;
    let answered = stats.judge.answered;
    let mean_ms = if answered == 0 {
        0.0
    } else {
        stats.judge.latency_us_total as f64 / answered as f64 / 1000.0
    };
    Some((answered, mean_ms))
}

/// The table a run ends with: the trained checkpoint on both evaluation splits, also
/// kept as `eval/final.json` (the schema of `askact eval --json`).
fn final_eval(cfg: &RunConfig, layout: &run_config::RunLayout) -> anyhow::Result<()> {
    let policy = crate::eval::PolicyChoice::Checkpoint(layout.checkpoints.clone());
    let report =
        crate::cli::eval::final_table_for(cfg.train.eval_episodes, cfg.run.seed, &cfg.sim, policy)?;
    let dir = layout.root.join("eval");
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    crate::cli::eval::write_json(&dir.join("final.json"), &report)
}

/// Actors start only once the learner subscribes: iceoryx2 does not replay frames
/// published before a subscriber existed, and the first frame of every env matters.
fn wait_for_learner(sup: &mut Supervisor, layout: &run_config::RunLayout) -> anyhow::Result<()> {
    let marker = layout.root.join(learner::run::READY_FILE);
    let started = Instant::now();
    while !marker.exists() {
        for event in sup.poll() {
            if let Event::EssentialExited { name, status, .. } = event {
                bail!(
                    "{name} stopped before the actors started ({status}); see {}",
                    layout.logs.join(format!("{name}.log")).display()
                );
            }
        }
        if started.elapsed() > Duration::from_secs(300) {
            bail!(
                "the learner did not subscribe within 300 s; see {}",
                layout.logs.join("learner.log").display()
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    Ok(())
}
