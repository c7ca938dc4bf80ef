//! The job store interface: what the rules ([`super::Jobs`]) and the worker
//! ([`super::worker`]) need of a database, and nothing they decide. Two
//! implementations: [`crate::store::SqliteStore`] (a node's own database, or
//! one in memory) and [`crate::cluster::Cluster`] (PostgreSQL, shared by nodes).
//!
//! Invariants every implementation keeps (checked by
//! `tests/integration/conformance.rs` on both):
//! - a job and all its runs are inserted in one transaction, or not at all;
//!   an Idempotency-Key names at most one job;
//! - a run's outcome is written only while the run is unfinished, in the same
//!   transaction that counts it done (and, for the last run, sets the job's
//!   finish and expiry times): each run is counted once;
//! - a job reads as expired from the moment its expiry time passes, whether or
//!   not [`JobStore::purge`] has removed it; removed jobs leave a tombstone;
//! - every change of a job (inserted, a run claimed or finished, cancelled) is
//!   announced on [`JobStore::changes`] once it has committed, with what kind of
//!   change it was ([`ChangeKind`]).

use futures_util::future::BoxFuture;
use tokio::sync::broadcast;
use uuid::Uuid;

use super::{Finished, JobInfo, Owner, RunRow, RunState, StoreError, Summary};
use crate::job::JobKind;
use crate::sim::{Metrics, RunStatus, SimulationResult};
use crate::spec::{Limits, SimulationSpec};
use crate::sweep::PlannedRun;

/// What kind of change of a job was announced.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ChangeKind {
    /// The job was submitted, or runs were added to it: there is work to claim.
    Submitted,
    /// A run of it started, finished or was skipped.
    Progress,
    /// It was cancelled: the runs held of it stop.
    Cancelled,
}

impl ChangeKind {
    /// Its name in an announcement's text (PostgreSQL's payload).
    pub fn as_str(self) -> &'static str {
        match self {
            ChangeKind::Submitted => "submitted",
            ChangeKind::Progress => "progress",
            ChangeKind::Cancelled => "cancelled",
        }
    }

    /// The kind named `name` ([`ChangeKind::as_str`]).
    pub fn parse(name: &str) -> Option<Self> {
        [ChangeKind::Submitted, ChangeKind::Progress, ChangeKind::Cancelled]
            .into_iter()
            .find(|k| k.as_str() == name)
    }
}

/// One announced change of a job, once it has committed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Change {
    /// The job.
    pub job: Uuid,
    /// What changed.
    pub kind: ChangeKind,
}

/// Waiting on a store's announcements ([`JobStore::changes`]), for every part of the job layer
/// that follows jobs (event streams, the driver of tunes).
/// Resolves when job `id` is announced as changed (or announcements were missed).
pub async fn changed(changes: &mut broadcast::Receiver<Change>, id: Uuid) {
    announced(changes, |change| change.job == id).await
}

/// Resolves when a change that `wanted` picks is announced (or announcements were missed).
pub async fn announced(changes: &mut broadcast::Receiver<Change>, wanted: impl Fn(&Change) -> bool) {
    use tokio::sync::broadcast::error::RecvError;
    loop {
        match changes.recv().await {
            Ok(change) if wanted(&change) => return,
            Ok(_) => {}
            Err(RecvError::Lagged(_)) => return,
            Err(RecvError::Closed) => std::future::pending().await,
        }
    }
}

/// A job to insert, with every run's spec as accepted.
#[derive(Debug, Clone)]
pub struct NewJob<'a> {
    /// Its identifier.
    pub id: Uuid,
    /// Its kind.
    pub kind: JobKind,
    /// The request as JSON (kept for reference; runs are never planned from it again).
    pub request: String,
    /// The runs inserted now.
    pub runs: &'a [PlannedRun],
    /// Runs the job will have in all (at least `runs.len()`): a tune inserts its
    /// first generation and appends the rest ([`JobStore::append`]).
    pub total: usize,
    /// The limits the runs were accepted under, which their workers apply.
    pub limits: Limits,
    /// Time to live once finished, seconds.
    pub ttl_s: Option<f64>,
    /// The Idempotency-Key and the hash of its request.
    pub idempotency: Option<(&'a str, &'a str)>,
    /// Most runs queued over all jobs, this one included.
    pub max_queued: usize,
    /// Its name, if any.
    pub name: Option<&'a str>,
    /// Its labels.
    pub labels: &'a std::collections::BTreeMap<String, String>,
    /// Predicted CPU-seconds of all its runs.
    pub estimated_cpu_s: Option<f64>,
    /// Who submits it: its quotas are checked in the insert's transaction
    /// ([`Owner::refusal`] over the owner's unfinished jobs), so concurrent submissions
    /// cannot both pass a quota that only one fits in.
    pub owner: Option<&'a Owner>,
    /// For a study: its record and shards, stored instead of runs (`runs` is empty).
    pub study: Option<NewStudy<'a>>,
}

/// A study's part of a job to insert.
#[derive(Debug, Clone, Copy)]
pub struct NewStudy<'a> {
    /// Its [`super::study::StudyRecord`] as JSON.
    pub record: &'a str,
    /// Its shards, in order.
    pub shards: &'a [super::study::NewShard],
}

/// A shard claimed by a worker, with what it needs to run it.
#[derive(Debug, Clone)]
pub struct ClaimedShard {
    /// Its job.
    pub job: Uuid,
    /// Its number in the job.
    pub shard: usize,
    /// Index of its first run.
    pub first: usize,
    /// Its runs.
    pub count: usize,
    /// Its runs' values ([`super::study::values_of`]).
    pub values: Vec<u8>,
    /// The study's record, JSON.
    pub study: String,
    /// Whether its job was cancelled.
    pub cancelled: bool,
    /// Claims of it so far, this one included.
    pub attempts: u32,
    /// The limits its job was accepted under.
    pub limits: Limits,
}

/// A shard's outcome, committed with its object.
#[derive(Debug, Clone)]
pub struct CommittedShard {
    /// The key of its Parquet object.
    pub object: String,
    /// The object's SHA-256.
    pub checksum: String,
    /// Its [`super::study::ShardStats`], JSON.
    pub stats: String,
    /// Its runs that failed.
    pub failed: usize,
    /// CPU-seconds its runs integrated.
    pub cpu_s: f64,
}

/// A shard as stored, for reading a study's table.
#[derive(Debug, Clone)]
pub struct ShardRow {
    /// Its number.
    pub shard: usize,
    /// Index of its first run.
    pub first: usize,
    /// Its runs.
    pub count: usize,
    /// queued, running, committed or skipped.
    pub state: String,
    /// Its object's key and SHA-256, once committed.
    pub object: Option<(String, String)>,
    /// Its statistics (JSON), once committed, when they were asked for.
    pub stats: Option<String>,
}

/// The store of a node that holds studies: shards claimed, renewed, released and committed as
/// runs are, one row a shard. Invariants (as for runs): a shard is committed once, in the
/// transaction that counts its runs done; a shard's runs are counted once.
pub trait ShardStore: Send + Sync {
    /// Claims up to `count` shards for `worker`, oldest job first: queued ones, and running
    /// ones whose lease ran out.
    fn claim_shards<'a>(
        &'a self,
        worker: &'a str,
        count: usize,
        lease_s: f64,
    ) -> Stored<'a, Vec<ClaimedShard>>;
    /// Extends `worker`'s leases on shards; those it still holds, each with whether its job was cancelled.
    fn renew_shards<'a>(&'a self, worker: &'a str, lease_s: f64) -> Stored<'a, Vec<HeldRun>>;
    /// Puts a shard `worker` holds back in the queue (not counted as an attempt).
    fn release_shard<'a>(&'a self, worker: &'a str, job: Uuid, shard: usize) -> Stored<'a, ()>;
    /// Commits a shard `worker` holds (or one nobody finished): its object, statistics, and its
    /// runs counted done; false when it was committed or skipped already.
    fn commit_shard<'a>(
        &'a self,
        worker: &'a str,
        job: Uuid,
        shard: usize,
        committed: CommittedShard,
    ) -> Stored<'a, bool>;
    /// A study's shards, in order (without their values: a study's view reads them for the
    /// shards its page shows, [`ShardStore::shard_values`]), with the statistics of those
    /// numbered `stats_from` and later (a node keeps the earlier ones merged).
    fn shard_rows(&self, job: Uuid, stats_from: usize) -> Stored<'_, Vec<ShardRow>>;
    /// A shard's runs' values ([`super::study::values_of`]).
    fn shard_values(&self, job: Uuid, shard: usize) -> Stored<'_, Vec<u8>>;
    /// A study's record (JSON); None for a job that is not a study.
    fn study(&self, job: Uuid) -> Stored<'_, Option<String>>;
    /// Appends shards to a study (a tune's or league's next runs), numbered after its last:
    /// Stale unless its shards end where the first new one begins, it was not cancelled, and
    /// they fit in its total (as [`JobStore::append`] for runs).
    fn append_shards<'a>(&'a self, job: Uuid, shards: &'a [super::study::NewShard]) -> Stored<'a, Appended>;
    /// Studies whose time to live has passed (their objects go before their rows are purged).
    fn expired_studies(&self) -> Stored<'_, Vec<Uuid>>;
}

/// What appending runs to a job did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Appended {
    /// The runs are queued.
    Added,
    /// Not added: the job has another number of runs than the first new index
    /// (another driver appended them), it was cancelled, or they would exceed its total.
    Stale,
    /// The queue cannot take this many runs now.
    QueueFull,
}

/// A filter of job lists by one label: its key, and the value it must have (any value when none).
pub type LabelFilter = Option<(String, Option<String>)>;

/// What an insert did.
#[derive(Debug, Clone, PartialEq)]
pub enum Inserted {
    /// The job is stored, queued.
    Created(JobInfo),
    /// Another job holds the Idempotency-Key (inserted meanwhile).
    KeyTaken,
    /// The queue cannot take this many runs now.
    QueueFull,
    /// The owner's quota would be passed (why, from [`Owner::refusal`]).
    OverQuota(String),
}

/// A job as stored, and whether its time to live has passed.
#[derive(Debug, Clone, PartialEq)]
pub struct JobRecord {
    /// What lists and views show.
    pub info: JobInfo,
    /// True once its expiry time has passed (it reads as gone).
    pub expired: bool,
}

/// A run claimed by a worker, as the store has it.
#[derive(Debug, Clone)]
pub struct ClaimedRow {
    /// Its job.
    pub job: Uuid,
    /// Its index in the job.
    pub index: usize,
    /// Its spec as accepted, JSON.
    pub spec: String,
    /// Whether its job was cancelled.
    pub cancelled: bool,
    /// Claims of it so far, this one included (releases not counted).
    pub attempts: u32,
    /// The limits it was accepted under.
    pub limits: Limits,
}

/// A run claimed by a worker.
#[derive(Debug, Clone)]
pub struct Claimed {
    /// Its job.
    pub job: Uuid,
    /// Its index in the job.
    pub index: usize,
    /// What to do with it.
    pub work: Work,
    /// The limits of the node that accepted the job.
    pub limits: Limits,
}

/// What a claimed run asks of its worker.
#[derive(Debug, Clone)]
pub enum Work {
    /// Simulate this spec.
    Run(Box<SimulationSpec>),
    /// Record it as skipped: its job was cancelled.
    Skip,
    /// Record it as failed (the message says why).
    Broken(String),
}

/// What a store method returns: its answer, later.
pub type Stored<'a, T> = BoxFuture<'a, Result<T, StoreError>>;

/// A run a worker holds after a renewal: its job, its index, and whether the job was cancelled.
pub type HeldRun = (Uuid, usize, bool);

/// A stored finished run's index, status and metrics (what a summary reads).
pub type FinishedMetrics = (usize, RunStatus, Metrics);

/// A job database. Every method is one short transaction; none decides a rule.
pub trait JobStore: Send + Sync + 'static {
    /// Inserts a job and its queued runs, unless the queue would overflow or the key is taken.
    fn insert<'a>(&'a self, job: NewJob<'a>) -> Stored<'a, Inserted>;
    /// The job holding an Idempotency-Key, with its request hash.
    fn by_key<'a>(&'a self, key: &'a str) -> Stored<'a, Option<(Uuid, Option<String>)>>;
    /// A job, if stored (also when expired and not yet purged).
    fn job(&self, id: Uuid) -> Stored<'_, Option<JobRecord>>;
    /// True when a job with this id was removed by retention.
    fn tombstone(&self, id: Uuid) -> Stored<'_, bool>;
    /// Unexpired jobs newest first, `offset..offset + limit`, and their count.
    fn list(&self, offset: usize, limit: usize, label: LabelFilter) -> Stored<'_, (Vec<JobInfo>, usize)>;
    /// A job's run table, `offset..offset + limit`.
    fn rows(&self, id: Uuid, offset: usize, limit: usize) -> Stored<'_, Vec<RunRow>>;
    /// Index, status and metrics of every finished run that has metrics.
    fn finished_metrics(&self, id: Uuid) -> Stored<'_, Vec<FinishedMetrics>>;
    /// The summary kept with an ended job, if any.
    fn kept_summary(&self, id: Uuid) -> Stored<'_, Option<Summary>>;
    /// Keeps an ended job's summary (the first one kept stays).
    fn keep_summary<'a>(&'a self, id: Uuid, summary: &'a Summary) -> Stored<'a, ()>;
    /// Marks an unfinished job cancelled and records its queued runs as skipped
    /// ([`super::SKIPPED`]), counting them done. False when it had already ended.
    fn cancel(&self, id: Uuid) -> Stored<'_, bool>;
    /// A run's full result; None without such a run; its state when it has none.
    fn result(&self, id: Uuid, index: usize) -> Stored<'_, Option<Result<SimulationResult, RunState>>>;
    /// Removes the jobs past their time to live, leaving tombstones.
    fn purge(&self) -> Stored<'_, ()>;
    /// Claims up to `count` runs for `worker`, oldest job first, leased for
    /// `lease_s`: queued runs, and running runs whose lease ran out.
    fn claim<'a>(&'a self, worker: &'a str, count: usize, lease_s: f64) -> Stored<'a, Vec<ClaimedRow>>;
    /// Extends `worker`'s leases; the runs it still holds, each with whether its job was cancelled.
    fn renew<'a>(&'a self, worker: &'a str, lease_s: f64) -> Stored<'a, Vec<HeldRun>>;
    /// Puts a run `worker` holds back in the queue (not counted as an attempt).
    fn release<'a>(&'a self, worker: &'a str, job: Uuid, index: usize) -> Stored<'a, ()>;
    /// Records how a run ended and counts it done, unless it is finished
    /// already (then nothing is written and the answer is false).
    fn finish<'a>(&'a self, worker: &'a str, job: Uuid, index: usize, finished: Finished)
    -> Stored<'a, bool>;
    /// Adds queued runs to a job whose stored runs number exactly the first new
    /// run's index, within its total, unless it was cancelled; those named in
    /// `not_run` are recorded at once as cancelled with their message, and counted done.
    fn append<'a>(
        &'a self,
        id: Uuid,
        runs: &'a [PlannedRun],
        not_run: &'a [(usize, String)],
        max_queued: usize,
    ) -> Stored<'a, Appended>;
    /// Records those of `indices` that are still queued as cancelled with
    /// `message`, counting them done; how many.
    fn skip<'a>(&'a self, id: Uuid, indices: &'a [usize], message: &'a str) -> Stored<'a, usize>;
    /// A job's kind and its request as stored.
    fn request(&self, id: Uuid) -> Stored<'_, Option<(JobKind, String)>>;
    /// Unfinished, uncancelled jobs of a kind, oldest first.
    fn unfinished(&self, kind: JobKind) -> Stored<'_, Vec<Uuid>>;
    /// Announcements of changed jobs.
    fn changes(&self) -> broadcast::Receiver<Change>;
    /// Runs queued and running, over every job.
    fn queue_counts(&self) -> Stored<'_, (i64, i64)>;
    /// True when the database answers.
    fn ping(&self) -> BoxFuture<'_, bool>;
    /// True for a store shared by several nodes (its runs may run elsewhere).
    fn is_shared(&self) -> bool;
    /// True for a store that does not outlive the process (in memory): its
    /// running runs are cancelled at shutdown rather than kept for a next start.
    fn is_ephemeral(&self) -> bool;
    /// The store's studies, if it holds any (the shared PostgreSQL queue does not yet).
    fn shards(&self) -> Option<&dyn ShardStore> {
        None
    }
}
