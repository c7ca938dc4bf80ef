//! Replaying a tune from the outcomes of its runs: the report (incumbent,
//! history, candidates, Pareto set, validation) and what to do next.
//!
//! Pruning is exact. A candidate's partial score, with the members still
//! unknown counted as 0 (every metric is >= 0, and every aggregate grows with
//! each member's value), bounds its final score from below. CMA-ES's update
//! depends on the `mu` best candidates of a generation alone, so a candidate is
//! pruned once `mu` candidates of its generation are complete and better than
//! its bound; Sobol and random search keep only the best, so there a candidate
//! is pruned once one complete candidate is better than its bound. Either way
//! the study's result is the one it has without pruning, whenever runs finish.

use serde::{Deserialize, Serialize};

use super::cmaes::CmaEs;
use super::{Measure, Member, Method, TunePlan};
use crate::sim::Metrics;
use crate::sweep::PlannedRun;

/// The message of a run stopped because its candidate was pruned.
pub const PRUNED: &str = "pruned: its candidate can no longer change the tune's result";

/// How the message of a run recorded without running begins: its spec cannot
/// run (the Riccati equation of its gains has no solution), so its candidate is infeasible.
pub const NOT_RUN: &str = "not run: ";

/// How one run of a tune ended, as far as the tune is concerned.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// Reached its end: its metrics.
    Completed(Box<Metrics>),
    /// Diverged or failed: why (its candidate is infeasible).
    Failed(String),
    /// Skipped by pruning.
    Pruned,
    /// Skipped or stopped by cancellation of the job.
    Cancelled,
}

/// What the service should do next for a tune; its runs to add as `R`: planned in full
/// ([`PlannedRun`], what runs them run by run) or as a study's rows need them ([`RowRun`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Next<R = PlannedRun> {
    /// Runs to add at the end of the job (their indices follow its last run).
    pub append: Vec<R>,
    /// Those of `append` to record at once as not run, with why (each message begins with
    /// [`NOT_RUN`]; only with runs planned in full).
    pub not_run: Vec<(usize, String)>,
    /// Unfinished runs to skip (their candidates were pruned).
    pub prune: Vec<usize>,
    /// The tune is over: no run will be added.
    pub close: bool,
}

impl<R> Default for Next<R> {
    fn default() -> Self {
        Next { append: Vec::new(), not_run: Vec::new(), prune: Vec::new(), close: false }
    }
}

impl<R: PlanRun> Next<R> {
    /// This step with its run indices moved by `by` (a league's cell, at its place in the league).
    pub fn shifted(self, by: usize) -> Self {
        Next {
            append: self.append.into_iter().map(|run| run.shifted(by)).collect(),
            not_run: self.not_run.into_iter().map(|(i, why)| (i + by, why)).collect(),
            prune: self.prune.into_iter().map(|i| i + by).collect(),
            close: self.close,
        }
    }
}

/// A run of a tune as a study's row needs it ([`crate::tune::columns`]): its index (its member
/// follows from it, [`TunePlan::member_at`]) and its candidate's values (none for the reference).
#[derive(Debug, Clone, PartialEq)]
pub struct RowRun {
    /// Position in the job, from 0.
    pub index: usize,
    /// The tuned values, one per dimension (empty for a reference run).
    pub tuned: Vec<f64>,
}

/// How a replay plans a run: a candidate's (its values) on a member, or the reference's.
pub trait PlanRun: Sized {
    /// Candidate `values` on `member`, at `index`; `name` names it (called only when needed).
    fn candidate(
        plan: &TunePlan,
        index: usize,
        name: impl FnOnce() -> String,
        values: &[f64],
        member: &Member,
    ) -> Self;
    /// The reference's run on training member `index`.
    fn reference(plan: &TunePlan, index: usize, member: &Member) -> Self;
    /// The same run `by` places later.
    fn shifted(self, by: usize) -> Self;
}

impl PlanRun for PlannedRun {
    fn candidate(
        plan: &TunePlan,
        index: usize,
        name: impl FnOnce() -> String,
        values: &[f64],
        member: &Member,
    ) -> Self {
        plan.run(index, name(), values, member)
    }

    fn reference(plan: &TunePlan, index: usize, member: &Member) -> Self {
        plan.reference_run(index, member)
    }

    fn shifted(self, by: usize) -> Self {
        PlannedRun { index: self.index + by, ..self }
    }
}

impl PlanRun for RowRun {
    fn candidate(_: &TunePlan, index: usize, _: impl FnOnce() -> String, values: &[f64], _: &Member) -> Self {
        RowRun { index, tuned: values.to_vec() }
    }

    fn reference(_: &TunePlan, index: usize, _: &Member) -> Self {
        RowRun { index, tuned: Vec::new() }
    }

    fn shifted(self, by: usize) -> Self {
        RowRun { index: self.index + by, ..self }
    }
}

/// Where a tune is, and what it found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct TuneReport {
    /// cma_es, sobol or random.
    pub method: Method,
    /// The tuned parameters, one name per value in every candidate's `values`.
    pub parameters: Vec<String>,
    /// Candidates per generation.
    pub population: usize,
    /// Generations planned.
    pub generations: usize,
    /// Generations evaluated.
    pub generations_done: usize,
    /// Members of the training set.
    pub members: usize,
    /// Candidates whose every run finished.
    pub evaluated: usize,
    /// Candidates pruned.
    pub pruned: usize,
    /// Runs pruning skipped.
    pub runs_saved_by_pruning: usize,
    /// The best candidate so far.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub incumbent: Option<CandidateView>,
    /// Per evaluated generation.
    pub history: Vec<GenerationView>,
    /// Every candidate so far.
    pub candidates: Vec<CandidateView>,
    /// Candidates no other complete feasible candidate beats on both the objective and
    /// the `pareto` measure, by increasing objective (empty without a `pareto` measure).
    pub pareto: Vec<usize>,
    /// The reference, when one was given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference: Option<ReferenceView>,
    /// The held-out comparison, once its runs are done.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub validation: Option<ValidationView>,
    /// True once no run will be added.
    pub finished: bool,
}

/// The reference controller on the training set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ReferenceView {
    /// Its objective, once its runs are done (null if one failed).
    pub score: Option<f64>,
    /// Each constraint's measure of it, once its runs are done.
    pub constraints: Vec<Option<f64>>,
    /// Each constraint's bound, as applied (absolute, or the factor times the reference's measure).
    pub bounds: Vec<f64>,
    /// Why a reference run failed, if one did (relative bounds are then not applied).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cause: Option<String>,
}

/// One generation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct GenerationView {
    /// From 0.
    pub generation: usize,
    /// Its best feasible score (null when none was feasible, or, for Sobol and
    /// random search, when one of its candidates was pruned).
    pub best: Option<f64>,
    /// Its floor(population / 2)-th best feasible score (the lower median; the same conditions).
    pub median: Option<f64>,
    /// CMA-ES's step size while it was sampled, in units of the scaled ranges (null for search).
    pub step_size: Option<f64>,
    /// The best feasible score so far, after it.
    pub incumbent: Option<f64>,
}

/// One candidate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct CandidateView {
    /// Its number, from 0, over the whole tune.
    pub candidate: usize,
    /// Its generation.
    pub generation: usize,
    /// Its value of every tuned parameter.
    pub values: Vec<f64>,
    /// Where it is.
    pub state: CandidateState,
    /// True when evaluated and within every constraint and every run completed.
    pub feasible: bool,
    /// Its objective, when evaluated and feasible.
    pub score: Option<f64>,
    /// Its objective is at least this (the partial score, unknown members counted as 0).
    pub lower_bound: Option<f64>,
    /// Each constraint's measure, when evaluated.
    pub constraints: Vec<Option<f64>>,
    /// The `pareto` measure, when evaluated.
    pub pareto_value: Option<f64>,
    /// Why it is infeasible.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cause: Option<String>,
    /// Index of its first run in the job (its members follow in order).
    pub first_run: usize,
    /// Its runs on each member, with their metrics (only when asked for: `?members=true`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub members: Option<Vec<MemberRun>>,
}

/// Where a candidate is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum CandidateState {
    /// Every run finished: its score (or why it is infeasible) is final.
    Evaluated,
    /// Some runs are unfinished.
    Running,
    /// Its remaining runs were skipped: it can no longer change the result.
    Pruned,
    /// Its job was cancelled.
    Cancelled,
}

/// A candidate's run on one member of the set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct MemberRun {
    /// The member: `scenario NAME` or `sample K`.
    pub member: String,
    /// The run's index in the job.
    pub run: usize,
    /// queued, running, completed, diverged, cancelled (also: pruned, not run) or failed.
    pub state: String,
    /// Its message.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub message: Option<String>,
    /// Its metrics, once it has them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub metrics: Option<Metrics>,
}

/// The best candidate and the base, on the training and the held-out sets.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ValidationView {
    /// The candidate that was best in training.
    pub candidate: usize,
    /// Its training objective.
    pub best_training: Option<f64>,
    /// Its held-out objective (null when infeasible there).
    pub best_held_out: Option<f64>,
    /// The base spec's training objective.
    pub base_training: Option<f64>,
    /// The base spec's held-out objective (null when no held-out set was asked for, or infeasible).
    pub base_held_out: Option<f64>,
    /// Why the best is infeasible on the held-out set, if it is.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cause: Option<String>,
    /// The best candidate and the base on the shifted held-out set, when one was asked for.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shifted: Option<ShiftedView>,
}

/// The best candidate and the base on the shifted held-out set (`validation.shifted`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ShiftedView {
    /// The set's name, as the request gave it.
    pub name: String,
    /// Its samples.
    pub samples: usize,
    /// The best candidate's objective there (null when a run failed or diverged there). A
    /// constraint it breaks there (its bounds are the training set's) is named in `cause`, and
    /// does not hide the score: how far the tuned gains carry beyond the training set is the
    /// question this set answers.
    pub best: Option<f64>,
    /// The base spec's objective there (null when a run failed or diverged there).
    pub base: Option<f64>,
    /// Why the best has no score there or which constraint it breaks there, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cause: Option<String>,
    /// The same for the base.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub base_cause: Option<String>,
}

/// A total order on candidates: feasible ones by score, then infeasible ones
/// by failed runs, then by how far they exceed their constraints.
type Key = (u8, f64, f64);

fn cmp_key(a: &(Key, usize), b: &(Key, usize)) -> std::cmp::Ordering {
    (a.0.0.cmp(&b.0.0)).then(a.0.1.total_cmp(&b.0.1)).then(a.0.2.total_cmp(&b.0.2)).then(a.1.cmp(&b.1))
}

/// One candidate's runs, read.
#[derive(Debug, Clone)]
struct Eval {
    /// Lower bound of its key (exact when complete).
    bound: Key,
    complete: bool,
    pruned: bool,
    cancelled: bool,
    /// Its unfinished runs.
    pending: Vec<usize>,
    score: Option<f64>,
    /// Its objective once every run completed, whether or not it meets the constraints.
    objective: Option<f64>,
    lower_bound: Option<f64>,
    constraints: Vec<Option<f64>>,
    pareto: Option<f64>,
    /// Lower bound of the `pareto` measure (0 without one).
    pareto_bound: f64,
    cause: Option<String>,
}

pub use crate::measure::aggregate;
pub(crate) use crate::measure::member_value;

/// Reads the runs `first .. first + members` of one candidate (or of the base).
fn evaluate(
    plan: &TunePlan,
    first: usize,
    members: usize,
    outcomes: &[Option<Outcome>],
    bounds: &[f64],
) -> Eval {
    let spec = &plan.spec;
    let measures: Vec<&Measure> = std::iter::once(&spec.objective).chain(spec.pareto.as_ref()).collect();
    let constraint_measures: Vec<Measure> = spec
        .constraints
        .iter()
        .map(|c| Measure { metric: c.metric.clone(), joints: c.joints.clone(), over: c.over })
        .collect();
    let mut values = vec![vec![None; members]; measures.len()];
    let mut limits = vec![vec![None; members]; constraint_measures.len()];
    let (mut failed, mut pruned, mut cancelled) = (0usize, false, false);
    let mut pending = Vec::new();
    let mut cause = None;
    for m in 0..members {
        let index = first + m;
        match outcomes.get(index).and_then(Option::as_ref) {
            None => pending.push(index),
            Some(Outcome::Pruned) => pruned = true,
            Some(Outcome::Cancelled) => cancelled = true,
            Some(Outcome::Failed(why)) => {
                failed += 1;
                cause.get_or_insert_with(|| format!("run {index}: {why}"));
            }
            Some(Outcome::Completed(metrics)) => {
                let mut bad = None;
                for (k, measure) in measures.iter().enumerate() {
                    match member_value(measure, metrics) {
                        Ok(v) => values[k][m] = Some(v),
                        Err(e) => bad = bad.or(Some(e)),
                    }
                }
                for (k, measure) in constraint_measures.iter().enumerate() {
                    match member_value(measure, metrics) {
                        Ok(v) => limits[k][m] = Some(v),
                        Err(e) => bad = bad.or(Some(e)),
                    }
                }
                if let Some(e) = bad {
                    failed += 1;
                    cause.get_or_insert_with(|| format!("run {index}: {e}"));
                }
            }
        }
    }
    let complete = pending.is_empty() && !pruned && !cancelled;
    let objective = aggregate(spec.objective.over, &values[0]);
    let constraint_values: Vec<f64> =
        constraint_measures.iter().zip(&limits).map(|(c, v)| aggregate(c.over, v)).collect();
    let violation: f64 = bounds.iter().zip(&constraint_values).map(|(b, v)| (v / b - 1.0).max(0.0)).sum();
    if failed == 0 && violation > 0.0 {
        let (i, (c, (v, b))) = spec
            .constraints
            .iter()
            .zip(constraint_values.iter().zip(bounds))
            .enumerate()
            .find(|(_, (_, (v, b)))| *v > *b)
            .expect("a violated constraint");
        cause = Some(format!(
            "constraint {i}: {} of {} is {v:.6} > {b}{}",
            super::name_of(&c.over),
            c.metric,
            if complete { "" } else { " already" }
        ));
    }
    let bound: Key = if failed > 0 {
        (1, failed as f64, violation)
    } else if violation > 0.0 {
        (1, 0.0, violation)
    } else {
        (0, objective, 0.0)
    };
    let feasible = complete && bound.0 == 0;
    let pareto_bound = spec.pareto.as_ref().map_or(0.0, |p| aggregate(p.over, &values[1]));
    Eval {
        bound,
        complete,
        pruned,
        cancelled,
        pending,
        score: feasible.then_some(objective),
        objective: (complete && failed == 0).then_some(objective),
        lower_bound: (bound.0 == 0).then_some(objective),
        constraints: constraint_values.iter().map(|v| complete.then_some(*v)).collect(),
        pareto: (complete && measures.len() > 1).then_some(pareto_bound),
        pareto_bound,
        cause,
    }
}

/// Folds x into [0, 1] by reflection at the ends.
fn reflect(x: f64) -> f64 {
    let y = x.rem_euclid(2.0);
    if y > 1.0 { 2.0 - y } else { y }
}

/// The candidates' points for Sobol or random search, generation `g`.
fn search_points(plan: &TunePlan, g: usize) -> Vec<Vec<f64>> {
    let d = plan.dimensions.len();
    let seed = plan.spec.optimiser.seed;
    (0..plan.population)
        .map(|k| {
            let i = g * plan.population + k;
            match plan.spec.optimiser.method {
                Method::Sobol => {
                    (0..d).map(|j| f64::from(sobol_burley::sample(i as u32, j as u32, seed as u32))).collect()
                }
                _ => {
                    use rand::SeedableRng;
                    let mut key = [0u8; 32];
                    key[..8].copy_from_slice(&seed.to_le_bytes());
                    key[8..16].copy_from_slice(&(i as u64).to_le_bytes());
                    key[16..20].copy_from_slice(b"rand");
                    let mut rng = rand_chacha::ChaCha8Rng::from_seed(key);
                    (0..d).map(|_| rand::RngExt::random::<f64>(&mut rng)).collect()
                }
            }
        })
        .collect()
}

/// A view of a candidate.
fn view(candidate: usize, generation: usize, values: Vec<f64>, e: &Eval, first_run: usize) -> CandidateView {
    let state = if e.complete {
        CandidateState::Evaluated
    } else if e.cancelled {
        CandidateState::Cancelled
    } else if e.pruned {
        CandidateState::Pruned
    } else {
        CandidateState::Running
    };
    CandidateView {
        candidate,
        generation,
        values,
        state,
        feasible: e.score.is_some(),
        score: e.score,
        lower_bound: e.lower_bound,
        constraints: e.constraints.clone(),
        pareto_value: e.pareto,
        cause: e.cause.clone(),
        first_run,
        members: None,
    }
}

/// The runs of one candidate (its values) on each of `members`, from index `first`.
fn runs<R: PlanRun>(plan: &TunePlan, first: usize, who: &str, values: &[f64], members: &[Member]) -> Vec<R> {
    members
        .iter()
        .enumerate()
        .map(|(m, member)| {
            R::candidate(plan, first + m, || format!("{who} · {}", member.label), values, member)
        })
        .collect()
}

/// The report of a tune whose job holds `outcomes.len()` runs (None: not
/// finished yet), and what to do next. `cancelled`: the job was cancelled.
pub fn replay(plan: &TunePlan, outcomes: &[Option<Outcome>], cancelled: bool) -> (TuneReport, Next) {
    let (report, mut next) = replay_as::<PlannedRun>(plan, outcomes, cancelled);
    next.not_run = not_runnable(&next.append);
    (report, next)
}

/// [`replay`], its next runs planned as `R` (and none recorded as not run: with [`RowRun`]s, a
/// run that cannot run fails when it runs, naming why).
pub fn replay_as<R: PlanRun>(
    plan: &TunePlan,
    outcomes: &[Option<Outcome>],
    cancelled: bool,
) -> (TuneReport, Next<R>) {
    let total = outcomes.len();
    let r = plan.runs_per_generation();
    let m = plan.members.len();
    let cma = plan.spec.optimiser.method == Method::CmaEs;
    let mut es = CmaEs::new(
        plan.base_point(),
        plan.spec.optimiser.initial_step,
        plan.population,
        plan.spec.optimiser.seed,
    );
    let mut report = TuneReport {
        method: plan.spec.optimiser.method,
        parameters: plan.dimensions.iter().map(super::Dimension::label).collect(),
        population: plan.population,
        generations: plan.generations,
        generations_done: 0,
        members: m,
        evaluated: 0,
        pruned: 0,
        runs_saved_by_pruning: outcomes.iter().filter(|o| matches!(o, Some(Outcome::Pruned))).count(),
        incumbent: None,
        history: Vec::new(),
        candidates: Vec::new(),
        pareto: Vec::new(),
        reference: None,
        validation: None,
        finished: false,
    };
    let mut next = Next::<R>::default();
    // The reference first: it fixes the relative bounds.
    let offset = plan.first_generation();
    let unbounded = vec![f64::INFINITY; plan.spec.constraints.len()];
    let reference = plan.spec.reference.as_ref().map(|_| evaluate(plan, 0, m, outcomes, &unbounded));
    let bounds: Option<Vec<f64>> = plan
        .spec
        .constraints
        .iter()
        .enumerate()
        .map(|(i, c)| match (c.at_most, c.at_most_times_reference, &reference) {
            (Some(v), _, _) => Some(v),
            // A reference that failed bounds nothing (its cause is in the report).
            (None, Some(_), Some(r)) if r.complete && r.cause.is_some() => Some(f64::INFINITY),
            (None, Some(factor), Some(r)) => r.constraints[i].map(|v| v * factor),
            _ => Some(f64::INFINITY),
        })
        .collect();
    report.reference = reference.as_ref().map(|r| ReferenceView {
        score: r.lower_bound.filter(|_| r.complete && r.cause.is_none()),
        constraints: r.constraints.clone(),
        bounds: bounds.clone().unwrap_or_default(),
        cause: r.cause.clone(),
    });
    if total == 0 && !cancelled && plan.spec.reference.is_some() {
        next.append = plan.members.iter().enumerate().map(|(k, m)| R::reference(plan, k, m)).collect();
    }
    // The best complete candidate so far: (key, candidate number), and its view.
    let mut incumbent: Option<((Key, usize), CandidateView)> = None;
    let mut waiting = false;
    // (objective, pareto measure) of every complete feasible candidate so far.
    let mut front: Vec<(f64, f64)> = Vec::new();
    for g in 0..plan.generations {
        let start = offset + g * r;
        if total <= start {
            if (total == start || (g == 0 && total == 0)) && !cancelled {
                next.append.extend(generation_runs(plan, g, &points(plan, &es, g)));
            }
            waiting = true;
            break;
        }
        // Until the reference is done, relative bounds are unknown: nothing is judged yet.
        let Some(bounds) = &bounds else {
            waiting = true;
            break;
        };
        let points = points(plan, &es, g);
        let evals: Vec<Eval> =
            (0..plan.population).map(|k| evaluate(plan, start + k * m, m, outcomes, bounds)).collect();
        let numbers: Vec<usize> = (0..plan.population).map(|k| g * plan.population + k).collect();
        for (k, e) in evals.iter().enumerate() {
            report.candidates.push(view(numbers[k], g, plan.values(&points[k]), e, start + k * m));
        }
        let mut complete: Vec<((Key, usize), usize)> = (0..plan.population)
            .filter(|k| evals[*k].complete)
            .map(|k| ((evals[k].bound, numbers[k]), k))
            .collect();
        complete.sort_by(|a, b| cmp_key(&a.0, &b.0));
        if let Some((key, k)) = complete.first()
            && incumbent.as_ref().is_none_or(|(best, _)| cmp_key(key, best).is_lt())
        {
            incumbent =
                Some((*key, report.candidates[report.candidates.len() - plan.population + k].clone()));
        }
        front.extend(evals.iter().filter(|e| e.score.is_some()).map(|e| (e.bound.1, e.pareto_bound)));
        let settled = evals.iter().all(|e| e.complete || e.pruned || e.cancelled);
        if !settled || cancelled {
            if plan.spec.prune && !cancelled {
                // With a Pareto set asked for, a feasible-looking candidate is pruned
                // only once a complete one beats it on both measures, even at its bounds.
                let off_the_front = |e: &Eval| {
                    plan.spec.pareto.is_none()
                        || e.bound.0 == 1
                        || front.iter().any(|(score, second)| *score < e.bound.1 && *second <= e.pareto_bound)
                };
                for (k, e) in
                    evals.iter().enumerate().filter(|(_, e)| !e.complete && !e.pruned && off_the_front(e))
                {
                    let mine = (e.bound, numbers[k]);
                    let beaten_by = if cma {
                        complete.iter().filter(|(key, _)| cmp_key(key, &mine).is_lt()).count()
                    } else {
                        usize::from(incumbent.as_ref().is_some_and(|(key, _)| cmp_key(key, &mine).is_lt()))
                    };
                    let needed = if cma { es.mu() } else { 1 };
                    if beaten_by >= needed {
                        next.prune.extend(&e.pending);
                    }
                }
            }
            waiting = true;
            break;
        }
        let any_pruned = evals.iter().any(|e| e.pruned);
        let feasible: Vec<f64> =
            complete.iter().filter(|(key, _)| key.0.0 == 0).map(|(key, _)| key.0.1).collect();
        let exact = cma || !any_pruned;
        report.history.push(GenerationView {
            generation: g,
            best: feasible.first().copied().filter(|_| exact),
            median: feasible.get(plan.population / 2 - 1).copied().filter(|_| exact),
            step_size: cma.then(|| es.sigma()),
            incumbent: incumbent.as_ref().and_then(|(_, v)| v.score),
        });
        report.generations_done = g + 1;
        if cma {
            if complete.len() < es.mu() {
                // Only cancellation leaves fewer than mu complete; it stops the tune.
                waiting = true;
                break;
            }
            let best: Vec<Vec<f64>> = complete.iter().map(|(_, k)| points[*k].clone()).collect();
            es.tell(&best);
        }
    }
    report.evaluated = report.candidates.iter().filter(|c| c.state == CandidateState::Evaluated).count();
    report.pruned = report.candidates.iter().filter(|c| c.state == CandidateState::Pruned).count();
    report.incumbent = incumbent.as_ref().map(|(_, v)| v.clone());
    report.pareto = pareto(&report.candidates);
    if cancelled {
        next.append.clear();
        next.close = true;
        report.finished = true;
        return (report, next);
    }
    if waiting {
        return (report, next);
    }
    let layout = plan.validation_layout();
    let best = incumbent.as_ref().map(|(_, v)| v.clone());
    let base_values = plan.values(&plan.base_point());
    if total == layout.best_held_out {
        let best_values = best.as_ref().map_or(base_values.clone(), |b| b.values.clone());
        next.append = runs(plan, layout.best_held_out, "best (held out)", &best_values, &plan.held_out);
        next.append.extend(runs(plan, layout.base_held_out, "base (held out)", &base_values, &plan.held_out));
        next.append.extend(runs(plan, layout.base_training, "base", &base_values, &plan.members));
        next.append.extend(runs(plan, layout.best_shifted, "best (shifted)", &best_values, &plan.shifted));
        next.append.extend(runs(plan, layout.base_shifted, "base (shifted)", &base_values, &plan.shifted));
        return (report, next);
    }
    let v = plan.held_out.len();
    let bounds = bounds.unwrap_or(unbounded);
    let best_held_out = evaluate(plan, layout.best_held_out, v, outcomes, &bounds);
    let base_held_out = evaluate(plan, layout.base_held_out, v, outcomes, &bounds);
    let base_training = evaluate(plan, layout.base_training, m, outcomes, &bounds);
    let s = plan.shifted.len();
    let best_shifted = evaluate(plan, layout.best_shifted, s, outcomes, &bounds);
    let base_shifted = evaluate(plan, layout.base_shifted, s, outcomes, &bounds);
    let done = [&best_held_out, &base_held_out, &base_training, &best_shifted, &base_shifted]
        .iter()
        .all(|e| e.pending.is_empty());
    if let Some(best) = best
        && done
    {
        report.validation = Some(ValidationView {
            candidate: best.candidate,
            best_training: best.score,
            best_held_out: if v > 0 { best_held_out.score } else { None },
            base_training: base_training.score,
            base_held_out: if v > 0 { base_held_out.score } else { None },
            cause: if v > 0 { best_held_out.cause.clone() } else { None },
            shifted: plan.spec.validation.as_ref().and_then(|v| v.shifted.as_ref()).filter(|_| s > 0).map(
                |set| ShiftedView {
                    name: set.name.clone(),
                    samples: s,
                    best: best_shifted.objective,
                    base: base_shifted.objective,
                    cause: best_shifted.cause.clone(),
                    base_cause: base_shifted.cause.clone(),
                },
            ),
        });
    }
    if done {
        next.close = true;
        report.finished = true;
    }
    (report, next)
}

/// The runs of `append` that cannot run, and why: their controller's Riccati
/// equation (eq. 22) has no solution.
pub(crate) fn not_runnable(append: &[PlannedRun]) -> Vec<(usize, String)> {
    append
        .iter()
        .filter_map(|run| match &run.spec.controller {
            crate::spec::ControllerSpec::CtcFuzzy(f) => {
                crate::control::fuzzy::check_riccati(f, run.spec.dof())
                    .err()
                    .map(|p| (run.index, format!("{NOT_RUN}{}: {}", p.pointer, p.message)))
            }
            _ => None,
        })
        .collect()
}

/// Generation g's points in [0, 1]^d: CMA-ES's, folded into the ranges, or the search's.
fn points(plan: &TunePlan, es: &CmaEs, g: usize) -> Vec<Vec<f64>> {
    if plan.spec.optimiser.method == Method::CmaEs {
        es.ask().into_iter().map(|x| x.into_iter().map(reflect).collect()).collect()
    } else {
        search_points(plan, g)
    }
}

/// Generation g's runs: each candidate on each member.
fn generation_runs<R: PlanRun>(plan: &TunePlan, g: usize, points: &[Vec<f64>]) -> Vec<R> {
    let start = plan.first_generation() + g * plan.runs_per_generation();
    let m = plan.members.len();
    points
        .iter()
        .enumerate()
        .flat_map(|(k, p)| {
            let who = format!("g{g} c{}", g * plan.population + k);
            runs(plan, start + k * m, &who, &plan.values(p), &plan.members)
        })
        .collect()
}

/// The Pareto set of complete feasible candidates, objective against the `pareto` measure.
fn pareto(candidates: &[CandidateView]) -> Vec<usize> {
    let mut points: Vec<(f64, f64, usize)> =
        candidates.iter().filter_map(|c| Some((c.score?, c.pareto_value?, c.candidate))).collect();
    points.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)).then(a.2.cmp(&b.2)));
    let mut best_second = f64::INFINITY;
    let mut front = Vec::new();
    for (_, second, candidate) in points {
        if second < best_second {
            best_second = second;
            front.push(candidate);
        }
    }
    front
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spec::Limits;
    use crate::tune::columns::without_name;
    use crate::tune::{Aggregate, TuneSpec};

    fn spec(method: &str, prune: bool, over: &str) -> TuneSpec {
        serde_json::from_value(serde_json::json!({
            "parameters": [
                {"pointer": "/controller/kp/0", "low": 1.0, "high": 200.0, "scale": "log"},
                {"pointers": ["/controller/kv/0", "/controller/kv/1"], "low": 1.0, "high": 50.0}
            ],
            "uncertainty": {
                "scenarios": [{"name": "heavy", "patch": {"robot": {"actual": {"m2": 3.0}}}}],
                "monte_carlo": {"samples": 5, "seed": 1, "parameters": [
                    {"pointer": "/robot/actual/m2", "distribution": {"type": "uniform", "low": 1.0, "high": 3.0}}
                ]}
            },
            "objective": {"metric": "rms_error_tail", "over": over},
            "constraints": [{"metric": "max_abs_torque", "over": "max", "at_most": 60.0}],
            "pareto": {"metric": "torque_variation"},
            "optimiser": {"method": method, "population": 6, "budget": {"generations": 12}, "seed": 5},
            "validation": {"samples": 3, "seed": 2},
            "prune": prune
        }))
        .unwrap()
    }

    /// A stand-in for a simulation: metrics from the run's parameter values,
    /// smooth with a minimum at kp = 40, kv = 12, worse for heavier m2.
    fn fake_metrics(run: &PlannedRun) -> Outcome {
        let get = |p: &str| run.parameters.iter().find(|v| v.pointer == p).map(|v| v.value);
        // The reference's runs set no tuned value: they run its gains, 8 and 5.5.
        let kp = get("/controller/kp/0").unwrap_or(8.0);
        let kv = get("/controller/kv/0").unwrap_or(5.5);
        let m2 = get("/robot/actual/m2")
            .unwrap_or(if run.spec.name.as_deref().unwrap_or("").contains("heavy") { 3.0 } else { 2.0 });
        let e = (kp.ln() - 40f64.ln()).powi(2) + 0.01 * (kv - 12.0).powi(2) + 0.05 * m2;
        let torque = 20.0 + kp * 0.2 + m2;
        if kp > 190.0 {
            return Outcome::Failed("diverged".into());
        }
        let z = vec![0.0, 0.0];
        let metrics = Metrics {
            rms_error: z.clone(),
            rms_error_tail: vec![e, e * 0.5],
            max_abs_error: z.clone(),
            max_abs_error_tail: z.clone(),
            iae: z.clone(),
            ise: z.clone(),
            itae: z.clone(),
            final_abs_error: z.clone(),
            settling_time: vec![Some(1.0), Some(1.0)],
            rms_torque: z.clone(),
            max_abs_torque: vec![torque, torque * 0.5],
            torque_variation: vec![kp + kv, 0.0],
            control_energy: z,
        };
        Outcome::Completed(Box::new(metrics))
    }

    /// Runs a tune to its end, finishing runs in an order drawn from `order_seed`
    /// (a few at a time, as workers would), applying prunes as they come.
    fn run_to_end(spec: &TuneSpec, order_seed: u64) -> (TuneReport, usize) {
        let (report, planned, _) = planned_to_end(spec, order_seed);
        (report, planned.len())
    }

    /// [`run_to_end`], with every run it planned, in full and as rows ([`replay_as`]).
    fn planned_to_end(spec: &TuneSpec, order_seed: u64) -> (TuneReport, Vec<PlannedRun>, Vec<RowRun>) {
        use rand::SeedableRng;
        let plan = TunePlan::new(spec, &Limits::default(), 100_000).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(order_seed);
        let mut planned: Vec<PlannedRun> = Vec::new();
        let mut rows: Vec<RowRun> = Vec::new();
        let mut outcomes: Vec<Option<Outcome>> = Vec::new();
        for _ in 0..100_000 {
            let (report, next) = replay(&plan, &outcomes, false);
            let (same, as_rows) = replay_as::<RowRun>(&plan, &outcomes, false);
            assert_eq!(same, report, "the report does not depend on how runs are planned");
            assert_eq!((&as_rows.prune, as_rows.close), (&next.prune, next.close));
            assert_eq!(
                as_rows.append.iter().map(|r| r.index).collect::<Vec<_>>(),
                next.append.iter().map(|r| r.index).collect::<Vec<_>>()
            );
            rows.extend(as_rows.append);
            let pruned = !next.prune.is_empty();
            for i in next.prune {
                if outcomes[i].is_none() {
                    outcomes[i] = Some(Outcome::Pruned);
                }
            }
            assert!(next.append.iter().enumerate().all(|(k, r)| r.index == planned.len() + k));
            outcomes.extend(next.append.iter().map(|_| None));
            for (i, why) in &next.not_run {
                outcomes[*i] = Some(Outcome::Failed(why.clone()));
            }
            planned.extend(next.append);
            if next.close {
                return (report, planned, rows);
            }
            let open: Vec<usize> = (0..outcomes.len()).filter(|i| outcomes[*i].is_none()).collect();
            if pruned && open.is_empty() {
                continue;
            }
            assert!(!open.is_empty(), "a tune that waits has runs to wait for");
            // Finish one to three of the unfinished runs, in random order.
            for _ in 0..rand::RngExt::random_range(&mut rng, 1..4usize) {
                let open: Vec<usize> = (0..outcomes.len()).filter(|i| outcomes[*i].is_none()).collect();
                if let Some(&i) = open.get(rand::RngExt::random_range(&mut rng, 0..open.len().max(1))) {
                    outcomes[i] = Some(fake_metrics(&planned[i]));
                }
            }
        }
        panic!("the tune did not end");
    }

    /// Every run of a tune with scenarios, samples, a reference, a held-out and a shifted set,
    /// written as a study's row and read back, is the spec the tune planned (but for its name).
    #[test]
    fn a_tunes_runs_as_study_rows_give_back_the_specs_it_planned() {
        let mut tune = spec("cma_es", false, "p95");
        tune.reference = Some(
            serde_json::from_value(serde_json::json!({"controller": {
            "type": "ctc", "kp": [8.0, 8.0], "kv": [5.5, 5.5]}}))
            .unwrap(),
        );
        let set = serde_json::json!({"name": "heavier", "samples": 2, "parameters": [
            {"pointer": "/robot/actual/m2", "distribution": {"type": "uniform", "low": 4.0, "high": 6.0}}]});
        tune.validation.as_mut().unwrap().shifted = Some(serde_json::from_value(set).unwrap());
        tune.optimiser.budget.generations = Some(2);
        let plan = TunePlan::new(&tune, &Limits::default(), 100_000).unwrap();
        let (_, planned, rows) = planned_to_end(&tune, 7);
        assert_eq!(planned.len(), plan.validation_layout().end);
        let (columns, at) = plan.study_columns();
        assert_eq!(columns.bases.len(), 4, "the base and the scenario, each also with the reference");
        let mut specs = columns.specs().unwrap();
        for (run, as_row) in planned.iter().zip(&rows) {
            let row = at.row(&plan, as_row);
            assert_eq!(row.len(), columns.width());
            let spec = specs.spec(&row).unwrap();
            assert_eq!(
                without_name(&spec),
                without_name(&run.spec),
                "run {}: {}",
                run.index,
                run.spec.name.as_deref().unwrap()
            );
        }
        let reference = at.row(&plan, &rows[0]);
        let tuned = columns.columns.iter().position(|c| c[0] == "/controller/kp/0").unwrap();
        assert!(reference[1 + tuned].is_nan(), "a reference run sets no tuned value");
    }

    /// A shifted held-out set of its own distributions (heavier forearms than any training
    /// draw): the best and the base are judged there too, after the other validation runs.
    #[test]
    fn a_shifted_set_judges_the_best_and_the_base_on_distributions_of_its_own() {
        let mut shifted = spec("cma_es", true, "p95");
        let set = serde_json::json!({"name": "forearm 4 to 6 kg", "samples": 4, "parameters": [
            {"pointer": "/robot/actual/m2", "distribution": {"type": "uniform", "low": 4.0, "high": 6.0}}]});
        shifted.validation.as_mut().unwrap().shifted = Some(serde_json::from_value(set).unwrap());
        let plain_plan = TunePlan::new(&spec("cma_es", true, "p95"), &Limits::default(), 100_000).unwrap();
        let plan = TunePlan::new(&shifted, &Limits::default(), 100_000).unwrap();
        let layout = plan.validation_layout();
        assert_eq!(layout.end, plain_plan.validation_layout().end + 2 * 4, "two passes over four draws");
        assert_eq!(layout.best_shifted, plain_plan.validation_layout().end, "after the other runs");
        let m2: Vec<f64> = plan.shifted.iter().map(|m| m.drawn[0].value).collect();
        assert!(m2.iter().all(|m| (4.0..=6.0).contains(m)), "{m2:?}");
        let (report, runs) = run_to_end(&shifted, 4);
        assert_eq!(runs, layout.end);
        let v = report.validation.unwrap();
        let set = v.shifted.unwrap();
        assert_eq!((set.name.as_str(), set.samples), ("forearm 4 to 6 kg", 4));
        let (best, base) = (set.best.unwrap(), set.base.unwrap());
        assert!(best < base, "the tuned gains are better there too: {best} vs {base}");
        assert!(best > v.best_held_out.unwrap(), "heavier forearms track worse: {best}");

        let mut bad = shifted.clone();
        let set = bad.validation.as_mut().unwrap().shifted.as_mut().unwrap();
        set.parameters[0].pointer = "/robot/actual/m3".into();
        set.samples = Some(0);
        let problems = TunePlan::new(&bad, &Limits::default(), 100_000).unwrap_err();
        let pointers: Vec<&str> = problems.iter().map(|p| p.pointer.as_str()).collect();
        assert!(pointers.contains(&"/validation/shifted/samples"), "{pointers:?}");
        assert!(pointers.contains(&"/validation/shifted/parameters/0/pointer"), "{pointers:?}");
    }

    #[test]
    fn cma_es_finds_the_minimum_and_pruning_never_changes_the_result() {
        for over in ["max", "p95", "mean"] {
            let (plain, runs_plain) = run_to_end(&spec("cma_es", false, over), 1);
            let (pruned, runs_pruned) = run_to_end(&spec("cma_es", true, over), 2);
            let (pruned_again, _) = run_to_end(&spec("cma_es", true, over), 3);
            assert_eq!(runs_plain, runs_pruned, "{over}: the same runs are planned");
            let best = plain.incumbent.clone().unwrap();
            assert_eq!(pruned.incumbent.as_ref().unwrap().values, best.values, "{over}");
            assert_eq!(pruned_again.incumbent.as_ref().unwrap().values, best.values, "{over}");
            assert_eq!(
                plain.history.iter().map(|h| h.step_size).collect::<Vec<_>>(),
                pruned.history.iter().map(|h| h.step_size).collect::<Vec<_>>(),
                "{over}: the same CMA-ES path"
            );
            assert_eq!(plain.runs_saved_by_pruning, 0);
            assert!(pruned.runs_saved_by_pruning > 0, "{over}: pruning saved nothing");
            assert_eq!(plain.validation, pruned.validation, "{over}");
            assert_eq!(plain.pareto, pruned.pareto, "{over}: pruning changed the Pareto set");
            assert_eq!(plain.pareto, pruned_again.pareto, "{over}");
            // The minimum is at kp = 40, kv = 12 (within the torque bound).
            assert!((best.values[0] / 40.0 - 1.0).abs() < 0.05, "{over}: kp {}", best.values[0]);
            assert!((best.values[1] - 12.0).abs() < 1.5, "{over}: kv {}", best.values[1]);
            let v = plain.validation.unwrap();
            assert!(v.best_held_out.unwrap() < v.base_held_out.unwrap());
            assert!(plain.finished);
            assert!(!plain.pareto.is_empty() && plain.pareto.contains(&best.candidate));
        }
    }

    #[test]
    fn search_baselines_keep_their_best_under_pruning() {
        for method in ["sobol", "random"] {
            let (plain, _) = run_to_end(&spec(method, false, "max"), 4);
            let (pruned, _) = run_to_end(&spec(method, true, "max"), 5);
            assert_eq!(
                plain.incumbent.as_ref().unwrap().values,
                pruned.incumbent.as_ref().unwrap().values,
                "{method}"
            );
            assert!(pruned.runs_saved_by_pruning > 0, "{method}");
            assert!(plain.history.iter().all(|h| h.step_size.is_none()));
        }
    }

    #[test]
    fn a_failed_run_makes_its_candidate_infeasible_without_a_nan() {
        let (report, _) = run_to_end(&spec("sobol", false, "mean"), 6);
        let infeasible: Vec<&CandidateView> = report
            .candidates
            .iter()
            .filter(|c| c.state == CandidateState::Evaluated && !c.feasible)
            .collect();
        assert!(!infeasible.is_empty(), "kp above 190 diverges or breaks the torque bound");
        for c in infeasible {
            assert!(c.score.is_none() && c.cause.is_some(), "{c:?}");
        }
        let json = serde_json::to_string(&report).unwrap();
        assert!(!json.contains("NaN") && !json.contains("inf"));
    }

    #[test]
    fn a_reference_runs_first_and_bounds_constraints_relative_to_it() {
        let mut with_reference = spec("cma_es", true, "max");
        with_reference.reference = Some(crate::tune::Reference {
            controller: serde_json::from_value(
                serde_json::json!({"type": "ctc", "kp": [8.0, 8.0], "kv": [5.5, 5.5]}),
            )
            .unwrap(),
        });
        with_reference.constraints[0].at_most = None;
        with_reference.constraints[0].at_most_times_reference = Some(1.5);
        let plan = TunePlan::new(&with_reference, &Limits::default(), 100_000).unwrap();
        let (_, first) = replay(&plan, &[], false);
        assert_eq!(first.append.len(), plan.members.len() + plan.runs_per_generation());
        assert!(
            first.append[..plan.members.len()].iter().all(|r| r
                .spec
                .name
                .as_deref()
                .unwrap()
                .starts_with("reference"))
        );
        let (report, _) = run_to_end(&with_reference, 9);
        let reference = report.reference.unwrap();
        // The stand-in's torque with the reference's kp (8) is 20 + 1.6 + m2, 24.6 on the heaviest member (m2 = 3).
        let measured = reference.constraints[0].unwrap();
        assert!((measured - 24.6).abs() < 1e-9, "{measured}");
        assert!((reference.bounds[0] - 1.5 * measured).abs() < 1e-9);
        let best = report.incumbent.unwrap();
        assert!(best.constraints[0].unwrap() <= reference.bounds[0]);
        // 1.5 x 24.6 = 36.9 allows kp up to (36.9 - 23) / 0.2 = 69.5: every candidate above it is infeasible.
        assert!(best.values[0] < 69.5, "{:?}", best.values);
        let evaluated = report.candidates.iter().filter(|c| c.state == CandidateState::Evaluated);
        let above: Vec<&CandidateView> =
            evaluated.filter(|c| c.values[0] > 69.6 && c.values[0] < 190.0).collect();
        assert!(!above.is_empty(), "no candidate tried a kp the bound forbids");
        for c in above {
            assert!(!c.feasible && c.cause.as_deref().unwrap().contains("constraint 0"), "{c:?}");
        }
    }

    #[test]
    fn aggregates_are_as_documented() {
        let v: Vec<Option<f64>> = (1..=20).map(|k| Some(k as f64)).collect();
        assert_eq!(aggregate(Aggregate::Mean, &v), 10.5);
        assert_eq!(aggregate(Aggregate::Max, &v), 20.0);
        assert_eq!(aggregate(Aggregate::P95, &v), 19.0);
        assert_eq!(aggregate(Aggregate::Cvar(0.9), &v), 19.5);
        assert_eq!(aggregate(Aggregate::Max, &[Some(1.0), None]), 1.0, "unknown members count as 0");
    }
}
