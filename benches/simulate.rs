//! Simulation speed: one full paper-case-3 run, ns per RK4 step for each
//! controller, and the cost's growth with the number of steps.
//!
//! Run with `cargo bench --bench simulate`; results are in target/criterion.

use std::hint::black_box;

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use torquelab::presets;
use torquelab::sim::{self, NoObserver};
use torquelab::spec::*;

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
                kp: gains.0.clone(),
                kv: gains.1.clone(),
                gravity_compensation: true,
            }),
        ),
        (
            "pid",
            ControllerSpec::Pid(PidSpec {
                kp: gains.0.clone(),
                ki: vec![50.0, 25.0],
                kv: gains.1.clone(),
                integral_limit: 1.0,
                gravity_compensation: false,
            }),
        ),
        ("ctc", ControllerSpec::Ctc(CtcGains::default())),
        ("ctc_fuzzy", ControllerSpec::CtcFuzzy(CtcFuzzySpec::default())),
        (
            "ctc_smc",
            ControllerSpec::CtcSmc(CtcSmcSpec {
                kp: vec![8.0, 8.0],
                kv: vec![5.5, 5.5],
                lambda: vec![2.0, 2.0],
                gain: vec![30.0, 30.0],
                boundary_layer: vec![0.2, 0.2],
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

criterion_group!(benches, full_case_3, per_step, scaling);
criterion_main!(benches);
