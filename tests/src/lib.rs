//! Helpers for system tests that start the real `sim` and `edge` binaries on
//! loopback: building and locating them, free ports, scratch folders, and
//! processes that are killed when the test lets go of them. Every wait has a
//! timeout.

pub mod eval;
pub mod matrix;

use std::net::{TcpListener, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use serde_json::Value;

/// The workspace root (this package sits one folder below it).
pub fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("the tests package sits inside the workspace")
        .to_path_buf()
}

pub fn config_dir() -> PathBuf {
    workspace().join("config")
}

/// The running binary's profile folder (`target/debug` or `target/release`):
/// tests run from `target/<profile>/deps/`, the demo from `target/<profile>/`.
fn profile_dir() -> Result<PathBuf> {
    let exe = std::env::current_exe().context("locating the running binary")?;
    let dir = exe
        .parent()
        .context("the running binary is not inside a cargo target folder")?;
    Ok(if dir.file_name().is_some_and(|n| n == "deps") {
        dir.parent().unwrap_or(dir).to_path_buf()
    } else {
        dir.to_path_buf()
    })
}

/// Builds `sim`, `edge` and `station` once per process, with the profile the caller
/// was built with, into the same target folder, and returns that folder.
/// Building from here (rather than trusting whatever binaries lie around) means a
/// test never runs a stale binary. A test harness builds them the way
/// `cargo test --workspace` does, with the same feature resolution, so the
/// binaries the outer run already built are fresh and nothing (zenoh above all)
/// is compiled a second time with other features; the demo builds only binaries.
fn built() -> Result<&'static Path> {
    static BUILT: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    let result = BUILT.get_or_init(|| {
        let build = || -> Result<PathBuf> {
            let exe = std::env::current_exe().context("locating the running binary")?;
            let from_test_harness = exe
                .parent()
                .and_then(|d| d.file_name())
                .is_some_and(|n| n == "deps");
            let profile_dir = profile_dir()?;
            let target = profile_dir.parent().context("no target folder")?;
            let release = profile_dir.file_name().is_some_and(|n| n == "release");
            let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
            let mut cmd = Command::new(cargo);
            cmd.current_dir(workspace());
            if from_test_harness {
                cmd.args(["test", "--workspace", "--no-run"]);
            } else {
                cmd.args(["build", "--workspace", "--bins"]);
            }
            // The demo shows cargo's own progress (a first build takes many
            // minutes); a test harness keeps its output for its results.
            if from_test_harness {
                cmd.arg("--quiet");
            }
            cmd.arg("--target-dir").arg(target);
            // What cargo set for this test process describes its package, not the
            // build: build scripts that watch these (ring's does) would rerun,
            // and everything above them (zenoh) rebuild, at every alternation.
            for (key, _) in std::env::vars_os() {
                let key = key.to_string_lossy();
                if [
                    "CARGO_PKG_",
                    "CARGO_MANIFEST_",
                    "CARGO_CRATE_",
                    "CARGO_BIN_",
                ]
                .iter()
                .any(|p| key.starts_with(p))
                    || ["CARGO_PRIMARY_PACKAGE", "CARGO_TARGET_TMPDIR", "OUT_DIR"].contains(&&*key)
                {
                    cmd.env_remove(&*key);
                }
            }
            if release {
                cmd.arg("--release");
            }
            let status = cmd.status().context("running cargo build")?;
            if !status.success() {
                bail!("building sim, edge and station failed: {status}");
            }
            Ok(profile_dir)
        };
        build().map_err(|e| format!("{e:#}"))
    });
    match result {
        Ok(dir) => Ok(dir.as_path()),
        Err(e) => bail!("{e}"),
    }
}

/// Path of a workspace binary, built if needed.
pub fn binary(name: &str) -> Result<PathBuf> {
    let path = built()?.join(format!("{name}{}", std::env::consts::EXE_SUFFIX));
    if !path.is_file() {
        bail!("{} was not built", path.display());
    }
    Ok(path)
}

/// A UDP port nobody holds right now. The FRI client never speaks first, so the
/// simulator must be told the edge's port before the edge starts: the port is
/// picked here and handed to both.
pub fn free_udp_port() -> Result<u16> {
    let socket = UdpSocket::bind("127.0.0.1:0").context("binding a probe socket")?;
    Ok(socket.local_addr()?.port())
}

/// A TCP port on loopback nobody holds right now, for a Zenoh endpoint one
/// process listens on and another connects to.
pub fn free_tcp_port() -> Result<u16> {
    let listener = TcpListener::bind("127.0.0.1:0").context("binding a probe listener")?;
    Ok(listener.local_addr()?.port())
}

/// A fresh folder under the system's temporary folder.
pub fn scratch(name: &str) -> Result<PathBuf> {
    let dir = std::env::temp_dir().join(format!("system-tests-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    Ok(dir)
}

/// A child process killed when dropped, so a failing test leaves nothing running.
pub struct Process {
    name: String,
    child: Child,
}

impl Process {
    pub fn spawn(name: &str, cmd: &mut Command) -> Result<Process> {
        let child = cmd
            .stdin(Stdio::null())
            .spawn()
            .with_context(|| format!("starting {name}"))?;
        Ok(Process {
            name: name.to_string(),
            child,
        })
    }

    /// A child started elsewhere (e.g. with its output piped), stopped on drop
    /// like a spawned one.
    pub fn adopt(name: &str, child: Child) -> Process {
        Process {
            name: name.to_string(),
            child,
        }
    }

    /// Kills the process at once, as a crash or a power cut would.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    pub fn id(&self) -> u32 {
        self.child.id()
    }

    /// Asks the process to stop as Ctrl-C would, so it finishes its files.
    pub fn interrupt(&mut self) {
        let _ = Command::new("kill")
            .args(["-INT", &self.child.id().to_string()])
            .status();
    }

    /// Waits for the process to exit, at most `timeout`.
    pub fn wait(&mut self, timeout: Duration) -> Result<ExitStatus> {
        let started = Instant::now();
        loop {
            if let Some(status) = self.child.try_wait()? {
                return Ok(status);
            }
            if started.elapsed() >= timeout {
                bail!("{} still running after {timeout:?}", self.name);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Process {
    fn drop(&mut self) {
        if matches!(self.child.try_wait(), Ok(None)) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Waits until `path` exists and is not empty, at most `timeout`.
pub fn wait_for_file(path: &Path, timeout: Duration) -> Result<()> {
    let started = Instant::now();
    while !std::fs::metadata(path).is_ok_and(|m| m.len() > 0) {
        if started.elapsed() >= timeout {
            bail!("{} did not appear within {timeout:?}", path.display());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok(())
}

/// One `edge --once` run against the simulator.
pub struct PaperRun {
    pub edge_status: ExitStatus,
    pub summary: Value,
    pub log: PathBuf,
    pub dir: PathBuf,
}

/// Longest a whole scenario may take on a loaded 2-core machine.
pub const RUN_TIMEOUT: Duration = Duration::from_secs(600);

/// Runs `scenario` (a file in `config/scenarios/`) at `--speed max` with the
/// edge in `--once` mode and returns its summary. `edge_config` replaces
/// `config/edge.toml` (for baselines); the robot description stays the workspace's.
pub fn paper_run(name: &str, scenario: &str, edge_config: Option<&str>) -> Result<PaperRun> {
    paper_run_with(name, scenario, edge_config, &[])
}

/// [`paper_run`] with more options for the edge (`--dry-run`, a `--timeout`
/// of its own).
pub fn paper_run_with(
    name: &str,
    scenario: &str,
    edge_config: Option<&str>,
    edge_args: &[&str],
) -> Result<PaperRun> {
    let (sim, edge) = (binary("sim")?, binary("edge")?);
    let timeout = edge_args
        .iter()
        .position(|a| *a == "--timeout")
        .and_then(|i| edge_args.get(i + 1))
        .map_or(Ok(RUN_TIMEOUT), |s| {
            s.parse::<f64>().map(Duration::from_secs_f64)
        })
        .context("--timeout")?;
    let own_timeout = edge_args.contains(&"--timeout");
    let dir = scratch(name)?;
    let config = match edge_config {
        Some(text) => {
            let path = dir.join("edge.toml");
            std::fs::write(&path, text)?;
            path
        }
        None => config_dir().join("edge.toml"),
    };
    let port = free_udp_port()?;
    let targets = dir.join("targets.json");
    let log = dir.join("run.mcap");
    let summary_path = dir.join("summary.json");
    let sim = Process::spawn(
        "sim",
        Command::new(sim)
            .arg("--config")
            .arg(config_dir().join("sim.toml"))
            .arg("--scenario")
            .arg(config_dir().join("scenarios").join(scenario))
            .args(["--speed", "max", "--no-camera", "--fri-client"])
            .arg(format!("127.0.0.1:{port}"))
            .arg("--ground-truth-targets")
            .arg(&targets)
            // The task ends the run, not the scenario's length: a paper run
            // takes 59.5 of its 60 s, a dry run's slower Place Down more.
            .args(["--duration", "120"])
            .stdout(Stdio::null()),
    )?;
    wait_for_file(&targets, Duration::from_secs(60))?;
    let mut edge = Process::spawn(
        "edge",
        Command::new(edge)
            .arg("--config")
            .arg(&config)
            .arg("--robot")
            .arg(config_dir().join("robot/iiwa14-softhand.toml"))
            .arg("--targets")
            .arg(&targets)
            .arg("--once")
            // Many runs share the machine: the FRI loop alone, no Zenoh port each.
            .arg("--no-link")
            .arg("--fri-port")
            .arg(port.to_string())
            .arg("--summary-json")
            .arg(&summary_path)
            .arg("--record")
            .arg(&log)
            .args(if own_timeout {
                Vec::new()
            } else {
                vec!["--timeout".to_owned(), RUN_TIMEOUT.as_secs().to_string()]
            })
            .args(edge_args)
            .stdout(Stdio::null()),
    )?;
    let edge_status = edge.wait(timeout + Duration::from_secs(30))?;
    // The simulator would wait for answers until its scenario ends.
    drop(sim);
    let text = std::fs::read_to_string(&summary_path)
        .with_context(|| format!("reading {}", summary_path.display()))?;
    let summary = serde_json::from_str(&text).context("parsing the summary")?;
    Ok(PaperRun {
        edge_status,
        summary,
        log,
        dir,
    })
}

/// A robot cell for system tests that talk over Zenoh: the edge listening on
/// `endpoint` (TCP on loopback) and the simulator in real time on `scene`,
/// connected to it, with camera and ground truth; both live as long as the
/// returned processes.
pub fn zenoh_cell(
    dir: &Path,
    robot_id: &str,
    endpoint: &str,
    scene: &Path,
) -> Result<(Process, Process)> {
    let fri = free_udp_port()?;
    let edge = Process::spawn(
        "edge",
        Command::new(binary("edge")?)
            .arg("--config")
            .arg(config_dir().join("edge.toml"))
            .args(["--robot-id", robot_id, "--listen", endpoint])
            .arg("--fri-port")
            .arg(fri.to_string())
            .args(["--timeout", "300"])
            .stdout(Stdio::null()),
    )?;
    let sim = Process::spawn(
        "sim",
        &mut cell_sim(dir, robot_id, endpoint, fri, scene, 300.0)?,
    )?;
    Ok((edge, sim))
}

/// The simulator of a Zenoh robot cell: real time on `scene` for `duration_s`,
/// FRI to the edge on `fri`, Zenoh to `endpoint`, tolerant of a loaded machine's
/// late answers (see [`period_tolerant_sim_config_in`]).
pub fn cell_sim(
    dir: &Path,
    robot_id: &str,
    endpoint: &str,
    fri: u16,
    scene: &Path,
    duration_s: f64,
) -> Result<Command> {
    let mut sim = Command::new(binary("sim")?);
    sim.arg("--config")
        .arg(period_tolerant_sim_config_in(dir)?)
        .arg("--scenario")
        .arg(scene)
        .args(["--duration", &format!("{duration_s:.0}"), "--fri-client"])
        .arg(format!("127.0.0.1:{fri}"))
        .args(["--robot-id", robot_id, "--connect", endpoint])
        .stdout(Stdio::null());
    Ok(sim)
}

/// A throwaway CA and the certificates the TLS samples name, in `certs`, made
/// by `script` (`config/zenoh/make-test-certs.sh` or a copy of it); needs openssl.
pub fn make_test_certs(script: &Path, certs: &Path) -> Result<()> {
    let out = Command::new("bash")
        .arg(script)
        .arg(certs)
        .output()
        .context("running make-test-certs.sh")?;
    anyhow::ensure!(
        out.status.success(),
        "make-test-certs.sh failed (it needs openssl): {}",
        String::from_utf8_lossy(&out.stderr)
    );
    Ok(())
}

/// A path as the string a command line or a JSON5 file takes.
pub fn utf8(path: &Path) -> Result<String> {
    path.to_str()
        .map(str::to_owned)
        .with_context(|| format!("{} is not UTF-8", path.display()))
}

/// What a test subscribes with: every sample kept until taken.
pub type Subscription =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// A Zenoh session for robot `robot_id` connected to `endpoint` the way the
/// station's is (a spoke), and the robot's keys.
pub fn spoke_session(
    robot_id: &str,
    endpoint: &str,
) -> Result<(zenoh::Session, common::wire::keys::RobotId)> {
    use zenoh::Wait;
    let args = common::cli::CommonArgs {
        config: None,
        robot_id: robot_id.to_owned(),
        connect: vec![endpoint.to_owned()],
        listen: Vec::new(),
        verbose: 0,
        zenoh_config: None,
    };
    let config = common::link::peer_config(&args, common::link::Role::Spoke)?;
    let session = zenoh::open(config)
        .wait()
        .map_err(|e| anyhow::anyhow!("opening a Zenoh session to {endpoint}: {e}"))?;
    Ok((session, common::wire::keys::RobotId::new(robot_id)?))
}

/// A subscriber on `key` that keeps what arrives until the test takes it.
pub fn subscribe(session: &zenoh::Session, key: String) -> Result<Subscription> {
    use zenoh::Wait;
    session
        .declare_subscriber(key.clone())
        .wait()
        .map_err(|e| anyhow::anyhow!("subscribing to {key}: {e}"))
}

/// A number from the summary; `None` when absent or null.
pub fn figure(summary: &Value, key: &str) -> Option<f64> {
    summary.get(key).and_then(Value::as_f64)
}

/// `config/sim.toml` with an FRI server that forgives what a loaded machine
/// does: an answer is late only when it misses the whole send period, and a
/// quality window may hold a few stalls' worth of late and missed answers. For
/// the real-time demo and tests about the link, not FRI timing: a development machine has no real-time kernel
/// and runs sim, edge, station and the camera on two cores, where stalls of
/// several milliseconds happen and end commanding as a real controller would
/// (that behaviour has its own tests). Written to `dir/sim.toml`; returns its path.
pub fn period_tolerant_sim_config_in(dir: &Path) -> Result<PathBuf> {
    config_copy_in(dir, "sim.toml", |doc| {
        let fri = doc
            .get_mut("fri")
            .and_then(toml::Value::as_table_mut)
            .context("config/sim.toml has no [fri]")?;
        let period_ms = fri
            .get("send_period_ms")
            .and_then(toml::Value::as_integer)
            .context("config/sim.toml has no fri.send_period_ms")?;
        fri.insert(
            "late_after_ms".into(),
            toml::Value::Float(period_ms as f64 * 0.95),
        );
        fri.insert("good_max_late".into(), toml::Value::Integer(30));
        fri.insert("good_max_missed".into(), toml::Value::Integer(15));
        fri.insert("timeout_ms".into(), toml::Value::Float(100.0));
        Ok(())
    })
}

/// A copy of `config/NAME` in `dir`, changed by `edit`; its robot file stays the
/// one in `config/`, by absolute path.
pub fn config_copy_in(
    dir: &Path,
    name: &str,
    edit: impl FnOnce(&mut toml::Table) -> Result<()>,
) -> Result<PathBuf> {
    let text = std::fs::read_to_string(config_dir().join(name))?;
    let mut doc: toml::Table = text
        .parse()
        .with_context(|| format!("parsing config/{name}"))?;
    let robot = doc
        .get("robot")
        .and_then(toml::Value::as_str)
        .with_context(|| format!("config/{name} has no robot"))?;
    let robot = config_dir().join(robot).to_string_lossy().into_owned();
    doc.insert("robot".into(), toml::Value::String(robot));
    edit(&mut doc)?;
    let path = dir.join(name);
    std::fs::write(&path, toml::to_string(&doc)?)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(path)
}

/// `config/edge.toml` with the translational stiffness fixed at `k` (N/m): the
/// default set to `k` and the self-tuning law's α and β zeroed.
pub fn fixed_stiffness_config(k: f64) -> Result<String> {
    let text = std::fs::read_to_string(config_dir().join("edge.toml"))?;
    let mut doc: toml::Table = text.parse().context("parsing config/edge.toml")?;
    let set = |doc: &mut toml::Table, path: &[&str], value: f64| -> Result<()> {
        let (last, parents) = path.split_last().context("empty path")?;
        let mut table = &mut *doc;
        for p in parents {
            table = table
                .get_mut(*p)
                .and_then(toml::Value::as_table_mut)
                .with_context(|| format!("config/edge.toml has no [{p}]"))?;
        }
        table.insert((*last).to_string(), toml::Value::Float(value));
        Ok(())
    };
    set(&mut doc, &["controller", "stiffness_translational"], k)?;
    set(&mut doc, &["selftune", "translation", "alpha"], 0.0)?;
    set(&mut doc, &["selftune", "translation", "beta"], 0.0)?;
    Ok(toml::to_string(&doc)?)
}
