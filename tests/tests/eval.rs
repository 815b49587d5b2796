//! The evaluation campaign as a user runs it: the `eval` binary on 10 trials
//! of two controllers. Its tables must say what its trial lines say; nothing
//! here is about how often the robot succeeds (that is measured, not tested).
//! A trial replayed alone gives the same line.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

use serde_json::Value;
use system_tests::scratch;

const CONTROLLERS: [&str; 2] = ["selftune", "fixed-2000"];
const TRIALS: usize = 10;

fn eval(out: &Path, extra: &[&str]) -> String {
    let output = Command::new(env!("CARGO_BIN_EXE_eval"))
        .args(["--seed", "3", "--jobs", "2", "--out"])
        .arg(out)
        .args(["--controllers", &CONTROLLERS.join(",")])
        .args(extra)
        .output()
        .expect("eval runs");
    let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
    assert!(
        output.status.success(),
        "eval failed: {}\n{stdout}",
        String::from_utf8_lossy(&output.stderr)
    );
    stdout
}

fn read_lines(out: &Path) -> Vec<Value> {
    std::fs::read_to_string(out.join("trials.jsonl"))
        .expect("trials.jsonl")
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON line"))
        .collect()
}

fn sorted(mut v: Vec<f64>) -> Vec<f64> {
    v.sort_by(f64::total_cmp);
    v
}

fn median(v: &[f64]) -> Option<f64> {
    let n = v.len();
    match n {
        0 => None,
        _ if n % 2 == 1 => Some(v[n / 2]),
        _ => Some(0.5 * (v[n / 2 - 1] + v[n / 2])),
    }
}

#[test]
fn the_tables_say_what_the_trial_lines_say_and_a_trial_replays_alone() {
    let out = scratch("eval").expect("scratch");
    let stdout = eval(&out, &["--trials", &TRIALS.to_string()]);
    let lines = read_lines(&out);
    assert_eq!(
        lines.len(),
        TRIALS * CONTROLLERS.len(),
        "a line per trial and controller"
    );

    // Paired: every trial's world is the same for both controllers.
    let mut worlds: BTreeMap<u64, &Value> = BTreeMap::new();
    for l in &lines {
        let k = l["trial"].as_u64().expect("trial");
        let w = &l["world"];
        assert_eq!(w["trial"], l["trial"]);
        if let Some(first) = worlds.insert(k, w) {
            assert_eq!(first, w, "trial {k} has one world");
        }
    }
    assert_eq!(worlds.len(), TRIALS);

    let summary: Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("summary.json")).expect("summary.json"),
    )
    .expect("JSON");
    let controllers = summary["report"]["controllers"]
        .as_array()
        .expect("controllers");
    assert_eq!(controllers.len(), CONTROLLERS.len());
    for (c, name) in controllers.iter().zip(CONTROLLERS) {
        assert_eq!(c["controller"], name);
        let mine: Vec<&Value> = lines.iter().filter(|l| l["controller"] == name).collect();
        let successes = mine.iter().filter(|l| l["success"] == true).count();
        assert_eq!(c["trials"].as_u64(), Some(TRIALS as u64));
        assert_eq!(c["successes"].as_u64(), Some(successes as u64));
        let rate = c["success_rate"].as_f64().expect("rate");
        assert!((rate - successes as f64 / TRIALS as f64).abs() < 1e-12);
        let [lo, hi] =
            [c["wilson95"][0].as_f64(), c["wilson95"][1].as_f64()].map(|v| v.expect("interval"));
        assert!(
            lo <= rate && rate <= hi && lo >= 0.0 && hi <= 1.0,
            "{lo} {rate} {hi}"
        );
        let causes = c["causes"].as_array().expect("causes");
        let counted: u64 = causes.iter().map(|k| k["count"].as_u64().unwrap()).sum();
        assert_eq!(
            counted as usize,
            TRIALS - successes,
            "every failure has a cause"
        );
        for k in causes {
            for t in k["trials"].as_array().unwrap() {
                let line = mine
                    .iter()
                    .find(|l| &l["trial"] == t)
                    .expect("a cause names a trial of this controller");
                assert_eq!(line["success"], false);
                let cause = k["cause"].as_str().unwrap();
                assert!(
                    cause.starts_with(line["cause"].as_str().unwrap()),
                    "{cause} vs {}",
                    line["cause"]
                );
            }
        }
        for (key, field, scale) in [
            ("tracking_error_pick", "tracking_error_pick_m", 1e3),
            ("contact_force_place", "contact_force_place_n", 1.0),
            ("robot_time", "robot_time_s", 1.0),
        ] {
            let values = sorted(
                mine.iter()
                    .filter_map(|l| l[field].as_f64())
                    .map(|v| v * scale)
                    .collect(),
            );
            let m = &c["metrics"][key];
            assert_eq!(m["n"].as_u64(), Some(values.len() as u64), "{key}");
            match (m["median"].as_f64(), median(&values)) {
                (Some(a), Some(b)) => assert!((a - b).abs() < 1e-9, "{key}: {a} vs {b}"),
                (a, b) => assert_eq!(a, b, "{key}"),
            }
        }
        let row = stdout
            .lines()
            .find(|l| l.starts_with(name) && l.contains('%'))
            .unwrap_or_else(|| panic!("a table row for {name}:\n{stdout}"));
        assert!(
            row.contains(&format!("{:.1}%", 100.0 * rate)),
            "{row} shows {rate}"
        );
    }
    let paired = summary["report"]["paired"].as_array().expect("paired");
    assert_eq!(paired.len(), 1);
    assert_eq!(paired[0]["baseline"], "fixed-2000");
    assert_eq!(paired[0]["worlds"].as_u64(), Some(TRIALS as u64));
    for header in ["Wilson 95 %", "median / p95 per trial", "same worlds"] {
        assert!(stdout.contains(header), "`{header}` in\n{stdout}");
    }
    for figure in [
        "success_vs_mass.png",
        "success_vs_smoke.png",
        "success_vs_calibration.png",
        "tracking_error.png",
        "contact_force.png",
    ] {
        let bytes = std::fs::read(out.join(figure)).expect(figure);
        assert!(bytes.starts_with(b"\x89PNG"), "{figure} is a PNG");
    }

    // One trial alone, with its logs: the same line but for the wall time.
    let k = 4;
    let alone = scratch("eval-alone").expect("scratch");
    eval(&alone, &["--only", &k.to_string()]);
    let strip = |mut v: Value| {
        v.as_object_mut().unwrap().remove("wall_s");
        v
    };
    for l in read_lines(&alone) {
        let name = l["controller"].clone();
        let campaign = lines
            .iter()
            .find(|c| c["trial"] == k && c["controller"] == name)
            .expect("the campaign ran it");
        assert_eq!(
            strip(l),
            strip(campaign.clone()),
            "trial {k} {name} replays"
        );
        let log = alone
            .join(format!("trial-{k}"))
            .join(name.as_str().unwrap())
            .join("edge.mcap");
        assert!(
            std::fs::metadata(&log).is_ok_and(|m| m.len() > 0),
            "{}",
            log.display()
        );
    }
}
