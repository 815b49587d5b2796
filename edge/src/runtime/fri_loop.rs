//! The FRI client: [`FriClient`], sans-IO, steps the controller on every
//! monitoring datagram with the robot's time and encodes the answer in TORQUE
//! mode (torque only while the session is COMMANDING_WAIT or COMMANDING_ACTIVE);
//! [`FriLoop`], the RT thread's shell around it, receives and answers through a
//! [`FriTransport`] (the UDP socket, or memory in tests) and judges the answer's
//! latency by the wall clock.
//!
//! The loop blocks only in the transport's receive (with a timeout, so it
//! notices a stop request) and neither allocates after [`FriClient::new`]: the
//! rings, buffers and histograms are all sized up front, and targets and
//! configurations arrive boxed and leave boxed.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use common::fri::{
    ClientCommand, CommandMessage, FriError, Header, IoDirection, IoValue, MAX_DATAGRAM_LEN,
    MonitoringMessage, SessionState,
};
use common::model::JointVector;

use crate::core::config::fri::HandIo;
use crate::core::cycle::{Cycle, CycleInput, CycleOutput};
use crate::core::events::{Event, EventSink};
use crate::runtime::channels::{CycleLog, Inbound, LogItem, StatusCell, TargetsFate};
use crate::runtime::histogram::Histogram;
use crate::runtime::summary::{LoopCounters, TorquePeaks};
use crate::runtime::transport::FriTransport;
use crate::runtime::watchdog::{Judgement, LINK_WATCHDOG_NS, LinkBeat, LinkWatchdog};
use common::alloc_count::count_allocations;
use common::monitor::LinkState;

/// Answer deadline when the controller does not state its send period.
const DEFAULT_PERIOD: Duration = Duration::from_millis(1);
/// Cycles between the percentile figures in [`Status`] and the stats records.
const STATS_EVERY: u64 = 1000;

/// What the loop hands back when it stops.
pub struct LoopReport {
    pub edge: Cycle,
    pub counters: LoopCounters,
    pub step_time: Histogram,
    pub answer_latency: Histogram,
    /// Allocations counted inside `Cycle::step` (0 unless the counting allocator
    /// is installed).
    pub allocations_in_step: u64,
    pub torques: TorquePeaks,
}

/// The RT side's ends of the queues.
pub struct LoopChannels {
    pub inbound: rtrb::Consumer<Inbound>,
    pub log: rtrb::Producer<LogItem>,
    pub status: StatusCell,
    pub link_beat: LinkBeat,
}

/// Events go straight into the log ring; a full ring drops and counts.
struct LogSink<'a> {
    log: &'a mut rtrb::Producer<LogItem>,
    dropped: &'a mut u64,
    cycle: u64,
    t_ns: u64,
}

impl EventSink for LogSink<'_> {
    fn push(&mut self, event: Event) {
        let item = LogItem::Event {
            cycle: self.cycle,
            t_ns: self.t_ns,
            event,
        };
        if self.log.push(item).is_err() {
            *self.dropped += 1;
        }
    }
}

/// Decodes a datagram into the controller's input; `None` when it lacks what
/// a step needs.
fn decode(datagram: &[u8], hand_io: &str) -> Result<(MonitoringMessage, CycleInput), FriError> {
    let message = MonitoringMessage::decode(datagram)?;
    let input = cycle_input(&message, hand_io).ok_or(FriError::MissingField {
        field: "monitorData",
    })?;
    Ok((message, input))
}

/// `hand_io` names the IO carrying the hand's measured closure.
fn cycle_input(m: &MonitoringMessage, hand_io: &str) -> Option<CycleInput> {
    Some(CycleInput {
        robot_time_ns: m.timestamp_ns()?,
        q: JointVector::from(*m.measured_joint_position()?),
        tau_measured: JointVector::from(*m.measured_torque()?),
        tau_external: JointVector::from(*m.external_torque()?),
        session: m.session_state()?,
        quality: m.quality()?,
        // An open hand when the controller reports no closure.
        hand_measured: m
            .read_io(hand_io)
            .and_then(|io| io.analog_value)
            .unwrap_or(0.0),
    })
}

fn commands_allowed(session: SessionState) -> bool {
    matches!(
        session,
        SessionState::CommandingWait | SessionState::CommandingActive
    )
}

/// One monitoring datagram, stepped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stepped {
    /// Bytes of the answer in [`FriClient::answer`]; 0 when nothing is sent
    /// (IDLE, or between answers of a receive multiplier).
    pub answer_len: usize,
    /// The controller's send period: an answer later than that is late.
    pub period: Duration,
}

/// The controller's side of one FRI connection, sans-IO: a monitoring datagram
/// in, the answer out; the queued targets, commands and configurations are
/// applied between two steps, everything the step did goes to the log ring.
pub struct FriClient {
    edge: Cycle,
    channels: LoopChannels,
    output: CycleOutput,
    counters: LoopCounters,
    step_time: Histogram,
    answer_latency: Histogram,
    allocations_in_step: u64,
    send: [u8; MAX_DATAGRAM_LEN],
    cycle: u64,
    sequence_counter: u32,
    last_monitoring_sequence: Option<u32>,
    since_answer: u32,
    /// Bound FRI port, for the status; 0 when nothing is bound.
    port: u16,
    watchdog: LinkWatchdog,
    config_version: u64,
    targets_fate: TargetsFate,
    /// Also the share of the controller's torque that goes to the robot: 1
    /// normally, 0 in a dry run.
    torques: TorquePeaks,
    /// `fri.hand` and `fri.send_period_ms`, copied so the step owns them.
    hand: HandIo,
    send_period_ms: u32,
}

impl FriClient {
    pub fn new(edge: Cycle, channels: LoopChannels, port: u16) -> Self {
        // The version the caller started the controller with.
        let config_version = channels.status.load().config_version;
        let fri = &edge.config().fri;
        let (hand, send_period_ms) = (fri.hand.clone(), fri.send_period_ms);
        let mut client = FriClient {
            edge,
            channels,
            output: CycleOutput::default(),
            counters: LoopCounters::default(),
            step_time: Histogram::new(),
            answer_latency: Histogram::new(),
            allocations_in_step: 0,
            send: [0; MAX_DATAGRAM_LEN],
            cycle: 0,
            sequence_counter: 0,
            last_monitoring_sequence: None,
            since_answer: 0,
            port,
            watchdog: LinkWatchdog::new(LINK_WATCHDOG_NS),
            config_version,
            targets_fate: TargetsFate::default(),
            torques: TorquePeaks {
                scale: 1.0,
                ..TorquePeaks::default()
            },
            hand,
            send_period_ms,
        };
        client.publish_status(0);
        client
    }

    /// Sends `scale` (0..=1) of every torque the controller computes: 0 for a
    /// dry run that commands a zero overlay, a fraction for a staged first run.
    /// The safety layer has bounded the torque before; a share of it stays
    /// within the bound.
    pub fn with_torque_scale(mut self, scale: f64) -> Self {
        let scale = if scale.is_finite() {
            scale.clamp(0.0, 1.0)
        } else {
            0.0
        };
        self.torques.scale = scale;
        self
    }

    /// Steps on one datagram; a malformed one is counted and dropped, unanswered.
    pub fn receive(&mut self, datagram: &[u8]) -> Option<Stepped> {
        let (message, input) = match decode(datagram, &self.hand.state) {
            Ok(decoded) => decoded,
            Err(_) => {
                self.counters.malformed += 1;
                let mut status = self.channels.status.load();
                status.counters = self.counters;
                self.channels.status.store(status);
                return None;
            }
        };
        self.count_missed(message.header.sequence_counter);
        if message
            .send_period_ms()
            .is_some_and(|ms| ms != self.send_period_ms)
        {
            self.counters.other_period += 1;
        }
        self.apply_inbound(input.robot_time_ns);

        let started = Instant::now();
        let mut sink = LogSink {
            log: &mut self.channels.log,
            dropped: &mut self.counters.dropped_records,
            cycle: self.cycle,
            t_ns: input.robot_time_ns,
        };
        let ((), allocated) =
            count_allocations(|| self.edge.step(&input, &mut self.output, &mut sink));
        let step_ns = started.elapsed().as_nanos() as u64;
        self.allocations_in_step += allocated;
        self.step_time.record(step_ns);

        let answer_len = self.encode_answer(&message, &input);
        self.log_cycle(input, step_ns);
        self.counters.cycles += 1;
        self.publish_status(input.robot_time_ns);
        self.cycle += 1;
        Some(Stepped {
            answer_len,
            period: message
                .send_period_ms()
                .map_or(DEFAULT_PERIOD, |ms| Duration::from_millis(u64::from(ms))),
        })
    }

    /// The encoded answer of the last [`FriClient::receive`].
    pub fn answer(&self, stepped: &Stepped) -> &[u8] {
        &self.send[..stepped.answer_len]
    }

    /// The answer went out `latency` after its datagram arrived (as the shell's
    /// clock measured it).
    pub fn answered(&mut self, latency: Duration, period: Duration) {
        self.answer_latency.record(latency.as_nanos() as u64);
        self.counters.answers += 1;
        if latency > period {
            self.counters.late_answers += 1;
        }
    }

    pub fn edge(&self) -> &Cycle {
        &self.edge
    }

    pub fn counters(&self) -> LoopCounters {
        self.counters
    }

    pub fn step_time(&self) -> &Histogram {
        &self.step_time
    }

    pub fn allocations_in_step(&self) -> u64 {
        self.allocations_in_step
    }

    pub fn finish(self) -> LoopReport {
        LoopReport {
            edge: self.edge,
            counters: self.counters,
            step_time: self.step_time,
            answer_latency: self.answer_latency,
            allocations_in_step: self.allocations_in_step,
            torques: self.torques,
        }
    }

    fn count_missed(&mut self, sequence: u32) {
        if let Some(last) = self.last_monitoring_sequence {
            let gap = sequence.wrapping_sub(last).wrapping_sub(1);
            // A counter that went backwards (a restarted controller) is no gap.
            if gap < u32::MAX / 2 {
                self.counters.missed_cycles += u64::from(gap);
            }
        }
        self.last_monitoring_sequence = Some(sequence);
    }

    /// Applies queued targets, commands and configurations between two steps
    /// with this cycle's robot time, and logs them with the cycle they precede so
    /// a replay applies them at the same step.
    fn apply_inbound(&mut self, t_ns: u64) {
        self.watch_link(t_ns);
        while let Ok(item) = self.channels.inbound.pop() {
            let logged = match item {
                Inbound::Targets { targets, ticket } => {
                    let rejected = self.edge.set_targets(&targets, t_ns).err();
                    if ticket != 0 {
                        self.targets_fate = TargetsFate {
                            ticket,
                            accepted: rejected.is_none(),
                        };
                    }
                    LogItem::Targets {
                        cycle: self.cycle,
                        t_ns,
                        targets,
                        rejected,
                    }
                }
                Inbound::Command(order) => {
                    self.edge.command(order);
                    LogItem::Command {
                        cycle: self.cycle,
                        t_ns,
                        order,
                    }
                }
                Inbound::Config { config, version } => {
                    self.edge.apply_config(&config);
                    self.config_version = version;
                    LogItem::Config {
                        cycle: self.cycle,
                        t_ns,
                        version,
                        config,
                    }
                }
            };
            self.log(logged);
        }
    }

    /// The link side's word on the station link, or LOST when it fell silent;
    /// logged with the cycle it precedes, so a replay applies it there too.
    fn watch_link(&mut self, t_ns: u64) {
        let state = match self.watchdog.observe(self.channels.link_beat.read(), t_ns) {
            Judgement::Same => return,
            Judgement::Link(state) => state,
            Judgement::Silent(silent_ms) => {
                self.log(LogItem::Event {
                    cycle: self.cycle,
                    t_ns,
                    event: Event::LinkSilent { t_ns, silent_ms },
                });
                LinkState::Lost
            }
        };
        self.edge.set_link(state);
        self.log(LogItem::Link {
            cycle: self.cycle,
            t_ns,
            state,
        });
    }

    fn log(&mut self, item: LogItem) {
        if self.channels.log.push(item).is_err() {
            self.counters.dropped_records += 1;
        }
    }

    /// Answers every monitoring message but in IDLE (the controller grades the
    /// connection on these answers); only COMMANDING_WAIT/ACTIVE answers carry a
    /// command: the measured position and the torque. Returns the answer's length.
    fn encode_answer(&mut self, message: &MonitoringMessage, input: &CycleInput) -> usize {
        if input.session == SessionState::Idle {
            return 0;
        }
        let multiplier = message.receive_multiplier().unwrap_or(1).max(1);
        self.since_answer += 1;
        if self.since_answer < multiplier {
            return 0;
        }
        self.since_answer = 0;
        self.sequence_counter = self.sequence_counter.wrapping_add(1);
        let header = Header {
            sequence_counter: self.sequence_counter,
            reflected_sequence_counter: message.header.sequence_counter,
        };
        let encoded = if commands_allowed(input.session) {
            let command = self.torque_command(header, input);
            if self.output.commanding {
                self.torques
                    .observe(&self.output.tau_command.into(), command.joint_torque());
            }
            command.encode(&mut self.send)
        } else {
            CommandMessage {
                header,
                command_data: None,
            }
            .encode(&mut self.send)
        };
        encoded.unwrap_or(0)
    }

    fn torque_command(&self, header: Header, input: &CycleInput) -> ClientCommand {
        let torque: [f64; 7] = if self.output.commanding {
            let computed: [f64; 7] = self.output.tau_command.into();
            computed.map(|t| t * self.torques.scale)
        } else {
            [0.0; 7]
        };
        let command = ClientCommand::torque(
            header.sequence_counter,
            header.reflected_sequence_counter,
            input.q.into(),
            torque,
        );
        // The hand IO is an extra: a command without it still moves the arm.
        match IoValue::analog(
            &self.hand.command,
            IoDirection::Output,
            self.output.hand_command,
        )
        .and_then(|io| command.write_io(io))
        {
            Ok(with_hand) => with_hand,
            Err(_) => command,
        }
    }

    fn log_cycle(&mut self, input: CycleInput, step_ns: u64) {
        let item = LogItem::Cycle(CycleLog {
            cycle: self.cycle,
            input,
            record: self.output.record,
            step_time_ns: step_ns.min(u64::from(u32::MAX)) as u32,
        });
        if self.channels.log.push(item).is_err() {
            self.counters.dropped_records += 1;
        }
    }

    fn publish_status(&mut self, t_ns: u64) {
        let mut status = self.channels.status.load();
        status.cycle = self.cycle;
        status.t_ns = t_ns;
        status.port = self.port;
        status.fsm_state = self.edge.state().name();
        status.outcome = self.edge.outcome().map(|o| o.name());
        status.commanding = self.output.commanding;
        status.counters = self.counters;
        status.record = self.output.record;
        status.targets = self.edge.target_count();
        status.hold = self.edge.hold();
        status.config_version = self.config_version;
        status.fates = self.edge.fates();
        status.targets_fate = self.targets_fate;
        if self.cycle.is_multiple_of(STATS_EVERY) {
            status.step_p50_ns = self.step_time.percentile(0.5);
            status.step_p99_ns = self.step_time.percentile(0.99);
            status.step_p999_ns = self.step_time.percentile(0.999);
            status.answer_p99_ns = self.answer_latency.percentile(0.99);
            if self.cycle > 0 && self.channels.log.push(LogItem::Stats(status)).is_err() {
                self.counters.dropped_records += 1;
            }
        }
        self.channels.status.store(status);
    }
}

/// The RT thread: a [`FriTransport`] around a [`FriClient`].
pub struct FriLoop<T> {
    transport: T,
    client: FriClient,
    stop: Arc<AtomicBool>,
    receive: [u8; MAX_DATAGRAM_LEN],
}

impl<T: FriTransport> FriLoop<T> {
    /// See [`FriClient::with_torque_scale`].
    pub fn with_torque_scale(mut self, scale: f64) -> Self {
        self.client = self.client.with_torque_scale(scale);
        self
    }

    /// Takes over a transport; everything the loop needs is allocated here.
    pub fn new(transport: T, edge: Cycle, channels: LoopChannels, stop: Arc<AtomicBool>) -> Self {
        let port = transport.port();
        FriLoop {
            transport,
            client: FriClient::new(edge, channels, port),
            stop,
            receive: [0; MAX_DATAGRAM_LEN],
        }
    }

    pub fn port(&self) -> u16 {
        self.client.port
    }

    /// Runs until the stop flag is set.
    pub fn run(mut self) -> LoopReport {
        while !self.stop.load(Ordering::Relaxed) {
            // Errors (an ICMP "port unreachable" from a previous answer) say
            // nothing about the next datagram; `None` is the idle case.
            let received = self.transport.receive(&mut self.receive);
            self.client.counters.foreign = self.transport.foreign();
            let Ok(Some(len)) = received else {
                continue;
            };
            let arrived = Instant::now();
            let Some(stepped) = self.client.receive(&self.receive[..len]) else {
                continue;
            };
            if stepped.answer_len == 0 {
                continue;
            }
            if self.transport.answer(self.client.answer(&stepped)).is_ok() {
                self.client.answered(arrived.elapsed(), stepped.period);
            }
        }
        self.client.finish()
    }
}
