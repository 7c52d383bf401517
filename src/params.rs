//! Parameter files (`models/*.toml`): loading and validation.
//!
//! Each stage owns its parameter struct (`dynamics::Airframe`, `sensors::SensorParams`,
//! `camera::CameraParams`, ...); this module only knows how to turn a TOML file into one of
//! them and how to report what is wrong with it. Every error names the file and, where it can,
//! the field (and the line, for syntax errors, as `toml` reports it).
//!
//! The defaults shipped in `models/` are embedded in the binary with `include_str!`, so the CLI
//! runs with no file on disk; [`embedded`] returns them by file name.

use serde::de::DeserializeOwned;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// What went wrong reading a parameter file.
#[derive(Debug, Error)]
pub enum ParamError {
    /// The file cannot be read.
    #[error("{path}: cannot read: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The file is not valid TOML for its struct (syntax, unknown key, wrong type).
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message.
        message: String,
    },
    /// A value parses but fails its struct's plausibility check.
    #[error("{path}: field `{field}`: {reason}")]
    Field {
        /// The file.
        path: PathBuf,
        /// The offending field.
        field: String,
        /// Why it is refused.
        reason: String,
    },
    /// No embedded model or scenario has that name; the second field lists the known names.
    #[error("no embedded model named `{0}` (known: {1})")]
    UnknownEmbedded(String, String),
    /// The file is missing, not a regular file or over the size limit.
    #[error(transparent)]
    Input(#[from] crate::limits::InputError),
}

/// A field-level validation failure, before the file name is attached.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldError {
    /// The offending field (dotted path within the file, e.g. `camera.rate_hz`).
    pub field: String,
    /// Why it is refused.
    pub reason: String,
}

impl FieldError {
    /// A failure of `field` for `reason`.
    pub fn new(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            reason: reason.into(),
        }
    }
}

/// Parameter structs check their own physical plausibility once, on load.
pub trait Validate {
    /// `Ok` when every field is plausible, else the first failure.
    fn validate(&self) -> Result<(), FieldError>;
}

/// Reads and validates a file of a struct with no shipped file (a scenario, a sweep): every
/// key it leaves out takes the serde default its struct documents.
pub(crate) fn load_plain<T: DeserializeOwned + Validate>(path: &Path) -> Result<T, ParamError> {
    // Regular files only, at most `limits::MAX_TEXT_FILE_BYTES`.
    let text = crate::limits::read_text(path)?;
    parse_plain(&text, path)
}

/// [`load_plain`] on TOML text; `origin` names it in errors (a path or `<embedded>/x.toml`).
pub(crate) fn parse_plain<T: DeserializeOwned + Validate>(
    text: &str,
    origin: &Path,
) -> Result<T, ParamError> {
    let value: T = toml::from_str(text).map_err(|e| ParamError::Parse {
        path: origin.to_path_buf(),
        message: e.to_string().trim_end().replace('\n', " | "),
    })?;
    value.validate().map_err(|e| ParamError::Field {
        path: origin.to_path_buf(),
        field: e.field,
        reason: e.reason,
    })?;
    Ok(value)
}

/// A parameter struct with a shipped file in `models/`: the one source of its defaults.
///
/// A user's file of such a struct is read over the shipped one ([`load`]): every key it
/// leaves out takes the shipped value, so a partial file never selects another behaviour than
/// the shipped file's. `Default` of these structs is [`Shipped::shipped`].
pub trait Shipped: DeserializeOwned + Validate {
    /// The shipped file's name in [`EMBEDDED`].
    const FILE: &'static str;

    /// Top-level tables a user's file replaces whole instead of key by key: tables whose keys
    /// are alternatives (the camera's `[intrinsics]`: a field of view or focal lengths).
    const WHOLE_TABLES: &'static [&'static str] = &[];

    /// The shipped file, parsed. The embedded text is part of the binary; a unit test per
    /// struct pins that it parses and validates, so this cannot fail at run time.
    fn shipped() -> Self {
        match load_embedded(Self::FILE) {
            Ok(v) => v,
            Err(e) => unreachable!("the embedded models/{} is invalid: {e}", Self::FILE),
        }
    }
}

/// The one base a parameter file can name (`base = "shipped"`): the shipped file of its kind,
/// which every file of a [`Shipped`] struct is read over anyway.
pub const SHIPPED_BASE: &str = "shipped";

/// Reads and validates a parameter file of a [`Shipped`] struct: its keys over the shipped
/// file's. Errors name the file and the field.
pub fn load<T: Shipped>(path: &Path) -> Result<T, ParamError> {
    // Regular files only, at most `limits::MAX_TEXT_FILE_BYTES`.
    let text = crate::limits::read_text(path)?;
    parse(&text, path)
}

/// [`load`] on text; `origin` names it in errors.
///
/// Tables merge key by key; any other value (numbers, strings, arrays, arrays of tables)
/// replaces the shipped one whole. A top-level `base` key, if present, must be
/// [`SHIPPED_BASE`].
pub fn parse<T: Shipped>(text: &str, origin: &Path) -> Result<T, ParamError> {
    let base: toml::Table = toml::from_str(embedded(T::FILE)?).map_err(|e| ParamError::Parse {
        path: origin.to_path_buf(),
        message: format!("embedded {}: {e}", T::FILE),
    })?;
    parse_over_table(text, origin, base).map(|(v, _)| v)
}

/// [`parse`] read over `base` instead of the shipped file (a base that is itself the shipped
/// file with some values replaced, e.g. by a recording's calibration); also returns the keys
/// the text names, so that a caller can say which values the file set.
pub(crate) fn parse_over<T: Shipped + serde::Serialize>(
    text: &str,
    origin: &Path,
    base: &T,
) -> Result<(T, toml::Table), ParamError> {
    let base = toml::Table::try_from(base).map_err(|e| ParamError::Parse {
        path: origin.to_path_buf(),
        message: format!("base parameters: {e}"),
    })?;
    parse_over_table(text, origin, base)
}

fn parse_over_table<T: Shipped>(
    text: &str,
    origin: &Path,
    mut merged: toml::Table,
) -> Result<(T, toml::Table), ParamError> {
    let parse_err = |message: String| ParamError::Parse {
        path: origin.to_path_buf(),
        message: message.trim_end().replace('\n', " | "),
    };
    let mut user: toml::Table = toml::from_str(text).map_err(|e| parse_err(e.to_string()))?;
    if let Some(base) = user.remove("base") {
        if base.as_str() != Some(SHIPPED_BASE) {
            return Err(ParamError::Field {
                path: origin.to_path_buf(),
                field: "base".into(),
                reason: format!(
                    "{base} is not a known base; the only one is \"{SHIPPED_BASE}\" \
                     (models/{})",
                    T::FILE
                ),
            });
        }
    }
    for t in T::WHOLE_TABLES {
        if user.contains_key(*t) {
            merged.remove(*t);
        }
    }
    let named = user.clone();
    merge_tables(&mut merged, user);
    let value: T = toml::Value::Table(merged)
        .try_into()
        .map_err(|e: toml::de::Error| parse_err(format!("(read over models/{}) {e}", T::FILE)))?;
    value.validate().map_err(|e| ParamError::Field {
        path: origin.to_path_buf(),
        field: e.field,
        reason: e.reason,
    })?;
    Ok((value, named))
}

/// Deep merge of `over` into `into`: tables key by key, everything else replaced.
pub(crate) fn merge_tables(into: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (into.get_mut(&k), v) {
            (Some(toml::Value::Table(a)), toml::Value::Table(b)) => merge_tables(a, b),
            (_, v) => {
                into.insert(k, v);
            }
        }
    }
}

/// An optional value that the shipped file sets, written `"off"` to unset it.
///
/// TOML has no null, and a file read over the shipped one inherits every key it leaves out,
/// so `key = "off"` is how a file says "none" for such a key. Use it as
/// `#[serde(with = "crate::params::off_or")]` on an `Option<T>` field.
pub mod off_or {
    use serde::de::DeserializeOwned;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    /// The string that stands for `None`.
    pub const OFF: &str = "off";

    /// `"off"` as `None`, anything else as the value (its errors name the missing or bad key).
    pub(crate) fn deserialize<'de, D, T>(d: D) -> Result<Option<T>, D::Error>
    where
        D: Deserializer<'de>,
        T: DeserializeOwned,
    {
        let v = toml::Value::deserialize(d)?;
        match v.as_str() {
            Some(w) if w == OFF => Ok(None),
            _ => v.try_into().map(Some).map_err(|e: toml::de::Error| {
                serde::de::Error::custom(e.message().trim_end().to_string() + " (or \"off\")")
            }),
        }
    }

    /// `None` as `"off"`.
    pub fn serialize<S: Serializer, T: Serialize>(v: &Option<T>, s: S) -> Result<S::Ok, S::Error> {
        match v {
            Some(v) => v.serialize(s),
            None => s.serialize_str(OFF),
        }
    }
}

/// The model files compiled into the binary, by file name relative to `models/`.
pub const EMBEDDED: &[(&str, &str)] = &[
    ("airframe.toml", include_str!("../models/airframe.toml")),
    (
        "airframe-reference.toml",
        include_str!("../models/airframe-reference.toml"),
    ),
    ("sensors.toml", include_str!("../models/sensors.toml")),
    ("camera.toml", include_str!("../models/camera.toml")),
    ("target.toml", include_str!("../models/target.toml")),
    (
        "target-landing.toml",
        include_str!("../models/target-landing.toml"),
    ),
    ("gains.toml", include_str!("../models/gains.toml")),
    ("estimator.toml", include_str!("../models/estimator.toml")),
    (
        "estimator-reference.toml",
        include_str!("../models/estimator-reference.toml"),
    ),
    ("detector.toml", include_str!("../models/detector.toml")),
];

/// An embedded model file's text.
pub fn embedded(name: &str) -> Result<&'static str, ParamError> {
    EMBEDDED
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, t)| *t)
        .ok_or_else(|| {
            ParamError::UnknownEmbedded(
                name.to_string(),
                EMBEDDED
                    .iter()
                    .map(|(n, _)| *n)
                    .collect::<Vec<_>>()
                    .join(", "),
            )
        })
}

/// Parses an embedded model (over the shipped file of its struct, as [`parse`] does).
pub fn load_embedded<T: Shipped>(name: &str) -> Result<T, ParamError> {
    let text = embedded(name)?;
    parse(text, &Path::new("<embedded>/models").join(name))
}

// ----- small validation helpers shared by the parameter structs -----

/// `value` must be finite.
pub fn finite(field: &str, value: f64) -> Result<(), FieldError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(FieldError::new(
            field,
            format!("must be finite, got {value}"),
        ))
    }
}

/// `value` must be finite and > 0.
pub fn positive(field: &str, value: f64) -> Result<(), FieldError> {
    finite(field, value)?;
    if value > 0.0 {
        Ok(())
    } else {
        Err(FieldError::new(
            field,
            format!("must be > 0, got {}", crate::limits::readable(value)),
        ))
    }
}

/// `value` must be finite and >= 0.
pub(crate) fn non_negative(field: &str, value: f64) -> Result<(), FieldError> {
    finite(field, value)?;
    if value >= 0.0 {
        Ok(())
    } else {
        Err(FieldError::new(
            field,
            format!("must be >= 0, got {}", crate::limits::readable(value)),
        ))
    }
}

/// `value` must lie in `[lo, hi]`.
pub(crate) fn in_range(field: &str, value: f64, lo: f64, hi: f64) -> Result<(), FieldError> {
    finite(field, value)?;
    if (lo..=hi).contains(&value) {
        Ok(())
    } else {
        Err(FieldError::new(
            field,
            format!(
                "must be in [{}, {}], got {}",
                crate::limits::readable(lo),
                crate::limits::readable(hi),
                crate::limits::readable(value)
            ),
        ))
    }
}

/// Every entry of a fixed-size array must be finite.
pub(crate) fn all_finite<const N: usize>(field: &str, v: &[f64; N]) -> Result<(), FieldError> {
    for (i, x) in v.iter().enumerate() {
        finite(&format!("{field}[{i}]"), *x)?;
    }
    Ok(())
}

/// Prefixes a nested struct's field error with its table name (`motor.k1`).
pub fn nested(prefix: &str, r: Result<(), FieldError>) -> Result<(), FieldError> {
    r.map_err(|e| FieldError::new(format!("{prefix}.{}", e.field), e.reason))
}
