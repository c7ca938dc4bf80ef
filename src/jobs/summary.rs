//! Statistics across a job's runs, per metric and joint.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::sim::{Metrics, RunStatus};

/// One metric on one joint across the runs that completed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct MetricSummary {
    /// Index of the run with the smallest value.
    pub best_run: usize,
    /// The smallest value.
    pub best: f64,
    /// Index of the run with the largest value.
    pub worst_run: usize,
    /// Mean.
    pub mean: f64,
    /// Median.
    pub median: f64,
    /// 95th percentile (nearest rank).
    pub p95: f64,
    /// The largest value.
    pub max: f64,
}

/// Statistics over finished runs. Only runs that completed enter the metric
/// statistics; diverged runs are counted apart (their metrics cover a shorter time).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default, utoipa::ToSchema)]
pub struct Summary {
    /// Runs that completed.
    pub completed: usize,
    /// Runs that diverged.
    pub diverged: usize,
    /// Per metric name, one entry per joint (absent for a metric with no finite values, such as a settling time never reached).
    pub metrics: BTreeMap<String, Vec<Option<MetricSummary>>>,
    /// Absent when median and p95 are exact (read from every run). For a study (a job run in
    /// shards), they come from merged quantile sketches and are within this fraction of the
    /// exact values (0.01: 1%); counts, best, worst, mean and max stay exact.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub quantile_relative_error: Option<f64>,
    /// For a study: the runs whose series it keeps (`GET /v1/jobs/{id}/series`; every other
    /// run's series come from running it again, `GET /v1/jobs/{id}/runs/{index}`). Absent for a
    /// job run run by run, which keeps every run's result.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kept_series: Option<KeptSeriesView>,
}

/// A study's runs with kept series, and why each is kept.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default, utoipa::ToSchema)]
pub struct KeptSeriesView {
    /// The measure the worst runs are ranked by, e.g. `rms_error` (joints: max).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub measure: Option<String>,
    /// The study's worst runs by the measure so far, worst first (value null: it diverged).
    pub worst: Vec<WorstRun>,
    /// The runs of the uniform sample, ascending.
    pub sampled: Vec<usize>,
    /// The runs named by index, ascending.
    pub named: Vec<usize>,
    /// Runs whose series are stored so far (each shard keeps its own worst, so more than `worst`).
    pub stored: usize,
}

/// One of a study's worst runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct WorstRun {
    /// The run's index.
    pub run: usize,
    /// Its value of the measure; null when it diverged (worse than any value).
    pub value: Option<f64>,
}

impl Summary {
    /// The summary of finished runs: (run index, status, metrics).
    pub fn of(finished: &[(usize, RunStatus, Metrics)]) -> Self {
        let completed: Vec<(usize, &Metrics)> =
            finished.iter().filter(|(_, s, _)| *s == RunStatus::Completed).map(|(i, _, m)| (*i, m)).collect();
        let diverged = finished.iter().filter(|(_, s, _)| *s == RunStatus::Diverged).count();
        let mut metrics = BTreeMap::new();
        if let Some((_, first)) = completed.first() {
            let joints = first.rms_error.len();
            for name in Metrics::NAMES {
                let per_joint = (0..joints)
                    .map(|j| {
                        let values: Vec<(usize, f64)> = completed
                            .iter()
                            .filter_map(|(i, m)| m.by_name(name).map(|v| (*i, v[j])))
                            .filter(|(_, v)| v.is_finite())
                            .collect();
                        summarise(&values)
                    })
                    .collect();
                metrics.insert(name.to_string(), per_joint);
            }
        }
        Self {
            completed: completed.len(),
            diverged,
            metrics,
            quantile_relative_error: None,
            kept_series: None,
        }
    }
}

#[cfg(test)]
impl Summary {
    /// The exact summary of one metric's values, each with its run (the rule every summary
    /// computed from the runs themselves follows; tests hold sketches to it).
    pub(crate) fn of_values(values: &[(usize, f64)]) -> Option<MetricSummary> {
        summarise(values)
    }
}

fn summarise(values: &[(usize, f64)]) -> Option<MetricSummary> {
    let (best_run, best) = *values.iter().min_by(|a, b| a.1.total_cmp(&b.1))?;
    let (worst_run, max) = *values.iter().max_by(|a, b| a.1.total_cmp(&b.1))?;
    let mut sorted: Vec<f64> = values.iter().map(|v| v.1).collect();
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len();
    let median = if n % 2 == 1 { sorted[n / 2] } else { 0.5 * (sorted[n / 2 - 1] + sorted[n / 2]) };
    let rank = ((0.95 * n as f64).ceil() as usize).clamp(1, n);
    Some(MetricSummary {
        best_run,
        best,
        worst_run,
        mean: sorted.iter().sum::<f64>() / n as f64,
        median,
        p95: sorted[rank - 1],
        max,
    })
}
