//! A fixed, episode-independent action vocabulary (the paper's "predefined skills"
//! plus templated questions), for policies that decode over one list for every env.
//! Actions naming things absent from an episode are ordinary invalid no-ops there.

use std::collections::BTreeSet;

use crate::catalog::{Size, CATEGORIES};
use crate::config::SimConfig;
use crate::question::{ObjectPhrase, Question};

#[derive(Debug, thiserror::Error)]
#[error("cannot list the receptacles of scene seed {seed}: {reason}")]
pub struct ActionSpaceError {
    pub seed: u64,
    pub reason: String,
}

/// Every skill over every receptacle of every configured scene and every object
/// name the catalogue can produce, the templated questions over those words, and
/// `stop()`. Sorted and deduplicated, so the same config gives the same list.
pub fn global_actions(cfg: &SimConfig) -> Result<Vec<String>, ActionSpaceError> {
    let scenes = u64::from(cfg.train_scenes) + u64::from(cfg.eval_scenes);
    let mut receptacles = BTreeSet::new();
    let mut articulated = BTreeSet::new();
    for i in 0..scenes {
        let seed = cfg.scene_seed_base + i;
        let scene = crate::scene::generate_scene(seed).map_err(|e| ActionSpaceError {
            seed,
            reason: e.to_string(),
        })?;
        for r in &scene.receptacles {
            receptacles.insert(r.name.clone());
            if r.articulated {
                articulated.insert(r.name.clone());
            }
        }
    }
    let mut objects = BTreeSet::new();
    for c in CATEGORIES {
        for colour in c.colours {
            objects.insert(format!("{colour} {}", c.name));
            for size in [Size::Small, Size::Large] {
                objects.insert(format!("{} {colour} {}", size.as_str(), c.name));
            }
        }
    }
    let mut out = BTreeSet::new();
    for r in &receptacles {
        out.insert(format!("nav({r})"));
        out.insert(format!("place({r})"));
        let q = Question::TargetOnReceptacle {
            receptacle: r.clone(),
        };
        out.insert(format!("ask({})", q.to_text()));
    }
    for r in &articulated {
        out.insert(format!("open({r})"));
        out.insert(format!("close({r})"));
    }
    for o in &objects {
        out.insert(format!("pick({o})"));
        let named = crate::question::parse_phrase(o, &[]);
        out.insert(format!(
            "ask({})",
            Question::IsInstanceTarget(named.clone()).to_text()
        ));
        out.insert(format!(
            "ask({})",
            Question::IsInstanceClutter(named).to_text()
        ));
    }
    for size in [Size::Small, Size::Large] {
        out.insert(format!("ask({})", Question::TargetIsSize(size).to_text()));
    }
    for c in CATEGORIES {
        let p = ObjectPhrase {
            category: Some(c.name),
            ..Default::default()
        };
        for q in [
            Question::WhereIs(p.clone()),
            Question::WhatColour(p.clone()),
            Question::Describe(p.clone()),
            Question::AreCategoryClutter(p.clone()),
            Question::WhichReceptacle(p.clone()),
        ] {
            out.insert(format!("ask({})", q.to_text()));
        }
    }
    out.insert("stop()".to_string());
    Ok(out.into_iter().collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn covers_what_an_episode_offers_for_skills_and_is_deterministic() {
        let cfg = SimConfig::default();
        let all = global_actions(&cfg).unwrap();
        assert_eq!(all, global_actions(&cfg).unwrap());
        let set: BTreeSet<&String> = all.iter().collect();
        let eps = crate::generate_episodes(crate::Split::Train, 20, 7, &cfg).unwrap();
        for spec in &eps {
            let env = crate::Env::new(spec, &cfg).unwrap();
            for a in env.valid_actions() {
                if a.starts_with("nav(") || a.starts_with("open(") || a.starts_with("place(") {
                    assert!(set.contains(&a), "{a} missing from the global action space");
                }
            }
            // The expert's first move is expressible.
            let first = env.expert_action();
            if first.starts_with("nav(") {
                assert!(set.contains(&first), "{first}");
            }
        }
        assert!(all.len() > 100 && all.len() < 5000, "{}", all.len());
    }
}
