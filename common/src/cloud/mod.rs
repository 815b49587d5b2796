//! Depth frames and point clouds as the camera, the edge and perception exchange
//! them, the PLY format PCL writes, the reduced clouds (with their rate
//! governor) that fit a depth stream into the link to the station, and the
//! fusion of recent frames that keeps smoke out of them.
//!
//! Camera frames follow the optical convention: z forward, x right, y down.
//! Depth is the z coordinate of the point, not the range along the ray.

mod budget;
mod fuse;
mod ply;
mod reduced;

pub use budget::{BudgetParams, Governor};
pub use fuse::{FrameRing, FusionParams, fuse};
pub use ply::{PlyError, read_ply, write_ply};
pub use reduced::{
    ExpandError, InvalidParams, MAX_VOXEL_M, MIN_VOXEL_M, ReduceParams, expand, reduce,
};

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::config::{Validate, Validator};

/// Pinhole intrinsics; pixel (u, v) has its centre at image coordinates (u, v).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    /// px
    pub fx: f64,
    /// px
    pub fy: f64,
    /// px
    pub cx: f64,
    /// px
    pub cy: f64,
}

impl Default for Intrinsics {
    /// An Asus Xtion / Kinect v1 depth camera at 640×480 (58° × 45° field of view).
    fn default() -> Self {
        Intrinsics {
            width: 640,
            height: 480,
            fx: 570.3,
            fy: 570.3,
            cx: 319.5,
            cy: 239.5,
        }
    }
}

impl Intrinsics {
    pub fn pixel_count(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// The point at depth `z` seen through pixel (u, v), camera frame.
    pub fn unproject(&self, u: f64, v: f64, z: f64) -> [f64; 3] {
        [(u - self.cx) * z / self.fx, (v - self.cy) * z / self.fy, z]
    }

    /// Image coordinates of a camera-frame point, `None` behind the camera.
    pub fn project(&self, p: [f64; 3]) -> Option<[f64; 2]> {
        if p[2] > 0.0 {
            Some([
                self.fx * p[0] / p[2] + self.cx,
                self.fy * p[1] / p[2] + self.cy,
            ])
        } else {
            None
        }
    }
}

impl Validate for Intrinsics {
    fn validate(&self, v: &mut Validator) {
        v.range("width", f64::from(self.width), 1.0, 4096.0, "px");
        v.range("height", f64::from(self.height), 1.0, 4096.0, "px");
        v.range("fx", self.fx, 1.0, 20000.0, "px");
        v.range("fy", self.fy, 1.0, 20000.0, "px");
        v.range("cx", self.cx, -0.5, f64::from(self.width) - 0.5, "px");
        v.range("cy", self.cy, -0.5, f64::from(self.height) - 0.5, "px");
    }
}

/// A rigid transform: translation in metres and a unit quaternion in w, x, y, z order.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pose {
    pub position: [f64; 3],
    /// w, x, y, z
    pub orientation: [f64; 4],
}

impl Pose {
    pub fn isometry(&self) -> Isometry3<f64> {
        let [w, x, y, z] = self.orientation;
        Isometry3::from_parts(
            Translation3::from(Vector3::from(self.position)),
            UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
        )
    }

    pub fn from_isometry(pose: &Isometry3<f64>) -> Self {
        let q = pose.rotation.quaternion();
        Pose {
            position: pose.translation.vector.into(),
            orientation: [q.w, q.i, q.j, q.k],
        }
    }
}

/// x y z qw qx qy qz: the order of FRI and of the flight log's poses.
impl From<[f64; 7]> for Pose {
    fn from([x, y, z, qw, qx, qy, qz]: [f64; 7]) -> Self {
        Pose {
            position: [x, y, z],
            orientation: [qw, qx, qy, qz],
        }
    }
}

impl From<Pose> for [f64; 7] {
    fn from(p: Pose) -> Self {
        let ([x, y, z], [qw, qx, qy, qz]) = (p.position, p.orientation);
        [x, y, z, qw, qx, qy, qz]
    }
}

/// One depth image with everything needed to turn it into points in the base frame.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthFrame {
    /// Robot time of the exposure, ns.
    pub stamp_ns: u64,
    pub intrinsics: Intrinsics,
    pub base_from_camera: Pose,
    /// Row-major depth (camera z), m; NaN where the camera had no return.
    pub depth_m: Vec<f32>,
}

impl DepthFrame {
    /// Depth at pixel (u, v); `None` outside the image, NaN for no return.
    pub fn depth(&self, u: u32, v: u32) -> Option<f32> {
        if u < self.intrinsics.width && v < self.intrinsics.height {
            self.depth_m
                .get(v as usize * self.intrinsics.width as usize + u as usize)
                .copied()
        } else {
            None
        }
    }

    /// Camera-frame points, one per pixel, NaN where the depth is missing or not
    /// positive. A depth buffer shorter than the image reads as missing points.
    pub fn to_cloud(&self) -> OrganizedCloud {
        let k = &self.intrinsics;
        let width = k.width as usize;
        let mut points = Vec::with_capacity(k.pixel_count());
        for v in 0..k.height as usize {
            for u in 0..width {
                let z = self.depth_m.get(v * width + u).copied().unwrap_or(f32::NAN);
                points.push(if z > 0.0 {
                    let p = k.unproject(u as f64, v as f64, f64::from(z));
                    [p[0] as f32, p[1] as f32, p[2] as f32]
                } else {
                    MISSING
                });
            }
        }
        OrganizedCloud {
            width: k.width,
            height: k.height,
            points,
        }
    }
}

/// The value of a missing point.
pub const MISSING: [f32; 3] = [f32::NAN; 3];

/// A point cloud laid out on the image grid, row-major; missing points are NaN.
#[derive(Debug, Clone, PartialEq)]
pub struct OrganizedCloud {
    pub width: u32,
    pub height: u32,
    pub points: Vec<[f32; 3]>,
}

impl OrganizedCloud {
    /// The point at column `u`, row `v`.
    pub fn at(&self, u: u32, v: u32) -> Option<[f32; 3]> {
        if u < self.width && v < self.height {
            self.points
                .get(v as usize * self.width as usize + u as usize)
                .copied()
        } else {
            None
        }
    }

    /// Points that are not missing.
    pub fn valid_count(&self) -> usize {
        self.points.iter().filter(|p| is_valid(p)).count()
    }
}

/// A point with all three coordinates finite.
pub fn is_valid(p: &[f32; 3]) -> bool {
    p.iter().all(|c| c.is_finite())
}

/// A cloud as read from a file: on the image grid or a plain list of points.
#[derive(Debug, Clone, PartialEq)]
pub enum Cloud {
    Organized(OrganizedCloud),
    Unorganized(Vec<[f32; 3]>),
}

impl Cloud {
    pub fn points(&self) -> &[[f32; 3]] {
        match self {
            Cloud::Organized(c) => &c.points,
            Cloud::Unorganized(points) => points,
        }
    }

    pub fn as_organized(&self) -> Option<&OrganizedCloud> {
        match self {
            Cloud::Organized(c) => Some(c),
            Cloud::Unorganized(_) => None,
        }
    }
}

impl From<OrganizedCloud> for Cloud {
    fn from(c: OrganizedCloud) -> Self {
        Cloud::Organized(c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_becomes_points_on_the_pixel_rays() {
        let intrinsics = Intrinsics {
            width: 4,
            height: 3,
            fx: 100.0,
            fy: 200.0,
            cx: 1.5,
            cy: 1.0,
        };
        let mut depth_m = vec![2.0_f32; 12];
        depth_m[5] = f32::NAN;
        depth_m[6] = 0.0;
        let frame = DepthFrame {
            stamp_ns: 7,
            intrinsics,
            base_from_camera: Pose::from_isometry(&Isometry3::identity()),
            depth_m,
        };
        let cloud = frame.to_cloud();
        assert_eq!((cloud.width, cloud.height, cloud.points.len()), (4, 3, 12));
        // u = 3, v = 2: x = (3 - 1.5) 2 / 100, y = (2 - 1) 2 / 200.
        assert_eq!(cloud.at(3, 2), Some([0.03, 0.01, 2.0]));
        assert_eq!(cloud.at(0, 0), Some([-0.03, -0.01, 2.0]));
        assert!(!is_valid(&cloud.at(1, 1).unwrap()));
        assert!(!is_valid(&cloud.at(2, 1).unwrap()));
        assert_eq!(cloud.valid_count(), 10);
        assert_eq!(cloud.at(4, 0), None);
    }

    #[test]
    fn project_inverts_unproject() {
        let k = Intrinsics::default();
        let p = k.unproject(100.0, 400.0, 1.3);
        let uv = k.project(p).unwrap();
        assert!((uv[0] - 100.0).abs() < 1e-9 && (uv[1] - 400.0).abs() < 1e-9);
        assert_eq!(k.project([0.0, 0.0, -1.0]), None);
    }

    #[test]
    fn pose_round_trips_through_the_isometry() {
        let iso = Isometry3::from_parts(
            Translation3::new(0.05, 0.0, 0.3),
            UnitQuaternion::from_euler_angles(0.2, -0.4, 1.0),
        );
        let pose = Pose::from_isometry(&iso);
        let back = pose.isometry();
        assert!((back.translation.vector - iso.translation.vector).norm() < 1e-12);
        assert!(back.rotation.angle_to(&iso.rotation) < 1e-12);
    }

    #[test]
    fn default_intrinsics_validate() {
        let mut v = Validator::new();
        Intrinsics::default().validate(&mut v);
        assert!(v.finish().is_empty());
        let mut v = Validator::new();
        Intrinsics {
            cx: 700.0,
            ..Intrinsics::default()
        }
        .validate(&mut v);
        assert_eq!(v.finish()[0].field, "cx");
    }
}
