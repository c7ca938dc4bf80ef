//! A job request (a batch of specs, a sweep, a Monte Carlo study, a tune or a
//! league) and its expansion into validated runs. This module sits above the
//! kinds it holds: [`crate::sweep`] (which tunes build on), [`crate::tune`] and
//! [`crate::league`] (which builds on tunes); none of them imports it.

use std::collections::BTreeMap;
use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::league::{LeaguePlan, LeagueSpec};
use crate::spec::{Limits, Problem, SimulationSpec};
use crate::sweep::{self, PlannedRun};
use crate::tune::{TunePlan, TuneSpec};

/// The kind of a job, as the request's `kind` names it and the stores keep it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum JobKind {
    /// An explicit list of specs.
    Batch,
    /// A base spec with parameters set from value lists.
    Sweep,
    /// A base spec with parameters drawn at random.
    MonteCarlo,
    /// Robust tuning (runs appended a generation at a time).
    Tune,
    /// Controllers against scenarios, each cell a tune.
    League,
}

impl JobKind {
    /// Every kind, in the order of [`JobRequest`]'s variants.
    pub const ALL: [JobKind; 5] =
        [JobKind::Batch, JobKind::Sweep, JobKind::MonteCarlo, JobKind::Tune, JobKind::League];

    /// The kind's name, as in a request's `kind` and in the stores.
    pub fn as_str(self) -> &'static str {
        match self {
            JobKind::Batch => "batch",
            JobKind::Sweep => "sweep",
            JobKind::MonteCarlo => "monte_carlo",
            JobKind::Tune => "tune",
            JobKind::League => "league",
        }
    }

    /// True for the kinds whose runs a driver appends as earlier ones finish (tunes, leagues).
    pub fn is_driven(self) -> bool {
        matches!(self, JobKind::Tune | JobKind::League)
    }
}

impl fmt::Display for JobKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for JobKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        JobKind::ALL.into_iter().find(|k| k.as_str() == s).ok_or_else(|| format!("no job kind {s:?}"))
    }
}

/// What every kind of job request shares: a name for people and labels to find it by.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct JobTags {
    /// A name for people to read, at most 200 characters.
    pub name: Option<String>,
    /// Labels to find and group by.
    pub labels: BTreeMap<String, String>,
}

/// A job: several runs executed on the worker pool.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum JobRequest {
    /// An explicit list of specs.
    Batch {
        /// The specs, run in this order (at least one).
        #[cfg_attr(feature = "openapi", schema(min_items = 1))]
        specs: Vec<SimulationSpec>,
        /// A name for people to read (shown in lists, the dashboard and reports), at most 200 characters.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        name: Option<String>,
        /// Labels to find and group by (`GET /v1/jobs?label=key=value`): at most 32, keys of
        /// letters, digits, `_`, `-` and `.`, values of at most 100 characters.
        #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
        labels: BTreeMap<String, String>,
    },
    /// A base spec with parameters set from value lists.
    Sweep(sweep::SweepSpec),
    /// A base spec with parameters drawn at random.
    MonteCarlo(sweep::MonteCarloSpec),
    /// A search for the parameters that do best over an uncertainty set
    /// (`crate::tune`): its runs are queued a generation at a time.
    Tune(Box<TuneSpec>),
    /// Controllers against scenarios, each cell tuned with the same budget and
    /// judged on the same held-out samples (`crate::league`): its cells' tunes run one after another.
    League(Box<LeagueSpec>),
}

/// A job's runs to queue now, and how many it will have in all.
#[derive(Debug, Clone, PartialEq)]
pub struct Expanded {
    /// The runs to queue now (all of them; none for a tune, whose driver appends them a generation at a time).
    pub runs: Vec<PlannedRun>,
    /// Runs in all.
    pub total: usize,
    /// Predicted CPU-seconds of all its runs ([`RunCost`](crate::spec::cost::RunCost)).
    pub estimated_cpu_s: f64,
}

impl JobRequest {
    /// The job's kind.
    pub fn kind(&self) -> JobKind {
        match self {
            JobRequest::Batch { .. } => JobKind::Batch,
            JobRequest::Sweep(_) => JobKind::Sweep,
            JobRequest::MonteCarlo(_) => JobKind::MonteCarlo,
            JobRequest::Tune(_) => JobKind::Tune,
            JobRequest::League(_) => JobKind::League,
        }
    }

    /// What every kind shares: its name and labels.
    pub fn tags(&self) -> JobTags {
        JobTags { name: self.name().map(str::to_owned), labels: self.labels().clone() }
    }

    /// The pointer of what sets how many runs the job has (where a refusal for its size points).
    pub fn size_pointer(&self) -> &'static str {
        match self {
            JobRequest::Batch { .. } => "/specs",
            JobRequest::Sweep(_) => "/parameters",
            JobRequest::MonteCarlo(_) => "/samples",
            JobRequest::Tune(_) | JobRequest::League(_) => "/optimiser/budget",
        }
    }

    /// The job's name, if it has one.
    pub fn name(&self) -> Option<&str> {
        match self {
            JobRequest::Batch { name, .. } => name.as_deref(),
            JobRequest::Sweep(s) => s.name.as_deref(),
            JobRequest::MonteCarlo(m) => m.name.as_deref(),
            JobRequest::Tune(t) => t.name.as_deref(),
            JobRequest::League(l) => l.name.as_deref(),
        }
    }

    /// The job's labels.
    pub fn labels(&self) -> &BTreeMap<String, String> {
        match self {
            JobRequest::Batch { labels, .. } => labels,
            JobRequest::Sweep(s) => &s.labels,
            JobRequest::MonteCarlo(m) => &m.labels,
            JobRequest::Tune(t) => &t.labels,
            JobRequest::League(l) => &l.labels,
        }
    }
}

/// Expands a job request into validated runs, or every problem found, with
/// pointers into the request body (a tune: none, see [`expand_job`]).
pub fn expand(
    request: &JobRequest,
    limits: &Limits,
    max_runs: usize,
) -> Result<Vec<PlannedRun>, Vec<Problem>> {
    expand_job(request, limits, max_runs).map(|e| e.runs)
}

/// Expands a job request: the runs to queue now, validated, and how many
/// the job will have; or every problem found, with pointers into the request body.
pub fn expand_job(request: &JobRequest, limits: &Limits, max_runs: usize) -> Result<Expanded, Vec<Problem>> {
    if let JobRequest::Tune(tune) = request {
        // A tune's ranges were checked at both ends on every member; a candidate
        // whose Riccati equation has no solution fails its runs and is infeasible.
        // Its runs are appended by its driver, a generation at a time (the service's jobs::tuning).
        let plan = TunePlan::new(tune, limits, max_runs)?;
        let (total, estimated_cpu_s) = (plan.validation_layout().end, plan.estimated_cpu_s());
        return Ok(Expanded { runs: Vec::new(), total, estimated_cpu_s });
    }
    if let JobRequest::League(league) = request {
        let plan = LeaguePlan::new(league, limits, max_runs)?;
        return Ok(Expanded {
            runs: Vec::new(),
            total: plan.total(),
            estimated_cpu_s: plan.estimated_cpu_s(),
        });
    }
    crate::spec::check_tags("", request.name(), request.labels())?;
    let runs: Vec<PlannedRun> = match request {
        JobRequest::Batch { specs, .. } => {
            if specs.is_empty() {
                return Err(vec![Problem::new("/specs", "a batch needs at least one spec")]);
            }
            sweep::check_count(specs.len(), max_runs, "/specs")?;
            specs
                .iter()
                .enumerate()
                .map(|(index, spec)| {
                    let mut spec = spec.clone();
                    spec.fit_defaults_to_arm();
                    PlannedRun { index, parameters: Vec::new(), spec }
                })
                .collect()
        }
        JobRequest::Sweep(sweep) => sweep::sweep_runs(sweep, max_runs)?,
        JobRequest::MonteCarlo(mc) => sweep::monte_carlo_runs(mc, max_runs)?,
        JobRequest::Tune(_) | JobRequest::League(_) => unreachable!("tunes and leagues are planned above"),
    };
    check_runs(request, &runs, limits)?;
    // A job of this size keeps every run's series; what it names is checked all the same.
    keep_series_plan(request, runs.len(), runs.first().map_or(0, |r| r.spec.dof()))?;
    let estimated_cpu_s = runs.iter().map(|r| crate::spec::cost::RunCost::cpu_s_of(&r.spec)).sum();
    Ok(Expanded { total: runs.len(), runs, estimated_cpu_s })
}

/// Validates planned runs, each against the limits, and each distinct (Kp, Kv, Q) of eq. (22)
/// once: every problem (at most 50), at its pointer in the request, naming the run.
fn check_runs(request: &JobRequest, runs: &[PlannedRun], limits: &Limits) -> Result<(), Vec<Problem>> {
    let mut problems = Vec::new();
    // Eq. (22) is solved once per distinct (Kp, Kv, Q), so that a run refused
    // for its Q is refused at submission, not failed when it runs.
    let mut solvable: std::collections::HashMap<String, Result<(), Problem>> =
        std::collections::HashMap::new();
    for run in runs {
        let checked = run.spec.validate(limits).and_then(|()| match &run.spec.controller {
            crate::spec::ControllerSpec::CtcFuzzy(f) => {
                let key = serde_json::to_string(&(&f.kp, &f.kv, &f.riccati_q)).expect("gains serialise");
                let n = run.spec.dof();
                solvable
                    .entry(key)
                    .or_insert_with(|| crate::control::fuzzy::check_riccati(f, n))
                    .clone()
                    .map_err(|p| vec![p])
            }
            _ => Ok(()),
        });
        if let Err(found) = checked {
            let prefix = match request {
                JobRequest::Batch { .. } => format!("/specs/{}", run.index),
                _ => "/base".to_string(),
            };
            for p in found {
                let with = if run.parameters.is_empty() {
                    p.message
                } else {
                    format!("{} (run {} with {})", p.message, run.index, sweep::describe(&run.parameters))
                };
                problems.push(Problem::new(format!("{prefix}{}", p.pointer), with));
            }
            if problems.len() >= 50 {
                break;
            }
        }
    }
    if problems.is_empty() { Ok(()) } else { Err(problems) }
}

/// A sweep or Monte Carlo study planned as columns ([`crate::sweep::StudyColumns`]): what a
/// study too large for a spec per run is stored as.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedStudy {
    /// The base, the columns, and every run's values.
    pub values: sweep::StudyValues,
    /// Predicted CPU-seconds of all its runs (the checked runs' mean cost times the runs).
    pub estimated_cpu_s: f64,
    /// The runs that keep their series.
    pub series: sweep::keep::SeriesPlan,
    /// Most recorded values of one run's series (over the runs checked).
    pub series_values_per_run: f64,
}

/// Runs of a study checked in full at submission, besides those with each column's least and
/// greatest value: the rest are checked as they run, and one refused then is a failed run
/// that names its problem.
pub const STUDY_RUNS_CHECKED: usize = 64;

/// Plans a sweep or Monte Carlo request as a study, without a spec per run: every value
/// checked, and the runs with each column's extremes (and the first [`STUDY_RUNS_CHECKED`])
/// validated as runs. None for the other kinds.
pub fn plan_study(
    request: &JobRequest,
    limits: &Limits,
    max_runs: usize,
) -> Result<Option<PlannedStudy>, Vec<Problem>> {
    let values = match request {
        JobRequest::Sweep(s) => sweep::sweep_values(s, max_runs)?,
        JobRequest::MonteCarlo(m) => sweep::monte_carlo_values(m, max_runs)?,
        _ => return Ok(None),
    };
    crate::spec::check_tags("", request.name(), request.labels())?;
    let width = values.columns.width();
    let mut checked: Vec<usize> = (0..values.count.min(STUDY_RUNS_CHECKED)).collect();
    for c in 0..width {
        let column = |k: usize| values.values[k * width + c];
        let by = |a: &usize, b: &usize| column(*a).total_cmp(&column(*b));
        checked.extend((0..values.count).min_by(by));
        checked.extend((0..values.count).max_by(by));
    }
    checked.sort_unstable();
    checked.dedup();
    let mut specs = values.columns.specs().map_err(|e| vec![Problem::new("/base", e)])?;
    let runs = checked
        .iter()
        .map(|&index| {
            let row = &values.values[index * width..(index + 1) * width];
            let spec = specs
                .spec(row)
                .map_err(|e| vec![Problem::new("/parameters", format!("run {index}: {e}"))])?;
            Ok(PlannedRun { index, parameters: values.columns.parameters(row), spec })
        })
        .collect::<Result<Vec<_>, Vec<Problem>>>()?;
    check_runs(request, &runs, limits)?;
    let series = keep_series_plan(request, values.count, runs.first().map_or(0, |r| r.spec.dof()))?
        .unwrap_or_default();
    let mean_cpu_s = runs.iter().map(|r| crate::spec::cost::RunCost::cpu_s_of(&r.spec)).sum::<f64>()
        / runs.len().max(1) as f64;
    let series_values_per_run =
        runs.iter().map(|r| r.spec.recorded_samples() * r.spec.recorded_columns() as f64).fold(0.0, f64::max);
    Ok(Some(PlannedStudy {
        estimated_cpu_s: mean_cpu_s * values.count as f64,
        values,
        series,
        series_values_per_run,
    }))
}

/// A sweep's or Monte Carlo study's `keep_series` planned for `runs` runs of `joints` joints
/// (the default when it names none); None for the other kinds.
fn keep_series_plan(
    request: &JobRequest,
    runs: usize,
    joints: usize,
) -> Result<Option<sweep::keep::SeriesPlan>, Vec<Problem>> {
    let (keep, seed) = match request {
        JobRequest::Sweep(s) => (&s.keep_series, 0),
        JobRequest::MonteCarlo(m) => (&m.keep_series, m.seed),
        _ => return Ok(None),
    };
    let keep = keep.clone().unwrap_or_else(sweep::keep::KeepSeries::default_for_studies);
    sweep::keep::plan(&keep, runs, joints, seed).map(Some)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A study planned as columns runs exactly the specs the run-by-run expansion plans, with
    /// the same parameter values, for sweeps (tied pointers, groups, `*`) and Monte Carlo.
    #[test]
    fn a_study_planned_as_columns_runs_the_specs_the_expansion_plans() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let sweep = serde_json::json!({
            "kind": "sweep",
            "parameters": [
                {"pointers": ["/controller/gamma/0", "/controller/gamma/1"], "values": {"type": "list", "values": [1, 2, 3]}},
                {"pointer": "/controller/kp/*", "group": "g", "values": {"type": "list", "values": [10, 20]}},
                {"pointer": "/controller/kv/0", "group": "g", "values": {"type": "list", "values": [5, 6]}}
            ]
        });
        let monte_carlo: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(root.join("../../examples/sweeps/payload-monte-carlo.json")).unwrap(),
        )
        .unwrap();
        let limits = Limits::default();
        for request in [sweep, monte_carlo] {
            let request: JobRequest = serde_json::from_value(request).unwrap();
            let runs = expand(&request, &limits, 1000).unwrap();
            let study = plan_study(&request, &limits, 1000).unwrap().expect("a study");
            let columns = &study.values.columns;
            assert_eq!(study.values.count, runs.len());
            let mut specs = columns.specs().unwrap();
            for run in &runs {
                let row =
                    &study.values.values[run.index * columns.width()..(run.index + 1) * columns.width()];
                assert_eq!(columns.parameters(row), run.parameters, "run {}", run.index);
                assert_eq!(specs.spec(row).unwrap(), run.spec, "run {}", run.index);
            }
            let expected: f64 = expand_job(&request, &limits, 1000).unwrap().estimated_cpu_s;
            assert!(
                (study.estimated_cpu_s - expected).abs() <= 0.05 * expected,
                "{} {expected}",
                study.estimated_cpu_s
            );
        }
        let batch: JobRequest =
            serde_json::from_value(serde_json::json!({"kind": "batch", "specs": [{}]})).unwrap();
        assert!(plan_study(&batch, &limits, 10).unwrap().is_none());
    }

    /// A study checks the runs at each column's extremes at submission: a mass drawn negative
    /// somewhere is refused with the run that has it.
    #[test]
    fn a_study_is_refused_at_the_run_with_a_columns_extreme() {
        let request: JobRequest = serde_json::from_value(serde_json::json!({
            "kind": "sweep",
            "parameters": [{"pointer": "/robot/actual/m2", "values": {"type": "linspace", "start": 8.0, "stop": -1.0, "num": 1000}}]
        }))
        .unwrap();
        let problems = plan_study(&request, &Limits::default(), 10_000).unwrap_err();
        assert!(problems.iter().any(|p| p.message.contains("run 999")), "{problems:?}");
    }

    #[test]
    fn a_kind_is_named_as_the_request_names_it() {
        for kind in JobKind::ALL {
            assert_eq!(kind.as_str().parse::<JobKind>(), Ok(kind));
            assert_eq!(serde_json::to_value(kind).unwrap(), serde_json::json!(kind.as_str()));
        }
        let batch: JobRequest =
            serde_json::from_value(serde_json::json!({"kind": "batch", "specs": [{}], "name": "b"})).unwrap();
        assert_eq!(batch.kind(), JobKind::Batch);
        assert_eq!(batch.tags().name.as_deref(), Some("b"));
        assert!("tuning".parse::<JobKind>().is_err());
    }

    /// Every kind's name and labels reach the job layer as one `JobTags`, and every example
    /// request of the repository parses to the kind its `kind` names.
    #[test]
    fn every_kind_carries_its_name_and_labels_as_job_tags() {
        let examples = [
            ("sweep", "../../examples/sweeps/gamma-grid.json"),
            ("monte_carlo", "../../examples/sweeps/payload-monte-carlo.json"),
            ("tune", "../../examples/tuning/elbow-gains.json"),
            ("league", "../../examples/league/elbow-small.json"),
        ];
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let mut seen = std::collections::BTreeSet::new();
        for (_, file) in examples {
            let mut request: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(root.join(file)).unwrap()).unwrap();
            request["name"] = serde_json::json!("named");
            request["labels"] = serde_json::json!({"team": "control"});
            let kind = request["kind"].as_str().unwrap().to_string();
            let parsed: JobRequest = serde_json::from_value(request).unwrap();
            assert_eq!(parsed.kind().as_str(), kind);
            let tags = parsed.tags();
            assert_eq!(tags.name.as_deref(), Some("named"), "{kind}");
            assert_eq!(tags.labels.get("team").map(String::as_str), Some("control"), "{kind}");
            seen.insert(kind);
        }
        let monte_carlo: JobRequest = serde_json::from_value(serde_json::json!({
            "kind": "monte_carlo", "base": {}, "samples": 1, "seed": 1, "parameters": [], "labels": {"a": "b"}
        }))
        .unwrap();
        assert_eq!(monte_carlo.tags(), JobTags { name: None, labels: [("a".into(), "b".into())].into() });
        assert!(seen.len() >= 3, "{seen:?}");
    }
}
