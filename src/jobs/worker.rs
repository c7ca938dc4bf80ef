//! The worker: claims job runs from a store in chunks, runs them on the
//! executor, renews its leases, and writes each outcome as it finishes. One
//! loop for both stores: `torquelab serve` runs one beside the API on its own
//! database (and with `--database-url` unless `--api-only`); `torquelab
//! worker` runs one alone on the shared queue (`torquelab worker`, `src/cli/worker.rs`).
//!
//! It claims again when a run ends, when the store announces a change (a new
//! job), and every `poll_s` while it has room; it claims before its threads run
//! dry, once the runs waiting on its pool are down to half a chunk, and a run
//! whose result is still being written no longer takes a thread's place
//! ([`claim_room`]). A cancellation announced for a
//! job it holds runs of stops them at once (it renews its leases then, and on a
//! timer, not on every announced change); a lease lost to another worker
//! stops its run at the next renewal.
//!
//! On shutdown it stops claiming, lets the runs it holds finish within the
//! grace period, then stops the rest and puts them back in the queue for the
//! next start. Without a grace period (a store in memory, which has no next
//! start) it releases nothing: its node cancels the unfinished jobs, and the
//! runs end as cancelled when the worker hears of it. A worker
//! that dies without that (SIGKILL, a lost machine) leaves leases that run
//! out; other workers (or the next start) then claim its runs again.

use std::collections::{HashMap, HashSet};
use std::future::Future;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU64, Ordering};
use std::time::Duration;

use tokio::sync::mpsc;
use tokio::time::Instant;
use uuid::Uuid;

use super::executor::Executor;
use super::rules::work_for;
use super::store::{Change, ChangeKind, Claimed, JobStore, Work};
use super::{Finished, RunState, SKIPPED, StoreError};
use crate::sim::RunStatus;

/// How a worker claims and holds runs.
#[derive(Debug, Clone, Copy)]
pub struct WorkerConfig {
    /// Lease length, seconds: a run whose worker has not renewed it for this long is claimed again.
    pub lease_s: f64,
    /// Runs claimed at a time, beyond one per thread.
    pub chunk: usize,
    /// How often an idle worker looks for work, seconds.
    pub poll_s: f64,
    /// On shutdown, how long held runs may go on before they are stopped and
    /// released, seconds; None: never released (a store in memory has no next
    /// start, and its node cancels their jobs instead when its grace period ends).
    pub grace_period_s: Option<f64>,
}

/// What a worker has done since it started (read by the metrics endpoint).
#[derive(Debug, Default)]
pub struct WorkerStats {
    /// Runs claimed from the queue (a run claimed again counts again).
    pub claimed: AtomicU64,
    /// Claims that failed (the database did not answer, say).
    pub claim_errors: AtomicU64,
    /// Runs held now: running here, or finished and not yet written.
    pub held: AtomicU64,
    /// Results written by this worker (its write counted the run done).
    pub written: AtomicU64,
    /// Results not written because the run was already finished (by another
    /// worker, after this one's lease ran out) or cancelled.
    pub refused: AtomicU64,
    /// Writes of a result tried again after an error.
    pub write_retries: AtomicU64,
    /// Results given up after every retry failed (the run is claimed again when its lease runs out).
    pub abandoned: AtomicU64,
    /// Runs stopped because their lease went to another worker.
    pub lost: AtomicU64,
    /// Runs stopped because their job was cancelled.
    pub cancelled: AtomicU64,
    /// Runs put back in the queue on shutdown.
    pub released: AtomicU64,
}

fn count(counter: &AtomicU64) {
    counter.fetch_add(1, Ordering::Relaxed);
}

/// Why a held run (or shard) was told to stop (the first reason raised wins).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub(super) enum Stop {
    /// Not told to stop.
    Go = 0,
    /// Its job was cancelled: its partial result is recorded.
    Cancelled = 1,
    /// Its lease went to another worker, which writes its result.
    Lost = 2,
    /// Shutdown: back to the queue for the next start.
    Shutdown = 3,
}

impl Stop {
    pub(super) fn of(code: u8) -> Self {
        [Stop::Go, Stop::Cancelled, Stop::Lost, Stop::Shutdown]
            .into_iter()
            .find(|s| *s as u8 == code)
            .unwrap_or(Stop::Go)
    }
}

/// A run (or shard) this worker holds: its stop flag (read by the simulation) and why it was raised.
pub(super) struct Held {
    pub(super) stop: Arc<AtomicBool>,
    pub(super) why: Arc<AtomicU8>,
}

impl Held {
    /// Not told to stop.
    pub(super) fn new() -> Self {
        Self { stop: Arc::new(AtomicBool::new(false)), why: Arc::new(AtomicU8::new(Stop::Go as u8)) }
    }

    pub(super) fn raise(&self, why: Stop) {
        let _ = self.why.compare_exchange(Stop::Go as u8, why as u8, Ordering::AcqRel, Ordering::Acquire);
        self.stop.store(true, Ordering::Release);
    }
}

/// A held run's job and index (or a shard's job and number).
pub(super) type Key = (Uuid, usize);

/// A name for this worker's leases: host, process and a random part.
pub fn worker_name() -> String {
    let host = std::fs::read_to_string("/etc/hostname").map(|h| h.trim().to_string()).unwrap_or_default();
    let host = if host.is_empty() { "host".to_string() } else { host };
    format!("{host}:{}:{}", std::process::id(), &Uuid::new_v4().simple().to_string()[..8])
}

/// Works the queue of `store` on `executor` until `stop` resolves, then shuts
/// down as described above. `me` names its leases ([`worker_name`]); `stats`
/// counts what it does.
pub async fn work(
    store: Arc<dyn JobStore>,
    executor: Arc<Executor>,
    me: &str,
    config: WorkerConfig,
    stats: Arc<WorkerStats>,
    stop: impl Future<Output = ()>,
) {
    let threads = executor.workers();
    let mut changes = store.changes();
    let capacity = threads + config.chunk.max(1);
    let lease = config.lease_s;
    tracing::info!(worker = %me, threads, capacity, lease_s = lease, "working the job queue");
    // A run's key comes on `ended` when its simulation ends, on `done` when its result is written.
    let (ended_tx, mut ended_rx) = mpsc::unbounded_channel::<Key>();
    let (done_tx, mut done_rx) = mpsc::unbounded_channel::<Key>();
    let mut held: HashMap<Key, Held> = HashMap::new();
    // Held runs whose simulation has ended and whose result is not yet written.
    let mut unwritten: HashSet<Key> = HashSet::new();
    let mut renew = tokio::time::interval(Duration::from_secs_f64((lease / 3.0).max(0.05)));
    let poll = Duration::from_secs_f64(config.poll_s.max(0.01));
    let mut stopping = false;
    // When held runs are released (None: not yet stopping, never, or done).
    let mut deadline: Option<Instant> = None;
    // Consecutive failed claims: the wait before the next one doubles, up to 5 s.
    let mut failures = 0u32;
    tokio::pin!(stop);
    loop {
        let room = claim_room(held.len() - unwritten.len(), unwritten.len(), threads, capacity);
        let hungry = !stopping && room > 0;
        let mut starved = false;
        if hungry {
            let wanted = room;
            match store
                .claim(me, wanted, lease)
                .await
                .map(|rows| rows.into_iter().map(work_for).collect::<Vec<_>>())
            {
                Ok(claimed) => {
                    failures = 0;
                    starved = claimed.len() < wanted;
                    stats.claimed.fetch_add(claimed.len() as u64, Ordering::Relaxed);
                    for c in claimed {
                        let key = (c.job, c.index);
                        let tell = (ended_tx.clone(), done_tx.clone());
                        if let Some(h) = start(&store, &executor, me, c, &stats, tell).await {
                            held.insert(key, h);
                        }
                    }
                    stats.held.store(held.len() as u64, Ordering::Relaxed);
                    let active = held.len() - unwritten.len();
                    if !starved && claim_room(active, unwritten.len(), threads, capacity) > 0 {
                        continue; // Runs claimed were recorded at once (skipped or failed): claim again.
                    }
                }
                Err(e) => {
                    failures += 1;
                    count(&stats.claim_errors);
                    tracing::warn!("claiming runs: {e}");
                    starved = true;
                }
            }
        }
        let wait = (poll * 2u32.pow(failures.min(10))).min(Duration::from_secs(5).max(poll));
        if stopping && held.is_empty() {
            break;
        }
        let grace_over = async move {
            match deadline {
                Some(at) => tokio::time::sleep_until(at).await,
                None => std::future::pending().await,
            }
        };
        tokio::select! {
            Some(key) = ended_rx.recv() => {
                // Done may have come first: only a run still held waits for its write.
                if held.contains_key(&key) {
                    unwritten.insert(key);
                }
            }
            Some(key) = done_rx.recv() => {
                held.remove(&key);
                unwritten.remove(&key);
                stats.held.store(held.len() as u64, Ordering::Relaxed);
            }
            _ = renew.tick() => renew_leases(&store, me, lease, &held).await,
            () = tokio::time::sleep(wait), if hungry && starved => {}
            change = changes.recv() => {
                // A new job to claim from (the loop claims again), or a cancellation of a job
                // held: renewing the leases tells which runs stop.
                if renews_on(change.ok(), held.keys().map(|(job, _)| *job)) {
                    renew_leases(&store, me, lease, &held).await;
                }
            }
            () = &mut stop, if !stopping => {
                tracing::info!(worker = %me, held = held.len(), "stopping: no more claims");
                stopping = true;
                deadline = config.grace_period_s.map(|g| Instant::now() + Duration::from_secs_f64(g.max(0.0)));
            }
            () = grace_over => {
                tracing::warn!(worker = %me, held = held.len(), "grace period over: releasing the runs held");
                deadline = None;
                held.values().for_each(|h| h.raise(Stop::Shutdown));
            }
        }
    }
    tracing::info!(worker = %me, "stopped");
}

/// How many runs to claim now, for a worker of `threads` threads holding at most `capacity`
/// runs that are on its pool (`active`: running or waiting there). It claims once the runs
/// waiting on the pool are down to half a chunk (`capacity - threads` is the chunk), so that the
/// next runs are claimed while the last ones still run and no thread waits for a claim. Runs
/// whose simulation has ended and whose result is not yet written (`unwritten`) do not take a
/// thread's place, but no more than `threads` of them may pile up (a database that writes slowly
/// holds the claims back instead of letting finished results collect in memory).
fn claim_room(active: usize, unwritten: usize, threads: usize, capacity: usize) -> usize {
    let low_water = threads + (capacity - threads) / 2;
    if active > low_water || unwritten > threads { 0 } else { capacity - active }
}

/// Whether an announcement (None: some were missed) makes a worker holding runs of `held` jobs
/// renew its leases now: a cancellation of one of them (renewing tells which runs stop), or
/// missed announcements while it holds any, since one may have been a cancellation. Progress
/// and submissions need no renewal, so a finished run does not cost every worker holding runs
/// of its job a renewal of all its leases.
pub(super) fn renews_on(change: Option<Change>, mut held: impl Iterator<Item = Uuid>) -> bool {
    match change {
        Some(Change { job, kind: ChangeKind::Cancelled }) => held.any(|j| j == job),
        Some(_) => false,
        None => held.next().is_some(),
    }
}

/// Starts a claimed run on the pool (or records it at once when there is
/// nothing to simulate). Returns its flags while it runs.
async fn start(
    store: &Arc<dyn JobStore>,
    executor: &Executor,
    me: &str,
    claimed: Claimed,
    stats: &Arc<WorkerStats>,
    (ended, done): (mpsc::UnboundedSender<Key>, mpsc::UnboundedSender<Key>),
) -> Option<Held> {
    let (job, index) = (claimed.job, claimed.index);
    let spec = match claimed.work {
        Work::Run(spec) => spec,
        Work::Skip => {
            record(
                &**store,
                me,
                job,
                index,
                Finished::without_result(RunState::Cancelled, SKIPPED.into()),
                stats,
            )
            .await;
            return None;
        }
        Work::Broken(why) => {
            record(&**store, me, job, index, Finished::without_result(RunState::Failed, why), stats).await;
            return None;
        }
    };
    let held = Held::new();
    let (why, store, me, stats, runtime) = (
        Arc::clone(&held.why),
        Arc::clone(store),
        me.to_string(),
        Arc::clone(stats),
        tokio::runtime::Handle::current(),
    );
    executor.run_job(*spec, claimed.limits, Arc::clone(&held.stop), move |outcome| {
        let reason = Stop::of(why.load(Ordering::Acquire));
        let stopped = matches!(&outcome, Ok(r) if r.status == RunStatus::Cancelled);
        // Encode here, on the simulation thread; write from the runtime, so
        // that this thread goes on to its next run without waiting for the database.
        let next = match (stopped, reason) {
            // Another worker holds it now; it writes the result.
            (true, Stop::Lost) => {
                count(&stats.lost);
                Next::Leave
            }
            (true, Stop::Shutdown) => Next::Release,
            (true, Stop::Cancelled) => {
                count(&stats.cancelled);
                Next::Record(Finished::of(outcome))
            }
            _ => Next::Record(Finished::of(outcome)),
        };
        // The worker loop hears that the run has left its thread from the task that writes the
        // result, not from here: one wake of the runtime a run instead of two.
        runtime.spawn(async move {
            let _ = ended.send((job, index));
            match next {
                Next::Leave => {}
                Next::Release => {
                    log(store.release(&me, job, index).await, job, index);
                    count(&stats.released);
                }
                Next::Record(finished) => record(&*store, &me, job, index, finished, &stats).await,
            }
            let _ = done.send((job, index));
        });
    });
    Some(held)
}

/// What becomes of a run that ended on this worker.
enum Next {
    /// Nothing: its lease went to another worker, which writes its result.
    Leave,
    /// Back to the queue (shutdown).
    Release,
    /// Its result is written.
    Record(Finished),
}

/// Writes a finished run, retrying for a while when the database is unreachable
/// (if it stays so, the lease runs out and another worker runs it again).
async fn record(
    store: &dyn JobStore,
    me: &str,
    job: Uuid,
    index: usize,
    finished: Finished,
    stats: &WorkerStats,
) {
    for attempt in 0..WRITE_ATTEMPTS {
        if attempt > 0 {
            count(&stats.write_retries);
        }
        match store.finish(me, job, index, finished.clone()).await {
            Ok(written) => return count(if written { &stats.written } else { &stats.refused }),
            Err(e) => {
                tracing::warn!("job {job} run {index}: writing its result (attempt {}): {e}", attempt + 1);
                if attempt + 1 < WRITE_ATTEMPTS {
                    tokio::time::sleep(Duration::from_secs(1 << attempt.min(4))).await;
                }
            }
        }
    }
    count(&stats.abandoned);
    tracing::error!(
        "job {job} run {index}: result not written; the run is claimed again once its lease runs out"
    );
}

/// Tries at writing one result, 1, 2, 4, 8, 16, 16 and 16 s apart: a
/// database that restarts within about a minute loses no work.
const WRITE_ATTEMPTS: u32 = 8;

/// Renews the leases held, and stops the runs whose job was cancelled or
/// whose lease was lost.
async fn renew_leases(store: &Arc<dyn JobStore>, me: &str, lease_s: f64, held: &HashMap<Key, Held>) {
    if held.is_empty() {
        return;
    }
    match store.renew(me, lease_s).await {
        Ok(still) => stop_by_renewal(held, still),
        Err(e) => tracing::warn!("renewing leases: {e}"),
    }
}

/// After a renewal that answered `still` (what is still held, each with whether its job was
/// cancelled): stops what was cancelled, and what is no longer held (its lease went elsewhere).
pub(super) fn stop_by_renewal(held: &HashMap<Key, Held>, still: Vec<super::store::HeldRun>) {
    let still: HashMap<Key, bool> = still.into_iter().map(|(j, i, c)| ((j, i), c)).collect();
    for (key, h) in held {
        match still.get(key) {
            Some(true) => h.raise(Stop::Cancelled),
            Some(false) => {}
            None => h.raise(Stop::Lost),
        }
    }
}

fn log(outcome: Result<(), StoreError>, job: Uuid, index: usize) {
    if let Err(e) = outcome {
        tracing::error!("job {job} run {index}: {e}");
    }
}

#[cfg(test)]
mod tests {
    use super::{claim_room, renews_on};
    use crate::jobs::store::{Change, ChangeKind};
    use uuid::Uuid;

    #[test]
    fn a_worker_renews_its_leases_on_a_cancellation_of_a_job_it_holds_and_on_nothing_else() {
        let (mine, other) = (Uuid::from_u128(1), Uuid::from_u128(2));
        let held = || [mine, mine].into_iter();
        let change = |job, kind| Some(Change { job, kind });
        assert!(renews_on(change(mine, ChangeKind::Cancelled), held()));
        assert!(!renews_on(change(other, ChangeKind::Cancelled), held()), "another job's cancellation");
        assert!(!renews_on(change(mine, ChangeKind::Progress), held()), "a run of its job finished");
        assert!(!renews_on(change(mine, ChangeKind::Submitted), held()), "runs were added to its job");
        // Missed announcements: renew if it holds anything.
        assert!(renews_on(None, held()));
        assert!(!renews_on(None, std::iter::empty()));
    }

    #[test]
    fn a_worker_claims_before_its_threads_run_dry() {
        // Two threads and a chunk of four: room for six runs, claims once two wait.
        let (threads, capacity) = (2, 6);
        assert_eq!(claim_room(0, 0, threads, capacity), 6);
        assert_eq!(claim_room(6, 0, threads, capacity), 0);
        assert_eq!(claim_room(5, 0, threads, capacity), 0);
        // Two running and two waiting: the next two are claimed now, not when the pool is empty.
        assert_eq!(claim_room(4, 0, threads, capacity), 2);
        assert_eq!(claim_room(2, 0, threads, capacity), 4);
    }

    #[test]
    fn results_being_written_do_not_hold_a_thread_but_cannot_pile_up() {
        let (threads, capacity) = (2, 6);
        // Two written slowly, four on the pool: as if the two were gone.
        assert_eq!(claim_room(4, 2, threads, capacity), claim_room(4, 0, threads, capacity));
        // More unwritten results than threads: no claims until the database catches up.
        assert_eq!(claim_room(0, 3, threads, capacity), 0);
    }

    #[test]
    fn a_chunk_of_one_claims_when_the_pool_has_nothing_waiting() {
        // Room for one run beyond the threads: a claim as soon as nothing waits (as before).
        assert_eq!(claim_room(3, 0, 2, 3), 0);
        assert_eq!(claim_room(2, 0, 2, 3), 1);
    }
}
