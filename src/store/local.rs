//! A node in this process: a job store in memory, a pool of `workers`
//! threads, one worker claiming from the store, and the driver of tunes and
//! leagues. What `torquelab sweep`, `tune` and `league` run on without
//! `--server`, and what the tuning benchmark measures.

use std::sync::Arc;

use tokio::sync::watch;
use tokio::task::JoinHandle;

use crate::jobs::executor::Stats;
use crate::jobs::store::JobStore;
use crate::jobs::worker::{WorkerConfig, work};
use crate::jobs::{Executor, Jobs};
use crate::spec::Limits;

/// A running node in this process; [`LocalNode::shutdown`] (or dropping it) stops its worker and
/// its driver of tunes and leagues.
pub struct LocalNode {
    /// The job layer: submit, look up, cancel.
    pub jobs: Jobs,
    /// The pool's counters (time spent integrating, runs).
    pub stats: Arc<Stats>,
    stop: watch::Sender<bool>,
    worker: JoinHandle<()>,
    driver: JoinHandle<()>,
}

impl LocalNode {
    /// Starts a node on the current tokio runtime.
    pub fn start(workers: usize, limits: Limits) -> Result<Self, String> {
        let store: Arc<dyn JobStore> =
            Arc::new(super::SqliteStore::in_memory().map_err(|e| format!("an in-memory store: {e}"))?);
        let executor = Arc::new(Executor::new(workers, 1));
        let stats = Arc::clone(&executor.stats);
        let jobs = Jobs::new(Arc::clone(&store), limits, None, usize::MAX);
        let (stop, _) = watch::channel(false);
        // Resolves when the node is told to stop, or dropped.
        let stopped = |stop: &watch::Sender<bool>| {
            let mut stopped = stop.subscribe();
            async move {
                let _ = stopped.wait_for(|stopping| *stopping).await;
            }
        };
        let driver = jobs.drive_tunes(stopped(&stop));
        let config = WorkerConfig { lease_s: 30.0, chunk: 4, poll_s: 0.25, grace_period_s: Some(0.0) };
        let worker_stop = stopped(&stop);
        let worker =
            tokio::spawn(
                async move { work(store, executor, "local", config, Arc::default(), worker_stop).await },
            );
        Ok(Self { jobs, stats, stop, worker, driver })
    }

    /// Stops the worker and the driver of tunes and leagues, and waits for both.
    pub async fn shutdown(self) {
        self.stop.send_replace(true);
        let _ = self.worker.await;
        let _ = self.driver.await;
    }
}
