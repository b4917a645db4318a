//! The episode file format (one JSON object per line) and its errors.

use serde::{Deserialize, Serialize};

use crate::catalog::Size;

#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[serde(rename_all = "snake_case")]
pub enum Split {
    Train,
    UnseenScenes,
    UnseenTasks,
}

impl Split {
    pub const ALL: [Split; 3] = [Split::Train, Split::UnseenScenes, Split::UnseenTasks];
    pub fn as_str(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::UnseenScenes => "unseen_scenes",
            Split::UnseenTasks => "unseen_tasks",
        }
    }
}

impl std::str::FromStr for Split {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Split::ALL
            .into_iter()
            .find(|x| x.as_str() == s)
            .ok_or_else(|| {
                format!("unknown split {s:?}; valid: train, unseen_scenes, unseen_tasks")
            })
    }
}

#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[serde(rename_all = "snake_case")]
pub enum TaskType {
    NoAmbiguity,
    Attribute,
    Spatial,
    Size,
    Compositional,
    CleanClutter,
    Preference,
}

impl TaskType {
    pub const ALL: [TaskType; 7] = [
        TaskType::NoAmbiguity,
        TaskType::Attribute,
        TaskType::Spatial,
        TaskType::Size,
        TaskType::Compositional,
        TaskType::CleanClutter,
        TaskType::Preference,
    ];
    pub fn as_str(self) -> &'static str {
        match self {
            TaskType::NoAmbiguity => "no_ambiguity",
            TaskType::Attribute => "attribute",
            TaskType::Spatial => "spatial",
            TaskType::Size => "size",
            TaskType::Compositional => "compositional",
            TaskType::CleanClutter => "clean_clutter",
            TaskType::Preference => "preference",
        }
    }
}

/// One object instance of an episode; its index in `objects` is its id.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ObjectSpec {
    pub category: String,
    pub colour: String,
    pub size: Size,
    /// Receptacle name it starts on or in.
    pub receptacle: String,
}

/// What the user wants done.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Goal {
    /// Bring object `target` to `destination`. `candidates` are the instances that fit
    /// the instruction (including `target`); more than one means ambiguity. A missing
    /// destination is a hidden preference (`preferences` must hold the category).
    Fetch {
        target: usize,
        #[serde(default)]
        candidates: Vec<usize>,
        #[serde(default)]
        destination: Option<String>,
    },
    /// Clear the clutter off `source`: objects of the `clutter` categories go to
    /// `destination`, or to the category's hidden preference when it is missing.
    Clutter {
        source: String,
        clutter: Vec<String>,
        #[serde(default)]
        destination: Option<String>,
    },
    /// Move every object of these categories to the category's hidden preference.
    MoveAll { categories: Vec<String> },
}

/// A hidden placement preference of the user for one category.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PreferenceSpec {
    pub category: String,
    /// The receptacles the user could mean (hypotheses).
    pub options: Vec<String>,
    /// The one the user wants.
    pub choice: String,
}

/// One episode, one JSON line.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct EpisodeSpec {
    pub episode_id: String,
    /// Seeds object placement and the robot's spawn.
    pub seed: u64,
    pub scene_seed: u64,
    pub split: Split,
    pub task_type: TaskType,
    pub instruction: String,
    pub objects: Vec<ObjectSpec>,
    pub goals: Vec<Goal>,
    #[serde(default)]
    pub preferences: Vec<PreferenceSpec>,
    /// K as computed at generation; recomputed (and checked) when the env is built.
    #[serde(default)]
    pub k: Option<u32>,
}
