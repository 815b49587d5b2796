//! The RGB-D camera's depth channel: a ray per pixel through the scene, then the
//! sensor's faults — range-dependent noise, no return at grazing angles or on the
//! far side of depth edges, range limits — and smoke that swallows returns or
//! sends them back early. Scene, camera and seed in, frame out; the same seed gives
//! the same frame whatever the thread count.

mod scene;

pub use scene::{Scene, Shape};

use common::cloud::{DepthFrame, Intrinsics, Pose};
use common::config::{Validate, Validator};
use common::robot::PoseConfig;
use nalgebra::{Isometry3, Point3, Rotation3, UnitQuaternion};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};
use serde::Deserialize;

use scene::{Prepared, V3};

/// Axial depth noise σ(z) = `sigma_m` + `quadratic_per_m` (z − `reference_depth_m`)².
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseConfig {
    pub enabled: bool,
    /// m
    pub sigma_m: f64,
    /// 1/m
    pub quadratic_per_m: f64,
    /// m
    pub reference_depth_m: f64,
}

impl Default for NoiseConfig {
    /// The Kinect-class model of Nguyen et al. (2012).
    fn default() -> Self {
        NoiseConfig {
            enabled: true,
            sigma_m: 0.0012,
            quadratic_per_m: 0.0019,
            reference_depth_m: 0.4,
        }
    }
}

impl NoiseConfig {
    pub fn sigma(&self, z: f64) -> f64 {
        let dz = z - self.reference_depth_m;
        self.sigma_m + self.quadratic_per_m * dz * dz
    }
}

impl Validate for NoiseConfig {
    fn validate(&self, v: &mut Validator) {
        v.range("sigma_m", self.sigma_m, 0.0, 0.1, "m");
        v.range("quadratic_per_m", self.quadratic_per_m, 0.0, 0.1, "1/m");
        v.range("reference_depth_m", self.reference_depth_m, 0.0, 10.0, "m");
    }
}

/// Where along the in-smoke path an early return comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Scatter {
    Uniform,
    /// Density ∝ exp(−2σs): light scattered near the camera is the most likely to
    /// make it back.
    Exponential,
}

/// How the sensor behaves in smoke; how much smoke there is comes per frame.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SmokeModel {
    /// Share of lost returns that come back early, scattered from the smoke.
    pub early_return_fraction: f64,
    pub scatter: Scatter,
    /// Surviving returns come back this fraction of their range short when the
    /// smoke takes nearly everything (scaled by the lost share 1 − T).
    pub range_bias: f64,
}

impl Default for SmokeModel {
    fn default() -> Self {
        SmokeModel {
            early_return_fraction: 0.3,
            scatter: Scatter::Exponential,
            range_bias: 0.02,
        }
    }
}

impl Validate for SmokeModel {
    fn validate(&self, v: &mut Validator) {
        v.range(
            "early_return_fraction",
            self.early_return_fraction,
            0.0,
            1.0,
            "",
        );
        v.range("range_bias", self.range_bias, 0.0, 0.5, "");
    }
}

/// The `[camera]` section of the simulator's config.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    pub intrinsics: Intrinsics,
    /// Pose of the camera body (x forward, y left, z up) in the base frame; the
    /// optical frame (z forward, x right, y down) follows from it.
    pub mount: PoseConfig,
    pub rate_hz: f64,
    pub noise: NoiseConfig,
    /// No return where the angle between ray and surface normal is larger, deg.
    pub grazing_limit_deg: f64,
    /// No return where a neighbouring pixel is nearer by more than this share of the
    /// depth: the far side of an edge, where the projector's pattern is shadowed.
    pub edge_jump_fraction: f64,
    /// Depth range with returns, m.
    pub min_depth_m: f64,
    pub max_depth_m: f64,
    pub smoke: SmokeModel,
    /// Threads that share a frame's rows.
    pub threads: u32,
}

impl Default for CameraConfig {
    /// In front of the robot base, 0.30 m up, looking at the wall pitched up 10°.
    fn default() -> Self {
        CameraConfig {
            intrinsics: Intrinsics::default(),
            mount: PoseConfig {
                xyz: [0.05, 0.0, 0.30],
                rpy: [0.0, -10f64.to_radians(), 0.0],
            },
            rate_hz: 30.0,
            noise: NoiseConfig::default(),
            grazing_limit_deg: 80.0,
            edge_jump_fraction: 0.05,
            min_depth_m: 0.3,
            max_depth_m: 4.0,
            smoke: SmokeModel::default(),
            // A second thread only pays on an otherwise idle machine.
            threads: 1,
        }
    }
}

impl CameraConfig {
    /// base_from_camera of the optical frame.
    pub fn base_from_camera(&self) -> Isometry3<f64> {
        // Columns: the optical x (right), y (down), z (forward) in body axes.
        let body_from_optical = Rotation3::from_matrix_unchecked(nalgebra::Matrix3::new(
            0.0, 0.0, 1.0, //
            -1.0, 0.0, 0.0, //
            0.0, -1.0, 0.0,
        ));
        let mount = self.mount.isometry();
        Isometry3::from_parts(
            mount.translation,
            mount.rotation * UnitQuaternion::from_rotation_matrix(&body_from_optical),
        )
    }

    /// Time between frames, ns.
    pub fn period_ns(&self) -> u64 {
        (1e9 / self.rate_hz).round() as u64
    }
}

impl Validate for CameraConfig {
    fn validate(&self, v: &mut Validator) {
        v.nested("intrinsics", &self.intrinsics);
        v.range_each("mount.xyz", &self.mount.xyz, -5.0, 5.0, "m");
        let tau = std::f64::consts::TAU;
        v.range_each("mount.rpy", &self.mount.rpy, -tau, tau, "rad");
        v.range("rate_hz", self.rate_hz, 1.0, 120.0, "Hz");
        v.nested("noise", &self.noise);
        v.range(
            "grazing_limit_deg",
            self.grazing_limit_deg,
            1.0,
            90.0,
            "deg",
        );
        v.range(
            "edge_jump_fraction",
            self.edge_jump_fraction,
            0.001,
            1.0,
            "",
        );
        v.range("min_depth_m", self.min_depth_m, 0.05, 10.0, "m");
        v.range("max_depth_m", self.max_depth_m, 0.1, 20.0, "m");
        if self.min_depth_m >= self.max_depth_m {
            v.error(
                "max_depth_m",
                format!("must exceed min_depth_m ({})", self.min_depth_m),
            );
        }
        v.nested("smoke", &self.smoke);
        v.range("threads", f64::from(self.threads), 1.0, 16.0, "");
    }
}

/// An axis-aligned box in the base frame, m.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SmokeBox {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

/// Smoke in one frame.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Smoke {
    /// Extinction coefficient σ, 1/m; a return over a path R through the smoke
    /// survives with probability exp(−2σR).
    pub density_per_m: f64,
    /// Where the smoke is; everywhere when absent.
    #[serde(default)]
    pub region: Option<SmokeBox>,
}

impl Smoke {
    pub const NONE: Smoke = Smoke {
        density_per_m: 0.0,
        region: None,
    };

    pub fn everywhere(density_per_m: f64) -> Self {
        Smoke {
            density_per_m,
            region: None,
        }
    }

    /// The stretch [s0, s1] of the camera ray `s rd` inside the smoke before
    /// `s = end`; `base` maps camera-frame rays into the base frame.
    #[inline(always)]
    fn segment(&self, base: &BaseRays, rd: &V3, end: f64) -> Option<(f64, f64)> {
        let (mut s0, mut s1) = (0.0_f64, end);
        if let Some(b) = &self.region {
            for i in 0..3 {
                let dir = base.rotation[i][0] * rd[0]
                    + base.rotation[i][1] * rd[1]
                    + base.rotation[i][2] * rd[2];
                let inv = 1.0 / dir;
                let t1 = (b.min[i] - base.origin[i]) * inv;
                let t2 = (b.max[i] - base.origin[i]) * inv;
                s0 = s0.max(t1.min(t2));
                s1 = s1.min(t1.max(t2));
            }
        }
        (s1 > s0).then_some((s0, s1))
    }
}

/// The camera's pose as plain arrays for the per-pixel smoke test.
struct BaseRays {
    /// Rows of the base_from_camera rotation.
    rotation: [V3; 3],
    origin: V3,
}

impl BaseRays {
    fn new(base_from_camera: &Isometry3<f64>) -> Self {
        let m = base_from_camera.rotation.to_rotation_matrix();
        let row = |i: usize| [m[(i, 0)], m[(i, 1)], m[(i, 2)]];
        let t = &base_from_camera.translation.vector;
        BaseRays {
            rotation: [row(0), row(1), row(2)],
            origin: [t.x, t.y, t.z],
        }
    }
}

/// A per-frame seed from the run's seed and the frame number, so consecutive
/// frames have independent noise.
pub fn frame_seed(run_seed: u64, frame_index: u64) -> u64 {
    // SplitMix64's finaliser: neighbouring inputs give unrelated outputs.
    let mut z = run_seed ^ frame_index.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Ideal surface depth of one pixel before the sensor's faults.
#[derive(Debug, Clone, Copy)]
struct Trace {
    /// Camera z of the first surface, infinite when the ray hits nothing.
    z: f32,
    /// The surface would return (not at a grazing angle).
    returns: bool,
}

/// A bounded shape and the image rectangle its bounding sphere projects into.
struct Candidate {
    shape: Prepared,
    u: (i32, i32),
    v: (i32, i32),
}

/// The image interval, in pixels, that a sphere's projection covers along one
/// image axis; `lateral` is the sphere centre's coordinate along that axis.
fn screen_interval(lateral: f64, z: f64, radius: f64, f: f64, c: f64, size: u32) -> (i32, i32) {
    let full = (0, size as i32 - 1);
    let d = lateral.hypot(z);
    if d <= radius {
        return full;
    }
    let centre = lateral.atan2(z);
    let half = (radius / d).asin();
    let half_pi = std::f64::consts::FRAC_PI_2;
    if centre - half <= -half_pi || centre + half >= half_pi {
        return full;
    }
    let lo = (f * (centre - half).tan() + c).floor() as i32 - 1;
    let hi = (f * (centre + half).tan() + c).ceil() as i32 + 1;
    (lo.max(0), hi.min(size as i32 - 1))
}

/// The frame's geometry in the camera frame, ready to trace.
struct Prepass {
    planes: Vec<Prepared>,
    bounded: Vec<Candidate>,
}

impl Prepass {
    fn new(scene: &Scene, camera_from_base: &Isometry3<f64>, k: &Intrinsics) -> Self {
        let mut planes = Vec::new();
        let mut bounded = Vec::new();
        for shape in &scene.shapes {
            let prepared = Prepared::new(shape, camera_from_base);
            let Some(spheres) = prepared.hull_spheres() else {
                planes.push(prepared);
                continue;
            };
            if prepared.contains_camera() || spheres.iter().all(|(c, r)| c[2] + r <= 0.0) {
                continue;
            }
            let full = ((0, k.width as i32 - 1), (0, k.height as i32 - 1));
            let (u, v) = if spheres.iter().all(|(c, r)| c[2] - r > 1e-6) {
                let union = |a: (i32, i32), b: (i32, i32)| (a.0.min(b.0), a.1.max(b.1));
                spheres
                    .iter()
                    .map(|(c, r)| {
                        (
                            screen_interval(c[0], c[2], *r, k.fx, k.cx, k.width),
                            screen_interval(c[1], c[2], *r, k.fy, k.cy, k.height),
                        )
                    })
                    .fold(((i32::MAX, i32::MIN), (i32::MAX, i32::MIN)), |acc, b| {
                        (union(acc.0, b.0), union(acc.1, b.1))
                    })
            } else {
                // Part of it is beside or behind the camera: no finite projection.
                full
            };
            if u.0 <= u.1 && v.0 <= v.1 {
                bounded.push(Candidate {
                    shape: prepared,
                    u,
                    v,
                });
            }
        }
        Prepass { planes, bounded }
    }
}

/// Ray directions (x, y, 1), one image row at a time: a hit's distance along
/// such a ray is its depth.
struct Rays {
    xs: Vec<f64>,
}

impl Rays {
    fn new(k: &Intrinsics) -> Self {
        Rays {
            xs: (0..k.width).map(|u| (f64::from(u) - k.cx) / k.fx).collect(),
        }
    }

    fn row_y(k: &Intrinsics, v: usize) -> f64 {
        (v as f64 - k.cy) / k.fy
    }

    /// The ray through column `u` of the row at `y`, and its squared length.
    #[inline(always)]
    fn at(&self, u: usize, y: f64) -> (V3, f64) {
        let x = self.xs[u];
        ([x, y, 1.0], x * x + y * y + 1.0)
    }
}

fn trace_row(
    pre: &Prepass,
    rays: &Rays,
    k: &Intrinsics,
    cos_limit: f64,
    v: usize,
    out: &mut [Trace],
) {
    let row: Vec<&Candidate> = pre
        .bounded
        .iter()
        .filter(|c| (c.v.0..=c.v.1).contains(&(v as i32)))
        .collect();
    let y = Rays::row_y(k, v);
    let cos2 = cos_limit * cos_limit;
    for (u, px) in out.iter_mut().enumerate() {
        let (rd, rdrd) = rays.at(u, y);
        let mut best = scene::Hit {
            t: f64::INFINITY,
            ndot: 0.0,
        };
        for plane in &pre.planes {
            if let Some(hit) = plane.intersect(&rd, rdrd)
                && hit.t < best.t
            {
                best = hit;
            }
        }
        let ui = u as i32;
        for c in &row {
            if ui >= c.u.0
                && ui <= c.u.1
                && let Some(hit) = c.shape.intersect(&rd, rdrd)
                && hit.t < best.t
            {
                best = hit;
            }
        }
        // cos θ = ndot / |rd|, compared squared.
        *px = Trace {
            z: best.t as f32,
            returns: best.t.is_finite() && best.ndot * best.ndot >= cos2 * rdrd,
        };
    }
}

/// Uniform draws in (0, 1) and standard normals from one row's random stream.
struct Draws {
    rng: ChaCha8Rng,
}

impl Draws {
    #[inline(always)]
    fn uniform(&mut self) -> f64 {
        ((self.rng.next_u64() >> 11) as f64 + 0.5) * (1.0 / (1u64 << 53) as f64)
    }

    #[inline(always)]
    fn normal(&mut self) -> f64 {
        inverse_normal_cdf(self.uniform())
    }
}

/// Φ⁻¹(p) for p in (0, 1) by Acklam's rational approximation (relative error
/// below 1.2e-9): one draw per normal and, for 95 % of draws, no logarithm.
fn inverse_normal_cdf(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969683028665376e1,
        2.209460984245205e2,
        -2.759285104469687e2,
        1.38357751867269e2,
        -3.066479806614716e1,
        2.506628277459239,
    ];
    const B: [f64; 5] = [
        -5.447609879822406e1,
        1.615858368580409e2,
        -1.556989798598866e2,
        6.680131188771972e1,
        -1.328068155288572e1,
    ];
    const C: [f64; 6] = [
        -7.784894002430293e-3,
        -3.223964580411365e-1,
        -2.400758277161838,
        -2.549732539343734,
        4.374664141464968,
        2.938163982698783,
    ];
    const D: [f64; 4] = [
        7.784695709041462e-3,
        3.224671290700398e-1,
        2.445134137142996,
        3.754408661907416,
    ];
    const LOW: f64 = 0.02425;
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < LOW {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - LOW {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

/// What the sensor reports for the rows `rows` given the whole ideal image.
struct Sensor<'a> {
    config: &'a CameraConfig,
    rays: &'a Rays,
    smoke: &'a Smoke,
    traces: &'a [Trace],
    base: BaseRays,
    seed: u64,
}

impl Sensor<'_> {
    /// The far side of a depth edge: a neighbour is nearer by more than the jump.
    fn behind_edge(&self, u: usize, v: usize, z: f32) -> bool {
        let k = &self.config.intrinsics;
        let (w, h) = (k.width as usize, k.height as usize);
        let limit = z - z * self.config.edge_jump_fraction as f32;
        let nearer = |uu: usize, vv: usize| self.traces[vv * w + uu].z < limit;
        (u > 0 && nearer(u - 1, v))
            || (u + 1 < w && nearer(u + 1, v))
            || (v > 0 && nearer(u, v - 1))
            || (v + 1 < h && nearer(u, v + 1))
    }

    fn row(&self, v: usize, out: &mut [f32]) {
        let cfg = self.config;
        let k = &cfg.intrinsics;
        let w = k.width as usize;
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        rng.set_stream(v as u64);
        let mut draws = Draws { rng };
        let sigma = self.smoke.density_per_m;
        let y = Rays::row_y(k, v);
        for (u, px) in out.iter_mut().enumerate() {
            let trace = self.traces[v * w + u];
            let (rd, rdrd) = self.rays.at(u, y);
            let surface =
                (trace.returns && !self.behind_edge(u, v, trace.z)).then_some(f64::from(trace.z));
            let mut z = surface;
            if sigma > 0.0 {
                let end = if trace.z.is_finite() {
                    f64::from(trace.z)
                } else {
                    cfg.max_depth_m
                };
                // In depth units along rd; metres of path are depth × |rd|.
                if let Some((z0, z1)) = self.smoke.segment(&self.base, &rd, end) {
                    let extinction = 2.0 * sigma * rdrd.sqrt();
                    let transmission = (-extinction * (z1 - z0)).exp();
                    if draws.uniform() < transmission {
                        let pull = 1.0 - cfg.smoke.range_bias * (1.0 - transmission);
                        z = surface.map(|z| z * pull);
                    } else if draws.uniform() < cfg.smoke.early_return_fraction {
                        z = Some(match cfg.smoke.scatter {
                            Scatter::Uniform => z0 + draws.uniform() * (z1 - z0),
                            Scatter::Exponential => {
                                let lost = 1.0 - transmission;
                                z0 - (1.0 - draws.uniform() * lost).ln() / extinction
                            }
                        });
                    } else {
                        z = None;
                    }
                }
            }
            if cfg.noise.enabled {
                z = z.map(|z| z + cfg.noise.sigma(z) * draws.normal());
            }
            *px = match z {
                Some(z) if (cfg.min_depth_m..=cfg.max_depth_m).contains(&z) => z as f32,
                _ => f32::NAN,
            };
        }
    }
}

/// Runs `work(row, row_slice)` over the rows of a `width`-wide image on `threads`
/// threads, each taking a contiguous band.
fn for_each_row<T: Send>(
    data: &mut [T],
    width: usize,
    threads: usize,
    work: impl Fn(usize, &mut [T]) + Sync,
) {
    let rows = data.len() / width.max(1);
    let band = rows.div_ceil(threads.max(1)).max(1);
    std::thread::scope(|s| {
        for (i, chunk) in data.chunks_mut(band * width).enumerate() {
            let work = &work;
            let mut job = move || {
                for (j, row) in chunk.chunks_mut(width).enumerate() {
                    work(i * band + j, row);
                }
            };
            if i + 1 == rows.div_ceil(band) {
                job();
            } else {
                s.spawn(job);
            }
        }
    });
}

/// The ideal first surface of every pixel.
fn trace(
    config: &CameraConfig,
    base_from_camera: &Isometry3<f64>,
    scene: &Scene,
    rays: &Rays,
) -> Vec<Trace> {
    let k = config.intrinsics;
    let pre = Prepass::new(scene, &base_from_camera.inverse(), &k);
    let cos_limit = config.grazing_limit_deg.to_radians().cos();
    let mut traces = vec![
        Trace {
            z: f32::INFINITY,
            returns: false
        };
        k.pixel_count()
    ];
    for_each_row(
        &mut traces,
        k.width as usize,
        config.threads as usize,
        |v, row| trace_row(&pre, rays, &k, cos_limit, v, row),
    );
    traces
}

/// Renders one depth frame of `scene` seen from `config`'s mount.
pub fn render(
    config: &CameraConfig,
    scene: &Scene,
    smoke: &Smoke,
    stamp_ns: u64,
    seed: u64,
) -> DepthFrame {
    render_from(
        config,
        &config.base_from_camera(),
        scene,
        smoke,
        stamp_ns,
        seed,
    )
}

/// Renders one depth frame from an explicit optical-frame pose (a camera that
/// moves, or a test that wants a simple view).
pub fn render_from(
    config: &CameraConfig,
    base_from_camera: &Isometry3<f64>,
    scene: &Scene,
    smoke: &Smoke,
    stamp_ns: u64,
    seed: u64,
) -> DepthFrame {
    let k = config.intrinsics;
    let width = k.width as usize;
    let threads = config.threads as usize;
    let rays = Rays::new(&k);
    let traces = trace(config, base_from_camera, scene, &rays);
    let sensor = Sensor {
        config,
        rays: &rays,
        smoke,
        traces: &traces,
        base: BaseRays::new(base_from_camera),
        seed,
    };
    let mut depth_m = vec![f32::NAN; k.pixel_count()];
    for_each_row(&mut depth_m, width, threads, |v, row| sensor.row(v, row));

    DepthFrame {
        stamp_ns,
        intrinsics: k,
        base_from_camera: Pose::from_isometry(base_from_camera),
        depth_m,
    }
}

/// Image coordinates of the base-frame point `p`; `None` behind the camera.
pub fn pixel_of(
    config: &CameraConfig,
    base_from_camera: &Isometry3<f64>,
    p: &Point3<f64>,
) -> Option<[f64; 2]> {
    let q = base_from_camera.inverse() * p;
    config.intrinsics.project([q.x, q.y, q.z])
}

#[cfg(test)]
mod tests;
