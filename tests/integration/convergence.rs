//! Numerical accuracy: analytic solutions and convergence orders.

use torquelab::spec::*;

use crate::common::*;

#[test]
fn ctc_on_the_exact_model_follows_the_closed_form_error_dynamics() {
    // e'' + Kv e' + Kp e = 0 with Kp = 8, Kv = 5.5: roots -2.75 +- i sqrt(1.75)/2.
    let mut spec = preset("paper-case-1");
    spec.simulation.t_end = 10.0;
    spec.record.every = 1;
    let r = run(&spec);
    let (sigma, omega) = (2.75, 1.75f64.sqrt() / 2.0);
    let mut worst: f64 = 0.0;
    for j in 0..2 {
        let e = joint(&r.series.e, j);
        let edot = joint(&r.series.edot, j);
        let (e0, v0) = (e[0], edot[0]);
        let (a, b) = (e0, (v0 + sigma * e0) / omega);
        for (k, &t) in r.series.t.iter().enumerate() {
            let exact = (-sigma * t).exp() * (a * (omega * t).cos() + b * (omega * t).sin());
            worst = worst.max((e[k] - exact).abs());
        }
    }
    assert!(worst < 1e-6, "max deviation {worst}");
}

/// Final state of case 2 over 2 s at step `dt` with integrator `kind`.
fn final_state(kind: IntegratorKind, dt: f64) -> [f64; 4] {
    let mut spec = preset("paper-case-2");
    spec.simulation.t_end = 2.0;
    spec.simulation.dt = dt;
    spec.simulation.integrator = kind;
    spec.record.period = Some(2.0);
    spec.record.series = vec![SeriesName::Q, SeriesName::Qdot];
    last_state(&run(&spec))
}

fn distance(a: [f64; 4], b: [f64; 4]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

#[test]
fn rk4_error_shrinks_sixteen_fold_when_dt_halves() {
    let reference = final_state(IntegratorKind::Rk4, 0.02 / 64.0);
    let errors: Vec<f64> = [0.02, 0.01, 0.005]
        .iter()
        .map(|&h| distance(final_state(IntegratorKind::Rk4, h), reference))
        .collect();
    for w in errors.windows(2) {
        let ratio = w[0] / w[1];
        assert!((12.0..20.0).contains(&ratio), "ratio {ratio}, errors {errors:?}");
    }
}

#[test]
fn euler_schemes_are_first_order() {
    let reference = final_state(IntegratorKind::Rk4, 1e-4);
    for kind in [IntegratorKind::Euler, IntegratorKind::SemiImplicitEuler] {
        let e1 = distance(final_state(kind, 2e-3), reference);
        let e2 = distance(final_state(kind, 1e-3), reference);
        let ratio = e1 / e2;
        assert!((1.7..2.3).contains(&ratio), "{kind:?}: ratio {ratio}");
    }
}

#[test]
fn dormand_prince_meets_its_tolerance_and_tightens_with_it() {
    let reference = final_state(IntegratorKind::Rk4, 1e-4);
    let mut last = f64::INFINITY;
    for rtol in [1e-5, 1e-7, 1e-9] {
        let mut spec = preset("paper-case-2");
        spec.simulation.t_end = 2.0;
        spec.simulation.integrator = IntegratorKind::DormandPrince45;
        spec.simulation.rtol = rtol;
        spec.simulation.atol = rtol * 1e-2;
        spec.record.period = Some(0.5);
        let r = run(&spec);
        assert_eq!(r.series.t, vec![0.0, 0.5, 1.0, 1.5, 2.0], "lands on the record grid");
        let err = distance(last_state(&r), reference);
        assert!(err < 50.0 * rtol, "rtol {rtol}: error {err}");
        assert!(err < last, "tighter tolerance must not be less accurate");
        last = err;
        assert!(r.steps < 200_000);
    }
}
