//! A steady-clock ticker on a thread of its own.
//!
//! tokio's timer wheel has a 1 ms resolution, which shows up as up to a millisecond of period
//! jitter; a dedicated thread sleeping to absolute deadlines on the monotonic clock (with the
//! timer slack set to 1 us) wakes within tens of microseconds. Each deadline is sent to the
//! node's event loop, which stays the only place that touches the controller. Deadlines that
//! are already past by a whole period are skipped and counted, never bunched.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::mpsc;

/// Receives deadlines; dropping it stops the thread.
pub struct Ticker {
    rx: mpsc::UnboundedReceiver<Instant>,
    stop: Arc<AtomicBool>,
    missed: Arc<AtomicU64>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Ticker {
    /// Start ticking every `period` from `start + period`; with `rt_priority` > 0 the thread
    /// asks for `SCHED_FIFO` at that priority (see [`set_realtime`]).
    pub fn start(start: Instant, period: Duration, rt_priority: i32) -> Self {
        let (tx, rx) = mpsc::unbounded_channel();
        let stop = Arc::new(AtomicBool::new(false));
        let missed = Arc::new(AtomicU64::new(0));
        let (s, mi) = (stop.clone(), missed.clone());
        let thread = std::thread::Builder::new()
            .name("knr-ticker".into())
            .spawn(move || {
                // SAFETY: prctl(PR_SET_TIMERSLACK) only changes this thread's timer slack.
                unsafe {
                    libc::prctl(libc::PR_SET_TIMERSLACK, 1u64, 0u64, 0u64, 0u64);
                }
                if rt_priority > 0 {
                    let _ = set_realtime(rt_priority);
                }
                let mut deadline = start + period;
                while !s.load(Ordering::Relaxed) {
                    let now = Instant::now();
                    if now < deadline {
                        std::thread::sleep(deadline - now);
                    }
                    if tx.send(deadline).is_err() {
                        break;
                    }
                    deadline += period;
                    let now = Instant::now();
                    if now > deadline {
                        // late by more than a period: skip the missed deadlines
                        let late = (now - deadline).as_secs_f64() / period.as_secs_f64();
                        let k = late.floor() as u64 + 1;
                        mi.fetch_add(k, Ordering::Relaxed);
                        deadline += period * k as u32;
                    }
                }
            })
            .expect("spawn the ticker thread");
        Self {
            rx,
            stop,
            missed,
            thread: Some(thread),
        }
    }

    /// The next deadline (the instant it was due).
    pub async fn tick(&mut self) -> Option<Instant> {
        self.rx.recv().await
    }

    /// Deadlines skipped so far.
    pub fn missed(&self) -> u64 {
        self.missed.load(Ordering::Relaxed)
    }
}

impl Drop for Ticker {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        self.rx.close();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Ask for `SCHED_FIFO` at `priority` (1-99) for the calling thread. Needs `CAP_SYS_NICE` or an
/// `rtprio` limit (e.g. `/etc/security/limits.d`), as ros2_control's real-time threads do;
/// returns the OS error otherwise and the thread keeps its normal policy.
pub fn set_realtime(priority: i32) -> Result<(), std::io::Error> {
    let param = libc::sched_param {
        sched_priority: priority.clamp(1, 99),
    };
    // SAFETY: pthread_self() is the calling thread; param is a valid sched_param.
    let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::from_raw_os_error(rc))
    }
}

/// Run the calling thread only when a CPU is otherwise idle (`SCHED_IDLE`): any other thread
/// that wakes preempts it at once. For work that may lag but must never delay a tick, such as
/// the recorder's writer. Falls back to [`set_background`] if refused.
pub fn set_idle() {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: pthread_self() is the calling thread; param is a valid sched_param.
    let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_IDLE, &param) };
    if rc != 0 {
        set_background();
    }
}

/// Put the calling thread back on the normal policy (`SCHED_OTHER`), e.g. a recorder's writer
/// once the loop has stopped and the file must be finished soon. Best effort: without the
/// right (RLIMIT_NICE) the thread stays where it is.
pub fn set_normal() {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: pthread_self() is the calling thread; param is a valid sched_param.
    let _ = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_OTHER, &param) };
}

/// Lower the calling thread's priority (nice), for background work such as fits.
pub fn set_background() {
    // SAFETY: gettid has no preconditions; setpriority on our own thread id.
    unsafe {
        let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
        libc::setpriority(libc::PRIO_PROCESS, tid, 10);
    }
}
