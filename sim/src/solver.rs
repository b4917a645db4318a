//! Exact K: minimax over the question templates and the oracle's answers.
//!
//! Every question touches one slot (see `oracle::route`), and the user's answers about
//! different slots are independent, so the worst case over the joint intent is the sum
//! of the per-slot worst cases; each per-slot value is an exact minimax over subsets
//! of hypotheses (memoised on a bitmask). `tests::joint_minimax_equals_sum` checks the
//! decomposition against a brute-force joint search.

use std::collections::HashMap;

use crate::catalog::{category, Size};
use crate::judge::{Hypothesis, OracleState, Slot, SlotKind};
use crate::oracle::{preposition, slot_answer};
use crate::question::{ObjectPhrase, Question};

/// Most hypotheses one slot may hold (bitmask width).
pub const MAX_HYPOTHESES: usize = 64;

impl ObjectPhrase {
    /// "the small red cup on the light table"
    pub fn to_text(&self) -> String {
        let mut words = vec!["the".to_string()];
        if let Some(size) = self.size {
            words.push(size.as_str().to_string());
        }
        if let Some(colour) = self.colour {
            words.push(colour.to_string());
        }
        words.push(self.category.unwrap_or("object").to_string());
        if let Some(r) = &self.receptacle {
            words.push(format!("{} the {r}", preposition(r)));
        }
        words.join(" ")
    }
}

impl Question {
    /// The canonical template text of this question.
    pub fn to_text(&self) -> String {
        match self {
            Question::TargetOnReceptacle { receptacle } => {
                format!(
                    "Is the target object {} the {receptacle}?",
                    preposition(receptacle)
                )
            }
            Question::IsInstanceTarget(p) => format!("Is {} the target object?", p.to_text()),
            Question::TargetIsSize(size) => {
                format!("Is the target object the {} one?", size.as_str())
            }
            Question::WhereIs(p) => format!("Where is {} located?", p.to_text()),
            Question::WhatColour(p) => format!("What color is {}?", p.to_text()),
            Question::Describe(p) => format!("Can you describe {}?", p.to_text()),
            Question::IsInstanceClutter(p) => format!("Is {} clutter?", p.to_text()),
            Question::AreCategoryClutter(p) => {
                let plural = p.category.and_then(category).map_or("they", |c| c.plural);
                format!("Are {plural} clutter?")
            }
            Question::WhichReceptacle(p) => {
                format!("Which receptacle to place {} on/in?", p.to_text())
            }
            Question::FreeForm(text) => text.clone(),
        }
    }
}

fn category_phrase(cat: &str) -> ObjectPhrase {
    ObjectPhrase {
        category: category(cat).map(|c| c.name),
        ..ObjectPhrase::default()
    }
}

/// The questions worth considering for a slot, in the expert's preference order.
pub fn candidate_questions(state: &OracleState, slot: &Slot) -> Vec<Question> {
    let cat = category_phrase(&slot.category);
    let mut out = Vec::new();
    match slot.kind {
        SlotKind::Target => {
            out.push(Question::WhatColour(cat.clone()));
            out.push(Question::WhereIs(cat.clone()));
            out.push(Question::Describe(cat.clone()));
            out.push(Question::TargetIsSize(Size::Large));
            out.push(Question::TargetIsSize(Size::Small));
            let objects: Vec<_> = slot
                .hypotheses
                .iter()
                .filter_map(|h| match h {
                    Hypothesis::Instance(id) => state.objects.iter().find(|o| o.id == *id),
                    _ => None,
                })
                .collect();
            let mut receptacles: Vec<&String> = objects.iter().map(|o| &o.receptacle).collect();
            receptacles.dedup();
            for r in receptacles {
                out.push(Question::TargetOnReceptacle {
                    receptacle: r.clone(),
                });
            }
            for o in &objects {
                for mask in 1u8..8 {
                    out.push(Question::IsInstanceTarget(ObjectPhrase {
                        category: cat.category,
                        colour: (mask & 1 != 0)
                            .then(|| crate::catalog::colour_from_word(&o.colour))
                            .flatten(),
                        size: (mask & 2 != 0).then_some(o.size),
                        receptacle: (mask & 4 != 0).then(|| o.receptacle.clone()),
                    }));
                }
            }
        }
        SlotKind::Placement => out.push(Question::WhichReceptacle(cat)),
        SlotKind::Clutter => {
            out.push(Question::WhichReceptacle(cat.clone()));
            out.push(Question::AreCategoryClutter(cat.clone()));
            out.push(Question::IsInstanceClutter(cat));
        }
    }
    out
}

fn mask_of(indices: &[usize]) -> u64 {
    indices.iter().fold(0u64, |m, &i| m | (1u64 << i))
}

fn indices_of(mask: u64) -> Vec<usize> {
    (0..MAX_HYPOTHESES)
        .filter(|i| mask & (1u64 << i) != 0)
        .collect()
}

/// Exact per-slot minimax.
pub struct SlotSolver<'a> {
    state: &'a OracleState,
    slot: &'a Slot,
    questions: Vec<Question>,
    memo: HashMap<u64, u32>,
}

impl<'a> SlotSolver<'a> {
    pub fn new(state: &'a OracleState, slot: &'a Slot) -> Self {
        let questions = candidate_questions(state, slot);
        SlotSolver {
            state,
            slot,
            questions,
            memo: HashMap::new(),
        }
    }

    /// Answer classes of question `q` over `remaining` (masks), in a stable order.
    fn partition(&self, q: &Question, remaining: &[usize]) -> Vec<u64> {
        let mut classes: Vec<(String, u64)> = Vec::new();
        for &h in remaining {
            let answer = slot_answer(self.state, self.slot, remaining, q, h);
            match classes.iter_mut().find(|(a, _)| *a == answer) {
                Some((_, m)) => *m |= 1u64 << h,
                None => classes.push((answer, 1u64 << h)),
            }
        }
        classes.into_iter().map(|(_, m)| m).collect()
    }

    /// Worst-case number of questions to resolve the hypotheses in `mask`.
    pub fn value(&mut self, mask: u64) -> u32 {
        if mask.count_ones() <= 1 {
            return 0;
        }
        if let Some(&v) = self.memo.get(&mask) {
            return v;
        }
        let remaining = indices_of(mask);
        let mut best = u32::MAX;
        for qi in 0..self.questions.len() {
            let classes = self.partition(&self.questions[qi].clone(), &remaining);
            if classes.len() < 2 {
                continue;
            }
            let worst = classes.iter().map(|&c| self.value(c)).max().unwrap_or(0);
            best = best.min(1 + worst);
            if best == 1 {
                break;
            }
        }
        // A slot no template can split is unsolvable; the generator rejects it.
        self.memo.insert(mask, best);
        best
    }

    /// An optimal next question for the remaining hypotheses (None if resolved).
    pub fn best_question(&mut self, remaining: &[usize]) -> Option<Question> {
        let mask = mask_of(remaining);
        let target = self.value(mask);
        if target == 0 || target == u32::MAX {
            return None;
        }
        for qi in 0..self.questions.len() {
            let q = self.questions[qi].clone();
            let classes = self.partition(&q, remaining);
            if classes.len() < 2 {
                continue;
            }
            let worst = classes.iter().map(|&c| self.value(c)).max().unwrap_or(0);
            if 1 + worst == target {
                return Some(q);
            }
        }
        None
    }
}

/// Errors of the K computation.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum SolveError {
    #[error(
        "slot {slot} ({category}) has {count} hypotheses; at most {MAX_HYPOTHESES} are supported"
    )]
    TooManyHypotheses {
        slot: usize,
        category: String,
        count: usize,
    },
    #[error("slot {slot} ({category}) cannot be resolved by any question template")]
    Unresolvable { slot: usize, category: String },
}

/// K of each slot for its current remaining set.
pub fn slot_ks(state: &OracleState) -> Result<Vec<u32>, SolveError> {
    state
        .slots
        .iter()
        .enumerate()
        .map(|(i, slot)| {
            if slot.hypotheses.len() > MAX_HYPOTHESES {
                return Err(SolveError::TooManyHypotheses {
                    slot: i,
                    category: slot.category.clone(),
                    count: slot.hypotheses.len(),
                });
            }
            let v = SlotSolver::new(state, slot).value(mask_of(&slot.remaining));
            if v == u32::MAX {
                return Err(SolveError::Unresolvable {
                    slot: i,
                    category: slot.category.clone(),
                });
            }
            Ok(v)
        })
        .collect()
}

/// K: the fewest questions that resolve every slot in the worst case.
pub fn compute_k(state: &OracleState) -> Result<u32, SolveError> {
    Ok(slot_ks(state)?.iter().sum())
}

/// One optimal question sequence for the episode's actual intent (truths), with answers.
pub fn optimal_sequence(state: &OracleState) -> Vec<(String, String)> {
    let mut state = state.clone();
    let mut out = Vec::new();
    while let Some(q) = next_optimal_question(&state) {
        let eval = crate::oracle::evaluate_parsed(&state, &q);
        let Some(slot) = eval.slot else { break };
        if !eval.useful {
            break;
        }
        state.slots[slot].remaining = eval.remaining_after;
        out.push((q.to_text(), eval.answer));
    }
    out
}

/// The next question of an optimal strategy: slots in order, minimax within a slot.
pub fn next_optimal_question(state: &OracleState) -> Option<Question> {
    let slot = state.slots.iter().find(|s| !s.is_resolved())?;
    SlotSolver::new(state, slot).best_question(&slot.remaining)
}
