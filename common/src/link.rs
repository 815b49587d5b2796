//! The Zenoh session configuration every binary builds from the shared command
//! line, so `sim`, `edge` and `station` find each other the same way.
//!
//! Every session is a peer (no router to install) with multicast scouting off:
//! scouting floods the LAN, and sandboxes and CI often have no multicast at all.
//! Peers find each other through endpoints instead. Without `--listen` and
//! `--connect` the edge, the robot site's meeting point, listens on
//! [`DEFAULT_ENDPOINT`] and every other binary connects to it, so the whole
//! stack runs on one machine with no flags. A peer whose endpoint is not up yet
//! keeps retrying in the background (1 s, backing off to 4 s), so the start
//! order does not matter and a binary runs alone too.
//!
//! Either flag replaces both defaults: across a WAN the edge gets
//! `--listen tcp/0.0.0.0:7447` and the station `--connect tcp/EDGE-HOST:7447`;
//! tests give one side a free loopback port with `--listen` and the other
//! `--connect`.
//!
//! `--zenoh-config FILE` (JSON5, e.g. the TLS, user/password and access-control
//! samples in `config/zenoh/`) is the base the defaults above fill in. Each
//! setting comes from, first to last: `--listen`/`--connect` (which replace the
//! file's endpoints, listen and connect together), the file, the defaults above
//! (for `mode`, `scouting/multicast/enabled` and the endpoints, each only where
//! the file leaves Zenoh's own default; a file that names only listen or only
//! connect endpoints gets an empty list for the other). Zenoh opens certificate and dictionary files
//! relative to the working directory; relative paths in [`FILE_SETTINGS`] are
//! made absolute against the file's folder instead, as in every other
//! configuration file of the stack.

use std::path::{Path, PathBuf};

use thiserror::Error;

use crate::cli::CommonArgs;

/// Loopback, Zenoh's registered port.
pub const DEFAULT_ENDPOINT: &str = "tcp/127.0.0.1:7447";

/// The settings of a Zenoh configuration file that name files.
pub const FILE_SETTINGS: [&str; 6] = [
    "transport/link/tls/root_ca_certificate",
    "transport/link/tls/listen_certificate",
    "transport/link/tls/listen_private_key",
    "transport/link/tls/connect_certificate",
    "transport/link/tls/connect_private_key",
    "transport/auth/usrpwd/dictionary_file",
];

/// What a binary does when the command line names no endpoint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// The edge: listens on [`DEFAULT_ENDPOINT`].
    Hub,
    /// The simulator and the station: connect to [`DEFAULT_ENDPOINT`].
    Spoke,
}

#[derive(Debug, Error)]
pub enum LinkError {
    /// The `--zenoh-config` file cannot be read, or Zenoh refuses its content.
    #[error("Zenoh configuration file {}: {reason}", path.display())]
    File { path: PathBuf, reason: String },
    /// A setting from the command line or the defaults that Zenoh refuses.
    #[error("Zenoh configuration {key} = {value}: {reason}")]
    Setting {
        key: &'static str,
        value: String,
        reason: String,
    },
}

/// The configuration of `args`: its `--zenoh-config` file, else Zenoh's
/// defaults, completed as described in the module documentation. An endpoint
/// Zenoh cannot parse is an error here, before any session opens.
pub fn peer_config(args: &CommonArgs, role: Role) -> Result<zenoh::Config, LinkError> {
    let mut config = match &args.zenoh_config {
        Some(path) => from_file(path)?,
        None => zenoh::Config::default(),
    };
    let zenoh_default = zenoh::Config::default();
    let left = |config: &zenoh::Config, key| json(config, key) == json(&zenoh_default, key);
    let listen_left = left(&config, "listen/endpoints");
    let connect_left = left(&config, "connect/endpoints");
    let default = vec![DEFAULT_ENDPOINT.to_owned()];
    let (listen, connect) = if !(args.listen.is_empty() && args.connect.is_empty()) {
        (Some(args.listen.clone()), Some(args.connect.clone()))
    } else if listen_left && connect_left {
        match role {
            Role::Hub => (Some(default), Some(Vec::new())),
            Role::Spoke => (Some(Vec::new()), Some(default)),
        }
    } else {
        // The file names the endpoints: the list it leaves out is empty, not
        // Zenoh's default (a listener on every interface).
        (listen_left.then(Vec::new), connect_left.then(Vec::new))
    };
    let mode_left = left(&config, "mode");
    let scouting_left = left(&config, "scouting/multicast/enabled");
    let mut set = |key: &'static str, value: String| {
        config
            .insert_json5(key, &value)
            .map_err(|e| LinkError::Setting {
                key,
                value,
                reason: e.to_string(),
            })
    };
    if mode_left {
        set("mode", "\"peer\"".to_owned())?;
    }
    if scouting_left {
        set("scouting/multicast/enabled", "false".to_owned())?;
    }
    if let Some(listen) = listen {
        set("listen/endpoints", json_list(&listen))?;
    }
    if let Some(connect) = connect {
        set("connect/endpoints", json_list(&connect))?;
    }
    Ok(config)
}

/// The file's configuration with the relative paths of [`FILE_SETTINGS`]
/// resolved against the file's folder.
fn from_file(path: &Path) -> Result<zenoh::Config, LinkError> {
    let fail = |reason: String| LinkError::File {
        path: path.to_owned(),
        reason,
    };
    let mut config = zenoh::Config::from_file(path).map_err(|e| fail(e.to_string()))?;
    let folder = path.parent().unwrap_or(Path::new(""));
    for key in FILE_SETTINGS {
        let Some(file) = json(&config, key).as_str().map(PathBuf::from) else {
            continue;
        };
        if file.is_absolute() {
            continue;
        }
        let resolved = std::path::absolute(folder.join(&file))
            .map_err(|e| fail(format!("{key} = {}: {e}", file.display())))?;
        let value = resolved
            .to_str()
            .ok_or_else(|| fail(format!("{key}: {} is not UTF-8", resolved.display())))?;
        config
            .insert_json5(key, &serde_json::Value::from(value).to_string())
            .map_err(|e| fail(format!("{key} = {value}: {e}")))?;
    }
    Ok(config)
}

/// The setting at `key` as JSON; null where the configuration has no such key.
fn json(config: &zenoh::Config, key: &str) -> serde_json::Value {
    config
        .get_json(key)
        .ok()
        .and_then(|text| serde_json::from_str(&text).ok())
        .unwrap_or(serde_json::Value::Null)
}

fn json_list(items: &[String]) -> String {
    serde_json::Value::from(items.to_vec()).to_string()
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        common: CommonArgs,
    }

    fn config(args: &[&str], role: Role) -> Result<zenoh::Config, LinkError> {
        let cli = Cli::try_parse_from(std::iter::once("test").chain(args.iter().copied()))
            .expect("arguments parse");
        peer_config(&cli.common, role)
    }

    fn get(config: &zenoh::Config, key: &str) -> serde_json::Value {
        serde_json::from_str(&config.get_json(key).expect("key exists")).expect("JSON")
    }

    #[test]
    fn without_flags_the_hub_listens_and_spokes_connect_on_loopback() {
        let hub = config(&[], Role::Hub).unwrap();
        assert_eq!(get(&hub, "mode"), "peer");
        assert_eq!(get(&hub, "scouting/multicast/enabled"), false);
        assert_eq!(
            get(&hub, "listen/endpoints"),
            serde_json::json!(["tcp/127.0.0.1:7447"])
        );
        assert_eq!(get(&hub, "connect/endpoints"), serde_json::json!([]));
        let spoke = config(&[], Role::Spoke).unwrap();
        assert_eq!(get(&spoke, "listen/endpoints"), serde_json::json!([]));
        assert_eq!(
            get(&spoke, "connect/endpoints"),
            serde_json::json!(["tcp/127.0.0.1:7447"])
        );
    }

    #[test]
    fn flags_replace_both_defaults() {
        let c = config(
            &[
                "--listen",
                "tcp/127.0.0.1:17001",
                "--listen",
                "tcp/127.0.0.1:17002",
            ],
            Role::Spoke,
        )
        .unwrap();
        assert_eq!(
            get(&c, "listen/endpoints"),
            serde_json::json!(["tcp/127.0.0.1:17001", "tcp/127.0.0.1:17002"])
        );
        assert_eq!(get(&c, "connect/endpoints"), serde_json::json!([]));
        let c = config(&["--connect", "tcp/10.0.0.2:7447"], Role::Hub).unwrap();
        assert_eq!(get(&c, "listen/endpoints"), serde_json::json!([]));
        assert_eq!(
            get(&c, "connect/endpoints"),
            serde_json::json!(["tcp/10.0.0.2:7447"])
        );
    }

    #[test]
    fn an_endpoint_zenoh_cannot_parse_is_refused() {
        let e = config(&["--connect", "127.0.0.1:7447"], Role::Spoke).unwrap_err();
        let LinkError::Setting { key, value, .. } = e else {
            panic!("not a setting error: {e}");
        };
        assert_eq!(key, "connect/endpoints");
        assert_eq!(value, r#"["127.0.0.1:7447"]"#);
    }

    /// A Zenoh configuration file in a fresh folder of its own.
    fn zenoh_file(name: &str, text: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("link-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temporary folder");
        let path = dir.join("zenoh.json5");
        std::fs::write(&path, text).expect("write the file");
        path
    }

    const TLS_FILE: &str = r#"{
        connect: { endpoints: ["tls/127.0.0.1:7448"] },
        scouting: { multicast: { enabled: true } },
        transport: { link: { tls: {
            root_ca_certificate: "certs/ca.pem",
            connect_certificate: "/etc/station.pem",
        } } },
    }"#;

    #[test]
    fn the_file_is_the_base_and_role_defaults_fill_only_what_it_leaves() {
        let path = zenoh_file("base", TLS_FILE);
        let c = config(&["--zenoh-config", path.to_str().unwrap()], Role::Hub).unwrap();
        assert_eq!(get(&c, "mode"), "peer");
        assert_eq!(get(&c, "scouting/multicast/enabled"), true);
        assert_eq!(
            get(&c, "connect/endpoints"),
            serde_json::json!(["tls/127.0.0.1:7448"])
        );
        assert_eq!(get(&c, "listen/endpoints"), serde_json::json!([]));
        let folder = path.parent().unwrap();
        assert_eq!(
            get(&c, "transport/link/tls/root_ca_certificate"),
            folder.join("certs/ca.pem").to_str().unwrap()
        );
        assert_eq!(
            get(&c, "transport/link/tls/connect_certificate"),
            "/etc/station.pem"
        );
        std::fs::remove_dir_all(folder).unwrap();
    }

    #[test]
    fn flags_replace_the_files_endpoints() {
        let path = zenoh_file("flags", TLS_FILE);
        let c = config(
            &[
                "--zenoh-config",
                path.to_str().unwrap(),
                "--listen",
                "tls/127.0.0.1:17003",
            ],
            Role::Spoke,
        )
        .unwrap();
        assert_eq!(
            get(&c, "listen/endpoints"),
            serde_json::json!(["tls/127.0.0.1:17003"])
        );
        assert_eq!(get(&c, "connect/endpoints"), serde_json::json!([]));
        std::fs::remove_dir_all(path.parent().unwrap()).unwrap();
    }

    #[test]
    fn errors_name_the_file() {
        let missing = std::env::temp_dir().join("no-such-folder/zenoh.json5");
        let e = config(&["--zenoh-config", missing.to_str().unwrap()], Role::Hub).unwrap_err();
        assert!(
            matches!(&e, LinkError::File { path, .. } if *path == missing),
            "{e}"
        );
        assert!(e.to_string().contains(missing.to_str().unwrap()), "{e}");
        let path = zenoh_file("invalid", "{ mode: \"satellite\" }");
        let e = config(&["--zenoh-config", path.to_str().unwrap()], Role::Hub).unwrap_err();
        assert!(
            matches!(&e, LinkError::File { path: p, .. } if *p == path),
            "{e}"
        );
        std::fs::remove_dir_all(path.parent().unwrap()).unwrap();
    }
}
