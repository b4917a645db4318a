//! The run configuration: TOML files plus `--set a.b=c` overrides, resolved into one
//! typed struct whose sections belong to the role crates.

use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;

/// `configs/default.toml`, embedded so `askact train` works with no file at all.
pub const DEFAULT_TOML: &str = include_str!("../configs/default.toml");

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{origin} is not valid TOML: {message}")]
    Syntax { origin: String, message: String },
    #[error("bad --set {arg:?}: expected KEY.PATH=VALUE")]
    SetSyntax { arg: String },
    #[error("bad --set {arg:?}: `{prefix}` is a {found}, not a section")]
    SetThroughValue {
        arg: String,
        prefix: String,
        found: &'static str,
    },
    #[error("invalid config ({origin}): {message}")]
    Schema { origin: String, message: String },
    #[error("{origin}: `base` must be a file name relative to it")]
    BaseType { origin: String },
    #[error("{origin}: more than {MAX_BASE_DEPTH} nested `base` files (a cycle?)")]
    BaseDepth { origin: String },
}

/// How deep `base = "…"` files may nest.
const MAX_BASE_DEPTH: usize = 8;

/// Reads a TOML file (or the embedded default when `path` is None) as a raw table.
/// A file may start from another: `base = "default.toml"` (relative to the file) loads
/// that one first, and this file's keys override its keys, section by section.
pub fn load_table(path: Option<&Path>) -> Result<(toml::Table, String), ConfigError> {
    match path {
        Some(p) => Ok((load_file(p, 0)?, p.display().to_string())),
        None => {
            let origin = "embedded configs/default.toml".to_owned();
            Ok((parse_table(DEFAULT_TOML, &origin)?, origin))
        }
    }
}

fn parse_table(text: &str, origin: &str) -> Result<toml::Table, ConfigError> {
    text.parse::<toml::Table>()
        .map_err(|e| ConfigError::Syntax {
            origin: origin.to_owned(),
            message: e.to_string(),
        })
}

fn load_file(path: &Path, depth: usize) -> Result<toml::Table, ConfigError> {
    let origin = path.display().to_string();
    if depth > MAX_BASE_DEPTH {
        return Err(ConfigError::BaseDepth { origin });
    }
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    let mut table = parse_table(&text, &origin)?;
    let Some(base) = table.remove("base") else {
        return Ok(table);
    };
    let toml::Value::String(name) = base else {
        return Err(ConfigError::BaseType { origin });
    };
    let dir = path.parent().unwrap_or_else(|| Path::new("."));
    let mut merged = load_file(&dir.join(name), depth + 1)?;
    merge(&mut merged, table);
    Ok(merged)
}

/// Puts `over` on top of `under`: tables merge key by key, anything else replaces.
fn merge(under: &mut toml::Table, over: toml::Table) {
    for (key, value) in over {
        match (under.get_mut(&key), value) {
            (Some(toml::Value::Table(u)), toml::Value::Table(o)) => merge(u, o),
            (_, value) => {
                under.insert(key, value);
            }
        }
    }
}

/// Applies one `a.b.c=value` override. The value is read as a TOML literal
/// (`3`, `true`, `"x"`, `[1, 2]`) and falls back to a bare string (`--set run.dir=runs/x`).
pub fn apply_set(table: &mut toml::Table, arg: &str) -> Result<(), ConfigError> {
    let (key, raw) = arg.split_once('=').ok_or_else(|| ConfigError::SetSyntax {
        arg: arg.to_owned(),
    })?;
    let parts: Vec<&str> = key.trim().split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err(ConfigError::SetSyntax {
            arg: arg.to_owned(),
        });
    }
    let value = parse_value(raw.trim());
    let (last, parents) = parts.split_last().ok_or_else(|| ConfigError::SetSyntax {
        arg: arg.to_owned(),
    })?;
    let mut cursor = table;
    for (depth, part) in parents.iter().enumerate() {
        let entry = cursor
            .entry(part.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        cursor = match entry {
            toml::Value::Table(t) => t,
            other => {
                return Err(ConfigError::SetThroughValue {
                    arg: arg.to_owned(),
                    prefix: parts[..=depth].join("."),
                    found: other.type_str(),
                })
            }
        };
    }
    cursor.insert(last.to_string(), value);
    Ok(())
}

fn parse_value(raw: &str) -> toml::Value {
    // Parse as the right-hand side of a one-key document, so TOML decides the type.
    format!("v = {raw}")
        .parse::<toml::Table>()
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(raw.to_owned()))
}

/// Deserialises a resolved table into the typed config. Unknown keys are rejected by
/// `deny_unknown_fields`, and serde's message names the key and lists the valid ones.
pub fn resolve<T: DeserializeOwned>(table: toml::Table, origin: &str) -> Result<T, ConfigError> {
    T::deserialize(toml::Value::Table(table)).map_err(|e| ConfigError::Schema {
        origin: origin.to_owned(),
        message: e.to_string().trim().to_owned(),
    })
}

/// Loads, overrides and resolves in one go.
pub fn load<T: DeserializeOwned>(path: Option<&Path>, sets: &[String]) -> Result<T, ConfigError> {
    let (mut table, origin) = load_table(path)?;
    for s in sets {
        apply_set(&mut table, s)?;
    }
    resolve(table, &origin)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, serde::Deserialize, PartialEq)]
    #[serde(deny_unknown_fields)]
    struct Demo {
        run: DemoRun,
    }

    #[derive(Debug, serde::Deserialize, PartialEq)]
    #[serde(deny_unknown_fields)]
    struct DemoRun {
        dir: String,
        steps: u64,
        #[serde(default)]
        fast: bool,
    }

    fn table(text: &str) -> toml::Table {
        text.parse().unwrap()
    }

    #[test]
    fn set_overrides_with_typed_and_bare_values() {
        let mut t = table("[run]\ndir = \"a\"\nsteps = 1\n");
        apply_set(&mut t, "run.steps=42").unwrap();
        apply_set(&mut t, "run.dir=runs/x").unwrap();
        apply_set(&mut t, "run.fast=true").unwrap();
        let demo: Demo = resolve(t, "test").unwrap();
        assert_eq!(
            demo.run,
            DemoRun {
                dir: "runs/x".into(),
                steps: 42,
                fast: true
            }
        );
    }

    #[test]
    fn unknown_key_names_itself_and_lists_valid_ones() {
        let mut t = table("[run]\ndir = \"a\"\nsteps = 1\n");
        apply_set(&mut t, "run.stepz=3").unwrap();
        let err = resolve::<Demo>(t, "test").unwrap_err().to_string();
        assert!(err.contains("stepz"), "{err}");
        assert!(err.contains("steps") && err.contains("dir"), "{err}");
    }

    #[test]
    fn wrong_type_is_refused_with_the_key() {
        let mut t = table("[run]\ndir = \"a\"\nsteps = 1\n");
        apply_set(&mut t, "run.steps=many").unwrap();
        let err = resolve::<Demo>(t, "test").unwrap_err().to_string();
        assert!(err.contains("steps"), "{err}");
    }

    #[test]
    fn malformed_set_and_set_through_a_value_are_errors() {
        let mut t = table("[run]\ndir = \"a\"\nsteps = 1\n");
        assert!(matches!(
            apply_set(&mut t, "run.steps"),
            Err(ConfigError::SetSyntax { .. })
        ));
        assert!(matches!(
            apply_set(&mut t, "run..x=1"),
            Err(ConfigError::SetSyntax { .. })
        ));
        assert!(matches!(
            apply_set(&mut t, "run.dir.x=1"),
            Err(ConfigError::SetThroughValue { .. })
        ));
    }

    #[test]
    fn a_base_file_is_loaded_first_and_overridden_by_section() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join("a.toml"),
            "[run]\ndir = \"runs/a\"\nsteps = 5\nfast = true\n",
        )
        .unwrap();
        let b = dir.path().join("b.toml");
        std::fs::write(&b, "base = \"a.toml\"\n[run]\nsteps = 7\n").unwrap();
        let demo: Demo = load(Some(&b), &["run.dir=runs/b".into()]).unwrap();
        assert_eq!(
            demo.run,
            DemoRun {
                dir: "runs/b".into(),
                steps: 7,
                fast: true
            }
        );
        std::fs::write(&b, "base = \"b.toml\"\n").unwrap();
        assert!(matches!(
            load_table(Some(&b)),
            Err(ConfigError::BaseDepth { .. })
        ));
        std::fs::write(&b, "base = 3\n").unwrap();
        assert!(matches!(
            load_table(Some(&b)),
            Err(ConfigError::BaseType { .. })
        ));
    }

    #[test]
    fn embedded_default_parses() {
        load_table(None).unwrap();
    }

    /// Fuzzing the loader: damaged config files and any `--set` resolve into the run's
    /// config or fail with a typed error, and no value round-trips into another.
    mod fuzz {
        use proptest::prelude::*;

        use super::*;
        use crate::run_config::RunConfig;

        const SEEDS: [&str; 3] = [
            DEFAULT_TOML,
            include_str!("../configs/l2.toml"),
            include_str!("../configs/small.toml"),
        ];

        /// Edits a config file as a hand or a bad merge might: a line dropped, doubled
        /// or moved, a value replaced, a few bytes typed in.
        #[derive(Debug, Clone)]
        enum LineEdit {
            Drop(usize),
            Double(usize),
            Move(usize, usize),
            Value(usize, String),
            Type(usize, String),
        }

        fn line_edits() -> impl Strategy<Value = Vec<LineEdit>> {
            let edit = prop_oneof![
                any::<usize>().prop_map(LineEdit::Drop),
                any::<usize>().prop_map(LineEdit::Double),
                (any::<usize>(), any::<usize>()).prop_map(|(a, b)| LineEdit::Move(a, b)),
                (any::<usize>(), literal()).prop_map(|(i, v)| LineEdit::Value(i, v)),
                (any::<usize>(), "[\\[\\]=\"'.#a-z0-9 \\\\]{1,6}")
                    .prop_map(|(i, t)| LineEdit::Type(i, t)),
            ];
            proptest::collection::vec(edit, 1..5)
        }

        /// A value as it might follow `=`: any TOML type, out of range or unparsable.
        fn literal() -> impl Strategy<Value = String> {
            prop_oneof![
                any::<i64>().prop_map(|v| v.to_string()),
                any::<f64>().prop_map(|v| format!("{v:?}")),
                Just("nan".to_string()),
                Just("-inf".to_string()),
                Just("18446744073709551616".to_string()),
                any::<bool>().prop_map(|v| v.to_string()),
                "[a-z_/.]{0,12}",
                "\"[a-z_ ]{0,12}\"",
                Just("[]".to_string()),
                Just("[1, \"a\"]".to_string()),
                Just("{}".to_string()),
                Just("{ a = 1 }".to_string()),
                Just(String::new()),
            ]
        }

        fn edit_lines(text: &str, edits: &[LineEdit]) -> String {
            let mut lines: Vec<String> = text.lines().map(String::from).collect();
            for edit in edits {
                if lines.is_empty() {
                    break;
                }
                let n = lines.len();
                match edit {
                    LineEdit::Drop(i) => {
                        lines.remove(i % n);
                    }
                    LineEdit::Double(i) => lines.insert(i % n, lines[i % n].clone()),
                    LineEdit::Move(a, b) => {
                        let line = lines.remove(a % n);
                        lines.insert(b % n, line);
                    }
                    LineEdit::Value(i, v) => {
                        if let Some((key, _)) = lines[i % n].split_once('=') {
                            lines[i % n] = format!("{key}= {v}");
                        }
                    }
                    LineEdit::Type(i, t) => {
                        let line = &mut lines[i % n];
                        let at = line
                            .char_indices()
                            .map(|(j, _)| j)
                            .nth(i % 7)
                            .unwrap_or(line.len());
                        line.insert_str(at, t);
                    }
                }
            }
            lines.join("\n")
        }

        /// The leaf keys of a table, as `a.b.c` paths.
        fn leaf_keys(table: &toml::Table, prefix: &str, out: &mut Vec<(String, toml::Value)>) {
            for (k, v) in table {
                let path = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                match v {
                    toml::Value::Table(t) => leaf_keys(t, &path, out),
                    other => out.push((path, other.clone())),
                }
            }
        }

        fn default_leaves() -> Vec<(String, toml::Value)> {
            let mut out = Vec::new();
            leaf_keys(
                &parse_table(DEFAULT_TOML, "default").expect("the default parses"),
                "",
                &mut out,
            );
            out
        }

        fn resolved_text(table: toml::Table) -> Result<String, ConfigError> {
            let cfg: RunConfig = resolve(table, "fuzz")?;
            Ok(toml::to_string(&cfg).expect("a resolved config serialises"))
        }

        proptest! {
            #![proptest_config(ProptestConfig::with_cases(256))]

            /// A damaged file resolves or fails with a syntax or schema error; one that
            /// resolves writes a config.toml that resolves to itself.
            #[test]
            fn damaged_config_files_resolve_or_fail_with_a_typed_error(
                seed in proptest::sample::select(SEEDS.to_vec()),
                edits in line_edits(),
            ) {
                let text = edit_lines(seed, &edits);
                let table = match parse_table(&text, "fuzz") {
                    Ok(mut t) => {
                        t.remove("base");
                        t
                    }
                    Err(e) => {
                        prop_assert!(matches!(e, ConfigError::Syntax { .. }), "{e}");
                        return Ok(());
                    }
                };
                match resolved_text(table) {
                    Ok(written) => {
                        let again = resolved_text(parse_table(&written, "written")
                            .expect("a written config parses"));
                        prop_assert_eq!(again.ok(), Some(written));
                    }
                    Err(e) => prop_assert!(matches!(e, ConfigError::Schema { .. }), "{e}"),
                }
            }

            /// `--set` on any key of the default config, with any value, resolves or is
            /// refused with a typed error; a key set to its own value changes nothing.
            #[test]
            fn any_set_resolves_or_is_refused_and_a_key_set_to_itself_changes_nothing(
                pick in any::<proptest::sample::Index>(),
                value in literal(),
                junk_key in "[a-z_.]{0,12}",
            ) {
                let leaves = default_leaves();
                let (key, own) = pick.get(&leaves);
                let default = parse_table(DEFAULT_TOML, "default").expect("the default parses");
                let base = resolved_text(default.clone()).expect("the default resolves");

                let mut same = default.clone();
                apply_set(&mut same, &format!("{key}={own}")).expect("a key's own value");
                prop_assert_eq!(resolved_text(same).ok(), Some(base));

                for arg in [format!("{key}={value}"), format!("{key}.{junk_key}={value}"),
                            format!("{junk_key}={value}"), junk_key.clone()] {
                    let mut table = default.clone();
                    match apply_set(&mut table, &arg) {
                        Ok(()) => {
                            if let Err(e) = resolved_text(table) {
                                prop_assert!(matches!(e, ConfigError::Schema { .. }), "{e}");
                            }
                        }
                        Err(e) => prop_assert!(matches!(e, ConfigError::SetSyntax { .. }
                            | ConfigError::SetThroughValue { .. }), "{e}"),
                    }
                }
            }
        }
    }
}
