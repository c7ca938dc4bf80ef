//! The pool's throughput per core against a single run's rate, measured in alternation so that
//! the shared machine's drifting speed falls on both sides alike (issue 16's fourth target: at
//! least 0.95). Each round runs the same sweep of 20 s paper-case-3 runs (`e` recorded) once on
//! the pool of one worker per core and once one run after another on this thread, the two in
//! turn first, and prints efficiency = t_one_thread / (workers x t_pool); the median of the
//! rounds is the figure. `criterion`'s sweep group in `benches/service.rs` times the two sides
//! one after the other instead, minutes apart.
//!
//! `cargo bench --bench sweep_efficiency`; `TORQUELAB_BENCH_SWEEP_RUNS` runs per sweep (default
//! 200) and `TORQUELAB_BENCH_SWEEP_ROUNDS` rounds (default 5).

use std::hint::black_box;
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
    let pool = || {
        let started = Instant::now();
        black_box(run_sweep(&runtime, &state, planned.clone()));
        started.elapsed().as_secs_f64()
    };
    let one_thread = || {
        let started = Instant::now();
        for run in &planned {
            black_box(torquelab::sim::simulate(&run.spec, &Limits::default()).unwrap());
        }
        started.elapsed().as_secs_f64()
    };
    println!("{runs} runs of 20 s paper-case-3 (e recorded) per sweep, {workers} workers, {rounds} rounds");
    let mut efficiencies = Vec::with_capacity(rounds);
    for round in 0..rounds {
        let (t_pool, t_one) = if round % 2 == 0 {
            let p = pool();
            (p, one_thread())
        } else {
            let o = one_thread();
            (pool(), o)
        };
        let efficiency = t_one / (workers as f64 * t_pool);
        efficiencies.push(efficiency);
        println!(
            "round {}: pool {t_pool:.3} s ({:.1} runs/s a core), one thread {t_one:.3} s ({:.1} runs/s): {efficiency:.3}",
            round + 1,
            runs as f64 / t_pool / workers as f64,
            runs as f64 / t_one,
        );
    }
    efficiencies.sort_by(f64::total_cmp);
    println!("median efficiency (runs per second per core / one thread's): {:.3}", efficiencies[rounds / 2]);
}
