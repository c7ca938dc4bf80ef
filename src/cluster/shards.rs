//! Studies' shards in the shared queue: the same rows and rules as the SQLite store's
//! (`migrations/postgres/0006_studies.sql`), claimed with `FOR UPDATE SKIP LOCKED` so that
//! concurrent workers never take the same shard, leased on the database's clock, and committed
//! once, in the statement that counts the shard's runs done.

use sqlx::Row;
use uuid::Uuid;

use super::{CHANGES, Cluster, err, kind_suffix, limits_at, mark_started, parse_id};
use crate::jobs::StoreError;
use crate::jobs::store::{
    Appended, ChangeKind, ClaimedShard, CommittedShard, HeldRun, NewStudy, ShardRow, ShardStore, Stored,
};
use crate::jobs::study::NewShard;

/// Inserts a study's record and its queued shards, in the job's transaction.
pub(super) async fn insert_study(
    tx: &mut sqlx::Transaction<'_, sqlx::Postgres>,
    id: Uuid,
    seq: i64,
    study: NewStudy<'_>,
) -> Result<(), StoreError> {
    sqlx::query("UPDATE jobs SET study = $2 WHERE id = $1")
        .bind(id.to_string())
        .bind(study.record)
        .execute(&mut **tx)
        .await
        .map_err(err("storing the study"))?;
    insert_shards(tx, id, seq, 0, study.shards).await
}

/// Inserts a study's queued shards, numbered from `from`.
async fn insert_shards(
    tx: &mut sqlx::Transaction<'_, sqlx::Postgres>,
    id: Uuid,
    seq: i64,
    from: usize,
    shards: &[NewShard],
) -> Result<(), StoreError> {
    let numbers: Vec<i32> = (from as i32..(from + shards.len()) as i32).collect();
    let firsts: Vec<i32> = shards.iter().map(|s| s.first as i32).collect();
    let counts: Vec<i32> = shards.iter().map(|s| s.count as i32).collect();
    let values: Vec<Vec<u8>> = shards.iter().map(|s| s.values.clone()).collect();
    sqlx::query(
        "INSERT INTO shards (job_id, job_seq, shard, first, count, vals) \
         SELECT $1, $2, * FROM UNNEST($3::int4[], $4::int4[], $5::int4[], $6::bytea[])",
    )
    .bind(id.to_string())
    .bind(seq)
    .bind(numbers)
    .bind(firsts)
    .bind(counts)
    .bind(values)
    .execute(&mut **tx)
    .await
    .map_err(err("inserting shards"))?;
    Ok(())
}

impl Cluster {
    async fn claim_shards_now(
        &self,
        worker: &str,
        count: usize,
        lease_s: f64,
    ) -> Result<Vec<ClaimedShard>, StoreError> {
        let mut tx = self.db.begin().await.map_err(err("starting a transaction"))?;
        let rows = sqlx::query(
            "WITH picked AS ( \
                 SELECT job_id, shard FROM shards \
                 WHERE state = 'queued' OR (state = 'running' AND lease_expires_at < now()) \
                 ORDER BY job_seq, shard LIMIT $2 FOR UPDATE SKIP LOCKED) \
             UPDATE shards s SET state = 'running', lease_owner = $1, attempts = s.attempts + 1, \
                 lease_expires_at = now() + make_interval(secs => $3) \
             FROM picked, jobs j \
             WHERE s.job_id = picked.job_id AND s.shard = picked.shard AND j.id = s.job_id \
             RETURNING s.job_id, s.shard, s.first, s.count, s.vals, j.study, j.cancelled, \
                 j.max_steps, j.max_rules, j.max_samples, s.attempts",
        )
        .bind(worker)
        .bind(count as i64)
        .bind(lease_s)
        .fetch_all(&mut *tx)
        .await
        .map_err(err("claiming shards"))?;
        mark_started(&mut tx, &rows).await?;
        tx.commit().await.map_err(err("committing the claim"))?;
        rows.iter()
            .map(|r| {
                Ok(ClaimedShard {
                    job: parse_id(r.get(0))?,
                    shard: r.get::<i32, _>(1) as usize,
                    first: r.get::<i32, _>(2) as usize,
                    count: r.get::<i32, _>(3) as usize,
                    values: r.get(4),
                    study: r.get::<Option<String>, _>(5).unwrap_or_default(),
                    cancelled: r.get(6),
                    limits: limits_at(r, 7),
                    attempts: r.get::<i32, _>(10).max(0) as u32,
                })
            })
            .collect()
    }

    async fn commit_shard_now(
        &self,
        worker: &str,
        job: Uuid,
        shard: usize,
        committed: CommittedShard,
    ) -> Result<bool, StoreError> {
        let counted = sqlx::query(
            "WITH updated AS ( \
                 UPDATE shards SET state = 'committed', object = $3, checksum = $4, stats = $5, failed = $6, \
                     cpu_s = $7, committed_by = $8, lease_owner = NULL, lease_expires_at = NULL \
                 WHERE job_id = $1 AND shard = $2 AND state IN ('queued', 'running') RETURNING job_id, count), \
             counted AS ( \
                 UPDATE jobs SET done = done + u.count, failed = failed + $6, used_cpu_s = used_cpu_s + $7, \
                     finished_at = CASE WHEN done + u.count = total THEN extract(epoch FROM now()) END, \
                     expires_at = CASE WHEN done + u.count = total THEN extract(epoch FROM now()) + ttl_s END \
                 FROM updated u WHERE id = u.job_id RETURNING id) \
             SELECT pg_notify($9, id || $10) FROM counted",
        )
        .bind(job.to_string())
        .bind(shard as i32)
        .bind(committed.object)
        .bind(committed.checksum)
        .bind(committed.stats)
        .bind(committed.failed as i32)
        .bind(committed.cpu_s)
        .bind(worker)
        .bind(CHANGES)
        .bind(kind_suffix(ChangeKind::Progress))
        .fetch_optional(&self.db)
        .await
        .map_err(err("committing a shard"))?;
        Ok(counted.is_some())
    }
}

impl ShardStore for Cluster {
    fn claim_shards<'a>(
        &'a self,
        worker: &'a str,
        count: usize,
        lease_s: f64,
    ) -> Stored<'a, Vec<ClaimedShard>> {
        Box::pin(self.claim_shards_now(worker, count, lease_s))
    }

    fn renew_shards<'a>(&'a self, worker: &'a str, lease_s: f64) -> Stored<'a, Vec<HeldRun>> {
        Box::pin(async move {
            let rows = sqlx::query(
                "UPDATE shards s SET lease_expires_at = now() + make_interval(secs => $2) FROM jobs j \
                 WHERE s.lease_owner = $1 AND s.state = 'running' AND j.id = s.job_id \
                 RETURNING s.job_id, s.shard, j.cancelled",
            )
            .bind(worker)
            .bind(lease_s)
            .fetch_all(&self.db)
            .await
            .map_err(err("renewing shard leases"))?;
            rows.iter().map(|r| Ok((parse_id(r.get(0))?, r.get::<i32, _>(1) as usize, r.get(2)))).collect()
        })
    }

    fn release_shard<'a>(&'a self, worker: &'a str, job: Uuid, shard: usize) -> Stored<'a, ()> {
        Box::pin(async move {
            sqlx::query(
                "UPDATE shards SET state = 'queued', lease_owner = NULL, lease_expires_at = NULL, \
                     attempts = attempts - 1 \
                 WHERE job_id = $1 AND shard = $2 AND lease_owner = $3 AND state = 'running'",
            )
            .bind(job.to_string())
            .bind(shard as i32)
            .bind(worker)
            .execute(&self.db)
            .await
            .map_err(err("releasing a shard"))?;
            Ok(())
        })
    }

    fn commit_shard<'a>(
        &'a self,
        worker: &'a str,
        job: Uuid,
        shard: usize,
        committed: CommittedShard,
    ) -> Stored<'a, bool> {
        Box::pin(self.commit_shard_now(worker, job, shard, committed))
    }

    fn shard_rows(&self, job: Uuid, stats_from: usize) -> Stored<'_, Vec<ShardRow>> {
        Box::pin(async move {
            let rows = sqlx::query(
                "SELECT shard, first, count, state, object, checksum, CASE WHEN shard >= $2 THEN stats END \
                 FROM shards WHERE job_id = $1 ORDER BY shard",
            )
            .bind(job.to_string())
            .bind(stats_from as i32)
            .fetch_all(&self.db)
            .await
            .map_err(err("reading a study's shards"))?;
            Ok(rows
                .iter()
                .map(|r| {
                    let object: Option<String> = r.get(4);
                    let checksum: Option<String> = r.get(5);
                    ShardRow {
                        shard: r.get::<i32, _>(0) as usize,
                        first: r.get::<i32, _>(1) as usize,
                        count: r.get::<i32, _>(2) as usize,
                        state: r.get(3),
                        object: object.zip(checksum),
                        stats: r.get(6),
                    }
                })
                .collect())
        })
    }

    fn shard_values(&self, job: Uuid, shard: usize) -> Stored<'_, Vec<u8>> {
        Box::pin(async move {
            sqlx::query_scalar("SELECT vals FROM shards WHERE job_id = $1 AND shard = $2")
                .bind(job.to_string())
                .bind(shard as i32)
                .fetch_one(&self.db)
                .await
                .map_err(err("reading a shard's values"))
        })
    }

    fn expired_studies(&self) -> Stored<'_, Vec<Uuid>> {
        Box::pin(async move {
            let rows = sqlx::query(
                "SELECT id FROM jobs WHERE study IS NOT NULL AND expires_at <= extract(epoch FROM now())",
            )
            .fetch_all(&self.db)
            .await
            .map_err(err("listing expired studies"))?;
            rows.iter().map(|r| parse_id(r.get(0))).collect()
        })
    }

    fn study(&self, job: Uuid) -> Stored<'_, Option<String>> {
        Box::pin(async move {
            let row = sqlx::query("SELECT study FROM jobs WHERE id = $1")
                .bind(job.to_string())
                .fetch_optional(&self.db)
                .await
                .map_err(err("reading a study"))?;
            Ok(row.and_then(|r| r.get::<Option<String>, _>(0)))
        })
    }

    fn append_shards<'a>(&'a self, job: Uuid, shards: &'a [NewShard]) -> Stored<'a, Appended> {
        Box::pin(self.append_shards_now(job, shards))
    }
}

impl Cluster {
    async fn append_shards_now(&self, job: Uuid, shards: &[NewShard]) -> Result<Appended, StoreError> {
        let mut tx = self.db.begin().await.map_err(err("starting a transaction"))?;
        // The job's row locked: two drivers appending at once append once.
        let found = sqlx::query(
            "SELECT seq, total, cancelled, \
             (SELECT count(*) FROM shards WHERE job_id = $1), \
             (SELECT coalesce(max(first + count), 0)::int8 FROM shards WHERE job_id = $1) \
             FROM jobs WHERE id = $1 AND study IS NOT NULL FOR UPDATE",
        )
        .bind(job.to_string())
        .fetch_optional(&mut *tx)
        .await
        .map_err(err("reading a study"))?;
        let Some(found) = found else { return Ok(Appended::Stale) };
        let (seq, total, cancelled, numbered, end): (i64, i32, bool, i64, i64) =
            (found.get(0), found.get(1), found.get(2), found.get(3), found.get(4));
        let first = shards.first().map_or(end as usize, |s| s.first);
        let runs: usize = shards.iter().map(|s| s.count).sum();
        if cancelled || first != end as usize || first + runs > total as usize {
            return Ok(Appended::Stale);
        }
        insert_shards(&mut tx, job, seq, numbered as usize, shards).await?;
        super::notify(&mut tx, job, ChangeKind::Submitted).await?;
        tx.commit().await.map_err(err("committing the shards"))?;
        Ok(Appended::Added)
    }
}
