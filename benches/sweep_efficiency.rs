//! The pool's throughput per core against a single run's rate, measured in alternation so that
//! the shared machine's drifting speed falls on every side alike (issue 16's fourth target: at
//! least 0.95). Each round runs the same sweep of 20 s paper-case-3 runs (`e` recorded) three
//! ways, each in turn first: on the pool of one worker per core (the job layer: store, claims,
//! encoding, writes); on as many plain threads, each taking the next run from a shared counter
//! and simulating it, with no store; and one run after another on this thread. It prints
//! - efficiency = t_one_thread / (workers x t_pool), the target's figure;
//! - what the cores give side by side, t_one_thread / (workers x t_plain_threads): below one
//!   when simulations running at once slow each other (shared caches, the host's clock);
//! - what the job layer costs, t_plain_threads / t_pool: below one by what scheduling, encoding,
//!   the store and its locks take.
//!
//! The medians of the rounds are the figures. `criterion`'s sweep group in `benches/service.rs`
//! times the pool and one thread one after the other instead, minutes apart.
//!
//! `cargo bench --bench sweep_efficiency`; `TORQUELAB_BENCH_SWEEP_RUNS` runs per sweep (default
//! 200) and `TORQUELAB_BENCH_SWEEP_ROUNDS` rounds (default 5).

use std::hint::black_box;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::time::Instant;

use torquelab::spec::{Limits, SeriesName};

#[path = "common/jobs.rs"]
mod common_jobs;
use common_jobs::{case_3, gamma_sweep, node, run_sweep};

fn setting(name: &str, default: usize) -> usize {
    std::env::var(name).ok().and_then(|v| v.parse().ok()).filter(|&v| v > 0).unwrap_or(default)
}

fn main() {
    // `cargo bench` passes `--bench` (and any filter): nothing here to filter.
    let runs = setting("TORQUELAB_BENCH_SWEEP_RUNS", 200);
    let rounds = setting("TORQUELAB_BENCH_SWEEP_ROUNDS", 5);
    let workers = std::thread::available_parallelism().map_or(2, |n| n.get());
    let mut base = case_3(20.0);
    base.record.series = vec![SeriesName::E];
    let (_, planned) = gamma_sweep(base, runs);
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(1).enable_all().build().unwrap();
    let state = node(&runtime, workers, None);
    // The two sides on many threads also report the share of their threads' time spent
    // integrating and the integration time a run (from `SimulationResult::wall_time_s`).
    let busy_micros = || state.executor.stats.busy_micros.load(Ordering::Relaxed);
    let pool = || {
        let (started, busy_before) = (Instant::now(), busy_micros());
        black_box(run_sweep(&runtime, &state, planned.clone()));
        let elapsed = started.elapsed().as_secs_f64();
        report_integration("pool", elapsed, busy_micros() - busy_before, workers, runs);
        elapsed
    };
    let one_thread = || {
        let started = Instant::now();
        for run in &planned {
            black_box(torquelab::sim::simulate(&run.spec, &Limits::default()).unwrap());
        }
        started.elapsed().as_secs_f64()
    };
    let plain_busy = AtomicU64::new(0);
    let plain_threads = || {
        let next = AtomicUsize::new(0);
        plain_busy.store(0, Ordering::Relaxed);
        let started = Instant::now();
        std::thread::scope(|scope| {
            for _ in 0..workers {
                scope.spawn(|| {
                    while let Some(run) = planned.get(next.fetch_add(1, Ordering::Relaxed)) {
                        let r = black_box(torquelab::sim::simulate(&run.spec, &Limits::default()).unwrap());
                        plain_busy.fetch_add((r.wall_time_s * 1e6) as u64, Ordering::Relaxed);
                    }
                });
            }
        });
        let elapsed = started.elapsed().as_secs_f64();
        report_integration("plain threads", elapsed, plain_busy.load(Ordering::Relaxed), workers, runs);
        elapsed
    };
    println!("{runs} runs of 20 s paper-case-3 (e recorded) per sweep, {workers} workers, {rounds} rounds");
    let (mut efficiency, mut side_by_side, mut job_layer) = (Vec::new(), Vec::new(), Vec::new());
    for round in 0..rounds {
        // The three sides in turn, each first once every three rounds.
        let mut times = [0.0; 3];
        for k in 0..3 {
            let side = (round + k) % 3;
            times[side] = match side {
                0 => pool(),
                1 => plain_threads(),
                _ => one_thread(),
            };
        }
        let [t_pool, t_plain, t_one] = times;
        let w = workers as f64;
        efficiency.push(t_one / (w * t_pool));
        side_by_side.push(t_one / (w * t_plain));
        job_layer.push(t_plain / t_pool);
        let rate = |t: f64, cores: f64| runs as f64 / t / cores;
        println!(
            "round {}: pool {t_pool:.3} s ({:.1} runs/s a core), plain threads {t_plain:.3} s ({:.1}), one thread \
             {t_one:.3} s ({:.1}): efficiency {:.3}, side by side {:.3}, job layer {:.3}",
            round + 1,
            rate(t_pool, w),
            rate(t_plain, w),
            rate(t_one, 1.0),
            efficiency[round],
            side_by_side[round],
            job_layer[round],
        );
    }
    println!(
        "medians: efficiency (pool's runs per second per core / one thread's) {:.3}, side by side \
         (plain threads' / one thread's) {:.3}, job layer (pool / plain threads) {:.3}",
        median(efficiency),
        median(side_by_side),
        median(job_layer)
    );
}

fn report_integration(side: &str, elapsed: f64, busy_micros: u64, workers: usize, runs: usize) {
    let busy = busy_micros as f64 * 1e-6;
    println!(
        "  {side}: {elapsed:.3} s, its threads integrating {:.3} of the time, {:.2} ms a run",
        busy / (workers as f64 * elapsed),
        busy * 1e3 / runs as f64
    );
}

fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}
