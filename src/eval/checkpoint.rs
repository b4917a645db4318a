//! Plays episodes with a trained policy loaded from a learner checkpoint: frames rendered
//! at the policy's input size, greedy grammar-constrained decoding over the valid actions
//! and the text view of `sim.view`, as the actors send them in training.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use learner::agent::Observation;
use learner::tokenizer::Tokenizer;
use learner::train::Trainer;
use rand_chacha::rand_core::SeedableRng;
use rand_chacha::ChaCha8Rng;
use render::{RenderConfig, Renderer};
use sim::{EnvBuildError, EpisodeMetrics, EpisodeSpec, SimConfig};

use scene_view::scene_view;

#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("{dir}: no checkpoint-*.safetensors file there")]
    NotFound { dir: String },
    #[error("reading {path}: {reason}")]
    Read { path: String, reason: String },
    #[error("loading the tokenizer: {0}")]
    Tokenizer(String),
    #[error("building the policy of {path}: {reason}")]
    Build { path: String, reason: String },
    #[error("starting the renderer for policy frames: {0}")]
    RendererInit(String),
    #[error("episode {episode_id}: {reason}")]
    Step { episode_id: String, reason: String },
}

#[derive(Debug)]
pub enum PlayError {
    Build(EnvBuildError),
    Checkpoint(CheckpointError),
}

/// `path` itself if it is a file, else the newest `checkpoint-*.safetensors` in it
/// (by the update number in its name).
pub fn find_checkpoint(path: &Path) -> Result<PathBuf, CheckpointError> {
    if path.is_file() {
        return Ok(path.to_path_buf());
    }
    let not_found = || CheckpointError::NotFound {
        dir: path.display().to_string(),
    };
    learner::retention::newest(path).ok_or_else(not_found)
}

pub struct CheckpointPolicy {
    path: PathBuf,
    trainer: Trainer,
    renderer: Renderer,
    rng: ChaCha8Rng,
}

impl std::fmt::Debug for CheckpointPolicy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CheckpointPolicy")
            .field("path", &self.path)
            .finish_non_exhaustive()
    }
}

impl CheckpointPolicy {
    pub fn load(dir: &Path, sim: &SimConfig, seed: u64) -> Result<Self, CheckpointError> {
        let path = find_checkpoint(dir)?;
        let shown = path.display().to_string();
        let read = |reason: String| CheckpointError::Read {
            path: shown.clone(),
            reason,
        };
        let mut meta = learner::checkpoint::read_meta(&path).map_err(|e| read(e.to_string()))?;
        meta.config.agent.greedy = true;
        let tokenizer =
            Tokenizer::load_default(None).map_err(|e| CheckpointError::Tokenizer(e.to_string()))?;
        let image_size = meta.config.policy.image_size;
        let mut trainer = Trainer::new(meta.config, Arc::new(tokenizer), 1, tch::Device::Cpu)
            .map_err(|e| CheckpointError::Build {
                path: shown.clone(),
                reason: e.to_string(),
            })?;
        learner::checkpoint::load(&mut trainer, &path).map_err(|e| read(e.to_string()))?;
        let side = u32::try_from(image_size).unwrap_or(64);
        let mut rcfg = RenderConfig::default().with_resolution(side, side);
        rcfg.hfov_deg = sim.hfov_deg;
        let renderer =
            Renderer::new(&rcfg).map_err(|e| CheckpointError::RendererInit(e.to_string()))?;
        Ok(CheckpointPolicy {
            path,
            trainer,
            renderer,
            rng: ChaCha8Rng::seed_from_u64(seed),
        })
    }

    pub fn play(
        &mut self,
        spec: &EpisodeSpec,
        sim: &SimConfig,
    ) -> Result<EpisodeMetrics, PlayError> {
        let mut env = sim::Env::new(spec, sim).map_err(PlayError::Build)?;
        let step_err = |reason: String| {
            PlayError::Checkpoint(CheckpointError::Step {
                episode_id: spec.episode_id.clone(),
                reason,
            })
        };
        let side = i64::from(self.renderer.config().height);
        let mut rgb = vec![0u8; self.renderer.frame_bytes()];
        let mut feedback: Option<String> = None;
        let mut reset = true;
        let mut view = sim::view::EpisodeView::new(&env);
        while !env.is_done() {
            self.renderer
                .render_into(&scene_view(env.world()), &mut rgb)
                .map_err(|e| step_err(e.to_string()))?;
            let frame = tch::Tensor::from_slice(&rgb).view([side, side, 3]);
            let obs = Observation {
                reset,
                instruction: env.instruction().to_string(),
                frame: Some(frame),
                feedback: feedback.take(),
                valid_actions: sim::view::EpisodeView::actions(&env, sim),
                perception: view.text(&env, sim),
            };
            reset = false;
            let records = self
                .trainer
                .agent
                .act(&self.trainer.policy, &[obs], &mut self.rng)
                .map_err(|e| step_err(e.to_string()))?;
            let action = records.first().map(|r| r.text.clone()).unwrap_or_default();
            let outcome = env.step_with_oracle(&action);
            view.after_step(&env);
            feedback = outcome.answer;
        }
        Ok(env.metrics())
    }
}
