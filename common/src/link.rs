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

use thiserror::Error;

use crate::cli::CommonArgs;

/// Loopback, Zenoh's registered port.
pub const DEFAULT_ENDPOINT: &str = "tcp/127.0.0.1:7447";

/// What a binary does when the command line names no endpoint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// The edge: listens on [`DEFAULT_ENDPOINT`].
    Hub,
    /// The simulator and the station: connect to [`DEFAULT_ENDPOINT`].
    Spoke,
}

#[derive(Debug, Error)]
#[error("Zenoh configuration {key} = {value}: {reason}")]
pub struct LinkError {
    pub key: &'static str,
    pub value: String,
    pub reason: String,
}

/// A peer-mode configuration with the endpoints of `args`, or the defaults of
/// `role` when it names none. An endpoint Zenoh cannot parse is an error here,
/// before any session opens.
pub fn peer_config(args: &CommonArgs, role: Role) -> Result<zenoh::Config, LinkError> {
    let default = vec![DEFAULT_ENDPOINT.to_owned()];
    let (listen, connect) = match (args.listen.is_empty() && args.connect.is_empty(), role) {
        (true, Role::Hub) => (default, Vec::new()),
        (true, Role::Spoke) => (Vec::new(), default),
        (false, _) => (args.listen.clone(), args.connect.clone()),
    };
    let mut config = zenoh::Config::default();
    let mut set = |key: &'static str, value: String| {
        config.insert_json5(key, &value).map_err(|e| LinkError {
            key,
            value,
            reason: e.to_string(),
        })
    };
    set("mode", "\"peer\"".to_owned())?;
    set("scouting/multicast/enabled", "false".to_owned())?;
    set("listen/endpoints", json_list(&listen))?;
    set("connect/endpoints", json_list(&connect))?;
    Ok(config)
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
        assert_eq!(e.key, "connect/endpoints");
        assert_eq!(e.value, r#"["127.0.0.1:7447"]"#);
    }
}
