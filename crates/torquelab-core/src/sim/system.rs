//! The closed loop as one ODE: x = [q, qdot, controller state], with the
//! right-hand side evaluated into preallocated buffers (no allocation).

use nalgebra::{DMatrix, DVector};

use super::Plant;
use crate::control::{ControlInput, ControlOutput, ControlWorkspace, Controller};
use crate::disturbance::Disturbances;
use crate::model::{Arm, Dynamics, JointTrig, ModelData, copy_small, joints, solve_spd_for};
use crate::trajectory::{Reference, TimeTrig, Trajectory};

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
    /// Time of the last update of the terms of time alone (the plant, the reference, the
    /// disturbances' time part).
    time: Option<f64>,
}

/// [`Controller::compute`]'s signature.
type ComputeFn =
    fn(&Controller, &Arm, &mut ControlWorkspace, &ControlInput<'_>, &[f64], &mut [f64], &mut ControlOutput);
/// [`System::derivative`]'s signature.
type DerivativeFn = fn(&mut System, f64, &[f64], &mut [f64]) -> bool;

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
    /// [`Controller::compute`] made concrete for this run's number of joints, chosen once.
    compute: ComputeFn,
    /// [`System::derivative_for`] made concrete for this run's number of joints, chosen once.
    derivative_fn: DerivativeFn,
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
        // The paper's elbow and the common six- and seven-joint arms made concrete; any other
        // number of joints takes the same code with n read at run time.
        let (compute, derivative_fn): (ComputeFn, DerivativeFn) = match n {
            2 => (Controller::compute::<2>, System::derivative_for::<2>),
            6 => (Controller::compute::<6>, System::derivative_for::<6>),
            7 => (Controller::compute::<7>, System::derivative_for::<7>),
            _ => (Controller::compute::<0>, System::derivative_for::<0>),
        };
        Self {
            n,
            sum_order,
            compute,
            derivative_fn,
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
            self.load_state::<0>(t, x);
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

    /// Loads (t, x) into the workspace, for `N` joints ([`joints`]).
    fn load_state<const N: usize>(&mut self, t: f64, x: &[f64]) {
        let n = joints::<N>(self.n);
        self.ws.q.as_mut_slice()[..n].copy_from_slice(&x[..n]);
        self.ws.qdot.as_mut_slice()[..n].copy_from_slice(&x[n..2 * n]);
        // Every term that depends on time alone, once per time: RK4 evaluates stages 2 and 3 at
        // the same time. The reference and the load torque share sin t and cos t.
        if self.ws.time != Some(t) {
            self.plant.update(t);
            let mut time = TimeTrig::at(t);
            self.trajectory.eval(&mut time, &mut self.ws.reference);
            self.disturbances.set_time(&mut time);
            self.ws.time = Some(t);
        }
        self.disturbances.measure(t, &self.ws.q, &self.ws.qdot, &mut self.ws.q_meas, &mut self.ws.qdot_meas);
        self.ws.trig.set::<N>(&self.ws.q);
        if self.disturbances.has_measurement_noise() {
            self.ws.trig_meas.set::<N>(&self.ws.q_meas);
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
        (self.compute)(&self.controller, &self.nominal, &mut ws.control, &input, state, dstate, &mut ws.out);
    }

    /// dx/dt at (t, x). Returns false when the plant's M(q) is not positive definite.
    pub fn derivative(&mut self, t: f64, x: &[f64], dx: &mut [f64]) -> bool {
        (self.derivative_fn)(self, t, x, dx)
    }

    /// [`System::derivative`] for `N` joints known when compiling, or (`N` = 0) `self.n`: the
    /// same code, with the per-joint copies and sums made concrete. The run's is chosen once, in
    /// [`System::new`].
    fn derivative_for<const N: usize>(&mut self, t: f64, x: &[f64], dx: &mut [f64]) -> bool {
        let n = joints::<N>(self.n);
        self.load_state::<N>(t, x);
        // The plant's M(q) and H depend on the true state only, so they are evaluated before the
        // control law, and the torque is copied after the load torque: by the time M is read as
        // pairs (the solve) and the torque as a whole (the copy), the single values just stored
        // have left the store buffer, which cannot forward them to a wider load. The arithmetic
        // is the same in either order.
        if !self.shared_dynamics {
            let ws = &mut self.ws;
            self.plant.arm().mass_and_bias(&mut ws.plant_model, &ws.trig, &ws.qdot, &mut ws.m, &mut ws.h);
        }
        let (dq, rest) = dx.split_at_mut(n);
        let (dqdot, dstate) = rest.split_at_mut(n);
        if self.control_period.is_some() {
            self.ws.out.copy_from(&self.ws.zoh_out);
            dstate.copy_from_slice(&self.ws.zoh_dstate);
        } else {
            self.control(&x[2 * n..], dstate);
        }
        let ws = &mut self.ws;
        self.disturbances.load_torque(&ws.qdot, &mut ws.f);
        ws.tau.as_mut_slice()[..n].copy_from_slice(&ws.out.tau.as_slice()[..n]);
        if let Some(limit) = &self.torque_limit {
            let mut reached = false;
            for (t, l) in ws.tau.iter_mut().zip(limit) {
                reached |= t.abs() > *l;
                *t = t.clamp(-l, *l);
            }
            ws.evaluations += 1;
            ws.saturated += u64::from(reached);
        }
        if self.shared_dynamics {
            let (m0, h0) = ws.control.nominal_dynamics();
            ws.m.copy_from(m0);
            copy_small(ws.h.as_mut_slice(), h0.as_slice());
        }
        // M qddot = tau - H - f.
        {
            let (qddot, tau) = (&mut ws.qddot.as_mut_slice()[..n], &ws.tau.as_slice()[..n]);
            let (h, f) = (&ws.h.as_slice()[..n], &ws.f.as_slice()[..n]);
            for i in 0..n {
                qddot[i] = tau[i] - h[i] - f[i];
            }
        }
        let ok = solve_spd_for::<N>(&ws.m, &mut ws.chol, &mut ws.qddot);
        dq[..n].copy_from_slice(&x[n..2 * n]);
        dqdot[..n].copy_from_slice(&ws.qddot.as_slice()[..n]);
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spec::{ControllerSpec, Limits, SimulationSpec};

    /// The paper's elbow under every controller (TDE at a 1 ms control period, and one run with a
    /// torque limit), as the specs of a test.
    fn two_joint_specs() -> Vec<SimulationSpec> {
        let base = crate::presets::find("paper-case-2").expect("a preset").spec;
        let controllers = [
            r#"{"type": "pd", "kp": [8, 8], "kv": [5.5, 5.5], "gravity_compensation": true}"#,
            r#"{"type": "pid", "kp": [8, 8], "ki": [2, 2], "kv": [5.5, 5.5]}"#,
            r#"{"type": "ctc", "kp": [8, 8], "kv": [5.5, 5.5]}"#,
            r#"{"type": "ctc_smc", "kp": [8, 8], "kv": [5.5, 5.5], "lambda": [5, 5], "gain": [20, 20], "boundary_layer": [0.05, 0.05]}"#,
            r#"{"type": "ctc_ndob", "kp": [8, 8], "kv": [5.5, 5.5], "observer_gain": [20, 20]}"#,
            r#"{"type": "adrc", "observer_bandwidth": [40, 40], "controller_bandwidth": [8, 8]}"#,
            r#"{"type": "tde", "kp": [25, 25], "kv": [10, 10], "m_bar": [0.1, 0.1]}"#,
            r#"{"type": "slotine_li", "lambda": [5, 5], "kd": [30, 30], "gamma": [0.05]}"#,
            r#"{"type": "rbf_nn", "lambda": [5, 5], "kv": [50, 50]}"#,
        ];
        let mut specs: Vec<SimulationSpec> = controllers
            .iter()
            .map(|json| {
                let controller: ControllerSpec = serde_json::from_str(json).expect("a controller");
                let mut spec = SimulationSpec { controller, ..base.clone() };
                if matches!(spec.controller, ControllerSpec::Tde(_)) {
                    spec.simulation.control_period = Some(1e-3);
                }
                spec
            })
            .collect();
        for name in ["paper-case-3", "paper-case-3-reproduced"] {
            specs.push(crate::presets::find(name).expect("a preset").spec);
        }
        let mut limited = crate::presets::find("paper-case-3").expect("a preset").spec;
        limited.simulation.torque_limit = Some(vec![40.0, 15.0]);
        specs.push(limited);
        specs
    }

    /// The library's six- and seven-joint presets (the PUMA 560 and the Stanford arm under CTC and
    /// CTC + fuzzy, the Panda under CTC + fuzzy).
    fn six_and_seven_joint_specs() -> Vec<SimulationSpec> {
        ["puma560-ctc", "puma560-ctc-fuzzy", "stanford-arm-ctc-fuzzy", "panda-ctc-fuzzy"]
            .into_iter()
            .map(|name| crate::presets::find(name).expect("a preset").spec)
            .collect()
    }

    /// A run of two, six or seven joints takes the right-hand side and the control law made
    /// concrete for that many (`System::new` chooses them once). They must be the general code's
    /// arithmetic exactly: the same derivative, bit for bit, for every controller on the elbow and
    /// the library's arms, along a sequence of samples and stages in which the controllers' held
    /// values (acceleration, torque, zero-order hold) change.
    #[test]
    fn the_right_hand_side_made_concrete_is_the_general_one_bit_for_bit() {
        for (spec, joints) in two_joint_specs()
            .into_iter()
            .map(|s| (s, 2))
            .chain(six_and_seven_joint_specs().into_iter().map(|s| (s.clone(), s.dof())))
        {
            let prepared = crate::sim::prepare(&spec, &Limits::default()).expect("a valid spec");
            let mut concrete = prepared.system;
            assert_eq!(concrete.n, joints);
            let mut general = concrete.clone();
            // System::new chose a path made concrete for this many joints, not the general one.
            assert!(!std::ptr::fn_addr_eq(
                concrete.derivative_fn,
                System::derivative_for::<0> as DerivativeFn
            ));
            assert!(!std::ptr::fn_addr_eq(concrete.compute, Controller::compute::<0> as ComputeFn));
            (general.compute, general.derivative_fn) =
                (Controller::compute::<0>, System::derivative_for::<0>);
            let mut x = concrete.initial_state(&spec.initial_state.q, &spec.initial_state.qdot);
            let len = x.len();
            let (mut a, mut b) = (vec![0.0; len], vec![0.0; len]);
            for k in 0..200 {
                let t = k as f64 * 1e-3;
                concrete.begin_sample(t, &x);
                general.begin_sample(t, &x);
                for (stage, dt) in [0.0, 5e-4, 5e-4, 1e-3].into_iter().enumerate() {
                    let ok =
                        (concrete.derivative(t + dt, &x, &mut a), general.derivative(t + dt, &x, &mut b));
                    assert_eq!(ok.0, ok.1);
                    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                    assert_eq!(bits(&a), bits(&b), "{:?} at t = {t}, stage {stage}", spec.controller);
                    if stage == 0 {
                        concrete.end_first_stage();
                        general.end_first_stage();
                    }
                }
                // Move along the derivative, far enough for every input to change.
                for (xi, ai) in x.iter_mut().zip(&a) {
                    *xi += 1e-2 * ai;
                }
            }
        }
    }
}
