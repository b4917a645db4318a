//! Re-evaluating stored actions for the PPO update: each record's decision row, rows
//! packed into the longer rows they prefix, and the log-probs, entropies, values and
//! context LM loss with gradients, length-normalised exactly as at rollout time.

use tch::{Kind, Tensor};

use crate::policy::qwen2::Qwen2ForCausalLM;
use crate::policy::{segments_len, EmbedError, Policy, Segment};
use crate::trie::{Allowed, Label};

/// One sampled action and everything needed to re-evaluate it in the update.
#[derive(Debug, Clone)]
pub struct ActionRecord {
    pub env: usize,
    /// The context the decision was made from (instruction, history, this frame,
    /// the action prompt), exactly as fed to the decoder.
    pub context: Vec<Segment>,
    /// Emitted tokens, terminator included.
    pub tokens: Vec<u32>,
    /// What was allowed at each emitted position.
    pub allowed: Vec<Allowed>,
    /// Length-normalised log-probability (mean over the tokens).
    pub logprob: f32,
    /// Entropy, normalised the same way.
    pub entropy: f32,
    pub value: f32,
    /// The action string (the trie's own text, or the decoded free text).
    pub text: String,
    /// The expert's action in the same state, as tokens (DAgger relabelling and
    /// the PPO cloning term); None when there is no label or it is not valid here.
    pub label: Option<Label>,
    /// The expert chose the taken action (it was forced), not the policy.
    pub expert: bool,
}

impl ActionRecord {
    /// This record with the label's tokens in place of the taken ones (None
    /// without a label). Log-prob and entropy are left as recorded.
    pub fn relabelled(&self) -> Option<ActionRecord> {
        let label = self.label.as_ref()?;
        Some(ActionRecord {
            env: self.env,
            context: self.context.clone(),
            tokens: label.tokens.clone(),
            allowed: label.allowed.clone(),
            logprob: self.logprob,
            entropy: self.entropy,
            value: self.value,
            text: label.text.clone(),
            label: None,
            expert: true,
        })
    }

    /// Whether the label is the action that was taken.
    pub fn label_taken(&self) -> Option<bool> {
        self.label.as_ref().map(|l| l.tokens == self.tokens)
    }
}

/// Log-probs over the allowed tokens only: gathers their LM-head rows.
/// `hidden` `[N, D]`, `ids` `[N, A]` (padded), `valid` bool `[N, A]` → `[N, A]`
/// log-softmax (-inf at padding).
pub fn gathered_log_probs(
    hidden: &Tensor,
    lm: &Qwen2ForCausalLM,
    ids: &Tensor,
    valid: &Tensor,
) -> Tensor {
    let size = ids.size();
    let (n, a) = (size[0], size[1]);
    let d = hidden.size()[1];
    let rows = lm.lm_head_rows(&ids.flatten(0, -1)).view([n, a, d]);
    let logits = rows.bmm(&hidden.unsqueeze(2)).squeeze_dim(2);
    logits
        .masked_fill(&valid.logical_not(), f64::NEG_INFINITY)
        .log_softmax(-1, Kind::Float)
}

/// Full-vocabulary log-softmax `[N, V]` (free decoding, and the bench baseline).
pub fn full_log_probs(hidden: &Tensor, lm_head: &Tensor) -> Tensor {
    hidden.matmul(&lm_head.tr()).log_softmax(-1, Kind::Float)
}

/// Entropy of each row of a log-softmax, treating -inf entries as zero mass.
pub fn entropy_of(log_probs: &Tensor) -> Tensor {
    let finite = log_probs.isfinite();
    let safe = log_probs.masked_fill(&finite.logical_not(), 0.0);
    -(safe.exp() * &safe)
        .masked_fill(&finite.logical_not(), 0.0)
        .sum_dim_intlist(-1, false, Kind::Float)
}

/// Pads allowed subsets into `[N, A]` ids and a validity mask.
pub(crate) fn pad_subsets(subsets: &[&[u32]], device: tch::Device) -> (Tensor, Tensor) {
    let a = subsets.iter().map(|s| s.len()).max().unwrap_or(1).max(1);
    let mut ids = vec![0i64; subsets.len() * a];
    let mut valid = vec![false; subsets.len() * a];
    for (i, s) in subsets.iter().enumerate() {
        for (j, &t) in s.iter().enumerate() {
            ids[i * a + j] = i64::from(t);
            valid[i * a + j] = true;
        }
    }
    let n = subsets.len() as i64;
    (
        Tensor::from_slice(&ids)
            .to_device(device)
            .view([n, a as i64]),
        Tensor::from_slice(&valid)
            .to_device(device)
            .view([n, a as i64]),
    )
}

/// Which actions' tokens the context LM predicts (`ppo.context_lm_actions`). The
/// context holds past actions, and with the policy acting they are its own samples:
/// predicting them clones the policy's own behaviour, loops included.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ContextLmActions {
    /// Every action, whoever chose it.
    #[default]
    All,
    /// Only actions the expert chose (all of them while cloning with the expert
    /// acting; none in PPO or pure DAgger).
    Expert,
    /// None: only the instruction, the text lines and the answers.
    None,
}

/// The decoder input that scores a stored action: its context, then its tokens but
/// the last (each position predicts the next token).
pub(crate) fn decision_row(r: &ActionRecord) -> Vec<Segment> {
    let mut row = r.context.clone();
    if r.tokens.len() > 1 {
        row.push(Segment::Action {
            tokens: r.tokens[..r.tokens.len() - 1].to_vec(),
            expert: r.expert,
        });
    }
    row
}

/// What fills a row's decoder positions: a token, or a frame's k visual tokens.
#[derive(PartialEq, Eq)]
enum Position {
    Token(u32),
    Frame(u64),
}

fn positions(row: &[Segment]) -> Vec<Position> {
    let mut out = Vec::new();
    for seg in row {
        match seg {
            Segment::Text(ids) | Segment::Action { tokens: ids, .. } => {
                out.extend(ids.iter().map(|&id| Position::Token(id)))
            }
            // One entry stands for the frame's k positions: frames compare by id.
            Segment::Frame(f) => out.push(Position::Frame(f.id)),
        }
    }
    out
}

/// Packs rows that are prefixes of other rows into those rows: returns the rows to
/// feed (indices into `rows`) and, per row, the index of the fed row that holds it.
/// The decoder is causal and positions start at 0 in every row, so a prefix's hidden
/// states are the same inside a longer row. A rollout's steps of one env extend each
/// other's contexts (until truncation drops old steps), so an update that keeps an
/// env's steps together runs each episode once instead of once per step.
pub(crate) fn pack_prefixes(rows: &[Vec<Segment>]) -> (Vec<usize>, Vec<usize>) {
    let keys: Vec<Vec<Position>> = rows.iter().map(|r| positions(r)).collect();
    let mut by_len: Vec<usize> = (0..rows.len()).collect();
    by_len.sort_by_key(|&i| std::cmp::Reverse(keys[i].len()));
    let mut fed: Vec<usize> = Vec::new();
    let mut host = vec![0usize; rows.len()];
    for &i in &by_len {
        let within = fed.iter().position(|&f| {
            keys[f].len() >= keys[i].len() && keys[f][..keys[i].len()] == keys[i][..]
        });
        host[i] = match within {
            Some(slot) => slot,
            None => {
                fed.push(i);
                fed.len() - 1
            }
        };
    }
    (fed, host)
}

/// The bucket fill [`evaluate`] uses (`ppo.bucket_min_fill`'s default).
pub const DEFAULT_BUCKET_MIN_FILL: f64 = 0.75;

/// Re-evaluates stored actions with gradients: `(logprob [N], entropy [N], value [N])`,
/// length-normalised exactly as at rollout time.
pub fn evaluate(
    policy: &Policy,
    records: &[&ActionRecord],
) -> Result<(Tensor, Tensor, Tensor), EmbedError> {
    evaluate_with(policy, records, false, DEFAULT_BUCKET_MIN_FILL)
}

/// [`evaluate`]; with `detach_trunk` the value's gradient stops at the value
/// head, so fitting the critic leaves the policy as it is.
pub fn evaluate_with(
    policy: &Policy,
    records: &[&ActionRecord],
    detach_trunk: bool,
    bucket_min_fill: f64,
) -> Result<(Tensor, Tensor, Tensor), EmbedError> {
    evaluate_scored(policy, records, detach_trunk, None, bucket_min_fill)
        .map(|s| (s.logprob, s.entropy, s.value))
}

/// What [`evaluate_scored`] returns.
pub struct Scored {
    /// `[N]` each: length-normalised log-prob and entropy, and the value.
    pub logprob: Tensor,
    pub entropy: Tensor,
    pub value: Tensor,
    /// The context LM loss, when asked for and some token has a predecessor.
    pub context_lm: Option<Tensor>,
    /// Decoder rows fed after prefix packing, their real tokens, and the positions
    /// decoded with padding.
    pub rows: usize,
    pub tokens: i64,
    pub padded_tokens: i64,
}

/// [`evaluate_with`], plus, with `context_lm`, the mean next-token NLL of every
/// text token of the (packed) contexts: the instruction, the text lines, the
/// answers, and the actions that `context_lm` names. The softmax runs over the
/// distinct tokens of those contexts, gathered from the LM head like the trie's,
/// not the whole vocabulary. Rows are decoded in length buckets
/// ([`Policy::forward_rows_bucketed`] with `bucket_min_fill`).
pub fn evaluate_scored(
    policy: &Policy,
    records: &[&ActionRecord],
    detach_trunk: bool,
    context_lm: Option<ContextLmActions>,
    bucket_min_fill: f64,
) -> Result<Scored, EmbedError> {
    let device = policy.device;
    let k = policy.cfg.visual_tokens_per_frame();
    let mut rows: Vec<Vec<Segment>> = records.iter().map(|r| decision_row(r)).collect();
    let (packed, host) = pack_prefixes(&rows);
    // Each fed row is taken once (`packed` has no repeats); the rest are not needed.
    let packed_rows: Vec<Vec<Segment>> = packed
        .iter()
        .map(|&i| std::mem::take(&mut rows[i]))
        .collect();
    let fed = policy.forward_rows_bucketed(&packed_rows, bucket_min_fill)?;
    let flat = &fed.flat;
    let n = records.len() as i64;
    let ctx_lens: Vec<i64> = records
        .iter()
        .map(|r| segments_len(&r.context, k) as i64)
        .collect();
    // Record i's positions lie in its host row, which starts with record i's own row.
    let row_start: Vec<i64> = host.iter().map(|&h| fed.row_start[h]).collect();
    let value_idx: Vec<i64> = ctx_lens
        .iter()
        .enumerate()
        .map(|(i, l)| row_start[i] + l - 1)
        .collect();
    let at_value = flat.index_select(0, &Tensor::from_slice(&value_idx).to_device(device));
    let value = policy.value_head.forward(&if detach_trunk {
        at_value.detach()
    } else {
        at_value
    });

    // Positions with a real choice, split by kind.
    let mut sub_pos = Vec::new();
    let mut sub_row = Vec::new();
    let mut sub_sets: Vec<&[u32]> = Vec::new();
    let mut sub_choice = Vec::new();
    let mut full_pos = Vec::new();
    let mut full_row = Vec::new();
    let mut full_choice = Vec::new();
    for (i, r) in records.iter().enumerate() {
        for (j, (tok, allowed)) in r.tokens.iter().zip(&r.allowed).enumerate() {
            let pos = row_start[i] + ctx_lens[i] - 1 + j as i64;
            match allowed {
                Allowed::Subset(s) if s.len() > 1 => {
                    sub_pos.push(pos);
                    sub_row.push(i as i64);
                    sub_choice.push(s.binary_search(tok).unwrap_or(0) as i64);
                    sub_sets.push(s.as_slice());
                }
                Allowed::Subset(_) => {}
                Allowed::Full => {
                    full_pos.push(pos);
                    full_row.push(i as i64);
                    full_choice.push(i64::from(*tok));
                }
            }
        }
    }
    let lm_head = policy.language_model.lm_head_weight();
    let mut logp_sum = Tensor::zeros([n], (Kind::Float, device));
    let mut ent_sum = Tensor::zeros([n], (Kind::Float, device));
    let idx = |v: &[i64]| Tensor::from_slice(v).to_device(device);
    if !sub_pos.is_empty() {
        let (ids, valid) = pad_subsets(&sub_sets, device);
        let lp = gathered_log_probs(
            &flat.index_select(0, &idx(&sub_pos)),
            &policy.language_model,
            &ids,
            &valid,
        );
        let chosen = lp
            .gather(1, &idx(&sub_choice).unsqueeze(1), false)
            .squeeze_dim(1);
        logp_sum = logp_sum.index_add(0, &idx(&sub_row), &chosen);
        ent_sum = ent_sum.index_add(0, &idx(&sub_row), &entropy_of(&lp));
    }
    if !full_pos.is_empty() {
        let lp = full_log_probs(&flat.index_select(0, &idx(&full_pos)), lm_head);
        let chosen = lp
            .gather(1, &idx(&full_choice).unsqueeze(1), false)
            .squeeze_dim(1);
        logp_sum = logp_sum.index_add(0, &idx(&full_row), &chosen);
        ent_sum = ent_sum.index_add(0, &idx(&full_row), &entropy_of(&lp));
    }
    let m: Vec<f32> = records
        .iter()
        .map(|r| r.tokens.len().max(1) as f32)
        .collect();
    let m = Tensor::from_slice(&m).to_device(device);
    let lm = context_lm.and_then(|actions| {
        context_nll(
            flat,
            &policy.language_model,
            &packed_rows,
            &fed.row_start,
            k,
            actions,
        )
    });
    Ok(Scored {
        logprob: logp_sum / &m,
        entropy: ent_sum / &m,
        value,
        context_lm: lm,
        rows: packed_rows.len(),
        tokens: fed.tokens,
        padded_tokens: fed.padded_tokens,
    })
}

/// Next-token NLL over the text tokens of rows whose hidden states start at
/// `row_start` in `flat`, and over the action tokens `actions` names,
/// with the softmax over the rows' distinct tokens. None when no such token
/// follows another position.
fn context_nll(
    flat: &Tensor,
    lm: &Qwen2ForCausalLM,
    rows: &[Vec<Segment>],
    row_start: &[i64],
    k: usize,
    actions: ContextLmActions,
) -> Option<Tensor> {
    let mut from = Vec::new();
    let mut target = Vec::new();
    for (r, row) in rows.iter().enumerate() {
        let mut p = row_start[r];
        for seg in row {
            let (ids, predicted) = match seg {
                Segment::Text(ids) => (ids, true),
                Segment::Action { tokens, expert } => (
                    tokens,
                    match actions {
                        ContextLmActions::Expert => *expert,
                        ContextLmActions::All => true,
                        ContextLmActions::None => false,
                    },
                ),
                Segment::Frame(_) => {
                    p += k as i64;
                    continue;
                }
            };
            for &id in ids {
                if predicted && p > row_start[r] {
                    from.push(p - 1);
                    target.push(id);
                }
                p += 1;
            }
        }
    }
    if from.is_empty() {
        return None;
    }
    let mut vocab = target.clone();
    vocab.sort_unstable();
    vocab.dedup();
    let choice: Vec<i64> = target
        .iter()
        // Cannot miss: `vocab` holds every target.
        .map(|id| vocab.binary_search(id).unwrap_or(0) as i64)
        .collect();
    let device = flat.device();
    let ids: Vec<i64> = vocab.iter().map(|&v| i64::from(v)).collect();
    let rows = lm.lm_head_rows(&Tensor::from_slice(&ids).to_device(device));
    let hidden = flat.index_select(0, &Tensor::from_slice(&from).to_device(device));
    let logp = hidden.matmul(&rows.tr()).log_softmax(-1, Kind::Float);
    let nll = -logp
        .gather(
            1,
            &Tensor::from_slice(&choice).to_device(device).unsqueeze(1),
            false,
        )
        .mean(Kind::Float);
    Some(nll)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::PolicyConfig;

    /// A record whose context holds one past action, chosen by the expert or not.
    fn record(past_by_expert: bool) -> ActionRecord {
        ActionRecord {
            env: 0,
            context: vec![
                Segment::Text(vec![11, 12, 13]),
                Segment::Action {
                    tokens: vec![21, 22, 23],
                    expert: past_by_expert,
                },
                Segment::Text(vec![14, 15]),
            ],
            tokens: vec![31, 32],
            allowed: vec![Allowed::Subset(vec![31, 33]), Allowed::Subset(vec![32])],
            logprob: 0.0,
            entropy: 0.0,
            value: 0.0,
            text: String::new(),
            label: None,
            expert: false,
        }
    }

    /// The context LM loss of `r` under `expert`, `all` and `none`, in that order.
    fn lm_losses(policy: &Policy, r: &ActionRecord) -> (f64, f64, f64) {
        let loss = |actions| {
            let s = evaluate_scored(policy, &[r], false, Some(actions), 0.0).unwrap();
            s.context_lm.unwrap().double_value(&[])
        };
        (
            loss(ContextLmActions::Expert),
            loss(ContextLmActions::All),
            loss(ContextLmActions::None),
        )
    }

    #[test]
    fn the_context_lm_predicts_only_the_actions_it_is_told_to() {
        tch::set_num_threads(1);
        let vs = tch::nn::VarStore::new(tch::Device::Cpu);
        let mut cfg = PolicyConfig::tiny();
        cfg.image_size = 32;
        let policy = Policy::build_seeded(&vs.root(), &cfg, 5).unwrap();
        // The policy's own past action (and its own decision) are left out by
        // `expert`, so it scores the same as `none`; `all` predicts them too.
        let (e, a, n) = lm_losses(&policy, &record(false));
        assert_eq!(e, n);
        assert!((a - e).abs() > 1e-6, "all {a} vs expert {e}");
        // The expert's past action is predicted by `expert` as by `all`, except for
        // the policy's own decision, which only `all` predicts.
        let (e2, a2, n2) = lm_losses(&policy, &record(true));
        assert_eq!(n2, n);
        assert!(
            (e2 - n2).abs() > 1e-6 && (a2 - e2).abs() > 1e-6,
            "{n2} {e2} {a2}"
        );
        assert_eq!(a2, a);
    }
}
