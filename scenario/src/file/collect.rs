//! Passes 2 and 3 reporting every error of the file at once: `serde` stops
//! at the first unknown key or bad value, so after each one the offending
//! key is removed from the span-keeping `toml` tree (the other spans stay
//! valid) and the file is deserialised again.

use toml::de::{DeTable, DeValue, Deserializer};
use toml::Spanned;
use toml_edit::{Item, Value};

use super::ctx::{Ctx, Kind};
use super::schema::FileScenario;
use crate::diag::help_for_serde;
use crate::locate::{join_path, path_at, Seg};
use crate::ScenarioError;

/// At most this many schema errors are reported (each costs a parse).
const MAX_ERRORS: usize = 50;

/// What pass 2 found: the file's structs (of the file less the keys that
/// had errors, if there were errors), the errors, and those keys.
pub(super) struct Schema<T = FileScenario> {
    pub(super) file: Option<T>,
    pub(super) errors: Vec<ScenarioError>,
    pub(super) removed: Vec<String>,
}

/// Pass 2: the file's structs, and every schema error.
pub(super) fn deserialize<T: serde::de::DeserializeOwned>(ctx: &Ctx<'_>) -> Schema<T> {
    let mut tree = match DeTable::parse(ctx.text) {
        Ok(t) => t,
        Err(e) => {
            return Schema {
                file: None,
                errors: vec![schema_error(ctx, &e).0],
                removed: Vec::new(),
            }
        }
    };
    let mut errors: Vec<ScenarioError> = Vec::new();
    let mut removed: Vec<Vec<Seg>> = Vec::new();
    let mut file = None;
    loop {
        let e = match serde::Deserialize::deserialize(Deserializer::from(tree.clone())) {
            Ok(f) => {
                file = Some(f);
                break;
            }
            Err(e) => e,
        };
        let (err, path) = schema_error(ctx, &e);
        // A required key we removed ourselves is not missing from the file.
        let consequence = removed.contains(&path);
        if !consequence {
            errors.push(err);
        }
        let key_path = trim_to_key(path);
        if consequence
            || errors.len() >= MAX_ERRORS
            || key_path.is_empty()
            || removed.contains(&key_path)
            || !remove(&mut tree, &key_path)
        {
            break;
        }
        removed.push(key_path);
    }
    Schema {
        file,
        errors,
        removed: removed.iter().map(|p| join_path(p)).collect(),
    }
}

/// The error, and the key path it is about (0-based indices).
fn schema_error(ctx: &Ctx<'_>, e: &toml::de::Error) -> (ScenarioError, Vec<Seg>) {
    let message = e.message().trim().to_string();
    let span = e.span().unwrap_or(0..0);
    let mut path = match e.span() {
        // `toml` gives the root table the span 0..0 (a table's own span is
        // never empty); a span covering the whole text is the root as well.
        Some(s) if s.start == 0 && (s.end == 0 || s.end >= ctx.text.len()) => Vec::new(),
        Some(s) => path_at(ctx.doc, s.start),
        None => Vec::new(),
    };
    // "missing field `x`": the span is the table that lacks it.
    if let Some(rest) = message.strip_prefix("missing field `") {
        if let Some(name) = rest.split('`').next() {
            path.push(Seg::Key(name.to_string()));
        }
    }
    let field = if path.is_empty() {
        "(top level)".to_string()
    } else {
        join_path(&path)
    };
    let help = help_for_serde(&message);
    (ctx.error_at(Kind::Syntax, span, field, message, help), path)
}

/// The path up to its last key (an error inside an array value is about
/// the key that holds the array).
fn trim_to_key(mut path: Vec<Seg>) -> Vec<Seg> {
    while matches!(path.last(), Some(Seg::Index(_))) {
        path.pop();
    }
    path
}

/// Remove the entry at `path` (ending in a key) from the tree.
fn remove(tree: &mut Spanned<DeTable<'_>>, path: &[Seg]) -> bool {
    remove_in_table(tree.get_mut(), path)
}

fn remove_in_table(t: &mut DeTable<'_>, path: &[Seg]) -> bool {
    match path {
        [Seg::Key(k)] => t.remove(k.as_str()).is_some(),
        [Seg::Key(k), rest @ ..] => t
            .get_mut(k.as_str())
            .is_some_and(|v| remove_in_value(v.get_mut(), rest)),
        _ => false,
    }
}

fn remove_in_value(v: &mut DeValue<'_>, path: &[Seg]) -> bool {
    match (v, path) {
        (DeValue::Table(t), _) => remove_in_table(t, path),
        (DeValue::Array(a), [Seg::Index(i), rest @ ..]) => a
            .get_mut(*i)
            .is_some_and(|x| remove_in_value(x.get_mut(), rest)),
        _ => false,
    }
}

/// Pass 3: TOML allows `nan` and `inf`; no value of a scenario may be
/// non-finite. Every one is reported.
pub(super) fn check_finite(
    ctx: &Ctx<'_>,
    item: &Item,
    path: &mut Vec<Seg>,
    out: &mut Vec<ScenarioError>,
) {
    if let Item::Value(Value::Float(f)) = item {
        let v = *f.value();
        if !v.is_finite() {
            out.push(ctx.invalid(
                &join_path(path),
                format!("must be a finite number, found {v}"),
            ));
        }
    }
    if let Some(t) = item.as_table_like() {
        let keys: Vec<String> = t.iter().map(|(k, _)| k.to_string()).collect();
        for k in keys {
            if let Some(child) = t.get(&k) {
                path.push(Seg::Key(k));
                check_finite(ctx, child, path, out);
                path.pop();
            }
        }
    }
    let len = match item {
        Item::ArrayOfTables(a) => a.len(),
        Item::Value(Value::Array(a)) => a.len(),
        _ => 0,
    };
    for i in 0..len {
        if let Some(child) = item.get(i) {
            path.push(Seg::Index(i));
            check_finite(ctx, child, path, out);
            path.pop();
        }
    }
}
