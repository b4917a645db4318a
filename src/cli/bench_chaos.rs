//! `askact bench chaos`: a training run under a seeded schedule of faults. A random actor
//! is SIGKILLed every 30–90 s (the launcher restarts it); the judge server (`askact
//! judge-serve`, the broker in openai mode) is SIGKILLed every few minutes and started
//! again on its port after a pause (the broker's pool ejects it and probes it back). At
//! the end, the run's own counters: restarts, frames and verdicts lost or doubled, each
//! role's resident memory at the start and the end, and shared-memory files left.

use std::io::Read;
use std::net::{TcpListener, TcpStream};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::bench_report::{Cmp, Goal, Row, Section};
use crate::run_config::RunLayout;

#[derive(Debug, Clone)]
pub struct ChaosSettings {
    pub minutes: f64,
    pub actors: u32,
    pub seed: u64,
    pub config: Option<PathBuf>,
    pub sets: Vec<String>,
    pub work_dir: PathBuf,
    /// Seconds between actor kills, drawn uniformly from this range.
    pub actor_kill_s: (f64, f64),
    /// Seconds between judge-server kills, and how long it stays down.
    pub judge_kill_s: (f64, f64),
    pub judge_down_s: f64,
    /// Seconds of PPO before the first memory sample and the first fault (the first
    /// allocations are not growth). The warm-up starts at the learner's first PPO
    /// record: cloning's steady state is lighter, so a window across the switch measures
    /// the heavier phase, not a leak.
    pub warmup_s: f64,
    /// No actor is killed in this last stretch, so every killed one has rejoined.
    pub settle_s: f64,
}

/// Resident memory (KiB) of one role at the start of the faults and at the end.
#[derive(Debug, Clone, Serialize)]
pub struct Memory {
    pub role: String,
    pub start_kib: u64,
    pub end_kib: u64,
}

impl Memory {
    pub fn growth_pct(&self) -> f64 {
        100.0 * (self.end_kib as f64 / self.start_kib.max(1) as f64 - 1.0)
    }
}

/// Growth of a sampled series' level: the median of its last quarter over the median of
/// its first (None under 8 samples). A leak raises the level; a transient peak (a
/// held-out eval's 50 envs, an update's activations) moves one sample, not the median.
pub fn level_growth_pct(samples: &[(f64, u64)]) -> Option<f64> {
    if samples.len() < 8 {
        return None;
    }
    let q = samples.len() / 4;
    let median = |part: &[(f64, u64)]| {
        let mut v: Vec<u64> = part.iter().map(|(_, kib)| *kib).collect();
        v.sort_unstable();
        v[v.len() / 2] as f64
    };
    let (first, last) = (median(&samples[..q]), median(&samples[samples.len() - q..]));
    Some(100.0 * (last / first.max(1.0) - 1.0))
}

#[derive(Debug, Clone, Serialize)]
pub struct ChaosReport {
    pub seconds: f64,
    pub actors: u32,
    pub actor_kills: u64,
    pub judge_kills: u64,
    /// The learner's gather counters (`env/*`) and step counter at the end.
    pub env: serde_json::Map<String, serde_json::Value>,
    pub updates: u64,
    pub env_steps: u64,
    /// The broker's verdict counters at the end.
    pub requests_received: u64,
    pub responses_sent: u64,
    pub late_verdicts: u64,
    pub judge_retries: u64,
    pub judge_fallbacks: u64,
    pub memory: Vec<Memory>,
    /// The learner's resident memory (KiB) sampled through the soak: (seconds, KiB).
    pub learner_memory: Vec<(f64, u64)>,
    pub shm_files_left: Vec<String>,
    /// Whether `askact train` stopped by itself within two minutes of SIGTERM.
    pub stopped_cleanly: bool,
    pub events: Vec<String>,
}

/// Runs the soak and puts its figures in the bench report's form.
pub fn section(s: &ChaosSettings) -> anyhow::Result<Section> {
    let r = run(s)?;
    let rows = rows(&r);
    let mut notes: Vec<String> = r
        .memory
        .iter()
        .map(|m| {
            format!(
        "{}: {} KiB after the warm-up, {} KiB at the end (an actor's figure is its newest process)",
        m.role, m.start_kib, m.end_kib)
        })
        .collect();
    let series: Vec<String> = r
        .learner_memory
        .iter()
        .map(|(t, kib)| format!("{t:.0} s {} MiB", kib / 1024))
        .collect();
    notes.push(format!(
        "learner resident memory through the soak: {}",
        series.join(", ")
    ));
    notes.push(format!("schedule: {}", r.events.join("; ")));
    Ok(Section {
        target: "chaos".into(),
        method: format!(
            "`askact train` with {} actors and the judge in openai mode against `askact judge-serve`, \
             {:.1} min of faults (seed {}) after the first PPO update and {:.0} s of warm-up: a random actor SIGKILLed \
             every {:.0}–{:.0} s (none in the last {:.0} s, so each rejoins), the judge server \
             every {:.0}–{:.0} s (down {:.0} s); figures from the run's own counters.",
            r.actors,
            r.seconds / 60.0,
            s.seed,
            s.warmup_s,
            s.actor_kill_s.0,
            s.actor_kill_s.1,
            s.settle_s,
            s.judge_kill_s.0,
            s.judge_kill_s.1,
            s.judge_down_s
        ),
        rows,
        notes,
        raw: serde_json::to_value(&r)?,
    })
}

/// The report's rows: each fault's count beside what the run's counters saw.
fn rows(r: &ChaosReport) -> Vec<Row> {
    let env = |k: &str| {
        r.env
            .get(k)
            .and_then(serde_json::Value::as_f64)
            .unwrap_or(0.0)
    };
    let mut rows = vec![
        Row::new("actor SIGKILLs", "kills", r.actor_kills as f64),
        Row::new(
            "actors the learner saw die (env/actors_died)",
            "actors",
            env("actors_died"),
        )
        .vs("actor SIGKILLs", r.actor_kills as f64)
        .goal(Goal::ratio(Cmp::AtLeast, 1.0)),
        Row::new(
            "actors that joined (env/actors_joined, first joins too)",
            "actors",
            env("actors_joined"),
        )
        .vs(
            "SIGKILLs + actors",
            (r.actor_kills + u64::from(r.actors)) as f64,
        )
        .goal(Goal::ratio(Cmp::AtLeast, 1.0)),
        Row::new("judge-server SIGKILLs", "kills", r.judge_kills as f64),
        Row::new(
            "verdicts lost (questions received − answers sent)",
            "verdicts",
            r.requests_received as f64 - r.responses_sent as f64,
        )
        .goal(Goal::value(Cmp::AtMost, 0.0)),
        Row::new(
            "verdicts answered late (after their step moved on)",
            "verdicts",
            r.late_verdicts as f64,
        ),
        Row::new(
            "judge retries on another try",
            "requests",
            r.judge_retries as f64,
        ),
        Row::new(
            "judge fallbacks (no server answered)",
            "requests",
            r.judge_fallbacks as f64,
        ),
        Row::new(
            "frames lost in transport (env/frames_lost)",
            "frames",
            env("frames_lost"),
        )
        .goal(Goal::value(Cmp::AtMost, 0.0)),
        Row::new(
            "duplicate frames dropped (env/frames_dropped_duplicate)",
            "frames",
            env("frames_dropped_duplicate"),
        ),
        Row::new(
            "episodes cut by a kill (env/episodes_cut)",
            "episodes",
            env("episodes_cut"),
        ),
        Row::new("env steps trained", "steps", r.env_steps as f64),
    ];
    let learner_level = level_growth_pct(&r.learner_memory);
    for m in &r.memory {
        let row = Row::new(
            format!("{} resident memory growth", m.role),
            "%",
            m.growth_pct(),
        );
        // The learner's goal is on its sampled level: its end point can land on a peak.
        rows.push(if m.role == "learner" && learner_level.is_some() {
            row
        } else {
            row.goal(Goal::value(Cmp::Below, 10.0))
        });
    }
    if let Some(pct) = learner_level {
        rows.push(
            Row::new(
                "learner memory level growth (median of the last quarter of samples ÷ the first)",
                "%",
                pct,
            )
            .goal(Goal::value(Cmp::Below, 10.0)),
        );
    }
    rows.push(
        Row::new(
            "shared-memory files left",
            "files",
            r.shm_files_left.len() as f64,
        )
        .goal(Goal::value(Cmp::AtMost, 0.0)),
    );
    rows.push(
        Row::new(
            "stopped within 2 min of SIGTERM",
            "yes",
            f64::from(u8::from(r.stopped_cleanly)),
        )
        .goal(Goal::value(Cmp::AtLeast, 1.0)),
    );
    rows
}

pub fn run(s: &ChaosSettings) -> anyhow::Result<ChaosReport> {
    let exe = std::env::current_exe().context("locating the askact binary")?;
    std::fs::create_dir_all(&s.work_dir)
        .with_context(|| format!("creating {}", s.work_dir.display()))?;
    let run_dir = s.work_dir.join("run");
    if run_dir.exists() {
        std::fs::remove_dir_all(&run_dir)
            .with_context(|| format!("clearing {}", run_dir.display()))?;
    }
    let port = free_port()?;
    if !(s.minutes.is_finite() && s.minutes > 0.0 && s.minutes <= 24.0 * 60.0) {
        bail!(
            "--chaos-minutes must be above 0 and at most a day, not {}",
            s.minutes
        );
    }
    if s.actors == 0 {
        bail!("--chaos-actors must be at least 1");
    }
    // Both are stopped when dropped, also on an early error.
    let mut judge = Judge::start(&exe, port, &s.work_dir)?;
    let mut train = Train(Some(start_train(&exe, s, &run_dir, port)?));
    let outcome = match train.0.as_mut() {
        Some(child) => soak(s, &run_dir, &mut judge, child),
        None => bail!("askact train was not started"),
    };
    let stopped_cleanly = train.stop(Duration::from_secs(120));
    judge.kill();
    let (t0, mut memory, learner_memory, events, actor_kills, judge_kills) = outcome?;
    // A role whose end could not be sampled (an actor killed just then) has no figure.
    memory.retain(|m| m.end_kib > 0);
    let kills = (actor_kills, judge_kills);
    let mut r = report(s, &run_dir, t0, memory, events, kills, stopped_cleanly)?;
    r.learner_memory = learner_memory;
    Ok(r)
}

type SoakOutcome = (Instant, Vec<Memory>, Vec<(f64, u64)>, Vec<String>, u64, u64);

/// Waits for training to start, then runs the kill schedule until the time is up.
fn soak(
    s: &ChaosSettings,
    run_dir: &Path,
    judge: &mut Judge,
    train: &mut Child,
) -> anyhow::Result<SoakOutcome> {
    let metrics = RunLayout::at(run_dir).metrics_path();
    let first_by = Instant::now() + Duration::from_secs(600);
    while !std::fs::read_to_string(&metrics).is_ok_and(|t| t.contains("\"counters\"")) {
        alive(train, run_dir)?;
        if Instant::now() > first_by {
            bail!(
                "no update in {} within 10 minutes of the start",
                metrics.display()
            );
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    // Then the first PPO update (cloning and critic warm-up before it are lighter).
    let mut waited = 0u64;
    while !std::fs::read_to_string(&metrics).is_ok_and(|t| t.contains("\"phase\":\"ppo\"")) {
        alive(train, run_dir)?;
        std::thread::sleep(Duration::from_millis(200));
        waited += 1;
        if waited == 5 * 60 * 5 {
            tracing::warn!("chaos: no PPO update after 5 minutes of training; still waiting");
        } else if waited == 60 * 60 * 5 {
            bail!(
                "no PPO update in {} within an hour of the first update (is \
                 learner.trainer.warm_start_updates set high?)",
                metrics.display()
            );
        }
    }
    let warm = Instant::now() + Duration::from_secs_f64(s.warmup_s);
    while Instant::now() < warm {
        alive(train, run_dir)?;
        std::thread::sleep(Duration::from_millis(200));
    }
    let mut memory: Vec<Memory> = roles(run_dir)
        .into_iter()
        .map(|(role, kib)| Memory {
            role,
            start_kib: kib,
            end_kib: 0,
        })
        .collect();
    let mut rng = ChaCha8Rng::seed_from_u64(s.seed);
    let draw = |rng: &mut ChaCha8Rng, (lo, hi): (f64, f64)| {
        Duration::from_secs_f64(rng.random_range(lo..=hi.max(lo)))
    };
    let t0 = Instant::now();
    let deadline = t0 + Duration::from_secs_f64(s.minutes * 60.0);
    let mut next_actor = t0 + draw(&mut rng, s.actor_kill_s);
    let mut next_judge = t0 + draw(&mut rng, s.judge_kill_s);
    let mut judge_back: Option<Instant> = None;
    let (mut events, mut actor_kills, mut judge_kills) = (Vec::new(), 0u64, 0u64);
    let mut learner_memory = Vec::new();
    let mut next_sample = t0;
    let sample_every = Duration::from_secs_f64((s.minutes * 60.0 / 20.0).max(5.0));
    let settle = deadline - Duration::from_secs_f64(s.settle_s);
    let stamp = |t0: Instant| format!("{:7.1} s", t0.elapsed().as_secs_f64());
    while Instant::now() < deadline {
        alive(train, run_dir)?;
        let now = Instant::now();
        if now >= next_sample {
            if let Some(kib) = role_pid(run_dir, "learner", None).and_then(rss_kib) {
                learner_memory.push((t0.elapsed().as_secs_f64(), kib));
            }
            next_sample = now + sample_every;
        }
        if now >= next_actor && now < settle {
            let id = rng.random_range(0..s.actors);
            match role_pid(run_dir, "actor", Some(id)) {
                Some(pid) => {
                    signal(pid, libc::SIGKILL);
                    actor_kills += 1;
                    events.push(format!("{} SIGKILL actor {id} (pid {pid})", stamp(t0)));
                }
                None => events.push(format!("{} actor {id} not running", stamp(t0))),
            }
            next_actor = now + draw(&mut rng, s.actor_kill_s);
        }
        if judge_back.is_none() && now >= next_judge {
            judge.kill();
            judge_kills += 1;
            events.push(format!("{} SIGKILL judge server", stamp(t0)));
            judge_back = Some(now + Duration::from_secs_f64(s.judge_down_s));
        }
        if judge_back.is_some_and(|t| now >= t) {
            judge.restart()?;
            events.push(format!("{} judge server started again", stamp(t0)));
            judge_back = None;
            next_judge = now + draw(&mut rng, s.judge_kill_s);
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    if judge_back.is_some() {
        judge.restart()?;
    }
    for (role, kib) in roles(run_dir) {
        if role == "learner" {
            learner_memory.push((t0.elapsed().as_secs_f64(), kib));
        }
        if let Some(m) = memory.iter_mut().find(|m| m.role == role) {
            m.end_kib = kib;
        }
    }
    Ok((t0, memory, learner_memory, events, actor_kills, judge_kills))
}

fn report(
    s: &ChaosSettings,
    run_dir: &Path,
    t0: Instant,
    memory: Vec<Memory>,
    events: Vec<String>,
    (actor_kills, judge_kills): (u64, u64),
    stopped_cleanly: bool,
) -> anyhow::Result<ChaosReport> {
    let metrics = RunLayout::at(run_dir).metrics_path();
    let text = std::fs::read_to_string(&metrics)
        .with_context(|| format!("reading {}", metrics.display()))?;
    let last: serde_json::Value = text
        .lines()
        .rev()
        .find_map(|l| {
            serde_json::from_str::<serde_json::Value>(l)
                .ok()
                .filter(|v| v["counters"].is_object())
        })
        .context("no update in the metrics log")?;
    let stats_path = run_dir.join("logs/broker_stats.json");
    let stats: serde_json::Value = std::fs::read_to_string(&stats_path)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .with_context(|| format!("reading {}", stats_path.display()))?;
    let n = |v: &serde_json::Value| v.as_u64().unwrap_or(0);
    let prefix = transport_prefix(run_dir)?;
    Ok(ChaosReport {
        seconds: t0.elapsed().as_secs_f64(),
        actors: s.actors,
        actor_kills,
        judge_kills,
        env: last["env"].as_object().cloned().unwrap_or_default(),
        updates: n(&last["counters"]["update"]),
        env_steps: n(&last["counters"]["global_step"]),
        requests_received: n(&stats["requests_received"]),
        responses_sent: n(&stats["responses_sent"]),
        late_verdicts: n(&stats["late_verdicts"]),
        judge_retries: n(&stats["judge"]["retries"]),
        judge_fallbacks: n(&stats["judge"]["fallbacks"]),
        memory,
        learner_memory: Vec::new(),
        shm_files_left: shm_schema::list_run_resources(&prefix)
            .iter()
            .map(|p| p.display().to_string())
            .collect(),
        stopped_cleanly,
        events,
    })
}

fn start_train(exe: &Path, s: &ChaosSettings, run_dir: &Path, port: u16) -> anyhow::Result<Child> {
    // Short cloning and critic phases by default (a `--set` overrides them): the soak is
    // of the PPO loop, and the warm-up waits for it.
    let mut sets = vec![
        "learner.trainer.warm_start_updates=2".to_owned(),
        "learner.trainer.value_warmup_updates=1".to_owned(),
    ];
    sets.extend(s.sets.iter().cloned());
    let mut cmd = super::bench_e2e::train_command(exe, s.config.as_deref(), &sets);
    for set in [
        format!("run.dir={}", run_dir.display()),
        format!("train.actors={}", s.actors),
        // Runs until stopped.
        "train.total_steps=1000000000000".into(),
        "train.max_actor_restarts=1000000".into(),
        "broker.judge.mode=\"openai\"".into(),
        format!("broker.judge.openai.servers=[\"http://127.0.0.1:{port}\"]"),
    ] {
        cmd.arg("--set").arg(set);
    }
    let log_path = s.work_dir.join("train.log");
    let log = std::fs::File::create(&log_path)
        .with_context(|| format!("creating {}", log_path.display()))?;
    // Its own process group, so a launcher that does not stop can be killed with its roles.
    cmd.stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        .process_group(0)
        .spawn()
        .context("starting askact train")
}

/// `askact train`, stopped (SIGTERM, then SIGKILL to its whole process group) on drop.
struct Train(Option<Child>);

impl Train {
    /// SIGTERM, then waits up to `within` for a clean exit; after it, SIGKILL to the
    /// launcher's process group (its roles too). Whether it stopped by itself.
    fn stop(&mut self, within: Duration) -> bool {
        let Some(mut child) = self.0.take() else {
            return true;
        };
        if child.try_wait().ok().flatten().is_some() {
            return true;
        }
        let pid = i32::try_from(child.id()).unwrap_or(0);
        if pid > 0 {
            signal(pid, libc::SIGTERM);
        }
        let deadline = Instant::now() + within;
        while Instant::now() < deadline {
            if child.try_wait().ok().flatten().is_some() {
                return true;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        if pid > 0 {
            signal(-pid, libc::SIGKILL);
        }
        let _ = child.wait();
        false
    }
}

impl Drop for Train {
    fn drop(&mut self) {
        self.stop(Duration::from_secs(120));
    }
}

/// Fails, with the end of the run's log, if `askact train` has exited.
fn alive(train: &mut Child, run_dir: &Path) -> anyhow::Result<()> {
    if let Some(status) = train.try_wait()? {
        let log = run_dir
            .parent()
            .map(|d| d.join("train.log"))
            .unwrap_or_default();
        let text = std::fs::read_to_string(&log).unwrap_or_default();
        let tail: Vec<&str> = text.lines().rev().take(15).collect();
        let tail: Vec<&str> = tail.into_iter().rev().collect();
        bail!(
            "askact train ended during the soak ({status}):\n{}",
            tail.join("\n")
        );
    }
    Ok(())
}

fn signal(pid: i32, sig: i32) {
    // SAFETY: kill(2) takes any pid (negative: a process group); a stale one is an
    // error return, not undefined behaviour.
    unsafe {
        libc::kill(pid, sig);
    }
}

/// The judge server, restartable on its port.
struct Judge {
    exe: PathBuf,
    port: u16,
    log: PathBuf,
    child: Option<Child>,
}

impl Judge {
    fn start(exe: &Path, port: u16, dir: &Path) -> anyhow::Result<Judge> {
        let mut judge = Judge {
            exe: exe.to_path_buf(),
            port,
            log: dir.join("judge-serve.log"),
            child: None,
        };
        judge.restart()?;
        Ok(judge)
    }

    fn restart(&mut self) -> anyhow::Result<()> {
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&self.log)
            .with_context(|| format!("opening {}", self.log.display()))?;
        let child = Command::new(&self.exe)
            .args(["judge-serve", "--port", &self.port.to_string()])
            .stdin(Stdio::null())
            .stdout(log.try_clone()?)
            .stderr(log)
            .spawn()
            .context("starting askact judge-serve")?;
        let child = self.child.insert(child);
        let deadline = Instant::now() + Duration::from_secs(30);
        while TcpStream::connect(("127.0.0.1", self.port)).is_err() {
            if let Some(status) = child.try_wait()? {
                bail!(
                    "askact judge-serve exited at start ({status}); see {}",
                    self.log.display()
                );
            }
            if Instant::now() > deadline {
                bail!(
                    "askact judge-serve did not listen on port {} within 30 s",
                    self.port
                );
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        Ok(())
    }

    fn kill(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

impl Drop for Judge {
    fn drop(&mut self) {
        self.kill();
    }
}

fn free_port() -> anyhow::Result<u16> {
    let listener = TcpListener::bind("127.0.0.1:0").context("finding a free port")?;
    Ok(listener.local_addr()?.port())
}

/// Each role process of the run and its resident memory (KiB), found by the role
/// config path in its command line; actors by id.
fn roles(run_dir: &Path) -> Vec<(String, u64)> {
    let mut out = Vec::new();
    for (name, id) in [("learner", None), ("broker", None)]
        .into_iter()
        .chain((0..64).map(|i| ("actor", Some(i))))
    {
        if let Some(kib) = role_pid(run_dir, name, id).and_then(rss_kib) {
            let label = id.map_or(name.to_string(), |i| format!("actor {i}"));
            out.push((label, kib));
        }
    }
    out
}

fn role_pid(run_dir: &Path, role: &str, actor_id: Option<u32>) -> Option<i32> {
    let config = run_dir.join(format!("logs/roles/{role}.toml"));
    let config = config.to_string_lossy().into_owned();
    let entries = std::fs::read_dir("/proc").ok()?;
    entries.flatten().find_map(|e| {
        let pid: i32 = e.file_name().to_str()?.parse().ok()?;
        let mut raw = Vec::new();
        std::fs::File::open(e.path().join("cmdline"))
            .ok()?
            .read_to_end(&mut raw)
            .ok()?;
        let args: Vec<String> = raw
            .split(|&b| b == 0)
            .map(|a| String::from_utf8_lossy(a).into_owned())
            .collect();
        let is_role = args.get(1).is_some_and(|a| a == role) && args.contains(&config);
        let id_matches = actor_id.is_none_or(|id| {
            args.windows(2)
                .any(|w| w[0] == "--actor-id" && w[1] == id.to_string())
        });
        (is_role && id_matches).then_some(pid)
    })
}

fn rss_kib(pid: i32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
}

fn transport_prefix(run_dir: &Path) -> anyhow::Result<String> {
    let path = run_dir.join("logs/roles/learner.toml");
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let value: toml::Value =
        toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    fn find(v: &toml::Value) -> Option<String> {
        let t = v.as_table()?;
        if let Some(p) = t.get("prefix").and_then(toml::Value::as_str) {
            return Some(p.to_owned());
        }
        t.values().find_map(find)
    }
    find(&value).with_context(|| format!("no transport prefix in {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::level_growth_pct;

    #[test]
    fn a_peak_does_not_move_the_level_but_a_rise_does() {
        let flat: Vec<(f64, u64)> = (0..12).map(|i| (i as f64, 1000)).collect();
        let mut peaked = flat.clone();
        peaked[11].1 = 1300; // the end sample lands on an eval
        assert_eq!(level_growth_pct(&peaked), Some(0.0));
        let rising: Vec<(f64, u64)> = (0..12).map(|i| (i as f64, 1000 + 30 * i)).collect();
        let pct = level_growth_pct(&rising).unwrap();
        // First quarter's median 1030, last's 1300.
        assert!(
            (pct - (1300.0 / 1030.0 - 1.0) * 100.0).abs() < 1e-9,
            "{pct}"
        );
        assert_eq!(level_growth_pct(&flat[..7]), None);
    }
}
