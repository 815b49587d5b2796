//! Ground-truth targets: the grasp frame and interaction field of the paper's
//! Method B computed from a stick's true geometry, as perception would find them
//! from a perfect cloud.

use common::geometry::{
    GraspFrame, Hand, InteractionField, Plane, Target, TargetSet, grasp_edge_offset, wall_right,
};
use nalgebra::{Point3, Vector3};

/// How a stick's ends are shaped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StickShape {
    Cylinder,
    Capsule,
}

/// A stick-like debris object, base frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stick {
    /// Extreme points of the object on its axis (a capsule's tips, a cylinder's cap
    /// centres), m.
    pub bottom: Point3<f64>,
    pub top: Point3<f64>,
    /// m
    pub radius: f64,
    pub shape: StickShape,
}

impl Stick {
    /// A cylinder standing on the floor at (`foot_x`, `y`) and leaning on the wall
    /// plane x = `wall_x`, its top `top_z` above the floor.
    pub fn leaning(wall_x: f64, foot_x: f64, y: f64, top_z: f64, radius: f64) -> Self {
        Stick {
            bottom: Point3::new(foot_x, y, radius),
            top: Point3::new(wall_x - radius, y, top_z),
            radius,
            shape: StickShape::Cylinder,
        }
    }

    pub fn length(&self) -> f64 {
        (self.top - self.bottom).norm()
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TruthError {
    #[error("stick has zero length, a non-positive radius or a non-finite value")]
    DegenerateStick,
    #[error("wall normal is zero or not finite")]
    DegenerateWall,
    #[error("stick does not reach the grasp height {0} m")]
    OutOfReach(f64),
    #[error("stick axis is parallel to the wall normal or horizontal; no grasp frame")]
    NoGraspFrame,
}

/// Method B's target for one stick. The wall normal is oriented toward the robot
/// base (the origin) whichever way `wall` gives it.
pub fn stick_target(
    stick: &Stick,
    wall: &Plane,
    hand: &Hand,
    grasp_height: f64,
) -> Result<Target, TruthError> {
    let length = stick.length();
    let finite = stick
        .bottom
        .iter()
        .chain(stick.top.iter())
        .all(|v| v.is_finite());
    if !(finite && length > 0.0 && stick.radius > 0.0 && stick.radius.is_finite()) {
        return Err(TruthError::DegenerateStick);
    }
    let mut n_w = wall
        .normal
        .try_normalize(1e-12)
        .filter(|n| n.iter().all(|v| v.is_finite()) && wall.offset.is_finite())
        .ok_or(TruthError::DegenerateWall)?;
    if wall.offset < 0.0 {
        // The origin is on the negative side: flip so the normal faces the robot.
        n_w = -n_w;
    }

    let mut x_g = (stick.top - stick.bottom) / length;
    if x_g.z < 0.0 {
        x_g = -x_g;
    }
    let y_g = n_w
        .cross(&x_g)
        .try_normalize(1e-9)
        .ok_or(TruthError::NoGraspFrame)?;
    let z_g = x_g.cross(&y_g);

    if x_g.z < 1e-9 {
        return Err(TruthError::NoGraspFrame);
    }
    let (low, high) = if stick.bottom.z <= stick.top.z {
        (stick.bottom, stick.top)
    } else {
        (stick.top, stick.bottom)
    };
    if !(low.z..=high.z).contains(&grasp_height) {
        return Err(TruthError::OutOfReach(grasp_height));
    }
    let centre = low + x_g * ((grasp_height - low.z) / x_g.z);

    let offset = grasp_edge_offset(&x_g, &wall_right(&n_w), stick.radius, hand.side());
    let position = centre + offset;

    Ok(Target {
        grasp: GraspFrame {
            position: position.coords.into(),
            x_axis: x_g.into(),
            y_axis: y_g.into(),
            z_axis: z_g.into(),
        },
        field: InteractionField {
            p0: low.coords.into(),
            p1: high.coords.into(),
            radius: hand.finger_length,
        },
        length,
        confidence: 1.0,
        uncertainty_m: 0.0,
        points: 0,
    })
}

/// Targets for every stick, ordered as they should be removed: right to left for a
/// right hand, left to right for a left hand.
pub fn target_set(
    sticks: &[Stick],
    wall: &Plane,
    hand: &Hand,
    grasp_height: f64,
    frame_stamp_ns: u64,
) -> Result<TargetSet, TruthError> {
    let mut targets = sticks
        .iter()
        .map(|s| stick_target(s, wall, hand, grasp_height))
        .collect::<Result<Vec<_>, _>>()?;
    let n_w = wall.normal * wall.offset.signum();
    let side = wall_right(&n_w) * hand.side();
    let along = |t: &Target| -Vector3::from(t.grasp.position).dot(&side);
    targets.sort_by(|a, b| along(a).total_cmp(&along(b)));
    Ok(TargetSet {
        frame_stamp_ns,
        source: "ground-truth".to_owned(),
        targets,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    use common::robot::Handedness;

    const RIGHT: Hand = Hand {
        palm_width: 0.08,
        finger_length: 0.10,
        handedness: Handedness::Right,
    };

    fn close(a: [f64; 3], b: [f64; 3]) -> bool {
        a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-12)
    }

    fn stick(bottom: [f64; 3], top: [f64; 3], radius: f64) -> Stick {
        Stick {
            bottom: Point3::from(bottom),
            top: Point3::from(top),
            radius,
            shape: StickShape::Cylinder,
        }
    }

    #[test]
    fn stick_leaning_straight_at_the_wall() {
        // Axis (0.2, 0, 1.0)/√1.04 from (0.55, 0, 0); at z = 0.55 it is at x = 0.66.
        let s = stick([0.55, 0.0, 0.0], [0.75, 0.0, 1.0], 0.02);
        let t = stick_target(&s, &Plane::wall(0.8), &RIGHT, 0.55).unwrap();
        t.check().unwrap();
        let k = 1.04f64.sqrt();
        assert!(close(t.grasp.x_axis, [0.2 / k, 0.0, 1.0 / k]));
        // n_w = −x: y = n_w × x = (0, 1/k, 0) normalised; z = x × y.
        assert!(close(t.grasp.y_axis, [0.0, 1.0, 0.0]));
        assert!(close(t.grasp.z_axis, [-1.0 / k, 0.0, 0.2 / k]));
        // Right of the robot is −y; the section's half-width across y is the radius.
        assert!(close(t.grasp.position, [0.66, -0.02, 0.55]));
        assert_eq!(t.field.p0, [0.55, 0.0, 0.0]);
        assert_eq!(t.field.p1, [0.75, 0.0, 1.0]);
        assert_eq!(t.field.radius, 0.10);
        assert!((t.length - k).abs() < 1e-12);
        assert_eq!((t.confidence, t.uncertainty_m, t.points), (1.0, 0.0, 0));
    }

    #[test]
    fn sideways_tilt_widens_the_section() {
        // Axis (0, 0.6, 0.8): the horizontal section is r / 0.8 wide along y.
        let s = stick([0.7, 0.0, 0.0], [0.7, 0.6, 0.8], 0.02);
        let right = stick_target(&s, &Plane::wall(0.8), &RIGHT, 0.4).unwrap();
        assert!(close(right.grasp.position, [0.7, 0.3 - 0.025, 0.4]));
        let left_hand = Hand {
            handedness: Handedness::Left,
            ..RIGHT
        };
        let left = stick_target(&s, &Plane::wall(0.8), &left_hand, 0.4).unwrap();
        assert!(close(left.grasp.position, [0.7, 0.3 + 0.025, 0.4]));
        // y = (−x) × (0, 0.6, 0.8) = (0, 0.8, −0.6); z = x × y = (−1, 0, 0).
        assert!(close(right.grasp.y_axis, [0.0, 0.8, -0.6]));
        assert!(close(right.grasp.z_axis, [-1.0, 0.0, 0.0]));
    }

    #[test]
    fn axis_points_up_and_wall_normal_faces_the_robot_whatever_the_input_order() {
        let s = stick([0.75, 0.0, 1.0], [0.55, 0.0, 0.0], 0.02);
        let flipped = Plane {
            normal: Vector3::new(2.0, 0.0, 0.0),
            offset: -1.6,
        };
        let a = stick_target(&s, &flipped, &RIGHT, 0.55).unwrap();
        let b = stick_target(&s, &Plane::wall(0.8), &RIGHT, 0.55).unwrap();
        assert_eq!(a, b);
        assert!(a.grasp.x_axis[2] > 0.0);
        assert_eq!(a.field.p0, [0.55, 0.0, 0.0]);
    }

    #[test]
    fn impossible_sticks_are_errors() {
        let wall = Plane::wall(0.8);
        let short = stick([0.6, 0.0, 0.0], [0.7, 0.0, 0.4], 0.02);
        assert_eq!(
            stick_target(&short, &wall, &RIGHT, 0.55),
            Err(TruthError::OutOfReach(0.55))
        );
        let lying = stick([0.5, -0.3, 0.02], [0.5, 0.3, 0.02], 0.02);
        assert_eq!(
            stick_target(&lying, &wall, &RIGHT, 0.02),
            Err(TruthError::NoGraspFrame)
        );
        let point = stick([0.6, 0.0, 0.5], [0.6, 0.0, 0.5], 0.02);
        assert_eq!(
            stick_target(&point, &wall, &RIGHT, 0.5),
            Err(TruthError::DegenerateStick)
        );
        let no_wall = Plane {
            normal: Vector3::zeros(),
            offset: 0.8,
        };
        let s = Stick::leaning(0.8, 0.55, 0.0, 1.0, 0.02);
        assert_eq!(
            stick_target(&s, &no_wall, &RIGHT, 0.55),
            Err(TruthError::DegenerateWall)
        );
    }

    #[test]
    fn target_set_orders_right_to_left_for_a_right_hand() {
        let sticks = [
            Stick::leaning(0.8, 0.55, 0.2, 1.0, 0.02),
            Stick::leaning(0.8, 0.55, -0.2, 1.0, 0.02),
            Stick::leaning(0.8, 0.55, 0.0, 1.0, 0.02),
        ];
        let set = target_set(&sticks, &Plane::wall(0.8), &RIGHT, 0.55, 42).unwrap();
        let ys: Vec<f64> = set.targets.iter().map(|t| t.grasp.position[1]).collect();
        assert!(ys[0] < ys[1] && ys[1] < ys[2], "{ys:?}");
        assert_eq!(
            (set.frame_stamp_ns, set.source.as_str()),
            (42, "ground-truth")
        );
        let left = Hand {
            handedness: Handedness::Left,
            ..RIGHT
        };
        let set = target_set(&sticks, &Plane::wall(0.8), &left, 0.55, 0).unwrap();
        let ys: Vec<f64> = set.targets.iter().map(|t| t.grasp.position[1]).collect();
        assert!(ys[0] > ys[1] && ys[1] > ys[2], "{ys:?}");
    }
}
