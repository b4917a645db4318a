//! The expert solves every split (the world, the oracle and K agree), determinism,
//! skills and their preconditions, and errors on bad input.

use sim::dataset::{read_episodes, write_episodes, DatasetReadError};
use sim::metrics::{rollout, BuiltinPolicy, Report};
use sim::{generate_episodes, Env, EnvBuildError, SimConfig, Split, TaskType};

#[test]
fn expert_solves_every_split_and_random_does_not() {
    let cfg = SimConfig::default();
    let mut expert = Vec::new();
    let mut random = Vec::new();
    for split in Split::ALL {
        let episodes = generate_episodes(split, 504, 11, &cfg).unwrap();
        for (i, e) in episodes.iter().enumerate() {
            let (m, actions) = rollout(e, &cfg, BuiltinPolicy::Expert).unwrap();
            if !m.success {
                eprintln!(
                    "expert failed {} ({:?}, K {}): {}\n  {actions:?}",
                    e.episode_id, e.task_type, m.k, e.instruction
                );
            }
            assert!(m.questions <= m.k, "the expert never asks more than K");
            expert.push(m);
            if i % 3 == 0 {
                random.push(
                    rollout(e, &cfg, BuiltinPolicy::Random { seed: 5 })
                        .unwrap()
                        .0,
                );
            }
        }
    }
    let report = Report::from_episodes(&expert);
    let random_report = Report::from_episodes(&random);
    eprintln!(
        "expert:\n{}\nrandom:\n{}",
        report.to_table(),
        random_report.to_table()
    );
    for split in Split::ALL {
        let s = &report.per_split[&split];
        assert!(s.episodes >= 500);
        assert!(s.sr >= 0.95, "{split:?}: expert SR {}", s.sr);
        assert!(s.qr <= 1.05, "{split:?}: expert QR {}", s.qr);
        assert!(random_report.per_split[&split].sr < s.sr);
    }
    // K spans 1..7 across the splits (0 for no-ambiguity episodes).
    let mut ks: Vec<u32> = expert.iter().map(|m| m.k).collect();
    ks.sort_unstable();
    ks.dedup();
    for k in 0..=7 {
        assert!(ks.contains(&k), "no episode with K = {k}: {ks:?}");
    }
}

#[test]
fn same_seed_same_bytes_and_trajectories() {
    let cfg = SimConfig::default();
    let dir = tempfile::tempdir().unwrap();
    for name in ["a.jsonl", "a.jsonl.gz"] {
        let (p1, p2) = (
            dir.path().join(format!("1{name}")),
            dir.path().join(format!("2{name}")),
        );
        write_episodes(
            &p1,
            &generate_episodes(Split::UnseenTasks, 60, 4, &cfg).unwrap(),
        )
        .unwrap();
        write_episodes(
            &p2,
            &generate_episodes(Split::UnseenTasks, 60, 4, &cfg).unwrap(),
        )
        .unwrap();
        assert_eq!(std::fs::read(&p1).unwrap(), std::fs::read(&p2).unwrap());
        assert_eq!(read_episodes(&p1, Some(&cfg)).unwrap().len(), 60);
    }
    let other = generate_episodes(Split::UnseenTasks, 60, 5, &cfg).unwrap();
    assert_ne!(
        other,
        generate_episodes(Split::UnseenTasks, 60, 4, &cfg).unwrap()
    );
    for e in generate_episodes(Split::Train, 30, 9, &cfg).unwrap() {
        for policy in [BuiltinPolicy::Expert, BuiltinPolicy::Random { seed: 3 }] {
            let a = rollout(&e, &cfg, policy).unwrap();
            let b = rollout(&e, &cfg, policy).unwrap();
            assert_eq!(a, b);
        }
        let (w1, w2) = (Env::new(&e, &cfg).unwrap(), Env::new(&e, &cfg).unwrap());
        assert_eq!(
            serde_json::to_string(w1.world()).unwrap(),
            serde_json::to_string(w2.world()).unwrap()
        );
    }
}

#[test]
fn every_task_type_appears_in_every_split() {
    let cfg = SimConfig::default();
    for split in Split::ALL {
        let eps = generate_episodes(split, 14, 1, &cfg).unwrap();
        for t in TaskType::ALL {
            assert!(
                eps.iter().any(|e| e.task_type == t),
                "{split:?} lacks {t:?}"
            );
        }
        let seeds = sim::generate::scene_seeds(split, &cfg);
        assert!(eps.iter().all(|e| seeds.contains(&e.scene_seed)));
    }
    let train = sim::generate::scene_seeds(Split::Train, &cfg);
    let eval = sim::generate::scene_seeds(Split::UnseenScenes, &cfg);
    assert_eq!((train.len(), eval.len()), (63, 20));
    assert!(train.iter().all(|s| !eval.contains(s)));
}

fn small_episode() -> sim::EpisodeSpec {
    serde_json::from_str(
        r#"{"episode_id":"t","seed":3,"scene_seed":1000,"split":"train","task_type":"attribute",
        "instruction":"Bring the cup to the sofa.",
        "objects":[{"category":"cup","colour":"red","size":"small","receptacle":"left counter drawer"},
                   {"category":"cup","colour":"green","size":"small","receptacle":"left counter drawer"}],
        "goals":[{"kind":"fetch","target":1,"candidates":[0,1],"destination":"sofa"}]}"#,
    )
    .expect("valid episode JSON")
}

#[test]
fn skills_have_preconditions_and_bad_actions_are_counted_noops() {
    let cfg = SimConfig::default();
    let mut env = Env::new(&small_episode(), &cfg).unwrap();
    let before = serde_json::to_string(env.world()).unwrap();
    for bad in [
        "",
        "dance",
        "pick(",
        "nav(moon)",
        "pick(green cup)",
        "place(sofa)",
        "open(sofa)",
        "stop(now)",
        "nav(sofa) extra",
    ] {
        let o = env.step_with_oracle(bad);
        assert!(!o.valid, "{bad:?} should be invalid");
        assert!((o.reward + 0.01).abs() < 1e-6);
    }
    assert_eq!(env.metrics().invalid_actions, 9);
    assert_eq!(env.steps(), 9);
    assert_eq!(
        before,
        serde_json::to_string(env.world()).unwrap(),
        "no-ops change nothing"
    );
    // The drawer must be opened before its contents are seen or picked.
    let reach = env.step_with_oracle("nav(left counter drawer)");
    assert!(
        reach.valid && (reach.terms.subgoal - 2.5).abs() < 1e-6,
        "reaching the target's receptacle is a subgoal"
    );
    assert!(!env.seen(1));
    assert!(!env.step_with_oracle("pick(green cup)").valid);
    let o = env.step_with_oracle("open(left counter drawer)");
    assert!(
        o.valid && o.terms.subgoal > 0.0,
        "opening the source is a subgoal"
    );
    assert!(env.seen(0) && env.seen(1));
    assert!(!env.step_with_oracle("open(left counter drawer)").valid);
    assert!(
        env.step_with_oracle("ask(What color is the cup?)")
            .terms
            .useful
            > 0.99
    );
    assert!(env.step_with_oracle("pick(green cup)").terms.subgoal > 0.0);
    assert!(env.proprio().holding);
    assert!(
        !env.step_with_oracle("place(sofa)").valid,
        "must be at the sofa"
    );
    let nav = env.step_with_oracle("nav(sofa)");
    assert!(nav.egomotion[0].abs() + nav.egomotion[1].abs() > 0.1);
    assert!(
        (nav.terms.subgoal - 2.5).abs() < 1e-6,
        "reaching the goal with the target in hand is a subgoal"
    );
    let back = env.step_with_oracle("nav(left counter drawer)");
    assert!(back.terms.subgoal.abs() < 1e-6, "each subgoal pays once");
    assert!(env.step_with_oracle("nav(sofa)").terms.subgoal.abs() < 1e-6);
    let done = env.step_with_oracle("place(sofa)");
    assert!(done.done && done.success);
    assert!((done.terms.success - 10.0).abs() < 1e-6 && (done.terms.subgoal - 2.5).abs() < 1e-6);
    let m = env.metrics();
    assert_eq!((m.k, m.q_relevant, m.q_irrelevant), (1, 1, 0));
    assert!((m.ars - 1.0).abs() < 1e-6 && (m.qr - 1.0).abs() < 1e-6);
    assert!(!env.step_with_oracle("stop()").valid, "the episode is over");
}

#[test]
fn the_invalid_penalty_costs_only_no_ops() {
    let mut cfg = SimConfig::default();
    cfg.reward.invalid_penalty = 0.5;
    let mut env = Env::new(&small_episode(), &cfg).unwrap();
    let bad = env.step_with_oracle("pick(green cup)");
    assert!(
        !bad.valid && (bad.terms.step + 0.51).abs() < 1e-6,
        "{:?}",
        bad.terms
    );
    let good = env.step_with_oracle("nav(sofa)");
    assert!(
        good.valid && (good.terms.step + 0.01).abs() < 1e-6,
        "{:?}",
        good.terms
    );
    // Off by default, it stays out of the config's serialized form (and hash).
    assert!(!serde_json::to_string(&SimConfig::default())
        .unwrap()
        .contains("invalid_penalty"));
    assert!(serde_json::to_string(&cfg)
        .unwrap()
        .contains("invalid_penalty"));
}

#[test]
fn the_irrelevant_penalty_costs_only_questions_judged_not_useful() {
    let mut cfg = SimConfig::default();
    cfg.reward.irrelevant_penalty = 0.5;
    let mut env = Env::new(&small_episode(), &cfg).unwrap();
    // Both cups are small: within the budget (K = 1) but not useful.
    let size = env.step_with_oracle("ask(Is target object the small one?)");
    assert!(
        (size.terms.over_budget + 0.5).abs() < 1e-6,
        "{:?}",
        size.terms
    );
    assert_eq!(env.metrics().q_irrelevant, 1);
    // Over the budget now, so a useful question pays nothing and costs only the budget term.
    let colour = env.step_with_oracle("ask(What color is the cup?)");
    assert!(
        colour.terms.useful.abs() < 1e-6 && (colour.terms.over_budget + 0.05).abs() < 1e-6,
        "{:?}",
        colour.terms
    );
    // Asked again it resolves nothing: both terms.
    let again = env.step_with_oracle("ask(What color is the cup?)");
    assert!(
        (again.terms.over_budget + 0.55).abs() < 1e-6,
        "{:?}",
        again.terms
    );
    assert!(!serde_json::to_string(&SimConfig::default())
        .unwrap()
        .contains("irrelevant_penalty"));
}

/// Solves `small_episode` after `questions`, returning the success term and the metrics' ARS.
fn success_term_after(questions: &[&str], scaled: bool) -> (f32, f32) {
    let mut cfg = SimConfig::default();
    cfg.reward.success_scaled_by_ars = scaled;
    let mut env = Env::new(&small_episode(), &cfg).expect("the small episode builds");
    for a in ["nav(left counter drawer)", "open(left counter drawer)"] {
        assert!(env.step_with_oracle(a).valid, "{a}");
    }
    for q in questions {
        env.step_with_oracle(q);
    }
    for a in ["pick(green cup)", "nav(sofa)"] {
        assert!(env.step_with_oracle(a).valid, "{a}");
    }
    let done = env.step_with_oracle("place(sofa)");
    assert!(done.success);
    (done.terms.success, env.metrics().ars)
}

#[test]
fn the_ars_scaled_success_pays_what_the_metric_scores() {
    let useful = "ask(What color is the cup?)";
    let useless = "ask(Is target object the small one?)";
    // Exactly K = 1 useful question: the full 10, as without the option.
    assert_eq!(success_term_after(&[useful], true), (10.0, 1.0));
    // One irrelevant question besides: ARS 1/2, and so is the success term.
    let (term, ars) = success_term_after(&[useless, useful], true);
    assert!(
        (term - 5.0).abs() < 1e-6 && (ars - 0.5).abs() < 1e-6,
        "{term} {ars}"
    );
    // None asked (one short of K): 1/2 too. Off, the term ignores the questions.
    let (term, _) = success_term_after(&[], true);
    assert!((term - 5.0).abs() < 1e-6, "{term}");
    assert_eq!(success_term_after(&[useless, useful], false).0, 10.0);
    assert!(!serde_json::to_string(&SimConfig::default())
        .unwrap()
        .contains("success_scaled_by_ars"));
}

#[test]
fn step_limit_truncates() {
    let cfg = SimConfig {
        max_steps: 5,
        ..SimConfig::default()
    };
    let mut env = Env::new(&small_episode(), &cfg).unwrap();
    let mut last = None;
    for _ in 0..5 {
        last = Some(env.step_with_oracle("nav(sofa)"));
    }
    let last = last.unwrap();
    assert!(last.done && last.truncated && !last.success);
}

#[test]
fn bad_episodes_name_the_problem_and_the_line() {
    let cfg = SimConfig::default();
    let mut e = small_episode();
    e.objects[0].receptacle = "moon".into();
    let err = Env::new(&e, &cfg).unwrap_err();
    assert!(
        matches!(&err, EnvBuildError::UnknownReceptacle { field, name, .. } if field == "objects[0].receptacle" && name == "moon")
    );
    let mut e = small_episode();
    e.goals = vec![sim::Goal::Fetch {
        target: 7,
        candidates: vec![],
        destination: Some("sofa".into()),
    }];
    assert!(matches!(
        Env::new(&e, &cfg).unwrap_err(),
        EnvBuildError::UnknownObject { index: 7, .. }
    ));
    let mut e = small_episode();
    e.objects[0].category = "spaceship".into();
    assert!(matches!(
        Env::new(&e, &cfg).unwrap_err(),
        EnvBuildError::UnknownCategory { .. }
    ));
    // Twelve large cushions do not fit in a drawer: the scene cannot be built.
    let mut e = small_episode();
    e.objects = (0..12)
        .map(|_| sim::ObjectSpec {
            category: "cushion".into(),
            colour: "blue".into(),
            size: sim::catalog::Size::Large,
            receptacle: "left counter drawer".into(),
        })
        .collect();
    e.goals = vec![];
    assert!(matches!(
        Env::new(&e, &cfg).unwrap_err(),
        EnvBuildError::NoSpace { .. } | EnvBuildError::Indistinguishable { .. }
    ));
    let mut e = small_episode();
    e.k = Some(3);
    assert!(matches!(
        Env::new(&e, &cfg).unwrap_err(),
        EnvBuildError::KMismatch {
            stored: 3,
            computed: 1
        }
    ));

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.jsonl");
    let good = serde_json::to_string(&small_episode()).unwrap();
    let mut unknown = small_episode();
    unknown.goals = vec![sim::Goal::Fetch {
        target: 1,
        candidates: vec![0, 1],
        destination: Some("attic".into()),
    }];
    let unknown = serde_json::to_string(&unknown).unwrap();
    std::fs::write(&path, format!("{good}\n\n{unknown}\n")).unwrap();
    let msg = read_episodes(&path, Some(&cfg)).unwrap_err().to_string();
    assert!(
        msg.contains("bad.jsonl:3") && msg.contains("attic"),
        "{msg}"
    );
    std::fs::write(&path, format!("{good}\n{{not json\n")).unwrap();
    let err = read_episodes(&path, None).unwrap_err();
    assert!(matches!(err, DatasetReadError::Json { line: 2, .. }));
    assert!(err.to_string().contains("bad.jsonl:2"));
}

#[test]
fn visibility_respects_walls_and_doors() {
    let cfg = SimConfig::default();
    let e = small_episode();
    let mut env = Env::new(&e, &cfg).unwrap();
    env.step_with_oracle("nav(sofa)");
    let visible = env.visible_objects();
    assert!(
        visible.is_empty(),
        "the drawer's cups are in the closed kitchen counter, out of view"
    );
    env.step_with_oracle("nav(left counter drawer)");
    assert!(env.visible_objects().is_empty(), "closed drawer");
    env.step_with_oracle("open(left counter drawer)");
    assert_eq!(env.visible_objects().len(), 2);
    let text = env.observation_text();
    assert!(
        text.contains("left counter drawer (open): [red cup, green cup]"),
        "{text}"
    );
    assert!(env
        .valid_actions()
        .contains(&"ask(Is the red cup the target object?)".to_string()));
}

/// `cargo test -p sim --test world -- --ignored --nocapture bench` prints the env bench.
#[test]
#[ignore]
fn bench_env_report() {
    let steps = std::env::var("SETTLE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20);
    let r = sim::bench::bench_env(
        Split::Train,
        200,
        3,
        0,
        &SimConfig {
            settle_steps: steps,
            ..SimConfig::default()
        },
    )
    .unwrap();
    eprintln!("{r:#?}");
    assert!(r.steps > 0);
}

#[test]
fn expert_actions_are_in_the_action_space_and_unseen_tasks_have_more_lookalikes() {
    let cfg = SimConfig::default();
    let mean_candidates = |split| {
        let eps = generate_episodes(split, 140, 2, &cfg).unwrap();
        let mut counts = Vec::new();
        for e in &eps {
            let mut env = Env::new(e, &cfg).unwrap();
            while !env.is_done() {
                let a = env.expert_action();
                assert!(
                    env.valid_actions().contains(&a),
                    "{}: expert action {a:?} not in valid_actions",
                    e.episode_id
                );
                env.step_with_oracle(&a);
            }
            for g in &e.goals {
                if let sim::Goal::Fetch { candidates, .. } = g {
                    if candidates.len() > 1 {
                        counts.push(candidates.len() as f32);
                    }
                }
            }
        }
        counts.iter().sum::<f32>() / counts.len() as f32
    };
    let train = mean_candidates(Split::Train);
    let unseen = mean_candidates(Split::UnseenTasks);
    assert!(
        train < 3.0 && unseen >= 3.0,
        "look-alikes: train {train}, unseen tasks {unseen}"
    );
}

#[test]
fn objects_rest_on_their_surfaces_inside_their_rooms() {
    let cfg = SimConfig::default();
    for e in generate_episodes(Split::Train, 42, 8, &cfg).unwrap() {
        let env = Env::new(&e, &cfg).unwrap();
        let w = env.world();
        for o in &w.objects {
            let r = &w.receptacles[o.receptacle];
            let bottom = o.position_m[2] - o.half_extents_m[2];
            assert!(
                (bottom - r.surface_z_m).abs() < 0.02,
                "{} floats or sinks on {}: {bottom} vs {}",
                o.name,
                r.name,
                r.surface_z_m
            );
            let room = &w.rooms[r.room];
            let c = r.current_centre_m();
            assert!(
                c[0] > room.min_xy_m[0]
                    && c[0] < room.max_xy_m[0]
                    && c[1] > room.min_xy_m[1]
                    && c[1] < room.max_xy_m[1]
            );
        }
        assert!((w.camera.eye_m[2] - 1.41).abs() < 1e-6);
    }
}
