//! The edge's events as the station sees them: one gap-free sequence per run,
//! and a bounded cache a reconnecting station recovers what it missed from.
//! Sans-IO.

use std::collections::VecDeque;

use common::wire::{EdgeEvent, EventHistory, EventKind, WireMessage};

use crate::core::events::Event;

/// Numbers events and keeps the newest `capacity` of them.
#[derive(Debug)]
pub struct EventLog {
    capacity: usize,
    boot_id: u64,
    next_seq: u64,
    cache: VecDeque<EdgeEvent>,
}

impl EventLog {
    /// `boot_id`: the run the sequence counts in.
    pub fn new(capacity: usize, boot_id: u64) -> Self {
        EventLog {
            capacity: capacity.max(1),
            boot_id,
            next_seq: 1,
            cache: VecDeque::new(),
        }
    }

    /// Sequence number of the newest event, 0 before the first.
    pub fn last_seq(&self) -> u64 {
        self.next_seq - 1
    }

    /// Numbers and caches one event; returns it for publishing.
    pub fn push(
        &mut self,
        stamp_ns: u64,
        kind: EventKind,
        text: String,
        from: &str,
        to: &str,
    ) -> &EdgeEvent {
        let event = EdgeEvent {
            schema_version: EdgeEvent::SCHEMA_VERSION,
            seq: self.next_seq,
            stamp_ns,
            kind: kind as i32,
            text,
            from: from.to_owned(),
            to: to.to_owned(),
            outcome: String::new(),
            boot_id: self.boot_id,
        };
        self.next_seq += 1;
        if self.cache.len() == self.capacity {
            self.cache.pop_front();
        }
        self.cache.push_back(event);
        self.cache.back().expect("just pushed")
    }

    /// A controller event, named as the flight log names it.
    pub fn push_controller(&mut self, stamp_ns: u64, event: &Event) -> &EdgeEvent {
        let (from, to) = match event {
            Event::StateChanged { from, to, .. } => (from.name(), to.name()),
            _ => ("", ""),
        };
        self.push(stamp_ns, event.kind(), event.to_string(), from, to);
        let pushed = self.cache.back_mut().expect("just pushed");
        if let Event::TaskEnded { outcome, .. } = event {
            pushed.outcome = outcome.name().to_owned();
        }
        pushed
    }

    /// The cached events after `after_seq`, oldest first, as many as fit in
    /// half of what a station accepts (it asks again from the last it got).
    pub fn history(&self, after_seq: u64) -> EventHistory {
        let mut room = EventHistory::MAX_BYTES / 2;
        let events = self
            .cache
            .iter()
            .filter(|e| e.seq > after_seq)
            .take_while(|e| {
                let size = prost::Message::encoded_len(*e) + 8;
                room = room.saturating_sub(size);
                room > 0
            })
            .cloned()
            .collect();
        EventHistory {
            schema_version: EventHistory::SCHEMA_VERSION,
            events,
            oldest_seq: self.cache.front().map_or(self.next_seq, |e| e.seq),
            boot_id: self.boot_id,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::events::FsmState;

    #[test]
    fn sequence_is_gap_free_and_history_returns_what_followed() {
        let mut log = EventLog::new(3, 9);
        for i in 0..5 {
            log.push(i, EventKind::Params, format!("set {i}"), "", "");
        }
        assert_eq!(log.last_seq(), 5);
        let h = log.history(3);
        let seqs: Vec<u64> = h.events.iter().map(|e| e.seq).collect();
        assert_eq!(seqs, [4, 5]);
        // Only three are kept: a station that missed more learns where it starts.
        let all = log.history(0);
        assert_eq!(all.events.len(), 3);
        assert_eq!(all.oldest_seq, 3);
        assert!(all.check().is_ok());
    }

    #[test]
    fn state_changes_carry_both_states() {
        let mut log = EventLog::new(8, 9);
        let e = log.push_controller(
            7,
            &Event::StateChanged {
                t_ns: 7,
                from: FsmState::Reach,
                to: FsmState::Adjust,
            },
        );
        assert_eq!(
            (e.kind().word(), e.from.as_str(), e.to.as_str()),
            ("state", "Reach", "Adjust")
        );
        assert_eq!(e.stamp_ns, 7);
    }
}
