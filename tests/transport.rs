//! Multi-process tests of the frame transport with the real binary: actors and a gather
//! loop under their own iceoryx2 prefix each.

// Test helpers outside #[test] fns: a failed unwrap is the test failing.
#![allow(clippy::unwrap_used)]

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{channel, Receiver};

fn unique(tag: &str) -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .subsec_nanos();
    format!("tr-{tag}-{}-{nanos}", std::process::id())
}

mod common;
use common::askact;

fn spawn_actor(prefix: &str, actor_id: u32, extra: &[&str]) -> Child {
    askact()
        .args([
            "actor",
            "--prefix",
            prefix,
            "--actor-id",
            &actor_id.to_string(),
        ])
        .args([
            "--envs", "2", "--height", "48", "--width", "64", "--seed", "5",
        ])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Starts the gather and returns it with a channel of its stdout lines.
fn spawn_gather(
    prefix: &str,
    steps: u64,
    expect: usize,
    json: &Path,
    extra: &[&str],
) -> (Child, Receiver<String>) {
    let mut child = askact()
        .args(["gather", "--prefix", prefix, "--steps", &steps.to_string()])
        .args([
            "--expect-actors",
            &expect.to_string(),
            "--step-timeout-s",
            "300",
        ])
        .args(["--json", json.to_str().unwrap(), "--progress-every", "10"])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = channel();
    std::thread::Builder::new()
        .name("gather-stdout".into())
        .spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        })
        .unwrap();
    (child, rx)
}

fn wait_for_line(rx: &Receiver<String>, wanted: &str) {
    loop {
        let line = rx
            .recv()
            .unwrap_or_else(|_| panic!("gather ended before printing {wanted:?}"));
        if line == wanted {
            return;
        }
    }
}

fn wait_for_prefix(rx: &Receiver<String>, wanted: &str) {
    loop {
        let line = rx
            .recv()
            .unwrap_or_else(|_| panic!("gather ended before printing {wanted:?}…"));
        if line.starts_with(wanted) {
            return;
        }
    }
}

fn signal(child: &Child, sig: &str) {
    let status = Command::new("kill")
        .args([sig, &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
}

/// SIGTERMs actors one after another (so the last one out sweeps the run's files).
fn stop_all(actors: Vec<Child>) {
    for child in actors {
        signal(&child, "-TERM");
        let out = child.wait_with_output().unwrap();
        assert!(
            out.status.success(),
            "actor failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
}

fn stats(json: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(json).unwrap()).unwrap()
}

/// Every (actor instance, env) saw seq 0, 1, 2, … with nothing missing or repeated.
fn assert_every_seq_once(stats: &serde_json::Value) {
    assert_eq!(stats["frames_lost"], 0, "{stats:#}");
    assert_eq!(stats["seq_gaps"], 0);
    assert_eq!(stats["dropped_duplicate"], 0);
    assert_eq!(stats["dropped_bad_frame"], 0);
    let mut total = 0;
    for record in stats["seqs"].as_array().unwrap() {
        let accepted = record["accepted"].as_u64().unwrap();
        total += accepted;
        if accepted == 0 {
            continue;
        }
        let first = record["first_seq"].as_u64().unwrap();
        let last = record["last_seq"].as_u64().unwrap();
        assert_eq!(first, 0, "{record}");
        assert_eq!(last - first + 1, accepted, "{record}");
    }
    assert_eq!(total, stats["frames_accepted"].as_u64().unwrap());
}

fn assert_no_leak(prefix: &str) {
    let left = shm_schema::list_run_resources(prefix);
    assert!(left.is_empty(), "leaked: {left:?}");
    let report = shm_schema::sweep_run_resources(prefix).unwrap();
    assert_eq!(report.dead_nodes_cleaned, 0, "{report:?}");
}

#[test]
fn four_actors_one_gather_every_seq_once() {
    let prefix = unique("four");
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("stats.json");
    // Questions go through the real request-response service to a real broker process
    // (the exact oracle judge).
    let broker_stats = dir.path().join("broker.json");
    let broker = askact()
        .args([
            "broker",
            "--prefix",
            &prefix,
            "--judge",
            "oracle",
            "--no-mcap",
        ])
        .args(["--stats", broker_stats.to_str().unwrap()])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let (gather, rx) = spawn_gather(&prefix, 200, 4, &json, &[]);
    wait_for_line(&rx, "ready");
    let actors: Vec<Child> = (0..4)
        .map(|id| spawn_actor(&prefix, id, &["--judge", "broker"]))
        .collect();
    let out = gather.wait_with_output().unwrap();
    assert!(out.status.success());
    stop_all(actors);
    stop_all(vec![broker]);
    let stats = stats(&json);
    assert_every_seq_once(&stats);
    assert_eq!(stats["actors_joined"], 4);
    let judged = self::stats(&broker_stats);
    assert!(
        judged["responses_sent"].as_u64().unwrap() > 0,
        "no question went through the broker path"
    );
    assert_eq!(judged["responses_sent"], judged["requests_received"]);
    assert!(stats["frames_accepted"].as_u64().unwrap() >= 200 * 8);
    assert_no_leak(&prefix);
}

#[test]
fn killed_actor_is_masked_out_and_rejoins() {
    kill_and_rejoin("block");
}

/// A polling gather never sleeps on the inbox, so liveness and joins must still be
/// noticed from its polling loop.
#[test]
fn spinning_gather_masks_a_killed_actor_and_sees_it_rejoin() {
    kill_and_rejoin("spin");
}

#[test]
fn hybrid_gather_masks_a_killed_actor_and_sees_it_rejoin() {
    kill_and_rejoin("hybrid");
}

fn kill_and_rejoin(wait: &str) {
    let prefix = unique(&format!("kill-{wait}"));
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("stats.json");
    let (gather, rx) = spawn_gather(
        &prefix,
        u64::MAX,
        2,
        &json,
        &["--policy", "random", "--wait", wait],
    );
    wait_for_line(&rx, "ready");
    let survivor = spawn_actor(&prefix, 0, &["--judge", "oracle"]);
    let victim = spawn_actor(&prefix, 1, &["--judge", "oracle"]);
    wait_for_line(&rx, "actors 2");
    wait_for_line(&rx, "step 20");
    signal(&victim, "-KILL");
    let _ = victim.wait_with_output().unwrap();
    // The dead actor is masked out and the loop goes on with the survivor's envs.
    wait_for_line(&rx, "actors 1");
    wait_for_prefix(&rx, "step ");
    wait_for_prefix(&rx, "step ");
    let restarted = spawn_actor(&prefix, 1, &["--judge", "oracle"]);
    wait_for_line(&rx, "actors 2");
    wait_for_prefix(&rx, "step ");
    wait_for_prefix(&rx, "step ");
    signal(&gather, "-TERM");
    let out = gather.wait_with_output().unwrap();
    assert!(out.status.success());
    stop_all(vec![survivor, restarted]);
    let stats = stats(&json);
    assert_every_seq_once(&stats);
    assert_eq!(stats["actors_died"], 1, "{stats:#}");
    assert_eq!(stats["actors_joined"], 3);
    let instances: std::collections::HashSet<u64> = stats["seqs"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r["actor_id"] == 1 && r["accepted"].as_u64().unwrap() > 0)
        .map(|r| r["actor_instance"].as_u64().unwrap())
        .collect();
    assert_eq!(
        instances.len(),
        2,
        "the restarted actor did not rejoin: {stats:#}"
    );
    assert_no_leak(&prefix);
}

#[test]
fn mismatched_layout_version_is_rejected() {
    let prefix = unique("layout");
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("stats.json");
    let (gather, rx) = spawn_gather(&prefix, 20, 1, &json, &[]);
    wait_for_line(&rx, "ready");
    let good = spawn_actor(&prefix, 0, &["--judge", "oracle"]);
    let bad = spawn_actor(
        &prefix,
        1,
        &["--judge", "oracle", "--fake-layout-version", "99"],
    );
    let bad_out = bad.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&bad_out.stderr);
    assert!(!bad_out.status.success());
    assert!(
        stderr.contains(&format!(
            "layout version {}, this process speaks 99",
            shm_schema::LAYOUT_VERSION
        )),
        "{stderr}"
    );
    assert!(gather.wait_with_output().unwrap().status.success());
    stop_all(vec![good]);
    let stats = stats(&json);
    assert_eq!(stats["actors_joined"], 1);
    assert_no_leak(&prefix);
}

#[test]
fn scripted_policy_solves_real_sim_episodes_over_shm() {
    let prefix = unique("sim");
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("stats.json");
    let runtime = tempfile::tempdir().unwrap();
    let (gather, rx) = spawn_gather(&prefix, 60, 1, &json, &[]);
    wait_for_line(&rx, "ready");
    // The real world and renderer; questions are answered by the env's exact oracle.
    let actor = askact()
        .args([
            "actor",
            "--prefix",
            &prefix,
            "--actor-id",
            "0",
            "--envs",
            "2",
        ])
        .args([
            "--height", "64", "--width", "64", "--env", "sim", "--judge", "oracle",
        ])
        .env("XDG_RUNTIME_DIR", runtime.path())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    assert!(gather.wait_with_output().unwrap().status.success());
    stop_all(vec![actor]);
    let stats = stats(&json);
    assert_every_seq_once(&stats);
    let done = stats["episodes_done"].as_u64().unwrap();
    let succeeded = stats["episodes_succeeded"].as_u64().unwrap();
    assert!(
        done > 0 && succeeded > 0,
        "the expert solved nothing: {stats:#}"
    );
    assert_no_leak(&prefix);
}

/// Forwards a child's stderr lines to a channel (the actor logs "actor up" there).
fn stderr_lines(child: &mut Child) -> Receiver<String> {
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = channel();
    std::thread::Builder::new()
        .name("actor-stderr".into())
        .spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        })
        .unwrap();
    rx
}

#[test]
fn late_and_restarted_gather_get_the_current_obs() {
    let prefix = unique("late");
    let dir = tempfile::tempdir().unwrap();
    // The actors come first: nothing subscribes to their obs yet.
    let mut actors: Vec<Child> = (0..2)
        .map(|id| {
            askact()
                .args(["actor", "--prefix", &prefix, "--actor-id", &id.to_string()])
                .args(["--envs", "2", "--height", "48", "--width", "64"])
                .args(["--seed", "5", "--judge", "oracle"])
                // "actor up" is an info line.
                .env("RUST_LOG", "info")
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    // Kept open to the end: a closed pipe would fail the actors' log writes.
    let logs: Vec<Receiver<String>> = actors.iter_mut().map(stderr_lines).collect();
    for lines in &logs {
        loop {
            let line = lines.recv().expect("actor ended before it was up");
            if line.contains("actor up") {
                break;
            }
        }
    }
    // A gather that starts late learns of the actors from the announce history.
    let first_json = dir.path().join("first.json");
    let (first, rx) = spawn_gather(&prefix, u64::MAX, 2, &first_json, &[]);
    wait_for_line(&rx, "actors 2");
    wait_for_line(&rx, "step 20");
    // Killed while holding the actors' obs: they wait for actions that never come,
    // until the next gather's subscriber appears and they resend.
    signal(&first, "-KILL");
    let _ = first.wait_with_output().unwrap();
    let json = dir.path().join("second.json");
    let (second, _rx) = spawn_gather(&prefix, 30, 2, &json, &[]);
    assert!(second.wait_with_output().unwrap().status.success());
    let mut resent = 0;
    for child in actors {
        signal(&child, "-TERM");
        let out = child.wait_with_output().unwrap();
        assert!(out.status.success());
        let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        resent += summary["frames_resent"].as_u64().unwrap();
    }
    drop(logs);
    assert!(resent > 0, "no obs was resent");
    let stats = stats(&json);
    assert_eq!(stats["actors_joined"], 2, "{stats:#}");
    assert_eq!(stats["frames_lost"], 0, "{stats:#}");
    assert_eq!(stats["seq_gaps"], 0);
    assert_eq!(stats["dropped_duplicate"], 0);
    assert_eq!(stats["dropped_bad_frame"], 0);
    // The second gather starts mid-stream, at each env's resent obs, then sees every
    // seq once.
    let mut total = 0;
    for record in stats["seqs"].as_array().unwrap() {
        let accepted = record["accepted"].as_u64().unwrap();
        assert!(
            accepted > 0,
            "an env never reached the second gather: {record}"
        );
        let first = record["first_seq"].as_u64().unwrap();
        let last = record["last_seq"].as_u64().unwrap();
        assert!(first > 0, "{record}");
        assert_eq!(last - first + 1, accepted, "{record}");
        total += accepted;
    }
    assert_eq!(total, stats["frames_accepted"].as_u64().unwrap());
    assert!(total >= 30 * 4);
    assert_no_leak(&prefix);
}

#[test]
fn missing_tokenizer_names_the_file_and_setup() {
    let prefix = unique("tok");
    let out = askact()
        .args(["actor", "--prefix", &prefix, "--env", "synthetic"])
        .args(["--tokenizer", "/nonexistent/qwen2/tokenizer.json"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("/nonexistent/qwen2/tokenizer.json") && stderr.contains("make setup"),
        "{stderr}"
    );
    assert_no_leak(&prefix);
}
