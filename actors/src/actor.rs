//! The `askact actor` role: M envs rendered in place into loaned obs samples, stepped
//! with the learner's actions, asking the broker when an action is `ask(...)`.

use std::collections::HashSet;
use std::mem::MaybeUninit;
use std::time::{Duration, Instant};

use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::port::LoanError;
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use serde::{Deserialize, Serialize};
use shm_schema::judge::JudgePending;
use shm_schema::{
    announce_kind, inbox_event, obs_flags, write_text, ActionMsg, Announce, InboxNotifier,
    ObsHeader, ObsPublisher, Transport, TransportConfig, WireRewardTerms, MAX_PROPRIO,
};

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
    /// directory and under the source checkout ([`crate::tokens::candidates`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tokenizer: Option<std::path::PathBuf>,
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

impl Actor<'_> {
    fn io(&self, what: &'static str, reason: impl std::fmt::Debug) -> ActorError {
        ActorError::Io {
            actor_id: self.cfg.actor_id,
            what,
            reason: format!("{reason:?}"),
        }
    }

    fn reset_env(&mut self, env_id: usize) {
        let slot = &mut self.envs[env_id];
        slot.episode_seed = episode_seed(
            self.cfg.seed,
            self.cfg.actor_id,
            env_id as u32,
            slot.episodes,
        );
        slot.episode_id =
            (u64::from(self.cfg.actor_id) << 48) | ((env_id as u64) << 40) | slot.episodes;
        slot.episodes += 1;
        slot.env.reset(slot.episode_id, slot.episode_seed);
        slot.episode_start = true;
    }

    /// Loans a frame sample, waiting while slow subscribers hold every one
    /// (backpressure); `None` on a termination request.
    fn loan(&self) -> Result<Option<ObsSampleUninit>, ActorError> {
        loop {
            match self.publisher.loan_slice_uninit(self.frame_bytes) {
                Ok(sample) => return Ok(Some(sample)),
                Err(LoanError::OutOfMemory | LoanError::ExceedsMaxLoans) => {
                    if self
                        .transport
                        .node()
                        .wait(Duration::from_millis(1))
                        .is_err()
                    {
                        return Ok(None);
                    }
                }
                Err(err) => return Err(self.io("loaning an obs sample", err)),
            }
        }
    }

    /// Publishes again the obs of every env that waits for an action (a new subscriber
    /// may have missed it): the same header flagged `RESENT`, the frame drawn again
    /// from the env, which has not moved since.
    fn resend_waiting(&mut self) -> Result<bool, ActorError> {
        let mut published = false;
        for env_id in 0..self.envs.len() {
            let slot = &self.envs[env_id];
            let Some(sent) = slot.sent.as_deref().copied() else {
                continue;
            };
            if !matches!(slot.waiting, Waiting::Action) {
                continue;
            }
            let Some(mut sample) = self.loan()? else {
                return Ok(published);
            };
            *sample.user_header_mut() = ObsHeader {
                flags: sent.flags | obs_flags::RESENT,
                ..sent
            };
            let payload: &mut [MaybeUninit<u8>] = sample.payload_mut();
            // SAFETY: as in `publish`: `render_into` writes every byte of the frame.
            let frame: &mut [u8] =
                unsafe { &mut *(payload as *mut [MaybeUninit<u8>] as *mut [u8]) };
            self.envs[env_id].env.render_into(frame);
            // SAFETY: every byte was written by `render_into`.
            let mut sample = unsafe { sample.assume_init() };
            sample.user_header_mut().publish_ns = shm_schema::now_ns();
            sample
                .send()
                .map_err(|err| self.io("resending an obs", err))?;
            tracing::info!(
                actor = self.cfg.actor_id,
                env_id,
                seq = sent.seq,
                "resent the current obs for a new subscriber"
            );
            self.summary.frames_resent += 1;
            published = true;
        }
        Ok(published)
    }

    /// Renders env `env_id` straight into a loaned sample and publishes it.
    fn publish(&mut self, env_id: usize) -> Result<bool, ActorError> {
        let Some(mut sample) = self.loan()? else {
            return Ok(false);
        };
        let cfg = self.cfg;
        let slot = &mut self.envs[env_id];
        let identity = slot.env.episode_identity();
        let header = sample.user_header_mut();
        *header = ObsHeader {
            layout_version: self.transport.layout_version(),
            actor_id: cfg.actor_id,
            env_id: env_id as u32,
            actor_instance: self.instance,
            seq: slot.next_seq,
            episode_id: slot.episode_id,
            episode_seed: slot.episode_seed,
            step: slot.steps,
            episode_step: slot.env.episode_step(),
            spec_hash: identity.spec_hash,
            pool_seed: identity.pool_seed,
            pool_size: identity.pool_size,
            pool_index: identity.pool_index,
            split: identity.split,
            k: identity.k,
            question_budget: identity.question_budget,
            max_episode_steps: identity.max_episode_steps,
            height: cfg.height,
            width: cfg.width,
            channels: 3,
            frame_bytes: self.frame_bytes as u32,
            ..ObsHeader::default()
        };
        let mut flags = 0;
        let mut cut = false;
        if let Some(last) = &slot.last {
            header.reward = last.reward;
            header.terms = WireRewardTerms {
                success: last.terms.success,
                subgoal: last.terms.subgoal,
                useful: last.terms.useful,
                over_budget: last.terms.over_budget,
                step: last.terms.step,
            };
            flags |= if last.useful == Some(true) {
                obs_flags::QUESTION_USEFUL
            } else {
                0
            };
            if let Some((latency_us, fallback)) = slot.last_judge {
                header.judge_latency_us = latency_us;
                flags |= if fallback {
                    obs_flags::JUDGE_FALLBACK
                } else {
                    0
                };
            }
            flags |= if last.done { obs_flags::DONE } else { 0 };
            flags |= if last.truncated {
                obs_flags::TRUNCATED
            } else {
                0
            };
            flags |= if last.success { obs_flags::SUCCESS } else { 0 };
            flags |= if last.valid {
                obs_flags::ACTION_VALID
            } else {
                0
            };
            cut |= write_text(&mut header.action, &mut header.action_len, &slot.action);
            if let Some(answer) = &last.answer {
                flags |= obs_flags::HAS_ANSWER;
                cut |= write_text(&mut header.answer, &mut header.answer_len, answer);
                if self.tokenizer.fill(
                    &mut header.answer_tokens,
                    &mut header.n_answer_tokens,
                    answer,
                ) {
                    flags |= obs_flags::ANSWER_TOKENS_TRUNCATED;
                    cut = true;
                }
            }
        }
        if slot.episode_start {
            flags |= obs_flags::EPISODE_START;
            let instruction = slot.env.instruction();
            cut |= write_text(
                &mut header.instruction,
                &mut header.instruction_len,
                &instruction,
            );
            if self.tokenizer.fill(
                &mut header.instruction_tokens,
                &mut header.n_instruction_tokens,
                &instruction,
            ) {
                flags |= obs_flags::INSTRUCTION_TOKENS_TRUNCATED;
                cut = true;
            }
        }
        let hint = slot.env.expert_hint();
        cut |= write_text(&mut header.hint, &mut header.hint_len, &hint);
        let view = slot.env.policy_view();
        header.expert_action = view.expert_action.unwrap_or(shm_schema::NO_ACTION);
        header.action_space_hash = view.space_hash;
        if header.set_valid_actions(&view.valid_actions) || view.unindexed > 0 {
            flags |= obs_flags::VALID_ACTIONS_TRUNCATED;
        }
        if let Some(text) = &view.text {
            cut |= write_text(&mut header.view, &mut header.view_len, text);
        }
        match cfg.test_fault {
            Some(WireFault::NoExpertLabel) => header.expert_action = shm_schema::NO_ACTION,
            Some(WireFault::ActionIndexOutOfRange) => {
                header.set_valid_actions(&[u16::MAX]);
            }
            None => {}
        }
        header.n_proprio = slot.env.proprio(&mut header.proprio[..MAX_PROPRIO]) as u32;
        if cut {
            flags |= obs_flags::TEXT_TRUNCATED;
        }
        header.flags = flags;
        let payload: &mut [MaybeUninit<u8>] = sample.payload_mut();
        // SAFETY: u8 has no invalid bit patterns and `render_into` writes every byte of
        // the frame (the renderer's contract), so the slice is initialised before
        // `assume_init`; writing in place is what makes the frame zero-copy.
        let frame: &mut [u8] = unsafe { &mut *(payload as *mut [MaybeUninit<u8>] as *mut [u8]) };
        slot.env.render_into(frame);
        // SAFETY: see above, every byte was written by `render_into`.
        let mut sample = unsafe { sample.assume_init() };
        sample.user_header_mut().publish_ns = shm_schema::now_ns();
        let sent = Box::new(*sample.user_header());
        let delivered = match sample.send() {
            Ok(n) => n,
            Err(err) => {
                return Err(ActorError::Io {
                    actor_id: cfg.actor_id,
                    what: "sending an obs",
                    reason: format!("{err:?}"),
                })
            }
        };
        if delivered == 0 {
            slot.waiting = Waiting::Republish;
            return Ok(false);
        }
        let slot = &mut self.envs[env_id];
        slot.sent = Some(sent);
        slot.next_seq += 1;
        slot.last = None;
        slot.last_judge = None;
        slot.episode_start = false;
        slot.waiting = Waiting::Action;
        self.summary.frames_published += 1;
        Ok(true)
    }

    /// Records a finished step and publishes the next obs (resetting a finished episode).
    fn finish_step(
        &mut self,
        env_id: usize,
        info: StepInfo,
        judge: Option<(u32, bool)>,
    ) -> Result<bool, ActorError> {
        let done = info.done;
        let slot = &mut self.envs[env_id];
        slot.steps += 1;
        slot.last = Some(info);
        slot.last_judge = judge;
        self.summary.steps += 1;
        if done {
            self.summary.episodes += 1;
            self.reset_env(env_id);
        }
        self.publish(env_id)
    }

    fn send_question(&mut self, env_id: usize, context: Vec<u8>) -> Result<(), ActorError> {
        if self.cfg.judge == JudgeMode::Oracle {
            let asked = Instant::now();
            let verdict = self.envs[env_id].env.oracle_verdict(&context);
            let info = self.envs[env_id].env.complete_ask(&verdict);
            let latency_us = asked.elapsed().as_micros().min(u128::from(u32::MAX)) as u32;
            self.finish_step(env_id, info, Some((latency_us, false)))?;
            return Ok(());
        }
        if self.judge_service.dynamic_config().number_of_servers() == 0 {
            if !self.warned_no_judge {
                tracing::warn!(
                    actor = self.cfg.actor_id,
                    "no judge server yet; questions wait for the broker"
                );
                self.warned_no_judge = true;
            }
            self.envs[env_id].waiting = Waiting::JudgeQueued(context);
            return Ok(());
        }
        let slot = &self.envs[env_id];
        let header = shm_schema::JudgeRequestHeader {
            actor_id: self.cfg.actor_id,
            env_id: env_id as u32,
            actor_instance: self.instance,
            episode_id: slot.episode_id,
            step: slot.steps,
            request_id: self.next_request_id,
            sent_ns: shm_schema::now_ns(),
            ..Default::default()
        };
        self.next_request_id += 1;
        match shm_schema::encode_judge_request(&self.judge_client, header, &context) {
            Ok(pending) => {
                self.envs[env_id].waiting = Waiting::Judge(pending, Instant::now());
                self.summary.judge_requests += 1;
                let _ = self
                    .broker
                    .notify_with_custom_event_id(EventId::new(inbox_event::JUDGE_REQUEST));
            }
            Err(err) => {
                tracing::warn!(actor = self.cfg.actor_id, env_id, %err, "judge request failed; retrying");
                self.envs[env_id].waiting = Waiting::JudgeQueued(context);
            }
        }
        Ok(())
    }

    fn apply_action(&mut self, action: &ActionMsg) -> Result<bool, ActorError> {
        let env_id = action.env_id as usize;
        let problem = if action.layout_version != self.transport.layout_version() {
            Some("wrong layout version")
        } else if action.actor_id != self.cfg.actor_id || action.actor_instance != self.instance {
            Some("addressed to another actor or instance")
        } else if env_id >= self.envs.len() {
            Some("impossible env id")
        } else if !matches!(self.envs[env_id].waiting, Waiting::Action) {
            Some("env is not waiting for an action")
        } else if action.obs_seq + 1 != self.envs[env_id].next_seq {
            Some("answers a stale observation")
        } else {
            None
        };
        if let Some(problem) = problem {
            tracing::warn!(
                actor = self.cfg.actor_id,
                env_id,
                obs_seq = action.obs_seq,
                problem,
                "dropped an action"
            );
            self.summary.dropped_actions += 1;
            return Ok(false);
        }
        if action.flags & shm_schema::action_flags::RESET != 0 {
            self.reset_env(env_id);
            return self.publish(env_id);
        }
        let text = match action.action() {
            Ok(text) => text.to_string(),
            Err(err) => {
                tracing::warn!(actor = self.cfg.actor_id, env_id, %err, "unreadable action; stepping a no-op");
                String::new()
            }
        };
        self.envs[env_id].action.clone_from(&text);
        match self.envs[env_id].env.step(&text) {
            EnvStep::Done(info) => self.finish_step(env_id, info, None),
            EnvStep::NeedsJudge(context) => {
                self.send_question(env_id, context)?;
                Ok(matches!(self.envs[env_id].waiting, Waiting::Action))
            }
        }
    }

    /// Collects judge verdicts, resends questions that could not go out, republishes.
    fn service_pending(&mut self) -> Result<bool, ActorError> {
        let mut published = false;
        for env_id in 0..self.envs.len() {
            match std::mem::replace(&mut self.envs[env_id].waiting, Waiting::Action) {
                Waiting::Judge(pending, asked) => {
                    let reply = pending
                        .receive()
                        .map_err(|err| self.io("receiving a verdict", err))?;
                    match reply {
                        Some(response) => {
                            let (verdict, fallback) = match shm_schema::decode_judge_response(
                                &response,
                            ) {
                                Ok((header, json)) => (
                                    json.to_vec(),
                                    header.flags & shm_schema::judge::judge_flags::FALLBACK != 0,
                                ),
                                Err(err) => {
                                    tracing::warn!(actor = self.cfg.actor_id, env_id, %err, "malformed verdict; answering as unknown");
                                    (Vec::new(), true)
                                }
                            };
                            drop(response);
                            let latency_us =
                                asked.elapsed().as_micros().min(u128::from(u32::MAX)) as u32;
                            let info = self.envs[env_id].env.complete_ask(&verdict);
                            published |=
                                self.finish_step(env_id, info, Some((latency_us, fallback)))?;
                        }
                        None if !pending.is_connected() => {
                            tracing::warn!(
                                actor = self.cfg.actor_id,
                                env_id,
                                "judge server went away; asking again"
                            );
                            let header_json = pending.payload().to_vec();
                            drop(pending);
                            self.send_question(env_id, header_json)?;
                        }
                        None => self.envs[env_id].waiting = Waiting::Judge(pending, asked),
                    }
                }
                Waiting::JudgeQueued(context) => self.send_question(env_id, context)?,
                Waiting::Republish => {
                    if self.obs_service.dynamic_config().number_of_subscribers() > 0 {
                        published |= self.publish(env_id)?;
                    } else {
                        self.envs[env_id].waiting = Waiting::Republish;
                    }
                }
                Waiting::Action => {}
            }
        }
        Ok(published)
    }
}

/// Runs the actor until SIGTERM/SIGINT or `max_steps`.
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
        if matches!(
            result,
            WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt
        ) {
            tracing::info!(actor = cfg.actor_id, "termination requested");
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
