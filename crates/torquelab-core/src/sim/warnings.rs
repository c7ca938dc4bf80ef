//! Settings that are legal but suspect, reported with the result (never a
//! refusal): a fixed step too coarse for the closed loop, a control period too
//! coarse for the trajectory, a torque limit the controller keeps hitting.

use serde::{Deserialize, Serialize};

use crate::model::{Arm, Dynamics};
use crate::spec::{ControllerSpec, IntegratorKind, SimulationSpec, TrajectorySpec};

/// A step larger than this share of the closed loop's fastest time constant is suspect.
pub const STEP_SHARE_OF_TIME_CONSTANT: f64 = 0.1;
/// Fewer control samples than this per period of the trajectory's fastest component are suspect.
pub const SAMPLES_PER_TRAJECTORY_PERIOD: f64 = 10.0;
/// A torque limit reached in more than this share of the control evaluations is suspect.
pub const SATURATED_SHARE: f64 = 0.05;

/// A setting that is legal but suspect: where, and why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Warning {
    /// JSON Pointer to the setting.
    pub pointer: String,
    /// What is suspect, and what to do about it.
    pub message: String,
}

/// The fastest root magnitude |s| of m s^2 + kv s + kp = 0 (the error dynamics of one joint).
fn fastest_root(m: f64, kp: f64, kv: f64) -> f64 {
    let (a, b) = (kv / m, kp / m);
    let discriminant = a * a - 4.0 * b;
    if discriminant >= 0.0 { 0.5 * (a + discriminant.sqrt()) } else { b.sqrt() }
}

/// Per joint: the closed loop's fastest time constant 1 / |s| and what it came from.
fn time_constants(spec: &SimulationSpec, nominal: &Arm) -> Vec<(f64, String)> {
    let n = nominal.dof();
    let product = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).collect::<Vec<f64>>();
    // (Kp, Kv) of each joint's error dynamics m e'' + Kv e' + Kp e = 0, and whether m = 1.
    let (kp, kv, decoupled): (Vec<f64>, Vec<f64>, bool) = match &spec.controller {
        ControllerSpec::Pd(c) => (c.kp.to_vec(), c.kv.to_vec(), false),
        ControllerSpec::Pid(c) => (c.kp.to_vec(), c.kv.to_vec(), false),
        ControllerSpec::Ctc(c) => (c.kp.to_vec(), c.kv.to_vec(), true),
        ControllerSpec::CtcFuzzy(c) => (c.kp.to_vec(), c.kv.to_vec(), true),
        ControllerSpec::CtcSmc(c) => (c.kp.to_vec(), c.kv.to_vec(), true),
        ControllerSpec::CtcNdob(c) => (c.kp.to_vec(), c.kv.to_vec(), true),
        ControllerSpec::Tde(c) => (c.kp.to_vec(), c.kv.to_vec(), true),
        // The observer's poles (-w_o, triple) are the fastest part of the loop when w_o > w_c.
        ControllerSpec::Adrc(c) => {
            let w: Vec<f64> =
                c.observer_bandwidth.iter().zip(&c.controller_bandwidth).map(|(o, k)| o.max(*k)).collect();
            (w.iter().map(|w| w * w).collect(), w.iter().map(|w| 2.0 * w).collect(), true)
        }
        // M e'' + K_D (e' + Lambda e) = 0 near the reference.
        ControllerSpec::SlotineLi(c) => (product(&c.kd, &c.lambda), c.kd.to_vec(), false),
        ControllerSpec::RbfNn(c) => (product(&c.kv, &c.lambda), c.kv.to_vec(), false),
    };
    // Without computed torque the loop's inertia is the arm's: M_ii at q(0).
    let inertia: Vec<f64> = if decoupled {
        vec![1.0; n]
    } else {
        let q = nalgebra::DVector::from_column_slice(&spec.initial_state.q);
        let mut m = nalgebra::DMatrix::zeros(n, n);
        nominal.mass_matrix(&mut nominal.data(), &q, &mut m);
        (0..n).map(|i| m[(i, i)]).collect()
    };
    (0..n)
        .map(|i| {
            let from = if decoupled {
                format!("Kp = {}, Kv = {}", kp[i], kv[i])
            } else {
                format!(
                    "Kp = {}, Kv = {} and the nominal inertia M_ii(q(0)) = {:.4}",
                    kp[i], kv[i], inertia[i]
                )
            };
            (1.0 / fastest_root(inertia[i], kp[i], kv[i]), from)
        })
        .collect()
}

/// The trajectory's fastest angular frequency, rad/s, when it has one.
fn fastest_frequency(trajectory: &TrajectorySpec) -> Option<f64> {
    match trajectory {
        TrajectorySpec::Paper {} => Some(3.0),
        TrajectorySpec::Sinusoids { joints } => joints
            .iter()
            .flat_map(|j| j.components.iter().filter(|c| c.amplitude != 0.0).map(|c| c.omega.abs()))
            .fold(None, |best: Option<f64>, w| Some(best.map_or(w, |b| b.max(w)))),
        TrajectorySpec::Fourier { period, joints } => joints
            .iter()
            .filter_map(|j| j.a.iter().zip(&j.b).rposition(|(a, b)| *a != 0.0 || *b != 0.0))
            .max()
            .map(|l| 2.0 * std::f64::consts::PI / period * (l + 1) as f64),
        _ => None,
    }
}

/// What can be said before the run: the step against the closed loop, the
/// control period against the trajectory.
pub fn before_run(spec: &SimulationSpec, nominal: &Arm) -> Vec<Warning> {
    let mut out = Vec::new();
    let s = &spec.simulation;
    if s.integrator != IntegratorKind::DormandPrince45 {
        let constants = time_constants(spec, nominal);
        if let Some((joint, (tau, from))) =
            constants.iter().enumerate().min_by(|a, b| a.1.0.total_cmp(&b.1.0))
            && s.dt > STEP_SHARE_OF_TIME_CONSTANT * tau
        {
            out.push(Warning {
                pointer: "/simulation/dt".into(),
                message: format!(
                    "dt = {} s is larger than a tenth of the closed loop's fastest time constant ({tau:.3e} s on joint {}, from {from}); the integration error may dominate the result: use dt <= {:.2e} s",
                    s.dt,
                    joint + 1,
                    STEP_SHARE_OF_TIME_CONSTANT * tau
                ),
            });
        }
    }
    if let (Some(period), Some(omega)) = (s.control_period, fastest_frequency(&spec.trajectory)) {
        let trajectory_period = std::f64::consts::TAU / omega;
        if trajectory_period < SAMPLES_PER_TRAJECTORY_PERIOD * period {
            out.push(Warning {
                pointer: "/simulation/control_period".into(),
                message: format!(
                    "the trajectory's fastest component (omega = {omega} rad/s, period {trajectory_period:.4} s) gets fewer than {SAMPLES_PER_TRAJECTORY_PERIOD} control samples per period at control_period = {period} s"
                ),
            });
        }
    }
    out
}

/// What the run showed: a torque limit reached in more than [`SATURATED_SHARE`] of the evaluations.
pub fn after_run(saturated: u64, evaluations: u64) -> Option<Warning> {
    let share = saturated as f64 / evaluations.max(1) as f64;
    (evaluations > 0 && share > SATURATED_SHARE).then(|| Warning {
        pointer: "/simulation/torque_limit".into(),
        message: format!(
            "the torque limit was reached on at least one joint in {:.1}% of the control evaluations (more than {:.0}%): the controller asks for more torque than the actuators give",
            100.0 * share,
            100.0 * SATURATED_SHARE
        ),
    })
}
