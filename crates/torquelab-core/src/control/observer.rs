//! Observer-based controllers: CTC plus a nonlinear disturbance observer, and
//! linear ADRC with one extended state observer per joint.

use nalgebra::DVector;

use super::{ControlInput, ControlOutput, ControlWorkspace};
use crate::model::{Arm, Dynamics, solve_spd_in_place};

/// The nonlinear disturbance observer of Chen, Ballance, Gawthrop and O'Reilly
/// (IEEE TIE 47(4), 2000), on the nominal model M0 qddot + H0 = tau + d:
///
/// - d_hat = z + p(qdot), p(qdot) = X^-1 qdot,
/// - z_dot = -L(q) z + L(q) (H0(q, qdot) - tau - p(qdot)), L(q) = X^-1 M0(q)^-1,
///
/// so that d_hat_dot = L(q) (d - d_hat): for a constant d the estimate converges
/// with the rate of X^-1 M0^-1. X^-1 is diagonal, constant and positive
/// (`observer_gain`), tau the commanded torque, z(0) = -X^-1 qdot(0) (d_hat(0) = 0).
/// The control law is eq. (9) minus the estimate: tau = tau0 - d_hat; `rho_hat`
/// records M0^-1 d_hat, the estimate of the paper's rho.
pub(crate) fn ndob(
    gain: &[f64],
    ws: &mut ControlWorkspace,
    input: &ControlInput<'_>,
    state: &[f64],
    dstate: &mut [f64],
    out: &mut ControlOutput,
) {
    let n = gain.len();
    // CTC has left M0(q) in ws.m0 and H0 in ws.h0.
    for i in 0..n {
        out.tau_c[i] = -(state[i] + gain[i] * input.qdot[i]);
    }
    // tau = tau0 + tau_c; z_dot = X^-1 M0^-1 (H0 - tau - d_hat) = X^-1 M0^-1 (H0 - tau0).
    for i in 0..n {
        ws.aux[i] = ws.h0[i] - out.tau0[i];
    }
    solve_spd_in_place(&ws.m0, &mut ws.chol, &mut ws.aux);
    for i in 0..n {
        dstate[i] = gain[i] * ws.aux[i];
        out.rho_hat[i] = -out.tau_c[i];
    }
    solve_spd_in_place(&ws.m0, &mut ws.chol, &mut out.rho_hat);
}

/// z(0) = -X^-1 qdot(0).
pub(crate) fn ndob_initial_state(gain: &[f64], qdot0: &[f64], out: &mut [f64]) {
    for i in 0..gain.len() {
        out[i] = -gain[i] * qdot0[i];
    }
}

/// Linear ADRC (Gao, "Scaling and bandwidth-parameterization based controller
/// tuning", ACC 2003), per joint i with b0_i = 1 / M0_ii(q):
///
/// - the plant seen as qddot_i = b0_i tau_i + f_i, f_i the total disturbance;
/// - ESO: z1' = z2 + beta1 (q_i - z1), z2' = z3 + beta2 (q_i - z1) + b0_i tau_i,
///   z3' = beta3 (q_i - z1), beta = (3 w_o, 3 w_o^2, w_o^3);
/// - tau_i = (k_p (qd_i - z1) + k_d (qd_dot_i - z2) + qd_ddot_i - z3) / b0_i,
///   k_p = w_c^2, k_d = 2 w_c.
///
/// State [z1 (n), z2 (n), z3 (n)], z(0) = [q(0), qdot(0), 0]. `tau0` records
/// the PD-plus-feedforward part, `tau_c` = -z3 / b0 and `rho_hat` z3 itself
/// (the estimate of f_i, rad/s^2).
#[allow(clippy::too_many_arguments)]
pub(crate) fn adrc(
    observer: &[f64],
    controller: &[f64],
    nominal: &Arm,
    ws: &mut ControlWorkspace,
    input: &ControlInput<'_>,
    state: &[f64],
    dstate: &mut [f64],
    out: &mut ControlOutput,
) {
    let n = observer.len();
    nominal.mass_matrix(&mut ws.model, input.q, &mut ws.m0);
    let r = input.reference;
    let (z1, rest) = state.split_at(n);
    let (z2, z3) = rest.split_at(n);
    for i in 0..n {
        let inertia = ws.m0[(i, i)];
        let (wo, wc) = (observer[i], controller[i]);
        let u0 = wc * wc * (r.q[i] - z1[i]) + 2.0 * wc * (r.qdot[i] - z2[i]) + r.qddot[i];
        out.tau0[i] = inertia * u0;
        out.tau_c[i] = -inertia * z3[i];
        out.rho_hat[i] = z3[i];
        let tau = out.tau0[i] + out.tau_c[i];
        let error = input.q[i] - z1[i];
        dstate[i] = z2[i] + 3.0 * wo * error;
        dstate[n + i] = z3[i] + 3.0 * wo * wo * error + tau / inertia;
        dstate[2 * n + i] = wo * wo * wo * error;
    }
}

/// z(0) = [q(0), qdot(0), 0].
pub(crate) fn adrc_initial_state(q0: &[f64], qdot0: &[f64], out: &mut [f64]) {
    let n = q0.len();
    out[..n].copy_from_slice(q0);
    out[n..2 * n].copy_from_slice(qdot0);
    out[2 * n..].fill(0.0);
}

/// What time-delay estimation remembers from the previous sample.
#[derive(Debug, Clone)]
pub(crate) struct DelayMemory {
    qdot: DVector<f64>,
    started: bool,
}

impl DelayMemory {
    pub(crate) fn new(n: usize) -> Self {
        Self { qdot: DVector::zeros(n), started: false }
    }
}

/// Time-delay estimation control (Hsia and Gao, ICRA 1990; Youcef-Toumi and Ito,
/// 1990; the form of Jin, Lee, Chang and Choi, IEEE TIE 56(9), 2009):
///
/// tau(t) = tau(t - L) - M_bar qddot(t - L) + M_bar (qd_ddot + Kv (qd_dot - qdot) + Kp (qd - q)),
///
/// M_bar constant diagonal, L the control period, called once per sample.
/// tau(t - L) is the torque applied over the previous sample (after any torque
/// limit), and qddot(t - L) the backward difference of the measured velocities,
/// (qdot(t) - qdot(t - L)) / L: that difference is where measurement noise
/// enters, amplified by M_bar / L. Before the first sample both are zero.
/// `tau0` records M_bar (...) and `tau_c` the estimate tau(t - L) - M_bar qddot(t - L).
#[allow(clippy::too_many_arguments)]
pub(crate) fn tde(
    kp: &[f64],
    kv: &[f64],
    m_bar: &[f64],
    period: f64,
    memory: &mut DelayMemory,
    ws: &ControlWorkspace,
    input: &ControlInput<'_>,
    out: &mut ControlOutput,
) {
    let n = kp.len();
    let r = input.reference;
    for i in 0..n {
        out.tau0[i] = m_bar[i] * (r.qddot[i] - kv[i] * ws.edot[i] - kp[i] * ws.e[i]);
        out.tau_c[i] = if memory.started {
            let qddot_delayed = (input.qdot[i] - memory.qdot[i]) / period;
            input.tau_applied[i] - m_bar[i] * qddot_delayed
        } else {
            0.0
        };
    }
    memory.qdot.copy_from(input.qdot);
    memory.started = true;
}
