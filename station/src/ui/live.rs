//! `station run --foxglove`: the robot live in Foxglove over its WebSocket
//! protocol, as the station receives it. The arm is drawn from its URDF (served
//! to the app and published on `/robot_description`) posed by the joint
//! transforms on `/tf` (the same tree a URDF layer uses) and by `/joint_states`;
//! the TCP and its desired pose are frames of that tree. Beside it: the reduced
//! point cloud, the targets with grasp frames and interaction fields, the
//! wrench, K_c and I_m/I_f/I_e as plottable series, the FSM state and the
//! events. Times are robot time; `config/foxglove/station.json` opens all of it.

use std::net::SocketAddr;
use std::sync::{Arc, Mutex};

use common::cloud::expand;
use common::geometry::TargetSet;
use common::model::{DOF, JointVector, RobotModel};
use common::wire::{EdgeEvent, EdgeState, EventKind, Pose as WirePose, ReducedCloud};
use foxglove::messages::{
    CylinderPrimitive, FrameTransform, FrameTransforms, JointState, JointStates, Log, PointCloud,
    SceneEntity, SceneUpdate, log::Level,
};
use foxglove::{Channel, ChannelBuilder, Context, PartialMetadata, RawChannel, Schema};
use foxglove::{WebSocketServer, WebSocketServerHandle};
use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use serde_json::json;

use crate::link::session::{Watcher, lock};
use crate::model::scene::{self, BASE_FRAME, TCP_FRAME};

pub const DEFAULT_ADDR: &str = "127.0.0.1:8765";
/// Where the app fetches the robot description from this server.
pub const URDF_URL: &str = "package://debris/robot.urdf";
pub const DESIRED_FRAME: &str = "tcp_desired";

pub const TF_TOPIC: &str = "/tf";
pub const JOINTS_TOPIC: &str = "/joint_states";
pub const DESCRIPTION_TOPIC: &str = "/robot_description";
pub const ARM_TOPIC: &str = "/arm";
pub const CLOUD_TOPIC: &str = "/camera/points";
pub const TARGETS_TOPIC: &str = "/targets/scene";
pub const EVENTS_TOPIC: &str = "/edge/events";
pub const FSM_TOPIC: &str = "/edge/fsm";
pub const WRENCH_TOPIC: &str = "/edge/wrench";
pub const STIFFNESS_TOPIC: &str = "/edge/stiffness";
pub const EXPECTANCY_TOPIC: &str = "/edge/expectancy";
/// Every topic the view publishes.
pub const TOPICS: [&str; 11] = [
    TF_TOPIC,
    JOINTS_TOPIC,
    DESCRIPTION_TOPIC,
    ARM_TOPIC,
    CLOUD_TOPIC,
    TARGETS_TOPIC,
    EVENTS_TOPIC,
    FSM_TOPIC,
    WRENCH_TOPIC,
    STIFFNESS_TOPIC,
    EXPECTANCY_TOPIC,
];

/// Foxglove keeps no message for a client that subscribes later: what changes
/// seldom (the URDF, the targets, the newest cloud) goes out again this often, ns.
const REPEAT_NS: u64 = 1_000_000_000;

/// The arm's links drawn as cylinders between joint origins, m.
const LINK_RADIUS_M: f64 = 0.06;
const ARM_COLOR: [f64; 4] = [0.95, 0.55, 0.1, 1.0];

#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    #[error("Foxglove live view on {addr}: {reason}")]
    Start { addr: SocketAddr, reason: String },
}

/// The robot's links as the URDF names them, base first.
pub struct Robot {
    pub model: RobotModel,
    pub urdf: String,
    /// `DOF + 1` link names and `DOF` joint names.
    pub links: Vec<String>,
    pub joints: Vec<String>,
}

pub struct LiveView {
    server: Option<WebSocketServerHandle>,
    /// The channels live as long as their context.
    context: Arc<Context>,
    robot: Robot,
    tf: Channel<FrameTransforms>,
    joints: Channel<JointStates>,
    arm: Channel<SceneUpdate>,
    cloud: Channel<PointCloud>,
    targets: Channel<SceneUpdate>,
    events: Channel<Log>,
    description: Arc<RawChannel>,
    fsm: Arc<RawChannel>,
    wrench: Arc<RawChannel>,
    stiffness: Arc<RawChannel>,
    expectancy: Arc<RawChannel>,
    latest: Mutex<Latest>,
}

/// What is sent again for late subscribers, and when next.
#[derive(Default)]
struct Latest {
    next_ns: u64,
    targets: Option<SceneUpdate>,
    cloud: Option<ReducedCloud>,
}

impl LiveView {
    /// Serves the view at `addr` (port 0: any free port, see [`LiveView::port`]).
    /// The server runs on the caller's tokio runtime.
    pub async fn start(addr: SocketAddr, robot: Robot) -> Result<Self, LiveError> {
        let fail = |reason: String| LiveError::Start { addr, reason };
        // A context of its own: nothing else in the process logs onto it.
        let ctx = Context::new();
        let json_channel = |topic: &str, name: &str, properties: serde_json::Value| {
            let schema = json!({"type": "object", "properties": properties}).to_string();
            ChannelBuilder::new(topic)
                .context(&ctx)
                .message_encoding("json")
                .schema(Schema::new(name, "jsonschema", schema.into_bytes()))
                .build_raw()
                .map_err(|e| fail(e.to_string()))
        };
        let number = json!({"type": "number"});
        let axes = |names: [&str; 6]| {
            serde_json::Value::Object(
                names
                    .iter()
                    .map(|n| (n.to_string(), number.clone()))
                    .collect(),
            )
        };
        let mut view = LiveView {
            tf: ChannelBuilder::new(TF_TOPIC).context(&ctx).build(),
            joints: ChannelBuilder::new(JOINTS_TOPIC).context(&ctx).build(),
            arm: ChannelBuilder::new(ARM_TOPIC).context(&ctx).build(),
            cloud: ChannelBuilder::new(CLOUD_TOPIC).context(&ctx).build(),
            targets: ChannelBuilder::new(TARGETS_TOPIC).context(&ctx).build(),
            events: ChannelBuilder::new(EVENTS_TOPIC).context(&ctx).build(),
            description: json_channel(
                DESCRIPTION_TOPIC,
                "std_msgs/String",
                json!({"data": {"type": "string"}}),
            )?,
            fsm: json_channel(
                FSM_TOPIC,
                "debris.FsmState",
                json!({
                    "state": {"type": "string"},
                    "outcome": {"type": "string"},
                    "commanding": {"type": "boolean"},
                    "paused": {"type": "boolean"},
                    "link": {"type": "string"},
                }),
            )?,
            wrench: json_channel(
                WRENCH_TOPIC,
                "debris.Wrench",
                axes(["fx", "fy", "fz", "mx", "my", "mz"]),
            )?,
            stiffness: json_channel(
                STIFFNESS_TOPIC,
                "debris.Stiffness",
                axes(["k_x", "k_y", "k_z", "k_rx", "k_ry", "k_rz"]),
            )?,
            expectancy: json_channel(
                EXPECTANCY_TOPIC,
                "debris.Expectancy",
                json!({"i_m": number, "i_f": number, "i_e": number}),
            )?,
            latest: Mutex::new(Latest::default()),
            server: None,
            context: ctx.clone(),
            robot,
        };
        let urdf = view.robot.urdf.clone();
        let server = WebSocketServer::new()
            .context(&view.context)
            .name("debris station")
            .bind(addr.ip().to_string(), addr.port())
            .fetch_asset_handler_blocking_fn(move |_client, uri: String| {
                if uri == URDF_URL {
                    Ok(urdf.clone().into_bytes())
                } else {
                    Err(format!("no asset {uri}"))
                }
            })
            .tokio_runtime(&tokio::runtime::Handle::current())
            .start()
            .await
            .map_err(|e| fail(e.to_string()))?;
        view.server = Some(server);
        Ok(view)
    }

    pub fn port(&self) -> u16 {
        self.server.as_ref().map_or(0, WebSocketServerHandle::port)
    }

    /// `value` is built only when a client subscribes to `channel`.
    fn log_json(channel: &RawChannel, stamp_ns: u64, value: impl FnOnce() -> serde_json::Value) {
        if !channel.has_sinks() {
            return;
        }
        channel.log_with_meta(
            value().to_string().as_bytes(),
            PartialMetadata::with_log_time(stamp_ns),
        );
    }

    /// The arm posed at `q`: the URDF's link tree, the TCP and its desired pose.
    fn publish_arm(
        &self,
        t: u64,
        q: &JointVector,
        tcp: Option<&WirePose>,
        desired: Option<&WirePose>,
    ) {
        let poses = self.robot.model.link_poses(q);
        let frame = |parent: &str, child: &str, p: &Isometry3<f64>| {
            scene::transform(t, parent, child, p.translation.vector.into(), &p.rotation)
        };
        let mut transforms: Vec<FrameTransform> = Vec::with_capacity(DOF + 3);
        transforms.push(frame(BASE_FRAME, &self.robot.links[0], &poses[0]));
        for i in 1..=DOF {
            let parent_from_child = poses[i - 1].inverse() * poses[i];
            transforms.push(frame(
                &self.robot.links[i - 1],
                &self.robot.links[i],
                &parent_from_child,
            ));
        }
        for (child, pose) in [(TCP_FRAME, tcp), (DESIRED_FRAME, desired)] {
            if let Some(p) = pose.and_then(|p| Isometry3::try_from(p).ok()) {
                transforms.push(frame(BASE_FRAME, child, &p));
            }
        }
        self.tf.log_with_time(&FrameTransforms { transforms }, t);
        self.joints.log_with_time(
            &JointStates {
                timestamp: Some(scene::timestamp(t)),
                joints: self
                    .robot
                    .joints
                    .iter()
                    .zip(q.iter())
                    .map(|(name, q)| JointState {
                        name: name.clone(),
                        position: Some(*q),
                        ..JointState::default()
                    })
                    .collect(),
            },
            t,
        );
        let cylinders = (1..poses.len())
            .filter_map(|i| {
                link_cylinder(
                    &poses[i - 1].translation.vector,
                    &poses[i].translation.vector,
                )
            })
            .collect();
        self.arm.log_with_time(
            &SceneUpdate {
                deletions: Vec::new(),
                entities: vec![SceneEntity {
                    timestamp: Some(scene::timestamp(t)),
                    frame_id: BASE_FRAME.to_string(),
                    id: "arm".to_string(),
                    cylinders,
                    ..SceneEntity::default()
                }],
            },
            t,
        );
    }

    /// The URDF, the newest targets and cloud again, once every [`REPEAT_NS`].
    fn repeat(&self, t: u64) {
        let mut latest = lock(&self.latest);
        if t < latest.next_ns {
            return;
        }
        latest.next_ns = t + REPEAT_NS;
        LiveView::log_json(&self.description, t, || json!({"data": self.robot.urdf}));
        if let Some(targets) = &latest.targets {
            self.targets.log_with_time(targets, t);
        }
        if let Some(cloud) = &latest.cloud {
            self.log_cloud(cloud, t);
        }
    }

    /// Expanding a cloud is the costly part: only for a subscriber.
    fn log_cloud(&self, cloud: &ReducedCloud, t: u64) {
        if !self.cloud.has_sinks() {
            return;
        }
        // A cloud that does not expand was already counted as malformed.
        if let Ok(points) = expand(cloud) {
            self.cloud
                .log_with_time(&scene::point_cloud(cloud.stamp_ns, &points), t);
        }
    }
}

/// Stops serving; clients see the connection close.
impl Drop for LiveView {
    fn drop(&mut self) {
        if let Some(server) = self.server.take() {
            // Closing the connections finishes on the runtime; nothing here waits.
            server.stop().detach_all();
        }
    }
}

impl Watcher for LiveView {
    fn state(&self, s: &EdgeState) {
        let t = s.stamp_ns;
        let arm_watched = self.tf.has_sinks() || self.joints.has_sinks() || self.arm.has_sinks();
        if s.q.len() == DOF && arm_watched {
            let q = JointVector::from_iterator(s.q.iter().copied());
            self.publish_arm(t, &q, s.tcp.as_ref(), s.tcp_desired.as_ref());
        }
        self.repeat(t);
        LiveView::log_json(&self.fsm, t, || {
            json!({
                "state": s.fsm_state,
                "outcome": s.outcome,
                "commanding": s.commanding,
                "paused": s.paused,
                "link": s.link,
            })
        });
        let six = |v: &[f64], names: [&str; 6]| {
            serde_json::Value::Object(
                names
                    .iter()
                    .zip(v)
                    .map(|(n, x)| (n.to_string(), json!(x)))
                    .collect(),
            )
        };
        LiveView::log_json(&self.wrench, t, || {
            six(&s.f_ext, ["fx", "fy", "fz", "mx", "my", "mz"])
        });
        LiveView::log_json(&self.stiffness, t, || {
            six(&s.stiffness, ["k_x", "k_y", "k_z", "k_rx", "k_ry", "k_rz"])
        });
        let bit = |b: bool| u8::from(b);
        LiveView::log_json(
            &self.expectancy,
            t,
            || json!({"i_m": bit(s.i_m), "i_f": bit(s.i_f), "i_e": bit(s.i_e)}),
        );
    }

    fn cloud(&self, cloud: &ReducedCloud) {
        self.log_cloud(cloud, cloud.stamp_ns);
        lock(&self.latest).cloud = Some(cloud.clone());
    }

    fn event(&self, e: &EdgeEvent) {
        let level = match e.kind() {
            EventKind::SafetyTrip | EventKind::Fault => Level::Error,
            EventKind::SafetyLimit | EventKind::ObjectLost | EventKind::TargetsRejected => {
                Level::Warning
            }
            _ => Level::Info,
        };
        self.events.log_with_time(
            &Log {
                timestamp: Some(scene::timestamp(e.stamp_ns)),
                level: level as i32,
                message: e.text.clone(),
                name: e.kind().word().to_string(),
                ..Log::default()
            },
            e.stamp_ns,
        );
    }

    fn targets(&self, set: &TargetSet) {
        let message = scene::targets(set.frame_stamp_ns, set);
        self.targets.log_with_time(&message, set.frame_stamp_ns);
        lock(&self.latest).targets = Some(message);
    }
}

/// A link from the joint origin `a` to the next one `b`; none when they coincide.
fn link_cylinder(a: &Vector3<f64>, b: &Vector3<f64>) -> Option<CylinderPrimitive> {
    let axis = b - a;
    let length = axis.norm();
    if length < 1e-6 {
        return None;
    }
    let along = UnitQuaternion::rotation_between(&Vector3::z(), &axis).unwrap_or_else(|| {
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
    });
    let d = 2.0 * LINK_RADIUS_M;
    Some(CylinderPrimitive {
        pose: Some(scene::pose(((a + b) / 2.0).into(), &along)),
        size: Some(scene::vector3([d, d, length])),
        bottom_scale: 1.0,
        top_scale: 1.0,
        color: Some(scene::color(ARM_COLOR)),
    })
}
