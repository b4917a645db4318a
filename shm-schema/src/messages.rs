//! The fixed-layout messages: the per-env observation header (the RGB frame follows it
//! as the sample's slice payload), the per-env action and the actor announcement.

use iceoryx2::prelude::*;

use crate::LAYOUT_VERSION;

/// Proprioception floats: joint positions, holding flag and base egomotion (dx, dy, dyaw).
pub const MAX_PROPRIO: usize = 16;
/// Qwen2 token ids of the user's answer that entered this observation (the full
/// answer text's encoding, no special tokens; on the obs with `HAS_ANSWER` only).
pub const MAX_ANSWER_TOKENS: usize = 64;
/// Qwen2 token ids of the instruction (the full text's encoding, no special tokens;
/// on the obs with `EPISODE_START` only).
pub const MAX_INSTRUCTION_TOKENS: usize = 128;
/// Bytes of each text field (UTF-8, cut at a character boundary).
pub const MAX_TEXT_BYTES: usize = 256;
/// Token ids of one generated action.
pub const MAX_ACTION_TOKENS: usize = 64;
/// Bytes of one decoded action string.
pub const MAX_ACTION_BYTES: usize = 256;
/// Valid actions one frame may list (indices into the world's action space).
pub const MAX_VALID_ACTIONS: usize = 1024;
/// Bytes of the text view shown after the frame (`sim.view`'s lines).
pub const MAX_VIEW_BYTES: usize = 768;
/// [`ObsHeader::expert_action`] when the env has no expert.
pub const NO_ACTION: u32 = u32::MAX;
/// Actors one run supports (publishers on the obs service).
pub const MAX_ACTORS: usize = 64;
/// Envs one actor may run (sizes each publisher's queue and loan pool).
pub const MAX_ENVS_PER_ACTOR: usize = 64;

/// Bits of [`ObsHeader::flags`].
pub mod obs_flags {
    pub const DONE: u32 = 1 << 0;
    pub const TRUNCATED: u32 = 1 << 1;
    pub const SUCCESS: u32 = 1 << 2;
    /// First observation of an episode (instruction fields are filled).
    pub const EPISODE_START: u32 = 1 << 3;
    /// The previous action was `ask(...)` and its answer is in the answer fields.
    pub const HAS_ANSWER: u32 = 1 << 4;
    /// The previous action parsed and was applicable.
    pub const ACTION_VALID: u32 = 1 << 5;
    /// The judge could not answer in time and the oracle's verdict was used.
    pub const JUDGE_FALLBACK: u32 = 1 << 6;
    /// Some text or token field did not fit and was cut.
    pub const TEXT_TRUNCATED: u32 = 1 << 7;
    /// The previous action was `ask(...)` and the judge called the question useful.
    pub const QUESTION_USEFUL: u32 = 1 << 8;
    /// The instruction's token ids did not fit [`MAX_INSTRUCTION_TOKENS`](super::MAX_INSTRUCTION_TOKENS):
    /// the field holds the first ones of the full text's encoding (`TEXT_TRUNCATED` is set too).
    pub const INSTRUCTION_TOKENS_TRUNCATED: u32 = 1 << 9;
    /// The answer's token ids did not fit [`MAX_ANSWER_TOKENS`](super::MAX_ANSWER_TOKENS): the
    /// field holds the first ones of the full text's encoding (`TEXT_TRUNCATED` is set too).
    pub const ANSWER_TOKENS_TRUNCATED: u32 = 1 << 10;
    /// A second copy of an obs already published (same `seq`, same header, the frame drawn
    /// again from the unchanged env): the actor saw a new subscriber (a learner that
    /// started late or restarted) that may have missed it. A reader that already has this
    /// `seq` drops it without counting a duplicate.
    pub const RESENT: u32 = 1 << 11;
    /// The episode has more valid actions than [`MAX_VALID_ACTIONS`](super::MAX_VALID_ACTIONS),
    /// or some are outside the action space: the list holds those that fit.
    pub const VALID_ACTIONS_TRUNCATED: u32 = 1 << 12;
}

/// Values of [`ObsHeader::split`]: which task split the episode was drawn from.
pub mod episode_split {
    /// The env has no episode spec (the synthetic stand-in).
    pub const NONE: u32 = 0;
    pub const TRAIN: u32 = 1;
    pub const UNSEEN_SCENES: u32 = 2;
    pub const UNSEEN_TASKS: u32 = 3;
}

/// The additive reward terms of one step (the sim's `RewardTerms`, signed).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
pub struct WireRewardTerms {
    pub success: f32,
    pub subgoal: f32,
    pub useful: f32,
    pub over_budget: f32,
    pub step: f32,
}

const _: () = assert!(std::mem::size_of::<WireRewardTerms>() == 20);

/// FNV-1a (64 bit) of `bytes`: how an episode spec's JSON is identified on the wire
/// ([`ObsHeader::spec_hash`]), so a log writer that regenerates the spec can check it.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |hash, &b| {
        (hash ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// Identifies an action space on the wire: [`fnv1a64`] of its actions, each followed by
/// a newline, so a reader decodes indices only with the list they were made from.
pub fn action_space_hash<S: AsRef<str>>(actions: &[S]) -> u64 {
    let mut bytes = Vec::new();
    for a in actions {
        bytes.extend_from_slice(a.as_ref().as_bytes());
        bytes.push(b'\n');
    }
    fnv1a64(&bytes)
}

/// Why a fixed-capacity text field could not be read.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum FieldError {
    #[error("field {field} claims {len} bytes but holds at most {capacity}")]
    LengthOutOfRange {
        field: &'static str,
        len: usize,
        capacity: usize,
    },
    #[error("field {field} is not UTF-8")]
    NotUtf8 { field: &'static str },
}

/// Writes `text` into a fixed buffer, cut at a character boundary; returns true if cut.
pub fn write_text<const N: usize>(buf: &mut [u8; N], len: &mut u32, text: &str) -> bool {
    let mut end = text.len().min(N);
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    buf[..end].copy_from_slice(&text.as_bytes()[..end]);
    *len = end as u32;
    end < text.len()
}

/// Reads a text field written by [`write_text`], validating length and encoding.
pub fn read_text<'a, const N: usize>(
    buf: &'a [u8; N],
    len: u32,
    field: &'static str,
) -> Result<&'a str, FieldError> {
    let len = len as usize;
    let bytes = buf.get(..len).ok_or(FieldError::LengthOutOfRange {
        field,
        len,
        capacity: N,
    })?;
    std::str::from_utf8(bytes).map_err(|_| FieldError::NotUtf8 { field })
}

/// Writes token ids (or any fixed-size items) into a fixed buffer; returns true if cut.
pub fn write_tokens<T: Copy, const N: usize>(
    buf: &mut [T; N],
    len: &mut u32,
    tokens: &[T],
) -> bool {
    let n = tokens.len().min(N);
    buf[..n].copy_from_slice(&tokens[..n]);
    *len = n as u32;
    n < tokens.len()
}

/// Reads token ids (or other items) written by [`write_tokens`].
pub fn read_tokens<'a, T, const N: usize>(
    buf: &'a [T; N],
    len: u32,
    field: &'static str,
) -> Result<&'a [T], FieldError> {
    buf.get(..len as usize).ok_or(FieldError::LengthOutOfRange {
        field,
        len: len as usize,
        capacity: N,
    })
}

/// Per-env observation header: the sample's user header on the obs service; the sample's
/// payload is the RGB frame, `height × width × channels` u8, row-major, written in place.
///
/// Two kinds of fields: those of the *step that led here* (`reward`, `terms`, the answer,
/// `judge_latency_us`, the DONE/SUCCESS/… flags) and those of the *episode the frame
/// shows* (`episode_id`, `episode_seed`, the spec identity, `k`). They differ on the
/// observation that ends one episode: the actor resets before it renders, so the frame,
/// ids and spec fields already belong to the next episode.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("askact.ObsHeader.v3")]
#[repr(C)]
pub struct ObsHeader {
    pub layout_version: u32,
    pub actor_id: u32,
    /// Index of the env within its actor.
    pub env_id: u32,
    /// [`obs_flags`] bits.
    pub flags: u32,
    /// Changes every time the actor process starts, so a restarted actor's sequence
    /// numbers start afresh.
    pub actor_instance: u64,
    /// Samples this env has published since its actor started (0, 1, 2, … without gaps).
    pub seq: u64,
    pub episode_id: u64,
    pub episode_seed: u64,
    /// Actions this env has applied since its actor started.
    pub step: u64,
    /// Wall clock (Unix ns) just before send; the receiver computes the latency.
    pub publish_ns: u64,
    /// [`fnv1a64`] of the episode spec's JSON; 0 when the env has no spec.
    pub spec_hash: u64,
    /// [`action_space_hash`] of the action space `valid_actions` and `expert_action`
    /// index; 0 when the frame lists no actions.
    pub action_space_hash: u64,
    /// The actor's episode pool is `generate_episodes(split, pool_size, pool_seed, ..)`,
    /// and this episode is its entry `pool_index`.
    pub pool_seed: u64,
    pub pool_size: u32,
    pub pool_index: u32,
    /// [`episode_split`] value.
    pub split: u32,
    /// The episode's K (fewest questions that resolve it) and its question budget.
    pub k: u32,
    pub question_budget: u32,
    /// The episode's step limit.
    pub max_episode_steps: u32,
    /// Round trip of the question that led here (request sent to verdict read), µs.
    pub judge_latency_us: u32,
    /// Reward terms of the step that led here; they sum to `reward`.
    pub terms: WireRewardTerms,
    pub episode_step: u32,
    pub height: u32,
    pub width: u32,
    pub channels: u32,
    pub frame_bytes: u32,
    /// Reward of the action that led to this observation.
    pub reward: f32,
    pub n_proprio: u32,
    pub proprio: [f32; MAX_PROPRIO],
    pub n_answer_tokens: u32,
    pub answer_tokens: [u32; MAX_ANSWER_TOKENS],
    pub n_instruction_tokens: u32,
    pub instruction_tokens: [u32; MAX_INSTRUCTION_TOKENS],
    pub answer_len: u32,
    pub answer: [u8; MAX_TEXT_BYTES],
    pub instruction_len: u32,
    pub instruction: [u8; MAX_TEXT_BYTES],
    /// Privileged: the scripted expert's next action (for scripted policies, never the model).
    pub hint_len: u32,
    pub hint: [u8; MAX_TEXT_BYTES],
    /// The action text the env applied in the step that led here (empty at a reset), so
    /// a log holds exactly what was simulated without matching the action stream.
    pub action_len: u32,
    pub action: [u8; MAX_ACTION_BYTES],
    /// The expert's action in the state this frame shows (`sim.view.expert`), as an
    /// index into the world's action space (`sim::action_space::global_actions`);
    /// [`NO_ACTION`] where the env has none. The label a cloning warm start trains on.
    pub expert_action: u32,
    /// The episode's valid actions now, as indices into the same action space (0 = the
    /// env does not say: the learner falls back to the whole space).
    pub n_valid_actions: u32,
    pub valid_actions: [u16; MAX_VALID_ACTIONS],
    /// The text shown after the frame (`sim.view`'s perception, state and search lines).
    pub view_len: u32,
    pub view: [u8; MAX_VIEW_BYTES],
}

impl Default for ObsHeader {
    fn default() -> Self {
        ObsHeader {
            layout_version: LAYOUT_VERSION,
            actor_id: 0,
            env_id: 0,
            flags: 0,
            actor_instance: 0,
            seq: 0,
            episode_id: 0,
            episode_seed: 0,
            step: 0,
            publish_ns: 0,
            spec_hash: 0,
            action_space_hash: 0,
            pool_seed: 0,
            pool_size: 0,
            pool_index: 0,
            split: episode_split::NONE,
            k: 0,
            question_budget: 0,
            max_episode_steps: 0,
            judge_latency_us: 0,
            terms: WireRewardTerms::default(),
            episode_step: 0,
            height: 0,
            width: 0,
            channels: 0,
            frame_bytes: 0,
            reward: 0.0,
            n_proprio: 0,
            proprio: [0.0; MAX_PROPRIO],
            n_answer_tokens: 0,
            answer_tokens: [0; MAX_ANSWER_TOKENS],
            n_instruction_tokens: 0,
            instruction_tokens: [0; MAX_INSTRUCTION_TOKENS],
            answer_len: 0,
            answer: [0; MAX_TEXT_BYTES],
            instruction_len: 0,
            instruction: [0; MAX_TEXT_BYTES],
            hint_len: 0,
            hint: [0; MAX_TEXT_BYTES],
            action_len: 0,
            action: [0; MAX_ACTION_BYTES],
            expert_action: NO_ACTION,
            n_valid_actions: 0,
            valid_actions: [0; MAX_VALID_ACTIONS],
            view_len: 0,
            view: [0; MAX_VIEW_BYTES],
        }
    }
}

const _: () = assert!(std::mem::size_of::<ObsHeader>() == 4872);
const _: () = assert!(std::mem::align_of::<ObsHeader>() == 8);

impl ObsHeader {
    pub fn has(&self, flag: u32) -> bool {
        self.flags & flag != 0
    }
    pub fn answer(&self) -> Result<&str, FieldError> {
        read_text(&self.answer, self.answer_len, "answer")
    }
    pub fn instruction(&self) -> Result<&str, FieldError> {
        read_text(&self.instruction, self.instruction_len, "instruction")
    }
    pub fn hint(&self) -> Result<&str, FieldError> {
        read_text(&self.hint, self.hint_len, "hint")
    }
    pub fn action(&self) -> Result<&str, FieldError> {
        read_text(&self.action, self.action_len, "action")
    }
    pub fn view(&self) -> Result<&str, FieldError> {
        read_text(&self.view, self.view_len, "view")
    }
    /// The expert's action index, if the env has an expert.
    pub fn expert_action(&self) -> Option<u32> {
        (self.expert_action != NO_ACTION).then_some(self.expert_action)
    }
    pub fn valid_actions(&self) -> Result<&[u16], FieldError> {
        read_tokens(&self.valid_actions, self.n_valid_actions, "valid_actions")
    }
    /// Fills the valid-action indices; returns true if some did not fit.
    pub fn set_valid_actions(&mut self, indices: &[u16]) -> bool {
        write_tokens(&mut self.valid_actions, &mut self.n_valid_actions, indices)
    }
    pub fn proprio(&self) -> Result<&[f32], FieldError> {
        read_tokens(&self.proprio, self.n_proprio, "proprio")
    }
    pub fn answer_tokens(&self) -> Result<&[u32], FieldError> {
        read_tokens(&self.answer_tokens, self.n_answer_tokens, "answer_tokens")
    }
    pub fn instruction_tokens(&self) -> Result<&[u32], FieldError> {
        read_tokens(
            &self.instruction_tokens,
            self.n_instruction_tokens,
            "instruction_tokens",
        )
    }
    /// Checks every length field, so a reader can trust the accessors afterwards.
    pub fn validate_fields(&self) -> Result<(), FieldError> {
        self.answer()?;
        self.instruction()?;
        self.hint()?;
        self.action()?;
        self.view()?;
        self.valid_actions()?;
        self.proprio()?;
        self.answer_tokens()?;
        self.instruction_tokens()?;
        Ok(())
    }
}

/// Bits of [`ActionMsg::flags`].
pub mod action_flags {
    /// The env is masked out this step (no action to apply; the actor must not step it).
    pub const SKIP: u32 = 1 << 0;
    /// Reset the env to a fresh episode instead of stepping it.
    pub const RESET: u32 = 1 << 1;
}

/// One env's action: the generated token ids and the decoded action string.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("askact.ActionMsg.v3")]
#[repr(C)]
pub struct ActionMsg {
    pub layout_version: u32,
    pub actor_id: u32,
    pub env_id: u32,
    pub flags: u32,
    /// The actor instance whose observation this answers (stale actions are dropped).
    pub actor_instance: u64,
    /// `seq` of the observation this answers.
    pub obs_seq: u64,
    pub publish_ns: u64,
    pub n_tokens: u32,
    pub tokens: [u32; MAX_ACTION_TOKENS],
    pub action_len: u32,
    pub action: [u8; MAX_ACTION_BYTES],
}

impl Default for ActionMsg {
    fn default() -> Self {
        ActionMsg {
            layout_version: LAYOUT_VERSION,
            actor_id: 0,
            env_id: 0,
            flags: 0,
            actor_instance: 0,
            obs_seq: 0,
            publish_ns: 0,
            n_tokens: 0,
            tokens: [0; MAX_ACTION_TOKENS],
            action_len: 0,
            action: [0; MAX_ACTION_BYTES],
        }
    }
}

const _: () = assert!(std::mem::size_of::<ActionMsg>() == 560);

impl ActionMsg {
    pub fn action(&self) -> Result<&str, FieldError> {
        read_text(&self.action, self.action_len, "action")
    }
    pub fn tokens(&self) -> Result<&[u32], FieldError> {
        read_tokens(&self.tokens, self.n_tokens, "tokens")
    }
    /// Fills the action text; returns true if it had to be cut.
    pub fn set_action(&mut self, text: &str) -> bool {
        write_text(&mut self.action, &mut self.action_len, text)
    }
}

/// What an [`Announce`] says.
pub mod announce_kind {
    /// The actor is up; its envs join the batch at the next step.
    pub const JOIN: u32 = 1;
    /// The actor is shutting down cleanly; its envs leave the batch.
    pub const LEAVE: u32 = 2;
}

/// An actor's announcement of itself: who it is, how many envs, which frame layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("askact.Announce.v3")]
#[repr(C)]
pub struct Announce {
    pub layout_version: u32,
    pub actor_id: u32,
    pub kind: u32,
    pub n_envs: u32,
    pub actor_instance: u64,
    /// The actor's iceoryx2 node id (low, high 64 bits), for liveness checks.
    pub node_id_lo: u64,
    pub node_id_hi: u64,
    pub pid: u32,
    pub height: u32,
    pub width: u32,
    pub channels: u32,
    pub frame_bytes: u64,
}

const _: () = assert!(std::mem::size_of::<Announce>() == 64);

impl Announce {
    pub fn node_id(&self) -> u128 {
        (u128::from(self.node_id_hi) << 64) | u128::from(self.node_id_lo)
    }
    pub fn set_node_id(&mut self, id: u128) {
        self.node_id_lo = id as u64;
        self.node_id_hi = (id >> 64) as u64;
    }
}

/// Wall clock in Unix nanoseconds (one clock for every process on the host).
pub fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn type_names_carry_the_layout_version() {
        let suffix = format!(".v{LAYOUT_VERSION}");
        for name in unsafe {
            [
                <ObsHeader as ZeroCopySend>::type_name(),
                <ActionMsg as ZeroCopySend>::type_name(),
                <Announce as ZeroCopySend>::type_name(),
            ]
        } {
            assert!(name.ends_with(&suffix), "{name} lacks {suffix}");
        }
    }

    #[test]
    fn text_is_cut_at_char_boundary() {
        let mut buf = [0u8; 4];
        let mut len = 0;
        assert!(write_text(&mut buf, &mut len, "aéé"));
        assert_eq!(read_text(&buf, len, "t").unwrap(), "aé");
        assert!(!write_text(&mut buf, &mut len, "ok"));
        assert_eq!(read_text(&buf, len, "t").unwrap(), "ok");
    }

    #[test]
    fn bad_lengths_are_reported() {
        let mut header = ObsHeader {
            answer_len: 10_000,
            ..Default::default()
        };
        assert!(matches!(
            header.validate_fields(),
            Err(FieldError::LengthOutOfRange {
                field: "answer",
                ..
            })
        ));
        header.answer_len = 0;
        header.n_proprio = 99;
        assert!(header.validate_fields().is_err());
        header.n_proprio = 3;
        header.validate_fields().unwrap();
    }

    #[test]
    fn fnv1a64_matches_the_reference_vectors() {
        assert_eq!(fnv1a64(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a64(b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(fnv1a64(b"foobar"), 0x8594_4171_f739_67e8);
    }

    #[test]
    fn node_id_round_trips() {
        let mut a = Announce::default();
        let id = (7u128 << 64) | 42;
        a.set_node_id(id);
        assert_eq!(a.node_id(), id);
    }
}
