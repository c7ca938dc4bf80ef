//! Spec builders shared by the tests.

use torquelab::presets;
use torquelab::sim::{self, SimulationResult};
use torquelab::spec::*;

pub fn preset(name: &str) -> SimulationSpec {
    presets::find(name).expect("preset exists").spec
}

pub fn run(spec: &SimulationSpec) -> SimulationResult {
    sim::simulate(spec, &Limits::default()).unwrap_or_else(|p| panic!("spec refused: {p:?}"))
}

/// The paper's arm with zero torque (PD with zero gains), no disturbance.
pub fn passive(q0: [f64; 2], t_end: f64, dt: f64) -> SimulationSpec {
    let mut spec = preset("paper-case-1");
    spec.controller = ControllerSpec::Pd(PdSpec {
        kp: vec![0.0; 2].into(),
        kv: vec![0.0; 2].into(),
        gravity_compensation: false,
    });
    spec.initial_state = InitialState { q: q0.to_vec(), qdot: vec![0.5, -0.3] };
    spec.simulation.t_end = t_end;
    spec.simulation.dt = dt;
    spec
}

pub fn joint(series: &Option<Vec<Vec<f64>>>, j: usize) -> &[f64] {
    &series.as_ref().expect("series recorded")[j]
}

pub fn last_state(r: &SimulationResult) -> [f64; 4] {
    let q = r.series.q.as_ref().unwrap();
    let v = r.series.qdot.as_ref().unwrap();
    let k = r.series.t.len() - 1;
    [q[0][k], q[1][k], v[0][k], v[1][k]]
}

/// Two-link parameters with unequal links and centre-of-mass offsets that are not half the length.
pub fn odd_two_link() -> TwoLinkParams {
    TwoLinkParams {
        m1: 2.3,
        m2: 0.7,
        l1: 0.9,
        l2: 0.4,
        i1: 0.05,
        i2: 0.01,
        lc1: Some(0.3),
        lc2: Some(0.25),
        g: 9.81,
    }
}
