//! Node parameters: a TOML params file (`--params-file`, defaults under `config/`) with
//! `-p key=value` overrides from the command line, deserialized into the node's own config type
//! (unknown keys refused) and range-checked at load. Every error names where the bad value came
//! from: `file:line: key: reason`, or `-p key=value: reason`.

use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;

/// The parameter arguments of every node (`#[command(flatten)]` them).
#[derive(Debug, Clone, Default, PartialEq, Eq, clap::Args)]
pub struct ParamArgs {
    /// Node parameters (TOML) [default: the node's built-in defaults].
    #[arg(long = "params-file", value_name = "FILE.toml")]
    pub params_file: Option<PathBuf>,
    /// Override one parameter, e.g. `-p frame_rate_hz=60` or `-p sim.time_constant_ms=5`
    /// (repeatable; the value is TOML, bare words are strings).
    #[arg(short = 'p', long = "param", value_name = "KEY=VALUE")]
    pub params: Vec<String>,
    /// Remap a topic, e.g. `--remap /coax/points:=/robot/points` (repeatable).
    #[arg(long = "remap", value_name = "FROM:=TO")]
    pub remaps: Vec<String>,
}

/// A parameter that is out of range: the dotted key and what is allowed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{key}: {reason}")]
pub struct ParamError {
    /// dotted key, e.g. `sim.time_constant_ms`
    pub key: String,
    /// what is wrong and what is allowed
    pub reason: String,
}

impl ParamError {
    /// An error for `key`.
    pub fn new(key: impl Into<String>, reason: impl Into<String>) -> Self {
        Self { key: key.into(), reason: reason.into() }
    }
}

/// Check that `value` of `key` is finite and inside `range` (inclusive).
pub fn check_range(key: &str, value: f64, range: std::ops::RangeInclusive<f64>) -> Result<(), ParamError> {
    if value.is_finite() && range.contains(&value) {
        Ok(())
    } else {
        Err(ParamError::new(key, format!("{value} is outside {}..={}", range.start(), range.end())))
    }
}

/// A node's parameter type.
pub trait Params: DeserializeOwned + Default {
    /// Range checks after deserialization.
    fn validate(&self) -> Result<(), ParamError>;
}

/// Why parameters could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ParamsError {
    /// The params file could not be read.
    #[error("cannot read params file {path}: {source}")]
    Read {
        /// the file
        path: PathBuf,
        /// the OS error
        source: std::io::Error,
    },
    /// The params file is not valid TOML or has unknown keys or wrong types.
    #[error("{path}: {message}")]
    Parse {
        /// the file
        path: PathBuf,
        /// the TOML decoder's message (it names line, column and key)
        message: String,
    },
    /// A `-p key=value` could not be applied.
    #[error("-p {arg}: {reason}")]
    Override {
        /// the argument as given
        arg: String,
        /// what is wrong
        reason: String,
    },
    /// A value is out of range.
    #[error("{origin}: {error}")]
    Invalid {
        /// `file:line` or `-p key=value` or `defaults`
        origin: String,
        /// the key and the allowed range
        error: ParamError,
    },
}

/// Load `T` from the params file and overrides of `args`.
pub fn load<T: Params>(args: &ParamArgs) -> Result<T, ParamsError> {
    let (text, path) = match &args.params_file {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).map_err(|source| ParamsError::Read { path: p.clone(), source })?;
            (text, Some(p.as_path()))
        }
        None => (String::new(), None),
    };
    let shown = path.map_or_else(|| PathBuf::from("<defaults>"), Path::to_path_buf);
    // From the text first, so that file errors carry the decoder's line and column.
    let from_file: T = toml::from_str(&text)
        .map_err(|e| ParamsError::Parse { path: shown.clone(), message: e.to_string() })?;
    let value = if args.params.is_empty() {
        from_file
    } else {
        let mut table: toml::Table = toml::from_str(&text)
            .map_err(|e| ParamsError::Parse { path: shown.clone(), message: e.to_string() })?;
        for arg in &args.params {
            apply_override(&mut table, arg)?;
        }
        T::deserialize(toml::Value::Table(table))
            .map_err(|e| ParamsError::Override { arg: args.params.join(" "), reason: e.to_string() })?
    };
    value.validate().map_err(|error| {
        let origin = args
            .params
            .iter()
            .rev()
            .find(|a| a.split_once('=').is_some_and(|(k, _)| k.trim() == error.key))
            .map(|a| format!("-p {a}"))
            .or_else(|| {
                path.map(|p| format!("{}:{}", p.display(), line_of_key(&text, &error.key).unwrap_or(0)))
            })
            .unwrap_or_else(|| "defaults".to_owned());
        ParamsError::Invalid { origin, error }
    })?;
    Ok(value)
}

fn apply_override(table: &mut toml::Table, arg: &str) -> Result<(), ParamsError> {
    let bad = |reason: &str| ParamsError::Override { arg: arg.to_owned(), reason: reason.to_owned() };
    let (key, raw) = arg.split_once('=').ok_or_else(|| bad("expected KEY=VALUE"))?;
    let key = key.trim();
    if key.is_empty() || key.split('.').any(str::is_empty) {
        return Err(bad("empty key"));
    }
    let value = match toml::from_str::<toml::Table>(&format!("v = {raw}")) {
        Ok(mut t) => t.remove("v").ok_or_else(|| bad("no value"))?,
        Err(_) => toml::Value::String(raw.to_owned()),
    };
    let mut parts: Vec<&str> = key.split('.').collect();
    let last = parts.pop().ok_or_else(|| bad("empty key"))?;
    let mut t = table;
    for p in parts {
        let entry = t.entry(p.to_owned()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
        t = entry.as_table_mut().ok_or_else(|| bad(&format!("`{p}` is not a table")))?;
    }
    t.insert(last.to_owned(), value);
    Ok(())
}

/// The 1-based line where `dotted` is set in `text` (`[a]` + `b = …`, or `a.b = …`), if any.
pub fn line_of_key(text: &str, dotted: &str) -> Option<usize> {
    let mut section = String::new();
    for (i, line) in text.lines().enumerate() {
        let l = line.trim();
        if let Some(h) = l.strip_prefix('[') {
            section = h.trim_start_matches('[').trim_end_matches(']').trim().to_owned();
            continue;
        }
        let Some((k, _)) = l.split_once('=') else { continue };
        let k = k.trim();
        let full = if section.is_empty() { k.to_owned() } else { format!("{section}.{k}") };
        // array indices (`subranges[1].x`) are matched on the key without the index
        let want: String = dotted.split('[').next().unwrap_or(dotted).to_owned();
        if full == dotted
            || (dotted.contains('[')
                && full.ends_with(dotted.rsplit('.').next().unwrap_or(""))
                && full.starts_with(&want))
        {
            return Some(i + 1);
        }
    }
    None
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[derive(Debug, Default, serde::Deserialize, PartialEq)]
    #[serde(deny_unknown_fields, default)]
    struct Inner {
        time_constant_ms: f64,
    }

    #[derive(Debug, Default, serde::Deserialize, PartialEq)]
    #[serde(deny_unknown_fields, default)]
    struct P {
        rate_hz: f64,
        name: String,
        sim: Inner,
    }

    impl Params for P {
        fn validate(&self) -> Result<(), ParamError> {
            check_range("rate_hz", self.rate_hz, 0.0..=1000.0)?;
            check_range("sim.time_constant_ms", self.sim.time_constant_ms, 0.0..=100.0)
        }
    }

    fn args(file: Option<&Path>, params: &[&str]) -> ParamArgs {
        ParamArgs {
            params_file: file.map(Path::to_path_buf),
            params: params.iter().map(|s| (*s).to_owned()).collect(),
            remaps: vec![],
        }
    }

    #[test]
    fn file_overrides_and_errors_name_their_origin() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("p.toml");
        std::fs::write(&f, "rate_hz = 60.0\n\n[sim]\ntime_constant_ms = 5.0\n").unwrap();
        let p: P = load(&args(Some(&f), &["name=lens", "sim.time_constant_ms=7"])).unwrap();
        assert_eq!(p, P { rate_hz: 60.0, name: "lens".into(), sim: Inner { time_constant_ms: 7.0 } });

        std::fs::write(&f, "rate_hz = 60.0\n\n[sim]\ntime_constant_ms = nan\n").unwrap();
        let e = load::<P>(&args(Some(&f), &[])).unwrap_err().to_string();
        assert!(e.contains("p.toml:4") && e.contains("sim.time_constant_ms") && e.contains("NaN"), "{e}");

        let e = load::<P>(&args(Some(&f), &["sim.time_constant_ms=1e9"])).unwrap_err().to_string();
        assert!(e.starts_with("-p sim.time_constant_ms=1e9") && e.contains("outside"), "{e}");

        std::fs::write(&f, "rate_hz = 60.0\nrate = 3\n").unwrap();
        let e = load::<P>(&args(Some(&f), &[])).unwrap_err().to_string();
        assert!(e.contains("unknown field") && e.contains("rate") && e.contains("line 2"), "{e}");

        let e = load::<P>(&args(None, &["nope=1"])).unwrap_err().to_string();
        assert!(e.contains("unknown field") && e.contains("nope"), "{e}");
        let e = load::<P>(&args(None, &["rate_hz"])).unwrap_err().to_string();
        assert!(e.contains("KEY=VALUE"), "{e}");
        let e = load::<P>(&args(Some(&dir.path().join("missing.toml")), &[])).unwrap_err().to_string();
        assert!(e.contains("missing.toml"), "{e}");
    }
}
