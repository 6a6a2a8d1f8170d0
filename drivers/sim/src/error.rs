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
    /// A configuration built in code failed validation at a key (a file's values are reported as
    /// [`SimError::Toml`] with the key's position instead).
    #[error("invalid configuration: field `{key}`: {message}")]
    Invalid {
        /// Dotted key, e.g. `subranges[1].exposure_us`.
        key: String,
        /// What is wrong.
        message: String,
    },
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
    // The dotted path of the key at the error's position (`sensor.full_well_e`,
    // `objects[1].radius_m`) when the document is syntactically valid TOML; otherwise serde's own
    // field name (unknown/missing fields) or the key written on the reported line.
    let field = err
        .span()
        .and_then(|s| key_path_at(source, s.start))
        .or_else(|| backticked(&message, "unknown field `"))
        .or_else(|| backticked(&message, "missing field `"))
        .or_else(|| key_on_line(source, offset))
        .unwrap_or_else(|| "<document>".to_string());
    SimError::Toml { location: FileLocation { path: path.to_path_buf(), line, column, field }, message }
}

/// One step of a dotted key path: a table key or an array index.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Step<'a> {
    Key(&'a str),
    Index(usize),
}

/// Split `subranges[1].exposure_us` into `[Key(subranges), Index(1), Key(exposure_us)]`.
fn steps(path: &str) -> Option<Vec<Step<'_>>> {
    let mut out = Vec::new();
    for part in path.split('.') {
        let (key, mut rest) = part.find('[').map_or((part, ""), |i| (&part[..i], &part[i..]));
        if key.is_empty() {
            return None;
        }
        out.push(Step::Key(key));
        while let Some(tail) = rest.strip_prefix('[') {
            let close = tail.find(']')?;
            out.push(Step::Index(tail[..close].parse().ok()?));
            rest = &tail[close + 1..];
        }
        if !rest.is_empty() {
            return None;
        }
    }
    Some(out)
}

/// Byte span of the value at dotted `path` in the TOML `source`, or of the deepest part of the
/// path that the file spells out (a key left to its default has no position of its own: its
/// table, else the start of the file, stands in). `None` when `source` is not valid TOML.
pub(crate) fn key_span(source: &str, path: &str) -> Option<std::ops::Range<usize>> {
    use toml::de::{DeTable, DeValue};
    let doc = DeTable::parse(source).ok()?;
    let mut best = 0..0;
    let mut table: Option<&DeTable<'_>> = Some(doc.get_ref());
    let mut value: Option<&DeValue<'_>> = None;
    for step in steps(path)? {
        let next = match (step, table, value) {
            (Step::Key(k), Some(t), _) => t.get(k),
            (Step::Index(i), _, Some(DeValue::Array(a))) => a.get(i),
            _ => None,
        };
        let Some(next) = next else { break };
        // Implicit tables (`[objects.material]` inside `[[objects]]`) have empty spans.
        if next.span().end > next.span().start {
            best = next.span();
        }
        value = Some(next.get_ref());
        table = match next.get_ref() {
            DeValue::Table(t) => Some(t),
            _ => None,
        };
    }
    Some(best)
}

/// The dotted path (`sensor.full_well_e`, `objects[1].radius_m`) of the deepest key or array
/// element whose key or value contains byte `offset`, if `source` is valid TOML.
pub(crate) fn key_path_at(source: &str, offset: usize) -> Option<String> {
    use toml::de::{DeTable, DeValue};
    fn in_value(v: &toml::Spanned<DeValue<'_>>, offset: usize, path: &mut String) -> bool {
        match v.get_ref() {
            DeValue::Table(t) => in_table(t, offset, path),
            DeValue::Array(a) => {
                for (i, item) in a.iter().enumerate() {
                    let len = path.len();
                    path.push_str(&format!("[{i}]"));
                    if in_value(item, offset, path) || item.span().contains(&offset) {
                        return true;
                    }
                    path.truncate(len);
                }
                false
            }
            _ => false,
        }
    }
    fn in_table(t: &DeTable<'_>, offset: usize, path: &mut String) -> bool {
        for (k, v) in t.iter() {
            let len = path.len();
            if !path.is_empty() {
                path.push('.');
            }
            path.push_str(k.get_ref());
            // A match deeper down wins over this key's own span (a table's span covers its keys).
            if in_value(v, offset, path) || k.span().contains(&offset) || v.span().contains(&offset) {
                return true;
            }
            path.truncate(len);
        }
        false
    }
    let doc = DeTable::parse(source).ok()?;
    let mut path = String::new();
    in_table(doc.get_ref(), offset, &mut path).then_some(path)
}

/// A validation error ([`SimError::Invalid`]) of a config read from `source` turned into a
/// [`SimError::Toml`] at the key's position; other errors pass through.
pub(crate) fn locate(err: SimError, path: &std::path::Path, source: &str) -> SimError {
    match err {
        SimError::Invalid { key, message } => {
            let span = key_span(source, &key).unwrap_or(0..0);
            spanned_error(path, source, span, key, message)
        }
        other => other,
    }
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

    #[test]
    fn key_paths_and_spans_agree() {
        let s = "top = 1\n[sensor]\nfull_well_e = 5.0\n\n[[subranges]]\nname = \"a\"\n[[subranges]]\nexposure_us = 3.0\nrgb = [1.0, 2.0]\n";
        let at = |needle: &str| s.find(needle).expect("needle");
        assert_eq!(key_path_at(s, at("5.0")).as_deref(), Some("sensor.full_well_e"));
        assert_eq!(key_path_at(s, at("full_well_e")).as_deref(), Some("sensor.full_well_e"));
        assert_eq!(key_path_at(s, at("3.0")).as_deref(), Some("subranges[1].exposure_us"));
        assert_eq!(key_path_at(s, at("2.0")).as_deref(), Some("subranges[1].rgb[1]"));
        assert_eq!(key_span(s, "sensor.full_well_e"), Some(at("5.0")..at("5.0") + 3));
        assert_eq!(key_span(s, "subranges[1].exposure_us"), Some(at("3.0")..at("3.0") + 3));
        assert_eq!(key_span(s, "subranges[1].rgb[1]"), Some(at("2.0")..at("2.0") + 3));
        // A key the file leaves to its default is placed at its table.
        let missing = key_span(s, "subranges[0].exposure_us").expect("valid toml");
        assert_eq!(line_col(s, missing.start).0, 5, "{missing:?}");
        assert_eq!(key_span(s, "optics.pupil_diameter_mm"), Some(0..0));
        assert_eq!(key_span("not = = toml", "a"), None);
        assert_eq!(
            steps("a[1][2].b"),
            Some(vec![Step::Key("a"), Step::Index(1), Step::Index(2), Step::Key("b")])
        );
        assert_eq!(steps("a[x]"), None);
    }
}
