//! Perceiver resampler: k learned latents cross-attend to a frame's projected patch
//! features, so each frame costs the decoder only k tokens (the paper uses k = 4).

use serde::{Deserialize, Serialize};
use tch::nn::{Init, Path};
use tch::Tensor;

use super::layers::{attention, merge_heads, split_heads, LayerNorm, Linear, INIT_STD};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ResamplerConfig {
    /// Visual tokens per frame.
    pub num_latents: i64,
    pub depth: i64,
    pub heads: i64,
    /// Feed-forward width as a multiple of the decoder width.
    pub ff_mult: i64,
}

impl Default for ResamplerConfig {
    fn default() -> Self {
        Self {
            num_latents: 4,
            depth: 1,
            heads: 4,
            ff_mult: 2,
        }
    }
}

#[derive(Debug)]
struct ResamplerLayer {
    norm_media: LayerNorm,
    norm_latents: LayerNorm,
    to_q: Linear,
    to_k: Linear,
    to_v: Linear,
    to_out: Linear,
    ff_norm: LayerNorm,
    fc1: Linear,
    fc2: Linear,
    heads: i64,
}

impl ResamplerLayer {
    fn load(vs: Path, dim: i64, cfg: &ResamplerConfig) -> Self {
        let attn = &vs / "attn";
        let ff = &vs / "ff";
        Self {
            norm_media: LayerNorm::load(&attn / "norm_media", dim, 1e-5),
            norm_latents: LayerNorm::load(&attn / "norm_latents", dim, 1e-5),
            to_q: Linear::load(&attn / "to_q", dim, dim, false),
            to_k: Linear::load(&attn / "to_k", dim, dim, false),
            to_v: Linear::load(&attn / "to_v", dim, dim, false),
            to_out: Linear::load(&attn / "to_out", dim, dim, false),
            ff_norm: LayerNorm::load(&ff / "norm", dim, 1e-5),
            fc1: Linear::load(&ff / "fc1", dim, dim * cfg.ff_mult, false),
            fc2: Linear::load(&ff / "fc2", dim * cfg.ff_mult, dim, false),
            heads: cfg.heads,
        }
    }

    fn forward(&self, media: &Tensor, latents: &Tensor) -> Tensor {
        let m = self.norm_media.forward(media);
        let l = self.norm_latents.forward(latents);
        // Flamingo: keys/values over media and latents together.
        let kv_in = Tensor::cat(&[&m, &l], 1);
        let q = split_heads(&self.to_q.forward(&l), self.heads);
        let k = split_heads(&self.to_k.forward(&kv_in), self.heads);
        let v = split_heads(&self.to_v.forward(&kv_in), self.heads);
        let latents = latents
            + self
                .to_out
                .forward(&merge_heads(&attention(&q, &k, &v, None)));
        let h = self
            .fc1
            .forward(&self.ff_norm.forward(&latents))
            .gelu("none");
        &latents + self.fc2.forward(&h)
    }
}

#[derive(Debug)]
pub struct Resampler {
    latents: Tensor,
    media_pos: Tensor,
    layers: Vec<ResamplerLayer>,
    norm: LayerNorm,
}

impl Resampler {
    pub fn load(vs: Path, dim: i64, num_media: i64, cfg: &ResamplerConfig) -> Self {
        let layers_vs = &vs / "layers";
        let normal = Init::Randn {
            mean: 0.0,
            stdev: INIT_STD,
        };
        Self {
            latents: vs.var(
                "latents",
                &[cfg.num_latents, dim],
                Init::Randn {
                    mean: 0.0,
                    stdev: 1.0,
                },
            ),
            media_pos: vs.var("media_pos", &[num_media, dim], normal),
            layers: (0..cfg.depth)
                .map(|i| ResamplerLayer::load(&layers_vs / i, dim, cfg))
                .collect(),
            norm: LayerNorm::load(&vs / "norm", dim, 1e-5),
        }
    }

    /// `[F, N, D]` media → `[F, k, D]` visual tokens.
    pub fn forward(&self, media: &Tensor) -> Tensor {
        let f = media.size()[0];
        let media = media + self.media_pos.unsqueeze(0);
        let size = self.latents.size();
        let mut latents = self
            .latents
            .unsqueeze(0)
            .expand([f, size[0], size[1]], false);
        for layer in &self.layers {
            latents = layer.forward(&media, &latents);
        }
        self.norm.forward(&latents)
    }
}
