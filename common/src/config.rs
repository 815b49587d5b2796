//! Loading TOML configuration with errors that name the file, the field and the
//! allowed range.
//!
//! Every configuration struct derives `Deserialize` with `deny_unknown_fields` and
//! implements [`Validate`]; [`load`] parses and validates in one go.

use std::fmt;
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;

/// One problem with one field.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldError {
    /// Dotted path of the field, e.g. `tool.mass`.
    pub field: String,
    /// What is wrong and what is allowed.
    pub message: String,
}

/// Why a configuration file could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{file}: cannot read: {source}")]
    Read {
        file: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{file}: {message}")]
    Parse { file: PathBuf, message: String },
    #[error("{file}: {}", format_fields(.errors))]
    Invalid {
        file: PathBuf,
        errors: Vec<FieldError>,
    },
}

fn format_fields(errors: &[FieldError]) -> String {
    errors
        .iter()
        .map(|e| format!("field `{}`: {}", e.field, e.message))
        .collect::<Vec<_>>()
        .join("; ")
}

impl ConfigError {
    /// The field errors, empty for read and parse errors.
    pub fn field_errors(&self) -> &[FieldError] {
        match self {
            ConfigError::Invalid { errors, .. } => errors,
            _ => &[],
        }
    }
}

/// Collects field errors while a configuration validates itself.
#[derive(Debug, Default)]
pub struct Validator {
    prefix: Vec<String>,
    errors: Vec<FieldError>,
}

impl Validator {
    pub fn new() -> Self {
        Self::default()
    }

    fn path(&self, field: &str) -> String {
        let mut parts: Vec<&str> = self.prefix.iter().map(String::as_str).collect();
        if !field.is_empty() {
            parts.push(field);
        }
        parts.join(".")
    }

    /// Validates `inner` with `name` prepended to every field path.
    pub fn nested<T: Validate + ?Sized>(&mut self, name: &str, inner: &T) {
        self.prefix.push(name.to_owned());
        inner.validate(self);
        self.prefix.pop();
    }

    /// Records an error for `field`.
    pub fn error(&mut self, field: &str, message: impl Into<String>) {
        let field = self.path(field);
        self.errors.push(FieldError {
            field,
            message: message.into(),
        });
    }

    /// `value` must be finite and within `[min, max]`.
    pub fn range(&mut self, field: &str, value: f64, min: f64, max: f64, unit: &str) {
        if !value.is_finite() || value < min || value > max {
            let unit = if unit.is_empty() {
                String::new()
            } else {
                format!(" {unit}")
            };
            self.error(
                field,
                format!("{value} is outside the allowed range [{min}, {max}]{unit}"),
            );
        }
    }

    /// Every element of `values` must be finite and within `[min, max]`.
    pub fn range_each(&mut self, field: &str, values: &[f64], min: f64, max: f64, unit: &str) {
        for (i, v) in values.iter().enumerate() {
            self.range(&format!("{field}[{i}]"), *v, min, max, unit);
        }
    }

    pub fn finish(self) -> Vec<FieldError> {
        self.errors
    }
}

/// A configuration that can check its own values.
pub trait Validate {
    fn validate(&self, v: &mut Validator);
}

/// Parses `text` (labelled `file` in errors) and validates it.
pub fn parse<T: DeserializeOwned + Validate>(text: &str, file: &Path) -> Result<T, ConfigError> {
    let value: T = toml::from_str(text).map_err(|e| ConfigError::Parse {
        file: file.to_owned(),
        message: describe_toml_error(&e, text),
    })?;
    let mut v = Validator::new();
    value.validate(&mut v);
    let errors = v.finish();
    if errors.is_empty() {
        Ok(value)
    } else {
        Err(ConfigError::Invalid {
            file: file.to_owned(),
            errors,
        })
    }
}

/// Reads, parses and validates the TOML file at `path`.
pub fn load<T: DeserializeOwned + Validate>(path: &Path) -> Result<T, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
        file: path.to_owned(),
        source,
    })?;
    parse(&text, path)
}

fn describe_toml_error(e: &toml::de::Error, text: &str) -> String {
    let msg = e.message().trim().to_owned();
    match e.span() {
        Some(span) => {
            let line = text[..span.start.min(text.len())].matches('\n').count() + 1;
            format!("line {line}: {msg}")
        }
        None => msg,
    }
}

/// A path from a config file, resolved against the folder of that file.
pub fn resolve_relative(config_file: &Path, path: &Path) -> PathBuf {
    if path.is_absolute() {
        path.to_owned()
    } else {
        config_file
            .parent()
            .unwrap_or_else(|| Path::new("."))
            .join(path)
    }
}

impl fmt::Display for FieldError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "field `{}`: {}", self.field, self.message)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Sample {
        gain: f64,
        inner: Inner,
    }
    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Inner {
        mass: f64,
    }
    impl Validate for Sample {
        fn validate(&self, v: &mut Validator) {
            v.range("gain", self.gain, 0.0, 10.0, "");
            v.nested("inner", &self.inner);
        }
    }
    impl Validate for Inner {
        fn validate(&self, v: &mut Validator) {
            v.range("mass", self.mass, 0.0, 5.0, "kg");
        }
    }

    #[test]
    fn out_of_range_names_file_field_and_range() {
        let err =
            parse::<Sample>("gain = 1.0\n[inner]\nmass = 7.5\n", Path::new("x.toml")).unwrap_err();
        let text = err.to_string();
        assert!(text.contains("x.toml"), "{text}");
        assert!(text.contains("inner.mass"), "{text}");
        assert!(text.contains("[0, 5] kg"), "{text}");
    }

    #[test]
    fn unknown_key_is_an_error_with_its_line() {
        let err = parse::<Sample>(
            "gain = 1.0\nbogus = 2\n[inner]\nmass = 1\n",
            Path::new("y.toml"),
        )
        .unwrap_err();
        let text = err.to_string();
        assert!(
            text.contains("y.toml") && text.contains("bogus") && text.contains("line 2"),
            "{text}"
        );
    }

    #[test]
    fn nan_is_rejected() {
        let err =
            parse::<Sample>("gain = nan\n[inner]\nmass = 1\n", Path::new("z.toml")).unwrap_err();
        assert_eq!(err.field_errors()[0].field, "gain");
    }
}
