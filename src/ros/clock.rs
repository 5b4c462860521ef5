//! A node's clocks in one value: steady time (ticks, periods, timeouts), system time (stamps
//! of what we publish and record), and ROS time (`/clock`) when the node runs on simulated
//! time.
//!
//! Why one type: the controller core is pure and takes its time as an `f64` argument, and which
//! clock that number comes from depends on the mode: steady seconds since start normally,
//! `/clock` seconds with `use_sim_time`; a state's sample time is its receive time less the
//! estimated transport latency. Stamps and recording log times follow ROS time too (0 before
//! the first `/clock`, as rclcpp's clock). Keeping these rules here means the event loop never
//! decides which clock to read.
//!
//! On simulated time a state is stamped with the `/clock` of its step, and the two topics may
//! arrive in either order: the state waits here until its clock is in ([`NodeClock::offer_sim_state`],
//! [`NodeClock::take_sim_state`]).

use super::msgs::Clock;
use std::time::Instant;

/// The publish time of a recorded message.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Sent {
    /// Sent by us now.
    Now,
    /// Received; the writer's DDS source timestamp (ns) where known.
    Source(Option<i64>),
    /// Sent by us with this header stamp (ns).
    Stamp(u64),
}

/// Where a state's sample time came from (wall-clock mode).
#[derive(Clone, Copy, Debug)]
pub(crate) struct StateTime {
    /// The sample time in the controller's time (s).
    pub t: f64,
    /// The new transport latency estimate (s), if this state carried a usable source stamp.
    pub latency_s: Option<f64>,
    /// The system time (ns) the sample time was taken from: the usable header stamp, else the
    /// source timestamp (the state's age is measured from it).
    pub sample_ns: Option<i64>,
    /// The stamp the sample time would come from (header, else source) is ahead of this
    /// host's clock or [`MAX_OWN_LATENCY_S`] or more behind it: not used; by how much (s,
    /// positive ahead).
    pub stamp_off_s: Option<f64>,
}

/// Steady, system and ROS time of one node.
#[derive(Debug)]
pub(crate) struct NodeClock {
    /// Steady time zero: when the node started running.
    start: Instant,
    /// ROS time is `/clock` (or, for the plant with `--clock`, the time it makes).
    use_sim_time: bool,
    /// The last ROS time (s); `None` before the first `/clock`.
    ros_now: Option<f64>,
    /// Transport latency of states, from the writer's source timestamps.
    latency: Latency,
    /// Simulated time: states waiting for their clock.
    sim_state: SimState,
    /// Simulated time: true states (`true_state`) waiting for their clock, by the same rules.
    sim_true: SimState,
}

/// A state's own latency from this on is not a late state but a writer on another clock.
const MAX_OWN_LATENCY_S: f64 = 1.0;

/// A stamp ahead of this host's clock by more than this is another clock's (two hosts a few
/// milliseconds apart are usual; the sample time is the receive time either way).
const STAMP_AHEAD_TOLERANCE_S: f64 = 0.01;

/// Smoothed state transport latency (same host clock for writer and reader).
#[derive(Debug, Default)]
struct Latency {
    /// Exponential average (s).
    estimate_s: f64,
    /// Whether a usual latency was seen (the writer stamps on this host's clock).
    seen: bool,
    /// The DDS source timestamp (ns) of the state the core took last.
    state_source_ns: Option<i64>,
}

/// Simulated time: the newest state and the last one taken, by the clock of their step.
#[derive(Debug, Default)]
struct SimState {
    /// The newest state, waiting for its clock.
    pending: Option<Vec<f64>>,
    /// The clock time (s) of the last state taken.
    last_clock: Option<f64>,
    /// The last state taken.
    last_x: Option<Vec<f64>>,
}

impl NodeClock {
    /// Steady time starts now-ish at `start`; ROS time is unknown until [`Self::set_ros_time`].
    pub fn new(start: Instant, use_sim_time: bool) -> Self {
        Self {
            start,
            use_sim_time,
            ros_now: None,
            latency: Latency::default(),
            sim_state: SimState::default(),
            sim_true: SimState::default(),
        }
    }

    /// Steady time zero.
    pub fn start(&self) -> Instant {
        self.start
    }

    /// Seconds of steady time since the start.
    pub fn steady_s(&self, t: Instant) -> f64 {
        (t - self.start).as_secs_f64()
    }

    /// The last ROS time (s) with simulated time, once known.
    pub fn ros_now(&self) -> Option<f64> {
        self.ros_now
    }

    /// Take a `/clock` message; returns its time (s) and whether it is the first.
    pub fn on_clock(&mut self, c: &Clock) -> (f64, bool) {
        let t = c.clock.sec as f64 + c.clock.nanosec as f64 * 1e-9;
        let first = self.ros_now.is_none();
        self.set_ros_time(t);
        (t, first)
    }

    /// Set ROS time (s).
    pub fn set_ros_time(&mut self, t: f64) {
        self.ros_now = Some(t);
    }

    /// The controller's time: `/clock` seconds once known, else steady seconds.
    pub fn core_time(&self, now: Instant) -> f64 {
        self.ros_now.unwrap_or_else(|| self.steady_s(now))
    }

    /// The stamp of a message we publish, in ns: ROS time, i.e. the last `/clock` with
    /// `use_sim_time` (0 before the first, as rclcpp's clock), else the system clock.
    pub fn stamp_ns(&self) -> i64 {
        match self.ros_now {
            Some(t) if self.use_sim_time => (t * 1e9).round() as i64,
            _ if self.use_sim_time => 0,
            _ => super::system_time_ns(),
        }
    }

    /// Log and publish times (ns) of a recorded message. Log time: ROS time (`/clock` with
    /// `use_sim_time`, as rosbag2's `--use-sim-time`), else the system clock; on ROS time the
    /// publish time is the log time.
    pub fn record_times(&self, sent: Sent) -> (u64, u64) {
        let now = match self.ros_now {
            Some(t) if self.use_sim_time => (t * 1e9).round().max(0.0) as u64,
            _ => super::system_time_ns().max(0) as u64,
        };
        let publish = match sent {
            _ if self.use_sim_time => now,
            Sent::Source(Some(ns)) => ns.max(0) as u64,
            Sent::Stamp(ns) => ns,
            Sent::Now | Sent::Source(None) => now,
        };
        (now, publish)
    }

    /// A state received at `now` on wall time, written at `source_ns` (DDS source timestamp):
    /// a usual transport latency (under 50 ms) updates the estimate (the command is assumed to
    /// take as long back), and the sample time is the receive time minus the state's own
    /// latency, once the stamps have shown the writer on this clock (a usual latency seen).
    ///
    /// Its own latency, not the estimate: after a stall of the reader the states queued in it
    /// arrive together, each as late as it waited (measured: a 69 ms stall delivered a state
    /// 42 ms late, 2 ms before its successor). Stamped with the estimate they all had the
    /// receive time, the pairing kept the oldest as the newest, and the next pair spanned five
    /// periods as one; the recursive learner took it, and tracking was 100x-1000x worse for
    /// 8 s. A latency of [`MAX_OWN_LATENCY_S`] or more is another clock's, not a late state.
    ///
    /// A header stamp (`stamp_ns`, from a message type that has one) is the sample time in
    /// place of the source timestamp, by the same rules: the writer's clock must have shown
    /// itself as this host's, and the age must be under [`MAX_OWN_LATENCY_S`]. The transport
    /// latency estimate stays the source timestamp's.
    pub fn wall_state_time(
        &mut self,
        now: Instant,
        source_ns: Option<i64>,
        stamp_ns: Option<i64>,
    ) -> StateTime {
        let age = |ns: i64| (super::system_time_ns() - ns) as f64 * 1e-9;
        let usual = source_ns.map(age).filter(|l| (0.0..0.05).contains(l));
        // a header stamp that is no usable sample time (another clock, ahead) leaves the
        // source timestamp's
        let usable = |l: &f64| (0.0..MAX_OWN_LATENCY_S).contains(l);
        let sample_ns = stamp_ns.filter(|ns| usable(&age(*ns))).or(source_ns);
        let own = sample_ns.map(age);
        if let Some(l) = usual {
            self.latency.estimate_s = 0.95 * self.latency.estimate_s + 0.05 * l;
            self.latency.seen = true;
        }
        let est = usual.map(|_| self.latency.estimate_s);
        let judged = stamp_ns.or(source_ns).map(age);
        let stamp_off_s = judged
            .filter(|a| !(-STAMP_AHEAD_TOLERANCE_S..MAX_OWN_LATENCY_S).contains(a))
            .map(|a| -a);
        let late = own.filter(|l| self.latency.seen && (0.0..MAX_OWN_LATENCY_S).contains(l));
        let t = match self.ros_now {
            Some(ts) => ts,
            // (a usual latency is a late one too: `seen` is set by it)
            None => self.steady_s(now) - late.unwrap_or(0.0),
        };
        StateTime {
            t,
            latency_s: est,
            sample_ns,
            stamp_off_s,
        }
    }

    /// A ROS time stamp (ns) in the controller's time: `/clock` seconds with simulated time,
    /// else steady seconds, placed by its distance from the system clock now.
    pub fn ros_to_core(&self, now: Instant, stamp_ns: i64) -> f64 {
        if self.use_sim_time {
            return stamp_ns as f64 * 1e-9;
        }
        self.steady_s(now) - (super::system_time_ns() - stamp_ns) as f64 * 1e-9
    }

    /// The core took the state sampled at `sample_ns` (system time: its header stamp or its
    /// source timestamp, [`StateTime::sample_ns`]).
    pub fn state_taken(&mut self, sample_ns: Option<i64>) {
        self.latency.state_source_ns = sample_ns;
    }

    /// The age of the state in use: from its header stamp or the writer's source timestamp
    /// where known (same host clock), else `fallback_s` (the core's own, from our receive
    /// time).
    pub fn state_age_s(&self, fallback_s: f64) -> f64 {
        match self.latency.state_source_ns {
            Some(ns) => ((super::system_time_ns() - ns) as f64 * 1e-9).max(0.0),
            None => fallback_s,
        }
    }

    /// Simulated time: offer a received state. Returns false for a repeat of the state already
    /// taken at the current clock (the plant saying it again), which is dropped.
    pub fn offer_sim_state(&mut self, x: Vec<f64>) -> bool {
        self.sim_state.offer(self.ros_now, x)
    }

    /// Simulated time: the pending state and its clock time, once the clock has moved past
    /// the last state taken. Hand the state back with [`Self::sim_state_used`].
    pub fn take_sim_state(&mut self) -> Option<(f64, Vec<f64>)> {
        self.sim_state.take(self.ros_now)
    }

    /// Simulated time: keep the state just taken, to know a repeat of it.
    pub fn sim_state_used(&mut self, x: Vec<f64>) {
        self.sim_state.last_x = Some(x);
    }

    /// Simulated time: a true state, offered and taken as a state is (it is published at
    /// the same instant); [`Self::take_sim_true`] gives it with its clock time.
    pub fn offer_sim_true(&mut self, x: Vec<f64>) -> bool {
        self.sim_true.offer(self.ros_now, x)
    }

    /// Simulated time: the pending true state and its clock time (see [`Self::offer_sim_true`]).
    pub fn take_sim_true(&mut self) -> Option<(f64, Vec<f64>)> {
        let taken = self.sim_true.take(self.ros_now);
        if let Some((_, x)) = &taken {
            self.sim_true.last_x = Some(x.clone());
        }
        taken
    }

    /// Wall time: the sample time of a true state received at `now`, as of a state (receive
    /// time less the state's transport latency estimate; the estimate is not updated).
    pub fn wall_true_time(&self, now: Instant) -> f64 {
        match self.ros_now {
            Some(ts) => ts,
            None => self.steady_s(now) - self.latency.estimate_s,
        }
    }
}

impl SimState {
    /// Offer a received state at ROS time `ros_now`; false for a repeat of the last one taken
    /// at the same clock (dropped).
    fn offer(&mut self, ros_now: Option<f64>, x: Vec<f64>) -> bool {
        let repeat = ros_now.is_some()
            && ros_now == self.last_clock
            && self.last_x.as_deref() == Some(x.as_slice());
        if !repeat {
            self.pending = Some(x);
        }
        !repeat
    }

    /// The pending state and its clock time, once the clock has moved past the last taken.
    fn take(&mut self, ros_now: Option<f64>) -> Option<(f64, Vec<f64>)> {
        let ts = ros_now?;
        if self.last_clock.is_some_and(|t0| ts <= t0) {
            return None;
        }
        let x = self.pending.take()?;
        self.last_clock = Some(ts);
        Some((ts, x))
    }
}

/// A ROS time in seconds as a `/clock` message (ns rounded).
pub(crate) fn clock_msg(t_s: f64) -> Clock {
    let ns = (t_s * 1e9).round() as i64;
    Clock {
        clock: super::msgs::Time {
            sec: (ns / 1_000_000_000) as i32,
            nanosec: (ns % 1_000_000_000) as u32,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sim_time_states_wait_for_their_clock_and_repeats_drop() {
        let mut c = NodeClock::new(Instant::now(), true);
        assert_eq!(c.stamp_ns(), 0, "ROS time is 0 before the first /clock");
        assert!(c.offer_sim_state(vec![1.0]));
        assert!(c.take_sim_state().is_none(), "no clock yet");
        let (t, first) = c.on_clock(&clock_msg(0.5));
        assert!(first && t == 0.5);
        let (ts, x) = c.take_sim_state().expect("its clock is here");
        assert_eq!((ts, x.as_slice()), (0.5, &[1.0][..]));
        c.sim_state_used(x);
        assert!(!c.offer_sim_state(vec![1.0]), "a repeat at the same clock");
        assert!(c.offer_sim_state(vec![2.0]));
        assert!(c.take_sim_state().is_none(), "the clock has not moved");
        c.on_clock(&clock_msg(0.51));
        assert_eq!(c.take_sim_state().map(|s| s.0), Some(0.51));
        assert_eq!(c.core_time(Instant::now()), 0.51);
        assert_eq!(c.stamp_ns(), 510_000_000);
        assert_eq!(
            c.record_times(Sent::Source(Some(7))),
            (510_000_000, 510_000_000)
        );
    }

    #[test]
    fn wall_time_states_lose_their_own_latency() {
        let start = Instant::now();
        let mut c = NodeClock::new(start, false);
        let now = start + std::time::Duration::from_secs(2);
        let st = c.wall_state_time(now, None, None);
        assert!(st.t == 2.0 && st.latency_s.is_none());
        let src = super::super::system_time_ns() - 10_000_000;
        let st = c.wall_state_time(now, Some(src), None);
        let l = st.latency_s.expect("a usable stamp");
        assert!(l > 0.0 && l < 0.05 * 0.06, "{l}");
        // its own latency, 10 ms and some (the estimate is 5% of it)
        assert!(st.t < 2.0 - 0.0099 && st.t > 2.0 - 0.011, "{}", st.t);
        // a state held up 300 ms (a stall): its own time; the estimate stays
        let src = super::super::system_time_ns() - 300_000_000;
        let st = c.wall_state_time(now, Some(src), None);
        assert!(st.latency_s.is_none());
        assert!(st.t < 2.0 - 0.299 && st.t > 2.0 - 0.31, "{}", st.t);
        assert_eq!(st.stamp_off_s, None, "late is not another clock");
        // 5 s: another clock's stamp, the receive time
        let src = super::super::system_time_ns() - 5_000_000_000;
        let st = c.wall_state_time(now, Some(src), None);
        assert_eq!(st.t, 2.0);
        assert!(
            st.stamp_off_s.is_some_and(|o| o < -4.9),
            "{:?}",
            st.stamp_off_s
        );
        // 10 s ahead: the receive time, and said
        let src = super::super::system_time_ns() + 10_000_000_000;
        let st = c.wall_state_time(now, Some(src), None);
        assert_eq!(st.t, 2.0);
        assert!(
            st.stamp_off_s.is_some_and(|o| o > 9.9),
            "{:?}",
            st.stamp_off_s
        );
        // a few milliseconds ahead (two hosts' clocks): not said
        let src = super::super::system_time_ns() + 2_000_000;
        assert_eq!(c.wall_state_time(now, Some(src), None).stamp_off_s, None);
        // before a usual latency is seen, a late stamp is not trusted either
        let mut fresh = NodeClock::new(start, false);
        let src = super::super::system_time_ns() - 300_000_000;
        assert_eq!(fresh.wall_state_time(now, Some(src), None).t, 2.0);
        assert_eq!(c.record_times(Sent::Source(Some(7))).1, 7);
        assert_eq!(c.record_times(Sent::Stamp(9)).1, 9);
    }

    #[test]
    fn a_header_stamp_is_the_sample_time() {
        let start = Instant::now();
        let mut c = NodeClock::new(start, false);
        let now = start + std::time::Duration::from_secs(2);
        let src = super::super::system_time_ns() - 1_000_000;
        c.wall_state_time(now, Some(src), None);
        // measured 20 ms before it was written: the stamp, not the source timestamp
        let stamp = super::super::system_time_ns() - 20_000_000;
        let st = c.wall_state_time(now, Some(src), Some(stamp));
        assert!(st.t < 2.0 - 0.0199 && st.t > 2.0 - 0.021, "{}", st.t);
        assert!(st.latency_s.expect("the transport's") < 0.005);
        // and the state's age runs from the stamp
        assert_eq!(st.sample_ns, Some(stamp));
        c.state_taken(st.sample_ns);
        assert!(c.state_age_s(0.0) >= 0.02, "{}", c.state_age_s(0.0));
        // a stamp on another clock (5 s old): the source timestamp's sample time, not the receive time
        let src = super::super::system_time_ns() - 10_000_000;
        let stale = super::super::system_time_ns() - 5_000_000_000;
        let st = c.wall_state_time(now, Some(src), Some(stale));
        assert!(st.t < 2.0 - 0.0099 && st.t > 2.0 - 0.011, "{}", st.t);
        assert_eq!(st.sample_ns, Some(src));
        let t = c.ros_to_core(now, super::super::system_time_ns() + 1_000_000_000);
        assert!(
            (t - 3.0).abs() < 0.01,
            "a stamp 1 s ahead is 1 s after now: {t}"
        );
    }
}
