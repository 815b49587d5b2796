//! URDF → fixed-size chain.
//!
//! Fixed joints are folded away: a link hanging on a fixed joint is welded to the
//! nearest link that a revolute joint moves (its inertia merged, its frame kept as an
//! offset), and a fixed joint in front of a revolute joint becomes part of that
//! joint's origin. What remains must be exactly seven revolute joints on the path
//! from the root link to the flange link.

use std::collections::{HashMap, VecDeque};
use std::path::PathBuf;

use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};
use urdf_rs::JointType;

use super::{DOF, Inertia, JointData, JointLimits, JointVector, RobotModel};
use crate::robot::RobotConfig;

/// Why a URDF (or the robot config pointing at it) cannot become a model.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("{}: cannot read the URDF: {source}", path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("the URDF cannot be parsed: {0}")]
    Parse(String),
    #[error("the URDF has no link named `{0}` (the flange link)")]
    MissingFlangeLink(String),
    #[error("joint `{joint}` refers to link `{link}`, which the URDF does not define")]
    UnknownLink { joint: String, link: String },
    #[error("link `{0}` is the child of more than one joint")]
    SeveralParents(String),
    #[error("the URDF must have exactly one root link, found {0:?}")]
    Roots(Vec<String>),
    #[error("link `{0}` is not connected to the root link")]
    Disconnected(String),
    #[error("joint `{joint}` is {kind}; only revolute and fixed joints are supported")]
    UnsupportedJoint { joint: String, kind: String },
    #[error("joint `{0}` moves but is not on the chain from the root to the flange")]
    OffChain(String),
    #[error("the chain from the root to `{flange}` has {found} revolute joints, expected {DOF}")]
    JointCount { flange: String, found: usize },
    #[error("{what} of `{name}` is not finite")]
    NonFinite { what: &'static str, name: String },
    #[error("link `{link}` has a negative mass ({mass} kg)")]
    NegativeMass { link: String, mass: f64 },
    #[error("joint `{0}` has a zero-length axis")]
    ZeroAxis(String),
    #[error("joint `{joint}`: lower limit {lower} is above upper limit {upper}")]
    InvertedLimits {
        joint: String,
        lower: f64,
        upper: f64,
    },
    #[error("the tool inertia is not finite or its mass is negative")]
    InvalidTool,
}

fn pose_isometry(pose: &urdf_rs::Pose) -> Isometry3<f64> {
    let [x, y, z] = pose.xyz.0;
    let [roll, pitch, yaw] = pose.rpy.0;
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_euler_angles(roll, pitch, yaw),
    )
}

fn finite(values: &[f64], what: &'static str, name: &str) -> Result<(), ModelError> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(ModelError::NonFinite {
            what,
            name: name.to_owned(),
        })
    }
}

fn link_inertia(link: &urdf_rs::Link) -> Result<Inertia, ModelError> {
    let inertial = &link.inertial;
    let i = &inertial.inertia;
    finite(&[inertial.mass.value], "mass", &link.name)?;
    finite(
        &[i.ixx, i.ixy, i.ixz, i.iyy, i.iyz, i.izz],
        "inertia",
        &link.name,
    )?;
    finite(&inertial.origin.xyz.0, "inertial origin", &link.name)?;
    finite(&inertial.origin.rpy.0, "inertial origin", &link.name)?;
    if inertial.mass.value < 0.0 {
        return Err(ModelError::NegativeMass {
            link: link.name.clone(),
            mass: inertial.mass.value,
        });
    }
    let in_inertial_frame = Inertia {
        mass: inertial.mass.value,
        com: Vector3::zeros(),
        inertia_at_com: Matrix3::new(
            i.ixx, i.ixy, i.ixz, i.ixy, i.iyy, i.iyz, i.ixz, i.iyz, i.izz,
        ),
    };
    Ok(in_inertial_frame.transformed(&pose_isometry(&inertial.origin)))
}

fn joint_kind(t: &JointType) -> &'static str {
    match t {
        JointType::Revolute => "revolute",
        JointType::Continuous => "continuous",
        JointType::Prismatic => "prismatic",
        JointType::Fixed => "fixed",
        JointType::Floating => "floating",
        JointType::Planar => "planar",
        JointType::Spherical => "spherical",
    }
}

impl RobotModel {
    /// The arm alone from URDF text; the TCP is the flange.
    pub fn from_urdf_str(
        urdf: &str,
        flange_link: &str,
        gravity: Vector3<f64>,
    ) -> Result<Self, ModelError> {
        let robot =
            urdf_rs::read_from_string(urdf).map_err(|e| ModelError::Parse(e.to_string()))?;
        finite(gravity.as_slice(), "gravity", "the model")?;
        Chain::new(&robot, flange_link)?.into_model(&robot, flange_link, gravity)
    }

    /// The URDF's names of the chain [`RobotModel::link_poses`] walks: the root
    /// link and the link each revolute joint moves, then the joints, in order.
    pub fn chain_names(
        urdf: &str,
        flange_link: &str,
    ) -> Result<(Vec<String>, Vec<String>), ModelError> {
        let robot =
            urdf_rs::read_from_string(urdf).map_err(|e| ModelError::Parse(e.to_string()))?;
        let chain = Chain::new(&robot, flange_link)?;
        let joints = chain.revolute_path.iter().map(|&j| &robot.joints[j]);
        let links = std::iter::once(robot.links[chain.root].name.clone())
            .chain(joints.clone().map(|j| j.child.link.clone()))
            .collect();
        Ok((links, joints.map(|j| j.name.clone()).collect()))
    }

    /// The configured arm: URDF from `cfg.urdf`, the tool's inertia welded to the
    /// flange, the TCP at the tool's palm frame.
    pub fn from_config(cfg: &RobotConfig) -> Result<Self, ModelError> {
        let text = std::fs::read_to_string(&cfg.urdf).map_err(|source| ModelError::Read {
            path: cfg.urdf.clone(),
            source,
        })?;
        let mut model = Self::from_urdf_str(&text, &cfg.flange_link, cfg.gravity())?;
        let tool = Inertia {
            mass: cfg.tool.mass,
            com: cfg.tool.center_of_mass(),
            inertia_at_com: cfg.tool.inertia_matrix(),
        };
        if !tool.is_finite() || tool.mass < 0.0 {
            return Err(ModelError::InvalidTool);
        }
        model.attach(&tool);
        model.set_tcp(cfg.tool.flange_from_tcp());
        Ok(model)
    }
}

/// The URDF's tree, indexed, with the root-to-flange path found.
struct Chain<'a> {
    link_index: HashMap<&'a str, usize>,
    /// Joint index whose child is link i.
    parent_joint: Vec<Option<usize>>,
    root: usize,
    /// Revolute joints from the root to the flange, in order.
    revolute_path: Vec<usize>,
}

impl<'a> Chain<'a> {
    fn new(robot: &'a urdf_rs::Robot, flange_link: &str) -> Result<Self, ModelError> {
        let link_index: HashMap<&str, usize> = robot
            .links
            .iter()
            .enumerate()
            .map(|(i, l)| (l.name.as_str(), i))
            .collect();
        let lookup = |joint: &urdf_rs::Joint, link: &str| {
            link_index
                .get(link)
                .copied()
                .ok_or_else(|| ModelError::UnknownLink {
                    joint: joint.name.clone(),
                    link: link.to_owned(),
                })
        };
        let mut parent_joint = vec![None; robot.links.len()];
        for (j, joint) in robot.joints.iter().enumerate() {
            match joint.joint_type {
                JointType::Revolute | JointType::Fixed => {}
                ref other => {
                    return Err(ModelError::UnsupportedJoint {
                        joint: joint.name.clone(),
                        kind: joint_kind(other).to_owned(),
                    });
                }
            }
            lookup(joint, &joint.parent.link)?;
            let child = lookup(joint, &joint.child.link)?;
            if parent_joint[child].replace(j).is_some() {
                return Err(ModelError::SeveralParents(joint.child.link.clone()));
            }
        }
        let roots: Vec<usize> = (0..robot.links.len())
            .filter(|&l| parent_joint[l].is_none())
            .collect();
        let [root] = roots[..] else {
            return Err(ModelError::Roots(
                roots.iter().map(|&l| robot.links[l].name.clone()).collect(),
            ));
        };
        let flange = *link_index
            .get(flange_link)
            .ok_or_else(|| ModelError::MissingFlangeLink(flange_link.to_owned()))?;

        let mut path = Vec::new();
        let mut link = flange;
        while let Some(j) = parent_joint[link] {
            if path.len() > robot.joints.len() {
                return Err(ModelError::Disconnected(robot.links[flange].name.clone()));
            }
            path.push(j);
            link = link_index[robot.joints[j].parent.link.as_str()];
        }
        if link != root {
            return Err(ModelError::Disconnected(robot.links[flange].name.clone()));
        }
        path.reverse();
        let revolute_path: Vec<usize> = path
            .into_iter()
            .filter(|&j| robot.joints[j].joint_type == JointType::Revolute)
            .collect();
        if revolute_path.len() != DOF {
            return Err(ModelError::JointCount {
                flange: flange_link.to_owned(),
                found: revolute_path.len(),
            });
        }
        if let Some(off) = robot.joints.iter().enumerate().find(|(j, joint)| {
            joint.joint_type == JointType::Revolute && !revolute_path.contains(j)
        }) {
            return Err(ModelError::OffChain(off.1.name.clone()));
        }
        Ok(Chain {
            link_index,
            parent_joint,
            root,
            revolute_path,
        })
    }

    fn into_model(
        self,
        robot: &urdf_rs::Robot,
        flange_link: &str,
        gravity: Vector3<f64>,
    ) -> Result<RobotModel, ModelError> {
        let n_links = robot.links.len();
        let mut children: Vec<Vec<usize>> = vec![Vec::new(); n_links];
        for (l, parent) in self.parent_joint.iter().enumerate() {
            if let Some(j) = parent {
                children[self.link_index[robot.joints[*j].parent.link.as_str()]].push(l);
            }
        }

        // Each link's moving body (0 = base) and its pose in that body's frame.
        let mut body_of: Vec<Option<(usize, Isometry3<f64>)>> = vec![None; n_links];
        body_of[self.root] = Some((0, Isometry3::identity()));
        let mut joints = [JointData {
            rotation: Matrix3::identity(),
            translation: Vector3::zeros(),
            axis: Vector3::z(),
        }; DOF];
        let mut limits = JointLimits {
            lower: JointVector::zeros(),
            upper: JointVector::zeros(),
            velocity: JointVector::zeros(),
            effort: JointVector::zeros(),
        };
        let mut bodies = [Inertia::zero(); DOF];

        let mut queue = VecDeque::from([self.root]);
        while let Some(parent) = queue.pop_front() {
            let (parent_body, body_from_parent) =
                body_of[parent].expect("links are queued after their body is known");
            for &child in &children[parent] {
                let j = self.parent_joint[child].expect("children have a parent joint");
                let joint = &robot.joints[j];
                finite(&joint.origin.xyz.0, "origin", &joint.name)?;
                finite(&joint.origin.rpy.0, "origin", &joint.name)?;
                let body_from_joint = body_from_parent * pose_isometry(&joint.origin);
                body_of[child] = Some(match self.revolute_path.iter().position(|&r| r == j) {
                    Some(k) => {
                        joints[k] = revolute(joint, &body_from_joint)?;
                        let l = &joint.limit;
                        limits.lower[k] = l.lower;
                        limits.upper[k] = l.upper;
                        limits.velocity[k] = l.velocity;
                        limits.effort[k] = l.effort;
                        (k + 1, Isometry3::identity())
                    }
                    None => (parent_body, body_from_joint),
                });
                queue.push_back(child);
            }
        }

        let mut link7_from_flange = Isometry3::identity();
        for (l, link) in robot.links.iter().enumerate() {
            let (body, body_from_link) =
                body_of[l].ok_or_else(|| ModelError::Disconnected(link.name.clone()))?;
            if body > 0 {
                let inertia = link_inertia(link)?.transformed(&body_from_link);
                bodies[body - 1] = bodies[body - 1].combined(&inertia);
            }
            if link.name == flange_link {
                link7_from_flange = body_from_link;
            }
        }

        Ok(RobotModel {
            joints,
            bodies,
            limits,
            gravity,
            link7_from_flange,
            flange_from_tcp: Isometry3::identity(),
            link7_from_tcp: link7_from_flange,
        })
    }
}

fn revolute(
    joint: &urdf_rs::Joint,
    parent_from_joint: &Isometry3<f64>,
) -> Result<JointData, ModelError> {
    let l = &joint.limit;
    finite(&joint.axis.xyz.0, "axis", &joint.name)?;
    if l.lower.is_nan() || l.upper.is_nan() || l.velocity.is_nan() || l.effort.is_nan() {
        return Err(ModelError::NonFinite {
            what: "limit",
            name: joint.name.clone(),
        });
    }
    if l.lower > l.upper {
        return Err(ModelError::InvertedLimits {
            joint: joint.name.clone(),
            lower: l.lower,
            upper: l.upper,
        });
    }
    let axis = Vector3::from(joint.axis.xyz.0);
    let norm = axis.norm();
    if norm < 1e-12 {
        return Err(ModelError::ZeroAxis(joint.name.clone()));
    }
    Ok(JointData {
        rotation: *parent_from_joint.rotation.to_rotation_matrix().matrix(),
        translation: parent_from_joint.translation.vector,
        axis: axis / norm,
    })
}
