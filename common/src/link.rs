//! The Zenoh session configuration every binary builds from the shared command
//! line, so `sim`, `edge` and `station` find each other the same way.
//!
//! Every session is a peer (no router to install) with multicast scouting off:
//! scouting floods the LAN, and sandboxes and CI often have no multicast at all.
//! Peers find each other through endpoints instead. Without `--listen` and
//! `--connect` the edge, the robot site's meeting point, listens on
//! [`DEFAULT_ENDPOINT`] and every other binary connects to it, so the whole
//! stack runs on one machine with no flags. A peer whose endpoint is not up yet
//! keeps retrying in the background (250 ms, backing off to 1 s), so the start
//! order does not matter and a binary runs alone too.
//!
//! Either flag replaces both defaults: across a WAN the edge gets
//! `--zenoh-config config/zenoh/edge-tls.json5 --listen tls/0.0.0.0:7448` and
//! the station `--zenoh-config config/zenoh/station-tls.json5 --connect
//! tls/EDGE-HOST:7448`; tests give one side a free loopback port with
//! `--listen` and the other `--connect`.
//!
//! Secure by default: a listener other hosts can reach (any address but
//! loopback) needs TLS and authentication, else the configuration is refused
//! before a session opens ([`unprotected_listeners`] is the rule). The edge's
//! `--insecure` lets such listeners through ([`Exposure::Allow`]); the station
//! and the simulator only connect by default and have no such flag.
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

use std::fmt;
use std::net::IpAddr;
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
    /// Listeners other hosts reach without TLS and authentication, refused by
    /// the secure default.
    #[error("{}", refusal(*.role, .listeners))]
    Unprotected {
        role: Role,
        listeners: Vec<Unprotected>,
    },
}

/// Whether a binary may listen where other hosts reach it unprotected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Exposure {
    /// The secure default: such a listener is an error.
    #[default]
    Refuse,
    /// `--insecure`: such listeners pass, and the binary warns about each.
    Allow,
}

/// A listener other hosts can reach that lacks encryption, authentication or both.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Unprotected {
    /// As the configuration names it.
    pub endpoint: String,
    /// Not a `tls/` or `quic/` endpoint: the traffic goes in clear.
    pub no_tls: bool,
    /// No mutual TLS, no user/password dictionary and no access control that
    /// denies by default: any peer that reaches it is served.
    pub no_authentication: bool,
}

impl fmt::Display for Unprotected {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let missing: Vec<&str> = [
            (self.no_tls, "no TLS"),
            (
                self.no_authentication,
                "no authentication or access control",
            ),
        ]
        .into_iter()
        .filter_map(|(lacks, what)| lacks.then_some(what))
        .collect();
        write!(f, "{}: {}", self.endpoint, missing.join(", "))
    }
}

/// What to do about `listeners`, for the binary of `role`.
fn refusal(role: Role, listeners: &[Unprotected]) -> String {
    let mut text =
        String::from("refusing to listen where other hosts can reach this process unprotected:");
    for listener in listeners {
        text.push_str(&format!("\n  {listener}"));
    }
    text.push_str(
        "\nA listener beyond loopback needs TLS (a tls/ or quic/ endpoint) and authentication: \
         mutual TLS (transport/link/tls/enable_mtls with a root_ca_certificate), a user/password \
         dictionary (transport/auth/usrpwd/dictionary_file) or access control that denies by \
         default (access_control/enabled with default_permission \"deny\").\nFix: ",
    );
    text.push_str(match role {
        Role::Hub => {
            "--zenoh-config config/zenoh/edge-tls.json5 with --listen tls/0.0.0.0:7448 (mutual \
             TLS and access control; make certificates with config/zenoh/make-test-certs.sh, see \
             docs/security.md); or listen on loopback, e.g. --listen tcp/127.0.0.1:7447; or, on \
             a network you trust, --insecure."
        }
        Role::Spoke => {
            "listen on loopback, e.g. --listen tcp/127.0.0.1:7447, or only --connect; or give \
             --zenoh-config a file with a TLS listener and authentication, as \
             config/zenoh/edge-tls.json5 has (see docs/security.md)."
        }
    });
    text
}

/// The configuration of `args`: its `--zenoh-config` file, else Zenoh's
/// defaults, completed as described in the module documentation. An endpoint
/// Zenoh cannot parse, and a listener [`unprotected_listeners`] finds, are
/// errors here, before any session opens.
pub fn peer_config(args: &CommonArgs, role: Role) -> Result<zenoh::Config, LinkError> {
    checked_config(args, role, Exposure::Refuse).map(|(config, _)| config)
}

/// [`peer_config`] with the secure default as `exposure` says; with
/// [`Exposure::Allow`] also the unprotected listeners it let through, for the
/// binary to warn about.
pub fn checked_config(
    args: &CommonArgs,
    role: Role,
    exposure: Exposure,
) -> Result<(zenoh::Config, Vec<Unprotected>), LinkError> {
    let config = completed_config(args, role)?;
    let let_through = secure_default(&config, role, exposure)?;
    Ok((config, let_through))
}

/// The secure default over a final configuration: `Err` naming every
/// unprotected listener, unless `exposure` allows them; then `Ok` with them.
pub fn secure_default(
    config: &zenoh::Config,
    role: Role,
    exposure: Exposure,
) -> Result<Vec<Unprotected>, LinkError> {
    let listeners = unprotected_listeners(config);
    if listeners.is_empty() || exposure == Exposure::Allow {
        Ok(listeners)
    } else {
        Err(LinkError::Unprotected { role, listeners })
    }
}

/// The listen endpoints of `config` (for its mode) that other hosts can reach
/// without both encryption and authentication.
///
/// Only processes on this machine reach a listener on a loopback address
/// (127.0.0.0/8, `::1`, `localhost`) or a Unix socket; every other one (the
/// unspecified `0.0.0.0` and `[::]`, LAN and WAN addresses, host names) needs
/// - encryption: a `tls/` or `quic/` endpoint, and
/// - authentication, one of: mutual TLS on that endpoint
///   (`transport/link/tls/enable_mtls` true and a `root_ca_certificate` or
///   `root_ca_certificate_base64` to verify clients with; the endpoint's own
///   `#enable_mtls=…;root_ca_certificate_file=…` overrides, as in Zenoh), a
///   user/password dictionary (`transport/auth/usrpwd/dictionary_file`), or
///   access control (`access_control/enabled` with `default_permission`
///   `"deny"`: a peer no rule admits gets nothing).
pub fn unprotected_listeners(config: &zenoh::Config) -> Vec<Unprotected> {
    let set = |key| !json(config, key).is_null();
    let dictionary = set("transport/auth/usrpwd/dictionary_file");
    let denies_by_default = json(config, "access_control/enabled") == true
        && json(config, "access_control/default_permission") == "deny";
    let file_mtls = json(config, "transport/link/tls/enable_mtls") == true;
    let file_root_ca = set("transport/link/tls/root_ca_certificate")
        || set("transport/link/tls/root_ca_certificate_base64");
    listen_endpoints(config)
        .into_iter()
        .filter_map(|endpoint| {
            let parts = EndpointParts::of(&endpoint);
            if parts.only_this_machine() {
                return None;
            }
            let tls = matches!(parts.protocol, "tls" | "quic");
            let mtls = tls
                && parts
                    .setting("enable_mtls")
                    .map_or(file_mtls, |v| v.eq_ignore_ascii_case("true"))
                && (file_root_ca
                    || [
                        "root_ca_certificate_file",
                        "root_ca_certificate_raw",
                        "root_ca_certificate_base64",
                    ]
                    .iter()
                    .any(|key| parts.setting(key).is_some()));
            let authenticated = mtls || dictionary || denies_by_default;
            (!(tls && authenticated)).then(|| Unprotected {
                no_tls: !tls,
                no_authentication: !authenticated,
                endpoint,
            })
        })
        .collect()
}

/// `listen/endpoints`, or its list for the configuration's mode.
fn listen_endpoints(config: &zenoh::Config) -> Vec<String> {
    let listed = match json(config, "listen/endpoints") {
        serde_json::Value::Object(by_mode) => {
            let mode = json(config, "mode");
            by_mode
                .get(mode.as_str().unwrap_or("peer"))
                .cloned()
                .unwrap_or_default()
        }
        list => list,
    };
    listed
        .as_array()
        .map(|list| {
            list.iter()
                .filter_map(|e| e.as_str().map(str::to_owned))
                .collect()
        })
        .unwrap_or_default()
}

/// A Zenoh endpoint, `protocol/address?metadata#key=value;…`, taken apart.
struct EndpointParts<'a> {
    protocol: &'a str,
    address: &'a str,
    settings: &'a str,
}

impl<'a> EndpointParts<'a> {
    fn of(endpoint: &'a str) -> Self {
        let (locator, settings) = endpoint.split_once('#').unwrap_or((endpoint, ""));
        let locator = locator.split_once('?').map_or(locator, |(l, _)| l);
        let (protocol, address) = locator.split_once('/').unwrap_or(("", locator));
        EndpointParts {
            protocol,
            address,
            settings,
        }
    }

    fn setting(&self, key: &str) -> Option<&'a str> {
        self.settings
            .split(';')
            .filter_map(|pair| pair.split_once('='))
            .find_map(|(k, v)| (k == key).then_some(v))
    }

    /// A loopback address, `localhost`, or a Unix socket.
    fn only_this_machine(&self) -> bool {
        if matches!(self.protocol, "unixsock-stream" | "unixpipe") {
            return true;
        }
        let host = match self.address.strip_prefix('[') {
            Some(bracketed) => bracketed.split_once(']').map_or(bracketed, |(h, _)| h),
            None => self
                .address
                .rsplit_once(':')
                .map_or(self.address, |(h, _)| h),
        };
        match host.parse::<IpAddr>() {
            Ok(ip) => ip.to_canonical().is_loopback(),
            Err(_) => host.eq_ignore_ascii_case("localhost"),
        }
    }
}

/// Zenoh's timing where the file leaves Zenoh's defaults (a 10 s lease, retries
/// backing off from 1 s to 4 s). The link monitors judge LOST within about a
/// second; a session that carried nothing, not even a keep-alive, for 5 s is
/// closed so that a fresh one is tried instead: after a long outage a real TCP
/// connection sits in its retransmission back-off (doubling from 200 ms, several
/// seconds by then) while a new connection tried every second or faster
/// resumes at the first attempt after the link returns.
const SESSION_TIMING: [(&str, &str); 3] = [
    ("transport/link/tx/lease", "5000"),
    ("transport/link/tx/keep_alive", "4"),
    (
        "connect/retry",
        "{ period_init_ms: 250, period_max_ms: 1000, period_increase_factor: 2 }",
    ),
];

/// [`peer_config`] before the secure default.
fn completed_config(args: &CommonArgs, role: Role) -> Result<zenoh::Config, LinkError> {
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
    let timing_left: Vec<_> = SESSION_TIMING
        .into_iter()
        .filter(|(key, _)| left(&config, key))
        .collect();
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
    for (key, value) in timing_left {
        set(key, value.to_owned())?;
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
    fn sessions_time_out_and_retry_faster_than_zenohs_defaults_unless_the_file_says() {
        let spoke = config(&[], Role::Spoke).unwrap();
        assert_eq!(get(&spoke, "transport/link/tx/lease"), 5000);
        assert_eq!(get(&spoke, "connect/retry")["period_max_ms"], 1000);
        let file = zenoh_file(
            "lease.json5",
            "{ transport: { link: { tx: { lease: 20000 } } } }",
        );
        let path = file.to_str().unwrap();
        let own = config(&["--zenoh-config", path], Role::Spoke).unwrap();
        assert_eq!(get(&own, "transport/link/tx/lease"), 20000);
        assert_eq!(get(&own, "connect/retry")["period_init_ms"], 250);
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

    /// The configuration the secure default sees: `file` (JSON5) as the
    /// `--zenoh-config`, then `args`.
    fn listening(name: &str, file: &str, args: &[&str], role: Role) -> zenoh::Config {
        let path = zenoh_file(name, file);
        let mut all = vec!["--zenoh-config", path.to_str().unwrap()];
        all.extend_from_slice(args);
        let cli = Cli::try_parse_from(std::iter::once("test").chain(all)).expect("arguments");
        let c = completed_config(&cli.common, role).expect("Zenoh takes the configuration");
        std::fs::remove_dir_all(path.parent().unwrap()).unwrap();
        c
    }

    const NO_SECURITY: &str = "{}";
    const USRPWD: &str =
        r#"{ transport: { auth: { usrpwd: { dictionary_file: "/etc/zenoh/users.txt" } } } }"#;
    const TLS_ONLY: &str = r#"{ transport: { link: { tls: {
        listen_certificate: "/etc/edge.pem", listen_private_key: "/etc/edge-key.pem",
    } } } }"#;
    const MTLS: &str = r#"{ transport: { link: { tls: {
        root_ca_certificate: "/etc/ca.pem", enable_mtls: true,
        listen_certificate: "/etc/edge.pem", listen_private_key: "/etc/edge-key.pem",
    } } } }"#;

    /// The unprotected listeners of `file` listening on `listen`.
    fn unprotected(file: &str, listen: &str) -> Vec<Unprotected> {
        // Tests run side by side: each file gets a folder of its own.
        static FILES: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let n = FILES.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let name = format!("unprotected-{n}");
        unprotected_listeners(&listening(&name, file, &["--listen", listen], Role::Hub))
    }

    #[test]
    fn loopback_listeners_need_no_protection() {
        for listen in [
            "tcp/127.0.0.1:7447",
            "tcp/127.8.9.10:7447",
            "tcp/[::1]:7447",
            "tcp/[::ffff:127.0.0.1]:7447",
            "tcp/localhost:7447",
            "tcp/LOCALHOST:7447",
        ] {
            assert_eq!(unprotected(NO_SECURITY, listen), [], "{listen}");
        }
        assert_eq!(
            unprotected_listeners(&config(&[], Role::Hub).unwrap()),
            [],
            "the edge's default"
        );
    }

    #[test]
    fn plain_tcp_beyond_loopback_is_unprotected() {
        for listen in [
            "tcp/0.0.0.0:7447",
            "tcp/[::]:7447",
            "tcp/192.168.1.20:7447",
            "tcp/[::ffff:10.0.0.2]:7447",
            "tcp/edge.example.org:7447",
        ] {
            assert_eq!(
                unprotected(NO_SECURITY, listen),
                [Unprotected {
                    endpoint: listen.to_owned(),
                    no_tls: true,
                    no_authentication: true,
                }],
                "{listen}"
            );
        }
        // A password on a link in clear still exposes all the traffic.
        let tcp = unprotected(USRPWD, "tcp/0.0.0.0:7447");
        assert!(tcp[0].no_tls && !tcp[0].no_authentication, "{tcp:?}");
    }

    #[test]
    fn tls_beyond_loopback_needs_authentication_too() {
        let tls = "tls/0.0.0.0:7448";
        let alone = unprotected(TLS_ONLY, tls);
        assert!(!alone[0].no_tls && alone[0].no_authentication, "{alone:?}");
        assert_eq!(unprotected(USRPWD, tls), []);
        assert_eq!(unprotected(MTLS, tls), []);
        assert_eq!(unprotected(MTLS, "quic/0.0.0.0:7448"), []);
        // mTLS without a CA to verify clients with does not authenticate them.
        let no_ca = MTLS.replace(r#"root_ca_certificate: "/etc/ca.pem","#, "");
        assert!(unprotected(&no_ca, tls)[0].no_authentication);
        // The endpoint's own settings override the file's, as in Zenoh.
        assert!(unprotected(MTLS, "tls/0.0.0.0:7448#enable_mtls=false")[0].no_authentication);
        assert_eq!(
            unprotected(
                TLS_ONLY,
                "tls/0.0.0.0:7448#enable_mtls=true;root_ca_certificate_file=/etc/ca.pem"
            ),
            []
        );
    }

    #[test]
    fn access_control_counts_only_when_it_denies_by_default() {
        let acl = |permission: &str| {
            format!(
                r#"{{ transport: {{ link: {{ tls: {{ listen_certificate: "/etc/e.pem", listen_private_key: "/etc/k.pem" }} }} }},
                    access_control: {{ enabled: true, default_permission: "{permission}" }} }}"#
            )
        };
        assert_eq!(unprotected(&acl("deny"), "tls/0.0.0.0:7448"), []);
        assert!(unprotected(&acl("allow"), "tls/0.0.0.0:7448")[0].no_authentication);
    }

    #[test]
    fn the_listen_list_of_the_configurations_mode_is_checked() {
        let file = r#"{ mode: "peer", listen: { endpoints: {
            router: ["tcp/0.0.0.0:7447"], peer: ["tcp/127.0.0.1:7447", "tcp/10.1.2.3:7447"],
        } } }"#;
        let c = listening("by-mode", file, &[], Role::Hub);
        let found: Vec<String> = unprotected_listeners(&c)
            .into_iter()
            .map(|u| u.endpoint)
            .collect();
        assert_eq!(found, ["tcp/10.1.2.3:7447"]);
    }

    #[test]
    fn the_secure_default_refuses_unless_insecure() {
        let c = listening(
            "refuse",
            NO_SECURITY,
            &["--listen", "tcp/0.0.0.0:7447"],
            Role::Hub,
        );
        let e = secure_default(&c, Role::Hub, Exposure::Refuse).unwrap_err();
        let text = e.to_string();
        for needed in [
            "tcp/0.0.0.0:7447: no TLS, no authentication or access control",
            "config/zenoh/edge-tls.json5",
            "--insecure",
            "tcp/127.0.0.1",
        ] {
            assert!(text.contains(needed), "{needed:?} not in {text}");
        }
        let let_through = secure_default(&c, Role::Hub, Exposure::Allow).unwrap();
        assert_eq!(let_through[0].endpoint, "tcp/0.0.0.0:7447");
        let secured = listening(
            "secured",
            MTLS,
            &["--listen", "tls/0.0.0.0:7448"],
            Role::Hub,
        );
        assert_eq!(
            secure_default(&secured, Role::Hub, Exposure::Refuse).unwrap(),
            []
        );
        // A spoke has no --insecure to point to.
        let spoke = secure_default(&c, Role::Spoke, Exposure::Refuse).unwrap_err();
        assert!(!spoke.to_string().contains("--insecure"), "{spoke}");
    }

    /// The WAN command of docs/security.md passes with the TLS sample; the
    /// user/password sample beyond loopback lacks TLS.
    #[test]
    fn the_samples_secure_a_listener_on_every_interface_only_over_tls() {
        let sample = |name: &str, listen: &[&str]| {
            let path = Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../config/zenoh")
                .join(name);
            let mut args = vec!["--zenoh-config", path.to_str().unwrap()];
            for endpoint in listen {
                args.extend(["--listen", endpoint]);
            }
            config(&args, Role::Hub)
        };
        let tls = sample(
            "edge-tls.json5",
            &["tls/0.0.0.0:7448", "tcp/127.0.0.1:7447"],
        );
        assert!(tls.is_ok(), "{:?}", tls.err());
        let e = sample("edge-usrpwd.json5", &["tcp/0.0.0.0:7447"]).unwrap_err();
        assert!(
            matches!(&e, LinkError::Unprotected { listeners, .. }
                if listeners[0].no_tls && !listeners[0].no_authentication),
            "{e}"
        );
        assert!(sample("edge-usrpwd.json5", &["tcp/127.0.0.1:7447"]).is_ok());
    }

    #[test]
    fn peer_config_applies_the_secure_default() {
        let e = config(&["--listen", "tcp/0.0.0.0:7447"], Role::Spoke).unwrap_err();
        assert!(
            matches!(
                &e,
                LinkError::Unprotected {
                    role: Role::Spoke,
                    ..
                }
            ),
            "{e}"
        );
        assert!(config(&["--connect", "tcp/10.0.0.2:7447"], Role::Spoke).is_ok());
        let cli = Cli::try_parse_from(["test", "--listen", "tcp/0.0.0.0:7447"]).unwrap();
        let (_, let_through) = checked_config(&cli.common, Role::Hub, Exposure::Allow).unwrap();
        assert_eq!(let_through.len(), 1);
    }
}
