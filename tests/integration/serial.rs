//! Serial chains from DH tables (RNEA + CRBA), checked against the paper's
//! closed form and against properties every rigid-body model must have.

use nalgebra::{DMatrix, DVector};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use torquelab::model::{Arm, Dynamics, ModelData, SerialChain, chain_from_urdf, solve_spd_in_place};
use torquelab::sim;
use torquelab::spec::*;

use crate::common::*;

/// The paper's elbow written as a DH table (planar, gravity along -y).
fn elbow(p: &TwoLinkParams, convention: DhConvention) -> SerialArmSpec {
    let lc1 = p.lc1.unwrap_or(p.l1 / 2.0);
    let lc2 = p.lc2.unwrap_or(p.l2 / 2.0);
    let link = |a: f64, mass: f64, com_x: f64, izz: f64| DhLink {
        joint: JointKind::Revolute,
        a,
        alpha: 0.0,
        d: 0.0,
        theta: 0.0,
        mass,
        com: [com_x, 0.0, 0.0],
        inertia: [izz, izz, izz, 0.0, 0.0, 0.0],
        motor_inertia: 0.0,
        gear_ratio: 1.0,
        ..DhLink::default()
    };
    let links = match convention {
        // Frame i at the far end of link i: the centre of mass is behind it.
        DhConvention::Standard => {
            vec![link(p.l1, p.m1, lc1 - p.l1, p.i1), link(p.l2, p.m2, lc2 - p.l2, p.i2)]
        }
        // Frame i at joint i; row i holds a_(i-1).
        DhConvention::Modified => vec![link(0.0, p.m1, lc1, p.i1), link(p.l1, p.m2, lc2, p.i2)],
    };
    SerialArmSpec { convention, gravity: [0.0, -p.g, 0.0], links }
}

/// A 7-joint arm with a prismatic joint, twists, offsets and full inertia tensors.
fn seven_joint() -> SerialArmSpec {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let links = (0..7)
        .map(|i| {
            let (a, b, c) =
                (rng.random_range(0.02..0.2), rng.random_range(0.02..0.2), rng.random_range(0.02..0.2));
            DhLink {
                joint: if i == 2 { JointKind::Prismatic } else { JointKind::Revolute },
                a: rng.random_range(0.0..0.4),
                alpha: [std::f64::consts::FRAC_PI_2, -std::f64::consts::FRAC_PI_2, 0.3][i % 3],
                d: rng.random_range(0.0..0.3),
                theta: rng.random_range(-0.5..0.5),
                mass: rng.random_range(0.5..5.0),
                com: [rng.random_range(-0.1..0.1), rng.random_range(-0.1..0.1), rng.random_range(-0.1..0.1)],
                inertia: [b + c, a + c, a + b, 0.01, -0.005, 0.002],
                motor_inertia: if i < 3 { 1e-4 } else { 0.0 },
                gear_ratio: if i < 3 { 50.0 } else { 1.0 },
                ..DhLink::default()
            }
        })
        .collect();
    SerialArmSpec { convention: DhConvention::Modified, gravity: [0.0, 0.0, -9.81], links }
}

fn states(n: usize, count: usize) -> Vec<(DVector<f64>, DVector<f64>, DVector<f64>)> {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut v = |lo: f64, hi: f64| DVector::from_fn(n, |_, _| rng.random_range(lo..hi));
    (0..count).map(|_| (v(-3.0, 3.0), v(-2.0, 2.0), v(-5.0, 5.0))).collect()
}

#[test]
fn the_elbow_through_rnea_and_crba_equals_the_closed_form() {
    let odd = odd_two_link();
    for p in [TwoLinkParams::paper_nominal(), odd] {
        let closed = Arm::from_spec(&ArmSpec::TwoLinkPlanar(p));
        for convention in [DhConvention::Standard, DhConvention::Modified] {
            let chain = SerialChain::new(&elbow(&p, convention));
            let (mut m1, mut m2) = (DMatrix::zeros(2, 2), DMatrix::zeros(2, 2));
            let (mut h1, mut h2, mut g1, mut g2) =
                (DVector::zeros(2), DVector::zeros(2), DVector::zeros(2), DVector::zeros(2));
            for (q, v, _) in states(2, 100) {
                closed.mass_matrix(&mut ModelData::default(), &q, &mut m1);
                chain.mass_matrix(&mut ModelData::default(), &q, &mut m2);
                closed.bias(&mut ModelData::default(), &q, &v, &mut h1);
                chain.bias(&mut ModelData::default(), &q, &v, &mut h2);
                closed.gravity(&mut ModelData::default(), &q, &mut g1);
                chain.gravity(&mut ModelData::default(), &q, &mut g2);
                assert!((&m1 - &m2).amax() < 1e-12, "{convention:?} M: {m1} vs {m2}");
                assert!((&h1 - &h2).amax() < 1e-12, "{convention:?} H: {h1} vs {h2}");
                assert!((&g1 - &g2).amax() < 1e-12, "{convention:?} G");
                let (e1, e2) = (
                    closed.energy(&mut ModelData::default(), &q, &v),
                    chain.energy(&mut ModelData::default(), &q, &v),
                );
                assert!((e1.0 - e2.0).abs() < 1e-12, "kinetic energy");
                assert!(
                    ((e1.1 - e2.1)
                        - (closed.energy(&mut ModelData::default(), &DVector::zeros(2), &v).1
                            - chain.energy(&mut ModelData::default(), &DVector::zeros(2), &v).1))
                        .abs()
                        < 1e-12,
                    "potential up to a constant"
                );
            }
        }
    }
}

/// Properties every rigid-body model has, at random states.
pub fn check_rigid_body_model(chain: &SerialChain) {
    let n = chain.dof();
    let (mut m, mut c, mut chol) = (DMatrix::zeros(n, n), DMatrix::zeros(n, n), DMatrix::zeros(n, n));
    let (mut h, mut g, mut tau) = (DVector::zeros(n), DVector::zeros(n), DVector::zeros(n));
    let mut f = DVector::zeros(n);
    for (q, v, a) in states(n, 40) {
        chain.mass_matrix(&mut ModelData::default(), &q, &mut m);
        assert!((&m - m.transpose()).amax() < 1e-12);
        assert!(m.clone().symmetric_eigen().eigenvalues.iter().all(|l| *l > 0.0), "M SPD");
        // RNEA with qddot equals CRBA M qddot plus the RNEA bias.
        chain.bias(&mut ModelData::default(), &q, &v, &mut h);
        chain.inverse_dynamics(&mut ModelData::default(), &q, &v, &a, &mut tau);
        assert!((&tau - (&m * &a + &h)).amax() < 1e-9 * (1.0 + tau.amax()), "RNEA vs CRBA");
        // Forward dynamics by the Cholesky factor returns the acceleration.
        let mut back = &tau - &h;
        assert!(solve_spd_in_place(&m, &mut chol, &mut back));
        assert!(
            (&back - &a).amax()
                < 1e-10 * (1.0 + a.amax()) / m.clone().symmetric_eigen().eigenvalues.min().min(1.0),
            "inverse then forward dynamics"
        );
        // C from M's Christoffel symbols: C qdot = H - G - F (F the joint friction, if
        // the model has any), and Mdot - 2C is skew-symmetric.
        chain.coriolis_matrix(&mut ModelData::default(), &q, &v, &mut c);
        chain.gravity(&mut ModelData::default(), &q, &mut g);
        chain.friction(&v, &mut f);
        assert!((&c * &v - (&h - &g - &f)).amax() < 1e-6 * (1.0 + h.amax()), "C qdot = H - G - F");
        let eps = 1e-6;
        let (mut mp, mut mm) = (DMatrix::zeros(n, n), DMatrix::zeros(n, n));
        chain.mass_matrix(&mut ModelData::default(), &(&q + &v * eps), &mut mp);
        chain.mass_matrix(&mut ModelData::default(), &(&q - &v * eps), &mut mm);
        let skew = (&mp - &mm) / (2.0 * eps) - &c * 2.0;
        assert!((&skew + skew.transpose()).amax() < 1e-6 * (1.0 + m.amax()), "Mdot - 2C skew");
        // G is the gradient of the potential energy.
        for k in 0..n {
            let mut dq = DVector::zeros(n);
            dq[k] = 1e-6;
            let dv = (chain.energy(&mut ModelData::default(), &(&q + &dq), &v).1
                - chain.energy(&mut ModelData::default(), &(&q - &dq), &v).1)
                / 2e-6;
            assert!((dv - g[k]).abs() < 1e-5 * (1.0 + g.amax()), "dV/dq_{k} = {dv}, G = {}", g[k]);
        }
    }
}

/// The Coriolis and centrifugal torque C(q, qdot) qdot from the Christoffel symbols of
/// M(q), with M's derivatives by central differences: an independent code for the
/// term that `inspect` and the models compute from the bias.
pub fn christoffel_coriolis(arm: &Arm, q: &DVector<f64>, v: &DVector<f64>) -> DVector<f64> {
    let n = q.len();
    let h = 1e-6;
    let dm: Vec<DMatrix<f64>> = (0..n)
        .map(|k| {
            let (mut plus, mut minus) = (DMatrix::zeros(n, n), DMatrix::zeros(n, n));
            let mut dq = DVector::zeros(n);
            dq[k] = h;
            arm.mass_matrix(&mut ModelData::default(), &(q + &dq), &mut plus);
            arm.mass_matrix(&mut ModelData::default(), &(q - &dq), &mut minus);
            (plus - minus) / (2.0 * h)
        })
        .collect();
    DVector::from_fn(n, |i, _| {
        let mut sum = 0.0;
        for j in 0..n {
            for k in 0..n {
                let gamma = 0.5 * (dm[k][(i, j)] + dm[j][(i, k)] - dm[i][(j, k)]);
                sum += gamma * v[j] * v[k];
            }
        }
        sum
    })
}

/// Runs `spec` (a passive arm: zero torque, no friction) and checks that the
/// total energy stays within `tolerance` of its scale.
pub fn assert_energy_conserved(spec: &SimulationSpec, tolerance: f64) {
    let r = run(spec);
    assert_eq!(r.status, torquelab::sim::RunStatus::Completed, "{}", r.message);
    let arm = Arm::from_spec(&spec.robot.actual);
    let n = arm.dof();
    let energy: Vec<f64> = (0..r.series.t.len())
        .map(|k| {
            let q = DVector::from_fn(n, |j, _| r.series.q.as_ref().unwrap()[j][k]);
            let v = DVector::from_fn(n, |j, _| r.series.qdot.as_ref().unwrap()[j][k]);
            let (t, u) = arm.energy(&mut ModelData::default(), &q, &v);
            t + u
        })
        .collect();
    let scale = energy.iter().fold(0.0f64, |a, e| a.max(e.abs()));
    let drift = energy.iter().map(|e| (e - energy[0]).abs()).fold(0.0, f64::max);
    assert!(drift < tolerance * scale, "energy drift {drift} of {scale}");
}

#[test]
fn a_seven_joint_chain_is_a_consistent_rigid_body_model() {
    check_rigid_body_model(&SerialChain::new(&seven_joint()));
}

#[test]
fn a_serial_arm_simulates_with_energy_conserved_and_tracks_under_ctc() {
    let arm = ArmSpec::Serial(seven_joint());
    let n = 7;
    let mut spec = preset("paper-case-1");
    spec.robot = RobotSpec { nominal: arm.clone(), actual: arm, payload: None, variations: Vec::new() };
    spec.initial_state = InitialState { q: vec![0.3; n], qdot: vec![0.2; n] };
    spec.trajectory = TrajectorySpec::Constant { position: vec![0.0; n] };
    spec.controller = ControllerSpec::Pd(PdSpec {
        kp: vec![0.0; n].into(),
        kv: vec![0.0; n].into(),
        gravity_compensation: false,
    });
    spec.simulation.t_end = 2.0;
    spec.simulation.dt = 2.5e-4;
    assert_energy_conserved(&spec, 1e-7);
    // CTC on the exact model tracks a reference exactly (the closed-loop error dynamics are linear).
    spec.controller = ControllerSpec::Ctc(CtcGains { kp: vec![25.0; n].into(), kv: vec![10.0; n].into() });
    spec.simulation.t_end = 4.0;
    spec.simulation.dt = 1e-3;
    let tracked = run(&spec);
    // Each joint's error obeys e'' + 10 e' + 25 e = 0 (critically damped at 5 rad/s):
    // e(t) = (e0 + (v0 + 5 e0) t) exp(-5 t) with e0 = 0.3, v0 = 0.2, so 1.46e-8 at t = 4.
    let closed_form = |t: f64| (0.3 + (0.2 + 5.0 * 0.3) * t) * (-5.0 * t).exp();
    let e = tracked.series.e.as_ref().expect("error recorded");
    for (k, t) in tracked.series.t.iter().enumerate() {
        for (j, ej) in e.iter().enumerate() {
            assert!(
                (ej[k].abs() - closed_form(*t)).abs() < 1e-9,
                "joint {j} at t = {t}: {} vs {}",
                ej[k],
                closed_form(*t)
            );
        }
    }
    for err in &tracked.metrics.final_abs_error {
        assert!((err - closed_form(4.0)).abs() < 1e-10, "{:?}", tracked.metrics.final_abs_error);
    }
}

#[test]
fn serial_specs_are_validated() {
    let mut bad = seven_joint();
    bad.links[1].inertia = [1.0, 1.0, -1.0, 0.0, 0.0, 0.0];
    bad.links[3].mass = -1.0;
    bad.links[4].gear_ratio = 0.0;
    let mut spec = preset("paper-case-1");
    spec.robot.actual = ArmSpec::Serial(bad);
    let p = torquelab::sim::prepare(&spec, &Limits::default()).unwrap_err();
    let has = |ptr: &str| p.iter().any(|x| x.pointer == ptr);
    assert!(
        has("/robot/actual/links/1/inertia")
            && has("/robot/actual/links/3/mass")
            && has("/robot/actual/links/4/gear_ratio"),
        "{p:?}"
    );
    assert!(has("/robot/actual"), "7 joints against a 2-joint nominal arm: {p:?}");
}

#[path = "../../crates/torquelab-core/examples/common/shared_models.rs"]
#[allow(dead_code)]
mod shared_models;
/// The shared third-party robot files (../shared/models, or TORQUELAB_SHARED_MODELS).
pub use shared_models::shared_model;

fn elbow_urdf(p: &TwoLinkParams) -> String {
    let lc1 = p.lc1.unwrap_or(p.l1 / 2.0);
    let lc2 = p.lc2.unwrap_or(p.l2 / 2.0);
    format!(
        r#"<robot name="elbow">
  <link name="base"/>
  <link name="link1"><inertial><origin xyz="{lc1} 0 0"/><mass value="{m1}"/>
    <inertia ixx="{i1}" ixy="0" ixz="0" iyy="{i1}" iyz="0" izz="{i1}"/></inertial></link>
  <link name="link2"><inertial><origin xyz="{lc2} 0 0"/><mass value="{m2}"/>
    <inertia ixx="{i2}" ixy="0" ixz="0" iyy="{i2}" iyz="0" izz="{i2}"/></inertial></link>
  <link name="tool"><inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>
  <joint name="shoulder" type="revolute"><parent link="base"/><child link="link1"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="100" velocity="10"/></joint>
  <joint name="elbow" type="continuous"><parent link="link1"/><child link="link2"/><origin xyz="{l1} 0 0"/><axis xyz="0 0 1"/></joint>
  <joint name="flange" type="fixed"><parent link="link2"/><child link="tool"/><origin xyz="{l2} 0 0"/></joint>
</robot>"#,
        m1 = p.m1,
        m2 = p.m2,
        i1 = p.i1,
        i2 = p.i2,
        l1 = p.l1,
        l2 = p.l2
    )
}

#[test]
fn the_elbow_written_as_urdf_equals_the_closed_form() {
    let p = odd_two_link();
    let chain = chain_from_urdf(&elbow_urdf(&p), &Default::default(), [0.0, -9.81, 0.0]).unwrap();
    let closed = Arm::from_spec(&ArmSpec::TwoLinkPlanar(p));
    let (mut m1, mut m2, mut h1, mut h2) =
        (DMatrix::zeros(2, 2), DMatrix::zeros(2, 2), DVector::zeros(2), DVector::zeros(2));
    for (q, v, _) in states(2, 100) {
        closed.mass_matrix(&mut ModelData::default(), &q, &mut m1);
        chain.mass_matrix(&mut ModelData::default(), &q, &mut m2);
        closed.bias(&mut ModelData::default(), &q, &v, &mut h1);
        chain.bias(&mut ModelData::default(), &q, &v, &mut h2);
        assert!((&m1 - &m2).amax() < 1e-12 && (&h1 - &h2).amax() < 1e-12, "{m1} {m2} {h1} {h2}");
    }
}

#[test]
fn the_ur5_urdf_gives_a_consistent_six_joint_model() {
    let chain =
        chain_from_urdf(&shared_model("ur5_robot.urdf"), &Default::default(), [0.0, 0.0, -9.81]).unwrap();
    assert_eq!(chain.dof(), 6);
    check_rigid_body_model(&chain);
}

#[test]
fn the_panda_is_refused_as_a_tree_unless_its_fingers_are_locked() {
    let text = shared_model("panda.urdf");
    let err = chain_from_urdf(&text, &Default::default(), [0.0, 0.0, -9.81]).unwrap_err();
    assert!(
        err.contains("branched tree")
            && err.contains("panda_finger_joint1")
            && err.contains("panda_finger_joint2"),
        "{err}"
    );
    let locked =
        [("panda_finger_joint1".to_string(), 0.02), ("panda_finger_joint2".to_string(), 0.02)].into();
    let chain = chain_from_urdf(&text, &locked, [0.0, 0.0, -9.81]).unwrap();
    assert_eq!(chain.dof(), 7);
    check_rigid_body_model(&chain);
    let wrong = [("no_such_joint".to_string(), 0.0)].into();
    assert!(chain_from_urdf(&text, &wrong, [0.0, 0.0, -9.81]).unwrap_err().contains("no_such_joint"));
}

#[test]
fn a_urdf_robot_runs_through_the_spec_and_bad_urdf_is_refused_with_its_pointer() {
    let arm = ArmSpec::Urdf(UrdfArmSpec {
        urdf: shared_model("ur5_robot.urdf"),
        locked_joints: Default::default(),
        gravity: [0.0, 0.0, -9.81],
    });
    let mut spec = preset("paper-case-1");
    spec.robot = RobotSpec {
        nominal: arm.clone(),
        actual: arm,
        payload: Some(PayloadSpec { mass: 1.0, inertia: 0.0, attach_at: 0.5, detach_at: None }),
        variations: Vec::new(),
    };
    spec.initial_state = InitialState { q: vec![0.1; 6], qdot: vec![0.0; 6] };
    spec.trajectory = TrajectorySpec::Constant { position: vec![0.3; 6] };
    spec.controller = ControllerSpec::Ctc(CtcGains { kp: vec![25.0; 6].into(), kv: vec![10.0; 6].into() });
    spec.simulation.t_end = 1.0;
    let r = run(&spec);
    assert_eq!(r.status, torquelab::sim::RunStatus::Completed, "{}", r.message);
    // The unmodelled payload from t = 0.5 s leaves a tracking error that CTC alone does not remove.
    assert!(r.metrics.final_abs_error.iter().any(|e| *e > 1e-4), "{:?}", r.metrics.final_abs_error);
    spec.robot.actual = ArmSpec::Urdf(UrdfArmSpec {
        urdf: "<robot><link".into(),
        locked_joints: Default::default(),
        gravity: [0.0, 0.0, -9.81],
    });
    let p = torquelab::sim::prepare(&spec, &Limits::default()).unwrap_err();
    assert!(
        p.iter().any(|x| x.pointer == "/robot/actual/urdf" && x.message.contains("not a readable URDF")),
        "{p:?}"
    );
    // A readable URDF with an implausible link (the UR5's shoulder at 4e6 kg) is refused with the range.
    let heavy =
        shared_model("ur5_robot.urdf").replacen(r#"<mass value="3.7"/>"#, r#"<mass value="4e6"/>"#, 1);
    assert_ne!(heavy, shared_model("ur5_robot.urdf"), "the UR5 file changed: update the mass it replaces");
    spec.robot.actual = ArmSpec::Urdf(UrdfArmSpec {
        urdf: heavy,
        locked_joints: Default::default(),
        gravity: [0.0, 0.0, -9.81],
    });
    let p = torquelab::sim::prepare(&spec, &Limits::default()).unwrap_err();
    assert!(
        p.iter().any(|x| x.pointer == "/robot/actual/urdf"
            && x.message.contains("mass of 4e6 is beyond the plausible range")),
        "{p:?}"
    );
}

#[test]
fn inspect_reports_the_model_terms_and_refuses_bad_states() {
    use torquelab::inspect::{InspectRequest, inspect};
    let p = TwoLinkParams::paper_nominal();
    let request =
        InspectRequest { robot: ArmSpec::TwoLinkPlanar(p), q: vec![0.3, -0.2], qdot: Some(vec![1.0, 0.5]) };
    let r = inspect(&request, &Limits::default()).unwrap();
    let arm = Arm::from_spec(&ArmSpec::TwoLinkPlanar(p));
    let q = DVector::from_vec(vec![0.3, -0.2]);
    let (mut m, mut g) = (DMatrix::zeros(2, 2), DVector::zeros(2));
    arm.mass_matrix(&mut ModelData::default(), &q, &mut m);
    arm.gravity(&mut ModelData::default(), &q, &mut g);
    assert_eq!(r.mass_matrix, vec![vec![m[(0, 0)], m[(0, 1)]], vec![m[(1, 0)], m[(1, 1)]]]);
    assert_eq!(r.gravity, g.as_slice());
    let coriolis = christoffel_coriolis(&arm, &q, &DVector::from_vec(vec![1.0, 0.5]));
    for j in 0..2 {
        assert!(
            (r.coriolis[j] - coriolis[j]).abs() < 1e-8 * (1.0 + coriolis.amax()),
            "{:?} vs {coriolis}",
            r.coriolis
        );
        assert!((r.bias[j] - r.coriolis[j] - r.gravity[j]).abs() < 1e-12);
    }
    let bad = InspectRequest { q: vec![0.0], ..request };
    let problems = inspect(&bad, &Limits::default()).unwrap_err();
    assert_eq!(problems[0].pointer, "/q");
}

#[test]
fn link_mass_variations_change_a_serial_plant_as_the_scaled_link_would() {
    let arm = seven_joint();
    let n = arm.links.len();
    let mut spec = preset("paper-case-1");
    spec.robot = RobotSpec {
        nominal: ArmSpec::Serial(arm.clone()),
        actual: ArmSpec::Serial(arm.clone()),
        payload: None,
        variations: Vec::new(),
    };
    spec.initial_state = InitialState { q: vec![0.2; n], qdot: vec![0.0; n] };
    spec.trajectory = TrajectorySpec::Constant { position: vec![0.4; n] };
    spec.controller = ControllerSpec::Ctc(CtcGains { kp: vec![25.0; n].into(), kv: vec![10.0; n].into() });
    spec.simulation.t_end = 1.0;
    let step = |at: f64| ParameterVariation::Step {
        parameter: ArmParameter::LinkMass(3),
        at,
        value: arm.links[3].mass * 2.5,
    };
    // A step at t = 0 is the heavier link from the start: mass and inertia scaled together.
    let mut heavier = arm.clone();
    heavier.links[3].mass *= 2.5;
    heavier.links[3].inertia = heavier.links[3].inertia.map(|x| x * 2.5);
    let mut direct = spec.clone();
    direct.robot.actual = ArmSpec::Serial(heavier);
    let mut stepped = spec.clone();
    stepped.robot.variations = vec![step(0.0)];
    let (a, b) = (run(&direct), run(&stepped));
    let e = |r: &torquelab::sim::SimulationResult| r.series.e.clone().unwrap();
    for (x, y) in e(&a).iter().flatten().zip(e(&b).iter().flatten()) {
        assert!((x - y).abs() < 1e-12, "{x} vs {y}");
    }
    // A later step leaves the run as it was before it, and changes it after.
    let exact = run(&spec);
    stepped.robot.variations = vec![step(0.5)];
    let late = run(&stepped);
    let k_half = late.series.t.iter().position(|t| *t >= 0.5).unwrap();
    for j in 0..n {
        assert_eq!(&e(&late)[j][..k_half], &e(&exact)[j][..k_half], "joint {j} before the step");
    }
    let changed = (0..n).any(|j| {
        e(&late)[j][k_half + 1..].iter().zip(&e(&exact)[j][k_half + 1..]).any(|(l, x)| (l - x).abs() > 1e-9)
    });
    assert!(changed, "the heavier link changes the run after the step");
    // Misuse is refused with pointers.
    let problems = |s: &SimulationSpec| -> Vec<String> {
        torquelab::sim::prepare(s, &Limits::default()).unwrap_err().into_iter().map(|p| p.pointer).collect()
    };
    stepped.robot.variations =
        vec![ParameterVariation::Step { parameter: ArmParameter::LinkMass(9), at: 0.0, value: 1.0 }];
    assert!(problems(&stepped).contains(&"/robot/variations/0/parameter/link_mass".to_string()));
    stepped.robot.variations =
        vec![ParameterVariation::Step { parameter: ArmParameter::M1, at: 0.0, value: 1.0 }];
    assert!(problems(&stepped).contains(&"/robot/variations/0/parameter".to_string()));
    let mut elbow = preset("paper-case-2");
    elbow.robot.variations = vec![step(0.0)];
    assert!(problems(&elbow).contains(&"/robot/variations/0/parameter".to_string()));
}

#[test]
fn one_chain_is_shared_by_threads_each_with_its_own_data_and_gives_the_same_numbers() {
    use std::sync::Arc;
    fn shareable<T: Send + Sync + Clone + PartialEq>() {}
    shareable::<SerialChain>();
    shareable::<Arm>();
    fn evaluate(arm: &Arm, k: usize) -> (DMatrix<f64>, DVector<f64>) {
        let n = arm.dof();
        let at = |k: usize| DVector::from_fn(n, |i, _| 0.1 * (i + k) as f64 - 0.3);
        let mut data = arm.data();
        let (mut m, mut h) = (DMatrix::zeros(n, n), DVector::zeros(n));
        arm.mass_matrix(&mut data, &at(k), &mut m);
        arm.bias(&mut data, &at(k), &at(k + 1), &mut h);
        (m, h)
    }
    let arm = Arc::new(Arm::from_spec(&torquelab::library::find("panda").unwrap().arm));
    let alone: Vec<_> = (0..8).map(|k| evaluate(&arm, k)).collect();
    let threads: Vec<_> = (0..8)
        .map(|k| {
            let arm = Arc::clone(&arm);
            std::thread::spawn(move || evaluate(&arm, k))
        })
        .collect();
    for (k, t) in threads.into_iter().enumerate() {
        assert_eq!(t.join().unwrap(), alone[k], "configuration {k}: bit for bit");
    }
    assert_eq!(arm.as_ref().clone(), *arm, "a clone is the same model");
}

#[test]
fn a_spec_that_names_only_a_six_joint_arm_runs_with_defaults_fitted_to_it() {
    let puma = torquelab::library::find("puma560").unwrap().arm;
    let mut spec = SimulationSpec::default();
    spec.robot.nominal = puma.clone();
    spec.robot.actual = puma;
    spec.simulation.t_end = 1.0;
    let result = sim::simulate(&spec, &Limits::default()).expect("runs from the defaults");
    assert_eq!(result.status, sim::RunStatus::Completed, "{}", result.message);
    let resolved = &result.resolved;
    let home = torquelab::library::find("puma560").unwrap().home;
    assert_eq!(resolved.spec.initial_state.q, home, "q(0) is the library model's home pose");
    assert_eq!(resolved.spec.controller, ControllerSpec::default_for(6));
    let TrajectorySpec::Sinusoids { joints } = &resolved.spec.trajectory else {
        panic!("{:?}", resolved.spec.trajectory)
    };
    assert_eq!(joints.len(), 6);
    assert_eq!(joints[5].components[0].omega, 1.0 + 0.25 * 5.0);
    assert_eq!(joints.iter().map(|j| j.offset).collect::<Vec<_>>(), home, "the reference starts at q(0)");
    assert!(
        resolved.conventions.iter().any(|c| c.contains("fitted to the 6-joint arm")),
        "{:?}",
        resolved.conventions
    );
    // A section the request set stays: a CTC given for six joints is kept.
    spec.controller = ControllerSpec::Ctc(CtcGains { kp: vec![16.0; 6].into(), kv: vec![8.0; 6].into() });
    let result = sim::simulate(&spec, &Limits::default()).unwrap();
    assert_eq!(result.resolved.spec.controller, spec.controller);
    // The elbow is untouched.
    assert_eq!(
        sim::simulate(
            &SimulationSpec {
                simulation: SimulationSettings { t_end: 0.1, ..Default::default() },
                ..Default::default()
            },
            &Limits::default()
        )
        .unwrap()
        .resolved
        .spec
        .trajectory,
        TrajectorySpec::Paper {}
    );
}

#[test]
fn mass_scale_scales_mass_and_inertia_together_and_mass_alone_leaves_the_inertia() {
    let ArmSpec::Serial(puma) = torquelab::library::find("puma560").unwrap().arm else { panic!("a DH arm") };
    let (q, v) = (DVector::from_element(6, 0.4), DVector::from_element(6, 0.3));
    let m_of = |arm: &SerialArmSpec| {
        let chain = SerialChain::new(arm);
        let mut m = DMatrix::zeros(6, 6);
        chain.mass_matrix(&mut ModelData::default(), &q, &mut m);
        let mut h = DVector::zeros(6);
        chain.bias(&mut ModelData::default(), &q, &v, &mut h);
        (m, h)
    };
    let mut scaled = puma.clone();
    scaled.links[2].mass_scale = 2.0;
    let mut by_hand = puma.clone();
    by_hand.links[2].mass *= 2.0;
    by_hand.links[2].inertia.iter_mut().for_each(|i| *i *= 2.0);
    let (ms, hs) = m_of(&scaled);
    let (mh, hh) = m_of(&by_hand);
    assert!((&ms - &mh).amax() <= 1e-15 * mh.amax() && (&hs - &hh).amax() <= 1e-15 * hh.amax());
    let mut mass_only = puma.clone();
    mass_only.links[2].mass *= 2.0;
    let (mm, _) = m_of(&mass_only);
    assert!((&mm - &mh).amax() > 1e-6, "mass alone must leave the inertia tensor as it was");
    let mut bad = puma.clone();
    bad.links[2].mass_scale = 0.0;
    let mut spec = SimulationSpec::default();
    spec.robot.nominal = ArmSpec::Serial(bad.clone());
    spec.robot.actual = ArmSpec::Serial(bad);
    let problems = spec.validate(&Limits::default()).unwrap_err();
    assert!(problems.iter().any(|p| p.pointer == "/robot/nominal/links/2/mass_scale"), "{problems:?}");
}

/// Every controller runs on a 6-joint arm from its type alone: what it leaves out is sized for
/// the arm (per-joint vectors from its template, torque-level gains and inertias times the
/// joint's M0_ii(q(0)), TDE's control period one step), and what it gives stays.
#[test]
fn every_controller_runs_on_six_joints_from_its_type_alone() {
    for arm in ["puma560", "stanford-arm"] {
        let model = torquelab::library::find(arm).unwrap();
        for template in torquelab::spec::controller_templates(6) {
            let kind = template.kind();
            let text = serde_json::json!({
                "robot": {"nominal": {"model": "library", "name": arm}, "actual": {"model": "nominal"}},
                "controller": {"type": kind},
                "simulation": {"t_end": 2.0},
                "record": {"every": 100}
            });
            let spec: SimulationSpec =
                torquelab::document::parse_json_all(text.to_string().as_bytes()).unwrap();
            let result =
                sim::simulate(&spec, &Limits::default()).unwrap_or_else(|p| panic!("{arm} {kind}: {p:?}"));
            assert_eq!(result.status, sim::RunStatus::Completed, "{arm} {kind}: {}", result.message);
            let worst = result.metrics.rms_error_tail.iter().cloned().fold(0.0, f64::max);
            assert!(worst < 0.2, "{arm} {kind} tracks within 0.2 rad rms: {worst}");
            assert_eq!(result.resolved.spec.initial_state.q, model.home);
        }
    }
    // PD's gains are 100 and 20 per unit of inertia: at home, times diag M0(q(0)).
    let puma = torquelab::library::find("puma560").unwrap();
    let request =
        torquelab::inspect::InspectRequest { robot: puma.arm.clone(), q: puma.home.clone(), qdot: None };
    let m = torquelab::inspect::inspect(&request, &Limits::default()).unwrap().mass_matrix;
    let mut spec = SimulationSpec::default();
    spec.robot.nominal = puma.arm.clone();
    spec.robot.actual = puma.arm.clone();
    spec.controller = ControllerSpec::Pd(PdSpec {
        kp: Vec::new().into(),
        kv: Vec::new().into(),
        gravity_compensation: true,
    });
    let fitted = spec.fit_defaults_to_arm().unwrap();
    let ControllerSpec::Pd(pd) = &spec.controller else { unreachable!() };
    for (i, row) in m.iter().enumerate() {
        assert!((pd.kp[i] - 100.0 * row[i]).abs() <= 1e-12 * pd.kp[i], "{i}: {} vs {}", pd.kp[i], row[i]);
        assert!((pd.kv[i] - 20.0 * row[i]).abs() <= 1e-12 * pd.kv[i]);
    }
    assert!(fitted.contains("kp (times M0_ii(q(0)))"), "{fitted}");
    // Given members stay; the elbow's two-value defaults make way; q alone takes qdot = 0.
    let text = serde_json::json!({
        "robot": {"nominal": {"model": "library", "name": "puma560"}, "actual": {"model": "nominal"}},
        "initial_state": {"q": [0.1, 0.7, 3.0, 0.0, 0.7, 0.0]},
        "controller": {"type": "ctc", "kp": [16, 16, 16, 16, 16, 16]}
    });
    let mut spec: SimulationSpec = torquelab::document::parse_json_all(text.to_string().as_bytes()).unwrap();
    spec.fit_defaults_to_arm();
    assert_eq!(
        spec.controller,
        ControllerSpec::Ctc(CtcGains { kp: vec![16.0; 6].into(), kv: vec![10.0; 6].into() })
    );
    assert_eq!(spec.initial_state.qdot, vec![0.0; 6]);
    assert_eq!(spec.initial_state.q, vec![0.1, 0.7, 3.0, 0.0, 0.7, 0.0]);
    assert!(spec.validate(&Limits::default()).is_ok());
}

/// A per-joint member written as one number is every joint's (issue 40, item 2): on the PUMA,
/// `"kp": 25` runs bit for bit as `[25, 25, 25, 25, 25, 25]`; an array of one value is not a
/// number and stays refused on a two-joint arm; Slotine-Li's Gamma as one number is every model
/// parameter's; the document says each such member is one number or an array.
#[test]
fn one_number_is_every_joints_value() {
    let parse = |text: serde_json::Value| -> SimulationSpec {
        torquelab::document::parse_json_all(text.to_string().as_bytes()).unwrap()
    };
    let puma = |controller: serde_json::Value| {
        parse(serde_json::json!({
            "robot": {"nominal": {"model": "library", "name": "puma560"}, "actual": {"model": "nominal"}},
            "controller": controller,
            "simulation": {"t_end": 0.5},
            "record": {"every": 50}
        }))
    };
    let limits = Limits::default();
    let one = puma(serde_json::json!({"type": "ctc", "kp": 25, "kv": 10.0}));
    assert_eq!(serde_json::to_value(&one.controller).unwrap()["kp"], 25.0, "kept as written until fitted");
    let one = sim::simulate(&one, &limits).unwrap();
    let every = puma(serde_json::json!({"type": "ctc", "kp": vec![25; 6], "kv": vec![10.0; 6]}));
    let every = sim::simulate(&every, &limits).unwrap();
    assert_eq!(one.metrics, every.metrics);
    let ControllerSpec::Ctc(gains) = &one.resolved.spec.controller else { unreachable!() };
    assert_eq!(*gains.kp, vec![25.0; 6]);
    assert_eq!(serde_json::to_value(gains).unwrap()["kv"], serde_json::json!(vec![10.0; 6]));

    let refused = sim::simulate(&puma(serde_json::json!({"type": "ctc", "kp": -1})), &limits).unwrap_err();
    assert!(refused.iter().any(|p| p.pointer.starts_with("/controller/kp/")), "{refused:?}");
    let refused =
        sim::simulate(&puma(serde_json::json!({"type": "ctc", "kp": [25, 25]})), &limits).unwrap_err();
    assert!(refused.iter().any(|p| p.pointer == "/controller/kp"), "{refused:?}");
    let elbow = parse(serde_json::json!({"controller": {"type": "ctc", "kp": [8], "kv": 5.5}}));
    let refused = sim::simulate(&elbow, &limits).unwrap_err();
    assert_eq!(refused.iter().map(|p| p.pointer.as_str()).collect::<Vec<_>>(), ["/controller/kp"]);

    let slotine = |gamma: serde_json::Value| {
        let spec = parse(serde_json::json!({
            "controller": {"type": "slotine_li", "lambda": 5, "kd": 20, "gamma": gamma},
            "simulation": {"t_end": 0.5}
        }));
        sim::simulate(&spec, &limits).unwrap()
    };
    let (number, array) = (slotine(serde_json::json!(0.5)), slotine(serde_json::json!([0.5])));
    assert_eq!(number.metrics, array.metrics);
    let ControllerSpec::SlotineLi(s) = &number.resolved.spec.controller else { unreachable!() };
    assert_eq!((&*s.lambda, &*s.gamma), (&vec![5.0; 2], &vec![0.5]));

    let doc = torquelab::http::openapi();
    let schemas = &doc["components"]["schemas"];
    assert_eq!(schemas["CtcGains"]["properties"]["kp"]["$ref"], "#/components/schemas/PerJointPositiveGain");
    let forms = &schemas["PerJointPositiveGain"]["oneOf"];
    assert_eq!(forms[0]["$ref"], "#/components/schemas/PositiveGain");
    assert_eq!((&forms[1]["type"], &forms[1]["items"]["$ref"]), (&"array".into(), &forms[0]["$ref"]));
}
