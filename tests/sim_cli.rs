//! The sim subcommands of the real binary: dataset generate/stats, episode solve, play, bench-env.

use std::io::Write;
use std::process::{Command, Stdio};

mod common;
use common::askact;

fn run_ok(cmd: &mut Command) -> String {
    let out = cmd.output().expect("spawn askact");
    assert!(
        out.status.success(),
        "askact failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn generate_is_deterministic_and_stats_read_it() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a.jsonl.gz");
    let b = dir.path().join("b.jsonl.gz");
    for path in [&a, &b] {
        run_ok(
            askact()
                .args([
                    "dataset",
                    "generate",
                    "--split",
                    "unseen_tasks",
                    "--episodes",
                    "70",
                    "--seed",
                    "5",
                    "--out",
                ])
                .arg(path),
        );
    }
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    let stats = run_ok(askact().args(["dataset", "stats"]).arg(&a));
    assert!(stats.contains("episodes: 70"), "{stats}");
    assert!(
        stats.contains("K histogram:") && stats.contains("clean_clutter"),
        "{stats}"
    );
}

#[test]
fn solve_prints_k_and_a_sequence() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ep.json");
    std::fs::write(
        &path,
        r#"{
  "episode_id": "readme", "seed": 1, "scene_seed": 1000, "split": "train", "task_type": "compositional",
  "instruction": "Bring the shoe to the sink.",
  "objects": [
    {"category": "shoe", "colour": "blue", "size": "large", "receptacle": "tv stand"},
    {"category": "shoe", "colour": "blue", "size": "small", "receptacle": "sofa"},
    {"category": "shoe", "colour": "orange", "size": "large", "receptacle": "sofa"}
  ],
  "goals": [{"kind": "fetch", "target": 1, "candidates": [0, 1, 2], "destination": "sink"}]
}"#,
    )
    .unwrap();
    let out = run_ok(askact().args(["episode", "solve"]).arg(&path));
    assert!(out.contains("K = 2"), "{out}");
    assert!(out.contains("1. ask(") && out.contains("2. ask("), "{out}");
    let json = run_ok(askact().args(["episode", "solve", "--json"]).arg(&path));
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(v["k"], 2);
}

#[test]
fn bad_episode_file_names_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.jsonl");
    std::fs::write(&path, "{\"episode_id\": 1}\n").unwrap();
    let out = askact()
        .args(["dataset", "stats"])
        .arg(&path)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.jsonl:1"), "{err}");
}

#[test]
fn play_reads_piped_stdin_and_ends_cleanly_on_eof() {
    let mut child = askact()
        .args(["play", "--split", "train", "--seed", "2", "--index", "1"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    stdin
        .write_all(b":expert\nnonsense\nask(What color is the cup?)\n:actions\n")
        .unwrap();
    drop(stdin);
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("Instruction:"), "{text}");
    assert!(text.contains("invalid: not a skill call"), "{text}");
    assert!(text.contains("user: "), "{text}");
    assert!(text.contains("episode over"), "{text}");
}

#[test]
fn bench_env_runs() {
    let out = run_ok(askact().args([
        "bench-env",
        "--no-render",
        "--episodes",
        "14",
        "--rounds",
        "1",
        "--json",
    ]));
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert!(v["steps"].as_u64().unwrap() > 0);
}
