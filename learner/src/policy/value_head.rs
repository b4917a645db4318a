//! The critic: a two-layer MLP on the decoder's hidden state at the position that
//! predicts the action's first token.

use tch::nn::Path;
use tch::Tensor;

use super::layers::Linear;

#[derive(Debug)]
pub struct ValueHead {
    fc1: Linear,
    fc2: Linear,
}

impl ValueHead {
    pub fn load(vs: Path, dim: i64, hidden: i64) -> Self {
        Self {
            fc1: Linear::load(&vs / "fc1", dim, hidden, true),
            fc2: Linear::load(&vs / "fc2", hidden, 1, true),
        }
    }

    /// `[.., D]` → `[..]`.
    pub fn forward(&self, hidden: &Tensor) -> Tensor {
        self.fc2
            .forward(&self.fc1.forward(hidden).tanh())
            .squeeze_dim(-1)
    }
}
