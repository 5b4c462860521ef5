//! Real-time scheduling: the steady ticker thread and the thread policies (`SCHED_FIFO` for the
//! ticks, `SCHED_IDLE` for the recorder's writer, nice for fits), CPU pinning and locked memory.
//!
//! The three settings a real-time node takes are ros2_control_node's: `thread_priority`,
//! `cpu_affinity` and `lock_memory` ([`RtSettings`]). Each is a request the OS may refuse
//! (`CAP_SYS_NICE`, `RLIMIT_MEMLOCK`, a CPU outside the cgroup's set); a refusal is reported
//! ([`RtOutcome`]) and the node runs on with what it got, as ros2_control does.
//!
//! Knows nothing of ROS; both nodes and the recorder use it. The policies need only libc; the
//! ticker hands deadlines to a tokio event loop, so it comes with the `ros` feature.

pub mod phase;
#[cfg(feature = "ros")]
mod ticker;
#[cfg(feature = "ros")]
pub use ticker::{PhaseHandle, Ticker, TickerGroup};

/// How a node's real-time threads (the ticker's and the event loop's) run.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct RtSettings {
    /// `SCHED_FIFO` priority (1-99); 0: the normal policy.
    pub priority: i32,
    /// CPUs the threads may run on; empty: wherever the OS puts them.
    pub cpus: Vec<usize>,
    /// Lock all of the process's memory, present and future (`mlockall`), so a tick never
    /// waits on a page fault.
    pub lock_memory: bool,
}

/// What the OS granted of an [`RtSettings`] for one thread (the memory lock is process-wide):
/// `None` where nothing was asked, else the result.
#[derive(Clone, Debug, Default)]
pub struct RtOutcome {
    /// `SCHED_FIFO` at the priority asked.
    pub priority: Option<Result<(), String>>,
    /// Pinned to the CPUs asked.
    pub cpus: Option<Result<(), String>>,
    /// Memory locked.
    pub lock_memory: Option<Result<(), String>>,
}

impl RtOutcome {
    /// The refusals, as `(setting, reason)`.
    pub fn refused(&self) -> impl Iterator<Item = (&'static str, &str)> {
        [
            ("thread_priority", &self.priority),
            ("cpu_affinity", &self.cpus),
            ("lock_memory", &self.lock_memory),
        ]
        .into_iter()
        .filter_map(|(k, r)| match r {
            Some(Err(e)) => Some((k, e.as_str())),
            _ => None,
        })
    }
}

impl RtSettings {
    /// Apply the thread settings (priority, CPUs) to the calling thread. The CPUs it had
    /// before the first pinning are kept for the background threads ([`set_background`]).
    pub fn apply_to_thread(&self) -> RtOutcome {
        if !self.cpus.is_empty() {
            if let Ok(cpus) = affinity() {
                let _ = UNPINNED.set(cpus);
            }
        }
        let text = |r: Result<(), std::io::Error>| r.map_err(|e| e.to_string());
        RtOutcome {
            priority: (self.priority > 0).then(|| text(set_realtime(self.priority))),
            cpus: (!self.cpus.is_empty()).then(|| text(set_affinity(&self.cpus))),
            lock_memory: None,
        }
    }

    /// Apply everything to the calling thread and, with `lock_memory`, the process.
    pub fn apply(&self) -> RtOutcome {
        let mut out = self.apply_to_thread();
        if self.lock_memory {
            out.lock_memory = Some(lock_memory().map_err(|e| e.to_string()));
        }
        out
    }
}

/// The CPUs of the first thread pinned, before its pinning: where background work may run.
static UNPINNED: std::sync::OnceLock<Vec<usize>> = std::sync::OnceLock::new();

/// Pin the calling thread to `cpus` (`sched_setaffinity`). A CPU number beyond what the
/// kernel's set can hold, or a set with none the process may use, is refused.
pub fn set_affinity(cpus: &[usize]) -> Result<(), std::io::Error> {
    // SAFETY: an all-zero cpu_set_t is the empty set.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    let capacity = 8 * std::mem::size_of::<libc::cpu_set_t>();
    for &c in cpus {
        if c >= capacity {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!("CPU {c} is beyond the {capacity} a CPU set holds"),
            ));
        }
        // SAFETY: c < the set's capacity, checked above.
        unsafe { libc::CPU_SET(c, &mut set) };
    }
    // SAFETY: pid 0 is the calling thread; set is a valid cpu_set_t of the size given.
    let rc = unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// The CPUs the calling thread may run on.
pub fn affinity() -> Result<Vec<usize>, std::io::Error> {
    // SAFETY: an all-zero cpu_set_t is the empty set, filled in by the call.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    // SAFETY: pid 0 is the calling thread; set is a valid cpu_set_t of the size given.
    let rc =
        unsafe { libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) };
    if rc != 0 {
        return Err(std::io::Error::last_os_error());
    }
    let capacity = 8 * std::mem::size_of::<libc::cpu_set_t>();
    // SAFETY: c < the set's capacity.
    Ok((0..capacity)
        .filter(|&c| unsafe { libc::CPU_ISSET(c, &set) })
        .collect())
}

/// Lock the process's pages in memory, those mapped now and those mapped later
/// (`mlockall(MCL_CURRENT | MCL_FUTURE)`). Needs `CAP_IPC_LOCK` or a `memlock` limit above the
/// process's size (ros2_control's docs set `memlock` in `/etc/security/limits.conf`).
pub fn lock_memory() -> Result<(), std::io::Error> {
    // SAFETY: mlockall takes flags only.
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// The `SCHED_FIFO` parameter for `priority`, brought into the policy's range 1-99.
fn fifo_param(priority: i32) -> libc::sched_param {
    libc::sched_param {
        sched_priority: priority.clamp(1, 99),
    }
}

/// Ask for `SCHED_FIFO` at `priority` (1-99) for the calling thread. Needs `CAP_SYS_NICE` or an
/// `rtprio` limit (e.g. `/etc/security/limits.d`), as ros2_control's real-time threads do;
/// returns the OS error otherwise and the thread keeps its normal policy.
pub fn set_realtime(priority: i32) -> Result<(), std::io::Error> {
    let param = fifo_param(priority);
    // SAFETY: pthread_self() is the calling thread; param is a valid sched_param.
    let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::from_raw_os_error(rc))
    }
}

/// How many bytes of a thread's name the kernel keeps (`TASK_COMM_LEN` less its NUL): what
/// `/proc/self/task/*/comm` shows and [`set_realtime_named`] matches.
pub const THREAD_NAME_MAX: usize = 15;

/// Put every thread of this process whose name starts with `prefix` (at most
/// [`THREAD_NAME_MAX`] bytes) at `SCHED_FIFO` `priority` (1-99), by thread id from
/// `/proc/self/task`; returns how many. For threads a library spawns where the node cannot
/// set their policy itself, such as the middleware's event loop that delivers the loop's
/// states. The first refusal is returned (the threads before it keep the policy).
pub fn set_realtime_named(prefix: &str, priority: i32) -> Result<usize, std::io::Error> {
    debug_assert!(
        prefix.len() <= THREAD_NAME_MAX,
        "{prefix:?}: longer than a thread name"
    );
    let param = fifo_param(priority);
    let mut n = 0;
    for entry in std::fs::read_dir("/proc/self/task")? {
        let path = entry?.path();
        // a thread that ended meanwhile has no comm to read: not one of ours to set
        let Ok(name) = std::fs::read_to_string(path.join("comm")) else {
            continue;
        };
        let tid = path
            .file_name()
            .and_then(|f| f.to_str()?.parse::<libc::pid_t>().ok());
        let Some(tid) = tid.filter(|_| name.trim_end_matches('\n').starts_with(prefix)) else {
            continue;
        };
        // SAFETY: tid is a thread of this process; param is a valid sched_param.
        if unsafe { libc::sched_setscheduler(tid, libc::SCHED_FIFO, &param) } != 0 {
            return Err(std::io::Error::last_os_error());
        }
        n += 1;
    }
    Ok(n)
}

/// Run the calling thread only when a CPU is otherwise idle (`SCHED_IDLE`): any other thread
/// that wakes preempts it at once. For work that may lag but must never delay a tick, such as
/// the recorder's writer. Falls back to [`set_background`] if refused.
pub fn set_idle() {
    unpin();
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

/// Give the calling thread back the CPUs the process had before a real-time thread was pinned
/// (nothing if none was).
fn unpin() {
    if let Some(cpus) = UNPINNED.get() {
        let _ = set_affinity(cpus);
    }
}

/// Lower the calling thread's priority for background work such as fits: the normal policy
/// (a thread started by a `SCHED_FIFO` thread inherits its policy, under which nice does
/// nothing), nice 10, and the CPUs the process had before a real-time thread was pinned.
pub fn set_background() {
    set_normal();
    unpin();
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A thread found by its name gets the policy; the others keep theirs. Where the OS
    /// refuses `SCHED_FIFO` (no `CAP_SYS_NICE`, no `rtprio` limit) the error is the OS's.
    #[test]
    fn a_thread_named_by_prefix_gets_fifo_and_the_others_keep_their_policy() {
        let policy = |tid: libc::pid_t| unsafe { libc::sched_getscheduler(tid) };
        let tid = || unsafe { libc::syscall(libc::SYS_gettid) as libc::pid_t };
        let (tx, rx) = std::sync::mpsc::channel();
        let (done_tx, done_rx) = std::sync::mpsc::channel::<()>();
        let named = std::thread::Builder::new()
            .name("knr-test-rt-named-thread".into())
            .spawn(move || {
                tx.send(tid()).unwrap();
                done_rx.recv().unwrap();
            })
            .unwrap();
        let other = tid();
        let named_tid = rx.recv().unwrap();
        assert_eq!(policy(named_tid), libc::SCHED_OTHER);
        match set_realtime_named("knr-test-rt-na", 7) {
            Ok(n) => {
                assert_eq!(n, 1);
                assert_eq!(policy(named_tid), libc::SCHED_FIFO);
                let mut p = libc::sched_param { sched_priority: 0 };
                assert_eq!(unsafe { libc::sched_getparam(named_tid, &mut p) }, 0);
                assert_eq!(p.sched_priority, 7);
            }
            Err(e) => assert_eq!(e.raw_os_error(), Some(libc::EPERM), "{e}"),
        }
        assert_eq!(
            policy(other),
            libc::SCHED_OTHER,
            "the caller keeps its policy"
        );
        assert_eq!(set_realtime_named("no-such-thread", 7).unwrap(), 0);
        done_tx.send(()).unwrap();
        named.join().unwrap();
    }

    #[test]
    fn a_thread_pinned_to_one_cpu_reports_that_cpu_and_an_impossible_cpu_is_refused() {
        // a thread of its own, so the test runner's threads keep their CPUs
        std::thread::spawn(|| {
            let all = affinity().expect("affinity");
            let one = *all.last().expect("at least one CPU");
            let s = RtSettings {
                cpus: vec![one],
                ..Default::default()
            };
            let got = s.apply_to_thread();
            assert!(matches!(got.cpus, Some(Ok(()))), "{got:?}");
            assert!(got.priority.is_none() && got.lock_memory.is_none());
            assert_eq!(affinity().unwrap(), vec![one]);
            let bad = RtSettings {
                cpus: vec![1 << 20],
                ..Default::default()
            };
            let refused = bad.apply_to_thread();
            let reasons: Vec<_> = refused.refused().collect();
            assert_eq!(reasons.len(), 1, "{refused:?}");
            assert_eq!(reasons[0].0, "cpu_affinity");
            assert!(reasons[0].1.contains("beyond"), "{}", reasons[0].1);
            assert_eq!(
                affinity().unwrap(),
                vec![one],
                "a refusal leaves the pinning"
            );
        })
        .join()
        .unwrap();
    }
}
