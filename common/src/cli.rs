//! Command-line arguments every binary shares, so `sim`, `edge` and `station`
//! are started the same way.

use std::path::PathBuf;

/// Arguments common to every binary of the stack.
#[derive(Debug, Clone, clap::Args)]
pub struct CommonArgs {
    /// Configuration file (TOML). Relative paths inside it resolve against its folder.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,

    /// Robot identifier: the `<robot-id>` in every key expression `debris/<robot-id>/…`.
    #[arg(long, value_name = "ID", default_value = "iiwa14-01")]
    pub robot_id: String,

    /// Zenoh endpoint to connect to, e.g. `tcp/127.0.0.1:7447` (repeatable).
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,

    /// Zenoh endpoint to listen on, e.g. `tls/0.0.0.0:7448` (anything but loopback needs TLS and authentication) (repeatable).
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,

    /// Zenoh configuration file (JSON5), e.g. TLS, authentication and access control
    /// from `config/zenoh/`. `--listen`/`--connect` override its endpoints; relative
    /// certificate and dictionary paths inside it resolve against its folder.
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,

    /// More log output (-v info, -vv debug, -vvv trace).
    #[arg(short, long, action = clap::ArgAction::Count)]
    pub verbose: u8,
}

impl CommonArgs {
    /// The configuration file to read: the one given, else `default` (relative to the
    /// workspace's `config/` folder as found from the current directory).
    pub fn config_path(&self, default: &str) -> PathBuf {
        self.config
            .clone()
            .unwrap_or_else(|| default_config_dir().join(default))
    }
}

/// The `config/` folder: `$DEBRIS_CONFIG_DIR` if set, else `config/` in the current
/// directory or the nearest ancestor that has one.
pub fn default_config_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("DEBRIS_CONFIG_DIR") {
        return PathBuf::from(dir);
    }
    let mut dir = std::env::current_dir().unwrap_or_else(|_| PathBuf::from("."));
    loop {
        let candidate = dir.join("config");
        if candidate.is_dir() {
            return candidate;
        }
        if !dir.pop() {
            return PathBuf::from("config");
        }
    }
}
