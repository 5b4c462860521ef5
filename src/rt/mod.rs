//! Real-time scheduling: the steady ticker thread and the thread policies (`SCHED_FIFO` for the
//! ticks, `SCHED_IDLE` for the recorder's writer, nice for fits).
//!
//! Knows nothing of ROS; both nodes and the recorder use it. The policies need only libc; the
//! ticker hands deadlines to a tokio event loop, so it comes with the `ros` feature.

pub mod phase;
#[cfg(feature = "ros")]
mod ticker;
#[cfg(feature = "ros")]
pub use ticker::{PhaseHandle, Ticker};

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

/// Serve every allocation of 1 MiB or more with its own mapping, returned to the system when
/// freed (glibc's `M_MMAP_THRESHOLD`; elsewhere nothing). glibc's default threshold rises to
/// the size of the largest block freed (up to 32 MiB), after which large blocks come from the
/// heap and stay resident when freed: a peer sending 8 MB messages left the controller's RSS
/// 300 MiB up after their buffers were gone. The loop never makes blocks this large, so the
/// cost (a mapping per large block) falls only on such messages.
pub fn return_large_allocations() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets a malloc tunable; called before the node's threads start.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 1 << 20);
    }
}
