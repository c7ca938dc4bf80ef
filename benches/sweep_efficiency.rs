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
//! Each side also prints where its threads' time went, from the kernel's per-thread accounting
//! (`/proc/self/task/*/schedstat`, Linux): for each kind of thread, the time on a core and the
//! time it was ready but waiting for one (preempted or not yet scheduled), so that a slower run
//! on the pool can be told apart as less CPU given to it or more CPU taken by it.
//!
//! The medians of the rounds are the figures. `criterion`'s sweep group in `benches/service.rs`
//! times the pool and one thread one after the other instead, minutes apart.
//!
//! `cargo bench --bench sweep_efficiency`; `TORQUELAB_BENCH_SWEEP_RUNS` runs per sweep (default
//! 200), `TORQUELAB_BENCH_SWEEP_ROUNDS` rounds (default 5), and `TORQUELAB_BENCH_SWEEP_KEEP_NODE=1`
//! to run every round's sweep on one node instead of a new one each round.

use std::collections::BTreeMap;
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
    // Each round's sweep runs on a new node (started and stopped untimed), as a first sweep
    // does; with TORQUELAB_BENCH_SWEEP_KEEP_NODE=1 one node takes every round's sweep, and its
    // store holds the results of the rounds before (see docs/performance.md on what that costs
    // a store in memory).
    let keep_node = std::env::var("TORQUELAB_BENCH_SWEEP_KEEP_NODE").is_ok_and(|v| v == "1");
    let kept = keep_node.then(|| node(&runtime, workers, None));
    // The two sides on many threads also report the share of their threads' time spent
    // integrating and the integration time a run (from `SimulationResult::wall_time_s`).
    let pool = || {
        let fresh = kept.is_none().then(|| node(&runtime, workers, None));
        let state = kept.as_ref().or(fresh.as_ref()).expect("a node");
        let busy_micros = || state.node.executor.stats.busy_micros.load(Ordering::Relaxed);
        let threads_before = ThreadTimes::of_process();
        let (started, busy_before) = (Instant::now(), busy_micros());
        black_box(run_sweep(&runtime, state, planned.clone()));
        let elapsed = started.elapsed().as_secs_f64();
        report_integration("pool", elapsed, busy_micros() - busy_before, workers, runs);
        ThreadTimes::of_process().since(&threads_before).report(elapsed, runs);
        // A node's worker goes on claiming until it is told to stop.
        if let Some(node) = fresh {
            node.begin_shutdown();
        }
        elapsed
    };
    let one_thread = || {
        let before = ThreadTimes::of_this_thread("one thread");
        let started = Instant::now();
        for run in &planned {
            black_box(torquelab::sim::simulate(&run.spec, &Limits::default()).unwrap());
        }
        let elapsed = started.elapsed().as_secs_f64();
        ThreadTimes::of_this_thread("one thread").since(&before).report(elapsed, runs);
        elapsed
    };
    let plain_busy = AtomicU64::new(0);
    let plain_threads = || {
        let next = AtomicUsize::new(0);
        plain_busy.store(0, Ordering::Relaxed);
        let times = std::sync::Mutex::new(ThreadTimes::default());
        let started = Instant::now();
        std::thread::scope(|scope| {
            for _ in 0..workers {
                scope.spawn(|| {
                    let before = ThreadTimes::of_this_thread("plain thread");
                    while let Some(run) = planned.get(next.fetch_add(1, Ordering::Relaxed)) {
                        let r = black_box(torquelab::sim::simulate(&run.spec, &Limits::default()).unwrap());
                        plain_busy.fetch_add((r.wall_time_s * 1e6) as u64, Ordering::Relaxed);
                    }
                    let mine = ThreadTimes::of_this_thread("plain thread").since(&before);
                    times.lock().unwrap().add(&mine);
                });
            }
        });
        let elapsed = started.elapsed().as_secs_f64();
        report_integration("plain threads", elapsed, plain_busy.load(Ordering::Relaxed), workers, runs);
        times.into_inner().unwrap().report(elapsed, runs);
        elapsed
    };
    println!(
        "{runs} runs of 20 s paper-case-3 (e recorded) per sweep, {workers} workers, {rounds} rounds, {}",
        if keep_node { "one node for every round" } else { "a new node each round" }
    );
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

/// One thread's scheduler counters (`/proc/.../schedstat`): nanoseconds on a core, nanoseconds
/// ready but waiting for one, and how many times it got one.
#[derive(Default, Clone, Copy)]
struct Sched {
    on_core: u64,
    waiting: u64,
    scheduled: u64,
}

impl Sched {
    fn parse(stat: &str) -> Option<Self> {
        let mut f = stat.split_whitespace().map(|v| v.parse::<u64>().ok());
        Some(Self { on_core: f.next()??, waiting: f.next()??, scheduled: f.next()?? })
    }

    /// What was used since `before`; counters below their earlier values mean the kernel gave
    /// the tid to a new thread, which counts from zero.
    fn since(self, before: Self) -> Self {
        let before = if self.on_core < before.on_core { Self::default() } else { before };
        Self {
            on_core: self.on_core - before.on_core,
            waiting: self.waiting - before.waiting,
            scheduled: self.scheduled - before.scheduled,
        }
    }
}

/// The counters of some threads, by tid, each with its kind (the thread's name without its
/// number), reported summed over each kind.
#[derive(Default, Clone)]
struct ThreadTimes {
    threads: BTreeMap<String, (String, Sched)>,
}

impl ThreadTimes {
    /// Every thread of this process (the main thread counted as "main").
    fn of_process() -> Self {
        let mut threads = BTreeMap::new();
        let pid = std::process::id().to_string();
        for entry in std::fs::read_dir("/proc/self/task").into_iter().flatten().flatten() {
            let tid = entry.file_name().to_string_lossy().into_owned();
            let (Ok(stat), Ok(comm)) = (
                std::fs::read_to_string(entry.path().join("schedstat")),
                std::fs::read_to_string(entry.path().join("comm")),
            ) else {
                continue;
            };
            let kind = if tid == pid {
                "main".to_string()
            } else {
                comm.trim().trim_end_matches(|c: char| c.is_ascii_digit()).trim_end_matches('-').to_string()
            };
            if let Some(sched) = Sched::parse(&stat) {
                threads.insert(tid, (kind, sched));
            }
        }
        Self { threads }
    }

    /// The calling thread alone, as `kind`.
    fn of_this_thread(kind: &str) -> Self {
        let stat = std::fs::read_to_string("/proc/thread-self/schedstat").unwrap_or_default();
        let tid = std::fs::read_link("/proc/thread-self")
            .map(|p| p.to_string_lossy().into_owned())
            .unwrap_or_default();
        Self {
            threads: Sched::parse(&stat).map(|sched| (tid, (kind.to_string(), sched))).into_iter().collect(),
        }
    }

    /// What each thread used since `before` (threads new since then from zero).
    fn since(&self, before: &Self) -> Self {
        let threads = self
            .threads
            .iter()
            .map(|(tid, (kind, now))| {
                let earlier = before.threads.get(tid).map_or_else(Sched::default, |b| b.1);
                (tid.clone(), (kind.clone(), now.since(earlier)))
            })
            .collect();
        Self { threads }
    }

    fn add(&mut self, other: &Self) {
        self.threads.extend(other.threads.iter().map(|(k, v)| (k.clone(), v.clone())));
    }

    fn report(&self, elapsed: f64, runs: usize) {
        let mut kinds: BTreeMap<&str, (usize, Sched)> = BTreeMap::new();
        // Threads that did not run (a node's from an earlier round, idle) are left out.
        for (kind, t) in self.threads.values().filter(|(_, t)| t.on_core > 0) {
            let (count, sum) = kinds.entry(kind).or_default();
            *count += 1;
            sum.on_core += t.on_core;
            sum.waiting += t.waiting;
            sum.scheduled += t.scheduled;
        }
        for (kind, (count, Sched { on_core, waiting, scheduled })) in kinds {
            if on_core < 1_000_000 {
                continue;
            }
            println!(
                "    {count} x {kind}: on a core {:.3} s ({:.3} ms a run), waiting for one {:.3} s, scheduled {scheduled} times, each on a core {:.3} of the {elapsed:.3} s",
                on_core as f64 * 1e-9,
                on_core as f64 * 1e-6 / runs as f64,
                waiting as f64 * 1e-9,
                on_core as f64 * 1e-9 / count as f64 / elapsed,
            );
        }
    }
}
