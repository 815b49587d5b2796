//! Every configuration file the simulator owns parses and validates.

mod support;

use sim::config::SimConfig;
use sim::scene::scenario::Scenario;

#[test]
fn sim_toml_and_every_scenario_parse() {
    let dir = support::config_dir();
    let cfg = SimConfig::load(&dir.join("sim.toml")).unwrap_or_else(|e| panic!("{e}"));
    cfg.load_robot().unwrap_or_else(|e| panic!("{e}"));
    let mut names = Vec::new();
    for entry in std::fs::read_dir(dir.join("scenarios")).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            let s = Scenario::load(&path).unwrap_or_else(|e| panic!("{e}"));
            names.push(s.name);
        }
    }
    names.sort();
    for expected in ["paper-2kg", "paper-0.7kg", "two-debris", "smoke-heavy"] {
        assert!(
            names.iter().any(|n| n == expected),
            "{expected} missing from {names:?}"
        );
    }
}

#[test]
fn an_unknown_field_is_rejected_with_its_name() {
    let dir = support::config_dir();
    let text =
        std::fs::read_to_string(dir.join("scenarios/paper-2kg.toml")).unwrap() + "\nbogus = 1\n";
    let err = common::config::parse::<Scenario>(&text, std::path::Path::new("paper-2kg.toml"))
        .unwrap_err();
    assert!(err.to_string().contains("bogus"), "{err}");
}
