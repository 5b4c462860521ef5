//! Where fits run: a bounded pool of background threads shared by every controller of a
//! process.
//!
//! Why a pool and not a thread per controller: `knr controller --instances 100` would start a
//! hundred fit threads that all wake when the hundred explorations end together, each
//! competing with the loops for two cores. The pool bounds that to a few threads (default:
//! the process's CPUs) and a queue that cannot grow past one job per controller, because a
//! controller hands out a job only when none of its own is running
//! (`OnlineController::take_fit_job`). A job waits in the queue instead; the tick never
//! waits for a fit either way.

use crate::online::{FitJob, FitOutcome};
use std::sync::{mpsc, Arc, Mutex};
use std::thread::JoinHandle;
use tokio::sync::mpsc::{unbounded_channel, UnboundedReceiver, UnboundedSender};

/// A job and where its outcome goes.
struct Task {
    job: FitJob,
    reply: UnboundedSender<FitOutcome>,
}

/// The pool's threads; they end (and are joined) when the last handle is dropped.
struct Pool {
    jobs: Option<mpsc::Sender<Task>>,
    threads: Vec<JoinHandle<()>>,
}

impl Drop for Pool {
    fn drop(&mut self) {
        // a worker finishes its job, then finds the queue closed
        self.jobs = None;
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// A handle on a pool of fit threads; clones share the same threads.
#[derive(Clone)]
pub struct FitPool(Arc<Pool>);

impl std::fmt::Debug for FitPool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FitPool")
            .field("workers", &self.workers())
            .finish()
    }
}

impl FitPool {
    /// A pool of `workers` threads (at least one) at background priority.
    pub fn new(workers: usize) -> Self {
        let (jobs, rx) = mpsc::channel::<Task>();
        let rx = Arc::new(Mutex::new(rx));
        let threads = (0..workers.max(1))
            .map(|i| {
                let rx = Arc::clone(&rx);
                std::thread::Builder::new()
                    .name(format!("knr-fit-{i}"))
                    .spawn(move || work(&rx))
                    .expect("spawn a fit thread")
            })
            .collect();
        Self(Arc::new(Pool {
            jobs: Some(jobs),
            threads,
        }))
    }

    /// The default size for `instances` controllers: one thread each, up to the CPUs the
    /// process may use.
    pub fn default_workers(instances: usize) -> usize {
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
        instances.clamp(1, cpus)
    }

    /// Threads in the pool.
    pub fn workers(&self) -> usize {
        self.0.threads.len()
    }

    /// A controller's handle on the pool and the receiver of its outcomes.
    pub(super) fn worker(&self) -> (FitWorker, UnboundedReceiver<FitOutcome>) {
        let (reply, rx) = unbounded_channel();
        let worker = FitWorker {
            pool: self.clone(),
            reply,
        };
        (worker, rx)
    }
}

/// One worker thread: take the next job, run it, send the outcome to its controller (gone
/// controllers' outcomes are dropped).
fn work(rx: &Mutex<mpsc::Receiver<Task>>) {
    crate::rt::set_background();
    loop {
        // the lock is held only while waiting for a job, never while fitting
        let task = match rx.lock() {
            Ok(rx) => rx.recv(),
            Err(_) => return,
        };
        let Ok(Task { job, reply }) = task else {
            return;
        };
        let _ = reply.send(crate::online::run_fit_job(job));
    }
}

/// A controller's way to the pool.
pub(super) struct FitWorker {
    pool: FitPool,
    reply: UnboundedSender<FitOutcome>,
}

impl FitWorker {
    /// Queue `job`; false if the pool is gone.
    pub(super) fn send(&self, job: FitJob) -> bool {
        let task = Task {
            job,
            reply: self.reply.clone(),
        };
        self.pool
            .0
            .jobs
            .as_ref()
            .is_some_and(|jobs| jobs.send(task).is_ok())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::online::OnlineController;

    /// Explore the plant of `cfg` in simulated time until a fit job is due; the job.
    fn explored(cfg: &Config) -> FitJob {
        let plant = cfg.plant.build();
        let dt = cfg.controller.dt();
        let mut oc = OnlineController::new(cfg, None).unwrap();
        let mut x = cfg.plant.initial_state.clone();
        let mut rk = crate::plant::Rk4::new(cfg.plant.n());
        for k in 0..1_000_000 {
            let t = k as f64 * dt;
            oc.on_state(t, &x).unwrap();
            let u = oc.tick(t).u.clone();
            if let Some(x0) = oc.take_reset_request() {
                x.copy_from_slice(&x0);
                oc.reset_done(t, true);
            }
            if let Some(job) = oc.take_fit_job(t) {
                return job;
            }
            rk.advance(plant.as_ref(), &mut x, &u, dt, cfg.plant.substeps);
        }
        panic!("no fit job in 1e6 ticks");
    }

    /// One thread serves several controllers, each outcome to the controller that asked, and
    /// the pool ends when its last handle goes.
    #[test]
    fn outcomes_go_to_the_controller_that_asked() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/config/van_der_pol.yaml");
        let base = Config::load(std::path::Path::new(path)).unwrap();
        let pool = FitPool::new(1);
        assert_eq!(pool.workers(), 1);
        let mut waiting = Vec::new();
        // two controllers with different data sets: their models differ
        for seed in [1, 2] {
            let mut cfg = base.clone();
            cfg.koopman.seed = seed;
            let (w, rx) = pool.worker();
            let job = explored(&cfg);
            let own = crate::online::run_fit_job(job.clone());
            assert!(w.send(job));
            waiting.push((w, rx, own));
        }
        drop(pool);
        for (w, mut rx, own) in waiting {
            let out = rx.blocking_recv().expect("an outcome");
            let a = |o: &FitOutcome| o.model.as_ref().map(|(m, _)| m.a.clone());
            assert!(a(&own).is_some(), "the fit passes its gates");
            assert_eq!(a(&out), a(&own));
            drop(w);
        }
    }
}
