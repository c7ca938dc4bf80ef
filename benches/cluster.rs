//! The shared PostgreSQL queue: sweep throughput with one and two worker
//! processes against one node keeping jobs in memory, and what persisting a
//! run costs a worker (claim, encode, write) against its compute.
//!
//! `cargo bench --bench cluster` starts its own PostgreSQL (Debian's package,
//! as the tests do) and real `torquelab` processes. `TORQUELAB_BENCH_SWEEP_RUNS`
//! (default 60) sets the runs per sweep.

#[path = "../tests/integration/postgres.rs"]
mod postgres;

use std::hint::black_box;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use torquelab::jobs::store::JobStore;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use serde_json::{Value, json};
use torquelab::cluster::{Cluster, Finished};
use torquelab::jobs::Submission;
use torquelab::spec::Limits;

const BIN: &str = env!("CARGO_BIN_EXE_torquelab");

/// A child process killed on drop, and the data directory removed after it.
struct Process(Child, Option<tempfile::TempDir>);

impl Drop for Process {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn spawn(args: &[&str]) -> Process {
    let child = Command::new(BIN).args(args).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
    Process(child, None)
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// A server on a free port, once it answers.
fn serve(extra: &[&str]) -> (Process, String) {
    let listen = format!("127.0.0.1:{}", free_port());
    let data = tempfile::tempdir().unwrap();
    let mut args = vec!["serve", "--listen", &listen, "--data-dir", data.path().to_str().unwrap()];
    args.extend_from_slice(extra);
    let mut process = spawn(&args);
    process.1 = Some(data);
    let url = format!("http://{listen}");
    while reqwest::blocking::get(format!("{url}/healthz")).is_err() {
        std::thread::sleep(Duration::from_millis(50));
    }
    (process, url)
}

fn runs() -> usize {
    std::env::var("TORQUELAB_BENCH_SWEEP_RUNS").ok().and_then(|v| v.parse().ok()).unwrap_or(60)
}

/// `runs` 20 s paper-case-3 runs over Gamma_1.
fn sweep(runs: usize) -> Value {
    let base = torquelab::presets::find("paper-case-3").unwrap().spec;
    json!({
        "kind": "sweep",
        "base": base,
        "parameters": [{"pointer": "/controller/gamma/0", "values": {"type": "linspace", "start": 1, "stop": 20, "num": runs}}]
    })
}

/// Submits the sweep to `url` and waits until it completes (following its
/// event stream, so that waiting costs the server nothing).
fn run_sweep(client: &reqwest::blocking::Client, url: &str, body: &Value) {
    let job: Value = client.post(format!("{url}/v1/jobs")).json(body).send().unwrap().json().unwrap();
    let id = job["id"].as_str().unwrap();
    let events = client.get(format!("{url}/v1/jobs/{id}/events")).send().unwrap().text().unwrap();
    assert!(events.contains("event: completed"), "the sweep did not complete: {events}");
}

fn throughput(c: &mut Criterion) {
    let runs = runs();
    let body = sweep(runs);
    let client = reqwest::blocking::Client::builder().timeout(None).build().unwrap();
    let pg = postgres::Postgres::start();
    let mut group = c.benchmark_group(format!("sweep_{runs}_runs_20s_case3"));
    group.throughput(Throughput::Elements(runs as u64));
    group.sample_size(10);
    {
        let (_node, url) = serve(&["--in-memory", "--workers", "1"]);
        group.bench_function("one_node_in_memory_1_thread", |b| b.iter(|| run_sweep(&client, &url, &body)));
    }
    {
        let (_node, url) = serve(&["--workers", "1"]);
        group.bench_function("one_node_sqlite_1_thread", |b| b.iter(|| run_sweep(&client, &url, &body)));
    }
    let (_api, url) = serve(&["--database-url", &pg.url, "--api-only"]);
    let worker = || spawn(&["worker", "--database-url", &pg.url, "--workers", "1", "--poll-s", "0.01"]);
    let first = worker();
    group.bench_function("postgres_1_worker_process", |b| b.iter(|| run_sweep(&client, &url, &body)));
    let second = worker();
    group.bench_function("postgres_2_worker_processes", |b| b.iter(|| run_sweep(&client, &url, &body)));
    drop((first, second));
    group.finish();
}

/// CPU time of a process, seconds (utime + stime of /proc/PID/stat).
fn cpu_seconds(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    // Fields after the command name, which is in parentheses: state is field 3, utime 14, stime 15.
    let fields: Vec<&str> = stat.rsplit_once(')').map_or("", |(_, rest)| rest).split_whitespace().collect();
    let ticks: f64 =
        fields.get(11..13).map_or(0.0, |t| t.iter().map(|v| v.parse::<f64>().unwrap_or(0.0)).sum());
    // SAFETY: sysconf has no preconditions.
    ticks / unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64
}

/// CPU time of a process and its children, seconds (PostgreSQL's backends are children of its postmaster).
fn tree_cpu_seconds(root: u32) -> f64 {
    let children =
        std::fs::read_dir("/proc").unwrap().filter_map(|e| e.ok()?.file_name().to_str()?.parse::<u32>().ok());
    let parent = |pid: u32| -> Option<u32> {
        let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
        stat.rsplit_once(')')?.1.split_whitespace().nth(1)?.parse().ok()
    };
    let tree: Vec<u32> = children.filter(|pid| parent(*pid) == Some(root)).collect();
    cpu_seconds(root) + tree.into_iter().map(cpu_seconds).sum::<f64>()
}

/// Where the CPU time of a sweep goes, per run: a single node keeping jobs
/// in memory, a single node with SQLite, and on the shared queue the worker
/// process (simulating, encoding, claiming, writing), PostgreSQL and the API
/// node; against simulating the same run alone. Printed, not timed.
fn cpu_per_run(c: &mut Criterion) {
    let _ = c;
    let runs = 4 * runs();
    let client = reqwest::blocking::Client::builder().timeout(None).build().unwrap();
    // CPU seconds of each process of interest, around one sweep (after a warm-up sweep).
    let measure = |url: &str, pids: &dyn Fn() -> Vec<f64>| {
        run_sweep(&client, url, &sweep(4));
        let before = pids();
        run_sweep(&client, url, &sweep(runs));
        pids()
            .iter()
            .zip(before)
            .map(|(after, before)| 1e3 * (after - before) / runs as f64)
            .collect::<Vec<_>>()
    };
    let base = torquelab::presets::find("paper-case-3").unwrap().spec;
    let alone_runs = 40;
    let start = thread_cpu();
    for _ in 0..alone_runs {
        black_box(torquelab::sim::simulate(&base, &Limits::default()).unwrap());
    }
    let alone_ms = 1e3 * (thread_cpu() - start).as_secs_f64() / alone_runs as f64;
    let excess = |ms: f64| format!("{ms:.2} ms ({:+.1}%)", 100.0 * (ms / alone_ms - 1.0));
    println!("CPU per run, {runs}-run sweeps of 20 s paper-case-3 runs, 1 simulation thread per process:");
    println!("  one run simulated alone: {alone_ms:.2} ms");
    for (name, flags) in [("in memory", &["--in-memory"][..]), ("SQLite", &[][..])] {
        let (node, url) = serve(&[&["--workers", "1"][..], flags].concat());
        let ms = measure(&url, &|| vec![cpu_seconds(node.0.id())]);
        println!("  one node, jobs {name}: {}", excess(ms[0]));
    }
    let pg = postgres::Postgres::start();
    let (api, url) = serve(&["--database-url", &pg.url, "--api-only"]);
    let worker = spawn(&["worker", "--database-url", &pg.url, "--workers", "1", "--poll-s", "0.01"]);
    let ms = measure(&url, &|| {
        vec![cpu_seconds(worker.0.id()), tree_cpu_seconds(pg.pid()), cpu_seconds(api.0.id())]
    });
    println!(
        "  PostgreSQL queue: worker process {}, PostgreSQL {:.2} ms, API node {:.2} ms",
        excess(ms[0]),
        ms[1],
        ms[2]
    );
}

/// Time this thread has spent on a CPU (CLOCK_THREAD_CPUTIME_ID).
fn thread_cpu() -> Duration {
    let mut now = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes one timespec, which `now` is.
    let status = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut now) };
    assert_eq!(status, 0, "clock_gettime(CLOCK_THREAD_CPUTIME_ID)");
    Duration::new(now.tv_sec as u64, now.tv_nsec as u32)
}

/// Per run on a worker: claiming it, encoding its result, writing it (one
/// run per claim, the worst case), against simulating it.
fn persistence(c: &mut Criterion) {
    let pg = postgres::Postgres::start();
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let cluster = runtime.block_on(Cluster::connect(&pg.url, 4, "torquelab bench")).unwrap();
    let spec = torquelab::presets::find("paper-case-3").unwrap().spec;
    let result = torquelab::sim::simulate(&spec, &Limits::default()).unwrap();
    let mut errors_only = spec.clone();
    errors_only.record.series = vec![torquelab::spec::SeriesName::E];
    let small = torquelab::sim::simulate(&errors_only, &Limits::default()).unwrap();
    let (request, planned) = one_run(&spec);
    let mut group = c.benchmark_group("postgres_persistence_20s_case3");
    group
        .bench_function("run", |b| b.iter(|| black_box(torquelab::sim::simulate(&spec, &Limits::default()))));
    // Each iteration submits a one-run job (not timed), then times `what` on it.
    let mut timed = |name: &str, what: &dyn Fn(&Cluster) -> Duration| {
        group.bench_function(name, |b| {
            b.iter_custom(|iterations| {
                (0..iterations)
                    .map(|_| {
                        submit(&runtime, &cluster, &request, &planned);
                        what(&cluster)
                    })
                    .sum()
            })
        });
    };
    timed("claim_one_run", &|cluster| {
        let start = Instant::now();
        let claimed = runtime.block_on(cluster.claim("bench", 1, 30.0)).unwrap();
        let spent = start.elapsed();
        runtime.block_on(cluster.finish("bench", claimed[0].job, 0, stored(&small))).unwrap();
        spent
    });
    for (name, result) in [("store_result_all_series", &result), ("store_result_errors_only", &small)] {
        timed(name, &|cluster| {
            let claimed = runtime.block_on(cluster.claim("bench", 1, 30.0)).unwrap();
            let start = Instant::now();
            assert!(runtime.block_on(cluster.finish("bench", claimed[0].job, 0, stored(result))).unwrap());
            start.elapsed()
        });
    }
    group.finish();
    let sizes = pg.query("SELECT min(octet_length(result)), max(octet_length(result)) FROM runs");
    println!("stored results: {} bytes (smallest|largest)", sizes[0]);

    // PostgreSQL's own CPU time per result written (printed, not timed): 200
    // one-run jobs submitted and claimed first, then their results written.
    for (name, result) in [("every series", &result), ("e only", &small)] {
        let jobs = 200;
        for _ in 0..jobs {
            submit(&runtime, &cluster, &request, &planned);
        }
        let claimed = runtime.block_on(cluster.claim("bench", jobs, 30.0)).unwrap();
        let finished = stored(result);
        let before = tree_cpu_seconds(pg.pid());
        for run in &claimed {
            assert!(runtime.block_on(cluster.finish("bench", run.job, 0, finished.clone())).unwrap());
        }
        let ms = 1e3 * (tree_cpu_seconds(pg.pid()) - before) / jobs as f64;
        println!("PostgreSQL CPU per result written ({name}): {ms:.2} ms");
    }

    // Submitting the largest job allowed by default: 20,000 runs, each with its spec.
    let request: torquelab::job::JobRequest = serde_json::from_value(sweep(20_000)).unwrap();
    let planned = torquelab::job::expand(&request, &Limits::default(), 20_000).unwrap();
    let mut group = c.benchmark_group("postgres_submit");
    group.sample_size(10);
    group.bench_function("sweep_of_20000_runs", |b| {
        b.iter_custom(|iterations| {
            (0..iterations)
                .map(|_| {
                    let start = Instant::now();
                    submit(&runtime, &cluster, &request, &planned);
                    let spent = start.elapsed();
                    pg.query("DELETE FROM jobs");
                    spent
                })
                .sum()
        })
    });
    group.finish();
}

/// A result as a worker writes it: metrics as JSON, the result encoded.
fn stored(result: &torquelab::sim::SimulationResult) -> Finished {
    Finished::new(result.status, result.message.clone(), &result.metrics, Some(result))
}

/// Submits `request`, planned as `planned`, as a new job with the default limits.
fn submit(
    runtime: &tokio::runtime::Runtime,
    cluster: &Cluster,
    request: &torquelab::job::JobRequest,
    planned: &[torquelab::sweep::PlannedRun],
) {
    let submission = Submission { request: Some(request.clone()), ..Submission::of(request.kind()) };
    let store: std::sync::Arc<dyn JobStore> = std::sync::Arc::new(cluster.clone());
    let jobs = torquelab::jobs::Jobs::new(store, Limits::default(), None, usize::MAX);
    runtime.block_on(jobs.submit(submission, planned.to_vec())).unwrap();
}

fn one_run(
    spec: &torquelab::spec::SimulationSpec,
) -> (torquelab::job::JobRequest, Vec<torquelab::sweep::PlannedRun>) {
    let request = torquelab::job::JobRequest::Batch {
        specs: vec![spec.clone()],
        name: None,
        labels: Default::default(),
    };
    let planned = torquelab::job::expand(&request, &Limits::default(), 1).unwrap();
    (request, planned)
}

criterion_group!(benches, persistence, throughput, cpu_per_run);
criterion_main!(benches);
