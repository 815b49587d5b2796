//! The station recorder's MCAP files read back with the `mcap` crate: schemas
//! embedded for every channel, the Foxglove messages decoded to the values put
//! in, raw wire messages byte for byte, and a killed or cut file read up to its
//! last complete chunk.

use std::collections::BTreeMap;
use std::io::Cursor;
use std::path::PathBuf;

use common::geometry::{GraspFrame, InteractionField, Target, TargetSet};
use common::wire;
use foxglove::messages as foxglove;
use mcap::read::Options;
use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};
use prost::Message;
use prost_types::FileDescriptorSet;
use station::link::record::{
    CLOUD_TOPIC, FLUSH_INTERVAL, RecordError, StationRecorder, TARGETS_TOPIC, TF_TOPIC,
};

const STATE_TOPIC: &str = "/robot/state";
/// 100 Hz.
const STATE_PERIOD_NS: u64 = 10_000_000;
/// Station clock at the start of a synthetic recording.
const T0_NS: u64 = 1_700_000_000_000_000_000;

fn temp_path(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("station-record-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// One message as a reader sees it.
struct Read {
    topic: String,
    schema_name: String,
    log_time: u64,
    publish_time: u64,
    data: Vec<u8>,
}

/// Messages up to the end of the file or its last complete chunk, and whether
/// reading stopped early.
fn read_messages(bytes: &[u8]) -> (Vec<Read>, bool) {
    let stream = mcap::MessageStream::new_with_options(bytes, Options::IgnoreEndMagic.into())
        .expect("an MCAP header");
    let mut out = Vec::new();
    for item in stream {
        let Ok(m) = item else {
            return (out, true);
        };
        out.push(Read {
            topic: m.channel.topic.clone(),
            schema_name: m
                .channel
                .schema
                .as_ref()
                .map(|s| s.name.clone())
                .unwrap_or_default(),
            log_time: m.log_time,
            publish_time: m.publish_time,
            data: m.data.into_owned(),
        });
    }
    (out, false)
}

fn target(
    position: [f64; 3],
    rotation: UnitQuaternion<f64>,
    radius: f64,
    confidence: f64,
) -> Target {
    let grasp = GraspFrame::from_isometry(&Isometry3::from_parts(
        Translation3::from(Vector3::from(position)),
        rotation,
    ));
    let axis = Vector3::from(grasp.x_axis);
    let centre = Vector3::from(position);
    Target {
        grasp,
        field: InteractionField {
            p0: (centre - 0.3 * axis).into(),
            p1: (centre + 0.2 * axis).into(),
            radius,
        },
        length: 0.5,
        confidence,
        uncertainty_m: 0.01,
        points: 420,
    }
}

fn targets() -> TargetSet {
    TargetSet {
        frame_stamp_ns: 5_000_000_000,
        source: "perception".into(),
        targets: vec![
            target(
                [0.6, -0.1, 0.3],
                UnitQuaternion::from_euler_angles(0.2, -1.3, 0.4),
                0.05,
                0.91,
            ),
            target(
                [0.7, 0.2, 0.25],
                UnitQuaternion::from_euler_angles(-0.4, 0.1, 2.0),
                0.07,
                0.48,
            ),
        ],
    }
}

fn cloud() -> Vec<[f32; 3]> {
    (0..1000)
        .map(|i| {
            let i = i as f32;
            [0.5 + 1e-3 * i, -0.2 + 2e-4 * i, 0.1 * (0.01 * i).sin()]
        })
        .collect()
}

fn depth_frame() -> wire::DepthFrame {
    wire::DepthFrame::from(&common::cloud::DepthFrame {
        stamp_ns: 5_000_000_000,
        intrinsics: common::cloud::Intrinsics {
            width: 4,
            height: 2,
            fx: 500.0,
            fy: 500.0,
            cx: 2.0,
            cy: 1.0,
        },
        base_from_camera: common::cloud::Pose {
            position: [0.1, 0.2, 1.0],
            orientation: [1.0, 0.0, 0.0, 0.0],
        },
        depth_m: vec![1.0, 1.25, f32::NAN, 2.0, 0.5, 0.75, 3.0, 1.5],
    })
}

fn fq(m: &foxglove::Quaternion) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(Quaternion::new(m.w, m.x, m.y, m.z))
}

fn fv(v: &foxglove::Vector3) -> Vector3<f64> {
    Vector3::new(v.x, v.y, v.z)
}

/// Foxglove's Timestamp in ns.
fn ns(t: &foxglove::Timestamp) -> u64 {
    t.total_nanos()
}

/// The raw messages of a recording: (topic, message, log, publish, bytes).
fn raw_messages() -> Vec<(&'static str, &'static str, u64, u64, Vec<u8>)> {
    vec![
        (
            "/camera/depth",
            "DepthFrame",
            T0_NS,
            5_000_000_000,
            wire::encode(&depth_frame()),
        ),
        (
            "/targets/published",
            "TargetSet",
            T0_NS + 3_000_000,
            5_000_000_000,
            wire::TargetSet::from(&targets()).encode_to_vec(),
        ),
        (
            "/camera/depth",
            "DepthFrame",
            T0_NS + 33_000_000,
            5_033_000_000,
            wire::encode(&depth_frame()),
        ),
    ]
}

/// A file with every kind of message, finished.
fn record_all_kinds(name: &str) -> Vec<u8> {
    let path = temp_path(name);
    let mut rec = StationRecorder::create(&path).unwrap();
    for (topic, message, log, publish, bytes) in raw_messages() {
        rec.record_raw(topic, message, log, publish, &bytes)
            .unwrap();
    }
    rec.record_cloud(5_000_000_000, &cloud()).unwrap();
    rec.record_targets(5_010_000_000, &targets()).unwrap();
    let q = UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3);
    rec.record_tcp(5_020_000_000, [0.4, 0.05, 0.6], &q).unwrap();
    rec.finish().unwrap();
    std::fs::read(&path).unwrap()
}

fn only<'a>(messages: &'a [Read], topic: &str) -> &'a Read {
    let mut on_topic = messages.iter().filter(|m| m.topic == topic);
    let first = on_topic
        .next()
        .unwrap_or_else(|| panic!("no message on {topic}"));
    assert!(
        on_topic.next().is_none(),
        "more than one message on {topic}"
    );
    first
}

#[test]
fn every_channel_embeds_a_protobuf_schema_that_defines_its_message() {
    let bytes = record_all_kinds("schemas.mcap");
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
    let by_topic: BTreeMap<&str, &str> = summary
        .channels
        .values()
        .map(|c| (c.topic.as_str(), c.schema.as_ref().unwrap().name.as_str()))
        .collect();
    assert_eq!(
        by_topic,
        BTreeMap::from([
            ("/camera/depth", "debris.wire.DepthFrame"),
            ("/targets/published", "debris.wire.TargetSet"),
            (CLOUD_TOPIC, "foxglove.PointCloud"),
            (TARGETS_TOPIC, "foxglove.SceneUpdate"),
            (TF_TOPIC, "foxglove.FrameTransform"),
        ])
    );
    for channel in summary.channels.values() {
        assert_eq!(channel.message_encoding, "protobuf");
        let schema = channel.schema.as_ref().unwrap();
        assert_eq!(schema.encoding, "protobuf");
        assert!(!schema.data.is_empty());
        let set = FileDescriptorSet::decode(&schema.data[..]).unwrap();
        let (package, message) = schema.name.rsplit_once('.').unwrap();
        let defined = set
            .file
            .iter()
            .any(|f| f.package() == package && f.message_type.iter().any(|m| m.name() == message));
        assert!(defined, "{} is not in its descriptors", schema.name);
        // A reader resolves every import from the embedded set alone.
        for file in &set.file {
            for dependency in &file.dependency {
                assert!(
                    set.file.iter().any(|f| f.name() == dependency),
                    "{}: {dependency} missing",
                    schema.name
                );
            }
        }
    }
    assert_eq!(summary.stats.unwrap().message_count, 6);
}

#[test]
fn raw_messages_round_trip_byte_for_byte() {
    let bytes = record_all_kinds("raw.mcap");
    let (messages, truncated) = read_messages(&bytes);
    assert!(!truncated);
    let raw: Vec<_> = messages
        .iter()
        .filter(|m| m.schema_name.starts_with("debris.wire."))
        .map(|m| {
            (
                m.topic.as_str(),
                &m.schema_name["debris.wire.".len()..],
                m.log_time,
                m.publish_time,
                m.data.clone(),
            )
        })
        .collect();
    assert_eq!(raw, raw_messages());
    let back: wire::DepthFrame = wire::decode(&raw[0].4).unwrap();
    assert_eq!(back, depth_frame());
}

#[test]
fn the_cloud_is_a_foxglove_point_cloud_in_the_base_frame() {
    let bytes = record_all_kinds("cloud.mcap");
    let (messages, _) = read_messages(&bytes);
    let m = only(&messages, CLOUD_TOPIC);
    assert_eq!(m.publish_time, 5_000_000_000);
    let pc = foxglove::PointCloud::decode(&m.data[..]).unwrap();
    assert_eq!(pc.frame_id, "base");
    assert_eq!(ns(pc.timestamp.as_ref().unwrap()), 5_000_000_000);
    assert_eq!(pc.point_stride, 12);
    let fields: Vec<_> = pc
        .fields
        .iter()
        .map(|f| (f.name.as_str(), f.offset, f.r#type))
        .collect();
    assert_eq!(fields, [("x", 0, 7), ("y", 4, 7), ("z", 8, 7)]);
    let points = cloud();
    assert_eq!(pc.data.len(), 12 * points.len());
    for (chunk, p) in pc.data.chunks_exact(12).zip(&points) {
        let v: Vec<f32> = chunk
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
            .collect();
        assert_eq!(v, p);
    }
    let origin = pc.pose.unwrap();
    assert_eq!(fv(origin.position.as_ref().unwrap()), Vector3::zeros());
    assert_eq!(
        fq(origin.orientation.as_ref().unwrap()),
        UnitQuaternion::identity()
    );
}

#[test]
fn targets_are_a_scene_of_grasp_frames_and_field_cylinders() {
    let bytes = record_all_kinds("targets.mcap");
    let (messages, _) = read_messages(&bytes);
    let m = only(&messages, TARGETS_TOPIC);
    let update = foxglove::SceneUpdate::decode(&m.data[..]).unwrap();
    assert_eq!(update.deletions.len(), 1);
    assert_eq!(
        update.deletions[0].r#type,
        foxglove::scene_entity_deletion::Type::All as i32
    );
    let set = targets();
    assert_eq!(update.entities.len(), 2);
    for (i, (entity, t)) in update.entities.iter().zip(&set.targets).enumerate() {
        assert_eq!(entity.id, format!("target-{i}"));
        assert_eq!(entity.frame_id, "base");
        assert_eq!(ns(entity.timestamp.as_ref().unwrap()), 5_010_000_000);

        assert_eq!(entity.cylinders.len(), 1);
        let c = &entity.cylinders[0];
        let (p0, p1) = (Point3::from(t.field.p0), Point3::from(t.field.p1));
        let length = (p1 - p0).norm();
        let size = fv(c.size.as_ref().unwrap());
        let expected = Vector3::new(2.0 * t.field.radius, 2.0 * t.field.radius, length);
        assert!((size - expected).norm() < 1e-12, "{size} vs {expected}");
        let pose = c.pose.as_ref().unwrap();
        let centre = fv(pose.position.as_ref().unwrap());
        assert!((centre - nalgebra::center(&p0, &p1).coords).norm() < 1e-12);
        let z = fq(pose.orientation.as_ref().unwrap()) * Vector3::z();
        assert!((z - (p1 - p0) / length).norm() < 1e-9, "cylinder z {z}");
        assert!(
            c.color.as_ref().unwrap().a < 1.0,
            "the field is translucent"
        );

        assert_eq!(entity.arrows.len(), 3);
        let axes = [t.grasp.x_axis, t.grasp.y_axis, t.grasp.z_axis];
        let rgb = [[1, 0, 0], [0, 1, 0], [0, 0, 1]];
        for ((arrow, axis), dominant) in entity.arrows.iter().zip(axes).zip(rgb) {
            let pose = arrow.pose.as_ref().unwrap();
            assert!(
                (fv(pose.position.as_ref().unwrap()) - Vector3::from(t.grasp.position)).norm()
                    < 1e-12
            );
            let direction = fq(pose.orientation.as_ref().unwrap()) * Vector3::x();
            assert!(
                (direction - Vector3::from(axis)).norm() < 1e-9,
                "arrow {direction} vs {axis:?}"
            );
            let c = arrow.color.as_ref().unwrap();
            let brightest = [c.r, c.g, c.b]
                .iter()
                .enumerate()
                .max_by(|a, b| a.1.total_cmp(b.1))
                .unwrap()
                .0;
            assert_eq!(dominant[brightest], 1);
        }

        assert_eq!(entity.texts.len(), 1);
        assert!(
            entity.texts[0]
                .text
                .contains(&format!("{:.2}", t.confidence)),
            "{}",
            entity.texts[0].text
        );
    }
}

#[test]
fn the_tcp_is_a_transform_from_base() {
    let bytes = record_all_kinds("tcp.mcap");
    let (messages, _) = read_messages(&bytes);
    let m = only(&messages, TF_TOPIC);
    assert_eq!(m.publish_time, 5_020_000_000);
    let tf = foxglove::FrameTransform::decode(&m.data[..]).unwrap();
    assert_eq!(
        (tf.parent_frame_id.as_str(), tf.child_frame_id.as_str()),
        ("base", "tcp")
    );
    assert_eq!(ns(tf.timestamp.as_ref().unwrap()), 5_020_000_000);
    assert_eq!(
        fv(tf.translation.as_ref().unwrap()),
        Vector3::new(0.4, 0.05, 0.6)
    );
    let q = UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3);
    assert!(fq(tf.rotation.as_ref().unwrap()).angle_to(&q) < 1e-12);
}

#[test]
fn unknown_messages_and_changed_topic_types_are_refused() {
    let mut rec = StationRecorder::new(Cursor::new(Vec::new())).unwrap();
    let err = rec
        .record_raw("/x", "NoSuchMessage", 1, 1, b"")
        .unwrap_err();
    assert!(
        matches!(&err, RecordError::UnknownMessage(name) if name == "debris.wire.NoSuchMessage"),
        "{err}"
    );
    rec.record_raw("/x", "DepthFrame", 1, 1, b"").unwrap();
    let err = rec.record_raw("/x", "GroundTruth", 2, 2, b"").unwrap_err();
    assert!(
        matches!(&err, RecordError::TopicSchema { recorded, .. } if recorded == "debris.wire.DepthFrame"),
        "{err}"
    );
    let err = rec
        .record_raw(TF_TOPIC, "DepthFrame", 3, 3, b"")
        .unwrap_err();
    assert!(
        matches!(&err, RecordError::TopicSchema { recorded, .. } if recorded == "foxglove.FrameTransform"),
        "{err}"
    );
}

/// `seconds` of 100 Hz state, log times on a synthetic station clock; the
/// payload of message i is its index.
fn record_state(
    rec: &mut StationRecorder<impl std::io::Write + std::io::Seek>,
    seconds: u64,
) -> u64 {
    let n = seconds * 1_000_000_000 / STATE_PERIOD_NS;
    for i in 0..n {
        let t = i * STATE_PERIOD_NS;
        rec.record_raw(STATE_TOPIC, "GroundTruth", T0_NS + t, t, &i.to_le_bytes())
            .unwrap();
    }
    n
}

fn index(m: &Read) -> u64 {
    u64::from_le_bytes(m.data[..].try_into().unwrap())
}

#[test]
fn a_killed_recorder_loses_at_most_the_flush_interval() {
    let path = temp_path("killed.mcap");
    let mut rec = StationRecorder::create(&path).unwrap();
    let n = record_state(&mut rec, 3);
    // No finish and no Drop: what a kill leaves on disk.
    std::mem::forget(rec);
    let bytes = std::fs::read(&path).unwrap();
    let (messages, truncated) = read_messages(&bytes);
    assert!(truncated);
    let per_interval = FLUSH_INTERVAL.as_nanos() as u64 / STATE_PERIOD_NS;
    let kept = messages.len() as u64;
    assert!(
        kept + per_interval >= n && kept < n,
        "{kept} of {n} messages kept"
    );
    for (i, m) in messages.iter().enumerate() {
        assert_eq!(index(m), i as u64);
    }
}

#[test]
fn a_file_cut_after_a_chunk_reads_the_complete_chunks() {
    let path = temp_path("cut.mcap");
    let mut rec = StationRecorder::create(&path).unwrap();
    let n = record_state(&mut rec, 3);
    rec.finish().unwrap();
    let bytes = std::fs::read(&path).unwrap();

    let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
    let mut chunks = summary.chunk_indexes.clone();
    chunks.sort_by_key(|c| c.chunk_start_offset);
    // At least one chunk per flush interval of log time.
    assert!(chunks.len() >= 5, "{} chunks", chunks.len());
    assert_eq!(
        chunks.last().unwrap().message_end_time,
        T0_NS + (n - 1) * STATE_PERIOD_NS
    );

    for (k, chunk) in chunks.iter().enumerate() {
        // Log times rise by one period a message from T0_NS.
        let expected = ((chunk.message_end_time - T0_NS) / STATE_PERIOD_NS + 1) as usize;
        let after_chunk =
            chunk.chunk_start_offset + chunk.chunk_length + chunk.message_index_length;
        let mut cuts = vec![after_chunk];
        if let Some(next) = chunks.get(k + 1) {
            cuts.push(next.chunk_start_offset + next.chunk_length / 2);
        }
        for cut in cuts {
            let (messages, _) = read_messages(&bytes[..cut as usize]);
            assert_eq!(
                messages.len(),
                expected,
                "cut at byte {cut}, after chunk {k}"
            );
            for (i, m) in messages.iter().enumerate() {
                assert_eq!(index(m), i as u64);
            }
        }
    }
}

/// The independent reader: Python's `mcap` package, from `DEBRIS_PYTHON`.
#[test]
fn the_python_mcap_reader_reads_the_same_messages() {
    let Some(python) = std::env::var_os("DEBRIS_PYTHON") else {
        assert!(
            std::env::var_os("CI").is_none(),
            "CI must set DEBRIS_PYTHON to a Python with the mcap package"
        );
        eprintln!("DEBRIS_PYTHON is not set: the Python station-log reader is not run");
        return;
    };
    let path = temp_path("python.mcap");
    let bytes = record_all_kinds("python.mcap");
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/python/read_station_log.py"
    );
    let out = std::process::Command::new(python)
        .arg(script)
        .arg(&path)
        .output()
        .expect("running the Python reader");
    assert!(
        out.status.success(),
        "the Python reader failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();

    let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
    assert_eq!(
        report["channels"].as_object().unwrap().len(),
        summary.channels.len()
    );
    for channel in summary.channels.values() {
        let seen = &report["channels"][&channel.topic];
        let schema = channel.schema.as_ref().unwrap();
        assert_eq!(seen["schema"], schema.name.as_str());
        assert_eq!(seen["schema_encoding"], "protobuf");
        assert_eq!(seen["message_encoding"], "protobuf");
        assert_eq!(seen["schema_bytes"], schema.data.len());
    }

    let (ours, _) = read_messages(&bytes);
    let theirs = report["messages"].as_array().unwrap();
    assert_eq!(theirs.len(), ours.len());
    for (seen, m) in theirs.iter().zip(&ours) {
        assert_eq!(seen["topic"], m.topic.as_str());
        assert_eq!(
            (seen["log_time"].as_u64(), seen["publish_time"].as_u64()),
            (Some(m.log_time), Some(m.publish_time))
        );
        if m.topic == CLOUD_TOPIC {
            let seen_cloud = &seen["cloud"];
            assert_eq!(seen_cloud["frame_id"], "base");
            assert_eq!(seen_cloud["fields"], serde_json::json!(["x", "y", "z"]));
            let points: Vec<[f32; 3]> =
                serde_json::from_value(seen_cloud["points"].clone()).unwrap();
            assert_eq!(points, cloud());
        } else if m.topic == TARGETS_TOPIC {
            let entities = seen["scene"]["entities"].as_array().unwrap();
            assert_eq!(entities.len(), 2);
            for (entity, t) in entities.iter().zip(&targets().targets) {
                assert_eq!(entity["arrows"], 3);
                let sizes: Vec<[f64; 3]> =
                    serde_json::from_value(entity["cylinder_sizes"].clone()).unwrap();
                let length = (Point3::from(t.field.p1) - Point3::from(t.field.p0)).norm();
                let d = 2.0 * t.field.radius;
                assert_eq!(sizes.len(), 1);
                assert!((Vector3::from(sizes[0]) - Vector3::new(d, d, length)).norm() < 1e-12);
            }
        } else if m.topic != TF_TOPIC {
            let hex: String = m.data.iter().map(|b| format!("{b:02x}")).collect();
            assert_eq!(seen["hex"], hex.as_str());
        }
    }
}
