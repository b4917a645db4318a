//! K and the oracle on hand-built episodes whose K is worked out by hand.

use sim::catalog::Size;
use sim::judge::OracleState;
use sim::oracle::{evaluate, evaluate_parsed, route, slot_answer, Route};
use sim::solver::{candidate_questions, compute_k, optimal_sequence};
use sim::{Env, EpisodeSpec, Goal, ObjectSpec, PreferenceSpec, SimConfig, Split, TaskType};

const SCENE: u64 = 1000;

fn o(category: &str, colour: &str, size: Size, receptacle: &str) -> ObjectSpec {
    ObjectSpec {
        category: category.into(),
        colour: colour.into(),
        size,
        receptacle: receptacle.into(),
    }
}

fn spec(
    task_type: TaskType,
    objects: Vec<ObjectSpec>,
    goals: Vec<Goal>,
    preferences: Vec<PreferenceSpec>,
) -> EpisodeSpec {
    EpisodeSpec {
        episode_id: "hand".into(),
        seed: 1,
        scene_seed: SCENE,
        split: Split::Train,
        task_type,
        instruction: "hand-built".into(),
        objects,
        goals,
        preferences,
        k: None,
    }
}

fn fetch(target: usize, candidates: Vec<usize>, destination: &str) -> Goal {
    Goal::Fetch {
        target,
        candidates,
        destination: Some(destination.into()),
    }
}

fn k_of(s: &EpisodeSpec) -> u32 {
    Env::new(s, &SimConfig::default())
        .expect("hand-built episode builds")
        .k()
}

use Size::{Large as L, Small as S};

/// Brute-force joint minimax over the real question routing (no per-slot decomposition).
fn joint_k(state: &OracleState) -> u32 {
    joint_k_memo(state, &mut std::collections::HashMap::new())
}

fn joint_k_memo(
    state: &OracleState,
    memo: &mut std::collections::HashMap<Vec<Vec<usize>>, u32>,
) -> u32 {
    if state.slots.iter().all(|s| s.is_resolved()) {
        return 0;
    }
    let key: Vec<Vec<usize>> = state.slots.iter().map(|s| s.remaining.clone()).collect();
    if let Some(&v) = memo.get(&key) {
        return v;
    }
    let mut questions = Vec::new();
    for slot in &state.slots {
        questions.extend(candidate_questions(state, slot));
    }
    let mut best = u32::MAX;
    for q in &questions {
        let Route::Slot(i) = route(state, q) else {
            continue;
        };
        let slot = &state.slots[i];
        let mut classes: Vec<(String, Vec<usize>)> = Vec::new();
        for &h in &slot.remaining {
            let a = slot_answer(state, slot, &slot.remaining, q, h);
            match classes.iter_mut().find(|(x, _)| *x == a) {
                Some((_, v)) => v.push(h),
                None => classes.push((a, vec![h])),
            }
        }
        if classes.len() < 2 {
            continue;
        }
        let worst = classes
            .into_iter()
            .map(|(_, rem)| {
                let mut next = state.clone();
                next.slots[i].remaining = rem;
                joint_k_memo(&next, memo)
            })
            .max()
            .unwrap_or(0);
        best = best.min(worst.saturating_add(1));
    }
    memo.insert(key, best);
    best
}

#[test]
fn no_ambiguity_is_zero() {
    let s = spec(
        TaskType::NoAmbiguity,
        vec![
            o("cup", "red", S, "kitchen counter"),
            o("bowl", "red", S, "sofa"),
        ],
        vec![fetch(0, vec![0], "sofa")],
        vec![],
    );
    assert_eq!(k_of(&s), 0);
}

#[test]
fn attribute_three_colours_is_one_colour_question() {
    let objs = vec![
        o("cup", "red", S, "kitchen counter"),
        o("cup", "green", S, "kitchen counter"),
        o("cup", "white", S, "kitchen counter"),
    ];
    let s = spec(
        TaskType::Attribute,
        objs,
        vec![fetch(1, vec![0, 1, 2], "sofa")],
        vec![],
    );
    assert_eq!(k_of(&s), 1);
    let env = Env::new(&s, &SimConfig::default()).unwrap();
    let seq = optimal_sequence(env.oracle_state());
    assert_eq!(seq.len(), 1);
    assert_eq!(seq[0].1, "It's green.");
}

#[test]
fn spatial_lookalikes_need_one_where_question() {
    let objs = vec![
        o("cup", "red", S, "kitchen counter"),
        o("cup", "red", S, "coffee table"),
        o("cup", "red", S, "tv stand"),
        o("cup", "red", S, "sofa"),
    ];
    let s = spec(
        TaskType::Spatial,
        objs,
        vec![fetch(2, vec![0, 1, 2, 3], "sink")],
        vec![],
    );
    assert_eq!(k_of(&s), 1);
    let env = Env::new(&s, &SimConfig::default()).unwrap();
    // Yes/no location questions alone would need 3; "where" needs 1.
    let e = evaluate(env.oracle_state(), "Where is the cup located?");
    assert_eq!(e.answer, "It's on the tv stand.");
    assert!(e.useful);
    assert_eq!(e.remaining_after.len(), 1);
}

#[test]
fn size_lookalikes() {
    let two = spec(
        TaskType::Size,
        vec![o("bowl", "red", S, "sofa"), o("bowl", "red", L, "sofa")],
        vec![fetch(1, vec![0, 1], "sink")],
        vec![],
    );
    assert_eq!(k_of(&two), 1);
    // Two sizes on two receptacles: size and location both needed.
    let four = spec(
        TaskType::Size,
        vec![
            o("bowl", "red", S, "sofa"),
            o("bowl", "red", L, "sofa"),
            o("bowl", "red", S, "tv stand"),
            o("bowl", "red", L, "tv stand"),
        ],
        vec![fetch(2, vec![0, 1, 2, 3], "sink")],
        vec![],
    );
    assert_eq!(k_of(&four), 2);
    // Three of the four: still two in the worst case.
    let three = spec(
        TaskType::Size,
        vec![
            o("bowl", "red", S, "sofa"),
            o("bowl", "red", L, "sofa"),
            o("bowl", "red", S, "tv stand"),
        ],
        vec![fetch(0, vec![0, 1, 2], "sink")],
        vec![],
    );
    assert_eq!(k_of(&three), 2);
}

#[test]
fn compositional_paper_shoes() {
    // Blue, white, orange shoes on the tv stand and the sofa, of two sizes:
    // colour leaves at most two, one more question separates them.
    let objs = vec![
        o("shoe", "blue", L, "tv stand"),
        o("shoe", "blue", S, "sofa"),
        o("shoe", "orange", L, "sofa"),
        o("shoe", "orange", S, "tv stand"),
        o("shoe", "black", L, "sofa"),
    ];
    let s = spec(
        TaskType::Compositional,
        objs,
        vec![fetch(3, vec![0, 1, 2, 3, 4], "sink")],
        vec![],
    );
    assert_eq!(k_of(&s), 2);
    // Two attributes differ but one question splits two instances.
    let pair = spec(
        TaskType::Compositional,
        vec![
            o("shoe", "blue", L, "sofa"),
            o("shoe", "orange", S, "tv stand"),
        ],
        vec![fetch(0, vec![0, 1], "sink")],
        vec![],
    );
    assert_eq!(k_of(&pair), 1);
    // A 2x2x2 grid needs three.
    let mut grid = Vec::new();
    for c in ["blue", "orange"] {
        for z in [S, L] {
            for r in ["sofa", "tv stand"] {
                grid.push(o("shoe", c, z, r));
            }
        }
    }
    let s = spec(
        TaskType::Compositional,
        grid,
        vec![fetch(5, (0..8).collect(), "sink")],
        vec![],
    );
    assert_eq!(k_of(&s), 3);
}

#[test]
fn clutter_one_question_per_category() {
    let objs = vec![
        o("cup", "red", S, "coffee table"),
        o("cup", "green", S, "coffee table"),
        o("bowl", "red", S, "coffee table"),
        o("shoe", "black", L, "coffee table"),
        o("toy", "grey", S, "sofa"),
    ];
    let prefs = ["cup", "bowl", "shoe"]
        .iter()
        .map(|c| PreferenceSpec {
            category: c.to_string(),
            options: vec!["sink".into(), "left counter drawer".into(), "fridge".into()],
            choice: "left counter drawer".into(),
        })
        .collect();
    let hidden = spec(
        TaskType::CleanClutter,
        objs.clone(),
        vec![Goal::Clutter {
            source: "coffee table".into(),
            clutter: vec!["cup".into(), "shoe".into()],
            destination: None,
        }],
        prefs,
    );
    assert_eq!(k_of(&hidden), 3);
    let env = Env::new(&hidden, &SimConfig::default()).unwrap();
    // With the placement hidden, "is it clutter?" is not enough; the placement question is.
    let st = env.oracle_state();
    let e = evaluate(st, "Are cups clutter?");
    assert!(e.useful);
    assert_eq!(e.remaining_after.len(), 3);
    let e = evaluate(st, "Which receptacle to place the red cup on/in?");
    assert_eq!(e.answer, "Put it in the left counter drawer.");
    assert_eq!(e.remaining_after.len(), 1);
    let e = evaluate(st, "Which receptacle to place the red bowl on/in?");
    assert_eq!(e.answer, "Leave it where it is, it isn't clutter.");
    let given = spec(
        TaskType::CleanClutter,
        objs,
        vec![Goal::Clutter {
            source: "coffee table".into(),
            clutter: vec!["bowl".into()],
            destination: Some("sink".into()),
        }],
        vec![],
    );
    assert_eq!(k_of(&given), 3);
    let env = Env::new(&given, &SimConfig::default()).unwrap();
    assert_eq!(
        evaluate(env.oracle_state(), "Is the green cup clutter?").answer,
        "No."
    );
    assert_eq!(
        evaluate(env.oracle_state(), "Are bowls clutter?").answer,
        "Yes."
    );
}

#[test]
fn preference_one_question_per_category_and_paper_example() {
    // Two cups and a plate: ask where cups go, then where plates go; asking whether the
    // plate is on the table is not useful.
    let objs = vec![
        o("cup", "red", S, "coffee table"),
        o("cup", "green", S, "coffee table"),
        o("plate", "white", S, "coffee table"),
    ];
    let prefs = vec![
        PreferenceSpec {
            category: "cup".into(),
            options: vec![
                "left counter drawer".into(),
                "right counter drawer".into(),
                "kitchen counter".into(),
            ],
            choice: "left counter drawer".into(),
        },
        PreferenceSpec {
            category: "plate".into(),
            options: vec![
                "left counter drawer".into(),
                "right counter drawer".into(),
                "kitchen counter".into(),
            ],
            choice: "kitchen counter".into(),
        },
    ];
    let s = spec(
        TaskType::Preference,
        objs,
        vec![Goal::MoveAll {
            categories: vec!["cup".into(), "plate".into()],
        }],
        prefs,
    );
    assert_eq!(k_of(&s), 2);
    let mut env = Env::new(&s, &SimConfig::default()).unwrap();
    let a = env.step_with_oracle("ask(Where should I place the cups?)");
    assert_eq!(
        a.answer.as_deref(),
        Some("Put it in the left counter drawer.")
    );
    assert!(
        a.terms.useful > 0.49 && a.terms.useful < 0.51,
        "r3 = 1/K = 0.5"
    );
    let b = env.step_with_oracle("ask(Is the plate on the coffee table?)");
    assert_eq!(b.terms.useful, 0.0);
    let c = env.step_with_oracle("ask(Which receptacle to place the green cup on/in?)");
    assert_eq!(c.terms.useful, 0.0, "the cups' preference is already known");
    let d = env.step_with_oracle("ask(Where should I move the plates?)");
    assert!(
        d.terms.useful == 0.0 && d.terms.over_budget < 0.0,
        "useful, but the 4th question exceeds B = K = 2: no r3"
    );
    let m = env.metrics();
    assert_eq!((m.q_relevant, m.q_irrelevant), (2, 2));
}

#[test]
fn multi_object_and_hidden_destination_sum() {
    let objs = vec![
        o("cup", "red", S, "kitchen counter"),
        o("cup", "green", S, "kitchen counter"),
        o("bowl", "white", S, "sofa"),
        o("bowl", "white", S, "tv stand"),
    ];
    let prefs = vec![PreferenceSpec {
        category: "bowl".into(),
        options: vec!["sink".into(), "fridge".into()],
        choice: "fridge".into(),
    }];
    let s = spec(
        TaskType::Compositional,
        objs,
        vec![
            fetch(0, vec![0, 1], "sofa"),
            Goal::Fetch {
                target: 3,
                candidates: vec![2, 3],
                destination: None,
            },
        ],
        prefs,
    );
    let env = Env::new(&s, &SimConfig::default()).unwrap();
    assert_eq!(env.k(), 3);
    assert_eq!(joint_k(env.oracle_state()), 3);
    // "Target object" means the first open target slot: here the cup.
    let e = evaluate(
        env.oracle_state(),
        "Is the target object on the kitchen counter?",
    );
    assert_eq!(e.slot, Some(0));
}

#[test]
fn joint_minimax_equals_sum_on_small_episodes() {
    let objs = vec![
        o("shoe", "blue", L, "tv stand"),
        o("shoe", "blue", S, "sofa"),
        o("shoe", "black", L, "sofa"),
        o("cup", "red", S, "sofa"),
        o("cup", "red", L, "sofa"),
        o("cup", "red", S, "kitchen counter"),
    ];
    let s = spec(
        TaskType::Compositional,
        objs,
        vec![
            fetch(1, vec![0, 1, 2], "sink"),
            fetch(5, vec![3, 4, 5], "sink"),
        ],
        vec![],
    );
    let env = Env::new(&s, &SimConfig::default()).unwrap();
    assert_eq!(compute_k(env.oracle_state()).unwrap(), 4);
    assert_eq!(joint_k(env.oracle_state()), 4);
}

#[test]
fn usefulness_depends_on_history() {
    let objs = vec![
        o("cup", "red", S, "kitchen counter"),
        o("cup", "green", S, "kitchen counter"),
    ];
    let s = spec(
        TaskType::Attribute,
        objs,
        vec![fetch(0, vec![0, 1], "sofa")],
        vec![],
    );
    let mut env = Env::new(&s, &SimConfig::default()).unwrap();
    let first = env.step_with_oracle("ask(What color is the cup?)");
    assert_eq!(first.answer.as_deref(), Some("It's red."));
    assert_eq!(first.terms.useful, 1.0);
    let again = env.step_with_oracle("ask(Is the red cup the target object?)");
    assert_eq!(again.answer.as_deref(), Some("Yes."));
    assert_eq!(again.terms.useful, 0.0);
    assert!(again.terms.over_budget < 0.0);
    let free = env.step_with_oracle("ask(Do you like robots?)");
    assert!(free.valid, "free-form questions are accepted");
    assert_eq!(free.answer.as_deref(), Some("Sorry, I can't answer that."));
    let st = env.oracle_state();
    let q = sim::question::parse_question("Can you describe the cup?", &st.receptacles);
    assert!(!evaluate_parsed(st, &q).useful);
}

#[test]
fn judge_contract_round_trips_as_json() {
    let objs = vec![
        o("cup", "red", S, "kitchen counter"),
        o("cup", "green", S, "kitchen counter"),
    ];
    let s = spec(
        TaskType::Attribute,
        objs,
        vec![fetch(1, vec![0, 1], "sofa")],
        vec![],
    );
    let mut env = Env::new(&s, &SimConfig::default()).unwrap();
    let sim::StepResult::NeedsJudge(ctx) = env.step("ask(What color is the cup?)") else {
        panic!("expected a judge request")
    };
    let json = serde_json::to_string(&*ctx).unwrap();
    let back: sim::JudgeContext = serde_json::from_str(&json).unwrap();
    assert_eq!(back, *ctx);
    assert_eq!(ctx.targets[0].name, "green cup");
    assert_eq!(ctx.targets[0].target_location, "sofa");
    let verdict = sim::oracle_judge(&back);
    assert_eq!(
        verdict,
        sim::Verdict {
            answer: "It's green.".into(),
            useful: true
        }
    );
    // An LLM judge may disagree; the reward follows its verdict, the metrics the exact oracle.
    let out = env.complete_ask(&sim::Verdict {
        answer: "green".into(),
        useful: false,
    });
    assert_eq!(out.terms.useful, 0.0);
    assert_eq!(env.metrics().q_relevant, 1);
    assert_eq!(env.metrics().judged_useful, 0);
}
