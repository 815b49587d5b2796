//! The generated message types, what a receiver checks in each, and conversions
//! from and to the types the rest of the code works with.

mod generated {
    include!(concat!(env!("OUT_DIR"), "/debris.wire.rs"));
}

pub use generated::*;

use super::{WireError, WireMessage};
use crate::{cloud, geometry};

const DEPTH_FRAME: &str = "depth frame";
const GROUND_TRUTH: &str = "ground truth";
/// Pixels per image side; far beyond any depth camera, and it keeps the size
/// arithmetic well inside 64 bits.
const MAX_SIDE: u32 = 16384;

impl WireMessage for DepthFrame {
    const NAME: &'static str = DEPTH_FRAME;
    const SCHEMA_VERSION: u32 = 1;
    const MAX_BYTES: usize = 16 * 1024 * 1024;

    fn schema_version(&self) -> u32 {
        self.schema_version
    }

    fn check(&self) -> Result<(), WireError> {
        let k = intrinsics(self.intrinsics.as_ref())?;
        pose(
            DEPTH_FRAME,
            "base_from_camera",
            self.base_from_camera.as_ref(),
        )?;
        let expected = u64::from(k.width) * u64::from(k.height) * 2;
        if self.depth_mm.len() as u64 != expected {
            return Err(WireError::DepthSize {
                width: k.width,
                height: k.height,
                bytes: self.depth_mm.len(),
                expected,
            });
        }
        Ok(())
    }
}

/// Millimetres on the wire: 0 (no return) for NaN, for depths that round to
/// 0 mm or below, and for depths beyond the 65.535 m a u16 holds. Pixels the
/// buffer lacks are sent as no return, as [`cloud::DepthFrame::to_cloud`]
/// reads them.
impl From<&cloud::DepthFrame> for DepthFrame {
    fn from(frame: &cloud::DepthFrame) -> Self {
        let k = &frame.intrinsics;
        let pixels = k.pixel_count();
        let mut depth_mm = Vec::with_capacity(2 * pixels);
        for i in 0..pixels {
            let mm = frame.depth_m.get(i).map_or(0, |&d| millimetres(d));
            depth_mm.extend_from_slice(&mm.to_le_bytes());
        }
        DepthFrame {
            schema_version: <DepthFrame as WireMessage>::SCHEMA_VERSION,
            stamp_ns: frame.stamp_ns,
            intrinsics: Some(Intrinsics {
                width: k.width,
                height: k.height,
                fx: k.fx,
                fy: k.fy,
                cx: k.cx,
                cy: k.cy,
            }),
            base_from_camera: Some(Pose::from(&frame.base_from_camera)),
            depth_mm,
        }
    }
}

fn millimetres(depth_m: f32) -> u16 {
    let mm = (depth_m * 1000.0).round();
    if (1.0..=f32::from(u16::MAX)).contains(&mm) {
        mm as u16
    } else {
        0
    }
}

/// Metres, NaN where the wire says 0 (no return).
impl TryFrom<&DepthFrame> for cloud::DepthFrame {
    type Error = WireError;

    fn try_from(msg: &DepthFrame) -> Result<Self, WireError> {
        msg.check()?;
        Ok(cloud::DepthFrame {
            stamp_ns: msg.stamp_ns,
            intrinsics: intrinsics(msg.intrinsics.as_ref())?,
            base_from_camera: pose(
                DEPTH_FRAME,
                "base_from_camera",
                msg.base_from_camera.as_ref(),
            )?,
            depth_m: msg
                .depth_mm
                .chunks_exact(2)
                .map(|b| match u16::from_le_bytes([b[0], b[1]]) {
                    0 => f32::NAN,
                    mm => f32::from(mm) / 1000.0,
                })
                .collect(),
        })
    }
}

fn intrinsics(k: Option<&Intrinsics>) -> Result<cloud::Intrinsics, WireError> {
    let k = k.ok_or(WireError::MissingField {
        message: DEPTH_FRAME,
        field: "intrinsics",
    })?;
    if k.width == 0 || k.height == 0 {
        return Err(WireError::OutOfRange {
            message: DEPTH_FRAME,
            field: "intrinsics",
            reason: "has a zero width or height",
        });
    }
    if k.width > MAX_SIDE || k.height > MAX_SIDE {
        return Err(WireError::OutOfRange {
            message: DEPTH_FRAME,
            field: "intrinsics",
            reason: "has a width or height over 16384 pixels",
        });
    }
    if ![k.fx, k.fy, k.cx, k.cy].iter().all(|v| v.is_finite()) {
        return Err(WireError::NonFinite {
            message: DEPTH_FRAME,
            field: "intrinsics",
        });
    }
    if k.fx <= 0.0 || k.fy <= 0.0 {
        return Err(WireError::OutOfRange {
            message: DEPTH_FRAME,
            field: "intrinsics",
            reason: "has a focal length that is not positive",
        });
    }
    Ok(cloud::Intrinsics {
        width: k.width,
        height: k.height,
        fx: k.fx,
        fy: k.fy,
        cx: k.cx,
        cy: k.cy,
    })
}

impl From<[f64; 3]> for Vector3 {
    fn from([x, y, z]: [f64; 3]) -> Self {
        Vector3 { x, y, z }
    }
}

impl From<&cloud::Pose> for Pose {
    fn from(pose: &cloud::Pose) -> Self {
        let [w, x, y, z] = pose.orientation;
        Pose {
            position: Some(pose.position.into()),
            orientation: Some(Quaternion { x, y, z, w }),
        }
    }
}

impl From<&nalgebra::Isometry3<f64>> for Pose {
    fn from(pose: &nalgebra::Isometry3<f64>) -> Self {
        Pose::from(&cloud::Pose::from_isometry(pose))
    }
}

/// A finite pose with a non-zero quaternion, normalised.
impl TryFrom<&Pose> for nalgebra::Isometry3<f64> {
    type Error = WireError;

    fn try_from(p: &Pose) -> Result<Self, WireError> {
        pose("pose", "pose", Some(p)).map(|p| p.isometry())
    }
}

/// A present, finite pose with a non-zero quaternion (its length is not
/// checked: [`cloud::Pose::isometry`] normalises).
pub(super) fn pose(
    message: &'static str,
    field: &'static str,
    pose: Option<&Pose>,
) -> Result<cloud::Pose, WireError> {
    let missing = WireError::MissingField { message, field };
    let pose = pose.ok_or(missing.clone())?;
    let p = vector(message, field, pose.position.as_ref())?;
    let q = pose.orientation.as_ref().ok_or(missing)?;
    let orientation = [q.w, q.x, q.y, q.z];
    if !orientation.iter().all(|v| v.is_finite()) {
        return Err(WireError::NonFinite { message, field });
    }
    // Normalising squares the components: a length whose square is not a
    // normal number (zero, or out of f64's range either way) cannot be a rotation.
    if !orientation.iter().map(|v| v * v).sum::<f64>().is_normal() {
        return Err(WireError::OutOfRange {
            message,
            field,
            reason: "has a quaternion too small or too large to normalise",
        });
    }
    Ok(cloud::Pose {
        position: p,
        orientation,
    })
}

fn vector(
    message: &'static str,
    field: &'static str,
    v: Option<&Vector3>,
) -> Result<[f64; 3], WireError> {
    let v = v.ok_or(WireError::MissingField { message, field })?;
    let out = [v.x, v.y, v.z];
    if out.iter().all(|c| c.is_finite()) {
        Ok(out)
    } else {
        Err(WireError::NonFinite { message, field })
    }
}

impl WireMessage for GroundTruth {
    const NAME: &'static str = GROUND_TRUTH;
    const SCHEMA_VERSION: u32 = 1;
    const MAX_BYTES: usize = 1024 * 1024;

    fn schema_version(&self) -> u32 {
        self.schema_version
    }

    fn check(&self) -> Result<(), WireError> {
        if let Some(targets) = &self.targets {
            geometry::TargetSet::try_from(targets)?;
        }
        for object in &self.objects {
            pose(GROUND_TRUTH, "objects.pose", object.pose.as_ref())?;
            for (field, value) in [
                ("objects.length", object.length),
                ("objects.radius", object.radius),
                ("objects.mass", object.mass),
            ] {
                if !value.is_finite() {
                    return Err(WireError::NonFinite {
                        message: GROUND_TRUTH,
                        field,
                    });
                }
                if value <= 0.0 {
                    return Err(WireError::OutOfRange {
                        message: GROUND_TRUTH,
                        field,
                        reason: "is not positive",
                    });
                }
            }
        }
        Ok(())
    }
}

impl GroundTruth {
    /// `targets` is `None` while the true targets cannot be computed (a stick
    /// lies flat or is held); the object poses are always there.
    pub fn new(
        stamp_ns: u64,
        targets: Option<&geometry::TargetSet>,
        objects: Vec<ObjectPose>,
    ) -> Self {
        GroundTruth {
            schema_version: <GroundTruth as WireMessage>::SCHEMA_VERSION,
            stamp_ns,
            targets: targets.map(TargetSet::from),
            objects,
        }
    }
}

impl From<&geometry::TargetSet> for TargetSet {
    fn from(set: &geometry::TargetSet) -> Self {
        TargetSet {
            frame_stamp_ns: set.frame_stamp_ns,
            source: set.source.clone(),
            targets: set
                .targets
                .iter()
                .map(|t| Target {
                    grasp: Some(GraspFrame {
                        position: Some(t.grasp.position.into()),
                        x_axis: Some(t.grasp.x_axis.into()),
                        y_axis: Some(t.grasp.y_axis.into()),
                        z_axis: Some(t.grasp.z_axis.into()),
                    }),
                    field: Some(InteractionField {
                        p0: Some(t.field.p0.into()),
                        p1: Some(t.field.p1.into()),
                        radius: t.field.radius,
                    }),
                    length: t.length,
                    confidence: t.confidence,
                    uncertainty_m: t.uncertainty_m,
                    points: t.points,
                })
                .collect(),
        }
    }
}

/// Every target present and passing [`geometry::Target::check`].
impl TryFrom<&TargetSet> for geometry::TargetSet {
    type Error = WireError;

    fn try_from(set: &TargetSet) -> Result<Self, WireError> {
        let targets = set
            .targets
            .iter()
            .enumerate()
            .map(|(index, t)| {
                let target = target(t)?;
                target
                    .check()
                    .map_err(|source| WireError::Target { index, source })?;
                Ok(target)
            })
            .collect::<Result<_, WireError>>()?;
        Ok(geometry::TargetSet {
            frame_stamp_ns: set.frame_stamp_ns,
            source: set.source.clone(),
            targets,
        })
    }
}

/// Presence only; values are checked by [`geometry::Target::check`], which
/// also refuses NaN, so this does not look at them.
fn target(t: &Target) -> Result<geometry::Target, WireError> {
    let present = |v: Option<&Vector3>, field| {
        v.map(|v| [v.x, v.y, v.z]).ok_or(WireError::MissingField {
            message: GROUND_TRUTH,
            field,
        })
    };
    let grasp = t.grasp.as_ref().ok_or(WireError::MissingField {
        message: GROUND_TRUTH,
        field: "targets.grasp",
    })?;
    let field = t.field.as_ref().ok_or(WireError::MissingField {
        message: GROUND_TRUTH,
        field: "targets.field",
    })?;
    Ok(geometry::Target {
        grasp: geometry::GraspFrame {
            position: present(grasp.position.as_ref(), "targets.grasp.position")?,
            x_axis: present(grasp.x_axis.as_ref(), "targets.grasp.x_axis")?,
            y_axis: present(grasp.y_axis.as_ref(), "targets.grasp.y_axis")?,
            z_axis: present(grasp.z_axis.as_ref(), "targets.grasp.z_axis")?,
        },
        field: geometry::InteractionField {
            p0: present(field.p0.as_ref(), "targets.field.p0")?,
            p1: present(field.p1.as_ref(), "targets.field.p1")?,
            radius: field.radius,
        },
        length: t.length,
        confidence: t.confidence,
        uncertainty_m: t.uncertainty_m,
        points: t.points,
    })
}

const REDUCED_CLOUD: &str = "reduced cloud";
/// A reduced point once decompressed: three u16 millimetres.
pub const REDUCED_POINT_BYTES: u64 = 6;
/// The widest box side u16 millimetres span, m.
pub const MAX_REDUCED_BOX_SIDE_M: f64 = 65.535;
/// Every standard zstd frame starts with it; legacy and skippable frames do not.
const ZSTD_MAGIC: [u8; 4] = [0x28, 0xB5, 0x2F, 0xFD];

/// Checks what the header says, without decompressing: the payload is one zstd
/// frame declaring exactly `point_count` points, so a receiver can bound the
/// decompression by that size (see [`cloud::expand`]).
impl WireMessage for ReducedCloud {
    const NAME: &'static str = REDUCED_CLOUD;
    const SCHEMA_VERSION: u32 = 1;
    const MAX_BYTES: usize = 8 * 1024 * 1024;

    fn schema_version(&self) -> u32 {
        self.schema_version
    }

    fn check(&self) -> Result<(), WireError> {
        let out_of_range = |field, reason| WireError::OutOfRange {
            message: REDUCED_CLOUD,
            field,
            reason,
        };
        pose(
            REDUCED_CLOUD,
            "base_from_camera",
            self.base_from_camera.as_ref(),
        )?;
        let min = vector(REDUCED_CLOUD, "box_min", self.box_min.as_ref())?;
        let max = vector(REDUCED_CLOUD, "box_max", self.box_max.as_ref())?;
        if (0..3).any(|i| max[i] <= min[i]) {
            return Err(out_of_range(
                "box_max",
                "is not above box_min on every axis",
            ));
        }
        if (0..3).any(|i| max[i] - min[i] > MAX_REDUCED_BOX_SIDE_M) {
            return Err(out_of_range(
                "box_max",
                "is more than 65.535 m from box_min, which u16 millimetres cannot span",
            ));
        }
        if !self.voxel_m.is_finite() {
            return Err(WireError::NonFinite {
                message: REDUCED_CLOUD,
                field: "voxel_m",
            });
        }
        if self.voxel_m <= 0.0 {
            return Err(out_of_range("voxel_m", "is not positive"));
        }
        // No larger frame reaches a receiver; this also bounds what expanding
        // the points allocates.
        if self.source_frame_bytes > <DepthFrame as WireMessage>::MAX_BYTES as u64 {
            return Err(out_of_range(
                "source_frame_bytes",
                "is more than the largest depth frame a receiver accepts (16 MiB)",
            ));
        }
        if u64::from(self.point_count) > self.source_frame_bytes / 2 {
            return Err(out_of_range(
                "point_count",
                "is more than the source frame has pixels",
            ));
        }
        if zstd_content_size(&self.points_zstd)?
            != u64::from(self.point_count) * REDUCED_POINT_BYTES
        {
            return Err(out_of_range(
                "points_zstd",
                "does not declare point_count × 6 bytes",
            ));
        }
        Ok(())
    }
}

impl ReducedCloud {
    /// How many times smaller than its source depth frame this message is on the wire.
    pub fn ratio_to_source(&self) -> f64 {
        self.source_frame_bytes as f64 / prost::Message::encoded_len(self) as f64
    }
}

/// The content size the single standard zstd frame `payload` declares.
fn zstd_content_size(payload: &[u8]) -> Result<u64, WireError> {
    let refuse = |reason| WireError::OutOfRange {
        message: REDUCED_CLOUD,
        field: "points_zstd",
        reason,
    };
    if !payload.starts_with(&ZSTD_MAGIC) {
        return Err(refuse("is not a zstd frame"));
    }
    match zstd::zstd_safe::find_frame_compressed_size(payload) {
        Ok(len) if len == payload.len() => {}
        Ok(_) => return Err(refuse("holds bytes after its zstd frame")),
        Err(_) => return Err(refuse("is a truncated or corrupt zstd frame")),
    }
    match zstd::zstd_safe::get_frame_content_size(payload) {
        Ok(Some(size)) => Ok(size),
        Ok(None) => Err(refuse("is a zstd frame that does not declare its size")),
        Err(_) => Err(refuse("is a truncated or corrupt zstd frame")),
    }
}
