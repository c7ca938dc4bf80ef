//! The end effector's Cartesian tracking error |p(q) - p(q_d)| at every
//! integrator step (the arm's forward kinematics, [`Arm::frame_points`]), and
//! its metrics, by the same online rules as the joint metrics.

use nalgebra::DVector;
use serde::{Deserialize, Serialize};

use super::metrics::MetricsAccumulator;
use crate::model::{Arm, Dynamics, ModelData};

/// Metrics of the end effector's Cartesian tracking error e_p = |p(q) - p(q_d)|
/// over every integrator step (the trapezoidal rule of the joint metrics), m.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct CartesianMetrics {
    /// sqrt(1/T integral e_p^2 dt), m.
    pub rms_error: f64,
    /// RMS error over the tail window (`metrics.tail_window`), m.
    pub rms_error_tail: f64,
    /// max e_p, m.
    pub max_error: f64,
    /// max e_p over the tail window, m.
    pub max_error_tail: f64,
    /// e_p at the end of the run, m.
    pub final_error: f64,
}

/// The arm's points at q and q_d and the end effector's distance between them,
/// as last placed.
#[derive(Debug, Clone)]
pub struct EndEffector {
    data: ModelData,
    /// The points at q (see [`Arm::frame_points`]).
    pub points: Vec<f64>,
    /// The points at q_d.
    pub desired: Vec<f64>,
    /// |p(q) - p(q_d)| of the last point.
    pub error: f64,
}

impl EndEffector {
    /// Buffers for `arm`.
    pub fn new(arm: &Arm) -> Self {
        let len = 3 * arm.frame_point_count();
        Self { data: arm.data(), points: vec![0.0; len], desired: vec![0.0; len], error: 0.0 }
    }

    /// Places the arm at q and q_d.
    pub fn place(&mut self, arm: &Arm, q: &DVector<f64>, qd: &DVector<f64>) {
        arm.frame_points(&mut self.data, q, &mut self.points);
        arm.frame_points(&mut self.data, qd, &mut self.desired);
        let tip = self.points.len() - 3;
        self.error = (tip..tip + 3).map(|c| (self.points[c] - self.desired[c]).powi(2)).sum::<f64>().sqrt();
    }
}

/// Accumulates [`CartesianMetrics`] step by step (allocates nothing per step).
#[derive(Debug, Clone)]
pub struct CartesianTracker {
    end_effector: EndEffector,
    metrics: MetricsAccumulator,
}

impl CartesianTracker {
    /// For `arm`, a run ending at `t_end` and the joint metrics' tail window.
    pub fn new(arm: &Arm, t_end: f64, tail_window: f64) -> Self {
        Self {
            end_effector: EndEffector::new(arm),
            metrics: MetricsAccumulator::new(1, t_end, tail_window, f64::INFINITY),
        }
    }

    /// Adds the step at time t.
    pub fn push(&mut self, t: f64, arm: &Arm, q: &DVector<f64>, qd: &DVector<f64>) {
        self.end_effector.place(arm, q, qd);
        self.metrics.push(t, std::iter::once(self.end_effector.error), &[0.0]);
    }

    /// The arm as placed at the last step pushed (the recorder reads its points from it).
    pub fn end_effector(&self) -> &EndEffector {
        &self.end_effector
    }

    /// The metrics over the steps pushed.
    pub fn finish(&self) -> CartesianMetrics {
        let m = self.metrics.finish();
        CartesianMetrics {
            rms_error: m.rms_error[0],
            rms_error_tail: m.rms_error_tail[0],
            max_error: m.max_abs_error[0],
            max_error_tail: m.max_abs_error_tail[0],
            final_error: m.final_abs_error[0],
        }
    }
}
