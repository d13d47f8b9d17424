//! Diagnostics in the style of rustc and cargo: the source line of each
//! error with a caret under its span and a `help:` line (rendered with
//! `annotate-snippets`, the renderer rustc and cargo use), and "did you
//! mean" suggestions for misspelt keys and values (`strsim`).

use std::ops::Range;

use annotate_snippets::{AnnotationKind, Group, Level, Renderer, Snippet};

use crate::ScenarioError;

/// The source line an error points at: its text (no newline), its 1-based
/// number and the byte span of the offending part within it.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Excerpt {
    pub text: String,
    pub line: usize,
    pub span: Range<usize>,
}

impl Excerpt {
    /// The line of `text` holding byte `span.start`, the span clipped to it
    /// (at least one character wide, so there is always a caret).
    pub(crate) fn of(text: &str, span: Range<usize>) -> Box<Self> {
        let start = floor_boundary(text, span.start.min(text.len()));
        let line_start = text[..start].rfind('\n').map_or(0, |i| i + 1);
        let line_end = text[start..].find('\n').map_or(text.len(), |i| start + i);
        let line_text = text[line_start..line_end].trim_end_matches('\r');
        let end = floor_boundary(text, span.end.clamp(start, line_end)) - line_start;
        let begin = (start - line_start).min(line_text.len());
        let end = end.min(line_text.len());
        Box::new(Self {
            text: line_text.to_string(),
            line: text[..line_start].matches('\n').count() + 1,
            span: begin..end.max(begin),
        })
    }
}

fn floor_boundary(text: &str, mut i: usize) -> usize {
    while i > 0 && !text.is_char_boundary(i) {
        i -= 1;
    }
    i
}

/// "did you mean `x`?" for `got` among `candidates`, when one is close
/// (Jaro–Winkler similarity of at least 0.8, as cargo suggests).
pub(crate) fn did_you_mean<'a>(
    got: &str,
    candidates: impl IntoIterator<Item = &'a str>,
) -> Option<String> {
    candidates
        .into_iter()
        .map(|c| (strsim::jaro_winkler(got, c), c))
        .filter(|(score, _)| *score >= 0.8)
        .max_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, c)| format!("did you mean `{c}`?"))
}

/// For serde's "unknown field `x`, expected one of `a`, `b`" and "unknown
/// variant `x`, expected `a` or `b`": a suggestion, when one is close.
pub(crate) fn help_for_serde(message: &str) -> Option<String> {
    let rest = message
        .strip_prefix("unknown field `")
        .or_else(|| message.strip_prefix("unknown variant `"))?;
    let (got, expected) = rest.split_once('`')?;
    did_you_mean(got, expected.split('`').skip(1).step_by(2))
}

impl ScenarioError {
    /// The errors drawn like rustc's (`styled`: with ANSI colours), each
    /// with its source line, a caret and a `help:` line, then a count
    /// when there are several.
    pub fn render(&self, styled: bool) -> String {
        let renderer = if styled {
            Renderer::styled()
        } else {
            Renderer::plain()
        };
        let errors = self.errors();
        let shown: Vec<String> = errors.iter().map(|e| render_one(&renderer, e)).collect();
        let mut out = shown.join("\n\n");
        out.push('\n');
        if errors.len() > 1 {
            out.push('\n');
            let file = errors.iter().find_map(|e| match e {
                ScenarioError::Syntax { file, .. } | ScenarioError::Invalid { file, .. } => {
                    Some(file.as_str())
                }
                _ => None,
            });
            let title = match file {
                Some(f) => format!("could not load {f}: {} errors", errors.len()),
                None => format!("{} errors", errors.len()),
            };
            out.push_str(&renderer.render(&[Group::with_title(Level::ERROR.primary_title(title))]));
            out.push('\n');
        }
        out
    }
}

fn render_one(renderer: &Renderer, e: &ScenarioError) -> String {
    let (path, title, help, excerpt) = match e {
        ScenarioError::Syntax {
            file,
            field,
            message,
            help,
            excerpt,
            ..
        }
        | ScenarioError::Invalid {
            file,
            field,
            message,
            help,
            excerpt,
            ..
        } => (
            Some(file.as_str()),
            format!("{field}: {message}"),
            help,
            excerpt,
        ),
        ScenarioError::Override {
            given,
            field,
            message,
            help,
            excerpt,
        } => (
            None,
            format!("in {given}: {field}: {message}"),
            help,
            excerpt,
        ),
        other => {
            return renderer.render(&[Group::with_title(
                Level::ERROR.primary_title(other.to_string()),
            )])
        }
    };
    let mut group = Group::with_title(Level::ERROR.primary_title(title));
    if excerpt.line > 0 {
        group = group.element(
            Snippet::source(excerpt.text.as_str())
                .line_start(excerpt.line)
                .path(path)
                .annotation(
                    AnnotationKind::Primary
                        .span(caret_span(excerpt))
                        .label(entry_of(field_of(e))),
                ),
        );
    }
    if let Some(h) = help {
        group = group.element(Level::HELP.message(h.as_str()));
    }
    renderer.render(&[group])
}

fn field_of(e: &ScenarioError) -> &str {
    e.field().unwrap_or_default()
}

/// "follower 2" for `followers[2]...` (likewise obstacles and faults), the
/// entry a key path is in, as messages name it.
fn entry_of(field: &str) -> Option<String> {
    let (table, rest) = field.split_once('[')?;
    let n: usize = rest.split(']').next()?.parse().ok()?;
    entry_name(table, n)
}

/// What entry `n` (1-based) of the array of tables `table` is called.
pub(crate) fn entry_name(table: &str, n: usize) -> Option<String> {
    let what = match table {
        "followers" => "follower",
        "obstacles" => "obstacle",
        "faults" => "fault",
        _ => return None,
    };
    Some(format!("{what} {n}"))
}

/// A span of at least one character (an empty span still gets a caret).
fn caret_span(x: &Excerpt) -> Range<usize> {
    if x.span.end > x.span.start {
        return x.span.clone();
    }
    let start = x.span.start.min(x.text.len());
    let next = x.text[start..]
        .chars()
        .next()
        .map_or(start, |c| start + c.len_utf8());
    start..next
}
