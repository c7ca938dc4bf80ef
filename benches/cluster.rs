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

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use serde_json::{Value, json};
use torquelab::cluster::{Cluster, Finished};
use torquelab::jobs::{RunState, Submission};
use torquelab::spec::Limits;

const BIN: &str = env!("CARGO_BIN_EXE_torquelab");

/// A child process killed on drop.
struct Process(Child);

impl Drop for Process {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn spawn(args: &[&str]) -> Process {
    Process(Command::new(BIN).args(args).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap())
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// A server on a free port, once it answers.
fn serve(extra: &[&str]) -> (Process, String) {
    let listen = format!("127.0.0.1:{}", free_port());
    let data = tempfile::tempdir().unwrap().keep();
    let mut args = vec!["serve", "--listen", &listen, "--data-dir", data.to_str().unwrap()];
    args.extend_from_slice(extra);
    let process = spawn(&args);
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

/// Submits the sweep to `url` and waits until it completes.
fn run_sweep(client: &reqwest::blocking::Client, url: &str, body: &Value) {
    let job: Value = client.post(format!("{url}/v1/jobs")).json(body).send().unwrap().json().unwrap();
    let id = job["id"].as_str().unwrap();
    loop {
        let progress: Value =
            client.get(format!("{url}/v1/jobs/{id}?limit=0")).send().unwrap().json().unwrap();
        match progress["progress"]["state"].as_str().unwrap() {
            "completed" => return,
            "queued" | "running" => std::thread::sleep(Duration::from_millis(5)),
            other => panic!("the sweep ended {other}"),
        }
    }
}

fn throughput(c: &mut Criterion) {
    let runs = runs();
    let body = sweep(runs);
    let client = reqwest::blocking::Client::new();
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
                        let submission = Submission {
                            kind: "batch".into(),
                            request: Some(request.clone()),
                            idempotency: None,
                        };
                        let limits = Limits::default();
                        runtime
                            .block_on(cluster.submit(&submission, &planned, &limits, None, usize::MAX))
                            .unwrap();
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
}

/// A result as a worker writes it: metrics as JSON, the result encoded.
fn stored(result: &torquelab::sim::SimulationResult) -> Finished {
    Finished {
        state: RunState::Completed,
        message: result.message.clone(),
        metrics: Some(serde_json::to_string(&result.metrics).unwrap()),
        result: Some(torquelab::store::encode_result(result)),
    }
}

fn one_run(
    spec: &torquelab::spec::SimulationSpec,
) -> (torquelab::sweep::JobRequest, Vec<torquelab::sweep::PlannedRun>) {
    let request = torquelab::sweep::JobRequest::Batch { specs: vec![spec.clone()] };
    let planned = torquelab::sweep::expand(&request, &Limits::default(), 1).unwrap();
    (request, planned)
}

criterion_group!(benches, persistence, throughput);
criterion_main!(benches);
