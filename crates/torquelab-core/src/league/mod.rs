//! Leagues: controllers against scenarios, fair by construction. Every cell
//! (a controller on a scenario) is tuned ([`crate::tune`]) with the same
//! objective, constraints, optimiser and budget, over the scenario's training
//! members, once per optimiser seed ([`LeagueSpec::seeds`]), and is judged on the
//! same held-out samples: its score is the median of its seeds' held-out scores,
//! stated with their range, and a cell whose tunes were still improving is flagged.
//! A league's runs are its tunes one after another (scenario-major, then entrant,
//! then seed), each at a fixed offset, so the whole league is replayed from its
//! stored outcomes like a single tune.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::spec::{ControllerSpec, Limits, Problem};
use crate::sweep::PlannedRun;
use crate::tune::columns::{StudyColumnsBuilder, TuneColumns};
use crate::tune::study::{Next, Outcome, PlanRun, RowRun, TuneReport, replay_as as replay_tune_as};
use crate::tune::{
    Constraint, Measure, Optimiser, TuneParameter, TunePlan, TuneSpec, Uncertainty, Validation,
};

/// A league request (`"kind": "league"`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct LeagueSpec {
    /// The entrants: each a controller with the gains it starts from and the
    /// parameters its tune may move. All are written for the scenarios' joint count.
    pub controllers: Vec<Entrant>,
    /// The scenarios: each an arm, a trajectory and an uncertainty set.
    pub scenarios: Vec<Arena>,
    /// What every cell's tune minimises (and the league ranks by, on held-out samples).
    pub objective: Measure,
    /// Constraints every cell's tune must meet.
    #[serde(default)]
    pub constraints: Vec<Constraint>,
    /// The one optimiser and budget of every cell.
    #[serde(default)]
    pub optimiser: Optimiser,
    /// How many times each cell is tuned, with optimiser seeds `optimiser.seed`,
    /// `optimiser.seed + 1`, ...: a cell's score is the median of its tunes' held-out scores,
    /// given with their range (at small budgets the seed alone moves a score several-fold).
    /// Default 3.
    #[serde(default = "default_seeds")]
    #[cfg_attr(feature = "openapi", schema(minimum = 1, maximum = 16))]
    pub seeds: usize,
    /// The held-out samples every tuned controller is judged on (fresh draws of each
    /// scenario's Monte Carlo parameters, the same for every controller).
    pub validation: Validation,
    /// Prune hopeless candidates (exact; see the tune). Default true.
    #[serde(default = "default_true")]
    pub prune: bool,
    /// A name for the league.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// Labels (key = value).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub labels: BTreeMap<String, String>,
}

fn default_true() -> bool {
    true
}

fn default_seeds() -> usize {
    3
}

/// Most optimiser seeds per cell.
pub const MAX_SEEDS: usize = 16;

/// A tune counts as converged when its incumbent improved by less than this fraction over its
/// last quarter of generations (at least its last one).
pub const CONVERGED_IMPROVEMENT: f64 = 0.01;

/// One controller of a league.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct Entrant {
    /// Its name in the tables (unique in the league).
    pub name: String,
    /// The controller with its starting gains (per joint, for the arms they fit).
    pub controller: ControllerSpec,
    /// What its tune moves: pointers into the run spec (`/controller/kp/0`) and ranges.
    pub parameters: Vec<TuneParameter>,
    /// The same method written for arms of other joint counts (gains are per
    /// joint): on a scenario whose arm has `joints` joints, its controller and
    /// parameters replace the two above.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub for_arms: Vec<ForArm>,
}

/// An entrant written for arms of one joint count.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct ForArm {
    /// The joint count it is for.
    #[cfg_attr(feature = "openapi", schema(minimum = 1))]
    pub joints: usize,
    /// The controller with its starting gains for such arms.
    pub controller: ControllerSpec,
    /// What its tune moves on such arms.
    pub parameters: Vec<TuneParameter>,
}

impl Entrant {
    /// The controller and parameters for an arm of `n` joints, and which of
    /// `for_arms` they come from (None: the entrant's own).
    pub fn for_joints(&self, n: usize) -> (&ControllerSpec, &[TuneParameter], Option<usize>) {
        match self.for_arms.iter().position(|a| a.joints == n) {
            Some(k) => (&self.for_arms[k].controller, &self.for_arms[k].parameters, Some(k)),
            None => (&self.controller, &self.parameters, None),
        }
    }
}

/// One scenario of a league.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct Arena {
    /// Its name in the tables (unique in the league).
    pub name: String,
    /// The run: arm, trajectory, disturbances, settings (its controller is each entrant's).
    pub base: crate::spec::SimulationSpec,
    /// What is not known: scenarios as merge patches and Monte Carlo samples, as in a tune.
    pub uncertainty: Uncertainty,
}

/// One of a cell's tunes: an entrant tuned on a scenario with one optimiser seed, at its place
/// in the league's runs.
#[derive(Debug, Clone)]
pub struct Cell {
    /// Index of the entrant.
    pub controller: usize,
    /// Index of the scenario.
    pub scenario: usize,
    /// Which of the cell's tunes (its optimiser seed is `optimiser.seed + repeat`).
    pub repeat: usize,
    /// The tune.
    pub plan: TunePlan,
    /// The league's index of the tune's run 0.
    pub first_run: usize,
}

impl Cell {
    /// The league's runs of this cell: [first_run, end).
    pub fn end(&self) -> usize {
        self.first_run + self.plan.validation_layout().end
    }
}

/// A validated league, its cells planned.
#[derive(Debug, Clone)]
pub struct LeaguePlan {
    /// The request.
    pub spec: LeagueSpec,
    /// The tunes, scenario-major, then entrant, then seed: scenario 0's first entrant's
    /// `seeds` tunes, its second entrant's, ..., then scenario 1's.
    pub cells: Vec<Cell>,
}

impl LeaguePlan {
    /// Its cells' runs as one study's columns (bases and columns shared where cells share
    /// them), and where each cell's runs go in them.
    pub fn study_columns(&self) -> (crate::sweep::StudyColumns, Vec<TuneColumns>) {
        let mut study = StudyColumnsBuilder::default();
        let cells: Vec<TuneColumns> = self.cells.iter().map(|c| c.plan.columns_in(&mut study)).collect();
        let columns = study.finish();
        let cells = cells.into_iter().map(|c| c.within(&columns)).collect();
        (columns, cells)
    }

    /// The row of the league's run `run` ([`TuneColumns::row`] of its cell's tune).
    pub fn row(&self, cells: &[TuneColumns], run: &RowRun) -> Vec<f64> {
        let cell = self.cells.partition_point(|c| c.end() <= run.index).min(self.cells.len() - 1);
        let c = &self.cells[cell];
        cells[cell].row(&c.plan, &RowRun { index: run.index - c.first_run, tuned: run.tuned.clone() })
    }
}

/// Where a league's tune problem belongs in the league request: the cell of
/// entrant `controller` (its `for_arms[arm]` when given) on `scenario`.
fn repoint(problem: Problem, controller: usize, arm: Option<usize>, scenario: usize) -> Problem {
    let p = problem.pointer.as_str();
    let entrant = match arm {
        Some(k) => format!("/controllers/{controller}/for_arms/{k}"),
        None => format!("/controllers/{controller}"),
    };
    let pointer = if let Some(rest) = p.strip_prefix("/base/controller") {
        format!("{entrant}/controller{rest}")
    } else if let Some(rest) = p.strip_prefix("/base") {
        format!("/scenarios/{scenario}/base{rest}")
    } else if let Some(rest) = p.strip_prefix("/uncertainty") {
        format!("/scenarios/{scenario}/uncertainty{rest}")
    } else if let Some(rest) = p.strip_prefix("/parameters") {
        format!("{entrant}/parameters{rest}")
    } else {
        p.to_string()
    };
    Problem::new(pointer, problem.message)
}

impl LeagueSpec {
    /// The tune of `controller` on `scenario` (the entrant as written for the scenario's arm)
    /// with the cell's `repeat`-th optimiser seed.
    pub fn cell_tune(&self, controller: usize, scenario: usize, repeat: usize) -> TuneSpec {
        let (entrant, arena) = (&self.controllers[controller], &self.scenarios[scenario]);
        let (controller_spec, parameters, _) = entrant.for_joints(arena.base.dof());
        let mut base = arena.base.clone();
        base.controller = controller_spec.clone();
        base.name = Some(format!("{} on {}", entrant.name, arena.name));
        TuneSpec {
            base,
            parameters: parameters.to_vec(),
            uncertainty: arena.uncertainty.clone(),
            objective: self.objective.clone(),
            constraints: self.constraints.clone(),
            optimiser: Optimiser {
                seed: self.optimiser.seed.wrapping_add(repeat as u64),
                ..self.optimiser.clone()
            },
            reference: None,
            validation: Some(self.validation.clone()),
            pareto: None,
            prune: self.prune,
            name: None,
            labels: BTreeMap::new(),
        }
    }
}

/// Most cells of one league.
pub const MAX_CELLS: usize = 256;

impl LeaguePlan {
    /// Validates a league and plans its cells: every problem at once, each at its
    /// pointer in the league request (a problem shared by several cells once).
    pub fn new(spec: &LeagueSpec, limits: &Limits, max_runs: usize) -> Result<Self, Vec<Problem>> {
        crate::spec::check_tags("", spec.name.as_deref(), &spec.labels)?;
        let mut problems = Vec::new();
        names(&mut problems, "/controllers", spec.controllers.iter().map(|c| c.name.as_str()));
        names(&mut problems, "/scenarios", spec.scenarios.iter().map(|s| s.name.as_str()));
        let cells = spec.controllers.len().saturating_mul(spec.scenarios.len());
        if cells > MAX_CELLS {
            problems
                .push(Problem::new("/controllers", format!("{cells} cells exceed the limit of {MAX_CELLS}")));
        }
        if !(1..=MAX_SEEDS).contains(&spec.seeds) {
            problems.push(Problem::new(
                "/seeds",
                format!("a cell is tuned with 1 to {MAX_SEEDS} optimiser seeds, got {}", spec.seeds),
            ));
        }
        if !problems.is_empty() {
            return Err(problems);
        }
        for (c, entrant) in spec.controllers.iter().enumerate() {
            let mut seen = std::collections::HashSet::new();
            for (k, arm) in entrant.for_arms.iter().enumerate() {
                if arm.joints == 0 || !seen.insert(arm.joints) {
                    problems.push(Problem::new(
                        format!("/controllers/{c}/for_arms/{k}/joints"),
                        format!(
                            "{} joints: each entry is for a different joint count, at least 1",
                            arm.joints
                        ),
                    ));
                }
            }
        }
        if !problems.is_empty() {
            return Err(problems);
        }
        let joints: Vec<usize> = spec.scenarios.iter().map(|s| s.base.dof()).collect();
        let mut planned = Vec::new();
        let mut first_run = 0usize;
        for scenario in 0..spec.scenarios.len() {
            for controller in 0..spec.controllers.len() {
                let (_, _, arm) = spec.controllers[controller].for_joints(joints[scenario]);
                for repeat in 0..spec.seeds {
                    match TunePlan::new(&spec.cell_tune(controller, scenario, repeat), limits, max_runs) {
                        Ok(plan) => {
                            let cell = Cell { controller, scenario, repeat, plan, first_run };
                            first_run = cell.end();
                            planned.push(cell);
                        }
                        Err(found) => {
                            for p in found.into_iter().map(|p| repoint(p, controller, arm, scenario)) {
                                if !problems.contains(&p) {
                                    problems.push(p);
                                }
                            }
                            // The seed changes no problem: its other tunes would repeat them.
                            break;
                        }
                    }
                }
            }
        }
        if problems.is_empty() && first_run > max_runs {
            problems.push(Problem::new(
                "/optimiser/budget",
                format!(
                    "{} tunes ({} seeds per cell) of {} runs on average are {first_run} runs: over the limit of \
                     {max_runs} runs per job",
                    planned.len(),
                    spec.seeds,
                    first_run / planned.len().max(1)
                ),
            ));
        }
        if problems.is_empty() { Ok(Self { spec: spec.clone(), cells: planned }) } else { Err(problems) }
    }

    /// Every run the league will have.
    pub fn total(&self) -> usize {
        self.cells.last().map_or(0, Cell::end)
    }

    /// Predicted CPU-seconds of all its runs: the sum over its cells' tunes.
    pub fn estimated_cpu_s(&self) -> f64 {
        self.cells.iter().map(|c| c.plan.estimated_cpu_s()).sum()
    }
}

fn names<'a>(problems: &mut Vec<Problem>, at: &str, names: impl Iterator<Item = &'a str>) {
    let mut seen = std::collections::HashSet::new();
    let mut any = false;
    for (i, name) in names.enumerate() {
        any = true;
        if name.trim().is_empty() {
            problems.push(Problem::new(format!("{at}/{i}/name"), "a name is needed"));
        } else if !seen.insert(name) {
            problems.push(Problem::new(format!("{at}/{i}/name"), format!("{name:?} is used twice")));
        }
    }
    if !any {
        problems.push(Problem::new(at, "a league needs at least one"));
    }
}

/// Order statistics of one metric over the held-out samples.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Spread {
    /// Median over the samples that completed.
    pub p50: Option<f64>,
    /// 95th percentile (nearest rank) over the samples that completed.
    pub p95: Option<f64>,
}

/// A cell as judged on the held-out samples: the ranking score is the median of its tunes'
/// (one per optimiser seed) held-out scores; the spreads, the runs and the tuned values are
/// those of the tune of median score (the lower median for an even count).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Judged {
    /// The median over the cell's tunes of the tuned controller's objective on the held-out
    /// samples (a tune infeasible there counted as worse than any score): the ranking score;
    /// null when the median tune is infeasible there (see `cause`).
    pub score: Option<f64>,
    /// The lowest and highest held-out score of the cell's tunes that have one: how far the
    /// optimiser's seed alone moves the score.
    pub score_range: Option<[f64; 2]>,
    /// The significant figures of `score` its range supports: the figure at which the range
    /// starts to show is the last one (6 when the tunes agree; 3 with fewer than two scores).
    pub significant_digits: usize,
    /// The cell's tunes infeasible on the held-out samples.
    pub infeasible_tunes: usize,
    /// True when every tune of the cell had converged: its incumbent improved by less than 1%
    /// over its last quarter of generations (at least its last one). False flags a budget too
    /// small to trust the ranking.
    pub converged: bool,
    /// Why the median tune has no score on the held-out samples (a constraint broken, runs failed).
    pub cause: Option<String>,
    /// Tail RMS error, the worst joint of each sample, rad.
    pub rms_error_tail: Spread,
    /// Largest absolute error over the tail window, the worst joint of each sample, rad.
    pub max_abs_error_tail: Spread,
    /// Torque variation, summed over joints, N m.
    pub torque_variation: Spread,
    /// Control energy, summed over joints.
    pub control_energy: Spread,
    /// Held-out samples that diverged or failed.
    pub diverged: usize,
    /// Held-out samples.
    pub samples: usize,
    /// Its held-out run of median score (to open in the Run view), league index.
    pub median_run: Option<usize>,
}

/// One of a cell's tunes (one optimiser seed).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct SeedTune {
    /// Its optimiser seed.
    pub seed: u64,
    /// The league index of its first run, and one past its last.
    pub runs: [usize; 2],
    /// pending (not started), tuning, or done.
    pub state: String,
    /// Its best candidate's objective on the training set.
    pub training: Option<f64>,
    /// Its best candidate's objective on the held-out samples (null when infeasible there or
    /// not yet judged).
    pub held_out: Option<f64>,
    /// Whether its incumbent had stopped improving (see `Judged::converged`); null until done.
    pub converged: Option<bool>,
    /// The tuned values by parameter, when one is feasible.
    pub tuned: Option<BTreeMap<String, f64>>,
}

/// One cell of the report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct CellView {
    /// The entrant's name.
    pub controller: String,
    /// The scenario's name.
    pub scenario: String,
    /// The league index of the cell's first run, and one past its last.
    pub runs: [usize; 2],
    /// pending (not started), tuning, or done.
    pub state: String,
    /// The tuned values by parameter (its pointer, or its tied pointers) of the tune of median
    /// held-out score once the cell is done (before: of its latest tune), when one is feasible.
    pub tuned: Option<BTreeMap<String, f64>>,
    /// Its tunes, one per optimiser seed.
    pub seeds: Vec<SeedTune>,
    /// The judgement on the held-out samples, once the cell is done.
    pub judged: Option<Judged>,
    /// Rank within the scenario (1 = best score), once every cell of it is done.
    pub rank: Option<usize>,
}

/// An entrant's standing over all scenarios.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Standing {
    /// The entrant's name.
    pub controller: String,
    /// Mean of its ranks over the scenarios (lower is better).
    pub mean_rank: f64,
    /// Scenarios it won.
    pub wins: usize,
}

/// Where a league is and what it found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct LeagueReport {
    /// Every cell, scenario-major.
    pub cells: Vec<CellView>,
    /// The overall ranking, best first, once every cell is done.
    pub standings: Vec<Standing>,
    /// No run will be added.
    pub finished: bool,
}

fn spread(mut values: Vec<f64>) -> Spread {
    values.sort_by(f64::total_cmp);
    let rank = |p: f64| values.get(((p * values.len() as f64).ceil() as usize).saturating_sub(1)).copied();
    Spread { p50: rank(0.5), p95: rank(0.95) }
}

/// The held-out judgement of a finished cell, from its runs' outcomes.
fn judge(cell: &Cell, tune: &TuneReport, outcomes: &[Option<Outcome>]) -> Judged {
    let layout = cell.plan.validation_layout();
    let held_out = &outcomes[layout.best_held_out..layout.base_held_out.min(outcomes.len())];
    let metrics: Vec<(usize, &crate::sim::Metrics)> = held_out
        .iter()
        .enumerate()
        .filter_map(|(k, o)| match o {
            Some(Outcome::Completed(m)) => Some((k, m.as_ref())),
            _ => None,
        })
        .collect();
    let worst = |v: &[f64]| v.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    let sum = |v: &[f64]| v.iter().sum::<f64>();
    let of = |f: &dyn Fn(&crate::sim::Metrics) -> f64| spread(metrics.iter().map(|(_, m)| f(m)).collect());
    let tail = |m: &crate::sim::Metrics| worst(&m.rms_error_tail);
    let mut by_tail: Vec<(usize, f64)> = metrics.iter().map(|(k, m)| (*k, tail(m))).collect();
    by_tail.sort_by(|a, b| a.1.total_cmp(&b.1));
    Judged {
        score: tune.validation.as_ref().and_then(|v| v.best_held_out),
        score_range: None,
        significant_digits: MAX_DIGITS,
        infeasible_tunes: 0,
        converged: false,
        cause: tune.validation.as_ref().and_then(|v| v.cause.clone()),
        rms_error_tail: of(&tail),
        max_abs_error_tail: of(&|m| worst(&m.max_abs_error_tail)),
        torque_variation: of(&|m| sum(&m.torque_variation)),
        control_energy: of(&|m| sum(&m.control_energy)),
        diverged: held_out.len() - metrics.len(),
        samples: held_out.len(),
        median_run: by_tail
            .get(by_tail.len().saturating_sub(1) / 2)
            .map(|(k, _)| cell.first_run + layout.best_held_out + k),
    }
}

/// From the outcomes of a league's runs so far (`outcomes[i]` of run i, None while
/// unfinished), its report and its next step: the first unfinished tune's next
/// step, at its place in the league; the league closes with its last tune.
pub fn replay(plan: &LeaguePlan, outcomes: &[Option<Outcome>], cancelled: bool) -> (LeagueReport, Next) {
    let (report, mut next) = replay_as::<PlannedRun>(plan, outcomes, cancelled);
    next.not_run = crate::tune::study::not_runnable(&next.append);
    (report, next)
}

/// [`replay`], its next runs planned as `R` ([`crate::tune::study::replay_as`]).
pub fn replay_as<R: PlanRun>(
    plan: &LeaguePlan,
    outcomes: &[Option<Outcome>],
    cancelled: bool,
) -> (LeagueReport, Next<R>) {
    let mut next = Next::<R> { close: true, ..Next::default() };
    let mut views = Vec::new();
    let mut active = false;
    for tunes in plan.cells.chunk_by(|a, b| (a.scenario, a.controller) == (b.scenario, b.controller)) {
        let first = &tunes[0];
        let (entrant, arena) =
            (&plan.spec.controllers[first.controller], &plan.spec.scenarios[first.scenario]);
        let mut seeds = Vec::new();
        let mut judged = Vec::new();
        for cell in tunes {
            let mut seed = SeedTune {
                seed: cell.plan.spec.optimiser.seed,
                runs: [cell.first_run, cell.end()],
                state: "pending".into(),
                training: None,
                held_out: None,
                converged: None,
                tuned: None,
            };
            if !active {
                let mine = &outcomes[cell.first_run.min(outcomes.len())..cell.end().min(outcomes.len())];
                let (report, step) = replay_tune_as::<R>(&cell.plan, mine, cancelled);
                seed.tuned = report.incumbent.as_ref().filter(|b| b.feasible).map(|b| {
                    cell.plan.dimensions.iter().map(|d| d.label()).zip(b.values.iter().copied()).collect()
                });
                seed.training = report.incumbent.as_ref().and_then(|b| b.score);
                if step.close && mine.iter().all(Option::is_some) {
                    seed.state = "done".into();
                    seed.converged = Some(converged(&report));
                    let verdict = judge(cell, &report, mine);
                    seed.held_out = verdict.score;
                    judged.push(verdict);
                } else {
                    seed.state = "tuning".into();
                    active = true;
                    next = step.shifted(cell.first_run);
                }
            }
            seeds.push(seed);
        }
        let state = if judged.len() == tunes.len() {
            "done"
        } else if seeds.iter().any(|s| s.state != "pending") {
            "tuning"
        } else {
            "pending"
        };
        let median = (judged.len() == tunes.len()).then(|| median_tune(&judged));
        let tuned = match median {
            Some(k) => seeds[k].tuned.clone(),
            None => seeds.iter().rev().find_map(|s| s.tuned.clone()),
        };
        views.push(CellView {
            controller: entrant.name.clone(),
            scenario: arena.name.clone(),
            runs: [first.first_run, tunes[tunes.len() - 1].end()],
            state: state.into(),
            tuned,
            judged: median.map(|k| over_seeds(judged.swap_remove(k), &seeds)),
            rank: None,
            seeds,
        });
    }
    let standings = rank(plan, &mut views);
    let finished = next.close;
    (LeagueReport { cells: views, standings, finished }, next)
}

/// The index of the tune of median held-out score (the lower median; a tune with no score
/// counts as worse than any, ties by seed order).
fn median_tune(judged: &[Judged]) -> usize {
    let mut order: Vec<usize> = (0..judged.len()).collect();
    order.sort_by(|&a, &b| {
        let key = |k: usize| judged[k].score.unwrap_or(f64::INFINITY);
        key(a).total_cmp(&key(b)).then(a.cmp(&b))
    });
    order[(order.len() - 1) / 2]
}

/// The median tune's judgement as the cell's: with the range of its seeds' scores, the
/// figures that range supports, and whether every seed converged.
fn over_seeds(median: Judged, seeds: &[SeedTune]) -> Judged {
    let scores: Vec<f64> = seeds.iter().filter_map(|s| s.held_out).collect();
    let score_range = (!scores.is_empty()).then(|| {
        [
            scores.iter().copied().fold(f64::INFINITY, f64::min),
            scores.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        ]
    });
    let significant_digits = match median.score {
        Some(m) if scores.len() >= 2 => supported_digits(m, score_range),
        _ => DIGITS_WITHOUT_SPREAD,
    };
    Judged {
        significant_digits,
        score_range,
        infeasible_tunes: seeds.len() - scores.len(),
        converged: seeds.iter().all(|s| s.converged == Some(true)),
        ..median
    }
}

/// The most significant figures a league prints.
pub const MAX_DIGITS: usize = 6;
/// The figures a league prints of a cell with fewer than two scored tunes (no spread to go by).
pub const DIGITS_WITHOUT_SPREAD: usize = 3;

/// The significant figures of `value` that a spread over `range` supports: the figure at which
/// the range's width shows is the last one printed (so 0.01234 over [0.0110, 0.0140] is 0.012);
/// [`MAX_DIGITS`] when the range has no width.
pub fn supported_digits(value: f64, range: Option<[f64; 2]>) -> usize {
    let width = range.map_or(0.0, |[low, high]| high - low);
    if !(width > 0.0 && width.is_finite() && value != 0.0 && value.is_finite()) {
        return MAX_DIGITS;
    }
    let digits = value.abs().log10().floor() - width.log10().floor() + 1.0;
    digits.clamp(1.0, MAX_DIGITS as f64) as usize
}

/// `value` to `digits` significant figures, in plain notation where that is short (0.012, 350,
/// 1.2e-5).
pub fn with_digits(value: f64, digits: usize) -> String {
    if value == 0.0 || !value.is_finite() {
        return format!("{value}");
    }
    let digits = digits.max(1);
    let exponent = value.abs().log10().floor() as i32;
    if !(-4..6).contains(&exponent) {
        return format!("{value:.*e}", digits - 1);
    }
    let decimals = (digits as i32 - 1 - exponent).max(0) as usize;
    let scale = 10f64.powi(exponent - digits as i32 + 1);
    let rounded = if decimals == 0 { (value / scale).round() * scale } else { value };
    format!("{rounded:.decimals$}")
}

/// A finished tune had converged: its incumbent improved by less than
/// [`CONVERGED_IMPROVEMENT`] (relative) over its last quarter of generations, at least its last
/// one. A tune with no feasible incumbent, or too few generations to tell, had not.
pub fn converged(report: &TuneReport) -> bool {
    let incumbents: Vec<Option<f64>> = report.history.iter().map(|g| g.incumbent).collect();
    let last = incumbents.len();
    let window = report.generations.div_ceil(4).max(1);
    if last <= window {
        return false;
    }
    match (incumbents[last - 1 - window], incumbents[last - 1]) {
        (Some(before), Some(now)) => before - now <= CONVERGED_IMPROVEMENT * before.abs(),
        _ => false,
    }
}

/// Ranks the cells of every finished scenario by held-out score, and the entrants by mean rank
/// once every scenario is finished. Cells with a score rank 1 + the number of cells that scored
/// lower (equal scores share a rank: 1, 1, 3); a cell with no score (infeasible on the held-out
/// samples) ranks last, tied with the others that have none, at the scenario's last place. A
/// win is a rank of 1 with a score: in a scenario where nobody has one, nobody wins.
fn rank(plan: &LeaguePlan, views: &mut [CellView]) -> Vec<Standing> {
    let entrants = plan.spec.controllers.len();
    let mut finished_all = true;
    let mut ranks = vec![Vec::new(); entrants];
    let mut wins = vec![0; entrants];
    for scenario in views.chunks_mut(entrants) {
        if scenario.iter().any(|v| v.judged.is_none()) {
            finished_all = false;
            continue;
        }
        let scores: Vec<Option<f64>> =
            scenario.iter().map(|v| v.judged.as_ref().and_then(|j| j.score)).collect();
        for (k, mine) in scores.iter().enumerate() {
            let place = match mine {
                Some(mine) => 1 + scores.iter().flatten().filter(|s| *s < mine).count(),
                None => scores.len(),
            };
            scenario[k].rank = Some(place);
            ranks[k].push(place as f64);
            if place == 1 && mine.is_some() {
                wins[k] += 1;
            }
        }
    }
    if !finished_all {
        return Vec::new();
    }
    let mut standings: Vec<Standing> = plan
        .spec
        .controllers
        .iter()
        .enumerate()
        .map(|(k, e)| Standing {
            controller: e.name.clone(),
            mean_rank: ranks[k].iter().sum::<f64>() / ranks[k].len().max(1) as f64,
            wins: wins[k],
        })
        .collect();
    standings.sort_by(|a, b| a.mean_rank.total_cmp(&b.mean_rank).then(b.wins.cmp(&a.wins)));
    standings
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tune::columns::without_name;
    use crate::tune::study::Outcome;

    /// The runs of `next`, planned as rows from the same outcomes ([`replay_as`]), read back
    /// from their rows: the specs `next` planned, but for their names.
    fn rows_read_back_as_planned(
        plan: &LeaguePlan,
        cells: &[TuneColumns],
        specs: &mut crate::sweep::StudySpecs<'_>,
        outcomes: &[Option<Outcome>],
        next: &Next,
    ) {
        let (_, as_rows) = replay_as::<RowRun>(plan, outcomes, false);
        assert_eq!(as_rows.append.len(), next.append.len());
        for (run, as_row) in next.append.iter().zip(&as_rows.append) {
            assert_eq!(as_row.index, run.index);
            let read_back = specs.spec(&plan.row(cells, as_row)).unwrap();
            assert_eq!(without_name(&read_back), without_name(&run.spec), "run {}", run.index);
        }
    }

    fn league() -> LeagueSpec {
        let tied = |name: &str, low: f64, high: f64| serde_json::json!({"pointers": [format!("/controller/{name}/0"), format!("/controller/{name}/1")], "low": low, "high": high, "scale": "log"});
        let mc = serde_json::json!({"samples": 1, "seed": 1, "parameters": [
            {"pointer": "/robot/actual/m2", "distribution": {"type": "uniform", "low": 3.0, "high": 8.0}}]});
        let base = |disturbance: serde_json::Value| {
            serde_json::json!({"initial_state": {"q": [0.0, 0.0], "qdot": [0.0, 0.0]},
                "disturbances": [disturbance], "simulation": {"t_end": 1.0}, "record": {"every": 100}})
        };
        serde_json::from_value(serde_json::json!({
            "controllers": [
                {"name": "CTC", "controller": {"type": "ctc", "kp": [8, 8], "kv": [5.5, 5.5]},
                 "parameters": [tied("kp", 4.0, 400.0)]},
                {"name": "NDOB", "controller": {"type": "ctc_ndob", "kp": [8, 8], "kv": [5.5, 5.5], "observer_gain": [20, 20]},
                 "parameters": [tied("observer_gain", 1.0, 200.0)]}
            ],
            "scenarios": [
                {"name": "paper", "base": base(serde_json::json!({"type": "paper"})), "uncertainty": {"monte_carlo": mc}},
                {"name": "step", "base": base(serde_json::json!({"type": "step", "magnitude": [5, -3], "at": 0.2})), "uncertainty": {"monte_carlo": mc}}
            ],
            "objective": {"metric": "rms_error_tail", "over": "max"},
            "optimiser": {"population": 3, "budget": {"generations": 2}, "seed": 3},
            "validation": {"samples": 2, "seed": 2}
        }))
        .unwrap()
    }

    /// The cells of `league()` (two entrants, two scenarios) judged with `scores`, scenario-major.
    fn ranked(scores: [[Option<f64>; 2]; 2]) -> (Vec<CellView>, Vec<Standing>) {
        let plan = LeaguePlan::new(&league(), &Limits::default(), usize::MAX).unwrap();
        let spread = Spread { p50: None, p95: None };
        let mut views: Vec<CellView> = scores
            .iter()
            .flatten()
            .map(|score| CellView {
                controller: String::new(),
                scenario: String::new(),
                runs: [0, 0],
                state: "done".into(),
                tuned: None,
                seeds: Vec::new(),
                judged: Some(Judged {
                    score: *score,
                    score_range: score.map(|s| [s, s]),
                    significant_digits: MAX_DIGITS,
                    infeasible_tunes: usize::from(score.is_none()),
                    converged: true,
                    cause: score.is_none().then(|| "infeasible".into()),
                    rms_error_tail: spread.clone(),
                    max_abs_error_tail: spread.clone(),
                    torque_variation: spread.clone(),
                    control_energy: spread.clone(),
                    diverged: 0,
                    samples: 2,
                    median_run: None,
                }),
                rank: None,
            })
            .collect();
        let standings = rank(&plan, &mut views);
        (views, standings)
    }

    fn places(views: &[CellView]) -> Vec<Option<usize>> {
        views.iter().map(|v| v.rank).collect()
    }

    #[test]
    fn equal_scores_share_a_rank_and_both_win() {
        let (views, standings) = ranked([[Some(0.5), Some(0.5)], [Some(0.2), Some(0.3)]]);
        assert_eq!(places(&views), [Some(1), Some(1), Some(1), Some(2)]);
        assert_eq!(standings[0].controller, "CTC");
        assert_eq!((standings[0].mean_rank, standings[0].wins), (1.0, 2));
        assert_eq!((standings[1].mean_rank, standings[1].wins), (1.5, 1));
    }

    #[test]
    fn an_infeasible_cell_ranks_last_and_does_not_win() {
        let (views, standings) = ranked([[None, Some(9.0)], [Some(0.1), Some(0.2)]]);
        assert_eq!(places(&views), [Some(2), Some(1), Some(1), Some(2)]);
        let ctc = standings.iter().find(|s| s.controller == "CTC").unwrap();
        let ndob = standings.iter().find(|s| s.controller == "NDOB").unwrap();
        assert_eq!((ctc.mean_rank, ctc.wins), (1.5, 1));
        assert_eq!((ndob.mean_rank, ndob.wins), (1.5, 1));
        // Level on mean rank and wins: the order is the entrants' (a stable sort).
        assert_eq!(standings[0].controller, "CTC");
    }

    #[test]
    fn in_a_scenario_where_nobody_has_a_score_nobody_wins() {
        let (views, standings) = ranked([[None, None], [Some(0.3), Some(0.1)]]);
        assert_eq!(places(&views), [Some(2), Some(2), Some(2), Some(1)]);
        assert_eq!(
            standings.iter().map(|s| s.wins).sum::<usize>(),
            1,
            "only the scored scenario has a winner"
        );
        assert_eq!(standings[0].controller, "NDOB");
        assert_eq!((standings[0].mean_rank, standings[0].wins), (1.5, 1));
        assert_eq!((standings[1].mean_rank, standings[1].wins), (2.0, 0));
    }

    #[test]
    fn standings_wait_for_every_scenario() {
        let plan = LeaguePlan::new(&league(), &Limits::default(), usize::MAX).unwrap();
        let (mut views, _) = ranked([[Some(0.1), Some(0.2)], [Some(0.3), Some(0.4)]]);
        views[3].judged = None;
        views.iter_mut().for_each(|v| v.rank = None);
        assert_eq!(rank(&plan, &mut views), Vec::new());
        assert_eq!(places(&views), [Some(1), Some(2), None, None], "the finished scenario is ranked");
    }

    /// The PUMA 560 preset's run, short.
    fn puma_base() -> crate::spec::SimulationSpec {
        let mut base = crate::presets::find("puma560-ctc").unwrap().spec;
        base.simulation.t_end = 0.3;
        base.metrics.tail_window = 0.1;
        base.record.every = 100;
        base
    }

    fn six_joint_ctc() -> ForArm {
        serde_json::from_value(serde_json::json!({
            "joints": 6,
            "controller": {"type": "ctc", "kp": [25, 25, 25, 25, 25, 25], "kv": [10, 10, 10, 10, 10, 10]},
            "parameters": [{"pointers": (0..6).map(|j| format!("/controller/kp/{j}")).collect::<Vec<_>>(), "low": 4, "high": 400, "scale": "log"}]
        }))
        .unwrap()
    }

    /// A league over arms of different joint counts: each entrant as written for
    /// each arm, ranked per scenario.
    #[test]
    fn a_league_over_arms_of_different_joint_counts_uses_each_entrants_version_for_each_arm() {
        let mut spec = league();
        spec.controllers.truncate(1);
        spec.controllers[0].for_arms = vec![six_joint_ctc()];
        let mut second = spec.controllers[0].clone();
        second.name = "CTC, other seed of gains".into();
        second.controller =
            serde_json::from_value(serde_json::json!({"type": "ctc", "kp": [20, 20], "kv": [9, 9]})).unwrap();
        spec.controllers.push(second);
        spec.scenarios[1].base = puma_base();
        spec.scenarios[1].uncertainty = serde_json::from_value(serde_json::json!({"monte_carlo": {"samples": 1, "seed": 1,
            "parameters": [{"pointer": "/robot/payload/mass", "distribution": {"type": "uniform", "low": 1.0, "high": 3.0}}]}})).unwrap();
        let plan = LeaguePlan::new(&spec, &Limits::default(), usize::MAX).unwrap();
        let puma = &plan.cells[6].plan;
        assert_eq!(puma.spec.base.dof(), 6);
        assert_eq!(puma.dimensions[0].pointers.len(), 6, "the six-joint version's tied gains");
        let mut outcomes: Vec<Option<Outcome>> = Vec::new();
        // Arms of two joint counts in one study's columns: each run's row reads back as planned.
        let (columns, cells) = plan.study_columns();
        let mut specs = columns.specs().unwrap();
        loop {
            let (report, next) = replay(&plan, &outcomes, false);
            if next.close {
                assert!(report.finished);
                assert!(report.cells.iter().all(|c| c.rank.is_some()), "{:?}", report.cells);
                assert_eq!(report.standings.len(), 2);
                break;
            }
            rows_read_back_as_planned(&plan, &cells, &mut specs, &outcomes, &next);
            for run in &next.append {
                let result = crate::sim::simulate(&run.spec, &Limits::default()).unwrap();
                outcomes.push(Some(Outcome::Completed(Box::new(result.metrics))));
            }
        }
    }

    /// Runs a league to the end as a driver would: every run appended is simulated.
    #[test]
    fn a_league_runs_its_cells_one_after_another_and_ranks_them_on_held_out_samples() {
        let plan = LeaguePlan::new(&league(), &Limits::default(), usize::MAX).unwrap();
        assert_eq!(plan.cells.len(), 4 * 3, "four cells of three seeds each");
        let seeds: Vec<u64> = plan.cells[..3].iter().map(|c| c.plan.spec.optimiser.seed).collect();
        assert_eq!(seeds, [3, 4, 5], "seeds from the optimiser's");
        let mut outcomes: Vec<Option<Outcome>> = Vec::new();
        let mut started = Vec::new();
        // Every run as a study's row, read back: the spec the league planned, but for its name.
        let (columns, cells) = plan.study_columns();
        assert_eq!(columns.bases.len(), 2 * 2, "two entrants on two arenas, shared by their seeds");
        let mut specs = columns.specs().unwrap();
        loop {
            let (report, next) = replay(&plan, &outcomes, false);
            if next.close {
                assert!(report.finished);
                break;
            }
            assert!(!next.append.is_empty(), "an open league with nothing to run");
            // Appended runs extend the job contiguously, inside the one cell being tuned.
            let tuning: Vec<usize> = (0..4).filter(|&k| report.cells[k].state == "tuning").collect();
            assert_eq!(tuning.len(), 1, "{:?}", report.cells.iter().map(|c| &c.state).collect::<Vec<_>>());
            let tuning_seeds: Vec<&SeedTune> =
                report.cells.iter().flat_map(|c| &c.seeds).filter(|s| s.state == "tuning").collect();
            assert_eq!(tuning_seeds.len(), 1, "one tune at a time");
            started.push(tuning[0]);
            for (k, run) in next.append.iter().enumerate() {
                assert_eq!(run.index, outcomes.len() + k);
                assert!(run.index >= tuning_seeds[0].runs[0] && run.index < tuning_seeds[0].runs[1]);
            }
            rows_read_back_as_planned(&plan, &cells, &mut specs, &outcomes, &next);
            for run in &next.append {
                let result = crate::sim::simulate(&run.spec, &Limits::default()).unwrap();
                outcomes.push(Some(Outcome::Completed(Box::new(result.metrics))));
            }
        }
        started.dedup();
        assert_eq!(started, vec![0, 1, 2, 3], "cells run in order, each once");
        assert_eq!(outcomes.len(), plan.total());
        let (report, _) = replay(&plan, &outcomes, false);
        for scenario in report.cells.chunks(2) {
            let scores: Vec<f64> =
                scenario.iter().map(|c| c.judged.as_ref().unwrap().score.unwrap()).collect();
            let ranks: Vec<usize> = scenario.iter().map(|c| c.rank.unwrap()).collect();
            assert_eq!(ranks[0] < ranks[1], scores[0] < scores[1], "{scores:?} {ranks:?}");
            for c in scenario {
                let judged = c.judged.as_ref().unwrap();
                assert_eq!((judged.samples, judged.diverged), (2, 0));
                // The score is the median of the three seeds', within their range.
                let mut held_out: Vec<f64> = c.seeds.iter().map(|s| s.held_out.unwrap()).collect();
                held_out.sort_by(f64::total_cmp);
                assert_eq!(judged.score, Some(held_out[1]), "{:?}", c.seeds);
                assert_eq!(judged.score_range, Some([held_out[0], held_out[2]]));
                let [low, high] = judged.score_range.unwrap();
                assert_eq!(judged.significant_digits, supported_digits(held_out[1], Some([low, high])));
                assert_eq!(judged.converged, c.seeds.iter().all(|s| s.converged == Some(true)));
                let median = c.seeds.iter().find(|s| s.held_out == judged.score).unwrap();
                assert_eq!(c.tuned, median.tuned, "the tuned values are the median tune's");
                let run = judged.median_run.unwrap();
                assert!(run >= c.runs[0] && run < c.runs[1]);
                assert!(c.tuned.as_ref().is_some_and(|t| t.len() == 1));
            }
        }
        assert_eq!(report.standings.len(), 2);
        let wins: usize = report.standings.iter().map(|s| s.wins).sum();
        assert_eq!(wins, 2, "one winner per scenario");
    }

    #[test]
    fn figures_are_printed_to_the_precision_their_spread_supports() {
        assert_eq!(supported_digits(0.01234, Some([0.0110, 0.0140])), 2);
        assert_eq!(with_digits(0.01234, 2), "0.012");
        assert_eq!(supported_digits(0.01234, Some([0.01233, 0.01235])), 4);
        assert_eq!(with_digits(0.01234, 4), "0.01234");
        assert_eq!(supported_digits(0.5, Some([0.1, 3.3])), 1, "a several-fold range: one figure");
        assert_eq!(supported_digits(0.5, None), MAX_DIGITS);
        assert_eq!(supported_digits(0.5, Some([0.5, 0.5])), MAX_DIGITS);
        assert_eq!(with_digits(1234.5, 2), "1200");
        assert_eq!(with_digits(2.5e-7, 2), "2.5e-7");
        assert_eq!(with_digits(-0.0456, 1), "-0.05");
    }

    #[test]
    fn the_median_tune_counts_one_without_a_score_as_the_worst() {
        let judged = |score: Option<f64>| {
            let (views, _) = ranked([[score, None], [None, None]]);
            views[0].judged.clone().unwrap()
        };
        assert_eq!(median_tune(&[judged(Some(3.0)), judged(Some(1.0)), judged(Some(2.0))]), 2);
        assert_eq!(median_tune(&[judged(None), judged(Some(1.0)), judged(None)]), 0, "two of three without");
        assert_eq!(median_tune(&[judged(Some(2.0)), judged(Some(1.0))]), 1, "the lower median");
    }

    #[test]
    fn a_tune_converged_when_its_incumbent_stopped_improving_over_its_last_quarter() {
        let plan = LeaguePlan::new(&league(), &Limits::default(), usize::MAX).unwrap();
        let (mut report, _) = crate::tune::study::replay(&plan.cells[0].plan, &[], false);
        let mut with = |incumbents: &[Option<f64>]| {
            report.generations = incumbents.len();
            report.history = incumbents
                .iter()
                .enumerate()
                .map(|(generation, &incumbent)| crate::tune::study::GenerationView {
                    generation,
                    best: incumbent,
                    median: incumbent,
                    step_size: None,
                    incumbent,
                })
                .collect();
            converged(&report)
        };
        // Eight generations: the last quarter is two; the incumbent two generations back counts.
        let flat = [Some(1.0), Some(0.5), Some(0.4), Some(0.3), Some(0.2), Some(0.1), Some(0.1), Some(0.1)];
        assert!(with(&flat));
        let improving =
            [Some(1.0), Some(0.5), Some(0.4), Some(0.3), Some(0.2), Some(0.1), Some(0.1), Some(0.095)];
        assert!(!with(&improving), "5% better in the last quarter");
        let slight =
            [Some(1.0), Some(0.5), Some(0.4), Some(0.3), Some(0.2), Some(0.1), Some(0.1), Some(0.0995)];
        assert!(with(&slight), "0.5% is within 1%");
        assert!(!with(&[None, None, None, None]), "no feasible incumbent");
        assert!(!with(&[Some(1.0)]), "one generation cannot tell");
        assert!(with(&[Some(1.0), Some(1.0)]));
    }

    #[test]
    fn a_league_asks_for_one_to_sixteen_seeds() {
        for seeds in [0, MAX_SEEDS + 1] {
            let problems = LeaguePlan::new(&LeagueSpec { seeds, ..league() }, &Limits::default(), usize::MAX)
                .unwrap_err();
            assert_eq!(problems[0].pointer, "/seeds", "{problems:?}");
        }
        let one =
            LeaguePlan::new(&LeagueSpec { seeds: 1, ..league() }, &Limits::default(), usize::MAX).unwrap();
        assert_eq!(one.cells.len(), 4);
    }

    #[test]
    fn a_league_names_every_problem_at_its_place_in_the_request() {
        let mut spec = league();
        spec.controllers[1].name = "CTC".into();
        let problems = LeaguePlan::new(&spec, &Limits::default(), usize::MAX).unwrap_err();
        assert_eq!(problems[0].pointer, "/controllers/1/name");
        // An arm of another joint count: the entrant's own gains do not fit it, and say so at their place.
        let mut spec = league();
        spec.scenarios[1].base = puma_base();
        // (Gains left at the elbow's defaults would be sized for the arm: these are written.)
        spec.controllers[0].controller = crate::spec::ControllerSpec::Ctc(crate::spec::CtcGains {
            kp: vec![9.0, 9.0].into(),
            kv: vec![6.0, 6.0].into(),
        });
        let problems = LeaguePlan::new(&spec, &Limits::default(), usize::MAX).unwrap_err();
        let pointers: Vec<&str> = problems.iter().map(|p| p.pointer.as_str()).collect();
        assert!(pointers.contains(&"/controllers/0/controller/kp"), "{pointers:?}");
        spec.controllers[0].for_arms = vec![six_joint_ctc(), six_joint_ctc()];
        let problems = LeaguePlan::new(&spec, &Limits::default(), usize::MAX).unwrap_err();
        assert_eq!(problems[0].pointer, "/controllers/0/for_arms/1/joints", "{problems:?}");
        spec.controllers[0].for_arms.pop();
        spec.controllers[0].for_arms[0].parameters[0].pointers[0] = "/controller/kq/0".into();
        let problems = LeaguePlan::new(&spec, &Limits::default(), usize::MAX).unwrap_err();
        let pointers: Vec<&str> = problems.iter().map(|p| p.pointer.as_str()).collect();
        assert!(
            pointers.iter().any(|p| p.starts_with("/controllers/0/for_arms/0/parameters/0")),
            "{pointers:?}"
        );
        let mut spec = league();
        spec.controllers[0].parameters[0].pointers[1] = "/controller/ki/1".into();
        spec.scenarios[1].base.simulation.t_end = -1.0;
        let problems = LeaguePlan::new(&spec, &Limits::default(), usize::MAX).unwrap_err();
        let pointers: Vec<&str> = problems.iter().map(|p| p.pointer.as_str()).collect();
        assert!(pointers.iter().any(|p| p.starts_with("/controllers/0/parameters/0")), "{pointers:?}");
        assert!(pointers.contains(&"/scenarios/1/base/simulation/t_end"), "{pointers:?}");
        let once = pointers.iter().filter(|p| p.starts_with("/controllers/0/parameters/0")).count();
        assert_eq!(once, 1, "a problem of every cell of an entrant is named once: {pointers:?}");
        let small = LeaguePlan::new(&league(), &Limits::default(), usize::MAX).unwrap().total();
        let problems = LeaguePlan::new(&league(), &Limits::default(), small - 1).unwrap_err();
        assert!(problems.iter().any(|p| p.pointer == "/optimiser/budget"), "{problems:?}");
    }
}
