//! Runs a spec with the core alone and writes its result as JSON: the quick loop for work on the
//! engine, with no service crate to rebuild, and one half of `benches/engine-ab.sh`, which
//! builds it at two commits and times both in one sitting.
//!
//! usage: `cargo run --release -p torquelab-core --example preset_run -- SPEC OUT.json [REPEATS]`
//!
//! SPEC is a preset's name, a spec file (`*.json`), or `ur5-ctc-fuzzy-5s`: the benchmark
//! `ctc_fuzzy_run_5s/6_joint_ur5` of `benches/simulate.rs` (the shared UR5 URDF as both the
//! nominal model and the plant, the paper's fuzzy controller for six joints, a constant set
//! point, viscous friction, 5 s); `ur5-ctc-fuzzy-1s` and the like are the same run cut to that
//! many seconds (the difference of two lengths is the cost of the steps alone, without set-up). With REPEATS the spec runs that many times in the process and
//! the best wall time is printed. The result is written with its wall time set to zero, so that
//! the results of two builds can be compared byte for byte.
//!
//! SPEC `mass-matrix-ur5` or `mass-matrix-panda` times the inertia matrix M(q) of the shared
//! URDF instead (fingers locked at 0.02 m, q_i = 0.3 + 0.1 i, as `dynamics/*/mass_matrix` in
//! `benches/simulate.rs`): a repeat is 10,000 evaluations, so its milliseconds are tenths of a
//! microsecond per evaluation, and OUT holds M(q) by rows.

#[path = "common/shared_models.rs"]
mod shared_models;
#[path = "common/ur5_ctc_fuzzy.rs"]
mod ur5;

use std::hint::black_box;

use nalgebra::{DMatrix, DVector};
use shared_models::{panda_fingers_locked, shared_model};
use torquelab_core::model::{Arm, Dynamics, chain_from_urdf};
use torquelab_core::presets;
use torquelab_core::spec::{Limits, SimulationSpec};
use ur5::ur5_ctc_fuzzy;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let (name, out) = (&args[1], &args[2]);
    let repeats: usize = args.get(3).map_or(1, |r| r.parse().expect("repeats"));
    if let Some(model) = name.strip_prefix("mass-matrix-") {
        return time_mass_matrix(name, model, out, repeats);
    }
    let spec = spec(name);
    let mut best = f64::INFINITY;
    let mut result = None;
    for _ in 0..repeats {
        let started = std::time::Instant::now();
        let r = torquelab_core::sim::simulate(&spec, &Limits::default()).expect("a valid spec");
        best = best.min(started.elapsed().as_secs_f64());
        result = Some(r);
    }
    let mut result = result.expect("at least one run");
    result.wall_time_s = 0.0;
    std::fs::write(out, serde_json::to_vec(&result).expect("serialisable")).expect("writable");
    if repeats > 1 {
        println!("{name}: best of {repeats}: {:.2} ms", best * 1e3);
    }
}

/// 10,000 evaluations of M(q) per repeat on the shared `model` (ur5 or panda).
fn time_mass_matrix(name: &str, model: &str, out: &str, repeats: usize) {
    let (file, locked) = match model {
        "ur5" => ("ur5_robot.urdf", Default::default()),
        "panda" => ("panda.urdf", panda_fingers_locked()),
        _ => panic!("mass-matrix-ur5 or mass-matrix-panda"),
    };
    let chain = chain_from_urdf(&shared_model(file), &locked, [0.0, 0.0, -9.81]).expect("the shared URDF");
    let arm = Arm::Serial(Box::new(chain));
    let n = arm.dof();
    let q = DVector::from_fn(n, |i, _| 0.3 + 0.1 * i as f64);
    let (mut data, mut m) = (arm.data(), DMatrix::zeros(n, n));
    let mut best = f64::INFINITY;
    for _ in 0..repeats {
        let started = std::time::Instant::now();
        for _ in 0..10_000 {
            arm.mass_matrix(&mut data, black_box(&q), &mut m);
        }
        best = best.min(started.elapsed().as_secs_f64());
    }
    let rows: Vec<Vec<f64>> = m.row_iter().map(|r| r.iter().copied().collect()).collect();
    std::fs::write(out, serde_json::to_vec(&rows).expect("serialisable")).expect("writable");
    println!("{name}: best of {repeats}: {:.2} ms", best * 1e3);
}

fn spec(name: &str) -> SimulationSpec {
    if let Some(seconds) = name.strip_prefix("ur5-ctc-fuzzy-").and_then(|s| s.strip_suffix('s')) {
        let mut spec = ur5_ctc_fuzzy(shared_model("ur5_robot.urdf"));
        spec.simulation.t_end = seconds.parse().expect("ur5-ctc-fuzzy-<seconds>s");
        return spec;
    }
    if name.ends_with(".json") {
        let text = std::fs::read_to_string(name).expect("a readable spec file");
        return serde_json::from_str(&text).expect("a spec");
    }
    presets::find(name).expect("a preset's name").spec
}
