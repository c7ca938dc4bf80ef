//! Simulation speed: one full paper-case-3 run, ns per RK4 step for each
//! controller, and the cost's growth with the number of steps.
//!
//! Run with `cargo bench --bench simulate`; results are in target/criterion.

use std::hint::black_box;

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use torquelab::presets;
use torquelab::sim::{self, NoObserver};
use torquelab::spec::*;

#[path = "../crates/torquelab-core/examples/common/ur5_ctc_fuzzy.rs"]
mod ur5;
use ur5::ur5_ctc_fuzzy;
#[path = "../crates/torquelab-core/examples/common/shared_models.rs"]
mod shared_models;
use shared_models::{panda_fingers_locked, shared_model};

#[path = "common/chain.rs"]
mod common_chain;

fn spec(name: &str) -> SimulationSpec {
    presets::find(name).expect("preset").spec
}

fn run(spec: &SimulationSpec) {
    let prepared = sim::prepare(spec, &Limits::default()).expect("valid");
    black_box(sim::run(prepared, &mut NoObserver));
}

/// The target: 20 s, dt = 1 ms, RK4, recording every 10th step.
fn full_case_3(c: &mut Criterion) {
    let mut group = c.benchmark_group("paper_case_3_full_run");
    for name in ["paper-case-3", "paper-case-3-reproduced"] {
        let s = spec(name);
        group.bench_function(name, |b| b.iter(|| run(&s)));
    }
    group.finish();
}

fn controllers() -> Vec<(&'static str, ControllerSpec)> {
    let gains = (vec![200.0, 100.0], vec![40.0, 20.0]);
    vec![
        (
            "pd",
            ControllerSpec::Pd(PdSpec {
                kp: gains.0.clone().into(),
                kv: gains.1.clone().into(),
                gravity_compensation: true,
            }),
        ),
        (
            "pid",
            ControllerSpec::Pid(PidSpec {
                kp: gains.0.clone().into(),
                ki: vec![50.0, 25.0].into(),
                kv: gains.1.clone().into(),
                integral_limit: 1.0,
                gravity_compensation: false,
            }),
        ),
        ("ctc", ControllerSpec::Ctc(CtcGains::default())),
        ("ctc_fuzzy", ControllerSpec::CtcFuzzy(CtcFuzzySpec::default())),
        (
            "ctc_smc",
            ControllerSpec::CtcSmc(CtcSmcSpec {
                kp: vec![8.0, 8.0].into(),
                kv: vec![5.5, 5.5].into(),
                lambda: vec![2.0, 2.0].into(),
                gain: vec![30.0, 30.0].into(),
                boundary_layer: vec![0.2, 0.2].into(),
            }),
        ),
    ]
}

/// Throughput in RK4 steps: criterion reports time per element = ns per step.
fn per_step(c: &mut Criterion) {
    let mut group = c.benchmark_group("rk4_step_by_controller");
    group.throughput(Throughput::Elements(5000));
    for (name, controller) in controllers() {
        let mut s = spec("paper-case-2");
        s.controller = controller;
        s.simulation.t_end = 5.0;
        group.bench_function(name, |b| b.iter(|| run(&s)));
    }
    group.finish();
}

/// Cost against the number of steps (t_end at a fixed dt): should be linear.
fn scaling(c: &mut Criterion) {
    let mut group = c.benchmark_group("case_3_steps_scaling");
    for t_end in [2.5, 5.0, 10.0, 20.0] {
        let mut s = spec("paper-case-3");
        s.simulation.t_end = t_end;
        let steps = (t_end / s.simulation.dt).round() as u64;
        group.throughput(Throughput::Elements(steps));
        group.bench_with_input(BenchmarkId::from_parameter(steps), &s, |b, s| b.iter(|| run(s)));
    }
    group.finish();
}

/// M(q) (CRBA), the bias term (RNEA) and forward dynamics for 2, 6 and 7 joints.
fn dynamics(c: &mut Criterion) {
    use nalgebra::{DMatrix, DVector};
    use torquelab::model::{Arm, Dynamics, JointTrig, chain_from_urdf, solve_spd_in_place};
    let locked = panda_fingers_locked();
    let arms: Vec<(&str, Arm)> = vec![
        ("2_closed_form", Arm::from_spec(&ArmSpec::TwoLinkPlanar(TwoLinkParams::paper_nominal()))),
        (
            "6_ur5_urdf",
            Arm::Serial(Box::new(
                chain_from_urdf(&shared_model("ur5_robot.urdf"), &Default::default(), [0.0, 0.0, -9.81])
                    .unwrap(),
            )),
        ),
        (
            "7_panda_urdf",
            Arm::Serial(Box::new(
                chain_from_urdf(&shared_model("panda.urdf"), &locked, [0.0, 0.0, -9.81]).unwrap(),
            )),
        ),
    ];
    let mut group = c.benchmark_group("dynamics");
    for (name, arm) in &arms {
        let n = arm.dof();
        let q = DVector::from_fn(n, |i, _| 0.3 + 0.1 * i as f64);
        let v = DVector::from_fn(n, |i, _| 0.5 - 0.1 * i as f64);
        let mut trig = JointTrig::zeros(n);
        trig.set::<0>(&q);
        let (mut m, mut chol, mut h) = (DMatrix::zeros(n, n), DMatrix::zeros(n, n), DVector::zeros(n));
        let mut data = arm.data();
        group.bench_function(format!("{name}/mass_matrix"), |b| {
            b.iter(|| arm.mass_matrix(&mut data, black_box(&q), &mut m))
        });
        group.bench_function(format!("{name}/bias"), |b| {
            b.iter(|| arm.bias(&mut data, black_box(&q), &v, &mut h))
        });
        group.bench_function(format!("{name}/forward_dynamics"), |b| {
            b.iter(|| {
                arm.mass_and_bias(&mut data, black_box(&trig), &v, &mut m, &mut h);
                h.neg_mut();
                solve_spd_in_place(&m, &mut chol, &mut h)
            })
        });
    }
    group.finish();
    // A full CTC + fuzzy run on the 6-joint arm: 5 s at dt = 1 ms.
    let s = ur5_ctc_fuzzy(shared_model("ur5_robot.urdf"));
    let mut group = c.benchmark_group("ctc_fuzzy_run_5s");
    group.throughput(Throughput::Elements(5000));
    group.bench_function("6_joint_ur5", |b| b.iter(|| run(&s)));
    let mut two = spec("paper-case-3-reproduced");
    two.simulation.t_end = 5.0;
    group.bench_function("2_joint_paper", |b| b.iter(|| run(&two)));
    group.finish();
}

/// CTC + fuzzy (the default controller: the paper's rule structure, 15 n rules
/// and 15 n^2 weights) on DH chains of n joints, 0.5 s at dt = 1 ms (500 RK4
/// steps): how the cost of a step grows with n. Criterion reports the time of
/// 500 steps; the throughput line is steps a second.
fn fuzzy_by_joints(c: &mut Criterion) {
    let mut group = c.benchmark_group("ctc_fuzzy_500_steps_by_joints");
    group.throughput(Throughput::Elements(500));
    for n in [2, 4, 8, 16, 32] {
        let mut s = common_chain::chain(n);
        s.controller = SimulationSpec::default().controller;
        s.simulation.t_end = 0.5;
        s.fit_defaults_to_arm();
        group.bench_function(BenchmarkId::from_parameter(n), |b| b.iter(|| run(&s)));
    }
    group.finish();
}

criterion_group!(benches, full_case_3, per_step, scaling, dynamics, fuzzy_by_joints);
criterion_main!(benches);
