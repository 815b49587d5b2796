//! Every file in `config/` is read by the component that owns it: TOML files parse
//! and validate, the URDF loads into the robot model. A file no component claims
//! is an error too, so a sample config cannot rot unnoticed.

use std::path::{Path, PathBuf};

use common::cli::CommonArgs;
use common::link::{self, Role};
use common::model::RobotModel;
use common::robot::RobotConfig;
use system_tests::workspace;

fn files_under(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display())) {
        let path = entry.expect("directory entry").path();
        if path.is_dir() {
            files_under(&path, out);
        } else {
            out.push(path);
        }
    }
}

fn check(path: &Path, relative: &str) -> Result<&'static str, String> {
    let fail = |e: &dyn std::fmt::Display| e.to_string();
    match relative {
        "edge.toml" | "edge-iiwa.toml" => {
            common::config::load::<edge::core::config::EdgeConfig>(path)
                .map(|_| "edge")
                .map_err(|e| fail(&e))
        }
        "sim.toml" => sim::config::SimConfig::load(path)
            .map(|_| "sim")
            .map_err(|e| fail(&e)),
        "station.toml" => station::app::config::StationConfig::load(path)
            .map(|_| "station")
            .map_err(|e| fail(&e)),
        "eval.toml" => system_tests::eval::world::Ranges::load(path)
            .map(|_| "eval")
            .map_err(|e| fail(&e)),
        r if r.starts_with("scenarios/") && r.ends_with(".toml") => {
            sim::scene::scenario::Scenario::load(path)
                .map(|_| "scenario")
                .map_err(|e| fail(&e))
        }
        r if r.starts_with("links/") && r.ends_with(".toml") => {
            sim::outputs::netem::profile::LinkProfile::load(path)
                .map(|_| "link")
                .map_err(|e| fail(&e))
        }
        r if r.starts_with("robot/") && r.ends_with(".toml") => {
            let cfg = RobotConfig::load(path).map_err(|e| fail(&e))?;
            RobotModel::from_config(&cfg).map_err(|e| fail(&e))?;
            Ok("robot")
        }
        r if r.starts_with("robot/") && r.ends_with(".urdf") => {
            // Loaded through the robot configs that name it.
            Ok("urdf")
        }
        r if r.starts_with("zenoh/") && r.ends_with(".json5") => zenoh_config(path),
        r if r.starts_with("foxglove/") && r.ends_with(".json") => foxglove_layout(path),
        "zenoh/usrpwd-dictionary.txt" => usrpwd_dictionary(path),
        "zenoh/make-test-certs.sh" => {
            // Run by common's link_security tests.
            let mode = std::fs::metadata(path).map_err(|e| fail(&e))?.permissions();
            if std::os::unix::fs::PermissionsExt::mode(&mode) & 0o111 == 0 {
                return Err("not executable".to_owned());
            }
            Ok("script")
        }
        r if r.starts_with("zenoh/certs/") && r.ends_with(".pem") => {
            // Made by make-test-certs.sh for local trials, never committed.
            Ok("certs")
        }
        r if r.starts_with("systemd/") && r.ends_with(".service") => systemd_unit(path),
        other => Err(format!("no component reads config/{other}")),
    }
}

/// A Zenoh configuration as the binaries load it with `--zenoh-config`: Zenoh
/// accepts it, and every file it names exists, except the test certificates
/// `make-test-certs.sh` makes into `zenoh/certs/`.
fn zenoh_config(path: &Path) -> Result<&'static str, String> {
    let args = CommonArgs {
        config: None,
        robot_id: "config-check".to_owned(),
        connect: Vec::new(),
        listen: Vec::new(),
        zenoh_config: Some(path.to_owned()),
        verbose: 0,
    };
    let config = link::peer_config(&args, Role::Hub).map_err(|e| e.to_string())?;
    let certs = path.with_file_name("certs");
    for key in link::FILE_SETTINGS {
        let value = config.get_json(key).map_err(|e| format!("{key}: {e}"))?;
        let Some(file) =
            serde_json::from_str::<Option<PathBuf>>(&value).map_err(|e| format!("{key}: {e}"))?
        else {
            continue;
        };
        if !file.starts_with(&certs) && !file.is_file() {
            return Err(format!("{key}: {} does not exist", file.display()));
        }
    }
    Ok("zenoh")
}

/// A Foxglove layout: JSON with panels and a layout tree, and every topic its
/// panels name is one the live view (`station run --foxglove`) publishes.
fn foxglove_layout(path: &Path) -> Result<&'static str, String> {
    let text = std::fs::read_to_string(path).map_err(|e| e.to_string())?;
    let layout: serde_json::Value = serde_json::from_str(&text).map_err(|e| e.to_string())?;
    let panels = layout["configById"].as_object().ok_or("no configById")?;
    if layout.get("layout").is_none() {
        return Err("no layout tree".into());
    }
    let mut named = Vec::new();
    for (id, panel) in panels {
        if let Some(topics) = panel["topics"].as_object() {
            named.extend(topics.keys().cloned());
        }
        for key in ["topicToRender", "topicPath", "jointStatesTopic"] {
            named.extend(panel[key].as_str().map(str::to_owned));
        }
        for p in panel["paths"].as_array().into_iter().flatten() {
            let value = p["value"]
                .as_str()
                .ok_or(format!("{id}: a path without value"))?;
            named.push(value.split('.').next().unwrap_or(value).to_owned());
        }
    }
    match named
        .iter()
        .find(|t| !station::ui::live::TOPICS.contains(&t.as_str()))
    {
        Some(t) => Err(format!("the live view publishes no {t}")),
        None if named.is_empty() => Err("no panel names a topic".into()),
        None => Ok("foxglove"),
    }
}

/// A systemd unit: its `ExecStart` runs one of the workspace's binaries with
/// options that binary accepts. Checked by running it with those options and
/// `--help`, which it answers only when every option before it parsed.
fn systemd_unit(path: &Path) -> Result<&'static str, String> {
    let text = std::fs::read_to_string(path).map_err(|e| e.to_string())?;
    let joined = text.replace("\\\n", " ");
    let exec = joined
        .lines()
        .find_map(|l| l.strip_prefix("ExecStart="))
        .ok_or("no ExecStart")?;
    let words: Vec<&str> = exec.split_whitespace().collect();
    let (at, name) = words
        .iter()
        .enumerate()
        .find_map(|(i, w)| {
            ["edge", "station", "sim"]
                .into_iter()
                .find(|b| w.ends_with(&format!("/{b}")))
                .map(|b| (i, b))
        })
        .ok_or("ExecStart runs none of edge, station, sim")?;
    let args: Vec<&str> = words[at + 1..]
        .iter()
        .map(|w| w.trim_matches('\''))
        .collect();
    let binary = system_tests::binary(name).map_err(|e| e.to_string())?;
    let out = std::process::Command::new(binary)
        .args(&args)
        .arg("--help")
        .output()
        .map_err(|e| e.to_string())?;
    if !out.status.success() {
        return Err(format!(
            "{name} refuses its ExecStart options: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        ));
    }
    Ok("systemd")
}

/// Zenoh's user/password dictionary: one `user:password` a line, neither empty.
fn usrpwd_dictionary(path: &Path) -> Result<&'static str, String> {
    let text = std::fs::read_to_string(path).map_err(|e| e.to_string())?;
    for (n, line) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        match line.split_once(':') {
            Some((user, password)) if !user.trim().is_empty() && !password.trim().is_empty() => {}
            _ => return Err(format!("line {}: not user:password", n + 1)),
        }
    }
    Ok("usrpwd")
}

#[test]
fn every_file_in_config_is_valid_for_its_component() {
    let root = workspace().join("config");
    let mut files = Vec::new();
    files_under(&root, &mut files);
    files.sort();
    let mut failures = Vec::new();
    let mut kinds = Vec::new();
    for path in &files {
        let relative = path
            .strip_prefix(&root)
            .expect("under config/")
            .to_string_lossy()
            .replace('\\', "/");
        match check(path, &relative) {
            Ok(kind) => kinds.push(kind),
            Err(e) => failures.push(format!("config/{relative}: {e}")),
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    for kind in [
        "edge", "sim", "station", "eval", "scenario", "robot", "urdf", "zenoh", "usrpwd", "script",
        "foxglove", "link", "systemd",
    ] {
        assert!(kinds.contains(&kind), "no {kind} file in config/");
    }
}

#[test]
fn every_robot_config_names_an_existing_urdf() {
    let dir = workspace().join("config/robot");
    let mut found = 0;
    for entry in std::fs::read_dir(&dir).expect("config/robot") {
        let path = entry.expect("entry").path();
        if path.extension().is_some_and(|e| e == "toml") {
            let cfg = RobotConfig::load(&path).unwrap_or_else(|e| panic!("{e}"));
            assert!(
                cfg.urdf.is_file(),
                "{}: {} missing",
                path.display(),
                cfg.urdf.display()
            );
            found += 1;
        }
    }
    assert!(found > 0);
}
