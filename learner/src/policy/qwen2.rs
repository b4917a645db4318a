//! The Qwen2 causal decoder (RMSNorm, rotary embeddings, grouped-query attention,
//! SwiGLU, tied embeddings), laid out as `Qwen2ForCausalLM` so Hugging Face
//! checkpoints load by name (`model.layers.N.self_attn.q_proj.weight`, ...).

use serde::{Deserialize, Serialize};
use tch::nn::Path;
use tch::{Device, Kind, Tensor};

use super::layers::{Embedding, Linear, RmsNorm};

/// The decoder's shape. Field names are those of a Hugging Face Qwen2 `config.json`,
/// so a model's own config deserialises into it; unknown keys are refused.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Qwen2Config {
    pub vocab_size: i64,
    pub hidden_size: i64,
    pub intermediate_size: i64,
    pub num_hidden_layers: i64,
    pub num_attention_heads: i64,
    pub num_key_value_heads: i64,
    pub rope_theta: f64,
    pub rms_norm_eps: f64,
    pub tie_word_embeddings: bool,
    pub max_position_embeddings: i64,
}

impl Default for Qwen2Config {
    fn default() -> Self {
        Self::tiny()
    }
}

impl Qwen2Config {
    /// The sizes the FLOP count needs.
    pub fn decoder_shape(&self) -> super::flops::DecoderShape {
        super::flops::DecoderShape {
            hidden: self.hidden_size,
            heads: self.num_attention_heads,
            kv_heads: self.num_key_value_heads,
            intermediate: self.intermediate_size,
            layers: self.num_hidden_layers,
        }
    }

    /// Trains on a 2-core CPU; keeps the real Qwen2 vocabulary so the tokenizer fits.
    pub fn tiny() -> Self {
        Self {
            vocab_size: 151_646,
            hidden_size: 64,
            intermediate_size: 128,
            num_hidden_layers: 2,
            num_attention_heads: 4,
            num_key_value_heads: 2,
            rope_theta: 10_000.0,
            rms_norm_eps: 1e-6,
            tie_word_embeddings: true,
            max_position_embeddings: 4096,
        }
    }

    /// Qwen2-0.5B, the language model of LLaVA-OneVision-0.5B.
    pub fn qwen2_0_5b() -> Self {
        Self {
            vocab_size: 151_936,
            hidden_size: 896,
            intermediate_size: 4864,
            num_hidden_layers: 24,
            num_attention_heads: 14,
            num_key_value_heads: 2,
            rope_theta: 1_000_000.0,
            rms_norm_eps: 1e-6,
            tie_word_embeddings: true,
            max_position_embeddings: 32_768,
        }
    }

    pub fn head_dim(&self) -> i64 {
        self.hidden_size / self.num_attention_heads
    }

    /// Shape errors caught here instead of inside libtorch.
    pub fn validate(&self) -> Result<(), String> {
        if self.hidden_size % self.num_attention_heads != 0 {
            return Err(format!(
                "hidden_size {} is not a multiple of num_attention_heads {}",
                self.hidden_size, self.num_attention_heads
            ));
        }
        if self.num_attention_heads % self.num_key_value_heads != 0 {
            return Err(format!(
                "num_attention_heads {} is not a multiple of num_key_value_heads {}",
                self.num_attention_heads, self.num_key_value_heads
            ));
        }
        if self.head_dim() % 2 != 0 {
            return Err(format!(
                "head dim {} must be even for RoPE",
                self.head_dim()
            ));
        }
        Ok(())
    }
}

/// Which keys each query attends to.
#[derive(Debug)]
pub enum AttnMask {
    /// Position p sees positions 0..=p of its own row (no cache).
    Causal,
    /// Bool `[B, 1, T, T_cache + T]`, true = attend.
    Explicit(Tensor),
}

/// Keys and values of one layer for every cached slot, `[B, n_kv, T, head_dim]`.
#[derive(Debug)]
pub struct LayerKv {
    pub k: Tensor,
    pub v: Tensor,
}

/// Per-layer cache; which slots are valid for which row is the caller's business
/// (`policy::cache::BatchCache`), expressed through the attention mask.
#[derive(Debug, Default)]
pub struct KvCache {
    pub layers: Vec<Option<LayerKv>>,
}

impl KvCache {
    pub fn new(n_layers: usize) -> Self {
        Self {
            layers: (0..n_layers).map(|_| None).collect(),
        }
    }

    /// Cached slots (0 when empty).
    pub fn len(&self) -> i64 {
        self.layers
            .first()
            .and_then(|l| l.as_ref())
            .map_or(0, |l| l.k.size()[2])
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Keeps, for each row `b`, the slots `index[b, :]` (a gather along time).
    pub fn gather_slots(&mut self, index: &Tensor) {
        for kv in self.layers.iter_mut().flatten() {
            let size = kv.k.size();
            let idx = index
                .view([size[0], 1, -1, 1])
                .expand([size[0], size[1], index.size()[1], size[3]], false);
            kv.k = kv.k.gather(2, &idx, false);
            kv.v = kv.v.gather(2, &idx, false);
        }
    }
}

/// Rotary embedding (the `rotate_half` convention Qwen2 uses).
#[derive(Debug)]
pub struct Rotary {
    inv_freq: Tensor,
}

impl Rotary {
    pub fn new(cfg: &Qwen2Config, device: Device) -> Self {
        let hd = cfg.head_dim();
        let exponents = Tensor::arange_start_step(0, hd, 2, (Kind::Float, device)) / hd as f64;
        let inv_freq = Tensor::from(cfg.rope_theta)
            .to_kind(Kind::Float)
            .to_device(device)
            .pow(&exponents)
            .reciprocal();
        Self { inv_freq }
    }

    /// cos/sin `[B, 1, T, head_dim]` for integer positions `[B, T]`.
    pub fn cos_sin(&self, positions: &Tensor) -> (Tensor, Tensor) {
        let freqs = positions.to_kind(Kind::Float).unsqueeze(-1) * &self.inv_freq;
        let emb = Tensor::cat(&[&freqs, &freqs], -1).unsqueeze(1);
        (emb.cos(), emb.sin())
    }
}

fn rotate_half(xs: &Tensor) -> Tensor {
    let half = xs.size()[3] / 2;
    let x1 = xs.narrow(3, 0, half);
    let x2 = xs.narrow(3, half, half);
    Tensor::cat(&[&x2.neg(), &x1], 3)
}

fn apply_rope(xs: &Tensor, cos: &Tensor, sin: &Tensor) -> Tensor {
    xs * cos + rotate_half(xs) * sin
}

#[derive(Debug)]
pub struct Attention {
    q_proj: Linear,
    k_proj: Linear,
    v_proj: Linear,
    o_proj: Linear,
    n_heads: i64,
    n_kv_heads: i64,
    head_dim: i64,
}

impl Attention {
    pub fn load(vs: Path, cfg: &Qwen2Config) -> Self {
        let hd = cfg.head_dim();
        let d = cfg.hidden_size;
        Self {
            q_proj: Linear::load(&vs / "q_proj", d, cfg.num_attention_heads * hd, true),
            k_proj: Linear::load(&vs / "k_proj", d, cfg.num_key_value_heads * hd, true),
            v_proj: Linear::load(&vs / "v_proj", d, cfg.num_key_value_heads * hd, true),
            o_proj: Linear::load(&vs / "o_proj", cfg.num_attention_heads * hd, d, false),
            n_heads: cfg.num_attention_heads,
            n_kv_heads: cfg.num_key_value_heads,
            head_dim: hd,
        }
    }

    fn forward(
        &self,
        xs: &Tensor,
        cos: &Tensor,
        sin: &Tensor,
        mask: &AttnMask,
        cache: Option<&mut Option<LayerKv>>,
    ) -> Tensor {
        let size = xs.size();
        let (b, t) = (size[0], size[1]);
        let q = self
            .q_proj
            .forward(xs)
            .view([b, t, self.n_heads, self.head_dim])
            .transpose(1, 2);
        let k = self
            .k_proj
            .forward(xs)
            .view([b, t, self.n_kv_heads, self.head_dim])
            .transpose(1, 2);
        let v = self
            .v_proj
            .forward(xs)
            .view([b, t, self.n_kv_heads, self.head_dim])
            .transpose(1, 2);
        let q = apply_rope(&q, cos, sin);
        let k = apply_rope(&k, cos, sin);
        let (k, v) = match cache {
            Some(slot) => {
                let (k, v) = match slot.take() {
                    Some(past) => (
                        Tensor::cat(&[&past.k, &k], 2),
                        Tensor::cat(&[&past.v, &v], 2),
                    ),
                    None => (k, v),
                };
                *slot = Some(LayerKv {
                    k: k.shallow_clone(),
                    v: v.shallow_clone(),
                });
                (k, v)
            }
            None => (k, v),
        };
        let groups = self.n_heads / self.n_kv_heads;
        let (k, v) = if groups > 1 {
            (
                k.repeat_interleave_self_int(groups, 1, None),
                v.repeat_interleave_self_int(groups, 1, None),
            )
        } else {
            (k, v)
        };
        let (mask, is_causal) = match mask {
            AttnMask::Causal => (None, true),
            AttnMask::Explicit(m) => (Some(m), false),
        };
        let y = Tensor::scaled_dot_product_attention(
            &q,
            &k,
            &v,
            mask,
            0.0,
            is_causal,
            None::<f64>,
            false,
        );
        self.o_proj.forward(&super::layers::merge_heads(&y))
    }
}

/// SwiGLU feed-forward.
#[derive(Debug)]
pub struct Mlp {
    gate_proj: Linear,
    up_proj: Linear,
    down_proj: Linear,
}

impl Mlp {
    pub fn load(vs: Path, cfg: &Qwen2Config) -> Self {
        let (d, i) = (cfg.hidden_size, cfg.intermediate_size);
        Self {
            gate_proj: Linear::load(&vs / "gate_proj", d, i, false),
            up_proj: Linear::load(&vs / "up_proj", d, i, false),
            down_proj: Linear::load(&vs / "down_proj", i, d, false),
        }
    }

    fn forward(&self, xs: &Tensor) -> Tensor {
        self.down_proj
            .forward(&(self.gate_proj.forward(xs).silu() * self.up_proj.forward(xs)))
    }
}

#[derive(Debug)]
pub struct DecoderLayer {
    self_attn: Attention,
    mlp: Mlp,
    input_layernorm: RmsNorm,
    post_attention_layernorm: RmsNorm,
}

impl DecoderLayer {
    pub fn load(vs: Path, cfg: &Qwen2Config) -> Self {
        Self {
            self_attn: Attention::load(&vs / "self_attn", cfg),
            mlp: Mlp::load(&vs / "mlp", cfg),
            input_layernorm: RmsNorm::load(
                &vs / "input_layernorm",
                cfg.hidden_size,
                cfg.rms_norm_eps,
            ),
            post_attention_layernorm: RmsNorm::load(
                &vs / "post_attention_layernorm",
                cfg.hidden_size,
                cfg.rms_norm_eps,
            ),
        }
    }
}

/// `Qwen2Model`: embeddings, layers, final norm.
#[derive(Debug)]
pub struct Qwen2Model {
    pub embed_tokens: Embedding,
    layers: Vec<DecoderLayer>,
    norm: RmsNorm,
    rotary: Rotary,
    cfg: Qwen2Config,
}

impl Qwen2Model {
    pub fn load(vs: Path, cfg: &Qwen2Config) -> Self {
        let layers_vs = &vs / "layers";
        Self {
            embed_tokens: Embedding::load(&vs / "embed_tokens", cfg.vocab_size, cfg.hidden_size),
            layers: (0..cfg.num_hidden_layers)
                .map(|i| DecoderLayer::load(&layers_vs / i, cfg))
                .collect(),
            norm: RmsNorm::load(&vs / "norm", cfg.hidden_size, cfg.rms_norm_eps),
            rotary: Rotary::new(cfg, vs.device()),
            cfg: cfg.clone(),
        }
    }

    pub fn n_layers(&self) -> usize {
        self.layers.len()
    }

    /// Final-normed hidden states `[B, T, D]` for input embeddings `[B, T, D]` at
    /// `positions` `[B, T]`. A causal `mask` needs no cache.
    pub fn forward_embeds(
        &self,
        embeds: &Tensor,
        positions: &Tensor,
        mask: &AttnMask,
        mut cache: Option<&mut KvCache>,
    ) -> Tensor {
        let size = embeds.size();
        let past = cache.as_deref().map_or(0, KvCache::len);
        super::flops::count_decoder(self.cfg.decoder_shape(), size[0], size[1], past);
        let (cos, sin) = self.rotary.cos_sin(positions);
        let mut xs = embeds.shallow_clone();
        for (i, layer) in self.layers.iter().enumerate() {
            let slot = cache.as_deref_mut().map(|c| &mut c.layers[i]);
            let residual = &xs;
            let h = layer.self_attn.forward(
                &layer.input_layernorm.forward(&xs),
                &cos,
                &sin,
                mask,
                slot,
            );
            let xs_mid = residual + h;
            let h = layer
                .mlp
                .forward(&layer.post_attention_layernorm.forward(&xs_mid));
            xs = xs_mid + h;
        }
        self.norm.forward(&xs)
    }
}

/// `Qwen2ForCausalLM`: the model plus an LM head (tied to the embeddings by default).
#[derive(Debug)]
pub struct Qwen2ForCausalLM {
    pub model: Qwen2Model,
    lm_head: Option<Tensor>,
    pub cfg: Qwen2Config,
}

impl Qwen2ForCausalLM {
    pub fn load(vs: Path, cfg: &Qwen2Config) -> Self {
        let model = Qwen2Model::load(&vs / "model", cfg);
        let lm_head = (!cfg.tie_word_embeddings).then(|| {
            (&vs / "lm_head").var(
                "weight",
                &[cfg.vocab_size, cfg.hidden_size],
                tch::nn::Init::Randn {
                    mean: 0.0,
                    stdev: super::layers::INIT_STD,
                },
            )
        });
        Self {
            model,
            lm_head,
            cfg: cfg.clone(),
        }
    }

    /// `[vocab, hidden]` rows of the output projection; the grammar-constrained
    /// decoder gathers only the rows it needs.
    pub fn lm_head_weight(&self) -> &Tensor {
        self.lm_head
            .as_ref()
            .unwrap_or(&self.model.embed_tokens.weight)
    }

    /// Rows `ids` (1-D) of the output projection, with a sparse gradient when
    /// [`Self::set_sparse_grads`] is on.
    pub fn lm_head_rows(&self, ids: &Tensor) -> Tensor {
        super::layers::rows_of(
            self.lm_head_weight(),
            ids,
            self.model.embed_tokens.sparse_grad,
        )
    }

    /// Token-embedding and LM-head row lookups give sparse gradients (see
    /// `layers::rows_of`); the full-vocabulary projection stays dense.
    pub fn set_sparse_grads(&mut self, on: bool) {
        self.model.embed_tokens.sparse_grad = on;
    }

    /// Full-vocabulary logits `[.., vocab]` for hidden states `[.., D]`.
    pub fn logits(&self, hidden: &Tensor) -> Tensor {
        hidden.matmul(&self.lm_head_weight().tr())
    }

    /// Logits for a plain token sequence `[B, T]` with a causal mask and no cache
    /// (what Hugging Face computes; used by the parity test).
    pub fn forward_ids(&self, ids: &Tensor) -> Tensor {
        let size = ids.size();
        let (b, t) = (size[0], size[1]);
        let device = ids.device();
        let positions = Tensor::arange(t, (Kind::Int64, device))
            .unsqueeze(0)
            .expand([b, t], false);
        let embeds = self.model.embed_tokens.forward(ids);
        self.logits(
            &self
                .model
                .forward_embeds(&embeds, &positions, &AttnMask::Causal, None),
        )
    }
}

/// Lower-triangular bool `[T, T]`.
pub fn causal_mask(t: i64, device: Device) -> Tensor {
    Tensor::ones([t, t], (Kind::Bool, device)).tril(0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::weights::{load_hf, WeightFile};

    fn fixtures() -> std::path::PathBuf {
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
    }

    /// Logits of a tiny random Hugging Face Qwen2 (scripts/make_qwen2_fixture.py).
    #[test]
    fn matches_hugging_face_qwen2_logits() {
        tch::set_num_threads(1);
        let cfg: Qwen2Config = serde_json::from_str(
            &std::fs::read_to_string(fixtures().join("qwen2_tiny_config.json")).unwrap(),
        )
        .unwrap();
        let vs = tch::nn::VarStore::new(Device::Cpu);
        let model = Qwen2ForCausalLM::load(vs.root(), &cfg);
        load_hf(&vs, &fixtures().join("qwen2_tiny.safetensors")).unwrap();
        let reference =
            WeightFile::read(&fixtures().join("qwen2_tiny_reference.safetensors")).unwrap();
        let ids = reference.tensor("input_ids", &[12]).unwrap();
        let want = reference.tensor("logits", &[12, cfg.vocab_size]).unwrap();
        let got = tch::no_grad(|| model.forward_ids(&ids.unsqueeze(0))).squeeze_dim(0);
        let max_err = (&got - &want).abs().max().double_value(&[]);
        assert!(max_err < 1e-4, "max |logit diff| = {max_err}");
        // And the cache path agrees: feed the same ids in two chunks.
        let mut cache = KvCache::new(model.model.n_layers());
        let emb = model.model.embed_tokens.forward(&ids.unsqueeze(0));
        let (a, b) = (emb.narrow(1, 0, 7), emb.narrow(1, 7, 5));
        let pos = Tensor::arange(12, (Kind::Int64, Device::Cpu)).unsqueeze(0);
        let m1 = AttnMask::Explicit(causal_mask(7, Device::Cpu).view([1, 1, 7, 7]));
        let m2 = AttnMask::Explicit(
            causal_mask(12, Device::Cpu)
                .narrow(0, 7, 5)
                .view([1, 1, 5, 12]),
        );
        tch::no_grad(|| {
            let _ = model
                .model
                .forward_embeds(&a, &pos.narrow(1, 0, 7), &m1, Some(&mut cache));
            let h = model
                .model
                .forward_embeds(&b, &pos.narrow(1, 7, 5), &m2, Some(&mut cache));
            let tail = model.logits(&h).squeeze_dim(0);
            let err = (&tail - want.narrow(0, 7, 5)).abs().max().double_value(&[]);
            assert!(err < 1e-4, "cached max |logit diff| = {err}");
        });
    }

    #[test]
    fn wrong_shape_checkpoint_names_the_tensor() {
        let mut cfg: Qwen2Config = serde_json::from_str(
            &std::fs::read_to_string(fixtures().join("qwen2_tiny_config.json")).unwrap(),
        )
        .unwrap();
        cfg.intermediate_size = 96;
        let vs = tch::nn::VarStore::new(Device::Cpu);
        let _model = Qwen2ForCausalLM::load(vs.root(), &cfg);
        let err = load_hf(&vs, &fixtures().join("qwen2_tiny.safetensors")).unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("mlp.") && msg.contains("96]"), "{msg}");
    }
}
