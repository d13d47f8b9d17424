//! `--set KEY=VALUE` overrides: change one value of a scenario file before it
//! is validated (e.g. `safety.enabled=false` or `followers[2].mass=1.2`), so
//! variants of an experiment need no copy of the file.

use toml_edit::{DocumentMut, Item, TableLike, Value};

use crate::ScenarioError;

/// One override `path = value`; `path` is dotted table keys with `[i]`
/// (0-based) for arrays of tables, `value` a TOML value (`false`, `1.5`,
/// `[1, 2, 3]`, `"realtime"`).
#[derive(Debug, Clone, PartialEq)]
pub struct Override {
    pub path: String,
    pub value: String,
}

impl std::str::FromStr for Override {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let (path, value) = s
            .split_once('=')
            .ok_or_else(|| format!("`{s}`: expected KEY=VALUE, e.g. safety.enabled=false"))?;
        let path = path.trim();
        if path.is_empty() {
            return Err(format!("`{s}`: empty key"));
        }
        Ok(Self {
            path: path.to_string(),
            value: value.trim().to_string(),
        })
    }
}

enum Step<'a> {
    Key(&'a str),
    Index(&'a str, usize),
}

fn steps(path: &str) -> Result<Vec<Step<'_>>, String> {
    path.split('.')
        .map(|part| match part.split_once('[') {
            None if !part.is_empty() => Ok(Step::Key(part)),
            Some((k, rest)) if !k.is_empty() && rest.ends_with(']') => rest[..rest.len() - 1]
                .parse::<usize>()
                .map(|i| Step::Index(k, i))
                .map_err(|_| format!("`{part}`: index must be a number")),
            _ => Err(format!("`{part}`: not a key")),
        })
        .collect()
}

/// Apply `overrides` to scenario `text`; the result is parsed as usual.
/// `origin` names the file in errors.
pub fn apply(text: &str, origin: &str, overrides: &[Override]) -> Result<String, ScenarioError> {
    let bad = |o: &Override, message: String| ScenarioError::Syntax {
        file: format!("{origin} (--set {}={})", o.path, o.value),
        line: 1,
        column: 1,
        field: o.path.clone(),
        message,
    };
    let mut doc: DocumentMut =
        text.parse()
            .map_err(|e: toml_edit::TomlError| ScenarioError::Syntax {
                file: origin.to_string(),
                line: 1,
                column: 1,
                field: "toml".into(),
                message: e.message().to_string(),
            })?;
    for o in overrides {
        let value: Value = o.value.parse().map_err(|e: toml_edit::TomlError| {
            bad(o, format!("not a TOML value: {}", e.message()))
        })?;
        let steps = steps(&o.path).map_err(|m| bad(o, m))?;
        let (last, parents) = steps
            .split_last()
            .ok_or_else(|| bad(o, "empty key".into()))?;
        let mut table: &mut dyn TableLike = doc.as_table_mut();
        for step in parents {
            table = match *step {
                Step::Key(k) => table
                    .get_mut(k)
                    .and_then(|item| item.as_table_like_mut())
                    .ok_or_else(|| bad(o, format!("no table `{k}` in the file")))?,
                Step::Index(k, i) => table
                    .get_mut(k)
                    .and_then(|item| item.as_array_of_tables_mut())
                    .and_then(|a| a.get_mut(i))
                    .map(|t| t as &mut dyn TableLike)
                    .ok_or_else(|| bad(o, format!("no entry `{k}[{i}]` in the file")))?,
            };
        }
        match *last {
            Step::Key(k) => {
                table.insert(k, Item::Value(value));
            }
            Step::Index(k, _) => {
                return Err(bad(
                    o,
                    format!("`{k}[..]`: name a key inside the entry, e.g. {k}[0].mass"),
                ))
            }
        }
    }
    Ok(doc.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    const TEXT: &str = "[safety]\nenabled = true # keep\n\n[[followers]]\nmass = 1.0\n\n[[followers]]\nmass = 1.0\n";

    fn set(s: &str) -> Result<String, ScenarioError> {
        apply(TEXT, "t.toml", &[s.parse().expect("override syntax")])
    }

    #[test]
    fn replaces_a_value_in_place() {
        let out = set("safety.enabled=false").expect("applies");
        assert!(out.contains("enabled = false"), "{out}");
        assert_eq!(out.lines().count(), TEXT.lines().count());
    }

    #[test]
    fn addresses_array_entries() {
        let out = set("followers[1].mass=2.5").expect("applies");
        let masses: Vec<&str> = out.lines().filter(|l| l.starts_with("mass")).collect();
        assert_eq!(masses, vec!["mass = 1.0", "mass = 2.5"]);
    }

    #[test]
    fn adds_a_missing_key() {
        let out = set("safety.follower_avoidance=true").expect("applies");
        assert!(out.contains("follower_avoidance = true"), "{out}");
    }

    #[test]
    fn rejects_bad_paths_and_values() {
        for bad in [
            "nosuch.key=1",
            "followers[5].mass=1",
            "safety.enabled=tru e",
            "followers[0]=1",
        ] {
            let err = set(bad).expect_err(bad).to_string();
            assert!(err.contains("--set"), "{bad}: {err}");
        }
        assert!("novalue".parse::<Override>().is_err());
    }
}
