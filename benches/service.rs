//! Service speed: HTTP + JSON overhead against the raw pool, sweep scaling on
//! the pool, the cost of encoding a large result, and the cost of persisting
//! results in the job database.
//!
//! `cargo bench --bench service`. The sweep group runs `TORQUELAB_BENCH_SWEEP_RUNS`
//! (default 1000) 20 s paper-case-3 runs per sample; set it lower for a quick look.

use std::hint::black_box;
use std::sync::Arc;
use std::time::{Duration, Instant};

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use torquelab::http::{AppState, ServeConfig, serve_on};
use torquelab::job::{JobKind, JobRequest};
use torquelab::jobs::Executor;
use torquelab::jobs::store::JobStore;
use torquelab::spec::{Limits, SeriesName};

#[path = "common/jobs.rs"]
mod common_jobs;
use common_jobs::{case_3, gamma_sweep, node, run_sweep};

/// Time this thread has spent on a CPU (CLOCK_THREAD_CPUTIME_ID), which leaves out waiting for the disk.
fn thread_cpu() -> Duration {
    let mut now = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes one timespec, which `now` is.
    let status = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut now) };
    assert_eq!(status, 0, "clock_gettime(CLOCK_THREAD_CPUTIME_ID)");
    Duration::new(now.tv_sec as u64, now.tv_nsec as u32)
}

const REQUESTS: usize = 64;
const CLIENTS: usize = 8;

/// 64 one-second paper-case-3 runs, 8 at a time: over HTTP, and straight into the pool.
fn http_overhead(c: &mut Criterion) {
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build().unwrap();
    let workers = std::thread::available_parallelism().map_or(2, |n| n.get());
    let state =
        AppState::new(ServeConfig { workers: Some(workers), in_memory: true, ..ServeConfig::default() });
    let (base, _stop) = runtime.block_on(async {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let base = format!("http://{}/v1/simulations", listener.local_addr().unwrap());
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        tokio::spawn(serve_on(listener, state, async move {
            let _ = rx.await;
        }));
        (base, tx)
    });
    let body = serde_json::to_string(&case_3(1.0)).unwrap();
    let client = reqwest::Client::new();
    let pool = Arc::new(Executor::new(workers, 1024));
    let mut group = c.benchmark_group("sync_runs_1s_case3_8_clients");
    group.throughput(Throughput::Elements(REQUESTS as u64));
    group.sample_size(20);
    group.bench_function("http_post_v1_simulations", |b| {
        b.iter_custom(|iters| {
            runtime.block_on(async {
                let started = Instant::now();
                for _ in 0..iters {
                    let tasks: Vec<_> = (0..CLIENTS)
                        .map(|_| {
                            let (client, base, body) = (client.clone(), base.clone(), body.clone());
                            tokio::spawn(async move {
                                for _ in 0..REQUESTS / CLIENTS {
                                    let r = client
                                        .post(&base)
                                        .header("content-type", "application/json")
                                        .body(body.clone())
                                        .send()
                                        .await
                                        .unwrap();
                                    assert_eq!(r.status(), 200);
                                    black_box(r.bytes().await.unwrap());
                                }
                            })
                        })
                        .collect();
                    for t in tasks {
                        t.await.unwrap();
                    }
                }
                started.elapsed()
            })
        })
    });
    group.bench_function("raw_pool", |b| {
        b.iter_custom(|iters| {
            runtime.block_on(async {
                let started = Instant::now();
                for _ in 0..iters {
                    let tasks: Vec<_> = (0..CLIENTS)
                        .map(|_| {
                            let pool = Arc::clone(&pool);
                            tokio::spawn(async move {
                                for _ in 0..REQUESTS / CLIENTS {
                                    let prepared =
                                        torquelab::sim::prepare(&case_3(1.0), &Limits::default()).unwrap();
                                    let (_, rx) = pool.run_now(prepared, |r| r).unwrap();
                                    black_box(rx.await.unwrap());
                                }
                            })
                        })
                        .collect();
                    for t in tasks {
                        t.await.unwrap();
                    }
                }
                started.elapsed()
            })
        })
    });
    group.finish();
}

/// A sweep of N 20 s paper-case-3 runs on every core, against N single runs on one thread.
fn sweep_scaling(c: &mut Criterion) {
    let runs: usize =
        std::env::var("TORQUELAB_BENCH_SWEEP_RUNS").ok().and_then(|v| v.parse().ok()).unwrap_or(1000);
    let workers = std::thread::available_parallelism().map_or(2, |n| n.get());
    let mut base = case_3(20.0);
    base.record.series = vec![SeriesName::E];
    let (_, planned) = gamma_sweep(base, runs);
    let mut group = c.benchmark_group(format!("sweep_{runs}_runs_20s_case3"));
    group.throughput(Throughput::Elements(runs as u64));
    group.sample_size(10);
    group.measurement_time(Duration::from_secs(1));
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(1).enable_all().build().unwrap();
    let state = node(&runtime, workers, None);
    group.bench_function(format!("pool_{workers}_workers"), |b| {
        b.iter(|| black_box(run_sweep(&runtime, &state, planned.clone())))
    });
    group.bench_function("one_thread_sequential", |b| {
        b.iter(|| {
            for run in &planned {
                black_box(torquelab::sim::simulate(&run.spec, &Limits::default()).unwrap());
            }
        })
    });
    group.finish();
}

/// Encoding a 20 s run recorded at every millisecond (20,001 samples, every series).
fn encoding(c: &mut Criterion) {
    let mut spec = case_3(20.0);
    spec.record.every = 1;
    let result = torquelab::sim::simulate(&spec, &Limits::default()).unwrap();
    let mut group = c.benchmark_group("encode_20001_samples_all_series");
    group.bench_function("json", |b| b.iter(|| black_box(serde_json::to_vec(&result).unwrap())));
    group.bench_function("csv", |b| b.iter(|| black_box(torquelab::output::series_csv(&result))));
    group.finish();
}

/// What durability costs per run: one 20 s paper-case-3 run (default recording)
/// against writing its result to the job database (shuffled f64 columns and
/// zstd, one SQLite transaction in WAL mode, through the writer thread); and a
/// 100-run sweep on a node's SQLite store against the same sweep on a store in
/// memory, on 1 and 2 worker threads.
fn persistence(c: &mut Criterion) {
    use torquelab::codec::encode_result;
    use torquelab::jobs::Finished;
    use torquelab::store::SqliteStore;
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(1).enable_all().build().unwrap();
    let spec = case_3(20.0);
    let result = torquelab::sim::simulate(&spec, &Limits::default()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let store = SqliteStore::open(&dir.path().join("bench.db"), &|_| None).unwrap();
    let mut errors_only = spec.clone();
    errors_only.record.series = vec![SeriesName::E];
    let small = torquelab::sim::simulate(&errors_only, &Limits::default()).unwrap();
    let mut group = c.benchmark_group("persistence_20s_case3");
    group
        .bench_function("run", |b| b.iter(|| black_box(torquelab::sim::simulate(&spec, &Limits::default()))));
    let one = torquelab::job::expand(
        &JobRequest::Batch { specs: vec![spec.clone()], name: None, labels: Default::default() },
        &Limits::default(),
        1,
    )
    .unwrap();
    let new_job = || {
        let id = insert_job(&runtime, &store, JobKind::Batch, &one);
        runtime.block_on(store.claim("bench", 1, 30.0)).unwrap();
        id
    };
    let write = |id: uuid::Uuid, result: &torquelab::sim::SimulationResult| {
        let finished = Finished::new(result.status, result.message.clone(), &result.metrics, Some(result));
        assert!(runtime.block_on(store.finish("bench", id, 0, finished)).unwrap());
    };
    // Wall time, and the CPU time of a simulation thread (without waiting for the disk).
    group.bench_function("run_thread_cpu", |b| {
        b.iter_custom(|n| {
            let start = thread_cpu();
            (0..n).for_each(|_| drop(black_box(torquelab::sim::simulate(&spec, &Limits::default()))));
            thread_cpu() - start
        })
    });
    for (name, result) in [("store_result_all_series", &result), ("store_result_errors_only", &small)] {
        group.bench_function(name, |b| {
            b.iter_batched(new_job, |id| write(id, result), criterion::BatchSize::SmallInput)
        });
        // What the simulation thread spends: encoding the result (the write is the writer thread's).
        group.bench_function(format!("{name}_encode_thread_cpu"), |b| {
            b.iter_custom(|n| {
                let start = thread_cpu();
                (0..n).for_each(|_| {
                    drop(black_box(Finished::new(
                        result.status,
                        result.message.clone(),
                        &result.metrics,
                        Some(result),
                    )))
                });
                thread_cpu() - start
            })
        });
    }
    group.bench_function("encode_result_all_series", |b| b.iter(|| black_box(encode_result(&result))));
    // What storing the JSON document compressed would cost instead.
    group.bench_function("json_zstd_all_series", |b| {
        b.iter(|| black_box(zstd::encode_all(&serde_json::to_vec(&result).unwrap()[..], 3).unwrap()))
    });
    println!(
        "stored result: {} bytes with every series, {} bytes with e only",
        encode_result(&result).len(),
        encode_result(&small).len()
    );
    group.bench_function("encode_result_errors_only", |b| b.iter(|| black_box(encode_result(&small))));
    group.finish();

    let runs = 100;
    let (_, planned) = gamma_sweep(spec, runs);
    let (_, errors_planned) = gamma_sweep(errors_only.clone(), runs);

    // What the queue costs a run, without simulating it: claiming a job's runs six at a time (as
    // a two-thread worker does), and finishing each claimed run with an `e`-only result, on a
    // database in memory; for a 100-run job and for the 1000 runs of issue 16's sweep (the
    // database holds what it has been written, so a cost that grows with it shows in the second).
    // Inserting the job is not timed.
    let finished = Finished::new(small.status, small.message.clone(), &small.metrics, Some(&small));
    for queue_runs in [runs, 1000] {
        let (_, queue_planned) = gamma_sweep(errors_only.clone(), queue_runs);
        let mut group = c.benchmark_group(format!("queue_{queue_runs}_runs"));
        group.throughput(Throughput::Elements(queue_runs as u64));
        if queue_runs > runs {
            group.sample_size(10);
        }
        let queued = || {
            let store = SqliteStore::in_memory().unwrap();
            insert_job(&runtime, &store, JobKind::Sweep, &queue_planned);
            store
        };
        let claim_all = |store: &SqliteStore| {
            let mut claimed = Vec::with_capacity(queue_runs);
            loop {
                let rows = runtime.block_on(store.claim("bench", 6, 30.0)).unwrap();
                if rows.is_empty() {
                    break claimed;
                }
                claimed.extend(rows.into_iter().map(|r| (r.job, r.index)));
            }
        };
        group.bench_function("claim_in_sixes", |b| {
            b.iter_batched(queued, |store| black_box(claim_all(&store)), criterion::BatchSize::PerIteration)
        });
        group.bench_function("claim_in_sixes_and_finish", |b| {
            b.iter_batched(
                queued,
                |store| {
                    for (job, index) in claim_all(&store) {
                        assert!(
                            runtime.block_on(store.finish("bench", job, index, finished.clone())).unwrap()
                        );
                    }
                    store
                },
                criterion::BatchSize::PerIteration,
            )
        });
        group.finish();
    }
    let mut group = c.benchmark_group(format!("sweep_{runs}_runs_20s_case3_stored"));
    group.throughput(Throughput::Elements(runs as u64));
    group.sample_size(10);
    let cases = [
        (1, false, "all_series", &planned),
        (1, true, "all_series", &planned),
        (2, false, "all_series", &planned),
        (2, true, "all_series", &planned),
        (2, false, "errors_only", &errors_planned),
        (2, true, "errors_only", &errors_planned),
    ];
    for (workers, durable, recorded, planned) in cases {
        let name = format!("{}_{workers}_workers_{recorded}", if durable { "sqlite" } else { "memory" });
        // Opening the database and starting the node are not timed, nor is dropping them.
        let setup = || {
            // The directory is removed when the iteration's output is dropped (untimed).
            let dir = tempfile::tempdir().unwrap();
            let state = node(&runtime, workers, durable.then(|| dir.path()));
            (state, planned.clone(), dir)
        };
        group.bench_function(name, |b| {
            b.iter_batched(
                setup,
                |(state, planned, dir)| {
                    black_box(run_sweep(&runtime, &state, planned));
                    (state, dir)
                },
                criterion::BatchSize::PerIteration,
            )
        });
    }
    group.finish();
}

/// Inserts a job of `runs` into `store` (no limits beyond the defaults, no name or labels) and
/// returns its id.
fn insert_job(
    runtime: &tokio::runtime::Runtime,
    store: &torquelab::store::SqliteStore,
    kind: JobKind,
    runs: &[torquelab::sweep::PlannedRun],
) -> uuid::Uuid {
    let id = uuid::Uuid::new_v4();
    let labels = std::collections::BTreeMap::new();
    let job = torquelab::jobs::store::NewJob {
        id,
        kind,
        request: "{}".into(),
        runs,
        total: runs.len(),
        limits: Limits::default(),
        ttl_s: None,
        idempotency: None,
        max_queued: usize::MAX,
        name: None,
        labels: &labels,
        estimated_cpu_s: None,
        owner: None,
        study: None,
    };
    runtime.block_on(store.insert(job)).unwrap();
    id
}

criterion_group!(benches, http_overhead, encoding, sweep_scaling, persistence);
criterion_main!(benches);
