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
