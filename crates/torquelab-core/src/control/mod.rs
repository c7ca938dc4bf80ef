//! Tracking controllers: PD, PID, CTC (eq. 9), and CTC with a fuzzy (eqs. 12-22)
//! or sliding-mode compensator; and the methods after the paper a researcher
//! compares against: CTC with a nonlinear disturbance observer, linear ADRC,
//! time-delay estimation, Slotine-Li adaptive control and an RBF neural network
//! (`observer`, `adaptive`). Controllers read the nominal model only and the
//! measured state; they never see the actual plant.

mod adaptive;
pub mod fuzzy;
mod observer;
pub mod riccati;

pub use adaptive::RbfNetwork;

use nalgebra::{DMatrix, DVector};

use crate::model::{Arm, Dynamics, JointTrig, ModelData};
use crate::spec::{AccelerationSource, ControllerSpec, Problem};
use crate::trajectory::Reference;
use fuzzy::{FuzzyCompensator, FuzzyWorkspace, Signals};

/// A controller's constant data.
#[derive(Debug, Clone)]
pub enum Controller {
    /// PD, optionally with nominal gravity compensation.
    Pd { kp: Vec<f64>, kv: Vec<f64>, gravity: bool },
    /// PID with a clamped integral; state: integral of e (n).
    Pid { kp: Vec<f64>, ki: Vec<f64>, kv: Vec<f64>, limit: f64, gravity: bool },
    /// CTC of eq. (9).
    Ctc { kp: Vec<f64>, kv: Vec<f64> },
    /// CTC plus fuzzy compensator; state: W_hat (n x N).
    CtcFuzzy {
        kp: Vec<f64>,
        kv: Vec<f64>,
        compensator: Box<FuzzyCompensator>,
        acceleration: AccelerationSource,
    },
    /// CTC plus sliding-mode compensator with boundary layer.
    CtcSmc { kp: Vec<f64>, kv: Vec<f64>, lambda: Vec<f64>, gain: Vec<f64>, boundary: Vec<f64> },
    /// CTC plus nonlinear disturbance observer; state: z (n).
    CtcNdob { kp: Vec<f64>, kv: Vec<f64>, gain: Vec<f64> },
    /// Linear ADRC; state: [z1, z2, z3] (3 n).
    Adrc { observer: Vec<f64>, controller: Vec<f64> },
    /// Time-delay estimation, at the control period `period`; memory in the workspace.
    Tde { kp: Vec<f64>, kv: Vec<f64>, m_bar: Vec<f64>, period: f64 },
    /// Slotine-Li; state: a_hat (the model's parameter count).
    SlotineLi { lambda: Vec<f64>, kd: Vec<f64>, gamma: Vec<f64>, initial: Vec<f64> },
    /// RBF neural network; state: W_hat (centres x n).
    RbfNn(Box<RbfNetwork>),
}

/// What the controller is given at one instant.
pub struct ControlInput<'a> {
    /// Measured q, with its joint sines and cosines.
    pub trig: &'a JointTrig,
    /// Measured q.
    pub q: &'a DVector<f64>,
    /// Measured qdot.
    pub qdot: &'a DVector<f64>,
    /// The plant acceleration held from the previous sample.
    pub qddot_held: &'a DVector<f64>,
    /// The torque applied (after any limit) at the previous evaluation of the
    /// plant: under a zero-order hold, the torque of the previous sample.
    pub tau_applied: &'a DVector<f64>,
    /// q_d, qd_dot, qd_ddot.
    pub reference: &'a Reference,
}

/// What the controller produces.
#[derive(Debug, Clone)]
pub struct ControlOutput {
    /// tau = tau0 + tau_c (before saturation), N m.
    pub tau: DVector<f64>,
    /// Base law (CTC part), N m.
    pub tau0: DVector<f64>,
    /// Compensator part, N m.
    pub tau_c: DVector<f64>,
    /// The compensator's estimate of rho, rad/s^2.
    pub rho_hat: DVector<f64>,
}

impl ControlOutput {
    /// Zeroed buffers for `n` joints.
    pub fn zeros(n: usize) -> Self {
        Self {
            tau: DVector::zeros(n),
            tau0: DVector::zeros(n),
            tau_c: DVector::zeros(n),
            rho_hat: DVector::zeros(n),
        }
    }

    /// Copies every field from `other` (same size) without allocating.
    pub fn copy_from(&mut self, other: &ControlOutput) {
        self.tau.copy_from(&other.tau);
        self.tau0.copy_from(&other.tau0);
        self.tau_c.copy_from(&other.tau_c);
        self.rho_hat.copy_from(&other.rho_hat);
    }
}

/// Scratch space of a controller.
#[derive(Debug, Clone)]
pub struct ControlWorkspace {
    /// The nominal model's scratch space.
    model: ModelData,
    m0: DMatrix<f64>,
    h0: DVector<f64>,
    /// e = q - q_d (measured).
    pub e: DVector<f64>,
    /// edot = qdot - qd_dot (measured).
    pub edot: DVector<f64>,
    /// [e; edot].
    pub x: Vec<f64>,
    v: DVector<f64>,
    /// A per-joint scratch vector (s, r, or a right-hand side to solve).
    aux: DVector<f64>,
    chol: DMatrix<f64>,
    qdot_r: DVector<f64>,
    qddot_r: DVector<f64>,
    /// The regressor, n x parameters (only for the controllers that use it).
    y: DMatrix<f64>,
    fuzzy: Option<FuzzyWorkspace>,
    rbf: Option<adaptive::RbfWorkspace>,
    delay: Option<observer::DelayMemory>,
}

impl ControlWorkspace {
    /// M0(q) and H0(q, qdot) of the last evaluation, for a controller that computes them
    /// ([`crate::spec::ControllerSpec::evaluates_nominal_dynamics`]).
    pub fn nominal_dynamics(&self) -> (&DMatrix<f64>, &DVector<f64>) {
        (&self.m0, &self.h0)
    }
}

impl Controller {
    /// Builds a validated spec for the `nominal` model of `n` joints, with the
    /// zero-order hold's `control_period`; the problem (at its field) when eq. (22) has no solution.
    pub fn from_spec(
        spec: &ControllerSpec,
        nominal: &Arm,
        control_period: Option<f64>,
    ) -> Result<Self, Problem> {
        let n = nominal.dof();
        Ok(match spec {
            ControllerSpec::Pd(s) => {
                Controller::Pd { kp: s.kp.to_vec(), kv: s.kv.to_vec(), gravity: s.gravity_compensation }
            }
            ControllerSpec::Pid(s) => Controller::Pid {
                kp: s.kp.to_vec(),
                ki: s.ki.to_vec(),
                kv: s.kv.to_vec(),
                limit: s.integral_limit,
                gravity: s.gravity_compensation,
            },
            ControllerSpec::Ctc(g) => Controller::Ctc { kp: g.kp.to_vec(), kv: g.kv.to_vec() },
            ControllerSpec::CtcFuzzy(s) => Controller::CtcFuzzy {
                kp: s.kp.to_vec(),
                kv: s.kv.to_vec(),
                compensator: Box::new(FuzzyCompensator::new(s, n)?),
                acceleration: s.acceleration_source,
            },
            ControllerSpec::CtcSmc(s) => Controller::CtcSmc {
                kp: s.kp.to_vec(),
                kv: s.kv.to_vec(),
                lambda: s.lambda.to_vec(),
                gain: s.gain.to_vec(),
                boundary: s.boundary_layer.to_vec(),
            },
            ControllerSpec::CtcNdob(s) => {
                Controller::CtcNdob { kp: s.kp.to_vec(), kv: s.kv.to_vec(), gain: s.observer_gain.to_vec() }
            }
            ControllerSpec::Adrc(s) => Controller::Adrc {
                observer: s.observer_bandwidth.to_vec(),
                controller: s.controller_bandwidth.to_vec(),
            },
            ControllerSpec::Tde(s) => Controller::Tde {
                kp: s.kp.to_vec(),
                kv: s.kv.to_vec(),
                m_bar: s.m_bar.to_vec(),
                period: control_period.expect("validated: TDE has a control period"),
            },
            ControllerSpec::SlotineLi(s) => Controller::SlotineLi {
                lambda: s.lambda.to_vec(),
                kd: s.kd.to_vec(),
                gamma: s.gamma.to_vec(),
                initial: s.initial_parameters.clone().unwrap_or_else(|| nominal.parameters()),
            },
            ControllerSpec::RbfNn(s) => Controller::RbfNn(Box::new(RbfNetwork::new(s, nominal, n))),
        })
    }

    /// Length of the controller's integrated state.
    pub fn state_len(&self, n: usize) -> usize {
        match self {
            Controller::Pid { .. } => n,
            Controller::CtcFuzzy { compensator, .. } => compensator.state_len(),
            Controller::CtcNdob { .. } => n,
            Controller::Adrc { .. } => 3 * n,
            Controller::SlotineLi { initial, .. } => initial.len(),
            Controller::RbfNn(net) => net.state_len(),
            _ => 0,
        }
    }

    /// Writes the initial controller state for the initial plant state (q0, qdot0).
    pub fn initial_state(&self, out: &mut [f64], q0: &[f64], qdot0: &[f64]) {
        match self {
            Controller::CtcFuzzy { compensator, .. } => out.copy_from_slice(compensator.initial_state()),
            Controller::CtcNdob { gain, .. } => observer::ndob_initial_state(gain, qdot0, out),
            Controller::Adrc { .. } => observer::adrc_initial_state(q0, qdot0, out),
            Controller::SlotineLi { initial, .. } => out.copy_from_slice(initial),
            _ => out.fill(0.0),
        }
    }

    /// True when the controller adapts weights or parameters whose norm is
    /// recorded as `w_hat_norm` (fuzzy, RBF, Slotine-Li).
    pub fn adapts(&self) -> bool {
        matches!(self, Controller::CtcFuzzy { .. } | Controller::RbfNn(_) | Controller::SlotineLi { .. })
    }

    /// The order in which sums over the whole controller state are taken, when it is not the
    /// state's own: the fuzzy compensator's W_hat row by row (it is stored rule-major).
    pub fn state_sum_order(&self) -> Option<Vec<usize>> {
        self.fuzzy().map(|c| c.row_order().collect())
    }

    /// The norm of the adapted weights or parameters in `state`, recorded as `w_hat_norm`:
    /// ||W_hat||_F summed row by row (joint by joint), whatever the state's layout.
    pub fn weights_norm(&self, state: &[f64]) -> f64 {
        match self {
            Controller::CtcFuzzy { compensator, .. } => compensator.weights_norm(state),
            _ => state.iter().map(|v| v * v).sum::<f64>().sqrt(),
        }
    }

    /// The part of the controller state recorded as the series `name`, one
    /// array per element (ADRC's z1 as `q_hat` and z2 as `qdot_hat`,
    /// Slotine-Li's a_hat as `theta_hat`); None where the series does not apply.
    pub fn recorded_state(&self, name: crate::spec::SeriesName, n: usize) -> Option<std::ops::Range<usize>> {
        use crate::spec::SeriesName;
        match (self, name) {
            (Controller::Adrc { .. }, SeriesName::QHat) => Some(0..n),
            (Controller::Adrc { .. }, SeriesName::QdotHat) => Some(n..2 * n),
            (Controller::SlotineLi { initial, .. }, SeriesName::ThetaHat) => Some(0..initial.len()),
            _ => None,
        }
    }

    /// The fuzzy compensator, if any.
    pub fn fuzzy(&self) -> Option<&FuzzyCompensator> {
        match self {
            Controller::CtcFuzzy { compensator, .. } => Some(compensator),
            _ => None,
        }
    }

    /// Scratch space for `n` joints, controlling with the `nominal` model.
    pub fn workspace(&self, n: usize, nominal: &Arm) -> ControlWorkspace {
        let uses_regressor = match self {
            Controller::SlotineLi { .. } => true,
            Controller::RbfNn(net) => net.uses_model(),
            _ => false,
        };
        let parameters = if uses_regressor { nominal.parameter_count() } else { 0 };
        ControlWorkspace {
            model: nominal.data(),
            m0: DMatrix::zeros(n, n),
            h0: DVector::zeros(n),
            e: DVector::zeros(n),
            edot: DVector::zeros(n),
            x: vec![0.0; 2 * n],
            v: DVector::zeros(n),
            aux: DVector::zeros(n),
            chol: DMatrix::zeros(n, n),
            qdot_r: DVector::zeros(n),
            qddot_r: DVector::zeros(n),
            y: DMatrix::zeros(n, parameters),
            fuzzy: self.fuzzy().map(FuzzyCompensator::workspace),
            rbf: match self {
                Controller::RbfNn(net) => Some(adaptive::RbfWorkspace::new(net, n)),
                _ => None,
            },
            delay: matches!(self, Controller::Tde { .. }).then(|| observer::DelayMemory::new(n)),
        }
    }

    /// Evaluates the control law: writes the torques into `out` and the controller-state
    /// derivative into `dstate`. `N` is the number of joints when it is known when compiling, so
    /// that the per-joint loops are concrete, or 0 for as many as the input has: the same code.
    pub fn compute<const N: usize>(
        &self,
        nominal: &Arm,
        ws: &mut ControlWorkspace,
        input: &ControlInput<'_>,
        state: &[f64],
        dstate: &mut [f64],
        out: &mut ControlOutput,
    ) {
        let n = crate::model::joints::<N>(input.q.len());
        let r = input.reference;
        {
            let (q, qdot) = (&input.q.as_slice()[..n], &input.qdot.as_slice()[..n]);
            let (q_d, qd_dot) = (&r.q.as_slice()[..n], &r.qdot.as_slice()[..n]);
            let (e, edot) = (&mut ws.e.as_mut_slice()[..n], &mut ws.edot.as_mut_slice()[..n]);
            let (x_e, x_edot) = ws.x[..2 * n].split_at_mut(n);
            for i in 0..n {
                e[i] = q[i] - q_d[i];
                edot[i] = qdot[i] - qd_dot[i];
                x_e[i] = e[i];
                x_edot[i] = edot[i];
            }
        }
        out.tau_c.as_mut_slice()[..n].fill(0.0);
        out.rho_hat.as_mut_slice()[..n].fill(0.0);
        match self {
            Controller::Pd { kp, kv, gravity } => {
                pd(ws, kp, kv, &mut out.tau0);
                add_gravity(nominal, *gravity, input.q, ws, &mut out.tau0);
            }
            Controller::Pid { kp, ki, kv, limit, gravity } => {
                pd(ws, kp, kv, &mut out.tau0);
                for i in 0..n {
                    let integral = state[i].clamp(-limit, *limit);
                    out.tau0[i] -= ki[i] * integral;
                    let winding_up = state[i].abs() >= *limit && ws.e[i] * state[i] > 0.0;
                    dstate[i] = if winding_up { 0.0 } else { ws.e[i] };
                }
                add_gravity(nominal, *gravity, input.q, ws, &mut out.tau0);
            }
            Controller::Ctc { kp, kv } => ctc::<N>(nominal, ws, input, kp, kv, &mut out.tau0),
            Controller::CtcFuzzy { kp, kv, compensator, acceleration } => {
                // M0 and H0 first, the law of eq. (9) after the compensator: M0 is then read
                // long after it was written ([`ctc_torque`]).
                nominal_dynamics(nominal, ws, input);
                let qddot = match acceleration {
                    AccelerationSource::PreviousSample => input.qddot_held,
                    AccelerationSource::Desired => &r.qddot,
                };
                let fz = ws.fuzzy.as_mut().expect("fuzzy workspace");
                let signals = Signals { qddot, qdot: input.qdot, q: input.q, e: &ws.e, edot: &ws.edot };
                compensator.fill_inputs::<N>(fz, &signals);
                compensator.evaluate::<N>(fz, &ws.x, state, dstate, &mut out.rho_hat);
                ctc_torque::<N>(ws, input, kp, kv, &mut out.tau0);
                // eq. (17): tau_c = -M0(q) rho_hat.
                crate::model::mat_vec_for::<N>(&ws.m0, &out.rho_hat, &mut out.tau_c);
                negate::<N>(&mut out.tau_c);
            }
            Controller::CtcSmc { kp, kv, lambda, gain, boundary } => {
                ctc::<N>(nominal, ws, input, kp, kv, &mut out.tau0);
                for i in 0..n {
                    let s = ws.edot[i] + lambda[i] * ws.e[i];
                    let sat = if boundary[i] > 0.0 { (s / boundary[i]).clamp(-1.0, 1.0) } else { sign(s) };
                    out.rho_hat[i] = gain[i] * sat;
                }
                ws.m0.mul_to(&out.rho_hat, &mut out.tau_c);
                negate::<N>(&mut out.tau_c);
            }
            Controller::CtcNdob { kp, kv, gain } => {
                ctc::<N>(nominal, ws, input, kp, kv, &mut out.tau0);
                observer::ndob(gain, ws, input, state, dstate, out);
            }
            Controller::Adrc { observer, controller } => {
                observer::adrc(observer, controller, nominal, ws, input, state, dstate, out)
            }
            Controller::Tde { kp, kv, m_bar, period } => {
                let mut memory = ws.delay.take().expect("delay memory");
                observer::tde(kp, kv, m_bar, *period, &mut memory, ws, input, out);
                ws.delay = Some(memory);
            }
            Controller::SlotineLi { lambda, kd, gamma, .. } => {
                adaptive::slotine_li(lambda, kd, gamma, nominal, ws, input, state, dstate, out)
            }
            Controller::RbfNn(net) => adaptive::rbf_nn(net, nominal, ws, input, state, dstate, out),
        }
        let (tau, tau0, tau_c) =
            (&mut out.tau.as_mut_slice()[..n], &out.tau0.as_slice()[..n], &out.tau_c.as_slice()[..n]);
        for i in 0..n {
            tau[i] = tau0[i] + tau_c[i];
        }
    }
}

/// v = -v, for `N` joints ([`crate::model::joints`]). Each value is negated in a register and
/// stored whole: nalgebra's `neg_mut` compiles to a one-byte `xor` of the sign in memory, and
/// reading the value back right after (tau = tau0 + tau_c) then waits for that narrow store
/// to reach the cache, which the processor cannot forward to a full-width load.
fn negate<const N: usize>(v: &mut DVector<f64>) {
    let n = crate::model::joints::<N>(v.len());
    for x in &mut v.as_mut_slice()[..n] {
        *x = -*x;
    }
}

fn sign(s: f64) -> f64 {
    if s > 0.0 {
        1.0
    } else if s < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// tau = -Kp e - Kv edot.
fn pd(ws: &ControlWorkspace, kp: &[f64], kv: &[f64], tau: &mut DVector<f64>) {
    for i in 0..tau.len() {
        tau[i] = -kp[i] * ws.e[i] - kv[i] * ws.edot[i];
    }
}

fn add_gravity(nominal: &Arm, on: bool, q: &DVector<f64>, ws: &mut ControlWorkspace, tau: &mut DVector<f64>) {
    if on {
        nominal.gravity(&mut ws.model, q, &mut ws.h0);
        *tau += &ws.h0;
    }
}

/// eq. (9): tau0 = M0(q)(qd_ddot - Kv edot - Kp e) + H0(q, qdot). Leaves M0(q) in `ws.m0`.
/// `N` as in [`Controller::compute`].
fn ctc<const N: usize>(
    nominal: &Arm,
    ws: &mut ControlWorkspace,
    input: &ControlInput<'_>,
    kp: &[f64],
    kv: &[f64],
    tau0: &mut DVector<f64>,
) {
    nominal_dynamics(nominal, ws, input);
    ctc_torque::<N>(ws, input, kp, kv, tau0);
}

/// M0(q) and H0(q, qdot) of the nominal model at the measured state, into `ws.m0` and `ws.h0`.
fn nominal_dynamics(nominal: &Arm, ws: &mut ControlWorkspace, input: &ControlInput<'_>) {
    nominal.mass_and_bias(&mut ws.model, input.trig, input.qdot, &mut ws.m0, &mut ws.h0);
}

/// eq. (9) from the M0 and H0 that [`nominal_dynamics`] left in `ws`. Apart from it so that a
/// controller with other work to do between the two (CTC + fuzzy) can put it there: M0 is
/// written one value at a time and read two at a time, and a read right after the writes waits
/// for them to leave the store buffer.
fn ctc_torque<const N: usize>(
    ws: &mut ControlWorkspace,
    input: &ControlInput<'_>,
    kp: &[f64],
    kv: &[f64],
    tau0: &mut DVector<f64>,
) {
    let n = crate::model::joints::<N>(kp.len());
    {
        let (v, e, edot) = (&mut ws.v.as_mut_slice()[..n], &ws.e.as_slice()[..n], &ws.edot.as_slice()[..n]);
        let (qd_ddot, kp, kv) = (&input.reference.qddot.as_slice()[..n], &kp[..n], &kv[..n]);
        for i in 0..n {
            v[i] = qd_ddot[i] - kv[i] * edot[i] - kp[i] * e[i];
        }
    }
    crate::model::mat_vec_for::<N>(&ws.m0, &ws.v, tau0);
    let (tau0, h0) = (&mut tau0.as_mut_slice()[..n], &ws.h0.as_slice()[..n]);
    for i in 0..n {
        tau0[i] += h0[i];
    }
}
