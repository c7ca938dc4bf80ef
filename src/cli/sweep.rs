//! `torquelab sweep`: runs a job file locally (the service's own job layer) or
//! on a server, shows progress, prints the per-run table and a summary, writes
//! CSV, JUnit, Markdown and baseline files, and gates on the runs, on
//! statistics over them and on regressions against a baseline, for CI.
//!
//! Exit codes (`docs/ci.md`): 0 every gate passed; 1 a gate failed; 2 the
//! command line or the job file is invalid (every problem listed); 3
//! infrastructure (the server unreachable or unavailable after retries, a run
//! that failed for a reason other than the controller, a cancelled job).

use std::path::PathBuf;

use torquelab::columnar::{self, Columnar};
use torquelab::job::{self, JobRequest};
use torquelab::jobs::{Jobs, RunRow, RunState, Submission, Summary};
use torquelab::spec::Limits;

use super::gates::{Baseline, Gate, Regression, summary_of};
use super::jobfile::{
    Failure, Progress, Remote, Target, infrastructure, invalid, read_job_file, run_locally,
};
use super::report;

/// `torquelab sweep` arguments.
#[derive(clap::Args)]
#[command(
    after_help = "Exit codes: 0 every gate passed; 1 a gate failed; 2 the command line or the job file is \
    invalid; 3 infrastructure (server unreachable or unavailable, a run failed for a reason other than the \
    controller, the job was cancelled). See docs/ci.md."
)]
pub struct SweepArgs {
    /// The job file: {"kind": "sweep" | "monte_carlo" | "batch", ...} as for POST /v1/jobs.
    file: PathBuf,
    /// Where it runs, and its limits.
    #[command(flatten)]
    target: Target,
    /// Write the per-run table as CSV here.
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Write the per-run table as Parquet here: one row per run and joint, a
    /// column per parameter and per metric (as `GET /v1/jobs/{id}` with
    /// `Accept: application/vnd.apache.parquet`).
    #[arg(long)]
    parquet: Option<PathBuf>,
    /// Write a JUnit XML report here (one test case per run, its parameters as
    /// properties; one per statistic or regression gate).
    #[arg(long)]
    junit: Option<PathBuf>,
    /// Write the summary and the gates' verdicts as Markdown here (for a CI job summary).
    #[arg(long)]
    report: Option<PathBuf>,
    /// Fail (exit 1) when this holds: `METRIC[JOINT] OP VALUE` on any run, e.g.
    /// 'rms_error_tail > 0.05' (any joint), 'max_abs_torque[2] >= 80' (joint 2, from 1),
    /// 'rms_error[all] > 0.1' (every joint); or a statistic over the runs,
    /// `STAT(METRIC)[JOINT] OP VALUE` with STAT one of p50, p95, mean, max, e.g.
    /// 'p95(rms_error_tail)[any] > 0.05'. OP is >, >=, < or <=. Repeatable.
    #[arg(long = "fail-if")]
    fail_if: Vec<String>,
    /// A baseline to compare with: a file written by --write-baseline, or a per-run CSV written by --csv.
    #[arg(long)]
    baseline: Option<PathBuf>,
    /// Fail when a measure grew past the baseline's by more than LIMIT (or LIMIT%):
    /// 'p95(rms_error_tail) > 5%' compares statistics; 'rms_error_tail > 5%' compares
    /// run by run (the runs must match the baseline's). Needs --baseline. Repeatable.
    #[arg(long = "fail-if-regressed")]
    fail_if_regressed: Vec<String>,
    /// Write this sweep's runs and summary as a baseline for later --baseline comparisons.
    #[arg(long)]
    write_baseline: Option<PathBuf>,
    /// Do not fail on runs that diverged.
    #[arg(long)]
    allow_diverged: bool,
    /// Judge statistic gates on exact quantiles computed here from the whole table, rather than
    /// on the server's summary (for a study, its median and p95 come from merged sketches,
    /// within 1% of the exact values: docs/scale.md).
    #[arg(long)]
    exact: bool,
}

/// The gates of the command line, all parsed (every problem at once).
struct Gates {
    fail_if: Vec<Gate>,
    regressions: Vec<Regression>,
    baseline: Option<Baseline>,
}

fn parse_gates(args: &SweepArgs) -> Result<Gates, Failure> {
    let mut problems = Vec::new();
    let fail_if: Vec<Gate> = args
        .fail_if
        .iter()
        .filter_map(|g| Gate::parse(g).map_err(|e| problems.push(format!("--fail-if {e}"))).ok())
        .collect();
    let regressions: Vec<Regression> = args
        .fail_if_regressed
        .iter()
        .filter_map(|g| {
            Regression::parse(g).map_err(|e| problems.push(format!("--fail-if-regressed {e}"))).ok()
        })
        .collect();
    if !regressions.is_empty() && args.baseline.is_none() {
        problems.push("--fail-if-regressed needs --baseline FILE to compare with".into());
    }
    let baseline =
        args.baseline.as_ref().and_then(|path| Baseline::read(path).map_err(|e| problems.push(e)).ok());
    if problems.is_empty() {
        Ok(Gates { fail_if, regressions, baseline })
    } else {
        Err(Failure::Invalid(problems))
    }
}

/// The joint counts of the job's arms (its base spec, every spec of a batch, every scenario of a league).
fn joints(request: &JobRequest) -> Vec<usize> {
    let mut n: Vec<usize> = match request {
        JobRequest::Batch { specs, .. } => specs.iter().map(|s| s.dof()).collect(),
        JobRequest::Sweep(s) => vec![s.base.dof()],
        JobRequest::MonteCarlo(m) => vec![m.base.dof()],
        JobRequest::Tune(t) => vec![t.base.dof()],
        JobRequest::League(l) => l.scenarios.iter().map(|s| s.base.dof()).collect(),
    };
    n.sort_unstable();
    n.dedup();
    n
}

/// The option that raises the local limit a refusal names, if it names one of them.
fn limit_hint(message: &str) -> &'static str {
    if message.contains("runs per job") {
        " (raise it with --max-runs-per-job; on a server, --server, a job of more runs is a study run in shards)"
    } else if message.contains("steps exceeds the limit") {
        " (raise it with --max-steps)"
    } else {
        ""
    }
}

/// Runs the sweep; Ok(true) when every gate passed.
pub fn run(args: SweepArgs) -> Result<bool, Failure> {
    let gates = parse_gates(&args)?;
    let (text, request, file) = read_job_file(&args.file)?;
    if let JobRequest::Tune(_) | JobRequest::League(_) = request {
        let kind = request.kind();
        return Err(invalid(format!("{file} is a {kind}: run it with `torquelab {kind}`")));
    }
    let mut problems = Vec::new();
    for n in joints(&request) {
        let measures = gates.fail_if.iter().map(|g| (&g.measure, &g.text));
        for (measure, text) in measures.chain(gates.regressions.iter().map(|r| (&r.measure, &r.text))) {
            if let Err(e) = measure.check_joints(n, text) {
                problems.push(e);
            }
        }
    }
    if !problems.is_empty() {
        return Err(Failure::Invalid(problems));
    }
    let progress = Progress::new(args.target.quiet);
    let (rows, server_summary) = match &args.target.server {
        Some(server) => {
            let (rows, summary) = remote(server, &args.target, &text, &progress)?;
            (rows, Some(summary))
        }
        None => {
            let limits = args.target.limits();
            let runs = job::expand(&request, &limits, args.target.max_runs_per_job).map_err(|problems| {
                Failure::Invalid(
                    problems.iter().map(|p| format!("{file}: {p}{}", limit_hint(&p.message))).collect(),
                )
            })?;
            (local(runs, limits, args.target.workers, &progress)?, None)
        }
    };
    progress.finish();
    // The server's summary is the job's (for a study, from merged sketches); --exact, or a
    // sweep run here, summarises the table itself.
    let summary = match server_summary {
        Some(summary) if !args.exact => summary,
        _ => summary_of(&rows),
    };
    report(&args, &gates, &rows, &summary, request.name())
}

/// Most runs whose rows are printed: a study of 10^6 runs prints its summary, not its table.
const PRINTED_RUNS: usize = 200;
/// Most failing runs named on the terminal and in the report (the JUnit file names every one).
const PRINTED_FAILURES: usize = 20;

/// Prints the tables, writes the files, and judges the gates.
fn report(
    args: &SweepArgs,
    gates: &Gates,
    rows: &[RunRow],
    summary: &Summary,
    name: Option<&str>,
) -> Result<bool, Failure> {
    let gated = gates.fail_if.iter().map(|g| g.measure.metric.as_str());
    let metrics =
        report::summary_metrics(gated.chain(gates.regressions.iter().map(|r| r.measure.metric.as_str())));
    if rows.len() <= PRINTED_RUNS {
        print!("{}", report::table(rows));
    } else {
        println!(
            "{} runs: the per-run table is printed for at most {PRINTED_RUNS} (write it whole with --csv or --parquet)",
            rows.len()
        );
    }
    println!();
    print!("{}", report::summary_table(rows, summary, &metrics));
    if let Some(error) = summary.quantile_relative_error {
        println!(
            "(median and p95 from the server's merged sketches, within {}% of the exact values; --exact computes them from the table)",
            error * 100.0
        );
    }
    let write = |path: &PathBuf, body: Vec<u8>| {
        std::fs::write(path, body).map_err(|e| infrastructure(format!("writing {}: {e}", path.display())))
    };
    if let Some(path) = &args.csv {
        write(path, report::csv(rows).map_err(infrastructure)?.into_bytes())?;
    }
    if let Some(path) = &args.parquet {
        let table = columnar::encode(&torquelab::jobs::table::runs_batch(rows), Columnar::Parquet)
            .map_err(|e| infrastructure(format!("encoding the run table as Parquet: {e}")))?;
        write(path, table)?;
    }
    if let Some(path) = &args.write_baseline {
        write(path, serde_json::to_vec_pretty(&Baseline::of(rows, summary)).expect("baselines serialise"))?;
    }
    let per_run: Vec<Vec<String>> =
        rows.iter().map(|r| run_failures(r, &gates.fail_if, args.allow_diverged)).collect();
    let study = study_verdicts(rows, summary, gates)?;
    let mut verdicts: Vec<(String, bool)> = study.clone();
    let failing: Vec<String> = rows
        .iter()
        .zip(&per_run)
        .filter(|(_, failures)| !failures.is_empty())
        .map(|(row, failures)| format!("run {}{}: {}", row.index, report::params(row), failures.join("; ")))
        .collect();
    verdicts.extend(failing.iter().take(PRINTED_FAILURES).map(|f| (f.clone(), true)));
    if failing.len() > PRINTED_FAILURES {
        let more = failing.len() - PRINTED_FAILURES;
        verdicts
            .push((format!("... and {more} more runs fail the per-run gates (every one in --junit)"), true));
    }
    if gates.fail_if.iter().any(|g| g.measure.aggregate.is_none()) || per_run.iter().any(|f| !f.is_empty()) {
        let passed = per_run.iter().filter(|f| f.is_empty()).count();
        verdicts
            .push((format!("{passed} of {} runs pass the per-run gates", rows.len()), passed < rows.len()));
    }
    if let Some(path) = &args.junit {
        write(path, report::junit(rows, &per_run, &study).into_bytes())?;
    }
    if let Some(path) = &args.report {
        let title = match name {
            Some(name) => format!("{name} (torquelab sweep {})", args.file.display()),
            None => format!("torquelab sweep {}", args.file.display()),
        };
        write(path, report::markdown(&title, rows, summary, &metrics, &verdicts).into_bytes())?;
    }
    for (what, failed) in &study {
        eprintln!("{} {what}", if *failed { "FAIL" } else { "ok  " });
    }
    for failure in failing.iter().take(PRINTED_FAILURES) {
        eprintln!("FAIL {failure}");
    }
    if failing.len() > PRINTED_FAILURES {
        eprintln!("FAIL ... and {} more runs (every one in --junit)", failing.len() - PRINTED_FAILURES);
    }
    // A run that failed inside the service says nothing of the controller.
    if let Some(broken) = rows.iter().find(|r| r.state == RunState::Failed) {
        return Err(infrastructure(format!(
            "run {} failed for a reason other than the controller: {}",
            broken.index,
            broken.message.as_deref().unwrap_or("no message")
        )));
    }
    let failed = per_run.iter().filter(|f| !f.is_empty()).count() + study.iter().filter(|(_, f)| *f).count();
    if failed == 0 {
        eprintln!("{} runs, all gates passed", rows.len());
    } else {
        eprintln!("{failed} gate failure{} over {} runs", if failed == 1 { "" } else { "s" }, rows.len());
    }
    Ok(failed == 0)
}

/// The verdicts of the statistic gates and of the regression gates.
fn study_verdicts(rows: &[RunRow], summary: &Summary, gates: &Gates) -> Result<Vec<(String, bool)>, Failure> {
    let mut out = Vec::new();
    for gate in gates.fail_if.iter().filter(|g| g.measure.aggregate.is_some()) {
        let failures = gate.aggregate_failures(summary);
        if failures.is_empty() {
            out.push((format!("{} (holds for none)", gate.text), false));
        } else {
            out.extend(failures.into_iter().map(|f| (f, true)));
        }
    }
    if let Some(baseline) = &gates.baseline {
        for regression in &gates.regressions {
            let compared = regression
                .compare(rows, summary, baseline)
                .map_err(|e| invalid(format!("--fail-if-regressed {e}")))?;
            out.extend(
                compared.into_iter().map(|(what, failed)| (format!("{}: {what}", regression.text), failed)),
            );
        }
    }
    Ok(out)
}

fn run_failures(row: &RunRow, gates: &[Gate], allow_diverged: bool) -> Vec<String> {
    let mut out = match row.state {
        RunState::Completed => Vec::new(),
        RunState::Diverged if allow_diverged => Vec::new(),
        RunState::Failed => return Vec::new(),
        _ => vec![format!("run did not complete: {}", row.message.as_deref().unwrap_or("no result"))],
    };
    for g in gates {
        out.extend(g.run_failures(row));
    }
    out
}

fn local(
    runs: Vec<torquelab::sweep::PlannedRun>,
    limits: Limits,
    workers: Option<usize>,
    progress: &Progress,
) -> Result<Vec<RunRow>, Failure> {
    let submission = Submission::of(torquelab::job::JobKind::Sweep);
    let read = async |jobs: &Jobs, job: &torquelab::jobs::JobInfo| {
        jobs.table(job, 0, usize::MAX).await.map(|(rows, _)| rows).map_err(infrastructure)
    };
    run_locally(submission, runs, limits, workers, progress, read, |_, _| {})
}

/// Runs the job on the server: every run of its table (read as Parquet, whole) and its summary.
fn remote(
    server: &str,
    target: &Target,
    body: &[u8],
    progress: &Progress,
) -> Result<(Vec<RunRow>, Summary), Failure> {
    let remote = Remote::new(server, &target.connection)?;
    let location = remote.submit(body)?;
    let view = remote.wait(&location, progress, |_| {})?;
    let summary: Summary = serde_json::from_value(view["summary"].clone()).map_err(infrastructure)?;
    let total = view["progress"]["total"].as_u64().unwrap_or(0);
    let rows = remote.table_rows(&location, total)?;
    Ok((rows, summary))
}
