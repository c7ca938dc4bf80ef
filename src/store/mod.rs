//! Durable jobs in SQLite (rusqlite, bundled): the job requests, every run's
//! state and metrics, and each result compressed with zstd. The job manager
//! writes through to it and reloads it at start, so that a restart or a crash
//! loses nothing submitted. Schema changes are versioned migrations
//! (`migrations/sqlite/`, applied in order at open, tracked by SQLite's
//! `user_version`), so a database written by an older version opens in a newer one.
//!
//! Calls are synchronous: they come from the pool's worker threads (a run's
//! result) and from request handlers (submissions, reads), one connection
//! behind a mutex, in WAL mode.

use std::path::Path;
use std::sync::Mutex;

use rusqlite::{Connection, OptionalExtension, params};
use rusqlite_migration::{M, Migrations};

/// The schema's migrations, oldest first. Append; never edit a released one.
pub const MIGRATIONS: &[&str] = &[
    include_str!("../../migrations/sqlite/0001_jobs.sql"),
    include_str!("../../migrations/sqlite/0002_idempotency_retention.sql"),
    include_str!("../../migrations/sqlite/0003_run_specs.sql"),
];

/// Migrations `0..count` (tests open a database written by an older version with it).
pub fn migrations(count: usize) -> Migrations<'static> {
    Migrations::new(MIGRATIONS[..count].iter().map(|sql| M::up(sql)).collect())
}

/// A store error, with what was being done.
#[derive(Debug, thiserror::Error)]
#[error("job store: {message}")]
pub struct StoreError {
    message: String,
    /// The database could not be reached (worth retrying later), rather than refusing the operation.
    pub unreachable: bool,
}

impl StoreError {
    /// An error with this message.
    pub fn new(message: impl Into<String>) -> Self {
        Self { message: message.into(), unreachable: false }
    }

    /// The database did not answer.
    pub fn unreachable(message: impl Into<String>) -> Self {
        Self { message: message.into(), unreachable: true }
    }
}

fn err(what: &str) -> impl Fn(rusqlite::Error) -> StoreError + '_ {
    move |e| StoreError::new(format!("{what}: {e}"))
}

/// A job as written at submission.
#[derive(Debug, Clone)]
pub struct NewJob<'a> {
    /// Identifier.
    pub id: &'a str,
    /// batch, sweep or monte_carlo.
    pub kind: &'a str,
    /// Seconds since the epoch.
    pub created_at: f64,
    /// The JobRequest as JSON.
    pub request: &'a str,
    /// JSON of each run's parameter values, in run order.
    pub parameters: Vec<String>,
    /// JSON of each run's spec as accepted, in run order.
    pub specs: Vec<String>,
    /// The limits the runs were accepted under.
    pub limits: torquelab_core::spec::Limits,
    /// The client's Idempotency-Key and the hash of the request it came with.
    pub idempotency: Option<(&'a str, &'a str)>,
}

/// A finished run, as written.
#[derive(Debug, Clone, Copy)]
pub struct FinishedRun<'a> {
    /// Its job's id.
    pub job: &'a str,
    /// Its index in the job.
    pub index: usize,
    /// completed, diverged, cancelled or failed.
    pub state: &'a str,
    /// The result's message, or why it failed.
    pub message: Option<&'a str>,
    /// Metrics as JSON.
    pub metrics: Option<&'a str>,
    /// The encoded result.
    pub result: Option<&'a [u8]>,
}

/// A stored job, as read back at start.
#[derive(Debug, Clone)]
pub struct StoredJob {
    /// Identifier.
    pub id: String,
    /// Kind.
    pub kind: String,
    /// Seconds since the epoch.
    pub created_at: f64,
    /// The JobRequest as JSON.
    pub request: String,
    /// Whether the client cancelled it.
    pub cancelled: bool,
    /// When it expires (seconds since the epoch), once finished and with a time to live.
    pub expires_at: Option<f64>,
    /// Its idempotency key and request hash.
    pub idempotency: Option<(String, String)>,
    /// The limits its runs were accepted under (none for jobs stored before the
    /// runs' specs were).
    pub limits: Option<torquelab_core::spec::Limits>,
    /// Its runs, in order.
    pub runs: Vec<StoredRun>,
}

/// A stored run (without its result, which is read on demand).
#[derive(Debug, Clone)]
pub struct StoredRun {
    /// JSON of its parameter values.
    pub parameters: String,
    /// queued, or the final state.
    pub state: String,
    /// The result's message.
    pub message: Option<String>,
    /// JSON of its metrics.
    pub metrics: Option<String>,
    /// JSON of its spec as accepted (none for jobs stored before specs were).
    pub spec: Option<String>,
}

/// The SQLite job store.
pub struct Store {
    conn: Mutex<Connection>,
}

impl std::fmt::Debug for Store {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Store")
    }
}

impl Store {
    /// Opens (creating it if needed) the database at `path`, in WAL mode, and
    /// applies the migrations it has not seen.
    pub fn open(path: &Path) -> Result<Self, StoreError> {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir)
                .map_err(|e| StoreError::new(format!("creating {}: {e}", dir.display())))?;
        }
        let mut conn = Connection::open(path).map_err(err("opening the database"))?;
        // Results are blobs of a few hundred kB: large pages keep their overflow chains short.
        conn.pragma_update(None, "page_size", 65536).map_err(err("setting the page size"))?;
        conn.pragma_update(None, "journal_mode", "WAL").map_err(err("enabling WAL"))?;
        conn.pragma_update(None, "synchronous", "NORMAL").map_err(err("setting synchronous"))?;
        conn.pragma_update(None, "foreign_keys", "ON").map_err(err("enabling foreign keys"))?;
        conn.busy_timeout(std::time::Duration::from_secs(10)).map_err(err("setting the busy timeout"))?;
        migrations(MIGRATIONS.len())
            .to_latest(&mut conn)
            .map_err(|e| StoreError::new(format!("migrating {}: {e}", path.display())))?;
        Ok(Self { conn: Mutex::new(conn) })
    }

    fn with<T>(&self, f: impl FnOnce(&mut Connection) -> Result<T, StoreError>) -> Result<T, StoreError> {
        f(&mut self.conn.lock().expect("store lock"))
    }

    /// Writes a new job and its queued runs, in one transaction.
    pub fn insert_job(&self, job: &NewJob<'_>) -> Result<(), StoreError> {
        self.with(|c| {
            let tx = c.transaction().map_err(err("starting a transaction"))?;
            let (key, hash) = job.idempotency.unzip();
            tx.execute(
                "INSERT INTO jobs (id, kind, created_at, request, total, idempotency_key, request_hash, \
                 max_steps, max_rules, max_samples) \
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10)",
                params![
                    job.id,
                    job.kind,
                    job.created_at,
                    job.request,
                    job.parameters.len() as i64,
                    key,
                    hash,
                    job.limits.max_steps.min(i64::MAX as u64) as i64,
                    job.limits.max_rules.min(i64::MAX as usize) as i64,
                    job.limits.max_recorded_samples.min(i64::MAX as u64) as i64,
                ],
            )
            .map_err(err("inserting the job"))?;
            {
                let mut insert = tx
                    .prepare(
                        "INSERT INTO runs (job_id, idx, parameters, spec, state) VALUES (?1, ?2, ?3, ?4, 'queued')",
                    )
                    .map_err(err("preparing the runs"))?;
                for (i, (p, spec)) in job.parameters.iter().zip(&job.specs).enumerate() {
                    insert.execute(params![job.id, i as i64, p, spec]).map_err(err("inserting a run"))?;
                }
            }
            tx.commit().map_err(err("committing the job"))
        })
    }

    /// Records finished runs (state, message, metrics, compressed result) in
    /// one transaction. Only runs still queued are updated, so each result is written once.
    pub fn finish_runs(&self, runs: &[FinishedRun<'_>]) -> Result<(), StoreError> {
        self.with(|c| {
            let tx = c.transaction().map_err(err("starting a transaction"))?;
            {
                let mut update = tx
                    .prepare_cached(
                        "UPDATE runs SET state = ?3, message = ?4, metrics = ?5, result = ?6 \
                         WHERE job_id = ?1 AND idx = ?2 AND state = 'queued'",
                    )
                    .map_err(err("preparing a run update"))?;
                for r in runs {
                    update
                        .execute(params![r.job, r.index as i64, r.state, r.message, r.metrics, r.result])
                        .map_err(err("recording a run"))?;
                }
            }
            tx.commit().map_err(err("committing finished runs"))
        })
    }

    /// Marks a job finished at `at`; with a time to live it expires `ttl_s` later.
    pub fn finish_job(&self, job: &str, at: f64, ttl_s: Option<f64>) -> Result<(), StoreError> {
        self.with(|c| {
            c.execute(
                "UPDATE jobs SET finished_at = ?2, expires_at = ?3 WHERE id = ?1",
                params![job, at, ttl_s.map(|t| at + t)],
            )
            .map_err(err("finishing the job"))?;
            Ok(())
        })
    }

    /// Deletes a job that could not be queued after all.
    pub fn delete_job(&self, job: &str) -> Result<(), StoreError> {
        self.with(|c| {
            c.execute("DELETE FROM runs WHERE job_id = ?1", params![job]).map_err(err("deleting runs"))?;
            c.execute("DELETE FROM jobs WHERE id = ?1", params![job]).map_err(err("deleting the job"))?;
            Ok(())
        })
    }

    /// Marks a job cancelled.
    pub fn cancel_job(&self, job: &str) -> Result<(), StoreError> {
        self.with(|c| {
            c.execute("UPDATE jobs SET cancelled = 1 WHERE id = ?1", params![job])
                .map_err(err("cancelling"))?;
            Ok(())
        })
    }

    /// The compressed result of a run, if it has one.
    pub fn result(&self, job: &str, index: usize) -> Result<Option<Vec<u8>>, StoreError> {
        self.with(|c| {
            c.query_row(
                "SELECT result FROM runs WHERE job_id = ?1 AND idx = ?2",
                params![job, index as i64],
                |r| r.get::<_, Option<Vec<u8>>>(0),
            )
            .optional()
            .map(Option::flatten)
            .map_err(err("reading a result"))
        })
    }

    /// Every stored job with its runs, oldest first.
    pub fn jobs(&self) -> Result<Vec<StoredJob>, StoreError> {
        self.with(|c| {
            let mut jobs = c
                .prepare(
                    "SELECT id, kind, created_at, request, cancelled, expires_at, idempotency_key, request_hash, \
                     max_steps, max_rules, max_samples FROM jobs ORDER BY created_at, rowid",
                )
                .map_err(err("listing jobs"))?
                .query_map([], |r| {
                    let key: Option<String> = r.get(6)?;
                    let hash: Option<String> = r.get(7)?;
                    let limits = match (r.get::<_, Option<i64>>(8)?, r.get::<_, Option<i64>>(9)?, r.get::<_, Option<i64>>(10)?) {
                        (Some(steps), Some(rules), Some(samples)) => Some(torquelab_core::spec::Limits {
                            max_steps: steps as u64,
                            max_rules: rules as usize,
                            max_recorded_samples: samples as u64,
                        }),
                        _ => None,
                    };
                    Ok(StoredJob {
                        id: r.get(0)?,
                        kind: r.get(1)?,
                        created_at: r.get(2)?,
                        request: r.get(3)?,
                        cancelled: r.get::<_, i64>(4)? != 0,
                        expires_at: r.get(5)?,
                        idempotency: key.zip(hash),
                        limits,
                        runs: Vec::new(),
                    })
                })
                .map_err(err("listing jobs"))?
                .collect::<Result<Vec<_>, _>>()
                .map_err(err("reading a job"))?;
            let mut runs = c
                .prepare("SELECT parameters, state, message, metrics, spec FROM runs WHERE job_id = ?1 ORDER BY idx")
                .map_err(err("listing runs"))?;
            for job in &mut jobs {
                job.runs = runs
                    .query_map(params![job.id], |r| {
                        Ok(StoredRun {
                            parameters: r.get(0)?,
                            state: r.get(1)?,
                            message: r.get(2)?,
                            metrics: r.get(3)?,
                            spec: r.get(4)?,
                        })
                    })
                    .map_err(err("listing runs"))?
                    .collect::<Result<Vec<_>, _>>()
                    .map_err(err("reading a run"))?;
            }
            Ok(jobs)
        })
    }

    /// Deletes the jobs whose time to live ended before `now`, remembering their ids.
    /// Returns the ids removed.
    pub fn expire(&self, now: f64) -> Result<Vec<String>, StoreError> {
        self.with(|c| {
            let tx = c.transaction().map_err(err("starting a transaction"))?;
            let ids: Vec<String> = tx
                .prepare("SELECT id FROM jobs WHERE expires_at IS NOT NULL AND expires_at <= ?1")
                .map_err(err("finding expired jobs"))?
                .query_map(params![now], |r| r.get(0))
                .map_err(err("finding expired jobs"))?
                .collect::<Result<_, _>>()
                .map_err(err("reading expired jobs"))?;
            for id in &ids {
                tx.execute(
                    "INSERT OR IGNORE INTO expired_jobs (id, expired_at) VALUES (?1, ?2)",
                    params![id, now],
                )
                .map_err(err("remembering an expired job"))?;
                tx.execute("DELETE FROM runs WHERE job_id = ?1", params![id])
                    .map_err(err("deleting runs"))?;
                tx.execute("DELETE FROM jobs WHERE id = ?1", params![id]).map_err(err("deleting a job"))?;
            }
            tx.commit().map_err(err("committing the expiry"))?;
            Ok(ids)
        })
    }

    /// Ids of jobs removed by retention.
    pub fn expired_ids(&self) -> Result<Vec<String>, StoreError> {
        self.with(|c| {
            c.prepare("SELECT id FROM expired_jobs")
                .map_err(err("listing expired jobs"))?
                .query_map([], |r| r.get(0))
                .map_err(err("listing expired jobs"))?
                .collect::<Result<_, _>>()
                .map_err(err("reading expired jobs"))
        })
    }
}

/// How a result is stored: `TLR1`, the length of a JSON header (the result
/// without its series, and the series' names and column counts), the header,
/// then every column of f64 samples (t first) in little-endian bytes,
/// each XORed with the sample before it, byte-shuffled (all first bytes, then
/// all second bytes, ...) and compressed
/// with zstd. Shuffling groups the slowly varying sign, exponent and high
/// mantissa bytes of smooth signals; zstd runs at level -1 (fast), because the
/// low mantissa bytes are noise that no level compresses. Encoding JSON and
/// compressing it instead costs over 20 times as much (docs/performance.md).
const MAGIC: &[u8; 4] = b"TLR1";

#[derive(serde::Serialize, serde::Deserialize)]
struct Header {
    result: crate::sim::SimulationResult,
    samples: usize,
    series: Vec<(crate::spec::SeriesName, usize)>,
}

/// Encodes a result for storage (see [`MAGIC`]).
pub fn encode_result(result: &crate::sim::SimulationResult) -> Vec<u8> {
    let present = result.series.present();
    let samples = result.series.t.len();
    let header = Header {
        result: crate::sim::SimulationResult { series: Default::default(), ..result.clone() },
        samples,
        series: present.iter().map(|(name, cols)| (*name, cols.len())).collect(),
    };
    let columns: Vec<&Vec<f64>> =
        std::iter::once(&result.series.t).chain(present.into_iter().flat_map(|(_, c)| c)).collect();
    let values = columns.len() * samples;
    let mut shuffled = vec![0u8; values * 8];
    for (c, column) in columns.iter().enumerate() {
        let mut previous = 0u64;
        for (k, x) in column.iter().enumerate() {
            // XOR with the previous sample: smooth signals share sign, exponent
            // and leading mantissa bits, which become zero bytes.
            let bits = x.to_bits();
            for (b, byte) in (bits ^ previous).to_le_bytes().into_iter().enumerate() {
                shuffled[b * values + c * samples + k] = byte;
            }
            previous = bits;
        }
    }
    let header = serde_json::to_vec(&header).expect("results serialise");
    let mut out = Vec::with_capacity(8 + header.len() + values * 4);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&(header.len() as u32).to_le_bytes());
    out.extend_from_slice(&header);
    out.extend_from_slice(&zstd::bulk::compress(&shuffled, -1).expect("compressing in memory cannot fail"));
    out
}

/// The inverse of [`encode_result`].
pub fn decode_result(blob: &[u8]) -> Result<crate::sim::SimulationResult, StoreError> {
    let bad = |what: &str| StoreError::new(format!("a stored result: {what}"));
    if blob.len() < 8 || &blob[..4] != MAGIC {
        return Err(bad("not in the TLR1 format"));
    }
    let len = u32::from_le_bytes(blob[4..8].try_into().expect("four bytes")) as usize;
    let header: Header = serde_json::from_slice(blob.get(8..8 + len).ok_or_else(|| bad("truncated header"))?)
        .map_err(|e| bad(&format!("its header: {e}")))?;
    let n_columns = 1 + header.series.iter().map(|(_, c)| c).sum::<usize>();
    let values = n_columns * header.samples;
    let shuffled = zstd::bulk::decompress(&blob[8 + len..], values * 8).map_err(|e| bad(&format!("{e}")))?;
    if shuffled.len() != values * 8 {
        return Err(bad("wrong number of samples"));
    }
    let column = |c: usize| -> Vec<f64> {
        let mut previous = 0u64;
        (0..header.samples)
            .map(|k| {
                previous ^= u64::from_le_bytes(std::array::from_fn(|b| {
                    shuffled[b * values + c * header.samples + k]
                }));
                f64::from_bits(previous)
            })
            .collect()
    };
    let mut result = header.result;
    result.series.t = column(0);
    let mut next = 1;
    for (name, count) in header.series {
        result.series.set(name, (next..next + count).map(column).collect());
        next += count;
    }
    Ok(result)
}
