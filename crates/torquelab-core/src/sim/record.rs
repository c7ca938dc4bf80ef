//! Columnar recording of the chosen series on the record grid.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use super::cartesian::EndEffector;
use super::system::System;
use crate::model::{Dynamics, solve_spd_in_place};
use crate::spec::SeriesName;

/// Recorded time series. Per-joint series are one array per joint
/// (`q[j][k]` is joint j at sample k); absent series were not requested or do
/// not apply to the controller. `tau0` is each controller's base law and
/// `tau_c` what it adds (compensator, observer, estimate: see the controller);
/// `rho_hat` is the estimate of the paper's rho (fuzzy, sliding mode, the
/// disturbance observer's M0^-1 d_hat) or ADRC's extended state z3, zero for the
/// others; `w_hat_norm` the norm of the adapted weights or parameters (fuzzy,
/// RBF, Slotine-Li's a_hat); `lyapunov` needs the fuzzy compensator;
/// `q_hat` and `qdot_hat` are ADRC's observer states z1 and z2, and
/// `theta_hat` Slotine-Li's a_hat, one array per model parameter; `frames`
/// and `frames_desired` the arm's points (3 arrays per point: x, y, z) at q and
/// q_d, `ee_error` the distance between their last points (the end effector).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[allow(missing_docs)]
pub struct Series {
    /// Sample times, s.
    pub t: Vec<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q: Option<Vec<Vec<f64>>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub qdot: Option<Vec<Vec<f64>>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub qddot: Option<Vec<Vec<f64>>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub qd: Option<Vec<Vec<f64>>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub qd_dot: Option<Vec<Vec<f64>>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub qd_ddot: Option<Vec<Vec<f64>>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub e: Option<Vec<Vec<f64>>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub edot: Option<Vec<Vec<f64>>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tau: Option<Vec<Vec<f64>>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tau0: Option<Vec<Vec<f64>>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tau_c: Option<Vec<Vec<f64>>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rho: Option<Vec<Vec<f64>>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rho_hat: Option<Vec<Vec<f64>>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub w_hat_norm: Option<Vec<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lyapunov: Option<Vec<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q_hat: Option<Vec<Vec<f64>>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub qdot_hat: Option<Vec<Vec<f64>>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub theta_hat: Option<Vec<Vec<f64>>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frames: Option<Vec<Vec<f64>>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frames_desired: Option<Vec<Vec<f64>>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ee_error: Option<Vec<f64>>,
}

impl Series {
    /// The series with one array per joint (or per model parameter) by name.
    pub fn joint(&self, name: SeriesName) -> Option<&Vec<Vec<f64>>> {
        self.joint_slot(name).as_ref()
    }

    /// The scalar series by name.
    pub fn scalar(&self, name: SeriesName) -> Option<&Vec<f64>> {
        match name {
            SeriesName::WHatNorm => self.w_hat_norm.as_ref(),
            SeriesName::Lyapunov => self.lyapunov.as_ref(),
            SeriesName::EeError => self.ee_error.as_ref(),
            _ => None,
        }
    }

    /// Sets a per-joint series (`q[j][k]`), or a scalar one as its only column.
    pub fn set(&mut self, name: SeriesName, mut columns: Vec<Vec<f64>>) {
        match name {
            SeriesName::WHatNorm => self.w_hat_norm = columns.pop(),
            SeriesName::Lyapunov => self.lyapunov = columns.pop(),
            SeriesName::EeError => self.ee_error = columns.pop(),
            _ => *self.joint_slot_mut(name) = Some(columns),
        }
    }

    /// Every recorded series but `t`, as (name, columns): one column per joint,
    /// or one for a scalar series.
    pub fn present(&self) -> Vec<(SeriesName, Vec<&Vec<f64>>)> {
        SeriesName::ALL
            .into_iter()
            .filter_map(|name| match (self.joint(name), self.scalar(name)) {
                (Some(joints), _) => Some((name, joints.iter().collect())),
                (None, Some(column)) => Some((name, vec![column])),
                (None, None) => None,
            })
            .collect()
    }

    fn joint_slot_mut(&mut self, name: SeriesName) -> &mut Option<Vec<Vec<f64>>> {
        match name {
            SeriesName::Q => &mut self.q,
            SeriesName::Qdot => &mut self.qdot,
            SeriesName::Qddot => &mut self.qddot,
            SeriesName::Qd => &mut self.qd,
            SeriesName::QdDot => &mut self.qd_dot,
            SeriesName::QdDdot => &mut self.qd_ddot,
            SeriesName::E => &mut self.e,
            SeriesName::Edot => &mut self.edot,
            SeriesName::Tau => &mut self.tau,
            SeriesName::Tau0 => &mut self.tau0,
            SeriesName::TauC => &mut self.tau_c,
            SeriesName::Rho => &mut self.rho,
            SeriesName::RhoHat => &mut self.rho_hat,
            SeriesName::QHat => &mut self.q_hat,
            SeriesName::QdotHat => &mut self.qdot_hat,
            SeriesName::ThetaHat => &mut self.theta_hat,
            SeriesName::Frames => &mut self.frames,
            SeriesName::FramesDesired => &mut self.frames_desired,
            SeriesName::WHatNorm | SeriesName::Lyapunov | SeriesName::EeError => {
                unreachable!("scalar series")
            }
        }
    }

    fn joint_slot(&self, name: SeriesName) -> &Option<Vec<Vec<f64>>> {
        match name {
            SeriesName::Q => &self.q,
            SeriesName::Qdot => &self.qdot,
            SeriesName::Qddot => &self.qddot,
            SeriesName::Qd => &self.qd,
            SeriesName::QdDot => &self.qd_dot,
            SeriesName::QdDdot => &self.qd_ddot,
            SeriesName::E => &self.e,
            SeriesName::Edot => &self.edot,
            SeriesName::Tau => &self.tau,
            SeriesName::Tau0 => &self.tau0,
            SeriesName::TauC => &self.tau_c,
            SeriesName::Rho => &self.rho,
            SeriesName::RhoHat => &self.rho_hat,
            SeriesName::QHat => &self.q_hat,
            SeriesName::QdotHat => &self.qdot_hat,
            SeriesName::ThetaHat => &self.theta_hat,
            SeriesName::Frames => &self.frames,
            SeriesName::FramesDesired => &self.frames_desired,
            SeriesName::WHatNorm | SeriesName::Lyapunov | SeriesName::EeError => &None,
        }
    }
}

/// Appends samples to a [`Series`]; buffers are reserved up front.
#[derive(Debug, Clone)]
pub struct Recorder {
    /// What has been recorded.
    pub series: Series,
    joint_series: Vec<SeriesName>,
    /// Series read from the controller state, with the part of it they record.
    state_series: Vec<(SeriesName, std::ops::Range<usize>)>,
    e: DVector<f64>,
    edot: DVector<f64>,
    rho: DVector<f64>,
    m0: DMatrix<f64>,
    h0: DVector<f64>,
    /// The nominal model's scratch space (grows on the first sample).
    model: crate::model::ModelData,
    chol: DMatrix<f64>,
    x: Vec<f64>,
    /// The actual arm's points at q and q_d, when `frames` or `frames_desired` is
    /// recorded without `ee_error` (with it, the Cartesian tracker has placed the
    /// arm at every step and the recorder reads its points).
    kinematics: Option<EndEffector>,
}

impl Recorder {
    /// Prepares for `capacity` samples of `names` for `n` joints; the
    /// `controller` tells which of its series apply (`w_hat_norm` to the
    /// adaptive ones, `lyapunov` to the fuzzy compensator, the recorded states
    /// of [`Controller::recorded_state`](crate::control::Controller::recorded_state)).
    pub fn new(
        names: &[SeriesName],
        n: usize,
        capacity: usize,
        controller: &crate::control::Controller,
        plant: &crate::model::Arm,
    ) -> Self {
        let mut series = Series { t: Vec::with_capacity(capacity), ..Series::default() };
        let mut joint_series = Vec::new();
        let mut state_series = Vec::new();
        let columns = |count: usize| Some((0..count).map(|_| Vec::with_capacity(capacity)).collect());
        for &name in SeriesName::ALL.iter().filter(|s| names.contains(s)) {
            if name.kinematic() {
                *series.joint_slot_mut(name) = columns(3 * (n + 1));
            } else if name == SeriesName::EeError {
                series.ee_error = Some(Vec::with_capacity(capacity));
            } else if matches!(name, SeriesName::QHat | SeriesName::QdotHat | SeriesName::ThetaHat) {
                if let Some(range) = controller.recorded_state(name, n) {
                    *series.joint_slot_mut(name) = columns(range.len());
                    state_series.push((name, range));
                }
            } else if !name.scalar() {
                *series.joint_slot_mut(name) = columns(n);
                joint_series.push(name);
            } else if name == SeriesName::WHatNorm && controller.adapts() {
                series.w_hat_norm = Some(Vec::with_capacity(capacity));
            } else if name == SeriesName::Lyapunov && controller.fuzzy().is_some() {
                series.lyapunov = Some(Vec::with_capacity(capacity));
            }
        }
        let v = || DVector::zeros(n);
        let kinematic = names.iter().any(|s| s.kinematic()) && !names.contains(&SeriesName::EeError);
        Self {
            kinematics: kinematic.then(|| EndEffector::new(plant)),
            series,
            joint_series,
            state_series,
            e: v(),
            edot: v(),
            rho: v(),
            m0: DMatrix::zeros(n, n),
            h0: v(),
            model: Default::default(),
            chol: DMatrix::zeros(n, n),
            x: vec![0.0; 2 * n],
        }
    }

    /// The first series whose last recorded sample is not finite: its name, the
    /// column (joint, or model parameter for `theta_hat`) and the value.
    pub fn last_non_finite(&self) -> Option<(SeriesName, usize, f64)> {
        let bad = |col: &Vec<f64>| col.last().copied().filter(|v| !v.is_finite());
        for name in SeriesName::ALL {
            if let Some(cols) = self.series.joint(name) {
                if let Some((j, v)) = cols.iter().enumerate().find_map(|(j, c)| bad(c).map(|v| (j, v))) {
                    return Some((name, j, v));
                }
            } else if let Some(v) = self.series.scalar(name).and_then(bad) {
                return Some((name, 0, v));
            }
        }
        None
    }

    /// Removes the last sample of every series (one that is not finite is not kept).
    pub fn discard_last(&mut self) {
        let s = &mut self.series;
        s.t.pop();
        for name in SeriesName::ALL {
            let columns: &mut [Vec<f64>] = match name {
                SeriesName::WHatNorm => s.w_hat_norm.as_mut().map(std::slice::from_mut).unwrap_or_default(),
                SeriesName::Lyapunov => s.lyapunov.as_mut().map(std::slice::from_mut).unwrap_or_default(),
                SeriesName::EeError => s.ee_error.as_mut().map(std::slice::from_mut).unwrap_or_default(),
                _ => s.joint_slot_mut(name).as_deref_mut().unwrap_or_default(),
            };
            for column in columns {
                column.pop();
            }
        }
    }

    /// Records the signals of the system's last evaluation at (t, x).
    pub fn push(&mut self, t: f64, sys: &System, x: &[f64], placed: Option<&EndEffector>) {
        let ws = &sys.ws;
        let n = sys.n;
        for i in 0..n {
            self.e[i] = ws.q[i] - ws.reference.q[i];
            self.edot[i] = ws.qdot[i] - ws.reference.qdot[i];
            self.x[i] = self.e[i];
            self.x[n + i] = self.edot[i];
        }
        if self.series.rho.is_some() {
            self.lumped_uncertainty(sys);
        }
        self.series.t.push(t);
        for k in 0..self.joint_series.len() {
            let name = self.joint_series[k];
            let source: &DVector<f64> = match name {
                SeriesName::Q => &ws.q,
                SeriesName::Qdot => &ws.qdot,
                SeriesName::Qddot => &ws.qddot,
                SeriesName::Qd => &ws.reference.q,
                SeriesName::QdDot => &ws.reference.qdot,
                SeriesName::QdDdot => &ws.reference.qddot,
                SeriesName::E => &self.e,
                SeriesName::Edot => &self.edot,
                SeriesName::Tau => &ws.tau,
                SeriesName::Tau0 => &ws.out.tau0,
                SeriesName::TauC => &ws.out.tau_c,
                SeriesName::Rho => &self.rho,
                SeriesName::RhoHat => &ws.out.rho_hat,
                _ => unreachable!("only per-joint signals are in joint_series"),
            };
            if let Some(cols) = self.series.joint_slot_mut(name) {
                for (col, v) in cols.iter_mut().zip(source.iter()) {
                    col.push(*v);
                }
            }
        }
        let state = sys.controller_state(x);
        for (name, range) in &self.state_series {
            if let Some(cols) = self.series.joint_slot_mut(*name) {
                for (col, v) in cols.iter_mut().zip(&state[range.clone()]) {
                    col.push(*v);
                }
            }
        }
        if let Some(s) = &mut self.series.w_hat_norm {
            s.push(sys.controller.weights_norm(sys.controller_state(x)));
        }
        if let (Some(fz), Some(s)) = (sys.controller.fuzzy(), &mut self.series.lyapunov) {
            s.push(fz.lyapunov(&self.x));
        }
        self.record_kinematics(sys, placed);
    }

    /// The arm's points at q and q_d (the actual arm's geometry) and the end
    /// effector's distance between them: from `placed` (the arm placed at this
    /// sample already), else placed here when a kinematic series asks for it.
    fn record_kinematics(&mut self, sys: &System, placed: Option<&EndEffector>) {
        let ws = &sys.ws;
        let end = match (placed, &mut self.kinematics) {
            (Some(end), _) => end,
            (None, Some(own)) => {
                own.place(sys.plant.arm(), &ws.q, &ws.reference.q);
                &*own
            }
            (None, None) => return,
        };
        for (name, points) in [(SeriesName::Frames, &end.points), (SeriesName::FramesDesired, &end.desired)] {
            if let Some(cols) = self.series.joint_slot_mut(name) {
                for (col, v) in cols.iter_mut().zip(points) {
                    col.push(*v);
                }
            }
        }
        if let Some(s) = &mut self.series.ee_error {
            s.push(end.error);
        }
    }

    /// rho of eq. (11) from the actual plant at the true state:
    /// rho = M0^-1 [(M0 - M) qddot + (H0 - H) - f].
    fn lumped_uncertainty(&mut self, sys: &System) {
        let ws = &sys.ws;
        sys.nominal.mass_matrix(&mut self.model, &ws.q, &mut self.m0);
        sys.nominal.bias(&mut self.model, &ws.q, &ws.qdot, &mut self.h0);
        self.rho.copy_from(&self.h0);
        self.rho -= &ws.h;
        self.rho -= &ws.f;
        self.rho.gemv(1.0, &self.m0, &ws.qddot, 1.0);
        self.rho.gemv(-1.0, &ws.m, &ws.qddot, 1.0);
        solve_spd_in_place(&self.m0, &mut self.chol, &mut self.rho);
    }
}
