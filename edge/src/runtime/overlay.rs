//! The parameter overlay file: the remotely set parameters, kept across restarts.

use std::io::Write;
use std::path::Path;

use crate::core::params::{OverlayError, Params};

/// Reads and applies the overlay at `path`; a missing file is an empty overlay
/// (nothing has been set yet).
pub fn load(params: &mut Params, path: &Path) -> Result<(), OverlayError> {
    match std::fs::read_to_string(path) {
        Ok(text) => params.apply_overlay(&text, path),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(source) => Err(OverlayError::Read {
            file: path.to_owned(),
            source,
        }),
    }
}

/// Writes the overlay atomically: a temporary file beside `path`, synced, then
/// renamed over it, so a crash leaves the old overlay or the new one.
pub fn save(params: &Params, path: &Path) -> Result<(), OverlayError> {
    let write_error = |source| OverlayError::Write {
        file: path.to_owned(),
        source,
    };
    let name = path.file_name().unwrap_or_default().to_string_lossy();
    let temp = path.with_file_name(format!(".{name}.tmp"));
    let mut file = std::fs::File::create(&temp).map_err(write_error)?;
    file.write_all(params.overlay_toml().as_bytes())
        .and_then(|()| file.sync_all())
        .map_err(write_error)?;
    std::fs::rename(&temp, path).map_err(write_error)
}

#[cfg(test)]
mod tests {
    use std::path::PathBuf;

    use super::*;
    use crate::core::config::registry::Value;
    use crate::core::config::tests::sample;

    fn set(key: &str, value: f64) -> (String, Value) {
        (key.to_string(), Value::Number(value))
    }

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("edge-overlay-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("scratch folder");
        dir
    }

    #[test]
    fn the_overlay_round_trips_with_only_the_set_keys() {
        let dir = scratch("round-trip");
        let path = dir.join("params.toml");
        let mut params = Params::new(sample());
        params
            .set(
                &[
                    set("selftune.translation.alpha", 123456.789),
                    set("selftune.rotation.k_max", 120.0),
                ],
                None,
            )
            .expect("in range");
        params
            .set(&[set("fsm.motion.linear_speed", 0.1 + 0.07)], None)
            .expect("in range");
        save(&params, &path).expect("saved");
        let text = std::fs::read_to_string(&path).expect("written");
        assert!(text.contains("[selftune.translation]"), "{text}");
        assert!(!text.contains("beta") && !text.contains("safety"), "{text}");
        assert_eq!(
            std::fs::read_dir(&dir).expect("dir").count(),
            1,
            "no temp left"
        );

        let mut loaded = Params::new(sample());
        load(&mut loaded, &path).expect("loads");
        assert_eq!(loaded.config(), params.config(), "values exact");
        assert_eq!(loaded.version(), 2);
        assert_eq!(loaded.overlay_toml(), params.overlay_toml());

        let mut fresh = Params::new(sample());
        load(&mut fresh, &dir.join("none-yet.toml")).expect("a missing overlay is empty");
        assert_eq!((fresh.config(), fresh.version()), (&sample(), 0));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
