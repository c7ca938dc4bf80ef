//! Robust tuning: the gains that do best over an uncertainty set.
//!
//! A [`TuneSpec`] names the parameters to tune (JSON Pointers to numbers of a
//! base spec, each in a range), the set every candidate is judged on (fixed
//! scenarios, JSON merge patches of the base, and Monte Carlo samples), the
//! objective and constraints (a metric, combined over joints, then over the
//! set), the optimiser (CMA-ES, Sobol or random search) and a held-out
//! validation set. [`TunePlan::new`] checks it all and fixes every member of
//! the set; [`study::replay`] turns the outcomes of the runs so far into the
//! study's report and its next step (runs to add, runs to prune, or done).
//!
//! Each candidate × member is an ordinary run. Generation g's runs take the
//! indices `g R .. (g + 1) R` of the job, `R = population × members`, candidate
//! k's members at `g R + k M + m`; after the last generation come the
//! validation runs ([`TunePlan::validation_layout`]). The study keeps no state
//! of its own: everything is replayed from the stored outcomes, so a tune
//! resumed after a restart continues exactly where it was.

pub mod cmaes;
pub mod columns;
pub mod study;

use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::spec::{Limits, Problem, SimulationSpec};
use crate::sweep::{ParameterValue, PlannedRun, RandomParameter};

/// A tuning study.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct TuneSpec {
    /// The spec every candidate starts from (defaults filled in before pointers are applied);
    /// its values of the tuned parameters are CMA-ES's starting point.
    #[serde(default)]
    pub base: SimulationSpec,
    /// The tuned parameters (at least one, at most 64).
    pub parameters: Vec<TuneParameter>,
    /// The set every candidate is judged on.
    pub uncertainty: Uncertainty,
    /// What to minimise.
    pub objective: Measure,
    /// Bounds every feasible candidate keeps.
    #[serde(default)]
    pub constraints: Vec<Constraint>,
    /// How candidates are chosen. Default: CMA-ES, 20 generations.
    #[serde(default)]
    pub optimiser: Optimiser,
    /// A reference controller, run on every training member first: constraints
    /// may be bounded relative to it (`at_most_times_reference`), and the report
    /// gives its score (e.g. the paper's case 2, CTC alone, against a tuned case 3).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference: Option<Reference>,
    /// The held-out set the best candidate (and the base) are re-run on.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub validation: Option<Validation>,
    /// A second measure: the report's Pareto set is of the objective against it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pareto: Option<Measure>,
    /// Stop a candidate's remaining runs once it cannot matter (default true). Never changes the result.
    #[serde(default = "default_true")]
    pub prune: bool,
    /// A name for people to read (shown in lists, the dashboard and reports), at most 200 characters.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// Labels to find and group by (`GET /v1/jobs?label=key=value`): at most 32, keys of
    /// letters, digits, `_`, `-` and `.`, values of at most 100 characters.
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub labels: std::collections::BTreeMap<String, String>,
}

fn default_true() -> bool {
    true
}

/// One tuned value: set at `pointer`, or at every one of `pointers` (tied).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct TuneParameter {
    /// JSON Pointer to a number in the spec, e.g. `/controller/kp/0`; a segment `*` stands for
    /// every index of the array there, tied (`/controller/kp/*`: one value for every joint's Kp).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pointer: Option<String>,
    /// Several pointers that take one value (e.g. the same Gamma on every joint).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub pointers: Vec<String>,
    /// Smallest value.
    pub low: f64,
    /// Largest value (> low).
    pub high: f64,
    /// How the range is searched. Default linear.
    #[serde(default)]
    pub scale: Scale,
}

/// How a parameter's range is searched.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum Scale {
    /// Evenly in the value.
    #[default]
    Linear,
    /// Evenly in its logarithm (low > 0).
    Log,
}

/// The uncertainty set: fixed scenarios and Monte Carlo samples, together.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct Uncertainty {
    /// Fixed members: JSON merge patches (RFC 7396) of the base.
    #[serde(default)]
    pub scenarios: Vec<Scenario>,
    /// Random members drawn from the base.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub monte_carlo: Option<Samples>,
}

/// A fixed member of the uncertainty set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Its name in the report.
    pub name: String,
    /// A JSON merge patch of the base spec, e.g. `{"robot": {"actual": {"m2": 3}}}`.
    #[cfg_attr(feature = "openapi", schema(value_type = Object))]
    pub patch: Value,
}

/// Monte Carlo members: `samples` draws of `parameters` (as in Monte Carlo jobs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct Samples {
    /// Number of samples (>= 1).
    #[cfg_attr(feature = "openapi", schema(minimum = 1))]
    pub samples: usize,
    /// Seed; sample k depends only on (seed, k).
    #[serde(default)]
    pub seed: u64,
    /// The random parameters.
    pub parameters: Vec<RandomParameter>,
}

pub(crate) use crate::measure::measure_problems;
pub use crate::measure::{Aggregate, JointCombine, Measure};

/// A reference to judge candidates against.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct Reference {
    /// The controller that replaces the base's on each training member.
    pub controller: crate::spec::ControllerSpec,
}

/// A bound on a measure: `at_most`, or `at_most_times_reference` (exactly one).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct Constraint {
    /// A metric of the result document, e.g. `max_abs_torque`.
    pub metric: String,
    /// How joints combine. Default max.
    #[serde(default)]
    pub joints: JointCombine,
    /// How members of the set combine. Default mean.
    #[serde(default)]
    pub over: Aggregate,
    /// The largest value a feasible candidate may have.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub at_most: Option<f64>,
    /// The largest value, as a multiple of the reference's value of the same measure.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub at_most_times_reference: Option<f64>,
}

/// How candidates are chosen.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct Optimiser {
    /// cma_es (default), sobol or random.
    #[serde(default)]
    pub method: Method,
    /// Candidates per generation (>= 2). Default 4 + floor(3 ln d) for d parameters.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[cfg_attr(feature = "openapi", schema(minimum = 2))]
    pub population: Option<usize>,
    /// CMA-ES's initial step, as a fraction of every parameter's (scaled) range. Default 0.3.
    #[serde(default = "default_step")]
    #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0, maximum = 1))]
    pub initial_step: f64,
    /// How many candidates to evaluate. Default 20 generations.
    #[serde(default)]
    pub budget: Budget,
    /// Seed of the candidates.
    #[serde(default)]
    pub seed: u64,
}

fn default_step() -> f64 {
    0.3
}

impl Default for Optimiser {
    fn default() -> Self {
        Optimiser {
            method: Method::default(),
            population: None,
            initial_step: default_step(),
            budget: Budget::default(),
            seed: 0,
        }
    }
}

/// An optimiser.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// CMA-ES from the base's values.
    #[default]
    CmaEs,
    /// An Owen-scrambled Sobol sequence over the ranges (a baseline).
    Sobol,
    /// Uniform random points over the ranges (a baseline).
    Random,
}

/// How many candidates a tune evaluates: `generations`, or `evaluations`
/// rounded up to whole generations (not both).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct Budget {
    /// Candidates.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub evaluations: Option<usize>,
    /// Generations.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub generations: Option<usize>,
}

/// The held-out set: fresh Monte Carlo samples of the same parameters, another seed; and, when
/// asked for, a shifted set drawn from distributions of its own.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct Validation {
    /// Number of held-out samples (>= 1).
    #[cfg_attr(feature = "openapi", schema(minimum = 1))]
    pub samples: usize,
    /// Their seed (other than the training seed).
    pub seed: u64,
    /// A second held-out set whose uncertainty is not the training set's (heavier payloads,
    /// wider mass spreads, a friction the training set lacks): the best candidate and the base
    /// are judged on it too, reported beside the training and held-out scores, so over-fitting
    /// to the training distribution shows. Default: none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shifted: Option<ShiftedSet>,
}

/// A held-out set of its own distributions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct ShiftedSet {
    /// What it shifts, in words (the report names it).
    pub name: String,
    /// Number of its samples (>= 1). Default: the held-out set's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[cfg_attr(feature = "openapi", schema(minimum = 1))]
    pub samples: Option<usize>,
    /// Its random parameters, in place of the training set's (any number in the base spec,
    /// also one the training set does not vary), drawn with the held-out seed.
    pub parameters: Vec<RandomParameter>,
}

/// Most tuned parameters.
pub const MAX_PARAMETERS: usize = 64;
/// Generations a tune takes when its budget says nothing.
pub const DEFAULT_GENERATIONS: usize = 20;

/// A tuned dimension, as planned.
#[derive(Debug, Clone, PartialEq)]
pub struct Dimension {
    /// Where its value goes.
    pub pointers: Vec<String>,
    /// Its range.
    pub low: f64,
    /// Its range.
    pub high: f64,
    /// Log scale.
    pub log: bool,
}

impl Dimension {
    /// The value at `u` in [0, 1] of the (scaled) range.
    pub fn value(&self, u: f64) -> f64 {
        let u = u.clamp(0.0, 1.0);
        if self.log {
            (self.low.ln() + u * (self.high.ln() - self.low.ln())).exp()
        } else {
            self.low + u * (self.high - self.low)
        }
    }

    /// Where `value` lies in the (scaled) range, clipped to [0, 1].
    pub fn unit(&self, value: f64) -> f64 {
        let u = if self.log {
            (value.max(f64::MIN_POSITIVE).ln() - self.low.ln()) / (self.high.ln() - self.low.ln())
        } else {
            (value - self.low) / (self.high - self.low)
        };
        if u.is_finite() { u.clamp(0.0, 1.0) } else { 0.5 }
    }

    /// A name for tables: its pointer, or the first of its tied pointers and how many more.
    pub fn label(&self) -> String {
        match self.pointers.len() {
            1 => self.pointers[0].clone(),
            n => format!("{} (+{} tied)", self.pointers[0], n - 1),
        }
    }
}

/// A member of the uncertainty set: its name and its spec as JSON.
#[derive(Debug, Clone, PartialEq)]
pub struct Member {
    /// `scenario NAME` or `sample K`.
    pub label: String,
    /// The parameters its sample drew (empty for scenarios).
    pub drawn: Vec<ParameterValue>,
    /// What it starts from: 0 for the tune's base (a sample), 1 + i for scenario i.
    pub base: usize,
    /// Its spec, defaults filled in, as JSON.
    pub spec: Value,
}

/// A checked tuning study: its dimensions, its members, its size.
#[derive(Debug, Clone)]
pub struct TunePlan {
    /// The request.
    pub spec: TuneSpec,
    /// The tuned dimensions.
    pub dimensions: Vec<Dimension>,
    /// The training set.
    pub members: Vec<Member>,
    /// The held-out set (empty without validation).
    pub held_out: Vec<Member>,
    /// The shifted held-out set (empty without one).
    pub shifted: Vec<Member>,
    /// Candidates per generation.
    pub population: usize,
    /// Generations.
    pub generations: usize,
    /// The base as JSON (defaults filled in).
    pub base: Value,
}

/// Where the validation runs sit, after the last generation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ValidationLayout {
    /// Index of the first: the best candidate on the held-out set.
    pub best_held_out: usize,
    /// Then the base on the held-out set.
    pub base_held_out: usize,
    /// Then the base on the training set.
    pub base_training: usize,
    /// Then the best candidate on the shifted set.
    pub best_shifted: usize,
    /// Then the base on the shifted set.
    pub base_shifted: usize,
    /// One past the last run of the job.
    pub end: usize,
}

impl TunePlan {
    /// Checks a tuning request against the limits (the job may hold at most
    /// `max_runs` runs) and fixes its members; every problem is named with a
    /// pointer into the request.
    pub fn new(spec: &TuneSpec, limits: &Limits, max_runs: usize) -> Result<Self, Vec<Problem>> {
        crate::spec::check_tags("", spec.name.as_deref(), &spec.labels)?;
        let mut base = spec.base.clone();
        base.fit_defaults_to_arm();
        let mut problems =
            base.validate(limits).err().map_or_else(Vec::new, |found| prefixed("/base", found));
        let base_value = serde_json::to_value(&base).expect("a spec always serialises");
        let dimensions = dimensions(spec, &base_value, &mut problems);
        measure_problems("/objective", &spec.objective, base.dof(), &mut problems);
        for (i, c) in spec.constraints.iter().enumerate() {
            let measure = Measure { metric: c.metric.clone(), joints: c.joints.clone(), over: c.over };
            measure_problems(&format!("/constraints/{i}"), &measure, base.dof(), &mut problems);
            match (c.at_most, c.at_most_times_reference) {
                (Some(v), None) | (None, Some(v)) if v.is_finite() && v > 0.0 => {}
                (Some(v), None) => problems.push(Problem::new(
                    format!("/constraints/{i}/at_most"),
                    format!("a bound must be a positive number, got {v}"),
                )),
                (None, Some(v)) => problems.push(Problem::new(
                    format!("/constraints/{i}/at_most_times_reference"),
                    format!("a factor must be a positive number, got {v}"),
                )),
                _ => problems.push(Problem::new(
                    format!("/constraints/{i}"),
                    "give `at_most` or `at_most_times_reference`, exactly one of them",
                )),
            }
            if c.at_most_times_reference.is_some() && spec.reference.is_none() {
                problems.push(Problem::new(
                    format!("/constraints/{i}/at_most_times_reference"),
                    "a bound relative to the reference needs /reference",
                ));
            }
        }
        if let Some(p) = &spec.pareto {
            measure_problems("/pareto", p, base.dof(), &mut problems);
        }
        // Sizes first, in checked arithmetic: members are built one by one, and
        // an absurd count must be refused before any is.
        let d = dimensions.len().max(1);
        let population = spec.optimiser.population.unwrap_or_else(|| cmaes::default_population(d));
        let samples = spec.uncertainty.monte_carlo.as_ref().map_or(0, |m| m.samples);
        let held_out_samples = spec.validation.as_ref().map_or(0, |v| {
            v.samples.saturating_add(v.shifted.as_ref().map_or(0, |s| s.samples.unwrap_or(v.samples)))
        });
        let members_count = spec.uncertainty.scenarios.len().saturating_add(samples);
        let generations = match spec.optimiser.budget {
            Budget { evaluations: Some(e), generations: None } => e.div_ceil(population.max(1)),
            Budget { evaluations: None, generations: Some(g) } => g,
            _ => DEFAULT_GENERATIONS,
        };
        let reference = if spec.reference.is_some() { members_count } else { 0 };
        let total = population
            .checked_mul(members_count)
            .and_then(|r| r.checked_mul(generations))
            .and_then(|t| t.checked_add(reference))
            .and_then(|t| t.checked_add(held_out_samples.checked_mul(2)?))
            .and_then(|t| t.checked_add(members_count));
        if total.is_none_or(|t| t > max_runs) {
            problems.push(Problem::new(
                "/optimiser/budget",
                format!(
                    "{generations} generations of {population} candidates on {members_count} members, with \
                     the reference and {held_out_samples} held-out samples, are {} runs: over the limit of \
                     {max_runs} runs per job",
                    total.map_or("more than 2^64".to_string(), |t| t.to_string())
                ),
            ));
            return Err(problems);
        }
        let members = member_set(spec, &base_value, None, &mut problems);
        let held_out = match (&spec.validation, &spec.uncertainty.monte_carlo) {
            (None, _) => Vec::new(),
            (Some(_), None) => {
                problems.push(Problem::new(
                    "/validation",
                    "validation draws fresh Monte Carlo samples: it needs /uncertainty/monte_carlo",
                ));
                Vec::new()
            }
            (Some(v), Some(mc)) => {
                if v.seed == mc.seed {
                    problems.push(Problem::new(
                        "/validation/seed",
                        "the held-out seed must differ from the training seed, or the sets are the same",
                    ));
                }
                if v.samples == 0 {
                    problems.push(Problem::new("/validation/samples", "at least one sample is needed"));
                }
                let held_out = member_set(spec, &base_value, Some(v), &mut problems);
                if let Some(problem) = held_out_in_training(&held_out, &members) {
                    problems.push(problem);
                }
                held_out
            }
        };
        let shifted = match spec.validation.as_ref().and_then(|v| Some((v, v.shifted.as_ref()?))) {
            Some((v, set)) => shifted_set(&base_value, v, set, &mut problems),
            None => Vec::new(),
        };
        if population < 2 {
            problems.push(Problem::new("/optimiser/population", "a population has at least 2 candidates"));
        }
        if !(spec.optimiser.initial_step > 0.0 && spec.optimiser.initial_step <= 1.0) {
            problems.push(Problem::new(
                "/optimiser/initial_step",
                format!(
                    "the initial step is a fraction of each range in (0, 1], got {}",
                    spec.optimiser.initial_step
                ),
            ));
        }
        if let Budget { evaluations: Some(_), generations: Some(_) } = spec.optimiser.budget {
            problems.push(Problem::new(
                "/optimiser/budget",
                "give the budget in evaluations or in generations, not both",
            ));
        }
        if generations == 0 && problems.is_empty() {
            problems.push(Problem::new("/optimiser/budget", "the budget must allow at least one generation"));
        }
        if !problems.is_empty() {
            return Err(problems);
        }
        let plan = TunePlan {
            spec: spec.clone(),
            dimensions,
            members,
            held_out,
            shifted,
            population,
            generations,
            base: base_value,
        };
        debug_assert_eq!(Some(plan.validation_layout().end), total, "one count of a tune's runs");
        plan.check_corners(limits)?;
        plan.check_reference(limits)?;
        Ok(plan)
    }

    /// Predicted CPU-seconds of all its runs: each costs what its member's spec
    /// costs (tuned gains do not change a run's cost): the training set once per
    /// reference, candidate and the base's training run, the held-out set twice.
    pub fn estimated_cpu_s(&self) -> f64 {
        let cost = |m: &Member| {
            serde_json::from_value::<SimulationSpec>(m.spec.clone())
                .map_or(0.0, |s| crate::spec::cost::RunCost::cpu_s_of(&s))
        };
        let training: f64 = self.members.iter().map(cost).sum();
        let held_out: f64 = self.held_out.iter().chain(&self.shifted).map(cost).sum();
        let passes = usize::from(self.spec.reference.is_some()) + self.generations * self.population + 1;
        training * passes as f64 + 2.0 * held_out
    }

    /// Runs per generation: candidates × members.
    pub fn runs_per_generation(&self) -> usize {
        self.population * self.members.len()
    }

    /// Runs of the reference, at the start of the job (one per training member; none without a reference).
    pub fn reference_runs(&self) -> usize {
        if self.spec.reference.is_some() { self.members.len() } else { 0 }
    }

    /// Index of generation 0's first run (after the reference's).
    pub fn first_generation(&self) -> usize {
        self.reference_runs()
    }

    /// The reference's run on each training member, from index 0 (none without a reference).
    pub fn reference_plan(&self) -> Vec<PlannedRun> {
        if self.spec.reference.is_none() {
            return Vec::new();
        }
        self.members.iter().enumerate().map(|(index, member)| self.reference_run(index, member)).collect()
    }

    /// The reference's run on training `member`, at `index` (the tune has a reference).
    pub fn reference_run(&self, index: usize, member: &Member) -> PlannedRun {
        let reference = self.spec.reference.as_ref().expect("a tune with a reference");
        let mut spec = member.spec.clone();
        spec["controller"] = serde_json::to_value(&reference.controller).expect("controllers serialise");
        spec["name"] = Value::String(format!("reference · {}", member.label));
        let spec = serde_json::from_value(spec).expect("checked at submission");
        PlannedRun { index, parameters: member.drawn.clone(), spec }
    }

    /// Where the validation runs are.
    pub fn validation_layout(&self) -> ValidationLayout {
        let start = self.first_generation() + self.generations * self.runs_per_generation();
        let (v, s) = (self.held_out.len(), self.shifted.len());
        let best_shifted = start + 2 * v + self.members.len();
        ValidationLayout {
            best_held_out: start,
            base_held_out: start + v,
            base_training: start + 2 * v,
            best_shifted,
            base_shifted: best_shifted + s,
            end: best_shifted + 2 * s,
        }
    }

    /// The base's values of the tuned parameters, in [0, 1] of their ranges.
    pub fn base_point(&self) -> Vec<f64> {
        self.dimensions
            .iter()
            .map(|d| d.unit(self.base.pointer(&d.pointers[0]).and_then(Value::as_f64).unwrap_or(d.low)))
            .collect()
    }

    /// The values of a point of [0, 1]^d.
    pub fn values(&self, point: &[f64]) -> Vec<f64> {
        self.dimensions.iter().zip(point).map(|(d, u)| d.value(*u)).collect()
    }

    /// `spec` (JSON) with the tuned values set.
    fn with_values(&self, spec: &Value, values: &[f64]) -> (Value, Vec<ParameterValue>) {
        let mut spec = spec.clone();
        let mut set = Vec::new();
        for (d, v) in self.dimensions.iter().zip(values) {
            for p in &d.pointers {
                if let Some(slot) = spec.pointer_mut(p) {
                    *slot = serde_json::Number::from_f64(*v).map(Value::Number).unwrap_or(Value::Null);
                }
                set.push(ParameterValue { pointer: p.clone(), value: *v });
            }
        }
        (spec, set)
    }

    /// The base with these tuned values: the spec to run on its own.
    pub fn spec_with(&self, values: &[f64]) -> Result<SimulationSpec, String> {
        let (spec, _) = self.with_values(&self.base, values);
        serde_json::from_value(spec).map_err(|e| e.to_string())
    }

    /// The run of a candidate (its values) on a member, at `index` of the job.
    pub fn run(&self, index: usize, name: String, values: &[f64], member: &Member) -> PlannedRun {
        let (mut spec, mut parameters) = self.with_values(&member.spec, values);
        parameters.extend(member.drawn.iter().cloned());
        spec["name"] = Value::String(name);
        // Pointers and both ends of every range were checked on every member at submission.
        let spec = serde_json::from_value(spec)
            .unwrap_or_else(|_| serde_json::from_value(member.spec.clone()).expect("a member's spec parses"));
        PlannedRun { index, parameters, spec }
    }

    /// Each member with the reference's controller must be a valid spec.
    fn check_reference(&self, limits: &Limits) -> Result<(), Vec<Problem>> {
        let Some(reference) = &self.spec.reference else { return Ok(()) };
        let controller = serde_json::to_value(&reference.controller).expect("controllers serialise");
        for member in &self.members {
            let mut spec = member.spec.clone();
            spec["controller"] = controller.clone();
            let checked = serde_json::from_value::<SimulationSpec>(spec)
                .map_err(|e| vec![Problem::new("", e.to_string())])
                .and_then(|mut s| {
                    s.fit_defaults_to_arm();
                    s.validate(limits)
                });
            if let Err(found) = checked {
                return Err(found
                    .into_iter()
                    .map(|p| {
                        let at = p
                            .pointer
                            .strip_prefix("/controller")
                            .map_or("/reference".to_string(), |rest| format!("/reference/controller{rest}"));
                        Problem::new(at, format!("on {}: {}", member.label, p.message))
                    })
                    .collect());
            }
        }
        Ok(())
    }

    /// Each member with every parameter at its low end and at its high end
    /// must be a valid spec (the Riccati equation aside: a candidate for which
    /// it has no solution fails its runs and is infeasible).
    fn check_corners(&self, limits: &Limits) -> Result<(), Vec<Problem>> {
        // A tuned pointer must address a real number in every member too (a
        // scenario's patch may have replaced the part it addresses).
        let mut missing = Vec::new();
        for (i, d) in self.dimensions.iter().enumerate() {
            for member in self.members.iter().chain(&self.held_out) {
                if let Some(p) =
                    d.pointers.iter().find(|p| !member.spec.pointer(p).is_some_and(Value::is_f64))
                {
                    missing.push(Problem::new(
                        format!("/parameters/{i}"),
                        format!("{p:?} addresses no real number in {} (its patch replaced it)", member.label),
                    ));
                    break;
                }
            }
        }
        if !missing.is_empty() {
            return Err(missing);
        }
        let corners: [Vec<f64>; 2] = [
            self.dimensions.iter().map(|d| d.low).collect(),
            self.dimensions.iter().map(|d| d.high).collect(),
        ];
        let mut problems = Vec::new();
        for (end, values) in ["low", "high"].iter().zip(&corners) {
            for member in self.members.iter().chain(&self.held_out) {
                let (spec, _) = self.with_values(&member.spec, values);
                let checked = serde_json::from_value::<SimulationSpec>(spec)
                    .map_err(|e| vec![Problem::new("", e.to_string())])
                    .and_then(|mut s| {
                        s.fit_defaults_to_arm();
                        s.validate(limits)
                    });
                if let Err(found) = checked {
                    for p in found {
                        problems.push(Problem::new(
                            "/parameters",
                            format!(
                                "with every parameter at its {end} end, {} is invalid: {}{}",
                                member.label,
                                if p.pointer.is_empty() { String::new() } else { format!("{}: ", p.pointer) },
                                p.message
                            ),
                        ));
                    }
                    break;
                }
            }
        }
        if problems.is_empty() { Ok(()) } else { Err(problems) }
    }
}

fn prefixed(prefix: &str, found: Vec<Problem>) -> Vec<Problem> {
    found.into_iter().map(|p| Problem::new(format!("{prefix}{}", p.pointer), p.message)).collect()
}

/// The tuned dimensions, every pointer checked to address a number of the base.
fn dimensions(spec: &TuneSpec, base: &Value, problems: &mut Vec<Problem>) -> Vec<Dimension> {
    if spec.parameters.is_empty() {
        problems.push(Problem::new("/parameters", "a tune needs at least one parameter"));
    }
    if spec.parameters.len() > MAX_PARAMETERS {
        problems.push(Problem::new(
            "/parameters",
            format!("at most {MAX_PARAMETERS} parameters, got {}", spec.parameters.len()),
        ));
    }
    let mut seen = std::collections::BTreeMap::new();
    let mut out = Vec::new();
    for (i, p) in spec.parameters.iter().enumerate() {
        let at = format!("/parameters/{i}");
        let pointers: Vec<(String, String)> = match (&p.pointer, p.pointers.is_empty()) {
            (Some(one), true) => vec![(format!("{at}/pointer"), one.clone())],
            (None, false) => p
                .pointers
                .iter()
                .enumerate()
                .map(|(j, q)| (format!("{at}/pointers/{j}"), q.clone()))
                .collect(),
            _ => {
                problems.push(Problem::new(&at, "give `pointer` or `pointers`, exactly one of them"));
                continue;
            }
        };
        // A `*` segment stands for every index there, tied (`/controller/kp/*`: every joint's Kp).
        let mut expanded = Vec::new();
        for (where_, pointer) in pointers {
            match crate::spec::pointer::expand_wildcards(base, &where_, &pointer) {
                Ok(all) => expanded.extend(all.into_iter().map(|p| (where_.clone(), p))),
                Err(e) => problems.push(e),
            }
        }
        let pointers = expanded;
        for (where_, pointer) in &pointers {
            if let Some(problem) = crate::sweep::number_problem(base, pointer) {
                problems.push(Problem::new(where_, problem));
            } else if !base.pointer(pointer).is_some_and(Value::is_f64) {
                problems.push(Problem::new(
                    where_,
                    format!(
                        "{pointer:?} addresses a whole-number setting; only real-valued parameters are tuned"
                    ),
                ));
            } else if let Some(first) = seen.insert(pointer.clone(), where_.clone()) {
                problems.push(Problem::new(where_, format!("{pointer:?} is tuned already at {first}")));
            }
        }
        let finite = p.low.is_finite() && p.high.is_finite();
        if !finite || p.low >= p.high {
            problems.push(Problem::new(
                format!("{at}/high"),
                format!("a range needs finite low < high, got low {} and high {}", p.low, p.high),
            ));
        } else if p.scale == Scale::Log && p.low <= 0.0 {
            problems
                .push(Problem::new(format!("{at}/low"), format!("a log scale needs low > 0, got {}", p.low)));
        }
        out.push(Dimension {
            pointers: pointers.into_iter().map(|(_, p)| p).collect(),
            low: p.low,
            high: p.high,
            log: p.scale == Scale::Log,
        });
    }
    out
}

/// The shifted held-out set: `set.samples` (default the held-out set's) draws of its own
/// parameters with the held-out seed, every problem at its pointer under `/validation/shifted`.
fn shifted_set(base: &Value, v: &Validation, set: &ShiftedSet, problems: &mut Vec<Problem>) -> Vec<Member> {
    let at = "/validation/shifted";
    let samples = set.samples.unwrap_or(v.samples);
    if samples == 0 {
        problems.push(Problem::new(format!("{at}/samples"), "at least one sample is needed"));
    }
    if set.parameters.is_empty() {
        problems.push(Problem::new(
            format!("{at}/parameters"),
            "a shifted set needs at least one random parameter (else it is the base, not a set)",
        ));
    }
    let before = problems.len();
    for (i, p) in set.parameters.iter().enumerate() {
        if let Some(problem) = crate::sweep::number_problem(base, &p.pointer) {
            problems.push(Problem::new(format!("{at}/parameters/{i}/pointer"), problem));
        }
    }
    for (i, below, e) in crate::sweep::distribution_problems(&set.parameters) {
        problems.push(Problem::new(format!("{at}/parameters/{i}/distribution{below}"), e));
    }
    if problems.len() > before || samples == 0 {
        return Vec::new();
    }
    (0..samples).map(|k| drawn_member(base, v.seed, k, &set.parameters, "shifted sample")).collect()
}

/// Sample `k` of `parameters` drawn with `seed` into the base.
fn drawn_member(base: &Value, seed: u64, k: usize, parameters: &[RandomParameter], label: &str) -> Member {
    let drawn = crate::sweep::draw(seed, k, parameters);
    let mut value = base.clone();
    for d in &drawn {
        if let Some(slot) = value.pointer_mut(&d.pointer) {
            *slot = serde_json::Number::from_f64(d.value).map(Value::Number).unwrap_or(Value::Null);
        }
    }
    Member { label: format!("{label} {k}"), drawn, base: 0, spec: value }
}

/// The members of the training set (`held_out` None) or of the held-out set.
fn member_set(
    spec: &TuneSpec,
    base: &Value,
    held_out: Option<&Validation>,
    problems: &mut Vec<Problem>,
) -> Vec<Member> {
    let mut out = Vec::new();
    if held_out.is_none() {
        if spec.uncertainty.scenarios.is_empty() && spec.uncertainty.monte_carlo.is_none() {
            problems.push(Problem::new(
                "/uncertainty",
                "the uncertainty set is empty: give scenarios, a monte_carlo block, or both",
            ));
        }
        for (i, s) in spec.uncertainty.scenarios.iter().enumerate() {
            let at = format!("/uncertainty/scenarios/{i}/patch");
            if !s.patch.is_object() {
                problems.push(Problem::new(
                    &at,
                    "a scenario's patch is a JSON object (a merge patch of the base)",
                ));
                continue;
            }
            let mut value = base.clone();
            merge_patch(&mut value, &s.patch);
            match serde_json::from_value::<SimulationSpec>(value) {
                Ok(mut member) => {
                    member.fit_defaults_to_arm();
                    let spec = serde_json::to_value(&member).expect("a spec always serialises");
                    out.push(Member {
                        label: format!("scenario {}", s.name),
                        drawn: Vec::new(),
                        base: 1 + i,
                        spec,
                    });
                }
                Err(e) => problems.push(Problem::new(&at, format!("the patched base is not a spec: {e}"))),
            }
        }
    }
    if let Some(mc) = &spec.uncertainty.monte_carlo {
        let (samples, seed) = held_out.map_or((mc.samples, mc.seed), |v| (v.samples, v.seed));
        if held_out.is_none() && samples == 0 {
            problems.push(Problem::new("/uncertainty/monte_carlo/samples", "at least one sample is needed"));
        }
        if held_out.is_none() {
            for (i, p) in mc.parameters.iter().enumerate() {
                if let Some(problem) = crate::sweep::number_problem(base, &p.pointer) {
                    problems.push(Problem::new(
                        format!("/uncertainty/monte_carlo/parameters/{i}/pointer"),
                        problem,
                    ));
                }
            }
            for (i, below, e) in crate::sweep::distribution_problems(&mc.parameters) {
                problems.push(Problem::new(
                    format!("/uncertainty/monte_carlo/parameters/{i}/distribution{below}"),
                    e,
                ));
            }
        }
        if !problems.is_empty() {
            return out;
        }
        out.extend((0..samples).map(|k| drawn_member(base, seed, k, &mc.parameters, "sample")));
    }
    out
}

/// The first held-out member that is also a training member (the same spec), as a problem: a
/// held-out set that repeats the training set judges nothing. Distinct seeds draw distinct
/// samples of a distribution of any width; a zero-width one (`low` = `high`, `std` 0) does not.
fn held_out_in_training(held_out: &[Member], training: &[Member]) -> Option<Problem> {
    held_out.iter().enumerate().find_map(|(k, h)| {
        let twin = training.iter().find(|t| t.spec == h.spec)?;
        Some(Problem::new(
            "/validation",
            format!(
                "held-out sample {k} is the training member {:?}: every held-out draw must differ from the \
                 training set (is a distribution of zero width?)",
                twin.label
            ),
        ))
    })
}

/// A value's name as written in JSON (`p95`, `{"cvar":0.9}`).
pub fn name_of(v: &impl Serialize) -> String {
    match serde_json::to_value(v).expect("names serialise") {
        Value::String(s) => s,
        other => other.to_string(),
    }
}

/// Applies a JSON merge patch (RFC 7396, section 2) to `target`.
pub fn merge_patch(target: &mut Value, patch: &Value) {
    let Value::Object(members) = patch else {
        *target = patch.clone();
        return;
    };
    if !target.is_object() {
        *target = Value::Object(serde_json::Map::new());
    }
    let object = target.as_object_mut().expect("made an object");
    for (key, value) in members {
        if value.is_null() {
            object.remove(key);
        } else {
            merge_patch(object.entry(key.clone()).or_insert(Value::Null), value);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The README's tune of the elbow's gains: a scenario and two Monte Carlo draws for training,
    /// two held-out samples.
    fn elbow_tune() -> Value {
        serde_json::from_str(include_str!("../../../../examples/tuning/elbow-gains.json")).unwrap()
    }

    fn planned(tune: Value) -> Result<TunePlan, Vec<Problem>> {
        let spec: TuneSpec = match serde_json::from_value(tune).unwrap() {
            crate::job::JobRequest::Tune(spec) => *spec,
            other => panic!("not a tune: {other:?}"),
        };
        TunePlan::new(&spec, &Limits::default(), 100_000)
    }

    #[test]
    fn a_tuned_star_is_one_value_tied_over_every_index() {
        let mut tune = elbow_tune();
        tune["parameters"] = serde_json::json!([
            {"pointer": "/controller/kp/*", "low": 20, "high": 400, "scale": "log"},
            {"pointers": ["/controller/kv/*"], "low": 1, "high": 60, "scale": "log"}
        ]);
        let plan = planned(tune.clone()).unwrap();
        assert_eq!(plan.dimensions[0].pointers, ["/controller/kp/0", "/controller/kp/1"]);
        assert_eq!(plan.dimensions[1].pointers, ["/controller/kv/0", "/controller/kv/1"]);
        tune["parameters"][0]["pointer"] = serde_json::json!("/controller/*/0");
        let problems = planned(tune).unwrap_err();
        assert!(
            problems.iter().any(|p| p.pointer == "/parameters/0/pointer" && p.message.contains("`*`")),
            "{problems:?}"
        );
    }

    #[test]
    fn a_validation_seed_equal_to_the_training_seed_is_refused_at_its_pointer() {
        let mut tune = elbow_tune();
        tune["validation"]["seed"] = tune["uncertainty"]["monte_carlo"]["seed"].clone();
        let problems = planned(tune).unwrap_err();
        assert!(problems.iter().any(|p| p.pointer == "/validation/seed"), "{problems:?}");
    }

    #[test]
    fn no_held_out_draw_is_a_training_member() {
        let plan = planned(elbow_tune()).unwrap();
        assert!(!plan.held_out.is_empty() && plan.members.len() >= 2);
        for h in &plan.held_out {
            assert!(plan.members.iter().all(|t| t.spec != h.spec && t.drawn != h.drawn), "{}", h.label);
        }
        // A distribution of zero width draws the same value under every seed: refused.
        let mut degenerate = elbow_tune();
        for p in degenerate["uncertainty"]["monte_carlo"]["parameters"].as_array_mut().unwrap() {
            p["distribution"] = serde_json::json!({"type": "normal", "mean": 8.0, "std": 0.0});
        }
        degenerate["uncertainty"]["scenarios"] = serde_json::json!([]);
        let problems = planned(degenerate).unwrap_err();
        let at_validation: Vec<&Problem> = problems.iter().filter(|p| p.pointer == "/validation").collect();
        assert_eq!(at_validation.len(), 1, "{problems:?}");
        assert!(at_validation[0].message.contains("held-out sample 0 is the training member \"sample 0\""));
    }
}
