//! Child processes of `knr demo`, ended by the code itself: a signal sent with `kill(2)`, a wait
//! with a deadline, and `SIGKILL` only if the deadline passes.
//!
//! Why not a shell `kill`: it costs a process per signal, its failure is invisible, and nothing
//! waits with a deadline, so a plant stuck in shutdown would hang the demo. Signalling our own
//! child by its pid is safe from pid reuse as long as we have not reaped it: until `wait`
//! returns, an exited child stays a zombie that holds its pid, and `kill` on it is a no-op.
//!
//! A [`Child`] that is dropped without being waited for (an early `?` in the demo) is ended the
//! same way, with SIGINT as from Ctrl-C, so no plant outlives the demo that started it.

use anyhow::{Context, Result};
use std::process::{Command, ExitStatus};
use std::time::{Duration, Instant};

/// How often a stopping child is polled.
const POLL: Duration = Duration::from_millis(10);

/// Grace period of a child ended by drop.
const DROP_GRACE: Duration = Duration::from_secs(5);

/// A signal that asks a knr node to shut down cleanly (both publish the safe command, flush
/// their recording and exit).
#[derive(Clone, Copy, Debug)]
pub enum Signal {
    /// `SIGINT`, as Ctrl-C sends it.
    Interrupt,
    /// `SIGTERM`, as a service manager sends it.
    Terminate,
}

impl Signal {
    fn number(self) -> libc::c_int {
        match self {
            Signal::Interrupt => libc::SIGINT,
            Signal::Terminate => libc::SIGTERM,
        }
    }
}

/// How a stopped child ended.
#[derive(Debug)]
pub struct Stopped {
    /// Its exit status.
    pub status: ExitStatus,
    /// It outlived the grace period and was killed with `SIGKILL`.
    pub killed: bool,
}

/// A running child process, ended when dropped unless waited for or stopped.
pub struct Child {
    /// For messages ("knr plant").
    name: &'static str,
    /// `None` once reaped.
    child: Option<std::process::Child>,
}

impl Child {
    /// Start `cmd`.
    pub fn spawn(name: &'static str, cmd: &mut Command) -> Result<Self> {
        let child = cmd.spawn().with_context(|| format!("starting {name}"))?;
        Ok(Child {
            name,
            child: Some(child),
        })
    }

    /// Wait for the child to exit by itself.
    pub fn wait(mut self) -> Result<ExitStatus> {
        let name = self.name;
        let mut child = self.child.take().expect("a Child is reaped only once");
        child.wait().with_context(|| format!("waiting for {name}"))
    }

    /// Send `signal`, wait up to `grace` for the child to exit, then `SIGKILL` it and wait.
    pub fn stop(mut self, signal: Signal, grace: Duration) -> Result<Stopped> {
        let name = self.name;
        let mut child = self.child.take().expect("a Child is reaped only once");
        stop(&mut child, signal, grace).with_context(|| format!("stopping {name}"))
    }
}

impl Drop for Child {
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            // as if the user had pressed Ctrl-C
            let _ = stop(&mut child, Signal::Interrupt, DROP_GRACE);
        }
    }
}

fn stop(child: &mut std::process::Child, signal: Signal, grace: Duration) -> Result<Stopped> {
    if let Some(status) = child.try_wait()? {
        return Ok(Stopped {
            status,
            killed: false,
        });
    }
    let pid = libc::pid_t::try_from(child.id()).context("pid out of range")?;
    // SAFETY: kill(2) takes plain integers; `pid` is our unreaped child (see the module doc).
    if unsafe { libc::kill(pid, signal.number()) } != 0 {
        let err = std::io::Error::last_os_error();
        // ESRCH: it is gone already (the wait below reaps it)
        if err.raw_os_error() != Some(libc::ESRCH) {
            return Err(err).context(format!("sending {signal:?}"));
        }
    }
    let deadline = Instant::now() + grace;
    while Instant::now() < deadline {
        if let Some(status) = child.try_wait()? {
            return Ok(Stopped {
                status,
                killed: false,
            });
        }
        std::thread::sleep(POLL);
    }
    // std's kill() sends SIGKILL
    child.kill()?;
    Ok(Stopped {
        status: child.wait()?,
        killed: true,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::process::ExitStatusExt;

    fn sleeper(script: &str) -> Child {
        Child::spawn("sh", Command::new("sh").args(["-c", script])).unwrap()
    }

    #[test]
    fn a_signal_ends_a_child_that_does_not_handle_it() {
        let c = sleeper("exec sleep 30");
        let begun = Instant::now();
        let s = c.stop(Signal::Terminate, Duration::from_secs(10)).unwrap();
        assert!(!s.killed);
        assert_eq!(s.status.signal(), Some(libc::SIGTERM));
        assert!(begun.elapsed() < Duration::from_secs(5));
    }

    #[test]
    fn sigkill_ends_a_child_that_ignores_the_signal() {
        // the ignored SIGINT is inherited by the sleep the shell becomes
        let c = sleeper("trap '' INT; exec sleep 30");
        std::thread::sleep(Duration::from_millis(200));
        let s = c
            .stop(Signal::Interrupt, Duration::from_millis(300))
            .unwrap();
        assert!(s.killed);
        assert_eq!(s.status.signal(), Some(libc::SIGKILL));
    }

    #[test]
    fn an_exited_child_is_only_reaped() {
        let c = sleeper("exit 3");
        std::thread::sleep(Duration::from_millis(200));
        let s = c.stop(Signal::Terminate, Duration::from_secs(1)).unwrap();
        assert!(!s.killed);
        assert_eq!(s.status.code(), Some(3));
    }
}
