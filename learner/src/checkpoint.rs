//! Checkpoints: one safetensors file with the model (`model.*`), Adam's moments
//! (`adam.exp_avg.*`, `adam.exp_avg_sq.*`) and, in the metadata, the trainer config,
//! counters, Adam's step and both RNG states. Loading checks everything (names,
//! shapes, config) before touching a single weight, so resuming continues exactly.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::train::{Counters, Trainer, TrainerConfig};
use crate::weights::{self, ExtraTensors, LoadWeightsError, SaveWeightsError, WeightFile};

const META_KEY: &str = "askact";
const FORMAT: &str = "askact-checkpoint-1";

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RngState {
    seed_hex: String,
    stream: u64,
    word_pos: String,
}

impl RngState {
    pub fn of(rng: &ChaCha8Rng) -> Self {
        Self {
            seed_hex: rng.get_seed().iter().map(|b| format!("{b:02x}")).collect(),
            stream: rng.get_stream(),
            word_pos: rng.get_word_pos().to_string(),
        }
    }

    pub fn restore(&self) -> Result<ChaCha8Rng, String> {
        use rand::SeedableRng;
        if self.seed_hex.len() != 64 {
            return Err(format!("rng seed {:?} is not 32 hex bytes", self.seed_hex));
        }
        let mut seed = [0u8; 32];
        for (i, byte) in seed.iter_mut().enumerate() {
            *byte = u8::from_str_radix(&self.seed_hex[2 * i..2 * i + 2], 16)
                .map_err(|e| e.to_string())?;
        }
        let word_pos: u128 = self
            .word_pos
            .parse()
            .map_err(|e: std::num::ParseIntError| e.to_string())?;
        let mut rng = ChaCha8Rng::from_seed(seed);
        rng.set_stream(self.stream);
        rng.set_word_pos(word_pos);
        Ok(rng)
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckpointMeta {
    pub format: String,
    pub config: TrainerConfig,
    pub counters: Counters,
    pub adam_step: u64,
    pub sample_rng: RngState,
    pub shuffle_rng: RngState,
    pub next_frame_id: u64,
    /// Caller state (e.g. an env batch's own counters), opaque here.
    pub extra: serde_json::Value,
}

#[derive(Debug, thiserror::Error)]
pub enum CheckpointLoadError {
    #[error(transparent)]
    Weights(#[from] LoadWeightsError),
    #[error("{path}: no askact metadata (not an askact checkpoint)")]
    NoMetadata { path: String },
    #[error("{path}: bad metadata: {reason}")]
    BadMetadata { path: String, reason: String },
    #[error("{path}: checkpoint is for policy config {found:?}, this trainer is {expected:?} (first differing tensor: {tensor})")]
    ConfigMismatch {
        path: String,
        expected: String,
        found: String,
        tensor: String,
    },
}

/// Names of the KL reference's weights in a checkpoint (present once PPO took one).
const REFERENCE_PREFIX: &str = "kl_reference.";

fn prefixed(prefix: &str, vars: &BTreeMap<String, tch::Tensor>) -> Vec<(String, tch::Tensor)> {
    vars.iter()
        .map(|(k, v)| (format!("{prefix}{k}"), v.shallow_clone()))
        .collect()
}

pub fn save(
    trainer: &Trainer,
    path: &Path,
    extra: serde_json::Value,
) -> Result<(), SaveWeightsError> {
    save_spread(trainer, path, extra, std::time::Duration::ZERO)
}

/// [`save`] with the file's write spread over `spread` (`learner.checkpoint_write_ms`).
pub fn save_spread(
    trainer: &Trainer,
    path: &Path,
    extra: serde_json::Value,
    spread: std::time::Duration,
) -> Result<(), SaveWeightsError> {
    let _span = tracing::info_span!("checkpoint_save", path = %path.display()).entered();
    let model = weights::sorted_vars(&trainer.vs);
    let mut named = prefixed("model.", &model);
    for slot in &trainer.adam.slots {
        named.push((
            format!("adam.exp_avg.{}", slot.name),
            slot.exp_avg.shallow_clone(),
        ));
        named.push((
            format!("adam.exp_avg_sq.{}", slot.name),
            slot.exp_avg_sq.shallow_clone(),
        ));
    }
    if let Some((reference, _)) = &trainer.reference {
        named.extend(prefixed(REFERENCE_PREFIX, &weights::sorted_vars(reference)));
    }
    let tensors = named
        .iter()
        .map(|(name, t)| weights::F32View::new(name, t).map(|view| (name.clone(), view)))
        .collect::<Result<Vec<_>, _>>()?;
    let meta = CheckpointMeta {
        format: FORMAT.into(),
        config: trainer.cfg.clone(),
        counters: trainer.counters,
        adam_step: trainer.adam.step,
        sample_rng: RngState::of(&trainer.sample_rng),
        shuffle_rng: RngState::of(&trainer.shuffle_rng),
        next_frame_id: trainer.agent.next_frame_id(),
        extra,
    };
    let json = serde_json::to_string(&meta).map_err(|e| SaveWeightsError::Convert {
        name: "metadata".into(),
        reason: e.to_string(),
    })?;
    weights::save_f32_spread(
        path,
        tensors,
        HashMap::from([(META_KEY.to_owned(), json)]),
        spread,
    )
}

/// Reads only the metadata (to build a trainer of the right config first).
pub fn read_meta(path: &Path) -> Result<CheckpointMeta, CheckpointLoadError> {
    let file = WeightFile::read(path)?;
    meta_of(&file)
}

fn meta_of(file: &WeightFile) -> Result<CheckpointMeta, CheckpointLoadError> {
    let p = file.path.display().to_string();
    let meta = file.metadata()?;
    let json = meta
        .get(META_KEY)
        .ok_or_else(|| CheckpointLoadError::NoMetadata { path: p.clone() })?;
    let meta: CheckpointMeta =
        serde_json::from_str(json).map_err(|e| CheckpointLoadError::BadMetadata {
            path: p.clone(),
            reason: e.to_string(),
        })?;
    if meta.format != FORMAT {
        return Err(CheckpointLoadError::BadMetadata {
            path: p,
            reason: format!("format {:?}, expected {FORMAT:?}", meta.format),
        });
    }
    Ok(meta)
}

/// Restores weights, optimizer, RNGs and counters into `trainer`; returns the
/// caller's `extra`. Nothing is modified unless every check passes.
pub fn load(trainer: &mut Trainer, path: &Path) -> Result<serde_json::Value, CheckpointLoadError> {
    let _span = tracing::info_span!("checkpoint_load", path = %path.display()).entered();
    let file = WeightFile::read(path)?;
    let meta = meta_of(&file)?;
    let p = file.path.display().to_string();
    let model = weights::sorted_vars(&trainer.vs);
    // Shapes first (names the tensor), then the config as a whole.
    if !meta.config.policy.same_model(&trainer.cfg.policy) {
        let tensor = model
            .iter()
            .find_map(
                |(name, t)| match file.tensor(&format!("model.{name}"), &t.size()) {
                    Err(
                        LoadWeightsError::Missing { name, .. }
                        | LoadWeightsError::Shape { name, .. },
                    ) => Some(name),
                    _ => None,
                },
            )
            .unwrap_or_else(|| "(none: same shapes, other settings)".into());
        return Err(CheckpointLoadError::ConfigMismatch {
            path: p,
            expected: trainer.cfg.policy.name.clone(),
            found: meta.config.policy.name.clone(),
            tensor,
        });
    }
    let bad = |reason: String| CheckpointLoadError::BadMetadata {
        path: p.clone(),
        reason,
    };
    let sample_rng = meta.sample_rng.restore().map_err(&bad)?;
    let shuffle_rng = meta.shuffle_rng.restore().map_err(&bad)?;
    // Stage and check the optimizer moments before the model is overwritten.
    let mut moments = Vec::with_capacity(trainer.adam.slots.len());
    for slot in &trainer.adam.slots {
        let shape = slot.param.size();
        moments.push((
            file.tensor(&format!("adam.exp_avg.{}", slot.name), &shape)?,
            file.tensor(&format!("adam.exp_avg_sq.{}", slot.name), &shape)?,
        ));
    }
    // PPO's KL reference, when the run had taken one and this config uses it.
    let has_reference = file
        .names()?
        .iter()
        .any(|n| n.starts_with(REFERENCE_PREFIX));
    let reference = if has_reference && trainer.cfg.ppo.ref_kl_coef > 0.0 {
        let (vs, policy) = trainer.frozen_copy().map_err(|e| bad(e.to_string()))?;
        let vars = weights::sorted_vars(&vs);
        weights::load_into(&file, &vars, REFERENCE_PREFIX, ExtraTensors::Refuse)?;
        Some((vs, policy))
    } else {
        None
    };
    weights::load_into(&file, &model, "model.", ExtraTensors::Refuse)?;
    trainer.reference = reference;
    let _guard = tch::no_grad_guard();
    for (slot, (m, v)) in trainer.adam.slots.iter_mut().zip(moments) {
        let device = slot.exp_avg.device();
        slot.exp_avg.copy_(&m.to_device(device));
        slot.exp_avg_sq.copy_(&v.to_device(device));
    }
    trainer.adam.step = meta.adam_step;
    trainer.counters = meta.counters;
    trainer.sample_rng = sample_rng;
    trainer.shuffle_rng = shuffle_rng;
    trainer.agent.set_next_frame_id(meta.next_frame_id);
    Ok(meta.extra)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ppo::Transition;
    use crate::toy::NavToy;
    use crate::train::VecEnv;
    use tch::Device;

    fn tokenizer() -> std::sync::Arc<crate::tokenizer::Tokenizer> {
        crate::train::tests::tokenizer()
    }

    fn config() -> TrainerConfig {
        let mut cfg = TrainerConfig {
            seed: 11,
            ..Default::default()
        };
        cfg.ppo.rollout_len = 4;
        cfg
    }

    fn weights_of(t: &Trainer) -> Vec<(String, Vec<u8>)> {
        weights::sorted_vars(&t.vs)
            .iter()
            .map(|(k, v)| (k.clone(), weights::f32_bytes(k, v).unwrap().1))
            .collect()
    }

    const N_ENVS: usize = 4;

    /// K updates straight == J updates, save, load into a fresh trainer, K − J more.
    #[test]
    fn resume_is_bit_exact() {
        assert_resume_is_bit_exact(config());
    }

    /// PPO's KL reference (taken at its first update) comes back from the checkpoint:
    /// were it taken again from the resumed policy, the KL term and so the weights after
    /// the resume would differ.
    #[test]
    fn a_resume_keeps_the_kl_reference() {
        let mut cfg = config();
        cfg.ppo.ref_kl_coef = 0.5;
        assert_resume_is_bit_exact(cfg);
    }

    fn assert_resume_is_bit_exact(config: TrainerConfig) {
        let config = || config.clone();
        tch::set_num_threads(1);
        let (k, j) = (4, 2);
        let mut straight = Trainer::new(config(), tokenizer(), N_ENVS, Device::Cpu).unwrap();
        let mut env = NavToy::new(N_ENVS, 5);
        for _ in 0..k {
            straight.iterate(&mut env).unwrap();
        }

        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ckpt.safetensors");
        let mut first = Trainer::new(config(), tokenizer(), N_ENVS, Device::Cpu).unwrap();
        let mut env = NavToy::new(N_ENVS, 5);
        for _ in 0..j {
            first.iterate(&mut env).unwrap();
        }
        save(
            &first,
            &path,
            serde_json::json!({ "toy_episodes": env.episodes() }),
        )
        .unwrap();
        drop(first);

        // A different seed proves everything comes from the file.
        let mut cfg = config();
        cfg.seed = 999;
        let mut resumed = Trainer::new(config(), tokenizer(), N_ENVS, Device::Cpu).unwrap();
        let _ = cfg;
        let extra = load(&mut resumed, &path).unwrap();
        let episodes = extra["toy_episodes"].as_u64().unwrap();
        let mut env = NavToy::at(N_ENVS, 5, episodes);
        assert_eq!(env.observe().unwrap().len(), N_ENVS);
        for _ in j..k {
            resumed.iterate(&mut env).unwrap();
        }
        assert_eq!(resumed.counters, straight.counters);
        assert_eq!(resumed.adam.step, straight.adam.step);
        let (a, b) = (weights_of(&straight), weights_of(&resumed));
        assert_eq!(a.len(), b.len());
        for ((name, wa), (_, wb)) in a.iter().zip(&b) {
            assert!(wa == wb, "{name} differs after resume");
        }
        for (sa, sb) in straight.adam.slots.iter().zip(&resumed.adam.slots) {
            assert!(
                sa.exp_avg.equal(&sb.exp_avg) && sa.exp_avg_sq.equal(&sb.exp_avg_sq),
                "{}",
                sa.name
            );
        }
    }

    #[test]
    fn truncated_or_foreign_checkpoints_are_clear_errors() {
        tch::set_num_threads(1);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ckpt.safetensors");
        let mut trainer = Trainer::new(config(), tokenizer(), N_ENVS, Device::Cpu).unwrap();
        save(&trainer, &path, serde_json::Value::Null).unwrap();
        let before = weights_of(&trainer);

        // Truncated.
        let bytes = std::fs::read(&path).unwrap();
        let cut = dir.path().join("cut.safetensors");
        std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
        let err = load(&mut trainer, &cut).unwrap_err().to_string();
        assert!(err.contains("truncated"), "{err}");

        // Another config (a wider MLP).
        let mut other = config();
        other.policy.decoder.intermediate_size = 96;
        let mut foreign = Trainer::new(other, tokenizer(), N_ENVS, Device::Cpu).unwrap();
        let err = load(&mut foreign, &path).unwrap_err().to_string();
        assert!(err.contains("language_model.model.layers.0.mlp."), "{err}");

        // Not a safetensors file at all.
        let junk = dir.path().join("junk.safetensors");
        std::fs::write(&junk, b"not a checkpoint").unwrap();
        let err = load(&mut trainer, &junk).unwrap_err().to_string();
        assert!(err.contains("not a valid safetensors file"), "{err}");

        assert!(
            before == weights_of(&trainer),
            "failed loads must not touch weights"
        );
    }

    #[test]
    fn non_finite_loss_stops_the_update_and_keeps_weights() {
        tch::set_num_threads(1);
        let mut trainer = Trainer::new(config(), tokenizer(), N_ENVS, Device::Cpu).unwrap();
        let mut env = NavToy::new(N_ENVS, 5);
        let (mut steps, next_values, _) = trainer.collect(&mut env).unwrap();
        // Every minibatch sees a NaN, so the very first one must stop the update.
        for s in &mut steps {
            s.reward = f32::NAN;
        }
        let before = weights_of(&trainer);
        let (adv, ret) = crate::ppo::compute_gae(&steps, N_ENVS, &next_values, 0.99, 0.95);
        let err = trainer
            .update_on(&steps, &adv, &ret, crate::ppo::Objective::Ppo)
            .unwrap_err();
        assert!(err.to_string().contains("non-finite loss"), "{err}");
        assert!(before == weights_of(&trainer));
        assert_eq!(trainer.adam.step, 0);
        let _: &[Transition] = &steps;
    }
}
