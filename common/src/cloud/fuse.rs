//! Several depth frames of a still scene fused into one reduced cloud, so
//! smoke does not end up in it: a surface returns from the same voxels frame
//! after frame, smoke scatters its early returns along the rays, a few in each
//! voxel at most. A voxel counts when its returns over the fused frames are at
//! least `min_returns` and significantly (3 σ of a Poisson count) more than a
//! background of `smoke_share` of the rays that cross it; a voxel of edge e at
//! camera depth z is crossed by e² fx fy / z² rays per frame, so the test asks
//! near voxels, which many rays cross, for many more returns than far ones.
//!
//! Measured on the simulator's camera (5 mm voxels, two sticks on a wall, smoke
//! of 0.3 to 1.5 /m): smoke sends back below 0.5 % of the rays through a voxel
//! (`smoke_share` = 0.005 keeps 0 to 4 of 10⁵ smoke voxels over 5 and 15
//! frames), a surface between 3 % (1.5 /m) and 50 % (clear air). In one frame
//! the count alone tells them apart: 2 returns drop all but ~1 % of the smoke
//! voxels. [`FrameRing`] keeps the recent frames; [`fuse`] is sans-IO.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use super::DepthFrame;
use super::reduced::{Keep, ReduceParams, voxelize};
use crate::config::{Validate, Validator};
use crate::wire::ReducedCloud;

/// How frames are fused: how many and how old, and which voxels count.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FusionParams {
    /// Frames kept to fuse; a request for more fuses this many.
    pub max_frames: u32,
    /// Frames older than the newest by more than this are not fused, s: the
    /// scene must not have changed between them.
    pub window_s: f64,
    /// A voxel counts with at least this many returns over the fused frames…
    pub min_returns: u32,
    /// …and significantly more than this share of the rays that cross it.
    pub smoke_share: f64,
}

impl Validate for FusionParams {
    fn validate(&self, v: &mut Validator) {
        v.range(
            "max_frames",
            f64::from(self.max_frames),
            1.0,
            100.0,
            "frames",
        );
        v.range("window_s", self.window_s, 0.0, 10.0, "s");
        v.range(
            "min_returns",
            f64::from(self.min_returns),
            1.0,
            1000.0,
            "returns",
        );
        v.range("smoke_share", self.smoke_share, 0.0, 1.0, "");
    }
}

/// `frames` (oldest first or in any order) fused into one cloud: the voxels
/// `fusion` admits, each the centroid of its returns over every frame, with the
/// newest frame's stamp and pose. `None` without frames.
pub fn fuse(
    frames: &[&DepthFrame],
    params: &ReduceParams,
    fusion: &FusionParams,
) -> Option<ReducedCloud> {
    (!frames.is_empty()).then(|| {
        voxelize(
            frames,
            params,
            Keep {
                min_returns: fusion.min_returns,
                background_share: fusion.smoke_share,
            },
        )
    })
}

/// The recent frames of one camera, oldest first, at most `max_frames`.
#[derive(Debug, Clone)]
pub struct FrameRing {
    frames: VecDeque<DepthFrame>,
    capacity: usize,
    window_ns: u64,
}

impl FrameRing {
    pub fn new(fusion: &FusionParams) -> Self {
        let capacity = fusion.max_frames.max(1) as usize;
        FrameRing {
            frames: VecDeque::with_capacity(capacity),
            capacity,
            window_ns: (fusion.window_s.max(0.0) * 1e9) as u64,
        }
    }

    /// Keeps `frame`, dropping the oldest when full. A frame older than the
    /// newest kept one means the camera's clock restarted: the others go.
    pub fn push(&mut self, frame: DepthFrame) {
        if self
            .frames
            .back()
            .is_some_and(|newest| frame.stamp_ns < newest.stamp_ns)
        {
            self.frames.clear();
        }
        if self.frames.len() == self.capacity {
            self.frames.pop_front();
        }
        self.frames.push_back(frame);
    }

    pub fn latest(&self) -> Option<&DepthFrame> {
        self.frames.back()
    }

    /// The newest `count` frames within the window before the newest one,
    /// oldest first; fewer when the ring holds fewer.
    pub fn recent(&self, count: u32) -> Vec<&DepthFrame> {
        let Some(newest) = self.frames.back() else {
            return Vec::new();
        };
        let since = newest.stamp_ns.saturating_sub(self.window_ns);
        let mut recent: Vec<&DepthFrame> = self
            .frames
            .iter()
            .rev()
            .take_while(|f| f.stamp_ns >= since)
            .take(count as usize)
            .collect();
        recent.reverse();
        recent
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::{Isometry3, Point3, Vector3};

    use super::*;
    use crate::cloud::{Intrinsics, Pose, expand, reduce};

    const WALL_Z: f32 = 0.8;

    fn params() -> ReduceParams {
        ReduceParams::new([-0.3, -0.3, 0.1], [0.3, 0.3, 1.0], 0.005).unwrap()
    }

    fn fusion(min_returns: u32, smoke_share: f64) -> FusionParams {
        FusionParams {
            max_frames: 15,
            window_s: 1.0,
            min_returns,
            smoke_share,
        }
    }

    /// A camera at the base origin looking along +z at a wall 0.8 m away.
    fn wall(stamp_ns: u64) -> DepthFrame {
        let intrinsics = Intrinsics::default();
        DepthFrame {
            stamp_ns,
            intrinsics,
            base_from_camera: Pose::from_isometry(&Isometry3::identity()),
            depth_m: vec![WALL_Z; intrinsics.pixel_count()],
        }
    }

    /// SplitMix64 in (0, 1): the test's own reproducible draws.
    struct Draws(u64);

    impl Draws {
        fn next(&mut self) -> f64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    /// The wall in smoke of 1.5 /m as the simulator's camera sees it: each
    /// pixel returns from the wall with probability exp(−2σz) = 0.09, otherwise
    /// early with probability 0.3 from a depth drawn ∝ exp(−2σz) before the
    /// wall, otherwise not at all.
    fn smoky_wall(stamp_ns: u64, draws: &mut Draws) -> DepthFrame {
        let rate = 2.0 * 1.5;
        let transmission = (-rate * f64::from(WALL_Z)).exp();
        let mut frame = wall(stamp_ns);
        for z in &mut frame.depth_m {
            *z = if draws.next() < transmission {
                WALL_Z
            } else if draws.next() < 0.3 {
                (-(1.0 - draws.next() * (1.0 - transmission)).ln() / rate) as f32
            } else {
                f32::NAN
            };
        }
        frame
    }

    fn split(points: &[[f32; 3]]) -> (usize, usize) {
        let on_wall = points
            .iter()
            .filter(|p| (p[2] - WALL_Z).abs() < 0.003)
            .count();
        (on_wall, points.len() - on_wall)
    }

    #[test]
    fn fusing_frames_of_a_smoky_wall_keeps_the_wall_and_drops_the_smoke() {
        let mut draws = Draws(7);
        let frames: Vec<DepthFrame> = (0..15)
            .map(|i| smoky_wall(i * 33_000_000, &mut draws))
            .collect();
        let clear = expand(&reduce(&wall(0), &params())).unwrap().len();

        // Every voxel of one frame, as the stream sends it: the smoke is there.
        let (_, smoke) = split(&expand(&reduce(&frames[0], &params())).unwrap());
        assert!(smoke > 1000, "{smoke} smoke points");

        let fused = |n: usize| {
            let refs: Vec<&DepthFrame> = frames[..n].iter().collect();
            let cloud = fuse(&refs, &params(), &fusion(2, 0.005)).unwrap();
            assert_eq!(cloud.stamp_ns, (n as u64 - 1) * 33_000_000);
            split(&expand(&cloud).unwrap())
        };
        let (one_wall, one_smoke) = fused(1);
        let (all_wall, all_smoke) = fused(15);
        // Measured: 448 of 48830 smoke voxels left by one frame, none by 15.
        assert!(one_smoke * 50 < smoke, "{one_smoke} of {smoke} left");
        assert_eq!(all_smoke, 0);
        // Each wall voxel gets ~1.2 returns a frame: one frame keeps about a
        // third of them (4604 of 14400), 15 frames nearly all (14397).
        assert!(one_wall * 2 < clear, "{one_wall} of {clear}");
        assert!(all_wall * 1000 >= clear * 999, "{all_wall} of {clear}");
    }

    #[test]
    fn near_voxels_need_more_returns_than_far_ones() {
        // Every pixel of the right half returns from 0.8 m, every 4th pixel
        // (both ways) of the left half from 0.2 m: ~13 returns per voxel each,
        // but a near voxel is crossed by ~200 rays, a far one by ~13.
        let mut frame = wall(0);
        let width = frame.intrinsics.width as usize;
        for (i, z) in frame.depth_m.iter_mut().enumerate() {
            let (u, v) = (i % width, i / width);
            *z = if u >= 80 {
                WALL_Z
            } else if u % 4 == 0 && v % 4 == 0 {
                0.2
            } else {
                f32::NAN
            };
        }
        let refs = [&frame];
        let kept = |min_returns: u32, share: f64| {
            let cloud = fuse(&refs, &params(), &fusion(min_returns, share)).unwrap();
            split(&expand(&cloud).unwrap())
        };
        let (far, near) = kept(1, 0.0);
        assert!(far > 5000 && near > 100, "{far} far, {near} near");
        assert_eq!(kept(1, 0.05), (far, 0));
        assert_eq!(kept(20, 0.0), (0, 0));
    }

    #[test]
    fn copies_of_one_frame_fuse_to_its_reduction() {
        let mut frame = wall(5);
        let iso = Isometry3::from_parts(
            Vector3::new(0.01, -0.02, 0.0).into(),
            nalgebra::UnitQuaternion::from_euler_angles(0.05, -0.1, 0.02),
        );
        frame.base_from_camera = Pose::from_isometry(&iso);
        let once = reduce(&frame, &params());
        let refs = [&frame, &frame, &frame];
        let thrice = fuse(&refs, &params(), &fusion(3, 0.0)).unwrap();
        assert_eq!(expand(&thrice).unwrap(), expand(&once).unwrap());
        assert_eq!(thrice.source_frame_bytes, 3 * once.source_frame_bytes);
        assert_eq!(thrice.base_from_camera, once.base_from_camera);
        // Each point still lies on the wall seen through the pose.
        let wall_in_base = iso * Point3::new(0.0, 0.0, f64::from(WALL_Z));
        let normal = iso.rotation * Vector3::z();
        for p in expand(&thrice).unwrap() {
            let d = (Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]))
                - wall_in_base.coords)
                .dot(&normal);
            assert!(d.abs() < 0.001, "{p:?} is {d} m off the wall");
        }
        assert_eq!(fuse(&[], &params(), &fusion(3, 0.0)), None);
    }

    #[test]
    fn the_ring_keeps_the_newest_frames_within_the_window() {
        let mut ring = FrameRing::new(&FusionParams {
            max_frames: 4,
            window_s: 0.08,
            ..fusion(2, 0.005)
        });
        assert!(ring.recent(3).is_empty() && ring.latest().is_none());
        let ms = 1_000_000;
        for stamp in [0, 40, 70, 100, 130] {
            ring.push(wall(stamp * ms));
        }
        let stamps =
            |frames: Vec<&DepthFrame>| frames.iter().map(|f| f.stamp_ns / ms).collect::<Vec<_>>();
        // Four kept, of which 40 ms is more than 80 ms before the newest.
        assert_eq!(stamps(ring.recent(10)), [70, 100, 130]);
        assert_eq!(stamps(ring.recent(2)), [100, 130]);
        ring.push(wall(300 * ms));
        assert_eq!(stamps(ring.recent(10)), [300]);
        // The camera's clock restarted.
        ring.push(wall(10 * ms));
        assert_eq!(stamps(ring.recent(10)), [10]);
        assert_eq!(ring.latest().map(|f| f.stamp_ns), Some(10 * ms));
    }

    #[test]
    fn fusion_params_name_their_fields() {
        let mut v = Validator::new();
        FusionParams {
            max_frames: 0,
            window_s: -1.0,
            min_returns: 2,
            smoke_share: 1.5,
        }
        .validate(&mut v);
        let fields: Vec<_> = v.finish().into_iter().map(|e| e.field).collect();
        assert_eq!(fields, ["max_frames", "window_s", "smoke_share"]);
    }
}
