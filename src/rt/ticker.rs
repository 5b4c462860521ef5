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
//!
//! Several tickers can share one thread (a [`TickerGroup`]: the loops of `--instances`), each
//! with its own slot, counts and lock; the thread sleeps to the earliest of their deadlines.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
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

/// Receives deadlines; dropping it stops its ticking (and the thread, if it was the thread's
/// last ticker).
pub struct Ticker {
    shared: Arc<Shared>,
    /// Its deadlines are `origin + k period`.
    origin: Instant,
    /// The thread that serves it (its own, or shared with the tickers of a [`TickerGroup`]);
    /// held so that the thread outlives it.
    _group: TickerGroup,
}

impl Ticker {
    /// Start ticking every `period` from `start + period` on a thread of its own; the thread
    /// takes `rt`'s priority and CPUs (see [`super::RtSettings::apply_to_thread`]; a refusal
    /// leaves it as it was); with `lock` the grid follows the states reported through
    /// [`Ticker::phase`].
    pub fn start(
        start: Instant,
        period: Duration,
        rt: &super::RtSettings,
        lock: Option<PhaseLockSettings>,
    ) -> Self {
        TickerGroup::new_at(rt, start, 1).add(start, period, lock)
    }

    /// The instant its deadlines count from: they are `origin + k period` (before the phase
    /// lock moves them).
    pub fn origin(&self) -> Instant {
        self.origin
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
        // the thread lets it go at its next wake-up; the group's last handle joins the thread
        self.shared.stop.store(true, Ordering::Relaxed);
    }
}

/// One thread serving the deadlines of several tickers, so that `knr controller --instances
/// 100` wakes once a period for all of its loops instead of a hundred threads a hundred times
/// (context switches were the largest cost of a hundred loops in one process).
///
/// Tickers of a group tick in `slots` batches: the k-th ticker added gets the group's grid
/// moved by `(k mod slots) / slots` of its period, so tickers of the same period in one slot
/// share every deadline and one wake-up serves them all, while the slots spread the batches
/// over the period (a hundred loops ticking at one instant run one after the other: the last
/// one a hundred ticks late). A phase lock moves its own ticker's deadlines only. The thread
/// takes the group's real-time settings, not each ticker's.
#[derive(Clone)]
pub struct TickerGroup(Arc<Group>);

impl std::fmt::Debug for TickerGroup {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TickerGroup").finish_non_exhaustive()
    }
}

/// Loops that tick at one instant in [`TickerGroup::for_loops`]. A controller's tick with its
/// publications takes 20-60 us on this project's 2-core VM (summary `tick_compute_us` of
/// `bench_fleet.sh`), so ten in a row end within about half a millisecond of their deadline,
/// well inside the 1 ms jitter a 100 Hz loop allows, while a hundred loops wake the thread ten
/// times a period instead of a hundred.
pub const LOOPS_PER_SLOT: usize = 10;

/// The thread of a group; the last handle stops and joins it.
struct Group {
    queue: Arc<Queue>,
    thread: Option<std::thread::JoinHandle<()>>,
    /// Grids count from here.
    origin: Instant,
    /// Batches per period.
    slots: u32,
    /// Tickers added so far.
    added: std::sync::atomic::AtomicU32,
}

/// What a group's thread and its handles share.
struct Queue {
    /// Tickers added and not yet taken by the thread.
    added: Mutex<Vec<Entry>>,
    /// Wakes the thread when it has no ticker to serve.
    idle: Condvar,
    /// Set when the group's last handle drops (its tickers are gone too: each holds a handle).
    stop: AtomicBool,
    /// While set, added tickers wait ([`TickerGroup::hold`]).
    held: AtomicBool,
}

/// A ticker as its thread keeps it.
struct Entry {
    shared: Arc<Shared>,
    period: Duration,
    deadline: Instant,
}

impl Drop for Group {
    fn drop(&mut self) {
        self.queue.stop.store(true, Ordering::Relaxed);
        self.queue.idle.notify_all();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl TickerGroup {
    /// A group of `slots` batches a period (at least one) whose thread takes `rt`'s priority
    /// and CPUs (a refusal leaves it as it was).
    pub fn new(rt: &super::RtSettings, slots: u32) -> Self {
        Self::new_at(rt, Instant::now(), slots)
    }

    /// Hold the tickers added from now on until [`Self::release`]: they start at their first
    /// grid point after it, with nothing counted missed. For a process that starts many loops
    /// one after the other: the first one's deadlines would otherwise pass while the runtime
    /// thread starts the others.
    pub fn hold(&self) {
        self.0.queue.held.store(true, Ordering::Release);
    }

    /// Let the held tickers start.
    pub fn release(&self) {
        // under the queue's lock: the thread looks at `held` and waits under it
        let _added = self.0.queue.added.lock().expect("ticker queue");
        self.0.queue.held.store(false, Ordering::Release);
        self.0.queue.idle.notify_all();
    }

    /// The group of `n` loops of one process: [`LOOPS_PER_SLOT`] to a slot.
    pub fn for_loops(rt: &super::RtSettings, n: usize) -> Self {
        let slots = n.div_ceil(LOOPS_PER_SLOT).clamp(1, u32::MAX as usize);
        Self::new(rt, slots as u32)
    }

    fn new_at(rt: &super::RtSettings, origin: Instant, slots: u32) -> Self {
        let queue = Arc::new(Queue {
            added: Mutex::new(Vec::new()),
            idle: Condvar::new(),
            stop: AtomicBool::new(false),
            held: AtomicBool::new(false),
        });
        let q = queue.clone();
        let rt = rt.clone();
        let thread = std::thread::Builder::new()
            .name("knr-ticker".into())
            .spawn(move || {
                // SAFETY: prctl(PR_SET_TIMERSLACK) only changes this thread's timer slack.
                unsafe {
                    libc::prctl(libc::PR_SET_TIMERSLACK, 1u64, 0u64, 0u64, 0u64);
                }
                let _ = rt.apply_to_thread();
                serve(&q);
            })
            .expect("spawn the ticker thread");
        Self(Arc::new(Group {
            queue,
            thread: Some(thread),
            origin,
            slots: slots.max(1),
            added: Default::default(),
        }))
    }

    /// A ticker on this group's thread: a deadline every `period` on the group's grid moved
    /// to its slot, the first within two periods after `start`; with `lock` its grid follows
    /// the states reported through [`Ticker::phase`].
    pub fn add(&self, start: Instant, period: Duration, lock: Option<PhaseLockSettings>) -> Ticker {
        let k = self.0.added.fetch_add(1, Ordering::Relaxed) % self.0.slots;
        let origin = grid_origin(self.0.origin, start, period) + period * k / self.0.slots;
        let period_ns = period.as_nanos().min(i64::MAX as u128) as i64;
        let shared = Arc::new(Shared {
            slot: Mutex::new(None),
            wake: Notify::new(),
            stop: AtomicBool::new(false),
            done: AtomicBool::new(false),
            missed: AtomicU64::new(0),
            lock: lock.map(|s| Mutex::new(PhaseLock::new(period_ns, s))),
            locked: AtomicBool::new(false),
            origin,
        });
        let entry = Entry {
            shared: shared.clone(),
            period,
            deadline: origin + period,
        };
        self.0.queue.added.lock().expect("ticker queue").push(entry);
        self.0.queue.idle.notify_one();
        Ticker {
            shared,
            origin,
            _group: self.clone(),
        }
    }
}

/// The latest point of the grid `group + k period` at or before `start` (`start` itself if it
/// is before the group began).
fn grid_origin(group: Instant, start: Instant, period: Duration) -> Instant {
    let Some(since) = start.checked_duration_since(group) else {
        return start;
    };
    let p = period.as_nanos().max(1);
    let k = since.as_nanos() / p;
    group + Duration::from_nanos((k * p).min(u64::MAX as u128) as u64)
}

impl Shared {
    /// This ticker has ended: its [`Ticker::tick`] returns `None`.
    fn finish(&self) {
        self.done.store(true, Ordering::Release);
        self.wake.notify_one();
    }
}

/// The tickers a thread serves; whatever way the thread ends (also a panic), they end.
struct Served(Vec<Entry>);

impl Drop for Served {
    fn drop(&mut self) {
        for e in &self.0 {
            e.shared.finish();
        }
    }
}

/// A group's thread: sleep to the earliest deadline, hand over every deadline that is due,
/// take in added tickers and let go of dropped ones.
fn serve(q: &Queue) {
    let clock = MonotonicBase::now();
    let mut served = Served(Vec::new());
    while !q.stop.load(Ordering::Relaxed) {
        if !q.held.load(Ordering::Acquire) {
            take_added(q, &mut served.0);
        }
        served.0.retain(|e| {
            let stop = e.shared.stop.load(Ordering::Relaxed);
            if stop {
                e.shared.finish();
            }
            !stop
        });
        let Some(next) = served.0.iter().map(|e| e.deadline).min() else {
            let added = q.added.lock().expect("ticker queue");
            let waiting = added.is_empty() || q.held.load(Ordering::Acquire);
            if waiting && !q.stop.load(Ordering::Relaxed) {
                let _ = q.idle.wait_timeout(added, Duration::from_millis(100));
            }
            continue;
        };
        clock.sleep_until(next);
        let now = Instant::now();
        for e in served.0.iter_mut().filter(|e| e.deadline <= now) {
            fire(e);
        }
    }
}

/// Move the added tickers to `served`. One added while the thread slept past its first
/// deadline (a ticker of a shorter period than the others) starts at its next grid point:
/// it was not running yet, so nothing was missed.
fn take_added(q: &Queue, served: &mut Vec<Entry>) {
    let mut added = q.added.lock().expect("ticker queue");
    if added.is_empty() {
        return;
    }
    let now = Instant::now();
    for mut e in added.drain(..) {
        if e.deadline < now {
            let behind = (now - e.deadline).as_nanos() / e.period.as_nanos().max(1);
            e.deadline += e.period * (behind as u32 + 1);
        }
        served.push(e);
    }
}

/// Hand the due deadline of `e` over, then set its next one: moved by its phase lock, and
/// past the deadlines it woke too late for (skipped and counted).
fn fire(e: &mut Entry) {
    let s = &e.shared;
    if s.slot
        .lock()
        .expect("ticker slot")
        .replace(e.deadline)
        .is_some()
    {
        // the loop did not take the previous one in time: it is skipped, not queued
        s.missed.fetch_add(1, Ordering::Relaxed);
    }
    s.wake.notify_one();
    let mut deadline = s.locked_deadline(e.deadline + e.period);
    let now = Instant::now();
    if now > deadline {
        // late by more than a period: skip the missed deadlines
        let late = (now - deadline).as_secs_f64() / e.period.as_secs_f64();
        let k = late.floor() as u64 + 1;
        s.missed.fetch_add(k, Ordering::Relaxed);
        deadline += e.period * k as u32;
    }
    e.deadline = deadline;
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

    /// Tickers of one group: in the same slot they share deadlines, in the next slot they are
    /// a slot later; held ones start after the release with nothing missed; dropping one
    /// leaves the others ticking.
    #[test]
    fn a_group_ticks_its_slots_together_and_holds_until_released() {
        let rt = tokio::runtime::Builder::new_current_thread()
            .build()
            .expect("runtime");
        rt.block_on(async {
            let period = Duration::from_millis(20);
            let group = TickerGroup::new(&Default::default(), 2);
            group.hold();
            let t0 = Instant::now();
            let mut a = group.add(t0, period, None); // slot 0
            let mut b = group.add(t0 + Duration::from_millis(3), period, None); // slot 1
            let mut c = group.add(t0 + Duration::from_millis(7), period, None); // slot 0
            assert_eq!(a.origin(), c.origin(), "same slot, same grid");
            assert_eq!(
                b.origin() - a.origin(),
                period / 2,
                "the next slot half a period on"
            );
            // held for three periods: no deadline comes, none is counted missed
            std::thread::sleep(period * 3);
            assert!(a.tick().now_or_never().is_none(), "a held ticker ticked");
            let released = Instant::now();
            group.release();
            let (da, dc) = (a.tick().await.unwrap(), c.tick().await.unwrap());
            assert_eq!(da, dc, "one slot's deadlines coincide");
            assert!(da >= released, "a deadline from before the release");
            let db = b.tick().await.unwrap();
            assert!(on_grid(b.origin(), period, db), "off b's grid");
            assert_eq!([a.missed(), b.missed(), c.missed()], [0, 0, 0]);
            drop(c);
            for _ in 0..3 {
                let d = a.tick().await.expect("a still ticks");
                assert!(on_grid(a.origin(), period, d));
                b.tick().await.expect("b still ticks");
            }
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
