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
    /// Start ticking every `period` from `start + period`.
    pub fn start(start: Instant, period: Duration) -> Self {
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
