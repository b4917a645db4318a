//! The VLA policy, LLaVA-OneVision style: vision encoder → projector → Perceiver
//! resampler (k tokens per frame) → Qwen2 decoder over the interleaved context →
//! value head. One file per model part; variable paths mirror the checkpoint keys
//! (`vision_tower.*`, `multi_modal_projector.*`, `resampler.*`,
//! `language_model.model.*`, `value_head.*`).
//!
//! **Context and truncation.** An env's context is the instruction prefix, then one
//! group per step: its k visual tokens, the action prompt, the action's tokens
//! (ending in `<|im_end|>`), and the user's answer if it asked. At most
//! `max_context_tokens` tokens are fed; when the next decision would not fit (with
//! room for the longest valid action), the oldest step groups are dropped whole,
//! the instruction prefix is always kept, and the env's KV cache is rebuilt from the
//! truncated context (its positions restart at 0, exactly as the PPO update sees it).
//! With `truncate_keep` below 1 an overflow drops steps until the context fits in that
//! fraction of `max_context_tokens`: the rebuild (a full forward of the kept context)
//! then comes once every few steps instead of at every step, and the decisions between
//! two rebuilds share one prefix, so the PPO update feeds them as one decoder row.

pub mod cache;
pub mod flops;
pub mod layers;
pub mod projector;
pub mod qwen2;
pub mod resampler;
pub mod value_head;
pub mod vision;

use std::collections::HashMap;

use serde::{Deserialize, Serialize};
use tch::nn::Path;
use tch::{Device, Kind, Tensor};

pub use qwen2::Qwen2Config;
pub use resampler::ResamplerConfig;
pub use vision::{SiglipConfig, TinyCnnConfig, VisionConfig};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PolicyConfig {
    /// `tiny` or `llava-ov-0.5b` for the built-in shapes; any name for a custom one.
    pub name: String,
    /// Square input frames of this many pixels per side.
    pub image_size: i64,
    pub vision: VisionConfig,
    pub resampler: ResamplerConfig,
    pub decoder: Qwen2Config,
    pub value_hidden: i64,
    /// Longest context fed to the decoder (see the module docs for truncation).
    pub max_context_tokens: usize,
    /// On overflow, drop whole oldest steps until the context fits in this fraction
    /// of `max_context_tokens` (1 = drop just enough, at every step once full).
    #[serde(skip_serializing_if = "is_one")]
    pub truncate_keep: f64,
    /// Longest free-form question, in tokens, in free-decoding mode.
    pub max_free_tokens: usize,
    /// Decode the update's rows with the causal attention kernel (no mask tensor;
    /// rows are right-padded, so a real position never sees padding) instead of an
    /// explicit `[B, 1, T, T]` mask, which forces the kernel that materialises every
    /// score. The same values up to float rounding; false is the earlier path, kept
    /// for the bench's baseline.
    #[serde(skip_serializing_if = "is_true")]
    pub causal_kernel: bool,
}

// Off-by-default settings stay out of the serialized config, so config hashes of runs
// that do not use them do not change.
fn is_one(x: &f64) -> bool {
    *x == 1.0
}

fn is_true(x: &bool) -> bool {
    *x
}

impl Default for PolicyConfig {
    fn default() -> Self {
        Self::tiny()
    }
}

#[derive(Debug, thiserror::Error)]
pub enum PolicyConfigError {
    #[error("unknown policy config {0:?}; built-in configs are \"tiny\" and \"llava-ov-0.5b\"")]
    UnknownName(String),
    #[error("invalid policy config {name}: {reason}")]
    Invalid { name: String, reason: String },
}

impl PolicyConfig {
    pub fn tiny() -> Self {
        Self {
            name: "tiny".into(),
            image_size: 64,
            vision: VisionConfig::TinyCnn(TinyCnnConfig::default()),
            resampler: ResamplerConfig::default(),
            decoder: Qwen2Config::tiny(),
            value_hidden: 64,
            max_context_tokens: 512,
            truncate_keep: 1.0,
            max_free_tokens: 24,
            causal_kernel: true,
        }
    }

    /// LLaVA-OneVision-0.5B: SigLIP-so400m (384 px) + Qwen2-0.5B, with the paper's
    /// resampler to 4 tokens per frame.
    pub fn llava_ov_0_5b() -> Self {
        Self {
            name: "llava-ov-0.5b".into(),
            image_size: 384,
            vision: VisionConfig::Siglip(SiglipConfig::default()),
            resampler: ResamplerConfig {
                num_latents: 4,
                depth: 2,
                heads: 14,
                ff_mult: 4,
            },
            decoder: Qwen2Config::qwen2_0_5b(),
            value_hidden: 512,
            max_context_tokens: 4096,
            truncate_keep: 1.0,
            max_free_tokens: 48,
            causal_kernel: true,
        }
    }

    pub fn named(name: &str) -> Result<Self, PolicyConfigError> {
        match name {
            "tiny" => Ok(Self::tiny()),
            "llava-ov-0.5b" => Ok(Self::llava_ov_0_5b()),
            other => Err(PolicyConfigError::UnknownName(other.to_owned())),
        }
    }

    pub fn validate(&self) -> Result<(), PolicyConfigError> {
        let invalid = |reason: String| PolicyConfigError::Invalid {
            name: self.name.clone(),
            reason,
        };
        self.decoder.validate().map_err(invalid)?;
        if self.decoder.hidden_size % self.resampler.heads != 0 {
            return Err(invalid(format!(
                "decoder hidden_size {} is not a multiple of resampler heads {}",
                self.decoder.hidden_size, self.resampler.heads
            )));
        }
        if let VisionConfig::Siglip(s) = &self.vision {
            // 384 px at patch 14 gives 27×27 patches: the convolution drops the rest.
            if self.image_size < s.patch_size || s.hidden_size % s.num_attention_heads != 0 {
                return Err(invalid(format!(
                    "SigLIP: image {} px < patch {} px, or hidden {} not a multiple of heads {}",
                    self.image_size, s.patch_size, s.hidden_size, s.num_attention_heads
                )));
            }
        }
        if self.max_context_tokens < 16 {
            return Err(invalid(format!(
                "max_context_tokens {} is too small",
                self.max_context_tokens
            )));
        }
        if !(self.truncate_keep > 0.0 && self.truncate_keep <= 1.0) {
            return Err(invalid(format!(
                "truncate_keep {} is not in (0, 1]",
                self.truncate_keep
            )));
        }
        Ok(())
    }

    /// The same weights and inputs: equal but for how contexts are truncated and
    /// which attention kernel runs, which a run may change on resume.
    pub fn same_model(&self, other: &Self) -> bool {
        let mut other = other.clone();
        other.truncate_keep = self.truncate_keep;
        other.causal_kernel = self.causal_kernel;
        *self == other
    }

    /// Tokens a context may keep after an overflow (see `truncate_keep`).
    pub fn truncated_len(&self) -> usize {
        (self.max_context_tokens as f64 * self.truncate_keep) as usize
    }

    pub fn visual_tokens_per_frame(&self) -> usize {
        self.resampler.num_latents as usize
    }
}

/// One RGB frame, uint8 `[H, W, 3]` (as rendered), with an id unique within a run so frames shared
/// by many stored contexts are encoded once per minibatch.
#[derive(Debug)]
pub struct Frame {
    pub id: u64,
    pub pixels: Tensor,
}

impl Clone for Frame {
    fn clone(&self) -> Self {
        // Shares storage: contexts hold many references to the same frame.
        Self {
            id: self.id,
            pixels: self.pixels.shallow_clone(),
        }
    }
}

/// A piece of context: text tokens, an action's tokens, or one frame (which becomes k
/// visual tokens).
#[derive(Debug, Clone)]
pub enum Segment {
    Text(Vec<u32>),
    /// A decision's tokens, marked with who chose it, so the context LM can leave out
    /// the policy's own actions (`ppo.context_lm_actions`).
    Action {
        tokens: Vec<u32>,
        expert: bool,
    },
    Frame(Frame),
}

impl Segment {
    pub fn token_len(&self, visual_per_frame: usize) -> usize {
        match self {
            Self::Text(ids) | Self::Action { tokens: ids, .. } => ids.len(),
            Self::Frame(_) => visual_per_frame,
        }
    }
}

pub fn segments_len(segments: &[Segment], visual_per_frame: usize) -> usize {
    segments.iter().map(|s| s.token_len(visual_per_frame)).sum()
}

#[derive(Debug, thiserror::Error)]
pub enum EmbedError {
    #[error("frame {id} has shape {shape:?}; expected uint8 [{size}, {size}, 3] (H, W, RGB)")]
    BadFrame { id: u64, shape: Vec<i64>, size: i64 },
    #[error("token id {id} is outside the decoder vocabulary of {vocab}")]
    TokenOutOfVocab { id: u32, vocab: i64 },
}

/// The visual tokens of a set of rows' distinct frames.
struct VisualTokens {
    tokens: Option<Tensor>,
    slot: HashMap<u64, i64>,
}

/// Hidden states of rows decoded in length buckets ([`Policy::forward_rows_bucketed`]).
#[derive(Debug)]
pub struct BucketedHidden {
    /// `[P, D]`: each bucket's `[B_b * T_b, D]`, one after another.
    pub flat: Tensor,
    /// Where each row's position 0 lies in `flat`.
    pub row_start: Vec<i64>,
    pub lens: Vec<i64>,
    /// Real tokens over all rows, and positions decoded (real plus padding).
    pub tokens: i64,
    pub padded_tokens: i64,
}

/// Embedded, right-padded rows.
#[derive(Debug)]
pub struct EmbeddedRows {
    /// `[B, T, D]`.
    pub embeds: Tensor,
    pub lens: Vec<i64>,
}

/// libtorch's default generator is one per process: a fresh init draws from it,
/// so two threads building at once (parallel tests, a bench beside a trainer)
/// would interleave draws and make "same seed, same weights" false.
static TORCH_RNG: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Runs `f` with libtorch's default generator seeded to `seed` and held by this
/// thread alone.
pub fn with_torch_rng<T>(seed: i64, f: impl FnOnce() -> T) -> T {
    // A poisoned lock only means another thread panicked while drawing; the
    // generator is re-seeded here anyway.
    let _held = TORCH_RNG
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    tch::manual_seed(seed);
    f()
}

#[derive(Debug)]
pub struct Policy {
    pub cfg: PolicyConfig,
    pub vision_tower: vision::VisionTower,
    pub projector: projector::Projector,
    pub resampler: resampler::Resampler,
    pub language_model: qwen2::Qwen2ForCausalLM,
    pub value_head: value_head::ValueHead,
    pub device: Device,
}

impl Policy {
    /// Creates the variables under `vs` with an init drawn from `seed`: the same
    /// seed gives the same weights, whatever other threads do.
    pub fn build_seeded(
        vs: &Path,
        cfg: &PolicyConfig,
        seed: i64,
    ) -> Result<Self, PolicyConfigError> {
        with_torch_rng(seed, || Self::build_unlocked(vs, cfg))
    }

    /// Creates the variables under `vs` (fresh init from the generator's current
    /// state; load weights afterwards).
    pub fn build(vs: &Path, cfg: &PolicyConfig) -> Result<Self, PolicyConfigError> {
        let _held = TORCH_RNG
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        Self::build_unlocked(vs, cfg)
    }

    fn build_unlocked(vs: &Path, cfg: &PolicyConfig) -> Result<Self, PolicyConfigError> {
        cfg.validate()?;
        let d = cfg.decoder.hidden_size;
        let num_media = cfg.vision.num_patches(cfg.image_size);
        Ok(Self {
            cfg: cfg.clone(),
            vision_tower: vision::VisionTower::load(
                vs / "vision_tower",
                &cfg.vision,
                cfg.image_size,
            ),
            projector: projector::Projector::load(
                vs / "multi_modal_projector",
                cfg.vision.feature_dim(),
                d,
            ),
            resampler: resampler::Resampler::load(vs / "resampler", d, num_media, &cfg.resampler),
            language_model: qwen2::Qwen2ForCausalLM::load(vs / "language_model", &cfg.decoder),
            value_head: value_head::ValueHead::load(vs / "value_head", d, cfg.value_hidden),
            device: vs.device(),
        })
    }

    pub fn hidden_size(&self) -> i64 {
        self.cfg.decoder.hidden_size
    }

    /// uint8 frames `[F, H, W, 3]` → visual tokens `[F, k, D]`.
    pub fn encode_frames(&self, frames_u8: &Tensor) -> Tensor {
        flops::count_vision(&self.cfg.vision, self.cfg.image_size, frames_u8.size()[0]);
        // Frames arrive as rendered, `[F, H, W, 3]`; the channel move is a view here and
        // the float conversion inside the tower is the one pass over the pixels.
        let nchw = frames_u8.to_device(self.device).permute([0, 3, 1, 2]);
        let feats = self.vision_tower.forward(&nchw);
        self.resampler.forward(&self.projector.forward(&feats))
    }

    fn check_frame(&self, frame: &Frame) -> Result<(), EmbedError> {
        let s = self.cfg.image_size;
        let shape = frame.pixels.size();
        if shape != [s, s, 3] || frame.pixels.kind() != Kind::Uint8 {
            return Err(EmbedError::BadFrame {
                id: frame.id,
                shape,
                size: s,
            });
        }
        Ok(())
    }

    /// Embeds each row of segments and right-pads to the longest row. Each distinct
    /// frame (by id) goes through the vision stack once.
    pub fn embed_rows(&self, rows: &[Vec<Segment>]) -> Result<EmbeddedRows, EmbedError> {
        let visual = self.encode_distinct_frames(rows)?;
        let refs: Vec<&Vec<Segment>> = rows.iter().collect();
        self.embed_with(&refs, &visual)
    }

    /// Every distinct frame of `rows` through the vision stack once: the visual tokens
    /// `[F * k, D]` (None without frames) and each frame id's slot in them.
    fn encode_distinct_frames(&self, rows: &[Vec<Segment>]) -> Result<VisualTokens, EmbedError> {
        let mut slot: HashMap<u64, i64> = HashMap::new();
        let mut frames: Vec<Tensor> = Vec::new();
        for seg in rows.iter().flatten() {
            if let Segment::Frame(frame) = seg {
                if let std::collections::hash_map::Entry::Vacant(e) = slot.entry(frame.id) {
                    self.check_frame(frame)?;
                    e.insert(frames.len() as i64);
                    frames.push(frame.pixels.shallow_clone());
                }
            }
        }
        let tokens = (!frames.is_empty()).then(|| {
            self.encode_frames(&Tensor::stack(&frames, 0))
                .reshape([-1, self.hidden_size()])
        });
        Ok(VisualTokens { tokens, slot })
    }

    /// `rows` embedded and right-padded to the longest of them, with their frames'
    /// tokens taken from `visual`.
    fn embed_with(
        &self,
        rows: &[&Vec<Segment>],
        visual: &VisualTokens,
    ) -> Result<EmbeddedRows, EmbedError> {
        let k = self.cfg.visual_tokens_per_frame();
        let vocab = self.cfg.decoder.vocab_size;
        let lens: Vec<i64> = rows.iter().map(|r| segments_len(r, k) as i64).collect();
        let t_max = lens.iter().copied().max().unwrap_or(0).max(1);
        let b = rows.len() as i64;
        let mut ids = vec![0i64; (b * t_max) as usize];
        let mut visual_positions: Vec<i64> = Vec::new();
        let mut visual_rows: Vec<i64> = Vec::new();
        for (row_idx, row) in rows.iter().enumerate() {
            let mut t = row_idx as i64 * t_max;
            for seg in row.iter() {
                match seg {
                    Segment::Text(tokens) | Segment::Action { tokens, .. } => {
                        for &id in tokens {
                            if i64::from(id) >= vocab {
                                return Err(EmbedError::TokenOutOfVocab { id, vocab });
                            }
                            ids[t as usize] = i64::from(id);
                            t += 1;
                        }
                    }
                    Segment::Frame(frame) => {
                        // Every frame of these rows was encoded into `visual`.
                        let slot = visual.slot.get(&frame.id).copied().unwrap_or(0);
                        for j in 0..k as i64 {
                            visual_positions.push(t);
                            visual_rows.push(slot * k as i64 + j);
                            t += 1;
                        }
                    }
                }
            }
        }
        let d = self.hidden_size();
        let ids = Tensor::from_slice(&ids).to_device(self.device);
        let mut embeds = self.language_model.model.embed_tokens.forward(&ids);
        if let (Some(tokens), false) = (&visual.tokens, visual_rows.is_empty()) {
            let rows_idx = Tensor::from_slice(&visual_rows).to_device(self.device);
            let pos_idx = Tensor::from_slice(&visual_positions).to_device(self.device);
            embeds = embeds.index_copy(0, &pos_idx, &tokens.index_select(0, &rows_idx));
        }
        Ok(EmbeddedRows {
            embeds: embeds.view([b, t_max, d]),
            lens,
        })
    }

    /// Full-sequence decoder over right-padded rows: hidden states `[B, T, D]` and the
    /// real length of each row.
    pub fn forward_rows(&self, rows: &[Vec<Segment>]) -> Result<(Tensor, Vec<i64>), EmbedError> {
        let emb = self.embed_rows(rows)?;
        Ok((self.decode(&emb), emb.lens))
    }

    fn decode(&self, emb: &EmbeddedRows) -> Tensor {
        let size = emb.embeds.size();
        let (b, t) = (size[0], size[1]);
        let positions = Tensor::arange(t, (Kind::Int64, self.device))
            .unsqueeze(0)
            .expand([b, t], false);
        let mask = if self.cfg.causal_kernel {
            qwen2::AttnMask::Causal
        } else {
            let lens = Tensor::from_slice(&emb.lens).to_device(self.device);
            let key_valid = Tensor::arange(t, (Kind::Int64, self.device))
                .unsqueeze(0)
                .lt_tensor(&lens.unsqueeze(1)); // [B, T]
            let causal = qwen2::causal_mask(t, self.device).unsqueeze(0); // [1, T, T]
            let eye = Tensor::eye(t, (Kind::Bool, self.device)).unsqueeze(0);
            // Padded queries attend to themselves only, so no row of the mask is empty.
            qwen2::AttnMask::Explicit(
                causal
                    .logical_and(&key_valid.unsqueeze(1))
                    .logical_or(&eye)
                    .unsqueeze(1),
            )
        };
        self.language_model
            .model
            .forward_embeds(&emb.embeds, &positions, &mask, None)
    }

    /// [`Policy::forward_rows`] over buckets of rows of similar length, so short rows
    /// are not padded to the longest: longest first, a row joins the current bucket
    /// while its length is at least `min_fill` of the bucket's first (0 = one bucket).
    /// Frames still go through the vision stack once. A row's hidden state at position
    /// p is `flat[row_start[row] + p]`; the values are the unbucketed ones (the decoder
    /// is causal and masks padding), up to float rounding.
    pub fn forward_rows_bucketed(
        &self,
        rows: &[Vec<Segment>],
        min_fill: f64,
    ) -> Result<BucketedHidden, EmbedError> {
        let k = self.cfg.visual_tokens_per_frame();
        let lens: Vec<i64> = rows.iter().map(|r| segments_len(r, k) as i64).collect();
        let visual = self.encode_distinct_frames(rows)?;
        let mut order: Vec<usize> = (0..rows.len()).collect();
        order.sort_by_key(|&i| std::cmp::Reverse(lens[i]));
        let mut row_start = vec![0i64; rows.len()];
        let (mut flats, mut offset, mut padded) = (Vec::new(), 0i64, 0i64);
        let mut rest = &order[..];
        while let Some(&first) = rest.first() {
            let floor = min_fill * lens[first] as f64;
            let n = rest
                .iter()
                .take_while(|&&i| lens[i] as f64 >= floor)
                .count();
            let (bucket, tail) = rest.split_at(n.max(1));
            rest = tail;
            let refs: Vec<&Vec<Segment>> = bucket.iter().map(|&i| &rows[i]).collect();
            let emb = self.embed_with(&refs, &visual)?;
            let t = emb.embeds.size()[1];
            for (j, &i) in bucket.iter().enumerate() {
                row_start[i] = offset + j as i64 * t;
            }
            let hidden = self.decode(&emb);
            let rows_t = bucket.len() as i64 * t;
            flats.push(hidden.reshape([rows_t, self.hidden_size()]));
            offset += rows_t;
            padded += rows_t;
        }
        let flat = match flats.len() {
            1 => flats.remove(0),
            _ => Tensor::cat(&flats, 0),
        };
        Ok(BucketedHidden {
            flat,
            row_start,
            tokens: lens.iter().sum(),
            padded_tokens: padded,
            lens,
        })
    }

    /// Parameter count of every variable under the store.
    pub fn parameter_count(vs: &tch::nn::VarStore) -> i64 {
        vs.variables().values().map(|t| t.numel() as i64).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiny_builds_and_encodes_frames_to_k_tokens() {
        tch::set_num_threads(1);
        let vs = tch::nn::VarStore::new(Device::Cpu);
        let cfg = PolicyConfig::tiny();
        let policy = Policy::build(&vs.root(), &cfg).unwrap();
        let frames = Tensor::zeros([2, 64, 64, 3], (Kind::Uint8, Device::Cpu));
        let tokens = tch::no_grad(|| policy.encode_frames(&frames));
        assert_eq!(tokens.size(), [2, 4, cfg.decoder.hidden_size]);
        let params = Policy::parameter_count(&vs);
        eprintln!("tiny: {params} parameters");
        assert!(params > cfg.decoder.vocab_size * cfg.decoder.hidden_size);
    }

    #[test]
    fn length_buckets_give_each_row_the_unbucketed_hidden_states() {
        tch::set_num_threads(1);
        tch::manual_seed(7);
        let vs = tch::nn::VarStore::new(Device::Cpu);
        let policy = Policy::build(&vs.root(), &PolicyConfig::tiny()).unwrap();
        let frame = |id: u64| {
            Segment::Frame(Frame {
                id,
                pixels: Tensor::randint(255, [64, 64, 3], (Kind::Uint8, Device::Cpu)),
            })
        };
        // One long row and three short ones; frame 1 is shared across lengths.
        let shared = frame(1);
        let text = |n: u32| Segment::Text((10..10 + n).collect());
        let rows = vec![
            vec![text(40), shared.clone(), text(30)],
            vec![text(3), shared.clone()],
            vec![text(5), frame(2), text(2)],
            vec![text(60), frame(3), text(20)],
        ];
        let (padded, lens) = tch::no_grad(|| policy.forward_rows(&rows)).unwrap();
        let t = padded.size()[1];
        let d = policy.hidden_size();
        let flat_padded = padded.reshape([-1, d]);
        let one = tch::no_grad(|| policy.forward_rows_bucketed(&rows, 0.0)).unwrap();
        let buckets = tch::no_grad(|| policy.forward_rows_bucketed(&rows, 0.75)).unwrap();
        assert_eq!(one.padded_tokens, 4 * t);
        assert_eq!(buckets.tokens, lens.iter().sum::<i64>());
        // Lengths 84, 74, 11, 7: padding 10 positions in buckets, 160 in one batch.
        let pad = |h: &BucketedHidden| h.padded_tokens - h.tokens;
        assert_eq!((pad(&buckets), pad(&one)), (10, 160));
        for (r, &len) in lens.iter().enumerate() {
            let want = flat_padded.narrow(0, r as i64 * t, len);
            for got in [&one, &buckets] {
                let have = got.flat.narrow(0, got.row_start[r], len);
                let diff = (&have - &want).abs().max().double_value(&[]);
                assert!(diff < 1e-5, "row {r}: {diff}");
            }
        }
    }

    #[test]
    fn the_causal_kernel_gives_the_masked_values_and_gradients() {
        tch::set_num_threads(1);
        let rows = vec![
            vec![Segment::Text((10..70).collect())],
            vec![Segment::Text((20..33).collect())],
        ];
        // The same weights under both kernels: hidden states of the real positions,
        // and the gradient of a loss on them.
        let run = |causal_kernel: bool| {
            let vs = tch::nn::VarStore::new(Device::Cpu);
            let cfg = PolicyConfig {
                causal_kernel,
                ..PolicyConfig::tiny()
            };
            // Seeded on its own: tests beside this one draw from the global generator.
            let policy = Policy::build_seeded(&vs.root(), &cfg, 11).unwrap();
            let (hidden, lens) = policy.forward_rows(&rows).unwrap();
            let real: Vec<Tensor> = lens
                .iter()
                .enumerate()
                .map(|(r, &len)| hidden.get(r as i64).narrow(0, 0, len))
                .collect();
            let real = Tensor::cat(&real, 0);
            real.square().sum(Kind::Float).backward();
            let grads: Vec<Tensor> = vs
                .trainable_variables()
                .iter()
                .filter(|v| v.grad().defined())
                .map(|v| v.grad().flatten(0, -1))
                .collect();
            (real.detach(), Tensor::cat(&grads, 0))
        };
        let (h_fast, g_fast) = run(true);
        let (h_mask, g_mask) = run(false);
        let dh = (&h_fast - &h_mask).abs().max().double_value(&[]);
        let dg = (&g_fast - &g_mask).abs().max().double_value(&[]);
        let g_scale = g_mask.abs().max().double_value(&[]);
        assert!(dh < 1e-5, "hidden states differ by {dh}");
        assert!(
            dg < 1e-4 * g_scale.max(1.0),
            "gradients differ by {dg} (scale {g_scale})"
        );
    }

    #[test]
    fn bad_configs_are_refused_by_name() {
        let mut cfg = PolicyConfig::tiny();
        cfg.decoder.num_key_value_heads = 3;
        assert!(cfg
            .validate()
            .unwrap_err()
            .to_string()
            .contains("num_key_value_heads"));
        assert!(PolicyConfig::named("huge")
            .unwrap_err()
            .to_string()
            .contains("llava-ov-0.5b"));
        let toml_like = serde_json::json!({ "name": "x", "bogus": 1 });
        assert!(serde_json::from_value::<PolicyConfig>(toml_like).is_err());
    }

    /// The paper-size model (SigLIP-so400m + Qwen2-0.5B): builds, runs one forward
    /// on the CPU and prints its parameter count. Needs ~4 GB of RAM and a few
    /// minutes on one thread, hence ignored by default:
    /// `cargo test -p learner --release full_size -- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn full_size_builds_and_runs_one_forward() {
        tch::set_num_threads(2);
        let vs = tch::nn::VarStore::new(Device::Cpu);
        let cfg = PolicyConfig::llava_ov_0_5b();
        let policy = Policy::build(&vs.root(), &cfg).unwrap();
        let params = Policy::parameter_count(&vs);
        println!(
            "llava-ov-0.5b: {params} parameters ({:.3} B)",
            params as f64 / 1e9
        );
        let frame = Frame {
            id: 0,
            pixels: Tensor::zeros([384, 384, 3], (Kind::Uint8, Device::Cpu)),
        };
        let row = vec![
            Segment::Text(vec![151_644, 9_707, 25]),
            Segment::Frame(frame),
            Segment::Text(vec![2_552, 25]),
        ];
        let (hidden, lens) = tch::no_grad(|| policy.forward_rows(&[row]).unwrap());
        assert_eq!(lens, vec![9]);
        assert_eq!(hidden.size(), [1, 9, 896]);
        let logits = tch::no_grad(|| policy.language_model.logits(&hidden.narrow(1, 8, 1)));
        assert_eq!(logits.size(), [1, 1, 151_936]);
        assert!(bool::try_from(logits.isfinite().all()).unwrap());
    }
}
