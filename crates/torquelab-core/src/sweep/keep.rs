//! Which runs of a study keep their recorded series (issue 37, item 3). A study of many runs
//! keeps metrics for every run and full series only for the runs its request names: the worst
//! `count` by a measure, a uniform sample, explicit indices. What is named is planned at
//! submission ([`SeriesPlan`]) and stored with the study, so a restart keeps the same runs.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::measure::{Aggregate, JointCombine, Measure};
use crate::sim::Metrics;
use crate::spec::Problem;

/// The runs whose series a study keeps. Default (no `keep_series`): the worst
/// [`DEFAULT_WORST`] by `rms_error` on their worst joint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct KeepSeries {
    /// The worst runs by a measure (largest first); none when left out.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub worst: Option<WorstRuns>,
    /// A uniform random sample of this many runs (drawn from the study's seed). Default 0.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub sample: usize,
    /// Runs by index (from 0).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub indices: Vec<usize>,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

/// The `count` runs with the largest value of a metric, its joints combined.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct WorstRuns {
    /// A metric of the result document, e.g. `rms_error_tail`.
    pub metric: String,
    /// How joints combine. Default max (the run's worst joint).
    #[serde(default)]
    pub joints: JointCombine,
    /// How many runs, at least 1.
    #[cfg_attr(feature = "openapi", schema(minimum = 1))]
    pub count: usize,
}

/// Runs kept by default: the worst this many by `rms_error`.
pub const DEFAULT_WORST: usize = 10;

impl KeepSeries {
    /// What a study keeps when its request names nothing.
    pub fn default_for_studies() -> Self {
        KeepSeries {
            worst: Some(WorstRuns {
                metric: "rms_error".into(),
                joints: JointCombine::Max,
                count: DEFAULT_WORST,
            }),
            ..Default::default()
        }
    }
}

impl WorstRuns {
    /// The measure a run is ranked by.
    pub fn measure(&self) -> Measure {
        Measure { metric: self.metric.clone(), joints: self.joints.clone(), over: Aggregate::Max }
    }

    /// A run's value of the measure; None when it is not finite.
    pub fn value(&self, metrics: &Metrics) -> Option<f64> {
        crate::measure::member_value(&self.measure(), metrics).ok()
    }
}

/// What a study keeps, planned: the measure of its worst runs, and the runs named outright.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct SeriesPlan {
    /// The worst runs to keep: each shard keeps its own worst `count`, so the study's worst
    /// `count` are among them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub worst: Option<WorstRuns>,
    /// The sampled runs, ascending.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub sampled: Vec<usize>,
    /// The runs named by index, ascending.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub named: Vec<usize>,
}

impl SeriesPlan {
    /// The runs in `first..first + count` kept by sample or index, ascending.
    pub fn named_in(&self, first: usize, count: usize) -> Vec<usize> {
        let range = first..first + count;
        let mut runs: Vec<usize> =
            self.sampled.iter().chain(&self.named).copied().filter(|r| range.contains(r)).collect();
        runs.sort_unstable();
        runs.dedup();
        runs
    }

    /// Most runs whose series are kept, with `shards` shards: each keeps its worst `count`.
    pub fn most_kept(&self, shards: usize, runs: usize) -> usize {
        let worst = self.worst.as_ref().map_or(0, |w| w.count.saturating_mul(shards).min(runs));
        (worst + self.sampled.len() + self.named.len()).min(runs)
    }
}

/// Plans `keep` for a study of `runs` runs of an arm of `joints` joints, the sample drawn from
/// `seed`: every problem at its pointer below `/keep_series`.
pub fn plan(keep: &KeepSeries, runs: usize, joints: usize, seed: u64) -> Result<SeriesPlan, Vec<Problem>> {
    let mut problems = Vec::new();
    if let Some(w) = &keep.worst {
        crate::measure::measure_problems("/keep_series/worst", &w.measure(), joints, &mut problems);
        if w.count == 0 {
            problems.push(Problem::new("/keep_series/worst/count", "must be at least 1"));
        }
    }
    if keep.sample > runs {
        problems.push(Problem::new(
            "/keep_series/sample",
            format!("{} runs cannot be sampled from the study's {runs}", keep.sample),
        ));
    }
    for (k, &index) in keep.indices.iter().enumerate() {
        if index >= runs {
            problems.push(Problem::new(
                format!("/keep_series/indices/{k}"),
                format!("run {index} is not in the study (its runs are 0 to {})", runs.saturating_sub(1)),
            ));
        }
    }
    if !problems.is_empty() {
        return Err(problems);
    }
    let mut sampled = if keep.sample == 0 {
        Vec::new()
    } else {
        // Its own stream: the seed with a key no sample's draw uses (those put the run there).
        let mut key = [0u8; 32];
        key[..8].copy_from_slice(&seed.to_le_bytes());
        key[16..24].copy_from_slice(b"keep-ser");
        rand::seq::index::sample(&mut ChaCha8Rng::from_seed(key), runs, keep.sample).into_vec()
    };
    sampled.sort_unstable();
    let mut named = keep.indices.clone();
    named.sort_unstable();
    named.dedup();
    Ok(SeriesPlan { worst: keep.worst.clone(), sampled, named })
}

/// A shard's worst runs as it runs: the `count` largest values, a run that diverged (None)
/// worse than any value, ties to the later run (as the summary's worst run).
#[derive(Debug, Clone, Default)]
pub struct WorstSoFar {
    count: usize,
    /// (value, run), ascending by value then run; a diverged run's value is infinite.
    runs: Vec<(f64, usize)>,
}

impl WorstSoFar {
    /// Keeps the `count` worst.
    pub fn new(count: usize) -> Self {
        WorstSoFar { count, runs: Vec::with_capacity(count + 1) }
    }

    /// Offers a run's value (None: it diverged).
    pub fn offer(&mut self, run: usize, value: Option<f64>) {
        if self.count == 0 {
            return;
        }
        let key = (value.unwrap_or(f64::INFINITY), run);
        let before = |a: &(f64, usize), b: &(f64, usize)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
        if self.runs.len() == self.count && before(&key, &self.runs[0]).is_lt() {
            return;
        }
        let at = self.runs.partition_point(|r| before(r, &key).is_lt());
        self.runs.insert(at, key);
        if self.runs.len() > self.count {
            self.runs.remove(0);
        }
    }

    /// Merges others' runs (a study's worst from its shards').
    pub fn merge(&mut self, other: &[(usize, Option<f64>)]) {
        for &(run, value) in other {
            self.offer(run, value);
        }
    }

    /// The runs kept, worst first, as (run, value; None: diverged).
    pub fn worst_first(&self) -> Vec<(usize, Option<f64>)> {
        self.runs.iter().rev().map(|&(v, r)| (r, Some(v).filter(|v| v.is_finite()))).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_worst_so_far_are_the_largest_with_ties_to_the_later_run() {
        let mut w = WorstSoFar::new(3);
        for (run, v) in [(0, 1.0), (1, 5.0), (2, 3.0), (3, 5.0), (4, 0.5), (5, 4.0), (6, 3.0)] {
            w.offer(run, Some(v));
        }
        assert_eq!(w.worst_first(), vec![(3, Some(5.0)), (1, Some(5.0)), (5, Some(4.0))]);
        // Merging two halves gives the same as one pass.
        let (mut a, mut b) = (WorstSoFar::new(3), WorstSoFar::new(3));
        for (run, v) in [(0, 1.0), (1, 5.0), (2, 3.0)] {
            a.offer(run, Some(v));
        }
        for (run, v) in [(3, 5.0), (4, 0.5), (5, 4.0), (6, 3.0)] {
            b.offer(run, Some(v));
        }
        a.merge(&b.worst_first());
        assert_eq!(a.worst_first(), w.worst_first());
        // A run that diverged is worse than any value.
        w.offer(0, None);
        assert_eq!(w.worst_first(), vec![(0, None), (3, Some(5.0)), (1, Some(5.0))]);
    }

    #[test]
    fn a_plan_names_every_wrong_field_and_samples_from_the_seed() {
        let keep = KeepSeries {
            worst: Some(WorstRuns { metric: "rms_eror".into(), joints: JointCombine::Max, count: 0 }),
            sample: 11,
            indices: vec![3, 10],
        };
        let problems = plan(&keep, 10, 2, 1).unwrap_err();
        let at: Vec<&str> = problems.iter().map(|p| p.pointer.as_str()).collect();
        assert_eq!(
            at,
            [
                "/keep_series/worst/metric",
                "/keep_series/worst/count",
                "/keep_series/sample",
                "/keep_series/indices/1"
            ]
        );
        assert!(problems[0].message.contains("did you mean \"rms_error\""), "{}", problems[0].message);
        let keep = KeepSeries { sample: 5, indices: vec![7, 2, 7], ..Default::default() };
        let a = plan(&keep, 1000, 2, 1).unwrap();
        assert_eq!(a, plan(&keep, 1000, 2, 1).unwrap(), "the same seed samples the same runs");
        assert_ne!(a.sampled, plan(&keep, 1000, 2, 2).unwrap().sampled);
        assert_eq!(a.sampled.len(), 5);
        assert!(a.sampled.windows(2).all(|w| w[0] < w[1]) && a.sampled.iter().all(|&r| r < 1000));
        assert_eq!(a.named, vec![2, 7]);
        let mut expected: Vec<usize> = a.sampled.iter().copied().filter(|&r| r < 8).chain([2, 7]).collect();
        expected.sort_unstable();
        expected.dedup();
        assert_eq!(a.named_in(0, 8), expected);
    }
}
