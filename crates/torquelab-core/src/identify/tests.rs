//! Identification on logs made from a known arm: the truth is the arm's own parameters.

use nalgebra::DVector;

use super::*;
use crate::model::{Arm, Dynamics};

/// A log of `arm` following a sum of sines per joint (distinct frequencies), with the
/// torques of its own inverse dynamics (friction included), `noise` added to each torque.
pub(crate) fn sine_log(arm: &ArmSpec, samples: usize, dt: f64, noise: &[f64], seed: u64, phase: f64) -> Log {
    let t: Vec<f64> = (0..samples).map(|k| k as f64 * dt).collect();
    let motion = |t: f64, q: &mut [f64], qd: &mut [f64], qdd: &mut [f64]| {
        for j in 0..q.len() {
            (q[j], qd[j], qdd[j]) = (0.0, 0.0, 0.0);
            for h in 1..=3 {
                let w = 0.7 * (1.0 + 0.37 * j as f64) * h as f64;
                let a = 0.6 / h as f64;
                let arg = w * t + phase + 1.3 * (j * h) as f64;
                q[j] += a * arg.sin();
                qd[j] += a * w * arg.cos();
                qdd[j] -= a * w * w * arg.sin();
            }
        }
    };
    inverse_dynamics_log(arm, &t, motion, noise, seed).unwrap()
}

fn puma() -> ArmSpec {
    let mut arm = crate::library::find("puma560").unwrap().arm;
    // Friction of every kind on every joint, so that each column is exercised.
    if let ArmSpec::Serial(s) = &mut arm {
        for (j, l) in s.links.iter_mut().enumerate() {
            l.viscous_friction = 1e-3 * (j + 1) as f64;
            l.coulomb_friction = [0.2 + 0.01 * j as f64, -0.25 - 0.01 * j as f64];
        }
    }
    arm
}

/// The arm with every link's mass and inertia changed (a different robot of the same kinematics).
fn perturbed(arm: &ArmSpec) -> ArmSpec {
    let mut arm = arm.clone();
    if let ArmSpec::Serial(s) = &mut arm {
        for (j, l) in s.links.iter_mut().enumerate() {
            l.mass *= 1.0 + 0.1 * (j as f64 - 2.0);
            l.com[0] += 0.01;
            l.inertia[2] *= 1.2;
        }
    }
    arm
}

#[test]
fn the_puma_560_s_base_parameters_count_and_name_their_terms() {
    let model = Parameterisation::of(&puma()).unwrap();
    let base = BaseParameters::of(&model).unwrap();
    // 6 x 14 parameters; the regrouped ones folded or without effect.
    assert!(base.count() < model.count());
    // Joint 1 turns about gravity: its link's mass and first moments act on nothing.
    let names = model.names();
    let without: Vec<&str> = base.without_effect.iter().map(|&c| names[c].as_str()).collect();
    // (Its DH frame has joint 1's axis along y: Iyy_1 is the one moment that acts.)
    for p in ["m_1", "mx_1", "my_1", "mz_1", "Ixx_1", "Ixy_1", "Ixz_1", "Iyz_1", "Izz_1"] {
        assert!(without.contains(&p), "{p} should have no effect: {without:?}");
    }
    // Every friction parameter is its own base parameter.
    for j in 1..=6 {
        for f in ["Fv", "Fc+", "Fc-"] {
            assert!(base.names.contains(&format!("{f}_{j}")), "{f}_{j} in {:?}", base.names);
        }
    }
    // Iyy_1 gathers what turns about joint 1 at rest: among others the rotor inertia Ia_1.
    let about_axis = base.names.iter().find(|n| n.starts_with("Iyy_1")).unwrap();
    assert!(about_axis.contains("Ia_1"), "{about_axis}");
    // The regrouping's coefficients are the arm's lengths and their squares, not large numbers.
    for name in &base.names {
        for word in name.split(' ') {
            if let Ok(k) = word.parse::<f64>() {
                assert!(k.abs() <= 2.0, "{name}");
            }
        }
    }
}

#[test]
fn noise_free_logs_recover_the_base_parameters_to_round_off() {
    let truth = perturbed(&puma());
    let log = sine_log(&truth, 2000, 0.01, &[0.0; 6], 1, 0.0);
    // The given arm is the library's: identification must find the truth's base values.
    let id = identify(&puma(), &log, None, &Settings::default()).unwrap();
    let want = base_values(&truth).unwrap();
    for (i, b) in id.base_parameters.iter().enumerate() {
        let scale = want[i].abs().max(1e-3);
        assert!(
            (b.estimate - want[i]).abs() <= 1e-8 * scale,
            "{}: {} against {}",
            b.name,
            b.estimate,
            want[i]
        );
    }
    // The identified arm predicts the log's torques.
    let Arm::Serial(chain) = Arm::from_spec(&id.arm) else { unreachable!() };
    let mut data = chain.data();
    let mut tau = DVector::zeros(6);
    for k in (0..log.len()).step_by(37) {
        let at = |s: &Vec<Vec<f64>>| DVector::from_iterator(6, s.iter().map(|x| x[k]));
        chain.inverse_dynamics(
            &mut data,
            &at(&log.q),
            &at(log.qdot.as_ref().unwrap()),
            &at(log.qddot.as_ref().unwrap()),
            &mut tau,
        );
        for j in 0..6 {
            let scale = log.tau[j][k].abs().max(1.0);
            assert!(
                (tau[j] - log.tau[j][k]).abs() <= 1e-9 * scale,
                "sample {k} joint {j}: {} against {}",
                tau[j],
                log.tau[j][k]
            );
        }
    }
}

#[test]
fn a_log_with_positions_alone_is_filtered_and_differentiated() {
    let truth = perturbed(&puma());
    let mut log = sine_log(&truth, 6000, 0.002, &[0.0; 6], 1, 0.0);
    (log.qdot, log.qddot) = (None, None);
    let id = identify(&puma(), &log, None, &Settings { cutoff_hz: 5.0, ..Settings::default() }).unwrap();
    assert_eq!(id.cutoff_hz, Some(5.0));
    assert!(id.trimmed > 0);
    // The filter's error (the sines' highest harmonic, 0.47 Hz, passes at 1 - 1e-6) and the
    // differences' (h^2 terms) leave the well-excited parameters within a percent.
    let want = base_values(&truth).unwrap();
    let mut close = 0;
    for (i, b) in id.base_parameters.iter().enumerate() {
        if b.relative_std_percent.is_finite() && (b.estimate - want[i]).abs() <= 0.01 * want[i].abs() {
            close += 1;
        }
    }
    assert!(close * 2 > id.base_parameters.len(), "{close} of {} within 1%", id.base_parameters.len());
    let torque = id.residual_rms.iter().fold(0.0, |m: f64, v| m.max(*v));
    assert!(torque < 0.05, "residual {torque} N m");
}

#[test]
fn the_intervals_cover_the_truth_about_as_often_as_they_say() {
    let truth = perturbed(&puma());
    let noise = [0.5, 0.8, 0.3, 0.05, 0.05, 0.02];
    let want = base_values(&truth).unwrap();
    let (mut inside, mut total) = (0, 0);
    for seed in 0..50 {
        let log = sine_log(&truth, 1500, 0.01, &noise, seed, 0.0);
        let id = identify(&puma(), &log, None, &Settings::default()).unwrap();
        for (i, b) in id.base_parameters.iter().enumerate() {
            total += 1;
            if (b.estimate - want[i]).abs() <= 1.96 * b.std {
                inside += 1;
            }
        }
    }
    let coverage = inside as f64 / total as f64;
    assert!((0.90..=0.99).contains(&coverage), "95% intervals covered the truth {coverage} of the time");
}

#[test]
fn a_held_out_log_is_predicted_to_its_noise() {
    let truth = perturbed(&puma());
    let noise = [0.5, 0.8, 0.3, 0.05, 0.05, 0.02];
    let log = sine_log(&truth, 3000, 0.01, &noise, 7, 0.0);
    let held = sine_log(&truth, 3000, 0.01, &noise, 8, 2.1);
    let id = identify(&puma(), &log, Some(&held), &Settings::default()).unwrap();
    for (j, rms) in id.held_out_residual_rms.unwrap().iter().enumerate() {
        assert!(*rms <= 1.2 * noise[j], "joint {}: {rms} against noise {}", j + 1, noise[j]);
        assert!(
            (id.noise_std[j] / noise[j] - 1.0).abs() < 0.1,
            "joint {}: noise {} estimated {}",
            j + 1,
            noise[j],
            id.noise_std[j]
        );
    }
}

#[test]
fn a_log_that_never_moves_a_joint_names_what_it_cannot_identify() {
    let truth = puma();
    let mut log = sine_log(&truth, 800, 0.01, &[0.0; 6], 1, 0.0);
    // Joint 6 held still: its link's inertia about its axis and its friction are not excited.
    for k in 0..log.len() {
        log.q[5][k] = 0.0;
        log.qdot.as_mut().unwrap()[5][k] = 0.0;
        log.qddot.as_mut().unwrap()[5][k] = 0.0;
    }
    let problems = identify(&truth, &log, None, &Settings::default()).unwrap_err();
    let Place::Parameters { names } = &problems[0].place else { panic!("{problems:?}") };
    assert!(names.iter().any(|n| n.contains("_6")), "{names:?}");
}

#[test]
fn bad_logs_name_the_column_or_row() {
    let columns = |names: &[&str], rows: usize| -> Vec<(String, Vec<f64>)> {
        names.iter().map(|n| (n.to_string(), (0..rows).map(|k| k as f64 * 0.01).collect())).collect()
    };
    // A misnamed column: the closest name is shown.
    let e = Log::from_columns(columns(&["t", "q_1", "q_2", "tau_1", "tau2"], 10), 2).unwrap_err();
    assert!(
        e.iter().any(|p| p.to_string() == "column tau_2 is missing (there is a column \"tau2\")"),
        "{e:?}"
    );
    // A joint the arm does not have.
    let e = Log::from_columns(columns(&["t", "q_1", "q_2", "q_3", "tau_1", "tau_2"], 10), 2).unwrap_err();
    assert!(e.iter().any(|p| p.pointer("/log") == "/log/q_3"), "{e:?}");
    // NaN and time that does not increase, by row.
    let mut c = columns(&["t", "q_1", "tau_1"], 10);
    c[1].1[4] = f64::NAN;
    c[0].1[7] = c[0].1[6];
    let e = Log::from_columns(c, 1).unwrap_err();
    assert!(e.iter().any(|p| p.pointer("/log") == "/log/q_1/4"), "{e:?}");
    assert!(e.iter().any(|p| p.pointer("/log") == "/log/t/7"), "{e:?}");
    // Velocities for some joints only.
    let e = Log::from_columns(columns(&["t", "q_1", "q_2", "qdot_1", "tau_1", "tau_2"], 10), 2).unwrap_err();
    assert!(e.iter().any(|p| p.pointer("/log") == "/log/qdot_2"), "{e:?}");
}

#[test]
fn the_elbow_is_refused_with_the_reason() {
    let arm = crate::library::find("paper-elbow").unwrap().arm;
    let log = Log {
        t: vec![0.0, 1.0, 2.0],
        q: vec![vec![0.0; 3]; 2],
        qdot: None,
        qddot: None,
        tau: vec![vec![0.0; 3]; 2],
    };
    let e = identify(&arm, &log, None, &Settings::default()).unwrap_err();
    assert_eq!(e[0].place, Place::Arm);
}

#[test]
fn the_covariance_becomes_a_correlated_uncertainty_block_a_monte_carlo_study_draws() {
    let truth = perturbed(&puma());
    let noise = [0.5, 0.8, 0.3, 0.05, 0.05, 0.02];
    let log = sine_log(&truth, 1500, 0.01, &noise, 11, 0.0);
    let id = identify(&puma(), &log, None, &Settings::default()).unwrap();
    assert!(id.uncertainty.len() >= 18, "{} quantities", id.uncertainty.len());
    assert!(crate::sweep::distribution_problems(&id.uncertainty).is_empty());
    // A friction parameter is its own base parameter: its variance is the fit's, in the DH
    // row's units (at the motor: / G^2 for viscous friction).
    let ArmSpec::Serial(arm) = &id.arm else { unreachable!() };
    let g = arm.links[1].gear_ratio;
    let b = id.base_parameters.iter().position(|b| b.name == "Fv_2").unwrap();
    let member =
        id.uncertainty.iter().find(|p| p.pointer == "/robot/actual/links/1/viscous_friction").unwrap();
    let crate::sweep::Distribution::CorrelatedNormal { mean, covariance, .. } = &member.distribution else {
        unreachable!()
    };
    let row = id.uncertainty.iter().position(|p| p.pointer == member.pointer).unwrap();
    let want = id.covariance[b][b] / g.powi(4);
    assert!((covariance[row] - want).abs() <= 1e-9 * want, "{} against {want}", covariance[row]);
    assert!((mean - arm.links[1].viscous_friction).abs() <= 1e-12 * mean.abs());
    // A Monte Carlo study of the identified arm with it expands into valid runs.
    let mut base = crate::spec::SimulationSpec::default();
    base.robot.nominal = id.arm.clone();
    base.robot.actual = id.arm.clone();
    base.initial_state.q = vec![0.0; 6];
    base.initial_state.qdot = vec![0.0; 6];
    base.trajectory = crate::spec::TrajectorySpec::Constant { position: vec![0.0; 6] };
    base.controller = crate::spec::ControllerSpec::Ctc(crate::spec::CtcGains {
        kp: vec![25.0; 6].into(),
        kv: vec![10.0; 6].into(),
    });
    base.simulation.t_end = 0.01;
    let mc = crate::sweep::MonteCarloSpec {
        base,
        samples: 8,
        seed: 1,
        parameters: id.uncertainty.clone(),
        name: None,
        labels: Default::default(),
        keep_series: None,
    };
    let runs = crate::sweep::monte_carlo_runs(&mc, 100).unwrap();
    assert_eq!(runs.len(), 8);
}

/// (b - c)^T Sigma^-1 (b - c) with Sigma the identification's covariance.
fn chi_square(id: &Identification, b: &[f64], c: &[f64]) -> f64 {
    let r = b.len();
    let sigma = nalgebra::DMatrix::from_fn(r, r, |i, k| id.covariance[i][k]);
    let d = DVector::from_iterator(r, b.iter().zip(c).map(|(x, y)| x - y));
    (d.transpose() * sigma.cholesky().unwrap().solve(&d))[0]
}

#[test]
fn where_least_squares_is_not_physical_the_consistent_estimate_is_and_fits_nearly_as_well() {
    let truth = perturbed(&puma());
    let noise = [0.5, 0.8, 0.3, 0.05, 0.05, 0.02];
    // A short noisy log: the least-squares wrist parameters fall outside every physical arm.
    let log = sine_log(&truth, 300, 0.01, &noise, 0, 0.0);
    let held = sine_log(&truth, 1500, 0.01, &noise, 1, 2.1);
    let id = identify(&puma(), &log, Some(&held), &Settings::default()).unwrap();
    assert!(id.not_physical.is_some(), "the least-squares estimate should not be physical here");
    let consistent = id.consistent_estimate.as_ref().expect("a consistent estimate");
    // The arm written is physical, link by link, and has the consistent estimate's base values.
    let Arm::Serial(chain) = Arm::from_spec(&id.arm) else { unreachable!() };
    assert!(link_checks(&chain).iter().all(|l| l.physical), "{:?}", link_checks(&chain));
    let written = base_values(&id.arm).unwrap();
    for (w, c) in written.iter().zip(&consistent.base_values) {
        assert!((w - c).abs() <= 1e-9 * c.abs().max(1e-3), "{w} against {c}");
    }
    // Its residual is within 5% of the unconstrained fit's, joint by joint, on both logs.
    let held_ls = id.held_out_residual_rms.as_ref().unwrap();
    let held_c = consistent.held_out_residual_rms.as_ref().unwrap();
    for j in 0..6 {
        let (c, ls) = (consistent.residual_rms[j], id.residual_rms[j]);
        assert!(c <= 1.05 * ls, "joint {}: {c} against least squares' {ls}", j + 1);
    }
    // On the held-out log it predicts better overall (each joint's squares over its noise's).
    let normalised = |rms: &[f64]| rms.iter().zip(&noise).map(|(e, s)| (e / s).powi(2)).sum::<f64>();
    assert!(normalised(held_c) <= normalised(held_ls), "{held_c:?} against least squares' {held_ls:?}");
    // The best physical fit: the true arm (physical) fits this log no better.
    let estimate: Vec<f64> = id.base_parameters.iter().map(|b| b.estimate).collect();
    let want = base_values(&truth).unwrap();
    let truth_growth = chi_square(&id, &estimate, want.as_slice());
    let growth = chi_square(&id, &estimate, &consistent.base_values);
    assert!((growth - consistent.added_squares).abs() <= 1e-6 * growth.max(1.0));
    assert!(growth <= truth_growth, "{growth} against the truth's {truth_growth}");
}

#[test]
fn where_least_squares_is_physical_the_consistent_estimate_is_least_squares() {
    // The solver's check: where a physical arm has the least-squares base parameters (a long
    // log with little noise), the best physical fit is the least-squares one.
    let truth = perturbed(&puma());
    let noise = [5e-3, 8e-3, 3e-3, 5e-4, 5e-4, 2e-4];
    let model = Parameterisation::of(&puma()).unwrap();
    let base = BaseParameters::of(&model).unwrap();
    for seed in 0..4 {
        let log = sine_log(&truth, 3000, 0.01, &noise, seed, 0.0);
        let data = filter::prepare(&log, 10.0, 0.01).unwrap();
        let fit = estimate::fit(&model, &base, &data).unwrap();
        let exact = physical::consistent(&model, &base, &fit.theta, &model.values());
        assert!(exact.is_ok(), "seed {seed}: a physical arm has these base parameters");
        let found = constrained::estimate(&model, &base, &fit, &model.values()).unwrap();
        // In units of the noise's variance: the same fit.
        assert!(found.added_squares < 1e-6, "seed {seed}: {}", found.added_squares);
        assert!(physical::physical(&model, &DVector::from_column_slice(&found.theta)));
    }
}
