//! A large study as a user runs one (issue 37's figures): `torquelab serve` started as a process
//! on a fresh data directory (the default store: SQLite and the results directory), a Monte
//! Carlo study of the elbow (t_end 0.05 s, metrics only, two random link masses) submitted over HTTP
//! and waited for, then its whole table read back as Parquet. Printed per study size:
//! - efficiency = the runs' own CPU-seconds (the job's `used_cpu_s`, their integration time)
//!   over workers x wall time from submission to the end;
//! - the server's peak RSS (VmHWM) and its RSS at the end;
//! - bytes on disk per run (the data directory, database and results, after the study);
//! - the seconds to read the whole table as Parquet, and its rows;
//! - the peak RSS once the study had run (before the read).
//!
//! Then the same study across processes: PostgreSQL (Debian's server, started here, as the
//! tests do), an API node and two `torquelab worker` processes of one thread each, sharing a
//! results directory (`file://`, one machine); printed: efficiency over the two workers, and
//! the CPU-seconds PostgreSQL's processes spent per run.
//!
//! Then a tune on shards (issue 37's item 6): the elbow's CTC gains tuned by CMA-ES, 16
//! candidates a generation for 3 generations on `TORQUELAB_BENCH_STUDY_TUNE_MEMBERS` Monte Carlo
//! members (default 2000: about 10^5 runs of 0.05 s, with the validation), on one node; printed:
//! its runs, efficiency (each generation waits for its slowest shard) and wall time.
//!
//! `cargo bench --bench study`; `TORQUELAB_BENCH_STUDY_RUNS` sizes (comma-separated, default
//! `10000,100000,1000000`), `TORQUELAB_BENCH_STUDY_WORKERS` (default: the cores),
//! `TORQUELAB_BENCH_STUDY_CLUSTER_RUNS` the cluster's study (default 100000; 0 skips it),
//! `TORQUELAB_BENCH_STUDY_TUNE_MEMBERS` (0 skips the tune).

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::{Value, json};

// Only its server is used here (not its queries).
#[allow(dead_code)]
#[path = "../tests/integration/postgres.rs"]
mod postgres;

struct Server {
    child: Child,
    base: String,
}

/// The Monte Carlo study of the elbow the figures are for.
fn study(runs: usize) -> Value {
    json!({
        "kind": "monte_carlo", "samples": runs, "seed": 1,
        "base": {"simulation": {"t_end": 0.05}},
        "parameters": [
            {"pointer": "/robot/actual/m2", "distribution": {"type": "uniform", "low": 6.0, "high": 10.0}},
            {"pointer": "/robot/actual/m1", "distribution": {"type": "uniform", "low": 9.0, "high": 11.0}}
        ]
    })
}

/// The tune on shards the figures are for: `members` Monte Carlo draws of the forearm.
fn tune(members: usize) -> Value {
    json!({
        "kind": "tune",
        "base": {"simulation": {"t_end": 0.05}, "controller": {"type": "ctc", "kp": [50, 50], "kv": [14, 14]}},
        "parameters": [
            {"pointers": ["/controller/kp/*"], "low": 20, "high": 400, "scale": "log"},
            {"pointers": ["/controller/kv/*"], "low": 5, "high": 60, "scale": "log"}
        ],
        "uncertainty": {"monte_carlo": {"samples": members, "seed": 1, "parameters": [
            {"pointer": "/robot/actual/m2", "distribution": {"type": "uniform", "low": 1.0, "high": 4.0}}]}},
        "objective": {"metric": "rms_error_tail", "over": "p95"},
        "optimiser": {"population": 16, "budget": {"generations": 3}, "seed": 3},
        "validation": {"samples": 100, "seed": 2}
    })
}

/// Submits a study and waits for it: its id, its view at the end, and the wall time.
fn run_study(client: &reqwest::blocking::Client, base: &str, runs: usize) -> (String, Value, f64) {
    run_job(client, base, &study(runs))
}

/// Submits a job and waits for it: its id, its view at the end, and the wall time.
fn run_job(client: &reqwest::blocking::Client, base: &str, body: &Value) -> (String, Value, f64) {
    let started = Instant::now();
    let job: Value = client.post(format!("{base}/v1/jobs")).json(body).send().unwrap().json().unwrap();
    let id = job["id"].as_str().unwrap_or_else(|| panic!("{job}")).to_string();
    loop {
        let view: Value = client.get(format!("{base}/v1/jobs/{id}?limit=0")).send().unwrap().json().unwrap();
        if view["progress"]["done"] == view["progress"]["total"] {
            return (id, view, started.elapsed().as_secs_f64());
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// CPU time of a process and its children, seconds (PostgreSQL's backends are children of its postmaster).
fn tree_cpu_seconds(root: u32) -> f64 {
    let cpu = |pid: u32| -> f64 {
        let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
        let fields: Vec<&str> =
            stat.rsplit_once(')').map_or("", |(_, rest)| rest).split_whitespace().collect();
        let ticks: f64 =
            fields.get(11..13).map_or(0.0, |t| t.iter().map(|v| v.parse::<f64>().unwrap_or(0.0)).sum());
        // SAFETY: sysconf has no preconditions.
        ticks / unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64
    };
    let parent = |pid: u32| -> Option<u32> {
        let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
        stat.rsplit_once(')')?.1.split_whitespace().nth(1)?.parse().ok()
    };
    let pids =
        std::fs::read_dir("/proc").unwrap().filter_map(|e| e.ok()?.file_name().to_str()?.parse::<u32>().ok());
    cpu(root) + pids.filter(|pid| parent(*pid) == Some(root)).map(cpu).sum::<f64>()
}

/// The study across processes: PostgreSQL, an API node, two one-thread workers.
fn cluster(runs: usize) {
    let pg = postgres::Postgres::start();
    let results = tempfile::tempdir().unwrap();
    let results_url = format!("file://{}", results.path().display());
    let port = 18790;
    let api = Command::new(env!("CARGO_BIN_EXE_torquelab"))
        .args(["serve", "--listen", &format!("127.0.0.1:{port}"), "--database-url", &pg.url, "--api-only"])
        .args(["--study-above-runs", "1000", "--results-url", &results_url])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("starting the API node");
    let _api = Server { child: api, base: format!("http://127.0.0.1:{port}") };
    let base = _api.base.clone();
    let client = reqwest::blocking::Client::builder().timeout(Duration::from_secs(600)).build().unwrap();
    let deadline = Instant::now() + Duration::from_secs(30);
    while client.get(format!("{base}/healthz")).send().is_err() {
        assert!(Instant::now() < deadline, "the API node did not start");
        std::thread::sleep(Duration::from_millis(50));
    }
    let workers: Vec<Server> = (0..2)
        .map(|_| {
            let child = Command::new(env!("CARGO_BIN_EXE_torquelab"))
                .args(["worker", "--database-url", &pg.url, "--workers", "1", "--results-url", &results_url])
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .expect("starting a worker");
            Server { child, base: String::new() }
        })
        .collect();
    // A small study first, so that both workers are connected and warm.
    run_study(&client, &base, 2000);
    let db_before = tree_cpu_seconds(pg.pid());
    let (_, view, wall) = run_study(&client, &base, runs);
    let db_ms_per_run = 1e3 * (tree_cpu_seconds(pg.pid()) - db_before) / runs as f64;
    let cpu = view["used_cpu_s"].as_f64().unwrap();
    println!("cluster_runs,workers,efficiency,wall_s,runs_cpu_s,database_cpu_ms_per_run");
    println!("{runs},2,{:.3},{wall:.2},{cpu:.2},{db_ms_per_run:.4}", cpu / (2.0 * wall));
    drop(workers);
}

impl Server {
    fn start(data: &std::path::Path, workers: usize, port: u16) -> Self {
        let child = Command::new(env!("CARGO_BIN_EXE_torquelab"))
            .args(["serve", "--listen", &format!("127.0.0.1:{port}"), "--workers", &workers.to_string()])
            .arg("--data-dir")
            .arg(data)
            .args(["--study-above-runs", "1000"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("starting torquelab serve");
        let base = format!("http://127.0.0.1:{port}");
        let client = reqwest::blocking::Client::new();
        let deadline = Instant::now() + Duration::from_secs(30);
        while client.get(format!("{base}/healthz")).send().is_err() {
            assert!(Instant::now() < deadline, "the server did not start");
            std::thread::sleep(Duration::from_millis(50));
        }
        Self { child, base }
    }

    fn status(&self, field: &str) -> f64 {
        let status = std::fs::read_to_string(format!("/proc/{}/status", self.child.id())).unwrap_or_default();
        status
            .lines()
            .find(|l| l.starts_with(field))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|kb| kb.parse::<f64>().ok())
            .map_or(f64::NAN, |kb| kb / 1024.0)
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn disk_bytes(dir: &std::path::Path) -> u64 {
    std::fs::read_dir(dir)
        .map(|entries| {
            entries
                .flatten()
                .map(|e| match e.metadata() {
                    Ok(m) if m.is_dir() => disk_bytes(&e.path()),
                    Ok(m) => m.len(),
                    Err(_) => 0,
                })
                .sum()
        })
        .unwrap_or(0)
}

fn main() {
    let sizes: Vec<usize> = std::env::var("TORQUELAB_BENCH_STUDY_RUNS")
        .unwrap_or_else(|_| "10000,100000,1000000".into())
        .split(',')
        .filter_map(|s| s.trim().parse().ok())
        .collect();
    let workers = std::env::var("TORQUELAB_BENCH_STUDY_WORKERS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(2, |n| n.get()));
    let client = reqwest::blocking::Client::builder().timeout(Duration::from_secs(600)).build().unwrap();
    println!(
        "runs,workers,efficiency,wall_s,runs_cpu_s,peak_rss_mb,end_rss_mb,disk_bytes_per_run,read_parquet_s,table_rows,peak_rss_ran_mb"
    );
    for (k, &runs) in sizes.iter().enumerate() {
        let data = tempfile::tempdir().unwrap();
        let server = Server::start(data.path(), workers, 18700 + k as u16);
        let (id, view, wall) = run_study(&client, &server.base, runs);
        let cpu = view["used_cpu_s"].as_f64().unwrap();
        let peak_ran = server.status("VmHWM:");
        let read = Instant::now();
        let table = client
            .get(format!("{}/v1/jobs/{id}", server.base))
            .header("accept", "application/vnd.apache.parquet")
            .send()
            .unwrap()
            .bytes()
            .unwrap();
        let read_s = read.elapsed().as_secs_f64();
        let rows = parquet::file::reader::SerializedFileReader::new(table)
            .map(|r| parquet::file::reader::FileReader::metadata(&r).file_metadata().num_rows())
            .unwrap_or(-1);
        println!(
            "{runs},{workers},{:.3},{wall:.2},{cpu:.2},{:.1},{:.1},{:.0},{read_s:.2},{rows},{peak_ran:.1}",
            cpu / (workers as f64 * wall),
            server.status("VmHWM:"),
            server.status("VmRSS:"),
            disk_bytes(data.path()) as f64 / runs as f64,
        );
        drop(server);
    }
    let members = std::env::var("TORQUELAB_BENCH_STUDY_TUNE_MEMBERS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2000usize);
    if members > 0 {
        let data = tempfile::tempdir().unwrap();
        let server = Server::start(data.path(), workers, 18780);
        let (_, view, wall) = run_job(&client, &server.base, &tune(members));
        let cpu = view["used_cpu_s"].as_f64().unwrap();
        assert!(view["summary"]["quantile_relative_error"].is_number(), "the tune rode shards: {view}");
        println!("tune_runs,workers,efficiency,wall_s,runs_cpu_s,state");
        println!(
            "{},{workers},{:.3},{wall:.2},{cpu:.2},{}",
            view["progress"]["total"],
            cpu / (workers as f64 * wall),
            view["progress"]["state"]
        );
        drop(server);
    }
    let cluster_runs = std::env::var("TORQUELAB_BENCH_STUDY_CLUSTER_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(100_000usize);
    if cluster_runs > 0 {
        cluster(cluster_runs);
    }
}
