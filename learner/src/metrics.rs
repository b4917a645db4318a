//! Training metrics: CleanRL's TensorBoard tag names plus one JSON line per update.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use crate::ppo::SKILLS;
use crate::tb::{EventWriter, TbError};
use crate::train::IterationStats;

#[derive(Debug, thiserror::Error)]
pub enum MetricsError {
    #[error(transparent)]
    Tb(#[from] TbError),
    #[error("metrics log {path}: {source}")]
    Jsonl {
        path: PathBuf,
        source: std::io::Error,
    },
}

#[derive(Debug)]
pub struct Metrics {
    tb: EventWriter,
    jsonl_path: PathBuf,
    jsonl: BufWriter<File>,
}

/// CleanRL tag names for one iteration.
pub fn scalars(s: &IterationStats) -> Vec<(&'static str, f32)> {
    let u = &s.update;
    let r = &s.rollout;
    let mut v = vec![
        ("charts/learning_rate", u.learning_rate as f32),
        ("losses/value_loss", u.value_loss as f32),
        ("losses/policy_loss", u.policy_loss as f32),
        ("losses/entropy", u.entropy as f32),
        ("losses/old_approx_kl", u.old_approx_kl as f32),
        ("losses/approx_kl", u.approx_kl as f32),
        ("losses/clipfrac", u.clipfrac as f32),
        ("losses/explained_variance", u.explained_variance as f32),
        ("losses/grad_norm", u.grad_norm as f32),
        ("charts/SPS", s.sps as f32),
        ("charts/rollout_SPS", r.sps as f32),
        ("perf/iteration_s", s.iteration_s as f32),
        ("perf/act_s", r.perf.act_s as f32),
        ("perf/act_cpu_s", r.perf.act_cpu_s as f32),
        ("perf/iteration_cpu_s", s.iteration_cpu_s as f32),
        ("perf/update_cpu_s", u.perf.cpu_s as f32),
        ("perf/env_s", r.perf.env_s as f32),
        ("perf/bootstrap_s", r.perf.bootstrap_s as f32),
        ("perf/update_forward_s", u.perf.forward_s as f32),
        ("perf/update_backward_s", u.perf.backward_s as f32),
        ("perf/update_optimizer_s", u.perf.optimizer_s as f32),
    ];
    if u.perf.padded_tokens > 0 {
        let real = u.perf.tokens as f32 / u.perf.padded_tokens as f32;
        v.push(("perf/update_padding", 1.0 - real));
    }
    if r.episodes > 0 {
        v.push(("charts/episodic_return", r.mean_return as f32));
        v.push(("charts/episodic_length", r.mean_length as f32));
        v.push((
            "charts/success_rate",
            r.successes as f32 / r.episodes as f32,
        ));
    }
    if let Some(a) = r.expert_agreement {
        v.push(("charts/expert_agreement", a as f32));
    }
    if u.bc_loss != 0.0 {
        v.push(("losses/bc_loss", u.bc_loss as f32));
    }
    const NLL_TAGS: [&str; SKILLS.len()] = [
        "bc_by_skill/nav",
        "bc_by_skill/pick",
        "bc_by_skill/place",
        "bc_by_skill/open",
        "bc_by_skill/close",
        "bc_by_skill/ask",
        "bc_by_skill/stop",
    ];
    const SHARE_TAGS: [&str; SKILLS.len()] = [
        "bc_share/nav",
        "bc_share/pick",
        "bc_share/place",
        "bc_share/open",
        "bc_share/close",
        "bc_share/ask",
        "bc_share/stop",
    ];
    for k in 0..SKILLS.len() {
        if let Some((nll, share)) = u.bc_by_skill.mean_and_share(k) {
            v.push((NLL_TAGS[k], nll as f32));
            v.push((SHARE_TAGS[k], share as f32));
        }
    }
    if u.ref_kl != 0.0 {
        v.push(("losses/ref_kl", u.ref_kl as f32));
    }
    if u.context_lm_loss != 0.0 {
        v.push(("losses/context_lm_loss", u.context_lm_loss as f32));
    }
    if let (Some(ars), Some(qr)) = (r.ars, r.qr) {
        v.push(("charts/ARS", ars as f32));
        v.push(("charts/QR", qr as f32));
    }
    if let Some(o) = &s.overlap {
        v.push(("charts/policy_lag", o.policy_lag as f32));
        v.push(("perf/overlap_update_s", o.update_s as f32));
        v.push(("perf/overlap_collect_s", o.collect_s as f32));
        v.push(("perf/overlap_collect_blocked_s", o.collect_blocked_s as f32));
        v.push(("perf/overlap_update_idle_s", o.update_idle_s as f32));
        v.push(("perf/overlap_blocked_total", o.blocked_total as f32));
    }
    v
}

/// Where a resumed run starts its metrics: the checkpoint's update and env step, and
/// whether it evaluates again at that update before training.
#[derive(Debug, Clone, Copy)]
pub struct ResumePoint {
    pub update: u64,
    pub global_step: u64,
    pub eval_again: bool,
}

/// The file that keeps what a resume takes out of `metrics.jsonl`.
pub const REWOUND_FILE: &str = "metrics.rewound.jsonl";

/// The update a `metrics.jsonl` line belongs to, and whether it is an eval line; `None`
/// for a line that does not parse (torn by a kill mid-write).
fn line_update(line: &str) -> Option<(u64, bool)> {
    let v: serde_json::Value = serde_json::from_str(line).ok()?;
    if v.get("eval").is_some() {
        return v.get("update")?.as_u64().map(|u| (u, true));
    }
    v.get("counters")?
        .get("update")?
        .as_u64()
        .map(|u| (u, false))
}

/// Takes out of `dir/metrics.jsonl` every line written after the checkpoint a run
/// resumes (those updates run again; an eval at the checkpoint's own update too when it
/// runs again) and every torn line, appending them to [`REWOUND_FILE`] beside it, so the
/// log has each update once and nothing is lost. Returns how many lines moved.
pub fn rewind_jsonl(dir: &Path, at: ResumePoint) -> Result<usize, MetricsError> {
    let path = dir.join("metrics.jsonl");
    let err = |path: &Path| {
        let path = path.to_path_buf();
        move |source| MetricsError::Jsonl { path, source }
    };
    let text = match std::fs::read_to_string(&path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(0),
        Err(e) => return Err(err(&path)(e)),
    };
    let (mut kept, mut moved) = (String::new(), String::new());
    for line in text.lines().filter(|l| !l.trim().is_empty()) {
        let keep = match line_update(line) {
            Some((u, true)) => u < at.update || (u == at.update && !at.eval_again),
            Some((u, false)) => u <= at.update,
            None => false,
        };
        let out = if keep { &mut kept } else { &mut moved };
        out.push_str(line);
        out.push('\n');
    }
    // A whole last line whose newline was lost must not run into the next one.
    if moved.is_empty() && (text.is_empty() || text.ends_with('\n')) {
        return Ok(0);
    }
    if !moved.is_empty() {
        let rewound = dir.join(REWOUND_FILE);
        let mut side = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&rewound)
            .map_err(err(&rewound))?;
        side.write_all(moved.as_bytes())
            .and_then(|()| side.sync_all())
            .map_err(err(&rewound))?;
    }
    // Written aside and renamed, so a kill here leaves the old log or the new one.
    let tmp = dir.join("metrics.jsonl.tmp");
    std::fs::write(&tmp, kept.as_bytes()).map_err(err(&tmp))?;
    std::fs::rename(&tmp, &path).map_err(err(&path))?;
    Ok(moved.lines().count())
}

impl Metrics {
    /// TensorBoard events and `metrics.jsonl` under `dir`.
    pub fn create(dir: &Path) -> Result<Self, MetricsError> {
        Self::create_at(dir, None)
    }

    /// As [`Metrics::create`]; for a resumed run, first rewinds `metrics.jsonl` to the
    /// checkpoint ([`rewind_jsonl`]), so it holds each update once, and marks the restart
    /// in TensorBoard (see [`EventWriter::session_start`]).
    pub fn create_at(dir: &Path, resume: Option<ResumePoint>) -> Result<Self, MetricsError> {
        if let Some(at) = resume {
            let moved = rewind_jsonl(dir, at)?;
            if moved > 0 {
                tracing::warn!(
                    lines = moved,
                    update = at.update,
                    file = %dir.join(REWOUND_FILE).display(),
                    "metrics written after the resumed checkpoint set aside"
                );
            }
        }
        let mut tb = EventWriter::create(dir)?;
        if let Some(at) = resume {
            // One past the checkpoint's step: its own update's scalars stay shown.
            tb.session_start(at.global_step as i64 + 1)?;
            tb.flush()?;
        }
        let jsonl_path = dir.join("metrics.jsonl");
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&jsonl_path)
            .map_err(|source| MetricsError::Jsonl {
                path: jsonl_path.clone(),
                source,
            })?;
        Ok(Self {
            tb,
            jsonl: BufWriter::new(file),
            jsonl_path,
        })
    }

    pub fn record(&mut self, s: &IterationStats) -> Result<(), MetricsError> {
        let step = s.counters.global_step as i64;
        self.tb.scalars(step, &scalars(s))?;
        if !s.env.is_empty() {
            let names: Vec<(String, f32)> = s
                .env
                .iter()
                .map(|(k, v)| (format!("env/{k}"), *v as f32))
                .collect();
            let named: Vec<(&str, f32)> = names.iter().map(|(k, v)| (k.as_str(), *v)).collect();
            self.tb.scalars(step, &named)?;
        }
        self.tb.flush()?;
        let line = serde_json::to_string(s).unwrap_or_else(|e| format!("{{\"error\":\"{e}\"}}"));
        self.write_line(&line)
    }

    /// Appends one line to the JSONL log and flushes it.
    fn write_line(&mut self, line: &dyn std::fmt::Display) -> Result<(), MetricsError> {
        let err = |source| MetricsError::Jsonl {
            path: self.jsonl_path.clone(),
            source,
        };
        writeln!(self.jsonl, "{line}").map_err(err)?;
        self.jsonl.flush().map_err(err)
    }

    /// A held-out evaluation: `eval/success_rate` in TensorBoard and one
    /// `{"eval": ..}` line in the JSONL log, at env step `global_step`.
    pub fn record_eval(
        &mut self,
        global_step: u64,
        update: u64,
        eval: &crate::sim_source::EvalSummary,
    ) -> Result<(), MetricsError> {
        self.tb.scalars(
            global_step as i64,
            &[
                ("eval/success_rate", eval.success_rate as f32),
                ("eval/episodic_length", eval.mean_length as f32),
                (
                    "eval/expert_agreement",
                    eval.expert_agreement.unwrap_or(f64::NAN) as f32,
                ),
            ],
        )?;
        self.tb.flush()?;
        // The traces go to their own file (see `run`); the line keeps the numbers.
        let numbers = crate::sim_source::EvalSummary {
            traces: Vec::new(),
            ..eval.clone()
        };
        let line = serde_json::json!({
            "eval": numbers,
            "update": update,
            "global_step": global_step,
        });
        self.write_line(&line)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn update_line(update: u64) -> String {
        format!(
            "{{\"rollout\":{{}},\"counters\":{{\"update\":{update},\"global_step\":{}}}}}",
            update * 128
        )
    }

    fn eval_line(update: u64) -> String {
        format!(
            "{{\"eval\":{{}},\"global_step\":{},\"update\":{update}}}",
            update * 128
        )
    }

    #[test]
    fn a_resume_sets_aside_what_came_after_its_checkpoint_and_torn_lines() {
        let dir = tempfile::tempdir().unwrap();
        let lines = [
            eval_line(0),
            update_line(1),
            update_line(2),
            eval_line(2),
            update_line(3),
            "{\"rollout\":{\"epis".to_string(),
        ];
        std::fs::write(dir.path().join("metrics.jsonl"), lines.join("\n") + "\n").unwrap();
        let at = ResumePoint {
            update: 2,
            global_step: 256,
            eval_again: true,
        };
        assert_eq!(rewind_jsonl(dir.path(), at).unwrap(), 3);
        let kept = std::fs::read_to_string(dir.path().join("metrics.jsonl")).unwrap();
        assert_eq!(kept, format!("{}\n{}\n{}\n", lines[0], lines[1], lines[2]));
        let aside = std::fs::read_to_string(dir.path().join(REWOUND_FILE)).unwrap();
        assert_eq!(aside, format!("{}\n{}\n{}\n", lines[3], lines[4], lines[5]));
        // Nothing more to set aside the second time; without an eval again, the
        // checkpoint's eval line stays.
        assert_eq!(rewind_jsonl(dir.path(), at).unwrap(), 0);
        std::fs::write(dir.path().join("metrics.jsonl"), lines[..4].join("\n")).unwrap();
        let no_eval = ResumePoint {
            eval_again: false,
            ..at
        };
        assert_eq!(rewind_jsonl(dir.path(), no_eval).unwrap(), 0);
        assert_eq!(
            rewind_jsonl(tempfile::tempdir().unwrap().path(), at).unwrap(),
            0
        );
    }

    #[test]
    fn a_resumed_log_appends_after_the_kept_lines() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join("metrics.jsonl"),
            format!("{}\n{}\n", update_line(1), update_line(2)),
        )
        .unwrap();
        let at = ResumePoint {
            update: 1,
            global_step: 128,
            eval_again: false,
        };
        let mut m = Metrics::create_at(dir.path(), Some(at)).unwrap();
        m.write_line(&update_line(2)).unwrap();
        let log = std::fs::read_to_string(dir.path().join("metrics.jsonl")).unwrap();
        assert_eq!(log, format!("{}\n{}\n", update_line(1), update_line(2)));
        assert!(dir.path().join(REWOUND_FILE).is_file());
    }
}
