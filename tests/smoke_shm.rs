//! Two real askact processes pass one value through iceoryx2 shared memory.

// Test helpers outside #[test] fns: a failed unwrap is the test failing.
#![allow(clippy::unwrap_used)]

use std::process::{Command, Stdio};

fn unique(tag: &str) -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .subsec_nanos();
    format!("smoke-{tag}-{}-{nanos}", std::process::id())
}

fn probe(role: &str, prefix: &str, value: u64) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_askact"));
    cmd.args([
        "probe-shm",
        role,
        "--service",
        "smoke/value",
        "--prefix",
        prefix,
    ])
    .args(["--value", &value.to_string(), "--timeout-s", "60"])
    .stdout(Stdio::piped())
    .stderr(Stdio::piped());
    cmd
}

#[test]
fn subscriber_receives_the_exact_value() {
    let prefix = unique("ok");
    let subscriber = probe("subscribe", &prefix, 424242).spawn().unwrap();
    let publisher = probe("publish", &prefix, 424242).spawn().unwrap();
    let sub = subscriber.wait_with_output().unwrap();
    let publ = publisher.wait_with_output().unwrap();
    assert!(
        sub.status.success(),
        "subscriber failed: {}",
        String::from_utf8_lossy(&sub.stderr)
    );
    assert!(
        publ.status.success(),
        "publisher failed: {}",
        String::from_utf8_lossy(&publ.stderr)
    );
    assert!(String::from_utf8_lossy(&sub.stdout).contains("received 424242"));
    assert!(
        shm_schema::list_run_resources(&prefix).is_empty(),
        "{:?}",
        shm_schema::list_run_resources(&prefix)
    );
}

#[test]
fn subscriber_fails_on_a_wrong_value() {
    let prefix = unique("wrong");
    let publisher = probe("publish", &prefix, 7).spawn().unwrap();
    let sub = probe("subscribe", &prefix, 8).output().unwrap();
    let _ = publisher.wait_with_output().unwrap();
    assert!(!sub.status.success());
    assert!(String::from_utf8_lossy(&sub.stderr).contains("expected 8"));
}
