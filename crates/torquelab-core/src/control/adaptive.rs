//! Adaptive controllers on the model's regressor or on a learned basis:
//! Slotine-Li, and the RBF neural network of Lewis, Yesildirek and Liu.

use nalgebra::DMatrix;
use rand::{RngExt, SeedableRng};

use super::{ControlInput, ControlOutput, ControlWorkspace};
use crate::model::{Arm, Dynamics};
use crate::spec::RbfNnSpec;

/// Slotine and Li, "On the adaptive control of robot manipulators", IJRR 6(3), 1987:
///
/// - q~ = q - qd, s = q~_dot + Lambda q~, qr_dot = qd_dot - Lambda q~, qr_ddot = qd_ddot - Lambda q~_dot;
/// - tau = Y(q, qdot, qr_dot, qr_ddot) a_hat - K_D s (+ the nominal model's own friction F0(qdot), a known term);
/// - a_hat_dot = -Gamma Y^T s.
///
/// Y a = M qr_ddot + C(q, qdot) qr_dot + G with the Christoffel C (see
/// [`Arm::regressor`]), so that V = s^T M s / 2 + a~^T Gamma^-1 a~ / 2 has
/// V_dot = -s^T K_D s without disturbances and friction. State: a_hat.
/// `tau0` records Y a_hat (+ F0), `tau_c` = -K_D s.
#[allow(clippy::too_many_arguments)]
pub(crate) fn slotine_li(
    lambda: &[f64],
    kd: &[f64],
    gamma: &[f64],
    nominal: &Arm,
    ws: &mut ControlWorkspace,
    input: &ControlInput<'_>,
    state: &[f64],
    dstate: &mut [f64],
    out: &mut ControlOutput,
) {
    let n = lambda.len();
    let r = input.reference;
    for i in 0..n {
        ws.qdot_r[i] = r.qdot[i] - lambda[i] * ws.e[i];
        ws.qddot_r[i] = r.qddot[i] - lambda[i] * ws.edot[i];
        ws.aux[i] = ws.edot[i] + lambda[i] * ws.e[i];
    }
    nominal.regressor(&mut ws.model, input.trig, input.qdot, &ws.qdot_r, &ws.qddot_r, &mut ws.y);
    let a_hat = nalgebra::DVectorView::from_slice(state, state.len());
    ws.y.mul_to(&a_hat, &mut out.tau0);
    nominal.friction(input.qdot, &mut ws.h0);
    out.tau0 += &ws.h0;
    for i in 0..n {
        out.tau_c[i] = -kd[i] * ws.aux[i];
    }
    let broadcast = gamma.len() == 1;
    for (j, d) in dstate.iter_mut().enumerate() {
        let g = if broadcast { gamma[0] } else { gamma[j] };
        *d = -g * ws.y.column(j).dot(&ws.aux);
    }
}

/// The RBF network's constant data: centres in the scaled input space.
#[derive(Debug, Clone)]
pub struct RbfNetwork {
    lambda: Vec<f64>,
    kv: Vec<f64>,
    /// Centre k in column k (5 n rows).
    centres: DMatrix<f64>,
    inverse_width_squared: f64,
    scale: [f64; 5],
    rate: f64,
    kappa: f64,
    normalised: bool,
    /// The nominal model's parameters when f0 is added, else empty.
    nominal_parameters: Vec<f64>,
}

impl RbfNetwork {
    /// Builds a validated spec for `n` joints on the `nominal` model.
    pub fn new(spec: &RbfNnSpec, nominal: &Arm, n: usize) -> Self {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(spec.seed);
        let centres = DMatrix::from_fn(5 * n, spec.centres, |_, _| rng.random_range(-1.0..=1.0));
        Self {
            lambda: spec.lambda.to_vec(),
            kv: spec.kv.to_vec(),
            centres,
            inverse_width_squared: 1.0 / (spec.width * spec.width),
            scale: spec.input_scale,
            rate: spec.rate,
            kappa: spec.kappa,
            normalised: spec.normalised,
            nominal_parameters: if spec.nominal_model { nominal.parameters() } else { Vec::new() },
        }
    }

    /// True when f0 comes from the nominal model (the regressor is evaluated).
    pub fn uses_model(&self) -> bool {
        !self.nominal_parameters.is_empty()
    }

    /// Number of basis functions N.
    pub fn size(&self) -> usize {
        self.centres.ncols()
    }

    /// Length of W_hat (N x n, stored joint-major: joint j's N weights together).
    pub fn state_len(&self) -> usize {
        self.size() * self.lambda.len()
    }

    /// phi(x) into `phi`; x already scaled in `x`. Normalised with the smallest
    /// distance factored out, so that phi stays defined when every Gaussian underflows.
    fn basis(&self, x: &[f64], phi: &mut [f64]) {
        let mut nearest = f64::INFINITY;
        for (k, p) in phi.iter_mut().enumerate() {
            let c = self.centres.column(k);
            let d: f64 = x.iter().zip(c.iter()).map(|(a, b)| (a - b) * (a - b)).sum();
            *p = d * self.inverse_width_squared;
            nearest = nearest.min(*p);
        }
        let shift = if self.normalised { nearest } else { 0.0 };
        let mut sum = 0.0;
        for p in phi.iter_mut() {
            *p = (-(*p - shift)).exp();
            sum += *p;
        }
        if self.normalised {
            phi.iter_mut().for_each(|p| *p /= sum);
        }
    }
}

/// Workspace of the network: the scaled input and the basis.
#[derive(Debug, Clone)]
pub(crate) struct RbfWorkspace {
    x: Vec<f64>,
    phi: Vec<f64>,
}

impl RbfWorkspace {
    pub(crate) fn new(net: &RbfNetwork, n: usize) -> Self {
        Self { x: vec![0.0; 5 * n], phi: vec![0.0; net.size()] }
    }
}

/// Lewis, Yesildirek and Liu, "Multilayer neural-net robot controller with
/// guaranteed tracking performance", IEEE TNN 7(2), 1996, in its RBF
/// (linear-in-the-weights) form with e-modification. With e = qd - q and
/// r = e_dot + Lambda e:
///
/// - tau = f0 + W_hat^T phi(x) + Kv r, x = [e, e_dot, qd, qd_dot, qd_ddot] (each scaled);
/// - W_hat_dot = F phi r^T - kappa F ||r|| W_hat, F = rate I;
/// - f0 = M0 (qd_ddot + Lambda e_dot) + C0(q, qdot) (qd_dot + Lambda e) + G0 + F0(qdot)
///   when `nominal_model` (the network then learns what the model lacks), else 0.
///
/// State: W_hat. `tau0` records f0 + Kv r, `tau_c` = W_hat^T phi.
#[allow(clippy::too_many_arguments)]
pub(crate) fn rbf_nn(
    net: &RbfNetwork,
    nominal: &Arm,
    ws: &mut ControlWorkspace,
    input: &ControlInput<'_>,
    state: &[f64],
    dstate: &mut [f64],
    out: &mut ControlOutput,
) {
    let n = net.lambda.len();
    let r = input.reference;
    let rbf = ws.rbf.as_mut().expect("RBF workspace");
    for i in 0..n {
        // The source's e = qd - q is -ws.e.
        let (e, edot) = (-ws.e[i], -ws.edot[i]);
        let signals = [e, edot, r.q[i], r.qdot[i], r.qddot[i]];
        for (s, value) in signals.iter().enumerate() {
            rbf.x[s * n + i] = value / net.scale[s];
        }
        ws.aux[i] = edot + net.lambda[i] * e;
        ws.qdot_r[i] = r.qdot[i] + net.lambda[i] * e;
        ws.qddot_r[i] = r.qddot[i] + net.lambda[i] * edot;
    }
    net.basis(&rbf.x, &mut rbf.phi);
    let size = net.size();
    let r_norm = ws.aux.norm();
    for j in 0..n {
        let w = &state[j * size..(j + 1) * size];
        out.tau_c[j] = w.iter().zip(&rbf.phi).map(|(a, b)| a * b).sum();
        for k in 0..size {
            dstate[j * size + k] = net.rate * (rbf.phi[k] * ws.aux[j] - net.kappa * r_norm * w[k]);
        }
    }
    if net.nominal_parameters.is_empty() {
        out.tau0.fill(0.0);
    } else {
        nominal.regressor(&mut ws.model, input.trig, input.qdot, &ws.qdot_r, &ws.qddot_r, &mut ws.y);
        let a = nalgebra::DVectorView::from_slice(&net.nominal_parameters, net.nominal_parameters.len());
        ws.y.mul_to(&a, &mut out.tau0);
        nominal.friction(input.qdot, &mut ws.h0);
        out.tau0 += &ws.h0;
    }
    for i in 0..n {
        out.tau0[i] += net.kv[i] * ws.aux[i];
    }
}
