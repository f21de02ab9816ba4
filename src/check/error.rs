//! Errors of name resolution and type checking, each with the span it is about.

use std::path::PathBuf;

use crate::syntax::Span;

/// One problem found by the checker. The checker reports as many as it can in one run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CheckError {
    #[error("unknown {what} `{name}`{context}")]
    UnknownName {
        what: String,
        name: String,
        /// Where it was looked up, e.g. " of robot `panda`" (empty for the global namespace).
        context: String,
        span: Span,
        suggestion: Option<String>,
    },
    #[error("duplicate name `{name}`")]
    DuplicateName {
        name: String,
        span: Span,
        first: Span,
    },
    #[error("`{what}` is declared twice")]
    RepeatedDeclaration {
        what: &'static str,
        span: Span,
        first: Span,
    },
    #[error("unknown type `{name}`")]
    UnknownType {
        name: String,
        span: Span,
        suggestion: Option<String>,
    },
    #[error("invalid type: {message}")]
    InvalidType { message: String, span: Span },
    #[error("wrong argument for `{kind}`: {message}")]
    WrongArgumentType {
        kind: String,
        message: String,
        span: Span,
    },
    #[error("`{kind}` takes {expected}, found {found}")]
    WrongArgumentCount {
        kind: String,
        expected: String,
        found: usize,
        span: Span,
    },
    #[error("type mismatch: expected {expected}, found {found}")]
    TypeMismatch {
        expected: String,
        found: String,
        span: Span,
    },
    #[error("dimension mismatch: {message}")]
    DimensionMismatch { message: String, span: Span },
    #[error("index out of range: {message}")]
    IndexOutOfRange { message: String, span: Span },
    #[error("robot `{robot}` {message}")]
    MobileBase {
        robot: String,
        message: String,
        span: Span,
    },
    #[error("variable `{name}` is sampled twice")]
    SampledTwice {
        name: String,
        span: Span,
        first: Span,
    },
    #[error("variable `{name}` is never sampled")]
    NeverSampled { name: String, span: Span },
    #[error("sampler is conditioned on `{name}`, which is not sampled before it")]
    NotSampledBefore { name: String, span: Span },
    /// `obstacles(box at v)` where no earlier line samples `v`.
    #[error("the image draws an object at `{name}`, which is not sampled before this sampler")]
    PlacedNotSampledBefore { name: String, span: Span },
    #[error("cannot read URDF {}: {message}", path.display())]
    UnreadableUrdf {
        path: PathBuf,
        message: String,
        span: Span,
    },
    #[error("robot `{robot}` has no link `{link}`")]
    UnknownFrame {
        robot: String,
        link: String,
        span: Span,
        suggestion: Option<String>,
    },
    #[error("constraint `{name}` depends on no variable")]
    NoVariables { name: String, span: Span },
    #[error("not a constraint: {message}")]
    NotAConstraint { message: String, span: Span },
    #[error(
        "`{collision}` keeps `{object}` {margin} m away from {on}, but `{place}` puts it \
         on {on}: no assignment satisfies both",
        on = support.as_ref().map_or("the table".to_string(), |s| format!("`{s}`"))
    )]
    RestingContact {
        object: String,
        /// The object it rests on (`b` for `on = b`, `b at w` for `on = b at w`); `None`: the
        /// table.
        support: Option<String>,
        place: String,
        collision: String,
        margin: f64,
        /// The collision constraint.
        span: Span,
        /// The place constraint.
        first: Span,
    },
    #[error("the problem has no `scene` declaration")]
    MissingScene { span: Span },
    #[error("the problem declares no variables")]
    NoProblem { span: Span },
}

impl CheckError {
    /// Where the error is.
    pub fn span(&self) -> Span {
        use CheckError::*;
        match self {
            UnknownName { span, .. }
            | DuplicateName { span, .. }
            | RepeatedDeclaration { span, .. }
            | UnknownType { span, .. }
            | InvalidType { span, .. }
            | WrongArgumentType { span, .. }
            | WrongArgumentCount { span, .. }
            | TypeMismatch { span, .. }
            | DimensionMismatch { span, .. }
            | IndexOutOfRange { span, .. }
            | MobileBase { span, .. }
            | SampledTwice { span, .. }
            | NeverSampled { span, .. }
            | NotSampledBefore { span, .. }
            | PlacedNotSampledBefore { span, .. }
            | UnreadableUrdf { span, .. }
            | UnknownFrame { span, .. }
            | NoVariables { span, .. }
            | NotAConstraint { span, .. }
            | RestingContact { span, .. }
            | MissingScene { span }
            | NoProblem { span } => *span,
        }
    }

    /// A short label for the underlined span.
    pub fn label(&self) -> String {
        use CheckError::*;
        match self {
            UnknownName { what, .. } => format!("not a known {what}"),
            DuplicateName { .. } => "declared again here".into(),
            RepeatedDeclaration { .. } => "second declaration".into(),
            UnknownType { .. } => "not a type".into(),
            InvalidType { .. } => "this type".into(),
            WrongArgumentType { .. } => "this argument".into(),
            WrongArgumentCount { .. } => "this call".into(),
            TypeMismatch { expected, .. } => format!("expected {expected}"),
            DimensionMismatch { .. } => "dimensions differ".into(),
            IndexOutOfRange { .. } => "out of range".into(),
            MobileBase { .. } => "this robot term".into(),
            SampledTwice { .. } => "sampled again here".into(),
            NeverSampled { .. } => "declared here".into(),
            NotSampledBefore { .. } | PlacedNotSampledBefore { .. } => "not sampled yet".into(),
            UnreadableUrdf { .. } => "this file".into(),
            UnknownFrame { .. } => "no such link".into(),
            NoVariables { .. } => "only scene values here".into(),
            NotAConstraint { .. } => "this expression".into(),
            RestingContact { .. } => "the object and the table, with a margin".into(),
            MissingScene { .. } => "add `scene \"FILE.scene.yaml\"`".into(),
            NoProblem { .. } => "nothing to sample".into(),
        }
    }

    /// Advice on how to fix it, where there is some.
    pub fn help(&self) -> Option<String> {
        use CheckError::*;
        match self {
            UnknownName {
                suggestion: Some(s),
                ..
            }
            | UnknownType {
                suggestion: Some(s),
                ..
            }
            | UnknownFrame {
                suggestion: Some(s),
                ..
            } => Some(format!("did you mean `{s}`?")),
            UnknownType { .. } => Some("types are SE3, SE2, R<n> and joints(robot)".into()),
            RestingContact {
                object, support, ..
            } => {
                let (on, body) = match support {
                    Some(s) => (format!("`{s}`"), format!("`{s}`")),
                    None => ("the table".to_string(), "`table`".to_string()),
                };
                Some(format!(
                    "an object resting on {on} touches it: list `{object} at …` in a \
                     separate `collision_free` without {body}"
                ))
            }
            DuplicateName { .. } => {
                Some("robots, entities, variables and constraints share one namespace".into())
            }
            SampledTwice { .. } => {
                Some("each variable is the output of exactly one sampler".into())
            }
            NeverSampled { name, .. } => Some(format!(
                "add a line `sample {name} given (...)` or make it an output of one"
            )),
            NotSampledBefore { name, .. } => Some(format!(
                "move the sampler of `{name}` above this one, or drop `{name}` from `given`"
            )),
            PlacedNotSampledBefore { name, .. } => Some(format!(
                "the image is drawn from values sampled before the factor runs: move the \
                 sampler of `{name}` above this one"
            )),
            NoVariables { .. } => Some("a constraint must involve at least one variable".into()),
            NotAConstraint { .. } => Some(
                "write a comparison (`a == b`, `a <= b`, `a >= b`) or a constraint kind such as \
                 `grasp(box, t)`"
                    .into(),
            ),
            NoProblem { .. } => {
                Some("declare a scene, variables (`var p: SE3`), constraints and samplers".into())
            }
            _ => None,
        }
    }

    /// Related places worth showing (the first declaration of a duplicate).
    pub fn secondary(&self) -> Option<(Span, &'static str)> {
        use CheckError::*;
        match self {
            DuplicateName { first, .. } | RepeatedDeclaration { first, .. } => {
                Some((*first, "first declared here"))
            }
            SampledTwice { first, .. } => Some((*first, "first sampled here")),
            RestingContact {
                first,
                support: None,
                ..
            } => Some((*first, "puts it on the table here")),
            RestingContact { first, .. } => Some((*first, "puts it on its support here")),
            _ => None,
        }
    }
}

/// The closest candidate to `name`, if one is close enough to be a likely typo.
pub fn did_you_mean<'a>(
    name: &str,
    candidates: impl IntoIterator<Item = &'a str>,
) -> Option<String> {
    let mut best: Option<(f64, &str)> = None;
    for c in candidates {
        let score = strsim::normalized_damerau_levenshtein(name, c)
            .max(strsim::jaro_winkler(name, c) - 0.1);
        if score >= 0.6 && best.is_none_or(|(s, _)| score > s) {
            best = Some((score, c));
        }
    }
    best.map(|(_, c)| c.to_string())
}

#[cfg(test)]
mod tests {
    use super::did_you_mean;

    #[test]
    fn suggests_close_names_only() {
        let names = ["gripper", "box", "obstacles", "q1"];
        assert_eq!(did_you_mean("griper", names).as_deref(), Some("gripper"));
        assert_eq!(
            did_you_mean("obstacle", names).as_deref(),
            Some("obstacles")
        );
        assert_eq!(did_you_mean("zzz", names), None);
    }
}
