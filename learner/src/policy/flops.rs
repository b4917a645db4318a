//! An analytic count of the model FLOPs the forwards of this process ran (the
//! decoder's linear layers and attention, the vision encoder), for the bench's
//! MFU. Multiply-adds count 2; norms, activations, the resampler, the value head
//! and the LM-head rows are left out (each under 2% of the tiny model's). A
//! backward costs about twice its forward: the bench adds that for the update.

use std::sync::atomic::{AtomicU64, Ordering};

use super::vision::VisionConfig;

static FORWARD_FLOPS: AtomicU64 = AtomicU64::new(0);

/// FLOPs counted so far (all threads).
pub fn total() -> u64 {
    FORWARD_FLOPS.load(Ordering::Relaxed)
}

fn add(n: f64) {
    FORWARD_FLOPS.fetch_add(n as u64, Ordering::Relaxed);
}

/// The decoder sizes its FLOPs depend on (from `Qwen2Config`).
#[derive(Debug, Clone, Copy)]
pub struct DecoderShape {
    pub hidden: i64,
    pub heads: i64,
    pub kv_heads: i64,
    pub intermediate: i64,
    pub layers: i64,
}

/// One decoder forward of `rows` rows of `t_new` positions over `t_past` cached ones.
pub fn count_decoder(cfg: DecoderShape, rows: i64, t_new: i64, t_past: i64) {
    let d = cfg.hidden as f64;
    let head_dim = d / cfg.heads.max(1) as f64;
    let kv = head_dim * cfg.kv_heads as f64;
    let inter = cfg.intermediate as f64;
    // q, k, v, o projections and the SwiGLU's three matrices.
    let linear = 2.0 * (d * d + 2.0 * d * kv + d * d + 3.0 * d * inter);
    let positions = (rows * t_new) as f64;
    // Scores and the weighted sum, over every key (the mask is dense).
    let attention = 4.0 * positions * (t_new + t_past) as f64 * d;
    add(cfg.layers as f64 * (positions * linear + attention));
}

/// The vision encoder on `frames` frames of `image_size` pixels a side.
pub fn count_vision(cfg: &VisionConfig, image_size: i64, frames: i64) {
    let per_frame = match cfg {
        VisionConfig::TinyCnn(c) => {
            let (mut side, mut in_ch, mut sum) = (image_size, 3i64, 0f64);
            for &out_ch in &c.channels {
                side = (side + 2 - 3) / 2 + 1;
                sum += 2.0 * (side * side * out_ch * in_ch * 9) as f64;
                in_ch = out_ch;
            }
            sum
        }
        VisionConfig::Siglip(s) => {
            let n = (image_size / s.patch_size).pow(2) as f64;
            let d = s.hidden_size as f64;
            let patch = 2.0 * n * d * (3 * s.patch_size * s.patch_size) as f64;
            let layer =
                2.0 * n * (4.0 * d * d + 2.0 * d * s.intermediate_size as f64) + 4.0 * n * n * d;
            patch + s.num_hidden_layers as f64 * layer
        }
    };
    add(per_frame * frames as f64);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::qwen2::Qwen2Config;

    #[test]
    fn counts_grow_with_the_work() {
        let cfg = Qwen2Config::tiny().decoder_shape();
        let before = total();
        count_decoder(cfg, 2, 10, 0);
        let one = total() - before;
        count_decoder(cfg, 4, 10, 0);
        let two = total() - before - one;
        assert!(one > 0 && two > one, "{one} {two}");
        let before = total();
        count_vision(&VisionConfig::TinyCnn(Default::default()), 64, 1);
        // 3x3 stride-2 convolutions 3-16-32-64 at 64 px: 0.88 + 2.36 + 2.36 MFLOP.
        let cnn = total() - before;
        assert!((5_000_000..6_000_000).contains(&cnn), "{cnn}");
    }
}
