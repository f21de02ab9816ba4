//! The front end in one call: `.cg` file → checked [`Problem`](crate::check::Problem) →
//! [`Plan`].

use std::path::{Path, PathBuf};

use crate::check::{self, CheckError};
use crate::graph::{GraphError, Plan};
use crate::syntax::{self, Span, SyntaxError};

/// Deepest bracket nesting accepted; deeper input is rejected before parsing so that
/// adversarial files cannot exhaust the stack.
const MAX_NESTING: usize = 32;

/// Why a `.cg` file did not compile. Carries the source text so that diagnostics can show it.
#[derive(Debug, Clone, thiserror::Error)]
pub enum CompileError {
    #[error("cannot read {}: {message}", path.display())]
    Read { path: PathBuf, message: String },
    #[error("{} is not valid UTF-8: invalid byte at offset {offset}", path.display())]
    Utf8 {
        path: PathBuf,
        offset: usize,
        /// The start of the file, decoded lossily, for showing where the bad byte is.
        text: String,
    },
    #[error("syntax error in {}: {}", path.display(), errors[0])]
    Syntax {
        path: PathBuf,
        text: String,
        /// At least one; in source order.
        errors: Vec<SyntaxError>,
    },
    #[error("{} error(s) in {}", errors.len(), path.display())]
    Check {
        path: PathBuf,
        text: String,
        errors: Vec<CheckError>,
    },
    #[error("{}: {error}", path.display())]
    Graph { path: PathBuf, error: GraphError },
}

/// Reads and compiles a `.cg` file.
pub fn compile_file(path: &Path) -> Result<Plan, CompileError> {
    let bytes = std::fs::read(path).map_err(|e| CompileError::Read {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    let text = match String::from_utf8(bytes) {
        Ok(t) => t,
        Err(e) => {
            let offset = e.utf8_error().valid_up_to();
            let bytes = e.into_bytes();
            let shown = &bytes[..bytes.len().min(offset + 1)];
            return Err(CompileError::Utf8 {
                path: path.to_path_buf(),
                offset,
                text: String::from_utf8_lossy(shown).into_owned(),
            });
        }
    };
    compile_str(&text, path)
}

/// Compiles `.cg` source text; `path` names it in errors and anchors relative paths.
pub fn compile_str(text: &str, path: &Path) -> Result<Plan, CompileError> {
    let syntax_error = |errors: Vec<SyntaxError>| CompileError::Syntax {
        path: path.to_path_buf(),
        text: text.to_string(),
        errors,
    };
    check_nesting(text).map_err(|e| syntax_error(vec![e]))?;
    let ast = syntax::parse(text).map_err(syntax_error)?;
    let problem = check::check(&ast, path).map_err(|errors| CompileError::Check {
        path: path.to_path_buf(),
        text: text.to_string(),
        errors,
    })?;
    Plan::new(problem).map_err(|error| CompileError::Graph {
        path: path.to_path_buf(),
        error,
    })
}

/// Rejects bracket nesting deeper than [`MAX_NESTING`] (outside comments and strings).
fn check_nesting(text: &str) -> Result<(), SyntaxError> {
    let mut depth = 0usize;
    let mut chars = text.char_indices().peekable();
    while let Some((i, c)) = chars.next() {
        match c {
            '/' if chars.peek().map(|(_, n)| *n) == Some('/') => {
                for (_, n) in chars.by_ref() {
                    if n == '\n' {
                        break;
                    }
                }
            }
            '"' => {
                for (_, n) in chars.by_ref() {
                    if n == '"' || n == '\n' {
                        break;
                    }
                }
            }
            '(' | '[' | '{' => {
                depth += 1;
                if depth > MAX_NESTING {
                    return Err(SyntaxError {
                        message: format!("brackets nested deeper than {MAX_NESTING} levels"),
                        span: Span::new(i, i + 1),
                        expected: Vec::new(),
                    });
                }
            }
            ')' | ']' | '}' => depth = depth.saturating_sub(1),
            _ => {}
        }
    }
    Ok(())
}
