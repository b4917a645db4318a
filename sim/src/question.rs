//! Parsing the nine question templates (and a few everyday variants) from free text.

use crate::catalog::{category_from_word, colour_from_word, Size};

/// A user-facing object description: "the small red cup on the light table".
#[derive(Clone, Debug, PartialEq, Eq, Default)]
pub struct ObjectPhrase {
    pub category: Option<&'static str>,
    pub colour: Option<&'static str>,
    pub size: Option<Size>,
    pub receptacle: Option<String>,
}

/// A parsed question; each variant is one of the paper's nine templates.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Question {
    /// 1. Is target object on the <receptacle>?
    TargetOnReceptacle { receptacle: String },
    /// 2. Is <object_instance> the target object?
    IsInstanceTarget(ObjectPhrase),
    /// 3. Is target object the <object_size> one?
    TargetIsSize(Size),
    /// 4. Where is the <object_category> located?
    WhereIs(ObjectPhrase),
    /// 5. What color is <object_category>?
    WhatColour(ObjectPhrase),
    /// 6. Can you describe the <object_category>?
    Describe(ObjectPhrase),
    /// 7. Is <object_instance> clutter?
    IsInstanceClutter(ObjectPhrase),
    /// 8. Are <object_category> clutter?
    AreCategoryClutter(ObjectPhrase),
    /// 9. Which receptacle to place the <object_instance> on/in?
    WhichReceptacle(ObjectPhrase),
    /// Anything else: accepted, answered as not understood.
    FreeForm(String),
}

/// Lower-case, single-spaced, without surrounding quotes or end punctuation.
pub fn normalize(text: &str) -> String {
    let lowered = text.to_lowercase();
    let trimmed = lowered
        .trim()
        .trim_matches(|c| c == '"' || c == '\'')
        .trim();
    let trimmed = trimmed.trim_end_matches(['?', '.', '!', ' ']);
    trimmed.split_whitespace().collect::<Vec<_>>().join(" ")
}

fn strip_article(s: &str) -> &str {
    for article in ["the ", "a ", "an "] {
        if let Some(rest) = s.strip_prefix(article) {
            return rest;
        }
    }
    s
}

fn match_receptacle(text: &str, receptacles: &[String]) -> Option<String> {
    let text = strip_article(text.trim());
    receptacles.iter().find(|r| r.as_str() == text).cloned()
}

/// Parses an object description; the location suffix must name a known receptacle.
pub fn parse_phrase(text: &str, receptacles: &[String]) -> ObjectPhrase {
    let text = strip_article(text.trim());
    let mut body = text;
    let mut receptacle = None;
    for sep in [
        " on the ",
        " in the ",
        " from the ",
        " at the ",
        " on ",
        " in ",
    ] {
        if let Some(pos) = text.find(sep) {
            if let Some(r) = match_receptacle(&text[pos + sep.len()..], receptacles) {
                receptacle = Some(r);
                body = &text[..pos];
                break;
            }
        }
    }
    let mut phrase = ObjectPhrase {
        receptacle,
        ..ObjectPhrase::default()
    };
    for word in body.split(' ') {
        if let Some(size) = Size::parse(word) {
            phrase.size = Some(size);
        } else if let Some(colour) = colour_from_word(word) {
            phrase.colour = Some(colour);
        } else if let Some(cat) = category_from_word(word) {
            phrase.category = Some(cat.name);
        }
    }
    phrase
}

/// Parses a question against the scene's receptacle names.
pub fn parse_question(text: &str, receptacles: &[String]) -> Question {
    let s = normalize(text);
    let phrase = |t: &str| parse_phrase(t, receptacles);
    for prefix in [
        "is target object ",
        "is the target object ",
        "is the target ",
        "is target ",
        "is it ",
    ] {
        let Some(rest) = s.strip_prefix(prefix) else {
            continue;
        };
        for loc in ["on the ", "in the ", "on ", "in "] {
            if let Some(r) = rest.strip_prefix(loc) {
                return Question::TargetOnReceptacle {
                    receptacle: strip_article(r).to_string(),
                };
            }
        }
        if let Some(r) = rest.strip_prefix("the ") {
            if let Some(word) = r.strip_suffix(" one") {
                if let Some(size) = Size::parse(word) {
                    return Question::TargetIsSize(size);
                }
            }
        }
        if let Some(size) = Size::parse(rest.strip_suffix(" one").unwrap_or(rest)) {
            return Question::TargetIsSize(size);
        }
        if prefix == "is it " {
            return Question::IsInstanceTarget(phrase(rest));
        }
    }
    if let Some(rest) = s.strip_prefix("is ") {
        for suffix in [
            " the target object",
            " the target",
            " the one you want",
            " what you want",
        ] {
            if let Some(p) = rest.strip_suffix(suffix) {
                return Question::IsInstanceTarget(phrase(p));
            }
        }
        if let Some(p) = rest.strip_suffix(" clutter") {
            return Question::IsInstanceClutter(phrase(p));
        }
    }
    for prefix in ["do you want ", "did you mean ", "should i bring "] {
        if let Some(p) = s.strip_prefix(prefix) {
            return Question::IsInstanceTarget(phrase(p));
        }
    }
    if let Some(rest) = s.strip_prefix("are ") {
        if let Some(p) = rest.strip_suffix(" clutter") {
            return Question::AreCategoryClutter(phrase(p));
        }
    }
    for prefix in ["where is ", "where are "] {
        if let Some(rest) = s.strip_prefix(prefix) {
            let p = rest.strip_suffix(" located").unwrap_or(rest);
            return Question::WhereIs(phrase(p));
        }
    }
    for prefix in [
        "what color is ",
        "what colour is ",
        "which color is ",
        "what color are ",
    ] {
        if let Some(p) = s.strip_prefix(prefix) {
            return Question::WhatColour(phrase(p));
        }
    }
    if let Some(p) = s.strip_prefix("can you describe ") {
        return Question::Describe(phrase(p));
    }
    for prefix in [
        "which receptacle to place ",
        "which receptacle should i place ",
        "which receptacle should i put ",
        "where should i place ",
        "where should i put ",
        "where should i move ",
        "where do you want ",
    ] {
        if let Some(rest) = s.strip_prefix(prefix) {
            let mut p = rest;
            for suffix in [" on/in", " on or in", " on", " in", " to", " go"] {
                if let Some(stripped) = p.strip_suffix(suffix) {
                    p = stripped;
                    break;
                }
            }
            return Question::WhichReceptacle(phrase(p));
        }
    }
    Question::FreeForm(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn recs() -> Vec<String> {
        [
            "light table",
            "kitchen counter",
            "left counter drawer",
            "sofa",
        ]
        .map(String::from)
        .to_vec()
    }

    #[test]
    fn parses_all_nine_templates() {
        let r = recs();
        assert_eq!(
            parse_question("Is target object on the light table?", &r),
            Question::TargetOnReceptacle {
                receptacle: "light table".into()
            }
        );
        let q = parse_question("Is the small red cup on the sofa the target object?", &r);
        assert_eq!(
            q,
            Question::IsInstanceTarget(ObjectPhrase {
                category: Some("cup"),
                colour: Some("red"),
                size: Some(Size::Small),
                receptacle: Some("sofa".into())
            })
        );
        assert_eq!(
            parse_question("Is target object the large one?", &r),
            Question::TargetIsSize(Size::Large)
        );
        assert!(
            matches!(parse_question("Where is the cup located?", &r), Question::WhereIs(p) if p.category == Some("cup"))
        );
        assert!(
            matches!(parse_question("What color is the bowl?", &r), Question::WhatColour(p) if p.category == Some("bowl"))
        );
        assert!(
            matches!(parse_question("Can you describe the shoe?", &r), Question::Describe(p) if p.category == Some("shoe"))
        );
        assert!(
            matches!(parse_question("Is the red cup clutter?", &r), Question::IsInstanceClutter(p) if p.colour == Some("red"))
        );
        assert!(
            matches!(parse_question("Are cups clutter?", &r), Question::AreCategoryClutter(p) if p.category == Some("cup"))
        );
        assert!(matches!(
            parse_question("Which receptacle to place the green plate on/in?", &r),
            Question::WhichReceptacle(p) if p.category == Some("plate") && p.colour == Some("green")
        ));
        assert!(matches!(
            parse_question("how are you", &r),
            Question::FreeForm(_)
        ));
    }

    #[test]
    fn location_suffix_needs_a_known_receptacle() {
        let p = parse_phrase("the red cup on the moon", &recs());
        assert_eq!(p.receptacle, None);
        assert_eq!(p.category, Some("cup"));
        let p = parse_phrase("the red cup in the left counter drawer", &recs());
        assert_eq!(p.receptacle.as_deref(), Some("left counter drawer"));
    }
}
