//! One episode being played: skills with preconditions, partial observability, the
//! question protocol with the judge, reward (eq. 3), subgoals and metrics.

mod build;
mod skills;

use std::collections::BTreeMap;
use std::sync::Arc;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::catalog::{category, colour_rgb};
use crate::config::SimConfig;
use crate::episode::{EpisodeSpec, Goal, Split, TaskType};
use crate::judge::{
    Hypothesis, JudgeContext, OracleObject, OracleState, QaTurn, Slot, SlotKind, TargetMeta,
    Verdict,
};
use crate::oracle::{evaluate, preposition};
use crate::physics::{settle_cached, Drop, Occluders};
use crate::scene::{generate_scene, Scene, SceneError, Storage};
use crate::solver::{compute_k, SolveError};
use crate::world::{Camera, World, WorldObject};

/// Errors turning an episode spec into a playable env.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum EnvBuildError {
    #[error("scene {scene_seed} cannot be built: {source}")]
    Scene { scene_seed: u64, source: SceneError },
    #[error("{field}: unknown receptacle {name:?} (scene {scene_seed} has: {known})")]
    UnknownReceptacle {
        field: String,
        name: String,
        scene_seed: u64,
        known: String,
    },
    #[error("objects[{index}]: unknown category {category:?}")]
    UnknownCategory { index: usize, category: String },
    #[error("objects[{index}]: a {category} does not come in {colour:?}")]
    UnknownColour {
        index: usize,
        category: String,
        colour: String,
    },
    #[error("goals[{goal}]: unknown object index {index} (the episode has {count} objects)")]
    UnknownObject {
        goal: usize,
        index: usize,
        count: usize,
    },
    #[error("goals[{goal}]: {reason}")]
    BadGoal { goal: usize, reason: String },
    #[error("objects on {receptacle:?} do not fit on its surface")]
    NoSpace { receptacle: String },
    #[error("objects {a} and {b} on {receptacle:?} look identical (same name {name:?})")]
    Indistinguishable {
        receptacle: String,
        name: String,
        a: usize,
        b: usize,
    },
    #[error("K cannot be computed: {0}")]
    Solve(#[from] SolveError),
    #[error("the file says k = {stored} but the episode's K is {computed}")]
    KMismatch { stored: u32, computed: u32 },
}

/// Additive parts of one step's reward (signed).
#[derive(Serialize, Deserialize, Clone, Copy, Debug, Default, PartialEq)]
pub struct RewardTerms {
    pub success: f32,
    pub subgoal: f32,
    pub useful: f32,
    pub over_budget: f32,
    pub step: f32,
}

impl RewardTerms {
    pub fn total(&self) -> f32 {
        self.success + self.subgoal + self.useful + self.over_budget + self.step
    }
}

/// The result of one completed step.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct StepOutcome {
    pub reward: f32,
    pub terms: RewardTerms,
    pub done: bool,
    pub truncated: bool,
    pub success: bool,
    /// The user's answer when the step was a question.
    pub answer: Option<String>,
    /// False for an unparseable action or one whose preconditions failed (a no-op).
    pub valid: bool,
    /// What happened, for people ("picked red cup", "invalid: not holding anything").
    pub message: String,
    /// Base motion in the previous base frame: dx, dy (m), dyaw (rad).
    pub egomotion: [f32; 3],
}

#[derive(Debug)]
pub enum StepResult {
    Done(StepOutcome),
    /// A question: answer it with a judge and call `Env::complete_ask`.
    NeedsJudge(Box<JudgeContext>),
}

/// Robot proprioception.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq)]
pub struct Proprio {
    /// Spot arm joint angles (rad), 6 arm joints + gripper.
    pub joint_positions: [f32; 7],
    pub holding: bool,
    /// Base egomotion of the last step: dx, dy (m, previous base frame), dyaw (rad).
    pub egomotion: [f32; 3],
}

const STOWED_JOINTS: [f32; 7] = [0.0, -3.1, 3.1, 0.0, 0.0, 0.0, 0.0];
const CARRY_JOINTS: [f32; 7] = [0.0, -2.2, 2.0, 0.0, 0.6, 0.0, 0.6];

/// Per-episode metrics (paper: SR, ARS, QR).
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct EpisodeMetrics {
    pub episode_id: String,
    pub split: Split,
    pub task_type: TaskType,
    pub success: bool,
    pub k: u32,
    pub budget: u32,
    pub questions: u32,
    /// Questions the exact oracle found useful (relevant), and the rest.
    pub q_relevant: u32,
    pub q_irrelevant: u32,
    /// Questions the episode's judge (maybe an LLM) called useful.
    pub judged_useful: u32,
    pub ars: f32,
    /// (q_relevant + q_irrelevant) / max(K, 1): a K = 0 episode counts its questions.
    pub qr: f32,
    pub steps: u32,
    pub invalid_actions: u32,
    pub subgoals_achieved: u32,
    pub subgoals_total: u32,
    pub episode_return: f32,
    pub truncated: bool,
}

#[derive(Clone, Debug, PartialEq)]
enum SubgoalKind {
    /// Arrive at the receptacle where target `i` starts, before picking it.
    NavTo(usize),
    /// Arrive at target `i`'s goal receptacle while holding it.
    NavGoal(usize),
    Open(usize),
    Pick(usize),
    Place(usize),
}

#[derive(Clone, Debug)]
struct Subgoal {
    kind: SubgoalKind,
    achieved: bool,
}

/// A parsed skill call.
#[derive(Clone, Debug, PartialEq)]
pub enum Action {
    Nav(String),
    Pick(String),
    Place(String),
    Open(String),
    Close(String),
    Ask(String),
    Stop,
}

/// Parses `name(argument)`; None if it is not a skill call.
pub fn parse_action(text: &str) -> Option<Action> {
    let text = text.trim();
    let open = text.find('(')?;
    let close = text.rfind(')')?;
    if close < open || !text[close + 1..].trim().is_empty() {
        return None;
    }
    let name = text[..open].trim().to_lowercase();
    let arg = text[open + 1..close]
        .trim()
        .trim_matches(|c| c == '"' || c == '\'')
        .trim();
    let arg_lower = arg.to_lowercase();
    let arg_name = arg_lower
        .strip_prefix("the ")
        .unwrap_or(&arg_lower)
        .to_string();
    let needs_arg = |a: Action| if arg.is_empty() { None } else { Some(a) };
    match name.as_str() {
        "nav" | "navigate" | "go_to" => needs_arg(Action::Nav(arg_name)),
        "pick" => needs_arg(Action::Pick(arg_name)),
        "place" => needs_arg(Action::Place(arg_name)),
        "open" => needs_arg(Action::Open(arg_name)),
        "close" => needs_arg(Action::Close(arg_name)),
        "ask" | "ask_question" => needs_arg(Action::Ask(arg.to_string())),
        "stop" | "done" if arg.is_empty() => Some(Action::Stop),
        _ => None,
    }
}

/// One episode being played.
#[derive(Clone)]
pub struct Env {
    spec: EpisodeSpec,
    cfg: SimConfig,
    world: World,
    occluders: Arc<Occluders>,
    seen: Vec<bool>,
    at: Option<usize>,
    oracle: OracleState,
    /// Goal receptacle per object (its start receptacle when it should not move).
    goal_of: Vec<usize>,
    start_of: Vec<usize>,
    k: u32,
    budget: u32,
    subgoals: Vec<Subgoal>,
    steps: u32,
    questions: u32,
    q_relevant: u32,
    q_irrelevant: u32,
    judged_useful: u32,
    invalid_actions: u32,
    episode_return: f32,
    done: bool,
    truncated: bool,
    success: bool,
    pending_question: Option<String>,
    history: Vec<QaTurn>,
    last_answer: Option<String>,
    last_message: String,
    egomotion: [f32; 3],
}

impl std::fmt::Debug for Env {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Env")
            .field("episode_id", &self.spec.episode_id)
            .field("steps", &self.steps)
            .finish()
    }
}

impl Env {
    pub fn spec(&self) -> &EpisodeSpec {
        &self.spec
    }
    pub fn instruction(&self) -> &str {
        &self.spec.instruction
    }
    pub fn world(&self) -> &World {
        &self.world
    }
    pub fn k(&self) -> u32 {
        self.k
    }
    pub fn budget(&self) -> u32 {
        self.budget
    }
    pub fn is_done(&self) -> bool {
        self.done
    }
    pub fn steps(&self) -> u32 {
        self.steps
    }
    pub fn oracle_state(&self) -> &OracleState {
        &self.oracle
    }
    pub fn history(&self) -> &[QaTurn] {
        &self.history
    }
    pub fn seen(&self, object: usize) -> bool {
        self.seen.get(object).copied().unwrap_or(false)
    }
    /// Receptacle index the robot stands at.
    pub fn at(&self) -> Option<usize> {
        self.at
    }
    /// Goal receptacle index of each object (privileged; the expert uses it).
    pub fn goal_of(&self) -> &[usize] {
        &self.goal_of
    }
    pub fn start_of(&self) -> &[usize] {
        &self.start_of
    }

    /// Objects whose identity or state the task depends on (privileged): candidates of
    /// fetch goals, everything on a clutter source, every object that must move.
    pub fn relevant_objects(&self) -> Vec<usize> {
        let mut out: Vec<usize> = Vec::new();
        for slot in &self.oracle.slots {
            for h in &slot.hypotheses {
                if let Hypothesis::Instance(id) = h {
                    out.push(*id as usize);
                }
            }
            if slot.kind == SlotKind::Clutter {
                out.extend(
                    self.oracle
                        .objects
                        .iter()
                        .filter(|o| o.category == slot.category)
                        .map(|o| o.id as usize)
                        .filter(|&i| self.clutter_source_holds(i)),
                );
            }
        }
        out.extend((0..self.goal_of.len()).filter(|&i| self.goal_of[i] != self.start_of[i]));
        out.sort_unstable();
        out.dedup();
        out
    }

    fn clutter_source_holds(&self, object: usize) -> bool {
        self.spec.goals.iter().any(|g| match g {
            Goal::Clutter { source, .. } => self.spec.objects[object].receptacle == *source,
            _ => false,
        })
    }

    fn camera_forward_basis(&self) -> ([f32; 3], [f32; 3], [f32; 3]) {
        let f = self.world.camera.forward();
        let yaw = self.world.camera.yaw_rad;
        let left = [-yaw.sin(), yaw.cos(), 0.0];
        let up = [
            f[1] * left[2] - f[2] * left[1],
            f[2] * left[0] - f[0] * left[2],
            f[0] * left[1] - f[1] * left[0],
        ];
        (f, left, up)
    }

    fn object_visible(&self, i: usize) -> bool {
        let o = &self.world.objects[i];
        if o.held {
            return false;
        }
        let eye = self.world.camera.eye_m;
        let (f, left, up) = self.camera_forward_basis();
        let tan_h = (self.cfg.hfov_deg.to_radians() / 2.0).tan();
        let tan_v = tan_h * self.cfg.aspect_h_over_w;
        let open: Vec<bool> = self.world.receptacles.iter().map(|r| r.is_open).collect();
        let [px, py, pz] = o.position_m;
        let [hx, hy, hz] = o.half_extents_m;
        let (s, c) = o.yaw_rad.sin_cos();
        let corner = |ax: f32, ay: f32| {
            [
                px + c * ax * hx - s * ay * hy,
                py + s * ax * hx + c * ay * hy,
                pz + 0.8 * hz,
            ]
        };
        let samples = [
            [px, py, pz + 0.8 * hz],
            [px, py, pz],
            corner(0.7, 0.7),
            corner(-0.7, 0.7),
            corner(0.7, -0.7),
            corner(-0.7, -0.7),
        ];
        let max_d = self.cfg.max_view_distance_m;
        samples.iter().any(|p| {
            let v = [p[0] - eye[0], p[1] - eye[1], p[2] - eye[2]];
            let dot = |a: [f32; 3]| a[0] * v[0] + a[1] * v[1] + a[2] * v[2];
            let depth = dot(f);
            if depth <= 0.05 || dot(v) > max_d * max_d {
                return false;
            }
            if (dot(left) / depth).abs() > tan_h || (dot(up) / depth).abs() > tan_v {
                return false;
            }
            self.occluders.clear_line(eye, *p, &open)
        })
    }

    /// Ray casts for objects not yet seen (only when the view changed).
    fn update_seen(&mut self) {
        for i in 0..self.seen.len() {
            if !self.seen[i] && self.object_visible(i) {
                self.seen[i] = true;
            }
        }
    }

    /// The visibility set from the current camera pose.
    pub fn visible_objects(&self) -> Vec<u32> {
        (0..self.world.objects.len())
            .filter(|&i| self.object_visible(i))
            .map(|i| i as u32)
            .collect()
    }

    pub fn proprio(&self) -> Proprio {
        let holding = self.world.holding.is_some();
        Proprio {
            joint_positions: if holding { CARRY_JOINTS } else { STOWED_JOINTS },
            holding,
            egomotion: self.egomotion,
        }
    }

    fn receptacle_index(&self, name: &str) -> Option<usize> {
        self.world.receptacles.iter().position(|r| r.name == name)
    }

    /// Needs to be open before reaching inside.
    fn accessible(&self, ri: usize) -> bool {
        let r = &self.world.receptacles[ri];
        !r.articulated || r.is_open
    }

    /// The receptacles' names, in the world's order.
    pub fn receptacle_names(&self) -> Vec<&str> {
        self.world
            .receptacles
            .iter()
            .map(|r| r.name.as_str())
            .collect()
    }

    /// Every skill over known receptacles and seen objects, plus the nine templates
    /// filled from what has been seen, plus `stop()`.
    pub fn valid_actions(&self) -> Vec<String> {
        let mut out = Vec::new();
        let recs = self.receptacle_names();
        for r in &recs {
            out.push(format!("nav({r})"));
        }
        let mut seen_names: Vec<&str> = Vec::new();
        let mut seen_cats: Vec<&str> = Vec::new();
        for (i, o) in self.world.objects.iter().enumerate() {
            if self.seen[i] {
                seen_names.push(&o.name);
                seen_cats.push(&o.category);
            }
        }
        seen_names.sort_unstable();
        seen_names.dedup();
        seen_cats.sort_unstable();
        seen_cats.dedup();
        for n in &seen_names {
            out.push(format!("pick({n})"));
        }
        for r in &recs {
            out.push(format!("place({r})"));
        }
        for r in self.world.receptacles.iter().filter(|r| r.articulated) {
            out.push(format!("open({})", r.name));
            out.push(format!("close({})", r.name));
        }
        let mut questions: Vec<String> = Vec::new();
        for r in &recs {
            questions.push(
                crate::question::Question::TargetOnReceptacle {
                    receptacle: r.to_string(),
                }
                .to_text(),
            );
        }
        for size in [crate::catalog::Size::Small, crate::catalog::Size::Large] {
            questions.push(crate::question::Question::TargetIsSize(size).to_text());
        }
        for (i, o) in self.world.objects.iter().enumerate() {
            if !self.seen[i] {
                continue;
            }
            let rec = self.world.receptacles[self.start_of[i]].name.clone();
            for mask in 1u8..8 {
                let p = crate::question::ObjectPhrase {
                    category: category(&o.category).map(|c| c.name),
                    colour: if mask & 1 != 0 {
                        crate::catalog::colour_from_word(&o.colour)
                    } else {
                        None
                    },
                    size: (mask & 2 != 0).then_some(o.size),
                    receptacle: (mask & 4 != 0).then(|| rec.clone()),
                };
                questions.push(crate::question::Question::IsInstanceTarget(p).to_text());
            }
            let named = crate::question::parse_phrase(&o.name, &[]);
            questions.push(crate::question::Question::IsInstanceClutter(named.clone()).to_text());
            questions.push(crate::question::Question::WhichReceptacle(named).to_text());
        }
        for c in &seen_cats {
            let p = crate::question::ObjectPhrase {
                category: category(c).map(|c| c.name),
                ..Default::default()
            };
            questions.push(crate::question::Question::WhereIs(p.clone()).to_text());
            questions.push(crate::question::Question::WhatColour(p.clone()).to_text());
            questions.push(crate::question::Question::Describe(p.clone()).to_text());
            questions.push(crate::question::Question::AreCategoryClutter(p.clone()).to_text());
            questions.push(crate::question::Question::IsInstanceClutter(p.clone()).to_text());
            questions.push(crate::question::Question::WhichReceptacle(p).to_text());
        }
        let mut unique = std::collections::BTreeSet::new();
        for q in questions {
            if unique.insert(q.clone()) {
                out.push(format!("ask({q})"));
            }
        }
        out.push("stop()".to_string());
        out
    }

    /// Text view of what the agent knows: receptacles with the objects seen on them.
    pub fn observation_text(&self) -> String {
        let mut s = format!("Instruction: {}\n", self.spec.instruction);
        let names: Vec<&str> = self
            .world
            .receptacles
            .iter()
            .map(|r| r.name.as_str())
            .collect();
        s.push_str(&format!("Receptacles: [{}]\n", names.join(", ")));
        s.push_str("Receptacles with objects seen:\n");
        for (ri, r) in self.world.receptacles.iter().enumerate() {
            let objs: Vec<&str> = self
                .world
                .objects
                .iter()
                .enumerate()
                .filter(|(i, o)| self.seen[*i] && !o.held && o.receptacle == ri)
                .map(|(_, o)| o.name.as_str())
                .collect();
            if !objs.is_empty() {
                let state = if r.articulated {
                    if r.is_open {
                        " (open)"
                    } else {
                        " (closed)"
                    }
                } else {
                    ""
                };
                s.push_str(&format!("  {}{state}: [{}]\n", r.name, objs.join(", ")));
            }
        }
        let at = self.at.map_or("nowhere in particular".to_string(), |ri| {
            format!("the {}", self.world.receptacles[ri].name)
        });
        s.push_str(&format!("Robot at: {at}\n"));
        let holding = self.world.holding.map_or("nothing".to_string(), |h| {
            self.world.objects[h as usize].name.clone()
        });
        s.push_str(&format!("Holding: {holding}\n"));
        if let Some(a) = &self.last_answer {
            s.push_str(&format!("Last answer: {a}\n"));
        }
        s.push_str(&format!("Questions asked: {}\n", self.questions));
        s
    }

    pub fn last_message(&self) -> &str {
        &self.last_message
    }

    pub fn metrics(&self) -> EpisodeMetrics {
        let success = self.success;
        let ars = crate::score::ars(success, self.k, self.q_relevant, self.q_irrelevant) as f32;
        EpisodeMetrics {
            episode_id: self.spec.episode_id.clone(),
            split: self.spec.split,
            task_type: self.spec.task_type,
            success,
            k: self.k,
            budget: self.budget,
            questions: self.questions,
            q_relevant: self.q_relevant,
            q_irrelevant: self.q_irrelevant,
            judged_useful: self.judged_useful,
            ars,
            qr: crate::score::question_ratio(self.questions, self.k) as f32,
            steps: self.steps,
            invalid_actions: self.invalid_actions,
            subgoals_achieved: self.subgoals.iter().filter(|s| s.achieved).count() as u32,
            subgoals_total: self.subgoals.len() as u32,
            episode_return: self.episode_return,
            truncated: self.truncated,
        }
    }

    /// True when the robot stands at a receptacle that holds `object` and can see into it.
    pub fn can_reach(&self, ri: usize) -> bool {
        self.at == Some(ri) && self.accessible(ri)
    }
}

// Actors move envs between threads.
const _: fn() = || {
    fn assert_send_sync<T: Send + Sync>() {}
    assert_send_sync::<Env>();
};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_skill_calls_and_rejects_the_rest() {
        assert_eq!(
            parse_action("nav(kitchen counter)"),
            Some(Action::Nav("kitchen counter".into()))
        );
        assert_eq!(
            parse_action("  Navigate( the Sofa ) "),
            Some(Action::Nav("sofa".into()))
        );
        assert_eq!(
            parse_action("pick(\"red cup\")"),
            Some(Action::Pick("red cup".into()))
        );
        assert_eq!(
            parse_action("ask(Is the red cup (the big one) the target object?)"),
            Some(Action::Ask(
                "Is the red cup (the big one) the target object?".into()
            ))
        );
        assert_eq!(
            parse_action("ask_question(\"Where is the cup located?\")"),
            Some(Action::Ask("Where is the cup located?".into()))
        );
        assert_eq!(parse_action("stop()"), Some(Action::Stop));
        assert_eq!(parse_action("done()"), Some(Action::Stop));
        for bad in [
            "",
            "stop",
            "pick()",
            "fly(sofa)",
            "nav(sofa) now",
            "stop(now)",
            ")(",
        ] {
            assert_eq!(parse_action(bad), None, "{bad:?}");
        }
    }

    #[test]
    fn budget_modes_add_to_k() {
        use crate::config::BudgetMode;
        assert_eq!(BudgetMode::K.budget(3), 3);
        assert_eq!(BudgetMode::KPlus1.budget(3), 4);
        assert_eq!(BudgetMode::KPlus2.budget(3), 5);
        assert_eq!(BudgetMode::KPlus4.budget(3), 7);
        let cfg: SimConfig = serde_json::from_str(r#"{"budget":"k+2","max_steps":40}"#).unwrap();
        assert_eq!(
            (cfg.budget, cfg.max_steps, cfg.reward.success),
            (BudgetMode::KPlus2, 40, 10.0)
        );
        assert!(serde_json::from_str::<SimConfig>(r#"{"budgett":"k"}"#).is_err());
    }
}
