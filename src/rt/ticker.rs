//! The steady ticker: a thread of its own sleeping to absolute deadlines.
//!
//! Why a thread of its own: tokio's timer wheel has a 1 ms resolution, which shows up as up to
//! a millisecond of period jitter; a dedicated thread sleeping to absolute deadlines on the
//! monotonic clock (`clock_nanosleep` with `TIMER_ABSTIME`, timer slack 1 us) wakes within tens
//! of microseconds, and a late wake-up does not shift the deadlines after it. Each deadline is
//! handed to the node's event loop, which stays the only place that touches the controller.
//!
//! Deadlines are never bunched: the hand-over is one slot, so a deadline the loop has not taken
//! when the next one is due is replaced and counted as missed, and deadlines the ticker itself
//! woke too late for (by a whole period) are skipped and counted. After a stall the loop gets
//! the newest deadline once and then the regular grid again.
//!
//! With a phase lock ([`super::phase`]) the grid moves, a bounded step per deadline, to just
//! after the states arrive; the event loop reports each state through a [`PhaseHandle`] and
//! this thread, the only owner of the grid, asks the lock for the next shift.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::sync::Notify;

use super::phase::{Arrival, LockState, PhaseLock, PhaseLockSettings};

/// What the ticker thread and its [`Ticker`] share.
struct Shared {
    /// The newest deadline not yet taken.
    slot: Mutex<Option<Instant>>,
    /// Wakes [`Ticker::tick`] when the slot fills or the thread ends.
    wake: Notify,
    /// Set by [`Ticker`]'s drop: the thread ends at its next wake-up.
    stop: AtomicBool,
    /// Set when the thread has ended (also by a panic).
    done: AtomicBool,
    /// Deadlines skipped so far.
    missed: AtomicU64,
    /// The phase lock, when asked for: fed by the event loop, asked by the ticker thread.
    lock: Option<Mutex<PhaseLock>>,
    /// Whether the lock held at the last deadline.
    locked: AtomicBool,
    /// The instant that nanoseconds on the lock's clock count from.
    origin: Instant,
}

/// Receives deadlines; dropping it stops the thread.
pub struct Ticker {
    shared: Arc<Shared>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Ticker {
    /// Start ticking every `period` from `start + period`; the thread takes `rt`'s priority
    /// and CPUs (see [`super::RtSettings::apply_to_thread`]; a refusal leaves it as it was);
    /// with `lock` the grid follows the states reported through [`Ticker::phase`].
    pub fn start(
        start: Instant,
        period: Duration,
        rt: &super::RtSettings,
        lock: Option<PhaseLockSettings>,
    ) -> Self {
        let period_ns = period.as_nanos().min(i64::MAX as u128) as i64;
        let shared = Arc::new(Shared {
            slot: Mutex::new(None),
            wake: Notify::new(),
            stop: AtomicBool::new(false),
            done: AtomicBool::new(false),
            missed: AtomicU64::new(0),
            lock: lock.map(|s| Mutex::new(PhaseLock::new(period_ns, s))),
            locked: AtomicBool::new(false),
            origin: start,
        });
        let s = shared.clone();
        let rt = rt.clone();
        let thread = std::thread::Builder::new()
            .name("knr-ticker".into())
            .spawn(move || {
                let _done = Done(s.clone());
                // SAFETY: prctl(PR_SET_TIMERSLACK) only changes this thread's timer slack.
                unsafe {
                    libc::prctl(libc::PR_SET_TIMERSLACK, 1u64, 0u64, 0u64, 0u64);
                }
                let _ = rt.apply_to_thread();
                tick_loop(&s, start, period);
            })
            .expect("spawn the ticker thread");
        Self {
            shared,
            thread: Some(thread),
        }
    }

    /// The next deadline (the instant it was due); `None` once the thread has ended.
    pub async fn tick(&mut self) -> Option<Instant> {
        loop {
            if let Some(d) = self.shared.slot.lock().expect("ticker slot").take() {
                return Some(d);
            }
            if self.shared.done.load(Ordering::Acquire) {
                return None;
            }
            // a wake-up between the look above and here is kept as a permit
            self.shared.wake.notified().await;
        }
    }

    /// Deadlines skipped so far.
    pub fn missed(&self) -> u64 {
        self.shared.missed.load(Ordering::Relaxed)
    }

    /// Where the event loop reports states to the phase lock.
    pub fn phase(&self) -> PhaseHandle {
        PhaseHandle(self.shared.clone())
    }
}

/// The event loop's side of the phase lock (a no-op without one).
#[derive(Clone)]
pub struct PhaseHandle(Arc<Shared>);

impl PhaseHandle {
    /// A state sampled at `sampled` arrived at `arrived`.
    pub fn observe(&self, sampled: Instant, arrived: Instant) {
        if let Some(lock) = &self.0.lock {
            let a = Arrival {
                sampled_ns: self.0.ns(sampled),
                arrived_ns: self.0.ns(arrived),
            };
            lock.lock().expect("phase lock").observe(a);
        }
    }

    /// Whether the grid followed the states at the last deadline.
    pub fn locked(&self) -> bool {
        self.0.locked.load(Ordering::Relaxed)
    }
}

impl Shared {
    /// `t` in nanoseconds from the origin (negative before it).
    fn ns(&self, t: Instant) -> i64 {
        match t.checked_duration_since(self.origin) {
            Some(d) => d.as_nanos().min(i64::MAX as u128) as i64,
            None => -((self.origin - t).as_nanos().min(i64::MAX as u128) as i64),
        }
    }

    /// The next deadline moved by the phase lock (unchanged without one).
    fn locked_deadline(&self, next: Instant) -> Instant {
        let Some(lock) = &self.lock else {
            return next;
        };
        let mut lock = lock.lock().expect("phase lock");
        let shift = lock.shift(self.ns(next), self.ns(Instant::now()));
        self.locked
            .store(lock.state() == LockState::Locked, Ordering::Relaxed);
        let by = Duration::from_nanos(shift.unsigned_abs());
        if shift >= 0 {
            next + by
        } else {
            next - by
        }
    }
}

impl Drop for Ticker {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Marks the ticker thread ended when it returns or unwinds.
struct Done(Arc<Shared>);

impl Drop for Done {
    fn drop(&mut self) {
        self.0.done.store(true, Ordering::Release);
        self.0.wake.notify_one();
    }
}

/// The ticker thread's loop: sleep to each deadline, hand it over, skip what was missed.
fn tick_loop(s: &Shared, start: Instant, period: Duration) {
    let clock = MonotonicBase::now();
    let mut deadline = start + period;
    while !s.stop.load(Ordering::Relaxed) {
        clock.sleep_until(deadline);
        if s.slot
            .lock()
            .expect("ticker slot")
            .replace(deadline)
            .is_some()
        {
            // the loop did not take the previous one in time: it is skipped, not queued
            s.missed.fetch_add(1, Ordering::Relaxed);
        }
        s.wake.notify_one();
        deadline = s.locked_deadline(deadline + period);
        let now = Instant::now();
        if now > deadline {
            // late by more than a period: skip the missed deadlines
            let late = (now - deadline).as_secs_f64() / period.as_secs_f64();
            let k = late.floor() as u64 + 1;
            s.missed.fetch_add(k, Ordering::Relaxed);
            deadline += period * k as u32;
        }
    }
}

/// One reference point pairing an [`Instant`] with `CLOCK_MONOTONIC` (the clock `Instant` reads
/// on Linux), so deadlines kept as `Instant`s become absolute `timespec`s.
struct MonotonicBase {
    instant: Instant,
    ts: libc::timespec,
}

impl MonotonicBase {
    fn now() -> Self {
        let mut ts = libc::timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        // SAFETY: ts is a valid timespec to write; CLOCK_MONOTONIC always exists on Linux.
        unsafe {
            libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts);
        }
        Self {
            instant: Instant::now(),
            ts,
        }
    }

    /// `t` as an absolute `CLOCK_MONOTONIC` time; `None` if it is before the reference point.
    fn timespec(&self, t: Instant) -> Option<libc::timespec> {
        let d = t.checked_duration_since(self.instant)?;
        let nsec = self.ts.tv_nsec as u64 + d.subsec_nanos() as u64;
        Some(libc::timespec {
            tv_sec: self.ts.tv_sec
                + d.as_secs() as libc::time_t
                + (nsec / 1_000_000_000) as libc::time_t,
            tv_nsec: (nsec % 1_000_000_000) as libc::c_long,
        })
    }

    /// Sleep until `deadline` (at once if it is past), resuming after signals.
    fn sleep_until(&self, deadline: Instant) {
        let Some(ts) = self.timespec(deadline) else {
            return;
        };
        loop {
            // SAFETY: ts is a valid timespec; a null remainder is allowed with TIMER_ABSTIME.
            let rc = unsafe {
                libc::clock_nanosleep(
                    libc::CLOCK_MONOTONIC,
                    libc::TIMER_ABSTIME,
                    &ts,
                    std::ptr::null_mut(),
                )
            };
            match rc {
                0 => return,
                libc::EINTR => continue,
                _ => {
                    // not expected on Linux; sleep relatively rather than spin
                    if let Some(left) = deadline.checked_duration_since(Instant::now()) {
                        std::thread::sleep(left);
                    }
                    return;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use futures::FutureExt;

    fn on_grid(start: Instant, period: Duration, d: Instant) -> bool {
        (d - start).as_nanos().is_multiple_of(period.as_nanos())
    }

    #[test]
    fn a_stalled_consumer_gets_skips_counted_not_a_burst() {
        let rt = tokio::runtime::Builder::new_current_thread()
            .build()
            .expect("runtime");
        rt.block_on(async {
            let period = Duration::from_millis(20);
            let start = Instant::now();
            let mut ticker = Ticker::start(start, period, &Default::default(), None);
            let first = ticker.tick().await.expect("a deadline");
            // the event loop is busy for five and a half periods: five deadlines pass (the fifth
            // half a period before the loop looks; a stall of exactly five periods let the fifth
            // fall on the boundary and once, under CI load, counted only three skips)
            std::thread::sleep(period * 5 + period / 2);
            let after = ticker.tick().now_or_never().flatten();
            let after = after.expect("the newest deadline is waiting");
            assert!(
                ticker.tick().now_or_never().is_none(),
                "deadlines bunched after a stall"
            );
            assert!(ticker.missed() >= 4, "missed {}", ticker.missed());
            let mut delivered = vec![first, after];
            for _ in 0..3 {
                delivered.push(ticker.tick().await.expect("a deadline"));
            }
            for d in &delivered {
                assert!(on_grid(start, period, *d), "off the grid: {d:?}");
            }
            for w in delivered.windows(2) {
                assert!(w[1] > w[0], "deadlines not increasing: {delivered:?}");
            }
            // the stall skipped (at least) the four deadlines it covered
            assert!(after - first >= period * 5, "{:?}", after - first);
        });
    }

    #[test]
    fn absolute_deadlines_convert_through_one_reference() {
        let base = MonotonicBase::now();
        let t = base.instant + Duration::from_millis(1500);
        let ts = base.timespec(t).expect("after the reference");
        let ns = |ts: &libc::timespec| ts.tv_sec as i128 * 1_000_000_000 + ts.tv_nsec as i128;
        assert_eq!(ns(&ts) - ns(&base.ts), 1_500_000_000);
        assert!(ts.tv_nsec < 1_000_000_000);
        assert!(base
            .timespec(base.instant - Duration::from_millis(1))
            .is_none());
    }
}
