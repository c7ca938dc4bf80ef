//! The job rules, written once over any [`JobStore`]: idempotent submission,
//! lookups with time to live and tombstones, cancellation, summaries kept once
//! a job has ended, progress streams, what a claimed run asks of its worker,
//! and the periodic purge. The handlers see only [`Jobs`].

use std::pin::Pin;
use std::sync::Arc;
use std::time::Duration;

use futures_util::Stream;
use uuid::Uuid;

use super::store::{Claimed, ClaimedRow, Inserted, JobStore, NewJob, Work, changed};
use super::{JobInfo, Lookup, Progress, Refused, RunRow, RunState, StoreError, Submission, Summary};
use crate::sim::SimulationResult;
use crate::spec::Limits;
use crate::sweep::PlannedRun;

/// How long an event stream waits for an announced change before it reads
/// the job anyway (in case an announcement was lost).
const PROGRESS_FALLBACK: Duration = Duration::from_secs(1);

/// Claims of one run whose worker stopped before finishing it (its lease ran
/// out) after which it is recorded as failed rather than claimed again, so
/// that a run that kills its workers cannot take the service down one worker at a time.
pub const MAX_ATTEMPTS: u32 = 5;

/// A job's full result, or the state of a run that has none; None: no such run.
pub type RunResult = Option<Result<Arc<SimulationResult>, RunState>>;

/// The jobs of a service, on one store.
#[derive(Clone)]
pub struct Jobs {
    store: Arc<dyn JobStore>,
    /// The limits stored with each job (its workers apply them).
    limits: Limits,
    /// Time to live of finished jobs, seconds.
    ttl_s: Option<f64>,
    /// Most runs queued over all jobs.
    max_queued: usize,
    /// What one job may plan and cost ([`Jobs::admit`]).
    job_limits: super::admission::JobLimits,
    /// Plans of tunes read lately (planning one again validates every member).
    pub(super) tune_plans: super::tuning::PlanCache,
    /// The outcomes read so far of the tunes and leagues on shards its views replay.
    pub(super) tune_outcomes: super::tuning::OutcomeCache,
    /// Studies' merged statistics read lately.
    pub(super) study_stats: super::study::MergedStats,
    /// Where studies' shards are kept (None: this node plans no studies).
    results: Option<crate::results::ResultsStore>,
    /// Sweeps and Monte Carlo studies of more runs than this are planned as studies.
    study_above_runs: usize,
}

impl Jobs {
    /// The rules over `store`, for jobs accepted under `limits`.
    pub fn new(store: Arc<dyn JobStore>, limits: Limits, ttl_s: Option<f64>, max_queued: usize) -> Self {
        let job_limits = Default::default();
        Self {
            store,
            limits,
            ttl_s,
            max_queued,
            job_limits,
            tune_plans: Default::default(),
            tune_outcomes: Default::default(),
            study_stats: Default::default(),
            results: None,
            study_above_runs: usize::MAX,
        }
    }

    /// The same rules, planning sweeps and Monte Carlo studies of more than `above_runs` runs as
    /// studies whose shards are kept in `results` (when the store holds studies).
    pub fn with_studies(self, results: crate::results::ResultsStore, above_runs: usize) -> Self {
        Self { results: Some(results), study_above_runs: above_runs, ..self }
    }

    /// The results store and the size above which a sweep is a study, when this node plans studies.
    pub fn studies(&self) -> Option<(&crate::results::ResultsStore, usize)> {
        let results = self.results.as_ref().filter(|_| self.store.shards().is_some())?;
        Some((results, self.study_above_runs))
    }

    /// The same rules, admitting jobs under `job_limits`.
    pub fn with_job_limits(self, job_limits: super::admission::JobLimits) -> Self {
        Self { job_limits, ..self }
    }

    /// The limits each run is accepted under.
    pub fn limits(&self) -> Limits {
        self.limits
    }

    /// What one job may plan and cost.
    pub fn job_limits(&self) -> super::admission::JobLimits {
        self.job_limits
    }

    /// The store.
    pub fn store(&self) -> &Arc<dyn JobStore> {
        &self.store
    }

    /// Most runs queued over all jobs.
    pub fn max_queued(&self) -> usize {
        self.max_queued
    }

    /// True when the store answers within `patience` (the readiness probes).
    pub async fn store_answers_within(&self, patience: Duration) -> bool {
        tokio::time::timeout(patience, self.store.ping()).await.unwrap_or(false)
    }

    /// A shared store's runs queued and running over every job, read within `patience`; None on
    /// a node's own store, or when the database does not answer (logged).
    pub async fn shared_queue_counts(&self, patience: Duration) -> Option<(i64, i64)> {
        if !self.store.is_shared() {
            return None;
        }
        match tokio::time::timeout(patience, self.store.queue_counts()).await {
            Ok(Ok(counts)) => Some(counts),
            Ok(Err(e)) => {
                tracing::warn!("reading the shared queue's counts: {e}");
                None
            }
            Err(_) => {
                tracing::warn!("reading the shared queue's counts: no answer in {patience:?}");
                None
            }
        }
    }

    /// Queues a validated job, all runs or none. With an Idempotency-Key seen
    /// before: the job it created (and false) when the request is the same,
    /// refused otherwise.
    pub async fn submit(
        &self,
        submission: Submission,
        runs: Vec<PlannedRun>,
    ) -> Result<(JobInfo, bool), Refused> {
        self.submit_with(submission, runs, None).await
    }

    /// [`Jobs::submit`], of a study's record and shards instead of runs when `study` is given.
    pub async fn submit_with(
        &self,
        submission: Submission,
        runs: Vec<PlannedRun>,
        study: Option<(String, Vec<super::study::NewShard>)>,
    ) -> Result<(JobInfo, bool), Refused> {
        let refused = |e: StoreError| {
            if e.unreachable { Refused::Unreachable(e.to_string()) } else { Refused::Store(e.to_string()) }
        };
        let idempotency = submission.idempotency.as_ref().map(|(k, h)| (k.as_str(), h.as_str()));
        // Twice at most: a key taken between the lookup and the insert is looked up again.
        for _ in 0..2 {
            if let Some((key, hash)) = idempotency
                && let Some(earlier) = self.earlier(key, hash).await.map_err(refused)?
            {
                return earlier;
            }
            let job = NewJob {
                id: Uuid::new_v4(),
                kind: submission.kind,
                request: serde_json::to_string(&submission.request).expect("requests serialise"),
                runs: &runs,
                total: submission.planned_total.unwrap_or(0).max(runs.len()),
                limits: self.limits,
                ttl_s: self.ttl_s,
                idempotency,
                max_queued: self.max_queued,
                name: submission.name.as_deref(),
                labels: &submission.labels,
                estimated_cpu_s: submission.estimated_cpu_s,
                owner: submission.owner.as_ref(),
                study: study.as_ref().map(|(record, shards)| super::store::NewStudy { record, shards }),
            };
            match self.store.insert(job).await.map_err(refused)? {
                Inserted::Created(info) => return Ok((info, true)),
                Inserted::QueueFull => return Err(Refused::QueueFull),
                Inserted::OverQuota(why) => return Err(Refused::OverQuota(why)),
                Inserted::KeyTaken => continue,
            }
        }
        Err(Refused::Store("the Idempotency-Key's job vanished while it was submitted again".into()))
    }

    /// The job an earlier submission with `key` created, if it is still there.
    async fn earlier(
        &self,
        key: &str,
        hash: &str,
    ) -> Result<Option<Result<(JobInfo, bool), Refused>>, StoreError> {
        let Some((id, stored_hash)) = self.store.by_key(key).await? else { return Ok(None) };
        if stored_hash.as_deref() != Some(hash) {
            return Ok(Some(Err(Refused::KeyReused(id))));
        }
        Ok(match self.lookup(id).await? {
            Lookup::Found(info) => Some(Ok((info, false))),
            // An expired job's key is free again: remove the job now (as the
            // periodic purge would), so that the new job can take its key.
            Lookup::Expired => {
                self.store.purge().await?;
                None
            }
            Lookup::Missing => None,
        })
    }

    /// The job with this id, or whether it expired.
    pub async fn lookup(&self, id: Uuid) -> Result<Lookup<JobInfo>, StoreError> {
        Ok(match self.store.job(id).await? {
            Some(record) if record.expired => Lookup::Expired,
            Some(record) => Lookup::Found(record.info),
            None if self.store.tombstone(id).await? => Lookup::Expired,
            None => Lookup::Missing,
        })
    }

    /// Jobs newest first, `offset..offset + limit`, and the total count; with
    /// `label`, only the jobs that carry it (with that value, when one is given).
    pub async fn list(
        &self,
        offset: usize,
        limit: usize,
        label: super::store::LabelFilter,
    ) -> Result<(Vec<JobInfo>, usize), StoreError> {
        self.store.list(offset, limit, label).await
    }

    /// A job's run table, `offset..offset + limit`, and its summary: computed
    /// from the finished runs while it runs, computed once and kept when it has ended.
    pub async fn table(
        &self,
        job: &JobInfo,
        offset: usize,
        limit: usize,
    ) -> Result<(Vec<RunRow>, Summary), StoreError> {
        if let Some(study) = self.study_of(job.id).await? {
            return study.table(offset, limit).await;
        }
        let rows = self.store.rows(job.id, offset, limit).await?;
        let ended = job.progress.done == job.progress.total;
        if ended && let Some(summary) = self.store.kept_summary(job.id).await? {
            return Ok((rows, summary));
        }
        let finished = self.store.finished_metrics(job.id).await?;
        let summary = tokio::task::spawn_blocking(move || Summary::of(&finished))
            .await
            .map_err(|e| StoreError::new(format!("summarising: {e}")))?;
        if ended {
            self.store.keep_summary(job.id, &summary).await?;
        }
        Ok((rows, summary))
    }

    /// Cancels a job: queued runs are skipped at once, running ones stop within
    /// moments. The job as it is then, or None when it had already ended.
    pub async fn cancel(&self, id: Uuid) -> Result<Option<JobInfo>, StoreError> {
        if !self.store.cancel(id).await? {
            return Ok(None);
        }
        Ok(match self.lookup(id).await? {
            Lookup::Found(info) => Some(info),
            Lookup::Expired | Lookup::Missing => None,
        })
    }

    /// Cancels every unfinished job (shutdown of a store that does not outlive the process).
    pub async fn cancel_all(&self) -> Result<(), StoreError> {
        let (jobs, _) = self.store.list(0, usize::MAX, None).await?;
        for job in jobs.iter().filter(|j| j.progress.done < j.progress.total) {
            self.store.cancel(job.id).await?;
        }
        Ok(())
    }

    /// The full result of run `index` of a job.
    pub async fn result(&self, id: Uuid, index: usize) -> Result<RunResult, StoreError> {
        Ok(self.store.result(id, index).await?.map(|r| r.map(Arc::new)))
    }

    /// The job's progress now, then each change, ending with the first final
    /// state (or when the job disappears): read when the store announces a
    /// change of the job, and at least every second.
    pub fn progress(&self, id: Uuid) -> Pin<Box<dyn Stream<Item = Progress> + Send>> {
        let state = (self.clone(), self.store.changes(), None::<Progress>, false);
        Box::pin(futures_util::stream::unfold(state, move |(jobs, mut changes, last, ended)| async move {
            if ended {
                return None;
            }
            loop {
                if last.is_some() {
                    let _ = tokio::time::timeout(PROGRESS_FALLBACK, changed(&mut changes, id)).await;
                }
                let now = match jobs.lookup(id).await {
                    Ok(Lookup::Found(info)) => info.progress,
                    Ok(_) => return None,
                    Err(e) => {
                        tracing::warn!("job {id}: reading its progress: {e}");
                        tokio::time::sleep(PROGRESS_FALLBACK).await;
                        continue;
                    }
                };
                if last != Some(now) {
                    let ended = now.state.is_final();
                    return Some((now, (jobs, changes, Some(now), ended)));
                }
            }
        }))
    }

    /// Removes the jobs whose time to live has ended. Reads never do this
    /// (they answer an expired job as expired already).
    pub async fn purge_expired(&self) -> Result<(), StoreError> {
        // A study's objects go first: a purge interrupted between the two leaves rows that
        // read as expired, never rows whose objects are gone unnoticed.
        if let Some((results, _)) = self.studies() {
            let shards = self.store.shards().expect("a store of studies");
            for id in shards.expired_studies().await? {
                results.delete_job(id).await?;
            }
        }
        self.store.purge().await
    }

    /// Purges expired jobs every `every`, for as long as the runtime runs.
    pub fn purge_periodically(&self, every: Duration) {
        let jobs = self.clone();
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(every);
            tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
            loop {
                tick.tick().await;
                if let Err(e) = jobs.purge_expired().await {
                    tracing::warn!("purging expired jobs: {e}");
                }
            }
        });
    }
}

/// What a claimed run asks of its worker: skipped when its job was
/// cancelled, failed after [`MAX_ATTEMPTS`] claims that all died, else run.
pub fn work_for(row: ClaimedRow) -> Claimed {
    let work = if row.cancelled {
        Work::Skip
    } else if row.attempts > MAX_ATTEMPTS {
        Work::Broken(format!(
            "its worker stopped during each of its {MAX_ATTEMPTS} attempts (a crash, a kill or a lost \
             connection), so it is not tried again"
        ))
    } else {
        match serde_json::from_str(&row.spec) {
            Ok(spec) => Work::Run(Box::new(spec)),
            Err(e) => Work::Broken(format!("its stored spec does not parse: {e}")),
        }
    };
    Claimed { job: row.job, index: row.index, work, limits: row.limits }
}
