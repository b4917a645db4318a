//! The log tap: obs and action samples become MCAP log events, one episode stream
//! per env.

use super::*;

impl Loop<'_> {
    pub(super) fn on_announce(&mut self, actor_id: u32, kind: u32) {
        match kind {
            announce_kind::JOIN if !self.actor_ports.contains_key(&actor_id) => {
                let opened = self
                    .transport
                    .action_service(actor_id)
                    .map_err(|e| e.to_string())
                    .and_then(|service| {
                        self.transport
                            .action_subscriber(&service, actor_id)
                            .map(|actions| ActorPorts {
                                _service: service,
                                actions,
                            })
                            .map_err(|e| e.to_string())
                    });
                match opened {
                    Ok(ports) => {
                        tracing::debug!(actor_id, "broker follows the actor's actions");
                        self.actor_ports.insert(actor_id, ports);
                    }
                    Err(err) => {
                        tracing::warn!(actor_id, %err, "cannot subscribe to the actor's actions; its logs lack actions")
                    }
                }
            }
            announce_kind::LEAVE => {
                // Drain what is left, then let go of the port.
                if let Some(ports) = self.actor_ports.remove(&actor_id) {
                    while let Ok(Some(sample)) = ports.actions.receive() {
                        let msg = *sample.payload();
                        drop(sample);
                        self.on_action(&msg);
                    }
                }
            }
            _ => {}
        }
    }

    pub(super) fn drain_actions(&mut self) -> Result<(), BrokerError> {
        let mut received = Vec::new();
        for ports in self.actor_ports.values() {
            while let Some(sample) = ports
                .actions
                .receive()
                .map_err(|e| io("receiving actions", e))?
            {
                received.push(*sample.payload());
            }
        }
        for msg in &received {
            self.on_action(msg);
        }
        Ok(())
    }

    pub(super) fn on_action(&mut self, msg: &shm_schema::ActionMsg) {
        self.summary.actions_received += 1;
        if self.logger.is_none() {
            return;
        }
        // Kept for every env: an action can arrive before the obs that starts its episode's
        // log is read (both land in one pass), and it is matched by seq, not by order.
        let recent = self.actions.entry((msg.actor_id, msg.env_id)).or_default();
        recent.insert(msg.obs_seq, msg.action().unwrap_or("").to_string());
        while recent.len() > ACTIONS_KEPT_PER_ENV {
            recent.pop_first();
        }
    }

    /// The text of the action that produced `header`'s obs, forgetting older ones.
    pub(super) fn take_action(&mut self, header: &shm_schema::ObsHeader) -> Option<String> {
        let recent = self.actions.get_mut(&(header.actor_id, header.env_id))?;
        let answered = header.seq.checked_sub(1)?;
        let text = recent.remove(&answered);
        recent.retain(|&seq, _| seq > answered);
        text
    }

    pub(super) fn is_logging(&self, header: &shm_schema::ObsHeader) -> bool {
        self.envs
            .get(&(header.actor_id, header.env_id))
            .is_some_and(|e| e.logging)
    }

    pub(super) fn knows_action_for(&self, header: &shm_schema::ObsHeader) -> bool {
        self.actions
            .get(&(header.actor_id, header.env_id))
            .is_some_and(|recent| {
                header
                    .seq
                    .checked_sub(1)
                    .is_some_and(|answered| recent.contains_key(&answered))
            })
    }

    pub(super) fn wants_frame(&self, header: &shm_schema::ObsHeader) -> bool {
        let Some(_) = &self.logger else { return false };
        if header.channels != 3
            || header.frame_bytes as u64 != u64::from(header.width) * u64::from(header.height) * 3
        {
            return false;
        }
        if header.has(obs_flags::EPISODE_START) {
            return self.cfg.mcap.selects(header.episode_id, self.cfg.eval);
        }
        self.envs
            .get(&(header.actor_id, header.env_id))
            .is_some_and(|e| {
                e.logging
                    && e.episode_id == header.episode_id
                    && e.actor_instance == header.actor_instance
            })
    }

    pub(super) fn send(&self, event: LogEvent) {
        if let Some(logger) = &self.logger {
            logger.send(event);
        }
    }

    pub(super) fn on_obs(&mut self, header: &shm_schema::ObsHeader, frame: Option<Vec<u8>>) {
        if self.logger.is_none() {
            return;
        }
        let key = (header.actor_id, header.env_id);
        let ended = header.has(obs_flags::DONE) || header.has(obs_flags::TRUNCATED);
        let starts = header.has(obs_flags::EPISODE_START);
        let env = self.envs.entry(key).or_default();
        // Actors resend their current obs when a learner joins late or restarts;
        // the broker has logged it already.
        let seen = env
            .last_seen
            .is_some_and(|(inst, seq)| inst == header.actor_instance && seq >= header.seq);
        if header.has(obs_flags::RESENT) && seen {
            return;
        }
        env.last_seen = Some((header.actor_instance, header.seq));
        if env.logging && env.actor_instance != header.actor_instance {
            // The actor restarted mid-episode: close what we had.
            env.logging = false;
            let episode = (key.0, key.1, env.episode_id);
            self.send(LogEvent::End {
                key: episode,
                final_metrics: serde_json::json!({"status": "actor restarted"}),
            });
        }
        let env = self.envs.entry(key).or_default();
        // This obs reports the step that led to it; it belongs to the open episode (when it
        // both ends one episode and starts the next, to the one that ended).
        if env.logging && starts && !ended {
            // Reset by the learner mid-episode: the old log ends here.
            env.logging = false;
            let episode = (key.0, key.1, env.episode_id);
            let final_metrics = serde_json::json!({"status": "reset", "steps": env.steps});
            self.send(LogEvent::End {
                key: episode,
                final_metrics,
            });
        }
        let env = self.envs.entry(key).or_default();
        if env.logging && (!starts || ended) {
            let asked = header.has(obs_flags::HAS_ANSWER);
            let answer = header.answer().unwrap_or("");
            let queue = self.last_judge.get_mut(&key).filter(|_| asked);
            let broker_judge = queue.and_then(|queue| {
                // Skip verdicts whose obs never came (they cannot be this answer's).
                while let Some(record) = queue.pop_front() {
                    if record.verdict.answer == answer {
                        return Some(record);
                    }
                }
                None
            });
            let judge = asked.then(|| {
                let round_trip_us = u64::from(header.judge_latency_us);
                match broker_judge {
                    Some(record) => JudgeRecord {
                        round_trip_us,
                        ..record
                    },
                    // The actor judged in-process (its exact oracle).
                    None => JudgeRecord {
                        verdict: Verdict {
                            answer: header.answer().unwrap_or("").to_string(),
                            useful: header.has(obs_flags::QUESTION_USEFUL),
                        },
                        source: if header.has(obs_flags::JUDGE_FALLBACK) {
                            VerdictSource::Fallback
                        } else {
                            VerdictSource::Oracle
                        },
                        fallback: header.has(obs_flags::JUDGE_FALLBACK),
                        latency_us: 0,
                        round_trip_us,
                    },
                }
            });
            // The obs carries the action it followed; the action stream is only a fallback
            // for actors that do not fill it (it can miss the first actions of a run).
            let streamed = self.take_action(header);
            let action = match header.action() {
                Ok(text) if header.action_len > 0 => text.to_string(),
                _ => streamed.unwrap_or_default(),
            };
            let env = self.envs.entry(key).or_default();
            env.steps += 1;
            env.return_sum += f64::from(header.reward);
            if let Some(j) = &judge {
                env.questions += 1;
                env.useful_questions += u32::from(j.verdict.useful);
                env.judge_fallbacks += u32::from(j.fallback);
            }
            let record = StepRecord {
                episode_id: env.episode_id,
                step: env.steps,
                action,
                valid: header.has(obs_flags::ACTION_VALID),
                answer: header
                    .has(obs_flags::HAS_ANSWER)
                    .then(|| header.answer().unwrap_or("").to_string()),
                reward: header.reward,
                terms: Some(sim::RewardTerms {
                    success: header.terms.success,
                    subgoal: header.terms.subgoal,
                    useful: header.terms.useful,
                    over_budget: header.terms.over_budget,
                    step: header.terms.step,
                }),
                judge,
                k: Some(env.k),
                done: ended,
                truncated: header.has(obs_flags::TRUNCATED),
                success: header.has(obs_flags::SUCCESS),
                text_truncated: header.has(obs_flags::TEXT_TRUNCATED),
            };
            let episode = (key.0, key.1, env.episode_id);
            let final_metrics = ended.then(|| {
                serde_json::json!({
                    "status": "done",
                    "success": header.has(obs_flags::SUCCESS),
                    "truncated": header.has(obs_flags::TRUNCATED),
                    "steps": env.steps,
                    "return": env.return_sum,
                    "k": env.k,
                    "questions": env.questions,
                    "useful_questions": env.useful_questions,
                    "judge_fallbacks": env.judge_fallbacks,
                })
            });
            if ended {
                env.logging = false;
            }
            self.send(LogEvent::Step {
                key: episode,
                record: Box::new(record),
            });
            if let Some(final_metrics) = final_metrics {
                self.send(LogEvent::End {
                    key: episode,
                    final_metrics,
                });
            }
        }
        if starts {
            let selected = frame.is_some();
            let env = self.envs.entry(key).or_default();
            *env = EnvLog {
                actor_instance: header.actor_instance,
                episode_id: header.episode_id,
                logging: selected,
                k: header.k,
                ..EnvLog::default()
            };
            self.last_judge.remove(&key);
            if selected {
                let split = sim::split_of_code(header.split)
                    .and_then(|s| serde_json::to_value(s).ok())
                    .and_then(|v| v.as_str().map(str::to_string))
                    .unwrap_or_default();
                let meta = EpisodeMeta {
                    run_id: self.transport.names().run_id().to_string(),
                    episode_id: header.episode_id,
                    actor_id: header.actor_id,
                    env_id: header.env_id,
                    seed: header.episode_seed,
                    split,
                    eval: self.cfg.eval,
                    pool_seed: header.pool_seed,
                    pool_size: header.pool_size,
                    pool_index: header.pool_index,
                    spec_hash: format!("{:016x}", header.spec_hash),
                    k: header.k,
                    question_budget: header.question_budget,
                    max_episode_steps: header.max_episode_steps,
                    config_hash: self.cfg.config_hash.clone(),
                    image_width: header.width,
                    image_height: header.height,
                    // The writer thread fills the spec (regenerating the pool is slow).
                    ..EpisodeMeta::default()
                };
                self.send(LogEvent::Begin {
                    meta: Box::new(meta),
                    split: header.split,
                    spec_hash: header.spec_hash,
                });
            }
        }
        if let Some(rgb) = frame {
            self.send(LogEvent::Frame {
                key: (key.0, key.1, header.episode_id),
                step: u64::from(header.episode_step),
                width: header.width,
                height: header.height,
                rgb,
            });
        }
    }
}
