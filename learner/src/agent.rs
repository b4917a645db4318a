//! Rollout inference for a batch of envs: keeps each env's context and KV cache,
//! runs one batched forward per decoded token with grammar-constrained sampling,
//! and records what PPO needs to re-evaluate the action later (`evaluate`).

use std::sync::Arc;

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use tch::Tensor;

use crate::evaluate::pad_subsets;
pub use crate::evaluate::{
    entropy_of, evaluate, evaluate_scored, evaluate_with, full_log_probs, gathered_log_probs,
    ActionRecord,
};
use crate::policy::cache::BatchCache;
use crate::policy::{segments_len, EmbedError, Frame, Policy, Segment};
use crate::tokenizer::{EncodeError, Tokenizer, IM_END_ID, IM_START_ID};
pub use crate::trie::Label;
use crate::trie::{
    ActionText, ActionTrie, Allowed, Cursor, SurfaceTokens, TrieBuildError, TrieCache,
};

/// What one env shows the policy at a step.
#[derive(Debug)]
pub struct Observation {
    /// First step of a new episode: the context restarts from the instruction.
    pub reset: bool,
    pub instruction: String,
    /// uint8 `[H, W, 3]`, as rendered (the model moves the channels), or none for
    /// text-only tasks.
    pub frame: Option<Tensor>,
    /// The user's answer to the previous step's question, if it asked one.
    pub feedback: Option<String>,
    /// What the agent perceives as text this step (e.g. the objects it has seen),
    /// fed after the frame; None for frames only (the paper's setting).
    pub perception: Option<String>,
    pub valid_actions: Vec<String>,
}

impl Observation {
    /// A copy that shares the frame's storage (tensors do not implement `Clone`).
    pub fn shallow_clone(&self) -> Self {
        Self {
            reset: self.reset,
            instruction: self.instruction.clone(),
            frame: self.frame.as_ref().map(Tensor::shallow_clone),
            feedback: self.feedback.clone(),
            perception: self.perception.clone(),
            valid_actions: self.valid_actions.clone(),
        }
    }
}

#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct AgentConfig {
    /// Keep the tries of recent action lists instead of rebuilding each env's at every
    /// step (the same tries; off only for the bench's baseline of the earlier path).
    pub cache_tries: bool,
    /// Feed the tokens the trie forces after a choice in the same decoder step as the
    /// choice (the same hidden states, fewer batched forwards; off only for the bench's
    /// baseline of the earlier path).
    pub feed_forced_runs: bool,
    /// Text before a free-form question; None disables free decoding.
    pub free_question_prefix: Option<String>,
    /// Argmax instead of sampling (evaluation).
    pub greedy: bool,
    /// How actions are written in token space (`words`: `pick red bowl`, as the
    /// paper; `call`: `pick(red bowl)`).
    pub action_text: ActionText,
    /// Repeat the instruction before every step's action prompt (`Task: …` then `Act:`),
    /// so the names an action must copy sit next to the decision, not only at the start of
    /// the context. Not in the paper (it gives the instruction once); off by default.
    pub repeat_instruction: bool,
}

impl Default for AgentConfig {
    fn default() -> Self {
        Self {
            cache_tries: true,
            feed_forced_runs: true,
            free_question_prefix: None,
            greedy: false,
            action_text: ActionText::default(),
            repeat_instruction: false,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum ActError {
    #[error("got {got} observations for {expected} envs")]
    BatchSize { got: usize, expected: usize },
    #[error("env {env}: {source}")]
    Trie { env: usize, source: TrieBuildError },
    #[error("env {env}: {source}")]
    Encode { env: usize, source: EncodeError },
    #[error("env {env}: the instruction plus one step needs {needed} tokens, over max_context_tokens {max}")]
    ContextTooLong {
        env: usize,
        needed: usize,
        max: usize,
    },
    #[error(transparent)]
    Embed(#[from] EmbedError),
    #[error("env {env}: decoding left the trie: {reason}")]
    Decode { env: usize, reason: String },
}

#[derive(Debug, Default)]
struct EnvContext {
    prefix: Vec<Segment>,
    steps: Vec<Vec<Segment>>,
    /// Emitted but not yet fed to the cache (the previous action's terminator).
    pending: Vec<u32>,
    started: bool,
    /// The episode's `Task: …\n` tokens, encoded once at its reset.
    task: Vec<u32>,
}

pub struct Agent {
    tokenizer: Arc<Tokenizer>,
    cfg: AgentConfig,
    envs: Vec<EnvContext>,
    cache: BatchCache,
    next_frame_id: u64,
    prompt: Vec<u32>,
    /// Tries by their action list: an env's list stays the same for a whole episode
    /// (and the world's fixed list forever), and tokenizing hundreds of actions for
    /// every env at every step was most of a rollout's time.
    tries: TrieCache,
}

impl std::fmt::Debug for Agent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Agent")
            .field("envs", &self.envs.len())
            .finish()
    }
}

fn build_trie(
    tokenizer: &Tokenizer,
    cfg: &AgentConfig,
    policy: &Policy,
    valid_actions: &[String],
    surfaces: Option<&mut SurfaceTokens>,
) -> Result<ActionTrie, TrieBuildError> {
    let (form, free) = (cfg.action_text, cfg.free_question_prefix.as_deref());
    let max_free = policy.cfg.max_free_tokens;
    match surfaces {
        Some(memo) => ActionTrie::build_with(
            &mut |text: &str| memo.encode(tokenizer, text),
            valid_actions,
            form,
            IM_END_ID,
            free,
            max_free,
        ),
        None => ActionTrie::build(tokenizer, valid_actions, form, IM_END_ID, free, max_free),
    }
}

/// Env `env`'s cursor after emitting `token`.
fn step_cursor(
    trie: &ActionTrie,
    cursor: Cursor,
    token: u32,
    env: usize,
) -> Result<Cursor, ActError> {
    trie.step(cursor, token).map_err(|e| ActError::Decode {
        env,
        reason: e.to_string(),
    })
}

fn sample(log_probs: &[f32], greedy: bool, rng: &mut ChaCha8Rng) -> usize {
    if greedy {
        return log_probs
            .iter()
            .enumerate()
            .fold((0, f32::NEG_INFINITY), |best, (i, &lp)| {
                if lp > best.1 {
                    (i, lp)
                } else {
                    best
                }
            })
            .0;
    }
    let u: f32 = rng.random();
    let mut acc = 0.0f32;
    let mut last_valid = 0;
    for (i, &lp) in log_probs.iter().enumerate() {
        if lp.is_finite() {
            acc += lp.exp();
            last_valid = i;
            if u < acc {
                return i;
            }
        }
    }
    last_valid
}

impl Agent {
    pub fn new(
        policy: &Policy,
        tokenizer: Arc<Tokenizer>,
        n_envs: usize,
        cfg: AgentConfig,
    ) -> Result<Self, EncodeError> {
        let prompt = tokenizer.encode("Act:")?;
        Ok(Self {
            tokenizer,
            cfg,
            envs: (0..n_envs).map(|_| EnvContext::default()).collect(),
            cache: BatchCache::new(policy, n_envs),
            next_frame_id: 0,
            prompt,
            tries: TrieCache::default(),
        })
    }

    /// The instruction as the context gives it (`Task: …\n`), tokenized.
    fn encode_task(&self, b: usize, o: &Observation) -> Result<Vec<u32>, ActError> {
        self.tokenizer
            .encode(&format!("Task: {}\n", o.instruction))
            .map_err(|source| ActError::Encode { env: b, source })
    }

    pub fn n_envs(&self) -> usize {
        self.envs.len()
    }

    pub fn tokenizer(&self) -> &Tokenizer {
        &self.tokenizer
    }

    /// Frame ids continue across resumes so stored contexts never collide.
    pub fn next_frame_id(&self) -> u64 {
        self.next_frame_id
    }

    pub fn set_next_frame_id(&mut self, id: u64) {
        self.next_frame_id = id;
    }

    /// Builds the trie for one env's valid actions.
    pub fn trie_for(
        &self,
        policy: &Policy,
        valid_actions: &[String],
    ) -> Result<ActionTrie, TrieBuildError> {
        build_trie(&self.tokenizer, &self.cfg, policy, valid_actions, None)
    }

    /// Chooses one action per env (one batched forward per decoded token).
    pub fn act(
        &mut self,
        policy: &Policy,
        obs: &[Observation],
        rng: &mut ChaCha8Rng,
    ) -> Result<Vec<ActionRecord>, ActError> {
        self.act_as(policy, obs, rng, &[], &[])
    }

    /// As [`Agent::act`], but where `forced[b]` is set the decoder emits that
    /// action's tokens instead of sampling (the record then holds its
    /// log-probability under the policy, e.g. for cloning an expert), and
    /// `labels[b]` is recorded as [`ActionRecord::label`]. Empty slices force
    /// and label nothing.
    pub fn act_as(
        &mut self,
        policy: &Policy,
        obs: &[Observation],
        rng: &mut ChaCha8Rng,
        forced: &[Option<String>],
        labels: &[Option<String>],
    ) -> Result<Vec<ActionRecord>, ActError> {
        let _guard = tch::no_grad_guard();
        let _span = tracing::trace_span!("act", envs = obs.len()).entered();
        if obs.len() != self.envs.len() {
            return Err(ActError::BatchSize {
                got: obs.len(),
                expected: self.envs.len(),
            });
        }
        let k = policy.cfg.visual_tokens_per_frame();
        let max_ctx = policy.cfg.max_context_tokens;
        let mut tries = Vec::with_capacity(obs.len());
        let mut chunks: Vec<Vec<Segment>> = Vec::with_capacity(obs.len());
        let mut new_steps: Vec<Vec<Segment>> = Vec::with_capacity(obs.len());
        let mut contexts: Vec<Vec<Segment>> = Vec::with_capacity(obs.len());
        for (b, o) in obs.iter().enumerate() {
            let (tokenizer, cfg) = (&self.tokenizer, &self.cfg);
            let trie = if cfg.cache_tries {
                self.tries.get_or_build(&o.valid_actions, |memo| {
                    build_trie(tokenizer, cfg, policy, &o.valid_actions, Some(memo))
                })
            } else {
                build_trie(tokenizer, cfg, policy, &o.valid_actions, None).map(Arc::new)
            }
            .map_err(|source| ActError::Trie { env: b, source })?;
            let encode = |text: &str| {
                self.tokenizer
                    .encode(text)
                    .map_err(|source| ActError::Encode { env: b, source })
            };
            let starts = o.reset || !self.envs[b].started;
            let task = if starts {
                Some(self.encode_task(b, o)?)
            } else {
                None
            };
            let mut step = Vec::new();
            if let Some(pixels) = &o.frame {
                step.push(Segment::Frame(Frame {
                    id: self.next_frame_id,
                    pixels: pixels.shallow_clone(),
                }));
                self.next_frame_id += 1;
            }
            if let Some(text) = &o.perception {
                step.push(Segment::Text(encode(&format!("{text}\n"))?));
            }
            let env = &mut self.envs[b];
            if self.cfg.repeat_instruction {
                let tokens = task.as_ref().unwrap_or(&env.task).clone();
                step.push(Segment::Text(tokens));
            }
            step.push(Segment::Text(self.prompt.clone()));
            let mut chunk = Vec::new();
            if let Some(task) = task {
                let mut prefix = vec![IM_START_ID];
                prefix.extend(&task);
                *env = EnvContext {
                    prefix: vec![Segment::Text(prefix)],
                    steps: Vec::new(),
                    pending: Vec::new(),
                    started: true,
                    task,
                };
                self.cache.reset_env(b);
                chunk.extend(env.prefix.iter().cloned());
            } else {
                if !env.pending.is_empty() {
                    chunk.push(Segment::Text(std::mem::take(&mut env.pending)));
                }
                if let Some(answer) = &o.feedback {
                    let fb = Segment::Text(encode(&format!("User: {answer}\n"))?);
                    if let Some(last) = env.steps.last_mut() {
                        last.push(fb.clone());
                    }
                    chunk.push(fb);
                }
            }
            chunk.extend(step.iter().cloned());
            // Truncation: drop whole oldest steps until the decision fits.
            let fixed =
                segments_len(&env.prefix, k) + segments_len(&step, k) + trie.max_decode_len();
            if fixed > max_ctx {
                return Err(ActError::ContextTooLong {
                    env: b,
                    needed: fixed,
                    max: max_ctx,
                });
            }
            let drop = steps_to_drop(fixed, &env.steps, k, &policy.cfg);
            if drop > 0 {
                env.steps.drain(..drop);
                self.cache.reset_env(b);
                chunk = env
                    .prefix
                    .iter()
                    .chain(env.steps.iter().flatten())
                    .chain(step.iter())
                    .cloned()
                    .collect();
                tracing::debug!(
                    env = b,
                    kept_steps = env.steps.len(),
                    "context truncated, cache rebuilt"
                );
            }
            contexts.push(
                env.prefix
                    .iter()
                    .chain(env.steps.iter().flatten())
                    .chain(step.iter())
                    .cloned()
                    .collect(),
            );
            chunks.push(chunk);
            new_steps.push(step);
            tries.push(trie);
        }

        for given in [forced.len(), labels.len()] {
            if given != 0 && given != obs.len() {
                return Err(ActError::BatchSize {
                    got: given,
                    expected: obs.len(),
                });
            }
        }
        // Token sequences (with the terminator) of the forced actions.
        let mut forced_seq: Vec<Option<Vec<u32>>> = vec![None; obs.len()];
        for (b, trie) in tries.iter().enumerate() {
            let Some(want) = forced.get(b).and_then(Option::as_deref) else {
                continue;
            };
            let seq = trie.sequence_of(want).ok_or_else(|| ActError::Decode {
                env: b,
                reason: format!("forced action {want:?} is not a valid action here"),
            })?;
            forced_seq[b] = Some(seq);
        }
        let mut hidden = self.cache.forward_chunk(policy, &chunks)?;
        let values: Vec<f32> = Vec::<f32>::try_from(
            &policy
                .value_head
                .forward(&hidden)
                .to_device(tch::Device::Cpu),
        )
        .unwrap_or_else(|_| vec![0.0; obs.len()]);
        let lm_head = policy.language_model.lm_head_weight();
        let n = obs.len();
        let mut cursors: Vec<Cursor> = tries.iter().map(|t| t.root()).collect();
        let mut tokens: Vec<Vec<u32>> = vec![Vec::new(); n];
        let mut allowed_log: Vec<Vec<Allowed>> = vec![Vec::new(); n];
        let mut logp_sum = vec![0f32; n];
        let mut ent_sum = vec![0f32; n];
        loop {
            let active: Vec<usize> = (0..n)
                .filter(|&b| !matches!(cursors[b], Cursor::Done { .. }))
                .collect();
            if active.is_empty() {
                break;
            }
            let allowed: Vec<Allowed> = active
                .iter()
                .map(|&b| tries[b].allowed(cursors[b]))
                .collect();
            let mut chosen: Vec<u32> = vec![0; active.len()];
            // Envs with a real choice among a subset: one gathered batch.
            let subset_idx: Vec<usize> = (0..active.len())
                .filter(|&i| matches!(&allowed[i], Allowed::Subset(s) if s.len() > 1))
                .collect();
            let full_idx: Vec<usize> = (0..active.len())
                .filter(|&i| allowed[i] == Allowed::Full)
                .collect();
            if !subset_idx.is_empty() {
                let subsets: Vec<&[u32]> = subset_idx
                    .iter()
                    .map(|&i| match &allowed[i] {
                        Allowed::Subset(s) => s.as_slice(),
                        Allowed::Full => &[],
                    })
                    .collect();
                let (ids, valid) = pad_subsets(&subsets, policy.device);
                let rows = Tensor::from_slice(
                    &subset_idx
                        .iter()
                        .map(|&i| active[i] as i64)
                        .collect::<Vec<_>>(),
                )
                .to_device(policy.device);
                let lp = gathered_log_probs(
                    &hidden.index_select(0, &rows),
                    &policy.language_model,
                    &ids,
                    &valid,
                );
                let ent = entropy_of(&lp);
                let lp_cpu = Vec::<f32>::try_from(&lp.to_device(tch::Device::Cpu).flatten(0, -1))
                    .unwrap_or_default();
                let ent_cpu =
                    Vec::<f32>::try_from(&ent.to_device(tch::Device::Cpu)).unwrap_or_default();
                let a = ids.size()[1] as usize;
                for (row, &i) in subset_idx.iter().enumerate() {
                    let b = active[i];
                    let row_lp = &lp_cpu[row * a..(row + 1) * a];
                    let want = forced_seq[b]
                        .as_ref()
                        .and_then(|seq| seq.get(tokens[b].len()))
                        .and_then(|t| subsets[row].iter().position(|s| s == t));
                    let j = match want {
                        Some(j) => j,
                        None => sample(row_lp, self.cfg.greedy, rng),
                    };
                    chosen[i] = subsets[row][j];
                    logp_sum[b] += row_lp[j];
                    ent_sum[b] += ent_cpu.get(row).copied().unwrap_or(0.0);
                }
            }
            if !full_idx.is_empty() {
                let rows = Tensor::from_slice(
                    &full_idx
                        .iter()
                        .map(|&i| active[i] as i64)
                        .collect::<Vec<_>>(),
                )
                .to_device(policy.device);
                let lp = full_log_probs(&hidden.index_select(0, &rows), lm_head);
                let ent = Vec::<f32>::try_from(&entropy_of(&lp).to_device(tch::Device::Cpu))
                    .unwrap_or_default();
                let v = lp.size()[1] as usize;
                let lp_cpu = Vec::<f32>::try_from(&lp.to_device(tch::Device::Cpu).flatten(0, -1))
                    .unwrap_or_default();
                for (row, &i) in full_idx.iter().enumerate() {
                    let b = active[i];
                    let row_lp = &lp_cpu[row * v..(row + 1) * v];
                    let j = sample(row_lp, self.cfg.greedy, rng);
                    chosen[i] = j as u32;
                    logp_sum[b] += row_lp[j];
                    ent_sum[b] += ent.get(row).copied().unwrap_or(0.0);
                }
            }
            for (i, &b) in active.iter().enumerate() {
                if let Allowed::Subset(s) = &allowed[i] {
                    if s.len() == 1 {
                        chosen[i] = s[0];
                    } else if s.is_empty() {
                        return Err(ActError::Decode {
                            env: b,
                            reason: format!("no token allowed at {:?}", cursors[b]),
                        });
                    }
                }
            }
            let mut feed: Vec<Vec<Segment>> = vec![Vec::new(); n];
            let mut any_feed = false;
            for (i, &b) in active.iter().enumerate() {
                let tok = chosen[i];
                cursors[b] = step_cursor(&tries[b], cursors[b], tok, b)?;
                tokens[b].push(tok);
                allowed_log[b].push(allowed[i].clone());
                if matches!(cursors[b], Cursor::Done { .. }) {
                    continue;
                }
                let mut run = vec![tok];
                // Tokens the trie forces next carry no choice: emit them now and feed
                // them in this forward, so a decoder step is spent only per decision.
                // The terminator is never fed (it goes into the next step's chunk).
                while self.cfg.feed_forced_runs && !matches!(cursors[b], Cursor::Done { .. }) {
                    let next = match tries[b].allowed(cursors[b]) {
                        Allowed::Subset(s) if s.len() == 1 => s[0],
                        _ => break,
                    };
                    cursors[b] = step_cursor(&tries[b], cursors[b], next, b)?;
                    tokens[b].push(next);
                    allowed_log[b].push(Allowed::Subset(vec![next]));
                    if !matches!(cursors[b], Cursor::Done { .. }) {
                        run.push(next);
                    }
                }
                feed[b] = vec![Segment::Text(run)];
                any_feed = true;
            }
            if any_feed {
                hidden = self.cache.forward_chunk(policy, &feed)?;
            }
        }

        let mut out = Vec::with_capacity(n);
        for (b, ((step, context), trie)) in
            new_steps.into_iter().zip(contexts).zip(&tries).enumerate()
        {
            let toks = std::mem::take(&mut tokens[b]);
            let m = toks.len().max(1) as f32;
            let text = match cursors[b] {
                Cursor::Done { action: Some(a) } => trie.actions()[a].clone(),
                _ => self.cfg.action_text.action_of(
                    self.cfg.free_question_prefix.as_deref().unwrap_or(""),
                    &self
                        .tokenizer
                        .decode(&toks[..toks.len().saturating_sub(1)])
                        .map_err(|source| ActError::Encode { env: b, source })?,
                ),
            };
            let env = &mut self.envs[b];
            let mut step = step;
            let expert = forced_seq[b].is_some();
            step.push(Segment::Action {
                tokens: toks.clone(),
                expert,
            });
            env.steps.push(step);
            // All but the terminator went through the cache while decoding.
            env.pending = toks.last().copied().into_iter().collect();
            let label = labels
                .get(b)
                .and_then(Option::as_deref)
                .and_then(|want| trie.label_of(want));
            out.push(ActionRecord {
                env: b,
                label,
                context,
                allowed: std::mem::take(&mut allowed_log[b]),
                logprob: logp_sum[b] / m,
                entropy: ent_sum[b] / m,
                value: values.get(b).copied().unwrap_or(0.0),
                text,
                tokens: toks,
                expert,
            });
        }
        Ok(out)
    }

    /// The value of the state each env is in now plus one observation (for
    /// bootstrapping a truncated episode or the end of a rollout), without
    /// changing the env's context.
    pub fn peek_values(
        &self,
        policy: &Policy,
        obs: &[(usize, &Observation)],
    ) -> Result<Vec<f32>, ActError> {
        let _guard = tch::no_grad_guard();
        let k = policy.cfg.visual_tokens_per_frame();
        let mut rows = Vec::with_capacity(obs.len());
        for &(b, o) in obs {
            let env = &self.envs[b];
            let mut row: Vec<Segment> = Vec::new();
            let starts = o.reset || !env.started;
            if !starts {
                if let Some(answer) = &o.feedback {
                    row.push(Segment::Text(
                        self.tokenizer
                            .encode(&format!("User: {answer}\n"))
                            .map_err(|source| ActError::Encode { env: b, source })?,
                    ));
                }
            }
            if let Some(pixels) = &o.frame {
                row.push(Segment::Frame(Frame {
                    id: u64::MAX - b as u64,
                    pixels: pixels.shallow_clone(),
                }));
            }
            if let Some(text) = &o.perception {
                row.push(Segment::Text(
                    self.tokenizer
                        .encode(&format!("{text}\n"))
                        .map_err(|source| ActError::Encode { env: b, source })?,
                ));
            }
            if self.cfg.repeat_instruction {
                let task = if starts {
                    self.encode_task(b, o)?
                } else {
                    env.task.clone()
                };
                row.push(Segment::Text(task));
            }
            row.push(Segment::Text(self.prompt.clone()));
            // Same truncation rule as `act`, without the action allowance.
            let full = if starts {
                let mut prefix = vec![IM_START_ID];
                prefix.extend(self.encode_task(b, o)?);
                vec![Segment::Text(prefix)].into_iter().chain(row).collect()
            } else {
                let fixed = segments_len(&env.prefix, k) + segments_len(&row, k);
                let drop = steps_to_drop(fixed, &env.steps, k, &policy.cfg);
                env.prefix
                    .iter()
                    .chain(env.steps[drop..].iter().flatten())
                    .cloned()
                    .chain(row)
                    .collect()
            };
            rows.push(full);
        }
        let (hidden, lens) = policy.forward_rows(&rows)?;
        let last = last_positions(&hidden, &lens);
        Ok(
            Vec::<f32>::try_from(&policy.value_head.forward(&last).to_device(tch::Device::Cpu))
                .unwrap_or_default(),
        )
    }
}

/// How many of the oldest `steps` to drop so that they fit beside `fixed` tokens:
/// none while everything fits in `max_context_tokens`; after an overflow, enough to
/// fit in [`crate::policy::PolicyConfig::truncated_len`] (all of them if need be).
fn steps_to_drop(
    fixed: usize,
    steps: &[Vec<Segment>],
    k: usize,
    cfg: &crate::policy::PolicyConfig,
) -> usize {
    let mut total = fixed + steps.iter().map(|s| segments_len(s, k)).sum::<usize>();
    if total <= cfg.max_context_tokens {
        return 0;
    }
    let target = cfg.truncated_len().min(cfg.max_context_tokens);
    let mut drop = 0;
    while total > target && drop < steps.len() {
        total -= segments_len(&steps[drop], k);
        drop += 1;
    }
    drop
}

fn last_positions(hidden: &Tensor, lens: &[i64]) -> Tensor {
    let size = hidden.size();
    let (b, t, d) = (size[0], size[1], size[2]);
    let idx: Vec<i64> = lens
        .iter()
        .enumerate()
        .map(|(i, l)| i as i64 * t + (l - 1).max(0))
        .collect();
    hidden
        .reshape([b * t, d])
        .index_select(0, &Tensor::from_slice(&idx).to_device(hidden.device()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::evaluate::{decision_row, pack_prefixes};
    use crate::policy::PolicyConfig;
    use rand::SeedableRng;
    use tch::Kind;

    fn tokenizer() -> Arc<Tokenizer> {
        crate::train::tests::tokenizer()
    }

    fn small_cfg() -> PolicyConfig {
        let mut cfg = PolicyConfig::tiny();
        cfg.image_size = 32;
        cfg
    }

    fn frame(seed: i64, size: i64) -> Tensor {
        crate::policy::with_torch_rng(seed, || {
            Tensor::randint(256, [size, size, 3], (Kind::Uint8, tch::Device::Cpu))
        })
    }

    fn obs(step: usize, reset: bool, size: i64) -> Observation {
        Observation {
            reset,
            instruction: "Bring the cup to the sofa.".into(),
            frame: Some(frame(step as i64, size)),
            feedback: (step % 2 == 1).then(|| "the red one".to_string()),
            perception: (step % 3 == 2).then(|| "Seen: red cup (sofa)".to_string()),
            valid_actions: vec![
                "nav(sofa)".into(),
                "nav(kitchen counter)".into(),
                "pick(red cup)".into(),
                "pick(blue cup)".into(),
                "ask(Is it the red cup?)".into(),
                "stop()".into(),
            ],
        }
    }

    /// Incremental (KV-cached, batched, padded) inference must give the same
    /// log-probs and values as PPO's full recomputation, including across a
    /// context truncation.
    /// Returns how many decoder rows the packed records needed.
    fn cached_matches_full(
        max_context_tokens: usize,
        repeat_instruction: bool,
        truncate_keep: f64,
    ) -> usize {
        tch::set_num_threads(1);
        let mut cfg = small_cfg();
        cfg.max_context_tokens = max_context_tokens;
        cfg.truncate_keep = truncate_keep;
        let vs = tch::nn::VarStore::new(tch::Device::Cpu);
        let policy = Policy::build_seeded(&vs.root(), &cfg, 3).unwrap();
        let agent_cfg = AgentConfig {
            repeat_instruction,
            ..AgentConfig::default()
        };
        let mut agent = Agent::new(&policy, tokenizer(), 3, agent_cfg).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut records = Vec::new();
        for step in 0..9 {
            // Env 1 restarts its episode at step 3; env 2 has no frames.
            let batch: Vec<Observation> = (0..3)
                .map(|b| {
                    let mut o = obs(step * 3 + b, step == 0 || (b == 1 && step == 3), 32);
                    if b == 2 {
                        o.frame = None;
                    }
                    o
                })
                .collect();
            records.extend(agent.act(&policy, &batch, &mut rng).unwrap());
        }
        let refs: Vec<&ActionRecord> = records.iter().collect();
        let (logp, ent, value) = tch::no_grad(|| evaluate(&policy, &refs).unwrap());
        let logp = Vec::<f32>::try_from(&logp).unwrap();
        let ent = Vec::<f32>::try_from(&ent).unwrap();
        let value = Vec::<f32>::try_from(&value).unwrap();
        // Evaluated together, each env's episode is one decoder row: env 0 has one
        // episode, env 1 two, env 2 one. Truncation breaks the prefixes.
        let rows: Vec<Vec<Segment>> = records.iter().map(decision_row).collect();
        let (fed, host) = pack_prefixes(&rows);
        if max_context_tokens == 512 {
            assert_eq!(fed.len(), 4, "{host:?}");
        } else {
            assert!(fed.len() > 4, "{host:?}");
        }
        for (i, r) in records.iter().enumerate() {
            let alone = tch::no_grad(|| evaluate(&policy, &[r]).unwrap());
            let alone = [alone.0, alone.1, alone.2].map(|t| t.double_value(&[0]) as f32);
            for (what, packed, alone) in [
                ("logprob", logp[i], alone[0]),
                ("entropy", ent[i], alone[1]),
                ("value", value[i], alone[2]),
            ] {
                assert!(
                    (packed - alone).abs() < 1e-5,
                    "record {i} {what}: packed {packed} vs alone {alone}"
                );
            }
        }
        let tok = tokenizer();
        for (i, r) in records.iter().enumerate() {
            assert!(r.tokens.last() == Some(&IM_END_ID));
            assert!(
                (r.logprob - logp[i]).abs() < 1e-4,
                "record {i}: {} vs {}",
                r.logprob,
                logp[i]
            );
            assert!(
                (r.entropy - ent[i]).abs() < 1e-4,
                "record {i}: {} vs {}",
                r.entropy,
                ent[i]
            );
            assert!(
                (r.value - value[i]).abs() < 1e-4,
                "record {i}: {} vs {}",
                r.value,
                value[i]
            );
            assert!(
                obs(0, true, 32).valid_actions.contains(&r.text),
                "{}",
                r.text
            );
            assert!(segments_len(&r.context, 4) + r.tokens.len() <= max_context_tokens);
            // The decision follows `Act:`, preceded by the instruction only when repeated.
            let text = |seg: &Segment| match seg {
                Segment::Text(t) | Segment::Action { tokens: t, .. } => tok.decode(t).unwrap(),
                Segment::Frame(_) => "<frame>".to_string(),
            };
            let n = r.context.len();
            assert_eq!(text(&r.context[n - 1]), "Act:");
            assert_eq!(
                text(&r.context[n - 2]) == "Task: Bring the cup to the sofa.\n",
                repeat_instruction,
                "{:?}",
                r.context.iter().map(text).collect::<Vec<_>>()
            );
        }
        fed.len()
    }

    #[test]
    fn kv_cached_rollout_matches_full_recompute() {
        cached_matches_full(512, false, 1.0);
    }

    #[test]
    fn kv_cached_rollout_matches_full_recompute_with_the_instruction_repeated() {
        cached_matches_full(512, true, 1.0);
    }

    #[test]
    fn kv_cached_rollout_matches_full_recompute_after_truncation() {
        // ~ 25 tokens per step: truncation kicks in after a few steps.
        cached_matches_full(64, false, 1.0);
    }

    /// Dropping to half the context on overflow keeps the cache exact, and the
    /// decisions between two overflows pack into one row: fewer rows to feed.
    #[test]
    fn truncating_to_half_matches_full_recompute_and_packs_into_fewer_rows() {
        let every_step = cached_matches_full(96, false, 1.0);
        let halved = cached_matches_full(96, false, 0.5);
        assert!(halved < every_step, "{halved} rows vs {every_step}");
    }

    #[test]
    fn truncate_keep_outside_zero_to_one_is_refused() {
        for bad in [0.0, -0.5, 1.5, f64::NAN] {
            let mut cfg = small_cfg();
            cfg.truncate_keep = bad;
            let err = cfg.validate().unwrap_err().to_string();
            assert!(err.contains("truncate_keep"), "{err}");
        }
    }

    #[test]
    fn wrong_frame_shape_is_a_clear_error() {
        tch::set_num_threads(1);
        let vs = tch::nn::VarStore::new(tch::Device::Cpu);
        let policy = Policy::build(&vs.root(), &small_cfg()).unwrap();
        let mut agent = Agent::new(&policy, tokenizer(), 1, AgentConfig::default()).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let err = agent
            .act(&policy, &[obs(0, true, 31)], &mut rng)
            .unwrap_err();
        assert!(
            err.to_string().contains("expected uint8 [32, 32, 3]"),
            "{err}"
        );
    }

    #[test]
    fn free_decoding_generates_text_after_the_prefix() {
        tch::set_num_threads(1);
        let vs = tch::nn::VarStore::new(tch::Device::Cpu);
        let mut cfg = small_cfg();
        cfg.max_free_tokens = 5;
        let policy = Policy::build(&vs.root(), &cfg).unwrap();
        let agent_cfg = AgentConfig {
            free_question_prefix: Some("ask(".into()),
            greedy: false,
            action_text: ActionText::Words,
            ..AgentConfig::default()
        };
        let mut agent = Agent::new(&policy, tokenizer(), 1, agent_cfg).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let mut o = obs(0, true, 32);
        // Only the free branch: every decode must go through it.
        o.valid_actions = vec![];
        let r = agent.act(&policy, &[o], &mut rng).unwrap().remove(0);
        assert!(r.allowed.contains(&Allowed::Full));
        assert!(r.tokens.len() <= 1 + 5 + 1 + 1, "{:?}", r.tokens);
        let (logp, _, _) = tch::no_grad(|| evaluate(&policy, &[&r]).unwrap());
        assert!((logp.double_value(&[0]) as f32 - r.logprob).abs() < 1e-4);
        // Free text comes back as an action string the env parses.
        assert!(
            r.text.starts_with("ask(") && r.text.ends_with(')'),
            "{}",
            r.text
        );
    }
}
