//! Diagnostics: renders the errors of every phase with file:line:col and the source line.
//!
//! [`diagnose`] turns a [`CompileError`] into plain [`Diag`]s; [`report`] wraps them in a
//! miette report (source snippet, underlined span, help) for the command line, and
//! [`render_plain`] gives one `file:line:col: error[code]: message` line per problem.

use std::fmt;
use std::path::Path;

use miette::{Diagnostic, LabeledSpan, NamedSource, SourceCode};

use crate::check::CheckError;
use crate::compile::CompileError;
use crate::syntax::Span;

/// One problem to show: what, where, and how to fix it.
#[derive(Debug, Clone, PartialEq)]
pub struct Diag {
    pub code: &'static str,
    pub message: String,
    /// Byte span in the source; `None` when the error is about the whole file.
    pub span: Option<Span>,
    pub label: String,
    pub help: Option<String>,
    /// Another place worth pointing at (e.g. the first declaration of a duplicate).
    pub secondary: Option<(Span, String)>,
}

/// 1-based line and column (in characters) of a byte offset.
pub fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let mut offset = offset.min(text.len());
    while !text.is_char_boundary(offset) {
        offset -= 1;
    }
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    let col = text[line_start..offset].chars().count() + 1;
    (line, col)
}

fn check_code(e: &CheckError) -> &'static str {
    use CheckError::*;
    match e {
        UnknownName { .. } => "dgcs::unknown_name",
        DuplicateName { .. } => "dgcs::duplicate_name",
        RepeatedDeclaration { .. } => "dgcs::repeated_declaration",
        UnknownType { .. } => "dgcs::unknown_type",
        InvalidType { .. } => "dgcs::invalid_type",
        WrongArgumentType { .. } => "dgcs::wrong_argument_type",
        WrongArgumentCount { .. } => "dgcs::wrong_argument_count",
        TypeMismatch { .. } => "dgcs::type_mismatch",
        DimensionMismatch { .. } => "dgcs::dimension_mismatch",
        IndexOutOfRange { .. } => "dgcs::index_out_of_range",
        MobileBase { .. } => "dgcs::mobile_base",
        SampledTwice { .. } => "dgcs::sampled_twice",
        NeverSampled { .. } => "dgcs::never_sampled",
        NotSampledBefore { .. } | PlacedNotSampledBefore { .. } => "dgcs::not_sampled_before",
        UnreadableUrdf { .. } => "dgcs::unreadable_urdf",
        UnknownFrame { .. } => "dgcs::unknown_frame",
        NoVariables { .. } => "dgcs::no_variables",
        NotAConstraint { .. } => "dgcs::not_a_constraint",
        RestingContact { .. } => "dgcs::resting_contact",
        MissingScene { .. } => "dgcs::missing_scene",
        NoProblem { .. } => "dgcs::empty_problem",
    }
}

/// The file's path and text (if any) and the problems in it, in source order.
pub fn diagnose(err: &CompileError) -> (&Path, Option<&str>, Vec<Diag>) {
    match err {
        CompileError::Read { path, message } => (
            path,
            None,
            vec![Diag {
                code: "dgcs::read",
                message: format!("cannot read {}: {message}", path.display()),
                span: None,
                label: String::new(),
                help: None,
                secondary: None,
            }],
        ),
        CompileError::Utf8 { path, offset, text } => (
            path,
            Some(text),
            vec![Diag {
                code: "dgcs::utf8",
                message: format!("invalid UTF-8: byte at offset {offset} is not valid UTF-8"),
                span: Some(Span::new(*offset, text.len())),
                label: "invalid byte".into(),
                help: Some(".cg files are UTF-8 text".into()),
                secondary: None,
            }],
        ),
        CompileError::Syntax { path, text, errors } => (
            path,
            Some(text),
            errors
                .iter()
                .map(|error| Diag {
                    code: "dgcs::syntax",
                    message: format!("syntax error: {}", error.message),
                    span: Some(error.span),
                    label: if error.expected.is_empty() {
                        "here".into()
                    } else {
                        "unexpected here".into()
                    },
                    help: None,
                    secondary: None,
                })
                .collect(),
        ),
        CompileError::Check { path, text, errors } => {
            let mut diags: Vec<Diag> = errors
                .iter()
                .map(|e| Diag {
                    code: check_code(e),
                    message: e.to_string(),
                    span: Some(e.span()),
                    label: e.label(),
                    help: e.help(),
                    secondary: e.secondary().map(|(s, l)| (s, l.to_string())),
                })
                .collect();
            diags.sort_by_key(|d| d.span.map_or(0, |s| s.start));
            (path, Some(text), diags)
        }
        CompileError::Graph { path, error } => (
            path,
            None,
            vec![Diag {
                code: "dgcs::graph",
                message: error.to_string(),
                span: None,
                label: String::new(),
                help: None,
                secondary: None,
            }],
        ),
    }
}

/// `file:line:col: error[code]: message` per problem, plus `help:` lines.
pub fn render_plain(err: &CompileError) -> String {
    let (path, text, diags) = diagnose(err);
    let mut out = String::new();
    for d in diags {
        let place = match (d.span, text) {
            (Some(s), Some(t)) => {
                let (l, c) = line_col(t, s.start);
                format!("{}:{l}:{c}", path.display())
            }
            _ => path.display().to_string(),
        };
        out.push_str(&format!("{place}: error[{}]: {}\n", d.code, d.message));
        if let Some(h) = d.help {
            out.push_str(&format!("  help: {h}\n"));
        }
    }
    out
}

/// A miette report of the error: one diagnostic per problem, each with its source snippet.
pub fn report(err: &CompileError) -> miette::Report {
    let (path, text, diags) = diagnose(err);
    let name = path.display().to_string();
    let source = text.map(|t| NamedSource::new(name.clone(), t.to_string()));
    let mut rendered: Vec<Rendered> = diags
        .into_iter()
        .map(|d| Rendered::new(d, source.clone(), &name))
        .collect();
    if rendered.len() == 1 {
        return miette::Report::new(rendered.remove(0));
    }
    let summary = Rendered {
        code: "dgcs::errors",
        message: format!("{} errors in {name}", rendered.len()),
        source: None,
        labels: Vec::new(),
        help: None,
        related: rendered,
    };
    miette::Report::new(summary)
}

#[derive(Debug)]
struct Rendered {
    code: &'static str,
    message: String,
    source: Option<NamedSource<String>>,
    labels: Vec<LabeledSpan>,
    help: Option<String>,
    related: Vec<Rendered>,
}

impl Rendered {
    fn new(d: Diag, source: Option<NamedSource<String>>, name: &str) -> Rendered {
        let len = source.as_ref().map_or(0, |s| s.inner().len());
        let clamp = |s: Span| {
            let start = s.start.min(len);
            (start, s.end.clamp(start, len) - start)
        };
        let mut labels = Vec::new();
        // miette cannot show a snippet of an empty file; the message says enough then.
        if len > 0 {
            if let Some(s) = d.span {
                labels.push(LabeledSpan::new_primary_with_span(Some(d.label), clamp(s)));
            }
            if let Some((s, l)) = d.secondary {
                labels.push(LabeledSpan::new_with_span(Some(l), clamp(s)));
            }
        }
        // Without a snippet nothing would name the file: put it in the message.
        let message = if labels.is_empty() && !d.message.contains(name) {
            format!("{name}: {}", d.message)
        } else {
            d.message
        };
        let source = if labels.is_empty() { None } else { source };
        Rendered {
            code: d.code,
            message,
            source,
            labels,
            help: d.help,
            related: Vec::new(),
        }
    }
}

impl fmt::Display for Rendered {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for Rendered {}

impl Diagnostic for Rendered {
    fn code<'a>(&'a self) -> Option<Box<dyn fmt::Display + 'a>> {
        Some(Box::new(self.code))
    }

    fn help<'a>(&'a self) -> Option<Box<dyn fmt::Display + 'a>> {
        self.help
            .as_ref()
            .map(|h| Box::new(h) as Box<dyn fmt::Display>)
    }

    fn source_code(&self) -> Option<&dyn SourceCode> {
        self.source.as_ref().map(|s| s as &dyn SourceCode)
    }

    fn labels(&self) -> Option<Box<dyn Iterator<Item = LabeledSpan> + '_>> {
        if self.labels.is_empty() {
            None
        } else {
            Some(Box::new(self.labels.iter().cloned()))
        }
    }

    fn related<'a>(&'a self) -> Option<Box<dyn Iterator<Item = &'a dyn Diagnostic> + 'a>> {
        if self.related.is_empty() {
            None
        } else {
            Some(Box::new(self.related.iter().map(|r| r as &dyn Diagnostic)))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::line_col;

    #[test]
    fn line_col_counts_from_one_in_characters() {
        let t = "ab\nçd\n";
        assert_eq!(line_col(t, 0), (1, 1));
        assert_eq!(line_col(t, 3), (2, 1));
        assert_eq!(line_col(t, 5), (2, 2));
        assert_eq!(line_col(t, 100), (3, 1));
    }
}
