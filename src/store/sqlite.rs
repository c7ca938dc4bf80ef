//! [`SqliteStore`]: the [`JobStore`] of one node, in a file (WAL) or in memory.
//!
//! One connection behind a mutex; every call runs on a blocking thread, never
//! on the async runtime. Finished runs go through a writer thread that writes
//! whatever has arrived in one transaction (group commit), then answers each:
//! a run a client can see is on disk, and simulation threads never wait for it.
//! The node is the only process on its database: at open, runs that were
//! running when the last process stopped are queued again.

use std::path::Path;
use std::sync::mpsc;
use std::sync::{Arc, Mutex};

use futures_util::future::BoxFuture;
use rusqlite::{Connection, OptionalExtension, params};
use tokio::sync::{broadcast, oneshot};
use uuid::Uuid;

use super::{MIGRATIONS, StoreError, migrations};
use crate::codec::decode_result;
use crate::job::JobKind;
use crate::jobs::store::{
    Appended, Change, ChangeKind, ClaimedRow, ClaimedShard, CommittedShard, FinishedMetrics, HeldRun,
    Inserted, JobRecord, JobStore, LabelFilter, NewJob, ShardRow, Stored,
};
use crate::jobs::{Finished, JobInfo, JobState, Progress, RunRow, RunState, SKIPPED, Summary, unix_now};
use crate::sim::SimulationResult;
use crate::spec::Limits;

/// Most finished runs written in one transaction.
const MAX_GROUP: usize = 256;

fn err(what: &'static str) -> impl Fn(rusqlite::Error) -> StoreError {
    move |e| StoreError::new(format!("{what}: {e}"))
}

/// A finished run on its way to the database, and who waits for the answer.
struct Write {
    job: Uuid,
    index: usize,
    finished: Finished,
    answer: oneshot::Sender<Result<bool, StoreError>>,
}

struct Inner {
    conn: Arc<Mutex<Connection>>,
    changes: broadcast::Sender<Change>,
    writer: Mutex<Option<mpsc::Sender<Write>>>,
    ephemeral: bool,
}

/// The job database of one node. Cheap to clone.
#[derive(Clone)]
pub struct SqliteStore(Arc<Inner>);

impl std::fmt::Debug for SqliteStore {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SqliteStore").field("ephemeral", &self.0.ephemeral).finish()
    }
}

/// Plans the runs of a job stored before runs kept their specs: from its
/// request (JSON), each run's spec as JSON, or None when it cannot be planned.
pub type Replan<'a> = &'a dyn Fn(&str) -> Option<Vec<String>>;

impl SqliteStore {
    /// Opens (creating it if needed) the database at `path`, in WAL mode,
    /// applies the migrations it has not seen, queues again the runs that were
    /// running, and gives the queued runs of jobs stored before specs were kept
    /// their specs by `replan` (those that cannot be planned fail).
    pub fn open(path: &Path, replan: Replan<'_>) -> Result<Self, StoreError> {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir)
                .map_err(|e| StoreError::new(format!("creating {}: {e}", dir.display())))?;
        }
        let conn = Connection::open(path).map_err(err("opening the database"))?;
        // Results are blobs of a few hundred kB: large pages keep their overflow chains short.
        conn.pragma_update(None, "page_size", 65536).map_err(err("setting the page size"))?;
        conn.pragma_update(None, "journal_mode", "WAL").map_err(err("enabling WAL"))?;
        conn.pragma_update(None, "synchronous", "NORMAL").map_err(err("setting synchronous"))?;
        Self::start(conn, false, replan)
    }

    /// A database in memory, gone with the process.
    pub fn in_memory() -> Result<Self, StoreError> {
        let conn = Connection::open_in_memory().map_err(err("opening a database in memory"))?;
        Self::start(conn, true, &|_| None)
    }

    fn start(mut conn: Connection, ephemeral: bool, replan: Replan<'_>) -> Result<Self, StoreError> {
        conn.pragma_update(None, "foreign_keys", "ON").map_err(err("enabling foreign keys"))?;
        // The query planner's stability guarantee: a cached statement keeps its plan whatever
        // it is bound to. Without it, this build of SQLite (STAT4) compiles a statement again
        // at the first step after a new binding of a value the planner looked at (both of the
        // claim's: its time and its count), so caching it saved nothing there.
        conn.set_db_config(rusqlite::config::DbConfig::SQLITE_DBCONFIG_ENABLE_QPSG, true)
            .map_err(err("fixing the query plans"))?;
        conn.busy_timeout(std::time::Duration::from_secs(10)).map_err(err("setting the busy timeout"))?;
        migrations(MIGRATIONS.len())
            .to_latest(&mut conn)
            .map_err(|e| StoreError::new(format!("migrating the job database: {e}")))?;
        conn.execute(
            "UPDATE runs SET state = 'queued', lease_owner = NULL, lease_expires_at = NULL WHERE state = 'running'",
            [],
        )
        .map_err(err("queueing interrupted runs again"))?;
        conn.execute(
            "UPDATE shards SET state = 'queued', lease_owner = NULL, lease_expires_at = NULL WHERE state = 'running'",
            [],
        )
        .map_err(err("queueing interrupted shards again"))?;
        plan_legacy_runs(&mut conn, replan)?;
        let (changes, _) = broadcast::channel(1024);
        let (tx, rx) = mpsc::channel();
        let conn = Arc::new(Mutex::new(conn));
        let (db, announce) = (Arc::clone(&conn), changes.clone());
        // It holds the connection, not the store: dropping the last store
        // closes its queue, and it ends once it has written what it holds.
        std::thread::Builder::new()
            .name("torquelab-writer".into())
            .spawn(move || write_all(&db, &announce, &rx))
            .map_err(|e| StoreError::new(format!("starting the writer thread: {e}")))?;
        Ok(Self(Arc::new(Inner { conn, changes, writer: Mutex::new(Some(tx)), ephemeral })))
    }

    /// Runs `f` on the connection, on a blocking thread.
    fn blocking<T: Send + 'static>(
        &self,
        f: impl FnOnce(&mut Connection) -> Result<T, StoreError> + Send + 'static,
    ) -> Stored<'static, T> {
        let store = self.clone();
        Box::pin(async move {
            tokio::task::spawn_blocking(move || f(&mut store.0.conn.lock().expect("store lock")))
                .await
                .map_err(|e| StoreError::new(format!("a blocking task failed: {e}")))?
        })
    }

    fn announce(&self, job: Uuid, kind: ChangeKind) {
        let _ = self.0.changes.send(Change { job, kind });
    }
}

impl Drop for Inner {
    fn drop(&mut self) {
        // Closing the queue ends the writer thread once it has written what it holds.
        self.writer.lock().expect("writer lock").take();
    }
}

// The statements run once or more per run of a job, and the queue's length read at each
// submission: each reads or writes only the rows it names, through an index
// (`tests::per_run_statements_scan_no_table`).

/// The next runs to claim: queued, or running with a lease that ran out; oldest job first.
const CLAIMABLE_RUNS: &str = "SELECT job_id, idx FROM runs WHERE state IN ('queued', 'running') \
     AND (state = 'queued' OR lease_expires_at < ?1) ORDER BY job_seq, idx LIMIT ?2";
/// Leases one run to a worker.
const CLAIM_RUN: &str = "UPDATE runs SET state = 'running', lease_owner = ?3, attempts = attempts + 1, \
     lease_expires_at = ?4 WHERE job_id = ?1 AND idx = ?2 RETURNING spec, attempts";
/// A claimed run's job: whether it was cancelled, and its limits.
const JOB_TERMS: &str = "SELECT cancelled, max_steps, max_rules, max_samples FROM jobs WHERE id = ?1";
/// Marks a job started at its first claim.
const MARK_STARTED: &str = "UPDATE jobs SET started = 1 WHERE id = ?1 AND started = 0";
/// Extends a worker's leases (periodically, and when a job it holds runs of is cancelled).
const RENEW_LEASES: &str = "UPDATE runs SET lease_expires_at = ?2 WHERE lease_owner = ?1 AND state = 'running' \
     RETURNING job_id, idx, (SELECT cancelled FROM jobs WHERE jobs.id = runs.job_id)";
/// Records a finished run.
const RECORD_RUN: &str = "UPDATE runs SET state = ?3, message = ?4, metrics = ?5, result = ?6, \
     lease_owner = NULL, lease_expires_at = NULL \
     WHERE job_id = ?1 AND idx = ?2 AND state IN ('queued', 'running')";
/// The runs waiting in the queue (checked against `max_queued_runs` at each submission): read
/// from the index of the unfinished runs, not from every run the database holds.
const QUEUED_RUNS: &str =
    "SELECT count(*) FROM runs WHERE state IN ('queued', 'running') AND state = 'queued'";
/// Counts a recorded run in its job.
const COUNT_RUN_DONE: &str = "UPDATE jobs SET done = done + 1, failed = failed + ?2, used_cpu_s = used_cpu_s + ?4, \
     finished_at = CASE WHEN done + 1 = total THEN ?3 END, \
     expires_at = CASE WHEN done + 1 = total THEN ?3 + ttl_s END WHERE id = ?1";

/// The writer thread: group commit of finished runs, then each answered and announced.
fn write_all(conn: &Mutex<Connection>, changes: &broadcast::Sender<Change>, queue: &mpsc::Receiver<Write>) {
    while let Ok(first) = queue.recv() {
        let mut group = vec![first];
        while group.len() < MAX_GROUP {
            match queue.try_recv() {
                Ok(write) => group.push(write),
                Err(_) => break,
            }
        }
        let written = record_all(&mut conn.lock().expect("store lock"), &group);
        match written {
            Ok(counted) => {
                for (write, counted) in group.into_iter().zip(counted) {
                    if counted {
                        let _ = changes.send(Change { job: write.job, kind: ChangeKind::Progress });
                    }
                    let _ = write.answer.send(Ok(counted));
                }
            }
            Err(e) => {
                tracing::error!("writing {} finished runs: {e}", group.len());
                for write in group {
                    let _ = write.answer.send(Err(StoreError::new(e.to_string())));
                }
            }
        }
    }
}

/// Writes a group of finished runs in one transaction; per run, whether it was counted.
fn record_all(conn: &mut Connection, group: &[Write]) -> Result<Vec<bool>, StoreError> {
    let tx = conn.transaction().map_err(err("starting a transaction"))?;
    let now = unix_now();
    let mut counted = Vec::with_capacity(group.len());
    {
        let mut run = tx.prepare_cached(RECORD_RUN).map_err(err("preparing a run update"))?;
        let mut job = tx.prepare_cached(COUNT_RUN_DONE).map_err(err("preparing a job update"))?;
        for w in group {
            let f = &w.finished;
            let id = w.job.to_string();
            let changed = run
                .execute(params![id, w.index as i64, f.state.as_str(), f.message, f.metrics, f.result])
                .map_err(err("recording a run"))?;
            if changed == 1 {
                job.execute(params![id, i64::from(f.state == RunState::Failed), now, f.cpu_s])
                    .map_err(err("counting a run done"))?;
            }
            counted.push(changed == 1);
        }
    }
    tx.commit().map_err(err("committing finished runs"))?;
    Ok(counted)
}

/// A run to insert: its parameters, spec and name, as stored.
type RunColumns = (String, String, Option<String>);

fn run_columns(runs: &[crate::sweep::PlannedRun]) -> Vec<RunColumns> {
    runs.iter()
        .map(|r| {
            (
                serde_json::to_string(&r.parameters).expect("parameters serialise"),
                serde_json::to_string(&r.spec).expect("specs serialise"),
                r.spec.name.clone(),
            )
        })
        .collect()
}

/// Inserts queued runs of job `id` (sequence `seq`), numbered from `first`.
fn insert_runs(
    tx: &Connection,
    id: &str,
    seq: i64,
    first: usize,
    runs: &[RunColumns],
) -> Result<(), StoreError> {
    let mut insert = tx
        .prepare_cached(
            "INSERT INTO runs (job_id, job_seq, idx, parameters, spec, name, state) \
             VALUES (?1, ?2, ?3, ?4, ?5, ?6, 'queued')",
        )
        .map_err(err("preparing the runs"))?;
    for (i, (parameters, spec, run_name)) in runs.iter().enumerate() {
        insert
            .execute(params![id, seq, (first + i) as i64, parameters, spec, run_name])
            .map_err(err("inserting a run"))?;
    }
    Ok(())
}

/// Inserts a study's queued shards, numbered from `from`.
fn insert_shards(
    tx: &Connection,
    id: &str,
    seq: i64,
    from: usize,
    shards: &[crate::jobs::study::NewShard],
) -> Result<(), StoreError> {
    let mut insert = tx
        .prepare_cached(
            "INSERT INTO shards (job_id, shard, job_seq, first, count) VALUES (?1, ?2, ?3, ?4, ?5)",
        )
        .map_err(err("preparing the shards"))?;
    let mut values = tx
        .prepare_cached("INSERT INTO shard_values (job_id, shard, vals) VALUES (?1, ?2, ?3)")
        .map_err(err("preparing the shards"))?;
    for (k, shard) in (from..).zip(shards) {
        insert
            .execute(params![id, k as i64, seq, shard.first as i64, shard.count as i64])
            .map_err(err("inserting a shard"))?;
        values.execute(params![id, k as i64, shard.values]).map_err(err("inserting a shard's values"))?;
    }
    Ok(())
}

/// Queued runs without a spec (a database written before specs were kept)
/// get the spec their job's request plans for them now, once, at open.
fn plan_legacy_runs(conn: &mut Connection, replan: Replan<'_>) -> Result<(), StoreError> {
    let jobs: Vec<(String, String)> = conn
        .prepare(
            "SELECT id, request FROM jobs WHERE id IN \
             (SELECT DISTINCT job_id FROM runs WHERE spec IS NULL AND state = 'queued')",
        )
        .map_err(err("finding runs without specs"))?
        .query_map([], |r| Ok((r.get(0)?, r.get(1)?)))
        .map_err(err("finding runs without specs"))?
        .collect::<Result<_, _>>()
        .map_err(err("reading runs without specs"))?;
    for (id, request) in jobs {
        let tx = conn.transaction().map_err(err("starting a transaction"))?;
        match replan(&request) {
            Some(specs) => {
                for (i, spec) in specs.iter().enumerate() {
                    tx.execute(
                        "UPDATE runs SET spec = ?3 WHERE job_id = ?1 AND idx = ?2 AND spec IS NULL",
                        params![id, i as i64, spec],
                    )
                    .map_err(err("storing a planned spec"))?;
                }
            }
            None => tracing::error!("job {id} cannot be planned again; its queued runs fail"),
        }
        // A run still without a spec cannot run: it fails, and is counted.
        let failed = tx
            .execute(
                "UPDATE runs SET state = 'failed', message = 'could not be planned again after an upgrade' \
                 WHERE job_id = ?1 AND spec IS NULL AND state = 'queued'",
                params![id],
            )
            .map_err(err("failing unplannable runs"))?;
        tx.execute(
            "UPDATE jobs SET done = done + ?2, failed = failed + ?2 WHERE id = ?1",
            params![id, failed as i64],
        )
        .map_err(err("counting unplannable runs"))?;
        tx.commit().map_err(err("committing planned specs"))?;
    }
    Ok(())
}

/// The columns [`job_info`] reads, then `$rest`.
macro_rules! job_query {
    ($rest:literal) => {
        concat!(
            "SELECT id, kind, created_at, total, done, failed, started, cancelled, expires_at, name, labels, \
             estimated_cpu_s, used_cpu_s FROM jobs ",
            $rest
        )
    };
}

fn job_info(r: &rusqlite::Row<'_>) -> rusqlite::Result<(JobInfo, Option<f64>)> {
    let id: String = r.get(0)?;
    let (total, done, failed): (i64, i64, i64) = (r.get(3)?, r.get(4)?, r.get(5)?);
    let (started, cancelled): (bool, bool) = (r.get(6)?, r.get(7)?);
    let state = JobState::of(done as usize, total as usize, failed > 0, started, cancelled);
    let labels: Option<String> = r.get(10)?;
    let info = JobInfo {
        id: Uuid::parse_str(&id).unwrap_or_default(),
        kind: parse_kind(r, 1)?,
        created_at: r.get(2)?,
        progress: Progress { done: done as usize, total: total as usize, state },
        name: r.get(9)?,
        labels: labels.and_then(|l| serde_json::from_str(&l).ok()).unwrap_or_default(),
        estimated_cpu_s: r.get(11)?,
        used_cpu_s: r.get(12)?,
    };
    Ok((info, r.get(8)?))
}

fn parse_state(state: &str) -> Result<RunState, StoreError> {
    RunState::parse(state).ok_or_else(|| StoreError::new(format!("a stored run state {state:?}")))
}

/// Column `at` of `r` as a job kind (a stored kind this version does not know fails the read).
fn parse_kind(r: &rusqlite::Row<'_>, at: usize) -> rusqlite::Result<JobKind> {
    let text: String = r.get(at)?;
    text.parse().map_err(|e: String| {
        rusqlite::Error::FromSqlConversionFailure(at, rusqlite::types::Type::Text, e.into())
    })
}

fn parse_json<T: serde::de::DeserializeOwned>(text: &str, what: &str) -> Result<T, StoreError> {
    serde_json::from_str(text).map_err(|e| StoreError::new(format!("{what}: {e}")))
}

/// Whether job `id` was cancelled, and the limits its runs were accepted under.
fn job_terms(conn: &Connection, id: &str) -> Result<(bool, Limits), StoreError> {
    conn.prepare_cached(JOB_TERMS)
        .and_then(|mut s| {
            s.query_row(params![id], |r| {
                let defaults = Limits::default();
                Ok((
                    r.get::<_, bool>(0)?,
                    Limits {
                        max_steps: r.get::<_, Option<i64>>(1)?.map_or(defaults.max_steps, |v| v as u64),
                        max_rules: r.get::<_, Option<i64>>(2)?.map_or(defaults.max_rules, |v| v as usize),
                        max_recorded_samples: r
                            .get::<_, Option<i64>>(3)?
                            .map_or(defaults.max_recorded_samples, |v| v as u64),
                        // The arm and the cost were checked against the accepting node's limits at submission.
                        max_joints: usize::MAX,
                        max_run_cost_s: f64::INFINITY,
                        max_response_values: u64::MAX,
                        max_urdf_bytes: usize::MAX,
                        max_urdf_links: usize::MAX,
                    },
                ))
            })
        })
        .map_err(err("reading a job's terms"))
}

/// Counts `skipped` more runs of job `id` done, finishing it when they were the last.
/// An owner's unfinished jobs and the predicted CPU-seconds they still hold (through the
/// partial index `jobs_unfinished_by_owner`: only that owner's unfinished jobs are read).
const OWNER_HOLDS: &str = "SELECT count(*), coalesce(sum(max(coalesce(estimated_cpu_s, 0) - used_cpu_s, 0)), 0.0) \
     FROM jobs WHERE owner = ?1 AND done < total AND cancelled = 0";

fn count_done(conn: &Connection, id: &str, skipped: usize, now: f64) -> Result<(), StoreError> {
    conn.execute(
        "UPDATE jobs SET done = done + ?2, \
         finished_at = CASE WHEN done + ?2 = total THEN ?3 END, \
         expires_at = CASE WHEN done + ?2 = total THEN ?3 + ttl_s END WHERE id = ?1",
        params![id, skipped as i64, now],
    )
    .map_err(err("counting runs done"))?;
    Ok(())
}

impl JobStore for SqliteStore {
    fn insert<'a>(&'a self, job: NewJob<'a>) -> Stored<'a, Inserted> {
        let id = job.id;
        let (job_kind, kind) = (job.kind, job.kind.as_str());
        let request = job.request.clone();
        let (limits, ttl_s, max_queued, total) = (job.limits, job.ttl_s, job.max_queued, job.total);
        let idempotency = job.idempotency.map(|(k, h)| (k.to_string(), h.to_string()));
        let name = job.name.map(str::to_string);
        let labels = job.labels.clone();
        let estimated_cpu_s = job.estimated_cpu_s;
        let owner = job.owner.cloned();
        let labels_json =
            (!labels.is_empty()).then(|| serde_json::to_string(&labels).expect("labels serialise"));
        let runs = run_columns(job.runs);
        let study = job.study.map(|s| (s.record.to_string(), s.shards.to_vec()));
        let store = self.clone();
        let insert = self.blocking(move |c| {
            let tx = c.transaction().map_err(err("starting a transaction"))?;
            let queued: i64 =
                tx.query_row(QUEUED_RUNS, [], |r| r.get(0)).map_err(err("counting queued runs"))?;
            if queued as usize + runs.len() > max_queued {
                return Ok(Inserted::QueueFull);
            }
            if let Some(owner) = owner.as_ref().filter(|o| o.has_quota()) {
                let (active, held): (i64, f64) = tx
                    .query_row(OWNER_HOLDS, params![owner.name], |r| Ok((r.get(0)?, r.get(1)?)))
                    .map_err(err("counting the owner's unfinished jobs"))?;
                if let Some(why) = owner.refusal(active as usize, held, estimated_cpu_s.unwrap_or(0.0)) {
                    return Ok(Inserted::OverQuota(why));
                }
            }
            let (key, hash) = idempotency.unzip();
            let created_at = unix_now();
            let inserted = tx.execute(
                "INSERT INTO jobs (id, kind, created_at, request, total, idempotency_key, request_hash, \
                 max_steps, max_rules, max_samples, ttl_s, name, labels, estimated_cpu_s, owner) \
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15)",
                params![
                    id.to_string(),
                    kind,
                    created_at,
                    request,
                    total as i64,
                    key,
                    hash,
                    limits.max_steps.min(i64::MAX as u64) as i64,
                    limits.max_rules.min(i64::MAX as usize) as i64,
                    limits.max_recorded_samples.min(i64::MAX as u64) as i64,
                    ttl_s,
                    name,
                    labels_json,
                    estimated_cpu_s,
                    owner.as_ref().map(|o| o.name.as_str()),
                ],
            );
            match inserted {
                Err(rusqlite::Error::SqliteFailure(e, _))
                    if e.code == rusqlite::ErrorCode::ConstraintViolation =>
                {
                    return Ok(Inserted::KeyTaken);
                }
                other => other.map_err(err("inserting the job"))?,
            };
            let seq = tx.last_insert_rowid();
            insert_runs(&tx, &id.to_string(), seq, 0, &runs)?;
            if let Some((record, shards)) = &study {
                tx.execute("UPDATE jobs SET study = ?2 WHERE id = ?1", params![id.to_string(), record])
                    .map_err(err("storing the study"))?;
                insert_shards(&tx, &id.to_string(), seq, 0, shards)?;
            }
            tx.commit().map_err(err("committing the job"))?;
            let state = JobState::of(0, total, false, false, false);
            let progress = Progress { done: 0, total, state };
            Ok(Inserted::Created(JobInfo {
                id,
                kind: job_kind,
                created_at,
                progress,
                name,
                labels,
                estimated_cpu_s,
                used_cpu_s: 0.0,
            }))
        });
        Box::pin(async move {
            let inserted = insert.await?;
            if matches!(inserted, Inserted::Created(_)) {
                store.announce(id, ChangeKind::Submitted);
            }
            Ok(inserted)
        })
    }

    fn by_key<'a>(&'a self, key: &'a str) -> Stored<'a, Option<(Uuid, Option<String>)>> {
        let key = key.to_string();
        self.blocking(move |c| {
            c.query_row("SELECT id, request_hash FROM jobs WHERE idempotency_key = ?1", params![key], |r| {
                Ok((r.get::<_, String>(0)?, r.get::<_, Option<String>>(1)?))
            })
            .optional()
            .map_err(err("looking up the Idempotency-Key"))?
            .map(|(id, hash)| {
                Uuid::parse_str(&id)
                    .map(|id| (id, hash))
                    .map_err(|e| StoreError::new(format!("a job id: {e}")))
            })
            .transpose()
        })
    }

    fn job(&self, id: Uuid) -> Stored<'_, Option<JobRecord>> {
        self.blocking(move |c| {
            let found = c
                .prepare_cached(job_query!("WHERE id = ?1"))
                .and_then(|mut s| s.query_row(params![id.to_string()], job_info).optional())
                .map_err(err("reading a job"))?;
            let now = unix_now();
            Ok(found.map(|(info, expires_at)| JobRecord {
                info,
                expired: expires_at.is_some_and(|at| at <= now),
            }))
        })
    }

    fn tombstone(&self, id: Uuid) -> Stored<'_, bool> {
        self.blocking(move |c| {
            c.query_row("SELECT 1 FROM expired_jobs WHERE id = ?1", params![id.to_string()], |_| Ok(()))
                .optional()
                .map(|found| found.is_some())
                .map_err(err("looking up expired jobs"))
        })
    }

    fn list(&self, offset: usize, limit: usize, label: LabelFilter) -> Stored<'_, (Vec<JobInfo>, usize)> {
        self.blocking(move |c| {
            let now = unix_now();
            // ?4: the label's JSON path; ?5: its value (any value when null).
            let live = "WHERE (expires_at IS NULL OR expires_at > ?1) AND (?4 IS NULL OR \
                        (json_extract(labels, ?4) IS NOT NULL AND (?5 IS NULL OR json_extract(labels, ?4) = ?5)))";
            let (path, value) = match &label {
                Some((key, value)) => (Some(format!("$.\"{}\"", key.replace('"', ""))), value.clone()),
                None => (None, None),
            };
            let jobs = c
                .prepare(&format!("{} {live} ORDER BY rowid DESC LIMIT ?2 OFFSET ?3", job_query!("")))
                .map_err(err("listing jobs"))?
                .query_map(params![now, limit.min(i64::MAX as usize) as i64, offset as i64, path, value], job_info)
                .map_err(err("listing jobs"))?
                .map(|r| r.map(|(info, _)| info))
                .collect::<Result<Vec<_>, _>>()
                .map_err(err("reading a job"))?;
            let total: i64 = c
                .query_row(
                    &format!("SELECT count(*) FROM jobs {}", live.replace("?4", "?2").replace("?5", "?3")),
                    params![now, path, value],
                    |r| r.get(0),
                )
                .map_err(err("counting jobs"))?;
            Ok((jobs, total as usize))
        })
    }

    fn rows(&self, id: Uuid, offset: usize, limit: usize) -> Stored<'_, Vec<RunRow>> {
        self.blocking(move |c| {
            let mut statement = c
                .prepare_cached(
                    "SELECT idx, parameters, state, message, metrics, name FROM runs \
                     WHERE job_id = ?1 AND idx >= ?2 ORDER BY idx LIMIT ?3",
                )
                .map_err(err("reading runs"))?;
            let raw = statement
                .query_map(params![id.to_string(), offset as i64, limit.min(i64::MAX as usize) as i64], |r| {
                    Ok((
                        r.get::<_, i64>(0)?,
                        r.get::<_, String>(1)?,
                        r.get::<_, String>(2)?,
                        r.get::<_, Option<String>>(3)?,
                        r.get::<_, Option<String>>(4)?,
                        r.get::<_, Option<String>>(5)?,
                    ))
                })
                .map_err(err("reading runs"))?
                .collect::<Result<Vec<_>, _>>()
                .map_err(err("reading a run"))?;
            raw.into_iter()
                .map(|(index, parameters, state, message, metrics, name)| {
                    Ok(RunRow {
                        index: index as usize,
                        name,
                        parameters: parse_json(&parameters, "run parameters")?,
                        state: parse_state(&state)?,
                        message,
                        metrics: metrics.map(|m| parse_json(&m, "run metrics")).transpose()?,
                    })
                })
                .collect()
        })
    }

    fn finished_metrics(&self, id: Uuid) -> Stored<'_, Vec<FinishedMetrics>> {
        self.blocking(move |c| {
            let raw = c
                .prepare_cached(
                    "SELECT idx, state, metrics FROM runs WHERE job_id = ?1 AND metrics IS NOT NULL ORDER BY idx",
                )
                .map_err(err("reading run metrics"))?
                .query_map(params![id.to_string()], |r| {
                    Ok((r.get::<_, i64>(0)?, r.get::<_, String>(1)?, r.get::<_, String>(2)?))
                })
                .map_err(err("reading run metrics"))?
                .collect::<Result<Vec<_>, _>>()
                .map_err(err("reading run metrics"))?;
            raw.into_iter()
                .map(|(i, state, metrics)| {
                    Ok((i as usize, parse_state(&state)?.result_status(), parse_json(&metrics, "run metrics")?))
                })
                .collect()
        })
    }

    fn kept_summary(&self, id: Uuid) -> Stored<'_, Option<Summary>> {
        self.blocking(move |c| {
            let kept: Option<Option<String>> = c
                .query_row("SELECT summary FROM jobs WHERE id = ?1", params![id.to_string()], |r| r.get(0))
                .optional()
                .map_err(err("reading a job's summary"))?;
            kept.flatten().map(|s| parse_json(&s, "a job's summary")).transpose()
        })
    }

    fn keep_summary<'a>(&'a self, id: Uuid, summary: &'a Summary) -> Stored<'a, ()> {
        let json = serde_json::to_string(summary).expect("summaries serialise");
        self.blocking(move |c| {
            c.execute(
                "UPDATE jobs SET summary = ?2 WHERE id = ?1 AND summary IS NULL",
                params![id.to_string(), json],
            )
            .map_err(err("keeping a job's summary"))?;
            Ok(())
        })
    }

    fn cancel(&self, id: Uuid) -> Stored<'_, bool> {
        let store = self.clone();
        let cancel = self.blocking(move |c| {
            let tx = c.transaction().map_err(err("starting a transaction"))?;
            let key = id.to_string();
            let marked = tx
                .execute("UPDATE jobs SET cancelled = 1 WHERE id = ?1 AND cancelled = 0 AND done < total", params![key])
                .map_err(err("cancelling the job"))?;
            if marked == 0 {
                return Ok(false);
            }
            let skipped = tx
                .execute(
                    "UPDATE runs SET state = 'cancelled', message = ?2 WHERE job_id = ?1 AND state = 'queued'",
                    params![key, SKIPPED],
                )
                .map_err(err("skipping queued runs"))?;
            let skipped_in_shards: i64 = tx
                .query_row(
                    "SELECT coalesce(sum(count), 0) FROM shards WHERE job_id = ?1 AND state = 'queued'",
                    params![key],
                    |r| r.get(0),
                )
                .map_err(err("counting queued shards"))?;
            tx.execute("UPDATE shards SET state = 'skipped' WHERE job_id = ?1 AND state = 'queued'", params![key])
                .map_err(err("skipping queued shards"))?;
            let skipped = skipped + skipped_in_shards as usize;
            let never_appended: i64 = tx
                .query_row(
                    "SELECT total - (SELECT count(*) FROM runs WHERE job_id = ?1) \
                     - (SELECT coalesce(sum(count), 0) FROM shards WHERE job_id = ?1) FROM jobs WHERE id = ?1",
                    params![key],
                    |r| r.get(0),
                )
                .map_err(err("counting runs never appended"))?;
            count_done(&tx, &key, skipped + never_appended.max(0) as usize, unix_now())?;
            tx.commit().map_err(err("committing the cancellation"))?;
            Ok(true)
        });
        Box::pin(async move {
            let cancelled = cancel.await?;
            if cancelled {
                store.announce(id, ChangeKind::Cancelled);
            }
            Ok(cancelled)
        })
    }

    fn result(&self, id: Uuid, index: usize) -> Stored<'_, Option<Result<SimulationResult, RunState>>> {
        self.blocking(move |c| {
            let row: Option<(String, Option<Vec<u8>>)> = c
                .prepare_cached("SELECT state, result FROM runs WHERE job_id = ?1 AND idx = ?2")
                .and_then(|mut s| {
                    s.query_row(params![id.to_string(), index.min(i64::MAX as usize) as i64], |r| {
                        Ok((r.get(0)?, r.get(1)?))
                    })
                    .optional()
                })
                .map_err(err("reading a result"))?;
            let Some((state, blob)) = row else { return Ok(None) };
            Ok(Some(match blob {
                Some(blob) => Ok(decode_result(&blob).map_err(StoreError::new)?),
                None => Err(parse_state(&state)?),
            }))
        })
    }

    fn purge(&self) -> Stored<'_, ()> {
        self.blocking(move |c| {
            let now = unix_now();
            let tx = c.transaction().map_err(err("starting a transaction"))?;
            tx.execute(
                "INSERT OR IGNORE INTO expired_jobs (id, expired_at) \
                 SELECT id, ?1 FROM jobs WHERE expires_at IS NOT NULL AND expires_at <= ?1",
                params![now],
            )
            .map_err(err("remembering expired jobs"))?;
            tx.execute(
                "DELETE FROM runs WHERE job_id IN (SELECT id FROM jobs WHERE expires_at IS NOT NULL AND expires_at <= ?1)",
                params![now],
            )
            .map_err(err("deleting expired runs"))?;
            tx.execute("DELETE FROM jobs WHERE expires_at IS NOT NULL AND expires_at <= ?1", params![now])
                .map_err(err("deleting expired jobs"))?;
            tx.commit().map_err(err("committing the purge"))
        })
    }

    fn claim<'a>(&'a self, worker: &'a str, count: usize, lease_s: f64) -> Stored<'a, Vec<ClaimedRow>> {
        let worker = worker.to_string();
        let store = self.clone();
        let claim = self.blocking(move |c| {
            let now = unix_now();
            let tx = c.transaction().map_err(err("starting a transaction"))?;
            let picked: Vec<(String, i64)> = tx
                .prepare_cached(CLAIMABLE_RUNS)
                .map_err(err("claiming runs"))?
                .query_map(params![now, count as i64], |r| Ok((r.get(0)?, r.get(1)?)))
                .map_err(err("claiming runs"))?
                .collect::<Result<_, _>>()
                .map_err(err("claiming runs"))?;
            let mut claimed = Vec::with_capacity(picked.len());
            let mut started = Vec::new();
            for (job, idx) in picked {
                let (spec, attempts): (Option<String>, i64) = tx
                    .prepare_cached(CLAIM_RUN)
                    .and_then(|mut s| {
                        s.query_row(params![job, idx, worker, now + lease_s], |r| Ok((r.get(0)?, r.get(1)?)))
                    })
                    .map_err(err("claiming a run"))?;
                let (cancelled, limits) = job_terms(&tx, &job)?;
                let marked = tx.prepare_cached(MARK_STARTED).and_then(|mut s| s.execute(params![job]));
                if marked.map_err(err("marking a job started"))? == 1 {
                    started.push(job.clone());
                }
                claimed.push(ClaimedRow {
                    job: Uuid::parse_str(&job).map_err(|e| StoreError::new(format!("a job id: {e}")))?,
                    index: idx as usize,
                    spec: spec.unwrap_or_default(),
                    cancelled,
                    attempts: attempts as u32,
                    limits,
                });
            }
            tx.commit().map_err(err("committing the claim"))?;
            Ok((claimed, started))
        });
        Box::pin(async move {
            let (claimed, started) = claim.await?;
            for job in started {
                if let Ok(id) = Uuid::parse_str(&job) {
                    store.announce(id, ChangeKind::Progress);
                }
            }
            Ok(claimed)
        })
    }

    fn renew<'a>(&'a self, worker: &'a str, lease_s: f64) -> Stored<'a, Vec<HeldRun>> {
        let worker = worker.to_string();
        self.blocking(move |c| {
            let rows: Vec<(String, i64, bool)> = c
                .prepare_cached(RENEW_LEASES)
                .map_err(err("renewing leases"))?
                .query_map(params![worker, unix_now() + lease_s], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)))
                .map_err(err("renewing leases"))?
                .collect::<Result<_, _>>()
                .map_err(err("renewing leases"))?;
            rows.into_iter()
                .map(|(job, idx, cancelled)| {
                    Uuid::parse_str(&job)
                        .map(|id| (id, idx as usize, cancelled))
                        .map_err(|e| StoreError::new(format!("a job id: {e}")))
                })
                .collect()
        })
    }

    fn release<'a>(&'a self, worker: &'a str, job: Uuid, index: usize) -> Stored<'a, ()> {
        let worker = worker.to_string();
        self.blocking(move |c| {
            c.execute(
                "UPDATE runs SET state = 'queued', lease_owner = NULL, lease_expires_at = NULL, \
                 attempts = attempts - 1 WHERE job_id = ?1 AND idx = ?2 AND lease_owner = ?3 AND state = 'running'",
                params![job.to_string(), index as i64, worker],
            )
            .map_err(err("releasing a run"))?;
            Ok(())
        })
    }

    fn finish<'a>(
        &'a self,
        _worker: &'a str,
        job: Uuid,
        index: usize,
        finished: Finished,
    ) -> Stored<'a, bool> {
        let (answer, written) = oneshot::channel();
        let sent = match self.0.writer.lock().expect("writer lock").as_ref() {
            Some(queue) => queue.send(Write { job, index, finished, answer }).is_ok(),
            None => false,
        };
        Box::pin(async move {
            if !sent {
                return Err(StoreError::new("the job database is closed"));
            }
            written.await.map_err(|_| StoreError::new("the writer thread stopped"))?
        })
    }

    fn append<'a>(
        &'a self,
        id: Uuid,
        runs: &'a [crate::sweep::PlannedRun],
        not_run: &'a [(usize, String)],
        max_queued: usize,
    ) -> Stored<'a, Appended> {
        let first = runs.first().map_or(0, |r| r.index);
        let columns = run_columns(runs);
        let not_run = not_run.to_vec();
        let store = self.clone();
        let append = self.blocking(move |c| {
            let tx = c.transaction().map_err(err("starting a transaction"))?;
            let key = id.to_string();
            let job: Option<(i64, i64, bool, i64)> = tx
                .query_row(
                    "SELECT rowid, total, cancelled, (SELECT count(*) FROM runs WHERE job_id = ?1) FROM jobs WHERE id = ?1",
                    params![key],
                    |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?)),
                )
                .optional()
                .map_err(err("reading a job"))?;
            let Some((seq, total, cancelled, stored)) = job else { return Ok(Appended::Stale) };
            if cancelled || stored as usize != first || first + columns.len() > total as usize {
                return Ok(Appended::Stale);
            }
            let queued: i64 = tx
                .query_row(QUEUED_RUNS, [], |r| r.get(0))
                .map_err(err("counting queued runs"))?;
            if queued as usize + columns.len() > max_queued {
                return Ok(Appended::QueueFull);
            }
            insert_runs(&tx, &key, seq, first, &columns)?;
            for (index, message) in &not_run {
                tx.execute(
                    "UPDATE runs SET state = 'cancelled', message = ?3 WHERE job_id = ?1 AND idx = ?2",
                    params![key, *index as i64, message],
                )
                .map_err(err("recording a run not run"))?;
            }
            count_done(&tx, &key, not_run.len(), unix_now())?;
            tx.commit().map_err(err("committing the runs"))?;
            Ok(Appended::Added)
        });
        Box::pin(async move {
            let appended = append.await?;
            if appended == Appended::Added {
                store.announce(id, ChangeKind::Submitted);
            }
            Ok(appended)
        })
    }

    fn skip<'a>(&'a self, id: Uuid, indices: &'a [usize], message: &'a str) -> Stored<'a, usize> {
        let (indices, message) = (indices.to_vec(), message.to_string());
        let store = self.clone();
        let skip = self.blocking(move |c| {
            let tx = c.transaction().map_err(err("starting a transaction"))?;
            let key = id.to_string();
            let mut skipped = 0;
            {
                let mut one = tx
                    .prepare_cached(
                        "UPDATE runs SET state = 'cancelled', message = ?3 \
                         WHERE job_id = ?1 AND idx = ?2 AND state = 'queued'",
                    )
                    .map_err(err("preparing to skip runs"))?;
                for i in indices {
                    skipped += one.execute(params![key, i as i64, message]).map_err(err("skipping a run"))?;
                }
            }
            count_done(&tx, &key, skipped, unix_now())?;
            tx.commit().map_err(err("committing skipped runs"))?;
            Ok(skipped)
        });
        Box::pin(async move {
            let skipped = skip.await?;
            if skipped > 0 {
                store.announce(id, ChangeKind::Progress);
            }
            Ok(skipped)
        })
    }

    fn request(&self, id: Uuid) -> Stored<'_, Option<(JobKind, String)>> {
        self.blocking(move |c| {
            c.query_row("SELECT kind, request FROM jobs WHERE id = ?1", params![id.to_string()], |r| {
                Ok((parse_kind(r, 0)?, r.get(1)?))
            })
            .optional()
            .map_err(err("reading a job's request"))
        })
    }

    fn unfinished(&self, kind: JobKind) -> Stored<'_, Vec<Uuid>> {
        let kind = kind.as_str();
        self.blocking(move |c| {
            let ids: Vec<String> = c
                .prepare_cached(
                    "SELECT id FROM jobs WHERE kind = ?1 AND done < total AND cancelled = 0 ORDER BY rowid",
                )
                .map_err(err("listing unfinished jobs"))?
                .query_map(params![kind], |r| r.get(0))
                .map_err(err("listing unfinished jobs"))?
                .collect::<Result<_, _>>()
                .map_err(err("listing unfinished jobs"))?;
            ids.iter()
                .map(|id| Uuid::parse_str(id).map_err(|e| StoreError::new(format!("a job id: {e}"))))
                .collect()
        })
    }

    fn changes(&self) -> broadcast::Receiver<Change> {
        self.0.changes.subscribe()
    }

    fn queue_counts(&self) -> Stored<'_, (i64, i64)> {
        self.blocking(move |c| {
            c.query_row(
                "SELECT count(*) FILTER (WHERE state = 'queued'), count(*) FILTER (WHERE state = 'running') \
                 FROM runs WHERE state IN ('queued', 'running')",
                [],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .map_err(err("counting queued runs"))
        })
    }

    fn ping(&self) -> BoxFuture<'_, bool> {
        Box::pin(std::future::ready(true))
    }

    fn is_shared(&self) -> bool {
        false
    }

    fn shards(&self) -> Option<&dyn crate::jobs::store::ShardStore> {
        Some(self)
    }

    fn is_ephemeral(&self) -> bool {
        self.0.ephemeral
    }
}

fn job_id(text: &str) -> Result<Uuid, StoreError> {
    Uuid::parse_str(text).map_err(|e| StoreError::new(format!("a job id: {e}")))
}

impl crate::jobs::store::ShardStore for SqliteStore {
    fn claim_shards<'a>(
        &'a self,
        worker: &'a str,
        count: usize,
        lease_s: f64,
    ) -> Stored<'a, Vec<ClaimedShard>> {
        let worker = worker.to_string();
        let store = self.clone();
        let claim = self.blocking(move |c| {
            let now = unix_now();
            let tx = c.transaction().map_err(err("starting a transaction"))?;
            let picked: Vec<(String, i64)> = tx
                .prepare_cached(
                    "SELECT job_id, shard FROM shards WHERE state IN ('queued', 'running') \
                     AND (state = 'queued' OR lease_expires_at < ?1) ORDER BY job_seq, shard LIMIT ?2",
                )
                .map_err(err("claiming shards"))?
                .query_map(params![now, count as i64], |r| Ok((r.get(0)?, r.get(1)?)))
                .map_err(err("claiming shards"))?
                .collect::<Result<_, _>>()
                .map_err(err("claiming shards"))?;
            let mut claimed = Vec::with_capacity(picked.len());
            let mut started = Vec::new();
            for (job, shard) in picked {
                let (first, count, values, attempts, study): (i64, i64, Vec<u8>, i64, Option<String>) = tx
                    .prepare_cached(
                        "UPDATE shards SET state = 'running', lease_owner = ?3, lease_expires_at = ?4, \
                         attempts = attempts + 1 WHERE job_id = ?1 AND shard = ?2 \
                         RETURNING first, count, \
                         (SELECT vals FROM shard_values v WHERE v.job_id = ?1 AND v.shard = ?2), attempts, \
                         (SELECT study FROM jobs WHERE id = ?1)",
                    )
                    .and_then(|mut s| {
                        s.query_row(params![job, shard, worker, now + lease_s], |r| {
                            Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?, r.get(4)?))
                        })
                    })
                    .map_err(err("claiming a shard"))?;
                let (cancelled, limits) = job_terms(&tx, &job)?;
                let marked = tx.prepare_cached(MARK_STARTED).and_then(|mut s| s.execute(params![job]));
                if marked.map_err(err("marking a job started"))? == 1 {
                    started.push(job.clone());
                }
                claimed.push(ClaimedShard {
                    job: job_id(&job)?,
                    shard: shard as usize,
                    first: first as usize,
                    count: count as usize,
                    values,
                    study: study.unwrap_or_default(),
                    cancelled,
                    attempts: attempts as u32,
                    limits,
                });
            }
            tx.commit().map_err(err("committing the claim"))?;
            Ok((claimed, started))
        });
        Box::pin(async move {
            let (claimed, started) = claim.await?;
            for job in started {
                store.announce(job_id(&job)?, ChangeKind::Progress);
            }
            Ok(claimed)
        })
    }

    fn renew_shards<'a>(&'a self, worker: &'a str, lease_s: f64) -> Stored<'a, Vec<HeldRun>> {
        let worker = worker.to_string();
        self.blocking(move |c| {
            let rows: Vec<(String, i64, bool)> = c
                .prepare_cached(
                    "UPDATE shards SET lease_expires_at = ?2 WHERE lease_owner = ?1 AND state = 'running' \
                     RETURNING job_id, shard, (SELECT cancelled FROM jobs WHERE jobs.id = shards.job_id)",
                )
                .map_err(err("renewing shard leases"))?
                .query_map(params![worker, unix_now() + lease_s], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)))
                .map_err(err("renewing shard leases"))?
                .collect::<Result<_, _>>()
                .map_err(err("renewing shard leases"))?;
            rows.into_iter()
                .map(|(job, shard, cancelled)| Ok((job_id(&job)?, shard as usize, cancelled)))
                .collect()
        })
    }

    fn release_shard<'a>(&'a self, worker: &'a str, job: Uuid, shard: usize) -> Stored<'a, ()> {
        let worker = worker.to_string();
        self.blocking(move |c| {
            c.execute(
                "UPDATE shards SET state = 'queued', lease_owner = NULL, lease_expires_at = NULL, \
                 attempts = attempts - 1 WHERE job_id = ?1 AND shard = ?2 AND lease_owner = ?3 AND state = 'running'",
                params![job.to_string(), shard as i64, worker],
            )
            .map_err(err("releasing a shard"))?;
            Ok(())
        })
    }

    fn commit_shard<'a>(
        &'a self,
        _worker: &'a str,
        job: Uuid,
        shard: usize,
        committed: CommittedShard,
    ) -> Stored<'a, bool> {
        let store = self.clone();
        let commit = self.blocking(move |c| {
            let tx = c.transaction().map_err(err("starting a transaction"))?;
            let id = job.to_string();
            let count: Option<i64> = tx
                .query_row(
                    "UPDATE shards SET state = 'committed', object = ?3, checksum = ?4, stats = ?5, failed = ?6, \
                     cpu_s = ?7, lease_owner = NULL, lease_expires_at = NULL \
                     WHERE job_id = ?1 AND shard = ?2 AND state IN ('queued', 'running') RETURNING count",
                    params![
                        id,
                        shard as i64,
                        committed.object,
                        committed.checksum,
                        committed.stats,
                        committed.failed as i64,
                        committed.cpu_s
                    ],
                    |r| r.get(0),
                )
                .optional()
                .map_err(err("committing a shard"))?;
            let Some(count) = count else { return Ok(false) };
            tx.execute(
                "UPDATE jobs SET done = done + ?2, failed = failed + ?3, used_cpu_s = used_cpu_s + ?4, \
                 finished_at = CASE WHEN done + ?2 = total THEN ?5 END, \
                 expires_at = CASE WHEN done + ?2 = total THEN ?5 + ttl_s END WHERE id = ?1",
                params![id, count, committed.failed as i64, committed.cpu_s, unix_now()],
            )
            .map_err(err("counting a shard's runs done"))?;
            tx.commit().map_err(err("committing a shard"))?;
            Ok(true)
        });
        Box::pin(async move {
            let counted = commit.await?;
            if counted {
                store.announce(job, ChangeKind::Progress);
            }
            Ok(counted)
        })
    }

    fn shard_rows(&self, job: Uuid, stats_from: usize) -> Stored<'_, Vec<ShardRow>> {
        self.blocking(move |c| {
            c.prepare_cached(
                "SELECT shard, first, count, state, object, checksum, CASE WHEN shard >= ?2 THEN stats END \
                 FROM shards WHERE job_id = ?1 ORDER BY shard",
            )
            .map_err(err("reading a study's shards"))?
            .query_map(params![job.to_string(), stats_from as i64], |r| {
                let object: Option<String> = r.get(4)?;
                let checksum: Option<String> = r.get(5)?;
                Ok(ShardRow {
                    shard: r.get::<_, i64>(0)? as usize,
                    first: r.get::<_, i64>(1)? as usize,
                    count: r.get::<_, i64>(2)? as usize,
                    state: r.get(3)?,
                    object: object.zip(checksum),
                    stats: r.get(6)?,
                })
            })
            .map_err(err("reading a study's shards"))?
            .collect::<Result<_, _>>()
            .map_err(err("reading a study's shards"))
        })
    }

    fn shard_values(&self, job: Uuid, shard: usize) -> Stored<'_, Vec<u8>> {
        self.blocking(move |c| {
            c.query_row(
                "SELECT vals FROM shard_values WHERE job_id = ?1 AND shard = ?2",
                params![job.to_string(), shard as i64],
                |r| r.get(0),
            )
            .map_err(err("reading a shard's values"))
        })
    }

    fn expired_studies(&self) -> Stored<'_, Vec<Uuid>> {
        self.blocking(move |c| {
            let ids: Vec<String> = c
                .prepare_cached("SELECT id FROM jobs WHERE study IS NOT NULL AND expires_at <= ?1")
                .map_err(err("listing expired studies"))?
                .query_map(params![unix_now()], |r| r.get(0))
                .map_err(err("listing expired studies"))?
                .collect::<Result<_, _>>()
                .map_err(err("listing expired studies"))?;
            ids.iter().map(|id| job_id(id)).collect()
        })
    }

    fn study(&self, job: Uuid) -> Stored<'_, Option<String>> {
        self.blocking(move |c| {
            c.query_row("SELECT study FROM jobs WHERE id = ?1", params![job.to_string()], |r| r.get(0))
                .optional()
                .map(Option::flatten)
                .map_err(err("reading a study"))
        })
    }

    fn append_shards<'a>(
        &'a self,
        job: Uuid,
        shards: &'a [crate::jobs::study::NewShard],
    ) -> Stored<'a, Appended> {
        let shards = shards.to_vec();
        let store = self.clone();
        let append = self.blocking(move |c| {
            let tx = c.transaction().map_err(err("starting a transaction"))?;
            let key = job.to_string();
            let found: Option<(i64, i64, bool, i64, i64)> = tx
                .query_row(
                    "SELECT rowid, total, cancelled, \
                     (SELECT count(*) FROM shards WHERE job_id = ?1), \
                     (SELECT coalesce(max(first + count), 0) FROM shards WHERE job_id = ?1) \
                     FROM jobs WHERE id = ?1 AND study IS NOT NULL",
                    params![key],
                    |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?, r.get(4)?)),
                )
                .optional()
                .map_err(err("reading a study"))?;
            let Some((seq, total, cancelled, numbered, end)) = found else { return Ok(Appended::Stale) };
            let first = shards.first().map_or(end as usize, |s| s.first);
            let runs: usize = shards.iter().map(|s| s.count).sum();
            if cancelled || first != end as usize || first + runs > total as usize {
                return Ok(Appended::Stale);
            }
            insert_shards(&tx, &key, seq, numbered as usize, &shards)?;
            tx.commit().map_err(err("committing the shards"))?;
            Ok(Appended::Added)
        });
        Box::pin(async move {
            let appended = append.await?;
            if appended == Appended::Added {
                store.announce(job, ChangeKind::Submitted);
            }
            Ok(appended)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// SQLite's plan for `sql`, one line per step.
    fn plan(conn: &Connection, sql: &str) -> Vec<String> {
        let mut statement = conn.prepare(&format!("EXPLAIN QUERY PLAN {sql}")).unwrap();
        // Unbound parameters are NULL: the plan does not depend on their values.
        let mut rows = statement.raw_query();
        let mut steps = Vec::new();
        while let Some(row) = rows.next().unwrap() {
            steps.push(row.get::<_, String>(3).unwrap());
        }
        steps
    }

    /// The claim's cached statement keeps its compiled program when bound to new values (another
    /// time, another count), in both kinds of store: this build of SQLite (STAT4) would otherwise
    /// compile it again at the first step after each new binding.
    #[test]
    fn the_claim_is_not_compiled_again_for_new_values() {
        let dir = tempfile::tempdir().unwrap();
        let stores = [
            SqliteStore::in_memory().unwrap(),
            SqliteStore::open(&dir.path().join("t.db"), &|_| None).unwrap(),
        ];
        for store in stores {
            let conn = store.0.conn.lock().unwrap();
            let mut claimable = conn.prepare_cached(CLAIMABLE_RUNS).unwrap();
            for (now, count) in [(1.0, 2), (2.5, 6), (4.0, 1)] {
                assert_eq!(claimable.query_map(params![now, count], |_| Ok(())).unwrap().count(), 0);
            }
            let recompiled = claimable.get_status(rusqlite::StatementStatus::RePrepare);
            assert_eq!(recompiled, 0, "{store:?}: compiled again {recompiled} times");
        }
    }

    #[test]
    fn per_run_statements_scan_no_table() {
        let mut conn = Connection::open_in_memory().unwrap();
        migrations(MIGRATIONS.len()).to_latest(&mut conn).unwrap();
        let per_run =
            [CLAIMABLE_RUNS, CLAIM_RUN, JOB_TERMS, MARK_STARTED, RENEW_LEASES, RECORD_RUN, COUNT_RUN_DONE];
        for sql in per_run.into_iter().chain([QUEUED_RUNS]) {
            let steps = plan(&conn, sql);
            assert!(!steps.is_empty(), "{sql}: no plan");
            // "SCAN runs USING INDEX ..." walks a partial index of the unfinished runs only.
            let full_scans: Vec<_> =
                steps.iter().filter(|s| s.starts_with("SCAN") && !s.contains("INDEX")).collect();
            assert!(full_scans.is_empty(), "{sql}: {full_scans:?} in {steps:?}");
        }
        // Without the lease owner's index, the renewal scans every run.
        conn.execute_batch("DROP INDEX runs_by_lease_owner").unwrap();
        assert!(plan(&conn, RENEW_LEASES).iter().any(|s| s == "SCAN runs"));
    }
}
