//! Baselines, disturbances, trajectories, sampling, saturation and divergence.

use torquelab::sim::RunStatus;
use torquelab::spec::*;

use crate::common::*;

fn with_controller(c: ControllerSpec) -> SimulationSpec {
    let mut spec = preset("paper-case-2");
    spec.controller = c;
    spec.simulation.t_end = 10.0;
    spec
}

#[test]
fn every_baseline_runs_and_pd_with_gravity_beats_plain_pd() {
    let pd = |gravity| {
        ControllerSpec::Pd(PdSpec {
            kp: vec![200.0, 100.0].into(),
            kv: vec![40.0, 20.0].into(),
            gravity_compensation: gravity,
        })
    };
    let plain = run(&with_controller(pd(false)));
    let grav = run(&with_controller(pd(true)));
    assert_eq!(plain.status, RunStatus::Completed);
    assert!(grav.metrics.rms_error_tail[0] < plain.metrics.rms_error_tail[0]);
    let pid = run(&with_controller(ControllerSpec::Pid(PidSpec {
        kp: vec![200.0, 100.0].into(),
        ki: vec![100.0, 50.0].into(),
        kv: vec![40.0, 20.0].into(),
        integral_limit: 0.5,
        gravity_compensation: false,
    })));
    assert_eq!(pid.status, RunStatus::Completed);
    assert!(
        pid.metrics.rms_error_tail[0] < plain.metrics.rms_error_tail[0],
        "integral action removes offset"
    );
}

#[test]
fn pid_integral_is_held_within_its_anti_windup_bound() {
    // A tiny torque limit makes the error persist, so an unclamped integral would grow without bound.
    let mut spec = with_controller(ControllerSpec::Pid(PidSpec {
        kp: vec![10.0, 10.0].into(),
        ki: vec![5.0, 5.0].into(),
        kv: vec![1.0, 1.0].into(),
        integral_limit: 0.3,
        gravity_compensation: false,
    }));
    spec.simulation.torque_limit = Some(vec![5.0, 5.0]);
    let r = run(&spec);
    // tau0 = -Kp e - Ki z - Kv edot, so Ki z = -(tau0 + Kp e + Kv edot).
    for j in 0..2 {
        let (t0, e, ed) = (joint(&r.series.tau0, j), joint(&r.series.e, j), joint(&r.series.edot, j));
        for k in 0..t0.len() {
            let z = -(t0[k] + 10.0 * e[k] + 1.0 * ed[k]) / 5.0;
            assert!(z.abs() <= 0.3 + 1e-3, "integral {z} at sample {k}");
        }
    }
}

#[test]
fn torque_saturation_is_applied() {
    let mut spec = preset("paper-case-2");
    spec.simulation.torque_limit = Some(vec![30.0, 10.0]);
    let r = run(&spec);
    assert!(r.metrics.max_abs_torque[0] <= 30.0 && r.metrics.max_abs_torque[1] <= 10.0);
    let unsat = joint(&r.series.tau0, 0).iter().fold(0.0f64, |a, b| a.max(b.abs()));
    assert!(unsat > 30.0, "the limit must have been active");
}

#[test]
fn zero_order_hold_keeps_the_torque_constant_over_each_control_period() {
    let mut spec = preset("paper-case-3-reproduced");
    spec.simulation.t_end = 2.0;
    spec.simulation.control_period = Some(0.01);
    spec.record.every = 1;
    let r = run(&spec);
    let tau = joint(&r.series.tau, 0);
    for period in tau.chunks(10).take(199) {
        assert!(period.iter().all(|v| *v == period[0]), "torque changed inside a period: {period:?}");
    }
    assert!(tau[0] != tau[10]);
}

#[test]
fn sliding_mode_without_boundary_layer_chatters_and_with_one_does_not() {
    let smc = |phi: f64| {
        let mut spec = preset("paper-case-2");
        spec.simulation.t_end = 10.0;
        spec.controller = ControllerSpec::CtcSmc(CtcSmcSpec {
            kp: vec![8.0, 8.0].into(),
            kv: vec![5.5, 5.5].into(),
            lambda: vec![2.0, 2.0].into(),
            gain: vec![30.0, 30.0].into(),
            boundary_layer: vec![phi, phi].into(),
        });
        run(&spec)
    };
    let (sharp, smooth) = (smc(0.0), smc(0.2));
    let c2 = run(&preset("paper-case-2"));
    for j in 0..2 {
        assert!(sharp.metrics.torque_variation[j] > 5.0 * smooth.metrics.torque_variation[j], "joint {j}");
        assert!(smooth.metrics.rms_error_tail[j] < 0.2 * c2.metrics.rms_error_tail[j]);
    }
}

#[test]
fn noise_is_reproducible_by_seed_and_changes_with_it() {
    let noisy = |seed| {
        let mut spec = preset("paper-case-3-reproduced");
        spec.simulation.t_end = 3.0;
        spec.disturbances.push(DisturbanceSpec::TorqueNoise {
            std: vec![1.0, 0.5],
            sample_period: 0.01,
            seed,
        });
        spec.disturbances.push(DisturbanceSpec::MeasurementNoise {
            q_std: vec![1e-3, 1e-3],
            qdot_std: vec![1e-2, 1e-2],
            sample_period: 0.002,
            seed: seed + 1,
        });
        run(&spec)
    };
    let (a, b, c) = (noisy(1), noisy(1), noisy(2));
    assert_eq!(a.series, b.series);
    assert_eq!(a.metrics, b.metrics);
    assert_ne!(a.series.q, c.series.q);
}

#[test]
fn friction_terms_oppose_motion() {
    for d in [
        DisturbanceSpec::Coulomb { level: vec![2.0, 1.0], sharpness: 100.0 },
        DisturbanceSpec::Stribeck {
            coulomb: vec![2.0, 1.0],
            stiction: vec![3.0, 1.5],
            stribeck_velocity: vec![0.1, 0.1],
            viscous: Some(vec![0.2, 0.1]),
            sharpness: 100.0,
        },
    ] {
        let mut spec = passive([1.0, 0.5], 5.0, 1e-3);
        let free = run(&spec);
        spec.disturbances = vec![d];
        let damped = run(&spec);
        let speed = |r: &torquelab::sim::SimulationResult| {
            joint(&r.series.qdot, 0).iter().map(|v| v.abs()).sum::<f64>()
        };
        assert!(speed(&damped) < speed(&free));
    }
}

fn check_derivatives(trajectory: TrajectorySpec, t_end: f64) {
    let mut spec = preset("paper-case-1");
    spec.trajectory = trajectory;
    spec.simulation.t_end = t_end;
    spec.record.every = 1;
    let r = run(&spec);
    let h = 1e-3;
    for j in 0..2 {
        let (q, v, a) = (joint(&r.series.qd, j), joint(&r.series.qd_dot, j), joint(&r.series.qd_ddot, j));
        for k in 1..q.len() - 1 {
            assert!(((q[k + 1] - q[k - 1]) / (2.0 * h) - v[k]).abs() < 1e-3, "velocity at {k}");
            assert!(((v[k + 1] - v[k - 1]) / (2.0 * h) - a[k]).abs() < 5e-2, "acceleration at {k}");
        }
    }
}

#[test]
fn every_trajectory_has_consistent_analytic_derivatives() {
    check_derivatives(TrajectorySpec::Paper {}, 4.0);
    check_derivatives(
        TrajectorySpec::Sinusoids {
            joints: vec![
                SinusoidSum {
                    offset: 0.2,
                    components: vec![SinusoidComponent { amplitude: 0.5, omega: 2.0, phase: 0.3 }],
                },
                SinusoidSum {
                    offset: 0.0,
                    components: vec![SinusoidComponent { amplitude: 0.1, omega: 7.0, phase: 0.0 }],
                },
            ],
        },
        3.0,
    );
    check_derivatives(
        TrajectorySpec::Quintic { start: vec![0.0, 1.0], goal: vec![1.0, -1.0], duration: 2.0, t0: 0.5 },
        3.0,
    );
    check_derivatives(
        TrajectorySpec::Spline {
            times: vec![0.0, 1.0, 2.5, 3.0],
            points: vec![vec![0.0, 0.0], vec![1.0, 0.5], vec![-0.5, 0.2], vec![0.0, 0.0]],
        },
        3.5,
    );
}

#[test]
fn quintic_and_spline_pass_through_their_points() {
    let mut spec = preset("paper-case-1");
    spec.trajectory = TrajectorySpec::Spline {
        times: vec![0.0, 1.0, 2.0],
        points: vec![vec![0.0, 0.0], vec![1.0, -1.0], vec![0.5, 0.5]],
    };
    spec.simulation.t_end = 3.0;
    spec.record.every = 100;
    let r = run(&spec);
    let qd = |j: usize, t: f64| joint(&r.series.qd, j)[(t * 10.0).round() as usize];
    assert!((qd(0, 1.0) - 1.0).abs() < 1e-12 && (qd(1, 1.0) + 1.0).abs() < 1e-12);
    assert!((qd(0, 2.5) - 0.5).abs() < 1e-12, "held after the last waypoint");
    assert_eq!(joint(&r.series.qd_dot, 0)[25], 0.0);
}

#[test]
fn a_diverging_run_is_reported_with_finite_json() {
    let mut spec = preset("paper-case-2");
    spec.simulation.integrator = IntegratorKind::Euler;
    spec.simulation.dt = 0.05;
    spec.controller = ControllerSpec::Ctc(CtcGains { kp: vec![1e4, 1e4].into(), kv: vec![1e2, 1e2].into() });
    let r = run(&spec);
    assert_eq!(r.status, RunStatus::Diverged);
    let t = r.stopped_at.unwrap();
    assert!(t > 0.0 && t < 20.0);
    assert!(r.message.starts_with("diverged at t = "), "{}", r.message);
    // The cause named is the check that failed: a joint's velocity or position past the bound.
    assert!(r.message.contains("exceeds the divergence limit 10000"), "{}", r.message);
    assert!(r.message.contains("|qdot_") || r.message.contains("|q_"), "{}", r.message);
    // The absolute value is written as one: non-negative, past the bound, with the signed value beside it.
    let magnitude: f64 =
        r.message.split("| = ").nth(1).unwrap().split_whitespace().next().unwrap().parse().unwrap();
    assert!(magnitude > 1e4, "{}", r.message);
    let signed: f64 = r.message.rsplit(" = ").next().unwrap().trim_end_matches(')').parse().unwrap();
    assert_eq!(signed.abs(), magnitude, "{}", r.message);
    // Every number written is finite and none is written as null (serde_json writes a
    // non-finite f64 as null): walked value by value, and counted so the walk cannot pass
    // over an empty result.
    let value = serde_json::to_value(&r).unwrap();
    fn finite_numbers(v: &serde_json::Value, path: &str) -> usize {
        match v {
            serde_json::Value::Null => panic!("null at {path}"),
            serde_json::Value::Array(a) => {
                a.iter().enumerate().map(|(i, x)| finite_numbers(x, &format!("{path}/{i}"))).sum()
            }
            serde_json::Value::Object(o) => {
                o.iter().map(|(k, x)| finite_numbers(x, &format!("{path}/{k}"))).sum()
            }
            serde_json::Value::Number(n) => {
                assert!(n.as_f64().unwrap().is_finite(), "{n} at {path}");
                1
            }
            _ => 0,
        }
    }
    let recorded = finite_numbers(&value["series"], "/series");
    assert!(recorded >= 2 * r.series.t.len(), "{recorded} numbers for {} samples", r.series.t.len());
    let metrics = &value["metrics"];
    for name in torquelab::sim::Metrics::NAMES.iter().filter(|n| **n != "settling_time") {
        assert_eq!(finite_numbers(&metrics[name], name), 2, "{name}: one value per joint");
    }
    assert!(r.series.t.last().unwrap() <= &t);
}

#[test]
fn metrics_match_their_definitions_on_recorded_data() {
    let mut spec = preset("paper-case-2");
    spec.record.every = 1;
    let r = run(&spec);
    let e = joint(&r.series.e, 1);
    let tau = joint(&r.series.tau, 1);
    let h = 1e-3;
    let trap = |f: &dyn Fn(usize) -> f64, from: usize| {
        (from + 1..e.len()).map(|k| 0.5 * (f(k - 1) + f(k)) * h).sum::<f64>()
    };
    let ise = trap(&|k| e[k] * e[k], 0);
    assert!((r.metrics.ise[1] - ise).abs() < 1e-9 * ise);
    assert!((r.metrics.rms_error[1] - (ise / 20.0).sqrt()).abs() < 1e-9);
    let tail = trap(&|k| e[k] * e[k], 15_000);
    assert!((r.metrics.rms_error_tail[1] - (tail / 5.0).sqrt()).abs() < 1e-6);
    let peak = tau.iter().fold(0.0f64, |a, b| a.max(b.abs()));
    assert_eq!(r.metrics.max_abs_torque[1], peak);
    let tv: f64 = tau.windows(2).map(|w| (w[1] - w[0]).abs()).sum::<f64>() / 20.0;
    assert!((r.metrics.torque_variation[1] - tv).abs() < 1e-9 * tv);
    assert_eq!(r.metrics.final_abs_error[1], e.last().unwrap().abs());
    let c1 = run(&preset("paper-case-1"));
    let settle = c1.metrics.settling_time[0].unwrap();
    assert!(settle > 0.5 && settle < 6.0, "{settle}");
    assert_eq!(r.metrics.settling_time[0], None, "case 2 never settles within 0.02 rad");
}

#[test]
fn recording_is_decimated_and_limited_to_the_requested_series() {
    let mut spec = preset("paper-case-3");
    spec.record =
        RecordSpec { every: 100, series: vec![SeriesName::E, SeriesName::WHatNorm], ..RecordSpec::default() };
    let r = run(&spec);
    assert_eq!(r.series.t.len(), 201);
    assert!(r.series.q.is_none() && r.series.tau.is_none());
    assert_eq!(joint(&r.series.e, 0).len(), 201);
    assert_eq!(r.series.w_hat_norm.as_ref().unwrap().len(), 201);
    let csv = torquelab::output::series_csv(&r);
    let mut lines = csv.lines();
    assert_eq!(lines.next().unwrap(), "t,e_1,e_2,w_hat_norm");
    assert_eq!(lines.count(), 201);
}

#[test]
fn robust_modifications_bound_the_weights() {
    let base = {
        let mut s = preset("paper-case-3-reproduced");
        s.record.series = vec![SeriesName::WHatNorm];
        s
    };
    let free = run(&base);
    let peak = |r: &torquelab::sim::SimulationResult| {
        r.series.w_hat_norm.as_ref().unwrap().iter().fold(0.0f64, |a, b| a.max(*b))
    };
    let unbounded = peak(&free);
    assert!(unbounded > 20.0, "{unbounded}");
    let with = |f: &dyn Fn(&mut CtcFuzzySpec)| {
        let mut s = base.clone();
        if let ControllerSpec::CtcFuzzy(c) = &mut s.controller {
            f(c);
        }
        run(&s)
    };
    let projected = with(&|c| c.projection_radius = Some(10.0));
    assert!(peak(&projected) <= 10.0 + 0.05, "projection let ||W|| reach {}", peak(&projected));
    let leaky = with(&|c| c.sigma = Some(1.0));
    assert!(peak(&leaky) < 0.8 * unbounded, "sigma-modification: {} vs {unbounded}", peak(&leaky));
}

#[test]
fn the_gamma_convention_scales_the_adaptation() {
    let mut inverse = preset("paper-case-3");
    inverse.simulation.t_end = 1.0;
    let mut rate = inverse.clone();
    if let ControllerSpec::CtcFuzzy(c) = &mut rate.controller {
        c.gamma_convention = GammaConvention::Rate;
    }
    let (a, b) = (run(&inverse), run(&rate));
    // In the first samples (before the loop reacts) W_hat grows 81 times faster with Gamma = 9 as a rate.
    let (wa, wb) = (a.series.w_hat_norm.as_ref().unwrap()[1], b.series.w_hat_norm.as_ref().unwrap()[1]);
    assert!((wb / wa - 81.0).abs() < 1.0, "ratio {}", wb / wa);
}

/// The nominal inertia diagonal M0_ii(q(0)) of a spec's arm.
fn nominal_inertia(spec: &SimulationSpec) -> (Vec<f64>, f64) {
    use torquelab::model::{Arm, Dynamics};
    let arm = Arm::from_spec(&spec.robot.nominal);
    let n = arm.dof();
    let q = nalgebra::DVector::from_column_slice(&spec.initial_state.q);
    let mut m = nalgebra::DMatrix::zeros(n, n);
    arm.mass_matrix(&mut arm.data(), &q, &mut m);
    let smallest = m.clone().symmetric_eigen().eigenvalues.min();
    ((0..n).map(|i| m[(i, i)]).collect(), smallest)
}

/// The comparison controllers with gains a user would start from on an arm of
/// `n` joints whose nominal inertia diagonal is `inertia`.
fn comparators(inertia: &[f64], smallest: f64) -> Vec<ControllerSpec> {
    let n = inertia.len();
    let v = |x: f64| vec![x; n];
    vec![
        ControllerSpec::CtcNdob(CtcNdobSpec {
            kp: v(25.0).into(),
            kv: v(10.0).into(),
            observer_gain: inertia.iter().map(|m| 20.0 * m).collect(),
        }),
        ControllerSpec::Adrc(AdrcSpec { observer_bandwidth: v(80.0).into(), controller_bandwidth: v(10.0).into() }),
        ControllerSpec::Tde(TdeSpec { kp: v(25.0).into(), kv: v(10.0).into(), m_bar: v(0.5 * smallest).into() }),
        ControllerSpec::SlotineLi(SlotineLiSpec {
            lambda: v(5.0).into(),
            kd: inertia.iter().map(|m| 20.0 * m).collect(),
            gamma: vec![0.5].into(),
            initial_parameters: None,
        }),
        ControllerSpec::RbfNn(
            serde_json::from_value(serde_json::json!({"lambda": v(5.0), "kv": inertia.iter().map(|m| 20.0 * m).collect::<Vec<_>>()}))
                .unwrap(),
        ),
    ]
}

/// Every comparison controller runs on the PUMA 560 and the Panda carrying a
/// payload and friction their models lack (the library presets) and completes;
/// on the PUMA each beats CTC alone (worst tail RMS error below half of CTC's),
/// on the Panda the two that use the whole model (Slotine-Li, RBF) do. Gains:
/// what a user would start from, scaled by the nominal inertia at q(0); TDE's
/// M_bar is half the smallest eigenvalue of M0(q(0)), inside its stability condition
/// ||I - M^-1 M_bar|| < 1 there.
#[test]
fn every_comparison_controller_tracks_on_the_puma_560_and_the_panda() {
    for name in ["puma560-ctc", "panda-ctc-fuzzy"] {
        let mut base = preset(name);
        base.simulation.t_end = 5.0;
        base.simulation.control_period = Some(base.simulation.dt);
        let (inertia, smallest) = nominal_inertia(&base);
        let n = inertia.len();
        let mut ctc = base.clone();
        ctc.controller = ControllerSpec::Ctc(CtcGains {
            kp: vec![25.0; inertia.len()].into(),
            kv: vec![10.0; inertia.len()].into(),
        });
        let reference = run(&ctc).metrics.rms_error_tail;
        for controller in comparators(&inertia, smallest) {
            let mut spec = base.clone();
            let kind = serde_json::to_value(&controller).unwrap()["type"].as_str().unwrap().to_string();
            spec.controller = controller;
            let result = run(&spec);
            assert_eq!(result.status, RunStatus::Completed, "{name} {kind}: {}", result.message);
            let worst = result.metrics.rms_error_tail.iter().cloned().fold(0.0, f64::max);
            let worst_ctc = reference.iter().cloned().fold(0.0, f64::max);
            eprintln!("{name} {kind}: worst tail RMS {worst:e} (CTC {worst_ctc:e})");
            assert!(worst.is_finite(), "{name} {kind}");
            // Each records its own estimates: ADRC its observer states per joint,
            // Slotine-Li a_hat per model parameter (11 per link), starting at the model's.
            let samples = result.series.t.len();
            let adrc = matches!(spec.controller, ControllerSpec::Adrc(_));
            assert_eq!(
                result.series.q_hat.as_ref().map(|c| (c.len(), c[0].len())),
                adrc.then_some((n, samples))
            );
            assert_eq!(result.series.qdot_hat.is_some(), adrc, "{name} {kind}");
            let slotine_li = matches!(spec.controller, ControllerSpec::SlotineLi(_));
            if slotine_li {
                let a_hat = result.series.theta_hat.as_ref().unwrap();
                let model = torquelab::model::Arm::from_spec(&spec.robot.nominal).parameters();
                assert_eq!(a_hat.len(), model.len(), "{name}");
                assert_eq!(model.len(), n * 11, "{name}");
                assert!(a_hat.iter().zip(&model).all(|(a, m)| a[0] == *m && a.len() == samples));
                assert!(a_hat.iter().any(|a| a.last() != a.first()), "{name}: a_hat adapts");
            } else {
                assert!(result.series.theta_hat.is_none(), "{name} {kind}");
            }
            // Per-joint observers and a constant M_bar ignore the coupling of the Panda's light
            // wrist (M0_77 = 0.005 kg m^2 against 0.5 N m s/rad of friction): there they are not
            // expected to beat CTC, and the league shows by how much they lose.
            let decoupled = matches!(
                spec.controller,
                ControllerSpec::Adrc(_) | ControllerSpec::Tde(_) | ControllerSpec::CtcNdob(_)
            );
            if name.starts_with("puma") || !decoupled {
                assert!(
                    worst < 0.5 * worst_ctc,
                    "{name} {kind}: worst tail RMS error {worst:e} rad, CTC {worst_ctc:e}"
                );
            }
        }
    }
}

#[test]
fn comparison_controllers_name_every_wrong_setting_at_once() {
    let mut spec = preset("paper-case-2");
    spec.controller = ControllerSpec::Tde(TdeSpec {
        kp: vec![1.0, -1.0].into(),
        kv: vec![1.0].into(),
        m_bar: vec![0.0, 1.0].into(),
    });
    let pointers = problem_pointers(&spec);
    for want in ["/controller/kp/1", "/controller/kv", "/controller/m_bar/0", "/simulation/control_period"] {
        assert!(pointers.iter().any(|p| p == want), "missing {want} in {pointers:?}");
    }
    spec.controller = ControllerSpec::SlotineLi(SlotineLiSpec {
        lambda: vec![1.0, 1.0].into(),
        kd: vec![1.0, f64::NAN].into(),
        gamma: vec![1.0, 2.0].into(),
        initial_parameters: Some(vec![0.0; 3]),
    });
    let pointers = problem_pointers(&spec);
    for want in ["/controller/kd/1", "/controller/gamma", "/controller/initial_parameters"] {
        assert!(pointers.iter().any(|p| p == want), "missing {want} in {pointers:?}");
    }
    spec.controller = serde_json::from_value(serde_json::json!({
        "type": "rbf_nn", "lambda": [1, 1], "kv": [1, 1], "centres": 0, "width": -1, "input_scale": [1, 1, 0, 1, 1], "kappa": -0.1
    }))
    .unwrap();
    let pointers = problem_pointers(&spec);
    for want in ["/controller/centres", "/controller/width", "/controller/input_scale/2", "/controller/kappa"]
    {
        assert!(pointers.iter().any(|p| p == want), "missing {want} in {pointers:?}");
    }
    spec.controller = ControllerSpec::Adrc(AdrcSpec {
        observer_bandwidth: vec![0.0, 1.0].into(),
        controller_bandwidth: vec![1e12, 1.0].into(),
    });
    let pointers = problem_pointers(&spec);
    for want in ["/controller/observer_bandwidth/0", "/controller/controller_bandwidth/0"] {
        assert!(pointers.iter().any(|p| p == want), "missing {want} in {pointers:?}");
    }
}

fn problem_pointers(spec: &SimulationSpec) -> Vec<String> {
    spec.validate(&Limits::default()).unwrap_err().into_iter().map(|p| p.pointer).collect()
}
