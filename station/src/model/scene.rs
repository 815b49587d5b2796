//! The station's data as Foxglove's message types, for the recorder's MCAP files
//! and the live view: the camera cloud, the targets with their grasp frames and
//! interaction fields, poses as frame transforms. Times are robot time.

use std::f64::consts::FRAC_PI_2;

use common::geometry::{Target, TargetSet};
use foxglove::messages::{
    ArrowPrimitive, Color, CylinderPrimitive, FrameTransform, KeyValuePair, PackedElementField,
    PointCloud, Pose, Quaternion, SceneEntity, SceneEntityDeletion, SceneUpdate, TextPrimitive,
    Timestamp, Vector3 as FoxVector3, packed_element_field, scene_entity_deletion,
};
use nalgebra::{UnitQuaternion, Vector3};

/// The robot base frame: the root of the 3D scene.
pub const BASE_FRAME: &str = "base";
pub const TCP_FRAME: &str = "tcp";

/// Grasp-frame arrows, m.
const ARROW_SHAFT_LENGTH: f64 = 0.08;
const ARROW_SHAFT_DIAMETER: f64 = 0.006;
const ARROW_HEAD_LENGTH: f64 = 0.02;
const ARROW_HEAD_DIAMETER: f64 = 0.014;
/// Past the tip of the x arrow, so the label does not hide the frame.
const LABEL_OFFSET_M: f64 = 0.12;
/// Screen pixels.
const LABEL_FONT_SIZE: f64 = 14.0;
const RED: [f64; 4] = [0.9, 0.1, 0.1, 1.0];
const GREEN: [f64; 4] = [0.1, 0.8, 0.1, 1.0];
const BLUE: [f64; 4] = [0.1, 0.3, 0.95, 1.0];
const WHITE: [f64; 4] = [1.0, 1.0, 1.0, 1.0];
/// Translucent, so the stick and the cloud stay visible inside the field.
const FIELD_COLOR: [f64; 4] = [1.0, 0.6, 0.1, 0.25];

/// Robot time as a Foxglove timestamp (Foxglove reads it as time since 1970).
pub fn timestamp(ns: u64) -> Timestamp {
    let sec = u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX);
    Timestamp::new(sec, (ns % 1_000_000_000) as u32)
}

pub fn vector3(v: [f64; 3]) -> FoxVector3 {
    FoxVector3 {
        x: v[0],
        y: v[1],
        z: v[2],
    }
}

pub fn quaternion(q: &UnitQuaternion<f64>) -> Quaternion {
    Quaternion {
        x: q.i,
        y: q.j,
        z: q.k,
        w: q.w,
    }
}

pub fn pose(position: [f64; 3], orientation: &UnitQuaternion<f64>) -> Pose {
    Pose {
        position: Some(vector3(position)),
        orientation: Some(quaternion(orientation)),
    }
}

pub fn color([r, g, b, a]: [f64; 4]) -> Color {
    Color { r, g, b, a }
}

/// x, y, z as little-endian f32, 12 bytes a point, in the base frame.
pub fn point_cloud(stamp_ns: u64, points: &[[f32; 3]]) -> PointCloud {
    let float = |name: &str, offset: u32| PackedElementField {
        name: name.to_string(),
        offset,
        r#type: packed_element_field::NumericType::Float32.into(),
    };
    let data: Vec<u8> = points
        .iter()
        .flat_map(|p| p.iter().flat_map(|v| v.to_le_bytes()))
        .collect();
    PointCloud {
        timestamp: Some(timestamp(stamp_ns)),
        frame_id: BASE_FRAME.to_string(),
        pose: Some(pose([0.0; 3], &UnitQuaternion::identity())),
        point_stride: 12,
        fields: vec![float("x", 0), float("y", 4), float("z", 8)],
        data: data.into(),
    }
}

/// One entity per target, `target-<i>` in removal order, after deleting the
/// previous set's.
pub fn targets(stamp_ns: u64, set: &TargetSet) -> SceneUpdate {
    SceneUpdate {
        deletions: vec![SceneEntityDeletion {
            timestamp: Some(timestamp(stamp_ns)),
            r#type: scene_entity_deletion::Type::All.into(),
            id: String::new(),
        }],
        entities: set
            .targets
            .iter()
            .enumerate()
            .map(|(i, target)| target_entity(stamp_ns, &set.source, i, target))
            .collect(),
    }
}

/// The grasp frame as three arrows (x red, y green, z blue), the interaction
/// field as a translucent cylinder, and a label with the confidence.
fn target_entity(stamp_ns: u64, source: &str, index: usize, t: &Target) -> SceneEntity {
    let grasp = t.grasp.isometry().rotation;
    let arrow = |axis: UnitQuaternion<f64>, rgba: [f64; 4]| ArrowPrimitive {
        pose: Some(pose(t.grasp.position, &(grasp * axis))),
        shaft_length: ARROW_SHAFT_LENGTH,
        shaft_diameter: ARROW_SHAFT_DIAMETER,
        head_length: ARROW_HEAD_LENGTH,
        head_diameter: ARROW_HEAD_DIAMETER,
        color: Some(color(rgba)),
    };
    // An arrow points along its pose's x: turn x onto y and onto z.
    let arrows = vec![
        arrow(UnitQuaternion::identity(), RED),
        arrow(
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), FRAC_PI_2),
            GREEN,
        ),
        arrow(
            UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -FRAC_PI_2),
            BLUE,
        ),
    ];

    let (p0, p1) = (t.field.p0(), t.field.p1());
    let axis = p1 - p0;
    let length = axis.norm();
    // A cylinder's axis is its pose's z; opposite vectors have no shortest arc.
    let along = UnitQuaternion::rotation_between(&Vector3::z(), &axis).unwrap_or_else(|| {
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
    });
    let diameter = 2.0 * t.field.radius;
    let cylinder = CylinderPrimitive {
        pose: Some(pose(nalgebra::center(&p0, &p1).coords.into(), &along)),
        size: Some(vector3([diameter, diameter, length])),
        bottom_scale: 1.0,
        top_scale: 1.0,
        color: Some(color(FIELD_COLOR)),
    };

    let label_at = Vector3::from(t.grasp.position) + LABEL_OFFSET_M * Vector3::from(t.grasp.x_axis);
    let text = TextPrimitive {
        pose: Some(pose(label_at.into(), &UnitQuaternion::identity())),
        billboard: true,
        font_size: LABEL_FONT_SIZE,
        scale_invariant: true,
        color: Some(color(WHITE)),
        text: format!("target {index}: confidence {:.2}", t.confidence),
    };

    let metadata = [
        ("source", source.to_string()),
        ("confidence", t.confidence.to_string()),
        ("length_m", t.length.to_string()),
        ("uncertainty_m", t.uncertainty_m.to_string()),
        ("points", t.points.to_string()),
    ]
    .into_iter()
    .map(|(key, value)| KeyValuePair {
        key: key.to_string(),
        value,
    })
    .collect();

    SceneEntity {
        timestamp: Some(timestamp(stamp_ns)),
        frame_id: BASE_FRAME.to_string(),
        id: format!("target-{index}"),
        metadata,
        arrows,
        cylinders: vec![cylinder],
        texts: vec![text],
        ..Default::default()
    }
}

/// `child` in `parent`, as one frame transform.
pub fn transform(
    stamp_ns: u64,
    parent: &str,
    child: &str,
    position_m: [f64; 3],
    orientation: &UnitQuaternion<f64>,
) -> FrameTransform {
    FrameTransform {
        timestamp: Some(timestamp(stamp_ns)),
        parent_frame_id: parent.to_string(),
        child_frame_id: child.to_string(),
        translation: Some(vector3(position_m)),
        rotation: Some(quaternion(orientation)),
    }
}
