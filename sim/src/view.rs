//! What the policy is shown besides its frame, and whose actions a warm start clones:
//! the episode's valid actions (filtered to the configured skills and the task rooms),
//! optional text lines (seen objects, the robot's state, the search queue), and the
//! non-privileged explorer expert. One code path for the in-process learner, the
//! actors (which put all of it on the wire) and checkpoint evaluation.

use crate::config::SimConfig;
pub use crate::config::{Expert, ViewConfig};
use crate::env::Env;
use crate::generate::task_receptacle;

/// One episode's view state: the receptacles the robot has been at, and what the last
/// step failed to do.
#[derive(Debug, Clone, Default)]
pub struct EpisodeView {
    visited: Vec<bool>,
    at: Option<usize>,
    did_nothing: Option<String>,
}

impl EpisodeView {
    /// A fresh view of `env`'s episode (call again after every reset).
    pub fn new(env: &Env) -> Self {
        Self {
            visited: vec![false; env.world().receptacles.len()],
            at: env.at(),
            did_nothing: None,
        }
    }

    /// Records where the robot stands after a step, and why the step did nothing if it
    /// did nothing.
    pub fn after_step(&mut self, env: &Env) {
        let message = env.last_message();
        self.did_nothing = if let Some(why) = message.strip_prefix("invalid: ") {
            Some(why.to_owned())
        } else if message.starts_with("navigated to") && env.at().is_some() && env.at() == self.at {
            Some("already there".to_owned())
        } else {
            None
        };
        self.at = env.at();
        if let Some(ri) = env.at() {
            if let Some(v) = self.visited.get_mut(ri) {
                *v = true;
            }
        }
    }

    fn visited(&self, ri: usize) -> bool {
        self.visited.get(ri).copied().unwrap_or(false)
    }

    /// The valid actions shown to the policy: the env's, with the configured skills,
    /// leaving out actions that name receptacles outside the task rooms.
    pub fn actions(env: &Env, cfg: &SimConfig) -> Vec<String> {
        let gen = &cfg.generation;
        let prefixes = &cfg.view.action_prefixes;
        let receptacles = &env.world().receptacles;
        let (inside, outside): (Vec<&str>, Vec<&str>) = (
            receptacles
                .iter()
                .filter(|r| task_receptacle(r.room, gen))
                .map(|r| r.name.as_str())
                .collect(),
            receptacles
                .iter()
                .filter(|r| !task_receptacle(r.room, gen))
                .map(|r| r.name.as_str())
                .collect(),
        );
        // "table" outside must not drop "coffee table" inside.
        let names_other_room = |action: &str| {
            outside.iter().any(|o| {
                action.contains(o) && !inside.iter().any(|i| i.contains(o) && action.contains(i))
            })
        };
        env.valid_actions()
            .into_iter()
            .filter(|a| prefixes.is_empty() || prefixes.iter().any(|p| a.starts_with(p)))
            .filter(|a| !names_other_room(a))
            .collect()
    }

    /// The text shown after the frame, if any line is configured.
    pub fn text(&self, env: &Env, cfg: &SimConfig) -> Option<String> {
        let v = &cfg.view;
        let lines: Vec<String> = [
            v.perception_text.then(|| perception(env)),
            v.state_text.then(|| robot_state(env)),
            v.search_text.then(|| self.not_searched(env, cfg)),
            self.did_nothing
                .as_ref()
                .filter(|_| v.outcome_text)
                .map(|why| format!("That did nothing: {}.", why.replace('"', ""))),
        ]
        .into_iter()
        .flatten()
        .collect();
        (!lines.is_empty()).then(|| lines.join("\n"))
    }

    /// The configured expert's action now.
    pub fn expert_action(&self, env: &Env, cfg: &SimConfig) -> String {
        match cfg.view.expert {
            Expert::Privileged => env.expert_action(),
            Expert::Explorer => self.explorer_action(env, cfg),
        }
    }

    /// [`Expert::Explorer`]'s action now, whatever the config names.
    pub fn explorer_action(&self, env: &Env, cfg: &SimConfig) -> String {
        let world = env.world();
        let relevant = env.relevant_objects();
        let found = if cfg.view.search_all_relevant {
            relevant.iter().all(|&i| env.seen(i))
        } else {
            relevant.iter().any(|&i| env.seen(i))
        };
        if world.holding.is_some() || found {
            return env.expert_action();
        }
        for ri in search_order(env, cfg) {
            let r = &world.receptacles[ri];
            if env.at() == Some(ri) {
                if r.articulated && !r.is_open {
                    return format!("open({})", r.name);
                }
                continue;
            }
            if !self.visited(ri) {
                return format!("nav({})", r.name);
            }
        }
        env.expert_action()
    }

    /// "Not searched yet: tv stand, armchair." (or "nothing"): the explorer's queue.
    fn not_searched(&self, env: &Env, cfg: &SimConfig) -> String {
        let names: Vec<&str> = search_order(env, cfg)
            .into_iter()
            .filter(|&ri| !self.visited(ri) && env.at() != Some(ri))
            .map(|ri| env.world().receptacles[ri].name.as_str())
            .collect();
        if names.is_empty() {
            "Not searched yet: nothing.".to_owned()
        } else {
            format!("Not searched yet: {}.", names.join(", "))
        }
    }
}

/// The task room's receptacles in the order the explorer searches them: the source a
/// clutter instruction names, then open surfaces, then (where `open(` is allowed)
/// containers.
fn search_order(env: &Env, cfg: &SimConfig) -> Vec<usize> {
    let world = env.world();
    let prefixes = &cfg.view.action_prefixes;
    let in_room: Vec<usize> = (0..world.receptacles.len())
        .filter(|&ri| task_receptacle(world.receptacles[ri].room, &cfg.generation))
        .collect();
    let may_open = prefixes.is_empty() || prefixes.iter().any(|p| p == "open(");
    let surfaces = in_room
        .iter()
        .filter(|&&ri| !world.receptacles[ri].articulated);
    let containers = in_room
        .iter()
        .filter(|&&ri| may_open && world.receptacles[ri].articulated);
    // Not privileged: the instruction says where the clutter is.
    let source = env.spec().goals.iter().find_map(|g| match g {
        crate::Goal::Clutter { source, .. } => in_room
            .iter()
            .copied()
            .find(|&ri| world.receptacles[ri].name == *source),
        _ => None,
    });
    source
        .into_iter()
        .chain(
            surfaces
                .chain(containers)
                .copied()
                .filter(|&ri| Some(ri) != source),
        )
        .collect()
}

/// "Seen: red cup on the sofa, blue cup on the sofa": the objects seen so far,
/// where they lie now (held ones leave the list). Names follow a space, so they
/// are the same tokens as in the instruction and the actions.
fn perception(env: &Env) -> String {
    let world = env.world();
    let seen: Vec<String> = world
        .objects
        .iter()
        .enumerate()
        .filter(|(i, o)| env.seen(*i) && !o.held)
        .map(|(_, o)| format!("{} on the {}", o.name, world.receptacles[o.receptacle].name))
        .collect();
    if seen.is_empty() {
        "Seen: nothing".to_owned()
    } else {
        format!("Seen: {}", seen.join(", "))
    }
}

/// "You are at the sofa, holding red cup.": where the robot stands and what it
/// holds, names after a space as in [`perception`].
fn robot_state(env: &Env) -> String {
    let world = env.world();
    let at = env.at().map_or_else(
        || "at no receptacle".to_owned(),
        |ri| format!("at the {}", world.receptacles[ri].name),
    );
    let holding = world
        .holding
        .map_or("nothing", |h| world.objects[h as usize].name.as_str());
    format!("You are {at}, holding {holding}.")
}

/// The action space as a lookup: action string → its index in `actions`
/// ([`crate::action_space::global_actions`]), for putting actions on the wire.
#[derive(Debug, Clone, Default)]
pub struct ActionIndex {
    index: std::collections::HashMap<String, u32>,
}

impl ActionIndex {
    pub fn new(actions: &[String]) -> Self {
        Self {
            index: actions
                .iter()
                .enumerate()
                .map(|(i, a)| (a.clone(), i as u32))
                .collect(),
        }
    }
    pub fn get(&self, action: &str) -> Option<u32> {
        self.index.get(action).copied()
    }
    pub fn len(&self) -> usize {
        self.index.len()
    }
    pub fn is_empty(&self) -> bool {
        self.index.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small_world() -> SimConfig {
        let mut cfg = SimConfig::default();
        cfg.generation.task_types = vec![
            crate::TaskType::NoAmbiguity,
            crate::TaskType::Attribute,
            crate::TaskType::Size,
        ];
        cfg.generation.max_rooms = 1;
        cfg.generation.open_surfaces_only = true;
        cfg.generation.max_k = 1;
        cfg.view.action_prefixes = vec!["nav(".into(), "pick(".into(), "place(".into()];
        cfg
    }

    #[test]
    fn every_shown_action_and_expert_label_is_in_the_action_space() {
        let cfg = small_world();
        let space = crate::action_space::global_actions(&cfg).unwrap();
        let index = ActionIndex::new(&space);
        let pool = crate::generate_episodes(crate::Split::Train, 6, 3, &cfg).unwrap();
        for spec in &pool {
            let mut env = Env::new(spec, &cfg).unwrap();
            let mut view = EpisodeView::new(&env);
            for _ in 0..cfg.max_steps {
                if env.is_done() {
                    break;
                }
                let shown = EpisodeView::actions(&env, &cfg);
                assert!(!shown.is_empty());
                for a in &shown {
                    assert!(index.get(a).is_some(), "{a} is not in the action space");
                    assert!(cfg.view.action_prefixes.iter().any(|p| a.starts_with(p)));
                }
                let expert = view.expert_action(&env, &cfg);
                assert!(index.get(&expert).is_some(), "{expert}");
                env.step_with_oracle(&expert);
                view.after_step(&env);
            }
            assert!(
                env.metrics().success,
                "the explorer failed {}",
                spec.episode_id
            );
        }
    }

    #[test]
    fn with_every_task_type_in_two_rooms_the_expert_stays_in_the_shown_actions() {
        // Clutter and preference drafts fell back to receptacles outside the task rooms
        // ("kitchen counter"), and the learner stopped on the label.
        let mut cfg = SimConfig::default();
        cfg.generation.max_rooms = 2;
        cfg.generation.max_k = 7;
        cfg.generation.max_targets = 2;
        for split in [crate::Split::Train, crate::Split::UnseenTasks] {
            for spec in &crate::generate_episodes(split, 280, 7, &cfg).unwrap() {
                let mut env = Env::new(spec, &cfg).unwrap();
                let mut view = EpisodeView::new(&env);
                while !env.is_done() {
                    let expert = view.expert_action(&env, &cfg);
                    let shown = EpisodeView::actions(&env, &cfg);
                    assert!(
                        shown.contains(&expert),
                        "{} ({:?}): {expert} is not shown",
                        spec.episode_id,
                        spec.task_type
                    );
                    env.step_with_oracle(&expert);
                    view.after_step(&env);
                }
            }
        }
    }

    #[test]
    fn the_explorer_searches_the_clutter_source_the_instruction_names_first() {
        let mut cfg = SimConfig::default();
        cfg.generation.task_types = vec![crate::TaskType::CleanClutter];
        let mut searched = 0;
        for spec in &crate::generate_episodes(crate::Split::Train, 16, 4, &cfg).unwrap() {
            let Some(crate::Goal::Clutter { source, .. }) = spec.goals.first() else {
                panic!("{spec:?}");
            };
            let env = Env::new(spec, &cfg).unwrap();
            let at_source = env.at().map(|ri| &env.world().receptacles[ri].name) == Some(source);
            // With clutter in view the explorer hands over to the expert.
            let in_view = env.relevant_objects().into_iter().any(|i| env.seen(i));
            if at_source || in_view {
                continue;
            }
            let first = EpisodeView::new(&env).expert_action(&env, &cfg);
            assert_eq!(first, format!("nav({source})"), "{}", spec.instruction);
            searched += 1;
        }
        assert!(searched > 0);
    }

    #[test]
    fn searching_for_every_relevant_object_follows_the_search_order_and_succeeds() {
        // After the first object the privileged expert walked straight to the others.
        let mut cfg = SimConfig::default();
        cfg.generation.task_types = vec![crate::TaskType::Preference];
        cfg.view.search_all_relevant = true;
        let (mut searched, mut after_first) = (0, 0);
        for spec in &crate::generate_episodes(crate::Split::Train, 24, 5, &cfg).unwrap() {
            let mut env = Env::new(spec, &cfg).unwrap();
            let mut view = EpisodeView::new(&env);
            while !env.is_done() {
                let action = view.expert_action(&env, &cfg);
                let relevant = env.relevant_objects();
                let some_seen = relevant.iter().any(|&i| env.seen(i));
                if !relevant.iter().all(|&i| env.seen(i)) && env.world().holding.is_none() {
                    let next = search_order(&env, &cfg)
                        .into_iter()
                        .find(|&ri| !view.visited(ri) && env.at() != Some(ri));
                    let opening = action.starts_with("open(");
                    if let (Some(ri), false) = (next, opening) {
                        let r = &env.world().receptacles[ri].name;
                        assert_eq!(action, format!("nav({r})"), "{}", spec.episode_id);
                        searched += 1;
                        after_first += usize::from(some_seen);
                    }
                }
                env.step_with_oracle(&action);
                view.after_step(&env);
            }
            assert!(env.metrics().success, "{}", spec.episode_id);
        }
        // Some of those steps came after the first object was seen.
        assert!(searched > 0 && after_first > 0, "{searched} {after_first}");
    }

    #[test]
    fn text_lines_follow_the_config() {
        let mut cfg = small_world();
        let spec = &crate::generate_episodes(crate::Split::Train, 1, 0, &cfg).unwrap()[0];
        let env = Env::new(spec, &cfg).unwrap();
        let view = EpisodeView::new(&env);
        assert_eq!(view.text(&env, &cfg), None);
        cfg.view.state_text = true;
        cfg.view.perception_text = true;
        let text = view.text(&env, &cfg).unwrap();
        assert!(text.starts_with("Seen: "), "{text}");
        assert!(text.contains("holding nothing"), "{text}");
    }

    #[test]
    fn the_outcome_line_says_why_a_step_did_nothing_and_only_then() {
        let mut cfg = small_world();
        cfg.view.outcome_text = true;
        let spec = &crate::generate_episodes(crate::Split::Train, 1, 0, &cfg).unwrap()[0];
        let mut env = Env::new(spec, &cfg).unwrap();
        let mut view = EpisodeView::new(&env);
        assert_eq!(view.text(&env, &cfg), None);
        env.step_with_oracle("place(nowhere)");
        view.after_step(&env);
        let text = view.text(&env, &cfg).unwrap();
        assert_eq!(text, "That did nothing: not holding anything.");
        let nav = EpisodeView::actions(&env, &cfg)
            .into_iter()
            .find(|a| a.starts_with("nav("))
            .unwrap();
        env.step_with_oracle(&nav);
        view.after_step(&env);
        assert_eq!(view.text(&env, &cfg), None, "a nav that moved");
        env.step_with_oracle(&nav);
        view.after_step(&env);
        assert_eq!(
            view.text(&env, &cfg).as_deref(),
            Some("That did nothing: already there.")
        );
        cfg.view.outcome_text = false;
        assert_eq!(view.text(&env, &cfg), None);
    }
}
