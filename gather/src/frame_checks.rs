//! What the learner's gather requires of a frame beyond a well-formed header, and what a
//! frame's sequence number says about it.

use shm_schema::ObsHeader;

/// What a frame must carry beyond a well-formed header, or it is dropped (counted)
/// and its env reset: nothing is trained on it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FrameChecks {
    /// Size of the world's action space: a valid-action or expert index at or past
    /// it is refused (0 = unchecked).
    pub action_space: u32,
    /// `shm_schema::action_space_hash` of that space: indices made from another list
    /// (another `[sim]` or build) are refused (0 = unchecked).
    pub action_space_hash: u64,
    /// Refuse frames without the expert's action, or with one their valid actions leave
    /// out (a cloning warm start forces it).
    pub require_expert: bool,
    /// This many refusals in a row from one env end the step with an error (an actor
    /// that never sends a usable frame would otherwise stall the lock-step batch);
    /// 0 = never.
    pub max_refused_in_a_row: u32,
}

impl FrameChecks {
    /// Why `header` fails these checks, if it does.
    pub fn refuse(&self, header: &ObsHeader) -> Option<&'static str> {
        let expert = header.expert_action();
        if self.require_expert && expert.is_none() {
            return Some("no expert label");
        }
        let lists = header.n_valid_actions > 0 || expert.is_some();
        if lists
            && self.action_space_hash != 0
            && header.action_space_hash != self.action_space_hash
        {
            return Some("action indices into another action space (another [sim] or build)");
        }
        if self.action_space == 0 {
            return None;
        }
        let out = |i: u32| i >= self.action_space;
        let valid = header.valid_actions().unwrap_or(&[]);
        if expert.is_some_and(out) || valid.iter().any(|&i| out(u32::from(i))) {
            return Some("an action index outside the action space");
        }
        // A warm start forces the label, and one the frame does not offer cannot be
        // decoded (a truncated list may leave it out).
        let listed = self.require_expert
            && !valid.is_empty()
            && !header.has(shm_schema::obs_flags::VALID_ACTIONS_TRUNCATED);
        if listed && expert.is_some_and(|e| !valid.iter().any(|&i| u32::from(i) == e)) {
            return Some("an expert label outside the frame's valid actions");
        }
        None
    }
}

/// What a frame's sequence number says about it.
pub(crate) enum SeqCheck {
    /// The next frame of its env (or its env's first).
    InOrder,
    /// A duplicate or a resent copy of a frame already here: dropped, counted.
    Drop,
    /// Frames were lost before it: dropped, counted, and its env is to be reset.
    Gap,
}

pub(crate) fn check_seq(
    env: &mut crate::EnvState,
    stats: &mut crate::GatherStats,
    header: &shm_schema::ObsHeader,
) -> SeqCheck {
    let Some(expected) = env.expected_seq else {
        return SeqCheck::InOrder;
    };
    let (actor_id, env_id, seq) = (header.actor_id, header.env_id, header.seq);
    if seq < expected && header.has(shm_schema::obs_flags::RESENT) {
        tracing::debug!(
            actor_id,
            env_id,
            seq,
            "ignored a resent copy of an obs already here"
        );
        stats.ignored_resent += 1;
        return SeqCheck::Drop;
    }
    if seq < expected {
        tracing::warn!(actor_id, env_id, seq, expected, "dropped a duplicate frame");
        stats.dropped_duplicate += 1;
        return SeqCheck::Drop;
    }
    if seq > expected {
        tracing::warn!(
            actor_id,
            env_id,
            seq,
            expected,
            "sequence gap: frames lost; dropped the frame and reset the env"
        );
        stats.seq_gaps += 1;
        stats.frames_lost += seq - expected;
        env.expected_seq = Some(seq + 1);
        return SeqCheck::Gap;
    }
    SeqCheck::InOrder
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_checks_refuse_missing_labels_unoffered_labels_and_indices_outside_the_space() {
        let checks = FrameChecks {
            action_space: 10,
            action_space_hash: 0,
            require_expert: true,
            max_refused_in_a_row: 0,
        };
        let mut h = ObsHeader::default();
        assert_eq!(checks.refuse(&h), Some("no expert label"));
        assert_eq!(FrameChecks::default().refuse(&h), None);
        h.expert_action = 3;
        h.set_valid_actions(&[0, 3, 9]);
        assert_eq!(checks.refuse(&h), None);
        h.set_valid_actions(&[0, 9]);
        assert_eq!(
            checks.refuse(&h),
            Some("an expert label outside the frame's valid actions")
        );
        h.flags |= shm_schema::obs_flags::VALID_ACTIONS_TRUNCATED;
        assert_eq!(checks.refuse(&h), None);
        h.flags = 0;
        h.set_valid_actions(&[0, 10]);
        assert!(checks.refuse(&h).is_some_and(|r| r.contains("outside")));
        h.set_valid_actions(&[1]);
        h.expert_action = 10;
        assert!(checks.refuse(&h).is_some());
        let hashed = FrameChecks {
            action_space_hash: 7,
            ..checks
        };
        h.expert_action = 1;
        h.action_space_hash = 7;
        assert_eq!(hashed.refuse(&h), None);
        h.action_space_hash = 8;
        assert!(hashed
            .refuse(&h)
            .is_some_and(|r| r.contains("another action space")));
    }
}
