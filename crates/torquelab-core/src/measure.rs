//! Measures of a run's metrics: a metric combined over joints, then over a set of runs (the
//! members of an uncertainty set, or a study's runs), and the problems of one. Tunes and
//! leagues score candidates with them ([`crate::tune`]); studies name their worst runs by one
//! ([`crate::sweep::keep`]); both sit above this module.

use serde::{Deserialize, Serialize};

use crate::sim::Metrics;
use crate::spec::Problem;

/// A metric, combined over joints, then over the uncertainty set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct Measure {
    /// A metric of the result document, e.g. `rms_error_tail`.
    pub metric: String,
    /// How joints combine. Default max.
    #[serde(default)]
    pub joints: JointCombine,
    /// How members of the set combine. Default mean.
    #[serde(default)]
    pub over: Aggregate,
}

/// How a metric's per-joint values combine into one number.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum JointCombine {
    /// The largest joint's value.
    #[default]
    Max,
    /// The sum over joints.
    Sum,
    /// A weighted sum, one weight (>= 0) per joint.
    Weights(Vec<f64>),
}

/// How a measure's values over the uncertainty set combine into one number.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum Aggregate {
    /// The mean.
    #[default]
    Mean,
    /// The worst member.
    Max,
    /// The 95th percentile (nearest rank).
    P95,
    /// Conditional value at risk at this level in (0, 1): the mean of the worst
    /// ceil((1 - level) M) members.
    Cvar(f64),
}

/// A measure's per-member value of one run's metrics; Err when not finite.
pub fn member_value(m: &Measure, metrics: &Metrics) -> Result<f64, String> {
    let per_joint = metrics.by_name(&m.metric).unwrap_or_default();
    let v = match &m.joints {
        JointCombine::Max => per_joint.iter().copied().fold(0.0, f64::max),
        JointCombine::Sum => per_joint.iter().sum(),
        JointCombine::Weights(w) => per_joint.iter().zip(w).map(|(v, w)| v * w).sum(),
    };
    if v.is_finite() { Ok(v) } else { Err(format!("its {} is not finite (never reached)", m.metric)) }
}

/// The aggregate of per-member values, unknown members counted as 0.
pub fn aggregate(over: Aggregate, values: &[Option<f64>]) -> f64 {
    let mut v: Vec<f64> = values.iter().map(|v| v.unwrap_or(0.0)).collect();
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    let m = v.len();
    match over {
        Aggregate::Mean => v.iter().sum::<f64>() / m as f64,
        Aggregate::Max => v[m - 1],
        Aggregate::P95 => v[((0.95 * m as f64).ceil() as usize).clamp(1, m) - 1],
        Aggregate::Cvar(level) => {
            let k = (((1.0 - level) * m as f64).ceil() as usize).clamp(1, m);
            v[m - k..].iter().sum::<f64>() / k as f64
        }
    }
}

/// Problems of a measure: an unknown metric, weights that do not fit the arm.
pub fn measure_problems(at: &str, m: &Measure, joints: usize, problems: &mut Vec<Problem>) {
    if !crate::sim::Metrics::NAMES.contains(&m.metric.as_str()) {
        let hint = crate::spec::nearest(&m.metric, &crate::sim::Metrics::NAMES)
            .map_or(String::new(), |near| format!(" (did you mean {near:?}?)"));
        problems.push(Problem::new(
            format!("{at}/metric"),
            format!("{:?} is not a metric of the result document{hint}", m.metric),
        ));
    }
    if let JointCombine::Weights(w) = &m.joints
        && (w.len() != joints
            || w.iter().any(|v| !(v.is_finite() && *v >= 0.0))
            || w.iter().all(|v| *v == 0.0))
    {
        problems.push(Problem::new(
            format!("{at}/joints/weights"),
            format!("one finite weight >= 0 per joint ({joints}), not all zero, got {w:?}"),
        ));
    }
    if let Aggregate::Cvar(level) = m.over
        && !(level > 0.0 && level < 1.0)
    {
        problems.push(Problem::new(
            format!("{at}/over/cvar"),
            format!("a CVaR level lies in (0, 1), got {level}"),
        ));
    }
}
