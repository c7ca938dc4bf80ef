//! The cost model against the clock: each spec of a spread (arms of 2 to 64
//! joints, every controller family, the integrators, heavy recording, large
//! fuzzy and RBF bases) is run on one thread, and its measured time set
//! against `RunCost::of`'s prediction. Prints one row per spec and fails when
//! a ratio leaves [1/2, 2] (issue 18: the model holds within a factor of 2 on
//! the reference machine; on another machine the ratios move together, by
//! that machine's speed).
//!
//! `cargo bench --bench cost`. Each spec runs `TORQUELAB_BENCH_COST_REPEATS`
//! (default 3) times; the median counts.

use std::time::Instant;

use torquelab::spec::cost::RunCost;
use torquelab::spec::*;

fn preset(name: &str) -> SimulationSpec {
    torquelab::presets::find(name).unwrap().spec
}

#[path = "common/chain.rs"]
mod common_chain;
use common_chain::chain;

fn with(mut spec: SimulationSpec, t_end: f64, edit: impl FnOnce(&mut SimulationSpec)) -> SimulationSpec {
    spec.simulation.t_end = t_end;
    edit(&mut spec);
    spec.fit_defaults_to_arm();
    spec
}

fn controller(json: serde_json::Value) -> ControllerSpec {
    serde_json::from_value(json).unwrap()
}

fn specs() -> Vec<(&'static str, SimulationSpec)> {
    let v = |x: f64, n: usize| vec![x; n];
    vec![
        ("elbow CTC, RK4", with(preset("paper-case-2"), 20.0, |_| ())),
        ("elbow fuzzy (paper case 3)", with(preset("paper-case-3-reproduced"), 20.0, |_| ())),
        (
            "elbow PD, Euler",
            with(preset("paper-case-1"), 20.0, |s| {
                s.controller = ControllerSpec::Pd(PdSpec {
                    kp: v(200.0, 2).into(),
                    kv: v(40.0, 2).into(),
                    gravity_compensation: false,
                });
                s.simulation.integrator = IntegratorKind::Euler;
                s.simulation.dt = 1e-4;
            }),
        ),
        (
            "elbow CTC, Dormand-Prince",
            with(preset("paper-case-2"), 20.0, |s| {
                s.simulation.integrator = IntegratorKind::DormandPrince45;
            }),
        ),
        ("elbow CTC, every sample recorded", with(preset("paper-case-2"), 20.0, |s| s.record.every = 1)),
        (
            "elbow fuzzy, 15625-rule grid",
            with(preset("paper-case-3-reproduced"), 0.5, |s| {
                if let ControllerSpec::CtcFuzzy(f) = &mut s.controller {
                    f.rules = RuleStructure::ProductGrid;
                    f.inputs = vec![FuzzySignal::E, FuzzySignal::Edot, FuzzySignal::Qddot];
                }
            }),
        ),
        (
            "elbow RBF, 1024 centres",
            with(preset("paper-case-2"), 2.0, |s| {
                s.controller = controller(
                    serde_json::json!({"type": "rbf_nn", "lambda": [5, 5], "kv": [20, 20], "centres": 1024}),
                );
            }),
        ),
        (
            "elbow Slotine-Li",
            with(preset("paper-case-2"), 20.0, |s| {
                s.controller = ControllerSpec::SlotineLi(SlotineLiSpec {
                    lambda: v(5.0, 2).into(),
                    kd: v(20.0, 2).into(),
                    gamma: vec![1.0].into(),
                    initial_parameters: None,
                });
            }),
        ),
        ("PUMA 560 CTC", with(preset("puma560-ctc"), 5.0, |_| ())),
        (
            "PUMA 560 CTC, frames and ee_error",
            with(preset("puma560-ctc"), 5.0, |s| {
                s.record.series.extend([SeriesName::Frames, SeriesName::FramesDesired, SeriesName::EeError]);
            }),
        ),
        (
            "PUMA 560 CTC, spectrum of 4096",
            with(preset("puma560-ctc"), 5.0, |s| s.record.spectrum_segment = Some(4096)),
        ),
        (
            "elbow CTC, spectrum of 1024, ee_error",
            with(preset("paper-case-2"), 20.0, |s| {
                s.record.spectrum_segment = Some(1024);
                s.record.series.push(SeriesName::EeError);
            }),
        ),
        (
            "PUMA 560 Slotine-Li",
            with(preset("puma560-ctc"), 2.0, |s| {
                s.controller = ControllerSpec::SlotineLi(SlotineLiSpec {
                    lambda: v(5.0, 6).into(),
                    kd: v(5.0, 6).into(),
                    gamma: vec![0.5].into(),
                    initial_parameters: None,
                });
            }),
        ),
        (
            "PUMA 560 RBF, 64 centres",
            with(preset("puma560-ctc"), 2.0, |s| {
                s.controller =
                    controller(serde_json::json!({"type": "rbf_nn", "lambda": v(5.0, 6), "kv": v(5.0, 6)}));
            }),
        ),
        ("Panda fuzzy", with(preset("panda-ctc-fuzzy"), 2.0, |_| ())),
        ("16-joint chain CTC", with(chain(16), 2.0, |_| ())),
        ("32-joint chain CTC", with(chain(32), 0.5, |_| ())),
        ("64-joint chain CTC", with(chain(64), 0.2, |_| ())),
        (
            "64-joint chain fuzzy",
            with(chain(64), 0.1, |s| {
                s.controller = SimulationSpec::default().controller;
            }),
        ),
    ]
}

fn main() {
    let repeats: usize =
        std::env::var("TORQUELAB_BENCH_COST_REPEATS").ok().and_then(|v| v.parse().ok()).unwrap_or(3);
    let limits = Limits { max_rules: 100_000, ..Limits::default() };
    let mut worst: f64 = 1.0;
    println!("{:<36} {:>12} {:>12} {:>7}  driver", "spec", "predicted s", "measured s", "ratio");
    for (name, spec) in specs() {
        let predicted = RunCost::of(&spec);
        let mut times: Vec<f64> = (0..repeats)
            .map(|_| {
                let started = Instant::now();
                let result =
                    torquelab::sim::simulate(&spec, &limits).unwrap_or_else(|e| panic!("{name}: {e:?}"));
                assert_eq!(result.status, torquelab::sim::RunStatus::Completed, "{name}: {}", result.message);
                started.elapsed().as_secs_f64()
            })
            .collect();
        times.sort_by(f64::total_cmp);
        let measured = times[repeats / 2];
        let ratio = measured / predicted.cpu_s;
        worst = if (ratio.ln()).abs() > worst.ln().abs() { ratio } else { worst };
        println!("{name:<36} {:>12.4} {measured:>12.4} {ratio:>7.2}  {}", predicted.cpu_s, predicted.driver);
    }
    println!("worst measured / predicted: {worst:.2}");
    assert!((0.5..=2.0).contains(&worst), "the cost model is off by more than a factor of 2 ({worst:.2})");
}
