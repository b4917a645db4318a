//! Dataset statistics: task-type counts, the K histogram, look-alike instance counts.

use std::collections::BTreeMap;

use serde::Serialize;

use crate::episode::{EpisodeSpec, Goal, Split, TaskType};

#[derive(Serialize, Clone, Debug, Default, PartialEq)]
pub struct DatasetStats {
    pub episodes: usize,
    pub per_split: BTreeMap<Split, usize>,
    pub per_task_type: BTreeMap<TaskType, usize>,
    /// K -> episodes.
    pub k_histogram: BTreeMap<u32, usize>,
    /// Per task type: K -> episodes.
    pub k_by_task_type: BTreeMap<TaskType, BTreeMap<u32, usize>>,
    /// Instances fitting a fetch target's description (look-alikes incl. the target) -> targets.
    pub instance_histogram: BTreeMap<usize, usize>,
    /// Objects in the episode -> episodes.
    pub objects_histogram: BTreeMap<usize, usize>,
    pub multi_object_episodes: usize,
    pub scenes: usize,
}

fn hist<K: std::fmt::Display>(h: &BTreeMap<K, usize>) -> String {
    h.iter()
        .map(|(k, v)| format!("{k}:{v}"))
        .collect::<Vec<_>>()
        .join("  ")
}

impl DatasetStats {
    pub fn from_episodes(episodes: &[EpisodeSpec]) -> DatasetStats {
        let mut s = DatasetStats {
            episodes: episodes.len(),
            ..Default::default()
        };
        let mut scenes = std::collections::BTreeSet::new();
        for e in episodes {
            scenes.insert(e.scene_seed);
            *s.per_split.entry(e.split).or_default() += 1;
            *s.per_task_type.entry(e.task_type).or_default() += 1;
            let k = e.k.unwrap_or(0);
            *s.k_histogram.entry(k).or_default() += 1;
            *s.k_by_task_type
                .entry(e.task_type)
                .or_default()
                .entry(k)
                .or_default() += 1;
            *s.objects_histogram.entry(e.objects.len()).or_default() += 1;
            let mut moving = 0;
            for g in &e.goals {
                match g {
                    Goal::Fetch { candidates, .. } => {
                        moving += 1;
                        *s.instance_histogram
                            .entry(candidates.len().max(1))
                            .or_default() += 1;
                    }
                    Goal::Clutter { clutter, .. } => moving += clutter.len(),
                    Goal::MoveAll { categories } => moving += categories.len(),
                }
            }
            if moving > 1 {
                s.multi_object_episodes += 1;
            }
        }
        s.scenes = scenes.len();
        s
    }

    pub fn to_text(&self) -> String {
        let mut out = format!(
            "episodes: {}  scenes: {}  multi-object: {}\n",
            self.episodes, self.scenes, self.multi_object_episodes
        );
        for (split, n) in &self.per_split {
            out.push_str(&format!("split {}: {n}\n", split.as_str()));
        }
        out.push_str("task types:\n");
        for (t, n) in &self.per_task_type {
            let ks = self.k_by_task_type.get(t).map(hist).unwrap_or_default();
            out.push_str(&format!("  {:<14} {n:>6}   K {ks}\n", t.as_str()));
        }
        out.push_str(&format!("K histogram: {}\n", hist(&self.k_histogram)));
        out.push_str(&format!(
            "look-alike instances per fetch target: {}\n",
            hist(&self.instance_histogram)
        ));
        out.push_str(&format!(
            "objects per episode: {}\n",
            hist(&self.objects_histogram)
        ));
        out
    }
}
