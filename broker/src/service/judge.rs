//! Judging: requests in, verdicts out exactly once, with the deadline and shutdown
//! fallbacks.

use super::*;

impl Loop<'_> {
    pub(super) fn refresh_stats(&mut self) {
        self.summary.judge = self.judge.stats();
        if let Some(logger) = &self.logger {
            self.summary.logger = Some(logger.stats());
        }
    }

    pub(super) fn accept(&mut self, request: JudgeActiveRequest) {
        self.summary.requests_received += 1;
        let parsed = match shm_schema::decode_judge_request(&request) {
            Ok((header, json)) => {
                let header = *header;
                match serde_json::from_slice::<JudgeContext>(json) {
                    Ok(ctx) => Ok((header, ctx)),
                    Err(err) => Err((Some(header), format!("context JSON: {err}"))),
                }
            }
            Err(err) => Err((None, err.to_string())),
        };
        match parsed {
            Ok((header, ctx)) => {
                let token = self.next_token;
                self.next_token += 1;
                self.pending.insert(
                    token,
                    Pending {
                        request,
                        header,
                        received: Instant::now(),
                    },
                );
                let judge = Arc::clone(self.judge);
                let (done_tx, wake_tx) = (self.done_tx.clone(), self.wake_tx.clone());
                self.runtime.spawn(async move {
                    let outcome = judge.judge(&ctx).await;
                    let _ = done_tx.send(Completion { token, outcome });
                    let _ = wake_tx.send(());
                });
            }
            Err((header, reason)) => {
                self.summary.bad_requests += 1;
                if self.bad_request_logs < 10 {
                    self.bad_request_logs += 1;
                    tracing::warn!(%reason, "unreadable judge request; answered with a fallback");
                }
                let header = header.unwrap_or_else(|| *request.user_header());
                let response = JudgeResponseHeader {
                    flags: judge_flags::FALLBACK,
                    ..JudgeResponseHeader::answering(&header)
                };
                let verdict = unjudged("unreadable request");
                self.respond(&request, response, &verdict);
                self.notifiers.notify(self.transport, header.actor_id);
                self.record_judge(&header, fallback_record(verdict, 0));
            }
        }
    }

    pub(super) fn respond(
        &mut self,
        request: &JudgeActiveRequest,
        header: JudgeResponseHeader,
        verdict: &Verdict,
    ) {
        let json = serde_json::to_vec(verdict).unwrap_or_default();
        match shm_schema::encode_judge_response(request, header, &json) {
            Ok(()) => self.summary.responses_sent += 1,
            Err(err) => {
                self.summary.response_errors += 1;
                tracing::warn!(actor_id = header.actor_id, env_id = header.env_id, %err, "cannot send a verdict");
            }
        }
    }

    pub(super) fn answer_finished(&mut self) {
        while let Ok(Completion { token, outcome }) = self.done_rx.try_recv() {
            let Some(pending) = self.pending.remove(&token) else {
                self.summary.late_verdicts += 1;
                continue;
            };
            let mut response = JudgeResponseHeader::answering(&pending.header);
            if outcome.is_fallback() {
                response.flags |= judge_flags::FALLBACK;
            }
            response.latency_us = pending.received.elapsed().as_micros() as u64;
            self.respond(&pending.request, response, &outcome.verdict);
            drop(pending.request);
            self.notifiers
                .notify(self.transport, pending.header.actor_id);
            let record = JudgeRecord {
                verdict: outcome.verdict,
                source: outcome.source,
                fallback: outcome.source == VerdictSource::Fallback,
                latency_us: response.latency_us,
                round_trip_us: 0,
            };
            self.record_judge(&pending.header, record);
        }
    }

    pub(super) fn record_judge(&mut self, header: &JudgeRequestHeader, record: JudgeRecord) {
        let key = (header.actor_id, header.env_id);
        if self
            .envs
            .get(&key)
            .is_some_and(|e| e.logging && e.episode_id == header.episode_id)
        {
            self.last_judge.entry(key).or_default().push_back(record);
        }
    }

    /// Answers requests the judge has not finished in time with a fallback.
    pub(super) fn expire(&mut self, deadline: Duration) {
        let late: Vec<u64> = self
            .pending
            .iter()
            .filter(|(_, p)| p.received.elapsed() > deadline)
            .map(|(t, _)| *t)
            .collect();
        for token in late {
            if let Some(pending) = self.pending.remove(&token) {
                self.summary.deadline_fallbacks += 1;
                tracing::warn!(
                    actor_id = pending.header.actor_id,
                    env_id = pending.header.env_id,
                    deadline_ms = deadline.as_millis() as u64,
                    "judge missed the deadline; answered with a fallback"
                );
                self.answer_with_fallback(pending, "the judge timed out");
            }
        }
    }

    pub(super) fn answer_with_fallback(&mut self, pending: Pending, reason: &str) {
        let response = JudgeResponseHeader {
            flags: judge_flags::FALLBACK,
            latency_us: pending.received.elapsed().as_micros() as u64,
            ..JudgeResponseHeader::answering(&pending.header)
        };
        let verdict = unjudged(reason);
        self.respond(&pending.request, response, &verdict);
        self.notifiers
            .notify(self.transport, pending.header.actor_id);
        self.record_judge(
            &pending.header,
            fallback_record(verdict, response.latency_us),
        );
    }

    pub(super) fn drain_at_shutdown(&mut self, grace: Duration) {
        let until = Instant::now() + grace;
        while !self.pending.is_empty() {
            let left = until.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            match self.done_rx.recv_timeout(left) {
                Ok(completion) => {
                    // Put it back through the normal path.
                    let _ = self.done_tx.send(completion);
                    self.answer_finished();
                }
                Err(_) => break,
            }
        }
        let rest: Vec<u64> = self.pending.keys().copied().collect();
        for token in rest {
            if let Some(pending) = self.pending.remove(&token) {
                self.summary.shutdown_fallbacks += 1;
                self.answer_with_fallback(pending, "the broker is stopping");
            }
        }
    }
}
