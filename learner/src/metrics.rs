//! Training metrics: CleanRL's TensorBoard tag names plus one JSON line per update.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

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
        ("perf/env_s", r.perf.env_s as f32),
        ("perf/bootstrap_s", r.perf.bootstrap_s as f32),
        ("perf/update_forward_s", u.perf.forward_s as f32),
        ("perf/update_backward_s", u.perf.backward_s as f32),
        ("perf/update_optimizer_s", u.perf.optimizer_s as f32),
    ];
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

impl Metrics {
    /// TensorBoard events and `metrics.jsonl` under `dir`.
    pub fn create(dir: &Path) -> Result<Self, MetricsError> {
        let tb = EventWriter::create(dir)?;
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
