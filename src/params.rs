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
    #[error("{path}: cannot read: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{path}: field `{field}`: {reason}")]
    Field {
        path: PathBuf,
        field: String,
        reason: String,
    },
    #[error("no embedded model named `{0}` (known: {1})")]
    UnknownEmbedded(String, String),
    #[error(transparent)]
    Input(#[from] crate::limits::InputError),
}

/// A field-level validation failure, before the file name is attached.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldError {
    pub field: String,
    pub reason: String,
}

impl FieldError {
    pub fn new(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            reason: reason.into(),
        }
    }
}

/// Parameter structs check their own physical plausibility once, on load.
pub trait Validate {
    fn validate(&self) -> Result<(), FieldError>;
}

/// Reads and validates a parameter file.
pub fn load<T: DeserializeOwned + Validate>(path: &Path) -> Result<T, ParamError> {
    // Regular files only, at most `limits::MAX_TEXT_FILE_BYTES`.
    let text = crate::limits::read_text(path)?;
    parse(&text, path)
}

/// Parses and validates TOML text; `origin` names it in errors (a path or `<embedded>/x.toml`).
pub fn parse<T: DeserializeOwned + Validate>(text: &str, origin: &Path) -> Result<T, ParamError> {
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

/// The model files compiled into the binary, by file name relative to `models/`.
pub const EMBEDDED: &[(&str, &str)] = &[
    ("airframe.toml", include_str!("../models/airframe.toml")),
    ("sensors.toml", include_str!("../models/sensors.toml")),
    ("camera.toml", include_str!("../models/camera.toml")),
    ("target.toml", include_str!("../models/target.toml")),
    (
        "target-landing.toml",
        include_str!("../models/target-landing.toml"),
    ),
    ("gains.toml", include_str!("../models/gains.toml")),
    ("estimator.toml", include_str!("../models/estimator.toml")),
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

/// Parses an embedded default model.
pub fn load_embedded<T: DeserializeOwned + Validate>(name: &str) -> Result<T, ParamError> {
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
        Err(FieldError::new(field, format!("must be > 0, got {value}")))
    }
}

/// `value` must be finite and >= 0.
pub fn non_negative(field: &str, value: f64) -> Result<(), FieldError> {
    finite(field, value)?;
    if value >= 0.0 {
        Ok(())
    } else {
        Err(FieldError::new(field, format!("must be >= 0, got {value}")))
    }
}

/// `value` must lie in `[lo, hi]`.
pub fn in_range(field: &str, value: f64, lo: f64, hi: f64) -> Result<(), FieldError> {
    finite(field, value)?;
    if (lo..=hi).contains(&value) {
        Ok(())
    } else {
        Err(FieldError::new(
            field,
            format!("must be in [{lo}, {hi}], got {value}"),
        ))
    }
}

/// Every entry of a fixed-size array must be finite.
pub fn all_finite<const N: usize>(field: &str, v: &[f64; N]) -> Result<(), FieldError> {
    for (i, x) in v.iter().enumerate() {
        finite(&format!("{field}[{i}]"), *x)?;
    }
    Ok(())
}

/// Prefixes a nested struct's field error with its table name (`motor.k1`).
pub fn nested(prefix: &str, r: Result<(), FieldError>) -> Result<(), FieldError> {
    r.map_err(|e| FieldError::new(format!("{prefix}.{}", e.field), e.reason))
}
