//! The gates of `torquelab sweep`: conditions on each run or on statistics
//! over the runs (`--fail-if`), and regressions against a stored baseline
//! (`--fail-if-regressed`). Parsed and checked against the arm before anything
//! runs; every parse error names what is wrong and what would be valid.

use torquelab::jobs::{MetricSummary, RunRow, RunState, Summary};
use torquelab::sim::{Metrics, RunStatus};

/// The comparison operators, longest first (so that `>=` is not read as `>`).
const OPERATORS: [&str; 4] = [">=", "<=", ">", "<"];

/// Statistics over the runs that a gate may name.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Aggregate {
    /// The median.
    P50,
    /// The 95th percentile (nearest rank).
    P95,
    /// The mean.
    Mean,
    /// The largest value.
    Max,
}

impl Aggregate {
    const ALL: [(&'static str, Aggregate); 4] = [
        ("p50", Aggregate::P50),
        ("p95", Aggregate::P95),
        ("mean", Aggregate::Mean),
        ("max", Aggregate::Max),
    ];

    fn name(self) -> &'static str {
        Self::ALL.iter().find(|(_, a)| *a == self).map_or("?", |(n, _)| n)
    }

    /// This statistic of one metric on one joint (the job summary's, so that
    /// a gate and `GET /v1/jobs/{id}` agree).
    fn of(self, s: &MetricSummary) -> f64 {
        match self {
            Aggregate::P50 => s.median,
            Aggregate::P95 => s.p95,
            Aggregate::Mean => s.mean,
            Aggregate::Max => s.max,
        }
    }
}

/// Which joints a gate looks at.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Joints {
    /// Fails when any joint meets the condition.
    Any,
    /// Fails when every joint does.
    All,
    /// Joint `j` (from 1).
    One(usize),
}

/// What a gate measures: a metric of each run, or a statistic over the runs, on some joints.
#[derive(Debug, Clone, PartialEq)]
pub struct Measure {
    /// A statistic over the runs, or none for each run on its own.
    pub aggregate: Option<Aggregate>,
    /// The metric's name in the result document.
    pub metric: String,
    /// The joints.
    pub joints: Joints,
}

impl Measure {
    fn label(&self, joint: usize) -> String {
        match self.aggregate {
            Some(a) => format!("{}({})[{}]", a.name(), self.metric, joint + 1),
            None => format!("{}[{}]", self.metric, joint + 1),
        }
    }

    /// Fails when `joint` names a joint the arm does not have.
    pub fn check_joints(&self, joints: usize, text: &str) -> Result<(), String> {
        match self.joints {
            Joints::One(j) if j > joints => Err(format!(
                "{text:?}: the arm has {joints} joint{}, so joint {j} does not exist (joints are numbered from 1; `any` and `all` name them together)",
                if joints == 1 { "" } else { "s" }
            )),
            _ => Ok(()),
        }
    }

    /// The joints this measure looks at, of `n`.
    fn selected(&self, n: usize) -> Vec<usize> {
        match self.joints {
            Joints::One(j) => vec![j - 1],
            Joints::Any | Joints::All => (0..n).collect(),
        }
    }

    /// Combines per-joint verdicts: `any`/one joint fail on any hit, `all` only when all hit.
    fn combine(&self, hits: usize, looked: usize) -> bool {
        match self.joints {
            Joints::All => looked > 0 && hits == looked,
            Joints::Any | Joints::One(_) => hits > 0,
        }
    }
}

/// A `--fail-if` gate: `MEASURE OP VALUE`.
#[derive(Debug, Clone, PartialEq)]
pub struct Gate {
    /// What it measures.
    pub measure: Measure,
    op: &'static str,
    value: f64,
    /// The gate as written.
    pub text: String,
}

/// A `--fail-if-regressed` gate: `MEASURE > LIMIT` or `> LIMIT%`, against a baseline.
#[derive(Debug, Clone, PartialEq)]
pub struct Regression {
    /// What it compares.
    pub measure: Measure,
    /// The increase allowed.
    limit: f64,
    /// Whether `limit` is a percentage of the baseline's value.
    relative: bool,
    /// The gate as written.
    pub text: String,
}

fn holds(op: &str, v: f64, bound: f64) -> bool {
    match op {
        ">" => v > bound,
        ">=" => v >= bound,
        "<" => v < bound,
        _ => v <= bound,
    }
}

/// The valid name nearest to `given` (by edit distance), if any is near.
pub fn nearest<'a>(given: &str, valid: impl IntoIterator<Item = &'a str>) -> Option<&'a str> {
    valid
        .into_iter()
        .map(|v| (strsim::levenshtein(given, v), v))
        .filter(|(d, v)| *d <= 3.max(v.len() / 3))
        .min_by_key(|(d, _)| *d)
        .map(|(_, v)| v)
}

/// Splits `text` at its comparison operator; refuses operators that are not one.
fn split_operator(text: &str) -> Result<(&str, &'static str, &str), String> {
    let expected = "expected MEASURE OP VALUE with OP one of >, >=, <, <=";
    for wrong in ["=>", "=<", "==", "!=", "=", "≥", "≤"] {
        if let Some(at) = text.find(wrong) {
            let before = &text[..at];
            // `>=` and `<=` contain `=`: only an `=` not part of them is wrong.
            let part_of_valid = wrong == "=" && (before.ends_with('>') || before.ends_with('<'));
            if !part_of_valid {
                return Err(format!("{text:?}: `{wrong}` is not an operator; {expected}"));
            }
        }
    }
    let (at, op) = OPERATORS
        .iter()
        .filter_map(|op| text.find(op).map(|i| (i, *op)))
        .min_by_key(|(i, op)| (*i, std::cmp::Reverse(op.len())))
        .ok_or_else(|| format!("{text:?}: no operator; {expected}"))?;
    Ok((text[..at].trim(), op, text[at + op.len()..].trim()))
}

/// Parses `[AGG(]METRIC[)][JOINT]`.
fn parse_measure(lhs: &str, text: &str) -> Result<Measure, String> {
    let (body, joints) = match lhs.rsplit_once('[') {
        Some((body, rest)) if !body.is_empty() => {
            let inside = rest.strip_suffix(']').ok_or_else(|| format!("{text:?}: missing `]`"))?.trim();
            let joints = match inside {
                "all" => Joints::All,
                "any" => Joints::Any,
                j => Joints::One(j.parse::<usize>().ok().filter(|j| *j >= 1).ok_or_else(|| {
                    format!("{text:?}: `[{inside}]`: a joint is a number from 1, `any` or `all`")
                })?),
            };
            (body.trim(), joints)
        }
        _ => (lhs, Joints::Any),
    };
    let (aggregate, metric) = match body.split_once('(') {
        Some((name, rest)) => {
            let metric = rest.strip_suffix(')').ok_or_else(|| format!("{text:?}: missing `)`"))?.trim();
            let aggregate =
                Aggregate::ALL.iter().find(|(n, _)| *n == name.trim()).map(|(_, a)| *a).ok_or_else(|| {
                    let names: Vec<&str> = Aggregate::ALL.iter().map(|(n, _)| *n).collect();
                    let hint = nearest(name.trim(), names.iter().copied())
                        .map_or(String::new(), |n| format!(" (did you mean `{n}`?)"));
                    format!(
                        "{text:?}: unknown statistic `{}`{hint}; statistics are {}",
                        name.trim(),
                        names.join(", ")
                    )
                })?;
            (Some(aggregate), metric)
        }
        None => (None, body),
    };
    if !Metrics::NAMES.contains(&metric) {
        let hint = nearest(metric, Metrics::NAMES.iter().copied())
            .map_or(String::new(), |n| format!(" (did you mean `{n}`?)"));
        return Err(format!(
            "{text:?}: unknown metric `{metric}`{hint}; metrics are {}",
            Metrics::NAMES.join(", ")
        ));
    }
    Ok(Measure { aggregate, metric: metric.into(), joints })
}

impl Gate {
    /// Parses `MEASURE OP VALUE`, e.g. `rms_error_tail[2] > 0.05` or `p95(max_abs_torque)[any] >= 150`.
    pub fn parse(text: &str) -> Result<Self, String> {
        let (lhs, op, rhs) = split_operator(text)?;
        let measure = parse_measure(lhs, text)?;
        let value: f64 =
            rhs.parse().map_err(|_| format!("{text:?}: the right-hand side `{rhs}` must be a number"))?;
        Ok(Self { measure, op, value, text: text.into() })
    }

    /// The failures of this gate on one run, as sentences (per-run gates only).
    pub fn run_failures(&self, row: &RunRow) -> Vec<String> {
        if self.measure.aggregate.is_some() {
            return Vec::new();
        }
        let Some(values) = row.metrics.as_ref().and_then(|m| m.by_name(&self.measure.metric)) else {
            return Vec::new();
        };
        let looked = self.measure.selected(values.len());
        let hits: Vec<String> = looked
            .iter()
            .filter(|j| holds(self.op, values[**j], self.value))
            .map(|j| format!("{} = {:.6} {} {}", self.measure.label(*j), values[*j], self.op, self.value))
            .collect();
        if self.measure.combine(hits.len(), looked.len()) { hits } else { Vec::new() }
    }

    /// The failures of this gate over the runs (aggregate gates only), from the job's summary.
    pub fn aggregate_failures(&self, summary: &Summary) -> Vec<String> {
        let Some(aggregate) = self.measure.aggregate else { return Vec::new() };
        let per_joint = summary.metrics.get(&self.measure.metric).cloned().unwrap_or_default();
        let looked = self.measure.selected(per_joint.len());
        let hits: Vec<String> = looked
            .iter()
            .filter_map(|j| per_joint[*j].as_ref().map(|s| (*j, aggregate.of(s))))
            .filter(|(_, v)| holds(self.op, *v, self.value))
            .map(|(j, v)| format!("{} = {v:.6} {} {}", self.measure.label(j), self.op, self.value))
            .collect();
        if self.measure.combine(hits.len(), looked.len()) { hits } else { Vec::new() }
    }
}

impl Regression {
    /// Parses `MEASURE > LIMIT` (an absolute increase) or `MEASURE > LIMIT%` (relative).
    pub fn parse(text: &str) -> Result<Self, String> {
        let (lhs, op, rhs) = split_operator(text)?;
        if op != ">" {
            return Err(format!("{text:?}: a regression gate reads MEASURE > LIMIT or MEASURE > LIMIT%"));
        }
        let measure = parse_measure(lhs, text)?;
        let (number, relative) = match rhs.strip_suffix('%') {
            Some(n) => (n.trim(), true),
            None => (rhs, false),
        };
        let limit: f64 =
            number.parse().ok().filter(|l: &f64| l.is_finite() && *l >= 0.0).ok_or_else(|| {
                format!("{text:?}: the limit `{rhs}` must be a number at least 0, or a percentage")
            })?;
        Ok(Self { measure, limit, relative, text: text.into() })
    }

    fn allowed(&self, base: f64) -> f64 {
        if self.relative { base + base.abs() * self.limit / 100.0 } else { base + self.limit }
    }

    fn describe(&self, label: &str, base: f64, now: f64) -> String {
        let change = if base != 0.0 {
            format!(" ({:+.1}%)", 100.0 * (now - base) / base.abs())
        } else {
            String::new()
        };
        let limit = if self.relative { format!("+{}%", self.limit) } else { format!("+{}", self.limit) };
        format!("{label}: {base:.6} -> {now:.6}{change}, limit {limit}")
    }

    /// Every comparison this gate makes against `baseline` (what moved, by how much)
    /// and whether it failed. A per-run gate compares run by run and needs the
    /// runs to match the baseline's (same count and parameters).
    pub fn compare(
        &self,
        rows: &[RunRow],
        summary: &Summary,
        baseline: &Baseline,
    ) -> Result<Vec<(String, bool)>, String> {
        let mut out = Vec::new();
        match self.measure.aggregate {
            Some(aggregate) => {
                let now = summary.metrics.get(&self.measure.metric).cloned().unwrap_or_default();
                let base = baseline.summary.metrics.get(&self.measure.metric).cloned().unwrap_or_default();
                let looked = self.measure.selected(now.len().min(base.len()));
                let mut hits = 0;
                for j in &looked {
                    let (Some(n), Some(b)) = (&now[*j], &base[*j]) else { continue };
                    let (n, b) = (aggregate.of(n), aggregate.of(b));
                    let failed = n > self.allowed(b);
                    hits += usize::from(failed);
                    out.push((self.describe(&self.measure.label(*j), b, n), failed));
                }
                let failed = self.measure.combine(hits, looked.len());
                for entry in &mut out {
                    entry.1 &= failed;
                }
            }
            None => {
                if !baseline.matches(rows) {
                    return Err(format!(
                        "{:?}: the runs do not match the baseline's ({} runs against {}, or other parameters), so they cannot be compared run by run; compare a statistic instead, e.g. `p95({})`",
                        self.text,
                        rows.len(),
                        baseline.runs.len(),
                        self.measure.metric
                    ));
                }
                for (row, base) in rows.iter().zip(&baseline.runs) {
                    let values =
                        |r: &RunRow| r.metrics.as_ref().and_then(|m| m.by_name(&self.measure.metric));
                    let (Some(now), Some(then)) = (values(row), values(base)) else { continue };
                    let looked = self.measure.selected(now.len().min(then.len()));
                    let verdicts: Vec<(usize, bool)> =
                        looked.iter().map(|j| (*j, now[*j] > self.allowed(then[*j]))).collect();
                    let hits = verdicts.iter().filter(|(_, f)| *f).count();
                    let failed = self.measure.combine(hits, looked.len());
                    for (j, hit) in verdicts {
                        let label = format!("run {} {}", row.index, self.measure.label(j));
                        out.push((self.describe(&label, then[j], now[j]), hit && failed));
                    }
                }
            }
        }
        Ok(out)
    }
}

/// What a regression gate compares with: an earlier sweep's runs and summary.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Baseline {
    /// The format, for later readers.
    pub torquelab_baseline: u32,
    /// Its runs (parameters, state, metrics).
    pub runs: Vec<RunRow>,
    /// Statistics over them.
    pub summary: Summary,
}

impl Baseline {
    /// A baseline of these runs.
    pub fn of(rows: &[RunRow], summary: &Summary) -> Self {
        Self { torquelab_baseline: 1, runs: rows.to_vec(), summary: summary.clone() }
    }

    /// Reads a baseline written by `--write-baseline` (JSON) or a per-run CSV written by `--csv`.
    pub fn read(path: &std::path::Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("reading the baseline {}: {e}", path.display()))?;
        if text.trim_start().starts_with('{') {
            return serde_json::from_str(&text).map_err(|e| format!("the baseline {}: {e}", path.display()));
        }
        let rows = crate::cli::report::rows_from_csv(&text)
            .map_err(|e| format!("the baseline {}: {e}", path.display()))?;
        Ok(Self::of(&rows, &summary_of(&rows)))
    }

    /// True when `rows` are the same runs as the baseline's (count and parameters).
    fn matches(&self, rows: &[RunRow]) -> bool {
        rows.len() == self.runs.len()
            && rows.iter().zip(&self.runs).all(|(a, b)| {
                a.parameters.len() == b.parameters.len()
                    && a.parameters
                        .iter()
                        .zip(&b.parameters)
                        .all(|(p, q)| p.pointer == q.pointer && p.value == q.value)
            })
    }
}

/// The job summary of `rows` (the statistics `GET /v1/jobs/{id}` shows).
pub fn summary_of(rows: &[RunRow]) -> Summary {
    let finished: Vec<(usize, RunStatus, Metrics)> = rows
        .iter()
        .filter_map(|r| {
            let status = match r.state {
                RunState::Completed => RunStatus::Completed,
                RunState::Diverged => RunStatus::Diverged,
                _ => return None,
            };
            Some((r.index, status, r.metrics.clone()?))
        })
        .collect();
    Summary::of(&finished)
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn row(index: usize, values: [f64; 2]) -> RunRow {
        let v = values.to_vec();
        RunRow {
            index,
            name: None,
            parameters: vec![],
            state: RunState::Completed,
            message: None,
            metrics: Some(Metrics {
                rms_error: v.clone(),
                rms_error_tail: v.clone(),
                max_abs_error: v.clone(),
                max_abs_error_tail: v.clone(),
                iae: v.clone(),
                ise: v.clone(),
                itae: v.clone(),
                final_abs_error: v.clone(),
                settling_time: vec![None, Some(1.0)],
                rms_torque: v.clone(),
                max_abs_torque: v.clone(),
                torque_variation: v.clone(),
                control_energy: v,
            }),
        }
    }

    #[test]
    fn per_run_gates_look_at_any_one_or_all_joints() {
        let r = row(3, [0.1, 0.01]);
        let any = Gate::parse("rms_error_tail > 0.05").unwrap();
        assert_eq!(any.run_failures(&r), vec!["rms_error_tail[1] = 0.100000 > 0.05"]);
        assert!(Gate::parse("rms_error_tail[2] > 0.05").unwrap().run_failures(&r).is_empty());
        assert_eq!(Gate::parse("rms_error_tail[1]>=0.1").unwrap().run_failures(&r).len(), 1);
        assert!(Gate::parse("rms_error_tail[all] > 0.05").unwrap().run_failures(&r).is_empty());
        assert_eq!(Gate::parse("iae[all] > 0.001").unwrap().run_failures(&r).len(), 2);
        assert_eq!(Gate::parse("max_abs_torque < 0.05").unwrap().run_failures(&r).len(), 1);
        assert!(Gate::parse("settling_time > 100").unwrap().run_failures(&r)[0].contains("inf"));
    }

    #[test]
    fn aggregate_gates_read_the_summary_of_the_runs() {
        let rows: Vec<RunRow> = (0..20).map(|i| row(i, [i as f64, 1.0])).collect();
        let summary = summary_of(&rows);
        // Nearest rank: the 19th of 0..19 is 18.
        let p95 = Gate::parse("p95(rms_error_tail)[1] > 17.5").unwrap();
        assert_eq!(p95.aggregate_failures(&summary), vec!["p95(rms_error_tail)[1] = 18.000000 > 17.5"]);
        assert!(Gate::parse("p95(rms_error_tail)[1] > 18").unwrap().aggregate_failures(&summary).is_empty());
        assert_eq!(
            Gate::parse("p50(rms_error_tail)[any] >= 9.5").unwrap().aggregate_failures(&summary).len(),
            1
        );
        assert!(
            Gate::parse("mean(rms_error_tail)[all] > 1").unwrap().aggregate_failures(&summary).is_empty()
        );
        assert_eq!(
            Gate::parse("max(rms_error_tail)[all] >= 1").unwrap().aggregate_failures(&summary).len(),
            2
        );
        assert!(p95.run_failures(&rows[19]).is_empty(), "an aggregate gate says nothing of one run");
    }

    #[test]
    fn parse_errors_name_the_operator_the_metric_or_the_statistic() {
        let e = Gate::parse("rms_error_tail => 0.05").unwrap_err();
        assert!(e.contains("`=>` is not an operator") && e.contains(">, >=, <, <="), "{e}");
        let e = Gate::parse("rms_eror_tail > 0.05").unwrap_err();
        assert!(
            e.contains("unknown metric `rms_eror_tail`") && e.contains("did you mean `rms_error_tail`"),
            "{e}"
        );
        let e = Gate::parse("p59(rms_error_tail) > 1").unwrap_err();
        assert!(e.contains("unknown statistic `p59`") && e.contains("p50, p95, mean, max"), "{e}");
        for bad in [
            "rms_error_tail",
            "rms_error_tail > x",
            "rms_error_tail[0] > 1",
            "rms_error_tail[1 > 1",
            "p95(rms_error_tail > 1",
        ] {
            assert!(Gate::parse(bad).is_err(), "{bad}");
        }
        let g = Gate::parse("rms_error_tail[7] > 0.05").unwrap();
        assert!(g.measure.check_joints(6, &g.text).unwrap_err().contains("joint 7 does not exist"));
        assert!(g.measure.check_joints(7, &g.text).is_ok());
    }

    #[test]
    fn regressions_compare_statistics_or_matching_runs_against_the_baseline() {
        let before: Vec<RunRow> = (0..4).map(|i| row(i, [1.0, 2.0])).collect();
        let baseline = Baseline::of(&before, &summary_of(&before));
        let mut after = before.clone();
        after[2] = row(2, [1.2, 2.0]);
        let summary = summary_of(&after);
        let max = Regression::parse("max(rms_error_tail) > 10%").unwrap();
        let moved = max.compare(&after, &summary, &baseline).unwrap();
        assert!(
            moved.iter().any(|(m, failed)| *failed && m.contains("1.000000 -> 1.200000 (+20.0%)")),
            "{moved:?}"
        );
        assert!(
            Regression::parse("max(rms_error_tail) > 25%")
                .unwrap()
                .compare(&after, &summary, &baseline)
                .unwrap()
                .iter()
                .all(|(_, f)| !f)
        );
        assert!(
            Regression::parse("max(rms_error_tail) > 0.3")
                .unwrap()
                .compare(&after, &summary, &baseline)
                .unwrap()
                .iter()
                .all(|(_, f)| !f)
        );
        let per_run =
            Regression::parse("rms_error_tail > 10%").unwrap().compare(&after, &summary, &baseline).unwrap();
        let failed: Vec<&String> = per_run.iter().filter(|(_, f)| *f).map(|(m, _)| m).collect();
        assert_eq!(failed.len(), 1, "{per_run:?}");
        assert!(failed[0].starts_with("run 2 rms_error_tail[1]"), "{failed:?}");
        let e = Regression::parse("rms_error_tail > 10%")
            .unwrap()
            .compare(&after[..3], &summary, &baseline)
            .unwrap_err();
        assert!(e.contains("do not match") && e.contains("p95(rms_error_tail)"), "{e}");
        assert!(Regression::parse("rms_error_tail < 10%").is_err());
        assert!(Regression::parse("rms_error_tail > -1").is_err());
    }
}
