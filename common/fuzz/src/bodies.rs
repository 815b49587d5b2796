//! The bodies of the wire fuzz targets: each takes arbitrary bytes and panics
//! where a decoder breaks what it promises. The libFuzzer targets in
//! `fuzz_targets/` call them, and `common/tests/wire_fuzz_bodies.rs` runs them
//! on the stable toolchain with the normal tests.
//!
//! Every top-level message goes through one generic round trip that compares
//! encodings, not fields, so a field added to a message needs no change here
//! (and NaNs, which never equal themselves, compare too).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use common::cloud::{self, ExpandError};
use common::flight_log;
use common::geometry;
use common::wire::{
    self, Ack, CommandRequest, DepthFrame, EdgeEvent, EdgeState, EventHistory, EventKind,
    GroundTruth, Heartbeat, Intrinsics, MAX_SEQUENCE_STEPS, ParamsRequest, Pose, Quaternion,
    ReducedCloud, SequencePhase, SequenceReport, TargetsRequest, TaskCommandKind, Vector3,
    WireMessage,
};

/// A body: whether the input, as it came, decoded (the seeds must).
pub type Body = fn(&[u8]) -> bool;

/// Every target by its `cargo fuzz` name.
pub const TARGETS: [(&str, Body); 15] = [
    ("wire_depth_frame", wire_depth_frame),
    ("depth_frame_image", depth_frame_image),
    ("wire_ground_truth", wire_ground_truth),
    ("wire_edge_state", wire_edge_state),
    ("wire_heartbeat", wire_heartbeat),
    ("wire_edge_event", wire_edge_event),
    ("wire_event_history", wire_event_history),
    ("wire_command_request", wire_command_request),
    ("wire_targets_request", wire_targets_request),
    ("wire_params_request", wire_params_request),
    ("wire_ack", wire_ack),
    ("wire_sequence_report", wire_sequence_report),
    ("wire_reduced_cloud", wire_reduced_cloud),
    ("reduced_cloud_points", reduced_cloud_points),
    ("flight_log_records", flight_log_records),
];

pub fn wire_depth_frame(bytes: &[u8]) -> bool {
    message::<DepthFrame>(bytes, depth_frame_converts)
}

pub fn wire_ground_truth(bytes: &[u8]) -> bool {
    message::<GroundTruth>(bytes, |truth| {
        if let Some(set) = &truth.targets {
            let targets = targets_convert(set);
            let again = GroundTruth::new(truth.stamp_ns, Some(&targets), truth.objects.clone());
            if let Err(e) = wire::decode::<GroundTruth>(&wire::encode(&again)) {
                panic!("ground truth: its targets, converted back, are refused: {e}");
            }
        }
        for object in &truth.objects {
            pose_converts("ground truth: objects.pose", object.pose.as_ref());
        }
    })
}

pub fn wire_edge_state(bytes: &[u8]) -> bool {
    message::<EdgeState>(bytes, |state| {
        for (field, values, n) in [
            ("stiffness", &state.stiffness, 6),
            ("damping", &state.damping, 6),
            ("f_ext", &state.f_ext, 6),
            ("q", &state.q, 7),
        ] {
            assert_eq!(values.len(), n, "edge state: {field}");
            assert!(values.iter().all(|v| v.is_finite()), "edge state: {field}");
        }
        pose_converts("edge state: tcp", state.tcp.as_ref());
        pose_converts("edge state: tcp_desired", state.tcp_desired.as_ref());
    })
}

pub fn wire_heartbeat(bytes: &[u8]) -> bool {
    message::<Heartbeat>(bytes, |_| {})
}

pub fn wire_edge_event(bytes: &[u8]) -> bool {
    message::<EdgeEvent>(bytes, |event| {
        assert_ne!(
            event.kind,
            EventKind::Unspecified as i32,
            "edge event: kind"
        );
    })
}

pub fn wire_event_history(bytes: &[u8]) -> bool {
    message::<EventHistory>(bytes, |history| {
        for event in &history.events {
            assert_ne!(event.kind, EventKind::Unspecified as i32, "event history");
        }
        assert!(
            history.events.windows(2).all(|w| w[0].seq < w[1].seq),
            "event history: seq not increasing"
        );
    })
}

pub fn wire_command_request(bytes: &[u8]) -> bool {
    message::<CommandRequest>(bytes, |request| {
        request_id_usable(&request.request_id);
        let kind = TaskCommandKind::try_from(request.command);
        assert!(
            matches!(
                kind,
                Ok(TaskCommandKind::Start
                    | TaskCommandKind::Pause
                    | TaskCommandKind::Resume
                    | TaskCommandKind::Abort)
            ),
            "command request: command {}",
            request.command
        );
    })
}

pub fn wire_targets_request(bytes: &[u8]) -> bool {
    message::<TargetsRequest>(bytes, |request| {
        request_id_usable(&request.request_id);
        let set = request.targets.as_ref();
        targets_convert(set.expect("targets request: an accepted request has targets"));
    })
}

/// The most values one parameter request may set.
const MAX_PARAMS: usize = 256;

pub fn wire_params_request(bytes: &[u8]) -> bool {
    message::<ParamsRequest>(bytes, |request| {
        request_id_usable(&request.request_id);
        assert!(request.set.len() <= MAX_PARAMS, "params request: set");
    })
}

pub fn wire_ack(bytes: &[u8]) -> bool {
    message::<Ack>(bytes, |ack| request_id_usable(&ack.request_id))
}

pub fn wire_sequence_report(bytes: &[u8]) -> bool {
    message::<SequenceReport>(bytes, |report| {
        let phase = SequencePhase::try_from(report.phase);
        assert!(
            phase.is_ok_and(|p| p != SequencePhase::Unspecified),
            "sequence report: phase {}",
            report.phase
        );
        assert!(report.steps.len() <= MAX_SEQUENCE_STEPS, "sequence report");
    })
}

pub fn wire_reduced_cloud(bytes: &[u8]) -> bool {
    message::<ReducedCloud>(bytes, |cloud| {
        let expanded = expand_within_header(cloud);
        assert!(
            !matches!(expanded, Err(ExpandError::Invalid(_))),
            "reduced cloud: accepted by decode, refused by expand: {expanded:?}"
        );
    })
}

/// A frame of `width` (the first byte) by as many rows as the rest holds
/// millimetres for: conversion to metres and to a camera-frame cloud.
pub fn depth_frame_image(bytes: &[u8]) -> bool {
    let Some((&width, depth)) = bytes.split_first() else {
        return false;
    };
    let width = u32::from(width).max(1);
    let height = (depth.len() / 2) as u32 / width;
    let pixels = width as usize * height as usize;
    let frame = DepthFrame {
        schema_version: DepthFrame::SCHEMA_VERSION,
        stamp_ns: 7,
        intrinsics: Some(Intrinsics {
            width,
            height,
            fx: 525.0,
            fy: 525.0,
            cx: (f64::from(width) - 1.0) / 2.0,
            cy: (f64::from(height) - 1.0) / 2.0,
        }),
        base_from_camera: Some(pose([0.1, 0.0, 0.4], [1.0, 0.0, 0.0, 0.0])),
        depth_mm: depth[..2 * pixels].to_vec(),
        ..DepthFrame::default()
    };
    match decoded::<DepthFrame>(&wire::encode(&frame)) {
        Some(decoded) => {
            depth_frame_converts(&decoded);
            true
        }
        None => {
            assert_eq!(height, 0, "depth frame: a well-formed frame is refused");
            false
        }
    }
}

/// The input as the decompressed points of a valid reduced cloud, and as its
/// zstd payload: expanding must give exactly the points `wire.proto` specifies.
/// Returns whether the points fit the seed's box, or the payload expanded (in
/// the full box every input's points fit).
pub fn reduced_cloud_points(bytes: &[u8]) -> bool {
    let most = (SOURCE_FRAME_BYTES / 2) as usize;
    let count = (bytes.len() / REDUCED_POINT).min(most);
    let raw = &bytes[..count * REDUCED_POINT];
    let compressed = zstd::bulk::compress(raw, 3).expect("zstd compresses any input");
    let mut expanded = false;
    for corners in [SMALL_BOX, FULL_BOX] {
        let cloud = cloud_in(corners, count, compressed.clone());
        let result = expand_within_header(&cloud);
        assert_eq!(
            result,
            specified_points(corners, raw, count),
            "reduced cloud"
        );
        expanded |= corners == SMALL_BOX && result.is_ok();
    }
    // A payload as it came, under a header that says what the payload declares.
    let declared = zstd::zstd_safe::get_frame_content_size(bytes)
        .ok()
        .flatten()
        .filter(|size| size % REDUCED_POINT as u64 == 0)
        .map_or(0, |size| (size / REDUCED_POINT as u64) as usize);
    let cloud = cloud_in(FULL_BOX, declared.min(most), bytes.to_vec());
    if let Ok(points) = expand_within_header(&cloud) {
        let raw = zstd::bulk::decompress(bytes, declared * REDUCED_POINT)
            .expect("what expand decompressed, zstd decompresses");
        assert_eq!(
            Ok(points),
            specified_points(FULL_BOX, &raw, declared),
            "reduced cloud"
        );
        expanded = true;
    }
    expanded
}

/// One record of the edge's flight log (the first byte picks which), as the
/// edge's replay and the station's plots decode them.
pub fn flight_log_records(bytes: &[u8]) -> bool {
    let Some((&which, record)) = bytes.split_first() else {
        return false;
    };
    match which % FLIGHT_LOG_RECORDS {
        0 => prost_round_trip::<flight_log::Cycle>(record),
        1 => prost_round_trip::<flight_log::CycleInput>(record),
        2 => prost_round_trip::<flight_log::Event>(record),
        3 => prost_round_trip::<flight_log::Targets>(record),
        4 => prost_round_trip::<flight_log::Command>(record),
        5 => prost_round_trip::<flight_log::Config>(record),
        6 => prost_round_trip::<flight_log::ParamChange>(record),
        _ => prost_round_trip::<flight_log::Stats>(record),
    }
}

/// How many record types [`flight_log_records`] chooses from.
pub const FLIGHT_LOG_RECORDS: u8 = 8;

/// `bytes` as they came, and behind a valid `schema_version` (field 1 of every
/// top-level message; a later one wins in protobuf), so mutations reach the
/// message's own checks. Returns whether `bytes` decoded as they came.
fn message<M: WireMessage>(bytes: &[u8], invariants: impl Fn(&M)) -> bool {
    let as_given = decoded::<M>(bytes);
    if let Some(msg) = &as_given {
        invariants(msg);
    }
    if let Some(msg) = decoded::<M>(&versioned::<M>(bytes)) {
        invariants(&msg);
    }
    as_given.is_some()
}

/// `bytes` behind field 1, `schema_version`, at `M`'s version.
pub fn versioned<M: WireMessage>(bytes: &[u8]) -> Vec<u8> {
    let mut out = vec![0x08];
    let mut version = M::SCHEMA_VERSION;
    while version >= 0x80 {
        out.push((version as u8) | 0x80);
        version >>= 7;
    }
    out.push(version as u8);
    out.extend_from_slice(bytes);
    out
}

/// What [`wire::decode`] accepts: it allocated no more than the payload's
/// length justifies, and it re-encodes to a payload that decodes again and
/// encodes to the same bytes.
fn decoded<M: WireMessage>(bytes: &[u8]) -> Option<M> {
    let (result, peak) = peak_bytes(|| wire::decode::<M>(bytes));
    assert!(
        peak <= linear_bound(bytes.len()),
        "{}: decoding {} bytes allocated {peak} bytes",
        M::NAME,
        bytes.len()
    );
    let msg = result.ok()?;
    let encoded = wire::encode(&msg);
    let again = wire::decode::<M>(&encoded)
        .unwrap_or_else(|e| panic!("{}: refuses its own re-encoding: {e}", M::NAME));
    assert!(
        wire::encode(&again) == encoded,
        "{}: the re-encoding decodes to another message",
        M::NAME
    );
    Some(msg)
}

/// The round trip of [`decoded`] for a message without a schema version.
fn prost_round_trip<M: prost::Message + Default>(bytes: &[u8]) -> bool {
    let (result, peak) = peak_bytes(|| M::decode(bytes));
    assert!(
        peak <= linear_bound(bytes.len()),
        "decoding {} bytes allocated {peak} bytes",
        bytes.len()
    );
    let Ok(msg) = result else {
        return false;
    };
    let encoded = msg.encode_to_vec();
    let again = M::decode(encoded.as_slice()).expect("a record decodes its own re-encoding");
    assert!(
        again.encode_to_vec() == encoded,
        "the re-encoding decodes to another record"
    );
    true
}

/// Most bytes a decode may allocate for a payload of `len` bytes. Protobuf
/// lengths cannot exceed the payload, but an empty element of a repeated
/// submessage field is 2 bytes on the wire and a few hundred in memory (and a
/// growing `Vec` holds up to twice its length): linear, with a generous
/// factor. What grows with a length field instead fails this at once.
fn linear_bound(len: usize) -> usize {
    512 * len + 64 * 1024
}

fn depth_frame_converts(msg: &DepthFrame) {
    let frame = cloud::DepthFrame::try_from(msg)
        .unwrap_or_else(|e| panic!("depth frame: accepted, but does not convert: {e}"));
    let k = frame.intrinsics;
    let pixels = k.width as usize * k.height as usize;
    assert_eq!(frame.depth_m.len(), pixels, "depth frame: pixels");
    for (depth, mm) in frame.depth_m.iter().zip(msg.depth_mm.chunks_exact(2)) {
        match u16::from_le_bytes([mm[0], mm[1]]) {
            0 => assert!(depth.is_nan(), "depth frame: 0 mm is {depth} m"),
            mm => assert_eq!(*depth, f32::from(mm) / 1000.0, "depth frame: {mm} mm"),
        }
    }
    let back = DepthFrame::from(&frame);
    assert!(
        back.depth_mm == msg.depth_mm
            && back.intrinsics == msg.intrinsics
            && back.base_from_camera == msg.base_from_camera
            && back.stamp_ns == msg.stamp_ns,
        "depth frame: metres do not go back to the same millimetres"
    );
    pose_converts(
        "depth frame: base_from_camera",
        msg.base_from_camera.as_ref(),
    );
    let points = frame.to_cloud().points;
    assert_eq!(points.len(), pixels, "depth frame: cloud points");
    for (point, depth) in points.iter().zip(&frame.depth_m) {
        if depth.is_nan() {
            assert!(
                !cloud::is_valid(point),
                "depth frame: a point without depth"
            );
        } else {
            assert_eq!(point[2], *depth, "depth frame: a point off its depth");
        }
    }
}

/// A present pose that converts to a finite translation and a unit rotation.
fn pose_converts(what: &str, pose: Option<&Pose>) {
    let pose = pose.unwrap_or_else(|| panic!("{what}: accepted without it"));
    let isometry = nalgebra::Isometry3::<f64>::try_from(pose)
        .unwrap_or_else(|e| panic!("{what}: accepted, but does not convert: {e}"));
    assert!(
        isometry.translation.vector.iter().all(|v| v.is_finite())
            && (isometry.rotation.coords.norm() - 1.0).abs() < 1e-9,
        "{what}: converts to {isometry:?}"
    );
}

/// An accepted target set converts, every target passing its check.
fn targets_convert(set: &wire::TargetSet) -> geometry::TargetSet {
    let targets = geometry::TargetSet::try_from(set)
        .unwrap_or_else(|e| panic!("targets: accepted, but do not convert: {e}"));
    assert_eq!(targets.targets.len(), set.targets.len(), "targets");
    for target in &targets.targets {
        if let Err(e) = target.check() {
            panic!("targets: an accepted target fails its check: {e}");
        }
    }
    targets
}

fn request_id_usable(id: &str) {
    assert!(
        (1..=128).contains(&id.len()) && !id.chars().any(char::is_control),
        "request id {id:?}"
    );
}

/// Bytes of one decompressed reduced point: three u16.
const REDUCED_POINT: usize = 6;
/// The source frame the clouds of [`reduced_cloud_points`] come from: VGA.
const SOURCE_FRAME_BYTES: u64 = 2 * 640 * 480;
/// The seeds' box; its sides of exactly 2000, 2000 and 3000 mm keep the
/// oracle's box exact.
pub const SMALL_BOX: ([f64; 3], [f64; 3]) = ([-1.0, -1.0, 0.0], [1.0, 1.0, 3.0]);
/// Every u16 millimetre value is inside.
const FULL_BOX: ([f64; 3], [f64; 3]) = ([0.0; 3], [65.535; 3]);

fn cloud_in(
    (min, max): ([f64; 3], [f64; 3]),
    point_count: usize,
    points_zstd: Vec<u8>,
) -> ReducedCloud {
    ReducedCloud {
        schema_version: ReducedCloud::SCHEMA_VERSION,
        stamp_ns: 7,
        source_frame_bytes: SOURCE_FRAME_BYTES,
        box_min: Some(vector(min)),
        box_max: Some(vector(max)),
        voxel_m: 0.01,
        point_count: point_count as u32,
        points_zstd,
        base_from_camera: Some(pose([0.0; 3], [1.0, 0.0, 0.0, 0.0])),
        ..ReducedCloud::default()
    }
}

/// [`cloud::expand`], which must allocate no more than its header declares
/// (the raw points, then the output growing to twice its length) and never
/// return more points than `point_count`.
fn expand_within_header(cloud: &ReducedCloud) -> Result<Vec<[f32; 3]>, ExpandError> {
    let (result, peak) = peak_bytes(|| cloud::expand(cloud));
    let declared = cloud.point_count as usize;
    assert!(
        peak <= (REDUCED_POINT + 2 * 12) * declared + 64 * 1024,
        "reduced cloud: expanding {declared} points allocated {peak} bytes"
    );
    if let Ok(points) = &result {
        assert_eq!(points.len(), declared, "reduced cloud: points");
        let corner = |v: Option<&Vector3>| v.map(|v| [v.x, v.y, v.z]).expect("checked corners");
        let (min, max) = (
            corner(cloud.box_min.as_ref()),
            corner(cloud.box_max.as_ref()),
        );
        for p in points {
            // Rounding to f32 keeps the order, so the box holds in f32 too.
            assert!(
                (0..3).all(|i| (min[i] as f32..=max[i] as f32).contains(&p[i])),
                "reduced cloud: {p:?} outside {min:?}..{max:?}"
            );
        }
    }
    result
}

/// What `wire.proto` says `raw` holds: three planes of zigzag-coded wrapping
/// u16 differences, low bytes then high bytes, in millimetres from the box's
/// min corner; the first point outside the box is an error.
fn specified_points(
    (min, max): ([f64; 3], [f64; 3]),
    raw: &[u8],
    count: usize,
) -> Result<Vec<[f32; 3]>, ExpandError> {
    let extent: [u16; 3] = std::array::from_fn(|i| ((max[i] - min[i]) * 1000.0).round() as u16);
    let mut mm = vec![[0_u16; 3]; count];
    for axis in 0..3 {
        let plane = &raw[2 * count * axis..2 * count * (axis + 1)];
        let mut previous = 0_u16;
        for (i, point) in mm.iter_mut().enumerate() {
            let zigzag = u16::from(plane[i]) | (u16::from(plane[count + i]) << 8);
            let difference = (zigzag >> 1) ^ (zigzag & 1).wrapping_neg();
            previous = previous.wrapping_add(difference);
            point[axis] = previous;
        }
    }
    mm.iter()
        .enumerate()
        .map(|(index, p)| {
            if (0..3).any(|i| p[i] > extent[i]) {
                return Err(ExpandError::OutsideBox { index });
            }
            Ok(std::array::from_fn(|i| {
                (min[i] + f64::from(p[i]) / 1000.0).min(max[i]) as f32
            }))
        })
        .collect()
}

pub fn vector([x, y, z]: [f64; 3]) -> Vector3 {
    Vector3 { x, y, z }
}

/// A pose from a position and a w-first quaternion.
pub fn pose(position: [f64; 3], [w, x, y, z]: [f64; 4]) -> Pose {
    Pose {
        position: Some(vector(position)),
        orientation: Some(Quaternion { x, y, z, w }),
    }
}

thread_local! {
    static TRACKING: Cell<bool> = const { Cell::new(false) };
    static LIVE: Cell<usize> = const { Cell::new(0) };
    static PEAK: Cell<usize> = const { Cell::new(0) };
}

/// The system allocator, tracking the bytes a thread holds inside
/// [`peak_bytes`]; install it with `#[global_allocator]` for the allocation
/// bounds to be checked.
pub struct PeakAllocator;

fn grew(bytes: usize) {
    // `try_with`: the allocator also runs while thread-locals are torn down.
    if TRACKING.try_with(Cell::get).unwrap_or(false) {
        let _ = LIVE.try_with(|live| {
            live.set(live.get() + bytes);
            let _ = PEAK.try_with(|peak| peak.set(peak.get().max(live.get())));
        });
    }
}

fn shrank(bytes: usize) {
    if TRACKING.try_with(Cell::get).unwrap_or(false) {
        let _ = LIVE.try_with(|live| live.set(live.get().saturating_sub(bytes)));
    }
}

// SAFETY: forwards every call to `System` unchanged; tracking touches only
// thread-locals that need no allocation.
unsafe impl GlobalAlloc for PeakAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        grew(layout.size());
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        grew(layout.size());
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if new_size >= layout.size() {
            grew(new_size - layout.size());
        } else {
            shrank(layout.size() - new_size);
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        shrank(layout.size());
        unsafe { System.dealloc(ptr, layout) }
    }
}

/// Runs `f` and returns its result with the most bytes this thread held at
/// once inside it (0 when [`PeakAllocator`] is not installed). Not nested.
pub fn peak_bytes<R>(f: impl FnOnce() -> R) -> (R, usize) {
    LIVE.with(|live| live.set(0));
    PEAK.with(|peak| peak.set(0));
    TRACKING.with(|t| t.set(true));
    let result = f();
    TRACKING.with(|t| t.set(false));
    (result, PEAK.with(Cell::get))
}
