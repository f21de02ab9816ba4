//! The one place that parses YAML, so the deprecated serde_yaml can be swapped for a fork
//! (serde_yaml_ng, serde_norway) without touching its users.

use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;

/// Why a YAML file could not be read into a value.
#[derive(Debug, thiserror::Error, miette::Diagnostic)]
pub enum YamlError {
    #[error("cannot read {}: {message}", path.display())]
    Read { path: PathBuf, message: String },
    /// `line` and `column` are 1-based; 0 when the parser gave no location.
    #[error("{}:{line}:{column}: {message}", path.display())]
    Parse {
        path: PathBuf,
        line: usize,
        column: usize,
        message: String,
    },
}

/// Reads and deserializes a YAML file; errors name the file, line and column.
pub fn read_yaml<T: DeserializeOwned>(path: &Path) -> Result<T, YamlError> {
    let text = std::fs::read_to_string(path).map_err(|e| YamlError::Read {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    parse_yaml(&text, path)
}

/// Deserializes YAML text; `path` is only used to name the source in errors.
pub fn parse_yaml<T: DeserializeOwned>(text: &str, path: &Path) -> Result<T, YamlError> {
    serde_yaml::from_str(text).map_err(|e| {
        let (line, column) = e.location().map_or((0, 0), |l| (l.line(), l.column()));
        // serde_yaml appends " at line L column C" to its message; we print the place ourselves
        let mut message = e.to_string();
        if let Some(cut) = message.find(" at line ") {
            message.truncate(cut);
        }
        YamlError::Parse {
            path: path.to_path_buf(),
            line,
            column,
            message,
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Doc {
        a: f64,
        b: Vec<u32>,
    }

    #[test]
    fn error_names_file_line_and_column() {
        let err = parse_yaml::<Doc>("a: 1.0\nb: [1, 2]\nc: 3\n", Path::new("x.yaml")).unwrap_err();
        match &err {
            YamlError::Parse { line, column, .. } => {
                assert_eq!(*line, 3);
                assert_eq!(*column, 1);
            }
            other => panic!("unexpected {other:?}"),
        }
        let shown = err.to_string();
        assert!(shown.starts_with("x.yaml:3:1: "), "{shown}");
        assert!(shown.contains("unknown field `c`"), "{shown}");
    }

    #[test]
    fn wrong_type_is_located() {
        let err = parse_yaml::<Doc>("a: 1.0\nb: [1, x]\n", Path::new("y.yaml")).unwrap_err();
        assert!(matches!(err, YamlError::Parse { line: 2, .. }), "{err}");
    }

    #[test]
    fn missing_file_is_named() {
        let err = read_yaml::<Doc>(Path::new("/nonexistent/dir/z.yaml")).unwrap_err();
        assert!(err.to_string().contains("/nonexistent/dir/z.yaml"));
    }
}
