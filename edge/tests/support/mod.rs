//! A stand-in for the robot controller: sends monitoring datagrams to the edge
//! (over UDP, or in memory to a loop of the test's own) and reads its answers,
//! with a timeout on every wait.

// Each test file (and the step benchmark) uses its own part of the support code.
#![allow(dead_code)]

use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use common::fri::{
    CommandMessage, ConnectionInfo, ConnectionQuality, Header, MAX_DATAGRAM_LEN, MonitorData,
    MonitoringMessage, SessionState, TimeStamp,
};
use common::geometry::{GraspFrame, InteractionField, Target, TargetSet};
use common::model::{JointVector, RobotModel};
use common::robot::RobotConfig;
use crossbeam_utils::atomic::AtomicCell;
use edge::core::config::EdgeConfig;
use edge::core::cycle::{Cycle, CycleInput};
use edge::core::events::{Event, EventSink};
use edge::runtime::channels::{INBOUND_RING_CAPACITY, LOG_RING_CAPACITY, LogItem, Status};
use edge::runtime::fri_loop::{FriLoop, LoopChannels, LoopReport};
use edge::runtime::transport::{MemoryController, memory_link};
use nalgebra::{Isometry3, Translation3, Vector3};

/// Near the configured homing posture, so the arm has somewhere to go.
pub const HOME_Q: [f64; 7] = [0.0, 0.5, 0.0, -1.2, 0.0, 0.8, 0.0];

pub fn config_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../config")
}

pub fn edge_config() -> EdgeConfig {
    common::config::load::<EdgeConfig>(&config_dir().join("edge.toml"))
        .expect("config/edge.toml loads")
}

pub fn robot_model() -> RobotModel {
    let robot = RobotConfig::load(&config_dir().join("robot/iiwa14-softhand.toml"))
        .expect("the robot config loads");
    RobotModel::from_config(&robot).expect("the robot model builds")
}

/// One stick 15 cm in front of the TCP at `q`, grasp frame aligned with the TCP.
pub fn targets_near(model: &RobotModel, q: &[f64; 7], stamp_ns: u64) -> TargetSet {
    let tcp = model.tcp_pose(&JointVector::from(*q));
    let grasp = Isometry3::from_parts(
        Translation3::from(tcp.translation.vector + Vector3::new(0.15, 0.0, 0.0)),
        tcp.rotation,
    );
    let frame = GraspFrame::from_isometry(&grasp);
    let p = grasp.translation.vector;
    let axis = Vector3::from(frame.x_axis) * 0.3;
    TargetSet {
        frame_stamp_ns: stamp_ns,
        source: "test".into(),
        targets: vec![Target {
            grasp: frame,
            field: InteractionField {
                p0: (p - axis).into(),
                p1: (p + axis).into(),
                radius: 0.1,
            },
            length: 0.6,
            confidence: 1.0,
            uncertainty_m: 0.01,
            points: 0,
        }],
    }
}

/// A commanding controller's input with the arm standing at `q`.
pub fn input(t_ns: u64, q: &[f64; 7]) -> CycleInput {
    CycleInput {
        robot_time_ns: t_ns,
        q: JointVector::from(*q),
        tau_measured: JointVector::zeros(),
        tau_external: JointVector::zeros(),
        session: SessionState::CommandingActive,
        quality: ConnectionQuality::Excellent,
        hand_measured: 0.0,
    }
}

/// An edge with targets and a started task.
pub fn started_edge() -> Cycle {
    let model = robot_model();
    let targets = targets_near(&model, &HOME_Q, 1_000_000_000);
    let mut edge = Cycle::new(&edge_config(), model).expect("the edge builds");
    edge.set_targets(&targets, 1_000_000_000)
        .expect("targets accepted");
    edge.command(edge::core::events::CommandOrder::local(
        edge::core::events::TaskCommand::Start,
    ));
    edge
}

/// Counts events without allocating.
#[derive(Default)]
pub struct CountEvents(pub u64);

impl EventSink for CountEvents {
    fn push(&mut self, _: Event) {
        self.0 += 1;
    }
}

/// A fresh scratch folder for one test.
pub fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("edge-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch folder");
    dir
}

pub struct FakeController {
    pub socket: UdpSocket,
    pub edge: SocketAddr,
    pub sequence: u32,
}

impl FakeController {
    pub fn new(edge_port: u16) -> Self {
        let socket = UdpSocket::bind("127.0.0.1:0").expect("bind the controller's socket");
        socket
            .set_read_timeout(Some(Duration::from_millis(200)))
            .expect("read timeout");
        FakeController {
            socket,
            edge: SocketAddr::from(([127, 0, 0, 1], edge_port)),
            sequence: 0,
        }
    }

    pub fn message(&self, t_ns: u64, session: SessionState) -> MonitoringMessage {
        monitoring(self.sequence, t_ns, session)
    }

    pub fn send_raw(&self, bytes: &[u8]) {
        self.socket
            .send_to(bytes, self.edge)
            .expect("send a datagram");
    }

    /// Sends the next monitoring message (sequence counter +1).
    pub fn send(&mut self, t_ns: u64, session: SessionState) {
        self.sequence = self.sequence.wrapping_add(1);
        let mut buf = [0u8; MAX_DATAGRAM_LEN];
        let len = self
            .message(t_ns, session)
            .encode(&mut buf)
            .expect("encode");
        self.send_raw(&buf[..len]);
    }

    /// The next answer, or `None` after the read timeout.
    pub fn answer(&self) -> Option<CommandMessage> {
        let mut buf = [0u8; MAX_DATAGRAM_LEN];
        let (len, _) = self.socket.recv_from(&mut buf).ok()?;
        Some(CommandMessage::decode(&buf[..len]).expect("the edge's answer decodes"))
    }
}

/// A monitoring message from a controller with the arm standing at [`HOME_Q`].
pub fn monitoring(sequence: u32, t_ns: u64, session: SessionState) -> MonitoringMessage {
    MonitoringMessage {
        header: Header {
            sequence_counter: sequence,
            reflected_sequence_counter: 0,
        },
        monitor_data: Some(MonitorData {
            measured_joint_position: Some(HOME_Q),
            measured_torque: Some([0.0; 7]),
            commanded_torque: Some([0.0; 7]),
            external_torque: Some([0.0; 7]),
            timestamp: Some(TimeStamp {
                sec: (t_ns / 1_000_000_000) as u32,
                nanosec: (t_ns % 1_000_000_000) as u32,
            }),
            ..MonitorData::default()
        }),
        connection_info: Some(ConnectionInfo {
            session_state: session,
            quality: ConnectionQuality::Excellent,
            send_period: Some(1),
            receive_multiplier: Some(1),
        }),
        ..MonitoringMessage::default()
    }
}

/// How long a test waits for an answer it expects, on a loaded machine.
const MEMORY_ANSWER: Duration = Duration::from_secs(5);

/// Datagrams no FRI decoder may accept, made from a `valid` one: empty, short,
/// noise, a bad checksum, a wrong length field, cut short, and all ones.
pub fn garbage(valid: &[u8]) -> Vec<Vec<u8>> {
    let len = valid.len();
    let mut bad_crc = valid.to_vec();
    bad_crc[len - 1] ^= 0xff;
    let mut wrong_length = valid.to_vec();
    wrong_length[0] = wrong_length[0].wrapping_add(1);
    vec![
        Vec::new(),
        vec![0x42; 3],
        (0..200u8).collect(),
        bad_crc,
        wrong_length,
        valid[..len - 5].to_vec(),
        vec![0xff; MAX_DATAGRAM_LEN],
    ]
}

/// A real [`FriLoop`] on its own thread, stepping `edge`, with the test as
/// the controller at the other end of the in-memory transport.
pub struct MemoryLoop {
    controller: MemoryController,
    pub sequence: u32,
    stop: Arc<AtomicBool>,
    thread: JoinHandle<LoopReport>,
    /// Kept so the loop's log ring stays open; nothing reads it.
    _log: rtrb::Consumer<LogItem>,
}

impl MemoryLoop {
    pub fn start(edge: Cycle) -> Self {
        let (transport, controller) = memory_link();
        let (_, inbound) = rtrb::RingBuffer::new(INBOUND_RING_CAPACITY);
        let (log, log_rx) = rtrb::RingBuffer::new(LOG_RING_CAPACITY);
        let channels = LoopChannels {
            inbound,
            log,
            status: Arc::new(AtomicCell::new(Status::default())),
            link_beat: Default::default(),
        };
        let stop = Arc::new(AtomicBool::new(false));
        let fri = FriLoop::new(transport, edge, channels, stop.clone());
        MemoryLoop {
            controller,
            sequence: 0,
            stop,
            thread: std::thread::spawn(move || fri.run()),
            _log: log_rx,
        }
    }

    pub fn send_raw(&self, bytes: &[u8]) {
        self.controller
            .send(bytes)
            .expect("the loop takes the datagram");
    }

    /// Sends the next monitoring message (sequence counter +1).
    pub fn send(&mut self, t_ns: u64, session: SessionState) {
        self.sequence = self.sequence.wrapping_add(1);
        let mut buf = [0u8; MAX_DATAGRAM_LEN];
        let len = monitoring(self.sequence, t_ns, session)
            .encode(&mut buf)
            .expect("encode");
        self.send_raw(&buf[..len]);
    }

    /// The loop's next answer; fails the test when none comes.
    pub fn answer(&self) -> CommandMessage {
        let datagram = self
            .controller
            .answer(MEMORY_ANSWER)
            .expect("the loop answers");
        CommandMessage::decode(datagram.bytes()).expect("the loop's answer decodes")
    }

    /// Stops the loop and hands back its report.
    pub fn finish(self) -> LoopReport {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.join().expect("the loop ends without a panic")
    }
}
