//! Re-simulation: the world and renderer rebuilt from the logged spec, checked against
//! every logged frame and step record bit for bit.

use super::*;

/// The first place where the log and the re-simulation disagree.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mismatch {
    pub episode_id: u64,
    /// Episode step: a step record's `step`, or the steps taken when a frame was drawn.
    pub step: u64,
    pub field: String,
    pub logged: String,
    pub replayed: String,
}

impl std::fmt::Display for Mismatch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "episode {} step {}: {} differs: logged {}, re-simulated {}",
            self.episode_id, self.step, self.field, self.logged, self.replayed
        )
    }
}

/// What a verification checked, and the first mismatch if there was one.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct VerifyReport {
    pub episode_id: u64,
    pub steps_checked: u64,
    pub frames_checked: u64,
    pub questions_answered: u64,
    pub mismatch: Option<Mismatch>,
    /// The file was torn: only what it holds was checked.
    pub torn: Option<String>,
}

impl VerifyReport {
    /// Everything the file holds reproduced, and the file is whole.
    pub fn passed(&self) -> bool {
        self.mismatch.is_none() && self.torn.is_none()
    }
}

impl std::fmt::Display for VerifyReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.mismatch {
            Some(m) => writeln!(f, "verify FAILED: {m}")?,
            None => writeln!(
                f,
                "verify ok: episode {}: {} steps and {} frames reproduce bit for bit ({} questions re-answered with the logged verdicts)",
                self.episode_id, self.steps_checked, self.frames_checked, self.questions_answered
            )?,
        }
        if let Some(reason) = &self.torn {
            writeln!(
                f,
                "verify incomplete: the file is torn ({reason}); only what it holds was checked"
            )?;
        }
        Ok(())
    }
}

#[derive(Debug, thiserror::Error)]
pub enum VerifyError {
    #[error("episode {episode_id}: the log holds no episode spec to re-simulate from ({status})")]
    NoSpec { episode_id: u64, status: String },
    #[error("episode {episode_id}: the logged {what} does not parse: {reason}")]
    BadConfig {
        episode_id: u64,
        what: &'static str,
        reason: String,
    },
    #[error("episode {episode_id}: rebuilding the world failed: {reason}")]
    Env { episode_id: u64, reason: String },
    #[error("starting the renderer for {width}x{height} frames: {reason}")]
    Renderer {
        width: u32,
        height: u32,
        reason: String,
    },
    #[error("episode {episode_id} step {step}: rendering failed: {reason}")]
    Render {
        episode_id: u64,
        step: u64,
        reason: String,
    },
}

/// The renderer the actors use for frames of this log's size.
pub fn renderer_for(log: &EpisodeLog) -> Result<render::Renderer, VerifyError> {
    let (width, height) = (log.meta.image_width, log.meta.image_height);
    // The actor's settings: its frame size, everything else at the renderer's defaults.
    let cfg = render::RenderConfig {
        width,
        height,
        ..render::RenderConfig::default()
    };
    render::Renderer::new(&cfg).map_err(|e| VerifyError::Renderer {
        width,
        height,
        reason: e.to_string(),
    })
}

/// An observation's text as the actor put it on the wire (cut to the field's capacity).
fn on_the_wire(text: &str) -> String {
    let mut end = text.len().min(shm_schema::MAX_TEXT_BYTES);
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    text[..end].to_string()
}

fn bits(v: f32) -> String {
    format!("{v} (0x{:08x})", v.to_bits())
}

fn frame_difference(logged: &LoggedFrame, replayed: &[u8]) -> Option<(String, String)> {
    if logged.rgb == replayed {
        return None;
    }
    if logged.rgb.len() != replayed.len() {
        return Some((
            format!("{} bytes", logged.rgb.len()),
            format!("{} bytes", replayed.len()),
        ));
    }
    let differing = logged
        .rgb
        .iter()
        .zip(replayed)
        .filter(|(a, b)| a != b)
        .count();
    let first = logged
        .rgb
        .iter()
        .zip(replayed)
        .position(|(a, b)| a != b)
        .unwrap_or(0);
    let pixel = first / 3;
    let (x, y) = (pixel % logged.width as usize, pixel / logged.width as usize);
    let at = format!("pixel ({x}, {y}) channel {}", first % 3);
    Some((
        format!("{} at {at} ({differing} bytes differ)", logged.rgb[first]),
        replayed[first].to_string(),
    ))
}

/// Re-simulates the episode with a renderer made by [`renderer_for`].
pub fn verify(log: &EpisodeLog) -> Result<VerifyReport, VerifyError> {
    // A log that cannot be re-simulated is refused before a renderer is started.
    world_of(log)?;
    let mut renderer = renderer_for(log)?;
    verify_with(log, &mut renderer)
}

/// The logged spec and world config, parsed.
fn world_of(log: &EpisodeLog) -> Result<(sim::EpisodeSpec, sim::SimConfig), VerifyError> {
    let meta = &log.meta;
    let episode_id = meta.episode_id;
    if meta.episode_spec.is_null() {
        return Err(VerifyError::NoSpec {
            episode_id,
            status: if meta.spec_status.is_empty() {
                "a log written before the spec was logged".into()
            } else {
                meta.spec_status.clone()
            },
        });
    }
    let spec: sim::EpisodeSpec =
        serde_json::from_value(meta.episode_spec.clone()).map_err(|e| VerifyError::BadConfig {
            episode_id,
            what: "episode spec",
            reason: e.to_string(),
        })?;
    let sim_cfg: sim::SimConfig =
        serde_json::from_value(meta.sim_config.clone()).map_err(|e| VerifyError::BadConfig {
            episode_id,
            what: "sim config",
            reason: e.to_string(),
        })?;
    Ok((spec, sim_cfg))
}

/// Re-simulates the episode from its logged spec and actions, answering questions with
/// the logged verdicts (the judge may have been an LLM), and compares every step record
/// field and every frame bit for bit. Stops at the first mismatch.
pub fn verify_with(
    log: &EpisodeLog,
    renderer: &mut render::Renderer,
) -> Result<VerifyReport, VerifyError> {
    let meta = &log.meta;
    let episode_id = meta.episode_id;
    let (spec, sim_cfg) = world_of(log)?;
    let mut env = sim::Env::new(&spec, &sim_cfg).map_err(|e| VerifyError::Env {
        episode_id,
        reason: e.to_string(),
    })?;
    let mut report = VerifyReport {
        episode_id,
        steps_checked: 0,
        frames_checked: 0,
        questions_answered: 0,
        mismatch: None,
        torn: log.torn.clone(),
    };
    let mismatch = |step: u64, field: &str, logged: String, replayed: String| Mismatch {
        episode_id,
        step,
        field: field.to_string(),
        logged,
        replayed,
    };
    if meta.k != env.k() {
        report.mismatch = Some(mismatch(0, "k", meta.k.to_string(), env.k().to_string()));
        return Ok(report);
    }
    let frames: BTreeMap<u64, &LoggedFrame> = log.frames.iter().map(|f| (f.step, f)).collect();
    let (width, height) = (meta.image_width, meta.image_height);
    let mut rgb = vec![0u8; width as usize * height as usize * 3];
    // Returns the mismatch of the frame drawn after `step` steps, if any.
    let mut check_frame = |env: &sim::Env, step: u64, report: &mut VerifyReport| {
        let Some(logged) = frames.get(&step) else {
            return Some(mismatch(
                step,
                "frame",
                "none (missing from the log)".into(),
                "a frame".into(),
            ));
        };
        if (logged.width, logged.height) != (width, height) {
            return Some(mismatch(
                step,
                "frame size",
                format!("{}x{}", logged.width, logged.height),
                format!("{width}x{height}"),
            ));
        }
        let scene = scene_view::scene_view(env.world());
        if let Err(err) = renderer.render_into(&scene, &mut rgb) {
            return Some(mismatch(
                step,
                "frame",
                "a frame".into(),
                format!("render error: {err}"),
            ));
        }
        report.frames_checked += 1;
        frame_difference(logged, &rgb).map(|(l, r)| mismatch(step, "frame", l, r))
    };
    if let Some(m) = check_frame(&env, 0, &mut report) {
        report.mismatch = Some(m);
        return Ok(report);
    }
    for (index, record) in log.steps.iter().enumerate() {
        let step = index as u64 + 1;
        if record.step != step {
            report.mismatch = Some(mismatch(
                step,
                "step",
                record.step.to_string(),
                step.to_string(),
            ));
            return Ok(report);
        }
        if env.is_done() {
            report.mismatch = Some(mismatch(
                step,
                "done",
                "the log goes on".into(),
                "the episode had ended".into(),
            ));
            return Ok(report);
        }
        let outcome = match (env.step(&record.action), &record.judge) {
            (sim::StepResult::Done(outcome), None) => outcome,
            (sim::StepResult::Done(_), Some(j)) => {
                report.mismatch = Some(mismatch(
                    step,
                    "judge",
                    format!("a verdict ({:?})", j.verdict.answer),
                    "no question asked".into(),
                ));
                return Ok(report);
            }
            (sim::StepResult::NeedsJudge(_), None) => {
                report.mismatch = Some(mismatch(
                    step,
                    "judge",
                    "no verdict".into(),
                    "a question to answer".into(),
                ));
                return Ok(report);
            }
            (sim::StepResult::NeedsJudge(_), Some(j)) => {
                report.questions_answered += 1;
                env.complete_ask(&j.verdict)
            }
        };
        let answer = outcome.answer.as_deref().map(on_the_wire);
        let checks: [(&str, String, String); 8] = [
            ("valid", record.valid.to_string(), outcome.valid.to_string()),
            (
                "answer",
                format!("{:?}", record.answer),
                format!("{answer:?}"),
            ),
            ("reward", bits(record.reward), bits(outcome.reward)),
            (
                "terms",
                format!("{:?}", record.terms.map(|t| term_bits(&t))),
                format!("{:?}", Some(term_bits(&outcome.terms))),
            ),
            ("done", record.done.to_string(), outcome.done.to_string()),
            (
                "truncated",
                record.truncated.to_string(),
                outcome.truncated.to_string(),
            ),
            (
                "success",
                record.success.to_string(),
                outcome.success.to_string(),
            ),
            (
                "k",
                format!("{:?}", record.k),
                format!("{:?}", record.k.map(|_| env.k())),
            ),
        ];
        if let Some((field, logged, replayed)) = checks.into_iter().find(|(_, l, r)| l != r) {
            report.mismatch = Some(mismatch(step, field, logged, replayed));
            return Ok(report);
        }
        report.steps_checked += 1;
        // The actor resets before it draws the observation that ends an episode, so the
        // last step has no frame of its own.
        if !outcome.done && (log.torn.is_none() || frames.contains_key(&step)) {
            if let Some(m) = check_frame(&env, step, &mut report) {
                report.mismatch = Some(m);
                return Ok(report);
            }
        }
    }
    if let Some(extra) = log.frames.iter().find(|f| f.step > log.steps.len() as u64) {
        if log.torn.is_none() {
            report.mismatch = Some(mismatch(
                extra.step,
                "frame",
                "a frame".into(),
                "no step led to it".into(),
            ));
        }
    }
    Ok(report)
}

fn term_bits(t: &sim::RewardTerms) -> [u32; 5] {
    [
        t.success.to_bits(),
        t.subgoal.to_bits(),
        t.useful.to_bits(),
        t.over_budget.to_bits(),
        t.step.to_bits(),
    ]
}
