//! A batched KV cache for per-env incremental inference: every env appends its own
//! chunk each call (chunks are right-padded), and a validity mask over cache slots
//! keeps each env attending only to its own live tokens. Resetting an env just
//! invalidates its slots; `compact` drops dead slots when they pile up.

use tch::{Kind, Tensor};

use super::qwen2::KvCache;
use super::{EmbedError, Policy, Segment};

#[derive(Debug)]
pub struct BatchCache {
    kv: KvCache,
    /// bool `[B, T_cache]`: slot holds a live token of that env.
    valid: Tensor,
    /// Next RoPE position per env (= live tokens so far).
    next_pos: Vec<i64>,
    n_layers: usize,
}

impl BatchCache {
    pub fn new(policy: &Policy, batch: usize) -> Self {
        let n_layers = policy.language_model.model.n_layers();
        Self {
            kv: KvCache::new(n_layers),
            valid: Tensor::zeros([batch as i64, 0], (Kind::Bool, policy.device)),
            next_pos: vec![0; batch],
            n_layers,
        }
    }

    pub fn batch(&self) -> usize {
        self.next_pos.len()
    }

    /// Live tokens of env `b`.
    pub fn live_len(&self, b: usize) -> i64 {
        self.next_pos[b]
    }

    /// Slots held, live or dead.
    pub fn slots(&self) -> i64 {
        self.valid.size()[1]
    }

    /// Forgets env `b`'s context (new episode, or a rebuild after truncation).
    /// Once no env has a live token the cache is emptied: dead slots change the
    /// rounding of attention, and a resumed run starts from an empty cache.
    pub fn reset_env(&mut self, b: usize) {
        if self.slots() > 0 {
            let _ = self.valid.get(b as i64).fill_(0);
        }
        self.next_pos[b] = 0;
        if self.slots() > 0 && self.next_pos.iter().all(|&p| p == 0) {
            self.kv = KvCache::new(self.n_layers);
            self.valid = Tensor::zeros([self.batch() as i64, 0], (Kind::Bool, self.valid.device()));
        }
    }

    /// Appends one chunk per env (empty = nothing new) and returns the final hidden
    /// state at each env's last new token `[B, D]` (zeros for empty chunks).
    pub fn forward_chunk(
        &mut self,
        policy: &Policy,
        chunks: &[Vec<Segment>],
    ) -> Result<Tensor, EmbedError> {
        let device = policy.device;
        let emb = policy.embed_rows(chunks)?;
        let size = emb.embeds.size();
        let (b, t_new) = (size[0], size[1]);
        let t_past = self.slots();
        let positions: Vec<i64> = (0..b as usize)
            .flat_map(|row| (0..t_new).map(move |t| (row, t)))
            .map(|(row, t)| self.next_pos[row] + t.min((emb.lens[row] - 1).max(0)))
            .collect();
        let positions = Tensor::from_slice(&positions)
            .to_device(device)
            .view([b, t_new]);
        let lens = Tensor::from_slice(&emb.lens).to_device(device);
        let new_valid = Tensor::arange(t_new, (Kind::Int64, device))
            .unsqueeze(0)
            .lt_tensor(&lens.unsqueeze(1)); // [B, T_new]
        let causal = super::qwen2::causal_mask(t_new, device).unsqueeze(0);
        let eye = Tensor::eye(t_new, (Kind::Bool, device)).unsqueeze(0);
        let new_part = causal.logical_and(&new_valid.unsqueeze(1)).logical_or(&eye); // [B, Tn, Tn]
        let past_part = self.valid.unsqueeze(1).expand([b, t_new, t_past], false);
        let mask =
            super::qwen2::AttnMask::Explicit(Tensor::cat(&[&past_part, &new_part], 2).unsqueeze(1));
        let hidden = policy.language_model.model.forward_embeds(
            &emb.embeds,
            &positions,
            &mask,
            Some(&mut self.kv),
        );
        self.valid = Tensor::cat(&[&self.valid, &new_valid], 1);
        for (row, len) in emb.lens.iter().enumerate() {
            self.next_pos[row] += len;
        }
        let last = Tensor::from_slice(&emb.lens.iter().map(|l| (l - 1).max(0)).collect::<Vec<_>>())
            .to_device(device);
        let d = size[2];
        let idx = last.view([b, 1, 1]).expand([b, 1, d], false);
        let out = hidden.gather(1, &idx, false).squeeze_dim(1);
        let nonempty = lens.gt(0).unsqueeze(1).to_kind(out.kind());
        self.maybe_compact();
        Ok(out * nonempty)
    }

    /// Drops dead slots once they are more than half the cache.
    fn maybe_compact(&mut self) {
        let live_max = self.next_pos.iter().copied().max().unwrap_or(0);
        if self.slots() > 64 && self.slots() > 2 * live_max {
            self.compact();
        }
    }

    /// Left-packs each env's live slots and shrinks the cache to the longest env.
    pub fn compact(&mut self) {
        let b = self.batch() as i64;
        let slots = self.slots();
        let valid: Vec<bool> =
            match Vec::<bool>::try_from(&self.valid.to_device(tch::Device::Cpu).flatten(0, -1)) {
                Ok(v) => v,
                Err(_) => return,
            };
        let live_max = self.next_pos.iter().copied().max().unwrap_or(0);
        let mut index = vec![0i64; (b * live_max) as usize];
        let mut new_valid = vec![false; (b * live_max) as usize];
        for row in 0..b as usize {
            let mut j = 0usize;
            for s in 0..slots as usize {
                if valid[row * slots as usize + s] && (j as i64) < live_max {
                    index[row * live_max as usize + j] = s as i64;
                    new_valid[row * live_max as usize + j] = true;
                    j += 1;
                }
            }
        }
        let device = self.valid.device();
        let index = Tensor::from_slice(&index)
            .to_device(device)
            .view([b, live_max]);
        self.kv.gather_slots(&index);
        self.valid = Tensor::from_slice(&new_valid)
            .to_device(device)
            .view([b, live_max]);
    }
}
