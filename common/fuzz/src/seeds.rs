//! One valid input per fuzz target, built with the code the binaries use
//! (`DepthFrame::from`, `cloud::reduce`, `GroundTruth::new`, …): the seed
//! corpora `examples/write_seeds.rs` writes, and the encodings
//! `common/tests/wire_fuzz_bodies.rs` truncates and mutates. Fields left at
//! their defaults keep the seeds valid when messages gain fields.

use common::cloud::{self, ReduceParams};
use common::flight_log;
use common::geometry;
use common::wire::{
    self, Ack, CommandRequest, DepthFrame, EdgeEvent, EdgeState, EventHistory, EventKind,
    GroundTruth, Heartbeat, ObjectPose, ParamInfo, ParamProblem, ParamValue, ParamsRequest,
    RequestHeader, SequencePhase, SequenceReport, TargetsRequest, TaskCommandKind, WireMessage,
};

use crate::bodies::{FLIGHT_LOG_RECORDS, SMALL_BOX, pose};

/// A seed: the target it is for, a file name, the input.
pub struct Seed {
    pub target: &'static str,
    pub name: String,
    pub bytes: Vec<u8>,
}

/// Every seed; each target has at least one.
pub fn seeds() -> Vec<Seed> {
    let frame = depth_frame(32, 24);
    let wire_frame = DepthFrame::from(&frame);
    let (box_min, box_max) = SMALL_BOX;
    let params = ReduceParams::new(box_min, box_max, 0.05).expect("a valid reduction");
    let reduced = cloud::reduce(&frame, &params);
    let raw_points = zstd::bulk::decompress(&reduced.points_zstd, reduced.point_count as usize * 6)
        .expect("reduce writes a valid zstd frame");
    let mut image = vec![8_u8];
    image.extend_from_slice(&DepthFrame::from(&depth_frame(8, 6)).depth_mm);
    let mut all = vec![
        seed("wire_depth_frame", "depth-32x24", wire::encode(&wire_frame)),
        seed("depth_frame_image", "depth-8x6", image),
        seed(
            "wire_ground_truth",
            "one-stick",
            wire::encode(&ground_truth()),
        ),
        seed("wire_edge_state", "reach", wire::encode(&edge_state())),
        seed("wire_heartbeat", "beat", wire::encode(&heartbeat())),
        seed("wire_edge_event", "state", wire::encode(&event(3))),
        seed("wire_event_history", "two", wire::encode(&history())),
        seed("wire_command_request", "start", wire::encode(&command())),
        seed("wire_targets_request", "one", wire::encode(&targets())),
        seed(
            "wire_params_request",
            "set",
            wire::encode(&params_request()),
        ),
        seed("wire_ack", "params", wire::encode(&ack())),
        seed("wire_sequence_report", "running", wire::encode(&sequence())),
        seed("wire_reduced_cloud", "wall", wire::encode(&reduced)),
        seed("reduced_cloud_points", "wall-raw", raw_points),
        seed(
            "reduced_cloud_points",
            "wall-zstd",
            reduced.points_zstd.clone(),
        ),
    ];
    all.extend(flight_log_seeds());
    all
}

fn seed(target: &'static str, name: &str, bytes: Vec<u8>) -> Seed {
    Seed {
        target,
        name: name.to_owned(),
        bytes,
    }
}

/// A wall 1.5 m in front of a camera looking along the base's z, rising to
/// the right, with a few pixels without a return.
fn depth_frame(width: u32, height: u32) -> cloud::DepthFrame {
    let depth_m = (0..width * height)
        .map(|i| match i % 17 {
            0 => f32::NAN,
            _ => 1.5 + (i % width) as f32 * 0.002,
        })
        .collect();
    cloud::DepthFrame {
        stamp_ns: 1_000_000_000,
        intrinsics: cloud::Intrinsics {
            width,
            height,
            fx: 0.9 * f64::from(width),
            fy: 0.9 * f64::from(width),
            cx: (f64::from(width) - 1.0) / 2.0,
            cy: (f64::from(height) - 1.0) / 2.0,
        },
        base_from_camera: cloud::Pose {
            position: [0.0, 0.0, 0.0],
            orientation: [1.0, 0.0, 0.0, 0.0],
        },
        depth_m,
    }
}

fn stick(y: f64) -> geometry::Target {
    let position = [0.7, y, 0.5];
    geometry::Target {
        grasp: geometry::GraspFrame {
            position,
            x_axis: [0.0, 0.0, 1.0],
            y_axis: [0.0, -1.0, 0.0],
            z_axis: [1.0, 0.0, 0.0],
        },
        field: geometry::InteractionField {
            p0: [0.7, y, 0.1],
            p1: [0.7, y, 0.9],
            radius: 0.1,
        },
        length: 0.8,
        confidence: 0.9,
        uncertainty_m: 0.01,
        points: 412,
    }
}

fn target_set() -> geometry::TargetSet {
    geometry::TargetSet {
        frame_stamp_ns: 1_000_000_000,
        source: "perception".to_owned(),
        targets: vec![stick(-0.1), stick(0.2)],
    }
}

fn ground_truth() -> GroundTruth {
    let object = ObjectPose {
        name: "stick-1".to_owned(),
        pose: Some(pose([0.8, -0.1, 0.45], [1.0, 0.0, 0.0, 0.0])),
        length: 1.0,
        radius: 0.02,
        mass: 2.0,
        ..ObjectPose::default()
    };
    GroundTruth::new(1_000_000_000, Some(&target_set()), vec![object])
}

fn edge_state() -> EdgeState {
    EdgeState {
        schema_version: EdgeState::SCHEMA_VERSION,
        stamp_ns: 2_000_000_000,
        cycle: 2000,
        fsm_state: "Reach".to_owned(),
        commanding: true,
        i_m: true,
        stiffness: vec![1000.0, 1000.0, 1000.0, 100.0, 100.0, 100.0],
        damping: vec![63.2, 63.2, 63.2, 6.3, 6.3, 6.3],
        f_ext: vec![0.5, -0.2, 3.1, 0.0, 0.01, 0.0],
        tcp: Some(pose([0.6, 0.0, 0.5], [0.0, 0.7071, 0.7071, 0.0])),
        tcp_desired: Some(pose([0.61, 0.0, 0.5], [0.0, 0.7071, 0.7071, 0.0])),
        q: vec![0.0, 0.5, 0.0, -1.2, 0.0, 0.8, 0.0],
        link: "UP".to_owned(),
        heartbeat_seq: 20,
        heartbeat_sent_ns: 1_990_000_000,
        last_event_seq: 3,
        targets: 2,
        step_p99_ns: 41_000,
        ..EdgeState::default()
    }
}

fn heartbeat() -> Heartbeat {
    Heartbeat {
        schema_version: Heartbeat::SCHEMA_VERSION,
        seq: 20,
        sent_ns: 1_990_000_000,
        ..Heartbeat::default()
    }
}

fn event(seq: u64) -> EdgeEvent {
    EdgeEvent {
        schema_version: EdgeEvent::SCHEMA_VERSION,
        seq,
        stamp_ns: 1_500_000_000 + seq,
        kind: EventKind::State as i32,
        text: "Homing -> Reach".to_owned(),
        from: "Homing".to_owned(),
        to: "Reach".to_owned(),
        ..EdgeEvent::default()
    }
}

fn history() -> EventHistory {
    EventHistory {
        schema_version: EventHistory::SCHEMA_VERSION,
        events: vec![event(2), event(3)],
        oldest_seq: 1,
        ..EventHistory::default()
    }
}

/// A request header as a station sends it.
fn header() -> Option<RequestHeader> {
    Some(RequestHeader {
        session_id: 0x5eed,
        seq: 4,
        sent_ns: 1_990_000_000,
        expires_ns: 2_990_000_000,
        boot_id: 0xb007,
        ..RequestHeader::default()
    })
}

fn command() -> CommandRequest {
    CommandRequest {
        schema_version: CommandRequest::SCHEMA_VERSION,
        request_id: "station-1-start".to_owned(),
        command: TaskCommandKind::Start as i32,
        header: header(),
        ..CommandRequest::default()
    }
}

fn targets() -> TargetsRequest {
    TargetsRequest {
        schema_version: TargetsRequest::SCHEMA_VERSION,
        request_id: "station-1-targets".to_owned(),
        targets: Some((&target_set()).into()),
        header: header(),
        ..TargetsRequest::default()
    }
}

fn params_request() -> ParamsRequest {
    ParamsRequest {
        schema_version: ParamsRequest::SCHEMA_VERSION,
        request_id: "station-1-params".to_owned(),
        set: vec![
            ParamValue {
                key: "fsm.hold.duration_s".to_owned(),
                value: 1.5,
                ..ParamValue::default()
            },
            ParamValue {
                key: "link.policy.grasped".to_owned(),
                word: "hold".to_owned(),
                ..ParamValue::default()
            },
        ],
        check_version: true,
        if_version: 3,
        header: header(),
        ..ParamsRequest::default()
    }
}

fn ack() -> Ack {
    Ack {
        schema_version: Ack::SCHEMA_VERSION,
        request_id: "station-1-params".to_owned(),
        reason: "1 value out of range".to_owned(),
        stamp_ns: 2_000_000_000,
        params_version: 3,
        params: vec![ParamInfo {
            key: "link.policy.grasped".to_owned(),
            value: 1.0,
            choices: vec!["hold".to_owned(), "place".to_owned()],
            ..ParamInfo::default()
        }],
        problems: vec![ParamProblem {
            key: "fsm.hold.duration_s".to_owned(),
            reason: "above the maximum".to_owned(),
            min: 0.0,
            max: 10.0,
            ..ParamProblem::default()
        }],
        ..Ack::default()
    }
}

fn sequence() -> SequenceReport {
    SequenceReport {
        schema_version: SequenceReport::SCHEMA_VERSION,
        stamp_ns: 2_000_000_000,
        phase: SequencePhase::Running as i32,
        removed: 1,
        tasks: 2,
        steps: vec!["looked: 2 sticks".to_owned(), "started task 2".to_owned()],
        ..SequenceReport::default()
    }
}

/// One record of each type, behind the byte [`crate::bodies::flight_log_records`] picks it by.
fn flight_log_seeds() -> Vec<Seed> {
    let records: [(&str, Vec<u8>); FLIGHT_LOG_RECORDS as usize] = [
        (
            "cycle",
            prost::Message::encode_to_vec(&flight_log::Cycle {
                cycle: 7,
                t_ns: 7_000_000,
                q: vec![0.0, 0.5, 0.0, -1.2, 0.0, 0.8, 0.0],
                k_diag: vec![1000.0; 6],
                state: "Reach".to_owned(),
                step_time_ns: 40_000,
                ..flight_log::Cycle::default()
            }),
        ),
        (
            "cycle-input",
            prost::Message::encode_to_vec(&flight_log::CycleInput {
                cycle: 7,
                robot_time_ns: 7_000_000,
                q: vec![0.0, 0.5, 0.0, -1.2, 0.0, 0.8, 0.0],
                session: 4,
                quality: 3,
                ..flight_log::CycleInput::default()
            }),
        ),
        (
            "event",
            prost::Message::encode_to_vec(&flight_log::Event {
                cycle: 7,
                t_ns: 7_000_000,
                kind: EventKind::SafetyTrip as i32,
                detail: "joint 4 torque".to_owned(),
                ..flight_log::Event::default()
            }),
        ),
        (
            "targets",
            prost::Message::encode_to_vec(&flight_log::Targets {
                cycle: 7,
                json: r#"{"targets":[]}"#.to_owned(),
                ..flight_log::Targets::default()
            }),
        ),
        (
            "command",
            prost::Message::encode_to_vec(&flight_log::Command {
                cycle: 7,
                command: "start".to_owned(),
                ..flight_log::Command::default()
            }),
        ),
        (
            "config",
            prost::Message::encode_to_vec(&flight_log::Config {
                edge_toml: "[fsm]\n".to_owned(),
                ..flight_log::Config::default()
            }),
        ),
        (
            "param-change",
            prost::Message::encode_to_vec(&flight_log::ParamChange {
                cycle: 7,
                version: 1,
                changes: vec![flight_log::ParamValue {
                    key: "fsm.hold.duration_s".to_owned(),
                    old: 2.0,
                    new: 1.5,
                    ..flight_log::ParamValue::default()
                }],
                ..flight_log::ParamChange::default()
            }),
        ),
        (
            "stats",
            prost::Message::encode_to_vec(&flight_log::Stats {
                cycle: 1000,
                answers: 1000,
                step_p99_ns: 41_000,
                ..flight_log::Stats::default()
            }),
        ),
    ];
    records
        .into_iter()
        .zip(0_u8..)
        .map(|((name, record), which)| {
            let mut bytes = vec![which];
            bytes.extend(record);
            seed("flight_log_records", name, bytes)
        })
        .collect()
}
