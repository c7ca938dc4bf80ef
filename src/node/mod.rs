//! A node: a job store, the pool that runs simulations, the worker that claims
//! runs from the store, and the driver of tunes and leagues, started and stopped
//! in one place. `torquelab serve` puts the HTTP API in front of one
//! (`http::AppState`), `torquelab worker` runs one on the shared queue with no
//! API (the CLI's `worker.rs`), and the CLI's local `sweep`, `tune` and `league`
//! run on one in memory ([`Node::local`]). Nothing here is HTTP.
//!
//! Stopping: [`Node::begin_stop`] tells the worker to stop claiming and the
//! driver to stop between two of its store calls; [`Node::finish`] waits for
//! them. On a durable store the worker finishes or releases what it holds
//! within its grace period (the next start runs the rest); a store in memory has
//! no next start, so once the grace period is over its unfinished jobs are cancelled.

use std::future::Future;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::sync::watch;
use tokio::task::JoinHandle;

use crate::jobs::store::JobStore;
use crate::jobs::worker::{self, WorkerConfig, WorkerStats};
use crate::jobs::{Executor, JobLimits, Jobs, StoreError};
use crate::spec::Limits;
use crate::store::SqliteStore;

/// How a node is set up.
#[derive(Debug, Clone)]
pub struct NodeConfig {
    /// Simulation threads of the pool.
    pub threads: usize,
    /// Synchronous runs waiting for a thread before more are refused (0 on a node without an API).
    pub max_queued_sync: usize,
    /// The limits runs are accepted under.
    pub limits: Limits,
    /// How long an ended job is kept, seconds (None: until deleted).
    pub result_ttl_s: Option<f64>,
    /// Runs queued across the store before a submission is refused.
    pub max_queued_runs: usize,
    /// What one job may plan and cost.
    pub job_limits: JobLimits,
    /// The worker's claims and grace period; None: this node runs no job's runs (`--api-only`).
    pub worker: Option<WorkerConfig>,
    /// Whether this node drives tunes and leagues (their drivers agree across nodes).
    pub drive_tunes: bool,
    /// The worker's name in the store's leases.
    pub name: String,
    /// Where studies' tables are kept, and the runs above which a sweep is a study; None: this
    /// node plans no studies (sweeps of any size run run by run, up to `job_limits.max_runs`).
    pub studies: Option<(crate::results::ResultsStore, usize)>,
}

/// Sweeps and Monte Carlo studies of more runs than this are studies by default (the largest
/// job planned run by run before studies existed).
pub const STUDY_ABOVE_RUNS: usize = 20_000;

/// The tasks a node runs on its runtime.
#[derive(Default)]
struct Tasks {
    worker: Option<JoinHandle<()>>,
    shard_worker: Option<JoinHandle<()>>,
    driver: Option<JoinHandle<()>>,
}

/// A running node. Dropping it stops its tasks as [`Node::begin_stop`] does, without waiting.
pub struct Node {
    /// The job layer on this node's store: submit, look up, cancel.
    pub jobs: Jobs,
    /// The pool (synchronous runs, and the job runs this node's worker claims).
    pub executor: Arc<Executor>,
    /// What this node's worker has done.
    pub worker_stats: Arc<WorkerStats>,
    /// The worker's grace period at a stop, seconds.
    grace_period_s: f64,
    stop: watch::Sender<bool>,
    tasks: Mutex<Tasks>,
}

impl Node {
    /// Starts a node on `store`. Within a Tokio runtime its worker (unless `config.worker` is
    /// None) and its driver of tunes (if `config.drive_tunes`) start on it; outside one (the
    /// OpenAPI document is built without a runtime) it has a pool and no tasks.
    pub fn start(store: Arc<dyn JobStore>, config: NodeConfig) -> Self {
        let executor = Arc::new(Executor::new(config.threads, config.max_queued_sync));
        let mut jobs =
            Jobs::new(Arc::clone(&store), config.limits, config.result_ttl_s, config.max_queued_runs)
                .with_job_limits(config.job_limits);
        if let Some((results, above_runs)) = config.studies.clone() {
            jobs = jobs.with_studies(results, above_runs);
        }
        let (stop, _) = watch::channel(false);
        let grace_period_s = config.worker.as_ref().and_then(|w| w.grace_period_s).unwrap_or(0.0);
        let node = Self {
            jobs,
            executor,
            worker_stats: Arc::default(),
            grace_period_s,
            stop,
            tasks: Mutex::new(Tasks::default()),
        };
        if tokio::runtime::Handle::try_current().is_err() {
            return node;
        }
        let mut tasks = Tasks::default();
        if config.drive_tunes {
            tasks.driver = Some(node.jobs.drive_tunes(node.stopping()));
        }
        if let Some(mut claims) = config.worker {
            // On a store in memory the worker never releases runs (there is no next start):
            // `finish` cancels the unfinished jobs when the grace period ends.
            if store.is_ephemeral() {
                claims.grace_period_s = None;
            }
            if let Some((results, _)) = config.studies.clone() {
                let (store, executor, stop) =
                    (Arc::clone(&store), Arc::clone(&node.executor), node.stopping());
                let name = config.name.clone();
                tasks.shard_worker = Some(tokio::spawn(async move {
                    crate::jobs::study_worker::work_shards(store, results, executor, name, claims, stop).await
                }));
            }
            let (executor, stats, stop) =
                (Arc::clone(&node.executor), Arc::clone(&node.worker_stats), node.stopping());
            let name = config.name;
            tasks.worker =
                Some(tokio::spawn(
                    async move { worker::work(store, executor, &name, claims, stats, stop).await },
                ));
        }
        *node.tasks.lock().expect("tasks lock") = tasks;
        node
    }

    /// A node in this process on a store in memory, with `threads` simulation threads, a
    /// worker and a driver of tunes: what the CLI's local `sweep`, `tune` and `league` run on.
    pub fn local(threads: usize, limits: Limits) -> Result<Self, StoreError> {
        let store = Arc::new(SqliteStore::in_memory()?);
        let claims = WorkerConfig { lease_s: 30.0, chunk: 4, poll_s: 0.25, grace_period_s: Some(0.0) };
        Ok(Self::start(
            store,
            NodeConfig {
                threads,
                max_queued_sync: 1,
                limits,
                result_ttl_s: None,
                max_queued_runs: usize::MAX,
                job_limits: JobLimits::default(),
                worker: Some(claims),
                drive_tunes: true,
                name: "local".into(),
                studies: Some((crate::results::ResultsStore::in_memory(), STUDY_ABOVE_RUNS)),
            },
        ))
    }

    /// Resolves once the node's stop has begun (or the node is gone).
    pub fn stopping(&self) -> impl Future<Output = ()> + Send + 'static + use<> {
        let mut stopped = self.stop.subscribe();
        async move {
            let _ = stopped.wait_for(|stopping| *stopping).await;
        }
    }

    /// Follows the node's stop (true once it has begun), for observers such as a readiness probe.
    pub fn watch_stop(&self) -> watch::Receiver<bool> {
        self.stop.subscribe()
    }

    /// True once the node's stop has begun.
    pub fn is_stopping(&self) -> bool {
        *self.stop.borrow()
    }

    /// Tells the worker to stop claiming and the driver to stop.
    pub fn begin_stop(&self) {
        self.stop.send_replace(true);
    }

    /// Waits for the worker and the driver after [`Node::begin_stop`]: on a durable store the
    /// worker finishes or releases its runs within its grace period; on a store in memory the
    /// unfinished jobs are cancelled once the grace period is over.
    pub async fn finish(&self) {
        let tasks = std::mem::take(&mut *self.tasks.lock().expect("tasks lock"));
        if let Some(shard_worker) = tasks.shard_worker {
            let _ = shard_worker.await;
        }
        if let Some(mut worker) = tasks.worker {
            if self.jobs.store().is_ephemeral() {
                let grace = Duration::from_secs_f64(self.grace_period_s.max(0.0));
                let ended = tokio::time::timeout(grace, &mut worker).await.is_ok();
                if let Err(e) = self.jobs.cancel_all().await {
                    tracing::error!("cancelling jobs at shutdown: {e}");
                }
                if !ended {
                    tracing::warn!("grace period over: the jobs still running were cancelled");
                    let _ = worker.await;
                }
            } else {
                let _ = worker.await;
            }
        }
        if let Some(driver) = tasks.driver {
            let _ = driver.await;
        }
    }

    /// Stops the node and waits for its tasks.
    pub async fn shutdown(self) {
        self.begin_stop();
        self.finish().await;
    }
}

impl Drop for Node {
    fn drop(&mut self) {
        self.stop.send_replace(true);
    }
}

/// Opens a node's own SQLite job database at `path` (recovering from a crash), or one in
/// memory when `path` is None. Jobs stored by a version that kept no run specs are planned
/// again, once, under `limits` and `max_runs`.
pub fn open_sqlite(
    path: Option<&std::path::Path>,
    limits: Limits,
    max_runs: usize,
) -> Result<SqliteStore, StoreError> {
    let Some(path) = path else { return SqliteStore::in_memory() };
    let replan = |request: &str| -> Option<Vec<String>> {
        let request: crate::job::JobRequest = serde_json::from_str(request).ok()?;
        let runs = crate::job::expand(&request, &limits, max_runs).ok()?;
        Some(runs.iter().map(|r| serde_json::to_string(&r.spec).expect("specs serialise")).collect())
    };
    SqliteStore::open(path, &replan)
}
