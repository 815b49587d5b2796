//! Depth frames reduced to what a far-away station needs, small enough for a
//! link of limited bandwidth: the returns inside a workspace box of the base
//! frame, one point per occupied voxel (the centroid of its returns), in integer
//! millimetres from the box's min corner, zstd-compressed. The layout of the
//! compressed bytes is documented on `ReducedCloud` in `proto/wire.proto`.
//!
//! [`reduce`] runs on the edge, [`expand`] on the station; both are sans-IO.

use nalgebra::Vector3;
use thiserror::Error;
use zstd::zstd_safe::{self, CCtx, CParameter, DCtx};

use super::DepthFrame;
use crate::config::{FieldError, Validator};
use crate::wire::{
    MAX_REDUCED_BOX_SIDE_M, REDUCED_POINT_BYTES, ReducedCloud, WireError, WireMessage,
};

/// The finest voxel: points are quantised to millimetres anyway, m.
pub const MIN_VOXEL_M: f64 = 0.001;
/// The coarsest voxel, m.
pub const MAX_VOXEL_M: f64 = 10.0;
/// zstd's default level: on a VGA frame higher levels cost several times the
/// CPU for a few percent fewer bytes.
const ZSTD_LEVEL: i32 = 3;

/// Parameters that failed validation, each with its field and what is allowed.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("{}", describe(.errors))]
pub struct InvalidParams {
    pub errors: Vec<FieldError>,
}

fn describe(errors: &[FieldError]) -> String {
    errors
        .iter()
        .map(|e| format!("{}: {}", e.field, e.message))
        .collect::<Vec<_>>()
        .join("; ")
}

impl InvalidParams {
    /// `Ok` when the validator found nothing.
    pub(super) fn check(v: Validator) -> Result<(), InvalidParams> {
        let errors = v.finish();
        if errors.is_empty() {
            Ok(())
        } else {
            Err(InvalidParams { errors })
        }
    }
}

/// What [`reduce`] keeps, validated on construction so reducing cannot fail.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReduceParams {
    box_min: [f64; 3],
    box_max: [f64; 3],
    voxel_m: f64,
}

impl ReduceParams {
    /// The workspace box from `box_min` to `box_max` (base frame, m; each side
    /// positive and at most 65.535 m) and the voxel edge, within
    /// [`MIN_VOXEL_M`, `MAX_VOXEL_M`].
    pub fn new(box_min: [f64; 3], box_max: [f64; 3], voxel_m: f64) -> Result<Self, InvalidParams> {
        let mut v = Validator::new();
        for (name, corner) in [("box_min", box_min), ("box_max", box_max)] {
            for (i, c) in corner.iter().enumerate() {
                if !c.is_finite() {
                    v.error(&format!("{name}[{i}]"), format!("{c} is not finite"));
                }
            }
        }
        for i in 0..3 {
            let side = box_max[i] - box_min[i];
            if side.is_finite() && !(side > 0.0 && side <= MAX_REDUCED_BOX_SIDE_M) {
                v.error(
                    &format!("box_max[{i}]"),
                    format!(
                        "must be above box_min[{i}] by at most {MAX_REDUCED_BOX_SIDE_M} m, \
                         is {side} m from it"
                    ),
                );
            }
        }
        v.range("voxel_m", voxel_m, MIN_VOXEL_M, MAX_VOXEL_M, "m");
        InvalidParams::check(v)?;
        Ok(ReduceParams {
            box_min,
            box_max,
            voxel_m,
        })
    }

    /// The same box with another voxel edge, e.g. the one a
    /// [`Governor`](super::Governor) asks for.
    pub fn with_voxel(&self, voxel_m: f64) -> Result<Self, InvalidParams> {
        Self::new(self.box_min, self.box_max, voxel_m)
    }

    pub fn box_min(&self) -> [f64; 3] {
        self.box_min
    }

    pub fn box_max(&self) -> [f64; 3] {
        self.box_max
    }

    pub fn voxel_m(&self) -> f64 {
        self.voxel_m
    }
}

/// Why a reduced cloud could not be expanded.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ExpandError {
    #[error(transparent)]
    Invalid(#[from] WireError),
    #[error("reduced cloud: points_zstd does not decompress to point_count points: {0}")]
    Corrupt(&'static str),
    #[error("reduced cloud: point {index} lies outside the box")]
    OutsideBox { index: usize },
}

/// The returns of `frame` inside the box, base frame, reduced to one point per
/// occupied voxel. Pixels with no return (NaN, zero or negative depth) and a
/// frame whose intrinsics or pose give non-finite points contribute nothing.
pub fn reduce(frame: &DepthFrame, params: &ReduceParams) -> ReducedCloud {
    voxelize(&[frame], params, Keep::EVERY)
}

/// Which voxels [`voxelize`] keeps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Keep {
    /// Returns a voxel needs over all frames.
    pub min_returns: u32,
    /// A voxel also needs significantly more returns than this share of the
    /// rays through it (see [`super::fuse`]); 0 keeps every voxel with enough
    /// returns.
    pub background_share: f64,
}

impl Keep {
    const EVERY: Keep = Keep {
        min_returns: 1,
        background_share: 0.0,
    };
}

/// How many standard deviations above the expected background a voxel's count
/// must be: one background voxel in about 700 passes.
const BACKGROUND_SIGMAS: f64 = 3.0;

/// The returns of `frames` (at least one) inside the box, one point per voxel
/// that `keep` admits, the centroid of its returns over every frame. The cloud
/// carries the stamp and pose of the newest frame and stands for the depth
/// buffers of all of them, so it never holds more points than they have pixels.
pub(super) fn voxelize(frames: &[&DepthFrame], params: &ReduceParams, keep: Keep) -> ReducedCloud {
    let newest = frames
        .iter()
        .copied()
        .max_by_key(|f| f.stamp_ns)
        .expect("voxelize is given at least one frame");
    let side = sides(params.box_min, params.box_max);
    let extent = extent_mm(side);
    let mut voxels = match frames {
        [frame] => frame_voxels(frame, params, side),
        _ => {
            let mut all: Vec<Voxel> = frames
                .iter()
                .flat_map(|f| frame_voxels(f, params, side))
                .collect();
            all.sort_unstable_by_key(|v| v.key);
            all.chunk_by(|a, b| a.key == b.key)
                .map(|same| {
                    same.iter().skip(1).fold(same[0], |mut acc, v| {
                        acc.add(v);
                        acc
                    })
                })
                .collect()
        }
    };
    // Rays per square metre at unit depth, over every frame: a voxel of edge e
    // at depth z is crossed by e² Σ fx fy / z² rays in all.
    let rays_per_m2: f64 = frames
        .iter()
        .map(|f| f.intrinsics.fx * f.intrinsics.fy)
        .sum();
    let voxel_area = params.voxel_m * params.voxel_m;
    voxels.retain(|v| {
        let n = f64::from(v.count);
        if v.count < keep.min_returns {
            return false;
        }
        if keep.background_share <= 0.0 {
            return true;
        }
        let depth = v.depth_sum / n;
        let expected = keep.background_share * voxel_area * rays_per_m2 / (depth * depth);
        n >= expected + BACKGROUND_SIGMAS * expected.sqrt()
    });
    let points: Vec<[u16; 3]> = voxels
        .iter()
        .map(|v| {
            let n = f64::from(v.count);
            std::array::from_fn(|i| {
                (v.sum[i] / n * 1000.0)
                    .round()
                    .clamp(0.0, f64::from(extent[i])) as u16
            })
        })
        .collect();
    ReducedCloud {
        schema_version: <ReducedCloud as WireMessage>::SCHEMA_VERSION,
        stamp_ns: newest.stamp_ns,
        source_frame_bytes: frames
            .iter()
            .map(|f| 2 * u64::from(f.intrinsics.width) * u64::from(f.intrinsics.height))
            .sum(),
        box_min: Some(params.box_min.into()),
        box_max: Some(params.box_max.into()),
        voxel_m: params.voxel_m,
        point_count: points.len() as u32,
        points_zstd: compress(&encode_points(&points)),
        base_from_camera: Some((&newest.base_from_camera).into()),
    }
}

/// The returns of one or more frames in one voxel.
#[derive(Debug, Clone, Copy)]
struct Voxel {
    key: u64,
    count: u32,
    /// Of the positions relative to the box's min corner, m.
    sum: [f64; 3],
    /// Of the camera depths, m.
    depth_sum: f64,
}

impl Voxel {
    fn add(&mut self, other: &Voxel) {
        self.count += other.count;
        for (s, o) in self.sum.iter_mut().zip(other.sum) {
            *s += o;
        }
        self.depth_sum += other.depth_sum;
    }
}

/// The occupied voxels of one frame in voxel order, which puts neighbours next
/// to each other, so the millimetre differences between consecutive points are
/// small and compress well.
fn frame_voxels(frame: &DepthFrame, params: &ReduceParams, side: [f64; 3]) -> Vec<Voxel> {
    let mut samples = box_samples(frame, params, side);
    samples.sort_unstable_by_key(|s| s.key);
    samples
        .chunk_by(|a, b| a.key == b.key)
        .map(|same| {
            let mut v = Voxel {
                key: same[0].key,
                count: same.len() as u32,
                sum: [0.0; 3],
                depth_sum: 0.0,
            };
            for s in same {
                for (sum, c) in v.sum.iter_mut().zip(s.position) {
                    *sum += f64::from(c);
                }
                v.depth_sum += f64::from(s.depth);
            }
            v
        })
        .collect()
}

/// The points of `cloud`, base frame, m, in voxel order. The cloud is checked
/// first, and decompression stops at `point_count` × 6 bytes, so a payload that
/// would inflate beyond what it declares is an error, not an allocation.
pub fn expand(cloud: &ReducedCloud) -> Result<Vec<[f32; 3]>, ExpandError> {
    cloud.check()?;
    let count = cloud.point_count as usize;
    let expected = count * REDUCED_POINT_BYTES as usize;
    let mut raw = Vec::with_capacity(expected);
    DCtx::create()
        .decompress(&mut raw, &cloud.points_zstd)
        .map_err(|code| ExpandError::Corrupt(zstd_safe::get_error_name(code)))?;
    if raw.len() != expected {
        return Err(ExpandError::Corrupt("fewer bytes than declared"));
    }
    // `check` has made sure both corners are there and finite.
    let corner = |v: Option<&crate::wire::Vector3>| v.map_or([0.0; 3], |v| [v.x, v.y, v.z]);
    let min = corner(cloud.box_min.as_ref());
    let max = corner(cloud.box_max.as_ref());
    let extent = extent_mm(sides(min, max));
    decode_points(&raw, count)
        .enumerate()
        .map(|(index, mm)| {
            if (0..3).any(|i| mm[i] > extent[i]) {
                return Err(ExpandError::OutsideBox { index });
            }
            // Clamped so rounding never moves a point past the far corner.
            Ok(std::array::from_fn(|i| {
                (min[i] + f64::from(mm[i]) / 1000.0).min(max[i]) as f32
            }))
        })
        .collect()
}

fn sides(min: [f64; 3], max: [f64; 3]) -> [f64; 3] {
    std::array::from_fn(|i| max[i] - min[i])
}

/// The largest millimetre value per axis that is still inside the box.
fn extent_mm(side: [f64; 3]) -> [u16; 3] {
    // The epsilon keeps a side of exactly 0.8 m at 800 mm despite rounding.
    side.map(|s| (s * 1000.0 + 1e-6).floor().clamp(0.0, f64::from(u16::MAX)) as u16)
}

/// One return inside the box.
struct Sample {
    /// Its voxel, x-major.
    key: u64,
    /// Relative to the box's min corner, m.
    position: [f32; 3],
    /// Camera z, m.
    depth: f32,
}

/// Every return of `frame` inside the box.
fn box_samples(frame: &DepthFrame, params: &ReduceParams, side: [f64; 3]) -> Vec<Sample> {
    let k = &frame.intrinsics;
    let width = k.width as usize;
    if width == 0 {
        return Vec::new();
    }
    let iso = frame.base_from_camera.isometry();
    let rotation = iso.rotation.to_rotation_matrix();
    let r = rotation.matrix();
    let origin = iso.translation.vector - Vector3::from(params.box_min);
    let inverse_voxel = 1.0 / params.voxel_m;
    // At most 65536 cells per axis (65.535 m / 1 mm), so the key fits 48 bits.
    let cells = side.map(|s| (s * inverse_voxel).floor() as u64 + 1);
    let columns: Vec<f64> = (0..width).map(|u| (u as f64 - k.cx) / k.fx).collect();
    let mut samples = Vec::new();
    for (v, row) in frame
        .depth_m
        .chunks(width)
        .take(k.height as usize)
        .enumerate()
    {
        // The ray through (u, v) with camera z = 1 is r (a_u, b_v, 1): the
        // row's part is shared by every pixel of the row.
        let row_ray = r * Vector3::new(0.0, (v as f64 - k.cy) / k.fy, 1.0);
        for (&z, &a) in row.iter().zip(&columns) {
            if z > 0.0 {
                let p = (row_ray + r.column(0) * a) * f64::from(z) + origin;
                if (0..3).all(|i| p[i] >= 0.0 && p[i] <= side[i]) {
                    let cell = p.map(|c| (c * inverse_voxel) as u64);
                    samples.push(Sample {
                        key: (cell[0] * cells[1] + cell[1]) * cells[2] + cell[2],
                        position: [p[0] as f32, p[1] as f32, p[2] as f32],
                        depth: z,
                    });
                }
            }
        }
    }
    samples
}

/// Planes x, y, z of zigzag-coded differences, low bytes then high bytes: the
/// high bytes of small differences are nearly all zero, which zstd squeezes.
fn encode_points(points: &[[u16; 3]]) -> Vec<u8> {
    let n = points.len();
    let mut raw = vec![0_u8; n * REDUCED_POINT_BYTES as usize];
    for (axis, plane) in raw.chunks_exact_mut(2 * n.max(1)).enumerate() {
        let (low, high) = plane.split_at_mut(n);
        let mut previous = 0_u16;
        for (i, p) in points.iter().enumerate() {
            let d = p[axis].wrapping_sub(previous) as i16;
            let zigzag = ((d << 1) ^ (d >> 15)) as u16;
            low[i] = zigzag as u8;
            high[i] = (zigzag >> 8) as u8;
            previous = p[axis];
        }
    }
    raw
}

/// The millimetres [`encode_points`] wrote; `raw` holds `count` × 6 bytes.
fn decode_points(raw: &[u8], count: usize) -> impl Iterator<Item = [u16; 3]> + '_ {
    let plane = |axis: usize| {
        let start = 2 * count * axis;
        (
            &raw[start..start + count],
            &raw[start + count..start + 2 * count],
        )
    };
    let axes = [plane(0), plane(1), plane(2)];
    let mut previous = [0_u16; 3];
    (0..count).map(move |i| {
        for (axis, (low, high)) in axes.iter().enumerate() {
            let zigzag = u16::from_le_bytes([low[i], high[i]]);
            let d = ((zigzag >> 1) as i16) ^ -((zigzag & 1) as i16);
            previous[axis] = previous[axis].wrapping_add(d as u16);
        }
        previous
    })
}

/// One zstd frame with its content size (the receiver's bound) and a checksum,
/// so a corrupted payload fails instead of decoding to wrong points.
fn compress(raw: &[u8]) -> Vec<u8> {
    let mut cctx = CCtx::create();
    cctx.set_parameter(CParameter::CompressionLevel(ZSTD_LEVEL))
        .expect("zstd accepts its default level");
    cctx.set_parameter(CParameter::ChecksumFlag(true))
        .expect("zstd accepts the checksum flag");
    let mut out = Vec::with_capacity(zstd_safe::compress_bound(raw.len()));
    cctx.compress2(&mut out, raw)
        .expect("zstd compresses into compress_bound bytes");
    out
}

#[cfg(test)]
mod tests {
    use nalgebra::{Isometry3, Point3};
    use proptest::prelude::*;

    use super::*;
    use crate::cloud::{Intrinsics, Pose};
    use crate::wire;

    /// The simulator's camera: 0.30 m up in front of the base, looking along +x
    /// at the wall, pitched up 10°.
    const CAMERA: Pose = Pose {
        position: [0.05, 0.0, 0.3],
        orientation: [
            -0.5416752204197018,
            0.4545194776720437,
            -0.4545194776720437,
            0.5416752204197018,
        ],
    };
    const WALL_X: f64 = 0.8;

    /// A wall at x = 0.8 m and the floor at z = 0, as the camera sees them,
    /// with `width` × `height` pixels over the default field of view.
    fn wall_and_floor(width: u32, height: u32) -> DepthFrame {
        let scale = f64::from(width) / 640.0;
        let k = Intrinsics {
            width,
            height,
            fx: 570.3 * scale,
            fy: 570.3 * scale,
            cx: (f64::from(width) - 1.0) / 2.0,
            cy: (f64::from(height) - 1.0) / 2.0,
        };
        let iso = CAMERA.isometry();
        let o = iso.translation.vector;
        let mut depth_m = Vec::new();
        for v in 0..height {
            for u in 0..width {
                let d = iso.rotation
                    * Vector3::new(
                        (f64::from(u) - k.cx) / k.fx,
                        (f64::from(v) - k.cy) / k.fy,
                        1.0,
                    );
                let wall = (d.x > 0.0).then(|| (WALL_X - o.x) / d.x);
                let floor = (d.z < 0.0).then(|| -o.z / d.z);
                let t = [wall, floor]
                    .into_iter()
                    .flatten()
                    .fold(f64::INFINITY, f64::min);
                depth_m.push(if t < 6.0 { t as f32 } else { f32::NAN });
            }
        }
        DepthFrame {
            stamp_ns: 2_000_000,
            intrinsics: k,
            base_from_camera: CAMERA,
            depth_m,
        }
    }

    fn workspace(voxel_m: f64) -> ReduceParams {
        ReduceParams::new([0.2, -0.6, -0.05], [1.0, 0.6, 1.5], voxel_m).unwrap()
    }

    fn distance(a: [f32; 3], b: [f64; 3]) -> f64 {
        (0..3)
            .map(|i| (f64::from(a[i]) - b[i]).powi(2))
            .sum::<f64>()
            .sqrt()
    }

    #[test]
    fn returns_in_one_voxel_come_back_as_their_centroid() {
        // One row seen from the base origin along +z: x = (u - 2.5) z / 100.
        let frame = DepthFrame {
            stamp_ns: 42,
            intrinsics: Intrinsics {
                width: 6,
                height: 1,
                fx: 100.0,
                fy: 100.0,
                cx: 2.5,
                cy: 0.0,
            },
            base_from_camera: Pose::from_isometry(&Isometry3::identity()),
            // x = -25, -15 mm share a 4 cm voxel, as do 15, 25 mm; the NaN has no
            // return and the point 2 m away is beyond the box.
            depth_m: vec![1.0, 1.0, f32::NAN, 2.0, 1.0, 1.0],
        };
        let params = ReduceParams::new([-0.12, -0.11, 0.89], [0.12, 0.11, 1.11], 0.04).unwrap();
        let cloud = reduce(&frame, &params);
        assert_eq!(
            (cloud.stamp_ns, cloud.source_frame_bytes, cloud.point_count),
            (42, 12, 2)
        );
        let points = expand(&cloud).unwrap();
        for (p, expected) in points.iter().zip([[-0.020, 0.0, 1.0], [0.020, 0.0, 1.0]]) {
            assert!(distance(*p, expected) < 1e-6, "{p:?} for {expected:?}");
        }
    }

    #[test]
    fn points_are_in_the_base_frame_on_the_surfaces_the_camera_saw() {
        let frame = wall_and_floor(640, 480);
        let cloud = reduce(&frame, &workspace(0.01));
        let points = expand(&cloud).unwrap();
        assert_eq!(points.len(), cloud.point_count as usize);
        assert!(points.len() > 5000, "{} points", points.len());
        // A centroid of returns on a plane lies on that plane: only the
        // millimetre rounding remains.
        for p in &points {
            let on_wall = (f64::from(p[0]) - WALL_X).abs() <= 0.001;
            let on_floor = f64::from(p[2]).abs() <= 0.001;
            assert!(on_wall || on_floor, "{p:?}");
        }
    }

    #[test]
    fn every_return_in_the_box_is_within_a_voxel_of_its_point() {
        let frame = wall_and_floor(160, 120);
        for voxel in [0.005, 0.01, 0.03] {
            let params = workspace(voxel);
            let points = expand(&reduce(&frame, &params)).unwrap();
            // The centroid and a return of the same voxel are at most its
            // diagonal apart; rounding to millimetres adds at most √3/2 mm.
            let bound = voxel * 3_f64.sqrt() + 0.001;
            let iso = frame.base_from_camera.isometry();
            let mut returns = 0;
            for c in frame
                .to_cloud()
                .points
                .iter()
                .filter(|p| crate::cloud::is_valid(p))
            {
                let q = iso * Point3::new(f64::from(c[0]), f64::from(c[1]), f64::from(c[2]));
                let q = [q.x, q.y, q.z];
                if (0..3)
                    .all(|i| q[i] > params.box_min[i] + 1e-4 && q[i] < params.box_max[i] - 1e-4)
                {
                    returns += 1;
                    let nearest = points
                        .iter()
                        .map(|p| distance(*p, q))
                        .fold(f64::INFINITY, f64::min);
                    assert!(
                        nearest <= bound,
                        "voxel {voxel}: {q:?} is {nearest} m from the nearest point"
                    );
                }
            }
            assert!(returns > 1000 && points.len() < returns, "voxel {voxel}");
        }
    }

    #[test]
    fn returns_outside_the_box_never_appear() {
        let frame = wall_and_floor(320, 240);
        // Above the floor and in front of the wall: only the wall's lower part
        // between y = ±0.3 m is left.
        let params = ReduceParams::new([0.5, -0.3, 0.1], [0.9, 0.3, 0.6], 0.01).unwrap();
        let points = expand(&reduce(&frame, &params)).unwrap();
        assert!(points.len() > 1000, "{} points", points.len());
        let (min, max) = (
            params.box_min.map(|c| c as f32),
            params.box_max.map(|c| c as f32),
        );
        for p in &points {
            assert!((0..3).all(|i| p[i] >= min[i] && p[i] <= max[i]), "{p:?}");
            assert!((f64::from(p[0]) - WALL_X).abs() <= 0.001, "{p:?}");
        }
    }

    #[test]
    fn an_empty_frame_is_an_empty_cloud() {
        let mut frame = wall_and_floor(640, 480);
        frame.depth_m.fill(f32::NAN);
        let cloud = reduce(&frame, &workspace(0.01));
        assert_eq!((cloud.point_count, cloud.source_frame_bytes), (0, 614_400));
        let back: ReducedCloud = wire::decode(&wire::encode(&cloud)).unwrap();
        assert_eq!(back, cloud);
        assert_eq!(expand(&back).unwrap(), Vec::<[f32; 3]>::new());
        // No pixels at all, or a depth buffer shorter than the image.
        frame.intrinsics.width = 0;
        assert_eq!(reduce(&frame, &workspace(0.01)).point_count, 0);
        frame.intrinsics.width = 640;
        frame.depth_m.clear();
        assert_eq!(expand(&reduce(&frame, &workspace(0.01))).unwrap().len(), 0);
    }

    #[test]
    fn a_cloud_crosses_the_wire_unchanged() {
        let cloud = reduce(&wall_and_floor(160, 120), &workspace(0.01));
        let bytes = wire::encode(&cloud);
        let back: ReducedCloud = wire::decode(&bytes).unwrap();
        assert_eq!(expand(&back).unwrap(), expand(&cloud).unwrap());
        assert_eq!(cloud.ratio_to_source(), 38_400.0 / bytes.len() as f64);
        // base_from_camera is required and last, so every cut-off message fails.
        for len in 0..bytes.len() {
            assert!(
                wire::decode::<ReducedCloud>(&bytes[..len]).is_err(),
                "cut at {len}"
            );
        }
    }

    #[test]
    fn truncated_or_corrupted_payloads_are_errors() {
        let cloud = reduce(&wall_and_floor(80, 60), &workspace(0.01));
        assert!(cloud.point_count > 100);
        let payload = cloud.points_zstd.clone();
        for len in 0..payload.len() {
            let cut = ReducedCloud {
                points_zstd: payload[..len].to_vec(),
                ..cloud.clone()
            };
            assert!(expand(&cut).is_err(), "cut at {len}");
        }
        // A flip in bits zstd never reads decodes to the same points; every
        // other one fails the checksum or the format, never giving other points.
        let points = expand(&cloud).unwrap();
        let mut errors = 0;
        for at in 0..payload.len() {
            let mut points_zstd = payload.clone();
            points_zstd[at] ^= 0x5A;
            let bad = ReducedCloud {
                points_zstd,
                ..cloud.clone()
            };
            match expand(&bad) {
                Ok(same) => assert_eq!(same, points, "byte {at} flipped"),
                Err(_) => errors += 1,
            }
        }
        assert!(
            errors * 100 > payload.len() * 99,
            "{errors} of {} flips failed",
            payload.len()
        );
        let longer = ReducedCloud {
            points_zstd: [payload.as_slice(), &[0]].concat(),
            ..cloud.clone()
        };
        assert!(matches!(expand(&longer), Err(ExpandError::Invalid(_))));
    }

    #[test]
    fn a_payload_that_inflates_beyond_its_count_is_refused() {
        let ten_megabytes = vec![0_u8; 10_000_000];
        let bomb = zstd::bulk::compress(&ten_megabytes, 3).unwrap();
        let cloud = ReducedCloud {
            point_count: 10,
            points_zstd: bomb.clone(),
            ..reduce(&wall_and_floor(80, 60), &workspace(0.01))
        };
        assert_eq!(
            expand(&cloud),
            Err(ExpandError::Invalid(WireError::OutOfRange {
                message: "reduced cloud",
                field: "points_zstd",
                reason: "does not declare point_count × 6 bytes",
            }))
        );
        // A frame that does not declare its size is refused before decompressing.
        let mut cctx = CCtx::create();
        cctx.set_parameter(CParameter::ContentSizeFlag(false))
            .unwrap();
        let mut undeclared = Vec::with_capacity(zstd_safe::compress_bound(60));
        cctx.compress2(&mut undeclared, &ten_megabytes[..60])
            .unwrap();
        let cloud = ReducedCloud {
            points_zstd: undeclared,
            ..cloud
        };
        assert_eq!(
            cloud.check().unwrap_err().to_string(),
            "reduced cloud: points_zstd is a zstd frame that does not declare its size"
        );
    }

    #[test]
    fn inconsistent_clouds_are_refused() {
        let good = reduce(&wall_and_floor(80, 60), &workspace(0.01));
        good.check().unwrap();
        let v = |x, y, z| Some(wire::Vector3 { x, y, z });
        let cases = [
            (
                ReducedCloud {
                    voxel_m: 0.0,
                    ..good.clone()
                },
                "voxel_m is not positive",
            ),
            (
                ReducedCloud {
                    voxel_m: f64::NAN,
                    ..good.clone()
                },
                "voxel_m holds a NaN or infinite value",
            ),
            (
                ReducedCloud {
                    box_min: v(f64::INFINITY, 0.0, 0.0),
                    ..good.clone()
                },
                "box_min holds a NaN or infinite value",
            ),
            (
                ReducedCloud {
                    box_max: None,
                    ..good.clone()
                },
                "box_max is missing",
            ),
            (
                ReducedCloud {
                    box_max: v(1.0, 0.6, -0.05),
                    ..good.clone()
                },
                "box_max is not above box_min on every axis",
            ),
            (
                ReducedCloud {
                    box_max: v(70.0, 0.6, 1.5),
                    ..good.clone()
                },
                "box_max is more than 65.535 m from box_min, which u16 millimetres cannot span",
            ),
            (
                ReducedCloud {
                    point_count: good.point_count - 1,
                    ..good.clone()
                },
                "points_zstd does not declare point_count × 6 bytes",
            ),
            (
                ReducedCloud {
                    source_frame_bytes: 2,
                    ..good.clone()
                },
                "point_count is more than the source frame has pixels",
            ),
            (
                ReducedCloud {
                    points_zstd: b"PK\x03\x04".to_vec(),
                    ..good.clone()
                },
                "points_zstd is not a zstd frame",
            ),
        ];
        for (cloud, reason) in cases {
            assert_eq!(
                cloud.check().unwrap_err().to_string(),
                format!("reduced cloud: {reason}")
            );
        }
    }

    #[test]
    fn invalid_params_name_their_fields() {
        let err = ReduceParams::new([0.0, 0.0, f64::NAN], [1.0, 0.0, 1.0], 0.0005).unwrap_err();
        let fields: Vec<_> = err.errors.iter().map(|e| e.field.as_str()).collect();
        assert_eq!(fields, ["box_min[2]", "box_max[1]", "voxel_m"]);
        assert!(ReduceParams::new([0.0; 3], [66.0, 1.0, 1.0], 0.01).is_err());
        assert_eq!(workspace(0.01).with_voxel(0.02).unwrap().voxel_m(), 0.02);
    }

    /// The first frame a simulator run wrote (`depth-first.pgm` and `.json` in
    /// the folder its `--out` names), or `None` if `folder` lacks them.
    fn sim_frame(folder: &std::path::Path) -> Option<DepthFrame> {
        let pgm = std::fs::read(folder.join("depth-first.pgm")).ok()?;
        let meta: serde_json::Value =
            serde_json::from_slice(&std::fs::read(folder.join("depth-first.json")).ok()?).ok()?;
        let intrinsics: Intrinsics = serde_json::from_value(meta["intrinsics"].clone()).ok()?;
        let pose: Vec<f64> = serde_json::from_value(meta["base_from_camera"].clone()).ok()?;
        let pixels = intrinsics.pixel_count();
        // P5 with a 16-bit maximum: big-endian millimetres after the header.
        let body = &pgm[pgm.len().checked_sub(2 * pixels)?..];
        Some(DepthFrame {
            stamp_ns: meta["stamp_ns"].as_u64()?,
            intrinsics,
            base_from_camera: Pose {
                position: [pose[0], pose[1], pose[2]],
                orientation: [pose[3], pose[4], pose[5], pose[6]],
            },
            depth_m: body
                .chunks_exact(2)
                .map(|b| match u16::from_be_bytes([b[0], b[1]]) {
                    0 => f32::NAN,
                    mm => f32::from(mm) / 1000.0,
                })
                .collect(),
        })
    }

    /// Prints bytes per frame and the ratio to the raw depth buffer. Run with
    /// `-- --ignored --nocapture`; `DEBRIS_SIM_FRAME` names a simulator output
    /// folder, otherwise the synthetic wall and floor stand in.
    #[test]
    #[ignore = "prints figures"]
    fn bytes_per_frame() {
        let (frame, source) = match std::env::var_os("DEBRIS_SIM_FRAME") {
            Some(dir) => (
                sim_frame(dir.as_ref()).expect("a simulator output folder"),
                "simulator frame",
            ),
            None => (wall_and_floor(640, 480), "synthetic wall and floor"),
        };
        let valid = frame.depth_m.iter().filter(|d| d.is_finite()).count();
        println!(
            "{source}: {valid} returns, raw depth buffer {} bytes",
            2 * frame.intrinsics.pixel_count()
        );
        println!(
            "workspace box {:?} .. {:?} m",
            workspace(0.01).box_min,
            workspace(0.01).box_max
        );
        println!("voxel    points   message bytes   ratio");
        for voxel in [0.005, 0.01, 0.02, 0.04] {
            let cloud = reduce(&frame, &workspace(voxel));
            let bytes = wire::encode(&cloud).len();
            println!(
                "{:>4.0} mm {:>8} {:>15} {:>7.1}",
                voxel * 1000.0,
                cloud.point_count,
                bytes,
                cloud.ratio_to_source()
            );
        }
    }

    fn depth() -> impl Strategy<Value = f32> {
        prop_oneof![Just(f32::NAN), Just(0.0_f32), Just(-1.0_f32), 0.05_f32..4.0,]
    }

    proptest! {
        #[test]
        fn random_frames_reduce_and_expand_within_a_voxel(
            (width, height, depth_m) in (1_u32..10, 1_u32..10).prop_flat_map(|(w, h)| {
                (Just(w), Just(h), proptest::collection::vec(depth(), (w * h) as usize))
            }),
            position in proptest::array::uniform3(-0.5_f64..0.5),
            angles in proptest::array::uniform3(-3.1_f64..3.1),
            box_min in proptest::array::uniform3(-2.0_f64..0.0),
            box_size in proptest::array::uniform3(0.05_f64..3.0),
            voxel in 0.001_f64..0.2,
        ) {
            let rotation = nalgebra::UnitQuaternion::from_euler_angles(angles[0], angles[1], angles[2]);
            let frame = DepthFrame {
                stamp_ns: 1,
                intrinsics: Intrinsics {
                    width,
                    height,
                    fx: 5.0,
                    fy: 5.0,
                    cx: f64::from(width) / 2.0,
                    cy: f64::from(height) / 2.0,
                },
                base_from_camera: Pose::from_isometry(&Isometry3::from_parts(position.into(), rotation)),
                depth_m,
            };
            let box_max: [f64; 3] = std::array::from_fn(|i| box_min[i] + box_size[i]);
            let params = ReduceParams::new(box_min, box_max, voxel).unwrap();
            let cloud = reduce(&frame, &params);
            let back: ReducedCloud = wire::decode(&wire::encode(&cloud)).unwrap();
            let points = expand(&back).unwrap();

            let iso = frame.base_from_camera.isometry();
            let returns: Vec<[f64; 3]> = frame
                .to_cloud()
                .points
                .iter()
                .filter(|p| crate::cloud::is_valid(p))
                .map(|c| {
                    let q = iso * Point3::new(f64::from(c[0]), f64::from(c[1]), f64::from(c[2]));
                    [q.x, q.y, q.z]
                })
                .collect();
            let inside = |q: &[f64; 3], margin: f64| {
                (0..3).all(|i| q[i] >= box_min[i] + margin && q[i] <= box_max[i] - margin)
            };
            let bound = voxel * 3_f64.sqrt() + 0.001;
            let (min, max) = (box_min.map(|c| c as f32), box_max.map(|c| c as f32));
            let nearest = |p: [f32; 3], q: &[[f64; 3]]| q.iter().map(|q| distance(p, *q)).fold(f64::INFINITY, f64::min);
            let near_box: Vec<[f64; 3]> = returns.iter().copied().filter(|q| inside(q, -1e-4)).collect();
            prop_assert!(points.len() <= near_box.len());
            for p in &points {
                prop_assert!((0..3).all(|i| p[i] >= min[i] && p[i] <= max[i]), "{:?} outside the box", p);
                prop_assert!(nearest(*p, &near_box) <= bound, "{:?} is no return's centroid", p);
            }
            for q in returns.iter().filter(|q| inside(q, 1e-4)) {
                let d = points.iter().map(|p| distance(*p, *q)).fold(f64::INFINITY, f64::min);
                prop_assert!(d <= bound, "{:?} is {} m from the nearest point", q, d);
            }
        }
    }
}
