//! Configuration of the world: reward coefficients (paper eq. 3), question budget, limits.

use serde::{Deserialize, Serialize};

/// Question budget B relative to K.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum BudgetMode {
    #[default]
    #[serde(rename = "k")]
    K,
    #[serde(rename = "k+1")]
    KPlus1,
    #[serde(rename = "k+2")]
    KPlus2,
    #[serde(rename = "k+4")]
    KPlus4,
}

impl BudgetMode {
    pub fn budget(self, k: u32) -> u32 {
        k + match self {
            BudgetMode::K => 0,
            BudgetMode::KPlus1 => 1,
            BudgetMode::KPlus2 => 2,
            BudgetMode::KPlus4 => 4,
        }
    }
}

// Off-by-default terms stay out of the serialized config, so config hashes of runs
// that do not use them do not change.
fn is_false(b: &bool) -> bool {
    !*b
}

fn is_zero(x: &f32) -> bool {
    *x == 0.0
}

/// Highest K the generator keeps (the paper's range is 1..7).
pub const MAX_K: u32 = 7;

/// Coefficients of `r1·success + r2·subgoal + r3·useful − r4·over_budget − r5`.
/// r3 is not a constant: each useful question within budget earns `useful_total / K`,
/// so K useful questions sum to `useful_total` (1 by default).
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct RewardConfig {
    pub success: f32,
    pub subgoal: f32,
    pub useful_total: f32,
    pub over_budget: f32,
    pub step_penalty: f32,
    /// Taken from the step term on a no-op (an action whose preconditions fail, or
    /// one that does not parse), on top of `step_penalty`: the slack alone barely
    /// tells a repeated failing `pick` from progress. Not in the paper; 0 = off.
    #[serde(skip_serializing_if = "is_zero")]
    pub invalid_penalty: f32,
    /// Added to the question-cost term (`over_budget`) for a question the judge found not
    /// useful, within the budget or not: the paper's budget penalty alone lets a policy buy
    /// success with questions ARS counts as irrelevant. Not in the paper; 0 = off.
    #[serde(skip_serializing_if = "is_zero")]
    pub irrelevant_penalty: f32,
    /// Scale the success reward by the episode's ARS factor, 1 / (1 + |useful − K| +
    /// not useful), counted from the judge's verdicts. The paper's success term pays the
    /// same whatever was asked, so a question that makes success likelier pays far more
    /// than the budget penalty costs; this makes the success term the metric's. Not in the
    /// paper; false = off.
    #[serde(skip_serializing_if = "is_false")]
    pub success_scaled_by_ars: bool,
    /// Also count reaching the target's receptacle, and then the goal with the
    /// target in hand, as subgoals (the paper's examples of subgoals include
    /// navigating to the target and to its goal).
    pub nav_subgoals: bool,
}

impl Default for RewardConfig {
    fn default() -> Self {
        RewardConfig {
            success: 10.0,
            subgoal: 2.5,
            useful_total: 1.0,
            over_budget: 0.05,
            step_penalty: 0.01,
            invalid_penalty: 0.0,
            irrelevant_penalty: 0.0,
            success_scaled_by_ars: false,
            nav_subgoals: true,
        }
    }
}

/// The world's configuration.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    pub reward: RewardConfig,
    pub budget: BudgetMode,
    /// Episode step limit (every action counts, invalid ones too).
    pub max_steps: u32,
    /// Training scenes (the paper: 63) and evaluation scenes (20).
    pub train_scenes: u32,
    pub eval_scenes: u32,
    /// Base of the scene seeds: scene i has seed `scene_seed_base + i`.
    pub scene_seed_base: u64,
    /// Camera eye height (Spot: 1.41 m), downward pitch, horizontal field of view.
    pub camera_height_m: f32,
    pub camera_pitch_deg: f32,
    pub hfov_deg: f32,
    /// Image aspect (height / width) for the vertical field of view.
    pub aspect_h_over_w: f32,
    pub max_view_distance_m: f32,
    /// Physics steps used to settle objects once at scene build.
    pub settle_steps: u32,
    /// Restrictions on what the task generator draws (small curricula).
    pub generation: GenerationConfig,
    /// What the policy is shown besides its frame, and whose actions label steps.
    pub view: ViewConfig,
}

/// Limits on generated episodes; the defaults draw everything the paper has.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct GenerationConfig {
    /// Task types to cycle through (empty = all seven).
    pub task_types: Vec<crate::episode::TaskType>,
    /// Highest K kept (the paper's range ends at 7).
    pub max_k: u32,
    /// Targets per fetch task (1 turns multi-object fetches off).
    pub max_targets: u32,
    /// Objects start on open surfaces only (nothing to open first).
    pub open_surfaces_only: bool,
    /// Most distractor objects per episode (the generator draws 4..=9).
    pub max_distractors: u32,
    /// Task objects and destinations use receptacles of the first this many rooms
    /// of each scene only (0 = every room); see `generate::task_receptacle`.
    pub max_rooms: u32,
}

impl Default for GenerationConfig {
    fn default() -> Self {
        GenerationConfig {
            task_types: Vec::new(),
            max_k: MAX_K,
            max_targets: 2,
            open_surfaces_only: false,
            max_distractors: 9,
            max_rooms: 0,
        }
    }
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            reward: RewardConfig::default(),
            budget: BudgetMode::K,
            max_steps: 80,
            train_scenes: 63,
            eval_scenes: 20,
            scene_seed_base: 1000,
            camera_height_m: 1.41,
            camera_pitch_deg: -30.0,
            hfov_deg: 90.0,
            aspect_h_over_w: 0.75,
            max_view_distance_m: 6.0,
            settle_steps: 20,
            generation: GenerationConfig::default(),
            view: ViewConfig::default(),
        }
    }
}

/// The policy's view of an episode (`[sim.view]`).
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq, Default)]
#[serde(deny_unknown_fields, default)]
pub struct ViewConfig {
    /// Keep only valid actions starting with one of these (empty = all of them),
    /// e.g. `["nav(", "pick(", "place("]` for a world with nothing to open.
    pub action_prefixes: Vec<String>,
    /// After each frame, the objects seen so far and where ("Seen: red cup on the
    /// sofa"): the sim's camera visibility, a perfect detector. Not in the paper.
    pub perception_text: bool,
    /// Where the robot stands and what it holds ("You are at the sofa, holding
    /// nothing."): its proprioception as text. Not in the paper.
    pub state_text: bool,
    /// The task room's receptacles not visited yet, in the explorer's order. Not in
    /// the paper.
    pub search_text: bool,
    /// After a step that changed nothing, why ("That did nothing: not at the sofa."): an
    /// action whose preconditions failed, or a `nav` to where the robot already stood.
    /// The paper's env says nothing, and a policy that sees only its own repeated action
    /// tends to repeat it. Not in the paper.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub outcome_text: bool,
    /// The explorer searches until every object the task involves is seen, not just
    /// the first: after the first, the privileged expert walks straight to the others,
    /// which a policy cannot predict in tasks that move several objects.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub search_all_relevant: bool,
    /// Whose action labels each step for a cloning warm start.
    pub expert: Expert,
}

/// The expert whose actions label the steps.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Expert {
    /// Searches as the policy must: until a target is seen (every one the task
    /// involves, with `search_all_relevant`) it goes to the task
    /// room's receptacles not yet visited, open surfaces first in the room's
    /// order, then containers (opening them); then as `privileged`.
    #[default]
    Explorer,
    /// The sim's expert, which walks straight to where the targets are.
    Privileged,
}
