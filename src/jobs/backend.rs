//! Where jobs live: this process ([`JobManager`], in memory or SQLite) or
//! the shared PostgreSQL queue ([`Cluster`]). The service talks to jobs only
//! through this, so that every endpoint behaves the same on either.

use std::pin::Pin;
use std::sync::Arc;
use std::time::Duration;

use futures_util::Stream;
use uuid::Uuid;

use super::{JobInfo, JobManager, Lookup, Progress, Refused, RunRow, RunState, Submission, Summary};
use crate::cluster::Cluster;
use crate::sim::SimulationResult;
use crate::spec::Limits;
use crate::store::StoreError;
use crate::sweep::PlannedRun;

/// How long an event stream of a shared job waits for an announced change
/// before it reads the job anyway (in case an announcement was lost).
const SHARED_PROGRESS_FALLBACK: Duration = Duration::from_secs(1);

/// A job's full result, or the state of a run that has none; None: no such run.
pub type RunResult = Option<Result<Arc<SimulationResult>, RunState>>;

/// The jobs of a service.
#[derive(Clone)]
pub enum Backend {
    /// Jobs of this process.
    Local(Arc<JobManager>),
    /// Jobs in PostgreSQL, shared by every node.
    Shared {
        /// The database.
        cluster: Cluster,
        /// The limits stored with each job (its workers apply them).
        limits: Limits,
        /// Time to live of finished jobs, seconds.
        ttl_s: Option<f64>,
        /// Most runs queued over all jobs.
        max_queued: usize,
        /// Ids of jobs as they change ([`Cluster::changes`]).
        changes: tokio::sync::broadcast::Sender<Uuid>,
    },
}

fn joined<T>(outcome: Result<T, tokio::task::JoinError>) -> Result<T, StoreError> {
    outcome.map_err(|e| StoreError::new(format!("a blocking task failed: {e}")))
}

impl Backend {
    /// Queues a validated job; with an Idempotency-Key seen before, the job it
    /// created (and false).
    pub async fn submit(
        &self,
        submission: Submission,
        runs: Vec<PlannedRun>,
    ) -> Result<(JobInfo, bool), Refused> {
        match self {
            Backend::Local(jobs) => {
                let jobs = Arc::clone(jobs);
                tokio::task::spawn_blocking(move || jobs.submit_with(submission, runs))
                    .await
                    .map_err(|e| Refused::Store(e.to_string()))?
                    .map(|(job, created)| (job.info(), created))
            }
            Backend::Shared { cluster, limits, ttl_s, max_queued, .. } => {
                cluster.submit(&submission, &runs, limits, *ttl_s, *max_queued).await
            }
        }
    }

    /// The job with this id, or whether it expired.
    pub async fn lookup(&self, id: Uuid) -> Result<Lookup<JobInfo>, StoreError> {
        match self {
            Backend::Local(jobs) => {
                let jobs = Arc::clone(jobs);
                joined(
                    tokio::task::spawn_blocking(move || match jobs.lookup(id) {
                        Lookup::Found(job) => Lookup::Found(job.info()),
                        Lookup::Expired => Lookup::Expired,
                        Lookup::Missing => Lookup::Missing,
                    })
                    .await,
                )
            }
            Backend::Shared { cluster, .. } => cluster.lookup(id).await,
        }
    }

    /// Jobs newest first, `offset..offset + limit`, and the total count.
    pub async fn list(&self, offset: usize, limit: usize) -> Result<(Vec<JobInfo>, usize), StoreError> {
        match self {
            Backend::Local(jobs) => {
                let jobs = Arc::clone(jobs);
                joined(
                    tokio::task::spawn_blocking(move || {
                        let (page, total) = jobs.list(offset, limit);
                        (page.iter().map(|j| j.info()).collect(), total)
                    })
                    .await,
                )
            }
            Backend::Shared { cluster, .. } => cluster.list(offset, limit).await,
        }
    }

    /// A job's run table, `offset..offset + limit`, and its summary.
    pub async fn table(
        &self,
        id: Uuid,
        offset: usize,
        limit: usize,
    ) -> Result<(Vec<RunRow>, Summary), StoreError> {
        match self {
            Backend::Local(jobs) => {
                let Some(job) = jobs.get(id) else { return Ok(Default::default()) };
                joined(tokio::task::spawn_blocking(move || (job.rows(offset, limit), job.summary())).await)
            }
            Backend::Shared { cluster, .. } => {
                Ok((cluster.rows(id, offset, limit).await?, cluster.summary(id).await?))
            }
        }
    }

    /// Cancels a job; None when it had already ended (or is gone).
    pub async fn cancel(&self, id: Uuid) -> Result<Option<JobInfo>, StoreError> {
        match self {
            Backend::Local(jobs) => {
                let jobs = Arc::clone(jobs);
                // Cancelling writes through to the store.
                joined(
                    tokio::task::spawn_blocking(move || {
                        jobs.get(id).filter(|job| job.cancel()).map(|job| job.info())
                    })
                    .await,
                )
            }
            Backend::Shared { cluster, .. } => cluster.cancel(id).await,
        }
    }

    /// Removes the jobs whose time to live has ended. Reads never do this
    /// (they answer an expired job as expired already); [`Backend::purge_periodically`] does.
    pub async fn purge_expired(&self) -> Result<(), StoreError> {
        match self {
            Backend::Local(jobs) => {
                let jobs = Arc::clone(jobs);
                joined(tokio::task::spawn_blocking(move || jobs.purge_expired()).await)
            }
            Backend::Shared { cluster, .. } => cluster.expire().await,
        }
    }

    /// Purges expired jobs every `every`, for as long as the runtime runs.
    pub fn purge_periodically(&self, every: Duration) {
        let backend = self.clone();
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(every);
            tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
            loop {
                tick.tick().await;
                if let Err(e) = backend.purge_expired().await {
                    tracing::warn!("purging expired jobs: {e}");
                }
            }
        });
    }

    /// The full result of run `index` of a job.
    pub async fn result(&self, id: Uuid, index: usize) -> Result<RunResult, StoreError> {
        match self {
            Backend::Local(jobs) => {
                let Some(job) = jobs.get(id) else { return Ok(None) };
                joined(tokio::task::spawn_blocking(move || job.result(index)).await)
            }
            Backend::Shared { cluster, .. } => Ok(cluster.result(id, index).await?.map(|r| r.map(Arc::new))),
        }
    }

    /// The job's progress now, then each change, ending after a final state
    /// (or when the job disappears).
    pub fn progress(&self, id: Uuid) -> Pin<Box<dyn Stream<Item = Progress> + Send>> {
        match self {
            Backend::Local(jobs) => {
                let Some(job) = jobs.get(id) else { return Box::pin(futures_util::stream::empty()) };
                let changes = tokio_stream::wrappers::WatchStream::new(job.subscribe());
                through_final(changes)
            }
            Backend::Shared { cluster, changes, .. } => {
                let state = (cluster.clone(), changes.subscribe(), None);
                let read =
                    futures_util::stream::unfold(state, move |(cluster, mut changes, last)| async move {
                        loop {
                            if last.is_some() {
                                let _ =
                                    tokio::time::timeout(SHARED_PROGRESS_FALLBACK, changed(&mut changes, id))
                                        .await;
                            }
                            let now = match cluster.lookup(id).await {
                                Ok(Lookup::Found(info)) => info.progress,
                                Ok(_) => return None,
                                Err(e) => {
                                    tracing::warn!("job {id}: reading its progress: {e}");
                                    tokio::time::sleep(SHARED_PROGRESS_FALLBACK).await;
                                    continue;
                                }
                            };
                            if last != Some(now) {
                                return Some((now, (cluster, changes, Some(now))));
                            }
                        }
                    });
                through_final(read)
            }
        }
    }
}

/// Resolves when job `id` is announced as changed (or announcements were missed).
async fn changed(changes: &mut tokio::sync::broadcast::Receiver<Uuid>, id: Uuid) {
    use tokio::sync::broadcast::error::RecvError;
    loop {
        match changes.recv().await {
            Ok(job) if job == id => return,
            Ok(_) => {}
            Err(RecvError::Lagged(_)) => return,
            Err(RecvError::Closed) => std::future::pending().await,
        }
    }
}

/// The stream up to and including its first final state.
fn through_final(
    s: impl Stream<Item = Progress> + Send + 'static,
) -> Pin<Box<dyn Stream<Item = Progress> + Send>> {
    use futures_util::StreamExt;
    Box::pin(futures_util::stream::unfold((Box::pin(s), false), |(mut s, ended)| async move {
        if ended {
            return None;
        }
        let p = s.next().await?;
        Some((p, (s, p.state.is_final())))
    }))
}
