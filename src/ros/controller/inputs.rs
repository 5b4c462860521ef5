//! The controller's guard on what arrives: which writer's states it follows, how fast
//! messages come, and how often it says so in the log.
//!
//! Why a writer is chosen: DDS lets any participant on the domain write `state` (without DDS
//! Security, see `ros::security`), and two writers' states interleaved make every snapshot
//! pair a lie. The controller follows one writer at a time: the first whose state it took,
//! until that writer has been silent for `state_timeout_s` (a plant restarted is a new writer,
//! taken once the old one has gone quiet). States of any other writer are refused and
//! counted. A peer that publishes before the plant does takes the loop: with a shared domain
//! only DDS Security stops that.
//!
//! Why logs are budgeted by time: a flood of bad messages would otherwise flood the log. Each
//! kind of warning is said at once, then at most once a second, with the count of those not
//! said in between.

use ros2_client::Gid;
use std::time::{Duration, Instant};
use tracing::{info, warn};

/// What [`StateSource::admit`] decided.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Admit {
    /// The writer in use (or the first one).
    Yes,
    /// A new writer, taken because the one before was silent for the timeout.
    Switched,
    /// Another writer while the one in use is alive.
    Foreign,
}

/// The writer whose states the controller follows.
#[derive(Debug, Default)]
pub(super) struct StateSource {
    writer: Option<(Gid, Instant)>,
}

impl StateSource {
    /// Whether a state from `writer` at `now` may be taken: the writer in use is given up
    /// after `timeout` of silence.
    pub(super) fn admit(&self, writer: Gid, now: Instant, timeout: Duration) -> Admit {
        match self.writer {
            None => Admit::Yes,
            Some((w, _)) if w == writer => Admit::Yes,
            Some((_, last)) if now.saturating_duration_since(last) >= timeout => Admit::Switched,
            Some(_) => Admit::Foreign,
        }
    }

    /// The core took a state of `writer` at `now`: it is the writer in use.
    pub(super) fn took(&mut self, writer: Gid, now: Instant) {
        self.writer = Some((writer, now));
    }

    /// Forget the writer (a new activation starts afresh).
    pub(super) fn reset(&mut self) {
        self.writer = None;
    }
}

/// Arrival times of one topic's accepted messages, to spot those faster than the loop.
#[derive(Debug, Default)]
pub(super) struct Arrivals {
    last: Option<Instant>,
}

impl Arrivals {
    /// A message at `now`: whether it came less than `min_gap_s` after the one before.
    pub(super) fn too_soon(&mut self, now: Instant, min_gap_s: f64) -> bool {
        let soon = self
            .last
            .is_some_and(|t| now.saturating_duration_since(t).as_secs_f64() < min_gap_s);
        self.last = Some(now);
        soon
    }
}

/// The kinds of message the log budgets on its own.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Say {
    /// A state refused (undecodable, wrong size, non-finite, out of order).
    BadState,
    /// A state from a second writer.
    ForeignState,
    /// A state stamp of another clock.
    Stamp,
    /// A reference refused or ignored.
    BadReference,
    /// A reference far outside the data.
    OutsideData,
    /// A new setpoint (info).
    Setpoint,
    /// A bad true state.
    BadTrueState,
    /// Anything else.
    Other,
}

const KINDS: usize = 8;

/// Time-budgeted logging: each [`Say`] at once, then at most once per its period.
#[derive(Debug, Default)]
pub(super) struct LogBudget {
    last: [Option<Instant>; KINDS],
    held: [u64; KINDS],
    /// Lines of each kind so far, said or not.
    count: [u64; KINDS],
}

impl LogBudget {
    /// The least time between two lines of one kind (a minute for stamps of another clock:
    /// two hosts whose clocks are not synchronised would say it forever).
    fn period(kind: Say) -> Duration {
        match kind {
            Say::Stamp => Duration::from_secs(60),
            _ => Duration::from_secs(1),
        }
    }

    /// Whether a line of `kind` may be said at `now`, and how many were held back since the
    /// last one said. `what` is only formatted when said.
    fn allow(&mut self, kind: Say, now: Instant) -> Option<u64> {
        let i = kind as usize;
        self.count[i] += 1;
        match self.last[i] {
            Some(t) if now.saturating_duration_since(t) < Self::period(kind) => {
                self.held[i] += 1;
                None
            }
            _ => {
                self.last[i] = Some(now);
                Some(std::mem::take(&mut self.held[i]))
            }
        }
    }

    /// A warning of `kind` by `node`.
    pub(super) fn warn(
        &mut self,
        node: &str,
        kind: Say,
        now: Instant,
        what: impl FnOnce() -> String,
    ) {
        if let Some(held) = self.allow(kind, now) {
            let count = self.count[kind as usize];
            warn!(node = %node, count, suppressed = held, "{}", what());
        }
    }

    /// An info line of `kind` by `node`.
    pub(super) fn info(
        &mut self,
        node: &str,
        kind: Say,
        now: Instant,
        what: impl FnOnce() -> String,
    ) {
        if let Some(held) = self.allow(kind, now) {
            let count = self.count[kind as usize];
            info!(node = %node, count, suppressed = held, "{}", what());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gid(b: u8) -> Gid {
        let mut g = [0u8; 16];
        g[0] = b;
        Gid::from(g)
    }

    #[test]
    fn one_writer_is_followed_until_it_goes_silent() {
        let t0 = Instant::now();
        let ms = |n: u64| t0 + Duration::from_millis(n);
        let timeout = Duration::from_millis(500);
        let mut s = StateSource::default();
        let offer = |s: &mut StateSource, w: u8, t: u64| {
            let a = s.admit(gid(w), ms(t), timeout);
            if a != Admit::Foreign {
                s.took(gid(w), ms(t));
            }
            a
        };
        assert_eq!(offer(&mut s, 1, 0), Admit::Yes);
        assert_eq!(offer(&mut s, 2, 10), Admit::Foreign);
        assert_eq!(offer(&mut s, 1, 20), Admit::Yes);
        // the foreign writer's states do not keep it alive, nor take it over
        assert_eq!(offer(&mut s, 2, 400), Admit::Foreign);
        assert_eq!(offer(&mut s, 2, 519), Admit::Foreign);
        assert_eq!(offer(&mut s, 2, 520), Admit::Switched);
        assert_eq!(offer(&mut s, 1, 530), Admit::Foreign);
        s.reset();
        assert_eq!(offer(&mut s, 1, 540), Admit::Yes);
        // a state the core refuses does not make its writer the one in use
        let mut s = StateSource::default();
        assert_eq!(s.admit(gid(3), ms(0), timeout), Admit::Yes);
        assert_eq!(offer(&mut s, 1, 1), Admit::Yes);
        assert_eq!(offer(&mut s, 3, 2), Admit::Foreign);
    }

    #[test]
    fn messages_closer_than_the_gap_are_spotted() {
        let t0 = Instant::now();
        let mut a = Arrivals::default();
        assert!(!a.too_soon(t0, 0.005));
        assert!(a.too_soon(t0 + Duration::from_millis(1), 0.005));
        assert!(!a.too_soon(t0 + Duration::from_millis(10), 0.005));
    }

    #[test]
    fn the_log_says_each_kind_once_a_second_and_counts_the_rest() {
        let t0 = Instant::now();
        let mut b = LogBudget::default();
        assert_eq!(b.allow(Say::BadState, t0), Some(0));
        for i in 1..=99 {
            assert_eq!(
                b.allow(Say::BadState, t0 + Duration::from_millis(i * 10)),
                None
            );
        }
        assert_eq!(b.allow(Say::Stamp, t0), Some(0), "kinds are budgeted apart");
        assert_eq!(
            b.allow(Say::BadState, t0 + Duration::from_millis(1000)),
            Some(99)
        );
        assert_eq!(
            b.allow(Say::BadState, t0 + Duration::from_millis(1001)),
            None
        );
    }
}
