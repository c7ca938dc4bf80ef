//! Sweeps and Monte Carlo studies, and the pieces that tunes and leagues build
//! on: parameters addressing numbers in a spec by JSON Pointer (RFC 6901),
//! value lists, distributions and their seeded draws, a planned run. The job
//! request that holds every kind, and its expansion, is [`crate::job`], above
//! this module. Expansion is deterministic: the same request gives the same
//! runs, in the same order, whoever executes them.

pub mod keep;

use crate::spec::pointer::{expand_wildcards, kind_of};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution as _, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::spec::{Problem, SimulationSpec};

/// How sweep parameters are combined.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum Combine {
    /// Every combination (the first parameter varies slowest).
    #[default]
    Grid,
    /// The k-th values of every parameter together; all lists must have the same length.
    Zip,
}

/// A parameter sweep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct SweepSpec {
    /// The spec every run starts from (defaults filled in before pointers are applied).
    #[serde(default)]
    pub base: SimulationSpec,
    /// The swept parameters.
    pub parameters: Vec<SweepParameter>,
    /// Grid or zip. Default grid.
    #[serde(default)]
    pub combine: Combine,
    /// A name for people to read (shown in lists, the dashboard and reports), at most 200 characters.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// Labels to find and group by (`GET /v1/jobs?label=key=value`): at most 32, keys of
    /// letters, digits, `_`, `-` and `.`, values of at most 100 characters.
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub labels: std::collections::BTreeMap<String, String>,
    /// A study (more runs than the server's `--study-above-runs`) keeps series only for the
    /// runs named here (default: the worst 10 by `rms_error`); a smaller job keeps every run's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub keep_series: Option<keep::KeepSeries>,
}

/// One swept parameter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct SweepParameter {
    /// JSON Pointer to a number in the spec, e.g. `/controller/gamma/0` or `/robot/actual/m2`;
    /// a segment `*` stands for every index of the array there, tied (`/controller/kp/*`: every
    /// joint's Kp takes the value).
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub pointer: String,
    /// Instead of `pointer`: several pointers that take one value (e.g. Gamma on every joint).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub pointers: Vec<String>,
    /// Its values: a plain array (`[1, 2, 4]`, the same as `{"type": "list", "values": [1, 2, 4]}`)
    /// or a tagged object (`list`, `linspace`, `logspace`).
    #[serde(deserialize_with = "values_or_plain_array")]
    pub values: Values,
    /// Parameters of one group take their k-th values together (zip; equal lengths);
    /// groups, and parameters without one, are combined by `combine`. Default: none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub group: Option<String>,
}

impl SweepParameter {
    /// Where its value goes: its pointer, or its tied pointers, each with the
    /// pointer of that field in the request.
    fn targets(&self, i: usize) -> Result<Vec<(String, String)>, Problem> {
        match (self.pointer.is_empty(), self.pointers.is_empty()) {
            (false, true) => Ok(vec![(format!("/parameters/{i}/pointer"), self.pointer.clone())]),
            (true, false) => Ok(self
                .pointers
                .iter()
                .enumerate()
                .map(|(j, p)| (format!("/parameters/{i}/pointers/{j}"), p.clone()))
                .collect()),
            _ => Err(Problem::new(
                format!("/parameters/{i}"),
                "give `pointer` or `pointers`, exactly one of them",
            )),
        }
    }
}

/// A swept parameter's values as written: a plain array of numbers is a [`Values::List`], an
/// object is one of the tagged forms (serde's own errors, with their paths, for either).
fn values_or_plain_array<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Values, D::Error> {
    struct Form;
    impl<'de> serde::de::Visitor<'de> for Form {
        type Value = Values;

        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            f.write_str(
                "an array of numbers, or an object with `type` list (`values`), linspace or logspace \
                 (`start`, `stop`, `num`)",
            )
        }

        fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut seq: A) -> Result<Values, A::Error> {
            let mut values = Vec::new();
            while let Some(v) = seq.next_element::<f64>()? {
                values.push(v);
            }
            Ok(Values::List { values })
        }

        fn visit_map<A: serde::de::MapAccess<'de>>(self, map: A) -> Result<Values, A::Error> {
            Values::deserialize(serde::de::value::MapAccessDeserializer::new(map))
        }
    }
    d.deserialize_any(Form)
}

/// Values of a swept parameter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum Values {
    /// These values.
    List {
        /// The values.
        values: Vec<f64>,
    },
    /// `num` evenly spaced values from `start` to `stop` inclusive.
    Linspace {
        /// First value.
        start: f64,
        /// Last value.
        stop: f64,
        /// Number of values (>= 1).
        #[cfg_attr(feature = "openapi", schema(minimum = 1))]
        num: usize,
    },
    /// `num` geometrically spaced values from `start` to `stop` inclusive (both > 0),
    /// rounded to 15 significant digits.
    Logspace {
        /// First value (> 0).
        #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0))]
        start: f64,
        /// Last value (> 0).
        #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0))]
        stop: f64,
        /// Number of values (>= 1).
        #[cfg_attr(feature = "openapi", schema(minimum = 1))]
        num: usize,
    },
}

/// A Monte Carlo robustness study.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct MonteCarloSpec {
    /// The spec every sample starts from.
    #[serde(default)]
    pub base: SimulationSpec,
    /// Number of samples.
    #[cfg_attr(feature = "openapi", schema(minimum = 1))]
    pub samples: usize,
    /// Seed; sample k's values depend only on (seed, k).
    #[serde(default)]
    pub seed: u64,
    /// The random parameters.
    pub parameters: Vec<RandomParameter>,
    /// A name for people to read (shown in lists, the dashboard and reports), at most 200 characters.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// Labels to find and group by (`GET /v1/jobs?label=key=value`): at most 32, keys of
    /// letters, digits, `_`, `-` and `.`, values of at most 100 characters.
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub labels: std::collections::BTreeMap<String, String>,
    /// A study (more runs than the server's `--study-above-runs`) keeps series only for the
    /// runs named here (default: the worst 10 by `rms_error`); a smaller job keeps every run's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub keep_series: Option<keep::KeepSeries>,
}

/// One random parameter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct RandomParameter {
    /// JSON Pointer to a number in the spec.
    pub pointer: String,
    /// Its distribution.
    pub distribution: Distribution,
}

/// A distribution to sample a parameter from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum Distribution {
    /// Uniform on [low, high).
    Uniform {
        /// Lower bound.
        low: f64,
        /// Upper bound (> low).
        high: f64,
    },
    /// Normal with this mean and standard deviation.
    Normal {
        /// Mean.
        mean: f64,
        /// Standard deviation (>= 0).
        #[cfg_attr(feature = "openapi", schema(minimum = 0))]
        std: f64,
    },
    /// Normal jointly with the other members of its `group` (a multivariate normal): each
    /// member gives its mean and its row of the group's covariance, over the members in the
    /// order they are listed (symmetric, positive definite). `torquelab identify` writes these
    /// from an identification's covariance. Optional bounds truncate the group: a draw with
    /// any member outside its bounds is drawn again whole (up to 1000 times; a group still
    /// outside then has its members clamped to their bounds), so that a mass or a friction
    /// level keeps its sign.
    CorrelatedNormal {
        /// The group's name: its members are drawn together.
        group: String,
        /// Mean.
        mean: f64,
        /// This member's row of the group's covariance.
        covariance: Vec<f64>,
        /// Least value of a draw (below the mean).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        low: Option<f64>,
        /// Greatest value of a draw (above the mean).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        high: Option<f64>,
    },
    /// log-uniform on [low, high): exp of a uniform between ln low and ln high.
    LogUniform {
        /// Lower bound (> 0).
        #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0))]
        low: f64,
        /// Upper bound (> low).
        #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0))]
        high: f64,
    },
}

/// A parameter value a run used.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ParameterValue {
    /// JSON Pointer into the spec.
    pub pointer: String,
    /// The value set there.
    pub value: f64,
}

/// One run of a job.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedRun {
    /// Position in the job, from 0.
    pub index: usize,
    /// The parameter values of this run (empty for batches).
    pub parameters: Vec<ParameterValue>,
    /// The full spec of the run.
    pub spec: SimulationSpec,
}

pub(crate) fn describe(parameters: &[ParameterValue]) -> String {
    parameters.iter().map(|p| format!("{} = {}", p.pointer, p.value)).collect::<Vec<_>>().join(", ")
}

pub(crate) fn check_count(count: usize, max_runs: usize, pointer: &str) -> Result<(), Vec<Problem>> {
    if count > max_runs {
        return Err(vec![Problem::new(
            pointer,
            format!("{count} runs exceed the limit of {max_runs} runs per job"),
        )]);
    }
    Ok(())
}

impl Values {
    /// The values, or where (below the values' pointer) and what the problem is.
    pub fn expand(&self) -> Result<Vec<f64>, (&'static str, String)> {
        let values = match *self {
            Values::List { ref values } => values.clone(),
            Values::Linspace { start, stop, num } => {
                if num == 0 {
                    return Err(("/num", "num must be at least 1".into()));
                }
                let step = if num > 1 { (stop - start) / (num - 1) as f64 } else { 0.0 };
                (0..num)
                    .map(|k| if k + 1 == num && num > 1 { stop } else { start + k as f64 * step })
                    .collect()
            }
            Values::Logspace { start, stop, num } => {
                if num == 0 {
                    return Err(("/num", "num must be at least 1".into()));
                }
                if start.is_nan() || start <= 0.0 {
                    return Err(("/start", format!("logspace needs a positive start, got {start}")));
                }
                if stop.is_nan() || stop <= 0.0 {
                    return Err(("/stop", format!("logspace needs a positive stop, got {stop}")));
                }
                let (a, b) = (start.ln(), stop.ln());
                let step = if num > 1 { (b - a) / (num - 1) as f64 } else { 0.0 };
                (0..num)
                    .map(|k| {
                        if k + 1 == num && num > 1 {
                            stop
                        } else {
                            // 15 significant digits: 1..27 gives 3 and 9, not 3.0000000000000004.
                            let v = (a + k as f64 * step).exp();
                            format!("{v:.14e}").parse::<f64>().unwrap_or(v)
                        }
                    })
                    .collect()
            }
        };
        if values.is_empty() {
            return Err(("/values", "at least one value is needed".into()));
        }
        if let Some(v) = values.iter().find(|v| !v.is_finite()) {
            return Err(("", format!("values must be finite, got {v}")));
        }
        Ok(values)
    }
}

/// The base spec as JSON, with every pointer checked to address a number.
fn base_value(base: &SimulationSpec, pointers: &[&str]) -> Result<serde_json::Value, Vec<Problem>> {
    // Pointers address the base as it runs: with the elbow's defaults fitted to its arm.
    let mut base = base.clone();
    base.fit_defaults_to_arm();
    let value = serde_json::to_value(&base).expect("a spec always serialises");
    let problems: Vec<Problem> = pointers
        .iter()
        .enumerate()
        .filter_map(|(i, p)| {
            number_problem(&value, p).map(|m| Problem::new(format!("/parameters/{i}/pointer"), m))
        })
        .collect();
    if problems.is_empty() { Ok(value) } else { Err(problems) }
}

/// Why `pointer` does not address a number of `spec` (a spec as JSON), if it does not.
pub(crate) fn number_problem(spec: &serde_json::Value, pointer: &str) -> Option<String> {
    let what = match spec.pointer(pointer) {
        Some(v) if v.is_number() => return None,
        None => {
            let hint = crate::spec::nearest(pointer, &number_pointers(spec))
                .map_or(String::new(), |near| format!(" (did you mean {near:?}?)"));
            format!("does not address anything in the spec (defaults included){hint}")
        }
        Some(v) => format!("addresses {}, not a number", kind_of(v)),
    };
    Some(format!("{pointer:?} {what}"))
}

/// Every JSON Pointer to a number in `value` (what a sweep parameter may address).
fn number_pointers(value: &serde_json::Value) -> Vec<String> {
    fn walk(value: &serde_json::Value, at: &mut String, out: &mut Vec<String>) {
        match value {
            serde_json::Value::Number(_) => out.push(at.clone()),
            serde_json::Value::Array(items) => {
                for (i, item) in items.iter().enumerate() {
                    let len = at.len();
                    at.push_str(&format!("/{i}"));
                    walk(item, at, out);
                    at.truncate(len);
                }
            }
            serde_json::Value::Object(members) => {
                for (key, item) in members {
                    let len = at.len();
                    at.push('/');
                    at.push_str(&crate::spec::escape_token(key));
                    walk(item, at, out);
                    at.truncate(len);
                }
            }
            _ => {}
        }
    }
    let mut out = Vec::new();
    walk(value, &mut String::new(), &mut out);
    out
}

fn instantiate(
    base: &serde_json::Value,
    parameters: &[ParameterValue],
    index: usize,
) -> Result<PlannedRun, Problem> {
    let mut value = base.clone();
    for p in parameters {
        let slot = value.pointer_mut(&p.pointer).expect("pointer checked against the base");
        *slot = serde_json::Number::from_f64(p.value).map(serde_json::Value::Number).expect("finite value");
    }
    let spec: SimulationSpec = serde_json::from_value(value).map_err(|e| {
        Problem::new("/parameters", format!("run {index} with {}: {e}", describe(parameters)))
    })?;
    Ok(PlannedRun { index, parameters: parameters.to_vec(), spec })
}

/// A sweep's plan before any run is built: the base as JSON, each parameter's pointers (a `*`
/// expanded), its values, and the axes that combine them.
struct SweepAxes {
    base: serde_json::Value,
    /// Per parameter, the pointers its value goes to.
    targets: Vec<Vec<String>>,
    /// Per parameter, its values.
    lists: Vec<Vec<f64>>,
    /// The parameters that move together, in order of first appearance.
    axes: Vec<Vec<usize>>,
    count: usize,
}

impl SweepAxes {
    fn plan(sweep: &SweepSpec, max_runs: usize) -> Result<Self, Vec<Problem>> {
        if sweep.parameters.is_empty() {
            return Err(vec![Problem::new("/parameters", "a sweep needs at least one parameter")]);
        }
        let mut problems = Vec::new();
        let mut targets: Vec<Vec<(String, String)>> = Vec::new();
        for (i, p) in sweep.parameters.iter().enumerate() {
            match p.targets(i) {
                Ok(t) => targets.push(t),
                Err(e) => problems.push(e),
            }
        }
        if !problems.is_empty() {
            return Err(problems);
        }
        let mut base = sweep.base.clone();
        base.fit_defaults_to_arm();
        let base = serde_json::to_value(&base).expect("a spec always serialises");
        // A `*` segment stands for every index there (tied): the same value at each.
        for parameter in &mut targets {
            let mut expanded = Vec::new();
            for (at, pointer) in parameter.iter() {
                match expand_wildcards(&base, at, pointer) {
                    Ok(all) => expanded.extend(all.into_iter().map(|p| (at.clone(), p))),
                    Err(e) => problems.push(e),
                }
            }
            *parameter = expanded;
        }
        for (at, pointer) in targets.iter().flatten() {
            if let Some(problem) = number_problem(&base, pointer) {
                problems.push(Problem::new(at, problem));
            }
        }
        let mut lists = Vec::new();
        for (i, p) in sweep.parameters.iter().enumerate() {
            match p.values.expand() {
                Ok(v) => lists.push(v),
                Err((at, e)) => problems.push(Problem::new(format!("/parameters/{i}/values{at}"), e)),
            }
        }
        if !problems.is_empty() {
            return Err(problems);
        }
        let mut axes: Vec<Vec<usize>> = Vec::new();
        for (i, p) in sweep.parameters.iter().enumerate() {
            let joins = match (&sweep.combine, &p.group) {
                (Combine::Zip, _) => axes.first_mut(),
                (Combine::Grid, Some(g)) => {
                    axes.iter_mut().find(|axis| sweep.parameters[axis[0]].group.as_ref() == Some(g))
                }
                (Combine::Grid, None) => None,
            };
            match joins {
                Some(axis) => axis.push(i),
                None => axes.push(vec![i]),
            }
        }
        for axis in &axes {
            let n = lists[axis[0]].len();
            if let Some(&i) = axis.iter().find(|&&i| lists[i].len() != n) {
                let with = match &sweep.parameters[i].group {
                    Some(g) if sweep.combine == Combine::Grid => format!("the parameters of group {g:?}"),
                    _ => "zip".to_string(),
                };
                return Err(vec![Problem::new(
                    format!("/parameters/{i}/values"),
                    format!(
                        "{with} need lists of equal length: {} values here, {n} in parameter {}",
                        lists[i].len(),
                        axis[0]
                    ),
                )]);
            }
        }
        let count = axes
            .iter()
            .try_fold(1usize, |acc, axis| acc.checked_mul(lists[axis[0]].len()))
            .unwrap_or(usize::MAX);
        check_count(count, max_runs, "/parameters")?;
        let targets = targets.into_iter().map(|t| t.into_iter().map(|(_, p)| p).collect()).collect();
        Ok(Self { base, targets, lists, axes, count })
    }

    /// Run `index`'s value of each parameter (the last axis varies fastest).
    fn values(&self, index: usize) -> Vec<f64> {
        let mut rest = index;
        let mut position = vec![0; self.axes.len()];
        for (a, axis) in self.axes.iter().enumerate().rev() {
            let len = self.lists[axis[0]].len();
            position[a] = rest % len;
            rest /= len;
        }
        let mut values = vec![0.0; self.lists.len()];
        for (a, axis) in self.axes.iter().enumerate() {
            for &i in axis {
                values[i] = self.lists[i][position[a]];
            }
        }
        values
    }
}

/// A study as columns: the base spec once (its arm's defaults filled in), and per column (a
/// parameter) the pointers its value goes to. A run is the base with one row of values set
/// ([`StudySpecs::spec`]); its values are kept, not planned again.
///
/// A tune or league has several bases (the base and each scenario, each also with the
/// reference's controller; a league's arenas and entrants): `bases` lists them, and each run's
/// first value is the index of its base. A value that is NaN sets nothing (its column is not
/// this run's: a reference run sets no tuned value, a scenario member draws nothing).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StudyColumns {
    /// The spec every run starts from, as JSON (with `bases`: the first of them).
    pub base: serde_json::Value,
    /// Per column, the pointers its value goes to (several: tied).
    pub columns: Vec<Vec<String>>,
    /// The specs runs start from, when there are several (a run's first value picks one).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub bases: Vec<serde_json::Value>,
}

/// One base of a study, ready for its runs: as JSON, set in place (every run sets the same
/// pointers), as JSON untouched (what a column a run does not set goes back to), and as a spec.
struct ReadyBase {
    scratch: serde_json::Value,
    pristine: serde_json::Value,
    spec: SimulationSpec,
}

/// Builds a study's runs' specs: each base as a spec once, and per run only the sections its
/// pointers reach (`robot`, `controller`, ...) read again from the base as JSON with the run's
/// values set (the spec the whole document would give, at a fraction of reading it whole).
pub struct StudySpecs<'a> {
    columns: &'a StudyColumns,
    /// Per base, once a run has used it.
    ready: Vec<Option<ReadyBase>>,
    /// The top-level members the pointers reach.
    sections: Vec<String>,
    /// Per column, per pointer, its reference tokens unescaped (read once, not per run).
    tokens: Vec<Vec<Vec<String>>>,
}

impl StudySpecs<'_> {
    /// The run with these values: its base with each column's pointers set.
    pub fn spec(&mut self, values: &[f64]) -> Result<SimulationSpec, String> {
        let (which, values) = match self.columns.bases.len() {
            0 => (0, values),
            n => match values.split_first() {
                Some((&b, rest)) if b >= 0.0 && b < n as f64 && b.fract() == 0.0 => (b as usize, rest),
                _ => return Err(format!("a run's base must be one of its {n} bases")),
            },
        };
        if self.ready[which].is_none() {
            let pristine = self.columns.bases.get(which).unwrap_or(&self.columns.base).clone();
            let spec = SimulationSpec::deserialize(&pristine).map_err(|e| e.to_string())?;
            self.ready[which] = Some(ReadyBase { scratch: pristine.clone(), pristine, spec });
        }
        let base = self.ready[which].as_mut().expect("made ready above");
        let columns = self.columns.columns.iter().zip(&self.tokens).zip(values);
        // Columns that are not this run's first, back to its base's values (a pointer of another
        // base may address nothing in this one); then the run's values, in column order.
        for ((_, tokens), _) in columns.clone().filter(|(_, v)| v.is_nan()) {
            for tokens in tokens {
                if let (Some(slot), Some(pristine)) =
                    (slot_at(&mut base.scratch, tokens), slot_at(&mut base.pristine, tokens))
                {
                    *slot = pristine.clone();
                }
            }
        }
        for ((pointers, tokens), value) in columns.filter(|(_, v)| !v.is_nan()) {
            let number =
                serde_json::Number::from_f64(*value).ok_or_else(|| format!("{value} is not finite"))?;
            for (p, tokens) in pointers.iter().zip(tokens) {
                let slot = slot_at(&mut base.scratch, tokens)
                    .ok_or_else(|| format!("{p:?} addresses nothing in the base"))?;
                *slot = serde_json::Value::Number(number.clone());
            }
        }
        let mut spec = base.spec.clone();
        for section in &self.sections {
            let part = match section.split_once('/') {
                Some((top, member)) => &base.scratch[top][member],
                None => &base.scratch[section.as_str()],
            };
            let read = |e: serde_json::Error| format!("/{section}: {e}");
            match section.as_str() {
                // The arm a pointer reaches, not both (a Monte Carlo study of the plant).
                "robot/actual" => spec.robot.actual = Deserialize::deserialize(part).map_err(read)?,
                "robot/nominal" => spec.robot.nominal = Deserialize::deserialize(part).map_err(read)?,
                "robot" => spec.robot = Deserialize::deserialize(part).map_err(read)?,
                "initial_state" => spec.initial_state = Deserialize::deserialize(part).map_err(read)?,
                "trajectory" => spec.trajectory = Deserialize::deserialize(part).map_err(read)?,
                "disturbances" => spec.disturbances = Deserialize::deserialize(part).map_err(read)?,
                "controller" => spec.controller = Deserialize::deserialize(part).map_err(read)?,
                "simulation" => spec.simulation = Deserialize::deserialize(part).map_err(read)?,
                "record" => spec.record = Deserialize::deserialize(part).map_err(read)?,
                "metrics" => spec.metrics = Deserialize::deserialize(part).map_err(read)?,
                // A number anywhere else (none is a spec field today): the whole document.
                _ => return SimulationSpec::deserialize(&base.scratch).map_err(|e| e.to_string()),
            }
        }
        Ok(spec)
    }
}

/// A JSON Pointer's reference tokens, unescaped (RFC 6901).
fn reference_tokens(pointer: &str) -> Vec<String> {
    pointer.split('/').skip(1).map(|t| t.replace("~1", "/").replace("~0", "~")).collect()
}

/// The value at a pointer's tokens, as `serde_json::Value::pointer_mut` finds it (an array
/// index is decimal digits without a leading zero).
fn slot_at<'v>(value: &'v mut serde_json::Value, tokens: &[String]) -> Option<&'v mut serde_json::Value> {
    tokens.iter().try_fold(value, |v, token| match v {
        serde_json::Value::Object(map) => map.get_mut(token),
        serde_json::Value::Array(list) => {
            let digits = !token.is_empty() && token.bytes().all(|b| b.is_ascii_digit());
            let index: usize =
                (digits && (token == "0" || !token.starts_with('0'))).then(|| token.parse().ok())??;
            list.get_mut(index)
        }
        _ => None,
    })
}

/// The part of a spec a pointer's run reads again: its top-level member, or the arm it sets
/// (`robot/actual`, `robot/nominal`).
fn section_of(pointer: &str) -> Option<String> {
    let mut segments = pointer.split('/').skip(1);
    let top = segments.next()?;
    match (top, segments.next()) {
        ("robot", Some(arm @ ("actual" | "nominal"))) if segments.next().is_some() => {
            Some(format!("robot/{arm}"))
        }
        _ => Some(top.to_string()),
    }
}

/// A study's columns and every run's values, run after run (`count x columns`).
#[derive(Debug, Clone, PartialEq)]
pub struct StudyValues {
    /// The base and the columns.
    pub columns: StudyColumns,
    /// Run `k`'s values are `values[k * width..(k + 1) * width]`.
    pub values: Vec<f64>,
    /// Runs.
    pub count: usize,
}

impl StudyColumns {
    /// Values per run (the base's index first, when there are several bases).
    pub fn width(&self) -> usize {
        self.columns.len() + usize::from(!self.bases.is_empty())
    }

    /// Where a run's column values start in its row (after its base's index, if any).
    pub fn first_column(&self) -> usize {
        usize::from(!self.bases.is_empty())
    }

    /// What builds this study's runs' specs ([`StudySpecs::spec`]); fails when the base is no spec.
    pub fn specs(&self) -> Result<StudySpecs<'_>, String> {
        let base = SimulationSpec::deserialize(&self.base).map_err(|e| e.to_string())?;
        let mut sections: Vec<String> = self.columns.iter().flatten().filter_map(|p| section_of(p)).collect();
        sections.sort();
        sections.dedup();
        // A pointer into the whole of `robot` (or one of its other members) reads it whole.
        if sections.iter().any(|s| s == "robot") {
            sections.retain(|s| !s.starts_with("robot/"));
        }
        let tokens =
            self.columns.iter().map(|set| set.iter().map(|p| reference_tokens(p)).collect()).collect();
        let mut ready: Vec<Option<ReadyBase>> = (0..self.bases.len().max(1)).map(|_| None).collect();
        if self.bases.is_empty() {
            let pristine = self.base.clone();
            ready[0] = Some(ReadyBase { scratch: pristine.clone(), pristine, spec: base });
        }
        Ok(StudySpecs { columns: self, ready, sections, tokens })
    }

    /// The parameter values of a run, one per pointer it sets, as a run's table row names them.
    pub fn parameters(&self, values: &[f64]) -> Vec<ParameterValue> {
        self.columns
            .iter()
            .zip(&values[self.first_column()..])
            .filter(|(_, v)| !v.is_nan())
            .flat_map(|(pointers, v)| {
                pointers.iter().map(|p| ParameterValue { pointer: p.clone(), value: *v })
            })
            .collect()
    }
}

/// A sweep's columns and values, every value checked (its pointers address numbers, its lists
/// are finite), no run's spec built.
pub(crate) fn sweep_values(sweep: &SweepSpec, max_runs: usize) -> Result<StudyValues, Vec<Problem>> {
    let plan = SweepAxes::plan(sweep, max_runs)?;
    let mut values = Vec::with_capacity(plan.count * plan.lists.len());
    for index in 0..plan.count {
        values.extend(plan.values(index));
    }
    let columns = StudyColumns { base: plan.base, columns: plan.targets, bases: Vec::new() };
    Ok(StudyValues { columns, values, count: plan.count })
}

/// A Monte Carlo study's columns and draws (sample k's from (seed, k)).
pub(crate) fn monte_carlo_values(mc: &MonteCarloSpec, max_runs: usize) -> Result<StudyValues, Vec<Problem>> {
    let base = monte_carlo_base(mc, max_runs)?;
    let mut values = Vec::with_capacity(mc.samples * mc.parameters.len());
    for index in 0..mc.samples {
        values.extend(draw(mc.seed, index, &mc.parameters).into_iter().map(|p| p.value));
    }
    let columns = mc.parameters.iter().map(|p| vec![p.pointer.clone()]).collect();
    Ok(StudyValues { columns: StudyColumns { base, columns, bases: Vec::new() }, values, count: mc.samples })
}

pub(crate) fn sweep_runs(sweep: &SweepSpec, max_runs: usize) -> Result<Vec<PlannedRun>, Vec<Problem>> {
    let plan = SweepAxes::plan(sweep, max_runs)?;
    (0..plan.count)
        .map(|index| {
            let parameters = plan
                .targets
                .iter()
                .zip(plan.values(index))
                .flat_map(|(t, value)| t.iter().map(move |p| ParameterValue { pointer: p.clone(), value }))
                .collect::<Vec<_>>();
            instantiate(&plan.base, &parameters, index).map_err(|p| vec![p])
        })
        .collect()
}

impl Distribution {
    /// Ok, or where (below the distribution's pointer) and what the problem is.
    pub(crate) fn check(&self) -> Result<(), (&'static str, String)> {
        let finite = |at: &'static str, v: f64| {
            if v.is_finite() { Ok(()) } else { Err((at, format!("must be finite, got {v}"))) }
        };
        match *self {
            Distribution::CorrelatedNormal { mean, ref covariance, low, high, .. } => {
                finite("/mean", mean)?;
                covariance.iter().try_for_each(|v| finite("/covariance", *v))?;
                if let Some(low) = low {
                    finite("/low", low)?;
                    if low >= mean {
                        return Err(("/low", format!("must lie below the mean {mean}, got {low}")));
                    }
                }
                if let Some(high) = high {
                    finite("/high", high)?;
                    if high <= mean {
                        return Err(("/high", format!("must lie above the mean {mean}, got {high}")));
                    }
                }
                Ok(())
            }
            Distribution::Uniform { low, high } => {
                finite("/low", low)?;
                finite("/high", high)?;
                if high > low {
                    Ok(())
                } else {
                    Err(("/high", format!("high must exceed low = {low}, got {high}")))
                }
            }
            Distribution::Normal { mean, std } => {
                finite("/mean", mean)?;
                finite("/std", std)?;
                if std >= 0.0 {
                    Ok(())
                } else {
                    Err(("/std", format!("a standard deviation must not be negative, got {std}")))
                }
            }
            Distribution::LogUniform { low, high } => {
                if low.is_nan() || low <= 0.0 {
                    return Err(("/low", format!("a log-uniform low must be positive, got {low}")));
                }
                finite("/high", high)?;
                if high > low {
                    Ok(())
                } else {
                    Err(("/high", format!("high must exceed low = {low}, got {high}")))
                }
            }
        }
    }

    /// A draw of an independent distribution (a correlated one is drawn with its group).
    fn sample(&self, rng: &mut ChaCha8Rng) -> f64 {
        match *self {
            Distribution::CorrelatedNormal { .. } => unreachable!("drawn with its group"),
            Distribution::Uniform { low, high } => low + (high - low) * rand::RngExt::random::<f64>(rng),
            Distribution::Normal { mean, std } => {
                let z: f64 = StandardNormal.sample(rng);
                mean + std * z
            }
            Distribution::LogUniform { low, high } => {
                (low.ln() + (high.ln() - low.ln()) * rand::RngExt::random::<f64>(rng)).exp()
            }
        }
    }
}

/// A Monte Carlo study's base as JSON, its sample count and distributions checked.
fn monte_carlo_base(mc: &MonteCarloSpec, max_runs: usize) -> Result<serde_json::Value, Vec<Problem>> {
    if mc.samples == 0 {
        return Err(vec![Problem::new("/samples", "at least one sample is needed")]);
    }
    check_count(mc.samples, max_runs, "/samples")?;
    let pointers: Vec<&str> = mc.parameters.iter().map(|p| p.pointer.as_str()).collect();
    let base = base_value(&mc.base, &pointers)?;
    let problems: Vec<Problem> = distribution_problems(&mc.parameters)
        .into_iter()
        .map(|(i, at, e)| Problem::new(format!("/parameters/{i}/distribution{at}"), e))
        .collect();
    if problems.is_empty() { Ok(base) } else { Err(problems) }
}

pub(crate) fn monte_carlo_runs(
    mc: &MonteCarloSpec,
    max_runs: usize,
) -> Result<Vec<PlannedRun>, Vec<Problem>> {
    let base = monte_carlo_base(mc, max_runs)?;
    (0..mc.samples)
        .map(|index| instantiate(&base, &draw(mc.seed, index, &mc.parameters), index).map_err(|p| vec![p]))
        .collect()
}

/// Every problem of `parameters`' distributions: (parameter, where below its distribution,
/// what), each distribution alone, then each correlated group as a whole (one row per member,
/// symmetric, positive definite).
pub(crate) fn distribution_problems(parameters: &[RandomParameter]) -> Vec<(usize, &'static str, String)> {
    let mut problems: Vec<(usize, &'static str, String)> = parameters
        .iter()
        .enumerate()
        .filter_map(|(i, p)| p.distribution.check().err().map(|(at, e)| (i, at, e)))
        .collect();
    let mut seen: Vec<&str> = Vec::new();
    for p in parameters {
        let Distribution::CorrelatedNormal { group, .. } = &p.distribution else { continue };
        if seen.contains(&group.as_str()) {
            continue;
        }
        seen.push(group);
        let members = group_members(parameters, group);
        let m = members.len();
        if let Some(member) = members.iter().find(|member| member.covariance.len() != m) {
            let (i, row) = (member.index, member.covariance);
            problems.push((
                i,
                "/covariance",
                format!("needs one entry per member of group {group:?} ({m}), got {}", row.len()),
            ));
            continue;
        }
        let sigma = nalgebra::DMatrix::from_fn(m, m, |r, c| members[r].covariance[c]);
        let scale = sigma.amax().max(f64::MIN_POSITIVE);
        if let Some((r, c)) = (0..m)
            .flat_map(|r| (0..m).map(move |c| (r, c)))
            .find(|&(r, c)| (sigma[(r, c)] - sigma[(c, r)]).abs() > 1e-12 * scale)
        {
            problems.push((members[r].index, "/covariance", format!("the group's covariance must be symmetric: entry {c} is {}, and member {c}'s entry {r} is {}", sigma[(r, c)], sigma[(c, r)])));
        } else if sigma.cholesky().is_none() {
            problems.push((
                members[0].index,
                "/covariance",
                format!("the covariance of group {group:?} is not positive definite"),
            ));
        }
    }
    problems
}

/// One member of a correlated group.
struct Member<'a> {
    /// Its index among the parameters.
    index: usize,
    mean: f64,
    covariance: &'a [f64],
    low: f64,
    high: f64,
}

/// The members of a correlated group, in the order they are listed.
fn group_members<'a>(parameters: &'a [RandomParameter], group: &str) -> Vec<Member<'a>> {
    parameters
        .iter()
        .enumerate()
        .filter_map(|(index, p)| match &p.distribution {
            Distribution::CorrelatedNormal { group: g, mean, covariance, low, high } if g == group => {
                Some(Member {
                    index,
                    mean: *mean,
                    covariance: covariance.as_slice(),
                    low: low.unwrap_or(f64::NEG_INFINITY),
                    high: high.unwrap_or(f64::INFINITY),
                })
            }
            _ => None,
        })
        .collect()
}

/// Draws of a truncated group before its members are clamped to their bounds.
const GROUP_REDRAWS: usize = 1000;

/// One draw of a correlated group: mean + L z, L the Cholesky factor of its covariance and z
/// standard normals drawn in the members' order; drawn again while a member is out of bounds.
fn draw_group(parameters: &[RandomParameter], group: &str, rng: &mut ChaCha8Rng) -> Vec<f64> {
    let members = group_members(parameters, group);
    let m = members.len();
    let sigma = nalgebra::DMatrix::from_fn(m, m, |r, c| members[r].covariance[c]);
    let l = sigma.cholesky().expect("validated positive definite").l();
    let mut values = Vec::new();
    for _ in 0..GROUP_REDRAWS {
        let z = nalgebra::DVector::from_iterator(m, (0..m).map(|_| StandardNormal.sample(rng)));
        let x = l.clone() * z;
        values = members.iter().enumerate().map(|(k, member)| member.mean + x[k]).collect();
        if members.iter().zip(&values).all(|(member, v)| (member.low..=member.high).contains(v)) {
            return values;
        }
    }
    members.iter().zip(values).map(|(member, v)| v.clamp(member.low, member.high)).collect()
}

/// Sample `index`'s values of `parameters`: they depend only on (seed, index).
pub(crate) fn draw(seed: u64, index: usize, parameters: &[RandomParameter]) -> Vec<ParameterValue> {
    let mut key = [0u8; 32];
    key[..8].copy_from_slice(&seed.to_le_bytes());
    key[8..16].copy_from_slice(&(index as u64).to_le_bytes());
    let mut rng = ChaCha8Rng::from_seed(key);
    // A correlated group is drawn whole where its first member is listed.
    let mut groups: Vec<(&str, Vec<f64>, usize)> = Vec::new();
    parameters
        .iter()
        .map(|p| {
            let value = match &p.distribution {
                Distribution::CorrelatedNormal { group, .. } => {
                    let at = match groups.iter().position(|(g, _, _)| g == group) {
                        Some(at) => at,
                        None => {
                            groups.push((group, draw_group(parameters, group, &mut rng), 0));
                            groups.len() - 1
                        }
                    };
                    let (_, values, next) = &mut groups[at];
                    *next += 1;
                    values[*next - 1]
                }
                d => d.sample(&mut rng),
            };
            ParameterValue { pointer: p.pointer.clone(), value }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The tokens read once find what `pointer_mut` finds, and nothing where it finds nothing.
    #[test]
    fn pointer_tokens_address_what_serde_jsons_pointer_does() {
        let document = serde_json::json!({
            "a": {"b": [1, {"c": 2}], "d/e": 3, "f~g": 4, "": 5},
            "list": [10, 11, 12]
        });
        for pointer in [
            "", "/a", "/a/b/0", "/a/b/1/c", "/a/d~1e", "/a/f~0g", "/a/", "/list/2", "/list/3", "/list/01",
            "/list/+1", "/list/-", "/list/", "/a/b/0/x", "/missing", "/a/d~01e",
        ] {
            let mut ours = document.clone();
            let mut theirs = document.clone();
            assert_eq!(
                slot_at(&mut ours, &reference_tokens(pointer)).map(|v| v.clone()),
                theirs.pointer_mut(pointer).map(|v| v.clone()),
                "{pointer:?}"
            );
        }
    }

    #[test]
    fn a_correlated_group_is_drawn_with_its_covariance() {
        let member = |pointer: &str, mean: f64, covariance: Vec<f64>| RandomParameter {
            pointer: pointer.into(),
            distribution: Distribution::CorrelatedNormal {
                group: "id".into(),
                mean,
                covariance,
                low: None,
                high: None,
            },
        };
        let parameters = vec![
            member("/a", 1.0, vec![4.0, 1.2]),
            RandomParameter {
                pointer: "/u".into(),
                distribution: Distribution::Uniform { low: 0.0, high: 1.0 },
            },
            member("/b", -2.0, vec![1.2, 1.0]),
        ];
        assert!(distribution_problems(&parameters).is_empty());
        let draws: Vec<[f64; 2]> = (0..20_000)
            .map(|k| {
                let d = draw(3, k, &parameters);
                [d[0].value, d[2].value]
            })
            .collect();
        let n = draws.len() as f64;
        let mean = [draws.iter().map(|d| d[0]).sum::<f64>() / n, draws.iter().map(|d| d[1]).sum::<f64>() / n];
        let cov = |a: usize, b: usize| {
            draws.iter().map(|d| (d[a] - mean[a]) * (d[b] - mean[b])).sum::<f64>() / (n - 1.0)
        };
        // Standard errors at 20,000 draws: about 0.014 on the means, 0.04 on the variance 4.
        assert!((mean[0] - 1.0).abs() < 0.05 && (mean[1] + 2.0).abs() < 0.03, "{mean:?}");
        assert!(
            (cov(0, 0) - 4.0).abs() < 0.15
                && (cov(1, 1) - 1.0).abs() < 0.04
                && (cov(0, 1) - 1.2).abs() < 0.06
        );
        // Deterministic in (seed, index).
        assert_eq!(draw(3, 17, &parameters), draw(3, 17, &parameters));
        // A covariance that is not one.
        let bad = vec![member("/a", 1.0, vec![1.0, 2.0]), member("/b", 0.0, vec![2.0, 1.0])];
        assert!(distribution_problems(&bad)[0].2.contains("not positive definite"));
        let bad = vec![member("/a", 1.0, vec![1.0, 0.5]), member("/b", 0.0, vec![0.4, 1.0])];
        assert!(distribution_problems(&bad)[0].2.contains("symmetric"));
        let bad = vec![member("/a", 1.0, vec![1.0]), member("/b", 0.0, vec![0.0, 1.0])];
        assert!(distribution_problems(&bad)[0].2.contains("one entry per member"));
    }

    #[test]
    fn a_bounded_group_is_drawn_within_its_bounds_as_a_truncated_normal() {
        let member = |pointer: &str, mean: f64, covariance: Vec<f64>, low, high| RandomParameter {
            pointer: pointer.into(),
            distribution: Distribution::CorrelatedNormal { group: "id".into(), mean, covariance, low, high },
        };
        // A mass of 0.5 +- 1 that cannot be negative, correlated with a level that cannot be positive.
        let parameters = vec![
            member("/m", 0.5, vec![1.0, -0.3], Some(0.0), None),
            member("/c", -1.0, vec![-0.3, 1.0], None, Some(0.0)),
        ];
        assert!(distribution_problems(&parameters).is_empty());
        let draws: Vec<(f64, f64)> = (0..20_000)
            .map(|k| {
                let d = draw(5, k, &parameters);
                (d[0].value, d[1].value)
            })
            .collect();
        assert!(draws.iter().all(|&(m, c)| m >= 0.0 && c <= 0.0));
        // Truncation moves the mean inwards: a normal of mean 0.5, std 1 cut at 0 has mean
        // 0.5 + phi(0.5) / Phi(0.5) = 1.0092 (the second member's cut shifts it little more).
        let mean = draws.iter().map(|d| d.0).sum::<f64>() / draws.len() as f64;
        assert!(mean > 0.95 && mean < 1.15, "{mean}");
        // Bounds must enclose the mean.
        let bad = vec![member("/m", 0.5, vec![1.0], Some(0.5), None)];
        assert!(distribution_problems(&bad)[0].2.contains("below the mean"));
        let bad = vec![member("/m", 0.5, vec![1.0], None, Some(0.1))];
        assert!(distribution_problems(&bad)[0].2.contains("above the mean"));
    }

    #[test]
    fn a_star_stands_for_every_index_of_the_array_there() {
        let spec = serde_json::json!({"controller": {"kp": [1.0, 2.0, 3.0], "gains": {"a": 1.0}}, "m": [[1.0, 2.0], [3.0]]});
        assert_eq!(
            expand_wildcards(&spec, "/p", "/controller/kp/*").unwrap(),
            ["/controller/kp/0", "/controller/kp/1", "/controller/kp/2"]
        );
        assert_eq!(expand_wildcards(&spec, "/p", "/m/*/0").unwrap(), ["/m/0/0", "/m/1/0"]);
        assert_eq!(expand_wildcards(&spec, "/p", "/m/*/*").unwrap(), ["/m/0/0", "/m/0/1", "/m/1/0"]);
        assert_eq!(expand_wildcards(&spec, "/p", "/controller/kp/1").unwrap(), ["/controller/kp/1"]);
        let refused = expand_wildcards(&spec, "/parameters/0/pointer", "/controller/*/0").unwrap_err();
        assert_eq!(refused.pointer, "/parameters/0/pointer");
        assert!(refused.message.contains("\"/controller\" addresses an object"), "{}", refused.message);
        assert!(
            expand_wildcards(&spec, "/p", "/nothing/*").unwrap_err().message.contains("addresses nothing")
        );
    }

    #[test]
    fn a_swept_star_ties_every_joint_to_the_value() {
        let sweep: SweepSpec = serde_json::from_value(serde_json::json!({
            "base": crate::presets::find("puma560-ctc").unwrap().spec,
            "parameters": [{"pointer": "/controller/kp/*", "values": {"type": "list", "values": [10.0, 20.0]}}]
        }))
        .unwrap();
        let runs = sweep_runs(&sweep, 10).unwrap();
        assert_eq!(runs.len(), 2);
        for (run, value) in runs.iter().zip([10.0, 20.0]) {
            assert_eq!(run.parameters.len(), 6, "one value per joint, tied");
            let kp = match &run.spec.controller {
                crate::spec::ControllerSpec::Ctc(g) => g.kp.clone(),
                other => panic!("{other:?}"),
            };
            assert_eq!(kp, vec![value; 6].into());
        }
    }

    #[test]
    fn value_lists_expand_as_documented() {
        assert_eq!(
            Values::Linspace { start: 0.0, stop: 1.0, num: 5 }.expand().unwrap(),
            [0.0, 0.25, 0.5, 0.75, 1.0]
        );
        assert_eq!(
            Values::Logspace { start: 1.0, stop: 27.0, num: 4 }.expand().unwrap(),
            [1.0, 3.0, 9.0, 27.0]
        );
        assert_eq!(Values::Linspace { start: 2.0, stop: 5.0, num: 1 }.expand().unwrap(), [2.0]);
        assert!(Values::Logspace { start: 0.0, stop: 1.0, num: 3 }.expand().is_err());
        assert!(Values::List { values: vec![] }.expand().is_err());
    }

    #[test]
    fn grids_vary_the_last_parameter_fastest_and_zip_pairs_values() {
        let sweep = |combine| SweepSpec {
            base: SimulationSpec::default(),
            parameters: vec![
                SweepParameter {
                    pointer: "/controller/gamma/0".into(),
                    pointers: Vec::new(),
                    values: Values::List { values: vec![1.0, 2.0] },
                    group: None,
                },
                SweepParameter {
                    pointer: "/controller/gamma/1".into(),
                    pointers: Vec::new(),
                    values: Values::List { values: vec![3.0, 4.0] },
                    group: None,
                },
            ],
            combine,
            name: None,
            labels: Default::default(),
            keep_series: None,
        };
        let grid = sweep_runs(&sweep(Combine::Grid), 100).unwrap();
        let values: Vec<(f64, f64)> =
            grid.iter().map(|r| (r.parameters[0].value, r.parameters[1].value)).collect();
        assert_eq!(values, [(1.0, 3.0), (1.0, 4.0), (2.0, 3.0), (2.0, 4.0)]);
        let zip = sweep_runs(&sweep(Combine::Zip), 100).unwrap();
        assert_eq!(zip.len(), 2);
        assert_eq!((zip[1].parameters[0].value, zip[1].parameters[1].value), (2.0, 4.0));
        let crate::spec::ControllerSpec::CtcFuzzy(f) = &zip[1].spec.controller else { panic!() };
        assert_eq!(f.gamma, [2.0, 4.0].into());
        assert!(sweep_runs(&sweep(Combine::Grid), 3).is_err(), "run limit");
    }

    #[test]
    fn tied_pointers_take_one_value_and_groups_zip_inside_a_grid() {
        let sweep: SweepSpec = serde_json::from_value(serde_json::json!({
            "parameters": [
                {"pointers": ["/controller/gamma/0", "/controller/gamma/1"], "values": {"type": "list", "values": [1, 2, 3]}},
                {"pointer": "/controller/kp/0", "group": "gains", "values": {"type": "list", "values": [10, 20]}},
                {"pointer": "/controller/kv/0", "group": "gains", "values": {"type": "list", "values": [5, 6]}}
            ]
        }))
        .unwrap();
        let runs = sweep_runs(&sweep, 100).unwrap();
        assert_eq!(runs.len(), 6, "3 tied Gammas x 2 zipped (Kp, Kv) pairs");
        let crate::spec::ControllerSpec::CtcFuzzy(f) = &runs[5].spec.controller else { panic!() };
        assert_eq!((f.gamma[0], f.gamma[1], f.kp[0], f.kv[0]), (3.0, 3.0, 20.0, 6.0));
        let crate::spec::ControllerSpec::CtcFuzzy(f) = &runs[2].spec.controller else { panic!() };
        assert_eq!((f.gamma[0], f.kp[0], f.kv[0]), (2.0, 10.0, 5.0));
        assert_eq!(runs[0].parameters.len(), 4, "each tied pointer is named in the run's parameters");
        let mut uneven = sweep.clone();
        uneven.parameters[2].values = Values::List { values: vec![5.0] };
        let problems = sweep_runs(&uneven, 100).unwrap_err();
        assert_eq!(problems[0].pointer, "/parameters/2/values");
        assert!(problems[0].message.contains("group \"gains\""), "{problems:?}");
    }
}
