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
    /// Matrices with at least this many rows (the 151k-row token embedding) are
    /// updated lazily: only rows with a non-zero gradient move, and only their
    /// moments decay (TensorFlow's LazyAdam). None = dense Adam everywhere.
    pub lazy_min_rows: Option<i64>,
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
            lazy_min_rows: None,
        }
    }

    /// Forgets the moments and the step count (a new objective: moments
    /// scaled to the old gradients would mis-size the first steps of the new one).
    pub fn reset_moments(&mut self) {
        let _guard = tch::no_grad_guard();
        for slot in &mut self.slots {
            let _ = slot.exp_avg.zero_();
            let _ = slot.exp_avg_sq.zero_();
        }
        self.step = 0;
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
                // A sparse gradient may repeat a row: they add up before squaring.
                let n = if g.is_sparse() {
                    g.coalesce().values().norm()
                } else {
                    g.norm()
                }
                .double_value(&[]);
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
        self.step_where(|_| true);
    }

    /// One step of the variables whose name `keep` accepts; the others stay put
    /// (their zeroed gradients would still move them by momentum).
    pub fn step_where(&mut self, keep: impl Fn(&str) -> bool) {
        let _guard = tch::no_grad_guard();
        self.step += 1;
        let t = self.step as i32;
        let bias1 = 1.0 - self.beta1.powi(t);
        let bias2 = 1.0 - self.beta2.powi(t);
        let step_size = self.lr / bias1;
        for slot in &mut self.slots {
            let g = slot.param.grad();
            if !g.defined() || !keep(&slot.name) {
                continue;
            }
            let size = g.size();
            let lazy = size.len() == 2 && self.lazy_min_rows.is_some_and(|min| size[0] >= min);
            // A sparse gradient (`layers::rows_of`) names its rows; dense Adam densifies it.
            let g = match (g.is_sparse(), lazy) {
                (true, false) => g.to_dense(None, false),
                _ => g,
            };
            if lazy {
                let (rows, g) = if g.is_sparse() {
                    let c = g.coalesce();
                    (c.indices().select(0, 0), c.values())
                } else {
                    let rows = g
                        .abs()
                        .sum_dim_intlist(1, false, tch::Kind::Float)
                        .gt(0.0)
                        .nonzero()
                        .squeeze_dim(1);
                    let g = g.index_select(0, &rows);
                    (rows, g)
                };
                if rows.size()[0] == 0 {
                    continue;
                }
                let m = slot.exp_avg.index_select(0, &rows) * self.beta1 + &g * (1.0 - self.beta1);
                let v = slot.exp_avg_sq.index_select(0, &rows) * self.beta2
                    + &g * &g * (1.0 - self.beta2);
                let denom = v.sqrt() / bias2.sqrt() + self.eps;
                let p = slot.param.index_select(0, &rows) - &m / denom * step_size;
                let _ = slot.exp_avg.index_copy_(0, &rows, &m);
                let _ = slot.exp_avg_sq.index_copy_(0, &rows, &v);
                let _ = slot.param.index_copy_(0, &rows, &p);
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Lazy rows: untouched rows (and their moments) stay put, touched rows move
    /// exactly as dense Adam moves them on the first step.
    #[test]
    fn lazy_rows_match_dense_adam_on_touched_rows_only() {
        let run = |lazy: Option<i64>| {
            let vs = tch::nn::VarStore::new(tch::Device::Cpu);
            let w = crate::policy::with_torch_rng(0, || vs.root().randn("w", &[6, 3], 0.0, 1.0));
            let before = w.detach().copy();
            let mut adam = Adam::new(&vs, 0.1, 1e-8);
            adam.lazy_min_rows = lazy;
            let loss = w
                .index_select(0, &Tensor::from_slice(&[1i64, 4]))
                .sum(tch::Kind::Float);
            loss.backward();
            adam.step();
            (before, w.detach().copy())
        };
        let (before, dense) = run(None);
        let (_, lazy) = run(Some(4));
        for row in 0..6i64 {
            let moved = (lazy.get(row) - before.get(row))
                .abs()
                .max()
                .double_value(&[]);
            if row == 1 || row == 4 {
                assert!(moved > 0.05, "row {row} moved {moved}");
                let diff = (lazy.get(row) - dense.get(row))
                    .abs()
                    .max()
                    .double_value(&[]);
                assert!(diff < 1e-6, "row {row}: {diff}");
            } else {
                assert_eq!(moved, 0.0, "row {row}");
            }
        }
    }

    /// Sparse row gradients (`layers::rows_of`) move the weights exactly as dense ones,
    /// clipped or not, with lazy and with dense Adam.
    #[test]
    fn sparse_row_gradients_step_like_dense_ones() {
        let run = |sparse: bool, lazy: Option<i64>, clip: f64| {
            let vs = tch::nn::VarStore::new(tch::Device::Cpu);
            let w = crate::policy::with_torch_rng(0, || vs.root().randn("w", &[8, 3], 0.0, 1.0));
            let mut adam = Adam::new(&vs, 0.1, 1e-8);
            adam.lazy_min_rows = lazy;
            for ids in [[1i64, 4, 4], [4, 6, 1]] {
                adam.zero_grad();
                let ids = Tensor::from_slice(&ids);
                // A row looked up twice: its two gradients add up.
                let rows = crate::policy::layers::rows_of(&w, &ids, sparse);
                let loss = (rows * Tensor::from_slice(&[1.0f32, -2.0, 3.0])).sum(tch::Kind::Float);
                loss.backward();
                let norm = adam.clip_grad_norm(clip);
                assert!(norm > 0.0);
                adam.step();
            }
            (w.detach().copy(), adam.grad_norm())
        };
        for lazy in [None, Some(4)] {
            for clip in [100.0, 0.5] {
                let (dense, dense_norm) = run(false, lazy, clip);
                let (sparse, sparse_norm) = run(true, lazy, clip);
                let diff = (&dense - &sparse).abs().max().double_value(&[]);
                assert!(diff < 1e-6, "lazy {lazy:?} clip {clip}: {diff}");
                assert!((dense_norm - sparse_norm).abs() < 1e-6);
            }
        }
    }
}
