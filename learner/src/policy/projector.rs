//! LLaVA's two-layer GELU projector from vision features to the decoder width
//! (`multi_modal_projector.linear_1/linear_2`).

use tch::nn::Path;
use tch::Tensor;

use super::layers::Linear;

#[derive(Debug)]
pub struct Projector {
    linear_1: Linear,
    linear_2: Linear,
}

impl Projector {
    pub fn load(vs: Path, vision_dim: i64, text_dim: i64) -> Self {
        Self {
            linear_1: Linear::load(&vs / "linear_1", vision_dim, text_dim, true),
            linear_2: Linear::load(&vs / "linear_2", text_dim, text_dim, true),
        }
    }

    pub fn forward(&self, xs: &Tensor) -> Tensor {
        self.linear_2
            .forward(&self.linear_1.forward(xs).gelu("none"))
    }
}
