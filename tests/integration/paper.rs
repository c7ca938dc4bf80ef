//! The paper's quantities and claims.

use nalgebra::{DMatrix, DVector};
use torquelab::model::ModelData;
use torquelab::model::{Arm, Dynamics, solve_spd_in_place};
use torquelab::spec::*;

use crate::common::*;

#[test]
fn recorded_rho_matches_the_closed_form_for_the_doubled_plant() {
    // With M = 2 M0 and H = 2 H0: rho = -(qddot + M0^-1 H0 + M0^-1 f), f = [sin t, cos t].
    let r = run(&preset("paper-case-2"));
    let nominal = Arm::from_spec(&ArmSpec::TwoLinkPlanar(TwoLinkParams::paper_nominal()));
    let (mut m0, mut chol, mut h0) = (DMatrix::zeros(2, 2), DMatrix::zeros(2, 2), DVector::zeros(2));
    let rho = r.series.rho.as_ref().unwrap();
    let mut worst: f64 = 0.0;
    for (k, &t) in r.series.t.iter().enumerate() {
        let at = |s: &Option<Vec<Vec<f64>>>| DVector::from_vec(vec![joint(s, 0)[k], joint(s, 1)[k]]);
        let (q, v, a) = (at(&r.series.q), at(&r.series.qdot), at(&r.series.qddot));
        nominal.mass_matrix(&mut ModelData::default(), &q, &mut m0);
        nominal.bias(&mut ModelData::default(), &q, &v, &mut h0);
        let mut x = &h0 + DVector::from_vec(vec![t.sin(), t.cos()]);
        assert!(solve_spd_in_place(&m0, &mut chol, &mut x));
        let expected = -(a + x);
        for j in 0..2 {
            worst = worst.max((rho[j][k] - expected[j]).abs() / (1.0 + expected[j].abs()));
        }
    }
    assert!(worst < 1e-10, "worst relative deviation {worst}");
}

#[test]
fn rho_also_equals_qddot_plus_m0_inverse_of_h0_minus_tau() {
    // Second, independent identity: M qddot + H + f = tau gives rho = qddot + M0^-1 (H0 - tau).
    let mut spec = preset("paper-case-3-reproduced");
    spec.disturbances.push(DisturbanceSpec::Viscous { coefficient: vec![0.3, 0.1] });
    spec.robot.payload = Some(PayloadSpec { mass: 1.0, inertia: 0.01, attach_at: 5.0, detach_at: None });
    let r = run(&spec);
    let nominal = Arm::from_spec(&spec.robot.nominal);
    let (mut m0, mut chol, mut h0) = (DMatrix::zeros(2, 2), DMatrix::zeros(2, 2), DVector::zeros(2));
    for k in (0..r.series.t.len()).step_by(37) {
        let at = |s: &Option<Vec<Vec<f64>>>| DVector::from_vec(vec![joint(s, 0)[k], joint(s, 1)[k]]);
        let (q, v, a, tau) = (at(&r.series.q), at(&r.series.qdot), at(&r.series.qddot), at(&r.series.tau));
        nominal.mass_matrix(&mut ModelData::default(), &q, &mut m0);
        nominal.bias(&mut ModelData::default(), &q, &v, &mut h0);
        let mut x = &h0 - &tau;
        solve_spd_in_place(&m0, &mut chol, &mut x);
        let expected = a + x;
        let got = at(&r.series.rho);
        assert!((&got - &expected).amax() < 1e-9 * (1.0 + expected.amax()), "k = {k}: {got} vs {expected}");
    }
}

#[test]
fn case_1_tracks_exactly_case_2_does_not_and_the_compensator_fixes_it() {
    let c1 = run(&preset("paper-case-1"));
    let c2 = run(&preset("paper-case-2"));
    let c3 = run(&preset("paper-case-3-reproduced"));
    for j in 0..2 {
        assert!(c1.metrics.rms_error_tail[j] < 1e-9, "case 1 tail {:?}", c1.metrics.rms_error_tail);
        assert!(c2.metrics.rms_error_tail[j] > 0.2, "case 2 tail {:?}", c2.metrics.rms_error_tail);
    }
    // Measured (docs/reproduction.md): 30.7x on joint 1 and 6.5x on joint 2.
    let cut = [0, 1].map(|j| c2.metrics.rms_error_tail[j] / c3.metrics.rms_error_tail[j]);
    assert!(cut[0] > 20.0 && cut[1] > 4.5, "cut {cut:?}");
    // with a smooth torque: the chattering index stays within 2x of case 2's
    for j in 0..2 {
        assert!(
            c3.metrics.torque_variation[j]
                < 2.0 * c2.metrics.torque_variation[0].max(c2.metrics.torque_variation[1])
        );
    }
}

#[test]
fn the_literal_reading_barely_changes_case_2() {
    let c2 = run(&preset("paper-case-2"));
    let lit = run(&preset("paper-case-3"));
    for j in 0..2 {
        let cut = c2.metrics.rms_error_tail[j] / lit.metrics.rms_error_tail[j];
        assert!((0.8..1.25).contains(&cut), "joint {j}: {cut}");
    }
}

#[test]
fn the_default_spec_is_the_literal_case_3_without_disturbance() {
    let mut literal = preset("paper-case-3");
    literal.disturbances.clear();
    assert_eq!(SimulationSpec::default(), literal);
    let parsed = torquelab::document::parse_spec("{}").unwrap();
    assert_eq!(parsed, SimulationSpec::default());
}

#[test]
fn results_report_every_convention_and_the_solved_p() {
    let r = run(&preset("paper-case-3"));
    let fz = r.resolved.fuzzy.as_ref().expect("fuzzy resolved");
    assert_eq!(fz.rules, 30);
    assert_eq!(fz.inputs, 6);
    assert!((fz.adaptation_rate[0] - 1.0 / 9.0).abs() < 1e-15);
    assert!((fz.riccati_p[0][0] - 18.52).abs() < 0.01);
    assert!(fz.riccati_relative_residual < 1e-12);
    let json = serde_json::to_value(&r).unwrap();
    let ctl = &json["resolved"]["spec"]["controller"];
    assert_eq!(ctl["gamma_convention"], "inverse_gain");
    assert_eq!(ctl["normalisation"], "global");
    assert_eq!(ctl["acceleration_source"], "previous_sample");
    assert_eq!(r.spec_hash.len(), 64);
    assert_ne!(r.spec_hash, run(&preset("paper-case-2")).spec_hash);
}

#[test]
fn the_lyapunov_term_decreases_once_adaptation_has_caught_up() {
    let r = run(&preset("paper-case-3-reproduced"));
    let v = r.series.lyapunov.as_ref().unwrap();
    let early = v[..200].iter().copied().fold(0.0, f64::max);
    let late = v[v.len() - 500..].iter().copied().fold(0.0, f64::max);
    assert!(late < 0.01 * early, "V early {early}, late {late}");
    assert!(r.series.w_hat_norm.as_ref().unwrap().last().unwrap() > &0.1);
}
