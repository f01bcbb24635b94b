//! Events the front ends announce: STATUSTEXT lines and mission progress.
//!
//! Several front ends (each ground station link, the REST API) read the same
//! events, so they are kept in a bounded log with increasing sequence numbers;
//! each reader keeps its own cursor ([`EventLog::since`]) instead of draining.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

/// STATUSTEXT severity, MAVLink's MAV_SEVERITY numbering (0 = emergency).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Severity {
    /// System is unusable.
    Emergency = 0,
    /// Action must be taken immediately.
    Alert = 1,
    /// Critical conditions (failsafes).
    Critical = 2,
    /// Error conditions (refusals).
    Error = 3,
    /// Warning conditions.
    Warning = 4,
    /// Normal but significant.
    Notice = 5,
    /// Informational.
    Info = 6,
    /// Debug.
    Debug = 7,
}

/// What happened.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum EventKind {
    /// A line for STATUSTEXT (at most 50 characters are sent in one frame).
    StatusText {
        /// MAV_SEVERITY.
        severity: Severity,
        /// The text.
        text: String,
    },
    /// Mission item `seq` was reached (MISSION_ITEM_REACHED).
    MissionItemReached {
        /// Mission sequence number.
        seq: u16,
    },
}

/// One event with its sequence number and vehicle time.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Event {
    /// Increasing from 1; readers pass the last seen value to [`EventLog::since`].
    pub seq: u64,
    /// Vehicle time of the event, s.
    pub t_s: f64,
    /// The event.
    pub kind: EventKind,
}

/// Bounded log of recent events.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct EventLog {
    events: VecDeque<Event>,
    next_seq: u64,
}

/// How many events are kept for slow readers.
pub const EVENT_LOG_CAPACITY: usize = 512;

impl EventLog {
    /// Appends an event.
    pub fn push(&mut self, t_s: f64, kind: EventKind) {
        self.next_seq += 1;
        if self.events.len() == EVENT_LOG_CAPACITY {
            self.events.pop_front();
        }
        self.events.push_back(Event {
            seq: self.next_seq,
            t_s,
            kind,
        });
    }

    /// Events with `seq > cursor`, oldest first, and the new cursor (the seq
    /// of the newest event; pass 0 for "everything kept").
    pub fn since(&self, cursor: u64) -> (Vec<Event>, u64) {
        let evs: Vec<Event> = self
            .events
            .iter()
            .filter(|e| e.seq > cursor)
            .cloned()
            .collect();
        (evs, self.next_seq.max(cursor))
    }

    /// Sequence number of the newest event (0 when none); a new reader that
    /// wants only future events starts from here.
    pub fn latest_seq(&self) -> u64 {
        self.next_seq
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn text(s: &str) -> EventKind {
        EventKind::StatusText {
            severity: Severity::Info,
            text: s.into(),
        }
    }

    #[test]
    fn two_readers_each_see_every_event() {
        let mut log = EventLog::default();
        log.push(0.0, text("a"));
        let (a, ca) = log.since(0);
        log.push(1.0, text("b"));
        let (b, _) = log.since(0);
        let (a2, _) = log.since(ca);
        assert_eq!(a.len(), 1);
        assert_eq!(b.len(), 2);
        assert_eq!(a2.len(), 1);
        assert_eq!(a2[0].kind, text("b"));
    }

    #[test]
    fn log_is_bounded() {
        let mut log = EventLog::default();
        for i in 0..(EVENT_LOG_CAPACITY + 10) {
            log.push(i as f64, text("x"));
        }
        let (all, c) = log.since(0);
        assert_eq!(all.len(), EVENT_LOG_CAPACITY);
        assert_eq!(c, (EVENT_LOG_CAPACITY + 10) as u64);
        assert_eq!(all[0].seq, 11);
    }
}
