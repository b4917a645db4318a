//! `askact train` end to end: broker, learner and two actors as real processes over
//! real shared memory, writing every part of the run directory; then `--resume`.

use std::path::Path;
use std::process::Command;

mod common;
use common::askact;

fn files_in(dir: &Path, prefix: &str, suffix: &str) -> Vec<String> {
    std::fs::read_dir(dir)
        .map(|entries| {
            entries
                .filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with(prefix) && n.ends_with(suffix))
                .collect()
        })
        .unwrap_or_default()
}

fn train(run_dir: &Path, extra: &[&str]) -> std::process::Output {
    let mut cmd = askact();
    cmd.arg("train")
        .args(["--set", &format!("run.dir={}", run_dir.display())])
        .args(["--set", "train.total_steps=128"])
        .args(["--set", "train.eval_episodes=2"])
        .args(["--set", "learner.checkpoint_every=1"])
        .args(["--set", "learner.source.eval_every=0"])
        .args(extra);
    cmd.output().expect("askact runs")
}

#[test]
fn train_writes_the_run_directory_and_resumes() {
    let tmp = tempfile::tempdir().unwrap();
    let run_dir = tmp.path().join("run");
    let out = train(&run_dir, &[]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "train failed:\n{stderr}\n{stdout}");

    let config = std::fs::read_to_string(run_dir.join("config.toml")).unwrap();
    assert!(config.contains("total_steps = 128"), "{config}");
    assert_eq!(
        files_in(&run_dir.join("checkpoints"), "checkpoint-", ".safetensors").len(),
        1
    );
    assert!(!files_in(&run_dir.join("tb"), "events.out.tfevents.", "").is_empty());
    let metrics = std::fs::read_to_string(run_dir.join("tb/metrics.jsonl")).unwrap();
    // One update of the default shape: 2 actors x 8 envs x 8 steps, cloning the
    // expert labels the actors sent.
    assert!(metrics.contains("\"global_step\":128"), "{metrics}");
    assert!(metrics.contains("\"phase\":\"clone\""), "{metrics}");
    let learner_log = std::fs::read_to_string(run_dir.join("logs/learner.log")).unwrap();
    assert!(!learner_log.contains("refused a frame"), "{learner_log}");
    assert!(!files_in(&run_dir.join("episodes"), "", ".mcap").is_empty());
    for log in ["broker.log", "learner.log", "actor-0.log", "actor-1.log"] {
        assert!(run_dir.join("logs").join(log).is_file(), "{log} missing");
    }
    // The episode logs read back: `replay --info` lists the frame and step channels.
    let mcap = files_in(&run_dir.join("episodes"), "", ".mcap").remove(0);
    let info = askact()
        .args(["replay", "--info"])
        .arg(run_dir.join("episodes").join(mcap))
        .output()
        .unwrap();
    let info_text = String::from_utf8_lossy(&info.stdout);
    assert!(
        info.status.success(),
        "{}",
        String::from_utf8_lossy(&info.stderr)
    );
    assert!(
        info_text.contains("foxglove.RawImage") && info_text.contains("/episode/step"),
        "{info_text}"
    );
    let bad = tmp.path().join("bad.mcap");
    std::fs::write(&bad, b"not an mcap file").unwrap();
    let out_bad = askact().arg("replay").arg(&bad).output().unwrap();
    assert!(!out_bad.status.success());
    assert!(String::from_utf8_lossy(&out_bad.stderr).contains("not an MCAP file"));
    // The final table is the paper's layout, for the checkpoint, also kept as JSON.
    assert!(
        stdout.contains("Unseen Scenes") || stdout.contains("Unseen scenes"),
        "{stdout}"
    );
    let json = std::fs::read_to_string(run_dir.join("eval/final.json")).unwrap();
    let report: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(report["episodes_per_split"], 2, "{json}");

    // Resume continues the step counter from the checkpoint.
    let out = train(
        &run_dir,
        &[
            "--resume",
            run_dir.to_str().unwrap(),
            "--no-eval",
            "--set",
            "train.total_steps=256",
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let metrics = std::fs::read_to_string(run_dir.join("tb/metrics.jsonl")).unwrap();
    let last = metrics.lines().last().unwrap();
    assert!(last.contains("\"update\":2,\"global_step\":256"), "{last}");
    assert_eq!(
        files_in(&run_dir.join("checkpoints"), "checkpoint-", ".safetensors").len(),
        2
    );
}

#[test]
fn a_bad_config_key_is_named_with_the_valid_ones() {
    let tmp = tempfile::tempdir().unwrap();
    let out = askact()
        .arg("train")
        .args(["--set", &format!("run.dir={}", tmp.path().display())])
        .args(["--set", "train.total_stepz=5"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("total_stepz") && err.contains("total_steps"),
        "{err}"
    );
}

#[test]
fn resume_with_a_different_config_says_what_differs() {
    let tmp = tempfile::tempdir().unwrap();
    let run_dir = tmp.path().join("run");
    std::fs::create_dir_all(&run_dir).unwrap();
    std::fs::write(run_dir.join("config.toml"), "[train]\nactors = 2\n").unwrap();
    let other = tmp.path().join("other.toml");
    std::fs::write(&other, "[train]\nactors = 3\n").unwrap();
    let out = askact()
        .args([
            "train",
            "--resume",
            run_dir.to_str().unwrap(),
            "--config",
            other.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("train.actors: 2 -> 3"), "{err}");
}

#[test]
fn resume_without_a_checkpoint_says_there_is_nothing_to_resume() {
    let tmp = tempfile::tempdir().unwrap();
    let run_dir = tmp.path().join("run");
    std::fs::create_dir_all(run_dir.join("checkpoints")).unwrap();
    std::fs::write(run_dir.join("config.toml"), "[train]\nactors = 2\n").unwrap();
    let out = askact()
        .args(["train", "--resume", run_dir.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("nothing to resume"), "{err}");
    assert!(!run_dir.join("logs").exists(), "nothing was started: {err}");
}

#[test]
fn a_killed_actor_is_restarted_and_the_run_completes() {
    let tmp = tempfile::tempdir().unwrap();
    let run_dir = tmp.path().join("run");
    let mut child = askact()
        .arg("train")
        .args(["--set", &format!("run.dir={}", run_dir.display())])
        .args(["--set", "train.total_steps=1536"])
        .args(["--set", "train.restart_backoff_ms=100"])
        .args(["--set", "learner.source.eval_every=0"])
        .arg("--no-eval")
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Wait for the first update, then SIGKILL actor 0 (found by its unique config path).
    let metrics = run_dir.join("tb/metrics.jsonl");
    while std::fs::read_to_string(&metrics).map_or(true, |m| m.is_empty()) {
        assert!(
            child.try_wait().unwrap().is_none(),
            "train ended before the kill"
        );
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    let pattern = format!(
        "{}.*--actor-id 0",
        run_dir.join("logs/roles/actor.toml").display()
    );
    let killed = Command::new("pkill")
        .args(["-KILL", "-f", &pattern])
        .status()
        .unwrap();
    assert!(killed.success(), "no actor-0 process matched {pattern}");
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("actor-0 crashed"), "{stderr}");
    assert!(stderr.contains("actor restarts: 1"), "{stderr}");
    let last = std::fs::read_to_string(&metrics).unwrap();
    // 1536 steps / (16 envs x rollout 8) = 12 updates, the kill notwithstanding.
    assert!(
        last.lines()
            .last()
            .unwrap()
            .contains("\"counters\":{\"update\":12,"),
        "{last}"
    );
    // The run's own counters: the gather saw actor 0 die and a third actor join (the
    // restart), and actor 0's envs gave the batches frames after its death was seen; no
    // frame came twice.
    let updates: Vec<serde_json::Value> = last
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v.get("counters").is_some())
        .collect();
    let env = |v: &serde_json::Value, key: &str| v["env"][key].as_f64().unwrap_or(0.0);
    let end = &updates[updates.len() - 1];
    assert!(env(end, "actors_died") >= 1.0, "{end}");
    assert!(env(end, "actors_joined") >= 3.0, "{end}");
    let at_death = updates
        .iter()
        .find(|v| env(v, "actors_died") >= 1.0)
        .unwrap();
    assert!(
        env(end, "actor0_frames") > env(at_death, "actor0_frames"),
        "actor 0 gave no frames after its death: {at_death} then {end}"
    );
    assert_eq!(env(end, "frames_dropped_duplicate"), 0.0, "{end}");
}

/// Frames the learner cannot train on (no expert label while cloning, a label the frame's
/// valid actions leave out, or an action index outside the action space) are refused and counted; an actor that sends nothing else
/// stops the run with an error naming it, instead of stalling the lock-step batch.
#[test]
fn frames_without_labels_or_with_bad_action_indices_are_refused_by_name() {
    for (fault, reason) in [
        ("no_expert_label", "no expert label"),
        (
            "action_index_out_of_range",
            "an action index outside the action space",
        ),
        (
            "expert_not_valid",
            "an expert label outside the frame's valid actions",
        ),
    ] {
        let tmp = tempfile::tempdir().unwrap();
        let run_dir = tmp.path().join("run");
        let out = train(
            &run_dir,
            &["--no-eval", "--set", &format!("actor.test_fault={fault}")],
        );
        assert!(!out.status.success(), "{fault}: the run went on");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains("learner"), "{stderr}");
        let log = std::fs::read_to_string(run_dir.join("logs/learner.log")).unwrap();
        assert!(log.contains("refused a frame"), "{fault}: {log}");
        assert!(log.contains("frames in a row refused"), "{fault}: {log}");
        assert!(log.contains(reason), "{fault}: {log}");
        // Nothing was trained on: no update was recorded.
        let metrics = std::fs::read_to_string(run_dir.join("tb/metrics.jsonl")).unwrap_or_default();
        assert!(!metrics.contains("\"phase\""), "{fault}: {metrics}");
    }
}

/// Collection overlapped with the update on the real pipeline: every phase runs, each
/// update after the first trains on a rollout its weights' predecessor collected
/// (policy lag 1), and the run ends at the configured update count.
#[test]
fn overlapped_collection_runs_every_phase_one_update_stale() {
    let tmp = tempfile::tempdir().unwrap();
    let run_dir = tmp.path().join("run");
    let out = train(
        &run_dir,
        &[
            "--no-eval",
            "--set",
            "train.total_steps=640",
            "--set",
            "learner.trainer.warm_start_updates=2",
            "--set",
            "learner.trainer.value_warmup_updates=1",
            "--set",
            "learner.trainer.overlap_collection=true",
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let metrics = std::fs::read_to_string(run_dir.join("tb/metrics.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> = metrics
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let phases: Vec<&str> = lines.iter().map(|l| l["phase"].as_str().unwrap()).collect();
    assert_eq!(
        phases,
        ["clone", "clone", "critic", "ppo", "ppo"],
        "{metrics}"
    );
    let lags: Vec<u64> = lines
        .iter()
        .map(|l| l["overlap"]["policy_lag"].as_u64().unwrap())
        .collect();
    assert_eq!(lags, [0, 1, 1, 1, 1], "{metrics}");
    assert_eq!(lines[4]["counters"]["update"], 5, "{metrics}");
}
