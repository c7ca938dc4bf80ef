//! Tuning overhead: the wall time of a tune against the compute of its runs
//! divided by the workers (issue 13: at most 1.10). The tune is
//! `examples/tuning/elbow-gains.json` with longer runs and more generations,
//! on the service's job layer in this process (a store in memory, its worker,
//! the tune's driver), as `torquelab tune` runs it. Compute is the pool's own
//! count of time spent integrating, so the ratio measures what the job layer
//! adds: claiming, writing, replaying, appending, and the gaps between
//! generations when the last runs of one finish before the next is appended.
//!
//! `cargo bench --bench tuning`. `TORQUELAB_BENCH_TUNE_REPEATS` (default 3)
//! tunes are timed; each prints its ratio, then the median.

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use torquelab::job::{self, JobRequest};
use torquelab::jobs::{Lookup, Submission};
use torquelab::spec::Limits;

fn request() -> JobRequest {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/tuning/elbow-gains.json");
    let mut body: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    body["base"]["simulation"]["t_end"] = 10.0.into();
    body["optimiser"]["budget"] = serde_json::json!({"generations": 8});
    body["uncertainty"]["monte_carlo"]["samples"] = 5.into();
    serde_json::from_value(body).unwrap()
}

/// One tune on `workers` threads: (wall seconds, integrating seconds, runs).
fn tune_once(workers: usize) -> (f64, f64, usize) {
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(1).enable_all().build().unwrap();
    runtime.block_on(async move {
        let node = torquelab::node::Node::local(workers, Limits::default()).unwrap();
        let (jobs, stats) = (&node.jobs, Arc::clone(&node.executor.stats));
        let request = request();
        let expanded = job::expand_job(&request, &Limits::default(), usize::MAX).unwrap();
        let submission = Submission {
            request: Some(request),
            planned_total: Some(expanded.total),
            ..Submission::of(torquelab::job::JobKind::Tune)
        };
        let started = Instant::now();
        let (job, _) = jobs.submit(submission, expanded.runs).await.unwrap();
        loop {
            let Lookup::Found(now) = jobs.lookup(job.id).await.unwrap() else { panic!("the tune vanished") };
            if now.progress.done == now.progress.total {
                break;
            }
            tokio::time::sleep(Duration::from_millis(2)).await;
        }
        let wall = started.elapsed().as_secs_f64();
        node.shutdown().await;
        (wall, stats.busy_micros.load(Ordering::Relaxed) as f64 * 1e-6, expanded.total)
    })
}

fn main() {
    let workers = std::thread::available_parallelism().map_or(2, |n| n.get());
    let repeats: usize =
        std::env::var("TORQUELAB_BENCH_TUNE_REPEATS").ok().and_then(|v| v.parse().ok()).unwrap_or(3);
    let mut ratios = Vec::new();
    for k in 0..repeats {
        let (wall, busy, runs) = tune_once(workers);
        let ratio = wall / (busy / workers as f64);
        println!(
            "tune {k}: {runs} runs, wall {wall:.3} s, integrating {busy:.3} s on {workers} workers: overhead ratio {ratio:.3}"
        );
        ratios.push(ratio);
    }
    ratios.sort_by(f64::total_cmp);
    println!("tuning overhead ratio (median of {repeats}): {:.3} (target <= 1.10)", ratios[repeats / 2]);
}
