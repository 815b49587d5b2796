use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use proptest::prelude::*;

use super::*;
use crate::{cloud, geometry};

fn frame(width: u32, height: u32, depth_m: Vec<f32>) -> cloud::DepthFrame {
    cloud::DepthFrame {
        stamp_ns: 1_234_567_890,
        intrinsics: cloud::Intrinsics {
            width,
            height,
            ..cloud::Intrinsics::default()
        },
        base_from_camera: cloud::Pose {
            position: [0.05, 0.0, 0.3],
            orientation: [0.996, 0.0, -0.087, 0.0],
        },
        depth_m,
    }
}

fn small_frame() -> DepthFrame {
    DepthFrame::from(&frame(3, 2, vec![1.0, 1.5, f32::NAN, 2.25, 0.4, 4.0]))
}

fn target(pose: Isometry3<f64>, length: f64) -> geometry::Target {
    let grasp = geometry::GraspFrame::from_isometry(&pose);
    let p = grasp.position;
    geometry::Target {
        grasp,
        field: geometry::InteractionField {
            p0: [p[0], p[1], p[2] - 0.3],
            p1: [p[0], p[1], p[2] + 0.3],
            radius: 0.1,
        },
        length,
        confidence: 1.0,
        uncertainty_m: 0.0,
        points: 0,
    }
}

fn truth() -> GroundTruth {
    let set = geometry::TargetSet {
        frame_stamp_ns: 99,
        source: "ground-truth".to_owned(),
        targets: vec![
            target(Isometry3::translation(0.7, -0.1, 0.5), 1.0),
            target(Isometry3::translation(0.7, 0.2, 0.5), 0.8),
        ],
    };
    let pose = cloud::Pose {
        position: [0.8, -0.1, 0.45],
        orientation: [1.0, 0.0, 0.0, 0.0],
    };
    GroundTruth::new(
        99,
        Some(&set),
        vec![ObjectPose {
            name: "stick".to_owned(),
            pose: Some(Pose::from(&pose)),
            length: 1.0,
            radius: 0.02,
            mass: 2.0,
        }],
    )
}

#[test]
fn depth_goes_on_the_wire_as_little_endian_millimetres() {
    let msg = DepthFrame::from(&frame(
        4,
        2,
        vec![1.2345, 65.535, 70.0, f32::NAN, -1.0, 0.0004, 0.4],
    ));
    assert_eq!(msg.schema_version, 1);
    assert_eq!(
        msg.depth_mm,
        [
            0xD3, 0x04, // 1235 mm
            0xFF, 0xFF, // 65535 mm, the largest
            0, 0, // beyond a u16: no return
            0, 0, // NaN
            0, 0, // behind the camera
            0, 0, // rounds to 0 mm
            0x90, 0x01, // 400 mm
            0, 0, // the buffer was one pixel short
        ]
    );
    let back = cloud::DepthFrame::try_from(&msg).unwrap();
    assert_eq!(back.depth_m[0], 1.235);
    assert_eq!(back.depth_m[1], 65.535);
    assert!(back.depth_m[2..6].iter().all(|d| d.is_nan()));
    assert_eq!(back.depth_m[6], 0.4);
    assert!(back.depth_m[7].is_nan());
    assert_eq!(back.depth_m.len(), 8);
}

#[test]
fn a_vga_frame_is_its_depth_plus_about_a_hundred_bytes() {
    let k = cloud::Intrinsics::default();
    let bytes = encode(&DepthFrame::from(&frame(
        k.width,
        k.height,
        vec![1.5; k.pixel_count()],
    )));
    let overhead = bytes.len() - 640 * 480 * 2;
    assert!(overhead < 160, "{overhead} bytes beside the depth");
    let back = cloud::DepthFrame::try_from(&decode::<DepthFrame>(&bytes).unwrap()).unwrap();
    assert_eq!(back.intrinsics, k);
    assert_eq!(back.stamp_ns, 1_234_567_890);
    assert!(back.depth_m.iter().all(|&d| d == 1.5));
}

#[test]
fn every_cut_of_a_depth_frame_is_refused() {
    let bytes = encode(&small_frame());
    for len in 0..bytes.len() {
        assert!(decode::<DepthFrame>(&bytes[..len]).is_err(), "cut at {len}");
    }
    // Inside the depth bytes, protobuf itself sees the field end early.
    assert!(matches!(
        decode::<DepthFrame>(&bytes[..bytes.len() - 1]),
        Err(WireError::Malformed {
            message: "depth frame",
            ..
        })
    ));
}

#[test]
fn bytes_that_are_not_protobuf_are_malformed() {
    for bytes in [&[0xFF_u8; 8][..], &[0x0A, 0x05, 0x01], &[0x08]] {
        assert!(
            matches!(
                decode::<DepthFrame>(bytes),
                Err(WireError::Malformed { .. })
            ),
            "{bytes:?}"
        );
        assert!(matches!(
            decode::<GroundTruth>(bytes),
            Err(WireError::Malformed {
                message: "ground truth",
                ..
            })
        ));
    }
}

#[test]
fn unknown_fields_are_skipped() {
    let msg = small_frame();
    let mut bytes = encode(&msg);
    // Field 100 as a varint and field 101 as bytes, as a newer sender might add.
    bytes.extend_from_slice(&[0xA0, 0x06, 0x2A, 0xAA, 0x06, 0x02, 0x01, 0x02]);
    assert_eq!(decode::<DepthFrame>(&bytes).unwrap(), msg);
    let truth = truth();
    let mut bytes = encode(&truth);
    bytes.extend_from_slice(&[0xA0, 0x06, 0x2A]);
    assert_eq!(decode::<GroundTruth>(&bytes).unwrap(), truth);
}

#[test]
fn a_missing_or_newer_version_is_refused() {
    let mut msg = small_frame();
    msg.schema_version = 0;
    assert_eq!(
        decode::<DepthFrame>(&encode(&msg)),
        Err(WireError::MissingVersion {
            message: "depth frame"
        })
    );
    msg.schema_version = 2;
    assert_eq!(
        decode::<DepthFrame>(&encode(&msg)),
        Err(WireError::NewerVersion {
            message: "depth frame",
            found: 2,
            supported: 1
        })
    );
    let mut truth = truth();
    truth.schema_version = 7;
    assert_eq!(
        decode::<GroundTruth>(&encode(&truth)),
        Err(WireError::NewerVersion {
            message: "ground truth",
            found: 7,
            supported: 1
        })
    );
    truth.schema_version = 0;
    assert_eq!(
        decode::<GroundTruth>(&encode(&truth)),
        Err(WireError::MissingVersion {
            message: "ground truth"
        })
    );
}

fn depth_error(edit: impl FnOnce(&mut DepthFrame)) -> WireError {
    let mut msg = small_frame();
    edit(&mut msg);
    decode::<DepthFrame>(&encode(&msg)).unwrap_err()
}

#[test]
fn depth_frames_a_receiver_cannot_use_are_refused() {
    let missing = |field| WireError::MissingField {
        message: "depth frame",
        field,
    };
    let out_of_range = |field, reason| WireError::OutOfRange {
        message: "depth frame",
        field,
        reason,
    };
    let non_finite = |field| WireError::NonFinite {
        message: "depth frame",
        field,
    };
    assert_eq!(depth_error(|m| m.intrinsics = None), missing("intrinsics"));
    assert_eq!(
        depth_error(|m| m.base_from_camera = None),
        missing("base_from_camera")
    );
    assert_eq!(
        depth_error(|m| m.base_from_camera.as_mut().unwrap().orientation = None),
        missing("base_from_camera")
    );
    assert_eq!(
        depth_error(|m| m.base_from_camera.as_mut().unwrap().position = None),
        missing("base_from_camera")
    );
    assert_eq!(
        depth_error(|m| m.intrinsics.as_mut().unwrap().width = 0),
        out_of_range("intrinsics", "has a zero width or height")
    );
    assert_eq!(
        depth_error(|m| m.intrinsics.as_mut().unwrap().fy = 0.0),
        out_of_range("intrinsics", "has a focal length that is not positive")
    );
    assert_eq!(
        depth_error(|m| m.intrinsics.as_mut().unwrap().cx = f64::NAN),
        non_finite("intrinsics")
    );
    assert_eq!(
        depth_error(
            |m| m.base_from_camera.as_mut().unwrap().position = Some(Vector3 {
                x: f64::INFINITY,
                y: 0.0,
                z: 0.0
            })
        ),
        non_finite("base_from_camera")
    );
    assert_eq!(
        depth_error(
            |m| m.base_from_camera.as_mut().unwrap().orientation = Some(Quaternion {
                x: 0.0,
                y: f64::NAN,
                z: 0.0,
                w: 1.0
            })
        ),
        non_finite("base_from_camera")
    );
    assert_eq!(
        depth_error(
            |m| m.base_from_camera.as_mut().unwrap().orientation = Some(Quaternion::default())
        ),
        out_of_range(
            "base_from_camera",
            "has a quaternion too small or too large to normalise",
        )
    );
    assert_eq!(
        depth_error(|m| m.intrinsics.as_mut().unwrap().height = 3),
        WireError::DepthSize {
            width: 3,
            height: 3,
            bytes: 12,
            expected: 18
        }
    );
    assert_eq!(
        depth_error(|m| m.depth_mm.push(0)),
        WireError::DepthSize {
            width: 3,
            height: 2,
            bytes: 13,
            expected: 12
        }
    );
    assert_eq!(
        depth_error(|m| m.intrinsics.as_mut().unwrap().height = 16385),
        out_of_range("intrinsics", "has a width or height over 16384 pixels")
    );
}

#[test]
fn converting_an_unchecked_message_checks_it() {
    let mut msg = small_frame();
    msg.depth_mm.pop();
    assert!(matches!(
        cloud::DepthFrame::try_from(&msg),
        Err(WireError::DepthSize { bytes: 11, .. })
    ));
}

fn second_target(m: &mut GroundTruth) -> &mut Target {
    &mut m.targets.as_mut().unwrap().targets[1]
}

fn truth_error(edit: impl FnOnce(&mut GroundTruth)) -> WireError {
    let mut msg = truth();
    edit(&mut msg);
    decode::<GroundTruth>(&encode(&msg)).unwrap_err()
}

#[test]
fn ground_truth_a_receiver_cannot_use_is_refused() {
    let missing = |field| WireError::MissingField {
        message: "ground truth",
        field,
    };
    assert_eq!(
        truth_error(|m| second_target(m).grasp = None),
        missing("targets.grasp")
    );
    assert_eq!(
        truth_error(|m| second_target(m).field = None),
        missing("targets.field")
    );
    assert_eq!(
        truth_error(|m| second_target(m).grasp.as_mut().unwrap().y_axis = None),
        missing("targets.grasp.y_axis")
    );
    assert_eq!(
        truth_error(|m| second_target(m).field.as_mut().unwrap().p1 = None),
        missing("targets.field.p1")
    );
    assert_eq!(
        truth_error(
            |m| second_target(m).grasp.as_mut().unwrap().x_axis = Some(Vector3 {
                x: 1.0,
                y: 0.2,
                z: 0.0
            })
        ),
        WireError::Target {
            index: 1,
            source: geometry::GeometryError::NotOrthonormal
        }
    );
    assert_eq!(
        truth_error(|m| second_target(m).confidence = f64::NAN),
        WireError::Target {
            index: 1,
            source: geometry::GeometryError::OutOfRange("confidence")
        }
    );
    assert_eq!(
        truth_error(|m| m.objects[0].pose = None),
        missing("objects.pose")
    );
    assert_eq!(
        truth_error(|m| m.objects[0].mass = 0.0),
        WireError::OutOfRange {
            message: "ground truth",
            field: "objects.mass",
            reason: "is not positive"
        }
    );
    assert_eq!(
        truth_error(|m| m.objects[0].radius = f64::NAN),
        WireError::NonFinite {
            message: "ground truth",
            field: "objects.radius"
        }
    );
}

fn report() -> SequenceReport {
    SequenceReport {
        schema_version: SequenceReport::SCHEMA_VERSION,
        stamp_ns: 12_000_000_000,
        phase: SequencePhase::GaveUp.into(),
        removed: 1,
        tasks: 2,
        outcome: "no_targets".into(),
        reason: "no targets in the view; none in 10 views".into(),
        steps: vec!["task 2 ended at t=11.000s: no_contact".into()],
    }
}

#[test]
fn a_sequence_report_round_trips_and_names_its_phase() {
    let back = decode::<SequenceReport>(&encode(&report())).unwrap();
    assert_eq!(back, report());
    assert_eq!(back.phase().word(), "gave up");
    assert!(back.phase().is_over());
    assert!(!SequencePhase::Running.is_over());
}

#[test]
fn sequence_reports_a_receiver_cannot_use_are_refused() {
    for (phase, field) in [(0, "phase"), (99, "phase")] {
        let mut m = report();
        m.phase = phase;
        assert!(
            matches!(decode::<SequenceReport>(&encode(&m)), Err(WireError::OutOfRange { field: f, .. }) if f == field)
        );
    }
    let mut m = report();
    m.steps = vec!["a step".into(); MAX_SEQUENCE_STEPS + 1];
    assert!(matches!(
        decode::<SequenceReport>(&encode(&m)),
        Err(WireError::OutOfRange { field: "steps", .. })
    ));
}

#[test]
fn ground_truth_without_targets_still_carries_the_objects() {
    let mut msg = truth();
    msg.targets = None;
    let back = decode::<GroundTruth>(&encode(&msg)).unwrap();
    assert_eq!(back.targets, None);
    assert_eq!(back.objects[0].name, "stick");
}

fn finite() -> impl Strategy<Value = f64> {
    -1e3..1e3_f64
}

fn rotation() -> impl Strategy<Value = UnitQuaternion<f64>> {
    (-3.1..3.1_f64, -1.5..1.5_f64, -3.1..3.1_f64)
        .prop_map(|(r, p, y)| UnitQuaternion::from_euler_angles(r, p, y))
}

fn wire_pose() -> impl Strategy<Value = Pose> {
    ([finite(), finite(), finite()], rotation()).prop_map(|(position, q)| {
        Pose::from(&cloud::Pose::from_isometry(&Isometry3::from_parts(
            Translation3::from(nalgebra::Vector3::from(position)),
            q,
        )))
    })
}

fn wire_frame() -> impl Strategy<Value = DepthFrame> {
    (1..12_u32, 1..12_u32).prop_flat_map(|(width, height)| {
        (
            any::<u64>(),
            (1.0..2000.0_f64, 1.0..2000.0_f64, finite(), finite()),
            wire_pose(),
            proptest::collection::vec(any::<u16>(), (width * height) as usize),
        )
            .prop_map(
                move |(stamp_ns, (fx, fy, cx, cy), pose, depth)| DepthFrame {
                    schema_version: 1,
                    stamp_ns,
                    intrinsics: Some(Intrinsics {
                        width,
                        height,
                        fx,
                        fy,
                        cx,
                        cy,
                    }),
                    base_from_camera: Some(pose),
                    depth_mm: depth.iter().flat_map(|mm| mm.to_le_bytes()).collect(),
                },
            )
    })
}

fn geometry_target() -> impl Strategy<Value = geometry::Target> {
    (
        [finite(), finite(), finite()],
        rotation(),
        0.01..3.0_f64,
        0.0..=1.0_f64,
        0.0..0.1_f64,
        any::<u32>(),
    )
        .prop_map(|(p, q, length, confidence, uncertainty_m, points)| {
            let pose = Isometry3::from_parts(Translation3::from(nalgebra::Vector3::from(p)), q);
            geometry::Target {
                confidence,
                uncertainty_m,
                points,
                ..target(pose, length)
            }
        })
}

proptest! {
    #[test]
    fn depth_frames_round_trip_bit_for_bit(msg in wire_frame()) {
        let back = decode::<DepthFrame>(&encode(&msg)).unwrap();
        prop_assert_eq!(&back, &msg);
        // And through the metric frame the rest of the code uses.
        let metric = cloud::DepthFrame::try_from(&back).unwrap();
        prop_assert_eq!(DepthFrame::from(&metric), msg);
    }

    #[test]
    fn metric_depth_survives_within_half_a_millimetre(
        depth in proptest::collection::vec(prop_oneof![Just(f32::NAN), 0.001..65.5_f32], 6),
    ) {
        let sent = frame(3, 2, depth);
        let wire = decode::<DepthFrame>(&encode(&DepthFrame::from(&sent))).unwrap();
        let back = cloud::DepthFrame::try_from(&wire).unwrap();
        prop_assert_eq!(back.intrinsics, sent.intrinsics);
        prop_assert_eq!(back.base_from_camera, sent.base_from_camera);
        for (a, b) in sent.depth_m.iter().zip(&back.depth_m) {
            if a.is_nan() {
                prop_assert!(b.is_nan());
            } else {
                prop_assert!((a - b).abs() <= 0.0005 + 1e-5 * a, "{} -> {}", a, b);
            }
        }
    }

    #[test]
    fn ground_truth_round_trips(
        stamp_ns in any::<u64>(),
        source in "[a-z-]{0,20}",
        targets in proptest::collection::vec(geometry_target(), 0..4),
        objects in proptest::collection::vec(
            ("[a-z0-9-]{0,12}", wire_pose(), 0.01..3.0_f64, 0.001..0.2_f64, 0.01..50.0_f64),
            0..4,
        ),
    ) {
        let set = geometry::TargetSet { frame_stamp_ns: stamp_ns, source, targets };
        let objects: Vec<ObjectPose> = objects
            .into_iter()
            .map(|(name, pose, length, radius, mass)| ObjectPose {
                name, pose: Some(pose), length, radius, mass,
            })
            .collect();
        let msg = GroundTruth::new(stamp_ns, Some(&set), objects);
        let back = decode::<GroundTruth>(&encode(&msg)).unwrap();
        prop_assert_eq!(&back, &msg);
        let back_set = geometry::TargetSet::try_from(back.targets.as_ref().unwrap()).unwrap();
        prop_assert_eq!(back_set, set);
    }

    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..256)) {
        let _ = decode::<DepthFrame>(&bytes);
        let _ = decode::<GroundTruth>(&bytes);
        let _ = decode::<SequenceReport>(&bytes);
    }
}
