//! `askact bench`: the umbrella command's report files (Markdown, JSON, SVG) on tiny
//! settings. Only the harness is checked: numbers must exist and be finite, never fast.

// Test helpers outside #[test] fns: a failed unwrap is the test failing.
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::process::Command;

fn bench(args: &[&str], out: &Path) -> std::process::Output {
    let xdg = out.join("xdg");
    std::fs::create_dir_all(&xdg).unwrap();
    Command::new(env!("CARGO_BIN_EXE_askact"))
        .arg("bench")
        .args(args)
        .arg("--out")
        .arg(out)
        .env("XDG_RUNTIME_DIR", &xdg)
        .output()
        .expect("spawn askact")
}

fn ok(out: &std::process::Output) -> String {
    assert!(
        out.status.success(),
        "askact bench failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn read_json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path:?}: {e}"));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{path:?}: {e}"))
}

/// Every row has a finite value; every row with a baseline has a finite ratio or none
/// (a zero baseline), and a row with a goal says whether it passed.
fn check_rows(report: &serde_json::Value) -> usize {
    let mut rows = 0;
    for section in report["sections"].as_array().unwrap() {
        assert!(
            section["notes"]
                .as_array()
                .unwrap()
                .iter()
                .all(|n| !n.as_str().unwrap().starts_with("failed")),
            "{section}"
        );
        for row in section["rows"].as_array().unwrap() {
            rows += 1;
            assert!(row["value"].as_f64().unwrap().is_finite(), "{row}");
            if let Some(r) = row["ratio"].as_f64() {
                assert!(r.is_finite(), "{row}");
            }
            if !row["baseline"].is_null() {
                assert!(row["baseline_value"].as_f64().is_some(), "{row}");
            }
            if !row["goal"].is_null() {
                assert!(row["pass"].is_boolean(), "{row}");
            }
        }
    }
    rows
}

#[test]
fn env_bench_writes_markdown_and_json() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("copy.json");
    let out = bench(
        &["env", "--quick", "--json", json.to_str().unwrap()],
        dir.path(),
    );
    let stdout = ok(&out);
    let md = std::fs::read_to_string(dir.path().join("bench-env.md")).unwrap();
    assert_eq!(stdout, md, "the printed report is the written one");
    assert!(md.contains("| logic steps/s |"), "{md}");
    let report = read_json(&json);
    assert_eq!(report, read_json(&dir.path().join("bench-env.json")));
    assert_eq!(report["targets"], serde_json::json!(["env"]));
    assert!(check_rows(&report) >= 2);
    let row = &report["sections"][0]["rows"][0];
    assert!(row["ratio"].as_f64().unwrap() > 0.0, "{row}");
    assert!(report["sections"][0]["raw"]["steps"].as_u64().unwrap() > 0);
    assert!(
        !dir.path().join("transport-actors.svg").exists(),
        "no plot without transport"
    );
}

#[test]
fn transport_bench_plots_throughput_against_actors() {
    let dir = tempfile::tempdir().unwrap();
    let out = bench(
        &[
            "transport",
            "--quick",
            "--actors",
            "1,2",
            "--python",
            "python3-that-does-not-exist",
        ],
        dir.path(),
    );
    ok(&out);
    let report = read_json(&dir.path().join("bench-transport.json"));
    assert!(check_rows(&report) >= 6);
    let sweep = report["transport_sweep"].as_array().unwrap();
    // iceoryx2 and socket; the pickle baseline is skipped with a note.
    assert_eq!(sweep.len(), 2, "{sweep:?}");
    for series in sweep {
        let actors: Vec<u64> = series["points"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| p[0].as_u64().unwrap())
            .collect();
        assert_eq!(actors, [1, 2], "{series}");
    }
    let notes = report["sections"][0]["notes"].to_string();
    assert!(notes.contains("pickle baseline skipped"), "{notes}");
    let svg = std::fs::read_to_string(dir.path().join("transport-actors.svg")).unwrap();
    assert!(svg.starts_with("<svg"), "{svg}");
    assert!(svg.trim_end().ends_with("</svg>"));
    assert_eq!(svg.matches("<polyline").count(), 2);
    assert!(!svg.contains("NaN") && !svg.contains("inf"));
    let md = std::fs::read_to_string(dir.path().join("bench-transport.md")).unwrap();
    assert!(md.contains("(transport-actors.svg)"), "{md}");
    let lost: Vec<f64> = report["sections"][0]["rows"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r["figure"].as_str().unwrap().starts_with("frames lost"))
        .map(|r| r["value"].as_f64().unwrap())
        .collect();
    assert_eq!(lost, [0.0, 0.0]);
    // The report says what each figure measures.
    for figure in ["frames/s:", "transport CPU per frame:", "p50/p99 latency:"] {
        assert!(notes.contains(figure), "{figure} {notes}");
    }
    // Every frame sent reached the learner intact, and every byte of it was read.
    for run in report["sections"][0]["raw"].as_array().unwrap() {
        for size in run["sizes"].as_array().unwrap() {
            let frame_bytes = size["frame_bytes"].as_u64().unwrap();
            for path in ["iceoryx2", "socket"] {
                let p = &size[path];
                assert_eq!(p["lost"], 0, "{path}: {p}");
                assert_eq!(p["corrupt"], 0, "{path}: {p}");
                let sent = p["frames_sent"].as_u64().unwrap();
                assert!(sent > 0, "{path}: {p}");
                assert_eq!(p["frames_checked"].as_u64().unwrap(), sent, "{path}: {p}");
                assert_eq!(
                    p["bytes_checked"].as_u64().unwrap(),
                    sent * frame_bytes,
                    "{path}: {p}"
                );
            }
        }
    }
}

#[test]
fn e2e_bench_names_the_bounding_stage() {
    let dir = tempfile::tempdir().unwrap();
    // Three iterations of 4 steps: the default world's 12-step limit ends every episode
    // by the last, so the timed ones hold finished episodes.
    let out = bench(
        &["e2e", "--quick", "--e2e-updates", "3", "--e2e-rounds", "2"],
        dir.path(),
    );
    ok(&out);
    let report = read_json(&dir.path().join("bench-e2e.json"));
    assert!(check_rows(&report) >= 3);
    let raw = &report["sections"][0]["raw"];
    let bound = raw["bound_by"].as_str().unwrap();
    assert!(bound == "learner" || bound == "env", "{raw}");
    for stage in ["pipeline", "learner_alone", "env_alone"] {
        assert!(raw[stage]["sps"].as_f64().unwrap() > 0.0, "{raw}");
        assert!(raw[stage]["env_steps"].as_u64().unwrap() > 0, "{raw}");
    }
    let ratio = raw["ratio_vs_bound"].as_f64().unwrap();
    assert!(ratio.is_finite() && ratio > 0.0, "{raw}");
    // The learner stages run at the pipeline's threads (configs/default.toml: one).
    assert_eq!(raw["learner_threads"].as_i64(), Some(1), "{raw}");
    // Two rounds, each pipeline between two replays; the headline is the lower middle.
    let rounds = raw["rounds"].as_array().unwrap();
    assert_eq!(rounds.len(), 2, "{raw}");
    let round_ratio = |i: usize| rounds[i]["ratio_vs_bound"].as_f64().unwrap();
    assert_eq!(ratio, round_ratio(0).min(round_ratio(1)), "{raw}");
    let median = raw["median_round"].as_u64().unwrap() as usize;
    assert_eq!(
        rounds[median]["pipeline_sps"], raw["pipeline"]["sps"],
        "{raw}"
    );
    assert_eq!(
        rounds[1]["learner_before_sps"], rounds[0]["learner_after_sps"],
        "{raw}"
    );
    assert!(raw["ratio_min"].as_f64().unwrap() <= ratio, "{raw}");
    assert!(raw["ratio_max"].as_f64().unwrap() >= ratio, "{raw}");
    // Every learner stage says where its time went.
    for stage in [
        "pipeline",
        "learner_alone",
        "learner_on_envs",
        "learner_alone_actors_up",
    ] {
        let p = &raw[stage]["phases"];
        assert!(p["iteration_s"].as_f64().unwrap() > 0.0, "{raw}");
        assert!(p["update_s"].as_f64().unwrap() > 0.0, "{raw}");
        assert!(p["mean_context_tokens"].as_f64().unwrap() > 0.0, "{raw}");
    }
    let tokens = |stage: &str| raw[stage]["phases"]["update_tokens"].as_f64().unwrap();
    // The learner alone replayed what the learner on the envs saw: the same steps, and
    // the same episode boundaries in the same iterations.
    let updates = 3;
    let envs = raw["total_envs"].as_u64().unwrap();
    let rollout = raw["rollout_len"].as_u64().unwrap();
    assert_eq!(
        raw["recorded_steps"].as_u64().unwrap(),
        updates * rollout,
        "{raw}"
    );
    // Two replays bracket the pipeline; the learner alone pools them.
    for stage in ["learner_alone_before", "learner_alone_after"] {
        assert_eq!(
            raw[stage]["env_steps"].as_u64().unwrap(),
            (updates - 1) * rollout * envs,
            "{raw}"
        );
        assert_eq!(tokens(stage), tokens("pipeline"), "{raw}");
    }
    assert_eq!(
        raw["learner_alone"]["env_steps"].as_u64().unwrap(),
        2 * (updates - 1) * rollout * envs,
        "{raw}"
    );
    let episodes = |stage: &str| raw[stage]["phases"]["mean_episode_len"].as_f64().unwrap();
    assert!(episodes("learner_on_envs") > 0.0, "{raw}");
    assert_eq!(
        episodes("learner_alone"),
        episodes("learner_on_envs"),
        "{raw}"
    );
    // And that was the pipeline's own work: the same seeds give the same episodes and
    // actions, so the updates fed the same tokens.
    assert_eq!(tokens("learner_alone"), tokens("pipeline"), "{raw}");
    assert_eq!(
        tokens("learner_alone_actors_up"),
        tokens("pipeline"),
        "{raw}"
    );
    assert!(raw["env_alone"]["phases"].is_null(), "{raw}");
    let row = &report["sections"][0]["rows"][0];
    assert_eq!(row["ratio"].as_f64().unwrap(), ratio);
}

#[test]
fn bad_targets_and_settings_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let out = bench(&["nonsense"], dir.path());
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("transport") && err.contains("e2e"), "{err}");
    let out = bench(&["e2e", "--e2e-updates", "1"], dir.path());
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("at least 2 PPO iterations"), "{err}");
    let out = bench(&["e2e", "--e2e-rounds", "0"], dir.path());
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("at least 1 round"), "{err}");
    let out = bench(&["transport", "--actors", "0"], dir.path());
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("at least 1"), "{err}");
    let out = bench(&["chaos", "--chaos-actors", "0"], dir.path());
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--chaos-actors") && err.contains("1..=64"),
        "{err}"
    );
    let out = bench(&["chaos", "--chaos-minutes", "0"], dir.path());
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--chaos-minutes must be above 0"), "{err}");
}
