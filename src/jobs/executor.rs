//! The executor: the worker pool and what runs on it. Synchronous runs
//! (`POST /v1/simulations`) go to its interactive queue; job runs, claimed
//! from a store by [`super::worker`], to its batch queue. It knows nothing of
//! jobs or stores: it runs one spec until it ends or its stop flag is raised,
//! and hands the outcome on.

use std::ops::ControlFlow;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use tokio::sync::oneshot;

use super::pool::{Pool, Priority, QueueFull, Task};
use crate::sim::{self, Observer, Prepared, SimulationResult};
use crate::spec::{Limits, SimulationSpec};

/// Counters for the service's metrics endpoint.
#[derive(Debug, Default)]
pub struct Stats {
    /// Runs started on a worker, jobs and synchronous requests together.
    pub runs_started: AtomicU64,
    /// Runs finished (any status), jobs and synchronous requests together.
    pub runs_finished: AtomicU64,
    /// Integration steps taken by finished runs.
    pub steps: AtomicU64,
    /// Wall time spent integrating, in microseconds.
    pub busy_micros: AtomicU64,
}

impl Stats {
    fn record(&self, r: &SimulationResult) {
        self.runs_finished.fetch_add(1, Ordering::Relaxed);
        self.steps.fetch_add(r.steps, Ordering::Relaxed);
        self.busy_micros.fetch_add((r.wall_time_s * 1e6) as u64, Ordering::Relaxed);
    }
}

/// Stops a run when its flag is raised (looked at after every step).
pub(super) struct StopFlag<'a>(pub(super) &'a AtomicBool);

impl Observer for StopFlag<'_> {
    fn progress(&mut self, _: f64, _: f64) -> ControlFlow<()> {
        if self.stop_now() { ControlFlow::Break(()) } else { ControlFlow::Continue(()) }
    }

    fn stop_now(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }
}

/// The worker pool of a process, with its counters.
pub struct Executor {
    pool: Pool,
    /// Counters for metrics.
    pub stats: Arc<Stats>,
}

impl std::fmt::Debug for Executor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Executor").field("workers", &self.workers()).finish()
    }
}

impl Executor {
    /// `workers` threads; at most `interactive_capacity` synchronous runs wait.
    /// Job runs are bounded by what their worker claims, not here.
    pub fn new(workers: usize, interactive_capacity: usize) -> Self {
        Self { pool: Pool::new(workers, interactive_capacity, 0), stats: Arc::new(Stats::default()) }
    }

    /// Runs one prepared (validated and built) run with interactive priority,
    /// then `finish` on the same worker (for example, encoding the response, so
    /// that all the CPU work of a request stays on the pool). The returned flag
    /// stops the run (for timeouts); the receiver yields `finish`'s value.
    pub fn run_now<T: Send + 'static>(
        &self,
        prepared: Prepared,
        finish: impl FnOnce(SimulationResult) -> T + Send + 'static,
    ) -> Result<(Arc<AtomicBool>, oneshot::Receiver<T>), QueueFull> {
        let (tx, rx) = oneshot::channel();
        let cancel = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&cancel);
        let stats = Arc::clone(&self.stats);
        let task: Task = Box::new(move || {
            if flag.load(Ordering::Relaxed) {
                return;
            }
            stats.runs_started.fetch_add(1, Ordering::Relaxed);
            let result = sim::run(prepared, &mut StopFlag(&flag));
            stats.record(&result);
            let _ = tx.send(finish(result));
        });
        self.pool.submit(Priority::Interactive, task)?;
        Ok((cancel, rx))
    }

    /// Runs a job run with batch priority, whatever the queue's length (its
    /// claimer bounds it), then `finish` with its outcome on the same worker.
    /// `stop` stops it (cancellation, a lost lease, shutdown).
    pub fn run_job(
        &self,
        spec: SimulationSpec,
        limits: Limits,
        stop: Arc<AtomicBool>,
        finish: impl FnOnce(Result<SimulationResult, String>) + Send + 'static,
    ) {
        let stats = Arc::clone(&self.stats);
        let task: Task = Box::new(move || {
            stats.runs_started.fetch_add(1, Ordering::Relaxed);
            let outcome = simulate(&spec, &limits, &mut StopFlag(&stop));
            if let Ok(result) = &outcome {
                stats.record(result);
            }
            finish(outcome);
        });
        self.pool.resubmit(Priority::Batch, vec![task]);
    }

    /// Runs a task with batch priority, whatever the queue's length (its claimer bounds it): a
    /// study's shard, which runs its runs one after another on one thread.
    pub fn run_task(&self, task: Task) {
        self.pool.resubmit(Priority::Batch, vec![task]);
    }

    /// The pool's (interactive waiting, batch waiting, running).
    pub fn load(&self) -> (usize, usize, usize) {
        self.pool.load()
    }

    /// Number of worker threads.
    pub fn workers(&self) -> usize {
        self.pool.size()
    }

    /// Waits for queued and running work, at most `timeout`; true when idle.
    pub fn wait_idle(&self, timeout: Duration) -> bool {
        self.pool.wait_idle(timeout)
    }
}

/// Validates, builds and runs one job run; a refused spec or a panic is the
/// failure's message (a job run was validated at submission, so either is a bug).
pub fn simulate(
    spec: &SimulationSpec,
    limits: &Limits,
    observer: &mut dyn Observer,
) -> Result<SimulationResult, String> {
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        sim::prepare(spec, limits).map(|p| sim::run(p, observer))
    })) {
        Ok(Ok(result)) => Ok(result),
        Ok(Err(problems)) => Err(format!(
            "the spec was refused: {}",
            problems.iter().map(|p| p.to_string()).collect::<Vec<_>>().join("; ")
        )),
        Err(_) => Err("the simulation panicked (a bug: please report the spec)".into()),
    }
}
