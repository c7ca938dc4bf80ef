//! `torquelab tune`: runs a tune file (`{"kind": "tune", ...}`, as for
//! `POST /v1/jobs`) locally on the service's own job layer or on a server,
//! shows progress by generation, prints the tuned values against the base's,
//! the convergence and the validation, and writes the best spec and the full report.
//!
//! Exit codes: 0 a feasible best was found; 1 no candidate was feasible; 2 the
//! command line or the tune file is invalid; 3 infrastructure.

use std::path::PathBuf;

use torquelab::job::{self, JobRequest};
use torquelab::jobs::Submission;
use torquelab::spec::{Limits, SimulationSpec};
use torquelab::tune::TunePlan;
use torquelab::tune::study::TuneReport;

use super::jobfile::{
    Failure, Progress, Remote, Target, infrastructure, invalid, read_job_file, run_locally,
};

/// `torquelab tune` arguments.
#[derive(clap::Args)]
#[command(
    after_help = "Exit codes: 0 a feasible best was found; 1 no candidate was feasible; 2 the command line or \
    the tune file is invalid; 3 infrastructure (server unreachable or unavailable, the job was cancelled)."
)]
pub struct TuneArgs {
    /// The tune file: {"kind": "tune", "base": ..., "parameters": [...], "uncertainty": ..., "objective": ...}.
    file: PathBuf,
    /// Where it runs, and its limits.
    #[command(flatten)]
    target: Target,
    /// Write the best spec here (ready for `torquelab run` or POST /v1/simulations).
    #[arg(long)]
    output: Option<PathBuf>,
    /// Write the full tune report (incumbent, history, candidates, Pareto set, validation) as JSON here.
    #[arg(long)]
    report: Option<PathBuf>,
}

/// A tune's report and best spec (when one is feasible).
pub type Tuned = (TuneReport, Option<SimulationSpec>);

/// Runs a tune request in this process (the service's job layer on a store in memory).
pub fn tune_locally(
    request: &JobRequest,
    limits: Limits,
    max_runs: usize,
    workers: Option<usize>,
    progress: &Progress,
    file: &str,
) -> Result<Tuned, Failure> {
    let refused = |problems: Vec<torquelab::spec::Problem>| {
        Failure::Invalid(problems.iter().map(|p| format!("{file}: {p}")).collect())
    };
    let JobRequest::Tune(spec) = request else { return Err(invalid(format!("{file} is no tune"))) };
    let plan = TunePlan::new(spec, &limits, max_runs).map_err(refused)?;
    let shape = (plan.runs_per_generation(), plan.generations);
    let expanded = job::expand_job(request, &limits, max_runs).map_err(refused)?;
    let submission = Submission::of_request(request, expanded.total);
    let read = async |jobs: &torquelab::jobs::Jobs, job: &torquelab::jobs::JobInfo| {
        let report = jobs.tune_report(job.id).await.map_err(infrastructure)?;
        let best = jobs.tune_best(job.id).await.map_err(infrastructure)?.flatten();
        let (_, report) = report.ok_or_else(|| infrastructure("the local tune vanished"))?;
        Ok((report, best))
    };
    run_locally(submission, expanded.runs, limits, workers, progress, read, |_, job| {
        progress.note(generation_note(job.progress.done, shape));
    })
}

/// "generation g/G" for `done` runs of a tune of G generations of `per` runs each.
fn generation_note(done: usize, (per, generations): (usize, usize)) -> String {
    let g = (done / per.max(1) + 1).min(generations);
    format!("generation {g}/{generations}")
}

/// Runs the tune; Ok(true) when a feasible best was found.
pub fn run(args: TuneArgs) -> Result<bool, Failure> {
    let (text, request, file) = read_job_file(&args.file)?;
    let JobRequest::Tune(spec) = &request else {
        return Err(invalid(format!(
            "{file} is a {}, not a tune: run it with `torquelab sweep`",
            request.kind()
        )));
    };
    let limits = args.target.limits();
    let plan = TunePlan::new(spec, &limits, args.target.max_runs_per_job)
        .map_err(|problems| Failure::Invalid(problems.iter().map(|p| format!("{file}: {p}")).collect()))?;
    let progress = Progress::new(args.target.quiet);
    let shape = (plan.runs_per_generation(), plan.generations);
    let (report, best) = match &args.target.server {
        Some(server) => {
            let remote = Remote::new(server, &args.target.connection)?;
            let location = remote.submit(&text)?;
            remote.wait(&location, &progress, |view| {
                let done = view["progress"]["done"].as_u64().unwrap_or(0) as usize;
                progress.note(generation_note(done, shape));
            })?;
            let view = remote.get(&format!("{location}?limit=0"))?;
            let report: TuneReport = serde_json::from_value(view["tune"].clone()).map_err(infrastructure)?;
            let best = report
                .incumbent
                .as_ref()
                .filter(|b| b.feasible)
                .map(|_| remote.get(&format!("{location}/best")))
                .transpose()?
                .map(serde_json::from_value::<SimulationSpec>)
                .transpose()
                .map_err(infrastructure)?;
            (report, best)
        }
        None => tune_locally(
            &request,
            limits,
            args.target.max_runs_per_job,
            args.target.workers,
            &progress,
            &file,
        )?,
    };
    progress.finish();
    print!("{}", describe(&plan, &report));
    if let Some(path) = &args.report {
        let json = serde_json::to_string_pretty(&report).expect("reports serialise");
        std::fs::write(path, json).map_err(|e| infrastructure(format!("writing {}: {e}", path.display())))?;
    }
    match (&args.output, &best) {
        (Some(path), Some(spec)) => {
            let json = serde_json::to_string_pretty(spec).expect("specs serialise");
            std::fs::write(path, json)
                .map_err(|e| infrastructure(format!("writing {}: {e}", path.display())))?;
            eprintln!("wrote the best spec to {}", path.display());
        }
        (Some(path), None) => eprintln!("no feasible candidate: {} not written", path.display()),
        _ => {}
    }
    Ok(best.is_some())
}

use torquelab::tune::name_of as name;

fn number(v: Option<f64>) -> String {
    v.map_or("-".into(), |v| format!("{v:.6}"))
}

/// The training and held-out scores and the history by generation, as text: what a tune's
/// report says without its plan.
pub fn scores_and_history(report: &TuneReport) -> String {
    use std::fmt::Write;
    let mut out = String::new();
    if let Some(v) = &report.validation {
        let _ = writeln!(out, "\n{:<40} {:>14} {:>14}", "score", "base", "tuned");
        let _ = writeln!(
            out,
            "{:<40} {:>14} {:>14}",
            "training set",
            number(v.base_training),
            number(v.best_training)
        );
        let _ = writeln!(
            out,
            "{:<40} {:>14} {:>14}",
            "held-out set",
            number(v.base_held_out),
            number(v.best_held_out)
        );
        if let Some(cause) = &v.cause {
            let _ = writeln!(out, "the best is infeasible on the held-out set: {cause}");
        }
        if let Some(shifted) = &v.shifted {
            let label = format!("shifted set ({} samples)", shifted.samples);
            let _ = writeln!(out, "{label:<40} {:>14} {:>14}", number(shifted.base), number(shifted.best));
            let _ = writeln!(out, "  shifted: {}", shifted.name);
            if let Some(cause) = &shifted.cause {
                let _ = writeln!(out, "  the best there: {cause}");
            }
            if let Some(cause) = &shifted.base_cause {
                let _ = writeln!(out, "  the base there: {cause}");
            }
        }
    }
    let _ = writeln!(
        out,
        "\n{:>10} {:>14} {:>14} {:>10} {:>14}",
        "generation", "best", "median", "step", "incumbent"
    );
    for h in &report.history {
        let step = h.step_size.map_or("-".into(), |s| format!("{s:.4}"));
        let _ = writeln!(
            out,
            "{:>10} {:>14} {:>14} {:>10} {:>14}",
            h.generation,
            number(h.best),
            number(h.median),
            step,
            number(h.incumbent)
        );
    }
    out
}

/// "cma_es over 12 generations of 8 candidates on 16 members: ..."
fn progress_line(report: &TuneReport) -> String {
    format!(
        "{} over {} generations of {} candidates on {} members: {} evaluated, {} pruned ({} runs saved)\n",
        name(&report.method),
        report.generations_done,
        report.population,
        report.members,
        report.evaluated,
        report.pruned,
        report.runs_saved_by_pruning
    )
}

/// "best: candidate 41 (generation 5), score ..." or "no feasible candidate".
fn best_line(report: &TuneReport) -> String {
    match &report.incumbent {
        Some(b) if b.feasible => format!(
            "\nbest: candidate {} (generation {}), score {}\n",
            b.candidate,
            b.generation,
            number(b.score)
        ),
        _ => "\nno feasible candidate\n".into(),
    }
}

/// A tune's report as text without its plan (a stored job read from a server): the tuned
/// values by name, the scores, the history and the best.
pub fn describe_report(report: &TuneReport) -> String {
    use std::fmt::Write;
    let mut out = progress_line(report);
    let _ = writeln!(out, "\n{:<40} {:>14}", "parameter", "tuned");
    let tuned = report.incumbent.as_ref().map(|b| &b.values);
    for (k, parameter) in report.parameters.iter().enumerate() {
        let value = tuned.and_then(|t| t.get(k)).map_or("-".into(), |v| format!("{v:.6}"));
        let _ = writeln!(out, "{parameter:<40} {value:>14}");
    }
    out.push_str(&scores_and_history(report));
    if !report.pareto.is_empty() {
        let _ = writeln!(out, "\nPareto set: candidates {:?}", report.pareto);
    }
    out + &best_line(report)
}

/// The tuned values against the base's, the convergence, the validation and the Pareto set, as text.
pub fn describe(plan: &TunePlan, report: &TuneReport) -> String {
    use std::fmt::Write;
    let mut out = progress_line(report);
    let objective = &plan.spec.objective;
    let _ = writeln!(
        out,
        "objective: {} over the set of {} ({} over joints)",
        name(&objective.over),
        objective.metric,
        name(&objective.joints)
    );
    let _ = writeln!(out, "\n{:<40} {:>14} {:>14}   range", "parameter", "base", "tuned");
    let base = plan.values(&plan.base_point());
    let tuned = report.incumbent.as_ref().map(|b| b.values.clone());
    for (k, d) in plan.dimensions.iter().enumerate() {
        let scale = if d.log { "log" } else { "linear" };
        let value = tuned.as_ref().map(|t| format!("{:.6}", t[k])).unwrap_or("-".into());
        let _ = writeln!(
            out,
            "{:<40} {:>14.6} {:>14}   [{}, {}] {scale}",
            d.label(),
            base[k],
            value,
            d.low,
            d.high
        );
    }
    out.push_str(&scores_and_history(report));
    if let Some(p) = &plan.spec.pareto {
        let _ = writeln!(
            out,
            "\nPareto set, objective against {} of {}: candidates {:?}",
            name(&p.over),
            p.metric,
            report.pareto
        );
    }
    out + &best_line(report)
}
