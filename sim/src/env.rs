//! One episode being played: skills with preconditions, partial observability, the
//! question protocol with the judge, reward (eq. 3), subgoals and metrics.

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

fn object_names(spec: &EpisodeSpec) -> Vec<String> {
    spec.objects
        .iter()
        .map(|o| {
            let other_size = spec
                .objects
                .iter()
                .any(|p| p.category == o.category && p.colour == o.colour && p.size != o.size);
            if other_size {
                format!("{} {} {}", o.size.as_str(), o.colour, o.category)
            } else {
                format!("{} {}", o.colour, o.category)
            }
        })
        .collect()
}

impl Env {
    pub fn new(spec: &EpisodeSpec, cfg: &SimConfig) -> Result<Env, EnvBuildError> {
        let (scene, occluders) = cached_scene(spec.scene_seed)?;
        Env::with_scene(spec, cfg, &scene, Some(occluders))
    }

    /// Builds on an already generated scene (the generator reuses scenes and occluders).
    pub fn with_scene(
        spec: &EpisodeSpec,
        cfg: &SimConfig,
        scene: &Scene,
        occluders: Option<Arc<Occluders>>,
    ) -> Result<Env, EnvBuildError> {
        let rec_index = |field: String, name: &str| {
            scene
                .receptacles
                .iter()
                .position(|r| r.name == name)
                .ok_or_else(|| EnvBuildError::UnknownReceptacle {
                    field,
                    name: name.to_string(),
                    scene_seed: spec.scene_seed,
                    known: scene.receptacle_names().join(", "),
                })
        };
        let names = object_names(spec);
        let mut start_of = Vec::with_capacity(spec.objects.len());
        for (i, o) in spec.objects.iter().enumerate() {
            let cat = category(&o.category).ok_or_else(|| EnvBuildError::UnknownCategory {
                index: i,
                category: o.category.clone(),
            })?;
            if !cat.colours.contains(&o.colour.as_str()) {
                return Err(EnvBuildError::UnknownColour {
                    index: i,
                    category: o.category.clone(),
                    colour: o.colour.clone(),
                });
            }
            start_of.push(rec_index(
                format!("objects[{i}].receptacle"),
                &o.receptacle,
            )?);
        }
        for i in 0..names.len() {
            for j in i + 1..names.len() {
                if names[i] == names[j] && start_of[i] == start_of[j] {
                    return Err(EnvBuildError::Indistinguishable {
                        receptacle: spec.objects[i].receptacle.clone(),
                        name: names[i].clone(),
                        a: i,
                        b: j,
                    });
                }
            }
        }
        let (goal_of, slots, known_destinations) = build_goals(spec, scene, &start_of, &rec_index)?;

        // Place objects on their surfaces, then settle them once with physics.
        let mut rng = ChaCha8Rng::seed_from_u64(spec.seed ^ 0x0b1e_c7ed);
        let mut drops = Vec::with_capacity(spec.objects.len());
        let mut locals: Vec<[f32; 2]> = Vec::with_capacity(spec.objects.len());
        let mut half_extents = Vec::with_capacity(spec.objects.len());
        for (i, o) in spec.objects.iter().enumerate() {
            let base = category(&o.category).map_or([0.05; 3], |c| c.half_extents_m);
            let s = o.size.scale();
            let he = [base[0] * s, base[1] * s, base[2] * s];
            half_extents.push(he);
            let r = &scene.receptacles[start_of[i]];
            // Long side along the receptacle's x: extents stay axis-aligned in its frame.
            let mut spot = None;
            for _ in 0..200 {
                let lx = r.surface_half_m[0] - he[0];
                let ly = r.surface_half_m[1] - he[1];
                if lx < 0.0 || ly < 0.0 {
                    break;
                }
                let x = r.surface_offset_m[0] + rng.random_range(-lx..=lx);
                let y = r.surface_offset_m[1] + rng.random_range(-ly..=ly);
                let free = (0..i).filter(|&j| start_of[j] == start_of[i]).all(|j| {
                    let hj = half_extents[j];
                    (locals[j][0] - x).abs() > he[0] + hj[0] + 0.01
                        || (locals[j][1] - y).abs() > he[1] + hj[1] + 0.01
                });
                if free {
                    spot = Some([x, y]);
                    break;
                }
            }
            let Some(local) = spot else {
                return Err(EnvBuildError::NoSpace {
                    receptacle: r.name.clone(),
                });
            };
            locals.push(local);
            let yaw = r.yaw_rad
                + if rng.random_bool(0.5) {
                    0.0
                } else {
                    std::f32::consts::PI
                };
            drops.push(Drop {
                receptacle: start_of[i],
                world_xy_m: r.local_to_world_xy(local),
                yaw_rad: yaw,
                half_extents_m: he,
            });
        }
        let settled = settle_cached(scene, &drops, cfg.settle_steps);
        let objects: Vec<WorldObject> = spec
            .objects
            .iter()
            .enumerate()
            .map(|(i, o)| {
                let r = &scene.receptacles[start_of[i]];
                let (pos, yaw) = settled[i];
                // Back into the receptacle frame so drawers can carry their contents.
                let (s, c) = r.yaw_rad.sin_cos();
                let (dx, dy) = (pos[0] - r.centre_m[0], pos[1] - r.centre_m[1]);
                let local = [c * dx + s * dy, -s * dx + c * dy, pos[2] - r.surface_z_m];
                WorldObject {
                    id: i as u32,
                    name: names[i].clone(),
                    category: o.category.clone(),
                    colour: o.colour.clone(),
                    rgb: colour_rgb(&o.colour).unwrap_or([128, 128, 128]),
                    size: o.size,
                    scale: o.size.scale(),
                    position_m: pos,
                    half_extents_m: half_extents[i],
                    yaw_rad: yaw,
                    held: false,
                    receptacle: start_of[i],
                    local_m: local,
                }
            })
            .collect();

        let oracle = OracleState {
            objects: spec
                .objects
                .iter()
                .enumerate()
                .map(|(i, o)| OracleObject {
                    id: i as u32,
                    name: names[i].clone(),
                    category: o.category.clone(),
                    colour: o.colour.clone(),
                    size: o.size,
                    receptacle: o.receptacle.clone(),
                })
                .collect(),
            receptacles: scene.receptacle_names(),
            slots,
            known_destinations,
        };
        let k = compute_k(&oracle)?;
        if let Some(stored) = spec.k {
            if stored != k {
                return Err(EnvBuildError::KMismatch {
                    stored,
                    computed: k,
                });
            }
        }
        let subgoals = build_subgoals(scene, &start_of, &goal_of, cfg.reward.nav_subgoals);

        // Spawn somewhere free in a random room, facing a random direction.
        let room = &scene.rooms[rng.random_range(0..scene.rooms.len())];
        let mut base = [0.0f32; 3];
        for _ in 0..100 {
            let x = rng.random_range(room.min_xy_m[0] + 0.8..room.max_xy_m[0] - 0.8);
            let y = rng.random_range(room.min_xy_m[1] + 0.8..room.max_xy_m[1] - 0.8);
            base = [
                x,
                y,
                rng.random_range(-std::f32::consts::PI..std::f32::consts::PI),
            ];
            let inside = scene.receptacles.iter().any(|r| {
                let (s, c) = r.yaw_rad.sin_cos();
                let (dx, dy) = (x - r.centre_m[0], y - r.centre_m[1]);
                let (lx, ly) = (c * dx + s * dy, -s * dx + c * dy);
                lx.abs() < r.half_extents_m[0] + 0.3 && ly.abs() < r.half_extents_m[1] + 0.3
            });
            if !inside {
                break;
            }
        }
        let occluders = occluders.unwrap_or_else(|| Arc::new(Occluders::build(scene)));
        let world = World {
            rooms: scene.rooms.clone(),
            walls: scene.walls.clone(),
            receptacles: scene.receptacles.clone(),
            objects,
            camera: camera_at(cfg, base),
            base_pose: base,
            holding: None,
        };
        let n = spec.objects.len();
        let mut env = Env {
            spec: spec.clone(),
            cfg: cfg.clone(),
            world,
            occluders,
            seen: vec![false; n],
            at: None,
            oracle,
            goal_of,
            start_of,
            k,
            budget: cfg.budget.budget(k),
            subgoals,
            steps: 0,
            questions: 0,
            q_relevant: 0,
            q_irrelevant: 0,
            judged_useful: 0,
            invalid_actions: 0,
            episode_return: 0.0,
            done: false,
            truncated: false,
            success: false,
            pending_question: None,
            history: Vec::new(),
            last_answer: None,
            last_message: String::new(),
            egomotion: [0.0; 3],
        };
        env.update_seen();
        Ok(env)
    }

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

    fn invalid(&mut self, why: &str) -> StepOutcome {
        self.invalid_actions += 1;
        self.finish_step(
            false,
            format!("invalid: {why}"),
            RewardTerms::default(),
            None,
        )
    }

    fn finish_step(
        &mut self,
        valid: bool,
        message: String,
        mut terms: RewardTerms,
        answer: Option<String>,
    ) -> StepOutcome {
        self.steps += 1;
        terms.step = -self.cfg.reward.step_penalty;
        if !self.done && self.steps >= self.cfg.max_steps {
            self.done = true;
            self.truncated = true;
        }
        let reward = terms.total();
        self.episode_return += reward;
        if !valid {
            self.egomotion = [0.0; 3];
        }
        self.last_message = message.clone();
        StepOutcome {
            reward,
            terms,
            done: self.done,
            truncated: self.truncated,
            success: self.success,
            answer,
            valid,
            message,
            egomotion: self.egomotion,
        }
    }

    /// Nav subgoals reached by arriving at receptacle `ri`: the start of a
    /// target not yet picked, or the goal of the target in hand.
    fn nav_subgoals(&mut self, ri: usize) -> f32 {
        let mut gained = 0.0;
        for oi in 0..self.world.objects.len() {
            if self.goal_of[oi] == self.start_of[oi] {
                continue;
            }
            let o = &self.world.objects[oi];
            if self.world.holding == Some(oi as u32) {
                if self.goal_of[oi] == ri {
                    gained += self.achieve(SubgoalKind::NavGoal(oi));
                }
            } else if !o.held && o.receptacle == ri && self.start_of[oi] == ri {
                let picked = self
                    .subgoals
                    .iter()
                    .any(|s| s.achieved && s.kind == SubgoalKind::Pick(oi));
                if !picked {
                    gained += self.achieve(SubgoalKind::NavTo(oi));
                }
            }
        }
        gained
    }

    fn achieve(&mut self, kind: SubgoalKind) -> f32 {
        let mut gained = 0.0;
        for s in self
            .subgoals
            .iter_mut()
            .filter(|s| !s.achieved && s.kind == kind)
        {
            s.achieved = true;
            gained += self.cfg.reward.subgoal;
        }
        gained
    }

    fn goal_satisfied(&self) -> bool {
        self.world.holding.is_none()
            && self
                .world
                .objects
                .iter()
                .enumerate()
                .all(|(i, o)| o.receptacle == self.goal_of[i])
    }

    /// Parses and applies one action; questions need a judge (see `complete_ask`).
    pub fn step(&mut self, action: &str) -> StepResult {
        if self.done {
            return StepResult::Done(StepOutcome {
                reward: 0.0,
                terms: RewardTerms::default(),
                done: true,
                truncated: self.truncated,
                success: self.success,
                answer: None,
                valid: false,
                message: "the episode is over".to_string(),
                egomotion: [0.0; 3],
            });
        }
        if self.pending_question.is_some() {
            return StepResult::Done(self.invalid("a question is waiting for its answer"));
        }
        let Some(parsed) = parse_action(action) else {
            return StepResult::Done(self.invalid("not a skill call"));
        };
        if let Action::Ask(question) = parsed {
            self.pending_question = Some(question.clone());
            return StepResult::NeedsJudge(Box::new(self.judge_context(&question)));
        }
        StepResult::Done(self.apply(parsed))
    }

    fn apply(&mut self, action: Action) -> StepOutcome {
        let mut terms = RewardTerms::default();
        let message;
        self.egomotion = [0.0; 3];
        let opening = matches!(action, Action::Open(_));
        match action {
            Action::Nav(name) => {
                let Some(ri) = self.receptacle_index(&name) else {
                    return self.invalid(&format!("no receptacle named {name:?}"));
                };
                let new = self.world.receptacles[ri].nav_pose;
                let old = self.world.base_pose;
                let (s, c) = old[2].sin_cos();
                let (dx, dy) = (new[0] - old[0], new[1] - old[1]);
                let mut dyaw = new[2] - old[2];
                while dyaw > std::f32::consts::PI {
                    dyaw -= 2.0 * std::f32::consts::PI;
                }
                while dyaw < -std::f32::consts::PI {
                    dyaw += 2.0 * std::f32::consts::PI;
                }
                self.egomotion = [c * dx + s * dy, -s * dx + c * dy, dyaw];
                self.world.base_pose = new;
                self.world.camera = camera_at(&self.cfg, new);
                self.at = Some(ri);
                if let Some(h) = self.world.holding {
                    let p = self.world.held_position();
                    self.world.objects[h as usize].position_m = p;
                }
                self.update_seen();
                terms.subgoal += self.nav_subgoals(ri);
                message = format!("navigated to the {name}");
            }
            Action::Pick(name) => {
                if self.world.holding.is_some() {
                    return self.invalid("already holding an object");
                }
                let Some(ri) = self.at else {
                    return self.invalid("not at a receptacle");
                };
                let found = (0..self.world.objects.len()).find(|&i| {
                    let o = &self.world.objects[i];
                    self.seen[i] && !o.held && o.receptacle == ri && o.name == name
                });
                let Some(oi) = found else {
                    return self.invalid(&format!("no seen {name:?} here"));
                };
                if !self.accessible(ri) {
                    return self.invalid(&format!(
                        "the {} is closed",
                        self.world.receptacles[ri].name
                    ));
                }
                self.world.holding = Some(oi as u32);
                let p = self.world.held_position();
                let o = &mut self.world.objects[oi];
                o.held = true;
                o.position_m = p;
                if self.goal_of[oi] != self.start_of[oi] {
                    terms.subgoal += self.achieve(SubgoalKind::Pick(oi));
                }
                message = format!("picked the {name}");
            }
            Action::Place(name) => {
                let Some(held) = self.world.holding else {
                    return self.invalid("not holding anything");
                };
                let Some(ri) = self.receptacle_index(&name) else {
                    return self.invalid(&format!("no receptacle named {name:?}"));
                };
                if self.at != Some(ri) {
                    return self.invalid(&format!("not at the {name}"));
                }
                if !self.accessible(ri) {
                    return self.invalid(&format!("the {name} is closed"));
                }
                let oi = held as usize;
                let local = self.free_spot(ri, oi);
                self.world.holding = None;
                let r = &self.world.receptacles[ri];
                let pos = World::rest_position(r, local);
                let o = &mut self.world.objects[oi];
                o.held = false;
                o.receptacle = ri;
                o.local_m = local;
                o.position_m = pos;
                if self.goal_of[oi] == ri && self.goal_of[oi] != self.start_of[oi] {
                    terms.subgoal += self.achieve(SubgoalKind::Place(oi));
                }
                message = format!(
                    "placed the {} {} the {name}",
                    self.world.objects[oi].name,
                    preposition(&name)
                );
                if self.goal_satisfied() {
                    self.success = true;
                    self.done = true;
                    terms.success = self.cfg.reward.success;
                }
            }
            Action::Open(name) | Action::Close(name) => {
                let Some(ri) = self.receptacle_index(&name) else {
                    return self.invalid(&format!("no receptacle named {name:?}"));
                };
                if self.at != Some(ri) {
                    return self.invalid(&format!("not at the {name}"));
                }
                if !self.world.receptacles[ri].articulated {
                    return self.invalid(&format!("the {name} does not open"));
                }
                if self.world.receptacles[ri].is_open == opening {
                    return self.invalid(&format!(
                        "the {name} is already {}",
                        if opening { "open" } else { "closed" }
                    ));
                }
                self.world.receptacles[ri].is_open = opening;
                self.world.refresh_receptacle(ri);
                if opening {
                    terms.subgoal += self.achieve(SubgoalKind::Open(ri));
                    self.update_seen();
                }
                message = format!("{} the {name}", if opening { "opened" } else { "closed" });
            }
            Action::Stop => {
                self.done = true;
                self.success = self.goal_satisfied();
                if self.success {
                    terms.success = self.cfg.reward.success;
                }
                message = "stopped".to_string();
            }
            Action::Ask(_) => return self.invalid("questions go through step()"),
        }
        self.finish_step(true, message, terms, None)
    }

    /// A free resting spot on receptacle `ri` for object `oi` (deterministic grid search).
    fn free_spot(&self, ri: usize, oi: usize) -> [f32; 3] {
        let r = &self.world.receptacles[ri];
        let he = self.world.objects[oi].half_extents_m;
        let (lx, ly) = (
            (r.surface_half_m[0] - he[0]).max(0.0),
            (r.surface_half_m[1] - he[1]).max(0.0),
        );
        let others: Vec<&WorldObject> = self
            .world
            .objects
            .iter()
            .filter(|o| !o.held && o.receptacle == ri && o.id as usize != oi)
            .collect();
        let n = 7;
        for iy in 0..n {
            for ix in 0..n {
                let x = r.surface_offset_m[0] + lx * (2.0 * ix as f32 / (n - 1) as f32 - 1.0);
                let y = r.surface_offset_m[1] + ly * (2.0 * iy as f32 / (n - 1) as f32 - 1.0);
                let free = others.iter().all(|o| {
                    let ho = o.half_extents_m;
                    (o.local_m[0] - x).abs() > he[0] + ho[0] + 0.01
                        || (o.local_m[1] - y).abs() > he[1] + ho[1] + 0.01
                });
                if free {
                    return [x, y, he[2]];
                }
            }
        }
        // A full surface: stack on top of whatever is at the centre.
        let top = others
            .iter()
            .map(|o| o.local_m[2] + o.half_extents_m[2])
            .fold(0.0f32, f32::max);
        [r.surface_offset_m[0], r.surface_offset_m[1], top + he[2]]
    }

    /// The context a judge needs for `question`.
    pub fn judge_context(&self, question: &str) -> JudgeContext {
        let names: Vec<&str> = self
            .world
            .receptacles
            .iter()
            .map(|r| r.name.as_str())
            .collect();
        let mut by_receptacle: BTreeMap<usize, Vec<String>> = BTreeMap::new();
        for o in &self.world.objects {
            if !o.held {
                by_receptacle
                    .entry(o.receptacle)
                    .or_default()
                    .push(o.name.clone());
            }
        }
        let location = |i: usize| {
            let o = &self.world.objects[i];
            if o.held {
                "held by the robot".to_string()
            } else {
                let r = &self.world.receptacles[o.receptacle].name;
                format!("{} the {r}", preposition(r))
            }
        };
        let targets = (0..self.goal_of.len())
            .filter(|&i| self.goal_of[i] != self.start_of[i])
            .map(|i| TargetMeta {
                name: self.world.objects[i].name.clone(),
                current_location: location(i),
                target_location: self.world.receptacles[self.goal_of[i]].name.clone(),
            })
            .collect();
        JudgeContext {
            instruction: self.spec.instruction.clone(),
            receptacles: names.iter().map(|s| s.to_string()).collect(),
            objects_by_receptacle: by_receptacle
                .into_iter()
                .map(|(ri, objs)| (self.world.receptacles[ri].name.clone(), objs))
                .collect(),
            targets,
            history: self.history.clone(),
            question: question.to_string(),
            oracle: self.oracle.clone(),
        }
    }

    /// Completes a pending `ask(...)` with the judge's verdict.
    pub fn complete_ask(&mut self, verdict: &Verdict) -> StepOutcome {
        let Some(question) = self.pending_question.take() else {
            return self.invalid("no question is waiting for an answer");
        };
        // The exact oracle tracks hypotheses (and the metrics) whatever judge answered;
        // the reward follows the verdict.
        let exact = evaluate(&self.oracle, &question);
        if let Some(slot) = exact.slot {
            self.oracle.slots[slot].remaining = exact.remaining_after.clone();
        }
        self.questions += 1;
        if exact.useful {
            self.q_relevant += 1;
        } else {
            self.q_irrelevant += 1;
        }
        let mut terms = RewardTerms::default();
        if verdict.useful {
            self.judged_useful += 1;
        }
        if self.questions > self.budget {
            terms.over_budget = -self.cfg.reward.over_budget;
        } else if verdict.useful && self.k > 0 {
            terms.useful = self.cfg.reward.useful_total / self.k as f32;
        }
        self.history.push(QaTurn {
            question: question.clone(),
            answer: verdict.answer.clone(),
            useful: verdict.useful,
        });
        self.last_answer = Some(verdict.answer.clone());
        self.finish_step(
            true,
            format!("asked: {question}"),
            terms,
            Some(verdict.answer.clone()),
        )
    }

    /// Steps, answering questions with the exact oracle in-process.
    pub fn step_with_oracle(&mut self, action: &str) -> StepOutcome {
        match self.step(action) {
            StepResult::Done(outcome) => outcome,
            StepResult::NeedsJudge(_) => {
                let question = self.pending_question.clone().unwrap_or_default();
                let e = evaluate(&self.oracle, &question);
                self.complete_ask(&Verdict {
                    answer: e.answer,
                    useful: e.useful,
                })
            }
        }
    }

    /// Every skill over known receptacles and seen objects, plus the nine templates
    /// filled from what has been seen, plus `stop()`.
    pub fn valid_actions(&self) -> Vec<String> {
        let mut out = Vec::new();
        let recs: Vec<&str> = self
            .world
            .receptacles
            .iter()
            .map(|r| r.name.as_str())
            .collect();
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
        let ars = if success {
            1.0 / (1.0 + (self.q_relevant as f32 - self.k as f32).abs() + self.q_irrelevant as f32)
        } else {
            0.0
        };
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
            qr: self.questions as f32 / self.k.max(1) as f32,
            steps: self.steps,
            invalid_actions: self.invalid_actions,
            subgoals_achieved: self.subgoals.iter().filter(|s| s.achieved).count() as u32,
            subgoals_total: self.subgoals.len() as u32,
            episode_return: self.episode_return,
            truncated: self.truncated,
        }
    }

    /// The scripted expert's next action (privileged).
    pub fn expert_action(&self) -> String {
        crate::expert::expert_action(self)
    }

    /// True when the robot stands at a receptacle that holds `object` and can see into it.
    pub fn can_reach(&self, ri: usize) -> bool {
        self.at == Some(ri) && self.accessible(ri)
    }
}

/// Scenes and their occluders are pure functions of the seed; resets reuse them.
fn cached_scene(scene_seed: u64) -> Result<(Arc<Scene>, Arc<Occluders>), EnvBuildError> {
    type Cache = std::sync::Mutex<std::collections::HashMap<u64, (Arc<Scene>, Arc<Occluders>)>>;
    static CACHE: std::sync::OnceLock<Cache> = std::sync::OnceLock::new();
    // Bounded: more distinct scenes than this in one process just rebuild.
    const MAX_CACHED_SCENES: usize = 256;
    let cache = CACHE.get_or_init(Default::default);
    if let Some(hit) = cache.lock().ok().and_then(|c| c.get(&scene_seed).cloned()) {
        return Ok(hit);
    }
    let scene =
        generate_scene(scene_seed).map_err(|source| EnvBuildError::Scene { scene_seed, source })?;
    let occluders = Arc::new(Occluders::build(&scene));
    let entry = (Arc::new(scene), occluders);
    if let Ok(mut c) = cache.lock() {
        if c.len() >= MAX_CACHED_SCENES {
            c.clear();
        }
        c.insert(scene_seed, entry.clone());
    }
    Ok(entry)
}

fn camera_at(cfg: &SimConfig, base: [f32; 3]) -> Camera {
    let forward_offset = 0.3;
    Camera {
        eye_m: [
            base[0] + forward_offset * base[2].cos(),
            base[1] + forward_offset * base[2].sin(),
            cfg.camera_height_m,
        ],
        yaw_rad: base[2],
        pitch_rad: cfg.camera_pitch_deg.to_radians(),
    }
}

type GoalParts = (Vec<usize>, Vec<Slot>, Vec<(String, String)>);

fn build_goals(
    spec: &EpisodeSpec,
    scene: &Scene,
    start_of: &[usize],
    rec_index: &dyn Fn(String, &str) -> Result<usize, EnvBuildError>,
) -> Result<GoalParts, EnvBuildError> {
    let n = spec.objects.len();
    let mut goal_of: Vec<Option<usize>> = vec![None; n];
    let mut slots = Vec::new();
    let mut known = Vec::new();
    let preference = |gi: usize, cat: &str| -> Result<(Vec<String>, usize), EnvBuildError> {
        let p = spec
            .preferences
            .iter()
            .find(|p| p.category == cat)
            .ok_or_else(|| EnvBuildError::BadGoal {
                goal: gi,
                reason: format!("no preference for {cat:?} although its destination is hidden"),
            })?;
        for (j, o) in p.options.iter().enumerate() {
            rec_index(format!("preferences[{cat}].options[{j}]"), o)?;
        }
        let choice = p
            .options
            .iter()
            .position(|o| *o == p.choice)
            .ok_or_else(|| EnvBuildError::BadGoal {
                goal: gi,
                reason: format!("preference choice {:?} is not among its options", p.choice),
            })?;
        Ok((p.options.clone(), choice))
    };
    let assign = |gi: usize, obj: usize, dest: usize, goal_of: &mut Vec<Option<usize>>| {
        if goal_of[obj].is_some_and(|d| d != dest) {
            return Err(EnvBuildError::BadGoal {
                goal: gi,
                reason: format!("object {obj} already has another goal"),
            });
        }
        goal_of[obj] = Some(dest);
        Ok(())
    };
    for (gi, goal) in spec.goals.iter().enumerate() {
        match goal {
            Goal::Fetch {
                target,
                candidates,
                destination,
            } => {
                let mut cands = candidates.clone();
                if cands.is_empty() {
                    cands.push(*target);
                }
                for &c in cands.iter().chain(std::iter::once(target)) {
                    if c >= n {
                        return Err(EnvBuildError::UnknownObject {
                            goal: gi,
                            index: c,
                            count: n,
                        });
                    }
                }
                if !cands.contains(target) {
                    return Err(EnvBuildError::BadGoal {
                        goal: gi,
                        reason: "target is not among candidates".into(),
                    });
                }
                let cat = spec.objects[*target].category.clone();
                if cands.iter().any(|&c| spec.objects[c].category != cat) {
                    return Err(EnvBuildError::BadGoal {
                        goal: gi,
                        reason: "candidates differ in category".into(),
                    });
                }
                if cands.len() > 1 {
                    cands.sort_unstable();
                    cands.dedup();
                    let truth = cands.iter().position(|c| c == target).unwrap_or(0);
                    slots.push(Slot {
                        kind: SlotKind::Target,
                        category: cat.clone(),
                        remaining: (0..cands.len()).collect(),
                        hypotheses: cands
                            .iter()
                            .map(|&c| Hypothesis::Instance(c as u32))
                            .collect(),
                        truth,
                    });
                }
                let dest = match destination {
                    Some(d) => {
                        known.push((cat.clone(), d.clone()));
                        rec_index(format!("goals[{gi}].destination"), d)?
                    }
                    None => {
                        let (options, choice) = preference(gi, &cat)?;
                        let dest = rec_index(format!("goals[{gi}]"), &options[choice])?;
                        slots.push(Slot {
                            kind: SlotKind::Placement,
                            category: cat.clone(),
                            remaining: (0..options.len()).collect(),
                            hypotheses: options.into_iter().map(Hypothesis::Receptacle).collect(),
                            truth: choice,
                        });
                        dest
                    }
                };
                assign(gi, *target, dest, &mut goal_of)?;
            }
            Goal::Clutter {
                source,
                clutter,
                destination,
            } => {
                let src = rec_index(format!("goals[{gi}].source"), source)?;
                let dest = match destination {
                    Some(d) => Some((d.clone(), rec_index(format!("goals[{gi}].destination"), d)?)),
                    None => None,
                };
                let mut cats: Vec<String> = Vec::new();
                for (i, o) in spec.objects.iter().enumerate() {
                    if start_of[i] == src && !cats.contains(&o.category) {
                        cats.push(o.category.clone());
                    }
                }
                for c in clutter {
                    if !cats.contains(c) {
                        return Err(EnvBuildError::BadGoal {
                            goal: gi,
                            reason: format!("no {c} on the {source}"),
                        });
                    }
                }
                for cat in cats {
                    let is_clutter = clutter.contains(&cat);
                    let (mut hypotheses, truth) = match &dest {
                        Some((d, _)) => (
                            vec![Hypothesis::Keep, Hypothesis::ClutterTo(d.clone())],
                            usize::from(is_clutter),
                        ),
                        None => {
                            let (options, choice) = preference(gi, &cat)?;
                            let mut h = vec![Hypothesis::Keep];
                            h.extend(options.into_iter().map(Hypothesis::ClutterTo));
                            (h, if is_clutter { choice + 1 } else { 0 })
                        }
                    };
                    hypotheses.dedup();
                    let target_rec = match &hypotheses[truth] {
                        Hypothesis::ClutterTo(r) => Some(rec_index(format!("goals[{gi}]"), r)?),
                        _ => None,
                    };
                    for (i, &start) in start_of.iter().enumerate() {
                        if start == src && spec.objects[i].category == cat {
                            if let Some(d) = target_rec {
                                assign(gi, i, d, &mut goal_of)?;
                            }
                        }
                    }
                    slots.push(Slot {
                        kind: SlotKind::Clutter,
                        category: cat,
                        remaining: (0..hypotheses.len()).collect(),
                        hypotheses,
                        truth,
                    });
                }
            }
            Goal::MoveAll { categories } => {
                for cat in categories {
                    let (options, choice) = preference(gi, cat)?;
                    let dest = rec_index(format!("goals[{gi}]"), &options[choice])?;
                    let members: Vec<usize> = (0..n)
                        .filter(|&i| spec.objects[i].category == *cat)
                        .collect();
                    if members.is_empty() {
                        return Err(EnvBuildError::BadGoal {
                            goal: gi,
                            reason: format!("there is no {cat} to move"),
                        });
                    }
                    for i in members {
                        assign(gi, i, dest, &mut goal_of)?;
                    }
                    slots.push(Slot {
                        kind: SlotKind::Placement,
                        category: cat.clone(),
                        remaining: (0..options.len()).collect(),
                        hypotheses: options.into_iter().map(Hypothesis::Receptacle).collect(),
                        truth: choice,
                    });
                }
            }
        }
    }
    let _ = scene;
    let goal_of = goal_of
        .iter()
        .enumerate()
        .map(|(i, g)| g.unwrap_or(start_of[i]))
        .collect();
    Ok((goal_of, slots, known))
}

fn build_subgoals(scene: &Scene, start_of: &[usize], goal_of: &[usize], nav: bool) -> Vec<Subgoal> {
    let mut out: Vec<Subgoal> = Vec::new();
    let mut push = |kind: SubgoalKind| {
        if !out.iter().any(|s| s.kind == kind) {
            out.push(Subgoal {
                kind,
                achieved: false,
            });
        }
    };
    for i in 0..start_of.len() {
        if start_of[i] == goal_of[i] {
            continue;
        }
        if nav {
            push(SubgoalKind::NavTo(i));
        }
        if scene.receptacles[start_of[i]].articulated {
            push(SubgoalKind::Open(start_of[i]));
        }
        push(SubgoalKind::Pick(i));
        if nav {
            push(SubgoalKind::NavGoal(i));
        }
        if scene.receptacles[goal_of[i]].articulated {
            push(SubgoalKind::Open(goal_of[i]));
        }
        push(SubgoalKind::Place(i));
    }
    let _ = Storage::Top;
    out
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
