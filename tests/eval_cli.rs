//! `askact eval` end to end: the real binary against the built-in policies and against
//! small fake OpenAI-compatible policy servers.

// Helpers outside #[test] fns count as non-test code for clippy; a failed unwrap here is a
// failed test.
#![allow(clippy::unwrap_used)]

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use serde_json::{json, Value};

mod common;
use common::{run as askact, stderr, stdout};

/// The Table 1 row of `policy`: the numbers after "Full obs", in order.
fn table1_numbers(out: &str, policy: &str) -> Vec<String> {
    let row = out
        .lines()
        .find(|l| l.starts_with(&format!("{policy} ")))
        .unwrap_or_else(|| panic!("no {policy} row in\n{out}"));
    row.split('|')
        .skip(2)
        .flat_map(|cell| cell.split_whitespace().map(str::to_string))
        .collect()
}

fn eval_json(args: &[&str]) -> (String, Value) {
    let dir = tempfile::tempdir().unwrap();
    let json_path = dir.path().join("eval.json");
    let mut all: Vec<&str> = args.to_vec();
    let json_arg = json_path.to_str().unwrap().to_string();
    all.extend(["--json", &json_arg]);
    let out = askact(&all);
    assert!(
        out.status.success(),
        "askact {args:?} failed: {}",
        stderr(&out)
    );
    let report: Value = serde_json::from_str(&std::fs::read_to_string(&json_path).unwrap())
        .expect("valid JSON report");
    (stdout(&out), report)
}

#[test]
fn expert_table_and_json_agree_and_random_is_far_lower() {
    let args = [
        "eval",
        "--split",
        "unseen_scenes",
        "--episodes",
        "100",
        "--seed",
        "5",
    ];
    let (out, report) = eval_json(&args);
    assert_eq!(report["policy"], "expert");
    assert_eq!(report["episodes_per_split"], 100);
    let split = &report["splits"][0];
    assert_eq!(split["split"], "unseen_scenes");
    assert_eq!(split["episodes"], 100);
    assert_eq!(split["per_task"].as_array().unwrap().len(), 7);
    let per_task_total: u64 = split["per_task"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["episodes"].as_u64().unwrap())
        .sum();
    assert_eq!(per_task_total, 100);

    let cells = table1_numbers(&out, "expert");
    // Unseen Scenes SR ARS QR, then dashes for the split not run.
    assert_eq!(cells[3..], ["-", "-", "-"], "{out}");
    let sr_pct: f64 = cells[0].parse().unwrap();
    assert!(sr_pct >= 95.0, "expert SR {sr_pct}\n{out}");
    let f = |k: &str| split[k].as_f64().unwrap();
    assert_eq!(cells[0], format!("{:.1}", f("sr") * 100.0));
    assert_eq!(cells[1], format!("{:.1}", f("ars") * 100.0));
    assert_eq!(cells[2], format!("{:.2}", f("qr")));
    assert!(out.contains("clean_clutter") && out.contains("preference"));

    let (out, report) = eval_json(&[&args[..], &["--policy", "random"]].concat());
    assert_eq!(report["policy"], "random");
    let random_sr = report["splits"][0]["sr"].as_f64().unwrap() * 100.0;
    assert!(
        random_sr < sr_pct - 50.0,
        "random SR {random_sr} vs expert {sr_pct}\n{out}"
    );
}

#[test]
fn all_runs_both_eval_splits() {
    let (out, report) = eval_json(&["eval", "--split", "all", "--episodes", "14"]);
    let splits: Vec<&str> = report["splits"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["split"].as_str().unwrap())
        .collect();
    assert_eq!(splits, ["unseen_scenes", "unseen_tasks"]);
    let cells = table1_numbers(&out, "expert");
    assert_eq!(cells.len(), 6, "{out}");
    assert!(!cells.iter().any(|c| c == "-"));
}

#[test]
fn bad_input_is_named() {
    let out = askact(&["eval", "--split", "kitchen"]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("kitchen"), "{}", stderr(&out));

    let out = askact(&[
        "eval",
        "--split",
        "all",
        "--checkpoint",
        "/nonexistent/ckpt",
    ]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("no checkpoint-*.safetensors"),
        "{}",
        stderr(&out)
    );

    let out = askact(&["eval", "--split", "all", "--policy", "react"]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("--endpoint"), "{}", stderr(&out));

    let out = askact(&["eval", "--split", "all", "--episodes", "0"]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("--episodes"), "{}", stderr(&out));
}

type Handler = Arc<dyn Fn(&Value) -> (u16, String) + Send + Sync>;

/// Serves `/v1/chat/completions` on 127.0.0.1 with `handler` (status, reply text);
/// returns the base URL. The server thread lives until the test process exits.
fn fake_server(handler: Handler) -> String {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::Builder::new()
        .name("fake-llm".into())
        .spawn(move || {
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .unwrap();
            rt.block_on(async move {
                let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
                tx.send(listener.local_addr().unwrap()).unwrap();
                let app = axum::Router::new().route(
                    "/v1/chat/completions",
                    axum::routing::post(move |axum::Json(body): axum::Json<Value>| {
                        let handler = handler.clone();
                        async move {
                            let (status, text) = handler(&body);
                            let reply = json!({
                                "choices": [{"message": {"role": "assistant", "content": text}}]
                            });
                            (
                                axum::http::StatusCode::from_u16(status).unwrap(),
                                axum::Json(reply),
                            )
                        }
                    }),
                );
                axum::serve(listener, app).await.unwrap();
            });
        })
        .unwrap();
    format!("http://{}", rx.recv().unwrap())
}

fn user_text(body: &Value) -> String {
    let content = &body["messages"][1]["content"];
    match content {
        Value::String(s) => s.clone(),
        Value::Array(parts) => parts
            .iter()
            .filter_map(|p| p["text"].as_str())
            .collect::<Vec<_>>()
            .join("\n"),
        _ => String::new(),
    }
}

/// A fake policy that plays the expert: it finds the episode from the prompt's
/// instruction and receptacle list, replays the prompt's step history on a fresh env and
/// answers with the expert's next action, dressed up in a different style each time.
fn expert_handler(specs: Vec<sim::EpisodeSpec>, calls: Arc<AtomicU64>) -> Handler {
    let cfg = sim::SimConfig::default();
    Arc::new(move |body: &Value| {
        let n = calls.fetch_add(1, Ordering::SeqCst);
        let prompt = user_text(body);
        let line = |prefix: &str| {
            prompt
                .lines()
                .find_map(|l| l.strip_prefix(prefix))
                .unwrap_or_default()
                .to_string()
        };
        let instruction = line("Instruction: ");
        let receptacles = line("Receptacles: ");
        let history: Vec<String> = prompt
            .lines()
            .filter_map(|l| l.strip_prefix("Step "))
            .filter_map(|l| {
                let rest = l.split_once(": ")?.1;
                Some(rest.split_once(" -> ")?.0.to_string())
            })
            .collect();
        let env = specs.iter().find_map(|spec| {
            if spec.instruction != instruction {
                return None;
            }
            let mut env = sim::Env::new(spec, &cfg).ok()?;
            let names: Vec<&str> = env
                .world()
                .receptacles
                .iter()
                .map(|r| r.name.as_str())
                .collect();
            if format!("[{}]", names.join(", ")) != receptacles {
                return None;
            }
            for a in &history {
                let a = if a == "(no action)" { "" } else { a.as_str() };
                env.step_with_oracle(a);
            }
            Some(env)
        });
        let Some(env) = env else {
            return (200, "I cannot tell which home this is.".to_string());
        };
        let action = env.expert_action();
        let (name, arg) = action.split_once('(').unwrap();
        let arg = arg.trim_end_matches(')');
        let styled = match n % 5 {
            0 => format!("Thought: the plan says so.\nAction: {action}"),
            1 => format!("Thought: going on.\nACTION: {}({arg})", name.to_uppercase()),
            2 if !arg.is_empty() => format!("**Action:** `{name}(\"{arg}\")`"),
            3 => format!("{{\"thought\": \"next\", \"action\": \"{action}\"}}"),
            _ => format!("I think I should {action} now."),
        };
        (200, styled)
    })
}

#[test]
fn react_follows_a_fake_expert_server_through_varied_replies() {
    let (split, n, seed) = (sim::Split::UnseenScenes, 14, 11);
    let specs = sim::generate_episodes(split, n, seed, &sim::SimConfig::default()).unwrap();
    let calls = Arc::new(AtomicU64::new(0));
    let url = fake_server(expert_handler(specs, calls.clone()));
    for variant in ["few-shot-full", "few-shot-partial", "zero-shot-full"] {
        let (out, report) = eval_json(&[
            "eval",
            "--split",
            "unseen_scenes",
            "--episodes",
            "14",
            "--seed",
            "11",
            "--policy",
            "react",
            "--endpoint",
            &url,
            "--model",
            "fake",
            "--react-variant",
            variant,
        ]);
        assert_eq!(report["policy"], format!("react-{variant}"));
        assert_eq!(report["full_obs"], variant.ends_with("-full"));
        let f = &report["failures"];
        assert_eq!(f["parse_failures"], 0, "{out}");
        assert_eq!(f["http_failures"], 0, "{out}");
        assert!(f["requests"].as_u64().unwrap() >= 14);
        let sr = report["splits"][0]["sr"].as_f64().unwrap();
        assert!(sr >= 0.95, "{variant}: SR {sr}\n{out}");
    }
    assert!(calls.load(Ordering::SeqCst) > 0);
}

#[test]
fn react_counts_parse_and_http_failures() {
    let calls = Arc::new(AtomicU64::new(0));
    let seen = calls.clone();
    let url = fake_server(Arc::new(move |_body: &Value| {
        let n = seen.fetch_add(1, Ordering::SeqCst);
        match n % 4 {
            0 => (200, "Hmm, I am not sure what to do here.".to_string()),
            1 => (503, "overloaded".to_string()),
            2 => (200, "Action: Nav(\"Sofa\")".to_string()),
            _ => (200, "Action: ask(Where is the cup located?)".to_string()),
        }
    }));
    let (out, report) = eval_json(&[
        "eval",
        "--split",
        "unseen_tasks",
        "--episodes",
        "2",
        "--policy",
        "react",
        "--endpoint",
        &url,
        "--react-variant",
        "few-shot-partial",
        "--max-retries",
        "0",
    ]);
    let f = &report["failures"];
    let requests = f["requests"].as_u64().unwrap();
    let parse = f["parse_failures"].as_u64().unwrap();
    let http = f["http_failures"].as_u64().unwrap();
    assert!(requests >= 8, "{out}");
    // Every 4th server call is prose and every 4th a 503 (retries are off).
    assert!(
        parse >= requests / 4 - 1 && parse <= requests / 4 + 1,
        "{f}"
    );
    assert!(http >= requests / 4 - 1 && http <= requests / 4 + 1, "{f}");
    assert_eq!(report["splits"][0]["sr"], 0.0);
    assert!(out.contains("parse failures:"), "{out}");
}

#[test]
fn react_retries_then_succeeds_and_a_400_is_a_clear_error() {
    let calls = Arc::new(AtomicU64::new(0));
    let seen = calls.clone();
    let url = fake_server(Arc::new(move |_body: &Value| {
        let n = seen.fetch_add(1, Ordering::SeqCst);
        if n.is_multiple_of(2) {
            (500, "flaky".to_string())
        } else {
            (200, "Action: stop()".to_string())
        }
    }));
    let (_, report) = eval_json(&[
        "eval",
        "--split",
        "unseen_scenes",
        "--episodes",
        "3",
        "--policy",
        "react",
        "--endpoint",
        &url,
        "--max-retries",
        "1",
    ]);
    let f = &report["failures"];
    assert_eq!(f["http_failures"], 0, "{f}");
    assert_eq!(f["http_retries"], f["requests"], "{f}");

    let url = fake_server(Arc::new(|_body: &Value| (400, "bad model".to_string())));
    let out = askact(&[
        "eval",
        "--split",
        "unseen_scenes",
        "--episodes",
        "1",
        "--policy",
        "react",
        "--endpoint",
        &url,
    ]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("HTTP 400"), "{}", stderr(&out));
}

#[test]
fn dead_endpoint_is_a_clear_error() {
    let port = {
        let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        l.local_addr().unwrap().port()
    };
    let url = format!("http://127.0.0.1:{port}");
    let out = askact(&[
        "eval",
        "--split",
        "unseen_scenes",
        "--episodes",
        "1",
        "--policy",
        "react",
        "--endpoint",
        &url,
        "--max-retries",
        "1",
        "--request-timeout-s",
        "5",
    ]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains("cannot be reached") && err.contains(&port.to_string()),
        "{err}"
    );
}

#[test]
fn som_vision_sends_marked_png_frames() {
    let (split, n, seed) = (sim::Split::UnseenScenes, 3, 2);
    let specs = sim::generate_episodes(split, n, seed, &sim::SimConfig::default()).unwrap();
    let calls = Arc::new(AtomicU64::new(0));
    let expert = expert_handler(specs, calls.clone());
    let pngs = Arc::new(AtomicU64::new(0));
    let marked = Arc::new(AtomicU64::new(0));
    let (p, m) = (pngs.clone(), marked.clone());
    let url = fake_server(Arc::new(move |body: &Value| {
        let parts = body["messages"][1]["content"]
            .as_array()
            .cloned()
            .unwrap_or_default();
        let png = parts.iter().any(|part| {
            part["image_url"]["url"]
                .as_str()
                .is_some_and(|u| u.starts_with("data:image/png;base64,iVBORw0KGgo"))
        });
        p.fetch_add(u64::from(png), Ordering::SeqCst);
        let text = user_text(body);
        let has_mark = text.lines().any(|l| {
            l.trim_start()
                .split_once(": ")
                .is_some_and(|(n, _)| n.parse::<u32>().is_ok())
        });
        m.fetch_add(u64::from(has_mark), Ordering::SeqCst);
        expert(body)
    }));
    let frames = tempfile::tempdir().unwrap();
    let frames_arg = frames.path().join("frames").to_str().unwrap().to_string();
    let (out, report) = eval_json(&[
        "eval",
        "--split",
        "unseen_scenes",
        "--episodes",
        "3",
        "--seed",
        "2",
        "--save-frames",
        &frames_arg,
        "--policy",
        "react",
        "--endpoint",
        &url,
        "--react-variant",
        "som-vision",
        "--frame-size",
        "128x128",
    ]);
    assert_eq!(report["full_obs"], false);
    let requests = report["failures"]["requests"].as_u64().unwrap();
    assert!(requests > 0);
    assert_eq!(
        pngs.load(Ordering::SeqCst),
        requests,
        "every request carries a PNG frame"
    );
    assert!(
        marked.load(Ordering::SeqCst) > 0,
        "no frame had Set-of-Marks labels\n{out}"
    );
    let saved = std::fs::read_dir(&frames_arg).unwrap().count() as u64;
    assert_eq!(saved, requests, "one saved PNG per request");
    assert!(report["splits"][0]["sr"].as_f64().unwrap() >= 0.6, "{out}");
}

#[test]
fn silent_endpoint_is_a_clear_error_not_a_hang() {
    // Accepts connections and never answers.
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let url = format!("http://{}", listener.local_addr().unwrap());
    let out = askact(&[
        "eval",
        "--split",
        "unseen_scenes",
        "--episodes",
        "1",
        "--policy",
        "react",
        "--endpoint",
        &url,
        "--max-retries",
        "0",
        "--request-timeout-s",
        "1",
    ]);
    drop(listener);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(err.contains("first request") && err.contains(&url), "{err}");
}

#[test]
fn a_saved_checkpoint_is_evaluated() {
    let dir = tempfile::tempdir().unwrap();
    let tokenizer = learner::tokenizer::Tokenizer::load_default(None).unwrap();
    let trainer = learner::train::Trainer::new(
        learner::train::TrainerConfig::default(),
        Arc::new(tokenizer),
        1,
        tch::Device::Cpu,
    )
    .unwrap();
    let path = dir.path().join("checkpoint-000001.safetensors");
    learner::checkpoint::save(&trainer, &path, Value::Null).unwrap();
    let dir_arg = dir.path().to_str().unwrap().to_string();
    let (out, report) = eval_json(&[
        "eval",
        "--split",
        "unseen_scenes",
        "--episodes",
        "2",
        "--checkpoint",
        &dir_arg,
    ]);
    assert!(
        report["policy"].as_str().unwrap().starts_with("checkpoint"),
        "{out}"
    );
    assert_eq!(report["splits"][0]["episodes"], 2);
    assert!(report["splits"][0]["mean_steps"].as_f64().unwrap() >= 1.0);
}

#[test]
fn same_seed_gives_the_same_report() {
    let args = [
        "eval",
        "--split",
        "unseen_tasks",
        "--episodes",
        "14",
        "--seed",
        "9",
        "--policy",
        "random",
    ];
    let (out_a, a) = eval_json(&args);
    let (out_b, b) = eval_json(&args);
    assert_eq!(a, b);
    assert_eq!(out_a, out_b);
    let (_, other) = eval_json(&[&args[..6], &["10", "--policy", "random"]].concat());
    assert_ne!(
        a["splits"], other["splits"],
        "another seed plays other episodes"
    );
}
