//! The exact oracle user: terse answers from privileged state, usefulness judged by
//! whether the answer removes hypotheses the history had not removed yet.
//!
//! Answer semantics (they decide K): a yes/no question gets yes or no; an open question
//! gets only the attribute asked; "describe" gives the first of colour, size, location
//! that still varies among the remaining hypotheses. "Target object" in templates 1 and 3
//! means the first target slot (instruction order) that is still ambiguous.

use crate::catalog::Size;
use crate::judge::{Hypothesis, JudgeContext, OracleObject, OracleState, Slot, SlotKind, Verdict};
use crate::question::{parse_question, ObjectPhrase, Question};

/// The oracle's reading of one question.
#[derive(Clone, Debug, PartialEq)]
pub struct Evaluation {
    pub answer: String,
    pub useful: bool,
    /// The slot the question is about, if any.
    pub slot: Option<usize>,
    /// That slot's remaining hypotheses after the answer.
    pub remaining_after: Vec<usize>,
}

/// Which part of the user's intent a question touches.
#[derive(Clone, Debug, PartialEq)]
pub enum Route {
    Slot(usize),
    /// The question touches no open unknown; the fixed answer.
    NoSlot(String),
}

/// "in" for containers, "on" for surfaces.
pub fn preposition(receptacle: &str) -> &'static str {
    if ["drawer", "fridge", "cabinet", "sink", "basket"]
        .iter()
        .any(|w| receptacle.contains(w))
    {
        "in"
    } else {
        "on"
    }
}

/// The exact, deterministic oracle user.
pub fn oracle_judge(ctx: &JudgeContext) -> Verdict {
    let evaluation = evaluate(&ctx.oracle, &ctx.question);
    Verdict {
        answer: evaluation.answer,
        useful: evaluation.useful,
    }
}

pub fn evaluate(state: &OracleState, question_text: &str) -> Evaluation {
    let question = parse_question(question_text, &state.receptacles);
    evaluate_parsed(state, &question)
}

pub fn evaluate_parsed(state: &OracleState, question: &Question) -> Evaluation {
    match route(state, question) {
        Route::NoSlot(answer) => Evaluation {
            answer,
            useful: false,
            slot: None,
            remaining_after: vec![],
        },
        Route::Slot(i) => {
            let slot = &state.slots[i];
            let answer = slot_answer(state, slot, &slot.remaining, question, slot.truth);
            let remaining_after: Vec<usize> = slot
                .remaining
                .iter()
                .copied()
                .filter(|&h| slot_answer(state, slot, &slot.remaining, question, h) == answer)
                .collect();
            let useful = remaining_after.len() < slot.remaining.len();
            Evaluation {
                answer,
                useful,
                slot: Some(i),
                remaining_after,
            }
        }
    }
}

fn first_open_target(state: &OracleState) -> Option<usize> {
    let targets = || {
        state
            .slots
            .iter()
            .enumerate()
            .filter(|(_, s)| s.kind == SlotKind::Target)
    };
    targets()
        .find(|(_, s)| !s.is_resolved())
        .or_else(|| targets().next())
        .map(|(i, _)| i)
}

fn slot_for(state: &OracleState, category: &str, kinds: &[SlotKind]) -> Option<usize> {
    kinds.iter().find_map(|kind| {
        state
            .slots
            .iter()
            .position(|s| s.kind == *kind && s.category == category)
    })
}

fn find_object<'a>(state: &'a OracleState, phrase: &ObjectPhrase) -> Option<&'a OracleObject> {
    state.objects.iter().find(|o| phrase_matches(phrase, o))
}

pub fn phrase_matches(phrase: &ObjectPhrase, o: &OracleObject) -> bool {
    phrase.category.is_none_or(|c| c == o.category)
        && phrase.colour.is_none_or(|c| c == o.colour)
        && phrase.size.is_none_or(|s| s == o.size)
        && phrase
            .receptacle
            .as_ref()
            .is_none_or(|r| *r == o.receptacle)
}

pub fn route(state: &OracleState, question: &Question) -> Route {
    use Question as Q;
    let no_single = || Route::NoSlot("I'm not after one particular object.".to_string());
    match question {
        Q::TargetOnReceptacle { .. } | Q::TargetIsSize(_) => {
            first_open_target(state).map_or_else(no_single, Route::Slot)
        }
        Q::IsInstanceTarget(p) | Q::WhereIs(p) | Q::WhatColour(p) | Q::Describe(p) => {
            let Some(category) = p.category else {
                return Route::NoSlot("Which object do you mean?".to_string());
            };
            if let Some(i) = slot_for(state, category, &[SlotKind::Target]) {
                return Route::Slot(i);
            }
            let object = find_object(state, p);
            Route::NoSlot(match (question, object) {
                (Q::IsInstanceTarget(_), _) => "No.".to_string(),
                (_, None) => format!("I don't know of any {category} here."),
                (Q::WhereIs(_), Some(o)) => {
                    format!("It's {} the {}.", preposition(&o.receptacle), o.receptacle)
                }
                (Q::WhatColour(_), Some(o)) => format!("It's {}.", o.colour),
                (_, Some(o)) => format!("It's a {} {} {}.", o.size.as_str(), o.colour, o.category),
            })
        }
        Q::IsInstanceClutter(p) | Q::AreCategoryClutter(p) => {
            let Some(category) = p.category else {
                return Route::NoSlot("Which object do you mean?".to_string());
            };
            slot_for(state, category, &[SlotKind::Clutter])
                .map_or_else(|| Route::NoSlot("No.".to_string()), Route::Slot)
        }
        Q::WhichReceptacle(p) => {
            let Some(category) = p.category else {
                return Route::NoSlot("Which object do you mean?".to_string());
            };
            if let Some(i) = slot_for(state, category, &[SlotKind::Clutter, SlotKind::Placement]) {
                return Route::Slot(i);
            }
            match state.known_destinations.iter().find(|(c, _)| c == category) {
                Some((_, dest)) => {
                    Route::NoSlot(format!("Put it {} the {dest}.", preposition(dest)))
                }
                None => Route::NoSlot("It can stay where it is.".to_string()),
            }
        }
        Q::FreeForm(_) => Route::NoSlot("Sorry, I can't answer that.".to_string()),
    }
}

fn yes_no(b: bool) -> String {
    if b { "Yes." } else { "No." }.to_string()
}

/// The attribute "describe" reports: the first that still varies among `remaining`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Attribute {
    Colour,
    Size,
    Location,
}

fn object_of<'a>(state: &'a OracleState, slot: &Slot, h: usize) -> Option<&'a OracleObject> {
    match &slot.hypotheses[h] {
        Hypothesis::Instance(id) => state.objects.iter().find(|o| o.id == *id),
        _ => None,
    }
}

fn salient_attribute(state: &OracleState, slot: &Slot, remaining: &[usize]) -> Option<Attribute> {
    let objects: Vec<&OracleObject> = remaining
        .iter()
        .filter_map(|&h| object_of(state, slot, h))
        .collect();
    let first = objects.first()?;
    if objects.iter().any(|o| o.colour != first.colour) {
        Some(Attribute::Colour)
    } else if objects.iter().any(|o| o.size != first.size) {
        Some(Attribute::Size)
    } else if objects.iter().any(|o| o.receptacle != first.receptacle) {
        Some(Attribute::Location)
    } else {
        None
    }
}

/// The answer the user gives to `question` about `slot` if its truth were hypothesis `h`.
pub fn slot_answer(
    state: &OracleState,
    slot: &Slot,
    remaining: &[usize],
    question: &Question,
    h: usize,
) -> String {
    use Question as Q;
    match &slot.hypotheses[h] {
        Hypothesis::Instance(_) => {
            let Some(o) = object_of(state, slot, h) else {
                return "I don't know.".to_string();
            };
            match question {
                Q::TargetOnReceptacle { receptacle } => yes_no(o.receptacle == *receptacle),
                Q::IsInstanceTarget(p) => yes_no(phrase_matches(p, o)),
                Q::TargetIsSize(size) => yes_no(o.size == *size),
                Q::WhereIs(_) => {
                    format!("It's {} the {}.", preposition(&o.receptacle), o.receptacle)
                }
                Q::WhatColour(_) => format!("It's {}.", o.colour),
                Q::Describe(_) => match salient_attribute(state, slot, remaining) {
                    Some(Attribute::Colour) => format!("The {} one.", o.colour),
                    Some(Attribute::Size) => format!("The {} one.", o.size.as_str()),
                    Some(Attribute::Location) => {
                        format!(
                            "The one {} the {}.",
                            preposition(&o.receptacle),
                            o.receptacle
                        )
                    }
                    None => format!("It's the {} {}.", o.colour, o.category),
                },
                _ => "I don't know.".to_string(),
            }
        }
        Hypothesis::Receptacle(r) => match question {
            Q::WhichReceptacle(_) => format!("Put it {} the {r}.", preposition(r)),
            _ => "I don't know.".to_string(),
        },
        Hypothesis::Keep | Hypothesis::ClutterTo(_) => {
            let destination = match &slot.hypotheses[h] {
                Hypothesis::ClutterTo(r) => Some(r.as_str()),
                _ => None,
            };
            match question {
                Q::IsInstanceClutter(_) | Q::AreCategoryClutter(_) => yes_no(destination.is_some()),
                Q::WhichReceptacle(_) => match destination {
                    Some(r) => format!("Put it {} the {r}.", preposition(r)),
                    None => "Leave it where it is, it isn't clutter.".to_string(),
                },
                _ => "I don't know.".to_string(),
            }
        }
    }
}

impl Size {
    pub fn other(self) -> Size {
        match self {
            Size::Small => Size::Large,
            Size::Large => Size::Small,
        }
    }
}
