//! Jobs: many runs of one request executed on the [`pool::Pool`], with their
//! state and progress in memory and, with a [`Store`], everything written
//! through to SQLite and reloaded at start (queued and interrupted runs run
//! again, finished results keep their ids). [`Backend`] puts these and the
//! shared PostgreSQL queue ([`crate::cluster`]) behind one interface. No HTTP
//! here; the service maps these types to responses.

mod backend;
pub mod pool;
mod summary;
mod writer;

use std::collections::{HashMap, HashSet};
use std::ops::ControlFlow;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, RwLock};
use std::time::{Duration, SystemTime};

use serde::{Deserialize, Serialize};
use tokio::sync::{oneshot, watch};
use uuid::Uuid;

use crate::sim::{self, Metrics, Observer, Prepared, RunStatus, SimulationResult};
use crate::spec::Limits;
use crate::store::{self, NewJob, Store, StoreError, StoredJob};
use crate::sweep::{JobRequest, ParameterValue, PlannedRun};
pub use backend::{Backend, RunResult};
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
    /// The state of a job of `total` runs, `done` of them finished, some
    /// failed or not, some started or not, cancelled or not.
    pub fn of(done: usize, total: usize, failed: bool, started: bool, cancelled: bool) -> Self {
        if cancelled {
            JobState::Cancelled
        } else if done == total {
            if failed { JobState::Failed } else { JobState::Completed }
        } else if started {
            JobState::Running
        } else {
            JobState::Queued
        }
    }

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

    /// The state named `name` ([`RunState::as_str`]), if any.
    pub fn parse(name: &str) -> Option<Self> {
        [
            RunState::Queued,
            RunState::Running,
            RunState::Completed,
            RunState::Diverged,
            RunState::Cancelled,
            RunState::Failed,
        ]
        .into_iter()
        .find(|state| state.as_str() == name)
    }

    /// The status of a result recorded in this state (diverged, cancelled,
    /// or else completed).
    pub fn result_status(self) -> RunStatus {
        match self {
            RunState::Diverged => RunStatus::Diverged,
            RunState::Cancelled => RunStatus::Cancelled,
            _ => RunStatus::Completed,
        }
    }
}

impl From<RunStatus> for RunState {
    fn from(status: RunStatus) -> Self {
        match status {
            RunStatus::Completed => RunState::Completed,
            RunStatus::Diverged => RunState::Diverged,
            RunStatus::Cancelled => RunState::Cancelled,
        }
    }
}

/// How a finished run is recorded, in the SQLite store or the shared queue.
#[derive(Debug, Clone)]
pub struct Finished {
    /// completed, diverged, cancelled or failed.
    pub state: RunState,
    /// The result's message, or why it failed.
    pub message: String,
    /// Metrics as JSON, when it has a result.
    pub metrics: Option<String>,
    /// The encoded result ([`store::encode_result`]).
    pub result: Option<Vec<u8>>,
}

impl Finished {
    /// A run that ended with a result: its metrics as JSON and, when given, the result encoded.
    pub fn new(
        status: RunStatus,
        message: String,
        metrics: &Metrics,
        result: Option<&SimulationResult>,
    ) -> Self {
        Finished {
            state: status.into(),
            message,
            metrics: Some(serde_json::to_string(metrics).expect("metrics serialise")),
            result: result.map(store::encode_result),
        }
    }

    /// A run that ended without a result (skipped, or failed).
    pub fn without_result(state: RunState, message: String) -> Self {
        Finished { state, message, metrics: None, result: None }
    }
}

/// A finished run: what its table row shows, and the full result while it is
/// held in memory (with a store, results live on disk and are read on demand).
#[derive(Debug, Clone)]
struct Outcome {
    status: RunStatus,
    message: String,
    metrics: Metrics,
    result: Option<Arc<SimulationResult>>,
}

impl Outcome {
    fn state(&self) -> RunState {
        self.status.into()
    }
}

#[derive(Debug, Clone)]
enum Slot {
    Queued,
    Running,
    Finished(Box<Outcome>),
    Skipped,
    Failed(String),
}

/// The message of a run skipped by cancellation.
pub const SKIPPED: &str = "cancelled before it started";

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

/// What a job list shows of a job, from either backend.
#[derive(Debug, Clone, PartialEq)]
pub struct JobInfo {
    /// Identifier.
    pub id: Uuid,
    /// batch, sweep or monte_carlo.
    pub kind: String,
    /// Submission time, seconds since the Unix epoch.
    pub created_at: f64,
    /// State and runs done.
    pub progress: Progress,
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
    /// Where it is written through, if anywhere.
    store: Option<Arc<Store>>,
    /// The Idempotency-Key it was submitted with, and the hash of its request.
    idempotency: Option<(String, String)>,
    /// How long it is kept once finished, seconds.
    ttl_s: Option<f64>,
    /// When it expires (seconds since the epoch), once finished and with a time to live.
    expires_at: Mutex<Option<f64>>,
    /// Its summary, computed once it has ended (its runs no longer change).
    final_summary: std::sync::OnceLock<Summary>,
}

/// Seconds since the Unix epoch.
pub fn unix_now() -> f64 {
    SystemTime::now().duration_since(SystemTime::UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64())
}

impl Job {
    /// Runs in the job.
    pub fn total(&self) -> usize {
        self.runs.len()
    }

    /// The current state.
    pub fn state(&self) -> JobState {
        JobState::of(
            self.done.load(Ordering::Acquire),
            self.total(),
            self.failed.load(Ordering::Acquire),
            self.started.load(Ordering::Acquire),
            self.cancelled.load(Ordering::Acquire),
        )
    }

    /// Identifier, kind, time and progress.
    pub fn info(&self) -> JobInfo {
        JobInfo {
            id: self.id,
            kind: self.kind.clone(),
            created_at: self
                .created_at
                .duration_since(SystemTime::UNIX_EPOCH)
                .map_or(0.0, |d| d.as_secs_f64()),
            progress: self.progress(),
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
        if let Some(store) = &self.store {
            log_store(store.cancel_job(&self.id.to_string()));
        }
        self.publish();
        true
    }

    /// True once its time to live has passed.
    pub fn is_expired(&self, now: f64) -> bool {
        self.expires_at.lock().expect("expiry lock").is_some_and(|at| at <= now)
    }

    /// Called once, when the last run finishes.
    fn finished(&self) {
        let now = unix_now();
        *self.expires_at.lock().expect("expiry lock") = self.ttl_s.map(|t| now + t);
        if let Some(store) = &self.store {
            log_store(store.finish_job(&self.id.to_string(), now, self.ttl_s));
        }
    }

    fn publish(&self) {
        self.progress.send_replace(self.progress());
    }

    /// The table of runs (metrics only), `offset..offset + limit`.
    pub fn rows(&self, offset: usize, limit: usize) -> Vec<RunRow> {
        self.runs.iter().enumerate().skip(offset).take(limit).map(|(i, r)| row(i, r)).collect()
    }

    /// The full result of run `index`, when it has one (read from the store
    /// when it is not in memory).
    pub fn result(&self, index: usize) -> Option<Result<Arc<SimulationResult>, RunState>> {
        let run = self.runs.get(index)?;
        let slot = run.slot.lock().expect("run lock").clone();
        Some(match slot {
            Slot::Finished(o) => match o.result {
                Some(r) => Ok(r),
                None => self.stored_result(index).ok_or(RunState::Failed),
            },
            Slot::Queued => Err(RunState::Queued),
            Slot::Running => Err(RunState::Running),
            Slot::Skipped => Err(RunState::Cancelled),
            Slot::Failed(_) => Err(RunState::Failed),
        })
    }

    fn stored_result(&self, index: usize) -> Option<Arc<SimulationResult>> {
        let store = self.store.as_ref()?;
        let read = || -> Result<Option<SimulationResult>, StoreError> {
            let Some(blob) = store.result(&self.id.to_string(), index)? else { return Ok(None) };
            store::decode_result(&blob).map(Some)
        };
        match read() {
            Ok(r) => r.map(Arc::new),
            Err(e) => {
                tracing::error!("job {} run {index}: {e}", self.id);
                None
            }
        }
    }

    /// Statistics over the finished runs (computed once when the job has ended).
    pub fn summary(&self) -> Summary {
        if self.progress().state.is_final() && self.done.load(Ordering::Acquire) == self.total() {
            return self.final_summary.get_or_init(|| self.compute_summary()).clone();
        }
        self.compute_summary()
    }

    fn compute_summary(&self) -> Summary {
        let finished: Vec<(usize, RunStatus, Metrics)> = self
            .runs
            .iter()
            .enumerate()
            .filter_map(|(i, r)| match &*r.slot.lock().expect("run lock") {
                Slot::Finished(o) => Some((i, o.status, o.metrics.clone())),
                _ => None,
            })
            .collect();
        Summary::of(&finished)
    }
}

fn log_store<T>(outcome: Result<T, StoreError>) {
    if let Err(e) = outcome {
        tracing::error!("{e}");
    }
}

fn row(index: usize, run: &JobRun) -> RunRow {
    let slot = run.slot.lock().expect("run lock").clone();
    let (state, message, metrics) = match slot {
        Slot::Queued => (RunState::Queued, None, None),
        Slot::Running => (RunState::Running, None, None),
        Slot::Skipped => (RunState::Cancelled, Some(SKIPPED.into()), None),
        Slot::Failed(m) => (RunState::Failed, Some(m), None),
        Slot::Finished(o) => (o.state(), Some(o.message.clone()), Some(o.metrics.clone())),
    };
    RunRow { index, parameters: run.parameters.clone(), state, message, metrics }
}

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

/// Why a submission was refused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Refused {
    /// The queue cannot take the runs now.
    QueueFull,
    /// The Idempotency-Key was used before with a different request (the job it names).
    KeyReused(Uuid),
    /// The store could not record the job.
    Store(String),
    /// The store could not be reached (retry later).
    Unreachable(String),
}

/// What a submission carries besides its runs.
#[derive(Debug, Clone, Default)]
pub struct Submission {
    /// batch, sweep or monte_carlo.
    pub kind: String,
    /// The request the runs were expanded from (stored, to plan them again after a restart).
    pub request: Option<JobRequest>,
    /// The client's Idempotency-Key and a hash of its request.
    pub idempotency: Option<(String, String)>,
}

/// What looking a job up found.
pub enum Lookup<T = Arc<Job>> {
    /// The job.
    Found(T),
    /// It existed and was removed when its time to live ended.
    Expired,
    /// No such job.
    Missing,
}

/// A flag nobody raises.
static NEVER: AtomicBool = AtomicBool::new(false);

/// Stops a run when either flag is raised.
struct CancelFlag<'a>(&'a AtomicBool, &'a AtomicBool);

impl Observer for CancelFlag<'_> {
    fn progress(&mut self, _: f64, _: f64) -> ControlFlow<()> {
        if self.0.load(Ordering::Relaxed) || self.1.load(Ordering::Relaxed) {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    }
}

/// Shutdown of a durable manager: job runs not yet started stay queued in the
/// store (`draining`), and at the end of the grace period running ones are
/// stopped without recording an outcome (`interrupting`), so that the next
/// start runs them again instead of counting them as cancelled.
#[derive(Debug, Default)]
struct Shutdown {
    draining: AtomicBool,
    interrupting: AtomicBool,
}

/// The jobs of one service instance, and the pool they run on.
pub struct JobManager {
    pool: Pool,
    /// With a store: writes finished runs (dropped after the pool, so that it writes what the pool's last runs send).
    writer: Option<Arc<writer::Writer>>,
    jobs: RwLock<Index>,
    /// Held by a submission from its idempotency check to its index insert.
    submissions: Mutex<()>,
    limits: Limits,
    store: Option<Arc<Store>>,
    ttl_s: Option<f64>,
    shutdown: Arc<Shutdown>,
    /// Counters for metrics.
    pub stats: Arc<Stats>,
}

#[derive(Default)]
struct Index {
    by_id: HashMap<Uuid, Arc<Job>>,
    order: Vec<Arc<Job>>,
    by_key: HashMap<String, Arc<Job>>,
    expired: HashSet<Uuid>,
}

/// How a durable manager is set up.
pub struct Durability {
    /// The store to write through to and recover from.
    pub store: Store,
    /// Time to live of finished jobs, seconds (none: kept until deleted).
    pub ttl_s: Option<f64>,
    /// The largest job, to plan stored jobs again exactly as they were planned.
    pub max_runs: usize,
}

impl JobManager {
    /// A manager over a new pool, keeping jobs in memory only.
    pub fn new(workers: usize, interactive_capacity: usize, batch_capacity: usize, limits: Limits) -> Self {
        Self {
            pool: Pool::new(workers, interactive_capacity, batch_capacity),
            writer: None,
            jobs: RwLock::new(Index::default()),
            submissions: Mutex::new(()),
            limits,
            store: None,
            ttl_s: None,
            shutdown: Arc::new(Shutdown::default()),
            stats: Arc::new(Stats::default()),
        }
    }

    /// A manager that writes every job through to `durability.store`, after
    /// loading what it holds: finished runs keep their results, and runs that
    /// were queued or running when the last process stopped are queued again.
    pub fn durable(
        workers: usize,
        interactive_capacity: usize,
        batch_capacity: usize,
        limits: Limits,
        durability: Durability,
    ) -> Result<Self, StoreError> {
        let mut manager = Self::new(workers, interactive_capacity, batch_capacity, limits);
        let store = Arc::new(durability.store);
        store.expire(unix_now())?;
        manager.store = Some(Arc::clone(&store));
        manager.writer = Some(Arc::new(writer::Writer::new(Arc::clone(&store))));
        manager.ttl_s = durability.ttl_s;
        let mut index = Index::default();
        for id in store.expired_ids()? {
            if let Ok(id) = Uuid::parse_str(&id) {
                index.expired.insert(id);
            }
        }
        for stored in store.jobs()? {
            let limits = stored.limits.unwrap_or(manager.limits);
            let (job, planned) = manager.recover(stored, durability.max_runs)?;
            manager.pool.resubmit(Priority::Batch, manager.tasks(&job, planned, limits));
            index.insert(job);
        }
        *manager.jobs.write().expect("jobs lock") = index;
        Ok(manager)
    }

    /// A stored job back in memory, and the runs that must run again.
    fn recover(&self, stored: StoredJob, max_runs: usize) -> Result<(Arc<Job>, Vec<PlannedRun>), StoreError> {
        let bad = |what: &str, e: &dyn std::fmt::Display| {
            StoreError::new(format!("job {}: {what}: {e}", stored.id))
        };
        let id = Uuid::parse_str(&stored.id).map_err(|e| bad("its id", &e))?;
        let request: JobRequest =
            serde_json::from_str(&stored.request).map_err(|e| bad("its request", &e))?;
        // Runs are fixed at submission: each queued run runs the spec stored
        // with it. Only a job stored before specs were (an older version's
        // database) is planned again from its request.
        let replan = stored.runs.iter().any(|r| r.state == "queued" && r.spec.is_none());
        let mut planned: Vec<Option<PlannedRun>> = if replan {
            match crate::sweep::expand(&request, &self.limits, max_runs) {
                Ok(runs) => runs.into_iter().map(Some).collect(),
                Err(problems) => {
                    tracing::error!("job {id} cannot be planned again: {problems:?}");
                    vec![None; stored.runs.len()]
                }
            }
        } else {
            vec![None; stored.runs.len()]
        };
        let mut again = Vec::new();
        let mut runs = Vec::with_capacity(stored.runs.len());
        for (i, r) in stored.runs.iter().enumerate() {
            let parameters: Vec<ParameterValue> =
                serde_json::from_str(&r.parameters).map_err(|e| bad("run parameters", &e))?;
            let slot = match (r.state.as_str(), &r.metrics) {
                ("queued", _) if stored.cancelled => Slot::Skipped,
                ("queued", _) => match stored_run(i, r, &parameters, &bad)?
                    .or_else(|| planned.get_mut(i).and_then(Option::take))
                {
                    Some(run) => {
                        again.push(run);
                        Slot::Queued
                    }
                    None => Slot::Failed("could not be planned again after a restart".into()),
                },
                ("failed", _) => Slot::Failed(r.message.clone().unwrap_or_default()),
                (state, Some(metrics)) => Slot::Finished(Box::new(Outcome {
                    status: RunState::parse(state).map_or(RunStatus::Completed, RunState::result_status),
                    message: r.message.clone().unwrap_or_default(),
                    metrics: serde_json::from_str(metrics).map_err(|e| bad("run metrics", &e))?,
                    result: None,
                })),
                (_, None) => Slot::Skipped,
            };
            runs.push(JobRun { parameters, slot: Mutex::new(slot) });
        }
        let done = runs.len() - again.len();
        let created_at = SystemTime::UNIX_EPOCH + Duration::from_secs_f64(stored.created_at.max(0.0));
        let job = self.new_job(id, &stored.kind, created_at, runs, stored.idempotency);
        job.done.store(done, Ordering::Release);
        job.started.store(done > 0, Ordering::Release);
        job.cancelled.store(stored.cancelled, Ordering::Release);
        let failed = job.runs.iter().any(|r| matches!(*r.slot.lock().expect("run lock"), Slot::Failed(_)));
        job.failed.store(failed, Ordering::Release);
        *job.expires_at.lock().expect("expiry lock") = stored.expires_at;
        if done == job.total() && stored.expires_at.is_none() && self.ttl_s.is_some() {
            job.finished();
        }
        job.publish();
        Ok((job, again))
    }

    fn new_job(
        &self,
        id: Uuid,
        kind: &str,
        created_at: SystemTime,
        runs: Vec<JobRun>,
        idempotency: Option<(String, String)>,
    ) -> Arc<Job> {
        let total = runs.len();
        let (progress, _) = watch::channel(Progress { done: 0, total, state: JobState::Queued });
        Arc::new(Job {
            id,
            kind: kind.to_string(),
            created_at,
            runs,
            done: AtomicUsize::new(0),
            started: AtomicBool::new(false),
            cancelled: AtomicBool::new(false),
            failed: AtomicBool::new(false),
            progress,
            store: self.store.clone(),
            idempotency,
            ttl_s: self.ttl_s,
            expires_at: Mutex::new(None),
            final_summary: std::sync::OnceLock::new(),
        })
    }

    fn tasks(&self, job: &Arc<Job>, runs: Vec<PlannedRun>, limits: Limits) -> Vec<Task> {
        let context = Arc::new(Context {
            limits,
            stats: Arc::clone(&self.stats),
            shutdown: Arc::clone(&self.shutdown),
            writer: self.writer.clone(),
        });
        runs.into_iter()
            .map(|run| {
                let (job, context) = (Arc::clone(job), Arc::clone(&context));
                Box::new(move || execute(&job, run, &context)) as Task
            })
            .collect()
    }

    /// The pool's (interactive waiting, batch waiting, running).
    pub fn load(&self) -> (usize, usize, usize) {
        self.pool.load()
    }

    /// Number of workers.
    pub fn workers(&self) -> usize {
        self.pool.size()
    }

    /// Waits for queued and running work, and for finished runs to be written, at most `timeout`.
    pub fn wait_idle(&self, timeout: Duration) -> bool {
        let deadline = std::time::Instant::now() + timeout;
        self.pool.wait_idle(timeout) && self.writer.as_ref().is_none_or(|w| w.wait_idle(deadline))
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
            stats.runs_started.fetch_add(1, Ordering::Relaxed);
            // Only its own flag (a timeout) stops a synchronous run; shutdown waits for it.
            let result = sim::run(prepared, &mut CancelFlag(&flag, &NEVER));
            stats.record(&result);
            let _ = tx.send(finish(result));
        });
        self.pool.submit(Priority::Interactive, task).map_err(|QueueFull| Refused::QueueFull)?;
        Ok((cancel, rx))
    }

    /// Runs a job run claimed from a shared queue with batch priority, whatever
    /// the queue's length (the claimer bounds it), then `finish` with its
    /// outcome on the same worker. `stop` stops it (cancellation, lost lease, shutdown).
    pub fn run_claimed(
        &self,
        spec: crate::spec::SimulationSpec,
        limits: Limits,
        stop: Arc<AtomicBool>,
        finish: impl FnOnce(Result<SimulationResult, String>) + Send + 'static,
    ) {
        let stats = Arc::clone(&self.stats);
        let task: Task = Box::new(move || {
            stats.runs_started.fetch_add(1, Ordering::Relaxed);
            let outcome = simulate(&spec, &limits, &mut CancelFlag(&stop, &NEVER));
            if let Ok(result) = &outcome {
                stats.record(result);
            }
            finish(outcome);
        });
        self.pool.resubmit(Priority::Batch, vec![task]);
    }

    /// Queues every run of a validated job; all or nothing.
    pub fn submit(&self, kind: &str, runs: Vec<PlannedRun>) -> Result<Arc<Job>, Refused> {
        self.submit_with(Submission { kind: kind.into(), ..Submission::default() }, runs).map(|(job, _)| job)
    }

    /// Queues every run of a validated job (all or nothing), writing it to the
    /// store first. With an Idempotency-Key seen before, returns that job
    /// (and false) when the request is the same, and refuses it otherwise.
    pub fn submit_with(
        &self,
        submission: Submission,
        runs: Vec<PlannedRun>,
    ) -> Result<(Arc<Job>, bool), Refused> {
        // Submissions take turns (as on the shared queue's advisory lock), so
        // that two with one Idempotency-Key cannot both create a job; lookups
        // and lists never wait for a submission's write.
        let _turn = self.submissions.lock().expect("submission lock");
        if let Some((key, hash)) = &submission.idempotency {
            let earlier = self.jobs.read().expect("jobs lock").by_key.get(key).cloned();
            if let Some(earlier) = earlier.filter(|job| !job.is_expired(unix_now())) {
                return match &earlier.idempotency {
                    Some((_, h)) if h == hash => Ok((earlier, false)),
                    _ => Err(Refused::KeyReused(earlier.id)),
                };
            }
        }
        let slots =
            runs.iter().map(|r| JobRun { parameters: r.parameters.clone(), slot: Mutex::new(Slot::Queued) });
        let job = self.new_job(
            Uuid::new_v4(),
            &submission.kind,
            SystemTime::now(),
            slots.collect(),
            submission.idempotency,
        );
        if let Some(store) = &self.store {
            let request = serde_json::to_string(&submission.request).expect("requests serialise");
            let parameters = runs
                .iter()
                .map(|r| serde_json::to_string(&r.parameters).expect("parameters serialise"))
                .collect();
            let specs =
                runs.iter().map(|r| serde_json::to_string(&r.spec).expect("specs serialise")).collect();
            let id = job.id.to_string();
            let idempotency = job.idempotency.as_ref().map(|(k, h)| (k.as_str(), h.as_str()));
            let created_at = unix_now();
            let new = NewJob {
                id: &id,
                kind: &submission.kind,
                created_at,
                request: &request,
                parameters,
                specs,
                limits: self.limits,
                idempotency,
            };
            store.insert_job(&new).map_err(|e| Refused::Store(e.to_string()))?;
        }
        let tasks = self.tasks(&job, runs, self.limits);
        if self.pool.submit_all(Priority::Batch, tasks).is_err() {
            if let Some(store) = &self.store {
                log_store(store.delete_job(&job.id.to_string()));
            }
            return Err(Refused::QueueFull);
        }
        self.jobs.write().expect("jobs lock").insert(Arc::clone(&job));
        Ok((job, true))
    }

    /// The job with this id, if it is (still) here.
    pub fn get(&self, id: Uuid) -> Option<Arc<Job>> {
        match self.lookup(id) {
            Lookup::Found(job) => Some(job),
            Lookup::Expired | Lookup::Missing => None,
        }
    }

    /// The job with this id, or whether it expired.
    pub fn lookup(&self, id: Uuid) -> Lookup {
        let index = self.jobs.read().expect("jobs lock");
        match index.by_id.get(&id) {
            Some(job) if job.is_expired(unix_now()) => Lookup::Expired,
            Some(job) => Lookup::Found(Arc::clone(job)),
            None if index.expired.contains(&id) => Lookup::Expired,
            None => Lookup::Missing,
        }
    }

    /// Jobs in submission order, newest first, `offset..offset + limit`, and the total count.
    pub fn list(&self, offset: usize, limit: usize) -> (Vec<Arc<Job>>, usize) {
        let now = unix_now();
        let index = self.jobs.read().expect("jobs lock");
        let live = || index.order.iter().rev().filter(|job| !job.is_expired(now));
        (live().skip(offset).take(limit).cloned().collect(), live().count())
    }

    /// Removes the jobs whose time to live has ended (from memory and the
    /// store). Called by a periodic task, never by a read: until it runs, an
    /// expired job already answers as expired.
    pub fn purge_expired(&self) {
        let now = unix_now();
        if !self.jobs.read().expect("jobs lock").order.iter().any(|j| j.is_expired(now)) {
            return;
        }
        {
            let mut index = self.jobs.write().expect("jobs lock");
            let gone: Vec<Arc<Job>> = index.order.iter().filter(|j| j.is_expired(now)).cloned().collect();
            for job in gone {
                index.remove(&job);
            }
        }
        if let Some(store) = &self.store {
            log_store(store.expire(now));
        }
    }

    /// Raises every job's cancel flag.
    pub fn cancel_all(&self) {
        for job in &self.jobs.read().expect("jobs lock").order {
            job.cancel();
        }
    }

    /// Shutdown begins: with a store, job runs that have not started stay queued
    /// for the next start (running ones go on).
    pub fn drain(&self) {
        if self.store.is_some() {
            self.shutdown.draining.store(true, Ordering::Release);
        }
    }

    /// The grace period is over: with a store, running job runs stop and stay
    /// queued for the next start; in memory, every job is cancelled.
    pub fn interrupt(&self) {
        if self.store.is_some() {
            self.shutdown.interrupting.store(true, Ordering::Release);
        } else {
            self.cancel_all();
        }
    }
}

impl Index {
    fn insert(&mut self, job: Arc<Job>) {
        if let Some((key, _)) = &job.idempotency {
            self.by_key.insert(key.clone(), Arc::clone(&job));
        }
        self.by_id.insert(job.id, Arc::clone(&job));
        self.order.push(job);
    }

    fn remove(&mut self, job: &Arc<Job>) {
        self.by_id.remove(&job.id);
        self.order.retain(|j| j.id != job.id);
        if let Some((key, _)) = &job.idempotency
            && self.by_key.get(key).is_some_and(|j| j.id == job.id)
        {
            self.by_key.remove(key);
        }
        self.expired.insert(job.id);
    }
}

/// The run stored at `index` with its accepted spec, if it has one.
fn stored_run(
    index: usize,
    run: &store::StoredRun,
    parameters: &[ParameterValue],
    bad: &dyn Fn(&str, &dyn std::fmt::Display) -> StoreError,
) -> Result<Option<PlannedRun>, StoreError> {
    let Some(spec) = &run.spec else { return Ok(None) };
    let spec = serde_json::from_str(spec).map_err(|e| bad("a run's spec", &e))?;
    Ok(Some(PlannedRun { index, parameters: parameters.to_vec(), spec }))
}

/// What the store records of a finished run (encoded on the simulation
/// thread, written by the [`writer`]); None for a run that is not finished.
fn record_of(slot: &Slot) -> Option<Finished> {
    Some(match slot {
        Slot::Skipped => Finished::without_result(RunState::Cancelled, SKIPPED.into()),
        Slot::Failed(m) => Finished::without_result(RunState::Failed, m.clone()),
        Slot::Finished(o) => Finished::new(o.status, o.message.clone(), &o.metrics, o.result.as_deref()),
        Slot::Queued | Slot::Running => return None,
    })
}

/// A finished run becomes visible: its slot (without the full result when it
/// is `stored`: it is read back on demand), the job's count, its progress.
fn complete(job: &Job, index: usize, slot: Slot, stored: bool) {
    let slot = match slot {
        Slot::Finished(o) if stored => Slot::Finished(Box::new(Outcome { result: None, ..*o })),
        other => other,
    };
    *job.runs[index].slot.lock().expect("run lock") = slot;
    if job.done.fetch_add(1, Ordering::AcqRel) + 1 == job.total() {
        job.finished();
    }
    job.publish();
}

/// Hands a finished run to the writer, or makes it visible at once without a store.
fn finish(job: &Arc<Job>, index: usize, slot: Slot, writer: Option<&writer::Writer>) {
    match (writer, record_of(&slot)) {
        (Some(writer), Some(record)) => {
            writer.send(writer::Write { job: Arc::clone(job), index, slot, record })
        }
        _ => complete(job, index, slot, false),
    }
}

/// Validates, builds and runs one job run; a refused spec or a panic is the
/// failure's message (a job run was validated at submission, so either is a bug).
pub fn simulate(
    spec: &crate::spec::SimulationSpec,
    limits: &Limits,
    observer: &mut dyn Observer,
) -> Result<SimulationResult, String> {
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        sim::prepare(spec, limits).map(|p| sim::run(p, observer))
    })) {
        Ok(Ok(result)) => Ok(result),
        Ok(Err(problems)) => Err(format!("the spec was refused: {problems:?}")),
        Err(_) => Err("the simulation panicked (a bug: please report the spec)".into()),
    }
}

/// What every job run needs besides its job and spec.
struct Context {
    limits: Limits,
    stats: Arc<Stats>,
    shutdown: Arc<Shutdown>,
    writer: Option<Arc<writer::Writer>>,
}

fn execute(job: &Arc<Job>, run: PlannedRun, context: &Context) {
    let Context { limits, stats, shutdown, writer } = context;
    let writer = writer.as_deref();
    if shutdown.draining.load(Ordering::Acquire) && !job.cancelled.load(Ordering::Acquire) {
        return; // Still queued in the store: the next start runs it.
    }
    if job.cancelled.load(Ordering::Acquire) {
        return finish(job, run.index, Slot::Skipped, writer);
    }
    let slot = &job.runs[run.index].slot;
    *slot.lock().expect("run lock") = Slot::Running;
    if !job.started.swap(true, Ordering::AcqRel) {
        job.publish();
    }
    stats.runs_started.fetch_add(1, Ordering::Relaxed);
    let outcome = simulate(&run.spec, limits, &mut CancelFlag(&job.cancelled, &shutdown.interrupting));
    let interrupted = matches!(&outcome, Ok(r) if r.status == RunStatus::Cancelled)
        && shutdown.interrupting.load(Ordering::Acquire)
        && !job.cancelled.load(Ordering::Acquire);
    if interrupted {
        *slot.lock().expect("run lock") = Slot::Queued;
        return;
    }
    let finished = match outcome {
        Ok(result) => {
            stats.record(&result);
            Slot::Finished(Box::new(Outcome {
                status: result.status,
                message: result.message.clone(),
                metrics: result.metrics.clone(),
                result: Some(Arc::new(result)),
            }))
        }
        Err(message) => Slot::Failed(message),
    };
    if matches!(finished, Slot::Failed(_)) {
        job.failed.store(true, Ordering::Release);
    }
    finish(job, run.index, finished, writer);
}
