//! Adam (PyTorch's update rule, no weight decay) and global grad-norm clipping,
//! written out so the optimizer state can go into checkpoints.

use tch::Tensor;

#[derive(Debug)]
pub struct Adam {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// Updates taken (bias correction uses it).
    pub step: u64,
    /// (name, param, first moment, second moment), sorted by name.
    pub slots: Vec<AdamSlot>,
}

#[derive(Debug)]
pub struct AdamSlot {
    pub name: String,
    pub param: Tensor,
    pub exp_avg: Tensor,
    pub exp_avg_sq: Tensor,
}

impl Adam {
    /// Every trainable variable of `vs`, in name order (a stable order for
    /// checkpoints and for bit-exact resumes).
    pub fn new(vs: &tch::nn::VarStore, lr: f64, eps: f64) -> Self {
        let mut vars: Vec<(String, Tensor)> = vs
            .variables()
            .into_iter()
            .filter(|(_, t)| t.requires_grad())
            .collect();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        let slots = vars
            .into_iter()
            .map(|(name, param)| AdamSlot {
                exp_avg: param.zeros_like().set_requires_grad(false),
                exp_avg_sq: param.zeros_like().set_requires_grad(false),
                name,
                param,
            })
            .collect();
        Self {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps,
            step: 0,
            slots,
        }
    }

    pub fn zero_grad(&mut self) {
        for slot in &mut self.slots {
            slot.param.zero_grad();
        }
    }

    /// Global L2 norm of all gradients (0 for params without one).
    pub fn grad_norm(&self) -> f64 {
        let _guard = tch::no_grad_guard();
        let mut total = 0f64;
        for slot in &self.slots {
            let g = slot.param.grad();
            if g.defined() {
                let n = g.norm().double_value(&[]);
                total += n * n;
            }
        }
        total.sqrt()
    }

    /// Scales gradients so their global norm is at most `max_norm` (as
    /// `torch.nn.utils.clip_grad_norm_`); returns the norm before clipping.
    pub fn clip_grad_norm(&mut self, max_norm: f64) -> f64 {
        let norm = self.grad_norm();
        let coef = max_norm / (norm + 1e-6);
        if coef < 1.0 {
            let _guard = tch::no_grad_guard();
            for slot in &mut self.slots {
                let mut g = slot.param.grad();
                if g.defined() {
                    let _ = g.g_mul_scalar_(coef);
                }
            }
        }
        norm
    }

    pub fn step(&mut self) {
        let _guard = tch::no_grad_guard();
        self.step += 1;
        let t = self.step as i32;
        let bias1 = 1.0 - self.beta1.powi(t);
        let bias2 = 1.0 - self.beta2.powi(t);
        let step_size = self.lr / bias1;
        for slot in &mut self.slots {
            let g = slot.param.grad();
            if !g.defined() {
                continue;
            }
            let _ = slot
                .exp_avg
                .g_mul_scalar_(self.beta1)
                .g_add_(&(&g * (1.0 - self.beta1)));
            let _ = slot
                .exp_avg_sq
                .g_mul_scalar_(self.beta2)
                .g_add_(&(&g * &g * (1.0 - self.beta2)));
            let denom = slot.exp_avg_sq.sqrt() / bias2.sqrt() + self.eps;
            let _ = slot.param.g_sub_(&(&slot.exp_avg / denom * step_size));
        }
    }
}
