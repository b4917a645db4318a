//! Evaluation of a policy on the Ask-to-Act splits: rolls out episodes, aggregates SR/ARS/QR
//! per split and task type, and formats the paper's Table 1 (`askact eval`).

pub mod checkpoint;
pub mod react;
pub mod table;

use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use sim::metrics::{BuiltinPolicy, Report, Summary};
use sim::{EpisodeMetrics, EpisodeSpec, SimConfig, Split, TaskType};

pub use react::{ReactConfig, ReactVariant};

/// Which splits to evaluate.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SplitChoice {
    One(Split),
    /// Both evaluation splits (unseen scenes, unseen tasks).
    AllEval,
}

impl SplitChoice {
    pub fn splits(self) -> Vec<Split> {
        match self {
            SplitChoice::One(s) => vec![s],
            SplitChoice::AllEval => vec![Split::UnseenScenes, Split::UnseenTasks],
        }
    }
}

impl std::str::FromStr for SplitChoice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s == "all" {
            return Ok(SplitChoice::AllEval);
        }
        s.parse::<Split>().map(SplitChoice::One).map_err(|_| {
            format!("unknown split {s:?}; valid: train, unseen_scenes, unseen_tasks, all")
        })
    }
}

/// The policy being evaluated.
#[derive(Clone, Debug)]
pub enum PolicyChoice {
    Random,
    Expert,
    /// The cloning teacher (privileged once it hands over to the expert).
    Explorer,
    React(ReactConfig),
    /// A trained checkpoint directory (needs a loadable agent from `learner`).
    Checkpoint(PathBuf),
}

impl PolicyChoice {
    pub fn name(&self) -> String {
        match self {
            PolicyChoice::Random => "random".into(),
            PolicyChoice::Expert => "expert".into(),
            PolicyChoice::Explorer => "explorer".into(),
            PolicyChoice::React(cfg) => format!("react-{}", cfg.variant.as_str()),
            PolicyChoice::Checkpoint(dir) => format!("checkpoint {}", dir.display()),
        }
    }

    /// Whether the policy sees privileged state (Table 1's "Full obs" column).
    pub fn full_obs(&self) -> bool {
        match self {
            PolicyChoice::Expert | PolicyChoice::Explorer => true,
            PolicyChoice::React(cfg) => cfg.variant.full_obs(),
            PolicyChoice::Random | PolicyChoice::Checkpoint(_) => false,
        }
    }
}

#[derive(Clone, Debug)]
pub struct EvalArgs {
    pub split: SplitChoice,
    /// Episodes per split.
    pub episodes: usize,
    pub seed: u64,
    pub policy: PolicyChoice,
    pub sim: SimConfig,
    /// Draw a progress bar on stderr (callers pass whether stderr is a terminal).
    pub progress: bool,
}

/// Failures a policy ran into, counted rather than fatal.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FailureCounts {
    /// Replies in which no action could be found (the step became `stop()`-free no-op).
    pub parse_failures: u64,
    /// Requests that failed (after retries) or returned a non-success status.
    pub http_failures: u64,
    /// Retried requests.
    pub http_retries: u64,
    /// Policy calls made (LLM requests for react).
    pub requests: u64,
    /// Actions the world refused (preconditions or unparseable), over all episodes.
    pub invalid_actions: u64,
}

#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct TaskResult {
    pub task_type: TaskType,
    #[serde(flatten)]
    pub summary: Summary,
}

#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct SplitResult {
    pub split: Split,
    #[serde(flatten)]
    pub summary: Summary,
    pub per_task: Vec<TaskResult>,
}

/// Everything `askact eval` prints and writes. SR and ARS are fractions in [0, 1]
/// (the table shows them as percentages), QR is a ratio.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct EvalReport {
    pub policy: String,
    /// The chat model of a react policy.
    pub model: Option<String>,
    pub full_obs: bool,
    pub seed: u64,
    pub episodes_per_split: usize,
    pub splits: Vec<SplitResult>,
    pub failures: FailureCounts,
}

impl EvalReport {
    pub fn split(&self, split: Split) -> Option<&SplitResult> {
        self.splits.iter().find(|s| s.split == split)
    }

    fn from_metrics(args: &EvalArgs, metrics: &[EpisodeMetrics], failures: FailureCounts) -> Self {
        let report = Report::from_episodes(metrics);
        let splits = args
            .split
            .splits()
            .into_iter()
            .filter_map(|split| {
                let summary = report.per_split.get(&split)?.clone();
                let per_task = TaskType::ALL
                    .into_iter()
                    .filter_map(|t| {
                        report.per_task.get(&(split, t)).map(|s| TaskResult {
                            task_type: t,
                            summary: s.clone(),
                        })
                    })
                    .collect();
                Some(SplitResult {
                    split,
                    summary,
                    per_task,
                })
            })
            .collect();
        let model = match &args.policy {
            PolicyChoice::React(cfg) => Some(cfg.model.clone()),
            _ => None,
        };
        EvalReport {
            policy: args.policy.name(),
            model,
            full_obs: args.policy.full_obs(),
            seed: args.seed,
            episodes_per_split: args.episodes,
            splits,
            failures,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error("--episodes must be at least 1")]
    NoEpisodes,
    #[error("generating {split} episodes: {source}")]
    Generate {
        split: &'static str,
        source: sim::GenerateError,
    },
    #[error("episode {episode_id}: {source}")]
    EnvBuild {
        episode_id: String,
        source: sim::EnvBuildError,
    },
    #[error("--checkpoint: {0}")]
    Checkpoint(#[from] checkpoint::CheckpointError),
    #[error("{0}")]
    React(#[from] react::ReactError),
}

/// Plays `args.episodes` episodes of each selected split with the chosen policy.
pub fn run(args: EvalArgs) -> Result<EvalReport, EvalError> {
    if args.episodes == 0 {
        return Err(EvalError::NoEpisodes);
    }
    let mut trained = match &args.policy {
        PolicyChoice::Checkpoint(dir) => Some(checkpoint::CheckpointPolicy::load(
            dir, &args.sim, args.seed,
        )?),
        _ => None,
    };
    let mut react = match &args.policy {
        PolicyChoice::React(cfg) => Some(react::ReactPolicy::new(cfg.clone(), &args.sim)?),
        _ => None,
    };
    let mut specs: Vec<EpisodeSpec> = Vec::new();
    for split in args.split.splits() {
        let mut s = sim::generate_episodes(split, args.episodes, args.seed, &args.sim).map_err(
            |source| EvalError::Generate {
                split: split.as_str(),
                source,
            },
        )?;
        specs.append(&mut s);
    }
    let bar = progress_bar(args.progress, specs.len() as u64, &args.policy.name());
    let mut metrics = Vec::with_capacity(specs.len());
    let mut failures = FailureCounts::default();
    for spec in &specs {
        let build = |source| EvalError::EnvBuild {
            episode_id: spec.episode_id.clone(),
            source,
        };
        let m = if let Some(policy) = trained.as_mut() {
            policy.play(spec, &args.sim).map_err(|e| match e {
                checkpoint::PlayError::Build(source) => build(source),
                checkpoint::PlayError::Checkpoint(e) => EvalError::Checkpoint(e),
            })?
        } else if let Some(policy) = react.as_mut() {
            policy.play(spec, &args.sim).map_err(|e| match e {
                react::PlayError::Build(source) => build(source),
                react::PlayError::React(e) => EvalError::React(e),
            })?
        } else {
            let builtin = match args.policy {
                PolicyChoice::Random => BuiltinPolicy::Random { seed: args.seed },
                PolicyChoice::Explorer => BuiltinPolicy::Explorer,
                _ => BuiltinPolicy::Expert,
            };
            sim::metrics::rollout(spec, &args.sim, builtin)
                .map_err(build)?
                .0
        };
        failures.invalid_actions += u64::from(m.invalid_actions);
        bar.inc(1);
        metrics.push(m);
    }
    bar.finish_and_clear();
    if let Some(policy) = &react {
        let c = policy.counts();
        failures.parse_failures = c.parse_failures;
        failures.http_failures = c.http_failures;
        failures.http_retries = c.http_retries;
        failures.requests = c.requests;
    }
    Ok(EvalReport::from_metrics(&args, &metrics, failures))
}

fn progress_bar(enabled: bool, len: u64, label: &str) -> indicatif::ProgressBar {
    if !enabled {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(len);
    let style = indicatif::ProgressStyle::with_template(
        "{msg} [{bar:40}] {pos}/{len} episodes ({per_sec}, eta {eta})",
    );
    if let Ok(style) = style {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_message(label.to_string());
    bar
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_choice_parses_all_and_names_bad_input() {
        assert_eq!("all".parse::<SplitChoice>().unwrap().splits().len(), 2);
        assert_eq!(
            "train".parse::<SplitChoice>().unwrap(),
            SplitChoice::One(Split::Train)
        );
        let err = "nope".parse::<SplitChoice>().unwrap_err();
        assert!(err.contains("nope") && err.contains("unseen_tasks"));
    }

    #[test]
    fn expert_and_explorer_beat_random_on_a_few_episodes() {
        let run_with = |policy| {
            run(EvalArgs {
                split: SplitChoice::One(Split::UnseenScenes),
                episodes: 14,
                seed: 3,
                policy,
                sim: SimConfig::default(),
                progress: false,
            })
            .unwrap()
        };
        let expert = run_with(PolicyChoice::Expert);
        let explorer = run_with(PolicyChoice::Explorer);
        let random = run_with(PolicyChoice::Random);
        let sr = |r: &EvalReport| r.splits[0].summary.sr;
        let steps = |r: &EvalReport| r.splits[0].summary.mean_steps;
        assert!(sr(&expert) > 0.9, "expert SR {}", sr(&expert));
        assert!(sr(&explorer) > 0.9, "explorer SR {}", sr(&explorer));
        // It searches where the expert walks straight to the target.
        assert!(steps(&explorer) > steps(&expert));
        assert!(sr(&random) < sr(&expert));
        assert_eq!(expert.splits[0].per_task.len(), 7);
    }

    #[test]
    fn checkpoint_gives_a_clear_error() {
        let err = run(EvalArgs {
            split: SplitChoice::AllEval,
            episodes: 1,
            seed: 0,
            policy: PolicyChoice::Checkpoint("/tmp/ckpt".into()),
            sim: SimConfig::default(),
            progress: false,
        })
        .unwrap_err();
        assert!(
            err.to_string().contains("no checkpoint-*.safetensors"),
            "{err}"
        );
    }
}
