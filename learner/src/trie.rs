//! Grammar-constrained decoding: a per-episode trie over the token sequences of the
//! valid action strings (each ending in a terminator token), plus an optional
//! free-decoding branch (e.g. after `ask(`) that allows the whole vocabulary until
//! the terminator.

use crate::tokenizer::{EncodeError, Tokenizer};

/// An action's tokens with what the trie allowed before each: another action
/// than the one taken, in the same context (an expert's, for relabelling).
#[derive(Debug, Clone, PartialEq)]
pub struct Label {
    pub text: String,
    /// Tokens, terminator included.
    pub tokens: Vec<u32>,
    pub allowed: Vec<Allowed>,
}

/// How an action string is written in the model's token space.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActionText {
    /// The paper's form: the skill, then its argument as words (`pick red bowl`;
    /// the appendix gives exactly these Qwen2 ids). An argument's words are then
    /// the same tokens as in the instruction, the answers and the perception
    /// text (" bowl"), so naming what was read is a copy of one embedding.
    #[default]
    Words,
    /// The call as the env parses it, `pick(red bowl)`. Byte-level BPE merges
    /// "(" into the next word ("(re", "d"), so an argument shares no token with
    /// the instruction.
    Call,
}

impl ActionText {
    /// The text the model reads and writes for `action`.
    pub fn surface(self, action: &str) -> String {
        match self {
            Self::Call => action.to_owned(),
            Self::Words => match split_call(action) {
                Some((skill, "")) => skill.to_owned(),
                Some((skill, arg)) => format!("{skill} {arg}"),
                None => action.to_owned(),
            },
        }
    }

    /// The surface of a free-decoding prefix such as `ask(`.
    pub fn prefix_surface(self, prefix: &str) -> String {
        match self {
            Self::Call => prefix.to_owned(),
            Self::Words => prefix.strip_suffix('(').unwrap_or(prefix).to_owned(),
        }
    }

    /// The action string of free text decoded after `prefix` (e.g. `ask(`):
    /// `ask Is it red?` → `ask(Is it red?)`.
    pub fn action_of(self, prefix: &str, decoded: &str) -> String {
        match self {
            Self::Call => decoded.to_owned(),
            Self::Words => {
                let body = decoded
                    .strip_prefix(self.prefix_surface(prefix).as_str())
                    .unwrap_or(decoded)
                    .trim_start();
                let close = if prefix.ends_with('(') { ")" } else { "" };
                format!("{prefix}{body}{close}")
            }
        }
    }
}

/// `skill(arg)` → (skill, arg), for a skill name of letters and underscores.
fn split_call(action: &str) -> Option<(&str, &str)> {
    let (skill, rest) = action.split_once('(')?;
    let arg = rest.strip_suffix(')')?;
    let plain = !skill.is_empty() && skill.chars().all(|c| c.is_ascii_alphabetic() || c == '_');
    plain.then_some((skill, arg))
}

/// What the decoder may emit at one position.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Allowed {
    /// Only these token ids (sorted, distinct): gather just their LM-head rows.
    Subset(Vec<u32>),
    /// Any token (free decoding): full-vocabulary logits.
    Full,
}

impl Allowed {
    /// Whether the position carries no choice (and so no log-prob or entropy).
    pub fn is_forced(&self) -> bool {
        matches!(self, Self::Subset(ids) if ids.len() == 1)
    }
}

#[derive(Debug, Clone)]
struct Node {
    /// (token, child) sorted by token.
    children: Vec<(u32, usize)>,
    /// Index into `actions` when the edge into this node was the terminator.
    action: Option<usize>,
    /// Free decoding starts here.
    free: bool,
}

/// Where a decode is within the trie.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cursor {
    Node(usize),
    /// In the free branch, with this many free tokens generated.
    Free {
        generated: usize,
    },
    /// The terminator was emitted; `action` is the trie action, None for free text.
    Done {
        action: Option<usize>,
    },
}

#[derive(Debug, thiserror::Error)]
pub enum TrieBuildError {
    #[error("no valid actions given")]
    Empty,
    #[error("action {action:?} tokenizes to nothing")]
    EmptyAction { action: String },
    #[error("actions {first:?} and {second:?} are written the same way ({surface:?})")]
    SameText {
        first: String,
        second: String,
        surface: String,
    },
    #[error("action {action:?} contains the terminator token {terminator}")]
    ContainsTerminator { action: String, terminator: u32 },
    #[error(transparent)]
    Encode(#[from] EncodeError),
}

#[derive(Debug, thiserror::Error)]
#[error("token {token} is not allowed at {cursor:?}")]
pub struct StepError {
    pub token: u32,
    pub cursor: Cursor,
}

#[derive(Debug, Clone)]
pub struct ActionTrie {
    nodes: Vec<Node>,
    actions: Vec<String>,
    sequences: Vec<Vec<u32>>,
    terminator: u32,
    max_free_tokens: usize,
    free_prefix: Option<String>,
}

impl ActionTrie {
    /// Tokenizes each action written as `form` says (duplicates dropped, order
    /// kept) and builds the trie. `free_prefix` (e.g. `"ask("`) adds a
    /// free-decoding branch after its tokens.
    pub fn build(
        tokenizer: &Tokenizer,
        actions: &[String],
        form: ActionText,
        terminator: u32,
        free_prefix: Option<&str>,
        max_free_tokens: usize,
    ) -> Result<Self, TrieBuildError> {
        let mut encode = |text: &str| tokenizer.encode(text);
        Self::build_with(
            &mut encode,
            actions,
            form,
            terminator,
            free_prefix,
            max_free_tokens,
        )
    }

    /// [`ActionTrie::build`] with the tokenizer behind `encode` (e.g. a cache of the
    /// surfaces already seen: each new episode brings a new list of the same actions).
    pub fn build_with(
        encode: &mut dyn FnMut(&str) -> Result<Vec<u32>, EncodeError>,
        actions: &[String],
        form: ActionText,
        terminator: u32,
        free_prefix: Option<&str>,
        max_free_tokens: usize,
    ) -> Result<Self, TrieBuildError> {
        let mut seen = std::collections::HashSet::new();
        let mut surfaces: std::collections::HashMap<String, &str> =
            std::collections::HashMap::new();
        let mut kept = Vec::new();
        let mut seqs = Vec::new();
        for action in actions {
            if !seen.insert(action.as_str()) {
                continue;
            }
            let surface = form.surface(action);
            if let Some(first) = surfaces.insert(surface.clone(), action) {
                return Err(TrieBuildError::SameText {
                    first: first.to_owned(),
                    second: action.clone(),
                    surface,
                });
            }
            let ids = encode(&surface)?;
            if ids.is_empty() {
                return Err(TrieBuildError::EmptyAction {
                    action: action.clone(),
                });
            }
            if ids.contains(&terminator) {
                return Err(TrieBuildError::ContainsTerminator {
                    action: action.clone(),
                    terminator,
                });
            }
            kept.push(action.clone());
            seqs.push(ids);
        }
        let free = match free_prefix {
            Some(p) => Some((p.to_owned(), encode(&form.prefix_surface(p))?)),
            None => None,
        };
        Self::from_sequences(kept, seqs, terminator, free, max_free_tokens)
    }

    /// Builds from already tokenized actions (`sequences[i]` is `actions[i]`).
    pub fn from_sequences(
        actions: Vec<String>,
        sequences: Vec<Vec<u32>>,
        terminator: u32,
        free: Option<(String, Vec<u32>)>,
        max_free_tokens: usize,
    ) -> Result<Self, TrieBuildError> {
        if actions.is_empty() && free.is_none() {
            return Err(TrieBuildError::Empty);
        }
        let mut trie = Self {
            nodes: vec![Node {
                children: Vec::new(),
                action: None,
                free: false,
            }],
            actions,
            sequences: Vec::new(),
            terminator,
            max_free_tokens,
            free_prefix: None,
        };
        for (i, seq) in sequences.iter().enumerate() {
            let mut node = 0;
            for &tok in seq.iter().chain(std::iter::once(&terminator)) {
                node = trie.child_or_insert(node, tok);
            }
            trie.nodes[node].action = Some(i);
        }
        if let Some((text, ids)) = free {
            let mut node = 0;
            for &tok in &ids {
                node = trie.child_or_insert(node, tok);
            }
            trie.nodes[node].free = true;
            trie.free_prefix = Some(text);
        }
        trie.sequences = sequences;
        Ok(trie)
    }

    fn child_or_insert(&mut self, node: usize, tok: u32) -> usize {
        match self.nodes[node]
            .children
            .binary_search_by_key(&tok, |&(t, _)| t)
        {
            Ok(pos) => self.nodes[node].children[pos].1,
            Err(pos) => {
                let child = self.nodes.len();
                self.nodes.push(Node {
                    children: Vec::new(),
                    action: None,
                    free: false,
                });
                self.nodes[node].children.insert(pos, (tok, child));
                child
            }
        }
    }

    pub fn root(&self) -> Cursor {
        self.enter(0, 0)
    }

    fn enter(&self, node: usize, generated: usize) -> Cursor {
        if self.nodes[node].free && self.nodes[node].children.is_empty() {
            Cursor::Free { generated }
        } else {
            Cursor::Node(node)
        }
    }

    pub fn terminator(&self) -> u32 {
        self.terminator
    }

    pub fn actions(&self) -> &[String] {
        &self.actions
    }

    /// Token sequences of the actions, without the terminator.
    pub fn sequences(&self) -> &[Vec<u32>] {
        &self.sequences
    }

    /// The tokens of `action`, terminator included (None if not in the trie).
    pub fn sequence_of(&self, action: &str) -> Option<Vec<u32>> {
        let i = self.actions.iter().position(|a| a == action)?;
        let mut seq = self.sequences[i].clone();
        seq.push(self.terminator);
        Some(seq)
    }

    /// `action` as a [`Label`]: its tokens and what the trie allows before each
    /// (exactly what decoding it would record). None if not in the trie.
    pub fn label_of(&self, action: &str) -> Option<Label> {
        let tokens = self.sequence_of(action)?;
        let mut allowed = Vec::with_capacity(tokens.len());
        let mut cursor = self.root();
        for &tok in &tokens {
            allowed.push(self.allowed(cursor));
            cursor = self.step(cursor, tok).ok()?;
        }
        Some(Label {
            text: action.to_owned(),
            tokens,
            allowed,
        })
    }

    pub fn free_prefix(&self) -> Option<&str> {
        self.free_prefix.as_deref()
    }

    /// Longest decode in tokens, terminator included.
    pub fn max_decode_len(&self) -> usize {
        let trie_max = self
            .sequences
            .iter()
            .map(|s| s.len() + 1)
            .max()
            .unwrap_or(0);
        let free_max = self
            .free_prefix
            .as_ref()
            .map_or(0, |_| self.depth_of_free() + self.max_free_tokens + 1);
        trie_max.max(free_max)
    }

    fn depth_of_free(&self) -> usize {
        fn walk(nodes: &[Node], node: usize, depth: usize) -> Option<usize> {
            if nodes[node].free {
                return Some(depth);
            }
            nodes[node]
                .children
                .iter()
                .find_map(|&(_, c)| walk(nodes, c, depth + 1))
        }
        walk(&self.nodes, 0, 0).unwrap_or(0)
    }

    /// The most tokens allowed at any one decision (the widest trie node).
    pub fn max_branching(&self) -> usize {
        self.nodes
            .iter()
            .map(|n| n.children.len())
            .max()
            .unwrap_or(0)
    }

    /// Tokens allowed at each trie node with a real choice (for benches).
    pub fn branching_sets(&self) -> Vec<Vec<u32>> {
        self.nodes
            .iter()
            .filter(|n| n.children.len() > 1)
            .map(|n| n.children.iter().map(|&(t, _)| t).collect())
            .collect()
    }

    /// Tokens allowed at `cursor`.
    pub fn allowed(&self, cursor: Cursor) -> Allowed {
        match cursor {
            Cursor::Node(n) => {
                Allowed::Subset(self.nodes[n].children.iter().map(|&(t, _)| t).collect())
            }
            Cursor::Free { generated } if generated >= self.max_free_tokens => {
                Allowed::Subset(vec![self.terminator])
            }
            Cursor::Free { .. } => Allowed::Full,
            Cursor::Done { .. } => Allowed::Subset(Vec::new()),
        }
    }

    /// Advances by one emitted token.
    pub fn step(&self, cursor: Cursor, token: u32) -> Result<Cursor, StepError> {
        let err = StepError { token, cursor };
        match cursor {
            Cursor::Node(n) => {
                let node = &self.nodes[n];
                let pos = node
                    .children
                    .binary_search_by_key(&token, |&(t, _)| t)
                    .map_err(|_| err)?;
                let child = node.children[pos].1;
                if token == self.terminator {
                    return Ok(Cursor::Done {
                        action: self.nodes[child].action,
                    });
                }
                Ok(self.enter(child, 0))
            }
            Cursor::Free { generated } => {
                if token == self.terminator {
                    Ok(Cursor::Done { action: None })
                } else if generated >= self.max_free_tokens {
                    Err(err)
                } else {
                    Ok(Cursor::Free {
                        generated: generated + 1,
                    })
                }
            }
            Cursor::Done { .. } => Err(err),
        }
    }
}

/// The tries of the most recent distinct action lists, keyed by the list itself.
#[derive(Default)]
pub(crate) struct TrieCache {
    entries: std::collections::HashMap<Vec<String>, (std::sync::Arc<ActionTrie>, u64)>,
    clock: u64,
    /// Token ids of every surface tokenized so far: a new episode's list is mostly
    /// actions seen before, and tokenizing was most of building its trie.
    surfaces: SurfaceTokens,
}

/// A bounded memo of `Tokenizer::encode` (the world's action space is finite; a
/// caller's own lists might not be, so it is emptied when full).
#[derive(Default)]
pub(crate) struct SurfaceTokens(std::collections::HashMap<String, Vec<u32>>);

impl SurfaceTokens {
    const CAPACITY: usize = 1 << 16;

    pub(crate) fn encode(
        &mut self,
        tokenizer: &Tokenizer,
        text: &str,
    ) -> Result<Vec<u32>, EncodeError> {
        if let Some(ids) = self.0.get(text) {
            return Ok(ids.clone());
        }
        let ids = tokenizer.encode(text)?;
        if self.0.len() >= Self::CAPACITY {
            self.0.clear();
        }
        self.0.insert(text.to_owned(), ids.clone());
        Ok(ids)
    }
}

impl TrieCache {
    /// Room for every env's episode list plus the world's fixed list, with slack.
    const CAPACITY: usize = 256;

    pub(crate) fn get_or_build(
        &mut self,
        actions: &[String],
        build: impl FnOnce(&mut SurfaceTokens) -> Result<ActionTrie, TrieBuildError>,
    ) -> Result<std::sync::Arc<ActionTrie>, TrieBuildError> {
        self.clock += 1;
        if let Some((trie, used)) = self.entries.get_mut(actions) {
            *used = self.clock;
            return Ok(std::sync::Arc::clone(trie));
        }
        let trie = std::sync::Arc::new(build(&mut self.surfaces)?);
        if self.entries.len() >= Self::CAPACITY {
            // Evict the least recently used list.
            if let Some(oldest) = self
                .entries
                .iter()
                .min_by_key(|(_, (_, used))| *used)
                .map(|(k, _)| k.clone())
            {
                self.entries.remove(&oldest);
            }
        }
        self.entries
            .insert(actions.to_vec(), (std::sync::Arc::clone(&trie), self.clock));
        Ok(trie)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trie(seqs: &[&[u32]]) -> ActionTrie {
        ActionTrie::from_sequences(
            (0..seqs.len()).map(|i| format!("a{i}")).collect(),
            seqs.iter().map(|s| s.to_vec()).collect(),
            99,
            None,
            4,
        )
        .unwrap()
    }

    #[test]
    fn walks_every_sequence_and_only_those() {
        let t = trie(&[&[1, 2, 3], &[1, 2], &[4]]);
        assert_eq!(t.allowed(t.root()), Allowed::Subset(vec![1, 4]));
        let c = t.step(t.root(), 1).unwrap();
        let c = t.step(c, 2).unwrap();
        // After [1, 2]: either continue with 3 or stop (the shorter action).
        assert_eq!(t.allowed(c), Allowed::Subset(vec![3, 99]));
        assert_eq!(t.step(c, 99).unwrap(), Cursor::Done { action: Some(1) });
        let c3 = t.step(c, 3).unwrap();
        assert!(t.allowed(c3).is_forced());
        assert_eq!(t.step(c3, 99).unwrap(), Cursor::Done { action: Some(0) });
        assert!(t.step(t.root(), 2).is_err());
        assert_eq!(t.max_decode_len(), 4);
    }

    #[test]
    fn free_branch_allows_full_vocab_then_forces_the_terminator() {
        let t = ActionTrie::from_sequences(
            vec!["x".into()],
            vec![vec![5, 6]],
            99,
            Some(("ask(".into(), vec![7, 8])),
            2,
        )
        .unwrap();
        let c = t.step(t.step(t.root(), 7).unwrap(), 8).unwrap();
        assert_eq!(c, Cursor::Free { generated: 0 });
        assert_eq!(t.allowed(c), Allowed::Full);
        let c = t.step(t.step(c, 1000).unwrap(), 1001).unwrap();
        assert_eq!(t.allowed(c), Allowed::Subset(vec![99]));
        assert!(t.step(c, 5).is_err());
        assert_eq!(t.step(c, 99).unwrap(), Cursor::Done { action: None });
    }

    #[test]
    fn empty_action_list_is_an_error() {
        let err = ActionTrie::from_sequences(vec![], vec![], 99, None, 4).unwrap_err();
        assert!(matches!(err, TrieBuildError::Empty));
    }

    /// The trie's token sequences are exactly the tokenizer's (what `askact
    /// tokenize` prints), decode back to the action strings, and walking each one
    /// plus the terminator lands on that action.
    #[test]
    fn trie_agrees_with_the_qwen2_tokenizer_on_every_action() {
        let tok = Tokenizer::load_default(None).expect("run `make setup`");
        let mut actions = crate::bench::synthetic_actions();
        actions.extend(
            [
                "nav(kitchen counter 2)",
                "pick(red cup)",
                "pick(red cups)",
                "ask(Where should I put the plates?)",
                "ask(Is it the café mug?)",
                "open(left  drawer)",
                "stop()",
            ]
            .map(String::from),
        );
        for form in [ActionText::Words, ActionText::Call] {
            let trie =
                ActionTrie::build(&tok, &actions, form, crate::tokenizer::IM_END_ID, None, 8)
                    .unwrap();
            assert_eq!(
                trie.actions().len(),
                actions.len() - 2,
                "duplicates dropped"
            );
            walk_every_action(&tok, &trie, form);
        }
    }

    fn walk_every_action(tok: &Tokenizer, trie: &ActionTrie, form: ActionText) {
        for (i, (action, seq)) in trie.actions().iter().zip(trie.sequences()).enumerate() {
            let surface = form.surface(action);
            assert_eq!(seq, &tok.encode(&surface).unwrap(), "{action}");
            let pieces = tok.pieces(&surface).unwrap();
            assert_eq!(pieces.iter().map(|p| p.id).collect::<Vec<_>>(), *seq);
            assert_eq!(tok.decode(seq).unwrap(), surface);
            let mut c = trie.root();
            for &t in seq {
                assert!(matches!(trie.allowed(c), Allowed::Subset(ref s) if s.contains(&t)));
                c = trie.step(c, t).unwrap();
            }
            assert_eq!(
                trie.step(c, trie.terminator()).unwrap(),
                Cursor::Done { action: Some(i) }
            );
        }
    }

    #[test]
    fn words_form_is_the_papers_tokenization_and_round_trips() {
        let tok = Tokenizer::load_default(None).expect("run `make setup`");
        let w = ActionText::Words;
        // The appendix: "pick red bowl" is [29245, 2518, 19212].
        assert_eq!(w.surface("pick(red bowl)"), "pick red bowl");
        assert_eq!(
            tok.encode(&w.surface("pick(red bowl)")).unwrap(),
            vec![29245, 2518, 19212]
        );
        // The argument's tokens are the instruction's.
        let inst = tok.encode("Bring the cup to the kitchen island.").unwrap();
        let nav = tok.encode(&w.surface("nav(kitchen island)")).unwrap();
        assert!(
            nav[1..].iter().all(|t| inst.contains(t)),
            "{nav:?} {inst:?}"
        );
        assert_eq!(w.surface("stop()"), "stop");
        assert_eq!(
            w.action_of("ask(", "ask Is it the red cup?"),
            "ask(Is it the red cup?)"
        );
        assert_eq!(w.action_of("ask(", "askXY"), "ask(XY)");
        for a in ["ask(Is it the red cup?)", "nav(sofa)", "pick(red bowl)"] {
            assert_eq!(ActionText::Call.surface(a), a);
        }
        assert_eq!(w.prefix_surface("ask("), "ask");
    }

    #[test]
    fn the_surface_memo_builds_the_same_trie_and_tokenizes_each_surface_once() {
        let tok = Tokenizer::load_default(None).expect("run `make setup`");
        let list = |xs: &[&str]| xs.iter().map(|x| x.to_string()).collect::<Vec<_>>();
        let first = list(&["nav(sofa)", "pick(red cup)", "ask(What color is the cup?)"]);
        let second = list(&["nav(sofa)", "nav(desk)", "pick(red cup)"]);
        let mut memo = SurfaceTokens::default();
        for actions in [&first, &second] {
            let direct =
                ActionTrie::build(&tok, actions, ActionText::Words, 7, Some("ask("), 4).unwrap();
            let mut calls = 0;
            let mut encode = |t: &str| {
                calls += 1;
                memo.encode(&tok, t)
            };
            let memoised =
                ActionTrie::build_with(&mut encode, actions, ActionText::Words, 7, Some("ask("), 4)
                    .unwrap();
            assert_eq!(format!("{direct:?}"), format!("{memoised:?}"));
            assert_eq!(calls, actions.len() + 1);
        }
        // Five distinct surfaces (four actions and the free prefix), each tokenized once.
        assert_eq!(memo.0.len(), 5);
    }

    #[test]
    fn two_actions_written_alike_are_refused() {
        let tok = Tokenizer::load_default(None).expect("run `make setup`");
        let actions = ["nav(sofa)".to_owned(), "nav sofa".to_owned()];
        let err = ActionTrie::build(&tok, &actions, ActionText::Words, 99, None, 0).unwrap_err();
        assert!(matches!(err, TrieBuildError::SameText { .. }), "{err}");
        assert!(ActionTrie::build(&tok, &actions, ActionText::Call, 99, None, 0).is_ok());
    }
}
