//! The shard worker: claims a study's shards from a store that holds studies, runs each on one
//! thread of the executor (its runs one after another, nothing written per run), writes its
//! Parquet object to the results store, then commits the shard's row with the object's key,
//! checksum and statistics: an object is written before its shard is committed, and a shard
//! is committed once, so every run is counted exactly once whatever crashes in between (a shard
//! claimed again writes the same bytes under the same key).
//!
//! Leases, cancellation and shutdown are as for runs ([`super::worker`]): leases renewed on a
//! timer and when a held job is cancelled; a cancelled shard ends its run under way as cancelled
//! and records the rest as cancelled before they started, and is committed; a lease lost to
//! another worker drops the shard's output; at shutdown the shards held finish within the grace
//! period, then stop and go back to the queue.

use std::collections::{HashMap, HashSet};
use std::future::Future;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use tokio::sync::mpsc;
use tokio::time::Instant;

use super::executor::Executor;
use super::store::{ClaimedShard, CommittedShard, JobStore};
use super::study::{KeptSeries, StudyRecord, run_shard, values_of};
use super::worker::{Held, Key, Stop, WorkerConfig, renews_on, stop_by_renewal};
use super::{MAX_ATTEMPTS, StoreError};
use crate::results::ResultsStore;

/// Works the shards of `store` (which must hold studies) on `executor` until `stop` resolves.
pub async fn work_shards(
    store: Arc<dyn JobStore>,
    results: ResultsStore,
    executor: Arc<Executor>,
    me: String,
    config: WorkerConfig,
    stop: impl Future<Output = ()>,
) {
    if store.shards().is_none() {
        return;
    }
    let threads = executor.workers();
    let mut changes = store.changes();
    let (done_tx, mut done_rx) = mpsc::unbounded_channel::<Key>();
    let (freed_tx, mut freed_rx) = mpsc::unbounded_channel::<Key>();
    // Held: claimed and not yet committed (their leases are renewed). Running: on a thread. A
    // thread that has run its shard claims the next while the last one's object is written and
    // its row committed, so a thread does not wait for those round trips.
    let mut held: HashMap<Key, Held> = HashMap::new();
    let mut running: HashSet<Key> = HashSet::new();
    let lease = config.lease_s;
    let mut renew = tokio::time::interval(Duration::from_secs_f64((lease / 3.0).max(0.05)));
    let poll = Duration::from_secs_f64(config.poll_s.max(0.01));
    let (mut stopping, mut deadline): (bool, Option<Instant>) = (false, None);
    tokio::pin!(stop);
    loop {
        let room = threads.saturating_sub(running.len());
        let mut starved = false;
        if !stopping && room > 0 {
            let shards = store.shards().expect("checked above");
            match shards.claim_shards(&me, room, lease).await {
                Ok(claimed) => {
                    starved = claimed.len() < room;
                    for shard in claimed {
                        let key = (shard.job, shard.shard);
                        let ends = Ends { freed: freed_tx.clone(), done: done_tx.clone() };
                        let h = start(&store, &results, &executor, &me, shard, ends);
                        held.insert(key, h);
                        running.insert(key);
                    }
                }
                Err(e) => {
                    tracing::warn!("claiming shards: {e}");
                    starved = true;
                }
            }
        }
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
            Some(key) = freed_rx.recv() => { running.remove(&key); }
            Some(key) = done_rx.recv() => { held.remove(&key); running.remove(&key); }
            _ = renew.tick() => renew_leases(&store, &me, lease, &held).await,
            () = tokio::time::sleep(poll), if !stopping && starved => {}
            change = changes.recv() => {
                if renews_on(change.ok(), held.keys().map(|(job, _)| *job)) {
                    renew_leases(&store, &me, lease, &held).await;
                }
            }
            () = &mut stop, if !stopping => {
                stopping = true;
                deadline = config.grace_period_s.map(|g| Instant::now() + Duration::from_secs_f64(g.max(0.0)));
            }
            () = grace_over => {
                deadline = None;
                held.values().for_each(|h| h.raise(Stop::Shutdown));
            }
        }
    }
}

/// Where a started shard says that its thread is free, and that it is committed (or dropped).
struct Ends {
    freed: mpsc::UnboundedSender<Key>,
    done: mpsc::UnboundedSender<Key>,
}

/// Starts a claimed shard on the pool; it writes its object and commits itself when it ends.
fn start(
    store: &Arc<dyn JobStore>,
    results: &ResultsStore,
    executor: &Executor,
    me: &str,
    shard: ClaimedShard,
    Ends { freed, done }: Ends,
) -> Held {
    let held = Held::new();
    if shard.cancelled {
        held.raise(Stop::Cancelled);
    }
    let (stop, why) = (Arc::clone(&held.stop), Arc::clone(&held.why));
    let (store, results, me, runtime) =
        (Arc::clone(store), results.clone(), me.to_string(), tokio::runtime::Handle::current());
    let stats = Arc::clone(&executor.stats);
    executor.run_task(Box::new(move || {
        let key = (shard.job, shard.shard);
        let output = run_claimed(&shard, &stop);
        let _ = freed.send(key);
        if let Ok(o) = &output {
            stats.runs_started.fetch_add(o.runs as u64, Ordering::Relaxed);
            stats.runs_finished.fetch_add(o.runs as u64, Ordering::Relaxed);
        }
        let reason = Stop::of(why.load(Ordering::Acquire));
        runtime.spawn(async move {
            match (reason, output) {
                (Stop::Lost, _) => {}
                (Stop::Shutdown, _) => {
                    if let Err(e) =
                        store.shards().expect("a store of studies").release_shard(&me, key.0, key.1).await
                    {
                        tracing::warn!("job {} shard {}: releasing it: {e}", key.0, key.1);
                    }
                }
                (_, Err(e)) => tracing::error!("job {} shard {}: {e}", key.0, key.1),
                (_, Ok(output)) => commit(&*store, &results, &me, key, output).await,
            }
            let _ = done.send(key);
        });
    }));
    held
}

/// Runs a claimed shard: its stored values through the study's columns.
fn run_claimed(shard: &ClaimedShard, stop: &AtomicBool) -> Result<super::study::ShardOutput, String> {
    if shard.attempts > MAX_ATTEMPTS {
        // Its workers died during each attempt: its runs are recorded as cancelled, not tried again.
        tracing::error!(job = %shard.job, shard = shard.shard, "a shard's workers stopped during each of its attempts");
        stop.store(true, Ordering::Relaxed);
    }
    let record: StudyRecord =
        serde_json::from_str(&shard.study).map_err(|e| format!("its study's record does not parse: {e}"))?;
    run_shard(&record, shard.first, shard.count, &values_of(&shard.values), &shard.limits, stop)
        .map_err(|e| format!("writing its table: {e}"))
}

/// Writes a shard's object, then commits its row; retried for a while when either fails (if
/// it keeps failing the lease runs out and the shard is run again).
async fn commit(
    store: &dyn JobStore,
    results: &ResultsStore,
    me: &str,
    (job, shard): Key,
    output: super::study::ShardOutput,
) {
    let bytes = bytes::Bytes::from(output.parquet);
    let series = output.series.map(|kept| (bytes::Bytes::from(kept.parquet), kept.runs));
    for attempt in 0..6u32 {
        if attempt > 0 {
            tokio::time::sleep(Duration::from_secs(1 << attempt.min(4))).await;
        }
        let written: Result<bool, StoreError> = async {
            let mut stats = output.stats.clone();
            if let Some((file, runs)) = &series {
                let (object, checksum) = results.put_series(job, shard, file.clone()).await?;
                stats.series = Some(KeptSeries { object, checksum, runs: runs.clone() });
            }
            let stats = serde_json::to_string(&stats)
                .map_err(|e| StoreError::new(format!("a shard's statistics: {e}")))?;
            let (object, checksum) = results.put_shard(job, shard, bytes.clone()).await?;
            let committed =
                CommittedShard { object, checksum, stats, failed: output.stats.failed, cpu_s: output.cpu_s };
            store.shards().expect("a store of studies").commit_shard(me, job, shard, committed).await
        }
        .await;
        match written {
            Ok(_) => return,
            Err(e) => tracing::warn!("job {job} shard {shard}: committing it (attempt {}): {e}", attempt + 1),
        }
    }
    tracing::error!("job {job} shard {shard}: not committed; it is claimed again once its lease runs out");
}

async fn renew_leases(store: &Arc<dyn JobStore>, me: &str, lease_s: f64, held: &HashMap<Key, Held>) {
    if held.is_empty() {
        return;
    }
    match store.shards().expect("a store of studies").renew_shards(me, lease_s).await {
        Ok(still) => stop_by_renewal(held, still),
        Err(e) => tracing::warn!("renewing shard leases: {e}"),
    }
}
