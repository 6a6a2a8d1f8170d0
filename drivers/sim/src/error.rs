//! Error type of the simulator crate.
//!
//! Every error that comes from a user-supplied file names the file and, where the TOML parser or
//! a spanned field gives us a position, the line, column and field, so a typo in a scene file is
//! a one-glance fix.

use std::path::PathBuf;

/// Where in a TOML file something went wrong.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FileLocation {
    /// The file (or `<string>` for in-memory input).
    pub path: PathBuf,
    /// 1-based line.
    pub line: usize,
    /// 1-based column.
    pub column: usize,
    /// Dotted field name, e.g. `objects[2].radius_m`, or the TOML key on that line.
    pub field: String,
}

impl std::fmt::Display for FileLocation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}:{}:{}: field `{}`", self.path.display(), self.line, self.column, self.field)
    }
}

/// Errors of `coax-sim`.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SimError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A TOML file (sensor or scene) did not parse or failed validation.
    #[error("{location}: {message}")]
    Toml {
        /// File, line, column and field.
        location: FileLocation,
        /// What is wrong.
        message: String,
    },
    /// A configuration value is out of range (not tied to a file position).
    #[error("invalid configuration: {0}")]
    Config(String),
    /// A PNG could not be decoded or encoded.
    #[error("{path}: image error: {message}")]
    Image {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// A render request referenced something that does not exist.
    #[error("invalid request: {0}")]
    Request(String),
    /// JSON encoding of a sidecar failed.
    #[error("{path}: json: {message}")]
    Json {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
}

/// Result alias for this crate.
pub type Result<T> = std::result::Result<T, SimError>;

/// 1-based (line, column) of a byte offset in `source`.
pub(crate) fn line_col(source: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(source.len());
    let before = &source[..offset];
    let line = before.matches('\n').count() + 1;
    let col = before.rfind('\n').map_or(offset, |nl| offset - nl - 1) + 1;
    (line, col)
}

/// The TOML key written on the line containing `offset`, if the line is `key = value`.
fn key_on_line(source: &str, offset: usize) -> Option<String> {
    let offset = offset.min(source.len());
    let start = source[..offset].rfind('\n').map_or(0, |i| i + 1);
    let end = source[offset..].find('\n').map_or(source.len(), |i| offset + i);
    let line = &source[start..end];
    let (key, _) = line.split_once('=')?;
    let key = key.trim();
    (!key.is_empty() && !key.starts_with('#') && !key.starts_with('[')).then(|| key.to_string())
}

/// Convert a `toml` deserialisation error into a [`SimError::Toml`] naming file, line and field.
pub(crate) fn toml_error(path: &std::path::Path, source: &str, err: &toml::de::Error) -> SimError {
    let offset = err.span().map_or(0, |s| s.start);
    let (line, column) = line_col(source, offset);
    let message = err.message().trim().to_string();
    // serde names the offending field itself for unknown/missing fields; otherwise the key on the
    // reported line is the field.
    let field = backticked(&message, "unknown field `")
        .or_else(|| backticked(&message, "missing field `"))
        .or_else(|| key_on_line(source, offset))
        .unwrap_or_else(|| "<document>".to_string());
    SimError::Toml { location: FileLocation { path: path.to_path_buf(), line, column, field }, message }
}

fn backticked(message: &str, prefix: &str) -> Option<String> {
    let rest = &message[message.find(prefix)? + prefix.len()..];
    Some(rest[..rest.find('`')?].to_string())
}

/// A validation error at a spanned value.
pub(crate) fn spanned_error(
    path: &std::path::Path,
    source: &str,
    span: std::ops::Range<usize>,
    field: impl Into<String>,
    message: impl Into<String>,
) -> SimError {
    let (line, column) = line_col(source, span.start);
    SimError::Toml {
        location: FileLocation { path: path.to_path_buf(), line, column, field: field.into() },
        message: message.into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_col_counts_from_one() {
        let s = "a = 1\nbb = 2\n";
        assert_eq!(line_col(s, 0), (1, 1));
        assert_eq!(line_col(s, 6), (2, 1));
        assert_eq!(line_col(s, 8), (2, 3));
        assert_eq!(key_on_line(s, 8).as_deref(), Some("bb"));
    }
}
