//! Property-based fuzzing of the world's text inputs: the action parser (and an env
//! stepped with any string), the question parser, and the episode JSON Lines reader.
//! Every property starts from real inputs (the global action space, generated episodes)
//! and mutates them, so most cases reach past the first byte. `PROPTEST_CASES` sets the
//! number of cases; failures are saved under `proptest-regressions/` and replayed first.

use std::sync::OnceLock;

use proptest::prelude::*;
use serde_json::Value;

use crate::action_space::global_actions;
use crate::dataset::{read_episodes, write_episodes, DatasetReadError};
use crate::env::parse_action;
use crate::question::{parse_question, Question};
use crate::{generate_episodes, Env, EpisodeSpec, SimConfig, Split};

/// One edit of a seed input.
#[derive(Debug, Clone)]
enum Edit {
    Insert(usize, u8),
    Delete(usize, usize),
    Replace(usize, u8),
    Duplicate(usize, usize),
    Truncate(usize),
}

/// Bytes that matter to the parsers, and any byte.
fn byte() -> impl Strategy<Value = u8> {
    prop_oneof![
        proptest::sample::select(b"(){}[]\"',.:;=?/\\ \n\t-0e+".to_vec()),
        any::<u8>(),
    ]
}

fn edits() -> impl Strategy<Value = Vec<Edit>> {
    let edit = prop_oneof![
        (any::<usize>(), byte()).prop_map(|(i, b)| Edit::Insert(i, b)),
        (any::<usize>(), 1..8usize).prop_map(|(i, n)| Edit::Delete(i, n)),
        (any::<usize>(), byte()).prop_map(|(i, b)| Edit::Replace(i, b)),
        (any::<usize>(), 1..16usize).prop_map(|(i, n)| Edit::Duplicate(i, n)),
        any::<usize>().prop_map(Edit::Truncate),
    ];
    proptest::collection::vec(edit, 0..6)
}

fn mutate(seed: &[u8], edits: &[Edit]) -> Vec<u8> {
    let mut out = seed.to_vec();
    for edit in edits {
        let at = |i: usize, len: usize| if len == 0 { 0 } else { i % (len + 1) };
        let len = out.len();
        match *edit {
            Edit::Insert(i, b) => out.insert(at(i, len), b),
            Edit::Delete(i, n) => {
                let start = at(i, len);
                out.drain(start..(start + n).min(len));
            }
            Edit::Replace(i, b) if len > 0 => out[i % len] = b,
            Edit::Replace(..) => {}
            Edit::Duplicate(i, n) => {
                let start = at(i, len);
                let piece = out[start..(start + n).min(len)].to_vec();
                out.splice(start..start, piece);
            }
            Edit::Truncate(i) => out.truncate(at(i, len)),
        }
    }
    out
}

fn mutate_text(seed: &str, edits: &[Edit]) -> String {
    String::from_utf8_lossy(&mutate(seed.as_bytes(), edits)).into_owned()
}

struct Seeds {
    cfg: SimConfig,
    actions: Vec<String>,
    episodes: Vec<EpisodeSpec>,
}

fn seeds() -> &'static Seeds {
    static SEEDS: OnceLock<Seeds> = OnceLock::new();
    SEEDS.get_or_init(|| {
        let cfg = SimConfig::default();
        Seeds {
            actions: global_actions(&cfg).expect("the default action space"),
            episodes: generate_episodes(Split::Train, 8, 3, &cfg).expect("default episodes"),
            cfg,
        }
    })
}

/// A new value for one leaf of an episode's JSON: what a hand-edited file might hold.
fn leaf() -> impl Strategy<Value = Value> {
    prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::Bool),
        any::<i64>().prop_map(Value::from),
        any::<f64>().prop_map(Value::from),
        Just(Value::from(1e308)),
        Just(Value::from(-1)),
        Just(Value::from(0)),
        "[a-z ]{0,12}".prop_map(Value::from),
        Just(Value::Array(Vec::new())),
        Just(Value::Object(serde_json::Map::new())),
    ]
}

/// Replaces the `pick`-th leaf (in document order) of `v` with `new`, or removes the key
/// holding it when `remove`.
fn replace_leaf(v: &mut Value, pick: &mut usize, new: &Value, remove: bool) -> bool {
    match v {
        Value::Object(map) => {
            let keys: Vec<String> = map.keys().cloned().collect();
            for k in keys {
                let child = map.get_mut(&k).expect("a key just listed");
                let is_leaf = !matches!(child, Value::Object(_) | Value::Array(_));
                if is_leaf && *pick == 0 {
                    if remove {
                        map.remove(&k);
                    } else {
                        *child = new.clone();
                    }
                    return true;
                }
                if is_leaf {
                    *pick -= 1;
                } else if replace_leaf(child, pick, new, remove) {
                    return true;
                }
            }
            false
        }
        Value::Array(items) => items
            .iter_mut()
            .any(|item| replace_leaf(item, pick, new, remove)),
        leaf => {
            if *pick == 0 {
                *leaf = new.clone();
                return true;
            }
            *pick -= 1;
            false
        }
    }
}

fn read_back(text: &[u8]) -> Result<Vec<EpisodeSpec>, DatasetReadError> {
    let dir = tempfile::tempdir().expect("a temporary directory");
    let path = dir.path().join("episodes.jsonl");
    std::fs::write(&path, text).expect("write the episode file");
    read_episodes(&path, Some(&seeds().cfg))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// Any string is a skill call or an invalid no-op; a mutated action never panics the
    /// env, and a string that does not parse is never counted as a valid step.
    #[test]
    fn any_action_string_steps_the_env_or_is_an_invalid_no_op(
        picks in proptest::collection::vec((any::<proptest::sample::Index>(), edits()), 1..12),
        episode in any::<proptest::sample::Index>(),
    ) {
        let s = seeds();
        let spec = episode.get(&s.episodes);
        let mut env = Env::new(spec, &s.cfg).expect("a generated episode builds");
        for (pick, edits) in &picks {
            let action = mutate_text(pick.get::<String>(&s.actions), edits);
            let parsed = parse_action(&action);
            let (before, over) = (env.steps(), env.is_done());
            let outcome = env.step_with_oracle(&action);
            if parsed.is_none() {
                prop_assert!(!outcome.valid, "{action:?} does not parse but was valid");
            }
            // Every call on a live episode is one step, a no-op too; none after its end.
            prop_assert_eq!(env.steps(), before + u32::from(!over), "{:?}", action);
        }
    }

    /// Every action of the action space parses, and each question in it parses back to
    /// the template it was written from; a mutated question is parsed without a panic.
    #[test]
    fn questions_round_trip_and_mutated_ones_parse(
        pick in any::<proptest::sample::Index>(),
        edits in edits(),
    ) {
        let s = seeds();
        let action = pick.get(&s.actions);
        let parsed = parse_action(action);
        prop_assert!(parsed.is_some(), "{action:?} is in the action space but does not parse");
        let receptacles: Vec<String> = s.actions.iter()
            .filter_map(|a| a.strip_prefix("nav(")?.strip_suffix(')'))
            .map(String::from)
            .collect();
        if let Some(crate::Action::Ask(text)) = parsed {
            let q = parse_question(&text, &receptacles);
            prop_assert!(!matches!(q, Question::FreeForm(_)), "{text:?} is no template");
            prop_assert_eq!(parse_question(&q.to_text(), &receptacles), q);
            let _ = parse_question(&mutate_text(&text, &edits), &receptacles);
        }
    }

    /// A damaged episode file reads, or fails with an error naming its line; it never
    /// panics, and a file it reads holds only episodes that build.
    #[test]
    fn damaged_episode_files_read_or_name_the_line(
        // Mostly value edits, which get past the JSON parser to the env's builder.
        edits in prop_oneof![3 => Just(Vec::new()), 1 => edits()],
        picks in proptest::collection::vec((any::<usize>(), leaf(), any::<bool>()), 0..6),
        episode in any::<proptest::sample::Index>(),
    ) {
        let s = seeds();
        let mut value = serde_json::to_value(episode.get(&s.episodes)).expect("to JSON");
        for (pick, new, remove) in &picks {
            let mut pick = *pick % 256;
            replace_leaf(&mut value, &mut pick, new, *remove);
        }
        let line = serde_json::to_string(&value).expect("JSON text");
        let text = mutate(line.as_bytes(), &edits);
        match read_back(&text) {
            Ok(specs) => {
                for spec in &specs {
                    prop_assert!(Env::new(spec, &s.cfg).is_ok());
                }
            }
            Err(DatasetReadError::Json { line, .. } | DatasetReadError::Build { line, .. }) => {
                prop_assert!(line >= 1);
            }
            Err(e @ DatasetReadError::Io { .. }) => {
                // Not UTF-8: the line reader says so.
                prop_assert!(e.to_string().contains("UTF-8"), "{e}");
            }
        }
    }
}

#[test]
fn the_seed_episodes_round_trip_through_a_file() {
    let dir = tempfile::tempdir().expect("a temporary directory");
    let path = dir.path().join("seeds.jsonl");
    write_episodes(&path, &seeds().episodes).expect("write");
    let back = read_episodes(&path, Some(&seeds().cfg)).expect("read");
    assert_eq!(back, seeds().episodes);
}
