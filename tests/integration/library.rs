//! The model library against the numbers its sources publish, and the
//! library arms as URDF, as rigid bodies, and under the controllers.

use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};

use nalgebra::{DMatrix, DVector};
use torquelab::library;
use torquelab::model::ModelData;
use torquelab::model::{Arm, Dynamics, SerialChain, chain_from_urdf};
use torquelab::spec::*;

use crate::common::*;
use crate::serial::{assert_energy_conserved, check_rigid_body_model};

fn serial(name: &str) -> SerialArmSpec {
    match library::find(name).expect("library model").arm {
        ArmSpec::Serial(s) => s,
        other => panic!("{name} is not a DH arm: {other:?}"),
    }
}

/// The arm without friction (and, if asked, without motor inertia).
fn rigid(mut s: SerialArmSpec, keep_motors: bool) -> SerialArmSpec {
    for l in &mut s.links {
        l.viscous_friction = 0.0;
        l.coulomb_friction = [0.0; 2];
        if !keep_motors {
            l.motor_inertia = 0.0;
        }
    }
    s
}

fn vector(v: &[f64]) -> DVector<f64> {
    DVector::from_column_slice(v)
}

fn assert_close(what: &str, got: &DVector<f64>, want: &[f64], tolerance: f64) {
    let worst = got.iter().zip(want).map(|(g, w)| (g - w).abs()).fold(0.0, f64::max);
    assert!(worst < tolerance, "{what}: got {:?}, published {want:?}", got.as_slice());
}

/// Reference values published with the parameters: the Robotics Toolbox for
/// Python's tests (tests/test_DHRobot.py, "numbers come from MATLAB", four
/// decimals) at qn = [0, pi/4, pi, 0, pi/4, 0], and the MATLAB toolbox's tests
/// (unit_test/SerialLinkTest.m) at two configurations with q4 = 1.
#[test]
fn the_puma_560_gives_the_gravity_torques_and_inertia_published_with_its_parameters() {
    let puma = Arm::Serial(Box::new(SerialChain::new(&serial("puma560"))));
    let mut g = DVector::zeros(6);
    for (q, published) in [
        ([0.0, FRAC_PI_4, PI, 0.0, FRAC_PI_4, 0.0], [0.0, 31.6399, 6.0351, 0.0, 0.0283, 0.0]),
        ([0.0, FRAC_PI_4, -PI, 1.0, FRAC_PI_4, 0.0], [0.0, 31.6334, 6.0286, -0.0119, 0.0218, 0.0]),
        ([0.0, FRAC_PI_2, -PI, 1.0, FRAC_PI_2, 0.0], [0.0, 7.7198, 8.7439, -0.0238, 0.0, 0.0]),
    ] {
        puma.gravity(&mut ModelData::default(), &vector(&q), &mut g);
        assert_close(&format!("G at {q:?}"), &g, &published, 1.5e-4);
    }
    let qn = vector(&[0.0, FRAC_PI_4, PI, 0.0, FRAC_PI_4, 0.0]);
    let mut m = DMatrix::zeros(6, 6);
    puma.mass_matrix(&mut ModelData::default(), &qn, &mut m);
    let published = [
        [3.6594, -0.4044, 0.1006, -0.0025, 0.0000, -0.0000],
        [-0.4044, 4.4137, 0.3509, 0.0000, 0.0024, 0.0000],
        [0.1006, 0.3509, 0.9378, 0.0000, 0.0015, 0.0000],
        [-0.0025, 0.0000, 0.0000, 0.1925, 0.0000, 0.0000],
        [0.0000, 0.0024, 0.0015, 0.0000, 0.1713, 0.0000],
        [-0.0000, 0.0000, 0.0000, 0.0000, 0.0000, 0.1941],
    ];
    for (i, row) in published.iter().enumerate() {
        assert_close(&format!("M(qn) row {i}"), &m.row(i).transpose(), row, 1.5e-4);
    }
    // Inverse dynamics with friction (qdot = 1, qddot = 0), and without gravity (qdot = qddot = 1).
    let (ones, zeros) = (DVector::from_element(6, 1.0), DVector::zeros(6));
    let mut tau = DVector::zeros(6);
    puma.bias(&mut ModelData::default(), &qn, &ones, &mut tau);
    assert_close("rne(qn, 1, 0)", &tau, &[29.1421, 56.5044, 16.3528, 1.26448, 1.12392, 0.519648], 1.5e-4);
    let mut weightless = serial("puma560");
    weightless.gravity = [0.0; 3];
    SerialChain::new(&weightless).inverse_dynamics(&mut ModelData::default(), &qn, &ones, &ones, &mut tau);
    assert_close(
        "rne(qn, 1, 1), g = 0",
        &tau,
        &[32.4952, 29.2271, 11.7085, 1.45452, 1.27086, 0.713781],
        1.5e-4,
    );
    puma.friction(&zeros, &mut tau);
    assert_eq!(tau, zeros, "no friction at rest");
}

/// Two models of one arm agree in M (1e-12) and H (1e-11) at 20 spread-out states.
fn assert_same_dynamics(a: &SerialChain, b: &SerialChain) {
    let n = a.dof();
    let (mut m1, mut m2) = (DMatrix::zeros(n, n), DMatrix::zeros(n, n));
    let (mut h1, mut h2) = (DVector::zeros(n), DVector::zeros(n));
    for k in 0..20 {
        let q = DVector::from_fn(n, |i, _| ((k * 7 + i * 3) as f64 * 0.37).sin() * 2.0);
        let v = DVector::from_fn(n, |i, _| ((k * 5 + i) as f64 * 0.91).cos() * 1.5);
        a.mass_matrix(&mut ModelData::default(), &q, &mut m1);
        b.mass_matrix(&mut ModelData::default(), &q, &mut m2);
        assert!((&m1 - &m2).amax() < 1e-12, "M differs at {q}: {}", &m1 - &m2);
        a.bias(&mut ModelData::default(), &q, &v, &mut h1);
        b.bias(&mut ModelData::default(), &q, &v, &mut h2);
        assert!((&h1 - &h2).amax() < 1e-11, "H differs at {q}: {}", &h1 - &h2);
    }
}

/// The library's Panda (modified DH, typed in from Gaz et al.) against the real
/// Panda URDF under `../shared/models/` (franka_description's inertials, which
/// are the same identified parameters), with the hand and fingers cut off after
/// the flange: two independent kinematic descriptions must give one model.
#[test]
fn the_panda_from_its_dh_table_equals_the_shared_urdf_without_its_hand() {
    let mut robot = urdf_rs::read_from_string(&crate::serial::shared_model("panda.urdf")).expect("URDF");
    let arm_link = |name: &str| (0..=8).any(|i| name == format!("panda_link{i}"));
    robot.links.retain(|l| arm_link(&l.name));
    robot.joints.retain(|j| arm_link(&j.parent.link) && arm_link(&j.child.link));
    assert_eq!(robot.joints.len(), 8, "panda_joint1..7 and the flange");
    let urdf =
        chain_from_urdf(&urdf_rs::write_to_string(&robot).unwrap(), &Default::default(), [0.0, 0.0, -9.81])
            .expect("arm-only URDF");
    // The URDF gives each arm joint <dynamics damping="0.003">.
    let mut panda = serial("panda");
    for l in &mut panda.links {
        l.viscous_friction = 0.003;
    }
    assert_same_dynamics(&SerialChain::new(&panda), &urdf);
}

/// A passive run of `arm` from `q0` with every joint moving at 0.3 rad/s.
fn passive_from(arm: ArmSpec, q0: Vec<f64>) -> SimulationSpec {
    let n = q0.len();
    let mut spec = passive([0.0; 2], 1.0, 2.5e-4);
    spec.robot = RobotSpec { nominal: arm.clone(), actual: arm, payload: None, variations: Vec::new() };
    spec.disturbances.clear();
    spec.initial_state = InitialState { q: q0.clone(), qdot: vec![0.3; n] };
    spec.trajectory = TrajectorySpec::Constant { position: q0 };
    spec.controller = ControllerSpec::Pd(PdSpec {
        kp: vec![0.0; n].into(),
        kv: vec![0.0; n].into(),
        gravity_compensation: false,
    });
    spec
}

#[test]
fn every_library_arm_and_shared_urdf_is_a_consistent_rigid_body_that_conserves_energy() {
    for name in ["puma560", "stanford-arm", "panda"] {
        let arm = rigid(serial(name), true);
        check_rigid_body_model(&SerialChain::new(&arm));
        assert_energy_conserved(&passive_from(ArmSpec::Serial(arm), library::find(name).unwrap().home), 1e-7);
    }
    // The shared URDFs (their rigid-body checks are in serial.rs), with the
    // Panda's joint damping set to zero so that energy is conserved.
    let panda = crate::serial::shared_model("panda.urdf").replace("damping=\"0.003\"", "damping=\"0\"");
    let fingers = [("panda_finger_joint1".to_string(), 0.02), ("panda_finger_joint2".to_string(), 0.02)];
    for (urdf, locked_joints, q0) in [
        (
            crate::serial::shared_model("ur5_robot.urdf"),
            Default::default(),
            vec![0.1, -1.0, 1.2, -0.5, 0.4, 0.2],
        ),
        (panda, fingers.into(), vec![0.0, -0.3, 0.0, -2.2, 0.0, 2.0, FRAC_PI_4]),
    ] {
        let arm = ArmSpec::Urdf(UrdfArmSpec { urdf, locked_joints, gravity: [0.0, 0.0, -9.81] });
        assert_energy_conserved(&passive_from(arm, q0), 1e-7);
    }
}

/// A standard-DH table written as URDF: joint i turns about z of frame i-1, and
/// a fixed joint carries Tz(d) Tx(a) Rx(alpha) to link frame i, where the
/// inertial is. Viscous friction becomes `<dynamics damping>`.
fn standard_dh_as_urdf(s: &SerialArmSpec) -> String {
    let mut out = String::from("<robot name=\"from_dh\">\n<link name=\"frame0\"/>\n");
    for (i, l) in s.links.iter().enumerate() {
        let (c, t) = (l.com, l.inertia);
        let damping = l.gear_ratio * l.gear_ratio * l.viscous_friction;
        out += &format!(
            "<link name=\"moving{i}\"/>\n\
             <joint name=\"j{i}\" type=\"revolute\"><parent link=\"frame{i}\"/><child link=\"moving{i}\"/>\
             <origin xyz=\"0 0 0\" rpy=\"0 0 {theta}\"/><axis xyz=\"0 0 1\"/>\
             <limit lower=\"-10\" upper=\"10\" effort=\"1\" velocity=\"1\"/><dynamics damping=\"{damping}\"/></joint>\n\
             <link name=\"frame{next}\"><inertial><origin xyz=\"{} {} {}\"/><mass value=\"{}\"/>\
             <inertia ixx=\"{}\" iyy=\"{}\" izz=\"{}\" ixy=\"{}\" ixz=\"{}\" iyz=\"{}\"/></inertial></link>\n\
             <joint name=\"fixed{i}\" type=\"fixed\"><parent link=\"moving{i}\"/><child link=\"frame{next}\"/>\
             <origin xyz=\"{a} 0 {d}\" rpy=\"{alpha} 0 0\"/></joint>\n",
            c[0],
            c[1],
            c[2],
            l.mass,
            t[0],
            t[1],
            t[2],
            t[3],
            t[4],
            t[5],
            theta = l.theta,
            next = i + 1,
            a = l.a,
            d = l.d,
            alpha = l.alpha,
        );
    }
    out + "</robot>\n"
}

#[test]
fn the_puma_560_written_as_urdf_has_the_dynamics_of_its_dh_table() {
    let mut dh = rigid(serial("puma560"), false);
    for l in &mut dh.links {
        l.viscous_friction = 1e-3;
    }
    let urdf = chain_from_urdf(&standard_dh_as_urdf(&dh), &Default::default(), dh.gravity).expect("URDF");
    assert_same_dynamics(&SerialChain::new(&dh), &urdf);
}

#[test]
fn inspect_reports_friction_apart_from_the_coriolis_term() {
    let model = library::find("puma560").unwrap();
    let request = torquelab::inspect::InspectRequest {
        robot: model.arm.clone(),
        q: model.home.clone(),
        qdot: Some(vec![1.0, -1.0, 0.0, 1.0, 1.0, 1.0]),
    };
    let r = torquelab::inspect::inspect(&request, &Limits::default()).expect("valid");
    // Joint 1 turns at +1 rad/s: G^2 B + |G| Tc+; joint 2 at -1 rad/s: -(G^2 B) + |G| Tc-.
    let (g1, g2) = (62.6111_f64, 107.815_f64);
    assert!((r.friction[0] - (g1 * g1 * 1.48e-3 + g1 * 0.395)).abs() < 1e-9, "{:?}", r.friction);
    assert!((r.friction[1] - (-g2 * g2 * 0.817e-3 - g2 * 0.071)).abs() < 1e-9, "{:?}", r.friction);
    assert_eq!(r.friction[2], 0.0);
    let arm = Arm::from_spec(&request.robot);
    let coriolis = crate::serial::christoffel_coriolis(
        &arm,
        &DVector::from_vec(request.q.clone()),
        &DVector::from_vec(request.qdot.clone().unwrap()),
    );
    for i in 0..6 {
        let tolerance = 1e-6 * (1.0 + coriolis.amax());
        assert!((r.coriolis[i] - coriolis[i]).abs() < tolerance, "{:?} vs {coriolis}", r.coriolis);
        assert!((r.bias[i] - (r.coriolis[i] + r.gravity[i] + r.friction[i])).abs() < 1e-12);
    }
}

#[test]
fn library_presets_run_and_the_compensator_helps_on_the_puma() {
    let tail = |name: &str| {
        let r = run(&preset(name));
        assert_eq!(r.status, torquelab::sim::RunStatus::Completed, "{name}: {}", r.message);
        r.metrics.rms_error_tail
    };
    let (ctc, fuzzy) = (tail("puma560-ctc"), tail("puma560-ctc-fuzzy"));
    let total = |v: &[f64]| v.iter().map(|e| e * e).sum::<f64>().sqrt();
    assert!(total(&fuzzy) < total(&ctc) / 5.0, "CTC {ctc:?}, CTC + fuzzy {fuzzy:?}");
    for name in ["stanford-arm-ctc-fuzzy", "panda-ctc-fuzzy"] {
        assert!(tail(name).iter().all(|e| e.is_finite() && *e < 0.3), "{name}");
    }
}

#[test]
fn friction_and_gear_ratio_are_validated() {
    let mut s = serial("puma560");
    s.links[1].gear_ratio = 0.0;
    s.links[2].viscous_friction = -1.0;
    s.links[3].coulomb_friction = [0.1, 0.2];
    s.links[4].inertia = [1.0, 1.0, 1.0, 2.0, 0.0, 0.0];
    let mut spec = preset("puma560-ctc");
    spec.robot.actual = ArmSpec::Serial(s);
    let pointers: Vec<String> =
        spec.validate(&Default::default()).unwrap_err().into_iter().map(|p| p.pointer).collect();
    for p in [
        "/robot/actual/links/1/gear_ratio",
        "/robot/actual/links/2/viscous_friction",
        "/robot/actual/links/3/coulomb_friction/1",
        "/robot/actual/links/4/inertia",
    ] {
        assert!(pointers.iter().any(|q| q == p), "{p} not in {pointers:?}");
    }
}

/// Every controller, trajectory and disturbance on a 6-joint arm: each run
/// completes with finite metrics for all six joints.
#[test]
fn every_controller_trajectory_and_disturbance_works_for_six_joints() {
    let base = preset("puma560-ctc");
    let home = library::find("puma560").unwrap().home;
    let v = |x: f64| vec![x; 6];
    let controllers = [
        ControllerSpec::Pd(PdSpec { kp: v(400.0).into(), kv: v(40.0).into(), gravity_compensation: true }),
        ControllerSpec::Pid(PidSpec {
            kp: v(400.0).into(),
            ki: v(50.0).into(),
            kv: v(40.0).into(),
            integral_limit: 1.0,
            gravity_compensation: true,
        }),
        ControllerSpec::Ctc(CtcGains { kp: v(25.0).into(), kv: v(10.0).into() }),
        preset("puma560-ctc-fuzzy").controller,
        ControllerSpec::CtcSmc(CtcSmcSpec {
            kp: v(25.0).into(),
            kv: v(10.0).into(),
            lambda: v(5.0).into(),
            gain: v(5.0).into(),
            boundary_layer: v(0.05).into(),
        }),
    ];
    let trajectories = [
        base.trajectory.clone(),
        TrajectorySpec::Quintic {
            start: home.clone(),
            goal: home.iter().map(|q| q + 0.3).collect(),
            duration: 0.5,
            t0: 0.0,
        },
        TrajectorySpec::Spline {
            times: vec![0.0, 0.3, 0.6],
            points: vec![home.clone(), home.iter().map(|q| q + 0.2).collect(), home.clone()],
        },
        TrajectorySpec::Constant { position: home.clone() },
    ];
    let disturbances = vec![
        DisturbanceSpec::Sinusoid { amplitude: v(0.5), omega: v(2.0), phase: None },
        DisturbanceSpec::Step { magnitude: v(0.3), at: 0.2 },
        DisturbanceSpec::Viscous { coefficient: v(0.2) },
        DisturbanceSpec::Coulomb { level: v(0.1), sharpness: 100.0 },
        DisturbanceSpec::Stribeck {
            coulomb: v(0.1),
            stiction: v(0.15),
            stribeck_velocity: v(0.05),
            viscous: None,
            sharpness: 100.0,
        },
        DisturbanceSpec::TorqueNoise { std: v(0.05), sample_period: 0.01, seed: 3 },
        DisturbanceSpec::MeasurementNoise { q_std: v(1e-4), qdot_std: v(1e-3), sample_period: 0.01, seed: 4 },
    ];
    let check = |spec: &SimulationSpec, what: &str| {
        let r = run(spec);
        assert_eq!(r.status, torquelab::sim::RunStatus::Completed, "{what}: {}", r.message);
        assert_eq!(r.metrics.rms_error.len(), 6, "{what}");
        assert!(r.metrics.rms_error.iter().chain(&r.metrics.rms_torque).all(|x| x.is_finite()), "{what}");
    };
    let mut spec = base.clone();
    spec.simulation.t_end = 0.6;
    spec.disturbances = disturbances;
    for (i, c) in controllers.into_iter().enumerate() {
        spec.controller = c;
        check(&spec, &format!("controller {i} with every disturbance"));
    }
    spec.controller = base.controller.clone();
    for (i, t) in trajectories.into_iter().enumerate() {
        spec.trajectory = t;
        check(&spec, &format!("trajectory {i}"));
    }
}
