//! The edge's remotely tunable parameters, sans-IO: a registry naming each one by
//! its dotted path in `config/edge.toml` with its unit and allowed range, and
//! [`Params`], the current configuration with a version that every applied set
//! bumps. A set is checked whole (finite, in range, known, once, and the full
//! [`EdgeConfig`] validation on the candidate) and applies all or nothing.
//!
//! Sets persist as an overlay: a TOML file holding only the keys that were set
//! (and the version), applied over `config/edge.toml` on start.
//!
//! Safety limits (`[safety]`) are not remotely tunable, and neither are the
//! state estimate's parameters (velocity filter, F_ext pseudo-inverse damping,
//! cycle gap), which the safety layer relies on: a remote set cannot name them
//! and the cycle's `apply_config` never takes them.

use std::collections::BTreeSet;
use std::fmt;
use std::path::{Path, PathBuf};

use common::config::{FieldError, Validate, Validator};
use serde::Serialize;

use crate::core::config::EdgeConfig;
use crate::core::config::registry::{PARAMS, Param, Value, find};

/// One row of [`Params::list`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ParamEntry {
    pub key: &'static str,
    pub value: f64,
    pub unit: &'static str,
    pub min: f64,
    pub max: f64,
    pub choices: &'static [&'static str],
}

/// Why one key of a set was refused.
#[derive(Debug, Clone, PartialEq)]
pub struct Rejection {
    pub key: String,
    /// As given.
    pub value: String,
    /// The allowed range (min, max, unit); `None` for a key that is not tunable.
    pub allowed: Option<(f64, f64, &'static str)>,
    /// A choice's words, empty for a number.
    pub choices: &'static [&'static str],
    pub reason: String,
}

impl fmt::Display for Rejection {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "`{}` = {}: {}", self.key, self.value, self.reason)?;
        if !self.choices.is_empty() {
            write!(f, " (allowed {})", self.choices.join("|"))?;
        } else if let Some((min, max, unit)) = self.allowed {
            write!(f, " (allowed [{min}, {max}]")?;
            if !unit.is_empty() {
                write!(f, " {unit}")?;
            }
            write!(f, ")")?;
        }
        Ok(())
    }
}

fn join(rejections: &[Rejection]) -> String {
    rejections
        .iter()
        .map(Rejection::to_string)
        .collect::<Vec<_>>()
        .join("; ")
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SetError {
    #[error("the set was made for version {expected}, the parameters are at version {current}")]
    VersionMismatch { expected: u64, current: u64 },
    /// Every refused key, in the order given; nothing was applied.
    #[error("nothing applied: {}", join(.0))]
    Rejected(Vec<Rejection>),
}

#[derive(Debug, thiserror::Error)]
pub enum OverlayError {
    #[error("{file}: cannot read: {source}")]
    Read {
        file: PathBuf,
        source: std::io::Error,
    },
    #[error("{file}: cannot write: {source}")]
    Write {
        file: PathBuf,
        source: std::io::Error,
    },
    #[error("{file}: {message}")]
    Parse { file: PathBuf, message: String },
    #[error("{file}: {}", join(.rejections))]
    Invalid {
        file: PathBuf,
        rejections: Vec<Rejection>,
    },
}

/// The edge's current configuration, its version, and which keys were set (what
/// the overlay keeps).
#[derive(Debug, Clone)]
pub struct Params {
    config: EdgeConfig,
    version: u64,
    set_keys: BTreeSet<&'static str>,
}

impl Params {
    /// Version 0, nothing set; `config` is valid (it was loaded).
    pub fn new(config: EdgeConfig) -> Self {
        Params {
            config,
            version: 0,
            set_keys: BTreeSet::new(),
        }
    }

    pub fn config(&self) -> &EdgeConfig {
        &self.config
    }

    pub fn version(&self) -> u64 {
        self.version
    }

    /// Every tunable parameter with its current value, in registry order.
    pub fn list(&self) -> Vec<ParamEntry> {
        PARAMS
            .iter()
            .map(|p| ParamEntry {
                key: p.key,
                value: p.value(&self.config),
                unit: p.unit,
                min: p.min,
                max: p.max,
                choices: p.choices,
            })
            .collect()
    }

    /// Applies `changes` all or nothing if the parameters are at `if_version`
    /// (any version when `None`); returns the new configuration and version.
    pub fn set(
        &mut self,
        changes: &[(String, Value)],
        if_version: Option<u64>,
    ) -> Result<(EdgeConfig, u64), SetError> {
        if let Some(expected) = if_version
            && expected != self.version
        {
            return Err(SetError::VersionMismatch {
                expected,
                current: self.version,
            });
        }
        self.apply(changes).map_err(SetError::Rejected)?;
        self.version += 1;
        Ok((self.config.clone(), self.version))
    }

    /// The overlay: the keys set so far with their values, and the version.
    pub fn overlay_toml(&self) -> String {
        let mut root = toml::Table::new();
        let version = i64::try_from(self.version).expect("fewer than 2^63 sets");
        root.insert("version".into(), toml::Value::Integer(version));
        for key in &self.set_keys {
            let param = find(key).expect("set keys are registered");
            let value = param.value(&self.config);
            let value = match param.word(value) {
                Some(word) => toml::Value::String(word.into()),
                None => toml::Value::Float(value),
            };
            let mut parts: Vec<&str> = key.split('.').collect();
            let leaf = parts.pop().expect("keys are not empty");
            let mut table = &mut root;
            for part in parts {
                table = table
                    .entry(part)
                    .or_insert_with(|| toml::Value::Table(toml::Table::new()))
                    .as_table_mut()
                    .expect("sections are tables");
            }
            table.insert(leaf.into(), value);
        }
        let body = toml::to_string(&root).expect("a table of numbers and words serializes");
        format!(
            "# Parameters set remotely, applied over edge.toml on start; written by the edge.\n{body}"
        )
    }

    /// Applies an overlay's keys (checked as a set is) and takes its version.
    pub fn apply_overlay(&mut self, text: &str, file: &Path) -> Result<(), OverlayError> {
        let parse_error = |message: String| OverlayError::Parse {
            file: file.to_owned(),
            message,
        };
        let mut root: toml::Table = toml::from_str(text).map_err(|e| parse_error(e.to_string()))?;
        let version = match root.remove("version") {
            Some(toml::Value::Integer(v)) => {
                u64::try_from(v).map_err(|_| parse_error(format!("version {v} is negative")))?
            }
            Some(other) => return Err(parse_error(format!("version {other} is not an integer"))),
            None => return Err(parse_error("no `version`".into())),
        };
        let mut changes = Vec::new();
        let mut rejections = Vec::new();
        flatten(&root, "", &mut changes, &mut rejections);
        // Checked on a copy so the numbers are checked too when some key is not
        // a number, and nothing applies unless all do.
        let mut next = self.clone();
        if let Err(refused) = next.apply(&changes) {
            rejections.extend(refused);
        }
        if !rejections.is_empty() {
            return Err(OverlayError::Invalid {
                file: file.to_owned(),
                rejections,
            });
        }
        next.version = version;
        *self = next;
        Ok(())
    }

    /// Checks `changes` and applies them all, or returns every refused key.
    fn apply(&mut self, changes: &[(String, Value)]) -> Result<(), Vec<Rejection>> {
        let mut rejections = Vec::new();
        let mut accepted: Vec<(&'static Param, f64)> = Vec::new();
        for (i, (key, value)) in changes.iter().enumerate() {
            // A repeated key is named once, at its first place.
            if changes[..i].iter().any(|(k, _)| k == key) {
                continue;
            }
            let param = find(key);
            let duplicate = changes[i + 1..].iter().any(|(k, _)| k == key);
            let reason = match param {
                _ if duplicate => "given more than once".to_string(),
                None if key.starts_with("safety.") => {
                    "safety limits are not remotely tunable".to_string()
                }
                None => "not a tunable parameter".to_string(),
                Some(p) => match p.resolve(value) {
                    Ok(v) => {
                        accepted.push((p, v));
                        continue;
                    }
                    Err(reason) => reason,
                },
            };
            rejections.push(rejection(key, value.to_string(), param, reason));
        }
        let mut candidate = self.config.clone();
        for (p, value) in &accepted {
            p.set_value(&mut candidate, *value);
        }
        let errors = validate(&candidate);
        if !errors.is_empty() {
            // A candidate's error is laid on each key that gives it alone, or, when
            // no key does (two keys that only clash together), on every key.
            let alone: Vec<Vec<FieldError>> = accepted
                .iter()
                .map(|(p, value)| {
                    let mut one = self.config.clone();
                    p.set_value(&mut one, *value);
                    validate(&one)
                })
                .collect();
            let mut reasons = vec![Vec::new(); accepted.len()];
            for e in &errors {
                let causes: Vec<usize> = (0..accepted.len())
                    .filter(|&i| alone[i].iter().any(|a| a.field == e.field))
                    .collect();
                let causes = if causes.is_empty() {
                    (0..accepted.len()).collect()
                } else {
                    causes
                };
                for i in causes {
                    reasons[i].push(if e.field == accepted[i].0.key {
                        e.message.clone()
                    } else {
                        format!("breaks `{}`: {}", e.field, e.message)
                    });
                }
            }
            for ((p, value), reasons) in accepted.iter().zip(reasons) {
                if !reasons.is_empty() {
                    rejections.push(rejection(
                        p.key,
                        p.display(*value),
                        Some(p),
                        reasons.join("; "),
                    ));
                }
            }
        }
        if !rejections.is_empty() {
            rejections.sort_by_key(|r| changes.iter().position(|(k, _)| *k == r.key));
            return Err(rejections);
        }
        self.config = candidate;
        self.set_keys.extend(accepted.iter().map(|(p, _)| p.key));
        Ok(())
    }
}

fn rejection(key: &str, value: String, param: Option<&Param>, reason: String) -> Rejection {
    Rejection {
        key: key.to_string(),
        value,
        allowed: param.map(|p| (p.min, p.max, p.unit)),
        choices: param.map_or(&[], |p| p.choices),
        reason,
    }
}

fn validate(cfg: &EdgeConfig) -> Vec<FieldError> {
    let mut v = Validator::new();
    cfg.validate(&mut v);
    v.finish()
}

/// The overlay's numbers and words as (dotted key, value); anything else is refused.
fn flatten(
    table: &toml::Table,
    prefix: &str,
    out: &mut Vec<(String, Value)>,
    rejections: &mut Vec<Rejection>,
) {
    for (name, value) in table {
        let key = if prefix.is_empty() {
            name.clone()
        } else {
            format!("{prefix}.{name}")
        };
        match value {
            toml::Value::Table(inner) => flatten(inner, &key, out, rejections),
            toml::Value::Float(v) => out.push((key, Value::Number(*v))),
            toml::Value::Integer(v) => out.push((key, Value::Number(*v as f64))),
            toml::Value::String(w) => out.push((key, Value::Word(w.clone()))),
            other => {
                let reason = format!("{other} is not a number or a word");
                rejections.push(rejection(&key, other.to_string(), find(&key), reason));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::config::link::OnLoss;
    use crate::core::config::registry::diff;
    use crate::core::config::tests::sample;

    fn set(key: &str, value: f64) -> (String, Value) {
        (key.to_string(), Value::Number(value))
    }

    fn set_word(key: &str, word: &str) -> (String, Value) {
        (key.to_string(), Value::Word(word.to_string()))
    }

    fn rejected(err: SetError) -> Vec<Rejection> {
        match err {
            SetError::Rejected(r) => r,
            other => panic!("expected rejections, got {other}"),
        }
    }

    #[test]
    fn list_names_every_tunable_key_with_its_value_and_range() {
        let params = Params::new(sample());
        let list = params.list();
        let entry = |key: &str| list.iter().find(|e| e.key == key);
        let alpha = entry("selftune.translation.alpha").expect("alpha is listed");
        assert_eq!((alpha.value, alpha.min, alpha.max), (200000.0, 0.0, 1e9));
        assert_eq!(alpha.unit, "N/(m² s)");
        let speed = entry("fsm.motion.linear_speed").expect("listed");
        assert_eq!((speed.value, speed.min, speed.max), (0.08, 0.01, 1.0));
        for key in [
            "selftune.rotation.dx_max",
            "selftune.translation.bound_rate",
            "selftune.deadband_torque",
            "controller.nullspace.damping",
            "fsm.adjust.contact_force",
            "targets.min_confidence",
        ] {
            assert!(entry(key).is_some(), "{key} is listed");
        }
        assert!(list.iter().all(|e| !e.key.starts_with("safety.")));
        assert!(list.iter().all(|e| e.min <= e.value && e.value <= e.max));
    }

    #[test]
    fn keys_are_the_dotted_paths_of_the_file() {
        let file: toml::Table = toml::from_str(crate::core::config::tests::SAMPLE).expect("toml");
        let cfg = sample();
        for p in PARAMS {
            let mut value = &toml::Value::Table(file.clone());
            for part in p.key.split('.') {
                value = value
                    .get(part)
                    .unwrap_or_else(|| panic!("{} is in the file", p.key));
            }
            let in_file = match value.as_str() {
                Some(word) => p.choices.iter().position(|c| *c == word).map(|i| i as f64),
                None => value.as_float().or(value.as_integer().map(|i| i as f64)),
            };
            assert_eq!(in_file, Some(p.value(&cfg)), "{}", p.key);
        }
    }

    #[test]
    fn a_set_in_range_applies_and_bumps_the_version() {
        let mut params = Params::new(sample());
        let (cfg, version) = params
            .set(
                &[
                    set("selftune.translation.alpha", 250000.0),
                    set("fsm.motion.linear_speed", 0.1),
                ],
                Some(0),
            )
            .expect("in range");
        assert_eq!(version, 1);
        assert_eq!(cfg.selftune.translation.alpha, 250000.0);
        assert_eq!(cfg.fsm.motion.linear_speed, 0.1);
        assert_eq!(params.config(), &cfg);
        let (_, version) = params
            .set(&[set("targets.max_age_s", 2.0)], None)
            .expect("in range");
        assert_eq!(version, 2);
        assert_eq!(params.version(), 2);
    }

    #[test]
    fn every_bad_key_is_named_and_nothing_applies() {
        let mut params = Params::new(sample());
        let before = params.config().clone();
        let err = params
            .set(
                &[
                    set("selftune.translation.alpha", 300000.0),
                    set("selftune.translation.beta", -1.0),
                    set("controller.damping_ratio", f64::NAN),
                    set("selftune.gain", 3.0),
                    set("safety.torque_rate_limit", 10.0),
                    set("fsm.pick.speed", 0.02),
                    set("fsm.pick.speed", 0.03),
                ],
                Some(0),
            )
            .unwrap_err();
        let text = err.to_string();
        let r = rejected(err);
        let keys: Vec<&str> = r.iter().map(|r| r.key.as_str()).collect();
        assert_eq!(
            keys,
            [
                "selftune.translation.beta",
                "controller.damping_ratio",
                "selftune.gain",
                "safety.torque_rate_limit",
                "fsm.pick.speed",
            ]
        );
        assert_eq!(r[0].allowed, Some((0.0, 1e9, "1/(m s)")));
        assert!(r[0].reason.contains("outside"), "{}", r[0].reason);
        assert_eq!(r[1].reason, "not a finite number");
        assert_eq!(r[2].allowed, None);
        assert!(r[3].reason.contains("not remotely tunable"));
        assert!(r[4].reason.contains("more than once"));
        assert!(
            text.contains("`selftune.translation.beta` = -1") && text.contains("[0, 1000000000]"),
            "{text}"
        );
        assert_eq!(params.config(), &before, "nothing applied");
        assert_eq!(params.version(), 0);
    }

    #[test]
    fn cross_field_rules_name_the_keys_that_break_them() {
        let mut params = Params::new(sample());
        // k_min above the default stiffness (100 N/m).
        let r = rejected(
            params
                .set(&[set("selftune.translation.k_min", 150.0)], None)
                .unwrap_err(),
        );
        assert_eq!(r.len(), 1);
        assert_eq!(r[0].key, "selftune.translation.k_min");
        assert!(r[0].reason.contains("default stiffness"), "{}", r[0].reason);
        assert_eq!(r[0].allowed, Some((0.0, 5000.0, "N/m")));
        // Each fine alone, together confirm_lift > lift.
        let r = rejected(
            params
                .set(
                    &[set("fsm.pick.lift", 0.1), set("fsm.pick.confirm_lift", 0.2)],
                    None,
                )
                .unwrap_err(),
        );
        let keys: Vec<&str> = r.iter().map(|r| r.key.as_str()).collect();
        assert_eq!(keys, ["fsm.pick.lift", "fsm.pick.confirm_lift"]);
        assert!(r.iter().all(|r| r.reason.contains("exceeds pick.lift")));
        assert_eq!(params.config(), &sample());
        assert_eq!(params.version(), 0);
        // Raising the default with the bound is consistent.
        params
            .set(
                &[
                    set("selftune.translation.k_min", 150.0),
                    set("controller.stiffness_translational", 150.0),
                ],
                None,
            )
            .expect("consistent");
    }

    #[test]
    fn a_stale_version_is_refused_naming_both() {
        let mut params = Params::new(sample());
        params
            .set(&[set("fsm.hold.duration_s", 0.0)], Some(0))
            .expect("first set");
        let err = params
            .set(&[set("fsm.hold.duration_s", 5.0)], Some(0))
            .unwrap_err();
        assert_eq!(
            err,
            SetError::VersionMismatch {
                expected: 0,
                current: 1
            }
        );
        let text = err.to_string();
        assert!(
            text.contains("version 0") && text.contains("version 1"),
            "{text}"
        );
        assert_eq!(params.config().fsm.hold.duration_s, 0.0);
    }

    #[test]
    fn a_bad_overlay_names_its_file_and_key() {
        let file = Path::new("state/params.toml");
        let mut params = Params::new(sample());
        let err = params
            .apply_overlay(
                "version = 4\n[selftune.translation]\nalpha = -5.0\n[fsm.hold]\nduration_s = \"long\"\n",
                file,
            )
            .unwrap_err();
        let text = err.to_string();
        assert!(
            text.contains("state/params.toml")
                && text.contains("fsm.hold.duration_s")
                && text.contains("not a number")
                && text.contains("selftune.translation.alpha"),
            "{text}"
        );
        let err = params
            .apply_overlay("version = 4\n[selftune.translation]\nalpha = -5.0\n", file)
            .unwrap_err();
        let text = err.to_string();
        assert!(
            text.contains("state/params.toml") && text.contains("selftune.translation.alpha"),
            "{text}"
        );
        let err = params
            .apply_overlay("version = 4\n[safety]\ntorque_rate_limit = 10.0\n", file)
            .unwrap_err();
        assert!(
            err.to_string().contains("safety.torque_rate_limit"),
            "{err}"
        );
        let err = params
            .apply_overlay("[fsm.hold]\nduration_s = 1.0\n", file)
            .unwrap_err();
        assert!(err.to_string().contains("version"), "{err}");
        assert_eq!((params.config(), params.version()), (&sample(), 0));
    }

    #[test]
    fn diff_lists_the_changed_keys() {
        let old = sample();
        let mut new = old.clone();
        new.selftune.rotation.beta = 1.0;
        new.safety.hold_damping = [1.0; 7];
        assert_eq!(
            diff(&old, &new),
            [("selftune.rotation.beta", 20000.0, 1.0)],
            "only tunable keys"
        );
    }

    #[test]
    fn a_policy_is_set_by_its_word_and_persists_as_one() {
        let mut params = Params::new(sample());
        let key = "link.policy.grasped";
        let entry = params
            .list()
            .into_iter()
            .find(|e| e.key == key)
            .expect("listed");
        assert_eq!(entry.choices, ["continue", "hold", "home"]);
        assert_eq!(find(key).unwrap().display(entry.value), "continue");
        params
            .set(&[set_word(key, "home")], None)
            .expect("a word applies");
        assert_eq!(params.config().link.policy.grasped, OnLoss::Home);
        let overlay = params.overlay_toml();
        assert!(overlay.contains("grasped = \"home\""), "{overlay}");
        let mut loaded = Params::new(sample());
        loaded
            .apply_overlay(&overlay, Path::new("params.toml"))
            .expect("reloads");
        assert_eq!(loaded.config().link.policy.grasped, OnLoss::Home);
    }

    #[test]
    fn a_policy_refuses_other_words_and_numbers_naming_its_choices() {
        let mut params = Params::new(sample());
        let r = rejected(
            params
                .set(
                    &[
                        set_word("link.policy.approach", "wait"),
                        set("link.policy.grasped", 1.0),
                        set_word("fsm.pick.speed", "fast"),
                    ],
                    None,
                )
                .unwrap_err(),
        );
        let text: Vec<String> = r.iter().map(Rejection::to_string).collect();
        assert_eq!(
            text,
            [
                "`link.policy.approach` = wait: `wait` is not one of continue|hold|home (allowed continue|hold|home)",
                "`link.policy.grasped` = 1: not one of continue|hold|home (allowed continue|hold|home)",
                "`fsm.pick.speed` = fast: `fast` is not a number (allowed [0.005, 1] m/s)",
            ]
        );
        assert_eq!(params.version(), 0);
        assert_eq!(params.config(), &sample());
    }
}
