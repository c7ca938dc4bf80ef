//! Jobs shared by many nodes through PostgreSQL (sqlx): any number of API
//! nodes (`torquelab serve --database-url`) write jobs and read their state,
//! and any number of workers (`torquelab worker`, or API nodes that also run
//! jobs) claim runs from one queue.
//!
//! - Claiming takes the oldest queued runs in chunks with `FOR UPDATE SKIP
//!   LOCKED`, so that concurrent workers never take the same run, and gives the
//!   claimer a lease it renews ([`worker`]). A run whose lease ran out (its
//!   worker crashed or lost the database) is claimable again.
//! - A result is written only while its run is unfinished, in the same
//!   statement that counts it done: each run's result is written exactly once,
//!   whoever finishes it first.
//! - Job state lives in the database only, so every node answers the same.
//!
//! Times are the database's clock (seconds since the epoch). Schema changes are
//! versioned migrations in `migrations/postgres/` (sqlx's migrator, which takes
//! an advisory lock so that nodes starting together migrate once).

pub mod worker;

use std::time::Duration;

use sqlx::migrate::{Migration, MigrationType, Migrator};
use sqlx::postgres::{PgConnectOptions, PgListener, PgPool, PgPoolOptions};
use sqlx::{Row, SqlSafeStr};
use tokio::sync::broadcast;
use uuid::Uuid;

pub use crate::jobs::Finished;
use crate::jobs::{
    JobInfo, JobState, Lookup, Progress, Refused, RunRow, RunState, SKIPPED, Submission, Summary,
};
use crate::sim::{Metrics, SimulationResult};
use crate::spec::{Limits, SimulationSpec};
use crate::store::{self, StoreError};
use crate::sweep::PlannedRun;

/// A query of the columns [`job_info`] reads, then `$rest`.
macro_rules! job_query {
    ($rest:literal) => {
        concat!("SELECT id, kind, created_at, total, done, failed, started, cancelled FROM jobs ", $rest)
    };
}

/// The schema's migrations, oldest first. Append; never edit a released one.
const MIGRATIONS: &[(&str, &str)] = &[
    ("jobs", include_str!("../../migrations/postgres/0001_jobs.sql")),
    ("summaries", include_str!("../../migrations/postgres/0002_summaries.sql")),
];

/// The channel on which the database announces job changes (the job's id as payload).
const CHANGES: &str = "torquelab_job_changes";

/// The transaction-level advisory lock that orders submissions (any 64-bit key
/// no other program on the database uses: "torquela" in ASCII).
const SUBMISSION_LOCK: i64 = 0x746f_7271_7565_6c61;

/// Runs inserted per statement when a job is submitted.
const INSERT_CHUNK: usize = 1000;

/// Claims of one run whose worker stopped before finishing it (its lease ran
/// out) after which it is recorded as failed rather than claimed again, so
/// that a run that kills its workers cannot take the cluster down one worker at a time.
pub const MAX_ATTEMPTS: i32 = 5;

fn err(what: &'static str) -> impl Fn(sqlx::Error) -> StoreError {
    move |e| {
        let message = format!("{what}: {e}");
        match e {
            sqlx::Error::PoolTimedOut | sqlx::Error::PoolClosed | sqlx::Error::Io(_) => {
                StoreError::unreachable(message)
            }
            _ => StoreError::new(message),
        }
    }
}

/// A connection pool on the shared database.
#[derive(Debug, Clone)]
pub struct Cluster {
    db: PgPool,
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
    /// Record it as failed: its stored spec does not parse (the message says why).
    Broken(String),
}

impl Cluster {
    /// Connects to `url` with at most `connections` connections, as
    /// `application_name` (what `pg_stat_activity` shows), and applies the
    /// migrations the database has not seen. A database that does not answer
    /// yet, or is still starting, is given 30 s. With `sslmode=require`,
    /// `verify-ca` or `verify-full` in the URL the connection uses TLS (rustls;
    /// the CA from `sslrootcert`, or the Web PKI roots).
    pub async fn connect(url: &str, connections: u32, application_name: &str) -> Result<Self, StoreError> {
        let options: PgConnectOptions =
            url.parse().map_err(|e| StoreError::new(format!("the database URL: {e}")))?;
        let options = options.application_name(application_name);
        let deadline = std::time::Instant::now() + Duration::from_secs(30);
        let db = loop {
            let pool = PgPoolOptions::new()
                .max_connections(connections.max(2))
                .acquire_timeout(Duration::from_secs(5))
                .connect_with(options.clone())
                .await;
            match pool {
                Ok(db) => break db,
                Err(e) if transient(&e) && std::time::Instant::now() < deadline => {
                    tracing::warn!("connecting to PostgreSQL: {e}; retrying");
                    tokio::time::sleep(Duration::from_millis(500)).await;
                }
                Err(e) => return Err(err("connecting to PostgreSQL")(e)),
            }
        };
        let migrations = MIGRATIONS
            .iter()
            .enumerate()
            .map(|(i, (name, sql))| {
                Migration::new(i as i64 + 1, (*name).into(), MigrationType::Simple, sql.into_sql_str(), false)
            })
            .collect();
        // A node older than the schema still starts (migrations only add), for rolling upgrades.
        let mut migrator = Migrator::with_migrations(migrations);
        migrator.set_ignore_missing(true);
        migrator
            .run(&db)
            .await
            .map_err(|e| StoreError::new(format!("migrating the PostgreSQL schema: {e}")))?;
        Ok(Self { db })
    }

    /// The ids of jobs as they change (a run started or finished, a
    /// cancellation), announced by the database when the change commits, from
    /// a listener task that reconnects by itself.
    pub async fn changes(&self) -> Result<broadcast::Sender<Uuid>, StoreError> {
        let mut listener =
            PgListener::connect_with(&self.db).await.map_err(err("listening for job changes"))?;
        listener.listen(CHANGES).await.map_err(err("listening for job changes"))?;
        let (changes, _) = broadcast::channel(1024);
        let sender = changes.clone();
        tokio::spawn(async move {
            loop {
                match listener.recv().await {
                    Ok(n) => {
                        if let Ok(id) = Uuid::parse_str(n.payload()) {
                            let _ = sender.send(id);
                        }
                    }
                    Err(e) => {
                        tracing::warn!("listening for job changes: {e}; reconnecting");
                        tokio::time::sleep(Duration::from_secs(1)).await;
                    }
                }
            }
        });
        Ok(changes)
    }

    /// Runs queued and running, over every job and node.
    pub async fn queue_counts(&self) -> Result<(i64, i64), StoreError> {
        let row = sqlx::query(
            "SELECT count(*) FILTER (WHERE state = 'queued'), count(*) FILTER (WHERE state = 'running') \
             FROM runs WHERE state IN ('queued', 'running')",
        )
        .fetch_one(&self.db)
        .await
        .map_err(err("counting queued runs"))?;
        Ok((row.get(0), row.get(1)))
    }

    /// True when the database answers.
    pub async fn ping(&self) -> bool {
        sqlx::query("SELECT 1").execute(&self.db).await.is_ok()
    }

    /// Writes a job and its queued runs in one transaction, or returns the job an
    /// earlier submission with the same Idempotency-Key created (and false).
    pub async fn submit(
        &self,
        submission: &Submission,
        runs: &[PlannedRun],
        limits: &Limits,
        ttl_s: Option<f64>,
        max_queued: usize,
    ) -> Result<(JobInfo, bool), Refused> {
        let store_err = |e: StoreError| {
            if e.unreachable { Refused::Unreachable(e.to_string()) } else { Refused::Store(e.to_string()) }
        };
        if let Some(earlier) = self.by_key(submission).await.map_err(store_err)? {
            return earlier;
        }
        let mut tx = self.db.begin().await.map_err(err("starting a transaction")).map_err(store_err)?;
        // One submission at a time across all nodes, so that two of them cannot
        // both see room for their runs in the queue (held until commit).
        sqlx::query("SELECT pg_advisory_xact_lock($1)")
            .bind(SUBMISSION_LOCK)
            .execute(&mut *tx)
            .await
            .map_err(err("waiting for other submissions"))
            .map_err(store_err)?;
        let queued: i64 = sqlx::query_scalar("SELECT count(*) FROM runs WHERE state = 'queued'")
            .fetch_one(&mut *tx)
            .await
            .map_err(err("counting queued runs"))
            .map_err(store_err)?;
        if queued as usize + runs.len() > max_queued {
            return Err(Refused::QueueFull);
        }
        let id = Uuid::new_v4();
        let (key, hash) = submission.idempotency.clone().unzip();
        let request = serde_json::to_string(&submission.request).expect("requests serialise");
        let inserted = sqlx::query(
            "INSERT INTO jobs (id, kind, created_at, request, total, max_steps, max_rules, max_samples, ttl_s, \
             idempotency_key, request_hash) \
             VALUES ($1, $2, extract(epoch FROM now()), $3, $4, $5, $6, $7, $8, $9, $10) \
             ON CONFLICT (idempotency_key) DO NOTHING RETURNING seq",
        )
        .bind(id.to_string())
        .bind(&submission.kind)
        .bind(request)
        .bind(runs.len() as i32)
        .bind(limits.max_steps as i64)
        .bind(limits.max_rules as i64)
        .bind(limits.max_recorded_samples as i64)
        .bind(ttl_s)
        .bind(key)
        .bind(hash)
        .fetch_optional(&mut *tx)
        .await
        .map_err(err("inserting the job"))
        .map_err(store_err)?;
        let Some(row) = inserted else {
            // Another node took the key between the lookup and the insert.
            drop(tx);
            return match self.by_key(submission).await.map_err(store_err)? {
                Some(earlier) => earlier,
                None => Err(Refused::Store("the Idempotency-Key's job vanished".into())),
            };
        };
        insert_runs(&mut tx, id, row.get(0), runs).await.map_err(store_err)?;
        tx.commit().await.map_err(err("committing the job")).map_err(store_err)?;
        let info = self.info(id).await.map_err(store_err)?;
        Ok((info.ok_or_else(|| Refused::Store("the job vanished after its insert".into()))?, true))
    }

    /// The job an earlier submission with this Idempotency-Key created, if any:
    /// Ok when the request is the same, refused otherwise.
    async fn by_key(
        &self,
        submission: &Submission,
    ) -> Result<Option<Result<(JobInfo, bool), Refused>>, StoreError> {
        let Some((key, hash)) = &submission.idempotency else { return Ok(None) };
        let row = sqlx::query("SELECT id, request_hash FROM jobs WHERE idempotency_key = $1")
            .bind(key)
            .fetch_optional(&self.db)
            .await
            .map_err(err("looking up the Idempotency-Key"))?;
        let Some(row) = row else { return Ok(None) };
        let id = parse_id(row.get(0))?;
        if row.get::<Option<String>, _>(1).as_ref() != Some(hash) {
            return Ok(Some(Err(Refused::KeyReused(id))));
        }
        Ok(self.info(id).await?.map(|info| Ok((info, false))))
    }

    /// Removes the jobs whose time to live has ended, remembering their ids.
    pub async fn expire(&self) -> Result<(), StoreError> {
        sqlx::query(
            "WITH gone AS (DELETE FROM jobs WHERE expires_at <= extract(epoch FROM now()) RETURNING id) \
             INSERT INTO expired_jobs (id, expired_at) SELECT id, extract(epoch FROM now()) FROM gone \
             ON CONFLICT DO NOTHING",
        )
        .execute(&self.db)
        .await
        .map_err(err("expiring jobs"))?;
        Ok(())
    }

    /// The job with this id, or whether it expired.
    /// A job past its time to live answers as expired at once, whether or not
    /// [`Cluster::expire`] has removed it yet (reads never delete).
    pub async fn lookup(&self, id: Uuid) -> Result<Lookup<JobInfo>, StoreError> {
        if let Some(info) = self.info(id).await? {
            return Ok(Lookup::Found(info));
        }
        let expired = sqlx::query(
            "SELECT 1 FROM expired_jobs WHERE id = $1 \
             UNION ALL SELECT 1 FROM jobs WHERE id = $1 AND expires_at <= extract(epoch FROM now())",
        )
        .bind(id.to_string())
        .fetch_optional(&self.db)
        .await
        .map_err(err("looking up expired jobs"))?;
        Ok(if expired.is_some() { Lookup::Expired } else { Lookup::Missing })
    }

    async fn info(&self, id: Uuid) -> Result<Option<JobInfo>, StoreError> {
        let row = sqlx::query(job_query!(
            "WHERE id = $1 AND NOT coalesce(expires_at <= extract(epoch FROM now()), FALSE)"
        ))
        .bind(id.to_string())
        .fetch_optional(&self.db)
        .await
        .map_err(err("reading a job"))?;
        row.map(|r| job_info(&r)).transpose()
    }

    /// Jobs newest first, `offset..offset + limit`, and the total count.
    pub async fn list(&self, offset: usize, limit: usize) -> Result<(Vec<JobInfo>, usize), StoreError> {
        let rows = sqlx::query(job_query!(
            "WHERE NOT coalesce(expires_at <= extract(epoch FROM now()), FALSE) ORDER BY seq DESC OFFSET $1 LIMIT $2"
        ))
            .bind(offset as i64)
            .bind(limit as i64)
            .fetch_all(&self.db)
            .await
            .map_err(err("listing jobs"))?;
        let total: i64 = sqlx::query_scalar(
            "SELECT count(*) FROM jobs WHERE NOT coalesce(expires_at <= extract(epoch FROM now()), FALSE)",
        )
        .fetch_one(&self.db)
        .await
        .map_err(err("counting jobs"))?;
        Ok((rows.iter().map(job_info).collect::<Result<_, _>>()?, total as usize))
    }

    /// The run table of a job, `offset..offset + limit`.
    pub async fn rows(&self, id: Uuid, offset: usize, limit: usize) -> Result<Vec<RunRow>, StoreError> {
        let rows = sqlx::query(
            "SELECT idx, parameters, state, message, metrics FROM runs \
             WHERE job_id = $1 AND idx >= $2 ORDER BY idx LIMIT $3",
        )
        .bind(id.to_string())
        .bind(offset as i32)
        .bind(limit.min(i32::MAX as usize) as i64)
        .fetch_all(&self.db)
        .await
        .map_err(err("reading runs"))?;
        rows.iter()
            .map(|r| {
                let state = parse_state(r.get(2))?;
                let metrics: Option<String> = r.get(4);
                let message: Option<String> = r.get(3);
                Ok(RunRow {
                    index: r.get::<i32, _>(0) as usize,
                    parameters: parse_json(r.get(1), "run parameters")?,
                    state,
                    message,
                    metrics: metrics.map(|m| parse_json(&m, "run metrics")).transpose()?,
                })
            })
            .collect()
    }

    /// Statistics over a job's finished runs: computed once the job has ended
    /// and kept with it, so that reading a finished job does not read every run again.
    pub async fn summary(&self, id: Uuid) -> Result<Summary, StoreError> {
        let kept = sqlx::query("SELECT summary, done = total FROM jobs WHERE id = $1")
            .bind(id.to_string())
            .fetch_optional(&self.db)
            .await
            .map_err(err("reading a job's summary"))?;
        let Some(kept) = kept else { return Ok(Summary::default()) };
        if let Some(summary) = kept.get::<Option<String>, _>(0) {
            return parse_json(&summary, "a job's summary");
        }
        let ended: bool = kept.get(1);
        let rows = sqlx::query(
            "SELECT idx, state, metrics FROM runs WHERE job_id = $1 AND metrics IS NOT NULL ORDER BY idx",
        )
        .bind(id.to_string())
        .fetch_all(&self.db)
        .await
        .map_err(err("reading run metrics"))?;
        let finished = rows
            .iter()
            .map(|r| {
                let status = parse_state(r.get(1))?.result_status();
                let metrics: Metrics = parse_json(r.get(2), "run metrics")?;
                Ok((r.get::<i32, _>(0) as usize, status, metrics))
            })
            .collect::<Result<Vec<_>, StoreError>>()?;
        let summary = Summary::of(&finished);
        if ended {
            sqlx::query("UPDATE jobs SET summary = $2 WHERE id = $1 AND summary IS NULL")
                .bind(id.to_string())
                .bind(serde_json::to_string(&summary).expect("summaries serialise"))
                .execute(&self.db)
                .await
                .map_err(err("keeping a job's summary"))?;
        }
        Ok(summary)
    }

    /// The full result of a run: None when the job has no such run, the run's
    /// state when it has no result.
    pub async fn result(
        &self,
        id: Uuid,
        index: usize,
    ) -> Result<Option<Result<SimulationResult, RunState>>, StoreError> {
        let Ok(index) = i32::try_from(index) else { return Ok(None) };
        let row = sqlx::query("SELECT state, result FROM runs WHERE job_id = $1 AND idx = $2")
            .bind(id.to_string())
            .bind(index)
            .fetch_optional(&self.db)
            .await
            .map_err(err("reading a result"))?;
        let Some(row) = row else { return Ok(None) };
        let state = parse_state(row.get(0))?;
        Ok(Some(match row.get::<Option<Vec<u8>>, _>(1) {
            Some(blob) => Ok(store::decode_result(&blob)?),
            None => Err(state),
        }))
    }

    /// Cancels a job: its queued runs are skipped at once, and the workers
    /// running the others stop them at their next lease renewal. Returns the
    /// job as it is after that, or None when it had already ended.
    pub async fn cancel(&self, id: Uuid) -> Result<Option<JobInfo>, StoreError> {
        let mut tx = self.db.begin().await.map_err(err("starting a transaction"))?;
        let marked = sqlx::query(
            "UPDATE jobs SET cancelled = TRUE WHERE id = $1 AND NOT cancelled AND done < total RETURNING id",
        )
        .bind(id.to_string())
        .fetch_optional(&mut *tx)
        .await
        .map_err(err("cancelling the job"))?;
        if marked.is_none() {
            return Ok(None);
        }
        sqlx::query(
            "WITH skipped AS (UPDATE runs SET state = 'cancelled', message = $2 \
                              WHERE job_id = $1 AND state = 'queued' RETURNING 1), \
                  n AS (SELECT count(*)::int AS n FROM skipped) \
             UPDATE jobs SET done = done + n.n, \
                 finished_at = CASE WHEN done + n.n = total THEN extract(epoch FROM now()) END, \
                 expires_at = CASE WHEN done + n.n = total THEN extract(epoch FROM now()) + ttl_s END \
             FROM n WHERE id = $1",
        )
        .bind(id.to_string())
        .bind(SKIPPED)
        .execute(&mut *tx)
        .await
        .map_err(err("skipping queued runs"))?;
        sqlx::query("SELECT pg_notify($1, $2)")
            .bind(CHANGES)
            .bind(id.to_string())
            .execute(&mut *tx)
            .await
            .map_err(err("announcing the cancellation"))?;
        tx.commit().await.map_err(err("committing the cancellation"))?;
        self.info(id).await
    }

    /// Claims up to `count` runs for `worker`, oldest job first, with a lease of
    /// `lease_s` seconds: queued runs, and running runs whose lease ran out.
    pub async fn claim(&self, worker: &str, count: usize, lease_s: f64) -> Result<Vec<Claimed>, StoreError> {
        let mut tx = self.db.begin().await.map_err(err("starting a transaction"))?;
        let rows = sqlx::query(
            "WITH picked AS ( \
                 SELECT job_id, idx FROM runs \
                 WHERE state = 'queued' OR (state = 'running' AND lease_expires_at < now()) \
                 ORDER BY job_seq, idx LIMIT $2 FOR UPDATE SKIP LOCKED) \
             UPDATE runs r SET state = 'running', lease_owner = $1, attempts = r.attempts + 1, \
                 lease_expires_at = now() + make_interval(secs => $3) \
             FROM picked, jobs j \
             WHERE r.job_id = picked.job_id AND r.idx = picked.idx AND j.id = r.job_id \
             RETURNING r.job_id, r.idx, r.spec, j.cancelled, j.max_steps, j.max_rules, j.max_samples, r.attempts",
        )
        .bind(worker)
        .bind(count as i64)
        .bind(lease_s)
        .fetch_all(&mut *tx)
        .await
        .map_err(err("claiming runs"))?;
        let mut jobs: Vec<String> = rows.iter().map(|r| r.get::<String, _>(0)).collect();
        jobs.sort();
        jobs.dedup();
        sqlx::query(
            "WITH started AS (UPDATE jobs SET started = TRUE WHERE id = ANY($1) AND NOT started RETURNING id) \
             SELECT pg_notify($2, id) FROM started",
        )
        .bind(&jobs)
        .bind(CHANGES)
        .execute(&mut *tx)
        .await
        .map_err(err("marking jobs started"))?;
        tx.commit().await.map_err(err("committing the claim"))?;
        rows.iter().map(claimed).collect()
    }

    /// Extends the leases `worker` holds. Returns the runs it still holds, each
    /// with whether its job was cancelled; a run missing from the answer was
    /// claimed by another worker after its lease ran out.
    pub async fn renew(&self, worker: &str, lease_s: f64) -> Result<Vec<(Uuid, usize, bool)>, StoreError> {
        let rows = sqlx::query(
            "UPDATE runs r SET lease_expires_at = now() + make_interval(secs => $2) FROM jobs j \
             WHERE r.lease_owner = $1 AND r.state = 'running' AND j.id = r.job_id \
             RETURNING r.job_id, r.idx, j.cancelled",
        )
        .bind(worker)
        .bind(lease_s)
        .fetch_all(&self.db)
        .await
        .map_err(err("renewing leases"))?;
        rows.iter().map(|r| Ok((parse_id(r.get(0))?, r.get::<i32, _>(1) as usize, r.get(2)))).collect()
    }

    /// Puts a run `worker` holds back in the queue (it was interrupted on
    /// purpose, which does not count as an attempt).
    pub async fn release(&self, worker: &str, job: Uuid, index: usize) -> Result<(), StoreError> {
        sqlx::query(
            "UPDATE runs SET state = 'queued', lease_owner = NULL, lease_expires_at = NULL, \
                 attempts = attempts - 1 \
             WHERE job_id = $1 AND idx = $2 AND lease_owner = $3 AND state = 'running'",
        )
        .bind(job.to_string())
        .bind(index as i32)
        .bind(worker)
        .execute(&self.db)
        .await
        .map_err(err("releasing a run"))?;
        Ok(())
    }

    /// Records how a run ended and counts it done, unless it is finished
    /// already (then nothing is written and the answer is false).
    pub async fn finish(
        &self,
        worker: &str,
        job: Uuid,
        index: usize,
        finished: Finished,
    ) -> Result<bool, StoreError> {
        let written = sqlx::query(
            "WITH updated AS ( \
                 UPDATE runs SET state = $3, message = $4, metrics = $5, result = $6, finished_by = $7, \
                     lease_owner = NULL, lease_expires_at = NULL \
                 WHERE job_id = $1 AND idx = $2 AND state IN ('queued', 'running') RETURNING job_id), \
             counted AS ( \
                 UPDATE jobs SET done = done + 1, failed = failed + $8, \
                     finished_at = CASE WHEN done + 1 = total THEN extract(epoch FROM now()) END, \
                     expires_at = CASE WHEN done + 1 = total THEN extract(epoch FROM now()) + ttl_s END \
                 WHERE id IN (SELECT job_id FROM updated) RETURNING id) \
             SELECT pg_notify($9, id) FROM counted",
        )
        .bind(job.to_string())
        .bind(index as i32)
        .bind(finished.state.as_str())
        .bind(finished.message)
        .bind(finished.metrics)
        .bind(finished.result)
        .bind(worker)
        .bind(i32::from(finished.state == RunState::Failed))
        .bind(CHANGES)
        .fetch_optional(&self.db)
        .await
        .map_err(err("recording a run"))?;
        Ok(written.is_some())
    }
}

/// Inserts the queued runs of job `id` (its sequence number `seq`), a chunk per statement.
async fn insert_runs(
    tx: &mut sqlx::Transaction<'_, sqlx::Postgres>,
    id: Uuid,
    seq: i64,
    runs: &[PlannedRun],
) -> Result<(), StoreError> {
    for chunk in runs.chunks(INSERT_CHUNK) {
        let indices: Vec<i32> = chunk.iter().map(|r| r.index as i32).collect();
        let parameters: Vec<String> = chunk
            .iter()
            .map(|r| serde_json::to_string(&r.parameters).expect("parameters serialise"))
            .collect();
        let specs: Vec<String> =
            chunk.iter().map(|r| serde_json::to_string(&r.spec).expect("specs serialise")).collect();
        sqlx::query(
            "INSERT INTO runs (job_id, job_seq, idx, parameters, spec) \
             SELECT $1, $2, * FROM UNNEST($3::int4[], $4::text[], $5::text[])",
        )
        .bind(id.to_string())
        .bind(seq)
        .bind(indices)
        .bind(parameters)
        .bind(specs)
        .execute(&mut **tx)
        .await
        .map_err(err("inserting runs"))?;
    }
    Ok(())
}

/// A claimed run from a row of the claim's answer.
fn claimed(r: &sqlx::postgres::PgRow) -> Result<Claimed, StoreError> {
    let attempts: i32 = r.get(7);
    let work = if r.get::<bool, _>(3) {
        Work::Skip
    } else if attempts > MAX_ATTEMPTS {
        Work::Broken(format!(
            "its worker stopped during each of its {MAX_ATTEMPTS} attempts (a crash, a kill or a lost \
             connection), so it is not tried again"
        ))
    } else {
        match parse_json(r.get(2), "its stored spec") {
            Ok(spec) => Work::Run(Box::new(spec)),
            Err(e) => Work::Broken(e.to_string()),
        }
    };
    Ok(Claimed {
        job: parse_id(r.get(0))?,
        index: r.get::<i32, _>(1) as usize,
        work,
        limits: Limits {
            max_steps: r.get::<i64, _>(4) as u64,
            max_rules: r.get::<i64, _>(5) as usize,
            max_recorded_samples: r.get::<i64, _>(6) as u64,
        },
    })
}

/// True for errors that waiting may cure: no answer yet, or a database still starting.
fn transient(e: &sqlx::Error) -> bool {
    match e {
        // TLS failures (an unverifiable certificate) arrive as invalid data; waiting does not cure them.
        sqlx::Error::Io(io) => io.kind() != std::io::ErrorKind::InvalidData,
        sqlx::Error::PoolTimedOut => true,
        // 57P03: cannot_connect_now (starting up or shutting down).
        sqlx::Error::Database(db) => db.code().as_deref() == Some("57P03"),
        _ => false,
    }
}

fn job_info(r: &sqlx::postgres::PgRow) -> Result<JobInfo, StoreError> {
    let (total, done, failed): (i32, i32, i32) = (r.get(3), r.get(4), r.get(5));
    let (started, cancelled): (bool, bool) = (r.get(6), r.get(7));
    let state = JobState::of(done as usize, total as usize, failed > 0, started, cancelled);
    Ok(JobInfo {
        id: parse_id(r.get(0))?,
        kind: r.get(1),
        created_at: r.get(2),
        progress: Progress { done: done as usize, total: total as usize, state },
    })
}

fn parse_id(id: &str) -> Result<Uuid, StoreError> {
    Uuid::parse_str(id).map_err(|e| StoreError::new(format!("a stored job id {id:?}: {e}")))
}

fn parse_json<T: serde::de::DeserializeOwned>(text: &str, what: &str) -> Result<T, StoreError> {
    serde_json::from_str(text).map_err(|e| StoreError::new(format!("{what}: {e}")))
}

fn parse_state(state: &str) -> Result<RunState, StoreError> {
    RunState::parse(state).ok_or_else(|| StoreError::new(format!("a stored run state {state:?}")))
}
