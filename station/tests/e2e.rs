//! Simulator-rendered frames, written and read as PLY, through the whole pipeline.

mod support;

use nalgebra::{Isometry3, Vector3};
use sim::scene::camera::{Scene, Shape, Smoke};
use station::perception::PerceptionError;
use support::*;

fn assert_matches_truth(frame: &Frame, max_pos: f64, max_axis_deg: f64) {
    let out = run(frame).unwrap();
    assert_eq!(
        out.targets.len(),
        frame.truth.len(),
        "rejected: {:?}",
        out.rejected
    );
    for (found, truth) in out.targets.iter().zip(&frame.truth) {
        let (e, a) = error_to_truth(found, std::slice::from_ref(truth)).unwrap();
        assert!(
            e < max_pos && a < max_axis_deg,
            "{e} m, {a}°: {found:?}\nvs {truth:?}"
        );
        assert!(found.confidence >= 0.5, "{found:?}");
        found.check().unwrap();
    }
}

#[test]
fn one_stick_is_found_within_a_centimetre_and_two_degrees() {
    let frame = render(
        &[stick(0.05, 0.02, 1.0, 0.25)],
        &[],
        Smoke::NONE,
        1,
        GRASP_HEIGHT,
    );
    assert_matches_truth(&frame, 0.01, 2.0);
    let out = run(&frame).unwrap();
    let n = Vector3::from(out.plane.normal);
    assert!(
        (n + Vector3::x()).norm() < 0.01 && (out.plane.offset - WALL_X).abs() < 0.005,
        "{:?}",
        out.plane
    );
}

#[test]
fn two_and_three_sticks_come_right_to_left() {
    let two: Vec<_> = spread(2)
        .into_iter()
        .map(|y| stick(y, 0.02, 1.0, 0.25))
        .collect();
    assert_matches_truth(&render(&two, &[], Smoke::NONE, 2, GRASP_HEIGHT), 0.01, 2.0);
    let three = [
        stick(-0.2, 0.015, 1.2, 0.3),
        stick(0.0, 0.03, 0.9, 0.2),
        stick(0.2, 0.01, 1.0, 0.25),
    ];
    let frame = render(&three, &[], Smoke::NONE, 3, GRASP_HEIGHT);
    assert_matches_truth(&frame, 0.01, 2.0);
    // Truth is already right to left; the match above is index by index.
    assert!(frame.truth[0].grasp.position[1] < frame.truth[2].grasp.position[1]);
}

#[test]
fn a_stick_partly_hidden_behind_a_box_is_one_target() {
    let s = stick(0.0, 0.02, 1.0, 0.25);
    // A box in front of the stick's lower part, 15 cm nearer the camera.
    let occluder = Shape::Cuboid {
        base_from_box: Isometry3::translation(0.45, 0.0, 0.35),
        half_extents: Vector3::new(0.03, 0.08, 0.05),
    };
    let frame = render(&[s], &[occluder], Smoke::NONE, 4, GRASP_HEIGHT);
    let out = run(&frame).unwrap();
    assert_eq!(out.targets.len(), 1, "{:?}", out.rejected);
    let (e, a) = error_to_truth(&out.targets[0], &frame.truth).unwrap();
    assert!(e < 0.01 && a < 2.0, "{e} m {a}°");
    assert!(
        out.rejected
            .iter()
            .any(|r| r.reason.contains("too wide") || r.reason.contains("too short")),
        "{:?}",
        out.rejected
    );
}

#[test]
fn a_bare_wall_gives_no_targets() {
    let frame = render(&[], &[], Smoke::NONE, 5, GRASP_HEIGHT);
    let out = run(&frame).unwrap();
    assert!(
        out.targets.is_empty() && out.rejected.is_empty(),
        "{:?}",
        out
    );
}

#[test]
fn a_cloud_without_a_plane_is_an_error_naming_it() {
    // Sticks at odd angles in open space: no wall, no floor.
    let mut scene = Scene::default();
    for (y, r, gap) in [
        (-0.25, 0.03, 0.15),
        (-0.08, 0.02, 0.4),
        (0.08, 0.035, 0.25),
        (0.25, 0.025, 0.05),
    ] {
        scene.push_stick(&stick(y, r, 1.0, gap));
    }
    let frame = render_scene(&scene, Smoke::NONE, 6, vec![], GRASP_HEIGHT);
    let err = run(&frame).unwrap_err();
    assert!(
        matches!(
            err,
            PerceptionError::NoPlane { .. }
                | PerceptionError::NarrowPlane { .. }
                | PerceptionError::PlaneNotBehind { .. }
        ),
        "{err}"
    );
    assert!(err.to_string().starts_with("no wall"), "{err}");
}

#[test]
fn smoke_lowers_confidence_before_accuracy() {
    let sticks: Vec<_> = spread(2)
        .into_iter()
        .map(|y| stick(y, 0.02, 1.0, 0.25))
        .collect();
    // Up to the campaign's densest smoke every frame must give an answer;
    // beyond it a frame may fail, but say why.
    for density in [0.0, 0.3, 0.6, 1.0, 1.5, 2.0, 3.0] {
        for seed in 0..3 {
            let frame = render(
                &sticks,
                &[],
                Smoke::everywhere(density),
                100 + seed,
                GRASP_HEIGHT,
            );
            let out = match run(&frame) {
                Ok(out) => out,
                Err(e) => {
                    assert!(density > 1.5, "σ {density}, seed {seed}: {e}");
                    assert!(!e.to_string().is_empty());
                    continue;
                }
            };
            for t in &out.targets {
                let (e, _) = error_to_truth(t, &frame.truth).unwrap();
                assert!(
                    t.confidence < 0.5 || e <= 0.03,
                    "σ {density}: confidence {} at {e} m",
                    t.confidence
                );
            }
            if density == 0.0 {
                assert_eq!(out.targets.len(), 2);
            }
        }
    }
}

#[test]
fn the_same_frame_gives_the_same_targets() {
    let frame = render(
        &[stick(0.1, 0.025, 1.1, 0.25)],
        &[],
        Smoke::everywhere(0.5),
        7,
        GRASP_HEIGHT,
    );
    assert_eq!(run(&frame).unwrap(), run(&frame).unwrap());
}
