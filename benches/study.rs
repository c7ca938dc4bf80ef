//! A large study as a user runs one (issue 37's figures): `torquelab serve` started as a process
//! on a fresh data directory (the default store: SQLite and the results directory), a Monte
//! Carlo study of the elbow (t_end 0.05 s, metrics only, two random link masses) submitted over HTTP
//! and waited for, then its whole table read back as Parquet. Printed per study size:
//! - efficiency = the runs' own CPU-seconds (the job's `used_cpu_s`, their integration time)
//!   over workers x wall time from submission to the end;
//! - the server's peak RSS (VmHWM) and its RSS at the end;
//! - bytes on disk per run (the data directory, database and results, after the study);
//! - the seconds to read the whole table as Parquet, and its rows;
//! - the peak RSS once the study was accepted, and once it had run (before the read).
//!
//! `cargo bench --bench study`; `TORQUELAB_BENCH_STUDY_RUNS` sizes (comma-separated, default
//! `10000,100000,1000000`), `TORQUELAB_BENCH_STUDY_WORKERS` (default: the cores).

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::{Value, json};

struct Server {
    child: Child,
    base: String,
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
        "runs,workers,efficiency,wall_s,runs_cpu_s,peak_rss_mb,end_rss_mb,disk_bytes_per_run,read_parquet_s,table_rows"
    );
    for (k, &runs) in sizes.iter().enumerate() {
        let data = tempfile::tempdir().unwrap();
        let server = Server::start(data.path(), workers, 18700 + k as u16);
        let request = json!({
            "kind": "monte_carlo", "samples": runs, "seed": 1,
            "base": {"simulation": {"t_end": 0.05}},
            "parameters": [
                {"pointer": "/robot/actual/m2", "distribution": {"type": "uniform", "low": 6.0, "high": 10.0}},
                {"pointer": "/robot/actual/m1", "distribution": {"type": "uniform", "low": 9.0, "high": 11.0}}
            ]
        });
        let started = Instant::now();
        let job: Value =
            client.post(format!("{}/v1/jobs", server.base)).json(&request).send().unwrap().json().unwrap();
        let id = job["id"].as_str().unwrap_or_else(|| panic!("{job}")).to_string();
        let peak_submitted = server.status("VmHWM:");
        let view = loop {
            let view: Value =
                client.get(format!("{}/v1/jobs/{id}?limit=0", server.base)).send().unwrap().json().unwrap();
            if view["progress"]["done"] == view["progress"]["total"] {
                break view;
            }
            std::thread::sleep(Duration::from_millis(100));
        };
        let wall = started.elapsed().as_secs_f64();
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
            "{runs},{workers},{:.3},{wall:.2},{cpu:.2},{:.1},{:.1},{:.0},{read_s:.2},{rows},{peak_submitted:.1},{peak_ran:.1}",
            cpu / (workers as f64 * wall),
            server.status("VmHWM:"),
            server.status("VmRSS:"),
            disk_bytes(data.path()) as f64 / runs as f64,
        );
        drop(server);
    }
}
