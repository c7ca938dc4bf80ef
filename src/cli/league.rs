//! `torquelab league`: runs a league file (`{"kind": "league", ...}`, as for
//! `POST /v1/jobs`) locally on the service's own job layer or on a server,
//! prints one table per scenario (held-out p50 and p95 of each measure, the
//! divergences, the rank) and the standings, and writes the report as JSON and the
//! cells as CSV.
//!
//! Exit codes: 0 the league finished; 2 the command line or the file is invalid;
//! 3 infrastructure.

use std::path::PathBuf;

use torquelab::job::{self, JobRequest};
use torquelab::jobs::Submission;
use torquelab::league::{CellView, Judged, LeaguePlan, LeagueReport, Spread, with_digits};

use super::jobfile::{
    Failure, Progress, Remote, Target, infrastructure, invalid, read_job_file, run_locally,
};

/// `torquelab league` arguments.
#[derive(clap::Args)]
#[command(
    after_help = "Exit codes: 0 the league finished; 2 the command line or the league file is invalid; \
    3 infrastructure (server unreachable or unavailable, the job was cancelled)."
)]
pub struct LeagueArgs {
    /// The league file: {"kind": "league", "controllers": [...], "scenarios": [...], "objective": ..., "validation": ...}.
    file: PathBuf,
    /// Where it runs, and its limits.
    #[command(flatten)]
    target: Target,
    /// Write the full league report (every cell's tuned gains and judgement, the standings) as JSON here.
    #[arg(long)]
    report: Option<PathBuf>,
    /// Write one CSV row per cell here.
    #[arg(long)]
    csv: Option<PathBuf>,
}

/// Runs a league request in this process (the service's job layer on a store in memory).
pub fn league_locally(
    request: &JobRequest,
    target: &Target,
    progress: &Progress,
    file: &str,
) -> Result<LeagueReport, Failure> {
    let limits = target.limits();
    let refused = |problems: Vec<torquelab::spec::Problem>| {
        Failure::Invalid(problems.iter().map(|p| format!("{file}: {p}")).collect())
    };
    let expanded = job::expand_job(request, &limits, target.max_runs_per_job).map_err(refused)?;
    let submission = Submission::of_request(request, expanded.total);
    let read = async |jobs: &torquelab::jobs::Jobs, job: &torquelab::jobs::JobInfo| {
        jobs.league_report(job.id)
            .await
            .map_err(infrastructure)?
            .ok_or_else(|| infrastructure("the local league vanished"))
    };
    run_locally(submission, expanded.runs, limits, target.workers, progress, read, |_, _| {})
}

/// Runs the league; Ok(true) once it finished.
pub fn run(args: LeagueArgs) -> Result<bool, Failure> {
    let (text, request, file) = read_job_file(&args.file)?;
    let JobRequest::League(spec) = &request else {
        return Err(invalid(format!("{file} is a {}, not a league", request.kind())));
    };
    let limits = args.target.limits();
    let plan = LeaguePlan::new(spec, &limits, args.target.max_runs_per_job)
        .map_err(|problems| Failure::Invalid(problems.iter().map(|p| format!("{file}: {p}")).collect()))?;
    let progress = Progress::new(args.target.quiet);
    let report = match &args.target.server {
        Some(server) => {
            let remote = Remote::new(server, &args.target.connection)?;
            let location = remote.submit(&text)?;
            remote.wait(&location, &progress, |_| {})?;
            let view = remote.get(&format!("{location}?limit=0"))?;
            serde_json::from_value(view["league"].clone()).map_err(infrastructure)?
        }
        None => league_locally(&request, &args.target, &progress, &file)?,
    };
    progress.finish();
    print!("{}", describe(&plan, &report));
    if let Some(path) = &args.report {
        let json = serde_json::to_string_pretty(&report).expect("reports serialise");
        std::fs::write(path, json).map_err(|e| infrastructure(format!("writing {}: {e}", path.display())))?;
    }
    if let Some(path) = &args.csv {
        std::fs::write(path, csv(&report))
            .map_err(|e| infrastructure(format!("writing {}: {e}", path.display())))?;
    }
    Ok(report.finished)
}

/// A figure to the significant digits its cell's spread over seeds supports.
fn number(v: Option<f64>, digits: usize) -> String {
    v.map_or("-".into(), |v| with_digits(v, digits))
}

fn pair(s: &Spread, digits: usize) -> String {
    format!("{} / {}", number(s.p50, digits), number(s.p95, digits))
}

/// The score as the median over seeds with their range, `*` when a tune had not converged.
fn score(j: &Judged) -> String {
    let digits = j.significant_digits;
    let range = j.score_range.map_or(String::new(), |[low, high]| {
        format!(" [{}, {}]", with_digits(low, digits), with_digits(high, digits))
    });
    let flag = if j.converged { "" } else { " *" };
    match j.score {
        Some(score) => format!("{}{range}{flag}", with_digits(score, digits)),
        None if j.score_range.is_some() => format!("- ({} infeasible){range}{flag}", j.infeasible_tunes),
        None => format!("- (none feasible){flag}"),
    }
}

/// One table per scenario and the standings, as text.
pub fn describe(plan: &LeaguePlan, report: &LeagueReport) -> String {
    use std::fmt::Write;
    let mut out = String::new();
    let objective = &plan.spec.objective;
    let _ = writeln!(
        out,
        "{} controllers on {} scenarios, each tuned with the same budget and {} optimiser seeds; judged on {} \
         held-out samples by {} of {}",
        plan.spec.controllers.len(),
        plan.spec.scenarios.len(),
        plan.spec.seeds,
        plan.spec.validation.samples,
        torquelab::tune::name_of(&objective.over),
        objective.metric
    );
    out + &tables(report)
}

/// One table per scenario (in the order of the report's cells) and the standings: what a
/// league's report says without its plan.
pub fn tables(report: &LeagueReport) -> String {
    use std::fmt::Write;
    let mut out = String::new();
    let mut scenarios: Vec<&str> = Vec::new();
    let mut unconverged = false;
    for cell in &report.cells {
        if !scenarios.contains(&cell.scenario.as_str()) {
            scenarios.push(&cell.scenario);
        }
    }
    for scenario in scenarios {
        let _ = writeln!(out, "\n{scenario} (p50 / p95 over held-out samples)");
        let _ = writeln!(
            out,
            "{:>4} {:<24} {:>30} {:>25} {:>25} {:>25} {:>25} {:>9}",
            "rank",
            "controller",
            "score: median [range] of seeds",
            "tail RMS error",
            "tail max error",
            "torque variation",
            "control energy",
            "diverged"
        );
        let mut rows: Vec<&CellView> = report.cells.iter().filter(|c| c.scenario == scenario).collect();
        rows.sort_by_key(|c| c.rank.unwrap_or(usize::MAX));
        for c in rows {
            let rank = c.rank.map_or("-".into(), |r| r.to_string());
            match &c.judged {
                Some(j) => {
                    let digits = j.significant_digits;
                    unconverged |= !j.converged;
                    let _ = writeln!(
                        out,
                        "{rank:>4} {:<24} {:>30} {:>25} {:>25} {:>25} {:>25} {:>9}",
                        c.controller,
                        score(j),
                        pair(&j.rms_error_tail, digits),
                        pair(&j.max_abs_error_tail, digits),
                        pair(&j.torque_variation, digits),
                        pair(&j.control_energy, digits),
                        format!("{}/{}", j.diverged, j.samples)
                    );
                }
                None => {
                    let _ = writeln!(out, "{rank:>4} {:<24} {}", c.controller, c.state);
                }
            }
        }
    }
    let seeds = report.cells.first().map_or(0, |c| c.seeds.len());
    let _ = writeln!(
        out,
        "\nEach cell tuned with {seeds} optimiser seeds: its score is their median, its figures to the digits \
         the seeds' range supports (the other measures are the median tune's)."
    );
    if unconverged {
        let _ = writeln!(
            out,
            "* a tune of this cell was still improving in its last generations: a larger budget may change its rank"
        );
    }
    if !report.standings.is_empty() {
        let _ = writeln!(out, "\nstandings (mean rank over scenarios)");
        for (k, s) in report.standings.iter().enumerate() {
            let _ = writeln!(out, "{:>4} {:<24} {:>6.2} ({} wins)", k + 1, s.controller, s.mean_rank, s.wins);
        }
    }
    out
}

/// One row per cell: names, state, rank, score (the median over seeds), its range, digits and
/// convergence, the p50 and p95 of each measure, divergences, the tuned values.
pub fn csv(report: &LeagueReport) -> String {
    let mut out = String::from(
        "scenario,controller,state,rank,score,score_low,score_high,significant_digits,converged,\
         infeasible_tunes,rms_error_tail_p50,rms_error_tail_p95,max_abs_error_tail_p50,\
         max_abs_error_tail_p95,torque_variation_p50,torque_variation_p95,control_energy_p50,control_energy_p95,\
         diverged,samples,tuned\n",
    );
    let opt = |v: Option<f64>| v.map_or(String::new(), |v| v.to_string());
    for c in &report.cells {
        let quoted = |s: &str| format!("\"{}\"", s.replace('"', "\"\""));
        let tuned =
            c.tuned.as_ref().map_or(String::new(), |t| serde_json::to_string(t).expect("values serialise"));
        let mut row = vec![
            quoted(&c.scenario),
            quoted(&c.controller),
            c.state.clone(),
            c.rank.map_or(String::new(), |r| r.to_string()),
        ];
        match &c.judged {
            Some(j) => {
                row.push(opt(j.score));
                row.push(opt(j.score_range.map(|r| r[0])));
                row.push(opt(j.score_range.map(|r| r[1])));
                row.push(j.significant_digits.to_string());
                row.push(j.converged.to_string());
                row.push(j.infeasible_tunes.to_string());
                for s in [&j.rms_error_tail, &j.max_abs_error_tail, &j.torque_variation, &j.control_energy] {
                    row.push(opt(s.p50));
                    row.push(opt(s.p95));
                }
                row.push(j.diverged.to_string());
                row.push(j.samples.to_string());
            }
            None => row.extend(std::iter::repeat_n(String::new(), 16)),
        }
        row.push(quoted(&tuned));
        out.push_str(&row.join(","));
        out.push('\n');
    }
    out
}
