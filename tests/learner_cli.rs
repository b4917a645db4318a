//! `askact learner` as a user drives it: `--set` overrides reach the run, the run
//! directory keeps the resolved config, and a bad override is refused by name.

// A failed unwrap in a test is a failed test.
#![allow(clippy::unwrap_used)]

mod common;
use common::run as askact;

#[test]
fn set_overrides_reach_the_run_and_its_resolved_config() {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("run");
    let out = askact(&[
        "learner",
        "--toy",
        "2",
        "--updates",
        "1",
        "--cpu",
        "--run-dir",
        run_dir.to_str().unwrap(),
        "--set",
        "trainer.ppo.rollout_len=3",
        "--set",
        "threads=1",
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "learner failed: {stderr}");
    let summary: serde_json::Value =
        serde_json::from_slice(&out.stdout).expect("a JSON summary on stdout");
    // 1 update x 3 steps x 2 envs: the override, not the default rollout of 24.
    assert_eq!(summary["env_steps"], 6, "{summary}");
    let resolved: toml::Table = std::fs::read_to_string(run_dir.join("learner.toml"))
        .unwrap()
        .parse()
        .unwrap();
    assert_eq!(
        resolved["trainer"]["ppo"]["rollout_len"].as_integer(),
        Some(3)
    );
    assert_eq!(resolved["threads"].as_integer(), Some(1));
    assert_eq!(resolved["total_updates"].as_integer(), Some(1));
}

#[test]
fn an_unknown_override_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let out = askact(&[
        "learner",
        "--toy",
        "2",
        "--run-dir",
        dir.path().to_str().unwrap(),
        "--set",
        "trainer.ppo.clip_coeff=0.1",
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(stderr.contains("clip_coeff"), "{stderr}");
    assert!(!dir.path().join("learner.toml").exists());
}

#[test]
fn a_kill_during_a_checkpoint_write_leaves_the_last_whole_checkpoint_to_resume() {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("run");
    let ckpts = run_dir.join("checkpoints");
    let run_dir_s = run_dir.to_str().unwrap();
    // Every update writes a checkpoint, each spread over 4 s, so a kill as soon as the
    // second write has begun lands inside it.
    let mut child = common::askact()
        .args(["learner", "--toy", "2", "--updates", "1000", "--cpu"])
        .args(["--run-dir", run_dir_s])
        .args(["--set", "checkpoint_every=1", "--set", "keep_checkpoints=0"])
        .args(["--set", "checkpoint_write_ms=4000", "--set", "threads=1"])
        .args(["--set", "trainer.ppo.rollout_len=2"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let first = ckpts.join("checkpoint-000001.safetensors");
    let second_tmp = ckpts.join("checkpoint-000002.safetensors.tmp");
    while !(first.exists() && second_tmp.exists()) {
        assert!(
            child.try_wait().unwrap().is_none(),
            "the learner ended early"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let whole = std::fs::metadata(&first).unwrap();
    let partial = std::fs::metadata(&second_tmp)
        .map(|m| m.len())
        .expect("the kill missed the write: its temporary file is gone");
    assert!(
        partial < whole.len(),
        "the kill missed the write: {partial} of {} bytes",
        whole.len()
    );
    assert!(!ckpts.join("checkpoint-000002.safetensors").exists());

    // Resuming the directory takes checkpoint 1 and clears the partial write.
    let out = askact(&[
        "learner",
        "--toy",
        "2",
        "--updates",
        "3",
        "--cpu",
        "--run-dir",
        run_dir_s,
        "--resume",
        run_dir_s,
        "--set",
        "checkpoint_every=1",
        "--set",
        "threads=1",
        "--set",
        "trainer.ppo.rollout_len=2",
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "resume failed: {stderr}");
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(summary["updates"], 3, "{summary}");
    // Resumed, not restarted: checkpoint 1 was not written again.
    let after = std::fs::metadata(&first).unwrap();
    assert_eq!(
        after.modified().unwrap(),
        whole.modified().unwrap(),
        "{stderr}"
    );
    assert!(!second_tmp.exists(), "the partial write was left behind");
    assert!(ckpts.join("checkpoint-000003.safetensors").exists());
}

/// A full disk during a checkpoint write (the temporary file is pointed at `/dev/full`,
/// whose writes fail with ENOSPC): the run stops with an error naming the file and the
/// reason, the partial file is removed, the earlier checkpoints stay whole and resume.
#[test]
fn a_full_disk_during_a_checkpoint_write_stops_with_a_clear_error_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("run");
    let ckpts = run_dir.join("checkpoints");
    let run_dir_s = run_dir.to_str().unwrap();
    let common = [
        "--set",
        "checkpoint_every=1",
        "--set",
        "threads=1",
        "--set",
        "trainer.ppo.rollout_len=2",
    ];
    // Each write takes 2 s, so the link is in place long before update 3's write begins.
    let mut child = common::askact()
        .args(["learner", "--toy", "2", "--updates", "6", "--cpu"])
        .args(["--run-dir", run_dir_s])
        .args(common)
        .args([
            "--set",
            "checkpoint_write_ms=2000",
            "--set",
            "keep_checkpoints=0",
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let first = ckpts.join("checkpoint-000001.safetensors");
    while !first.exists() {
        assert!(
            child.try_wait().unwrap().is_none(),
            "the learner ended early"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let third_tmp = ckpts.join("checkpoint-000003.safetensors.tmp");
    std::os::unix::fs::symlink("/dev/full", &third_tmp).unwrap();
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(stderr.contains("checkpoint-000003.safetensors"), "{stderr}");
    assert!(stderr.contains("No space left on device"), "{stderr}");
    assert!(
        std::fs::symlink_metadata(&third_tmp).is_err(),
        "the partial write was left behind"
    );
    assert!(!ckpts.join("checkpoint-000003.safetensors").exists());

    let mut args = vec!["learner", "--toy", "2", "--updates", "4", "--cpu"];
    args.extend(["--run-dir", run_dir_s, "--resume", run_dir_s]);
    args.extend(common);
    let out = askact(&args);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "resume failed: {stderr}");
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(summary["updates"], 4, "{summary}");
    assert!(ckpts.join("checkpoint-000003.safetensors").exists());
}

#[test]
fn a_full_disk_for_the_metrics_stops_with_a_clear_error_and_resumes_once_space_returns() {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("run");
    // Two pages: the TensorBoard file and metrics.jsonl fill up within a few updates,
    // while the checkpoints (outside tb/) still fit.
    let Some(disk) = common::SmallDisk::mount(&run_dir.join("tb"), 8 << 10) else {
        return;
    };
    let run_dir_s = run_dir.to_str().unwrap();
    let mut args = vec!["learner", "--toy", "2", "--updates", "12", "--cpu"];
    args.extend(["--run-dir", run_dir_s]);
    args.extend(["--set", "checkpoint_every=1", "--set", "keep_checkpoints=2"]);
    args.extend(["--set", "threads=1", "--set", "trainer.ppo.rollout_len=2"]);
    let out = askact(&args);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(stderr.contains("No space left on device"), "{stderr}");
    assert!(
        stderr.contains("metrics.jsonl") || stderr.contains("events.out.tfevents"),
        "{stderr}"
    );
    let updates_in = |text: &str| -> Vec<u64> {
        text.lines()
            .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
            .filter_map(|v| v["counters"]["update"].as_u64())
            .collect()
    };
    let jsonl = run_dir.join("tb/metrics.jsonl");
    let before = updates_in(&std::fs::read_to_string(&jsonl).unwrap());
    assert!(!before.is_empty() && before.len() < 12, "{before:?}");

    disk.grow(1 << 20);
    let resume: Vec<&str> = args
        .iter()
        .copied()
        .chain(["--resume", run_dir_s])
        .collect();
    let out = askact(&resume);
    assert!(
        out.status.success(),
        "resume failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let after = updates_in(&std::fs::read_to_string(&jsonl).unwrap());
    assert_eq!(after, (1..=12).collect::<Vec<u64>>());
}
