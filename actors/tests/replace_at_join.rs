//! An actor whose restart announces itself before the gather's liveness check saw the old
//! process die is replaced at join: counted as died once, its instance's late frames
//! refused, and the step goes on with the new instance's envs. Two real actor loops (same
//! actor id, one process, so liveness alone never calls the first dead) publish over
//! iceoryx2 to a real gather.

// Test helpers outside #[test] fns: a failed unwrap is the test failing.
#![allow(clippy::unwrap_used)]

use actors::{ActorConfig, EnvKind, JudgeMode};
use gather::policy::{Policy, ScriptedPolicy};
use gather::{ActionOut, Gather, GatherConfig};
use shm_schema::TransportConfig;

fn actor(
    name: &str,
    transport: &TransportConfig,
) -> std::thread::JoinHandle<Result<actors::ActorSummary, actors::ActorError>> {
    let cfg = ActorConfig {
        env: EnvKind::Synthetic,
        transport: transport.clone(),
        n_envs: 2,
        height: 16,
        width: 16,
        seed: 5,
        judge: JudgeMode::Oracle,
        max_steps: Some(1_000_000),
        ..ActorConfig::default()
    };
    // The first actor is never given another action once replaced: its thread stays
    // blocked until the test process exits, which is what a stalled old process does.
    std::thread::Builder::new()
        .name(name.into())
        .spawn(move || actors::run(cfg))
        .unwrap()
}

/// One lockstep step; returns the actor instances whose frames made up the batch.
fn step(gather: &mut Gather, policy: &mut ScriptedPolicy) -> Vec<u64> {
    gather.wait_step().unwrap();
    let mut instances = Vec::new();
    let mut actions = Vec::new();
    for entry in gather.batch() {
        instances.push(entry.header.actor_instance);
        actions.push(ActionOut {
            actor_id: entry.actor_id,
            env_id: entry.env_id,
            action: policy.act(&entry),
            ..ActionOut::default()
        });
    }
    gather.publish_actions(&actions).unwrap();
    instances
}

#[test]
fn a_restart_seen_at_join_counts_the_old_instance_died_once() {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .subsec_nanos();
    let transport = TransportConfig {
        prefix: format!("rj-{}-{nanos}", std::process::id()),
        ..TransportConfig::default()
    };
    let mut gather = Gather::new(GatherConfig {
        transport: transport.clone(),
        // A guard against a hang if an actor thread fails, not a speed limit.
        step_timeout_s: Some(600),
        ..GatherConfig::default()
    })
    .unwrap();
    let mut policy = ScriptedPolicy;
    let _first = actor("first", &transport);
    let mut old = Vec::new();
    for _ in 0..3 {
        old.extend(step(&mut gather, &mut policy));
    }
    old.dedup();
    assert_eq!(old.len(), 1, "one instance before the restart: {old:?}");
    assert_eq!(gather.stats().actors_joined, 1);

    let second = actor("second", &transport);
    // Until the new instance has started and announced itself the old one keeps stepping.
    let mut new = step(&mut gather, &mut policy);
    while new.contains(&old[0]) {
        if second.is_finished() {
            panic!("the second actor stopped: {:?}", second.join().unwrap());
        }
        new = step(&mut gather, &mut policy);
    }
    assert_eq!(new.len(), 2, "both envs of the new instance: {new:?}");
    assert!(new.iter().all(|i| *i != old[0]), "{new:?}");
    for _ in 0..3 {
        assert_eq!(step(&mut gather, &mut policy), new);
    }
    let stats = gather.stats();
    assert_eq!(
        (stats.actors_joined, stats.actors_died, stats.actors_left),
        (2, 1, 0)
    );
    let instances: std::collections::BTreeSet<u64> =
        stats.seqs.iter().map(|s| s.actor_instance).collect();
    assert_eq!(instances, [old[0], new[0]].into_iter().collect());
    gather.close();
}
