//! The request: one [`SimulationSpec`] describing a whole run, as JSON.
//!
//! Every field has a unit and a default, written beside it. Unknown fields are
//! refused (`deny_unknown_fields`), so a typo never passes silently. This module
//! only describes and checks; it builds nothing and runs nothing.

#[cfg(feature = "openapi")]
pub mod bounds;
mod controller;
pub mod cost;
pub(crate) mod parse;
mod per_joint;
pub mod pointer;
mod robot;
mod signals;
mod validate;

pub use controller::*;
pub use parse::{JsonError, Problem, escape_token, nearest};
pub use per_joint::PerJoint;
pub use robot::*;
pub use signals::*;
pub use validate::{
    Limits, MAX_GAIN, MAX_GRAVITY, MAX_INERTIA, MAX_LENGTH, MAX_MASS, check_tags, structure_known,
};

use serde::{Deserialize, Serialize};

/// A complete simulation request. `{}` is valid: every section defaults to the
/// paper's Section 4 set-up (Table 1 robots, q(0) = [4, 4], the paper's
/// trajectory, CTC + fuzzy compensator, 20 s at dt = 1 ms with RK4), except that
/// the disturbance list defaults to empty. A spec that names only an arm of n
/// joints other than two also runs: the sections still at the elbow's defaults
/// follow the arm ([`SimulationSpec::fit_defaults_to_arm`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields, default)]
pub struct SimulationSpec {
    /// Nominal (controller) and actual (plant) arms.
    pub robot: RobotSpec,
    /// q(0) in rad and qdot(0) in rad/s.
    pub initial_state: InitialState,
    /// The reference q_d(t) to track.
    pub trajectory: TrajectorySpec,
    /// Unmodelled dynamics and disturbances, summed (see [`DisturbanceSpec`]).
    pub disturbances: Vec<DisturbanceSpec>,
    /// The tracking controller and its settings.
    pub controller: ControllerSpec,
    /// Time span, step, integrator, torque limits, controller sampling.
    pub simulation: SimulationSettings,
    /// Which series to record and how densely.
    pub record: RecordSpec,
    /// How metrics are computed (tail window, settling band).
    pub metrics: MetricsSpec,
    /// A name for people to read (shown in lists, the dashboard and reports), at most 200 characters.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// Labels to find and group by (shown with the run): at most 32, keys of
    /// letters, digits, `_`, `-` and `.`, values of at most 100 characters.
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub labels: std::collections::BTreeMap<String, String>,
}

/// Initial joint state of the actual plant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields, default)]
pub struct InitialState {
    /// q(0), rad (one per joint). Default: the paper's [4, 4].
    pub q: Vec<f64>,
    /// qdot(0), rad/s (one per joint). Default: zeros.
    pub qdot: Vec<f64>,
}

impl Default for InitialState {
    fn default() -> Self {
        Self { q: vec![4.0, 4.0], qdot: vec![0.0, 0.0] }
    }
}

/// Numerical integration scheme. The controller state (W_hat, PID integral)
/// is integrated together with the plant by the same scheme.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum IntegratorKind {
    /// Classical fixed-step fourth-order Runge-Kutta (default).
    #[default]
    Rk4,
    /// Explicit (forward) Euler, first order.
    Euler,
    /// Semi-implicit (symplectic) Euler: velocity first, then position with the new velocity.
    SemiImplicitEuler,
    /// Adaptive Dormand-Prince 5(4) with `rtol`/`atol`, landing exactly on the record grid.
    DormandPrince45,
}

/// Time span and numerical settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields, default)]
pub struct SimulationSettings {
    /// End time, s (the run starts at t = 0). Default 20 (the paper's runs).
    #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0))]
    pub t_end: f64,
    /// Step, s. Fixed step for RK4 and the Euler schemes; initial step for
    /// Dormand-Prince. Default 0.001.
    #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0))]
    pub dt: f64,
    /// Integrator. Default `rk4`.
    pub integrator: IntegratorKind,
    /// Relative tolerance for `dormand_prince45`. Default 1e-6.
    #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0))]
    pub rtol: f64,
    /// Absolute tolerance for `dormand_prince45`. Default 1e-9.
    #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0))]
    pub atol: f64,
    /// Largest step `dormand_prince45` may take, s. Default: no limit beyond the record grid.
    #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0))]
    pub max_step: Option<f64>,
    /// Per-joint torque limit |tau_i| <= limit_i, N m (or N for prismatic joints).
    /// Default: none. Applied after the controller, before the plant.
    #[cfg_attr(feature = "openapi", schema(value_type = Option<Vec<crate::spec::bounds::PositiveTorque>>))]
    pub torque_limit: Option<Vec<f64>>,
    /// Controller sample period, s, with zero-order hold of the torque (and of the
    /// controller-state derivative, i.e. the controller's own states advance by
    /// forward Euler at this rate). Must be a whole multiple of `dt` for fixed-step
    /// integrators. Default: none, the control law is evaluated at every integrator stage.
    #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0))]
    pub control_period: Option<f64>,
    /// The run is stopped and reported as diverged when any |q_i| or |qdot_i|
    /// exceeds this bound (rad, rad/s) or a value stops being finite. Default 1e4.
    #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0))]
    pub divergence_limit: f64,
}

impl SimulationSettings {
    /// Steps a fixed-step run takes: t_end / dt rounded up, where a ratio within
    /// 1e-9 of a whole number counts as that number (so 20 / 1e-3 is 20,000
    /// steps, not 20,001), and at least one. A float, so that an absurd ratio
    /// is compared with a limit rather than wrapped. Every caller (validation,
    /// the synchronous limit, the simulation, the CLI) uses this one rule.
    pub fn planned_steps(&self) -> f64 {
        (self.t_end / self.dt - 1e-9).ceil().max(1.0)
    }
}

impl Default for SimulationSettings {
    fn default() -> Self {
        Self {
            t_end: 20.0,
            dt: 1e-3,
            integrator: IntegratorKind::Rk4,
            rtol: 1e-6,
            atol: 1e-9,
            max_step: None,
            torque_limit: None,
            control_period: None,
            divergence_limit: 1e4,
        }
    }
}

/// A recordable time series. Per-joint series are recorded as one array per joint.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum SeriesName {
    /// Joint position q, rad.
    Q,
    /// Joint velocity qdot, rad/s.
    Qdot,
    /// Joint acceleration qddot of the actual plant, rad/s^2.
    Qddot,
    /// Desired position q_d, rad.
    Qd,
    /// Desired velocity qd_dot, rad/s.
    QdDot,
    /// Desired acceleration qd_ddot, rad/s^2.
    QdDdot,
    /// Tracking error e = q - q_d, rad (true state, not the measurement).
    E,
    /// Error rate edot = qdot - qd_dot, rad/s.
    Edot,
    /// Applied torque tau (after saturation), N m.
    Tau,
    /// Base-law torque tau0 (the CTC part, eq. 9; the whole law for PD/PID), N m.
    Tau0,
    /// Compensator torque tau_c (eq. 17 for the fuzzy compensator), N m.
    TauC,
    /// True lumped uncertainty rho of eq. (11), from the actual plant, rad/s^2.
    Rho,
    /// Compensator's estimate rho_hat (eq. 16; -M0^-1 tau_c for other compensators), rad/s^2.
    RhoHat,
    /// Frobenius norm of the adapted weights or parameters (fuzzy, RBF, Slotine-Li).
    WHatNorm,
    /// x^T P x with x = [e; edot] and P from eq. (22) (fuzzy compensator only).
    Lyapunov,
    /// The extended state observer's estimate z1 of q, rad (ADRC only).
    QHat,
    /// The extended state observer's estimate z2 of qdot, rad/s (ADRC only).
    QdotHat,
    /// Slotine-Li's parameter estimate a_hat, one array per model parameter in
    /// the order of the controller's `initial_parameters` (Slotine-Li only).
    ThetaHat,
    /// The arm's points at q (forward kinematics of the true state), m, world
    /// frame: the base and every link frame's origin, the last being the end
    /// effector (the elbow's tip, a DH chain's last frame, a URDF chain's last
    /// joint frame). 3 (n + 1) arrays: array 3 k + c is coordinate c (x, y, z)
    /// of point k. The elbow moves in the x-y plane, y against gravity. Not
    /// recorded by default.
    Frames,
    /// The same points at the desired position q_d, m. Not recorded by default.
    FramesDesired,
    /// Cartesian tracking error |p(q) - p(q_d)| of the end effector (the last
    /// point of `frames`), m. Not recorded by default.
    EeError,
}

impl SeriesName {
    /// Every series, in output order.
    pub const ALL: [SeriesName; 21] = [
        Self::Q,
        Self::Qdot,
        Self::Qddot,
        Self::Qd,
        Self::QdDot,
        Self::QdDdot,
        Self::E,
        Self::Edot,
        Self::Tau,
        Self::Tau0,
        Self::TauC,
        Self::Rho,
        Self::RhoHat,
        Self::WHatNorm,
        Self::Lyapunov,
        Self::QHat,
        Self::QdotHat,
        Self::ThetaHat,
        Self::Frames,
        Self::FramesDesired,
        Self::EeError,
    ];

    /// The series recorded when `record.series` is not given: all but the
    /// kinematic ones (`frames`, `frames_desired`, `ee_error`), which are asked for.
    pub const DEFAULT: [SeriesName; 18] = {
        let mut out = [Self::Q; 18];
        let mut i = 0;
        while i < 18 {
            out[i] = Self::ALL[i];
            i += 1;
        }
        out
    };

    /// The JSON key of this series.
    pub fn key(self) -> &'static str {
        match self {
            Self::Q => "q",
            Self::Qdot => "qdot",
            Self::Qddot => "qddot",
            Self::Qd => "qd",
            Self::QdDot => "qd_dot",
            Self::QdDdot => "qd_ddot",
            Self::E => "e",
            Self::Edot => "edot",
            Self::Tau => "tau",
            Self::Tau0 => "tau0",
            Self::TauC => "tau_c",
            Self::Rho => "rho",
            Self::RhoHat => "rho_hat",
            Self::WHatNorm => "w_hat_norm",
            Self::Lyapunov => "lyapunov",
            Self::QHat => "q_hat",
            Self::QdotHat => "qdot_hat",
            Self::ThetaHat => "theta_hat",
            Self::Frames => "frames",
            Self::FramesDesired => "frames_desired",
            Self::EeError => "ee_error",
        }
    }

    /// True for scalar series (one array), false for those with one array
    /// per joint or per model parameter.
    pub fn scalar(self) -> bool {
        matches!(self, Self::WHatNorm | Self::Lyapunov | Self::EeError)
    }

    /// The series' unit for a revolute joint and for a prismatic one ("" for
    /// a quantity of mixed or no units: weights' norms, V, parameter estimates).
    pub fn unit(self) -> Unit {
        let per = |revolute, prismatic| Unit { revolute, prismatic };
        match self {
            Self::Q | Self::Qd | Self::E | Self::QHat => per("rad", "m"),
            Self::Qdot | Self::QdDot | Self::Edot | Self::QdotHat => per("rad/s", "m/s"),
            Self::Qddot | Self::QdDdot | Self::Rho | Self::RhoHat => per("rad/s^2", "m/s^2"),
            Self::Tau | Self::Tau0 | Self::TauC => per("N m", "N"),
            Self::Frames | Self::FramesDesired | Self::EeError => per("m", "m"),
            Self::WHatNorm | Self::Lyapunov | Self::ThetaHat => per("", ""),
        }
    }

    /// True for the series of forward kinematics (points of the arm), 3 (n + 1) arrays.
    pub fn kinematic(self) -> bool {
        matches!(self, Self::Frames | Self::FramesDesired)
    }
}

/// A quantity's unit at a revolute joint and at a prismatic one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Unit {
    /// At a revolute joint (or for a quantity that is not per joint).
    pub revolute: &'static str,
    /// At a prismatic joint.
    pub prismatic: &'static str,
}

/// What to record. Memory is bounded by the number of recorded samples, never by steps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields, default)]
pub struct RecordSpec {
    /// Record every k-th step (fixed-step integrators). Default 10. Ignored when `period` is set.
    #[cfg_attr(feature = "openapi", schema(minimum = 1))]
    pub every: u64,
    /// Record period, s: overrides `every`; must be a whole multiple of `dt` for
    /// fixed-step integrators. For Dormand-Prince the record grid is `period`
    /// (or `every * dt`).
    #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0))]
    pub period: Option<f64>,
    /// The series to record (`t` is always recorded). Default: every series but
    /// `frames`, `frames_desired` and `ee_error`.
    pub series: Vec<SeriesName>,
    /// Samples per segment of a Welch estimate of the applied torque's power
    /// spectrum, from every integrator step (the result's `spectrum`: Hann
    /// window, half overlap, one-sided density, as `scipy.signal.welch`).
    /// Fixed-step integrators only; at most the run's steps + 1. Default: none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[cfg_attr(feature = "openapi", schema(minimum = 8, maximum = 65536))]
    pub spectrum_segment: Option<u64>,
}

impl Default for RecordSpec {
    fn default() -> Self {
        Self { every: 10, period: None, series: SeriesName::DEFAULT.to_vec(), spectrum_segment: None }
    }
}

/// How metrics are computed. Metrics always use every integrator step, not
/// only the recorded samples.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields, default)]
pub struct MetricsSpec {
    /// Length of the tail window for `rms_error_tail` and `max_abs_error_tail`, s. Default 5.
    #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0))]
    pub tail_window: f64,
    /// Settling band on |e_i|, rad: the settling time is the first time after which
    /// |e_i| stays within it. Default 0.02.
    #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0))]
    pub settling_band: f64,
}

impl Default for MetricsSpec {
    fn default() -> Self {
        Self { tail_window: 5.0, settling_band: 0.02 }
    }
}
