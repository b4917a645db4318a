//! One actor's env slots through a step: loaning and publishing obs samples, sending
//! questions and taking their answers, applying the learner's actions.

use super::*;

impl Actor<'_> {
    pub(super) fn io(&self, what: &'static str, reason: impl std::fmt::Debug) -> ActorError {
        ActorError::Io {
            actor_id: self.cfg.actor_id,
            what,
            reason: format!("{reason:?}"),
        }
    }

    pub(super) fn reset_env(&mut self, env_id: usize) {
        let slot = &mut self.envs[env_id];
        slot.episode_seed = episode_seed(
            self.cfg.episode_base_seed(),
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
    pub(super) fn loan(&self) -> Result<Option<ObsSampleUninit>, ActorError> {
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
    pub(super) fn resend_waiting(&mut self) -> Result<bool, ActorError> {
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
    pub(super) fn publish(&mut self, env_id: usize) -> Result<bool, ActorError> {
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
            Some(WireFault::ExpertNotValid) => {
                let others: Vec<u16> = view
                    .valid_actions
                    .iter()
                    .copied()
                    .filter(|&i| u32::from(i) != header.expert_action)
                    .collect();
                header.set_valid_actions(&others);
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
    pub(super) fn finish_step(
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

    pub(super) fn send_question(
        &mut self,
        env_id: usize,
        context: Vec<u8>,
    ) -> Result<(), ActorError> {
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

    pub(super) fn apply_action(&mut self, action: &ActionMsg) -> Result<bool, ActorError> {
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
    pub(super) fn service_pending(&mut self) -> Result<bool, ActorError> {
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
