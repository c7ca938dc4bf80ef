//! Dynamics properties that hold for any correct rigid-body model.

use nalgebra::{DMatrix, DVector};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use torquelab::model::ModelData;
use torquelab::model::{Arm, Dynamics};
use torquelab::sim::Plant;
use torquelab::spec::*;

use crate::common::*;

fn random_states(count: usize) -> Vec<(DVector<f64>, DVector<f64>)> {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    (0..count)
        .map(|_| {
            let q = DVector::from_fn(2, |_, _| rng.random_range(-std::f64::consts::PI..std::f64::consts::PI));
            let v = DVector::from_fn(2, |_, _| rng.random_range(-3.0..3.0));
            (q, v)
        })
        .collect()
}

fn params() -> [TwoLinkParams; 3] {
    [TwoLinkParams::paper_nominal(), TwoLinkParams::paper_actual(), odd_two_link()]
}

fn arms() -> Vec<Arm> {
    params().iter().map(|p| Arm::from_spec(&ArmSpec::TwoLinkPlanar(*p))).collect()
}

/// Kinetic energy of the two links from their Cartesian motion, written here
/// apart from the model: each link's centre of mass moves with the velocity of
/// its position (differentiated by hand), and each link turns at its absolute rate.
fn cartesian_kinetic_energy(p: &TwoLinkParams, q: &DVector<f64>, v: &DVector<f64>) -> f64 {
    let (lc1, lc2) = (p.lc1.unwrap_or(p.l1 / 2.0), p.lc2.unwrap_or(p.l2 / 2.0));
    let (a1, a12) = (q[0], q[0] + q[1]);
    let (w1, w12) = (v[0], v[0] + v[1]);
    // Link 1's centre at lc1 (cos a1, sin a1); link 2's at l1 (cos a1, sin a1) + lc2 (cos a12, sin a12).
    let v1 = [-lc1 * a1.sin() * w1, lc1 * a1.cos() * w1];
    let v2 = [-p.l1 * a1.sin() * w1 - lc2 * a12.sin() * w12, p.l1 * a1.cos() * w1 + lc2 * a12.cos() * w12];
    let speed2 = |u: [f64; 2]| u[0] * u[0] + u[1] * u[1];
    0.5 * (p.m1 * speed2(v1) + p.i1 * w1 * w1 + p.m2 * speed2(v2) + p.i2 * w12 * w12)
}

#[test]
fn mass_matrix_is_the_hessian_of_the_cartesian_kinetic_energy_and_positive_definite() {
    let mut m = DMatrix::zeros(2, 2);
    for p in params() {
        let arm = Arm::from_spec(&ArmSpec::TwoLinkPlanar(p));
        for (q, _) in random_states(200) {
            arm.mass_matrix(&mut ModelData::default(), &q, &mut m);
            // T is quadratic in v, so M_ij = T(e_i + e_j) - T(e_i) - T(e_j) for i != j
            // and M_ii = 2 T(e_i), exactly up to rounding: every cell is checked on its own.
            let t = |v: [f64; 2]| cartesian_kinetic_energy(&p, &q, &DVector::from_row_slice(&v));
            let unit = |i: usize| if i == 0 { [1.0, 0.0] } else { [0.0, 1.0] };
            for i in 0..2 {
                for j in 0..2 {
                    let expected =
                        if i == j { 2.0 * t(unit(i)) } else { t([1.0, 1.0]) - t(unit(0)) - t(unit(1)) };
                    let scale = 1.0 + m.amax();
                    assert!(
                        (m[(i, j)] - expected).abs() < 1e-12 * scale,
                        "M[{i},{j}] at {q}: {m} vs {expected}"
                    );
                }
            }
            let eig = m.clone().symmetric_eigen().eigenvalues;
            assert!(eig.iter().all(|&l| l > 0.0), "M({q}) = {m}");
        }
    }
}

#[test]
fn mdot_minus_two_c_is_skew_symmetric() {
    let (mut m1, mut m2, mut c) = (DMatrix::zeros(2, 2), DMatrix::zeros(2, 2), DMatrix::zeros(2, 2));
    let eps = 1e-6;
    for arm in arms() {
        for (q, v) in random_states(200) {
            arm.mass_matrix(&mut ModelData::default(), &(&q + &v * eps), &mut m1);
            arm.mass_matrix(&mut ModelData::default(), &(&q - &v * eps), &mut m2);
            let mdot = (&m1 - &m2) / (2.0 * eps);
            arm.coriolis_matrix(&mut ModelData::default(), &q, &v, &mut c);
            let n = &mdot - &c * 2.0;
            assert!((&n + n.transpose()).amax() < 1e-7, "N + N^T = {}", &n + n.transpose());
        }
    }
}

#[test]
fn bias_is_c_qdot_plus_g_and_g_is_the_gradient_of_the_potential() {
    let (mut c, mut g, mut h) = (DMatrix::zeros(2, 2), DVector::zeros(2), DVector::zeros(2));
    for arm in arms() {
        for (q, v) in random_states(100) {
            arm.coriolis_matrix(&mut ModelData::default(), &q, &v, &mut c);
            arm.gravity(&mut ModelData::default(), &q, &mut g);
            arm.bias(&mut ModelData::default(), &q, &v, &mut h);
            assert!((&h - (&c * &v + &g)).amax() < 1e-12);
            for i in 0..2 {
                let mut dq = DVector::zeros(2);
                dq[i] = 1e-6;
                let dv = (arm.energy(&mut ModelData::default(), &(&q + &dq), &v).1
                    - arm.energy(&mut ModelData::default(), &(&q - &dq), &v).1)
                    / 2e-6;
                assert!((dv - g[i]).abs() < 1e-6, "dV/dq{i} = {dv}, G = {}", g[i]);
            }
        }
    }
}

fn energies(spec: &SimulationSpec) -> Vec<f64> {
    let r = run(spec);
    let ArmSpec::TwoLinkPlanar(p) = spec.robot.actual else { unreachable!() };
    let arm = Arm::from_spec(&ArmSpec::TwoLinkPlanar(p));
    (0..r.series.t.len())
        .map(|k| {
            let q = DVector::from_vec(vec![joint(&r.series.q, 0)[k], joint(&r.series.q, 1)[k]]);
            let v = DVector::from_vec(vec![joint(&r.series.qdot, 0)[k], joint(&r.series.qdot, 1)[k]]);
            let (t, u) = arm.energy(&mut ModelData::default(), &q, &v);
            t + u
        })
        .collect()
}

#[test]
fn energy_is_conserved_without_torque_or_friction() {
    // Released from the horizontal with some velocity: a large swing through the bottom.
    let energy = |dt| energies(&passive([0.0, 0.0], 10.0, dt));
    let drift = |e: &[f64]| e.iter().map(|x| (x - e[0]).abs()).fold(0.0, f64::max) / e[0].abs();
    let coarse = energy(1e-3);
    assert!(drift(&coarse) < 1e-8, "relative drift {}", drift(&coarse));
    // The motion is not trivial: most of the energy is exchanged between kinetic and potential.
    let kinetic = run(&passive([0.0, 0.0], 10.0, 1e-3));
    let fastest = joint(&kinetic.series.qdot, 0).iter().fold(0.0f64, |a, v| a.max(v.abs()));
    assert!(fastest > 5.0, "peak joint-1 speed {fastest}");
    // The drift is RK4 truncation: it falls about 16x when dt halves.
    let ratio = drift(&coarse) / drift(&energy(5e-4));
    assert!(ratio > 10.0, "drift ratio {ratio}");
}

#[test]
fn viscous_friction_only_removes_energy() {
    let mut spec = passive([1.0, 0.5], 10.0, 1e-3);
    spec.disturbances = vec![DisturbanceSpec::Viscous { coefficient: vec![0.5, 0.2] }];
    let e = energies(&spec);
    for w in e.windows(2) {
        assert!(w[1] <= w[0] + 1e-9 * e[0].abs(), "energy rose from {} to {}", w[0], w[1]);
    }
    assert!(e[0] - e.last().unwrap() > 1.0, "friction must dissipate visibly");
}

#[test]
fn a_tip_payload_adds_the_point_mass_inertia() {
    // Independent formula: a point mass at the tip adds m J^T J to M(q), J the tip Jacobian.
    let spec = RobotSpec {
        payload: Some(PayloadSpec { mass: 1.5, inertia: 0.0, attach_at: 2.0, detach_at: Some(5.0) }),
        ..RobotSpec::default()
    };
    let mut plant = Plant::new(&spec);
    let bare = Arm::from_spec(&spec.actual);
    let (mut with, mut without) = (DMatrix::zeros(2, 2), DMatrix::zeros(2, 2));
    for (q, _) in random_states(20) {
        let (l1, l2) = (0.5, 0.5);
        let (s1, c1, s12, c12) = (q[0].sin(), q[0].cos(), (q[0] + q[1]).sin(), (q[0] + q[1]).cos());
        let j =
            DMatrix::from_row_slice(2, 2, &[-l1 * s1 - l2 * s12, -l2 * s12, l1 * c1 + l2 * c12, l2 * c12]);
        let expected_extra = j.transpose() * &j * 1.5;
        plant.update(3.0);
        plant.arm().mass_matrix(&mut ModelData::default(), &q, &mut with);
        bare.mass_matrix(&mut ModelData::default(), &q, &mut without);
        assert!((&with - &without - expected_extra).amax() < 1e-12);
        plant.update(6.0);
        plant.arm().mass_matrix(&mut ModelData::default(), &q, &mut with);
        assert!((&with - &without).amax() < 1e-15, "payload dropped at 5 s");
    }
}

#[test]
fn sinusoidal_and_step_variations_change_the_parameter_in_time() {
    let spec = RobotSpec {
        variations: vec![
            ParameterVariation::Sinusoid {
                parameter: ArmParameter::M1,
                amplitude: 2.0,
                frequency: 0.25,
                phase: 0.0,
            },
            ParameterVariation::Step { parameter: ArmParameter::M2, at: 4.0, value: 12.0 },
        ],
        ..RobotSpec::default()
    };
    let plant = Plant::new(&spec);
    assert!((plant.params_at(1.0).unwrap().m1 - 10.0).abs() < 1e-12); // 8 + 2 sin(pi/2)
    assert_eq!(plant.params_at(3.9).unwrap().m2, 8.0);
    assert_eq!(plant.params_at(4.0).unwrap().m2, 12.0);
}
