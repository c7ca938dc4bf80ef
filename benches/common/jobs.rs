//! The job layer as the service benches drive it: the paper's case, a sweep of Gamma_1 over it,
//! a node in memory or on SQLite, and a sweep submitted and waited for.

use std::time::Duration;

use torquelab::http::{AppState, ServeConfig};
use torquelab::job::JobRequest;
use torquelab::jobs::{Lookup, Submission};
use torquelab::presets;
use torquelab::spec::{Limits, SimulationSpec};
use torquelab::sweep::{Combine, SweepParameter, SweepSpec, Values};

/// paper-case-3 cut to `t_end` seconds.
pub fn case_3(t_end: f64) -> SimulationSpec {
    let mut s = presets::find("paper-case-3").unwrap().spec;
    s.simulation.t_end = t_end;
    s
}

/// A sweep of `runs` values of Gamma_1 over `base`, and its planned runs.
pub fn gamma_sweep(base: SimulationSpec, runs: usize) -> (JobRequest, Vec<torquelab::sweep::PlannedRun>) {
    let request = JobRequest::Sweep(SweepSpec {
        base,
        parameters: vec![SweepParameter {
            pointer: "/controller/gamma/0".into(),
            pointers: Vec::new(),
            values: Values::Linspace { start: 1.0, stop: 20.0, num: runs },
            group: None,
        }],
        combine: Combine::Grid,
        name: None,
        labels: Default::default(),
        keep_series: None,
    });
    let planned = torquelab::job::expand(&request, &Limits::default(), usize::MAX).unwrap();
    (request, planned)
}

/// A node's job layer (its store, the rules, its worker and pool) on `runtime`:
/// in memory, or on SQLite in `dir`.
pub fn node(runtime: &tokio::runtime::Runtime, workers: usize, dir: Option<&std::path::Path>) -> AppState {
    let _inside = runtime.enter();
    AppState::new(ServeConfig {
        workers: Some(workers),
        in_memory: dir.is_none(),
        data_dir: dir.map(|d| d.to_path_buf()).unwrap_or_default(),
        max_queued_runs: usize::MAX,
        max_runs_per_job: usize::MAX,
        ..ServeConfig::default()
    })
}

/// Submits `planned` to `state`, waits for every run, then returns the job's summary.
pub fn run_sweep(
    runtime: &tokio::runtime::Runtime,
    state: &AppState,
    planned: Vec<torquelab::sweep::PlannedRun>,
) -> torquelab::jobs::Summary {
    runtime.block_on(async {
        let submission = Submission::of(torquelab::job::JobKind::Sweep);
        let (job, _) = state.jobs().submit(submission, planned).await.unwrap();
        let job = loop {
            let Lookup::Found(now) = state.jobs().lookup(job.id).await.unwrap() else { panic!("no job") };
            if now.progress.done == now.progress.total {
                break now;
            }
            tokio::time::sleep(Duration::from_millis(25)).await;
        };
        state.jobs().table(&job, 0, 0).await.unwrap().1
    })
}
