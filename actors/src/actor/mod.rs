//! The `askact actor` role: M envs rendered in place into loaned obs samples, stepped
//! with the learner's actions, asking the broker when an action is `ask(...)`.

use std::collections::HashSet;
use std::mem::MaybeUninit;
use std::time::{Duration, Instant};

use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::port::LoanError;
use iceoryx2::prelude::*;
use serde::{Deserialize, Serialize};
use shm_schema::judge::JudgePending;
use shm_schema::{
    announce_kind, inbox_event, obs_flags, write_text, ActionMsg, Announce, InboxNotifier,
    ObsHeader, ObsPublisher, Transport, TransportConfig, WireRewardTerms, MAX_PROPRIO,
};

mod slots;

use crate::env_source::{ActorEnv, EnvStep, StepInfo, SyntheticEnv};
use crate::tokens::WireTokenizer;

/// Who answers `ask(...)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum JudgeMode {
    /// The broker's judge over the request–response service (training).
    #[default]
    Broker,
    /// The env's exact oracle in-process (tests and benches without a broker).
    Oracle,
}

/// What the envs are.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum EnvKind {
    /// The Ask-to-Act world drawn by the wgpu renderer.
    #[default]
    Sim,
    /// A seeded stand-in with cheap frames (transport tests and benches).
    Synthetic,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActorConfig {
    pub env: EnvKind,
    /// Training episodes generated at start; resets draw from them by seed.
    pub episode_pool: usize,
    #[serde(skip_serializing_if = "TransportConfig::is_default")]
    pub transport: TransportConfig,
    pub actor_id: u32,
    pub n_envs: u32,
    pub height: u32,
    pub width: u32,
    pub seed: u64,
    pub max_episode_steps: u32,
    pub judge: JudgeMode,
    /// Stop after this many env steps in total (tests); `None` runs until SIGTERM/SIGINT.
    pub max_steps: Option<u64>,
    /// Claim another wire layout version: only for the mismatch test.
    pub layout_version_override: Option<u32>,
    /// Send frames that break the learner's frame checks: only for the bad-input tests.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub test_fault: Option<WireFault>,
    /// How often the loop wakes without events (liveness, retries); not a busy poll.
    pub tick_ms: u64,
    /// The world (rewards, budget, step limit, scenes); `askact train` copies the run's
    /// `[sim]` section here. Left out of written configs while it is the default.
    #[serde(skip_serializing_if = "is_default_sim")]
    pub sim: sim::SimConfig,
    /// The Qwen2 `tokenizer.json` whose ids go on the wire; `None` looks for
    /// `$ASKACT_TOKENIZER`, then `assets/qwen2/tokenizer.json` under the current
    /// directory and under the source checkout ([`shm_schema::vocab::candidates`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tokenizer: Option<std::path::PathBuf>,
    /// The update of the checkpoint a resumed run starts from (`askact train --resume`
    /// sets it). Mixed into the episode seeds with `restarts`, so that a resumed run or a
    /// restarted actor draws new episode seeds instead of its first ones again; 0 and 0
    /// (a fresh start) leave the seeds as they were.
    #[serde(skip_serializing_if = "is_zero")]
    pub resumed_at_update: u64,
    /// How often the launcher restarted this actor (`askact actor` reads it from
    /// `ASKACT_RESTARTS`); not part of a written config.
    #[serde(skip)]
    pub restarts: u32,
}

fn is_zero(v: &u64) -> bool {
    *v == 0
}

impl ActorConfig {
    /// The seed the episode seeds derive from: `seed` on a fresh start, another one for
    /// each resume point and restart (the episode pool itself stays the one of `seed`).
    pub fn episode_base_seed(&self) -> u64 {
        if self.resumed_at_update == 0 && self.restarts == 0 {
            return self.seed;
        }
        self.seed ^ splitmix(self.resumed_at_update.rotate_left(32) ^ u64::from(self.restarts))
    }
}

fn is_default_sim(cfg: &sim::SimConfig) -> bool {
    *cfg == sim::SimConfig::default()
}

/// A deliberate defect in every frame an actor sends (`actor.test_fault`, tests only).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WireFault {
    /// No expert label.
    NoExpertLabel,
    /// A valid-action index past any action space.
    ActionIndexOutOfRange,
    /// An expert label the frame's valid actions leave out.
    ExpertNotValid,
}

impl Default for ActorConfig {
    fn default() -> Self {
        ActorConfig {
            env: EnvKind::Sim,
            episode_pool: 32,
            transport: TransportConfig::default(),
            actor_id: 0,
            n_envs: 2,
            height: 128,
            width: 128,
            seed: 0,
            max_episode_steps: 24,
            judge: JudgeMode::Broker,
            max_steps: None,
            layout_version_override: None,
            test_fault: None,
            tick_ms: 100,
            sim: sim::SimConfig::default(),
            tokenizer: None,
            resumed_at_update: 0,
            restarts: 0,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ActorError {
    #[error("actor {actor_id}: n_envs {n_envs} must be 1..={max} (transport.max_envs_per_actor)")]
    EnvCount {
        actor_id: u32,
        n_envs: u32,
        max: usize,
    },
    #[error("actor {actor_id}: frame {height}x{width} is empty or too large")]
    FrameSize {
        actor_id: u32,
        height: u32,
        width: u32,
    },
    #[error("actor {actor_id}: actor_id must be below transport.max_actors ({max})")]
    ActorId { actor_id: u32, max: usize },
    #[error("actor {actor_id}: loading the tokenizer")]
    Tokenizer {
        actor_id: u32,
        #[source]
        source: crate::tokens::TokenizerLoadError,
    },
    #[error(transparent)]
    Transport(#[from] shm_schema::TransportError),
    #[error(transparent)]
    Open(#[from] shm_schema::OpenServiceError),
    #[error(transparent)]
    Port(#[from] shm_schema::PortError),
    #[error("actor {actor_id}: {what}: {reason}")]
    Io {
        actor_id: u32,
        what: &'static str,
        reason: String,
    },
}

/// What one actor did, returned at clean exit.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct ActorSummary {
    pub steps: u64,
    pub episodes: u64,
    pub frames_published: u64,
    pub judge_requests: u64,
    pub dropped_actions: u64,
    /// Obs published a second time for a subscriber that joined late (`obs_flags::RESENT`).
    pub frames_resent: u64,
}

type ObsSampleUninit =
    iceoryx2::sample_mut_uninit::SampleMutUninit<shm_schema::Ipc, [MaybeUninit<u8>], ObsHeader>;

/// The ids of the obs service's subscribers now.
fn obs_subscriber_ids(service: &shm_schema::ObsService) -> HashSet<u128> {
    let mut ids = HashSet::new();
    service.dynamic_config().list_subscribers(|details| {
        ids.insert(details.subscriber_id.value());
        CallbackProgression::Continue
    });
    ids
}

enum Waiting {
    /// Published an obs; waiting for the learner's action for it.
    Action,
    /// Sent a question (at the instant); waiting for the broker's verdict.
    Judge(JudgePending, Instant),
    /// A question that could not be sent yet (no judge server up).
    JudgeQueued(Vec<u8>),
    /// Nothing could receive the last obs; publish it again when a learner is up.
    Republish,
}

struct EnvSlot {
    env: Box<dyn ActorEnv>,
    /// seq of the next obs; the last published obs had `next_seq - 1`.
    next_seq: u64,
    steps: u64,
    episode_id: u64,
    episode_seed: u64,
    episodes: u64,
    waiting: Waiting,
    /// Outcome of the last step, reported in the next obs.
    last: Option<StepInfo>,
    /// Round trip and fallback flag of the verdict behind `last`, if it was a question.
    last_judge: Option<(u32, bool)>,
    /// The action text of the step in progress (reported with its outcome).
    action: String,
    episode_start: bool,
    /// The header of the last obs published, for a resend.
    sent: Option<Box<ObsHeader>>,
}

fn splitmix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// The seed of an env's `n`-th episode: a pure function of the actor seed and ids.
pub fn episode_seed(seed: u64, actor_id: u32, env_id: u32, n: u64) -> u64 {
    splitmix(
        seed ^ splitmix(u64::from(actor_id) << 32 | u64::from(env_id))
            ^ splitmix(n.wrapping_add(1)),
    )
}

struct Actor<'a> {
    cfg: &'a ActorConfig,
    transport: &'a Transport,
    instance: u64,
    frame_bytes: usize,
    publisher: ObsPublisher,
    learner: InboxNotifier,
    broker: InboxNotifier,
    obs_service: shm_schema::ObsService,
    judge_service: shm_schema::JudgeService,
    judge_client: shm_schema::judge::JudgeClient,
    envs: Vec<EnvSlot>,
    tokenizer: &'a WireTokenizer,
    summary: ActorSummary,
    next_request_id: u64,
    warned_no_judge: bool,
}

pub fn run(cfg: ActorConfig) -> Result<ActorSummary, ActorError> {
    let t = &cfg.transport;
    if cfg.n_envs == 0 || cfg.n_envs as usize > t.max_envs_per_actor {
        return Err(ActorError::EnvCount {
            actor_id: cfg.actor_id,
            n_envs: cfg.n_envs,
            max: t.max_envs_per_actor,
        });
    }
    if cfg.actor_id as usize >= t.max_actors {
        return Err(ActorError::ActorId {
            actor_id: cfg.actor_id,
            max: t.max_actors,
        });
    }
    let frame_bytes = cfg.height as usize * cfg.width as usize * 3;
    if frame_bytes == 0 || frame_bytes > u32::MAX as usize {
        return Err(ActorError::FrameSize {
            actor_id: cfg.actor_id,
            height: cfg.height,
            width: cfg.width,
        });
    }
    let tokenizer =
        WireTokenizer::load(cfg.tokenizer.as_deref()).map_err(|source| ActorError::Tokenizer {
            actor_id: cfg.actor_id,
            source,
        })?;
    let swept = shm_schema::sweep_dead_nodes(&t.prefix).map_err(|e| ActorError::Io {
        actor_id: cfg.actor_id,
        what: "sweeping stale resources",
        reason: e.to_string(),
    })?;
    if swept.dead_nodes_cleaned > 0 {
        tracing::info!(?swept, "cleaned stale iceoryx2 resources");
    }
    let node_name = format!("actor-{}", cfg.actor_id);
    let transport = match cfg.layout_version_override {
        Some(v) => Transport::with_layout_version(t, &node_name, v)?,
        None => Transport::new(t, &node_name)?,
    };
    let summary = run_with(&cfg, &transport, &tokenizer, frame_bytes)?;
    if let Err(err) = transport.close() {
        tracing::warn!(%err, "sweeping at exit failed");
    }
    Ok(summary)
}

fn make_envs(cfg: &ActorConfig) -> Result<Vec<Box<dyn ActorEnv>>, ActorError> {
    let n = cfg.n_envs as usize;
    match cfg.env {
        EnvKind::Synthetic => Ok((0..n)
            .map(|_| Box::new(SyntheticEnv::new(cfg.max_episode_steps)) as Box<dyn ActorEnv>)
            .collect()),
        EnvKind::Sim => {
            let fail = |e: crate::sim_env::SimEnvError| ActorError::Io {
                actor_id: cfg.actor_id,
                what: "starting the sim envs",
                reason: e.to_string(),
            };
            let shared = crate::sim_env::SimShared::new(
                cfg.seed,
                cfg.episode_pool,
                cfg.height,
                cfg.width,
                &cfg.sim,
            )
            .map_err(fail)?;
            (0..n)
                .map(|_| {
                    Ok(
                        Box::new(crate::sim_env::SimEnv::new(shared.clone()).map_err(fail)?)
                            as Box<dyn ActorEnv>,
                    )
                })
                .collect()
        }
    }
}

fn run_with(
    cfg: &ActorConfig,
    transport: &Transport,
    tokenizer: &WireTokenizer,
    frame_bytes: usize,
) -> Result<ActorSummary, ActorError> {
    let names = transport.names().clone();
    let obs_service = transport.obs_service()?;
    let action_service = transport.action_service(cfg.actor_id)?;
    let announce_service = transport.announce_service()?;
    let judge_service = transport.judge_service()?;
    let inbox_name = names.actor_inbox(cfg.actor_id);
    let inbox = transport.inbox_service(&inbox_name)?;
    let listener = transport.inbox_listener(&inbox, &inbox_name)?;
    let learner_service = transport.inbox_service(&names.learner_inbox())?;
    let broker_service = transport.inbox_service(&names.broker_inbox())?;
    let actions = transport.action_subscriber(&action_service, cfg.actor_id)?;
    let announcer = transport.announce_publisher(&announce_service)?;
    let mut actor = Actor {
        cfg,
        transport,
        instance: splitmix(shm_schema::now_ns() ^ u64::from(std::process::id())),
        frame_bytes,
        publisher: transport.obs_publisher(&obs_service, frame_bytes)?,
        learner: transport.inbox_notifier(&learner_service, &names.learner_inbox())?,
        broker: transport.inbox_notifier(&broker_service, &names.broker_inbox())?,
        judge_client: transport.judge_client(&judge_service)?,
        obs_service,
        judge_service,
        envs: make_envs(cfg)?
            .into_iter()
            .map(|env| EnvSlot {
                env,
                next_seq: 0,
                steps: 0,
                episode_id: 0,
                episode_seed: 0,
                episodes: 0,
                waiting: Waiting::Republish,
                last: None,
                last_judge: None,
                action: String::new(),
                episode_start: true,
                sent: None,
            })
            .collect(),
        tokenizer,
        summary: ActorSummary::default(),
        next_request_id: 0,
        warned_no_judge: false,
    };
    let announce = |actor: &Actor<'_>, kind: u32| -> Result<(), ActorError> {
        let mut msg = Announce {
            layout_version: transport.layout_version(),
            actor_id: cfg.actor_id,
            kind,
            n_envs: cfg.n_envs,
            actor_instance: actor.instance,
            pid: std::process::id(),
            height: cfg.height,
            width: cfg.width,
            channels: 3,
            frame_bytes: frame_bytes as u64,
            ..Announce::default()
        };
        msg.set_node_id(transport.node_id());
        announcer.send_copy(msg).map_err(|e| ActorError::Io {
            actor_id: cfg.actor_id,
            what: "announcing",
            reason: format!("{e:?}"),
        })?;
        let _ = actor
            .learner
            .notify_with_custom_event_id(EventId::new(inbox_event::ANNOUNCE));
        Ok(())
    };
    announce(&actor, announce_kind::JOIN)?;
    tracing::info!(
        actor = cfg.actor_id,
        n_envs = cfg.n_envs,
        frame_bytes,
        instance = actor.instance,
        "actor up"
    );
    for env_id in 0..actor.envs.len() {
        actor.reset_env(env_id);
    }
    let waitset = WaitSetBuilder::new()
        .create::<shm_schema::Ipc>()
        .map_err(|e| actor.io("creating the waitset", e))?;
    let _guard = waitset
        .attach_notification(&listener)
        .map_err(|e| actor.io("attaching the inbox", e))?;
    let tick = Duration::from_millis(cfg.tick_ms.max(1));
    let mut last_progress = Instant::now();
    // Subscribers present from the start see every obs; one that appears later (a learner
    // that started late or restarted) gets the current obs of every waiting env again.
    let mut subscribers = obs_subscriber_ids(&actor.obs_service);
    loop {
        // Hands the announce history (this actor's JOIN) to a learner that started late.
        if let Err(err) = announcer.update_connections() {
            tracing::debug!(actor = cfg.actor_id, ?err, "updating announce connections");
        }
        let now = obs_subscriber_ids(&actor.obs_service);
        let joined = now.iter().any(|id| !subscribers.contains(id));
        subscribers = now;
        let mut published = if joined {
            actor.resend_waiting()?
        } else {
            false
        };
        published |= actor.service_pending()?;
        while let Some(sample) = actions
            .receive()
            .map_err(|e| actor.io("receiving actions", e))?
        {
            let msg = *sample.payload();
            drop(sample);
            published |= actor.apply_action(&msg)?;
        }
        if published {
            let _ = actor
                .learner
                .notify_with_custom_event_id(EventId::new(inbox_event::OBS));
            let _ = actor
                .broker
                .notify_with_custom_event_id(EventId::new(inbox_event::OBS));
            last_progress = Instant::now();
        }
        if cfg.max_steps.is_some_and(|max| actor.summary.steps >= max) {
            break;
        }
        let result = waitset
            .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, tick)
            .map_err(|e| actor.io("waiting", e))?;
        // Drain the inbox; what happened is read from the ports themselves.
        let _ = listener.try_wait(|_| {});
        if actor.transport.stop_requested(result) {
            tracing::info!(actor = cfg.actor_id, wait = ?result, "stopping: SIGINT or SIGTERM");
            break;
        }
        if last_progress.elapsed() > Duration::from_secs(10) {
            tracing::debug!(actor = cfg.actor_id, "no actions for 10 s");
            last_progress = Instant::now();
        }
    }
    announce(&actor, announce_kind::LEAVE)?;
    tracing::info!(actor = cfg.actor_id, summary = ?actor.summary, "actor done");
    Ok(actor.summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fresh start keeps the seeds it always had; each resume point and each restart
    /// draws other ones, the same ones again for the same point.
    #[test]
    fn resumes_and_restarts_draw_new_episode_seeds() {
        let fresh = ActorConfig {
            seed: 9,
            ..ActorConfig::default()
        };
        assert_eq!(fresh.episode_base_seed(), 9);
        let at = |resumed_at_update, restarts| {
            ActorConfig {
                resumed_at_update,
                restarts,
                ..fresh.clone()
            }
            .episode_base_seed()
        };
        let seeds = [
            at(0, 0),
            at(0, 1),
            at(0, 2),
            at(500, 0),
            at(500, 1),
            at(1, 0),
        ];
        let distinct: std::collections::BTreeSet<u64> = seeds.iter().copied().collect();
        assert_eq!(distinct.len(), seeds.len(), "{seeds:?}");
        assert_eq!(at(500, 1), at(500, 1));
        // A restart is not written into the role config it reads.
        let text = serde_json::to_string(&ActorConfig {
            restarts: 3,
            ..fresh.clone()
        })
        .unwrap();
        assert!(!text.contains("restarts"), "{text}");
        assert!(!text.contains("resumed_at_update"), "{text}");
    }
}
