//! Small building blocks shared by the model parts; their variable names mirror
//! the Hugging Face checkpoint keys (`weight`, `bias`).

use tch::nn::{Init, Path};
use tch::{Kind, Tensor};

/// Default init for freshly built (not loaded) weights: a small normal, as
/// Hugging Face's `initializer_range` 0.02.
pub const INIT_STD: f64 = 0.02;

fn normal() -> Init {
    Init::Randn {
        mean: 0.0,
        stdev: INIT_STD,
    }
}

/// `y = x W^T + b`, with `W` stored `[out, in]` as PyTorch does.
#[derive(Debug)]
pub struct Linear {
    pub weight: Tensor,
    pub bias: Option<Tensor>,
}

impl Linear {
    pub fn load(vs: Path, in_dim: i64, out_dim: i64, bias: bool) -> Self {
        let weight = vs.var("weight", &[out_dim, in_dim], normal());
        let bias = bias.then(|| vs.var("bias", &[out_dim], Init::Const(0.0)));
        Self { weight, bias }
    }

    pub fn forward(&self, xs: &Tensor) -> Tensor {
        xs.linear(&self.weight, self.bias.as_ref())
    }
}

#[derive(Debug)]
pub struct LayerNorm {
    pub weight: Tensor,
    pub bias: Tensor,
    pub dim: i64,
    pub eps: f64,
}

impl LayerNorm {
    pub fn load(vs: Path, dim: i64, eps: f64) -> Self {
        Self {
            weight: vs.var("weight", &[dim], Init::Const(1.0)),
            bias: vs.var("bias", &[dim], Init::Const(0.0)),
            dim,
            eps,
        }
    }

    pub fn forward(&self, xs: &Tensor) -> Tensor {
        xs.layer_norm(
            [self.dim],
            Some(&self.weight),
            Some(&self.bias),
            self.eps,
            false,
        )
    }
}

/// Qwen2's RMSNorm: computed in f32, scaled by a learned weight (no bias).
#[derive(Debug)]
pub struct RmsNorm {
    pub weight: Tensor,
    pub eps: f64,
}

impl RmsNorm {
    pub fn load(vs: Path, dim: i64, eps: f64) -> Self {
        Self {
            weight: vs.var("weight", &[dim], Init::Const(1.0)),
            eps,
        }
    }

    pub fn forward(&self, xs: &Tensor) -> Tensor {
        let kind = xs.kind();
        let xs32 = xs.to_kind(Kind::Float);
        let variance = xs32.pow_tensor_scalar(2).mean_dim(-1, true, Kind::Float);
        let normed = xs32 * (variance + self.eps).rsqrt();
        normed.to_kind(kind) * &self.weight
    }
}

/// Token embedding table `[vocab, hidden]`; the tied LM head reuses it.
#[derive(Debug)]
pub struct Embedding {
    pub weight: Tensor,
    /// Backward gives a sparse gradient holding only the looked-up rows (see [`rows_of`]).
    pub sparse_grad: bool,
}

impl Embedding {
    pub fn load(vs: Path, vocab: i64, dim: i64) -> Self {
        Self {
            weight: vs.var("weight", &[vocab, dim], normal()),
            sparse_grad: false,
        }
    }

    /// Rows for `ids` (any shape of i64); output shape `ids.shape + [hidden]`.
    pub fn forward(&self, ids: &Tensor) -> Tensor {
        let shape = ids.size();
        let flat = rows_of(&self.weight, &ids.flatten(0, -1), self.sparse_grad);
        let mut out_shape = shape;
        out_shape.push(self.weight.size()[1]);
        flat.view(out_shape.as_slice())
    }
}

/// `weight.index_select(0, ids)` for 1-D `ids`. With `sparse_grad`, its gradient is a
/// sparse COO tensor of the selected rows instead of a dense `[rows, D]` one: a
/// 151,646-row vocabulary of which an update touches a few hundred rows then costs
/// no dense zeroing, accumulation, norm or optimizer pass (the same values).
pub fn rows_of(weight: &Tensor, ids: &Tensor, sparse_grad: bool) -> Tensor {
    if sparse_grad {
        Tensor::embedding(weight, ids, -1, false, true)
    } else {
        weight.index_select(0, ids)
    }
}

/// Multi-head attention core shared by SigLIP and the resampler: `q` `[B,H,Tq,hd]`,
/// `k`/`v` `[B,H,Tk,hd]`, optional bool mask (true = attend).
pub fn attention(q: &Tensor, k: &Tensor, v: &Tensor, mask: Option<&Tensor>) -> Tensor {
    Tensor::scaled_dot_product_attention(q, k, v, mask, 0.0, false, None::<f64>, false)
}

/// `[B,T,H*hd]` → `[B,H,T,hd]`.
pub fn split_heads(xs: &Tensor, heads: i64) -> Tensor {
    let size = xs.size();
    let (b, t, d) = (size[0], size[1], size[2]);
    xs.view([b, t, heads, d / heads]).transpose(1, 2)
}

/// `[B,H,T,hd]` → `[B,T,H*hd]`.
pub fn merge_heads(xs: &Tensor) -> Tensor {
    let size = xs.size();
    let (b, h, t, hd) = (size[0], size[1], size[2], size[3]);
    xs.transpose(1, 2).contiguous().view([b, t, h * hd])
}
