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

use std::time::Duration;

use sqlx::migrate::{Migration, MigrationType, Migrator};
use sqlx::postgres::{PgConnectOptions, PgListener, PgPool, PgPoolOptions};
use sqlx::{Row, SqlSafeStr};
use tokio::sync::broadcast;
use uuid::Uuid;

use futures_util::future::BoxFuture;

use crate::job::JobKind;
pub use crate::jobs::store::{Appended, Claimed, LabelFilter, Work};
use crate::jobs::store::{
    Change, ChangeKind, ClaimedRow, FinishedMetrics, HeldRun, Inserted, JobRecord, JobStore, NewJob, Stored,
};
pub use crate::jobs::{Finished, MAX_ATTEMPTS};
use crate::jobs::{JobInfo, JobState, Progress, RunRow, RunState, SKIPPED, StoreError, Summary};
use crate::sim::{Metrics, SimulationResult};
use crate::spec::Limits;
use crate::sweep::PlannedRun;

/// A query of the columns [`job_info`] reads, then `$rest`.
macro_rules! job_query {
    ($rest:literal) => {
        concat!(
            "SELECT id, kind, created_at, total, done, failed, started, cancelled, \
             coalesce(expires_at <= extract(epoch FROM now()), FALSE), name, labels, \
             estimated_cpu_s, used_cpu_s FROM jobs ",
            $rest
        )
    };
}

mod shards;
use shards::insert_study;

/// The schema's migrations, oldest first. Append; never edit a released one.
const MIGRATIONS: &[(&str, &str)] = &[
    ("jobs", include_str!("../../migrations/postgres/0001_jobs.sql")),
    ("summaries", include_str!("../../migrations/postgres/0002_summaries.sql")),
    ("names", include_str!("../../migrations/postgres/0003_names.sql")),
    ("costs", include_str!("../../migrations/postgres/0004_costs.sql")),
    ("owners", include_str!("../../migrations/postgres/0005_owners.sql")),
    ("studies", include_str!("../../migrations/postgres/0006_studies.sql")),
    ("league_seeds", include_str!("../../migrations/postgres/0007_league_seeds.sql")),
];

/// The channel on which the database announces job changes (the payload: the job's id and the
/// change's kind, [`announcement`]).
const CHANGES: &str = "torquelab_job_changes";

/// The transaction-level advisory lock that orders submissions (any 64-bit key
/// no other program on the database uses: "torquela" in ASCII).
const SUBMISSION_LOCK: i64 = 0x746f_7271_7565_6c61;

/// Runs inserted per statement when a job is submitted.
const INSERT_CHUNK: usize = 1000;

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

/// A connection pool on the shared database, and the announcements of job
/// changes it listens to.
#[derive(Debug, Clone)]
pub struct Cluster {
    db: PgPool,
    changes: broadcast::Sender<Change>,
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
        let changes = listen(&db).await?;
        Ok(Self { db, changes })
    }

    /// Runs queued and running, over every job and node.
    async fn counts(&self) -> Result<(i64, i64), StoreError> {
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
    async fn answers(&self) -> bool {
        sqlx::query("SELECT 1").execute(&self.db).await.is_ok()
    }

    /// Writes a job and its queued runs in one transaction (see [`JobStore::insert`]).
    async fn insert_job(&self, job: NewJob<'_>) -> Result<Inserted, StoreError> {
        let mut tx = self.db.begin().await.map_err(err("starting a transaction"))?;
        // One submission at a time across all nodes, so that two of them cannot
        // both see room for their runs in the queue (held until commit).
        sqlx::query("SELECT pg_advisory_xact_lock($1)")
            .bind(SUBMISSION_LOCK)
            .execute(&mut *tx)
            .await
            .map_err(err("waiting for other submissions"))?;
        let queued: i64 = sqlx::query_scalar("SELECT count(*) FROM runs WHERE state = 'queued'")
            .fetch_one(&mut *tx)
            .await
            .map_err(err("counting queued runs"))?;
        if queued as usize + job.runs.len() > job.max_queued {
            return Ok(Inserted::QueueFull);
        }
        if let Some(owner) = job.owner.filter(|o| o.has_quota()) {
            // Under the submission lock: no other submission of this owner is between this count and the insert.
            let (active, held): (i64, f64) = sqlx::query_as(
                "SELECT count(*), coalesce(sum(greatest(coalesce(estimated_cpu_s, 0) - used_cpu_s, 0)), 0) \
                 FROM jobs WHERE owner = $1 AND done < total AND NOT cancelled",
            )
            .bind(&owner.name)
            .fetch_one(&mut *tx)
            .await
            .map_err(err("counting the owner's unfinished jobs"))?;
            if let Some(why) = owner.refusal(active as usize, held, job.estimated_cpu_s.unwrap_or(0.0)) {
                return Ok(Inserted::OverQuota(why));
            }
        }
        let (key, hash) = job.idempotency.unzip();
        let inserted = sqlx::query(
            "INSERT INTO jobs (id, kind, created_at, request, total, max_steps, max_rules, max_samples, ttl_s, \
             idempotency_key, request_hash, name, labels, estimated_cpu_s, owner) \
             VALUES ($1, $2, extract(epoch FROM now()), $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, $14) \
             ON CONFLICT (idempotency_key) DO NOTHING RETURNING seq, created_at",
        )
        .bind(job.id.to_string())
        .bind(job.kind.as_str())
        .bind(&job.request)
        .bind(job.total as i32)
        .bind(job.limits.max_steps as i64)
        .bind(job.limits.max_rules as i64)
        .bind(job.limits.max_recorded_samples as i64)
        .bind(job.ttl_s)
        .bind(key)
        .bind(hash)
        .bind(job.name)
        .bind((!job.labels.is_empty()).then(|| serde_json::to_string(job.labels).expect("labels serialise")))
        .bind(job.estimated_cpu_s)
        .bind(job.owner.map(|o| o.name.as_str()))
        .fetch_optional(&mut *tx)
        .await
        .map_err(err("inserting the job"))?;
        let Some(row) = inserted else { return Ok(Inserted::KeyTaken) };
        insert_runs(&mut tx, job.id, row.get(0), job.runs).await?;
        if let Some(study) = job.study {
            insert_study(&mut tx, job.id, row.get(0), study).await?;
        }
        notify(&mut tx, job.id, ChangeKind::Submitted).await?;
        tx.commit().await.map_err(err("committing the job"))?;
        let total = job.total;
        let progress = Progress { done: 0, total, state: JobState::of(0, total, false, false, false) };
        Ok(Inserted::Created(JobInfo {
            id: job.id,
            kind: job.kind,
            created_at: row.get(1),
            progress,
            name: job.name.map(str::to_string),
            labels: job.labels.clone(),
            estimated_cpu_s: job.estimated_cpu_s,
            used_cpu_s: 0.0,
        }))
    }

    /// Removes the jobs whose time to live has ended, remembering their ids.
    async fn expire(&self) -> Result<(), StoreError> {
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
    async fn record(&self, id: Uuid) -> Result<Option<JobRecord>, StoreError> {
        let row = sqlx::query(job_query!("WHERE id = $1"))
            .bind(id.to_string())
            .fetch_optional(&self.db)
            .await
            .map_err(err("reading a job"))?;
        row.map(|r| Ok(JobRecord { info: job_info(&r)?, expired: r.get(8) })).transpose()
    }

    /// Jobs newest first, `offset..offset + limit`, and the total count.
    async fn list_jobs(
        &self,
        offset: usize,
        limit: usize,
        label: LabelFilter,
    ) -> Result<(Vec<JobInfo>, usize), StoreError> {
        let (key, value) = label.unzip();
        let value = value.flatten();
        let rows = sqlx::query(job_query!(
            "WHERE NOT coalesce(expires_at <= extract(epoch FROM now()), FALSE) \
             AND ($3::text IS NULL OR (labels::jsonb ? $3 AND ($4::text IS NULL OR labels::jsonb ->> $3 = $4))) \
             ORDER BY seq DESC OFFSET $1 LIMIT $2"
        ))
        .bind(offset as i64)
        .bind(limit.min(i64::MAX as usize) as i64)
        .bind(&key)
        .bind(&value)
        .fetch_all(&self.db)
        .await
        .map_err(err("listing jobs"))?;
        let total: i64 = sqlx::query_scalar(
            "SELECT count(*) FROM jobs WHERE NOT coalesce(expires_at <= extract(epoch FROM now()), FALSE) \
             AND ($1::text IS NULL OR (labels::jsonb ? $1 AND ($2::text IS NULL OR labels::jsonb ->> $1 = $2)))",
        )
        .bind(&key)
        .bind(&value)
        .fetch_one(&self.db)
        .await
        .map_err(err("counting jobs"))?;
        Ok((rows.iter().map(job_info).collect::<Result<_, _>>()?, total as usize))
    }

    /// The run table of a job, `offset..offset + limit`.
    async fn run_rows(&self, id: Uuid, offset: usize, limit: usize) -> Result<Vec<RunRow>, StoreError> {
        let rows = sqlx::query(
            "SELECT idx, parameters, state, message, metrics, name FROM runs \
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
                    name: r.get(5),
                    parameters: parse_json(r.get(1), "run parameters")?,
                    state,
                    message,
                    metrics: metrics.map(|m| parse_json(&m, "run metrics")).transpose()?,
                })
            })
            .collect()
    }

    async fn metrics_of_finished(&self, id: Uuid) -> Result<Vec<FinishedMetrics>, StoreError> {
        let rows = sqlx::query(
            "SELECT idx, state, metrics FROM runs WHERE job_id = $1 AND metrics IS NOT NULL ORDER BY idx",
        )
        .bind(id.to_string())
        .fetch_all(&self.db)
        .await
        .map_err(err("reading run metrics"))?;
        rows.iter()
            .map(|r| {
                let status = parse_state(r.get(1))?.result_status();
                let metrics: Metrics = parse_json(r.get(2), "run metrics")?;
                Ok((r.get::<i32, _>(0) as usize, status, metrics))
            })
            .collect()
    }

    async fn summary_kept(&self, id: Uuid) -> Result<Option<Summary>, StoreError> {
        let kept: Option<Option<String>> = sqlx::query_scalar("SELECT summary FROM jobs WHERE id = $1")
            .bind(id.to_string())
            .fetch_optional(&self.db)
            .await
            .map_err(err("reading a job's summary"))?;
        kept.flatten().map(|s| parse_json(&s, "a job's summary")).transpose()
    }

    async fn summary_keep(&self, id: Uuid, summary: &Summary) -> Result<(), StoreError> {
        sqlx::query("UPDATE jobs SET summary = $2 WHERE id = $1 AND summary IS NULL")
            .bind(id.to_string())
            .bind(serde_json::to_string(summary).expect("summaries serialise"))
            .execute(&self.db)
            .await
            .map_err(err("keeping a job's summary"))?;
        Ok(())
    }

    /// The full result of a run: None when the job has no such run, the run's
    /// state when it has no result.
    async fn run_result(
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
            Some(blob) => Ok(crate::codec::decode_result(&blob).map_err(StoreError::new)?),
            None => Err(state),
        }))
    }

    /// Cancels a job: its queued runs are skipped at once, and the workers
    /// running the others stop them when they hear of it. False when it had already ended.
    async fn cancel_job(&self, id: Uuid) -> Result<bool, StoreError> {
        let mut tx = self.db.begin().await.map_err(err("starting a transaction"))?;
        let marked = sqlx::query(
            "UPDATE jobs SET cancelled = TRUE WHERE id = $1 AND NOT cancelled AND done < total RETURNING id",
        )
        .bind(id.to_string())
        .fetch_optional(&mut *tx)
        .await
        .map_err(err("cancelling the job"))?;
        if marked.is_none() {
            return Ok(false);
        }
        sqlx::query(
            "WITH skipped AS (UPDATE runs SET state = 'cancelled', message = $2 \
                              WHERE job_id = $1 AND state = 'queued' RETURNING 1), \
                  skipped_shards AS (UPDATE shards SET state = 'skipped' \
                              WHERE job_id = $1 AND state = 'queued' RETURNING count), \
                  stored AS (SELECT (SELECT count(*)::int FROM runs WHERE job_id = $1) \
                               + (SELECT coalesce(sum(count), 0)::int FROM shards WHERE job_id = $1) AS n), \
                  n AS (SELECT (SELECT count(*)::int FROM skipped) \
                               + (SELECT coalesce(sum(count), 0)::int FROM skipped_shards) \
                               + greatest(0, (SELECT total FROM jobs WHERE id = $1) - stored.n) AS n FROM stored) \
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
        notify(&mut tx, id, ChangeKind::Cancelled).await?;
        tx.commit().await.map_err(err("committing the cancellation"))?;
        Ok(true)
    }

    /// Claims up to `count` runs for `worker`, oldest job first, with a lease of
    /// `lease_s` seconds: queued runs, and running runs whose lease ran out.
    async fn claim_runs(
        &self,
        worker: &str,
        count: usize,
        lease_s: f64,
    ) -> Result<Vec<ClaimedRow>, StoreError> {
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
        mark_started(&mut tx, &rows).await?;
        tx.commit().await.map_err(err("committing the claim"))?;
        rows.iter().map(claimed_row).collect()
    }

    /// Extends the leases `worker` holds. Returns the runs it still holds, each
    /// with whether its job was cancelled; a run missing from the answer was
    /// claimed by another worker after its lease ran out.
    async fn renew_leases(&self, worker: &str, lease_s: f64) -> Result<Vec<(Uuid, usize, bool)>, StoreError> {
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
    async fn release_run(&self, worker: &str, job: Uuid, index: usize) -> Result<(), StoreError> {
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
    async fn finish_run(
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
                 UPDATE jobs SET done = done + 1, failed = failed + $8, used_cpu_s = used_cpu_s + $10, \
                     finished_at = CASE WHEN done + 1 = total THEN extract(epoch FROM now()) END, \
                     expires_at = CASE WHEN done + 1 = total THEN extract(epoch FROM now()) + ttl_s END \
                 WHERE id IN (SELECT job_id FROM updated) RETURNING id) \
             SELECT pg_notify($9, id || $11) FROM counted",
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
        .bind(finished.cpu_s)
        .bind(kind_suffix(ChangeKind::Progress))
        .fetch_optional(&self.db)
        .await
        .map_err(err("recording a run"))?;
        Ok(written.is_some())
    }
}

impl Cluster {
    /// Appends queued runs to a job (see [`JobStore::append`]).
    async fn append_runs(
        &self,
        id: Uuid,
        runs: &[PlannedRun],
        not_run: &[(usize, String)],
        max_queued: usize,
    ) -> Result<Appended, StoreError> {
        let first = runs.first().map_or(0, |r| r.index);
        let mut tx = self.db.begin().await.map_err(err("starting a transaction"))?;
        sqlx::query("SELECT pg_advisory_xact_lock($1)")
            .bind(SUBMISSION_LOCK)
            .execute(&mut *tx)
            .await
            .map_err(err("waiting for other submissions"))?;
        let job = sqlx::query(
            "SELECT seq, total, cancelled, (SELECT count(*) FROM runs WHERE job_id = $1) FROM jobs \
             WHERE id = $1 FOR UPDATE",
        )
        .bind(id.to_string())
        .fetch_optional(&mut *tx)
        .await
        .map_err(err("reading a job"))?;
        let Some(job) = job else { return Ok(Appended::Stale) };
        let (seq, total, cancelled, stored): (i64, i32, bool, i64) =
            (job.get(0), job.get(1), job.get(2), job.get(3));
        if cancelled || stored as usize != first || first + runs.len() > total as usize {
            return Ok(Appended::Stale);
        }
        let queued: i64 = sqlx::query_scalar("SELECT count(*) FROM runs WHERE state = 'queued'")
            .fetch_one(&mut *tx)
            .await
            .map_err(err("counting queued runs"))?;
        if queued as usize + runs.len() > max_queued {
            return Ok(Appended::QueueFull);
        }
        insert_runs(&mut tx, id, seq, runs).await?;
        if !not_run.is_empty() {
            let (indices, messages): (Vec<i32>, Vec<String>) =
                not_run.iter().map(|(i, m)| (*i as i32, m.clone())).unzip();
            sqlx::query(
                "UPDATE runs SET state = 'cancelled', message = n.message \
                 FROM UNNEST($2::int4[], $3::text[]) AS n(idx, message) \
                 WHERE runs.job_id = $1 AND runs.idx = n.idx",
            )
            .bind(id.to_string())
            .bind(indices)
            .bind(messages)
            .execute(&mut *tx)
            .await
            .map_err(err("recording runs not run"))?;
            count_done(&mut tx, id, not_run.len()).await?;
        }
        notify(&mut tx, id, ChangeKind::Submitted).await?;
        tx.commit().await.map_err(err("committing the runs"))?;
        Ok(Appended::Added)
    }

    /// Skips those of `indices` still queued (see [`JobStore::skip`]).
    async fn skip_runs(&self, id: Uuid, indices: &[usize], message: &str) -> Result<usize, StoreError> {
        let indices: Vec<i32> = indices.iter().map(|i| *i as i32).collect();
        let mut tx = self.db.begin().await.map_err(err("starting a transaction"))?;
        let skipped = sqlx::query(
            "UPDATE runs SET state = 'cancelled', message = $3 \
             WHERE job_id = $1 AND idx = ANY($2) AND state = 'queued'",
        )
        .bind(id.to_string())
        .bind(indices)
        .bind(message)
        .execute(&mut *tx)
        .await
        .map_err(err("skipping runs"))?
        .rows_affected();
        if skipped > 0 {
            count_done(&mut tx, id, skipped as usize).await?;
            notify(&mut tx, id, ChangeKind::Progress).await?;
        }
        tx.commit().await.map_err(err("committing skipped runs"))?;
        Ok(skipped as usize)
    }
}

/// Counts `n` more runs of job `id` done, finishing it when they were its last.
async fn count_done(
    tx: &mut sqlx::Transaction<'_, sqlx::Postgres>,
    id: Uuid,
    n: usize,
) -> Result<(), StoreError> {
    sqlx::query(
        "UPDATE jobs SET done = done + $2, \
             finished_at = CASE WHEN done + $2 = total THEN extract(epoch FROM now()) END, \
             expires_at = CASE WHEN done + $2 = total THEN extract(epoch FROM now()) + ttl_s END \
         WHERE id = $1",
    )
    .bind(id.to_string())
    .bind(n as i32)
    .execute(&mut **tx)
    .await
    .map_err(err("counting runs done"))?;
    Ok(())
}

/// Announces a change of job `id` when the transaction commits.
async fn notify(
    tx: &mut sqlx::Transaction<'_, sqlx::Postgres>,
    id: Uuid,
    kind: ChangeKind,
) -> Result<(), StoreError> {
    sqlx::query("SELECT pg_notify($1, $2)")
        .bind(CHANGES)
        .bind(announcement(&id.to_string(), kind))
        .execute(&mut **tx)
        .await
        .map_err(err("announcing a change"))?;
    Ok(())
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
        let names: Vec<Option<String>> = chunk.iter().map(|r| r.spec.name.clone()).collect();
        sqlx::query(
            "INSERT INTO runs (job_id, job_seq, idx, parameters, spec, name) \
             SELECT $1, $2, * FROM UNNEST($3::int4[], $4::text[], $5::text[], $6::text[])",
        )
        .bind(id.to_string())
        .bind(seq)
        .bind(indices)
        .bind(parameters)
        .bind(specs)
        .bind(names)
        .execute(&mut **tx)
        .await
        .map_err(err("inserting runs"))?;
    }
    Ok(())
}

/// Marks the jobs of claimed rows (their first column, the job's id) started, announcing each
/// job that starts now.
async fn mark_started(
    tx: &mut sqlx::Transaction<'_, sqlx::Postgres>,
    rows: &[sqlx::postgres::PgRow],
) -> Result<(), StoreError> {
    let mut jobs: Vec<String> = rows.iter().map(|r| r.get::<String, _>(0)).collect();
    jobs.sort();
    jobs.dedup();
    sqlx::query(
        "WITH started AS (UPDATE jobs SET started = TRUE WHERE id = ANY($1) AND NOT started RETURNING id) \
         SELECT pg_notify($2, id || $3) FROM started",
    )
    .bind(&jobs)
    .bind(CHANGES)
    .bind(kind_suffix(ChangeKind::Progress))
    .execute(&mut **tx)
    .await
    .map_err(err("marking jobs started"))?;
    Ok(())
}

/// A claimed run from a row of the claim's answer.
fn claimed_row(r: &sqlx::postgres::PgRow) -> Result<ClaimedRow, StoreError> {
    Ok(ClaimedRow {
        job: parse_id(r.get(0))?,
        index: r.get::<i32, _>(1) as usize,
        spec: r.get(2),
        cancelled: r.get(3),
        attempts: r.get::<i32, _>(7).max(0) as u32,
        limits: limits_at(r, 4),
    })
}

/// The limits a job was accepted under, from its `max_steps`, `max_rules` and `max_samples`
/// at columns `first..first + 3` of a row.
fn limits_at(r: &sqlx::postgres::PgRow, first: usize) -> Limits {
    Limits {
        max_steps: r.get::<i64, _>(first) as u64,
        max_rules: r.get::<i64, _>(first + 1) as usize,
        max_recorded_samples: r.get::<i64, _>(first + 2) as u64,
        // The arm and the cost were checked against the accepting node's limits at submission.
        max_joints: usize::MAX,
        max_run_cost_s: f64::INFINITY,
        max_response_values: u64::MAX,
        max_urdf_bytes: usize::MAX,
        max_urdf_links: usize::MAX,
    }
}

/// The payload announcing a change of kind `kind` of the job `id`: "<id><suffix>", with the
/// kind's [`kind_suffix`].
fn announcement(id: &str, kind: ChangeKind) -> String {
    format!("{id}{}", kind_suffix(kind))
}

/// What follows the job's id in an announcement of kind `kind` (" progress"); SQL that announces
/// jobs it picks itself appends it to each id (`id || $n`).
fn kind_suffix(kind: ChangeKind) -> String {
    format!(" {}", kind.as_str())
}

/// The change a payload of [`announcement`] announces.
fn parse_announcement(payload: &str) -> Option<Change> {
    let (id, kind) = payload.split_once(' ')?;
    Some(Change { job: Uuid::parse_str(id).ok()?, kind: ChangeKind::parse(kind)? })
}

/// A listener on the announcement channel, in a task that reconnects by
/// itself, and the sender it feeds.
async fn listen(db: &PgPool) -> Result<broadcast::Sender<Change>, StoreError> {
    let mut listener = PgListener::connect_with(db).await.map_err(err("listening for job changes"))?;
    listener.listen(CHANGES).await.map_err(err("listening for job changes"))?;
    let (changes, _) = broadcast::channel(1024);
    let sender = changes.clone();
    tokio::spawn(async move {
        loop {
            match listener.recv().await {
                Ok(n) => match parse_announcement(n.payload()) {
                    Some(change) => {
                        let _ = sender.send(change);
                    }
                    None => {
                        tracing::warn!("an announcement of a job change not understood: {:?}", n.payload())
                    }
                },
                Err(e) => {
                    tracing::warn!("listening for job changes: {e}; reconnecting");
                    tokio::time::sleep(Duration::from_secs(1)).await;
                }
            }
        }
    });
    Ok(changes)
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
    let labels: Option<String> = r.get(10);
    Ok(JobInfo {
        id: parse_id(r.get(0))?,
        kind: parse_kind(r.get(1))?,
        created_at: r.get(2),
        progress: Progress { done: done as usize, total: total as usize, state },
        name: r.get(9),
        labels: labels.map(|l| parse_json(&l, "a job's labels")).transpose()?.unwrap_or_default(),
        estimated_cpu_s: r.get(11),
        used_cpu_s: r.get(12),
    })
}

fn parse_id(id: &str) -> Result<Uuid, StoreError> {
    Uuid::parse_str(id).map_err(|e| StoreError::new(format!("a stored job id {id:?}: {e}")))
}

fn parse_kind(kind: &str) -> Result<JobKind, StoreError> {
    kind.parse().map_err(StoreError::new)
}

fn parse_json<T: serde::de::DeserializeOwned>(text: &str, what: &str) -> Result<T, StoreError> {
    serde_json::from_str(text).map_err(|e| StoreError::new(format!("{what}: {e}")))
}

fn parse_state(state: &str) -> Result<RunState, StoreError> {
    RunState::parse(state).ok_or_else(|| StoreError::new(format!("a stored run state {state:?}")))
}

impl JobStore for Cluster {
    fn insert<'a>(&'a self, job: NewJob<'a>) -> Stored<'a, Inserted> {
        Box::pin(self.insert_job(job))
    }
    fn by_key<'a>(&'a self, key: &'a str) -> Stored<'a, Option<(Uuid, Option<String>)>> {
        Box::pin(async move {
            let row = sqlx::query("SELECT id, request_hash FROM jobs WHERE idempotency_key = $1")
                .bind(key)
                .fetch_optional(&self.db)
                .await
                .map_err(err("looking up the Idempotency-Key"))?;
            row.map(|r| Ok((parse_id(r.get(0))?, r.get(1)))).transpose()
        })
    }
    fn job(&self, id: Uuid) -> Stored<'_, Option<JobRecord>> {
        Box::pin(self.record(id))
    }
    fn tombstone(&self, id: Uuid) -> Stored<'_, bool> {
        Box::pin(async move {
            let found = sqlx::query("SELECT 1 FROM expired_jobs WHERE id = $1")
                .bind(id.to_string())
                .fetch_optional(&self.db)
                .await
                .map_err(err("looking up expired jobs"))?;
            Ok(found.is_some())
        })
    }
    fn list(&self, offset: usize, limit: usize, label: LabelFilter) -> Stored<'_, (Vec<JobInfo>, usize)> {
        Box::pin(self.list_jobs(offset, limit, label))
    }
    fn rows(&self, id: Uuid, offset: usize, limit: usize) -> Stored<'_, Vec<RunRow>> {
        Box::pin(self.run_rows(id, offset, limit))
    }
    fn finished_metrics(&self, id: Uuid) -> Stored<'_, Vec<FinishedMetrics>> {
        Box::pin(self.metrics_of_finished(id))
    }
    fn kept_summary(&self, id: Uuid) -> Stored<'_, Option<Summary>> {
        Box::pin(self.summary_kept(id))
    }
    fn keep_summary<'a>(&'a self, id: Uuid, summary: &'a Summary) -> Stored<'a, ()> {
        Box::pin(self.summary_keep(id, summary))
    }
    fn cancel(&self, id: Uuid) -> Stored<'_, bool> {
        Box::pin(self.cancel_job(id))
    }
    fn result(&self, id: Uuid, index: usize) -> Stored<'_, Option<Result<SimulationResult, RunState>>> {
        Box::pin(self.run_result(id, index))
    }
    fn purge(&self) -> Stored<'_, ()> {
        Box::pin(self.expire())
    }
    fn claim<'a>(&'a self, worker: &'a str, count: usize, lease_s: f64) -> Stored<'a, Vec<ClaimedRow>> {
        Box::pin(self.claim_runs(worker, count, lease_s))
    }
    fn renew<'a>(&'a self, worker: &'a str, lease_s: f64) -> Stored<'a, Vec<HeldRun>> {
        Box::pin(self.renew_leases(worker, lease_s))
    }
    fn release<'a>(&'a self, worker: &'a str, job: Uuid, index: usize) -> Stored<'a, ()> {
        Box::pin(self.release_run(worker, job, index))
    }
    fn finish<'a>(
        &'a self,
        worker: &'a str,
        job: Uuid,
        index: usize,
        finished: Finished,
    ) -> Stored<'a, bool> {
        Box::pin(self.finish_run(worker, job, index, finished))
    }
    fn append<'a>(
        &'a self,
        id: Uuid,
        runs: &'a [PlannedRun],
        not_run: &'a [(usize, String)],
        max_queued: usize,
    ) -> Stored<'a, Appended> {
        Box::pin(self.append_runs(id, runs, not_run, max_queued))
    }
    fn skip<'a>(&'a self, id: Uuid, indices: &'a [usize], message: &'a str) -> Stored<'a, usize> {
        Box::pin(self.skip_runs(id, indices, message))
    }
    fn request(&self, id: Uuid) -> Stored<'_, Option<(JobKind, String)>> {
        Box::pin(async move {
            let row = sqlx::query("SELECT kind, request FROM jobs WHERE id = $1")
                .bind(id.to_string())
                .fetch_optional(&self.db)
                .await
                .map_err(err("reading a job's request"))?;
            row.map(|r| Ok((parse_kind(r.get(0))?, r.get(1)))).transpose()
        })
    }
    fn unfinished(&self, kind: JobKind) -> Stored<'_, Vec<Uuid>> {
        Box::pin(async move {
            let ids: Vec<String> = sqlx::query_scalar(
                "SELECT id FROM jobs WHERE kind = $1 AND done < total AND NOT cancelled ORDER BY seq",
            )
            .bind(kind.as_str())
            .fetch_all(&self.db)
            .await
            .map_err(err("listing unfinished jobs"))?;
            ids.iter().map(|id| parse_id(id)).collect()
        })
    }
    fn changes(&self) -> broadcast::Receiver<Change> {
        self.changes.subscribe()
    }
    fn queue_counts(&self) -> Stored<'_, (i64, i64)> {
        Box::pin(self.counts())
    }
    fn ping(&self) -> BoxFuture<'_, bool> {
        Box::pin(self.answers())
    }
    fn is_shared(&self) -> bool {
        true
    }
    fn shards(&self) -> Option<&dyn crate::jobs::store::ShardStore> {
        Some(self)
    }

    fn is_ephemeral(&self) -> bool {
        false
    }
}
