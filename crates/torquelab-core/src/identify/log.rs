//! A robot's log as identification reads it: named columns of numbers, one row per sample.
//! The names are those of a run's CSV (`t`, `q_1`, `qdot_1`, `qddot_1`, `tau_1`, joints from
//! 1), so a run of torquelab recorded with those series is a log as it stands; other columns
//! are ignored.

use super::Problem;

/// A log checked against the arm: per joint (outer index), per sample (inner).
#[derive(Debug, Clone, PartialEq)]
pub struct Log {
    /// Time, s, strictly increasing.
    pub t: Vec<f64>,
    /// Joint positions.
    pub q: Vec<Vec<f64>>,
    /// Joint velocities, when logged.
    pub qdot: Option<Vec<Vec<f64>>>,
    /// Joint accelerations, when logged.
    pub qddot: Option<Vec<Vec<f64>>>,
    /// Joint torques (or forces).
    pub tau: Vec<Vec<f64>>,
}

/// The series a log holds per joint, by column prefix.
const SERIES: [&str; 4] = ["q", "qdot", "qddot", "tau"];

/// At most this many bad cells are named (the first ones).
const CELLS_NAMED: usize = 10;

impl Log {
    /// The log of an arm of `joints` joints from named columns of equal length, or every
    /// problem found: a missing or misnamed column (with the closest name present), a column
    /// for a joint the arm does not have, a series given for some joints only, a cell that is
    /// not a finite number, time that does not increase.
    pub fn from_columns(columns: Vec<(String, Vec<f64>)>, joints: usize) -> Result<Log, Vec<Problem>> {
        let mut problems = Vec::new();
        let rows = columns.first().map_or(0, |c| c.1.len());
        let names: Vec<&str> = columns.iter().map(|(n, _)| n.as_str()).collect();
        for (name, values) in &columns {
            if values.len() != rows {
                problems.push(Problem::column(
                    name,
                    format!("has {} rows where the first column has {rows}", values.len()),
                ));
            }
            if let Some(j) = joint_of(name).filter(|&j| j > joints) {
                problems.push(Problem::column(
                    name,
                    format!("is for joint {j}, but the arm has {joints} joints"),
                ));
            }
        }
        let find = |name: &str| columns.iter().position(|(n, _)| n == name);
        let take = |name: String, required: bool, problems: &mut Vec<Problem>| -> Option<Vec<f64>> {
            match find(&name) {
                Some(i) => Some(columns[i].1.clone()),
                None if required => {
                    let hint = closest(&name, &names)
                        .map(|c| format!(" (there is a column {c:?})"))
                        .unwrap_or_default();
                    problems.push(Problem::column(&name, format!("is missing{hint}")));
                    None
                }
                None => None,
            }
        };
        let t = take("t".into(), true, &mut problems);
        let mut series: Vec<Option<Vec<Vec<f64>>>> = Vec::new();
        for prefix in SERIES {
            let required = prefix == "q" || prefix == "tau";
            let present: Vec<bool> = (1..=joints).map(|j| find(&format!("{prefix}_{j}")).is_some()).collect();
            let any = present.iter().any(|p| *p);
            if !required && any && !present.iter().all(|p| *p) {
                let missing: Vec<String> =
                    (1..=joints).filter(|j| !present[j - 1]).map(|j| format!("{prefix}_{j}")).collect();
                problems.push(Problem::column(
                    &missing[0],
                    format!("is missing while other joints have {prefix}: give {prefix} for every joint or none (missing: {})", missing.join(", ")),
                ));
                series.push(None);
                continue;
            }
            if !required && !any {
                series.push(None);
                continue;
            }
            let per: Vec<Option<Vec<f64>>> =
                (1..=joints).map(|j| take(format!("{prefix}_{j}"), true, &mut problems)).collect();
            series.push(per.into_iter().collect());
        }
        if !problems.is_empty() {
            return Err(problems);
        }
        let t = t.expect("no problem");
        let mut bad = 0;
        for (name, values) in &columns {
            if name != "t" && !is_logged(name, joints) {
                continue;
            }
            for (row, v) in values.iter().enumerate() {
                if !v.is_finite() && bad < CELLS_NAMED {
                    problems.push(Problem::cell(name, row, format!("is {v}, not a finite number")));
                    bad += 1;
                }
            }
        }
        for row in 1..t.len() {
            if t[row].is_finite() && t[row - 1].is_finite() && t[row] <= t[row - 1] && bad < CELLS_NAMED {
                problems.push(Problem::cell(
                    "t",
                    row,
                    format!("is {} after {}: time must increase", t[row], t[row - 1]),
                ));
                bad += 1;
            }
        }
        if t.len() < 3 {
            problems.push(Problem::log(format!("has {} rows; identification needs many more", t.len())));
        }
        if !problems.is_empty() {
            return Err(problems);
        }
        let mut series = series.into_iter();
        let mut next = || series.next().expect("four series");
        let (q, qdot, qddot, tau) = (next(), next(), next(), next());
        Ok(Log { t, q: q.expect("required"), qdot, qddot, tau: tau.expect("required") })
    }

    /// Samples.
    pub fn len(&self) -> usize {
        self.t.len()
    }

    /// Whether the log has no sample.
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }
}

/// The joint (from 1) a column of one of the series is for.
fn joint_of(name: &str) -> Option<usize> {
    let (prefix, joint) = name.rsplit_once('_')?;
    SERIES.contains(&prefix).then(|| joint.parse().ok()).flatten()
}

fn is_logged(name: &str, joints: usize) -> bool {
    joint_of(name).is_some_and(|j| j >= 1 && j <= joints)
}

/// The present column most like `name`, if any is close.
fn closest<'a>(name: &str, present: &[&'a str]) -> Option<&'a str> {
    present
        .iter()
        .map(|p| (strsim::normalized_levenshtein(&name.to_lowercase(), &p.to_lowercase()), *p))
        .filter(|(score, p)| *score >= 0.6 && !is_used(p))
        .max_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, p)| p)
}

/// Whether a name is one identification reads itself (so it is no candidate for another).
fn is_used(name: &str) -> bool {
    name == "t" || joint_of(name).is_some()
}
