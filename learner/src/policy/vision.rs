//! Vision encoders: a small CNN for the CPU-trainable `tiny` config, and the SigLIP
//! vision transformer of LLaVA-OneVision (`vision_tower.vision_model.*` keys).
//! Both map uint8 RGB frames `[F, 3, H, W]` to patch features `[F, N, C]`.

use serde::{Deserialize, Serialize};
use tch::nn::{Init, Path};
use tch::{Kind, Tensor};

use super::layers::{attention, merge_heads, split_heads, Embedding, LayerNorm, Linear};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TinyCnnConfig {
    /// Output channels of each stride-2 3×3 convolution.
    pub channels: Vec<i64>,
}

impl Default for TinyCnnConfig {
    fn default() -> Self {
        Self {
            channels: vec![16, 32, 64],
        }
    }
}

/// SigLIP vision config (field names as in the checkpoint's `vision_config`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SiglipConfig {
    pub hidden_size: i64,
    pub intermediate_size: i64,
    pub num_hidden_layers: i64,
    pub num_attention_heads: i64,
    pub patch_size: i64,
    pub layer_norm_eps: f64,
}

impl Default for SiglipConfig {
    /// SigLIP-so400m/14 at 384 px as LLaVA-OneVision ships it (26 of its 27 layers).
    fn default() -> Self {
        Self {
            hidden_size: 1152,
            intermediate_size: 4304,
            num_hidden_layers: 26,
            num_attention_heads: 16,
            patch_size: 14,
            layer_norm_eps: 1e-6,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", content = "params")]
pub enum VisionConfig {
    TinyCnn(TinyCnnConfig),
    Siglip(SiglipConfig),
}

impl VisionConfig {
    /// Feature width `C` of the patch features.
    pub fn feature_dim(&self) -> i64 {
        match self {
            Self::TinyCnn(c) => c.channels.last().copied().unwrap_or(3),
            Self::Siglip(c) => c.hidden_size,
        }
    }

    /// Patch count `N` for a square image of `image_size` pixels.
    pub fn num_patches(&self, image_size: i64) -> i64 {
        match self {
            Self::TinyCnn(c) => {
                let mut side = image_size;
                for _ in &c.channels {
                    side = (side + 2 - 3) / 2 + 1;
                }
                side * side
            }
            Self::Siglip(c) => (image_size / c.patch_size).pow(2),
        }
    }
}

#[derive(Debug)]
pub struct TinyCnn {
    convs: Vec<(Tensor, Tensor)>,
}

impl TinyCnn {
    pub fn load(vs: Path, cfg: &TinyCnnConfig) -> Self {
        let convs_vs = &vs / "convs";
        let mut in_ch = 3;
        let convs = cfg
            .channels
            .iter()
            .enumerate()
            .map(|(i, &out_ch)| {
                let p = &convs_vs / i;
                let w = p.var(
                    "weight",
                    &[out_ch, in_ch, 3, 3],
                    Init::Kaiming {
                        dist: tch::nn::init::NormalOrUniform::Uniform,
                        fan: tch::nn::init::FanInOut::FanIn,
                        non_linearity: tch::nn::init::NonLinearity::ReLU,
                    },
                );
                let b = p.var("bias", &[out_ch], Init::Const(0.0));
                in_ch = out_ch;
                (w, b)
            })
            .collect();
        Self { convs }
    }

    fn forward(&self, pixels: &Tensor) -> Tensor {
        let mut xs = pixels.shallow_clone();
        for (w, b) in &self.convs {
            xs = xs.conv2d(w, Some(b), [2, 2], [1, 1], [1, 1], 1).relu();
        }
        // [F, C, h, w] → [F, h*w, C]
        xs.flatten(2, 3).transpose(1, 2)
    }
}

#[derive(Debug)]
struct SiglipLayer {
    layer_norm1: LayerNorm,
    q_proj: Linear,
    k_proj: Linear,
    v_proj: Linear,
    out_proj: Linear,
    layer_norm2: LayerNorm,
    fc1: Linear,
    fc2: Linear,
    heads: i64,
}

impl SiglipLayer {
    fn load(vs: Path, cfg: &SiglipConfig) -> Self {
        let d = cfg.hidden_size;
        let attn = &vs / "self_attn";
        let mlp = &vs / "mlp";
        Self {
            layer_norm1: LayerNorm::load(&vs / "layer_norm1", d, cfg.layer_norm_eps),
            q_proj: Linear::load(&attn / "q_proj", d, d, true),
            k_proj: Linear::load(&attn / "k_proj", d, d, true),
            v_proj: Linear::load(&attn / "v_proj", d, d, true),
            out_proj: Linear::load(&attn / "out_proj", d, d, true),
            layer_norm2: LayerNorm::load(&vs / "layer_norm2", d, cfg.layer_norm_eps),
            fc1: Linear::load(&mlp / "fc1", d, cfg.intermediate_size, true),
            fc2: Linear::load(&mlp / "fc2", cfg.intermediate_size, d, true),
            heads: cfg.num_attention_heads,
        }
    }

    fn forward(&self, xs: &Tensor) -> Tensor {
        let h = self.layer_norm1.forward(xs);
        let q = split_heads(&self.q_proj.forward(&h), self.heads);
        let k = split_heads(&self.k_proj.forward(&h), self.heads);
        let v = split_heads(&self.v_proj.forward(&h), self.heads);
        let xs = xs
            + self
                .out_proj
                .forward(&merge_heads(&attention(&q, &k, &v, None)));
        let h = self
            .fc1
            .forward(&self.layer_norm2.forward(&xs))
            .gelu("tanh");
        &xs + self.fc2.forward(&h)
    }
}

#[derive(Debug)]
pub struct Siglip {
    patch_weight: Tensor,
    patch_bias: Tensor,
    position_embedding: Embedding,
    layers: Vec<SiglipLayer>,
    /// Loaded so checkpoints map one to one; LLaVA-OneVision takes the last layer's
    /// output before this norm, so features do not pass through it.
    _post_layernorm: LayerNorm,
    patch_size: i64,
}

impl Siglip {
    pub fn load(vs: Path, cfg: &SiglipConfig, image_size: i64) -> Self {
        let emb = &vs / "embeddings";
        let patch = &emb / "patch_embedding";
        let d = cfg.hidden_size;
        let p = cfg.patch_size;
        let num_patches = (image_size / p).pow(2);
        let enc = &vs / "encoder" / "layers";
        Self {
            patch_weight: patch.var(
                "weight",
                &[d, 3, p, p],
                Init::Randn {
                    mean: 0.0,
                    stdev: super::layers::INIT_STD,
                },
            ),
            patch_bias: patch.var("bias", &[d], Init::Const(0.0)),
            position_embedding: Embedding::load(&emb / "position_embedding", num_patches, d),
            layers: (0..cfg.num_hidden_layers)
                .map(|i| SiglipLayer::load(&enc / i, cfg))
                .collect(),
            _post_layernorm: LayerNorm::load(&vs / "post_layernorm", d, cfg.layer_norm_eps),
            patch_size: p,
        }
    }

    fn forward(&self, pixels: &Tensor) -> Tensor {
        let p = self.patch_size;
        let xs = pixels
            .conv2d(
                &self.patch_weight,
                Some(&self.patch_bias),
                [p, p],
                [0, 0],
                [1, 1],
                1,
            )
            .flatten(2, 3)
            .transpose(1, 2);
        let mut xs = xs + self.position_embedding.weight.unsqueeze(0);
        for layer in &self.layers {
            xs = layer.forward(&xs);
        }
        xs
    }
}

#[derive(Debug)]
pub enum VisionTower {
    TinyCnn(TinyCnn),
    Siglip(Siglip),
}

impl VisionTower {
    pub fn load(vs: Path, cfg: &VisionConfig, image_size: i64) -> Self {
        match cfg {
            VisionConfig::TinyCnn(c) => Self::TinyCnn(TinyCnn::load(vs, c)),
            VisionConfig::Siglip(c) => {
                Self::Siglip(Siglip::load(&vs / "vision_model", c, image_size))
            }
        }
    }

    /// uint8 `[F, 3, H, W]` → features `[F, N, C]`. Pixels are scaled to [-1, 1]
    /// (SigLIP's mean 0.5, std 0.5 normalisation; fine for the CNN too).
    pub fn forward(&self, frames_u8: &Tensor) -> Tensor {
        let pixels = frames_u8.to_kind(Kind::Float) / 127.5 - 1.0;
        match self {
            Self::TinyCnn(m) => m.forward(&pixels),
            Self::Siglip(m) => m.forward(&pixels),
        }
    }
}
