//! Controller settings. Gains are given per joint (diagonal gain matrices).

use serde::{Deserialize, Serialize};

use super::PerJoint;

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
    /// CTC plus the nonlinear disturbance observer of Chen, Ballance, Gawthrop
    /// and O'Reilly (IEEE TIE 47(4), 2000): tau = tau0 - d_hat.
    CtcNdob(CtcNdobSpec),
    /// Linear active disturbance rejection control (Gao, ACC 2003): one
    /// extended state observer and one PD law per joint, bandwidth-parameterised.
    Adrc(AdrcSpec),
    /// Time-delay estimation control (Hsia and Gao 1990; Jin et al., IEEE TIE 2009):
    /// tau(t) = tau(t - L) - M_bar qddot(t - L) + M_bar (qd_ddot - Kv edot - Kp e).
    Tde(TdeSpec),
    /// Slotine-Li adaptive control (IJRR 6(3), 1987): tau = Y a_hat - K_D s,
    /// a_hat_dot = -Gamma Y^T s.
    SlotineLi(SlotineLiSpec),
    /// Neural-network adaptive control with Gaussian radial basis functions
    /// (Lewis, Yesildirek and Liu, IEEE TNN 7(2), 1996, with e-modification).
    RbfNn(RbfNnSpec),
}

impl Default for ControllerSpec {
    fn default() -> Self {
        ControllerSpec::CtcFuzzy(CtcFuzzySpec::default())
    }
}

impl ControllerSpec {
    /// True for the laws that evaluate the nominal M0(q) and H0(q, qdot) at the measured state
    /// each time they run (the CTC family: CTC, with a fuzzy or sliding-mode compensator, with a
    /// disturbance observer).
    pub fn evaluates_nominal_dynamics(&self) -> bool {
        matches!(
            self,
            ControllerSpec::Ctc(_)
                | ControllerSpec::CtcFuzzy(_)
                | ControllerSpec::CtcSmc(_)
                | ControllerSpec::CtcNdob(_)
        )
    }

    /// The controller's name in a spec (`type`).
    pub fn kind(&self) -> &'static str {
        match self {
            ControllerSpec::Pd(_) => "pd",
            ControllerSpec::Pid(_) => "pid",
            ControllerSpec::Ctc(_) => "ctc",
            ControllerSpec::CtcFuzzy(_) => "ctc_fuzzy",
            ControllerSpec::CtcSmc(_) => "ctc_smc",
            ControllerSpec::CtcNdob(_) => "ctc_ndob",
            ControllerSpec::Adrc(_) => "adrc",
            ControllerSpec::Tde(_) => "tde",
            ControllerSpec::SlotineLi(_) => "slotine_li",
            ControllerSpec::RbfNn(_) => "rbf_nn",
        }
    }

    /// The per-joint vectors (and Slotine-Li's per-parameter Gamma), by name, each marked when
    /// it is a torque-level gain or an inertia (its template value is for a joint of unit
    /// inertia: a default is scaled by the joint's M0_ii(q(0))).
    fn vectors(&mut self) -> Vec<(&'static str, bool, &mut PerJoint)> {
        match self {
            ControllerSpec::Pd(s) => vec![("kp", true, &mut s.kp), ("kv", true, &mut s.kv)],
            ControllerSpec::Pid(s) => {
                vec![("kp", true, &mut s.kp), ("ki", true, &mut s.ki), ("kv", true, &mut s.kv)]
            }
            ControllerSpec::Ctc(s) => vec![("kp", false, &mut s.kp), ("kv", false, &mut s.kv)],
            ControllerSpec::CtcFuzzy(s) => {
                vec![("kp", false, &mut s.kp), ("kv", false, &mut s.kv), ("gamma", false, &mut s.gamma)]
            }
            ControllerSpec::CtcSmc(s) => vec![
                ("kp", false, &mut s.kp),
                ("kv", false, &mut s.kv),
                ("lambda", false, &mut s.lambda),
                ("gain", false, &mut s.gain),
                ("boundary_layer", false, &mut s.boundary_layer),
            ],
            ControllerSpec::CtcNdob(s) => vec![
                ("kp", false, &mut s.kp),
                ("kv", false, &mut s.kv),
                ("observer_gain", true, &mut s.observer_gain),
            ],
            ControllerSpec::Adrc(s) => vec![
                ("observer_bandwidth", false, &mut s.observer_bandwidth),
                ("controller_bandwidth", false, &mut s.controller_bandwidth),
            ],
            ControllerSpec::Tde(s) => {
                vec![("kp", false, &mut s.kp), ("kv", false, &mut s.kv), ("m_bar", true, &mut s.m_bar)]
            }
            ControllerSpec::SlotineLi(s) => {
                vec![
                    ("lambda", false, &mut s.lambda),
                    ("kd", true, &mut s.kd),
                    ("gamma", false, &mut s.gamma),
                ]
            }
            ControllerSpec::RbfNn(s) => vec![("lambda", false, &mut s.lambda), ("kv", true, &mut s.kv)],
        }
    }

    /// Fills what the spec leaves to an arm of `n` joints from the controller's template for it
    /// ([`controller_templates`], the one home of these defaults): every per-joint vector not
    /// given (a torque-level gain or an inertia scaled by the joint's M0_ii(q(0)), `inertia`'s
    /// answer, asked only when needed), and, on an arm other than the elbow (n != 2), every
    /// per-joint member of CTC or CTC + fuzzy still at the elbow's default (whose two values
    /// cannot fit it; a CTC + fuzzy left entirely at its default takes the template's whole
    /// design: inputs, normalisation, Gamma's convention, the acceleration source). Returns
    /// the members filled, those scaled by inertia marked.
    pub fn fit_to_joints(&mut self, n: usize, inertia: impl FnOnce() -> Vec<f64>) -> Vec<String> {
        self.broadcast_every_joint(n);
        let elbow_default = n != 2 && self.elbow_defaults_left();
        if !elbow_default && !self.vectors().iter().any(|(_, _, v)| v.is_empty()) {
            return Vec::new();
        }
        let kind = self.kind();
        let mut template = controller_templates(n)
            .into_iter()
            .find(|t| t.kind() == kind)
            .expect("a template for every controller");
        let mut filled: Vec<String> = Vec::new();
        if elbow_default {
            filled.extend(self.take_elbow_defaults(&template).into_iter().map(String::from));
        }
        let mut inertia = Some(inertia);
        let mut diagonal: Option<Vec<f64>> = None;
        for ((name, scaled, given), (_, _, default)) in self.vectors().into_iter().zip(template.vectors()) {
            if !given.is_empty() {
                continue;
            }
            *given = std::mem::take(default);
            if scaled && given.len() == n {
                let m = diagonal.get_or_insert_with(|| inertia.take().map_or_else(Vec::new, |f| f()));
                given.iter_mut().zip(m.iter()).for_each(|(g, m)| *g *= m);
                filled.push(format!("{name} (times M0_ii(q(0)))"));
            } else {
                filled.push(name.to_string());
            }
        }
        filled
    }

    /// Every per-joint member written as one number becomes that number for each of the `n`
    /// joints (Slotine-Li's Gamma, one value per model parameter, keeps its one value: the
    /// controller reads one value as every parameter's).
    fn broadcast_every_joint(&mut self, n: usize) {
        let slotine_li = matches!(self, ControllerSpec::SlotineLi(_));
        for (name, _, vector) in self.vectors() {
            vector.broadcast(if slotine_li && name == "gamma" { 1 } else { n });
        }
    }

    /// True when a member of CTC or CTC + fuzzy is at the elbow's default.
    fn elbow_defaults_left(&self) -> bool {
        let (ctc, fuzzy) = (CtcGains::default(), CtcFuzzySpec::default());
        match self {
            ControllerSpec::Ctc(s) => s.kp == ctc.kp || s.kv == ctc.kv,
            ControllerSpec::CtcFuzzy(s) => {
                s.kp == fuzzy.kp
                    || s.kv == fuzzy.kv
                    || s.gamma == fuzzy.gamma
                    || s.riccati_q == fuzzy.riccati_q
            }
            _ => false,
        }
    }

    /// Every member of CTC or CTC + fuzzy still at the elbow's default takes the template's.
    fn take_elbow_defaults(&mut self, template: &ControllerSpec) -> Vec<&'static str> {
        fn take<T: PartialEq + Clone>(
            name: &'static str,
            given: &mut T,
            elbow: &T,
            arm: &T,
            out: &mut Vec<&'static str>,
        ) {
            if given == elbow && given != arm {
                *given = arm.clone();
                out.push(name);
            }
        }
        let mut out = Vec::new();
        match (self, template) {
            (ControllerSpec::Ctc(s), ControllerSpec::Ctc(t)) => {
                let elbow = CtcGains::default();
                take("kp", &mut s.kp, &elbow.kp, &t.kp, &mut out);
                take("kv", &mut s.kv, &elbow.kv, &t.kv, &mut out);
            }
            (ControllerSpec::CtcFuzzy(s), ControllerSpec::CtcFuzzy(t)) => {
                let e = CtcFuzzySpec::default();
                if *s == e {
                    // Left entirely at the elbow's default: the arm's whole default design.
                    *s = t.clone();
                    out.push("every member");
                    return out;
                }
                // Otherwise only what cannot fit the arm; the choices that fit any arm stay.
                take("kp", &mut s.kp, &e.kp, &t.kp, &mut out);
                take("kv", &mut s.kv, &e.kv, &t.kv, &mut out);
                take("gamma", &mut s.gamma, &e.gamma, &t.gamma, &mut out);
                take("riccati_q", &mut s.riccati_q, &e.riccati_q, &t.riccati_q, &mut out);
            }
            _ => {}
        }
        out
    }

    /// The default controller for an arm of `n` joints other than the paper's
    /// elbow (see [`crate::spec::SimulationSpec::fit_defaults_to_arm`]): CTC + fuzzy
    /// with Kp = 25, Kv = 10, the desired acceleration, the velocity and the error
    /// as inputs normalised per input, Gamma = 9 as a rate, Q = 15 I.
    pub fn default_for(n: usize) -> Self {
        ControllerSpec::CtcFuzzy(CtcFuzzySpec {
            kp: vec![25.0; n].into(),
            kv: vec![10.0; n].into(),
            inputs: vec![FuzzySignal::Qddot, FuzzySignal::Qdot, FuzzySignal::E],
            normalisation: Normalisation::PerInput,
            gamma: vec![9.0; n].into(),
            gamma_convention: GammaConvention::Rate,
            riccati_q: RiccatiQ::Diagonal(vec![15.0; 2 * n]),
            acceleration_source: AccelerationSource::Desired,
            ..CtcFuzzySpec::default()
        })
    }
}

/// The controllers a person starts from, one of each type in the order of [`ControllerSpec`]'s
/// variants, sized for `n` joints: what the dashboard's picker puts into a spec
/// (`GET /v1/controllers?joints=n`). On the paper's elbow (n = 2) the CTC family keeps the
/// paper's Kp = 8, Kv = 5.5 (CTC + fuzzy as `paper-case-3-reproduced` reads the paper); on any
/// other arm it takes Kp = 25, Kv = 10 (critically damped error dynamics at 5 rad/s), CTC + fuzzy
/// as [`ControllerSpec::default_for`]. The rest is per joint as written here, the same for any n.
pub fn controller_templates(n: usize) -> Vec<ControllerSpec> {
    let v = |x: f64| vec![x; n];
    let (kp, kv) = if n == 2 { (v(8.0), v(5.5)) } else { (v(25.0), v(10.0)) };
    // On the elbow, the paper's inputs (qddot_d, qdot, q) as `paper-case-3-reproduced` has them.
    let fuzzy = match ControllerSpec::default_for(n) {
        ControllerSpec::CtcFuzzy(f) if n == 2 => {
            let inputs = CtcFuzzySpec::default().inputs;
            ControllerSpec::CtcFuzzy(CtcFuzzySpec {
                inputs,
                kp: PerJoint::from(kp.clone()),
                kv: PerJoint::from(kv.clone()),
                ..f
            })
        }
        other => other,
    };
    let written = serde_json::json!([
        {"type": "pd", "kp": v(100.0), "kv": v(20.0), "gravity_compensation": true},
        {"type": "pid", "kp": v(100.0), "ki": v(10.0), "kv": v(20.0), "integral_limit": 1.0, "gravity_compensation": true},
        {"type": "ctc", "kp": kp, "kv": kv},
        serde_json::to_value(&fuzzy).expect("specs serialise"),
        {"type": "ctc_smc", "kp": kp, "kv": kv, "lambda": v(5.0), "gain": v(20.0), "boundary_layer": v(0.05)},
        {"type": "ctc_ndob", "kp": kp, "kv": kv, "observer_gain": v(20.0)},
        {"type": "adrc", "observer_bandwidth": v(40.0), "controller_bandwidth": v(8.0)},
        {"type": "tde", "kp": v(25.0), "kv": v(10.0), "m_bar": v(0.1)},
        {"type": "slotine_li", "lambda": v(5.0), "kd": v(30.0), "gamma": [0.05]},
        {"type": "rbf_nn", "lambda": v(5.0), "kv": v(50.0), "centres": 64, "width": 0.5, "rate": 1000.0, "kappa": 0.01}
    ]);
    serde_json::from_value(written).expect("the templates are controller specs")
}

/// PD gains.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct PdSpec {
    /// Kp per joint, N m/rad. Default: the arm's template (`GET /v1/controllers?joints=n`).
    #[cfg_attr(feature = "openapi", schema(value_type = crate::spec::bounds::PerJointNonNegativeGain))]
    #[serde(default)]
    pub kp: PerJoint,
    /// Kv per joint, N m s/rad. Default: the arm's template (`GET /v1/controllers?joints=n`).
    #[cfg_attr(feature = "openapi", schema(value_type = crate::spec::bounds::PerJointNonNegativeGain))]
    #[serde(default)]
    pub kv: PerJoint,
    /// Add the nominal gravity G0(q). Default false.
    #[serde(default)]
    pub gravity_compensation: bool,
}

/// PID gains with a clamped integral.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct PidSpec {
    /// Kp per joint, N m/rad. Default: the arm's template (`GET /v1/controllers?joints=n`).
    #[cfg_attr(feature = "openapi", schema(value_type = crate::spec::bounds::PerJointNonNegativeGain))]
    #[serde(default)]
    pub kp: PerJoint,
    /// Ki per joint, N m/(rad s). Default: the arm's template (`GET /v1/controllers?joints=n`).
    #[cfg_attr(feature = "openapi", schema(value_type = crate::spec::bounds::PerJointNonNegativeGain))]
    #[serde(default)]
    pub ki: PerJoint,
    /// Kv per joint, N m s/rad. Default: the arm's template (`GET /v1/controllers?joints=n`).
    #[cfg_attr(feature = "openapi", schema(value_type = crate::spec::bounds::PerJointNonNegativeGain))]
    #[serde(default)]
    pub kv: PerJoint,
    /// Anti-windup: |integral(e)_i| is held at or below this bound, rad s. Default 1.
    #[serde(default = "default_integral_limit")]
    #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0))]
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
    #[cfg_attr(feature = "openapi", schema(value_type = crate::spec::bounds::PerJointPositiveGain))]
    pub kp: PerJoint,
    /// Kv per joint, 1/s.
    #[cfg_attr(feature = "openapi", schema(value_type = crate::spec::bounds::PerJointPositiveGain))]
    pub kv: PerJoint,
}

impl Default for CtcGains {
    fn default() -> Self {
        Self { kp: vec![8.0, 8.0].into(), kv: vec![5.5, 5.5].into() }
    }
}

/// Sliding-mode compensator on top of CTC.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct CtcSmcSpec {
    /// CTC Kp per joint, 1/s^2. Default: the arm's template (`GET /v1/controllers?joints=n`).
    #[cfg_attr(feature = "openapi", schema(value_type = crate::spec::bounds::PerJointPositiveGain))]
    #[serde(default)]
    pub kp: PerJoint,
    /// CTC Kv per joint, 1/s. Default: the arm's template (`GET /v1/controllers?joints=n`).
    #[cfg_attr(feature = "openapi", schema(value_type = crate::spec::bounds::PerJointPositiveGain))]
    #[serde(default)]
    pub kv: PerJoint,
    /// Sliding-surface slope lambda per joint, 1/s. Default: the arm's template (`GET /v1/controllers?joints=n`).
    #[cfg_attr(feature = "openapi", schema(value_type = crate::spec::bounds::PerJointPositiveGain))]
    #[serde(default)]
    pub lambda: PerJoint,
    /// Switching gain k per joint, rad/s^2 (must exceed the uncertainty bound). Default: the arm's template (`GET /v1/controllers?joints=n`).
    #[cfg_attr(feature = "openapi", schema(value_type = crate::spec::bounds::PerJointNonNegativeGain))]
    #[serde(default)]
    pub gain: PerJoint,
    /// Boundary-layer width phi per joint, rad/s; 0 gives the discontinuous sign law. Default: the arm's template (`GET /v1/controllers?joints=n`).
    #[cfg_attr(feature = "openapi", schema(value_type = crate::spec::bounds::PerJointNonNegative))]
    #[serde(default)]
    pub boundary_layer: PerJoint,
}

/// CTC plus a nonlinear disturbance observer (Chen et al. 2000).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct CtcNdobSpec {
    /// CTC Kp per joint, 1/s^2. Default: the arm's template (`GET /v1/controllers?joints=n`).
    #[cfg_attr(feature = "openapi", schema(value_type = crate::spec::bounds::PerJointPositiveGain))]
    #[serde(default)]
    pub kp: PerJoint,
    /// CTC Kv per joint, 1/s. Default: the arm's template (`GET /v1/controllers?joints=n`).
    #[cfg_attr(feature = "openapi", schema(value_type = crate::spec::bounds::PerJointPositiveGain))]
    #[serde(default)]
    pub kv: PerJoint,
    /// The diagonal of the observer's constant X^-1, N m s/rad (kg m^2/s): the
    /// estimate obeys d_hat_dot = X^-1 M0(q)^-1 (d - d_hat), so X^-1_ii close to
    /// l M0_ii gives joint i an observer bandwidth of about l (1/s). Default: the arm's template (`GET /v1/controllers?joints=n`).
    #[cfg_attr(feature = "openapi", schema(value_type = crate::spec::bounds::PerJointPositiveGain))]
    #[serde(default)]
    pub observer_gain: PerJoint,
}

/// Linear ADRC per joint (Gao 2003): b0_i = 1 / M0_ii(q), observer gains
/// 3 w_o, 3 w_o^2, w_o^3, controller gains k_p = w_c^2, k_d = 2 w_c.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct AdrcSpec {
    /// Observer bandwidth w_o per joint, rad/s (typically 3 to 10 times `controller_bandwidth`). Default: the arm's template (`GET /v1/controllers?joints=n`).
    #[cfg_attr(feature = "openapi", schema(value_type = crate::spec::bounds::PerJointPositiveGain))]
    #[serde(default)]
    pub observer_bandwidth: PerJoint,
    /// Controller bandwidth w_c per joint, rad/s. Default: the arm's template (`GET /v1/controllers?joints=n`).
    #[cfg_attr(feature = "openapi", schema(value_type = crate::spec::bounds::PerJointPositiveGain))]
    #[serde(default)]
    pub controller_bandwidth: PerJoint,
}

/// Time-delay estimation control. Needs `simulation.control_period` (the delay L).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct TdeSpec {
    /// Kp per joint, 1/s^2. Default: the arm's template (`GET /v1/controllers?joints=n`).
    #[cfg_attr(feature = "openapi", schema(value_type = crate::spec::bounds::PerJointPositiveGain))]
    #[serde(default)]
    pub kp: PerJoint,
    /// Kv per joint, 1/s. Default: the arm's template (`GET /v1/controllers?joints=n`).
    #[cfg_attr(feature = "openapi", schema(value_type = crate::spec::bounds::PerJointPositiveGain))]
    #[serde(default)]
    pub kv: PerJoint,
    /// The constant diagonal M_bar per joint, kg m^2 (kg for prismatic joints). Default: the arm's template (`GET /v1/controllers?joints=n`).
    #[cfg_attr(feature = "openapi", schema(value_type = crate::spec::bounds::PerJointPositiveInertia))]
    #[serde(default)]
    pub m_bar: PerJoint,
}

/// Slotine-Li adaptive control. The parameter vector a is the nominal model's:
/// for the two-link elbow its five base parameters [theta1, theta2, theta3,
/// gravity1, gravity2]; for a serial chain eleven per link, [m, m c_x, m c_y,
/// m c_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz, I_a] with the inertia about the
/// link frame's origin in that frame and I_a the reflected rotor inertia.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct SlotineLiSpec {
    /// Lambda per joint (s = edot + Lambda e), 1/s. Default: the arm's template (`GET /v1/controllers?joints=n`).
    #[cfg_attr(feature = "openapi", schema(value_type = crate::spec::bounds::PerJointPositiveGain))]
    #[serde(default)]
    pub lambda: PerJoint,
    /// K_D per joint, N m s/rad. Default: the arm's template (`GET /v1/controllers?joints=n`).
    #[cfg_attr(feature = "openapi", schema(value_type = crate::spec::bounds::PerJointPositiveGain))]
    #[serde(default)]
    pub kd: PerJoint,
    /// The diagonal of Gamma: one value for every parameter, or one per parameter. Default: the arm's template (`GET /v1/controllers?joints=n`).
    #[cfg_attr(feature = "openapi", schema(value_type = crate::spec::bounds::PerJointPositiveGain))]
    #[serde(default)]
    pub gamma: PerJoint,
    /// a_hat(0). Default: the nominal model's parameters.
    #[serde(default)]
    pub initial_parameters: Option<Vec<f64>>,
}

/// Gaussian RBF network adaptive control (Lewis et al. 1996). With e = qd - q
/// and r = edot + Lambda e (signs of the source): tau = f0 + W_hat^T phi(x) + Kv r,
/// W_hat_dot = F phi r^T - kappa F ||r|| W_hat, x = [e, edot, qd, qd_dot, qd_ddot].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct RbfNnSpec {
    /// Lambda per joint, 1/s. Default: the arm's template (`GET /v1/controllers?joints=n`).
    #[cfg_attr(feature = "openapi", schema(value_type = crate::spec::bounds::PerJointPositiveGain))]
    #[serde(default)]
    pub lambda: PerJoint,
    /// Kv per joint, N m s/rad. Default: the arm's template (`GET /v1/controllers?joints=n`).
    #[cfg_attr(feature = "openapi", schema(value_type = crate::spec::bounds::PerJointPositiveGain))]
    #[serde(default)]
    pub kv: PerJoint,
    /// Number of Gaussian centres (basis functions). Default 64.
    #[serde(default = "default_rbf_centres")]
    #[cfg_attr(feature = "openapi", schema(minimum = 1, maximum = 4096))]
    pub centres: usize,
    /// Width of every Gaussian in the scaled input space (each input divided by
    /// its `input_scale`), where the centres lie in [-1, 1]. Default 0.5.
    #[serde(default = "default_rbf_width")]
    #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0))]
    pub width: f64,
    /// The scale of each signal of x, in the order [e, edot, qd, qd_dot, qd_ddot]
    /// (rad, rad/s, rad, rad/s, rad/s^2). Default [0.1, 0.5, 3, 3, 10].
    #[serde(default = "default_rbf_scale")]
    #[cfg_attr(feature = "openapi", schema(min_items = 5, max_items = 5))]
    #[cfg_attr(feature = "openapi", schema(value_type = Vec<crate::spec::bounds::Positive>))]
    pub input_scale: [f64; 5],
    /// F = rate I, the adaptation rate (the basis is normalised to sum to one,
    /// so this is about the rate of the nearest centre's weights). Default 1000.
    #[serde(default = "default_rbf_rate")]
    #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0))]
    pub rate: f64,
    /// kappa of the e-modification (>= 0). Default 0.01.
    #[serde(default = "default_rbf_kappa")]
    #[cfg_attr(feature = "openapi", schema(minimum = 0))]
    pub kappa: f64,
    /// Divide every phi by their sum (a normalised RBF network, which keeps
    /// the basis active when x has many dimensions). Default true.
    #[serde(default = "default_true")]
    pub normalised: bool,
    /// Add the nominal model's f0 = M0 (qd_ddot + Lambda edot) + C0 (qd_dot + Lambda e) + G0,
    /// so the network learns only what the model lacks (a compensator, like the
    /// fuzzy one); false: the network learns all of f, as in the source. Default true.
    #[serde(default = "default_true")]
    pub nominal_model: bool,
    /// Seed of the centres, drawn uniformly in [-1, 1] per input. Default 0.
    #[serde(default)]
    pub seed: u64,
}

fn default_rbf_centres() -> usize {
    64
}
fn default_rbf_width() -> f64 {
    0.5
}
fn default_rbf_scale() -> [f64; 5] {
    [0.1, 0.5, 3.0, 3.0, 10.0]
}
fn default_rbf_rate() -> f64 {
    1000.0
}
fn default_rbf_kappa() -> f64 {
    0.01
}
fn default_true() -> bool {
    true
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
        #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0))]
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
    #[cfg_attr(feature = "openapi", schema(value_type = crate::spec::bounds::PerJointPositiveGain))]
    pub kp: PerJoint,
    /// CTC Kv per joint, 1/s. Default [5.5, 5.5].
    #[cfg_attr(feature = "openapi", schema(value_type = crate::spec::bounds::PerJointPositiveGain))]
    pub kv: PerJoint,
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
    #[cfg_attr(feature = "openapi", schema(value_type = crate::spec::bounds::PerJointGamma))]
    pub gamma: PerJoint,
    /// How Gamma is read. Default `inverse_gain` (eq. 21 as printed).
    pub gamma_convention: GammaConvention,
    /// Q of eq. (22). Default diagonal 15 (the paper's diag(15, 15, 15, 15)).
    pub riccati_q: RiccatiQ,
    /// W_hat(0), n rows of N entries. Default zeros.
    pub initial_weights: Option<Vec<Vec<f64>>>,
    /// Acceleration fed to the fuzzy system. Default `previous_sample`.
    pub acceleration_source: AccelerationSource,
    /// Robust modification: keep ||W_hat||_F within this radius by projection. Default: off.
    #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0))]
    pub projection_radius: Option<f64>,
    /// Robust modification: sigma-modification, adds -sigma W_hat to eq. (21). Default: off.
    #[cfg_attr(feature = "openapi", schema(minimum = 0))]
    pub sigma: Option<f64>,
}

impl Default for CtcFuzzySpec {
    fn default() -> Self {
        Self {
            kp: vec![8.0, 8.0].into(),
            kv: vec![5.5, 5.5].into(),
            inputs: vec![FuzzySignal::Qddot, FuzzySignal::Qdot, FuzzySignal::Q],
            sets: paper_membership_sets(),
            sets_per_input: None,
            rules: RuleStructure::SingleAntecedent,
            normalisation: Normalisation::Global,
            gamma: vec![9.0, 9.0].into(),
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

/// The facts about the run a controller's checks need beyond its own settings.
pub(crate) struct ControllerContext {
    /// Joints.
    pub n: usize,
    /// Length of the nominal model's parameter vector (Slotine-Li's a).
    pub parameters: usize,
    /// The zero-order hold's period, if any.
    pub control_period: Option<f64>,
}

pub(crate) fn check_controller(
    c: &mut Check,
    spec: &ControllerSpec,
    cx: &ControllerContext,
    limits: &Limits,
) {
    let n = cx.n;
    let p = "/controller";
    match spec {
        ControllerSpec::Pd(s) => {
            c.joints("/controller/kp", "Kp", &s.kp, n, non_negative_each);
            c.joints("/controller/kv", "Kv", &s.kv, n, non_negative_each);
        }
        ControllerSpec::Pid(s) => {
            c.joints("/controller/kp", "Kp", &s.kp, n, non_negative_each);
            c.joints("/controller/ki", "Ki", &s.ki, n, non_negative_each);
            c.joints("/controller/kv", "Kv", &s.kv, n, non_negative_each);
            c.positive("/controller/integral_limit", "integral limit", s.integral_limit);
        }
        ControllerSpec::Ctc(g) => check_ctc_gains(c, p, &g.kp, &g.kv, n),
        ControllerSpec::CtcSmc(s) => {
            check_ctc_gains(c, p, &s.kp, &s.kv, n);
            c.joints("/controller/lambda", "sliding-surface slope", &s.lambda, n, positive_each);
            c.joints("/controller/gain", "switching gain", &s.gain, n, non_negative_each);
            c.joints(
                "/controller/boundary_layer",
                "boundary-layer width",
                &s.boundary_layer,
                n,
                non_negative_each,
            );
        }
        ControllerSpec::CtcFuzzy(s) => check_fuzzy(c, p, s, n, limits),
        ControllerSpec::CtcNdob(s) => {
            check_ctc_gains(c, p, &s.kp, &s.kv, n);
            c.joints("/controller/observer_gain", "observer gain X^-1", &s.observer_gain, n, positive_each);
        }
        ControllerSpec::Adrc(s) => {
            c.joints(
                "/controller/observer_bandwidth",
                "observer bandwidth",
                &s.observer_bandwidth,
                n,
                positive_each,
            );
            c.joints(
                "/controller/controller_bandwidth",
                "controller bandwidth",
                &s.controller_bandwidth,
                n,
                positive_each,
            );
        }
        ControllerSpec::Tde(s) => {
            check_ctc_gains(c, p, &s.kp, &s.kv, n);
            c.joints("/controller/m_bar", "M_bar", &s.m_bar, n, positive_each);
            c.at_most_each("/controller/m_bar", "M_bar", &s.m_bar, n, super::validate::MAX_INERTIA);
            if cx.control_period.is_none() {
                c.fail(
                    "/simulation/control_period",
                    "time-delay estimation needs a control period: the delay L is one sample (set simulation.control_period)",
                );
            }
        }
        ControllerSpec::SlotineLi(s) => {
            c.joints("/controller/lambda", "Lambda", &s.lambda, n, positive_each);
            c.joints("/controller/kd", "K_D", &s.kd, n, positive_each);
            check_parameter_list(c, "/controller/gamma", "Gamma", &s.gamma, cx.parameters, true);
            if let Some(a) = &s.initial_parameters {
                check_parameter_list(
                    c,
                    "/controller/initial_parameters",
                    "a_hat(0)",
                    a,
                    cx.parameters,
                    false,
                );
            }
        }
        ControllerSpec::RbfNn(s) => check_rbf(c, p, s, n, limits),
    }
    let gains: Vec<(&str, &Vec<f64>)> = match spec {
        ControllerSpec::Pd(s) => vec![("/controller/kp", &s.kp), ("/controller/kv", &s.kv)],
        ControllerSpec::Pid(s) => {
            vec![("/controller/kp", &s.kp), ("/controller/ki", &s.ki), ("/controller/kv", &s.kv)]
        }
        ControllerSpec::Ctc(g) => vec![("/controller/kp", &g.kp), ("/controller/kv", &g.kv)],
        ControllerSpec::CtcSmc(s) => {
            vec![
                ("/controller/kp", &s.kp),
                ("/controller/kv", &s.kv),
                ("/controller/lambda", &s.lambda),
                ("/controller/gain", &s.gain),
            ]
        }
        ControllerSpec::CtcFuzzy(s) => vec![("/controller/kp", &s.kp), ("/controller/kv", &s.kv)],
        ControllerSpec::CtcNdob(s) => vec![
            ("/controller/kp", &s.kp),
            ("/controller/kv", &s.kv),
            ("/controller/observer_gain", &s.observer_gain),
        ],
        ControllerSpec::Adrc(s) => {
            vec![
                ("/controller/observer_bandwidth", &s.observer_bandwidth),
                ("/controller/controller_bandwidth", &s.controller_bandwidth),
            ]
        }
        ControllerSpec::Tde(s) => vec![("/controller/kp", &s.kp), ("/controller/kv", &s.kv)],
        ControllerSpec::SlotineLi(s) => vec![("/controller/lambda", &s.lambda), ("/controller/kd", &s.kd)],
        ControllerSpec::RbfNn(s) => vec![("/controller/lambda", &s.lambda), ("/controller/kv", &s.kv)],
    };
    for (pointer, values) in gains {
        c.at_most_each(pointer, "gain", values, n, super::validate::MAX_GAIN);
    }
}

/// One value for all, or one per parameter of the model (`positive`: each > 0, else finite).
fn check_parameter_list(c: &mut Check, p: &str, what: &str, v: &[f64], parameters: usize, positive: bool) {
    let broadcast = positive && v.len() == 1;
    if !broadcast && v.len() != parameters {
        let one = if positive { "one value, or " } else { "" };
        c.fail(p, format!("{what} needs {one}one value per model parameter ({parameters}), got {}", v.len()));
        return;
    }
    for (i, &x) in v.iter().enumerate() {
        let pi = format!("{p}/{i}");
        if positive {
            c.positive(&pi, what, x);
            if x.is_finite() && x > super::validate::MAX_GAIN {
                c.fail(
                    pi,
                    format!(
                        "{what} {x:e} is beyond the plausible range [0, {:e}]",
                        super::validate::MAX_GAIN
                    ),
                );
            }
        } else {
            c.any_finite(&pi, what, x);
        }
    }
}

/// The most centres an RBF network may have (its weights are integrated state, centres x joints).
pub const MAX_RBF_CENTRES: usize = 4096;

fn check_rbf(c: &mut Check, p: &str, s: &RbfNnSpec, n: usize, limits: &Limits) {
    let at = |name: &str| format!("{p}/{name}");
    c.joints(&at("lambda"), "Lambda", &s.lambda, n, positive_each);
    c.joints(&at("kv"), "Kv", &s.kv, n, positive_each);
    let most = MAX_RBF_CENTRES.min(limits.max_rules);
    if s.centres == 0 || s.centres > most {
        c.fail(at("centres"), format!("the network needs between 1 and {most} centres, got {}", s.centres));
    }
    c.positive(&at("width"), "width", s.width);
    for (i, &v) in s.input_scale.iter().enumerate() {
        c.positive(format_args!("{p}/input_scale/{i}"), "input scale", v);
    }
    c.positive(&at("rate"), "adaptation rate", s.rate);
    c.non_negative(&at("kappa"), "kappa", s.kappa);
}

fn check_ctc_gains(c: &mut Check, p: &str, kp: &[f64], kv: &[f64], n: usize) {
    c.joints(format_args!("{p}/kp"), "Kp (must be positive definite, Remark 1)", kp, n, positive_each);
    c.joints(format_args!("{p}/kv"), "Kv (must be positive definite, Remark 1)", kv, n, positive_each);
}

/// Eq. (21)'s Gamma within [1e-9, 1e9] ([`MIN_GAMMA`], [`super::validate::MAX_GAIN`]): read
/// as a rate or as its inverse, the adaptation rate it gives is finite.
fn gamma_each(c: &mut Check, p: &dyn std::fmt::Display, what: &str, v: f64) {
    c.positive(p, what, v);
    let why = "read as a rate or as its inverse (`gamma_convention`), it must give a finite adaptation rate";
    c.within(p, what, v, MIN_GAMMA, super::validate::MAX_GAIN, why);
}

/// The smallest Gamma of the fuzzy compensator (the inverse of the largest gain).
pub const MIN_GAMMA: f64 = 1.0 / super::validate::MAX_GAIN;

fn check_fuzzy(c: &mut Check, p: &str, s: &CtcFuzzySpec, n: usize, limits: &Limits) {
    // The runs of a study or a tune's members mostly share one compensator: one found valid
    // last on this thread (the same settings, joints and rule limit) is not walked again.
    thread_local! {
        static LAST_VALID: std::cell::RefCell<Option<(CtcFuzzySpec, usize, usize)>> =
            const { std::cell::RefCell::new(None) };
    }
    let seen = LAST_VALID.with_borrow(|last| {
        last.as_ref().is_some_and(|(v, k, rules)| *k == n && *rules == limits.max_rules && v == s)
    });
    if seen && !c.joints_unknown {
        return;
    }
    let before = c.problems.len();
    walk_fuzzy(c, p, s, n, limits);
    if c.problems.len() == before && !c.joints_unknown {
        LAST_VALID.with_borrow_mut(|last| *last = Some((s.clone(), n, limits.max_rules)));
    }
}

fn walk_fuzzy(c: &mut Check, p: &str, s: &CtcFuzzySpec, n: usize, limits: &Limits) {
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
    c.joints(&at("gamma"), "Gamma", &s.gamma, n, gamma_each);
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
                c.any_finite(format_args!("{pk}/centre"), "centre", centre);
                c.positive(format_args!("{pk}/width"), "width", width);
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
        RiccatiQ::Diagonal(d) => c.joints(
            format_args!("{p}/diagonal"),
            "Q diagonal (2n entries, positive)",
            d,
            2 * n,
            positive_each,
        ),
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

#[cfg(test)]
mod template_tests {
    use super::*;

    #[test]
    fn there_is_one_template_of_every_controller_type_sized_for_the_arm() {
        for n in [1, 2, 6, 7] {
            let templates = controller_templates(n);
            let tags: Vec<String> = templates
                .iter()
                .map(|c| serde_json::to_value(c).unwrap()["type"].as_str().unwrap().to_string())
                .collect();
            assert_eq!(
                tags,
                [
                    "pd",
                    "pid",
                    "ctc",
                    "ctc_fuzzy",
                    "ctc_smc",
                    "ctc_ndob",
                    "adrc",
                    "tde",
                    "slotine_li",
                    "rbf_nn"
                ]
            );
            for c in &templates {
                let json = serde_json::to_value(c).unwrap();
                let per_joint = ["kp", "kv", "kd", "lambda", "observer_bandwidth"];
                for key in per_joint.iter().filter(|k| json.get(**k).is_some()) {
                    assert_eq!(json[key].as_array().unwrap().len(), n, "{key} of {json}");
                }
            }
        }
        assert_eq!(
            controller_templates(2)[3],
            crate::presets::find("paper-case-3-reproduced").unwrap().spec.controller
        );
    }
}
