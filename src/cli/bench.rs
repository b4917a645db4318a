//! `askact bench [transport|env|render|learner|broker|e2e|chaos|all]`: runs the benchmarks in
//! this process (transport and broker spawn children of this binary), puts every figure
//! beside its same-run baseline with the ratio and goal, and writes one report:
//! Markdown (also printed), JSON, and an SVG of transport throughput against actors.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context;
use serde::Serialize;

use super::bench_chaos::{self, ChaosSettings};
use super::bench_e2e::{self, E2eSettings};
use super::bench_report::{svg_plot, Cmp, Goal, Report, Row, Section};
use super::bench_transport;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Target {
    Transport,
    Env,
    Render,
    Learner,
    Broker,
    E2e,
    /// A long training run under faults (not part of `all`: it lasts `--chaos-minutes`).
    Chaos,
    All,
}

impl Target {
    fn name(self) -> &'static str {
        match self {
            Target::Transport => "transport",
            Target::Env => "env",
            Target::Render => "render",
            Target::Learner => "learner",
            Target::Broker => "broker",
            Target::E2e => "e2e",
            Target::Chaos => "chaos",
            Target::All => "all",
        }
    }
}

/// File name of the transport plot inside `--out`.
pub const PLOT_FILE: &str = "transport-actors.svg";

#[derive(Debug, clap::Args)]
pub struct Args {
    /// What to measure.
    #[arg(value_enum, default_value = "all")]
    pub target: Target,
    /// Also write the report's JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Directory for bench-<target>.md, bench-<target>.json and the transport plot.
    #[arg(long, default_value = "runs/bench")]
    pub out: PathBuf,
    /// Tiny settings everywhere (a smoke test of the harness; the numbers mean little).
    #[arg(long)]
    pub quick: bool,
    /// Transport: actor-process counts of the sweep, one full transport bench each
    /// (default 1,2,4; 1,2 with --quick).
    #[arg(long, value_delimiter = ',')]
    pub actors: Option<Vec<usize>>,
    /// Transport: frames each source sends (921,600-byte frames; small ones send more).
    #[arg(long)]
    pub transport_frames: Option<u64>,
    /// Transport: frame shapes HxW.
    #[arg(long, value_delimiter = ',')]
    pub shapes: Option<Vec<String>>,
    /// Python interpreter for the pickle-pipe baseline.
    #[arg(long, default_value = "python3")]
    pub python: String,
    /// Learner: run on CUDA when available.
    #[arg(long)]
    pub cuda: bool,
    /// e2e and chaos: the run config (the embedded configs/default.toml when omitted).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// e2e and chaos: override a config key, as for `askact train` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// e2e: PPO iterations of the pipeline and of the learner alone; the first is
    /// warm-up (default 6, 3 with --quick).
    #[arg(long)]
    pub e2e_updates: Option<u64>,
    /// e2e: pipeline runs, each between two replays of the learner alone; the report's
    /// ratio is the median round's (the machine's speed drifts over minutes).
    #[arg(long, default_value_t = 1)]
    pub e2e_rounds: u32,
    /// Learner: steps per synthetic episode (rung 1's are about 8, rung 2's about 22). When
    /// the config turns on the perception or state line, each step also gets a fixed
    /// rung-2-sized sample of that line.
    #[arg(long, default_value_t = 8, value_parser = clap::value_parser!(u64).range(1..))]
    pub episode_len: u64,
    /// Learner: the baseline is the config with these overrides as well
    /// (`learner.trainer.policy.truncate_keep=1`, repeatable) instead of the earlier
    /// learner path. Only the trainer's keys matter, and `--quick` sets both paths'
    /// rollout length.
    #[arg(long = "baseline-set", value_name = "KEY=VALUE")]
    pub baseline_sets: Vec<String>,
    /// Chaos: minutes of faults (after training has started; 1.5 with --quick).
    #[arg(long)]
    pub chaos_minutes: Option<f64>,
    /// Chaos: actor processes of the run.
    #[arg(long, default_value_t = 4, value_parser = clap::value_parser!(u32).range(1..=64))]
    pub chaos_actors: u32,
    /// Chaos: seed of the kill schedule.
    #[arg(long, default_value_t = 0)]
    pub chaos_seed: u64,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let targets: Vec<Target> = match args.target {
        Target::All => vec![
            Target::Env,
            Target::Render,
            Target::Transport,
            Target::Learner,
            Target::Broker,
            Target::E2e,
        ],
        t => vec![t],
    };
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let mut report = Report::new(
        utc_now(),
        targets.iter().map(|t| t.name().to_string()).collect(),
    );
    let mut failed = Vec::new();
    for &t in &targets {
        eprintln!("== bench {}", t.name());
        let section = match t {
            Target::Transport => {
                let transport = bench_transport::section::SectionArgs {
                    quick: args.quick,
                    actors: args.actors.clone(),
                    transport_frames: args.transport_frames,
                    shapes: args.shapes.clone(),
                    python: args.python.clone(),
                };
                bench_transport::section::section(&transport).map(|(s, sweep)| {
                    report.transport_sweep = sweep;
                    s
                })
            }
            Target::Env => env(&args),
            Target::Render => render(&args),
            Target::Learner => learner(&args),
            Target::Broker => broker(&args),
            Target::E2e => e2e(&args),
            Target::Chaos => chaos(&args),
            Target::All => unreachable_all(),
        };
        match section {
            Ok(s) => report.push(s),
            Err(err) => {
                // One broken target must not cost the others' numbers.
                eprintln!("bench {} failed: {err:#}", t.name());
                failed.push(t.name());
                report.push(Section {
                    target: t.name().into(),
                    method: "not measured".into(),
                    rows: vec![],
                    notes: vec![format!("failed: {err:#}")],
                    raw: serde_json::Value::Null,
                });
            }
        }
    }
    let stem = format!("bench-{}", args.target.name());
    let plot = (!report.transport_sweep.is_empty()).then_some(PLOT_FILE);
    if plot.is_some() {
        let svg = svg_plot(
            "transport throughput against actor processes",
            &report.transport_sweep,
        );
        write(&args.out.join(PLOT_FILE), svg.as_bytes())?;
    }
    let md = report.markdown(plot);
    let json = serde_json::to_vec_pretty(&report)?;
    write(&args.out.join(format!("{stem}.md")), md.as_bytes())?;
    write(&args.out.join(format!("{stem}.json")), &json)?;
    if let Some(path) = &args.json {
        write(path, &json)?;
    }
    print!("{md}");
    eprintln!(
        "report: {} (and .json{})",
        args.out.join(format!("{stem}.md")).display(),
        if plot.is_some() { ", the plot" } else { "" }
    );
    if !failed.is_empty() {
        anyhow::bail!("bench target(s) failed: {}", failed.join(", "));
    }
    Ok(())
}

/// `all` is expanded before the loop.
fn unreachable_all() -> anyhow::Result<Section> {
    anyhow::bail!("internal: `all` reached a single-target runner")
}

fn write(path: &std::path::Path, bytes: &[u8]) -> anyhow::Result<()> {
    std::fs::write(path, bytes).with_context(|| format!("writing {}", path.display()))
}

fn raw<T: Serialize>(value: &T) -> serde_json::Value {
    serde_json::to_value(value).unwrap_or(serde_json::Value::Null)
}

fn env(args: &Args) -> anyhow::Result<Section> {
    let (episodes, rounds) = if args.quick { (10, 1) } else { (200, 3) };
    let cfg = sim::SimConfig::default();
    let r =
        sim::bench::bench_env(sim::Split::Train, episodes, rounds, 0, &cfg).context("env bench")?;
    Ok(Section {
        target: "env".into(),
        method: format!(
            "Env logic only (no rendering), one thread: the expert's actions of {episodes} train \
             episodes replayed {rounds} time(s) through Env::step_with_oracle; env builds timed \
             apart. {} steps.",
            r.steps
        ),
        rows: vec![
            Row::new("logic steps/s", "steps/s", r.steps_per_second)
                .vs("steps/s with env resets", r.steps_per_second_with_resets)
                .goal(Goal::value(Cmp::AtLeast, 20_000.0)),
            Row::new("warm env builds/s", "builds/s", r.builds_per_second)
                .vs("cold builds/s (physics settle)", r.cold_builds_per_second),
        ],
        notes: vec![],
        raw: raw(&r),
    })
}

fn render(args: &Args) -> anyhow::Result<Section> {
    let cfg = if args.quick {
        render::bench::BenchConfig {
            resolutions: vec![(64, 64)],
            batch_envs: 2,
            frames: 8,
            warmup_frames: 2,
            ..Default::default()
        }
    } else {
        render::bench::BenchConfig {
            // 32 batched calls of 16: the 16 rounds of two calls the ratios are medians over.
            frames: 512,
            ..Default::default()
        }
    };
    let r = render::bench::run(&cfg).context("render bench")?;
    let mut rows = Vec::new();
    let mut notes = Vec::new();
    for res in &r.resolutions {
        let at = format!("{}x{}", res.height, res.width);
        let goal = render::bench::goal_fps(res.height, res.width).map(f64::from);
        let single = res.cases.iter().find(|c| c.mode == "single");
        for c in &res.cases {
            let (lo, hi) = c.round_fps_per_core;
            notes.push(format!(
                "{at} {}: fps per core ranged {lo:.0}–{hi:.0} over its {} rounds (the machine's \
                 speed moving under outside load)",
                c.mode, c.rounds
            ));
            let draw_fps = 1000.0 / c.draw_only_cpu_ms_per_frame.max(1e-9);
            let mut row = Row::new(
                format!(
                    "{} fps per core, {at} ({} env/call)",
                    c.mode, c.envs_per_call
                ),
                "frames/s",
                c.fps_per_core,
            );
            row = match (c.mode.as_str(), single) {
                ("batched", Some(s)) => row.vs("single env per call", s.fps_per_core),
                _ => row.vs("draw only (no readback)", draw_fps),
            };
            // The goal is for the mode actors render in: all their envs in one call.
            if let (Some(g), "batched") = (goal, c.mode.as_str()) {
                row = row.goal(Goal::value(Cmp::AtLeast, g));
            }
            rows.push(row);
            if let Some(b) = &c.baseline {
                rows.push(
                    Row::new(
                        format!(
                            "{} fps per core, {at}, {}, lod {} px",
                            c.mode,
                            res.rgb_pack.name(),
                            res.lod_px
                        ),
                        "frames/s",
                        c.fps_per_core,
                    )
                    .vs(b.path.name(), b.fps_per_core),
                );
            }
            rows.push(
                Row::new(
                    format!("readback share of frame CPU, {at} {}", c.mode),
                    "%",
                    c.readback_share * 100.0,
                )
                .goal(Goal::value(Cmp::Below, 10.0)),
            );
        }
    }
    Ok(Section {
        target: "render".into(),
        method: format!(
            "Renderer on {} ({} cores): {} frames per case, single env per call and batched; CPU \
             time from {}; readback share = 1 − draw-only CPU ÷ full CPU; shares and speedups are \
             medians over rounds that run the paths forwards, then backwards. The fps goals are \
             for batched calls, the way an actor renders its envs.",
            r.adapter, r.cores, cfg.frames, r.cpu_time_source
        ),
        rows,
        notes,
        raw: raw(&r),
    })
}

fn learner(args: &Args) -> anyhow::Result<Section> {
    let device = if args.cuda {
        tch::Device::cuda_if_available()
    } else {
        tch::Device::Cpu
    };
    // The main job's shape: its trainer config, env count and action list.
    let cfg: crate::run_config::RunConfig =
        crate::config::load(args.config.as_deref(), &args.sets)?;
    let n_envs = (cfg.train.actors * cfg.actor.n_envs) as usize;
    let actions = match &cfg.learner.source {
        learner::run::EnvSource::Gather(g) if !g.valid_actions.is_empty() => {
            g.valid_actions.clone()
        }
        _ => sim::action_space::global_actions(&cfg.sim).context("the world's action list")?,
    };
    let candidate = timed_shape(cfg.learner.trainer.clone(), args.quick);
    let (baseline, baseline_name) = learner_baseline(args, &candidate)?;
    let spec = learner::bench::BenchSpec {
        candidate,
        baseline: Some(baseline),
        batches: vec![n_envs],
        actions,
        rounds: if args.quick { 2 } else { 6 },
        shape: learner::bench::EpisodeShape {
            episode_len: args.episode_len as usize,
            view: view_line(&cfg.sim.view),
        },
    };
    let tokenizer = Arc::new(learner::tokenizer::Tokenizer::load_default(
        cfg.learner.tokenizer.as_deref(),
    )?);
    let r = learner::bench::run(&spec, tokenizer, device).context("learner bench")?;
    let mut rows = Vec::new();
    let mut notes = Vec::new();
    for b in &r.batches {
        let against_earlier = args.baseline_sets.is_empty();
        learner_batch_rows(
            b,
            r.matmul_gflops,
            &baseline_name,
            against_earlier,
            &mut rows,
        );
        learner_batch_notes(b, &baseline_name, &mut notes);
    }
    for l in &r.logits {
        rows.push(
            Row::new(
                format!(
                    "trie-gathered logits per token, batch {} ({} of {} tokens)",
                    l.batch, l.allowed_tokens, l.vocab
                ),
                "µs",
                l.gathered_us_per_token,
            )
            .vs_cost("full-vocabulary logits", l.full_vocab_us_per_token)
            .goal(Goal::ratio(Cmp::AtLeast, 10.0)),
        );
    }
    Ok(Section {
        target: "learner".into(),
        method: format!(
            "The main job's trainer config (policy `{}`, {} envs, rollout {}, {} valid actions \
             per env) on {}, {} torch thread(s), synthetic frames: one warm-up iteration per \
             path, then {} timed rounds of one rollout plus one PPO update on each path, in \
             alternating order; synthetic episodes of {} steps{}. Baseline: {}. FLOPs are \
             counted analytically (decoder and vision; a backward counts two forwards).",
            r.config,
            n_envs,
            spec.candidate.ppo.rollout_len,
            r.actions,
            r.device,
            r.threads,
            spec.rounds,
            spec.shape.episode_len,
            if spec.shape.view.is_some() {
                " with a seen-objects and state view line, as the config's view has"
            } else {
                ""
            },
            if args.baseline_sets.is_empty() {
                "the same config on the earlier learner path (dense embedding gradients, a \
                 decoder row per step)"
                    .to_owned()
            } else {
                baseline_name.clone()
            },
        ),
        rows,
        notes,
        raw: raw(&r),
    })
}

/// The learner bench's rows for one batch size: steps/s against the baseline (with the 8×
/// goal when the baseline is the earlier path), FLOPs per env step, achieved FLOP/s.
fn learner_batch_rows(
    b: &learner::bench::BatchResult,
    matmul_gflops: f64,
    baseline_name: &str,
    against_earlier: bool,
    rows: &mut Vec<Row>,
) {
    let c = &b.candidate;
    let mut row = Row::new(
        format!("learner steps/s (rollout + PPO update), {} envs", b.batch),
        "steps/s",
        c.steps_per_s,
    );
    if let Some(base) = &b.baseline {
        row = row.vs(baseline_name, base.steps_per_s);
    }
    // The 8x goal is against the earlier path, not against another setting.
    rows.push(if against_earlier {
        row.goal(Goal::ratio(Cmp::AtLeast, 8.0))
    } else {
        row
    });
    rows.push(
        Row::new(
            "model FLOPs per env step",
            "MFLOP",
            c.flops_per_env_step / 1e6,
        )
        .vs(
            baseline_name,
            b.baseline
                .as_ref()
                .map_or(0.0, |p| p.flops_per_env_step / 1e6),
        ),
    );
    rows.push(
        Row::new("achieved model FLOP/s", "GFLOP/s", c.achieved_gflops)
            .vs("1024² sgemm, same run", matmul_gflops),
    );
}

/// Where each path's iteration time goes, and the speedup, for one batch size.
fn learner_batch_notes(
    b: &learner::bench::BatchResult,
    baseline_name: &str,
    notes: &mut Vec<String>,
) {
    let c = &b.candidate;
    for (label, p) in
        std::iter::once(("this path", c)).chain(b.baseline.iter().map(|p| ("baseline", p)))
    {
        notes.push(format!(
            "{label}: iteration {:.3} s = rollout {:.3} s (policy acting {:.3}, bootstrap values {:.3}) + update {:.3} s (forward {:.3}, backward {:.3}, optimizer {:.3}); {:.2} decoded tokens per step",
            p.rollout_s + p.update_s, p.rollout_s, p.act_s, p.bootstrap_s, p.update_s,
            p.update_forward_s, p.update_backward_s, p.update_optimizer_s, p.decode_tokens_per_step
        ));
    }
    if let Some(x) = b.speedup {
        notes.push(format!(
            "median over rounds of (baseline ÷ this) iteration time: {x:.2}×; baseline: {baseline_name}"
        ));
    }
}

/// A trainer config as the learner bench times it, candidate and baseline alike: every
/// timed iteration runs at `ppo.rollout_len`, the length the report names (a config's
/// shorter cloning rollouts would otherwise time one path on fewer, shorter-context steps).
fn timed_shape(
    mut cfg: learner::train::TrainerConfig,
    quick: bool,
) -> learner::train::TrainerConfig {
    cfg.warm_start_rollout_len = 0;
    if quick {
        cfg.ppo.rollout_len = 4;
    }
    cfg
}

/// The learner bench's baseline: the earlier learner path, or with `--baseline-set` the
/// config with those overrides as well (the same keys as `--set`: the whole run config,
/// of which the trainer is kept). Returns it with its name for the report.
fn learner_baseline(
    args: &Args,
    candidate: &learner::train::TrainerConfig,
) -> anyhow::Result<(learner::train::TrainerConfig, String)> {
    if args.baseline_sets.is_empty() {
        return Ok((
            candidate.todays_path(),
            "the earlier learner path".to_owned(),
        ));
    }
    let sets = [args.sets.as_slice(), args.baseline_sets.as_slice()].concat();
    let base: crate::run_config::RunConfig = crate::config::load(args.config.as_deref(), &sets)?;
    Ok((
        timed_shape(base.learner.trainer, args.quick),
        format!("this path with {}", args.baseline_sets.join(", ")),
    ))
}

/// A rung-2 view line as the actors send it (four seen objects, the robot's state), for
/// the lines `view` turns on; None when it turns on none.
fn view_line(view: &sim::view::ViewConfig) -> Option<String> {
    let lines: Vec<&str> = [
        view.perception_text.then_some(
            "Seen: red cup on the sofa, blue cup on the coffee table, large bowl on the \
             kitchen counter, green plate on the dining table",
        ),
        view.state_text
            .then_some("You are at the sofa, holding nothing."),
    ]
    .into_iter()
    .flatten()
    .collect();
    (!lines.is_empty()).then(|| lines.join("\n"))
}

fn broker(args: &Args) -> anyhow::Result<Section> {
    let mut cfg = broker::bench::BrokerBenchConfig {
        exe: std::env::current_exe().context("locating the askact binary")?,
        ..Default::default()
    };
    if args.quick {
        cfg.servers = 1;
        cfg.latency_ms = 2;
        cfg.concurrency = 2;
        cfg.warmup_s = 0.2;
        cfg.measure_s = 0.5;
    } else {
        cfg.warmup_s = 1.0;
        cfg.measure_s = 3.0;
    }
    let r = broker::bench::run(cfg).context("broker bench")?;
    let c = &r.config;
    Ok(Section {
        target: "broker".into(),
        method: format!(
            "{} judge-serve servers × concurrency {} at {} ms (capacity {:.0} req/s); closed-loop \
             clients; {:.1} s warm-up and {:.1} s measured per phase; baseline = plain HTTP to the \
             same servers in the same run.",
            c.servers, c.concurrency, c.latency_ms, r.capacity_req_per_s, c.warmup_s, c.measure_s
        ),
        rows: vec![
            Row::new("broker requests/s", "req/s", r.broker.req_per_s)
                .vs("server capacity", r.capacity_req_per_s)
                .goal(Goal::ratio(Cmp::AtLeast, 0.95)),
            Row::new("broker requests/s", "req/s", r.broker.req_per_s)
                .vs("direct HTTP", r.direct.req_per_s),
            Row::new("broker p99 latency", "ms", r.broker.p99_ms)
                .vs("direct HTTP p99", r.direct.p99_ms),
            Row::new("added p99 latency (broker − direct)", "ms", r.added_p99_ms)
                .goal(Goal::value(Cmp::AtMost, 2.0)),
            Row::new("failed requests", "req", r.broker.failures as f64)
                .vs("direct HTTP", r.direct.failures as f64),
        ],
        notes: vec![],
        raw: raw(&r),
    })
}

fn chaos(args: &Args) -> anyhow::Result<Section> {
    let q = args.quick;
    let settings = ChaosSettings {
        minutes: args.chaos_minutes.unwrap_or(if q { 1.5 } else { 20.0 }),
        actors: args.chaos_actors,
        seed: args.chaos_seed,
        config: args.config.clone(),
        sets: args.sets.clone(),
        work_dir: args.out.join("chaos-work"),
        actor_kill_s: if q { (10.0, 20.0) } else { (30.0, 90.0) },
        judge_kill_s: if q { (30.0, 40.0) } else { (120.0, 240.0) },
        judge_down_s: if q { 3.0 } else { 10.0 },
        warmup_s: if q { 20.0 } else { 120.0 },
        settle_s: if q { 15.0 } else { 45.0 },
    };
    bench_chaos::section(&settings)
}

fn e2e(args: &Args) -> anyhow::Result<Section> {
    let mut sets = Vec::new();
    if args.quick {
        sets.extend(
            [
                "train.actors=1",
                "actor.n_envs=2",
                "actor.height=32",
                "actor.width=32",
                "learner.trainer.policy.image_size=32",
                "learner.trainer.ppo.rollout_len=4",
            ]
            .map(String::from),
        );
    }
    sets.extend(args.sets.iter().cloned());
    let settings = E2eSettings {
        config: args.config.clone(),
        sets,
        updates: args.e2e_updates.unwrap_or(if args.quick { 3 } else { 6 }),
        rounds: args.e2e_rounds,
        env_min_seconds: if args.quick { 0.5 } else { 3.0 },
        work_dir: args.out.join("e2e-work"),
    };
    let r = bench_e2e::run(&settings)?;
    Ok(Section {
        target: "e2e".into(),
        method: format!(
            "{} actor(s) × {} envs at {}x{}, policy `{}`, rollout {}, judge {}, {}, {} torch thread(s) in every learner stage, collection {}, {}. {}.",
            r.actors, r.envs_per_actor, r.height, r.width, r.policy, r.rollout_len, r.judge, r.device, r.learner_threads,
            if r.overlap { "beside the update (overlap)" } else { "then update (synchronous)" },
            match r.cpu_affinity {
                crate::run_config::CpuAffinity::Off => "every role on every CPU",
                crate::run_config::CpuAffinity::Split => {
                    "the pipeline's learner on CPUs of its own (train.cpu_affinity = split)"
                }
            },
            r.method
        ),
        rows: vec![
            Row::new("pipeline SPS (askact train)", "steps/s", r.pipeline.sps)
                .vs(format!("slowest stage alone ({})", r.bound_by), r.bound_sps)
                .goal(Goal::ratio(Cmp::AtLeast, 0.95)),
            Row::new("learner alone SPS", "steps/s", r.learner_alone.sps)
                .vs("env alone SPS", r.env_alone.sps),
            Row::new("pipeline SPS (askact train)", "steps/s", r.pipeline.sps)
                .vs("serial bound 1/(1/env + 1/learner)", r.serial_sps),
        ],
        notes: vec![
            if r.overlap {
                format!(
                    "bounded by the {} stage; the pipeline collects the next rollout beside \
                     the update (policy lag 1), the learner alone does them one after the other",
                    r.bound_by
                )
            } else {
                format!(
                    "bounded by the {} stage; the learner runs rollout and PPO update one after \
                     the other, so while it updates the actors wait (`--set \
                     learner.trainer.overlap_collection=true` overlaps them)",
                    r.bound_by
                )
            },
            format!(
                "timed: pipeline {} steps in {:.2} s, learner alone {} steps in {:.2} s, env alone {} steps in {:.2} s",
                r.pipeline.env_steps, r.pipeline.seconds, r.learner_alone.env_steps, r.learner_alone.seconds, r.env_alone.env_steps, r.env_alone.seconds
            ),
            format!("seconds per iteration, {}", e2e_phases("pipeline", &r.pipeline)),
            format!(
                "seconds per iteration, {}",
                e2e_phases("learner alone (both replays)", &r.learner_alone)
            ),
            format!(
                "learner alone just before the pipeline {:.1} SPS, just after {:.1} SPS: the \
                 machine's drift over the pipeline's run",
                r.learner_alone_before.sps, r.learner_alone_after.sps
            ),
            format!(
                "{} round(s), pipeline ÷ slower stage alone: {} (median round {}; range {:.2} to {:.2})",
                r.rounds.len(),
                r.rounds
                    .iter()
                    .map(|x| format!("{:.2}", x.ratio_vs_bound))
                    .collect::<Vec<_>>()
                    .join(", "),
                r.median_round + 1,
                r.ratio_min,
                r.ratio_max
            ),
            format!(
                "seconds per iteration, {} (recorded for the learner alone: {} steps)",
                e2e_phases("learner in this process on the actors", &r.learner_on_envs),
                r.recorded_steps
            ),
            format!(
                "seconds per iteration, {}",
                e2e_phases("learner alone with the actors up and idle", &r.learner_alone_actors_up)
            ),
        ],
        raw: raw(&r),
    })
}

/// One stage's time per iteration by phase, for the e2e notes.
fn e2e_phases(name: &str, stage: &bench_e2e::StageResult) -> String {
    match &stage.phases {
        Some(p) => format!(
            "{name}: wall {:.2} (iteration {:.2}, CPU {:.2}: act {:.2}, CPU {:.2}; env wait {:.2}, \
             bootstrap {:.2}, update {:.2}, CPU {:.2}: forward {:.2}, backward {:.2}, optimizer \
             {:.3}), episodes of {:.1} steps, {:.0} tokens per decision; the update fed {:.0} \
             rows of {:.0} tokens, {:.0}% of its positions padding",
            p.wall_s,
            p.iteration_s,
            p.iteration_cpu_s,
            p.act_s,
            p.act_cpu_s,
            p.env_s,
            p.bootstrap_s,
            p.update_s,
            p.update_cpu_s,
            p.forward_s,
            p.backward_s,
            p.optimizer_s,
            p.mean_episode_len,
            p.mean_context_tokens,
            p.update_rows,
            p.update_tokens,
            100.0 * p.update_padding
        ),
        None => format!("{name}: no iteration records"),
    }
}

/// Now as `YYYY-MM-DD HH:MM:SS` (UTC), without a date crate.
fn utc_now() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let (days, rem) = (secs / 86_400, secs % 86_400);
    // Civil from days (H. Hinnant's algorithm).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02} {:02}:{:02}:{:02}",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

#[cfg(test)]
mod tests {
    #[test]
    fn utc_format_is_plausible() {
        let t = super::utc_now();
        assert_eq!(t.len(), 19, "{t}");
        assert!(t.starts_with("20"), "{t}");
    }
}
