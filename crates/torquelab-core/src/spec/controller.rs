//! Controller settings. Gains are given per joint (diagonal gain matrices).

use serde::{Deserialize, Serialize};

/// The tracking controller, chosen by `type`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum ControllerSpec {
    /// tau = -Kp e - Kv edot (+ G0(q) when `gravity_compensation`).
    Pd(PdSpec),
    /// tau = -Kp e - Ki integral(e) - Kv edot (+ G0(q)), with the integral clamped (anti-windup).
    Pid(PidSpec),
    /// Computed torque, eq. (9): tau0 = M0(q)(qd_ddot - Kv edot - Kp e) + H0(q, qdot).
    Ctc(CtcGains),
    /// CTC plus the adaptive fuzzy compensator: eqs. (12), (16), (17), (21), (22).
    CtcFuzzy(CtcFuzzySpec),
    /// CTC plus a sliding-mode compensator with a boundary layer:
    /// tau_c = -M0(q) k sat(s / phi), s = edot + lambda e.
    CtcSmc(CtcSmcSpec),
}

impl Default for ControllerSpec {
    fn default() -> Self {
        ControllerSpec::CtcFuzzy(CtcFuzzySpec::default())
    }
}

impl ControllerSpec {
    /// The default controller for an arm of `n` joints other than the paper's
    /// elbow (see [`crate::spec::SimulationSpec::fit_defaults_to_arm`]): CTC + fuzzy
    /// with Kp = 25, Kv = 10, the desired acceleration, the velocity and the error
    /// as inputs normalised per input, Gamma = 9 as a rate, Q = 15 I.
    pub fn default_for(n: usize) -> Self {
        ControllerSpec::CtcFuzzy(CtcFuzzySpec {
            kp: vec![25.0; n],
            kv: vec![10.0; n],
            inputs: vec![FuzzySignal::Qddot, FuzzySignal::Qdot, FuzzySignal::E],
            normalisation: Normalisation::PerInput,
            gamma: vec![9.0; n],
            gamma_convention: GammaConvention::Rate,
            riccati_q: RiccatiQ::Diagonal(vec![15.0; 2 * n]),
            acceleration_source: AccelerationSource::Desired,
            ..CtcFuzzySpec::default()
        })
    }
}

/// PD gains.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct PdSpec {
    /// Kp per joint, N m/rad.
    pub kp: Vec<f64>,
    /// Kv per joint, N m s/rad.
    pub kv: Vec<f64>,
    /// Add the nominal gravity G0(q). Default false.
    #[serde(default)]
    pub gravity_compensation: bool,
}

/// PID gains with a clamped integral.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct PidSpec {
    /// Kp per joint, N m/rad.
    pub kp: Vec<f64>,
    /// Ki per joint, N m/(rad s).
    pub ki: Vec<f64>,
    /// Kv per joint, N m s/rad.
    pub kv: Vec<f64>,
    /// Anti-windup: |integral(e)_i| is held at or below this bound, rad s. Default 1.
    #[serde(default = "default_integral_limit")]
    pub integral_limit: f64,
    /// Add the nominal gravity G0(q). Default false.
    #[serde(default)]
    pub gravity_compensation: bool,
}

fn default_integral_limit() -> f64 {
    1.0
}

/// CTC gains of eq. (9). Default: the paper's Kp = diag(8, 8), Kv = diag(5.5, 5.5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields, default)]
pub struct CtcGains {
    /// Kp per joint, 1/s^2.
    pub kp: Vec<f64>,
    /// Kv per joint, 1/s.
    pub kv: Vec<f64>,
}

impl Default for CtcGains {
    fn default() -> Self {
        Self { kp: vec![8.0, 8.0], kv: vec![5.5, 5.5] }
    }
}

/// Sliding-mode compensator on top of CTC.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct CtcSmcSpec {
    /// CTC Kp per joint, 1/s^2.
    pub kp: Vec<f64>,
    /// CTC Kv per joint, 1/s.
    pub kv: Vec<f64>,
    /// Sliding-surface slope lambda per joint, 1/s.
    pub lambda: Vec<f64>,
    /// Switching gain k per joint, rad/s^2 (must exceed the uncertainty bound).
    pub gain: Vec<f64>,
    /// Boundary-layer width phi per joint, rad/s; 0 gives the discontinuous sign law.
    pub boundary_layer: Vec<f64>,
}

/// How eq. (21)'s Gamma is read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum GammaConvention {
    /// As printed: W_hat_dot = Gamma^-1 B^T P x xi^T (a larger Gamma adapts more slowly).
    #[default]
    InverseGain,
    /// Gamma as the adaptation rate: W_hat_dot = Gamma B^T P x xi^T.
    Rate,
}

/// How the fuzzy basis functions are normalised.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum Normalisation {
    /// Eq. (4): divide each rule's firing strength by the sum over all rules (sum xi = 1).
    #[default]
    Global,
    /// Each input's sets are normalised to sum to one (sum xi = number of inputs for
    /// single-antecedent rules; identical to `global` for a product grid).
    PerInput,
    /// Raw firing strengths (unnormalised Gaussians).
    None,
}

/// Rule structure of the fuzzy system.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum RuleStructure {
    /// Section 4: one rule per (input, set): "if z_ij is F_ij^k then rho is B^k"
    /// (N = sum of set counts, 30 for the paper).
    #[default]
    SingleAntecedent,
    /// Every combination of one set per input, product inference (N = product of set counts).
    ProductGrid,
}

/// The signal behind a group of fuzzy inputs (one input per joint).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum FuzzySignal {
    /// Joint acceleration (see `acceleration_source`), rad/s^2.
    Qddot,
    /// Measured joint velocity, rad/s.
    Qdot,
    /// Measured joint position, rad.
    Q,
    /// Tracking error, rad.
    E,
    /// Tracking error rate, rad/s.
    Edot,
}

/// Where the acceleration fed to the fuzzy system comes from (Remark 7's algebraic loop).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum AccelerationSource {
    /// The plant's acceleration at the previous integration step (or controller sample),
    /// a one-step delay; zero before the first step.
    #[default]
    PreviousSample,
    /// The desired acceleration qd_ddot(t).
    Desired,
}

/// A membership function.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum MembershipSpec {
    /// mu(z) = exp(-((z - centre) / width)^2), the paper's form.
    Gaussian {
        /// Centre (unit of the input).
        centre: f64,
        /// Width (> 0).
        width: f64,
    },
    /// Triangle with feet `left` and `right` and peak at `peak` (left < peak < right).
    Triangular {
        /// Left foot.
        left: f64,
        /// Peak.
        peak: f64,
        /// Right foot.
        right: f64,
    },
}

/// The Q of eq. (22), 2n x 2n, ordered as x = [e_1..e_n, edot_1..edot_n].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum RiccatiQ {
    /// The diagonal (2n entries).
    Diagonal(Vec<f64>),
    /// The full symmetric matrix, row by row.
    Full(Vec<Vec<f64>>),
}

/// Settings of the fuzzy compensator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields, default)]
pub struct CtcFuzzySpec {
    /// CTC Kp per joint, 1/s^2. Default [8, 8].
    pub kp: Vec<f64>,
    /// CTC Kv per joint, 1/s. Default [5.5, 5.5].
    pub kv: Vec<f64>,
    /// Signals fed to the fuzzy system, each giving one input per joint, in this
    /// order (z of eq. 14). Default: the paper's [qddot, qdot, q].
    pub inputs: Vec<FuzzySignal>,
    /// Membership sets used for every input. Default: the paper's five Gaussians,
    /// centres -2, -1, 0, 1, 2, width 0.5.
    pub sets: Vec<MembershipSpec>,
    /// Optional per-input sets (one list per input, inputs ordered signal-major:
    /// signal 1 joint 1, signal 1 joint 2, ...) overriding `sets`.
    pub sets_per_input: Option<Vec<Vec<MembershipSpec>>>,
    /// Rule structure. Default `single_antecedent` (the paper's 30 rules).
    pub rules: RuleStructure,
    /// Basis normalisation. Default `global` (eq. 4).
    pub normalisation: Normalisation,
    /// Gamma per joint (the diagonal of eq. 21's n x n Gamma). Default [9, 9].
    pub gamma: Vec<f64>,
    /// How Gamma is read. Default `inverse_gain` (eq. 21 as printed).
    pub gamma_convention: GammaConvention,
    /// Q of eq. (22). Default diagonal 15 (the paper's diag(15, 15, 15, 15)).
    pub riccati_q: RiccatiQ,
    /// W_hat(0), n rows of N entries. Default zeros.
    pub initial_weights: Option<Vec<Vec<f64>>>,
    /// Acceleration fed to the fuzzy system. Default `previous_sample`.
    pub acceleration_source: AccelerationSource,
    /// Robust modification: keep ||W_hat||_F within this radius by projection. Default: off.
    pub projection_radius: Option<f64>,
    /// Robust modification: sigma-modification, adds -sigma W_hat to eq. (21). Default: off.
    pub sigma: Option<f64>,
}

impl Default for CtcFuzzySpec {
    fn default() -> Self {
        Self {
            kp: vec![8.0, 8.0],
            kv: vec![5.5, 5.5],
            inputs: vec![FuzzySignal::Qddot, FuzzySignal::Qdot, FuzzySignal::Q],
            sets: paper_membership_sets(),
            sets_per_input: None,
            rules: RuleStructure::SingleAntecedent,
            normalisation: Normalisation::Global,
            gamma: vec![9.0, 9.0],
            gamma_convention: GammaConvention::InverseGain,
            riccati_q: RiccatiQ::Diagonal(vec![15.0; 4]),
            initial_weights: None,
            acceleration_source: AccelerationSource::PreviousSample,
            projection_radius: None,
            sigma: None,
        }
    }
}

/// Section 4: Gaussian sets with centres -2, -1, 0, 1, 2 and width 0.5.
pub fn paper_membership_sets() -> Vec<MembershipSpec> {
    [-2.0, -1.0, 0.0, 1.0, 2.0]
        .into_iter()
        .map(|centre| MembershipSpec::Gaussian { centre, width: 0.5 })
        .collect()
}

impl CtcFuzzySpec {
    /// Number of fuzzy inputs for `n` joints (one per signal and joint).
    pub fn input_count(&self, n: usize) -> usize {
        self.inputs.len() * n
    }

    /// The membership sets of input `i`.
    pub fn sets_of_input(&self, i: usize) -> &[MembershipSpec] {
        match &self.sets_per_input {
            Some(per) if i < per.len() => &per[i],
            _ => &self.sets,
        }
    }

    /// Number of rules N (columns of W_hat) for `n` joints, saturating on overflow.
    pub fn rule_count(&self, n: usize) -> usize {
        let counts = (0..self.input_count(n)).map(|i| self.sets_of_input(i).len());
        match self.rules {
            RuleStructure::SingleAntecedent => counts.sum(),
            RuleStructure::ProductGrid => counts.fold(1usize, |acc, k| acc.saturating_mul(k)),
        }
    }
}

use super::validate::{Check, Limits, finite_each, non_negative_each, positive_each};

pub(crate) fn check_controller(c: &mut Check, spec: &ControllerSpec, n: usize, limits: &Limits) {
    let p = "/controller";
    let at = |name: &str| format!("{p}/{name}");
    match spec {
        ControllerSpec::Pd(s) => {
            c.joints(&at("kp"), "Kp", &s.kp, n, non_negative_each);
            c.joints(&at("kv"), "Kv", &s.kv, n, non_negative_each);
        }
        ControllerSpec::Pid(s) => {
            c.joints(&at("kp"), "Kp", &s.kp, n, non_negative_each);
            c.joints(&at("ki"), "Ki", &s.ki, n, non_negative_each);
            c.joints(&at("kv"), "Kv", &s.kv, n, non_negative_each);
            c.positive(&at("integral_limit"), "integral limit", s.integral_limit);
        }
        ControllerSpec::Ctc(g) => check_ctc_gains(c, p, &g.kp, &g.kv, n),
        ControllerSpec::CtcSmc(s) => {
            check_ctc_gains(c, p, &s.kp, &s.kv, n);
            c.joints(&at("lambda"), "sliding-surface slope", &s.lambda, n, positive_each);
            c.joints(&at("gain"), "switching gain", &s.gain, n, non_negative_each);
            c.joints(&at("boundary_layer"), "boundary-layer width", &s.boundary_layer, n, non_negative_each);
        }
        ControllerSpec::CtcFuzzy(s) => check_fuzzy(c, p, s, n, limits),
    }
    let gains: Vec<(&str, &Vec<f64>)> = match spec {
        ControllerSpec::Pd(s) => vec![("kp", &s.kp), ("kv", &s.kv)],
        ControllerSpec::Pid(s) => vec![("kp", &s.kp), ("ki", &s.ki), ("kv", &s.kv)],
        ControllerSpec::Ctc(g) => vec![("kp", &g.kp), ("kv", &g.kv)],
        ControllerSpec::CtcSmc(s) => {
            vec![("kp", &s.kp), ("kv", &s.kv), ("lambda", &s.lambda), ("gain", &s.gain)]
        }
        ControllerSpec::CtcFuzzy(s) => vec![("kp", &s.kp), ("kv", &s.kv)],
    };
    for (name, values) in gains {
        c.at_most_each(&at(name), "gain", values, n, super::validate::MAX_GAIN);
    }
}

fn check_ctc_gains(c: &mut Check, p: &str, kp: &[f64], kv: &[f64], n: usize) {
    c.joints(&format!("{p}/kp"), "Kp (must be positive definite, Remark 1)", kp, n, positive_each);
    c.joints(&format!("{p}/kv"), "Kv (must be positive definite, Remark 1)", kv, n, positive_each);
}

fn check_fuzzy(c: &mut Check, p: &str, s: &CtcFuzzySpec, n: usize, limits: &Limits) {
    let at = |name: &str| format!("{p}/{name}");
    check_ctc_gains(c, p, &s.kp, &s.kv, n);
    if s.inputs.is_empty() {
        c.fail(at("inputs"), "the fuzzy system needs at least one input signal");
    }
    check_sets(c, &at("sets"), &s.sets);
    if let Some(per) = &s.sets_per_input {
        let want = s.input_count(n);
        if per.len() != want {
            c.fail(
                at("sets_per_input"),
                format!(
                    "needs one list per input ({} signals x {n} joints = {want}), got {}",
                    s.inputs.len(),
                    per.len()
                ),
            );
        }
        for (i, sets) in per.iter().enumerate() {
            check_sets(c, &format!("{p}/sets_per_input/{i}"), sets);
        }
    }
    let rules = s.rule_count(n);
    if rules > limits.max_rules {
        c.fail(at("rules"), format!("{rules} rules exceed the limit of {}", limits.max_rules));
    }
    c.joints(&at("gamma"), "Gamma", &s.gamma, n, positive_each);
    check_riccati_q(c, &at("riccati_q"), &s.riccati_q, n);
    if let Some(w) = &s.initial_weights {
        if w.len() != n {
            c.fail(at("initial_weights"), format!("W_hat(0) needs {n} rows, got {}", w.len()));
        }
        for (i, row) in w.iter().enumerate() {
            let pr = format!("{p}/initial_weights/{i}");
            c.joints(&pr, "W_hat(0) row (one entry per rule)", row, rules, finite_each);
        }
    }
    if let Some(r) = s.projection_radius {
        c.positive(&at("projection_radius"), "projection radius", r);
    }
    if let Some(sigma) = s.sigma {
        c.non_negative(&at("sigma"), "sigma", sigma);
    }
}

fn check_sets(c: &mut Check, p: &str, sets: &[MembershipSpec]) {
    if sets.is_empty() {
        c.fail(p, "at least one membership set is needed");
    }
    for (k, m) in sets.iter().enumerate() {
        let pk = format!("{p}/{k}");
        match *m {
            MembershipSpec::Gaussian { centre, width } => {
                c.any_finite(&format!("{pk}/centre"), "centre", centre);
                c.positive(&format!("{pk}/width"), "width", width);
            }
            MembershipSpec::Triangular { left, peak, right } => {
                let ok = [left, peak, right].iter().all(|v| v.is_finite()) && left < peak && peak < right;
                if !ok {
                    c.fail(
                        pk,
                        format!("a triangle needs finite left < peak < right, got {left}, {peak}, {right}"),
                    );
                }
            }
        }
    }
}

fn check_riccati_q(c: &mut Check, p: &str, q: &RiccatiQ, n: usize) {
    match q {
        RiccatiQ::Diagonal(d) => {
            c.joints(&format!("{p}/diagonal"), "Q diagonal (2n entries, positive)", d, 2 * n, positive_each)
        }
        RiccatiQ::Full(rows) => {
            let m = 2 * n;
            if rows.len() != m || rows.iter().any(|r| r.len() != m) {
                c.fail(format!("{p}/full"), format!("Q must be {m} x {m}"));
                return;
            }
            let q = nalgebra::DMatrix::from_fn(m, m, |i, j| rows[i][j]);
            if q.iter().any(|v| !v.is_finite()) {
                c.fail(format!("{p}/full"), "Q must hold finite numbers");
            } else if (&q - q.transpose()).amax() > 1e-12 * q.amax().max(1.0) {
                c.fail(format!("{p}/full"), "Q must be symmetric");
            } else if q.cholesky().is_none() {
                c.fail(format!("{p}/full"), "Q must be positive definite");
            }
        }
    }
}
