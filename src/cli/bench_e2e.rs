//! `askact bench e2e`: the whole pipeline's env steps per second (the real `askact train`
//! processes) against each stage measured alone in the same run, to show which stage
//! bounds it and how close the pipeline gets to that bound.
//!
//! - **learner-bound**: this process runs the learner's own `Trainer::iterate` (policy
//!   inference for every env, then the PPO update) on observations recorded from a
//!   fresh learner on the real envs (below): the same texts, frames, valid-action sets,
//!   labels and episode boundaries, replayed; no envs, no IPC. The same replay also runs
//!   once while the actors are still up and idle (what their presence costs).
//! - **env-bound**: the broker and the actors as `askact train` starts them, into a
//!   gather in this process that answers with a model-free random policy; no learner.
//!   Before that, untimed against the others, a fresh learner built as the pipeline's
//!   runs on those envs from their first episodes (the pipeline's own) for as many
//!   iterations as the pipeline, recorded for the learner alone.
//! - **pipeline**: `askact train` itself (broker + learner + actors, checkpoint only at
//!   the end, no final eval); SPS is taken between the learner's first and last
//!   iteration records, timed by polling its metrics file, so start-up is excluded.
//!
//! Both learner stages also report their time per iteration by phase (inference, env
//! wait, update), which says where the pipeline loses to the learner alone.

use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use learner::train::VecEnv;
use serde::Serialize;
use tch::Device;

use crate::run_config::{self, RunConfig};
use crate::supervise::{ChildSpec, RestartPolicy, Supervisor};

/// What e2e needs from the command line.
#[derive(Debug, Clone)]
pub struct E2eSettings {
    /// The run config; the embedded default when None.
    pub config: Option<PathBuf>,
    pub sets: Vec<String>,
    /// PPO iterations the pipeline and the learner-alone stage run (the first is warm-up).
    pub updates: u64,
    /// Pipeline runs, each followed by a replay: replay, pipeline, replay, pipeline, ...
    pub rounds: u32,
    /// The env-alone stage runs at least this long (it is fast; short runs are noisy).
    pub env_min_seconds: f64,
    /// Run directories and logs of the env-alone and pipeline stages (emptied first).
    pub work_dir: PathBuf,
}

#[derive(Debug, Clone, Serialize)]
pub struct StageResult {
    pub env_steps: u64,
    pub seconds: f64,
    pub sps: f64,
    /// Per-iteration means of the timed iterations (None for the env-alone stage).
    pub phases: Option<PhaseMeans>,
}

/// Where a timed iteration's wall time went, in seconds per iteration (means over the
/// iterations after the first), and how long its episodes were.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct PhaseMeans {
    pub iterations: usize,
    /// Wall time between iteration records over their count: `iteration_s` plus what
    /// happens between iterations (metrics, logging).
    pub wall_s: f64,
    pub iteration_s: f64,
    /// Policy inference in the rollout.
    pub act_s: f64,
    /// CPU seconds of the learner's thread in the iteration, in inference and in the
    /// update: below the wall figure, the thread waited for a core.
    pub iteration_cpu_s: f64,
    pub act_cpu_s: f64,
    pub update_cpu_s: f64,
    /// The env source's `observe` and `step`: for the pipeline, waiting on the actors.
    pub env_s: f64,
    pub bootstrap_s: f64,
    /// The update: forward, backward and optimizer.
    pub update_s: f64,
    /// The update's re-evaluation of the minibatches and its backward pass.
    pub forward_s: f64,
    pub backward_s: f64,
    /// The optimizer step alone: the same work whatever the data, so a pipeline figure
    /// above the learner-alone one is CPU taken by the other processes.
    pub optimizer_s: f64,
    /// Steps per finished episode (weighted by episodes).
    pub mean_episode_len: f64,
    /// Tokens per decision (context and action): the two stages' workloads compared.
    pub mean_context_tokens: f64,
    /// Share of the positions the update decoded that were padding (rows of unlike
    /// lengths in one batch).
    pub update_padding: f64,
    /// Decoder rows the update fed (after prefix packing) and their real tokens.
    pub update_rows: f64,
    pub update_tokens: f64,
}

impl PhaseMeans {
    /// From iteration records as the learner writes them (`IterationStats` as JSON).
    fn from_records(records: &[serde_json::Value], wall_s: f64) -> Self {
        let n = records.len().max(1) as f64;
        let f = |v: &serde_json::Value, path: &[&str]| {
            path.iter().fold(v, |v, k| &v[*k]).as_f64().unwrap_or(0.0)
        };
        let mean = |path: &[&str]| records.iter().map(|r| f(r, path)).sum::<f64>() / n;
        let (mut steps, mut episodes) = (0.0, 0.0);
        for r in records {
            let e = f(r, &["rollout", "episodes"]);
            steps += e * f(r, &["rollout", "mean_length"]);
            episodes += e;
        }
        PhaseMeans {
            iterations: records.len(),
            wall_s: wall_s / n,
            iteration_s: mean(&["iteration_s"]),
            act_s: mean(&["rollout", "perf", "act_s"]),
            iteration_cpu_s: mean(&["iteration_cpu_s"]),
            act_cpu_s: mean(&["rollout", "perf", "act_cpu_s"]),
            update_cpu_s: mean(&["update", "perf", "cpu_s"]),
            env_s: mean(&["rollout", "perf", "env_s"]),
            bootstrap_s: mean(&["rollout", "perf", "bootstrap_s"]),
            update_s: mean(&["update", "perf", "forward_s"])
                + mean(&["update", "perf", "backward_s"])
                + mean(&["update", "perf", "optimizer_s"]),
            forward_s: mean(&["update", "perf", "forward_s"]),
            backward_s: mean(&["update", "perf", "backward_s"]),
            optimizer_s: mean(&["update", "perf", "optimizer_s"]),
            mean_context_tokens: mean(&["rollout", "mean_context_tokens"]),
            update_rows: mean(&["update", "perf", "rows"]),
            update_tokens: mean(&["update", "perf", "tokens"]),
            update_padding: {
                let padded = mean(&["update", "perf", "padded_tokens"]);
                let real = mean(&["update", "perf", "tokens"]);
                if padded > 0.0 {
                    1.0 - real / padded
                } else {
                    0.0
                }
            },
            mean_episode_len: if episodes > 0.0 {
                steps / episodes
            } else {
                0.0
            },
        }
    }
}

/// One pipeline run and the replays just before and just after it.
#[derive(Debug, Clone, Serialize)]
pub struct E2eRound {
    pub pipeline_sps: f64,
    pub learner_before_sps: f64,
    pub learner_after_sps: f64,
    /// The two replays pooled.
    pub learner_sps: f64,
    /// pipeline ÷ the slower stage alone, the learner as this round's replays.
    pub ratio_vs_bound: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct E2eReport {
    pub method: &'static str,
    pub actors: u32,
    pub envs_per_actor: u32,
    pub total_envs: u64,
    pub height: u32,
    pub width: u32,
    pub policy: String,
    pub rollout_len: usize,
    /// The pipeline collected beside the update (`learner.trainer.overlap_collection`).
    pub overlap: bool,
    /// `train.cpu_affinity` of the pipeline's roles.
    pub cpu_affinity: run_config::CpuAffinity,
    pub judge: String,
    pub device: String,
    /// libtorch's CPU threads in every learner stage: the pipeline's `learner.threads`.
    pub learner_threads: i32,
    /// The two replays that bracket the median round's pipeline, pooled: the machine's
    /// speed drifts by 20-35% over minutes here, and the bracket cancels a steady drift.
    pub learner_alone: StageResult,
    /// The replay just before that pipeline, and the one just after it.
    pub learner_alone_before: StageResult,
    pub learner_alone_after: StageResult,
    /// Every round in order; the stages above are the median round's (by its ratio; the
    /// lower middle of an even count).
    pub rounds: Vec<E2eRound>,
    /// Index into `rounds` of the median round.
    pub median_round: usize,
    /// The learner in this process on the env-alone stage's envs: the run the learner
    /// alone replays (the pipeline without its process boundary; not a baseline).
    pub learner_on_envs: StageResult,
    /// The learner alone's replay run while the env-alone stage's actors and broker were
    /// up and idle, waiting for actions (not a baseline: what their presence costs).
    pub learner_alone_actors_up: StageResult,
    /// Decisions (each of every env) the learner alone replayed.
    pub recorded_steps: usize,
    pub env_alone: StageResult,
    pub pipeline: StageResult,
    /// "learner" or "env": the slower stage alone (every replay pooled against env alone).
    pub bound_by: String,
    /// The median round's slower stage alone.
    pub bound_sps: f64,
    /// The median round's pipeline ÷ its slower stage alone (goal ≥ 0.95).
    pub ratio_vs_bound: f64,
    /// The lowest and highest round's ratio.
    pub ratio_min: f64,
    pub ratio_max: f64,
    /// 1 / (1/env + 1/learner): what the pipeline would reach if the stages never overlapped.
    pub serial_sps: f64,
    pub ratio_vs_serial: f64,
}

pub fn run(s: &E2eSettings) -> anyhow::Result<E2eReport> {
    if s.updates < 2 {
        bail!("e2e needs at least 2 PPO iterations (the first is warm-up)");
    }
    if s.rounds < 1 {
        bail!("e2e needs at least 1 round");
    }
    let cfg: RunConfig = crate::config::load(s.config.as_deref(), &s.sets)?;
    if !matches!(cfg.learner.source, learner::run::EnvSource::Gather(_)) {
        bail!("e2e measures the multi-process pipeline: learner.source.kind must be \"gather\"");
    }
    let total_envs = u64::from(cfg.train.actors.max(1)) * u64::from(cfg.actor.n_envs.max(1));
    let rollout_len = cfg.learner.trainer.ppo.rollout_len.max(1);
    let device = if cfg.learner.cuda {
        Device::cuda_if_available()
    } else {
        Device::Cpu
    };
    // The learner stages run at the pipeline's learner's threads: until 2026-12-25 they
    // ran at libtorch's default (two here) against the pipeline's one.
    let learner_threads = learner::run::set_threads(cfg.learner.threads);
    let work = &s.work_dir;
    if work.exists() {
        std::fs::remove_dir_all(work).with_context(|| format!("emptying {}", work.display()))?;
    }

    let tokenizer = Arc::new(learner::tokenizer::Tokenizer::load_default(
        cfg.learner.tokenizer.as_deref(),
    )?);
    eprintln!(
        "e2e: env alone (broker + {} actors + gather, random policy), then the learner on \
         them (recorded)",
        cfg.train.actors
    );
    let env_steps = rollout_len as u64 * (s.updates - 1);
    let stages = env_alone(
        &cfg,
        &work.join("env"),
        env_steps,
        s.env_min_seconds,
        &tokenizer,
        s.updates,
        device,
    )?;
    let env_alone = stages.env_alone;
    eprintln!("e2e: env alone {:.1} SPS", env_alone.sps);
    let recorded_steps = stages.recording.steps();
    eprintln!(
        "e2e: learner alone ({total_envs} envs, rollout {rollout_len}, replaying \
         {recorded_steps} recorded steps, {device:?})"
    );
    let (first, mut recording) =
        learner_alone(&cfg, &tokenizer, stages.recording, s.updates, device)?;
    eprintln!("e2e: learner alone {:.1} SPS", first.stage.sps);
    // replay, pipeline, replay, pipeline, ...: each pipeline between two replays.
    let mut replays = vec![first];
    let mut pipelines = Vec::new();
    for round in 1..=s.rounds {
        eprintln!(
            "e2e: round {round}/{}: pipeline (askact train, {} iterations)",
            s.rounds, s.updates
        );
        let dir = work.join(format!("pipeline-{round}"));
        let p = pipeline(s, &dir, total_envs, rollout_len)?;
        eprintln!("e2e: pipeline {:.1} SPS", p.sps);
        let (after, back) = learner_alone(&cfg, &tokenizer, recording, s.updates, device)?;
        recording = back;
        eprintln!("e2e: learner alone {:.1} SPS", after.stage.sps);
        pipelines.push(p);
        replays.push(after);
    }
    let all_replays: u64 = replays.iter().map(|r| r.stage.env_steps).sum();
    let all_seconds: f64 = replays.iter().map(|r| r.stage.seconds).sum();
    let bound_by = if all_replays as f64 / all_seconds.max(1e-9) <= env_alone.sps {
        "learner"
    } else {
        "env"
    };
    let bound = |learner_sps: f64| {
        if bound_by == "learner" {
            learner_sps
        } else {
            env_alone.sps
        }
    };
    let rounds: Vec<E2eRound> = pipelines
        .iter()
        .zip(replays.windows(2))
        .map(|(p, pair)| {
            let learner_sps = pair[0].pooled(&pair[1]).sps;
            E2eRound {
                pipeline_sps: p.sps,
                learner_before_sps: pair[0].stage.sps,
                learner_after_sps: pair[1].stage.sps,
                learner_sps,
                ratio_vs_bound: p.sps / bound(learner_sps).max(1e-9),
            }
        })
        .collect();
    let mut order: Vec<usize> = (0..rounds.len()).collect();
    order.sort_by(|&a, &b| {
        rounds[a]
            .ratio_vs_bound
            .total_cmp(&rounds[b].ratio_vs_bound)
    });
    let median_round = order[(order.len() - 1) / 2];
    let ratios = || rounds.iter().map(|r| r.ratio_vs_bound);
    let (ratio_min, ratio_max) = (
        ratios().fold(f64::INFINITY, f64::min),
        ratios().fold(f64::NEG_INFINITY, f64::max),
    );
    let (before, after) = (&replays[median_round], &replays[median_round + 1]);
    let learner_alone = before.pooled(after);
    let pipeline = pipelines.swap_remove(median_round);
    let bound_sps = bound(learner_alone.sps);
    let ratio_vs_bound = rounds[median_round].ratio_vs_bound;
    let serial_sps = 1.0 / (1.0 / learner_alone.sps.max(1e-9) + 1.0 / env_alone.sps.max(1e-9));
    Ok(E2eReport {
        method: "learner alone = Trainer::iterate in this process replaying the observations \
                 a learner built as the pipeline's saw on the real envs (no envs, no IPC), just \
                 before and just after each pipeline run, the two pooled; env \
                 alone = broker + actors as `askact train` starts them, into an in-process \
                 gather with a random policy (no learner); pipeline = \
                 `askact train` itself (checkpoint only at the end, no eval), SPS between the first \
                 and last learner iteration records (metrics file polled every 10 ms); the ratio \
                 is the median round's",
        actors: cfg.train.actors,
        envs_per_actor: cfg.actor.n_envs,
        total_envs,
        height: cfg.actor.height,
        width: cfg.actor.width,
        policy: cfg.learner.trainer.policy.name.clone(),
        rollout_len,
        overlap: cfg.learner.trainer.overlap_collection,
        cpu_affinity: cfg.train.cpu_affinity,
        judge: format!("{:?}", cfg.broker.judge.mode).to_lowercase(),
        device: format!("{device:?}"),
        learner_threads,
        bound_by: bound_by.into(),
        bound_sps,
        ratio_vs_bound,
        ratio_min,
        ratio_max,
        serial_sps,
        ratio_vs_serial: pipeline.sps / serial_sps.max(1e-9),
        learner_alone,
        learner_alone_before: before.stage.clone(),
        learner_alone_after: after.stage.clone(),
        rounds,
        median_round,
        learner_on_envs: stages.recorded.stage,
        learner_alone_actors_up: stages.alone_actors_up.stage,
        recorded_steps,
        env_alone,
        pipeline,
    })
}

/// The learner as both learner stages run it: synchronous (rollout inference, then the
/// update; the bound the pipeline is measured against, overlapped or not), every
/// iteration at `ppo.rollout_len`, as the pipeline and the report.
fn alone_trainer(
    cfg: &RunConfig,
    tokenizer: &Arc<learner::tokenizer::Tokenizer>,
    n_envs: usize,
    device: Device,
) -> anyhow::Result<learner::train::Trainer> {
    let mut trainer_cfg = cfg.learner.trainer.clone();
    trainer_cfg.overlap_collection = false;
    trainer_cfg.warm_start_rollout_len = 0;
    learner::train::Trainer::new(trainer_cfg, tokenizer.clone(), n_envs, device)
        .context("building the learner")
}

/// A timed learner stage and the iteration records its phase means came from.
struct Timed {
    stage: StageResult,
    records: Vec<serde_json::Value>,
}

impl Timed {
    fn new(env_steps: u64, seconds: f64, records: Vec<serde_json::Value>) -> Self {
        let stage = StageResult {
            env_steps,
            seconds,
            sps: env_steps as f64 / seconds.max(1e-9),
            phases: Some(PhaseMeans::from_records(&records, seconds)),
        };
        Timed { stage, records }
    }

    /// Both stages as one: their steps over their seconds, phase means over all records.
    fn pooled(&self, other: &Timed) -> StageResult {
        let records = [self.records.as_slice(), other.records.as_slice()].concat();
        let steps = self.stage.env_steps + other.stage.env_steps;
        Timed::new(steps, self.stage.seconds + other.stage.seconds, records).stage
    }
}

/// `updates` iterations of a fresh learner on `env`: the first untimed (warm-up).
fn iterate_timed(
    trainer: &mut learner::train::Trainer,
    env: &mut dyn learner::train::VecEnv,
    updates: u64,
) -> anyhow::Result<Timed> {
    trainer.iterate(env).context("warm-up iteration")?;
    let start = Instant::now();
    let mut steps = 0u64;
    let mut records = Vec::new();
    for _ in 1..updates {
        let it = trainer.iterate(env).context("learner iteration")?;
        steps += it.rollout.steps as u64;
        records.push(serde_json::to_value(&it).context("an iteration record")?);
    }
    Ok(Timed::new(steps, start.elapsed().as_secs_f64(), records))
}

/// The learner alone: a fresh learner, built as the recording one was, iterating on the
/// replayed observations (no envs, no IPC); the recording comes back for another replay.
fn learner_alone(
    cfg: &RunConfig,
    tokenizer: &Arc<learner::tokenizer::Tokenizer>,
    recording: learner::replay_env::Recording,
    updates: u64,
    device: Device,
) -> anyhow::Result<(Timed, learner::replay_env::Recording)> {
    let mut env = learner::replay_env::ReplayEnv::new(recording)?;
    let mut trainer = alone_trainer(cfg, tokenizer, env.n_envs(), device)?;
    let stage = iterate_timed(&mut trainer, &mut env, updates)?;
    Ok((stage, env.into_recording()))
}

fn spawn_role(
    sup: &mut Supervisor,
    name: &str,
    role: &str,
    config: &Path,
    extra: &[String],
    logs: &Path,
) -> anyhow::Result<()> {
    let mut args: Vec<std::ffi::OsString> = vec![
        role.into(),
        "--config".into(),
        config.as_os_str().to_owned(),
    ];
    args.extend(extra.iter().map(Into::into));
    sup.spawn(ChildSpec {
        name: name.into(),
        args,
        env: vec![],
        policy: RestartPolicy::Essential,
        log_path: logs.join(format!("{name}.log")),
        cpus: None,
    })
    .with_context(|| format!("starting the {name}"))
}

/// The env-alone stage, then what the learner alone replays.
struct EnvStages {
    env_alone: StageResult,
    /// The learner in this process on the same envs (not timed against the others).
    recorded: Timed,
    /// The learner alone's replay while the actors were still up.
    alone_actors_up: Timed,
    recording: learner::replay_env::Recording,
}

/// A fresh learner on the actors for `updates` iterations, recorded; the recording
/// replayed by another while the actors wait; then the envs into a random policy (timed).
fn env_alone(
    cfg: &RunConfig,
    dir: &Path,
    min_steps: u64,
    min_seconds: f64,
    tokenizer: &Arc<learner::tokenizer::Tokenizer>,
    updates: u64,
    device: Device,
) -> anyhow::Result<EnvStages> {
    let layout = run_config::RunLayout::create(dir)?;
    let run_id = run_config::fresh_run_id();
    let prefix = run_id.to_lowercase();
    shm_schema::sweep_run_resources(&prefix).context("cleaning stale shared memory")?;
    let roles = run_config::write_role_configs(cfg, &layout, &run_id, &prefix, false)?;
    let learner::run::EnvSource::Gather(source) = &cfg.learner.source else {
        bail!("e2e measures the multi-process pipeline: learner.source.kind must be \"gather\"");
    };
    let mut gather_cfg = source.gather.clone();
    let mut transport = cfg.transport.clone();
    transport.run_id = run_id.clone();
    transport.prefix = prefix.clone();
    transport.max_actors = transport.max_actors.max(cfg.train.actors as usize);
    gather_cfg.transport = transport;
    gather_cfg.step_timeout_s = Some(120);

    let exe = std::env::current_exe().context("locating the askact binary")?;
    let mut sup = Supervisor::new(exe);
    let (space, fallback) = source.action_tables()?;
    let result = (|| -> anyhow::Result<EnvStages> {
        spawn_role(
            &mut sup,
            "broker",
            "broker",
            &roles.broker,
            &[],
            &layout.logs,
        )?;
        // Subscribe before the actors start: frames sent earlier are not replayed.
        let mut gather = ::gather::Gather::new(gather_cfg).context("starting the gather")?;
        // The pipeline's learner refuses the same frames.
        gather.set_frame_checks(learner::run::frame_checks(
            &space,
            cfg.learner.trainer.warm_start_updates > 0,
        ));
        for id in 0..cfg.train.actors {
            let extra = ["--actor-id".to_string(), id.to_string()];
            spawn_role(
                &mut sup,
                &format!("actor-{id}"),
                "actor",
                &roles.actor,
                &extra,
                &layout.logs,
            )?;
        }
        // Joined without stepping, as the pipeline's learner waits: the recording then
        // starts from the actors' first episodes, the pipeline's own.
        let here = learner::run::wait_for_actors(&mut gather, cfg.train.actors, 120)?;
        if here < cfg.train.actors {
            bail!(
                "only {here} of {} actors joined within 120 s; see {}",
                cfg.train.actors,
                layout.logs.display()
            );
        }
        let image_size = cfg.learner.trainer.policy.image_size;
        let mut envs = learner::gather_env::GatherEnv::new(gather, space, fallback, image_size)
            .context("the learner on the actors")?;
        let mut trainer = alone_trainer(cfg, tokenizer, envs.n_envs(), device)?;
        let mut recorder = learner::replay_env::RecordingEnv::new(&mut envs);
        let recorded = iterate_timed(&mut trainer, &mut recorder, updates)?;
        drop(trainer);
        // The same replay as the learner alone's, while the actors are up and idle (they
        // wait for actions): what their presence alone costs the learner.
        let (alone_actors_up, recording) =
            learner_alone(cfg, tokenizer, recorder.finish(), updates, device)?;
        let mut gather = envs.into_gather();
        let mut policy = ::gather::policy::VocabularyPolicy::new(cfg.run.seed);
        let start = Instant::now();
        let (mut env_steps, mut batches) = (0u64, 0u64);
        while batches < min_steps || start.elapsed().as_secs_f64() < min_seconds {
            env_steps += gather.step_with(&mut policy).context("gather step")? as u64;
            batches += 1;
        }
        let seconds = start.elapsed().as_secs_f64();
        let env_alone = StageResult {
            env_steps,
            seconds,
            sps: env_steps as f64 / seconds.max(1e-9),
            phases: None,
        };
        let stats = gather.close();
        if stats.actors_died > 0 {
            bail!(
                "{} actor(s) died during the env-alone stage; see {}",
                stats.actors_died,
                layout.logs.display()
            );
        }
        Ok(EnvStages {
            env_alone,
            recorded,
            alone_actors_up,
            recording,
        })
    })();
    sup.stop(&["actor", "broker"], libc::SIGINT, Duration::from_secs(10));
    let _ = shm_schema::sweep_run_resources(&prefix);
    result
}

/// `askact train --no-eval` with a bench's config and overrides (the benches that run
/// the whole pipeline add their own `--set`s after these).
pub(super) fn train_command(exe: &Path, config: Option<&Path>, sets: &[String]) -> Command {
    let mut cmd = Command::new(exe);
    cmd.arg("train").arg("--no-eval");
    if let Some(c) = config {
        cmd.arg("--config").arg(c);
    }
    for set in sets {
        cmd.arg("--set").arg(set);
    }
    cmd
}

fn pipeline(
    s: &E2eSettings,
    dir: &Path,
    total_envs: u64,
    rollout_len: usize,
) -> anyhow::Result<StageResult> {
    let exe = std::env::current_exe().context("locating the askact binary")?;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let run_dir = dir.join("run");
    let total_steps = total_envs * rollout_len as u64 * s.updates;
    let mut cmd = train_command(&exe, s.config.as_deref(), &s.sets);
    cmd.arg("--set")
        .arg(format!("run.dir={}", run_dir.display()))
        .arg("--set")
        .arg(format!("train.total_steps={total_steps}"))
        .arg("--set")
        .arg("learner.checkpoint_every=0")
        .arg("--set")
        .arg("learner.trainer.warm_start_rollout_len=0")
        // Held-out evaluations are not the pipeline's throughput.
        .arg("--set")
        .arg("learner.source.eval_every=0");
    let log_path = dir.join("train.log");
    let log = std::fs::File::create(&log_path)
        .with_context(|| format!("creating {}", log_path.display()))?;
    let mut child = cmd
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        .spawn()
        .context("starting askact train")?;
    let metrics = run_config::RunLayout::at(&run_dir).metrics_path();
    let mut reader = None;
    let mut marks: Vec<(u64, Instant)> = Vec::new();
    let mut records = Vec::new();
    let mut pending = String::new();
    let status = loop {
        let exited = child.try_wait()?;
        if reader.is_none() {
            reader = std::fs::File::open(&metrics)
                .ok()
                .map(std::io::BufReader::new);
        }
        if let Some(r) = reader.as_mut() {
            loop {
                let mut line = String::new();
                match r.read_line(&mut line) {
                    Ok(0) | Err(_) => break,
                    Ok(_) => {
                        pending.push_str(&line);
                        if !pending.ends_with('\n') {
                            continue;
                        }
                        let now = Instant::now();
                        if let Ok(v) = serde_json::from_str::<serde_json::Value>(&pending) {
                            if let Some(step) = v["counters"]["global_step"].as_u64() {
                                marks.push((step, now));
                                records.push(v);
                            }
                        }
                        pending.clear();
                    }
                }
            }
        }
        if let Some(status) = exited {
            break status;
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    if !status.success() {
        let text = std::fs::read_to_string(&log_path).unwrap_or_default();
        let tail: Vec<&str> = text.lines().rev().take(15).collect();
        let tail: Vec<&str> = tail.into_iter().rev().collect();
        bail!("askact train failed ({status}):\n{}", tail.join("\n"));
    }
    let (Some(first), Some(last)) = (marks.first(), marks.last()) else {
        bail!(
            "the pipeline wrote no iteration records to {}",
            metrics.display()
        );
    };
    if marks.len() < 2 {
        bail!("the pipeline wrote only one iteration record; raise --e2e-updates");
    }
    let env_steps = last.0 - first.0;
    let seconds = (last.1 - first.1).as_secs_f64();
    // Logs stay for inspection; the checkpoint (large for big policies) does not.
    let _ = std::fs::remove_dir_all(run_config::RunLayout::at(&run_dir).checkpoints);
    Ok(StageResult {
        env_steps,
        seconds,
        sps: env_steps as f64 / seconds.max(1e-9),
        // The first record closes the untimed warm-up iteration.
        phases: Some(PhaseMeans::from_records(&records[1..], seconds)),
    })
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    #[test]
    fn phase_means_weigh_episode_length_by_episodes() {
        let rec = |episodes: u64, len: f64, act: f64| {
            serde_json::json!({
                "iteration_s": 2.0,
                "rollout": {"episodes": episodes, "mean_length": len,
                            "perf": {"act_s": act, "env_s": 0.5, "bootstrap_s": 0.1}},
                "update": {"perf": {"forward_s": 0.4, "backward_s": 0.5, "optimizer_s": 0.1,
                    "tokens": 300, "padded_tokens": 400}},
                "counters": {"global_step": 64},
            })
        };
        let p = super::PhaseMeans::from_records(&[rec(3, 10.0, 1.0), rec(1, 6.0, 2.0)], 5.0);
        assert_eq!(p.iterations, 2);
        assert!((p.mean_episode_len - 9.0).abs() < 1e-9, "{p:?}");
        assert!((p.act_s - 1.5).abs() < 1e-9 && (p.update_s - 1.0).abs() < 1e-9);
        assert!((p.optimizer_s - 0.1).abs() < 1e-9);
        assert!(
            (p.update_padding - 0.25).abs() < 1e-9,
            "{}",
            p.update_padding
        );
        assert!((p.wall_s - 2.5).abs() < 1e-9 && (p.env_s - 0.5).abs() < 1e-9);
        // No finished episode: length 0, not NaN.
        let p = super::PhaseMeans::from_records(&[rec(0, 0.0, 1.0)], 1.0);
        assert_eq!(p.mean_episode_len, 0.0);
    }

    use crate::run_config::RunConfig;

    fn load(path: &str) -> RunConfig {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(path);
        crate::config::load(Some(&path), &[]).unwrap_or_else(|e| panic!("{path:?}: {e}"))
    }

    #[test]
    fn default_config_parses_as_train_reads_it() {
        let cfg = load("configs/default.toml");
        assert_eq!(cfg.learner.trainer.policy.name, "tiny");
        // The actors render at the policy's input size: no resize in the learner.
        assert_eq!(cfg.actor.height, 64);
        assert_eq!(cfg.actor.width, 64);
        assert_eq!(cfg.learner.trainer.policy.image_size, 64);
    }

    #[test]
    fn paper_config_is_the_papers_setup() {
        let cfg = load("configs/paper.toml");
        let envs = cfg.train.actors * cfg.actor.n_envs;
        assert_eq!(envs, 24, "24 envs per GPU");
        assert_eq!((cfg.actor.height, cfg.actor.width), (384, 384));
        let policy = &cfg.learner.trainer.policy;
        assert_eq!(policy, &learner::policy::PolicyConfig::llava_ov_0_5b());
        policy.validate().unwrap();
        assert_eq!(cfg.broker.judge.mode, broker::judge::JudgeMode::OpenAi);
        assert!(cfg.broker.judge.openai.servers.len() >= 2);
        let ppo = &cfg.learner.trainer.ppo;
        assert_eq!(ppo.rollout_len, 24);
        assert_eq!((ppo.update_epochs, ppo.num_minibatches), (2, 2));
        assert_eq!(ppo.learning_rate, 2.5e-4);
        assert_eq!(ppo.adam_eps, 1e-5);
        assert_eq!(ppo.clip_coef, 0.2);
        assert_eq!((ppo.gamma, ppo.gae_lambda), (0.99, 0.95));
        assert_eq!((ppo.vf_coef, ppo.max_grad_norm), (0.5, 0.2));
        assert!(matches!(
            cfg.learner.source,
            learner::run::EnvSource::Gather(_)
        ));
        // The embedded default is the file on disk.
        let embedded: RunConfig = crate::config::load(None, &[]).unwrap();
        assert_eq!(
            toml::to_string(&embedded).unwrap(),
            toml::to_string(&load("configs/default.toml")).unwrap()
        );
    }
}
