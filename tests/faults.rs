//! `askact train` when one of its essential roles dies: the learner or the broker is
//! SIGKILLed mid-run. The launcher stops the others and leaves no shared memory; what
//! was written stays readable; `--resume` runs each update once more, and no earlier
//! episode log is overwritten.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

mod common;
use common::askact;

/// 12 updates of 2 actors x 8 envs x 8 steps, a checkpoint every `every`.
fn start(run_dir: &Path, every: u32) -> Child {
    askact()
        .arg("train")
        .args(["--set", &format!("run.dir={}", run_dir.display())])
        .args(["--set", "train.total_steps=1536"])
        .args(["--set", &format!("learner.checkpoint_every={every}")])
        .args(["--set", "learner.source.eval_every=0"])
        .arg("--no-eval")
        .stderr(Stdio::piped())
        .spawn()
        .expect("askact starts")
}

/// The update number of each update line of the run's `metrics.jsonl`, in file order.
fn updates(run_dir: &Path) -> Vec<u64> {
    std::fs::read_to_string(run_dir.join("tb/metrics.jsonl"))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|v| v["counters"]["update"].as_u64())
        .collect()
}

/// Waits until the run has logged `n` updates (it must still be running).
fn wait_for_updates(child: &mut Child, run_dir: &Path, n: usize) {
    while updates(run_dir).len() < n {
        assert!(
            child.try_wait().expect("train's status").is_none(),
            "train ended before the kill"
        );
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
}

/// SIGKILLs the role started with this run's `logs/roles/<role>.toml`.
fn kill_role(run_dir: &Path, role: &str) {
    let pattern = run_dir
        .join(format!("logs/roles/{role}.toml"))
        .display()
        .to_string();
    let killed = Command::new("pkill")
        .args(["-KILL", "-f", &pattern])
        .status()
        .expect("pkill runs");
    assert!(killed.success(), "no {role} process matched {pattern}");
}

/// The iceoryx2 prefix the launcher gave this run's roles.
fn prefix_of(run_dir: &Path) -> String {
    let role = std::fs::read_to_string(run_dir.join("logs/roles/learner.toml"))
        .expect("the learner's role config");
    let value: toml::Value = toml::from_str(&role).expect("the role config parses");
    fn find(v: &toml::Value) -> Option<String> {
        let t = v.as_table()?;
        if let Some(p) = t.get("prefix").and_then(|p| p.as_str()) {
            return Some(p.to_owned());
        }
        t.values().find_map(find)
    }
    find(&value).expect("a transport prefix in the learner's config")
}

fn checkpoint_updates(run_dir: &Path) -> Vec<u64> {
    let mut found: Vec<u64> = std::fs::read_dir(run_dir.join("checkpoints"))
        .map(|entries| {
            entries
                .filter_map(|e| e.ok())
                .filter_map(|e| {
                    let name = e.file_name().to_string_lossy().into_owned();
                    name.strip_prefix("checkpoint-")?
                        .strip_suffix(".safetensors")?
                        .parse()
                        .ok()
                })
                .collect()
        })
        .unwrap_or_default();
    found.sort_unstable();
    found
}

fn episode_logs(run_dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    std::fs::read_dir(run_dir.join("episodes"))
        .expect("the run's episodes directory")
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .map(|p| {
            let bytes = std::fs::read(&p).expect("an episode log reads");
            (p, bytes)
        })
        .collect()
}

fn resume(run_dir: &Path) -> String {
    let out = askact()
        .args(["train", "--resume"])
        .arg(run_dir)
        .arg("--no-eval")
        .output()
        .expect("askact runs");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "resume failed: {stderr}");
    stderr
}

/// The metrics log after the resume holds updates 1..=12 once each, in order; what the
/// dead run logged after its last checkpoint is in the rewound file.
fn assert_each_update_once(run_dir: &Path, logged_before: &[u64], checkpoint: u64) {
    assert_eq!(updates(run_dir), (1..=12).collect::<Vec<u64>>());
    let rewound = std::fs::read_to_string(run_dir.join("tb/metrics.rewound.jsonl"))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|v| v["counters"]["update"].as_u64())
        .collect::<Vec<u64>>();
    let after: Vec<u64> = logged_before
        .iter()
        .copied()
        .filter(|&u| u > checkpoint)
        .collect();
    assert_eq!(rewound, after, "checkpoint {checkpoint}");
}

/// SIGKILLs `role` and waits for the launcher: it must fail naming the role and leave no
/// shared memory of the run behind.
fn kill_and_expect_stop(child: Child, run_dir: &Path, role: &str) {
    let prefix = prefix_of(run_dir);
    kill_role(run_dir, role);
    let out = child.wait_with_output().expect("train's output");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(stderr.contains(&format!("{role} stopped")), "{stderr}");
    let left = shm_schema::list_run_resources(&prefix);
    assert!(left.is_empty(), "shared memory left: {left:?}");
}

/// Every episode log from before the resume is still there, byte for byte.
fn assert_logs_kept(before: &BTreeMap<PathBuf, Vec<u8>>, after: &BTreeMap<PathBuf, Vec<u8>>) {
    for (path, bytes) in before {
        assert_eq!(
            after.get(path),
            Some(bytes),
            "{} changed on resume",
            path.display()
        );
    }
}

/// The episode seed each log's `askact replay` timeline names.
fn episode_seeds<'a>(paths: impl Iterator<Item = &'a PathBuf>) -> BTreeSet<u64> {
    paths
        .map(|path| {
            let info = askact()
                .arg("replay")
                .arg(path)
                .output()
                .expect("askact runs");
            let text = String::from_utf8_lossy(&info.stdout).into_owned();
            text.split_once("), seed ")
                .and_then(|(_, rest)| rest.split(',').next()?.trim().parse().ok())
                .unwrap_or_else(|| panic!("no seed in {}: {text}", path.display()))
        })
        .collect()
}

#[test]
fn a_killed_learner_stops_the_run_and_resume_runs_each_update_once() {
    let tmp = tempfile::tempdir().unwrap();
    let run_dir = tmp.path().join("run");
    let mut child = start(&run_dir, 4);
    wait_for_updates(&mut child, &run_dir, 5);
    kill_and_expect_stop(child, &run_dir, "learner");

    let logged = updates(&run_dir);
    let checkpoint = *checkpoint_updates(&run_dir).last().expect("a checkpoint");
    assert!(
        checkpoint >= 4,
        "checkpoint {checkpoint}, logged {logged:?}"
    );
    let logs_before = episode_logs(&run_dir);
    resume(&run_dir);
    assert_each_update_once(&run_dir, &logged, checkpoint);
    let logs_after = episode_logs(&run_dir);
    assert_logs_kept(&logs_before, &logs_after);
    assert!(
        logs_after.len() > logs_before.len(),
        "the resumed run logged no episode"
    );
    // The resumed actors draw new episode seeds, not their first ones again.
    let before = episode_seeds(logs_before.keys());
    let after = episode_seeds(logs_after.keys().filter(|p| !logs_before.contains_key(*p)));
    let again: Vec<&u64> = before.intersection(&after).collect();
    assert!(again.is_empty(), "replayed after the resume: {again:?}");
}

#[test]
fn a_killed_broker_stops_the_run_with_a_checkpoint_and_its_logs_read_back() {
    let tmp = tempfile::tempdir().unwrap();
    let run_dir = tmp.path().join("run");
    // No periodic checkpoint before the end: the one there must be the stop's own.
    let mut child = start(&run_dir, 100);
    wait_for_updates(&mut child, &run_dir, 3);
    kill_and_expect_stop(child, &run_dir, "broker");

    // The learner was stopped with SIGINT, so it checkpointed its last update.
    let logged = updates(&run_dir);
    let last = *logged.last().unwrap();
    assert_eq!(
        checkpoint_updates(&run_dir).last(),
        Some(&last),
        "{logged:?}"
    );

    // Every episode log opens; each one that the broker closed verifies step by step,
    // and one it was writing when killed reads up to its last whole chunk.
    let logs_before = episode_logs(&run_dir);
    assert!(!logs_before.is_empty());
    let mut verified = 0;
    for path in logs_before.keys() {
        let info = askact()
            .arg("replay")
            .arg("--info")
            .arg(path)
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&info.stdout).into_owned()
            + &String::from_utf8_lossy(&info.stderr);
        assert!(info.status.success(), "{}: {text}", path.display());
        assert!(!text.contains("panicked"), "{text}");
        if text.contains("torn") {
            continue;
        }
        let verify = askact()
            .arg("replay")
            .arg("--verify")
            .arg(path)
            .output()
            .unwrap();
        assert!(
            verify.status.success(),
            "{}: {}",
            path.display(),
            String::from_utf8_lossy(&verify.stderr)
        );
        verified += 1;
    }
    assert!(verified > 0, "no closed episode log to verify");

    resume(&run_dir);
    assert_each_update_once(&run_dir, &logged, last);
    let logs_after = episode_logs(&run_dir);
    assert_logs_kept(&logs_before, &logs_after);
}

/// Sends `signal` to every process of the run (the launcher and its roles).
fn signal_run(run_dir: &Path, signal: &str) {
    let sent = Command::new("pkill")
        .args([signal, "-f", &run_dir.display().to_string()])
        .status()
        .expect("pkill runs");
    assert!(
        sent.success(),
        "no process of {} matched",
        run_dir.display()
    );
}

#[test]
fn a_run_paused_and_resumed_finishes_every_update() {
    // SIGSTOP then SIGCONT (a Ctrl-Z and `fg`, a debugger, a suspended container)
    // interrupts every role's wait; before the fix the broker and actors took that for a
    // termination request and the run ended early.
    let tmp = tempfile::tempdir().unwrap();
    let run_dir = tmp.path().join("run");
    let mut child = start(&run_dir, 100);
    wait_for_updates(&mut child, &run_dir, 3);
    signal_run(&run_dir, "-STOP");
    std::thread::sleep(std::time::Duration::from_secs(2));
    signal_run(&run_dir, "-CONT");
    let out = child.wait_with_output().expect("train's output");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert_eq!(
        updates(&run_dir),
        (1..=12).collect::<Vec<u64>>(),
        "{stderr}"
    );
    assert!(!stderr.contains("stopped ("), "{stderr}");
}
