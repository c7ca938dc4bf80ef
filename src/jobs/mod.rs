//! Jobs: many runs of one request executed on the [`pool::Pool`], with their
//! state, progress and results kept in memory. No HTTP here; the service maps
//! these types to responses.

pub mod pool;
mod summary;

use std::collections::HashMap;
use std::ops::ControlFlow;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, RwLock};
use std::time::{Duration, SystemTime};

use serde::{Deserialize, Serialize};
use tokio::sync::{oneshot, watch};
use uuid::Uuid;

use crate::sim::{self, Metrics, Observer, Prepared, RunStatus, SimulationResult};
use crate::spec::Limits;
use crate::sweep::{ParameterValue, PlannedRun};
use pool::{Pool, Priority, QueueFull, Task};
pub use summary::{MetricSummary, Summary};

/// Where a job is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum JobState {
    /// Accepted, no run started.
    Queued,
    /// Some runs started.
    Running,
    /// Every run finished (completed or diverged).
    Completed,
    /// A run failed unexpectedly.
    Failed,
    /// Cancelled by the client.
    Cancelled,
}

impl JobState {
    /// True for completed, failed and cancelled.
    pub fn is_final(self) -> bool {
        matches!(self, JobState::Completed | JobState::Failed | JobState::Cancelled)
    }
}

/// Runs done out of the total, and the state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Progress {
    /// Runs finished (in any way).
    pub done: usize,
    /// Runs in the job.
    pub total: usize,
    /// The job's state.
    pub state: JobState,
}

/// Where one run of a job is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum RunState {
    /// Waiting for a worker.
    Queued,
    /// On a worker.
    Running,
    /// Reached t_end.
    Completed,
    /// Stopped by divergence (a result, with metrics up to that time).
    Diverged,
    /// Stopped or skipped by cancellation.
    Cancelled,
    /// Failed unexpectedly (an internal error; the message says what).
    Failed,
}

impl RunState {
    /// The state's name as it appears in JSON.
    pub fn as_str(self) -> &'static str {
        match self {
            RunState::Queued => "queued",
            RunState::Running => "running",
            RunState::Completed => "completed",
            RunState::Diverged => "diverged",
            RunState::Cancelled => "cancelled",
            RunState::Failed => "failed",
        }
    }
}

#[derive(Debug, Clone)]
enum Slot {
    Queued,
    Running,
    Finished(Arc<SimulationResult>),
    Skipped,
    Failed(String),
}

/// One run of a job.
#[derive(Debug)]
pub struct JobRun {
    /// The parameter values of this run.
    pub parameters: Vec<ParameterValue>,
    slot: Mutex<Slot>,
}

/// One row of a job's run table.
#[derive(Debug, Clone, Serialize, Deserialize, utoipa::ToSchema)]
pub struct RunRow {
    /// Position in the job.
    pub index: usize,
    /// The parameter values used.
    pub parameters: Vec<ParameterValue>,
    /// Where the run is.
    pub state: RunState,
    /// The result's message, or why it failed.
    pub message: Option<String>,
    /// Metrics, once finished.
    pub metrics: Option<Metrics>,
}

/// A job.
#[derive(Debug)]
pub struct Job {
    /// Identifier.
    pub id: Uuid,
    /// Batch, sweep or Monte Carlo.
    pub kind: String,
    /// Submission time.
    pub created_at: SystemTime,
    runs: Vec<JobRun>,
    done: AtomicUsize,
    started: AtomicBool,
    cancelled: AtomicBool,
    failed: AtomicBool,
    progress: watch::Sender<Progress>,
}

impl Job {
    /// Runs in the job.
    pub fn total(&self) -> usize {
        self.runs.len()
    }

    /// The current state.
    pub fn state(&self) -> JobState {
        let done = self.done.load(Ordering::Acquire);
        if self.cancelled.load(Ordering::Acquire) {
            JobState::Cancelled
        } else if done == self.total() {
            if self.failed.load(Ordering::Acquire) { JobState::Failed } else { JobState::Completed }
        } else if self.started.load(Ordering::Acquire) {
            JobState::Running
        } else {
            JobState::Queued
        }
    }

    /// Runs done of total, and the state.
    pub fn progress(&self) -> Progress {
        Progress { done: self.done.load(Ordering::Acquire), total: self.total(), state: self.state() }
    }

    /// A receiver of progress updates (the current value is available at once).
    pub fn subscribe(&self) -> watch::Receiver<Progress> {
        self.progress.subscribe()
    }

    /// Asks every queued and running run to stop. Running simulations stop
    /// within a few hundred steps. Returns false when the job had already ended.
    pub fn cancel(&self) -> bool {
        if self.state().is_final() {
            return false;
        }
        self.cancelled.store(true, Ordering::Release);
        self.publish();
        true
    }

    fn publish(&self) {
        self.progress.send_replace(self.progress());
    }

    /// The table of runs (metrics only), `offset..offset + limit`.
    pub fn rows(&self, offset: usize, limit: usize) -> Vec<RunRow> {
        self.runs.iter().enumerate().skip(offset).take(limit).map(|(i, r)| row(i, r)).collect()
    }

    /// The full result of run `index`, when it has one.
    pub fn result(&self, index: usize) -> Option<Result<Arc<SimulationResult>, RunState>> {
        let run = self.runs.get(index)?;
        Some(match &*run.slot.lock().expect("run lock") {
            Slot::Finished(r) => Ok(Arc::clone(r)),
            Slot::Queued => Err(RunState::Queued),
            Slot::Running => Err(RunState::Running),
            Slot::Skipped => Err(RunState::Cancelled),
            Slot::Failed(_) => Err(RunState::Failed),
        })
    }

    /// Statistics over the finished runs.
    pub fn summary(&self) -> Summary {
        let finished: Vec<(usize, Arc<SimulationResult>)> = self
            .runs
            .iter()
            .enumerate()
            .filter_map(|(i, r)| match &*r.slot.lock().expect("run lock") {
                Slot::Finished(res) => Some((i, Arc::clone(res))),
                _ => None,
            })
            .collect();
        Summary::of(&finished)
    }
}

fn row(index: usize, run: &JobRun) -> RunRow {
    let slot = run.slot.lock().expect("run lock").clone();
    let (state, message, metrics) = match slot {
        Slot::Queued => (RunState::Queued, None, None),
        Slot::Running => (RunState::Running, None, None),
        Slot::Skipped => (RunState::Cancelled, Some("cancelled before it started".into()), None),
        Slot::Failed(m) => (RunState::Failed, Some(m), None),
        Slot::Finished(r) => {
            let state = match r.status {
                RunStatus::Completed => RunState::Completed,
                RunStatus::Diverged => RunState::Diverged,
                RunStatus::Cancelled => RunState::Cancelled,
            };
            (state, Some(r.message.clone()), Some(r.metrics.clone()))
        }
    };
    RunRow { index, parameters: run.parameters.clone(), state, message, metrics }
}

/// Counters for the service's metrics endpoint.
#[derive(Debug, Default)]
pub struct Stats {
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

/// Why a submission was refused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Refused {
    /// The queue cannot take the runs now.
    QueueFull,
}

/// Stops a run when a flag is raised.
struct CancelFlag<'a>(&'a AtomicBool);

impl Observer for CancelFlag<'_> {
    fn progress(&mut self, _: f64, _: f64) -> ControlFlow<()> {
        if self.0.load(Ordering::Relaxed) { ControlFlow::Break(()) } else { ControlFlow::Continue(()) }
    }
}

/// The jobs of one service instance, and the pool they run on.
pub struct JobManager {
    pool: Pool,
    jobs: RwLock<Index>,
    limits: Limits,
    /// Counters for metrics.
    pub stats: Arc<Stats>,
}

#[derive(Default)]
struct Index {
    by_id: HashMap<Uuid, Arc<Job>>,
    order: Vec<Arc<Job>>,
}

impl JobManager {
    /// A manager over a new pool.
    pub fn new(workers: usize, interactive_capacity: usize, batch_capacity: usize, limits: Limits) -> Self {
        Self {
            pool: Pool::new(workers, interactive_capacity, batch_capacity),
            jobs: RwLock::new(Index::default()),
            limits,
            stats: Arc::new(Stats::default()),
        }
    }

    /// The pool's (interactive waiting, batch waiting, running).
    pub fn load(&self) -> (usize, usize, usize) {
        self.pool.load()
    }

    /// Number of workers.
    pub fn workers(&self) -> usize {
        self.pool.size()
    }

    /// Waits for queued and running work, at most `timeout`.
    pub fn wait_idle(&self, timeout: Duration) -> bool {
        self.pool.wait_idle(timeout)
    }

    /// Runs one prepared (validated and built) run with interactive priority,
    /// then `finish` on the same worker (for example, encoding the response, so
    /// that all the CPU work of a request stays on the pool). The returned flag
    /// stops the run (for timeouts); the receiver yields `finish`'s value.
    pub fn run_now<T: Send + 'static>(
        &self,
        prepared: Prepared,
        finish: impl FnOnce(SimulationResult) -> T + Send + 'static,
    ) -> Result<(Arc<AtomicBool>, oneshot::Receiver<T>), Refused> {
        let (tx, rx) = oneshot::channel();
        let cancel = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&cancel);
        let stats = Arc::clone(&self.stats);
        let task: Task = Box::new(move || {
            if flag.load(Ordering::Relaxed) {
                return;
            }
            let result = sim::run(prepared, &mut CancelFlag(&flag));
            stats.record(&result);
            let _ = tx.send(finish(result));
        });
        self.pool.submit(Priority::Interactive, task).map_err(|QueueFull| Refused::QueueFull)?;
        Ok((cancel, rx))
    }

    /// Queues every run of a validated job; all or nothing.
    pub fn submit(&self, kind: &str, runs: Vec<PlannedRun>) -> Result<Arc<Job>, Refused> {
        let total = runs.len();
        let (progress, _) = watch::channel(Progress { done: 0, total, state: JobState::Queued });
        let job = Arc::new(Job {
            id: Uuid::new_v4(),
            kind: kind.to_string(),
            created_at: SystemTime::now(),
            runs: runs
                .iter()
                .map(|r| JobRun { parameters: r.parameters.clone(), slot: Mutex::new(Slot::Queued) })
                .collect(),
            done: AtomicUsize::new(0),
            started: AtomicBool::new(false),
            cancelled: AtomicBool::new(false),
            failed: AtomicBool::new(false),
            progress,
        });
        let tasks: Vec<Task> = runs
            .into_iter()
            .map(|run| {
                let job = Arc::clone(&job);
                let limits = self.limits;
                let stats = Arc::clone(&self.stats);
                Box::new(move || execute(&job, run, &limits, &stats)) as Task
            })
            .collect();
        self.pool.submit_all(Priority::Batch, tasks).map_err(|QueueFull| Refused::QueueFull)?;
        let mut index = self.jobs.write().expect("jobs lock");
        index.by_id.insert(job.id, Arc::clone(&job));
        index.order.push(Arc::clone(&job));
        Ok(job)
    }

    /// The job with this id.
    pub fn get(&self, id: Uuid) -> Option<Arc<Job>> {
        self.jobs.read().expect("jobs lock").by_id.get(&id).cloned()
    }

    /// Jobs in submission order, newest first, `offset..offset + limit`, and the total count.
    pub fn list(&self, offset: usize, limit: usize) -> (Vec<Arc<Job>>, usize) {
        let index = self.jobs.read().expect("jobs lock");
        let page = index.order.iter().rev().skip(offset).take(limit).cloned().collect();
        (page, index.order.len())
    }

    /// Raises every job's cancel flag (used at shutdown when the grace period ends).
    pub fn cancel_all(&self) {
        for job in &self.jobs.read().expect("jobs lock").order {
            job.cancel();
        }
    }
}

fn execute(job: &Job, run: PlannedRun, limits: &Limits, stats: &Stats) {
    let slot = &job.runs[run.index].slot;
    if job.cancelled.load(Ordering::Acquire) {
        *slot.lock().expect("run lock") = Slot::Skipped;
    } else {
        *slot.lock().expect("run lock") = Slot::Running;
        if !job.started.swap(true, Ordering::AcqRel) {
            job.publish();
        }
        let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            sim::prepare(&run.spec, limits).map(|p| sim::run(p, &mut CancelFlag(&job.cancelled)))
        }));
        let finished = match outcome {
            Ok(Ok(result)) => {
                stats.record(&result);
                Slot::Finished(Arc::new(result))
            }
            Ok(Err(problems)) => Slot::Failed(format!("the spec was refused: {problems:?}")),
            Err(_) => Slot::Failed("the simulation panicked (a bug: please report the spec)".into()),
        };
        if matches!(finished, Slot::Failed(_)) {
            job.failed.store(true, Ordering::Release);
        }
        *slot.lock().expect("run lock") = finished;
    }
    job.done.fetch_add(1, Ordering::AcqRel);
    job.publish();
}
