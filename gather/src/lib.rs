//! The learner side of the wire: waits until every live env has published its
//! observation of the step, exposes them zero-copy (header + RGB `&[u8]` straight from
//! shared memory), publishes the actions, and tracks actors joining, leaving, dying and
//! restarting. Every frame's sequence number is checked; malformed frames are reported
//! and dropped.

use std::collections::{BTreeMap, HashSet};
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use serde::{Deserialize, Serialize};
use shm_schema::{
    action_flags, announce_kind, inbox_event, ActionMsg, ActionPublisher, ActionService, Announce,
    AnnounceSubscriber, InboxListener, InboxNotifier, InboxService, Ipc, ObsHeader, ObsSubscriber,
    Transport, TransportConfig,
};

pub mod frame_checks;
pub mod policy;

pub use crate::frame_checks::FrameChecks;
use crate::frame_checks::{check_seq, SeqCheck};

type ObsSample = Sample<Ipc, [u8], ObsHeader>;

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GatherConfig {
    #[serde(skip_serializing_if = "TransportConfig::is_default")]
    pub transport: TransportConfig,
    /// How often the gather wakes without events to check actor liveness.
    pub tick_ms: u64,
    /// Give up a step after this long with no complete batch (`None`: wait forever).
    pub step_timeout_s: Option<u64>,
    /// How `wait_step` waits for frames (see [`WaitMode`]).
    pub wait: WaitMode,
    /// `hybrid`: how long each `wait_step` polls before it sleeps (µs).
    pub spin_us: u64,
}

/// How the gather waits for the next frame.
///
/// A sleeping process is woken by the actor's notification. On the 2-vCPU Firecracker VMs
/// of this project a wake-up of an idle (halted) vCPU costs 60–800 µs, which is most of
/// the frame latency; polling shared memory avoids it at the price of a busy core.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WaitMode {
    /// Sleep on the inbox listener until an actor notifies (no CPU while waiting).
    #[default]
    Block,
    /// Poll the obs queue without sleeping (one busy core; liveness still every tick).
    Spin,
    /// Poll for `spin_us` from the start of each step's wait, then sleep: the actions
    /// just published usually come back as frames within an env step.
    Hybrid,
}

impl std::str::FromStr for WaitMode {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "block" => Ok(WaitMode::Block),
            "spin" => Ok(WaitMode::Spin),
            "hybrid" => Ok(WaitMode::Hybrid),
            other => Err(format!(
                "unknown wait mode {other:?} (expected block, spin or hybrid)"
            )),
        }
    }
}

impl Default for GatherConfig {
    fn default() -> Self {
        GatherConfig {
            transport: TransportConfig::default(),
            tick_ms: 50,
            step_timeout_s: None,
            wait: WaitMode::Block,
            spin_us: 500,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum GatherError {
    #[error(transparent)]
    Transport(#[from] shm_schema::TransportError),
    #[error(transparent)]
    Open(#[from] shm_schema::OpenServiceError),
    #[error(transparent)]
    Port(#[from] shm_schema::PortError),
    #[error("gather: {what}: {reason}")]
    Io { what: &'static str, reason: String },
    #[error("no complete batch within {timeout_s} s ({ready} of {expected} envs ready)")]
    StepTimeout {
        timeout_s: u64,
        ready: usize,
        expected: usize,
    },
    #[error("termination requested")]
    Terminated,
    #[error("action for actor {actor_id} env {env_id}, which is not in the batch")]
    UnknownEnv { actor_id: u32, env_id: u32 },
    #[error("actor {actor_id} env {env_id}: {count} frames in a row refused ({reason}), so nothing of it can be trained on; are every process and its [sim] the same build and config?")]
    Refusing {
        actor_id: u32,
        env_id: u32,
        count: u32,
        reason: &'static str,
    },
}

fn io(what: &'static str, reason: impl std::fmt::Debug) -> GatherError {
    GatherError::Io {
        what,
        reason: format!("{reason:?}"),
    }
}

/// Sequence bookkeeping of one env of one actor instance.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct SeqRecord {
    pub actor_id: u32,
    pub actor_instance: u64,
    pub env_id: u32,
    pub first_seq: Option<u64>,
    pub last_seq: Option<u64>,
    pub accepted: u64,
}

/// Counters a test or bench reads after a run.
#[derive(Debug, Clone, Default, Serialize)]
pub struct GatherStats {
    pub steps: u64,
    pub frames_accepted: u64,
    pub dropped_wrong_version: u64,
    pub dropped_unknown_actor: u64,
    pub dropped_bad_env_id: u64,
    pub dropped_bad_frame: u64,
    pub dropped_duplicate: u64,
    /// Resent copies (`obs_flags::RESENT`) of obs this gather already had: expected
    /// when the actor saw another subscriber join, so not counted as duplicates.
    pub ignored_resent: u64,
    pub seq_gaps: u64,
    /// Frames missing behind the gaps.
    pub frames_lost: u64,
    pub actors_joined: u64,
    pub actors_left: u64,
    pub actors_died: u64,
    pub rejected_layout: u64,
    /// Episodes that ended (DONE flags seen) and those that ended in success.
    pub episodes_done: u64,
    pub episodes_succeeded: u64,
    /// Frames refused by [`FrameChecks`]: no expert label; an action index outside the
    /// action space or into another one, or an expert label the frame does not offer.
    pub dropped_no_expert: u64,
    pub dropped_bad_action_index: u64,
    pub seqs: Vec<SeqRecord>,
    #[serde(skip)]
    pub latencies_ns: Vec<u64>,
}

struct EnvState {
    expected_seq: Option<u64>,
    held: Option<ObsSample>,
    record: usize,
    /// Frames refused by the [`FrameChecks`] since this env's last accepted one.
    refused_in_a_row: u32,
}

struct ActorSlot {
    announce: Announce,
    action_publisher: ActionPublisher,
    _action_service: ActionService,
    notifier: InboxNotifier,
    _inbox: InboxService,
    envs: Vec<EnvState>,
}

/// One env's observation in the current batch, viewed in place in shared memory.
#[derive(Debug)]
pub struct BatchEntry<'a> {
    pub actor_id: u32,
    pub env_id: u32,
    pub header: &'a ObsHeader,
    /// `height × width × 3` RGB, row-major: wrap with `Tensor::from_blob` (no copy).
    pub rgb: &'a [u8],
}

/// One action to publish.
#[derive(Debug, Clone, Default)]
pub struct ActionOut {
    pub actor_id: u32,
    pub env_id: u32,
    pub action: String,
    pub tokens: Vec<u32>,
    pub reset: bool,
}

pub struct Gather {
    cfg: GatherConfig,
    transport: Transport,
    obs: ObsSubscriber,
    _obs_service: shm_schema::ObsService,
    announces: AnnounceSubscriber,
    _announce_service: shm_schema::AnnounceService,
    inbox: InboxListener,
    _inbox_service: InboxService,
    actors: BTreeMap<u32, ActorSlot>,
    dead_instances: HashSet<u64>,
    /// Obs whose actor has not announced yet (the announce is on another service).
    early: Vec<ObsSample>,
    stats: GatherStats,
    checks: FrameChecks,
    /// An env whose frames keep being refused: the next `wait_step` fails with it.
    refusing: Option<GatherError>,
}

impl std::fmt::Debug for Gather {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Gather")
            .field("actors", &self.actors.keys().collect::<Vec<_>>())
            .finish_non_exhaustive()
    }
}

impl Gather {
    /// Sets what every later frame must carry ([`FrameChecks`]).
    pub fn set_frame_checks(&mut self, checks: FrameChecks) {
        self.checks = checks;
    }

    pub fn new(cfg: GatherConfig) -> Result<Gather, GatherError> {
        let swept = shm_schema::sweep_dead_nodes(&cfg.transport.prefix)
            .map_err(|e| io("sweeping stale resources", e))?;
        if swept.dead_nodes_cleaned > 0 {
            tracing::info!(?swept, "cleaned stale iceoryx2 resources");
        }
        let transport = Transport::new(&cfg.transport, "learner-gather")?;
        let names = transport.names().clone();
        let obs_service = transport.obs_service()?;
        let announce_service = transport.announce_service()?;
        let inbox_service = transport.inbox_service(&names.learner_inbox())?;
        Ok(Gather {
            obs: transport.obs_subscriber(&obs_service)?,
            announces: transport.announce_subscriber(&announce_service)?,
            inbox: transport.inbox_listener(&inbox_service, &names.learner_inbox())?,
            _obs_service: obs_service,
            _announce_service: announce_service,
            _inbox_service: inbox_service,
            actors: BTreeMap::new(),
            dead_instances: HashSet::new(),
            early: Vec::new(),
            stats: GatherStats::default(),
            checks: FrameChecks::default(),
            refusing: None,
            transport,
            cfg,
        })
    }

    pub fn stats(&self) -> &GatherStats {
        &self.stats
    }

    /// Live actors and their env counts: the batch layout, in (actor, env) order.
    pub fn layout(&self) -> Vec<(u32, u32)> {
        self.actors
            .iter()
            .map(|(id, slot)| (*id, slot.announce.n_envs))
            .collect()
    }

    fn new_record(&mut self, actor_id: u32, actor_instance: u64, env_id: u32) -> usize {
        self.stats.seqs.push(SeqRecord {
            actor_id,
            actor_instance,
            env_id,
            ..SeqRecord::default()
        });
        self.stats.seqs.len() - 1
    }

    fn join(&mut self, announce: Announce) -> Result<(), GatherError> {
        let actor_id = announce.actor_id;
        if self.dead_instances.contains(&announce.actor_instance) {
            return Ok(());
        }
        if let Some(slot) = self.actors.get(&actor_id) {
            if slot.announce.actor_instance == announce.actor_instance {
                return Ok(());
            }
            // Its restart announced itself before the liveness check saw it die: it died
            // all the same (counted, and its late frames refused).
            tracing::warn!(
                actor_id,
                pid = slot.announce.pid,
                "actor restarted; replacing its envs"
            );
            self.dead_instances.insert(slot.announce.actor_instance);
            self.stats.actors_died += 1;
            self.actors.remove(&actor_id);
        }
        let names = self.transport.names().clone();
        let action_service = self.transport.action_service(actor_id)?;
        let action_publisher = self.transport.action_publisher(&action_service, actor_id)?;
        let inbox = self.transport.inbox_service(&names.actor_inbox(actor_id))?;
        let notifier = self
            .transport
            .inbox_notifier(&inbox, &names.actor_inbox(actor_id))?;
        let mut envs = Vec::new();
        for env_id in 0..announce.n_envs {
            let record = self.new_record(actor_id, announce.actor_instance, env_id);
            envs.push(EnvState {
                expected_seq: None,
                held: None,
                record,
                refused_in_a_row: 0,
            });
        }
        tracing::info!(
            actor_id,
            n_envs = announce.n_envs,
            pid = announce.pid,
            frame_bytes = announce.frame_bytes,
            "actor joined"
        );
        self.stats.actors_joined += 1;
        self.actors.insert(
            actor_id,
            ActorSlot {
                announce,
                action_publisher,
                _action_service: action_service,
                notifier,
                _inbox: inbox,
                envs,
            },
        );
        Ok(())
    }

    fn drain_announces(&mut self) -> Result<(), GatherError> {
        while let Some(sample) = self
            .announces
            .receive()
            .map_err(|e| io("receiving announcements", e))?
        {
            let announce = *sample.payload();
            drop(sample);
            if announce.layout_version != self.transport.layout_version() {
                tracing::error!(
                    actor_id = announce.actor_id,
                    pid = announce.pid,
                    "rejected actor: it speaks wire layout version {}, this learner speaks {}; rebuild every askact process from the same source",
                    announce.layout_version,
                    self.transport.layout_version()
                );
                self.stats.rejected_layout += 1;
                continue;
            }
            match announce.kind {
                announce_kind::JOIN => self.join(announce)?,
                announce_kind::LEAVE => {
                    let same = self
                        .actors
                        .get(&announce.actor_id)
                        .is_some_and(|s| s.announce.actor_instance == announce.actor_instance);
                    if same {
                        tracing::info!(actor_id = announce.actor_id, "actor left");
                        self.actors.remove(&announce.actor_id);
                        self.stats.actors_left += 1;
                    }
                }
                kind => tracing::warn!(
                    kind,
                    actor_id = announce.actor_id,
                    "unknown announcement kind; dropped"
                ),
            }
        }
        Ok(())
    }

    /// Tells an env to start over (its obs was dropped, so it would wait forever).
    fn send_reset(&mut self, actor_id: u32, env_id: u32, obs_seq: u64) {
        let Some(slot) = self.actors.get(&actor_id) else {
            return;
        };
        let msg = ActionMsg {
            layout_version: self.transport.layout_version(),
            actor_id,
            env_id,
            flags: action_flags::RESET,
            actor_instance: slot.announce.actor_instance,
            obs_seq,
            publish_ns: shm_schema::now_ns(),
            ..ActionMsg::default()
        };
        if let Err(err) = slot.action_publisher.send_copy(msg) {
            tracing::warn!(actor_id, env_id, ?err, "could not send a reset");
        }
        let _ = slot
            .notifier
            .notify_with_custom_event_id(EventId::new(inbox_event::ACTION));
    }

    /// Validates one frame and files it under its env; returns it back if its actor is
    /// not known yet.
    fn accept(&mut self, sample: ObsSample) -> Option<ObsSample> {
        let header = *sample.user_header();
        if header.layout_version != self.transport.layout_version() {
            tracing::warn!(
                actor_id = header.actor_id,
                found = header.layout_version,
                "dropped a frame with the wrong layout version"
            );
            self.stats.dropped_wrong_version += 1;
            return None;
        }
        let Some(slot) = self.actors.get_mut(&header.actor_id) else {
            return Some(sample);
        };
        if slot.announce.actor_instance != header.actor_instance {
            if self.dead_instances.contains(&header.actor_instance) {
                self.stats.dropped_unknown_actor += 1;
                return None;
            }
            // A newer instance whose announcement is still in flight.
            return Some(sample);
        }
        let env_id = header.env_id as usize;
        let Some(env) = slot.envs.get_mut(env_id) else {
            tracing::warn!(
                actor_id = header.actor_id,
                env_id,
                "dropped a frame with an impossible env id"
            );
            self.stats.dropped_bad_env_id += 1;
            return None;
        };
        let expected_frame =
            u64::from(header.height) * u64::from(header.width) * u64::from(header.channels);
        let frame_ok = header.frame_bytes as usize == sample.payload().len()
            && u64::from(header.frame_bytes) == expected_frame
            && u64::from(header.frame_bytes) == slot.announce.frame_bytes
            && header.validate_fields().is_ok();
        match check_seq(env, &mut self.stats, &header) {
            SeqCheck::InOrder => {}
            SeqCheck::Drop => return None,
            SeqCheck::Gap => {
                drop(sample);
                self.send_reset(header.actor_id, header.env_id, header.seq);
                return None;
            }
        }
        let refused = frame_ok.then(|| self.checks.refuse(&header)).flatten();
        if let Some(reason) = refused {
            tracing::warn!(
                actor_id = header.actor_id,
                env_id,
                seq = header.seq,
                reason,
                "refused a frame and reset the env"
            );
            if header.expert_action().is_none() && self.checks.require_expert {
                self.stats.dropped_no_expert += 1;
            } else {
                self.stats.dropped_bad_action_index += 1;
            }
            env.refused_in_a_row += 1;
            let limit = self.checks.max_refused_in_a_row;
            if limit > 0 && env.refused_in_a_row >= limit {
                self.refusing = Some(GatherError::Refusing {
                    actor_id: header.actor_id,
                    env_id: header.env_id,
                    count: env.refused_in_a_row,
                    reason,
                });
            }
            env.expected_seq = Some(header.seq + 1);
            drop(sample);
            self.send_reset(header.actor_id, header.env_id, header.seq);
            return None;
        }
        if !frame_ok || env.held.is_some() {
            tracing::warn!(actor_id = header.actor_id, env_id, seq = header.seq, held = env.held.is_some(), "dropped a malformed frame (size, text fields or a second frame in one step) and reset the env");
            self.stats.dropped_bad_frame += 1;
            env.expected_seq = Some(header.seq + 1);
            drop(sample);
            self.send_reset(header.actor_id, header.env_id, header.seq);
            return None;
        }
        env.expected_seq = Some(header.seq + 1);
        env.refused_in_a_row = 0;
        let record = &mut self.stats.seqs[env.record];
        record.first_seq.get_or_insert(header.seq);
        record.last_seq = Some(header.seq);
        record.accepted += 1;
        self.stats.frames_accepted += 1;
        self.stats.episodes_done += u64::from(header.has(shm_schema::obs_flags::DONE));
        self.stats.episodes_succeeded += u64::from(header.has(shm_schema::obs_flags::SUCCESS));
        self.stats
            .latencies_ns
            .push(shm_schema::now_ns().saturating_sub(header.publish_ns));
        env.held = Some(sample);
        None
    }

    fn drain_obs(&mut self) -> Result<(), GatherError> {
        let early = std::mem::take(&mut self.early);
        for sample in early {
            if let Some(back) = self.accept(sample) {
                self.early.push(back);
            }
        }
        while let Some(sample) = self.obs.receive().map_err(|e| io("receiving frames", e))? {
            if let Some(back) = self.accept(sample) {
                self.early.push(back);
            }
            // Refused frames are answered with resets, which bring new frames at once:
            // stop here so `wait_step` reports the env instead of draining forever.
            if self.refusing.is_some() {
                break;
            }
        }
        Ok(())
    }

    /// Marks actors whose process died, masks their envs out and frees their resources.
    fn check_liveness(&mut self) {
        let mut alive = HashSet::new();
        let listed = Node::<Ipc>::list(self.transport.config(), |state| {
            if let NodeState::Alive(view) = &state {
                alive.insert(iceoryx2::node::NodeView::id(view).value());
            }
            CallbackProgression::Continue
        });
        if listed.is_err() {
            return;
        }
        let dead: Vec<u32> = self
            .actors
            .iter()
            .filter(|(_, slot)| !alive.contains(&slot.announce.node_id()))
            .map(|(id, _)| *id)
            .collect();
        for actor_id in dead {
            if let Some(slot) = self.actors.remove(&actor_id) {
                tracing::warn!(
                    actor_id,
                    pid = slot.announce.pid,
                    n_envs = slot.announce.n_envs,
                    "actor died; masking its envs out of the step"
                );
                self.dead_instances.insert(slot.announce.actor_instance);
                self.stats.actors_died += 1;
            }
        }
        let cleaned = self.transport.cleanup_dead_nodes();
        if cleaned > 0 {
            tracing::info!(cleaned, "removed the resources of dead iceoryx2 nodes");
        }
    }

    fn counts(&self) -> (usize, usize) {
        let mut ready = 0;
        let mut expected = 0;
        for slot in self.actors.values() {
            for env in &slot.envs {
                expected += 1;
                ready += usize::from(env.held.is_some());
            }
        }
        (ready, expected)
    }

    /// Blocks until every env of every live actor holds this step's observation (dead
    /// actors are masked out on the way). Returns the number of envs in the batch.
    pub fn wait_step(&mut self) -> Result<usize, GatherError> {
        let started = Instant::now();
        let tick = Duration::from_millis(self.cfg.tick_ms.max(1));
        let mut last_liveness = Instant::now();
        loop {
            self.drain_announces()?;
            self.drain_obs()?;
            if let Some(err) = self.refusing.take() {
                return Err(err);
            }
            let (ready, expected) = self.counts();
            if expected > 0 && ready == expected {
                return Ok(expected);
            }
            if let Some(timeout_s) = self.cfg.step_timeout_s {
                if started.elapsed() > Duration::from_secs(timeout_s) {
                    return Err(GatherError::StepTimeout {
                        timeout_s,
                        ready,
                        expected,
                    });
                }
            }
            let mut woke = false;
            let spin_until = match self.cfg.wait {
                WaitMode::Block => None,
                WaitMode::Spin => Some(Instant::now() + tick),
                WaitMode::Hybrid => Some(started + Duration::from_micros(self.cfg.spin_us))
                    .filter(|deadline| *deadline > Instant::now()),
            };
            let listened = match spin_until {
                Some(deadline) => {
                    woke = self.poll_until(deadline)?;
                    // Drain the notifications the polling made redundant, without sleeping.
                    self.inbox.try_wait(|_| woke = true).map(|_| ())
                }
                None => self.inbox.timed_wait(|_| woke = true, tick).map(|_| ()),
            };
            match listened {
                Ok(()) => {}
                // A signal interrupted the wait: SIGTERM/SIGINT end the loop below.
                Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => {}
                Err(err) => return Err(io("waiting for frames", err)),
            }
            if self.transport.node().wait(Duration::ZERO).is_err() {
                return Err(GatherError::Terminated);
            }
            if !woke || last_liveness.elapsed() >= Duration::from_millis(self.cfg.tick_ms.max(1)) {
                self.check_liveness();
                last_liveness = Instant::now();
            }
        }
    }

    /// Polls the obs and announce queues in shared memory until one holds a sample
    /// (true) or `deadline` passes (false). No system call while polling.
    fn poll_until(&self, deadline: Instant) -> Result<bool, GatherError> {
        loop {
            if self
                .obs
                .has_samples()
                .map_err(|e| io("polling frames", e))?
                || self
                    .announces
                    .has_samples()
                    .map_err(|e| io("polling announces", e))?
            {
                return Ok(true);
            }
            if Instant::now() >= deadline {
                return Ok(false);
            }
            std::hint::spin_loop();
        }
    }

    /// The current batch, in (actor, env) order, viewed in place in shared memory.
    pub fn batch(&self) -> Vec<BatchEntry<'_>> {
        let mut entries = Vec::new();
        for (actor_id, slot) in &self.actors {
            for (env_id, env) in slot.envs.iter().enumerate() {
                if let Some(sample) = &env.held {
                    entries.push(BatchEntry {
                        actor_id: *actor_id,
                        env_id: env_id as u32,
                        header: sample.user_header(),
                        rgb: sample.payload(),
                    });
                }
            }
        }
        entries
    }

    /// Publishes one action per env of the batch and releases the batch's samples.
    pub fn publish_actions(&mut self, actions: &[ActionOut]) -> Result<(), GatherError> {
        let version = self.transport.layout_version();
        let mut touched = HashSet::new();
        for out in actions {
            let slot = self
                .actors
                .get_mut(&out.actor_id)
                .ok_or(GatherError::UnknownEnv {
                    actor_id: out.actor_id,
                    env_id: out.env_id,
                })?;
            let env = slot
                .envs
                .get_mut(out.env_id as usize)
                .ok_or(GatherError::UnknownEnv {
                    actor_id: out.actor_id,
                    env_id: out.env_id,
                })?;
            let Some(held) = env.held.take() else {
                return Err(GatherError::UnknownEnv {
                    actor_id: out.actor_id,
                    env_id: out.env_id,
                });
            };
            let obs_seq = held.user_header().seq;
            // Release the frame before sending: the actor reuses its sample right away.
            drop(held);
            let mut msg = ActionMsg {
                layout_version: version,
                actor_id: out.actor_id,
                env_id: out.env_id,
                flags: if out.reset { action_flags::RESET } else { 0 },
                actor_instance: slot.announce.actor_instance,
                obs_seq,
                publish_ns: shm_schema::now_ns(),
                ..ActionMsg::default()
            };
            if msg.set_action(&out.action) {
                tracing::warn!(action = %out.action, "action string cut to fit");
            }
            shm_schema::write_tokens(&mut msg.tokens, &mut msg.n_tokens, &out.tokens);
            slot.action_publisher
                .send_copy(msg)
                .map_err(|e| io("sending an action", e))?;
            touched.insert(out.actor_id);
        }
        for actor_id in touched {
            if let Some(slot) = self.actors.get(&actor_id) {
                let _ = slot
                    .notifier
                    .notify_with_custom_event_id(EventId::new(inbox_event::ACTION));
            }
        }
        self.stats.steps += 1;
        Ok(())
    }

    /// Drops every port and sweeps the run's files if this was the last process.
    pub fn close(self) -> GatherStats {
        let Gather {
            transport,
            stats,
            obs,
            _obs_service,
            announces,
            _announce_service,
            inbox,
            _inbox_service,
            actors,
            early,
            ..
        } = self;
        // Ports first, then the node: a port keeps its node's resources alive.
        drop((early, actors, obs, announces, inbox));
        drop((_obs_service, _announce_service, _inbox_service));
        if let Err(err) = transport.close() {
            tracing::warn!(%err, "sweeping at exit failed");
        }
        stats
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wait_modes_parse_from_config_and_flags() {
        let cfg: GatherConfig = serde_json::from_str(r#"{"wait": "hybrid", "spin_us": 50}"#)
            .expect("a valid gather config");
        assert_eq!((cfg.wait, cfg.spin_us), (WaitMode::Hybrid, 50));
        assert_eq!(GatherConfig::default().wait, WaitMode::Block);
        assert!(serde_json::from_str::<GatherConfig>(r#"{"wait": "poll"}"#).is_err());
        assert_eq!("spin".parse::<WaitMode>(), Ok(WaitMode::Spin));
        let err = "poll".parse::<WaitMode>().unwrap_err();
        assert!(err.contains("block, spin or hybrid"), "{err}");
    }
}
