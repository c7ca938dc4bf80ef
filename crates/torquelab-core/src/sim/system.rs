//! The closed loop as one ODE: x = [q, qdot, controller state], with the
//! right-hand side evaluated into preallocated buffers (no allocation).

use nalgebra::{DMatrix, DVector};

use crate::control::{ControlInput, ControlOutput, ControlWorkspace, Controller};
use crate::disturbance::Disturbances;
use crate::model::{Arm, Dynamics, JointTrig, ModelData, Plant, copy_small, solve_spd_in_place, sub_small};
use crate::trajectory::{Reference, Trajectory};

/// Every buffer the right-hand side writes, plus the values a step holds.
#[derive(Debug, Clone)]
pub struct Workspace {
    /// True q at the last evaluation.
    pub q: DVector<f64>,
    /// True qdot at the last evaluation.
    pub qdot: DVector<f64>,
    q_meas: DVector<f64>,
    qdot_meas: DVector<f64>,
    /// Trigonometry of the true q.
    trig: JointTrig,
    /// Trigonometry of the measured q (only kept apart when there is measurement noise).
    trig_meas: JointTrig,
    /// Reference at the last evaluation.
    pub reference: Reference,
    /// Controller outputs at the last evaluation (before saturation).
    pub out: ControlOutput,
    /// Applied torque (after saturation).
    pub tau: DVector<f64>,
    /// Load torque f of eq. (5).
    pub f: DVector<f64>,
    /// Actual M(q).
    pub m: DMatrix<f64>,
    /// Actual H(q, qdot).
    pub h: DVector<f64>,
    /// Plant acceleration at the last evaluation.
    pub qddot: DVector<f64>,
    chol: DMatrix<f64>,
    /// Evaluations of the torque under a torque limit, and those in which a joint reached it.
    pub evaluations: u64,
    /// See `evaluations`.
    pub saturated: u64,
    /// The actual arm's scratch space.
    plant_model: ModelData,
    control: ControlWorkspace,
    qddot_held: DVector<f64>,
    qddot_candidate: DVector<f64>,
    zoh_out: ControlOutput,
    zoh_dstate: Vec<f64>,
    next_sample: f64,
    /// Time of the last trajectory and plant update.
    time: Option<f64>,
}

/// The closed-loop system of one run: models, controller, reference and
/// disturbances, with their workspace.
#[derive(Debug, Clone)]
pub struct System {
    /// Number of joints.
    pub n: usize,
    /// The controller's model.
    pub nominal: Arm,
    /// The actual arm.
    pub plant: Plant,
    /// The control law.
    pub controller: Controller,
    trajectory: Trajectory,
    disturbances: Disturbances,
    torque_limit: Option<Vec<f64>>,
    control_period: Option<f64>,
    /// The plant's M(q) and H(q, qdot) are the controller's M0 and H0 of the same evaluation:
    /// see [`System::shares_dynamics`].
    shared_dynamics: bool,
    /// See [`System::sum_order`].
    sum_order: Option<Vec<usize>>,
    /// Scratch space and the last evaluation's signals.
    pub ws: Workspace,
}

impl System {
    /// Assembles a system; all parts must be built for the same `n`.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        nominal: Arm,
        plant: Plant,
        controller: Controller,
        trajectory: Trajectory,
        disturbances: Disturbances,
        torque_limit: Option<Vec<f64>>,
        control_period: Option<f64>,
    ) -> Self {
        let n = nominal.dof();
        let v = || DVector::zeros(n);
        let ws = Workspace {
            q: v(),
            qdot: v(),
            q_meas: v(),
            qdot_meas: v(),
            trig: JointTrig::zeros(n),
            trig_meas: JointTrig::zeros(n),
            reference: Reference::zeros(n),
            out: ControlOutput::zeros(n),
            tau: v(),
            f: v(),
            m: DMatrix::zeros(n, n),
            h: v(),
            qddot: v(),
            chol: DMatrix::zeros(n, n),
            evaluations: 0,
            saturated: 0,
            plant_model: plant.arm().data(),
            control: controller.workspace(n, &nominal),
            qddot_held: v(),
            qddot_candidate: v(),
            zoh_out: ControlOutput::zeros(n),
            zoh_dstate: vec![0.0; controller.state_len(n)],
            next_sample: 0.0,
            time: None,
        };
        let sum_order = controller
            .state_sum_order()
            .map(|order| (0..2 * n).chain(order.into_iter().map(|k| 2 * n + k)).collect());
        Self {
            n,
            sum_order,
            nominal,
            plant,
            controller,
            trajectory,
            disturbances,
            torque_limit,
            control_period,
            shared_dynamics: false,
            ws,
        }
    }

    /// The same system taking the plant's M(q) and H from the controller's evaluation of the
    /// nominal model at the same state (`shared`), or computing them on its own. Only for a spec
    /// whose [`shares_nominal_dynamics`](crate::spec::SimulationSpec::shares_nominal_dynamics)
    /// holds: then the arithmetic is the same either way.
    pub fn sharing_dynamics(mut self, shared: bool) -> Self {
        debug_assert!(!shared || (self.plant.arm() == &self.nominal && !self.plant.is_time_varying()));
        self.shared_dynamics = shared;
        self
    }

    /// True when the plant's dynamics are taken from the controller's evaluation
    /// ([`System::sharing_dynamics`]).
    pub fn shares_dynamics(&self) -> bool {
        self.shared_dynamics
    }

    /// Length of the state vector.
    pub fn state_len(&self) -> usize {
        2 * self.n + self.controller.state_len(self.n)
    }

    /// The initial state [q(0), qdot(0), controller state(0)].
    pub fn initial_state(&self, q0: &[f64], qdot0: &[f64]) -> Vec<f64> {
        let mut x = vec![0.0; self.state_len()];
        x[..self.n].copy_from_slice(q0);
        x[self.n..2 * self.n].copy_from_slice(qdot0);
        self.controller.initial_state(&mut x[2 * self.n..], q0, qdot0);
        x
    }

    /// Called once per accepted step, at its start (t, x): commits the
    /// previous sample's acceleration and refreshes the zero-order hold.
    pub fn begin_sample(&mut self, t: f64, x: &[f64]) {
        copy_small(self.ws.qddot_held.as_mut_slice(), self.ws.qddot_candidate.as_slice());
        if let Some(period) = self.control_period
            && t >= self.ws.next_sample - 1e-9 * period
        {
            self.load_state(t, x);
            let mut dstate = std::mem::take(&mut self.ws.zoh_dstate);
            self.control(&x[2 * self.n..], &mut dstate);
            self.ws.zoh_dstate = dstate;
            self.ws.zoh_out.copy_from(&self.ws.out);
            self.ws.next_sample = ((t / period + 1e-9).floor() + 1.0) * period;
        }
    }

    /// Called after the first stage of a step: that stage's acceleration is the
    /// "previous sample" of the next step.
    pub fn end_first_stage(&mut self) {
        copy_small(self.ws.qddot_candidate.as_mut_slice(), self.ws.qddot.as_slice());
    }

    fn load_state(&mut self, t: f64, x: &[f64]) {
        let n = self.n;
        copy_small(self.ws.q.as_mut_slice(), &x[..n]);
        copy_small(self.ws.qdot.as_mut_slice(), &x[n..2 * n]);
        // RK4 evaluates stages 2 and 3 at the same time: the time-only parts are reused.
        if self.ws.time != Some(t) {
            self.plant.update(t);
            self.trajectory.eval(t, &mut self.ws.reference);
            self.ws.time = Some(t);
        }
        self.disturbances.measure(t, &self.ws.q, &self.ws.qdot, &mut self.ws.q_meas, &mut self.ws.qdot_meas);
        self.ws.trig.set(&self.ws.q);
        if self.disturbances.has_measurement_noise() {
            self.ws.trig_meas.set(&self.ws.q_meas);
        }
    }

    fn control(&mut self, state: &[f64], dstate: &mut [f64]) {
        let ws = &mut self.ws;
        let trig = if self.disturbances.has_measurement_noise() { &ws.trig_meas } else { &ws.trig };
        let input = ControlInput {
            trig,
            q: &ws.q_meas,
            qdot: &ws.qdot_meas,
            qddot_held: &ws.qddot_held,
            tau_applied: &ws.tau,
            reference: &ws.reference,
        };
        self.controller.compute(&self.nominal, &mut ws.control, &input, state, dstate, &mut ws.out);
    }

    /// dx/dt at (t, x). Returns false when the plant's M(q) is not positive definite.
    pub fn derivative(&mut self, t: f64, x: &[f64], dx: &mut [f64]) -> bool {
        let n = self.n;
        self.load_state(t, x);
        let (dq, rest) = dx.split_at_mut(n);
        let (dqdot, dstate) = rest.split_at_mut(n);
        if self.control_period.is_some() {
            self.ws.out.copy_from(&self.ws.zoh_out);
            dstate.copy_from_slice(&self.ws.zoh_dstate);
        } else {
            self.control(&x[2 * n..], dstate);
        }
        let ws = &mut self.ws;
        copy_small(ws.tau.as_mut_slice(), ws.out.tau.as_slice());
        if let Some(limit) = &self.torque_limit {
            let mut reached = false;
            for (t, l) in ws.tau.iter_mut().zip(limit) {
                reached |= t.abs() > *l;
                *t = t.clamp(-l, *l);
            }
            ws.evaluations += 1;
            ws.saturated += u64::from(reached);
        }
        self.disturbances.load_torque(t, &ws.qdot, &mut ws.f);
        if self.shared_dynamics {
            let (m0, h0) = ws.control.nominal_dynamics();
            ws.m.copy_from(m0);
            copy_small(ws.h.as_mut_slice(), h0.as_slice());
        } else {
            let arm = self.plant.arm();
            arm.mass_and_bias(&mut ws.plant_model, &ws.trig, &ws.qdot, &mut ws.m, &mut ws.h);
        }
        // M qddot = tau - H - f.
        copy_small(ws.qddot.as_mut_slice(), ws.tau.as_slice());
        sub_small(&mut ws.qddot, &ws.h);
        sub_small(&mut ws.qddot, &ws.f);
        let ok = solve_spd_in_place(&ws.m, &mut ws.chol, &mut ws.qddot);
        copy_small(dq, &x[n..2 * n]);
        copy_small(dqdot, ws.qddot.as_slice());
        ok
    }

    /// The order in which sums over the whole state are taken (the error norm of an adaptive
    /// step), when it is not the state's own: q, qdot, then the controller's state in
    /// [`Controller::state_sum_order`]. None: the state's order.
    pub fn sum_order(&self) -> Option<&[usize]> {
        self.sum_order.as_deref()
    }

    /// Controller state (W_hat or the PID integral) of `x`.
    pub fn controller_state<'a>(&self, x: &'a [f64]) -> &'a [f64] {
        &x[2 * self.n..]
    }
}
