//! What the camera can see: planes, finite cylinders, capsules and boxes in the
//! base frame, and their ray intersections.

use nalgebra::{Isometry3, Matrix3, Point3, Vector3};

use common::geometry::Plane;

use crate::scene::truth::{Stick, StickShape};

/// One visible primitive, base frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// Infinite and seen from both sides.
    Plane(Plane),
    /// Flat caps at `p0` and `p1`.
    Cylinder {
        p0: Point3<f64>,
        p1: Point3<f64>,
        radius: f64,
    },
    /// Hemispherical caps centred on `p0` and `p1`.
    Capsule {
        p0: Point3<f64>,
        p1: Point3<f64>,
        radius: f64,
    },
    Cuboid {
        base_from_box: Isometry3<f64>,
        half_extents: Vector3<f64>,
    },
}

/// Everything in view, rebuilt by the world each frame.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Scene {
    pub shapes: Vec<Shape>,
}

impl Scene {
    pub fn push(&mut self, shape: Shape) -> &mut Self {
        self.shapes.push(shape);
        self
    }

    pub fn push_stick(&mut self, stick: &Stick) -> &mut Self {
        let shape = match stick.shape {
            StickShape::Cylinder => Shape::Cylinder {
                p0: stick.bottom,
                p1: stick.top,
                radius: stick.radius,
            },
            StickShape::Capsule => {
                // The stick's ends are the capsule's tips; the segment is shorter.
                let inset = (stick.top - stick.bottom)
                    .try_normalize(1e-12)
                    .unwrap_or_else(Vector3::zeros)
                    * stick.radius;
                Shape::Capsule {
                    p0: stick.bottom + inset,
                    p1: stick.top - inset,
                    radius: stick.radius,
                }
            }
        };
        self.push(shape)
    }

    /// Floor, the wall x = `wall_x` and the sticks: the paper's scene without the arm.
    pub fn debris_on_wall(wall_x: f64, sticks: &[Stick]) -> Scene {
        let mut scene = Scene::default();
        scene
            .push(Shape::Plane(Plane::floor()))
            .push(Shape::Plane(Plane::wall(wall_x)));
        for stick in sticks {
            scene.push_stick(stick);
        }
        scene
    }
}

/// Small vector helpers on plain arrays: the per-pixel path stays fast even in an
/// unoptimised test build, where nalgebra's generic layers do not collapse.
pub(super) type V3 = [f64; 3];

#[inline(always)]
pub(super) fn dot(a: &V3, b: &V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[inline(always)]
fn axpy(a: &V3, s: f64, b: &V3) -> V3 {
    [a[0] + s * b[0], a[1] + s * b[1], a[2] + s * b[2]]
}

#[inline(always)]
fn mat_vec(m: &[V3; 3], v: &V3) -> V3 {
    [dot(&m[0], v), dot(&m[1], v), dot(&m[2], v)]
}

fn v3(v: &Vector3<f64>) -> V3 {
    [v.x, v.y, v.z]
}

/// A hit along the ray `rd` = (x, y, 1): `t` is the hit's camera z, `ndot` the
/// unit surface normal's dot product with `rd` (sign depends on the side).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Hit {
    pub t: f64,
    pub ndot: f64,
}

/// A shape in the camera frame with everything that does not depend on the ray
/// precomputed; every ray starts at the camera origin.
#[derive(Debug, Clone, Copy)]
pub(super) enum Prepared {
    Plane {
        n: V3,
        d: f64,
    },
    Cylinder {
        /// Origin relative to p0, i.e. −p0.
        oa: V3,
        ba: V3,
        baba: f64,
        baoa: f64,
        k0: f64,
        radius: f64,
    },
    Capsule {
        oa: V3,
        ob: V3,
        ba: V3,
        baba: f64,
        baoa: f64,
        c: f64,
        cap_a: f64,
        cap_b: f64,
        radius: f64,
    },
    Cuboid {
        /// Rows of the box_from_camera rotation.
        rows: [V3; 3],
        origin: V3,
        half: V3,
    },
}

impl Prepared {
    /// `camera_from_base` maps base-frame geometry into the camera frame.
    pub fn new(shape: &Shape, camera_from_base: &Isometry3<f64>) -> Self {
        match *shape {
            Shape::Plane(Plane { normal, offset }) => {
                // n·p + d = 0 with p = base_from_camera q gives (Rᵀn)·q + n·t + d = 0.
                let base_from_camera = camera_from_base.inverse();
                let n_cam = base_from_camera.rotation.inverse() * normal;
                let d = normal.dot(&base_from_camera.translation.vector) + offset;
                let scale = n_cam.norm();
                Prepared::Plane {
                    n: v3(&(n_cam / scale)),
                    d: d / scale,
                }
            }
            Shape::Cylinder { p0, p1, radius } => {
                let a = (camera_from_base * p0).coords;
                let b = (camera_from_base * p1).coords;
                let (oa, ba) = (-a, b - a);
                let (baba, baoa) = (ba.dot(&ba), ba.dot(&oa));
                Prepared::Cylinder {
                    oa: v3(&oa),
                    ba: v3(&ba),
                    baba,
                    baoa,
                    k0: baba * oa.dot(&oa) - baoa * baoa - radius * radius * baba,
                    radius,
                }
            }
            Shape::Capsule { p0, p1, radius } => {
                let a = (camera_from_base * p0).coords;
                let b = (camera_from_base * p1).coords;
                let (oa, ob, ba) = (-a, -b, b - a);
                let (baba, baoa) = (ba.dot(&ba), ba.dot(&oa));
                let r2 = radius * radius;
                Prepared::Capsule {
                    oa: v3(&oa),
                    ob: v3(&ob),
                    ba: v3(&ba),
                    baba,
                    baoa,
                    c: baba * oa.dot(&oa) - baoa * baoa - r2 * baba,
                    cap_a: oa.dot(&oa) - r2,
                    cap_b: ob.dot(&ob) - r2,
                    radius,
                }
            }
            Shape::Cuboid {
                base_from_box,
                half_extents,
            } => {
                let box_from_camera = (camera_from_base * base_from_box).inverse();
                let m: Matrix3<f64> = *box_from_camera.rotation.to_rotation_matrix().matrix();
                let row = |i: usize| [m[(i, 0)], m[(i, 1)], m[(i, 2)]];
                Prepared::Cuboid {
                    rows: [row(0), row(1), row(2)],
                    origin: v3(&box_from_camera.translation.vector),
                    half: v3(&half_extents),
                }
            }
        }
    }

    /// Spheres whose convex hull holds the shape (end spheres of a capsule or
    /// cylinder, corners of a box); `None` for unbounded shapes. Perspective keeps
    /// convex hulls in front of the camera, so the projection's bounds are theirs.
    pub fn hull_spheres(&self) -> Option<Vec<(V3, f64)>> {
        match self {
            Prepared::Plane { .. } => None,
            Prepared::Cylinder { oa, ba, radius, .. }
            | Prepared::Capsule { oa, ba, radius, .. } => {
                let a = [-oa[0], -oa[1], -oa[2]];
                Some(vec![(a, *radius), (axpy(&a, 1.0, ba), *radius)])
            }
            Prepared::Cuboid { rows, origin, half } => {
                // Box point q maps to the camera frame as Rᵀ (q − origin).
                let corner = |k: usize| {
                    let q = [0, 1, 2].map(|i| {
                        let sign = if k >> i & 1 == 1 { 1.0 } else { -1.0 };
                        sign * half[i] - origin[i]
                    });
                    [0, 1, 2].map(|j| rows[0][j] * q[0] + rows[1][j] * q[1] + rows[2][j] * q[2])
                };
                Some((0..8).map(|k| (corner(k), 0.0)).collect())
            }
        }
    }

    /// The camera origin lies inside the shape, so no ray leaves through its surface
    /// toward the camera and the shape cannot be seen.
    pub fn contains_camera(&self) -> bool {
        match *self {
            Prepared::Plane { .. } => false,
            Prepared::Cylinder { baba, baoa, k0, .. } => k0 < 0.0 && baoa > 0.0 && baoa < baba,
            Prepared::Capsule {
                oa,
                ba,
                baba,
                baoa,
                radius,
                ..
            } => {
                let s = (baoa / baba).clamp(0.0, 1.0);
                let closest = axpy(&oa, -s, &ba);
                dot(&closest, &closest) < radius * radius
            }
            Prepared::Cuboid { origin, half, .. } => (0..3).all(|i| origin[i].abs() < half[i]),
        }
    }

    /// First intersection in front of the camera along `rd` (any length; `rdrd`
    /// is rd·rd), t in units of rd.
    #[inline(always)]
    pub fn intersect(&self, rd: &V3, rdrd: f64) -> Option<Hit> {
        match self {
            Prepared::Plane { n, d } => {
                let ndot = dot(n, rd);
                let t = -d / ndot;
                (t > 0.0 && t.is_finite()).then_some(Hit { t, ndot })
            }
            &Prepared::Cylinder {
                oa,
                ba,
                baba,
                baoa,
                k0,
                radius,
            } => {
                let bard = dot(&ba, rd);
                let cap_ndot = bard / baba.sqrt();
                let k2 = baba * rdrd - bard * bard;
                if k2 <= PARALLEL * baba * rdrd {
                    // Along the axis: only the nearer cap, if the ray is inside the rim.
                    let cap = if bard > 0.0 { 0.0 } else { baba };
                    let t = (cap - baoa) / bard;
                    return (k0 < 0.0 && t > 0.0).then_some(Hit { t, ndot: cap_ndot });
                }
                let k1 = baba * dot(&oa, rd) - baoa * bard;
                let h = k1 * k1 - k2 * k0;
                if h < 0.0 {
                    return None;
                }
                let h = h.sqrt();
                let t = (-k1 - h) / k2;
                let y = baoa + t * bard;
                if y > 0.0 && y < baba {
                    return (t > 0.0).then(|| Hit {
                        t,
                        ndot: side_ndot(&oa, &ba, baba, radius, rd, t, y),
                    });
                }
                let cap = if y < 0.0 { 0.0 } else { baba };
                let t = (cap - baoa) / bard;
                ((k1 + k2 * t).abs() < h && t > 0.0).then_some(Hit { t, ndot: cap_ndot })
            }
            &Prepared::Capsule {
                oa,
                ob,
                ba,
                baba,
                baoa,
                c,
                cap_a,
                cap_b,
                radius,
            } => {
                let bard = dot(&ba, rd);
                let a = baba * rdrd - bard * bard;
                let (oc, cc) = if a <= PARALLEL * baba * rdrd {
                    // Along the axis: the body is edge-on, the nearer tip decides.
                    if bard > 0.0 { (oa, cap_a) } else { (ob, cap_b) }
                } else {
                    let b = baba * dot(rd, &oa) - baoa * bard;
                    let h = b * b - a * c;
                    if h < 0.0 {
                        return None;
                    }
                    let t = (-b - h.sqrt()) / a;
                    let y = baoa + t * bard;
                    if y > 0.0 && y < baba {
                        return (t > 0.0).then(|| Hit {
                            t,
                            ndot: side_ndot(&oa, &ba, baba, radius, rd, t, y),
                        });
                    }
                    if y <= 0.0 { (oa, cap_a) } else { (ob, cap_b) }
                };
                // The tip sphere: rdrd t² + 2 b t + cc = 0.
                let b = dot(rd, &oc);
                let h = b * b - rdrd * cc;
                if h > 0.0 {
                    let t = (-b - h.sqrt()) / rdrd;
                    // Normal (oc + t rd) / r.
                    return (t > 0.0).then_some(Hit {
                        t,
                        ndot: (b + t * rdrd) / radius,
                    });
                }
                None
            }
            Prepared::Cuboid { rows, origin, half } => {
                let d = mat_vec(rows, rd);
                let mut near = f64::NEG_INFINITY;
                let mut far = f64::INFINITY;
                let mut axis = 0;
                for i in 0..3 {
                    let inv = 1.0 / d[i];
                    let t1 = (-half[i] - origin[i]) * inv;
                    let t2 = (half[i] - origin[i]) * inv;
                    let (lo, hi) = if t1 < t2 { (t1, t2) } else { (t2, t1) };
                    if lo > near {
                        near = lo;
                        axis = i;
                    }
                    far = far.min(hi);
                }
                (near <= far && near > 0.0 && near.is_finite()).then_some(Hit {
                    t: near,
                    ndot: d[axis],
                })
            }
        }
    }
}

/// sin² of the angle between ray and axis below which the ray counts as parallel.
const PARALLEL: f64 = 1e-12;

/// The side normal's dot product with the ray at the hit t, axial coordinate y
/// (scaled by |ba|²).
#[inline(always)]
fn side_ndot(oa: &V3, ba: &V3, baba: f64, radius: f64, rd: &V3, t: f64, y: f64) -> f64 {
    let p = axpy(oa, t, rd);
    let normal = axpy(&p, -y / baba, ba);
    dot(&normal, rd) / radius
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn hit(shape: Shape, rd: Vector3<f64>) -> Option<Hit> {
        Prepared::new(&shape, &Isometry3::identity()).intersect(&v3(&rd.normalize()), 1.0)
    }

    #[test]
    fn planes_are_hit_from_either_side_but_not_behind() {
        let wall = Shape::Plane(Plane {
            normal: Vector3::new(0.0, 0.0, -2.0),
            offset: 3.0,
        });
        let h = hit(wall, Vector3::z()).unwrap();
        assert!((h.t - 1.5).abs() < 1e-12);
        let h = hit(wall, Vector3::new(1.0, 0.0, 1.0)).unwrap();
        assert!((h.t - 1.5 * 2f64.sqrt()).abs() < 1e-12);
        assert_eq!(hit(wall, -Vector3::z()), None);
    }

    #[test]
    fn cylinder_body_and_cap() {
        // Axis along y at z = 2, radius 0.1, from y = -0.5 to 0.5.
        let cyl = Shape::Cylinder {
            p0: Point3::new(0.0, -0.5, 2.0),
            p1: Point3::new(0.0, 0.5, 2.0),
            radius: 0.1,
        };
        let h = hit(cyl, Vector3::z()).unwrap();
        assert!((h.t - 1.9).abs() < 1e-12);
        assert!((h.ndot.abs() - 1.0).abs() < 1e-12);
        // A ray that passes beyond the end misses; the cap faces +y.
        assert_eq!(hit(cyl, Vector3::new(0.0, 0.6, 2.0)), None);
        let end_on = Shape::Cylinder {
            p0: Point3::new(0.0, 0.0, 3.0),
            p1: Point3::new(0.0, 0.0, 2.0),
            radius: 0.1,
        };
        let h = hit(end_on, Vector3::new(0.01, 0.0, 1.0)).unwrap();
        assert!((h.t - 1.0001f64.sqrt() * 2.0).abs() < 1e-12);
        assert!((h.ndot.abs() - 1.0 / 1.0001f64.sqrt()).abs() < 1e-12);
    }

    #[test]
    fn capsule_body_and_tip() {
        let cap = Shape::Capsule {
            p0: Point3::new(0.0, 0.0, 2.0),
            p1: Point3::new(0.0, 0.0, 3.0),
            radius: 0.2,
        };
        let h = hit(cap, Vector3::z()).unwrap();
        assert!((h.t - 1.8).abs() < 1e-12);
        let side = Shape::Capsule {
            p0: Point3::new(-1.0, 0.0, 2.0),
            p1: Point3::new(1.0, 0.0, 2.0),
            radius: 0.2,
        };
        let h = hit(side, Vector3::z()).unwrap();
        assert!((h.t - 1.8).abs() < 1e-12);
        assert!((h.ndot.abs() - 1.0).abs() < 1e-12);
        assert_eq!(hit(side, Vector3::new(0.0, 0.2, 1.0)), None);
    }

    #[test]
    fn rotated_box_front_face() {
        let cuboid = Shape::Cuboid {
            base_from_box: Isometry3::from_parts(
                Translation3::new(0.0, 0.0, 2.0),
                UnitQuaternion::from_euler_angles(0.0, 0.0, 0.7),
            ),
            half_extents: Vector3::new(0.1, 0.2, 0.3),
        };
        let h = hit(cuboid, Vector3::z()).unwrap();
        assert!((h.t - 1.7).abs() < 1e-12);
        assert!((h.ndot.abs() - 1.0).abs() < 1e-12);
        assert_eq!(hit(cuboid, Vector3::new(0.0, 0.5, 2.0)), None);
    }

    #[test]
    fn ray_length_only_scales_t() {
        let shapes = [
            Shape::Plane(Plane::wall(2.0)),
            Shape::Cylinder {
                p0: Point3::new(0.3, 0.2, 1.0),
                p1: Point3::new(0.6, 0.1, 1.5),
                radius: 0.1,
            },
            Shape::Capsule {
                p0: Point3::new(0.3, 0.2, 1.0),
                p1: Point3::new(0.6, 0.1, 1.5),
                radius: 0.1,
            },
            Shape::Cuboid {
                base_from_box: Isometry3::translation(0.45, 0.15, 1.25),
                half_extents: Vector3::new(0.1, 0.2, 0.3),
            },
        ];
        let rd = [0.36, 0.12, 1.0];
        let norm = dot(&rd, &rd).sqrt();
        let unit = rd.map(|c| c / norm);
        for shape in shapes {
            let prepared = Prepared::new(&shape, &Isometry3::identity());
            let long = prepared.intersect(&rd, norm * norm).unwrap();
            let short = prepared.intersect(&unit, 1.0).unwrap();
            assert!((long.t * norm - short.t).abs() < 1e-12, "{shape:?}");
            assert!((long.ndot / norm - short.ndot).abs() < 1e-12, "{shape:?}");
        }
    }

    #[test]
    fn a_camera_inside_a_shape_does_not_see_it() {
        let around = Shape::Capsule {
            p0: Point3::new(0.0, 0.0, -0.1),
            p1: Point3::new(0.0, 0.0, 0.1),
            radius: 0.3,
        };
        assert_eq!(hit(around, Vector3::z()), None);
    }
}
