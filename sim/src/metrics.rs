//! Aggregating episode metrics per split and task type, and rolling out the built-in
//! policies.
//!
//! QR for an episode is `(q_relevant + q_irrelevant) / max(K, 1)`: a K = 0 episode
//! (no ambiguity) contributes the number of questions it asked (0 for a perfect agent),
//! so asking in unambiguous episodes raises QR instead of being dropped. SR, ARS and QR
//! are means over episodes.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::config::SimConfig;
use crate::env::{EnvBuildError, EpisodeMetrics};
use crate::episode::{EpisodeSpec, Split, TaskType};
use crate::expert::RandomPolicy;
use crate::view::EpisodeView;
use crate::Env;

#[derive(Serialize, Deserialize, Clone, Debug, Default, PartialEq)]
pub struct Summary {
    pub episodes: u32,
    pub sr: f32,
    pub ars: f32,
    pub qr: f32,
    pub mean_k: f32,
    pub mean_questions: f32,
    pub mean_steps: f32,
    /// Sample standard deviation of the episodes' ARS (for its confidence interval;
    /// SR's follows from `sr` and `episodes`).
    #[serde(default)]
    pub ars_sd: f32,
}

fn summarize<'a>(items: impl Iterator<Item = &'a EpisodeMetrics>) -> Summary {
    let mut s = Summary::default();
    let mut ars_sq = 0f64;
    for m in items {
        ars_sq += f64::from(m.ars) * f64::from(m.ars);
        s.episodes += 1;
        s.sr += f32::from(u8::from(m.success));
        s.ars += m.ars;
        s.qr += m.qr;
        s.mean_k += m.k as f32;
        s.mean_questions += m.questions as f32;
        s.mean_steps += m.steps as f32;
    }
    if s.episodes > 0 {
        let n = s.episodes as f32;
        for v in [
            &mut s.sr,
            &mut s.ars,
            &mut s.qr,
            &mut s.mean_k,
            &mut s.mean_questions,
            &mut s.mean_steps,
        ] {
            *v /= n;
        }
        let n = f64::from(s.episodes);
        let mean = f64::from(s.ars);
        if s.episodes > 1 {
            let var = (ars_sq - n * mean * mean) / (n - 1.0);
            s.ars_sd = var.max(0.0).sqrt() as f32;
        }
    }
    s
}

/// Metrics per split, and per split and task type.
#[derive(Serialize, Deserialize, Clone, Debug, Default, PartialEq)]
pub struct Report {
    pub per_split: BTreeMap<Split, Summary>,
    pub per_task: BTreeMap<(Split, TaskType), Summary>,
}

impl Report {
    pub fn from_episodes(episodes: &[EpisodeMetrics]) -> Report {
        let mut report = Report::default();
        for split in Split::ALL {
            if episodes.iter().any(|m| m.split == split) {
                report.per_split.insert(
                    split,
                    summarize(episodes.iter().filter(|m| m.split == split)),
                );
            }
            for t in TaskType::ALL {
                if episodes
                    .iter()
                    .any(|m| m.split == split && m.task_type == t)
                {
                    let s = summarize(
                        episodes
                            .iter()
                            .filter(|m| m.split == split && m.task_type == t),
                    );
                    report.per_task.insert((split, t), s);
                }
            }
        }
        report
    }

    /// A plain-text table.
    pub fn to_table(&self) -> String {
        let mut out = format!(
            "{:<14} {:<14} {:>6} {:>6} {:>6} {:>6} {:>6} {:>6}\n",
            "split", "task", "n", "SR", "ARS", "QR", "K", "steps"
        );
        let row = |split: Split, task: &str, s: &Summary| {
            format!(
                "{:<14} {:<14} {:>6} {:>6.3} {:>6.3} {:>6.3} {:>6.2} {:>6.1}\n",
                split.as_str(),
                task,
                s.episodes,
                s.sr,
                s.ars,
                s.qr,
                s.mean_k,
                s.mean_steps
            )
        };
        for (split, s) in &self.per_split {
            for ((sp, t), ts) in &self.per_task {
                if sp == split {
                    out.push_str(&row(*split, t.as_str(), ts));
                }
            }
            out.push_str(&row(*split, "ALL", s));
        }
        out
    }
}

/// Which built-in policy plays.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BuiltinPolicy {
    Expert,
    /// The cloning teacher ([`crate::view::EpisodeView::explorer_action`]).
    Explorer,
    Random {
        seed: u64,
    },
}

/// Plays one episode to the end with a built-in policy (oracle answers), returning the
/// metrics and the action strings taken.
pub fn rollout(
    spec: &EpisodeSpec,
    cfg: &SimConfig,
    policy: BuiltinPolicy,
) -> Result<(EpisodeMetrics, Vec<String>), EnvBuildError> {
    let mut env = Env::new(spec, cfg)?;
    let mut random = match policy {
        BuiltinPolicy::Random { seed } => Some(RandomPolicy::new(seed ^ spec.seed)),
        BuiltinPolicy::Expert | BuiltinPolicy::Explorer => None,
    };
    let mut view = EpisodeView::new(&env);
    let mut actions = Vec::new();
    while !env.is_done() {
        let action = match (random.as_mut(), policy) {
            (Some(r), _) => r.act(&env),
            (None, BuiltinPolicy::Explorer) => view.explorer_action(&env, cfg),
            (None, _) => env.expert_action(),
        };
        env.step_with_oracle(&action);
        view.after_step(&env);
        actions.push(action);
    }
    Ok((env.metrics(), actions))
}
