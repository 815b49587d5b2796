//! The non-RT end of the log ring: feeds the run summary and the flight recorder.

use std::fs::File;
use std::io::BufWriter;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use crate::core::config::EdgeConfig;
use crate::runtime::channels::LogItem;
use crate::runtime::recorder::{FlightRecorder, RecorderError, Topic};
use crate::runtime::summary::{Observation, SummaryBuilder};
use common::flight_log as proto;

/// Sleep when the ring is empty: short against the recorder's flush interval and
/// the ring's capacity at 1 kHz.
const IDLE_SLEEP: Duration = Duration::from_millis(2);

pub type FileRecorder = FlightRecorder<BufWriter<File>>;

/// What the sink thread hands back.
pub struct SinkReport {
    pub summary: SummaryBuilder,
    /// The first recorder failure; recording stops there, the summary goes on.
    pub recorder_error: Option<RecorderError>,
}

pub struct Sink {
    log: rtrb::Consumer<LogItem>,
    recorder: Option<FileRecorder>,
    summary: SummaryBuilder,
    recorder_error: Option<RecorderError>,
    /// The configuration in force, to record what each change changed.
    config: EdgeConfig,
    /// Events on to the Zenoh link.
    events: tokio::sync::mpsc::Sender<crate::runtime::ForwardedEvent>,
}

impl Sink {
    /// `config` is the one the controller starts with.
    pub fn new(
        log: rtrb::Consumer<LogItem>,
        recorder: Option<FileRecorder>,
        summary: SummaryBuilder,
        config: EdgeConfig,
        events: tokio::sync::mpsc::Sender<crate::runtime::ForwardedEvent>,
    ) -> Self {
        Sink {
            events,
            log,
            recorder,
            summary,
            recorder_error: None,
            config,
        }
    }

    /// Drains the ring until `done` is set and the ring is empty, then finishes
    /// the file.
    pub fn run(mut self, done: Arc<AtomicBool>) -> SinkReport {
        loop {
            // Read the flag before draining so nothing pushed before it was set
            // is left behind.
            let finishing = done.load(Ordering::Acquire);
            let drained = self.drain();
            if finishing {
                break;
            }
            if drained == 0 {
                std::thread::sleep(IDLE_SLEEP);
            }
        }
        self.finish()
    }

    /// Handles what the ring holds now; returns how many items that was.
    pub fn drain(&mut self) -> usize {
        let mut drained = 0;
        while let Ok(item) = self.log.pop() {
            self.handle(item);
            drained += 1;
        }
        self.with_recorder(|r| r.flush_if_due());
        drained
    }

    /// Finishes the flight log.
    pub fn finish(mut self) -> SinkReport {
        self.drain();
        if let Some(recorder) = self.recorder.take()
            && let Err(e) = recorder.finish()
        {
            self.recorder_error.get_or_insert(e);
        }
        SinkReport {
            summary: self.summary,
            recorder_error: self.recorder_error,
        }
    }

    fn with_recorder(&mut self, f: impl FnOnce(&mut FileRecorder) -> Result<(), RecorderError>) {
        if let Some(recorder) = &mut self.recorder
            && let Err(e) = f(recorder)
        {
            self.recorder = None;
            self.recorder_error.get_or_insert(e);
        }
    }

    fn handle(&mut self, item: LogItem) {
        match item {
            LogItem::Cycle(c) => {
                self.summary.observe(&Observation::from(&c.record));
                let t = c.input.robot_time_ns;
                self.with_recorder(|r| {
                    r.write(Topic::Input, t, &proto::CycleInput::from(&c))?;
                    r.write(Topic::Cycle, t, &proto::Cycle::from(&c))
                });
            }
            LogItem::Event { cycle, t_ns, event } => {
                self.summary.observe_event(t_ns, &event);
                // Full or unread: the link gets what it can, the log gets all.
                let _ = self.events.try_send((cycle, t_ns, event));
                let message = crate::runtime::recorder::event_message(cycle, t_ns, &event);
                self.with_recorder(|r| r.write(Topic::Event, t_ns, &message));
            }
            LogItem::Targets {
                cycle,
                t_ns,
                targets,
                rejected,
            } => {
                let message = proto::Targets {
                    cycle,
                    t_ns,
                    json: serde_json::to_string(&*targets).unwrap_or_default(),
                    rejected: rejected.map(|r| r.to_string()).unwrap_or_default(),
                };
                self.with_recorder(|r| r.write(Topic::Targets, t_ns, &message));
            }
            LogItem::Command { cycle, t_ns, order } => {
                let message = proto::Command {
                    cycle,
                    t_ns,
                    command: crate::runtime::recorder::command_name(order.command).to_string(),
                    expires_ns: if order.expires_ns == u64::MAX {
                        0
                    } else {
                        order.expires_ns
                    },
                    ticket: order.ticket,
                };
                self.with_recorder(|r| r.write(Topic::Command, t_ns, &message));
            }
            LogItem::Link { cycle, t_ns, state } => {
                let message = proto::Command {
                    cycle,
                    t_ns,
                    command: crate::runtime::recorder::link_command_name(state),
                    ..proto::Command::default()
                };
                self.with_recorder(|r| r.write(Topic::Command, t_ns, &message));
            }
            LogItem::Config {
                cycle,
                t_ns,
                version,
                config,
            } => {
                let changes = crate::core::config::registry::diff(&self.config, &config)
                    .into_iter()
                    .map(|(key, old, new)| proto::ParamValue {
                        key: key.to_string(),
                        old,
                        new,
                    })
                    .collect();
                self.config = *config;
                let message = proto::ParamChange {
                    cycle,
                    t_ns,
                    version,
                    changes,
                };
                self.with_recorder(|r| r.write(Topic::Params, t_ns, &message));
            }
            LogItem::Stats(status) => {
                let c = status.counters;
                let message = proto::Stats {
                    cycle: status.cycle,
                    t_ns: status.t_ns,
                    answers: c.answers,
                    late_answers: c.late_answers,
                    missed_cycles: c.missed_cycles,
                    malformed: c.malformed,
                    dropped_records: c.dropped_records,
                    step_p50_ns: status.step_p50_ns as u32,
                    step_p99_ns: status.step_p99_ns as u32,
                    step_p999_ns: status.step_p999_ns as u32,
                    answer_p99_ns: status.answer_p99_ns as u32,
                };
                self.with_recorder(|r| r.write(Topic::Stats, status.t_ns, &message));
            }
        }
    }
}
