//! `--set KEY=VALUE` overrides: change one value of a scenario file before it
//! is validated (e.g. `safety.enabled=false` or `followers[2].mass=1.2`), so
//! variants of an experiment need no copy of the file.
//!
//! `[N]` counts the entries of an array of tables from 1, as every key path
//! in messages does and as the paper numbers followers: `followers[2]` is
//! follower 2, the second `[[followers]]` table; `[0]` is an error.

use toml_edit::{DocumentMut, Item, TableLike, Value};

use crate::diag::did_you_mean;
use crate::{Excerpt, ScenarioError};

/// One override `path = value`; `path` is dotted table keys with `[N]`
/// (1-based) for arrays of tables, `value` a TOML value (`false`, `1.5`,
/// `[1, 2, 3]`, `"realtime"`).
#[derive(Debug, Clone, PartialEq)]
pub struct Override {
    pub path: String,
    pub value: String,
    /// How the user gave it, when not as `--set KEY=VALUE` (e.g.
    /// `--duration 60`): errors name it so.
    pub given_as: Option<String>,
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
            given_as: None,
        })
    }
}

impl std::fmt::Display for Override {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}={}", self.path, self.value)
    }
}

impl Override {
    /// The override a command-line flag stands for (`--duration 60` is
    /// `scenario.duration = 60.0`): the file's rules check its value, and
    /// its errors name the flag as `given_as`.
    pub fn given_as(given_as: String, path: &str, value: String) -> Self {
        Self {
            path: path.to_string(),
            value,
            given_as: Some(given_as),
        }
    }

    /// How the user gave it: `--set KEY=VALUE`, or the flag.
    fn given(&self) -> String {
        self.given_as
            .clone()
            .unwrap_or_else(|| format!("--set {self}"))
    }

    /// An error about this override; the excerpt is `KEY=VALUE` with the
    /// value (`on_value`) or the key underlined.
    pub(crate) fn error(
        &self,
        field: &str,
        message: String,
        help: Option<String>,
        on_value: bool,
    ) -> ScenarioError {
        let text = self.to_string();
        let span = if on_value {
            self.path.len() + 1..text.len()
        } else {
            0..self.path.len()
        };
        ScenarioError::Override {
            given: self.given(),
            field: field.to_string(),
            message,
            help,
            excerpt: Box::new(Excerpt {
                text,
                line: 1,
                span,
            }),
        }
    }
}

enum Step<'a> {
    Key(&'a str),
    /// `key[N]`, N 1-based.
    Index(&'a str, usize),
}

fn steps(path: &str) -> Result<Vec<Step<'_>>, (String, Option<String>)> {
    path.split('.')
        .map(|part| match part.split_once('[') {
            None if !part.is_empty() => Ok(Step::Key(part)),
            Some((k, rest)) if !k.is_empty() && rest.ends_with(']') => {
                match rest[..rest.len() - 1].parse::<usize>() {
                    Ok(0) => Err((
                        format!("`{k}[0]`: entries are numbered from 1"),
                        Some(format!(
                            "`{k}[1]` is the first `[[{k}]]` table (followers[2] is follower 2)"
                        )),
                    )),
                    Ok(n) => Ok(Step::Index(k, n)),
                    Err(_) => Err((format!("`{part}`: the index must be a number"), None)),
                }
            }
            _ => Err((format!("`{part}`: not a key"), None)),
        })
        .collect()
}

/// What `[[k]]` entry `n` is called in messages.
fn entry_name(k: &str, n: usize) -> String {
    crate::diag::entry_name(k, n).unwrap_or_else(|| format!("entry {n} of `{k}`"))
}

/// Apply `overrides` to scenario `text`; the result is parsed as usual.
/// `origin` names the file in errors.
pub fn apply(text: &str, origin: &str, overrides: &[Override]) -> Result<String, ScenarioError> {
    let mut doc: DocumentMut = text.parse().map_err(|e: toml_edit::TomlError| {
        let span = e.span().unwrap_or(0..0);
        let (line, column) = crate::locate::line_col(text, span.start);
        ScenarioError::Syntax {
            file: origin.to_string(),
            line,
            column,
            field: "toml".into(),
            message: format!("malformed TOML: {}", e.message().trim()),
            help: None,
            excerpt: Excerpt::of(text, span),
        }
    })?;
    for o in overrides {
        apply_one(&mut doc, o)?;
    }
    Ok(doc.to_string())
}

fn apply_one(doc: &mut DocumentMut, o: &Override) -> Result<(), ScenarioError> {
    let on_key = |message: String, help: Option<String>| o.error(&o.path, message, help, false);
    let value: Value = o.value.parse().map_err(|e: toml_edit::TomlError| {
        o.error(
            &o.path,
            format!("not a TOML value: {}", e.message().trim()),
            Some("write the value as in the file: 1.2, true, [1, 2, 3], \"text\"".into()),
            true,
        )
    })?;
    let steps = steps(&o.path).map_err(|(m, h)| on_key(m, h))?;
    let Some((last, parents)) = steps.split_last() else {
        return Err(on_key("empty key".into(), None));
    };
    let mut table: &mut dyn TableLike = doc.as_table_mut();
    for step in parents {
        table = match *step {
            Step::Key(k) => {
                let keys: Vec<String> = table.iter().map(|(k, _)| k.to_string()).collect();
                table
                    .get_mut(k)
                    .and_then(|item| item.as_table_like_mut())
                    .ok_or_else(|| {
                        let help = did_you_mean(k, keys.iter().map(String::as_str));
                        on_key(format!("no table `{k}` in the file"), help)
                    })?
            }
            Step::Index(k, n) => {
                let list = table
                    .get_mut(k)
                    .and_then(|item| item.as_array_of_tables_mut())
                    .ok_or_else(|| on_key(format!("no `[[{k}]]` tables in the file"), None))?;
                let len = list.len();
                list.get_mut(n - 1)
                    .map(|t| t as &mut dyn TableLike)
                    .ok_or_else(|| {
                        on_key(
                            format!(
                                "no {} in the file: it has {len} `[[{k}]]` tables",
                                entry_name(k, n)
                            ),
                            Some(format!("`{k}[N]` counts from 1: {k}[1] to {k}[{len}]")),
                        )
                    })?
            }
        };
    }
    match *last {
        Step::Key(k) => {
            table.insert(k, Item::Value(value));
            Ok(())
        }
        Step::Index(k, _) => Err(on_key(
            format!("`{k}[..]`: name a key inside the entry, e.g. {k}[1].mass"),
            None,
        )),
    }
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
        let out = set("followers[2].mass=2.5").expect("applies");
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
            "followers[3].mass=1",
            "followers[0].mass=1",
            "safety.enabled=tru e",
            "followers[1]=1",
        ] {
            let err = set(bad).expect_err(bad).to_string();
            assert!(err.contains("--set"), "{bad}: {err}");
        }
        assert!("novalue".parse::<Override>().is_err());
    }
}
