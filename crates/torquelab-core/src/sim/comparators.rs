//! The defining property of each comparison controller, tested on the closed loop.

use nalgebra::{DMatrix, DVector};

use super::integrate::{Stages, rk4};
use super::*;
use crate::model::{Arm, Dynamics};
use crate::spec::*;

/// The paper's elbow with `actual` as the plant, holding q = [0.3, 0.5] from rest.
fn elbow_hold(actual: TwoLinkParams, controller: ControllerSpec) -> SimulationSpec {
    let mut spec = SimulationSpec::default();
    spec.robot.actual = ArmSpec::TwoLinkPlanar(actual);
    spec.initial_state = InitialState { q: vec![0.3, 0.5], qdot: vec![0.0; 2] };
    spec.trajectory = TrajectorySpec::Constant { position: vec![0.3, 0.5] };
    spec.disturbances = vec![DisturbanceSpec::Step { magnitude: vec![2.0, -1.0], at: 1.0 }];
    spec.controller = controller;
    spec.simulation.t_end = 20.0;
    spec
}

fn last(series: &Option<Vec<Vec<f64>>>, joint: usize) -> f64 {
    *series.as_ref().expect("recorded")[joint].last().unwrap()
}

fn ctc_gains() -> (Vec<f64>, Vec<f64>) {
    (vec![8.0, 8.0], vec![5.5, 5.5])
}

#[test]
fn the_disturbance_observer_rejects_a_constant_load_to_zero_steady_state_error() {
    let (kp, kv) = ctc_gains();
    let ndob = ControllerSpec::CtcNdob(CtcNdobSpec {
        kp: kp.clone().into(),
        kv: kv.clone().into(),
        observer_gain: vec![20.0; 2].into(),
    });
    let result = simulate(&elbow_hold(TwoLinkParams::paper_nominal(), ndob), &Limits::default()).unwrap();
    assert_eq!(result.status, RunStatus::Completed);
    let plain = ControllerSpec::Ctc(CtcGains { kp: kp.into(), kv: kv.into() });
    let ctc = simulate(&elbow_hold(TwoLinkParams::paper_nominal(), plain), &Limits::default()).unwrap();
    for j in 0..2 {
        let (observed, alone) = (result.metrics.final_abs_error[j], ctc.metrics.final_abs_error[j]);
        assert!(observed < 1e-7, "joint {j}: steady-state error {observed:e} with the observer");
        assert!(alone > 1e-2, "joint {j}: CTC alone leaves {alone:e} (the load must matter)");
        // The estimate converges to the load's rho: M0^-1 d.
        let (estimate, truth) = (last(&result.series.rho_hat, j), last(&result.series.rho, j));
        assert!((estimate - truth).abs() < 1e-6 * truth.abs().max(1.0), "joint {j}: {estimate} vs {truth}");
    }
    // The observer states of other methods do not apply here.
    assert!(
        result.series.q_hat.is_none()
            && result.series.qdot_hat.is_none()
            && result.series.theta_hat.is_none()
    );
}

#[test]
fn the_extended_state_observer_converges_to_the_total_disturbance() {
    let adrc = ControllerSpec::Adrc(AdrcSpec {
        observer_bandwidth: vec![40.0; 2].into(),
        controller_bandwidth: vec![8.0; 2].into(),
    });
    // The plant is twice the model, and loaded: f_i = qddot_i - b0_i tau_i is far from zero.
    let spec = elbow_hold(TwoLinkParams::paper_actual(), adrc);
    let result = simulate(&spec, &Limits::default()).unwrap();
    assert_eq!(result.status, RunStatus::Completed);
    let nominal = Arm::from_spec(&spec.robot.nominal);
    let q = DVector::from_fn(2, |j, _| last(&result.series.q, j));
    let mut m0 = DMatrix::zeros(2, 2);
    nominal.mass_matrix(&mut nominal.data(), &q, &mut m0);
    for j in 0..2 {
        let f = last(&result.series.qddot, j) - last(&result.series.tau, j) / m0[(j, j)];
        let z3 = last(&result.series.rho_hat, j);
        assert!(f.abs() > 1.0, "joint {j}: the disturbance {f} is too small to test with");
        assert!((z3 - f).abs() < 1e-4 * f.abs(), "joint {j}: z3 = {z3}, f = {f}");
        // z1 and z2, recorded as q_hat and qdot_hat, start at the initial state
        // and converge to the true q and qdot.
        let (q_hat, qdot_hat) =
            (result.series.q_hat.as_ref().unwrap(), result.series.qdot_hat.as_ref().unwrap());
        assert_eq!((q_hat[j][0], qdot_hat[j][0]), (spec.initial_state.q[j], spec.initial_state.qdot[j]));
        let (z1, z2) = (last(&result.series.q_hat, j), last(&result.series.qdot_hat, j));
        assert!((z1 - last(&result.series.q, j)).abs() < 1e-7, "joint {j}: z1 = {z1}");
        assert!((z2 - last(&result.series.qdot, j)).abs() < 1e-5, "joint {j}: z2 = {z2}");
        let moved =
            q_hat[j].iter().zip(&result.series.q.as_ref().unwrap()[j]).any(|(z, q)| (z - q).abs() > 1e-5);
        assert!(moved, "joint {j}: z1 never differs from q, so the test shows nothing");
        assert!(
            result.metrics.final_abs_error[j] < 1e-5,
            "joint {j}: {:e}",
            result.metrics.final_abs_error[j]
        );
    }
}

fn tde_run(period: f64, noise: bool) -> SimulationResult {
    let mut spec = SimulationSpec::default();
    spec.robot.actual = ArmSpec::TwoLinkPlanar(TwoLinkParams::paper_actual());
    spec.controller = ControllerSpec::Tde(TdeSpec {
        kp: vec![100.0; 2].into(),
        kv: vec![20.0; 2].into(),
        m_bar: vec![1.0, 0.3].into(),
    });
    spec.simulation.dt = 2.5e-4;
    spec.simulation.control_period = Some(period);
    spec.simulation.t_end = 10.0;
    if noise {
        spec.disturbances.push(DisturbanceSpec::MeasurementNoise {
            q_std: vec![0.0; 2],
            qdot_std: vec![1e-3; 2],
            sample_period: period,
            seed: 7,
        });
    }
    let result = simulate(&spec, &Limits::default()).unwrap();
    assert_eq!(result.status, RunStatus::Completed, "{}", result.message);
    result
}

/// TDE's defining property, read from the recorded series: at each control sample t_k the
/// estimate tau_c is the torque applied over the previous sample less M_bar times the backward
/// difference of the measured velocities, tau(t_k-1) - M_bar (qdot(t_k) - qdot(t_k-1)) / L, and
/// zero at the first sample (nothing is remembered yet).
#[test]
fn time_delay_estimation_is_the_previous_torque_less_m_bar_times_the_velocity_difference() {
    let (period, m_bar) = (1e-3, [1.0, 0.3]);
    let mut spec = SimulationSpec::default();
    spec.robot.actual = ArmSpec::TwoLinkPlanar(TwoLinkParams::paper_actual());
    spec.controller = ControllerSpec::Tde(TdeSpec {
        kp: vec![100.0; 2].into(),
        kv: vec![20.0; 2].into(),
        m_bar: m_bar.to_vec().into(),
    });
    spec.simulation.dt = 2.5e-4;
    spec.simulation.control_period = Some(period);
    spec.simulation.t_end = 2.0;
    // One sample per control period, at the control instants.
    spec.record.every = 4;
    spec.record.series = vec![SeriesName::Qdot, SeriesName::Tau, SeriesName::TauC];
    let result = simulate(&spec, &Limits::default()).unwrap();
    assert_eq!(result.status, RunStatus::Completed, "{}", result.message);
    let s = &result.series;
    let (qdot, tau, tau_c) = (s.qdot.as_ref().unwrap(), s.tau.as_ref().unwrap(), s.tau_c.as_ref().unwrap());
    assert!((s.t[1] - s.t[0] - period).abs() < 1e-12, "sampled at the control period");
    assert_eq!(s.t.len(), 2001);
    for j in 0..2 {
        assert_eq!(tau_c[j][0], 0.0, "joint {j}: no estimate before the first sample");
        let mut largest = 0.0_f64;
        for k in 1..s.t.len() {
            let expected = tau[j][k - 1] - m_bar[j] * (qdot[j][k] - qdot[j][k - 1]) / period;
            let off = (tau_c[j][k] - expected).abs() / expected.abs().max(1.0);
            assert!(off <= 1e-12, "joint {j}, t = {}: tau_c {} against {expected}", s.t[k], tau_c[j][k]);
            largest = largest.max(tau_c[j][k].abs());
        }
        assert!(
            largest > 1.0,
            "joint {j}: the estimate carries the unknown dynamics, |tau_c| up to {largest}"
        );
    }
}

/// Time-delay estimation is exact in the limit L -> 0 (the estimate is the
/// unknown dynamics one sample ago): the error shrinks with the period. And the
/// velocity difference divides measurement noise by L: the torque gets rougher.
#[test]
fn time_delay_estimation_converges_as_the_delay_shrinks_and_amplifies_noise() {
    let errors: Vec<f64> =
        [4e-3, 2e-3, 1e-3].iter().map(|&l| tde_run(l, false).metrics.rms_error_tail[0]).collect();
    assert!(errors[0] > 1.5 * errors[1] && errors[1] > 1.5 * errors[2], "tail RMS errors {errors:?}");
    let roughness: Vec<f64> =
        [4e-3, 1e-3].iter().map(|&l| tde_run(l, true).metrics.torque_variation[0]).collect();
    let clean = tde_run(1e-3, false).metrics.torque_variation[0];
    assert!(roughness[1] > 2.0 * roughness[0], "torque variation {roughness:?}");
    assert!(roughness[1] > 2.0 * clean, "noise {roughness:?}, clean {clean}");
}

/// Integrates a prepared run with RK4 at its dt and hands (t, system, x) to
/// `visit` before every step.
fn integrate(prepared: Prepared, mut visit: impl FnMut(f64, &System, &[f64])) {
    let Prepared { spec, mut system, .. } = prepared;
    let x0 = system.initial_state(&spec.initial_state.q, &spec.initial_state.qdot);
    let mut x = x0;
    let mut stages = Stages::new(x.len());
    let (dt, steps) = (spec.simulation.dt, spec.simulation.planned_steps());
    for k in 0..steps as u64 {
        let t = k as f64 * dt;
        assert!(system.derivative(t, &x, &mut stages.k1));
        visit(t, &system, &x);
        assert!(rk4(&mut system, t, dt, &mut x, &mut stages));
    }
}

/// V = s^T M s / 2 + a~^T Gamma^-1 a~ / 2 and s^T K_D s at the system's last evaluation.
fn slotine_li_energy(system: &System, x: &[f64], gamma: f64, kd: &[f64]) -> (f64, f64) {
    let n = system.n;
    let ws = &system.ws;
    let s = DVector::from_fn(n, |i, _| {
        let lambda = match &system.controller {
            crate::control::Controller::SlotineLi { lambda, .. } => lambda[i],
            _ => unreachable!(),
        };
        (ws.qdot[i] - ws.reference.qdot[i]) + lambda * (ws.q[i] - ws.reference.q[i])
    });
    let truth = system.plant.arm().parameters();
    let a_hat = system.controller_state(x);
    let mismatch: f64 = a_hat.iter().zip(&truth).map(|(a, b)| (a - b) * (a - b)).sum();
    let kinetic = 0.5 * s.dot(&(&ws.m * &s));
    let dissipation = (0..n).map(|i| kd[i] * s[i] * s[i]).sum();
    (kinetic + 0.5 * mismatch / gamma, dissipation)
}

fn slotine_li(n: usize, gamma: f64, kd: f64) -> ControllerSpec {
    ControllerSpec::SlotineLi(SlotineLiSpec {
        lambda: vec![5.0; n].into(),
        kd: vec![kd; n].into(),
        gamma: vec![gamma].into(),
        initial_parameters: None,
    })
}

/// Without disturbances or friction, V_dot = -s^T K_D s exactly: checked as
/// V(t) - V(0) = -integral of s^T K_D s (to the integrator's accuracy) and V
/// never increasing, on the elbow (closed-form regressor) and on the PUMA 560
/// carrying a payload its model lacks (recursive regressor). A wrong C (not
/// the Christoffel one) would add s^T (Mdot - 2C) s / 2, which is not zero.
#[test]
fn the_slotine_li_lyapunov_function_decreases_at_the_rate_s_kd_s() {
    let mut elbow = SimulationSpec::default();
    elbow.robot.actual = ArmSpec::TwoLinkPlanar(TwoLinkParams::paper_actual());
    elbow.disturbances.clear();
    elbow.simulation.t_end = 4.0;
    elbow.simulation.dt = 2.5e-4;
    elbow.controller = slotine_li(2, 2.0, 10.0);
    let mut puma = crate::presets::find("puma560-ctc").unwrap().spec;
    puma.disturbances.clear();
    puma.simulation.t_end = 2.0;
    puma.simulation.dt = 2.5e-4;
    puma.controller = slotine_li(6, 0.5, 20.0);
    for (name, spec, gamma) in [("elbow", elbow, 2.0), ("PUMA 560", puma, 0.5)] {
        let kd = match &spec.controller {
            ControllerSpec::SlotineLi(s) => s.kd.clone(),
            _ => unreachable!(),
        };
        let dt = spec.simulation.dt;
        let prepared = prepare(&spec, &Limits::default()).unwrap();
        let (mut values, mut dissipated, mut previous_rate) = (Vec::new(), 0.0, None::<f64>);
        integrate(prepared, |_, system, x| {
            let (v, rate) = slotine_li_energy(system, x, gamma, &kd);
            if let Some(p) = previous_rate {
                dissipated += 0.5 * dt * (p + rate);
            }
            previous_rate = Some(rate);
            values.push((v, dissipated));
        });
        let (v0, _) = values[0];
        let (v_end, lost) = *values.last().unwrap();
        assert!(v_end < 0.9 * v0, "{name}: V fell only from {v0:e} to {v_end:e}");
        let balance = (v0 - v_end - lost).abs() / (v0 - v_end);
        assert!(balance < 1e-3, "{name}: V lost {:e} but s^T K_D s integrates to {lost:e}", v0 - v_end);
        for w in values.windows(2) {
            assert!(
                w[1].0 <= w[0].0 * (1.0 + 1e-9) + 1e-15,
                "{name}: V rose from {:e} to {:e}",
                w[0].0,
                w[1].0
            );
        }
    }
}

/// Under persistent excitation (two frequencies per joint) a_hat converges to
/// the plant's parameters.
#[test]
fn slotine_li_parameters_converge_under_persistent_excitation() {
    let mut spec = SimulationSpec::default();
    spec.robot.actual = ArmSpec::TwoLinkPlanar(TwoLinkParams::paper_actual());
    spec.disturbances.clear();
    let joint = |w1: f64, w2: f64| SinusoidSum {
        offset: 0.2,
        components: vec![
            SinusoidComponent { amplitude: 0.8, omega: w1, phase: 0.0 },
            SinusoidComponent { amplitude: 0.5, omega: w2, phase: 0.3 },
        ],
    };
    spec.trajectory = TrajectorySpec::Sinusoids { joints: vec![joint(1.0, 2.7), joint(1.6, 3.9)] };
    spec.initial_state = InitialState { q: vec![0.2, 0.2], qdot: vec![0.0; 2] };
    spec.simulation.t_end = 60.0;
    spec.controller = ControllerSpec::SlotineLi(SlotineLiSpec {
        lambda: vec![5.0; 2].into(),
        kd: vec![20.0; 2].into(),
        gamma: vec![5.0, 5.0, 5.0, 100.0, 100.0].into(),
        initial_parameters: None,
    });
    let result = simulate(&spec, &Limits::default()).unwrap();
    let truth = Arm::from_spec(&spec.robot.actual).parameters();
    let initial = Arm::from_spec(&spec.robot.nominal).parameters();
    // a_hat is recorded as theta_hat, one array per parameter, starting at a_hat(0).
    let recorded = result.series.theta_hat.as_ref().expect("theta_hat recorded for Slotine-Li");
    assert_eq!(recorded.len(), truth.len());
    let final_estimate: Vec<f64> = (0..truth.len()).map(|k| last(&result.series.theta_hat, k)).collect();
    let norms = result.series.w_hat_norm.as_ref().unwrap();
    for (sample, norm) in norms.iter().enumerate() {
        let from_series = recorded.iter().map(|a| a[sample] * a[sample]).sum::<f64>().sqrt();
        assert!((from_series - norm).abs() <= 1e-12 * norm, "sample {sample}: {from_series} vs {norm}");
    }
    for (k, ((a, b), a0)) in final_estimate.iter().zip(&truth).zip(&initial).enumerate() {
        assert_eq!(recorded[k][0], *a0, "parameter {k} starts at the nominal model's");
        let (now, start) = ((a - b).abs() / b.abs(), (a0 - b).abs() / b.abs());
        assert!(now < 0.02 && now < 0.1 * start, "parameter {k}: {a} vs {b} (started {a0})");
    }
}

/// The network learns: with adaptation on, the tail error under the paper's
/// case 3 is well below the same loop with adaptation practically off, and
/// e-modification keeps the weights bounded.
#[test]
fn the_rbf_network_learns_what_the_model_lacks_with_bounded_weights() {
    let run = |rate: f64| {
        let mut spec = crate::presets::find("paper-case-3").unwrap().spec;
        spec.controller = ControllerSpec::RbfNn(RbfNnSpec {
            lambda: vec![5.0; 2].into(),
            kv: vec![50.0; 2].into(),
            centres: 64,
            width: 0.5,
            input_scale: [0.1, 0.5, 3.0, 3.0, 10.0],
            rate,
            kappa: 0.01,
            normalised: true,
            nominal_model: true,
            seed: 0,
        });
        spec.simulation.t_end = 20.0;
        simulate(&spec, &Limits::default()).unwrap()
    };
    let (learning, fixed) = (run(2000.0), run(1e-9));
    for j in 0..2 {
        let (a, b) = (learning.metrics.rms_error_tail[j], fixed.metrics.rms_error_tail[j]);
        assert!(a < 0.25 * b, "joint {j}: tail RMS error {a:e} learning vs {b:e} not");
    }
    let norm = learning.series.w_hat_norm.as_ref().unwrap();
    let half = norm[norm.len() / 2];
    let late = norm[norm.len() / 2..].iter().cloned().fold(0.0, f64::max);
    assert!(half > 0.0 && late < 2.0 * half, "||W_hat|| grew from {half} to {late} in the second half");
}
