//! The object vocabulary of the paper's dataset table: categories, colours, sizes, groups.

use serde::{Deserialize, Serialize};

/// Object size as a user would say it.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[serde(rename_all = "snake_case")]
pub enum Size {
    Small,
    Large,
}

impl Size {
    pub fn as_str(self) -> &'static str {
        match self {
            Size::Small => "small",
            Size::Large => "large",
        }
    }
    /// Uniform scale applied to the category's base extents.
    pub fn scale(self) -> f32 {
        match self {
            Size::Small => 0.75,
            Size::Large => 1.3,
        }
    }
    pub fn parse(word: &str) -> Option<Size> {
        match word {
            "small" | "little" | "smaller" | "tiny" => Some(Size::Small),
            "large" | "big" | "bigger" | "larger" => Some(Size::Large),
            _ => None,
        }
    }
}

/// One object category with the colours it comes in (the paper's table) and its base
/// half extents in metres (x, y, z) at scale 1.
#[derive(Clone, Copy, Debug)]
pub struct Category {
    pub name: &'static str,
    pub plural: &'static str,
    pub colours: &'static [&'static str],
    pub half_extents_m: [f32; 3],
    pub group: Group,
}

/// Semantic groups used by preference tasks ("move all the kitchenware ...").
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Group {
    Kitchenware,
    Clothing,
    Decor,
    Toys,
}

impl Group {
    pub fn phrase(self) -> &'static str {
        match self {
            Group::Kitchenware => "kitchenware",
            Group::Clothing => "clothes",
            Group::Decor => "decorations",
            Group::Toys => "toys and sports gear",
        }
    }
    pub const ALL: [Group; 4] = [
        Group::Kitchenware,
        Group::Clothing,
        Group::Decor,
        Group::Toys,
    ];
}

pub const CATEGORIES: &[Category] = &[
    cat(
        "basket",
        "baskets",
        &["white", "green", "brown"],
        [0.12, 0.09, 0.08],
        Group::Decor,
    ),
    cat(
        "bowl",
        "bowls",
        &["white", "red", "green"],
        [0.07, 0.07, 0.035],
        Group::Kitchenware,
    ),
    cat(
        "cup",
        "cups",
        &["red", "green", "white"],
        [0.04, 0.04, 0.05],
        Group::Kitchenware,
    ),
    cat(
        "casserole",
        "casseroles",
        &["white", "green", "black"],
        [0.11, 0.09, 0.06],
        Group::Kitchenware,
    ),
    cat(
        "cushion",
        "cushions",
        &["green", "yellow", "blue"],
        [0.16, 0.16, 0.06],
        Group::Decor,
    ),
    cat(
        "dumbbell",
        "dumbbells",
        &["yellow", "green", "blue"],
        [0.10, 0.04, 0.04],
        Group::Toys,
    ),
    cat(
        "jug",
        "jugs",
        &["blue", "orange", "white"],
        [0.06, 0.06, 0.10],
        Group::Kitchenware,
    ),
    cat(
        "towel",
        "towels",
        &["blue", "red", "green"],
        [0.14, 0.10, 0.03],
        Group::Clothing,
    ),
    cat(
        "hat",
        "hats",
        &["grey", "yellow"],
        [0.11, 0.11, 0.06],
        Group::Clothing,
    ),
    cat(
        "plate",
        "plates",
        &["white", "green", "pink"],
        [0.10, 0.10, 0.012],
        Group::Kitchenware,
    ),
    cat(
        "shoe",
        "shoes",
        &["black", "blue", "orange"],
        [0.13, 0.05, 0.05],
        Group::Clothing,
    ),
    cat(
        "toy",
        "toys",
        &["grey", "blue", "black"],
        [0.07, 0.06, 0.07],
        Group::Toys,
    ),
    cat(
        "vase",
        "vases",
        &["red", "blue", "pink"],
        [0.05, 0.05, 0.12],
        Group::Decor,
    ),
    cat(
        "teapot",
        "teapots",
        &["black", "white", "yellow"],
        [0.09, 0.07, 0.08],
        Group::Kitchenware,
    ),
];

const fn cat(
    name: &'static str,
    plural: &'static str,
    colours: &'static [&'static str],
    half_extents_m: [f32; 3],
    group: Group,
) -> Category {
    Category {
        name,
        plural,
        colours,
        half_extents_m,
        group,
    }
}

pub fn category(name: &str) -> Option<&'static Category> {
    CATEGORIES.iter().find(|c| c.name == name)
}

/// Singular category name from a singular or plural word.
pub fn category_from_word(word: &str) -> Option<&'static Category> {
    CATEGORIES
        .iter()
        .find(|c| c.name == word || c.plural == word)
}

/// All colour words the table uses.
pub const COLOURS: &[&str] = &[
    "white", "green", "brown", "red", "black", "yellow", "blue", "orange", "grey", "pink",
];

pub fn colour_rgb(colour: &str) -> Option<[u8; 3]> {
    Some(match colour {
        "white" => [235, 235, 230],
        "green" => [60, 160, 70],
        "brown" => [125, 85, 50],
        "red" => [200, 40, 40],
        "black" => [25, 25, 28],
        "yellow" => [235, 205, 40],
        "blue" => [45, 90, 200],
        "orange" => [240, 140, 30],
        "grey" => [130, 130, 135],
        "pink" => [240, 140, 180],
        _ => return None,
    })
}

/// A colour word, accepting "gray" for "grey".
pub fn colour_from_word(word: &str) -> Option<&'static str> {
    let word = if word == "gray" { "grey" } else { word };
    COLOURS.iter().copied().find(|c| *c == word)
}
