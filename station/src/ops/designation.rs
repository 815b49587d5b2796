//! The target an operator's pointing gives: one the touch search can verify,
//! from perception where it sees a stick there, otherwise a hypothesis built
//! from the point alone.

use common::geometry::{GraspFrame, InteractionField, Target, TargetSet};
use nalgebra::Vector3;

use super::View;
use crate::model::pointing::Designation;
use crate::perception::WallPlane;

/// Confidence of a target that only the operator's pointing supports.
const POINTED_CONFIDENCE: f64 = 0.1;

/// Reach of the interaction field along the assumed axis above the point, m.
const FIELD_ABOVE_M: f64 = 0.3;

impl Designation {
    /// The target set for this designation from a view of the scene stamped
    /// `stamp_ns` (its perception, when it had one), and a line saying which
    /// it is.
    pub fn target_set(&self, stamp_ns: u64, view: Option<&View>) -> (TargetSet, String) {
        let seen = view.and_then(|v| {
            v.perception
                .targets
                .iter()
                .map(|t| (t, (Vector3::from(t.grasp.position) - self.point()).norm()))
                .filter(|(_, d)| *d <= self.radius_m)
                .min_by(|a, b| a.1.total_cmp(&b.1))
        });
        let (target, line) = match seen {
            Some((t, d)) => (
                t.clone(),
                format!(
                    "designation: perception's stick {:.3} m from the point, confidence {:.2}",
                    d, t.confidence
                ),
            ),
            None => (
                self.hypothesis(view.map(|v| &v.perception.plane)),
                format!(
                    "designation: no stick seen within {:.3} m of the point; the touch search \
                     covers ±{:.3} m around it",
                    self.radius_m, self.radius_m
                ),
            ),
        };
        let set = TargetSet {
            frame_stamp_ns: stamp_ns,
            source: "operator".to_owned(),
            targets: vec![target],
        };
        (set, line)
    }

    /// A stick standing upright through the point, faced along the wall's
    /// normal when a wall was seen, else from the robot's base. Its grasp lies
    /// half the radius nearer the robot: the search, which starts short of the
    /// expected surface and passes it by 3σ, then covers the radius both ways.
    fn hypothesis(&self, wall: Option<&WallPlane>) -> Target {
        let p = self.point();
        let from_base = -Vector3::new(p.x, p.y, 0.0).normalize();
        let toward_robot = wall
            .map(|w| Vector3::from(w.normal))
            .filter(|n| n.iter().all(|v| v.is_finite()) && n.norm() > 0.5)
            .map(|n| {
                let n = n.normalize();
                if n.dot(&from_base) < 0.0 { -n } else { n }
            })
            .unwrap_or(from_base);
        let up = Vector3::z();
        let x = (up - toward_robot * up.dot(&toward_robot)).normalize();
        let y = toward_robot.cross(&x).normalize();
        let z = x.cross(&y);
        let grasp = p + z * (self.radius_m / 2.0);
        let foot = grasp - x * grasp.z.max(0.1);
        let top = grasp + x * FIELD_ABOVE_M;
        Target {
            grasp: GraspFrame {
                position: grasp.into(),
                x_axis: x.into(),
                y_axis: y.into(),
                z_axis: z.into(),
            },
            field: InteractionField {
                p0: foot.into(),
                p1: top.into(),
                radius: 0.1 + self.radius_m,
            },
            length: (top - foot).norm(),
            confidence: POINTED_CONFIDENCE,
            uncertainty_m: self.radius_m / 3.0,
            points: 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::pointing::DesignationError;
    use crate::perception::{Perception, Timing};

    fn view_with(targets: Vec<Target>) -> View {
        View {
            stamp_ns: 7,
            perception: Perception {
                plane: WallPlane {
                    normal: [-1.0, 0.0, 0.0],
                    offset: 0.8,
                },
                targets,
                details: Vec::new(),
                rejected: Vec::new(),
                timing_ms: Timing::default(),
            },
        }
    }

    #[test]
    fn a_point_with_nothing_seen_gives_a_verifiable_hypothesis_facing_the_wall() {
        let d = Designation::new([0.75, 0.05, 0.55], 0.06).unwrap();
        let (set, line) = d.target_set(7, Some(&view_with(Vec::new())));
        assert!(line.contains("no stick seen"), "{line}");
        let t = &set.targets[0];
        t.check().unwrap();
        assert_eq!(t.grasp.z_axis, [-1.0, 0.0, 0.0], "palm normal off the wall");
        assert_eq!(t.grasp.x_axis, [0.0, 0.0, 1.0]);
        let g = Vector3::from(t.grasp.position);
        assert!((g - Vector3::new(0.72, 0.05, 0.55)).norm() < 1e-12, "{g}");
        assert!((t.uncertainty_m - 0.02).abs() < 1e-12);
        assert_eq!((set.frame_stamp_ns, set.source.as_str()), (7, "operator"));
    }

    #[test]
    fn without_a_wall_the_hypothesis_faces_the_point_from_the_base() {
        let d = Designation::new([0.0, 0.7, 0.5], 0.03).unwrap();
        let (set, _) = d.target_set(0, None);
        set.targets[0].check().unwrap();
        let z = Vector3::from(set.targets[0].grasp.z_axis);
        assert!((z - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-12, "{z}");
    }

    #[test]
    fn a_stick_perception_sees_near_the_point_is_the_target() {
        let d = Designation::new([0.75, 0.0, 0.55], 0.05).unwrap();
        let near = |y: f64| {
            let (set, _) = Designation::new([0.75, y, 0.55], 0.05)
                .unwrap()
                .target_set(0, None);
            Target {
                confidence: 0.8,
                ..set.targets[0].clone()
            }
        };
        let view = view_with(vec![near(0.2), near(0.03)]);
        let (set, line) = d.target_set(7, Some(&view));
        assert!(
            line.starts_with("designation: perception's stick"),
            "{line}"
        );
        assert_eq!(set.targets, vec![near(0.03)]);
    }

    #[test]
    fn a_radius_the_search_cannot_cover_is_refused() {
        assert_eq!(
            Designation::new([0.7, 0.0, 0.5], 0.2),
            Err(DesignationError::Radius { radius: 0.2 })
        );
        assert!(matches!(
            Designation::new([f64::NAN, 0.0, 0.5], 0.05),
            Err(DesignationError::NonFinite(_))
        ));
    }
}
