//! A measuring stick for the engine on the paper's case 3 (`paper-case-3`): the same run with
//! every quantity made concrete for two joints (arrays, no `DVector`, no dispatch, no recording),
//! doing the engine's arithmetic in the engine's order, so that its final state must equal the
//! engine's bit for bit (it is checked). What it costs is what the engine's generic parts cannot
//! go below without changing the arithmetic: the floor a fixed-size engine would reach.
//!
//! usage: `cargo run --release -p torquelab-core --example paper_floor -- [REPEATS] [MODE]`
//!
//! Prints the best wall time of the floor and of the engine (`sim::simulate`, recording on as in
//! the preset), interleaved, their ratio, and whether the final q, qdot and ||W_hat|| agree bit
//! for bit. MODE puts one part of the engine back into the floor, to show what that part costs:
//! `engine-compensator` evaluates rho_hat and dW_hat/dt with the engine's `FuzzyCompensator`
//! (the basis, the gains and the update law); `engine-controller` computes tau with the engine's
//! `Controller::compute` (the CTC law and the compensator, from the engine's inputs: the joints'
//! sines and cosines, the reference and the held acceleration as `DVector`s); `engine-derivative` evaluates the whole right-hand
//! side with the engine's `System::derivative`, leaving the floor only its RK4 loop (what is left
//! to the full engine is then its loop, a sample's checks, the metrics and the recording).
//! MODE `floor`, or any MODE followed by `alone`, runs the floor alone, for a profiler.

use std::time::Instant;

use nalgebra::DVector;
use torquelab_core::control::fuzzy::{FuzzyCompensator, FuzzyWorkspace};
use torquelab_core::control::{ControlInput, ControlOutput, ControlWorkspace, Controller};
use torquelab_core::disturbance::Disturbances;
use torquelab_core::model::TwoLinkPlanar;
use torquelab_core::model::{Arm, JointTrig};
use torquelab_core::presets;
use torquelab_core::sim::Plant;
use torquelab_core::sim::System;
use torquelab_core::spec::{ArmSpec, ControllerSpec, Limits, SimulationSpec};
use torquelab_core::trajectory::{Reference, Trajectory};

/// The paper's five Gaussian sets per input as the engine's uniform grid (centres -2..2, width 0.5).
struct Grid {
    first_centre: f64,
    inv_width: f64,
    step: f64,
    inv_step: f64,
    ratio_decay: f64,
}

const SETS: usize = 5;
const INPUTS: usize = 6;
const RULES: usize = SETS * INPUTS;
const STATE: usize = 4 + 2 * RULES;

#[derive(Clone, Copy, Default)]
struct Point {
    bits: Option<u64>,
    nearest: usize,
    offset: f64,
    up: f64,
    down: f64,
}

impl Grid {
    fn locate(&self, z: f64) -> Point {
        let d = self.step;
        let u = (z - self.first_centre) * self.inv_width;
        let nearest = ((u * self.inv_step + 0.5) as i64).clamp(0, SETS as i64 - 1) as usize;
        let offset = u - nearest as f64 * d;
        let interior = nearest > 0 && nearest + 1 < SETS;
        let up = if nearest + 1 < SETS { (2.0 * offset * d - d * d).exp() } else { 0.0 };
        let down = if interior && 2.0 * d * d < 700.0 {
            self.ratio_decay / up
        } else if nearest > 0 {
            (-2.0 * offset * d - d * d).exp()
        } else {
            0.0
        };
        Point { bits: Some(z.to_bits()), nearest, offset, up, down }
    }

    fn fill(&self, p: &Point, top: f64, out: &mut [f64; SETS]) {
        let (mut up, mut down) = (p.up, p.down);
        let ln_top = -p.offset * p.offset - top;
        let centre = if ln_top == 0.0 { 1.0 } else { ln_top.exp() };
        out[p.nearest] = centre;
        let mut previous = centre;
        for o in &mut out[p.nearest + 1..] {
            previous *= up;
            *o = previous;
            up *= self.ratio_decay;
        }
        previous = centre;
        for o in out[..p.nearest].iter_mut().rev() {
            previous *= down;
            *o = previous;
            down *= self.ratio_decay;
        }
    }
}

/// Which part of the engine the floor uses in place of its own (MODE).
#[derive(Clone, Copy, PartialEq)]
enum Substitute {
    Nothing,
    Compensator,
    Controller,
    Derivative,
}

/// The engine's controller with the inputs it reads (`Substitute::Controller`).
struct EngineController {
    controller: Controller,
    nominal: Arm,
    ws: ControlWorkspace,
    trig: JointTrig,
    q: DVector<f64>,
    qdot: DVector<f64>,
    qddot_held: DVector<f64>,
    tau_applied: DVector<f64>,
    reference: Reference,
    out: ControlOutput,
}

impl EngineController {
    fn new(spec: &SimulationSpec) -> Self {
        let nominal = Arm::from_spec(&spec.robot.nominal);
        let controller = Controller::from_spec(&spec.controller, &nominal, None).expect("a valid spec");
        let v = || DVector::zeros(2);
        Self {
            ws: controller.workspace(2, &nominal),
            controller,
            nominal,
            trig: JointTrig::zeros(2),
            q: v(),
            qdot: v(),
            qddot_held: v(),
            tau_applied: v(),
            reference: Reference::zeros(2),
            out: ControlOutput::zeros(2),
        }
    }

    /// tau of the engine's control law at (q, qdot), with dW_hat/dt written into `dw`.
    fn tau(
        &mut self,
        q: [f64; 2],
        qdot: [f64; 2],
        held: [f64; 2],
        reference: &[[f64; 2]; 3],
        w: &[f64],
        dw: &mut [f64],
    ) -> [f64; 2] {
        self.q.copy_from_slice(&q);
        self.qdot.copy_from_slice(&qdot);
        self.qddot_held.copy_from_slice(&held);
        self.trig.set::<0>(&self.q);
        self.reference.q.copy_from_slice(&reference[0]);
        self.reference.qdot.copy_from_slice(&reference[1]);
        self.reference.qddot.copy_from_slice(&reference[2]);
        let input = ControlInput {
            trig: &self.trig,
            q: &self.q,
            qdot: &self.qdot,
            qddot_held: &self.qddot_held,
            tau_applied: &self.tau_applied,
            reference: &self.reference,
        };
        self.controller.compute::<2>(&self.nominal, &mut self.ws, &input, w, dw, &mut self.out);
        [self.out.tau[0], self.out.tau[1]]
    }
}

struct Floor {
    substitute: Substitute,
    compensator: FuzzyCompensator,
    compensator_ws: FuzzyWorkspace,
    rho_hat: DVector<f64>,
    /// The engine's right-hand side (`Substitute::Derivative`).
    system: Option<System>,
    engine_controller: Option<EngineController>,
    nominal: TwoLinkPlanar,
    actual: TwoLinkPlanar,
    kp: [f64; 2],
    kv: [f64; 2],
    rate: [f64; 2],
    bt_p: [[f64; 4]; 2],
    grid: Grid,
    points: [Point; INPUTS],
    qddot_held: [f64; 2],
    qddot_candidate: [f64; 2],
    qddot: [f64; 2],
    time: Option<f64>,
    reference: [[f64; 2]; 3],
    f: [f64; 2],
}

fn mass_and_bias(arm: &TwoLinkPlanar, trig: &[(f64, f64); 2], qdot: &[f64]) -> ([f64; 4], [f64; 2]) {
    let ((s1, c1), (s2, c2)) = (trig[0], trig[1]);
    let c12 = c1 * c2 - s1 * s2;
    let off = arm.theta3 + arm.theta2 * c2;
    let m = [arm.theta1 + arm.theta3 + 2.0 * arm.theta2 * c2, off, off, arm.theta3];
    let k = arm.theta2 * s2;
    let g12 = arm.gravity2 * c12;
    let h = [
        -k * (2.0 * qdot[0] * qdot[1] + qdot[1] * qdot[1]) + arm.gravity1 * c1 + g12,
        k * qdot[0] * qdot[0] + g12,
    ];
    (m, h)
}

impl Floor {
    fn new(spec: &SimulationSpec) -> Self {
        let two_link = |arm: &ArmSpec| match arm {
            ArmSpec::TwoLinkPlanar(p) => TwoLinkPlanar::new(p),
            _ => unreachable!("the paper's arm"),
        };
        let ControllerSpec::CtcFuzzy(c) = &spec.controller else { unreachable!("CTC + fuzzy") };
        let compensator = FuzzyCompensator::new(c, 2).expect("the paper's compensator");
        let p = &compensator.riccati.p;
        let rate = compensator.adaptation_rate();
        let (first, width) = (-2.0, 0.5);
        let inv_width = 1.0 / width;
        let step = 1.0 * inv_width;
        Self {
            substitute: Substitute::Nothing,
            compensator_ws: compensator.workspace(),
            rho_hat: DVector::zeros(2),
            system: None,
            engine_controller: None,
            nominal: two_link(&spec.robot.nominal),
            actual: two_link(&spec.robot.actual),
            kp: [c.kp[0], c.kp[1]],
            kv: [c.kv[0], c.kv[1]],
            rate: [rate[0], rate[1]],
            bt_p: [0, 1].map(|i| [0, 1, 2, 3].map(|k| p[(2 + i, k)])),
            grid: Grid {
                first_centre: first,
                inv_width,
                step,
                inv_step: 1.0 / step,
                ratio_decay: (-2.0 * step * step).exp(),
            },
            points: [Point::default(); INPUTS],
            qddot_held: [0.0; 2],
            qddot_candidate: [0.0; 2],
            qddot: [0.0; 2],
            time: None,
            reference: [[0.0; 2]; 3],
            f: [0.0; 2],
            compensator,
        }
    }

    /// The floor with `substitute` of the engine's in place of its own.
    fn with(spec: &SimulationSpec, substitute: Substitute) -> Self {
        let system = (substitute == Substitute::Derivative).then(|| {
            let nominal = Arm::from_spec(&spec.robot.nominal);
            let controller = Controller::from_spec(&spec.controller, &nominal, None).expect("a valid spec");
            let trajectory = Trajectory::from_spec(&spec.trajectory);
            let disturbances = Disturbances::from_spec(&spec.disturbances, 2);
            System::new(nominal, Plant::new(&spec.robot), controller, trajectory, disturbances, None, None)
        });
        let engine_controller = (substitute == Substitute::Controller).then(|| EngineController::new(spec));
        Self { substitute, system, engine_controller, ..Self::new(spec) }
    }

    fn basis(&mut self, z: &[f64; INPUTS], xi: &mut [f64; RULES]) {
        let mut top = f64::NEG_INFINITY;
        for (point, &zi) in self.points.iter_mut().zip(z) {
            if point.bits != Some(zi.to_bits()) {
                *point = self.grid.locate(zi);
            }
            top = top.max(-point.offset * point.offset);
        }
        for (point, chunk) in self.points.iter().zip(xi.chunks_exact_mut(SETS)) {
            self.grid.fill(point, top, chunk.try_into().expect("five sets"));
        }
        let inv = 1.0 / xi.iter().sum::<f64>();
        for x in xi.iter_mut() {
            *x *= inv;
        }
    }

    fn derivative(&mut self, t: f64, x: &[f64; STATE], dx: &mut [f64; STATE]) -> bool {
        if let Some(system) = &mut self.system {
            return system.derivative(t, x, dx);
        }
        let (q, qdot) = ([x[0], x[1]], [x[2], x[3]]);
        if self.time != Some(t) {
            let (s1, c1) = t.sin_cos();
            let (s2, c2) = (2.0 * s1 * c1, c1 * c1 - s1 * s1);
            let (s3, c3) = (s1 * (3.0 - 4.0 * s1 * s1), c1 * (4.0 * c1 * c1 - 3.0));
            self.reference = [
                [0.5 * c1 + 0.2 * s3, -0.2 * s2 - 0.5 * c1],
                [-0.5 * s1 + 0.6 * c3, -0.4 * c2 + 0.5 * s1],
                [-0.5 * c1 - 1.8 * s3, 0.8 * s2 + 0.5 * c1],
            ];
            // f = [sin t, cos t] from the same sin_cos, as the engine's `TimeTrig` shares it.
            self.f = [0.0 + s1, 0.0 + c1];
            self.time = Some(t);
        }
        if let Some(engine) = &mut self.engine_controller {
            let tau = engine.tau(q, qdot, self.qddot_held, &self.reference, &x[4..], &mut dx[4..]);
            let trig = [(engine.trig.sin[0], engine.trig.cos[0]), (engine.trig.sin[1], engine.trig.cos[1])];
            return self.plant(&trig, qdot, tau, dx);
        }
        let trig = [q[0].sin_cos(), q[1].sin_cos()];
        let [qd, qd_dot, qd_ddot] = self.reference;
        let e = [q[0] - qd[0], q[1] - qd[1]];
        let edot = [qdot[0] - qd_dot[0], qdot[1] - qd_dot[1]];
        let xc = [e[0], e[1], edot[0], edot[1]];
        // eq. (9)
        let v = [0, 1].map(|i| qd_ddot[i] - self.kv[i] * edot[i] - self.kp[i] * e[i]);
        let (m0, h0) = mass_and_bias(&self.nominal, &trig, &qdot);
        let tau0 = [m0[0] * v[0] + m0[2] * v[1] + h0[0], m0[1] * v[0] + m0[3] * v[1] + h0[1]];
        // eqs. (16), (17), (21)
        let z = [self.qddot_held[0], self.qddot_held[1], qdot[0], qdot[1], q[0], q[1]];
        let rho = if self.substitute == Substitute::Compensator {
            self.compensator_ws.z.copy_from_slice(&z);
            let (w, dw) = (&x[4..], &mut dx[4..]);
            self.compensator.evaluate::<2>(&mut self.compensator_ws, &xc, w, dw, &mut self.rho_hat);
            [self.rho_hat[0], self.rho_hat[1]]
        } else {
            let mut xi = [0.0; RULES];
            self.basis(&z, &mut xi);
            let gain =
                [0, 1].map(|i| self.rate[i] * self.bt_p[i].iter().zip(&xc).map(|(a, b)| a * b).sum::<f64>());
            let (w, dw) = (&x[4..], &mut dx[4..]);
            let mut rho = [-0.0; 2];
            for j in 0..RULES {
                rho[0] += w[2 * j] * xi[j];
                rho[1] += w[2 * j + 1] * xi[j];
                dw[2 * j] = gain[0] * xi[j];
                dw[2 * j + 1] = gain[1] * xi[j];
            }
            rho
        };
        let tau_c = [-(m0[0] * rho[0] + m0[2] * rho[1]), -(m0[1] * rho[0] + m0[3] * rho[1])];
        let tau = [tau0[0] + tau_c[0], tau0[1] + tau_c[1]];
        self.plant(&trig, qdot, tau, dx)
    }

    /// M qddot = tau - H - f, with dx's q and qdot parts written.
    fn plant(
        &mut self,
        trig: &[(f64, f64); 2],
        qdot: [f64; 2],
        tau: [f64; 2],
        dx: &mut [f64; STATE],
    ) -> bool {
        let (m, h) = mass_and_bias(&self.actual, trig, &qdot);
        let b = [tau[0] - h[0] - self.f[0], tau[1] - h[1] - self.f[1]];
        let det = m[0] * m[3] - m[1] * m[1];
        let ok = m[0] > 0.0 && det > 0.0 && det.is_finite();
        let inv = 1.0 / det;
        self.qddot = [(m[3] * b[0] - m[1] * b[1]) * inv, (m[0] * b[1] - m[1] * b[0]) * inv];
        dx[..4].copy_from_slice(&[qdot[0], qdot[1], self.qddot[0], self.qddot[1]]);
        ok
    }

    fn run(&mut self, spec: &SimulationSpec) -> [f64; STATE] {
        let s = &spec.simulation;
        let total = (s.t_end / s.dt).round() as u64;
        let mut x = [0.0; STATE];
        x[..2].copy_from_slice(&spec.initial_state.q);
        x[2..4].copy_from_slice(&spec.initial_state.qdot);
        let (mut k1, mut k2, mut k3, mut k4, mut tmp) =
            ([0.0; STATE], [0.0; STATE], [0.0; STATE], [0.0; STATE], [0.0; STATE]);
        for k in 0..total {
            let t = k as f64 * s.dt;
            self.qddot_held = self.qddot_candidate;
            if let Some(system) = &mut self.system {
                system.begin_sample(t, &x);
            }
            self.derivative(t, &x, &mut k1);
            if let Some(system) = &mut self.system {
                system.end_first_stage();
            }
            self.qddot_candidate = self.qddot;
            let h = ((k + 1) as f64 * s.dt).min(s.t_end) - t;
            for i in 0..STATE {
                tmp[i] = x[i] + h * 0.5 * k1[i];
            }
            self.derivative(t + 0.5 * h, &tmp, &mut k2);
            for i in 0..STATE {
                tmp[i] = x[i] + h * 0.5 * k2[i];
            }
            self.derivative(t + 0.5 * h, &tmp, &mut k3);
            for i in 0..STATE {
                tmp[i] = x[i] + h * 1.0 * k3[i];
            }
            self.derivative(t + h, &tmp, &mut k4);
            for i in 0..STATE {
                x[i] += h / 6.0 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i]);
            }
        }
        x
    }
}

fn main() {
    let repeats: usize = std::env::args().nth(1).map_or(20, |r| r.parse().expect("repeats"));
    let mode = std::env::args().nth(2).unwrap_or_default();
    let alone = mode == "floor" || std::env::args().nth(3).as_deref() == Some("alone");
    let substitute = match mode.as_str() {
        "" | "floor" => Substitute::Nothing,
        "engine-compensator" => Substitute::Compensator,
        "engine-controller" => Substitute::Controller,
        "engine-derivative" => Substitute::Derivative,
        other => panic!(
            "unknown MODE {other:?}: floor, engine-compensator, engine-controller or engine-derivative"
        ),
    };
    let spec = presets::find("paper-case-3").expect("the preset").spec;
    if alone {
        let mut x = [0.0; STATE];
        for _ in 0..repeats {
            x = Floor::with(&spec, substitute).run(&spec);
        }
        return println!("final q, qdot, ||W_hat||: {:?}", final_values(&x));
    }
    let (mut floor_best, mut engine_best) = (f64::INFINITY, f64::INFINITY);
    let (mut floor_end, mut engine_end) = (vec![], vec![]);
    for _ in 0..repeats {
        let started = Instant::now();
        let x = Floor::with(&spec, substitute).run(&spec);
        floor_best = floor_best.min(started.elapsed().as_secs_f64());
        floor_end = final_values(&x);
        let started = Instant::now();
        let result = torquelab_core::sim::simulate(&spec, &Limits::default()).expect("a valid spec");
        engine_best = engine_best.min(started.elapsed().as_secs_f64());
        let series = result.series;
        let last =
            |s: Option<Vec<Vec<f64>>>| s.expect("recorded").into_iter().map(|j| *j.last().expect("samples"));
        engine_end = last(series.q).chain(last(series.qdot)).collect();
        engine_end.push(*series.w_hat_norm.expect("recorded").last().expect("samples"));
    }
    let same = floor_end.iter().map(|v| v.to_bits()).eq(engine_end.iter().map(|v| v.to_bits()));
    println!(
        "{}: {:.2} ms, engine {:.2} ms, ratio {:.3}; final q, qdot, ||W_hat||: {}",
        if mode.is_empty() { "floor" } else { &mode },
        floor_best * 1e3,
        engine_best * 1e3,
        floor_best / engine_best,
        if same {
            "bit-identical".to_string()
        } else {
            format!("DIFFERENT: {floor_end:?} vs {engine_end:?}")
        }
    );
}

/// q, qdot and ||W_hat||_F (summed joint by joint, as the engine records it) of a final state.
fn final_values(x: &[f64; STATE]) -> Vec<f64> {
    let norm =
        (0..2).flat_map(|i| (0..RULES).map(move |j| x[4 + 2 * j + i])).map(|w| w * w).sum::<f64>().sqrt();
    [x[0], x[1], x[2], x[3], norm].to_vec()
}
