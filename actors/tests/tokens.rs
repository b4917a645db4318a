//! The token ids an actor puts on the wire decode back to the texts beside them: a real
//! actor loop (the Ask-to-Act world, the renderer, the exact oracle) publishes over
//! iceoryx2 shared memory to a real gather, driven by the scripted expert so that
//! episodes start, questions are asked and answers come back.

// Test helpers outside #[test] fns: a failed unwrap is the test failing.
#![allow(clippy::unwrap_used)]

use std::collections::BTreeSet;

use actors::tokens::WireTokenizer;
use actors::{ActorConfig, EnvKind, JudgeMode};
use gather::policy::{Policy, ScriptedPolicy};
use gather::{ActionOut, Gather, GatherConfig};
use shm_schema::{obs_flags, TransportConfig};

fn transport(tag: &str) -> TransportConfig {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .subsec_nanos();
    TransportConfig {
        prefix: format!("tok-{tag}-{}-{nanos}", std::process::id()),
        ..TransportConfig::default()
    }
}

#[derive(Debug, Default)]
struct Seen {
    instructions: BTreeSet<String>,
    answers: BTreeSet<String>,
}

/// Runs `steps` lockstep steps of one actor with `n_envs` envs and checks every obs.
fn run(env: EnvKind, tag: &str, steps: u64, n_envs: u32) -> Seen {
    let transport = transport(tag);
    let mut gather = Gather::new(GatherConfig {
        transport: transport.clone(),
        // A guard against a hang if the actor thread fails, not a speed limit.
        step_timeout_s: Some(600),
        ..GatherConfig::default()
    })
    .unwrap();
    let cfg = ActorConfig {
        env,
        transport: transport.clone(),
        n_envs,
        height: 32,
        width: 32,
        seed: 3,
        judge: JudgeMode::Oracle,
        max_steps: Some(steps * u64::from(n_envs)),
        ..ActorConfig::default()
    };
    let actor = std::thread::Builder::new()
        .name("actor".into())
        .spawn(move || actors::run(cfg))
        .unwrap();
    let tok = WireTokenizer::load(None).unwrap();
    let mut policy = ScriptedPolicy;
    let mut seen = Seen::default();
    for _ in 0..steps {
        gather.wait_step().unwrap();
        let mut actions = Vec::new();
        for entry in gather.batch() {
            let h = entry.header;
            assert!(!h.has(obs_flags::INSTRUCTION_TOKENS_TRUNCATED));
            assert!(!h.has(obs_flags::ANSWER_TOKENS_TRUNCATED));
            if h.has(obs_flags::EPISODE_START) {
                let ids = h.instruction_tokens().unwrap();
                assert!(!ids.is_empty(), "an episode start without instruction ids");
                let text = h.instruction().unwrap();
                assert_eq!(tok.decode(ids).unwrap(), text);
                assert_eq!(tok.encode(text).unwrap(), ids);
                seen.instructions.insert(text.to_string());
            } else {
                assert_eq!(h.n_instruction_tokens, 0);
            }
            if h.has(obs_flags::HAS_ANSWER) {
                let ids = h.answer_tokens().unwrap();
                let text = h.answer().unwrap();
                assert!(!text.is_empty());
                assert_eq!(tok.decode(ids).unwrap(), text);
                seen.answers.insert(text.to_string());
            } else {
                assert_eq!(h.n_answer_tokens, 0);
            }
            actions.push(ActionOut {
                actor_id: entry.actor_id,
                env_id: entry.env_id,
                action: policy.act(&entry),
                ..ActionOut::default()
            });
        }
        gather.publish_actions(&actions).unwrap();
    }
    let summary = actor.join().unwrap().unwrap();
    assert_eq!(summary.steps, steps * u64::from(n_envs));
    gather.close();
    seen
}

#[test]
fn sim_instruction_and_answer_ids_decode_to_their_text() {
    let seen = run(EnvKind::Sim, "sim", 80, 2);
    assert!(seen.instructions.len() >= 2, "{seen:?}");
    assert!(
        !seen.answers.is_empty(),
        "the expert asked nothing: {seen:?}"
    );
}

#[test]
fn synthetic_instruction_and_answer_ids_decode_to_their_text() {
    let seen = run(EnvKind::Synthetic, "syn", 12, 2);
    assert_eq!(seen.answers.len(), 1, "{seen:?}");
    assert_eq!(seen.instructions.len(), 1, "{seen:?}");
}
