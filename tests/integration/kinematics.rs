//! Forward kinematics (`Arm::frame_points`, the `frames`, `frames_desired` and
//! `ee_error` series) against code written here: products of DH transforms,
//! the URDF's own joint origins composed joint by joint, and two descriptions
//! of one arm (the elbow as a planar DH chain, the Panda as DH and as URDF).

use nalgebra::{DVector, Matrix4, Rotation3, Vector3};
use rand::{RngExt, SeedableRng};
use torquelab::library;
use torquelab::model::{Arm, Dynamics};
use torquelab::spec::*;

use crate::common::*;

fn random_configurations(n: usize, count: usize, seed: u64) -> Vec<DVector<f64>> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..count).map(|_| DVector::from_fn(n, |_, _| rng.random_range(-3.0..3.0))).collect()
}

fn points(arm: &Arm, q: &DVector<f64>) -> Vec<f64> {
    let mut out = vec![f64::NAN; 3 * arm.frame_point_count()];
    arm.frame_points(&mut arm.data(), q, &mut out);
    out
}

fn assert_close(a: &[f64], b: &[f64], tol: f64, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    for (k, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(
            (x - y).abs() <= tol,
            "{what}: value {k} (point {}, coordinate {}): {x} vs {y}",
            k / 3,
            k % 3
        );
    }
}

fn translation(m: &Matrix4<f64>) -> [f64; 3] {
    [m[(0, 3)], m[(1, 3)], m[(2, 3)]]
}

fn homogeneous(r: Rotation3<f64>, t: Vector3<f64>) -> Matrix4<f64> {
    let mut m = r.to_homogeneous();
    m.fixed_view_mut::<3, 1>(0, 3).copy_from(&t);
    m
}

fn rot_z(a: f64) -> Matrix4<f64> {
    homogeneous(Rotation3::from_axis_angle(&Vector3::z_axis(), a), Vector3::zeros())
}

fn rot_x(a: f64) -> Matrix4<f64> {
    homogeneous(Rotation3::from_axis_angle(&Vector3::x_axis(), a), Vector3::zeros())
}

fn shift(x: f64, y: f64, z: f64) -> Matrix4<f64> {
    homogeneous(Rotation3::identity(), Vector3::new(x, y, z))
}

/// The base and every frame of a DH table at q, as 4x4 products written out here:
/// standard A_i = Rz(theta) Tz(d) Tx(a) Rx(alpha), modified A_i = Rx(alpha) Tx(a) Rz(theta) Tz(d).
fn dh_points(s: &SerialArmSpec, q: &DVector<f64>) -> Vec<f64> {
    let mut t = Matrix4::identity();
    let mut out = vec![0.0; 3];
    for (i, l) in s.links.iter().enumerate() {
        let (theta, d) = match l.joint {
            JointKind::Revolute => (l.theta + q[i], l.d),
            JointKind::Prismatic => (l.theta, l.d + q[i]),
        };
        t *= match s.convention {
            DhConvention::Standard => {
                rot_z(theta) * shift(0.0, 0.0, d) * shift(l.a, 0.0, 0.0) * rot_x(l.alpha)
            }
            DhConvention::Modified => {
                rot_x(l.alpha) * shift(l.a, 0.0, 0.0) * rot_z(theta) * shift(0.0, 0.0, d)
            }
        };
        out.extend(translation(&t));
    }
    out
}

fn library_dh(name: &str) -> SerialArmSpec {
    match library::find(name).expect("library model").arm {
        ArmSpec::Serial(s) => s,
        other => panic!("{name} is not a DH arm: {other:?}"),
    }
}

#[test]
fn dh_chains_place_their_frames_where_the_product_of_dh_transforms_does() {
    // PUMA 560 (standard, with a link offset), Stanford arm (standard, a prismatic
    // joint), Panda (modified).
    for name in ["puma560", "stanford-arm", "panda"] {
        let spec = library_dh(name);
        let arm = Arm::from_spec(&ArmSpec::Serial(spec.clone()));
        for (k, q) in random_configurations(spec.links.len(), 200, 7).iter().enumerate() {
            assert_close(
                &points(&arm, q),
                &dh_points(&spec, q),
                1e-12,
                &format!("{name}, configuration {k}"),
            );
        }
    }
}

#[test]
fn the_elbow_is_a_planar_two_link_dh_chain_with_rigid_links() {
    let elbow = odd_two_link();
    let arm = Arm::from_spec(&ArmSpec::TwoLinkPlanar(elbow));
    let link = |a: f64| DhLink { a, ..DhLink::default() };
    let planar = Arm::from_spec(&ArmSpec::Serial(SerialArmSpec {
        convention: DhConvention::Standard,
        gravity: [0.0, -9.81, 0.0],
        links: vec![link(elbow.l1), link(elbow.l2)],
    }));
    for q in random_configurations(2, 200, 11) {
        let p = points(&arm, &q);
        assert_close(&p, &points(&planar, &q), 1e-14, "elbow against planar DH");
        let dist = |a: usize, b: usize| {
            ((p[3 * a] - p[3 * b]).powi(2) + (p[3 * a + 1] - p[3 * b + 1]).powi(2)).sqrt()
        };
        assert!((dist(0, 1) - elbow.l1).abs() < 1e-14 && (dist(1, 2) - elbow.l2).abs() < 1e-14);
        // q1 is measured from x, and y is against gravity: the elbow's height is l1 sin q1.
        assert!((p[4] - elbow.l1 * q[0].sin()).abs() < 1e-15);
    }
}

/// Composes the URDF's joint origins from the root joint by joint (fixed joints
/// too), turning about each movable joint's axis by its q, and keeps the frame
/// origin after each movable joint: the URDF read here, not through the model.
fn urdf_points(urdf: &str, q: &DVector<f64>, locked: &[(&str, f64)]) -> Vec<f64> {
    let robot = urdf_rs::read_from_string(urdf).expect("URDF");
    let children: Vec<&str> = robot.joints.iter().map(|j| j.child.link.as_str()).collect();
    let mut link =
        robot.links.iter().find(|l| !children.contains(&l.name.as_str())).expect("root").name.clone();
    let (mut t, mut out, mut i) = (Matrix4::identity(), vec![0.0; 3], 0);
    // The movable chain continues through the one joint that is not locked (a
    // gripper's locked fingers are side branches).
    let next = |link: &str| {
        robot.joints.iter().find(|j| {
            j.parent.link == link
                && (!locked.iter().any(|(name, _)| *name == j.name)
                    || !robot.joints.iter().any(|o| o.parent.link == link && o.name != j.name))
        })
    };
    while let Some(j) = next(&link) {
        let [r, p, y] = *j.origin.rpy;
        let [x, yy, z] = *j.origin.xyz;
        t *= homogeneous(Rotation3::from_euler_angles(r, p, y), Vector3::new(x, yy, z));
        if matches!(j.joint_type, urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous) {
            let axis = nalgebra::Unit::new_normalize(Vector3::from_column_slice(&*j.axis.xyz));
            t *= homogeneous(Rotation3::from_axis_angle(&axis, q[i]), Vector3::zeros());
            i += 1;
            out.extend(translation(&t));
        }
        link = j.child.link.clone();
    }
    assert_eq!(i, q.len(), "every movable joint of the chain was met");
    out
}

fn urdf_arm(urdf: &str, locked: &[(&str, f64)]) -> Arm {
    let locked_joints = locked.iter().map(|(name, v)| (name.to_string(), *v)).collect();
    Arm::from_spec(&ArmSpec::Urdf(UrdfArmSpec {
        urdf: urdf.to_string(),
        locked_joints,
        gravity: [0.0, 0.0, -9.81],
    }))
}

#[test]
fn urdf_chains_place_their_frames_where_the_urdf_origins_compose() {
    let fingers = [("panda_finger_joint1", 0.02), ("panda_finger_joint2", 0.02)];
    for (file, locked, n) in [("ur5_robot.urdf", &[][..], 6), ("panda.urdf", &fingers[..], 7)] {
        let urdf = crate::serial::shared_model(file);
        let arm = urdf_arm(&urdf, locked);
        assert_eq!(arm.dof(), n, "{file}");
        for (k, q) in random_configurations(n, 100, 3).iter().enumerate() {
            assert_close(
                &points(&arm, q),
                &urdf_points(&urdf, q, locked),
                1e-12,
                &format!("{file}, configuration {k}"),
            );
        }
    }
}

/// Franka publishes the Panda's modified DH frames as its URDF's joint frames:
/// the library's DH table and the shared URDF must put every joint in one place.
#[test]
fn the_panda_urdf_and_its_dh_table_put_every_joint_in_one_place() {
    let fingers = [("panda_finger_joint1", 0.02), ("panda_finger_joint2", 0.02)];
    let urdf = urdf_arm(&crate::serial::shared_model("panda.urdf"), &fingers);
    let dh = Arm::from_spec(&ArmSpec::Serial(library_dh("panda")));
    for q in random_configurations(7, 200, 5) {
        assert_close(&points(&urdf, &q), &points(&dh, &q), 1e-12, "Panda URDF against DH");
    }
}

#[test]
fn a_run_records_the_points_at_q_and_q_d_and_the_end_effector_error_between_them() {
    let mut spec = preset("puma560-ctc");
    spec.simulation.t_end = 0.5;
    spec.record.series = vec![
        SeriesName::Q,
        SeriesName::Qd,
        SeriesName::Frames,
        SeriesName::FramesDesired,
        SeriesName::EeError,
    ];
    let r = run(&spec);
    let s = &r.series;
    let (frames, desired, error) =
        (s.frames.as_ref().unwrap(), s.frames_desired.as_ref().unwrap(), s.ee_error.as_ref().unwrap());
    assert_eq!((frames.len(), desired.len()), (21, 21), "3 (6 + 1) arrays each");
    let arm = Arm::from_spec(&spec.robot.actual);
    let (q, qd) = (s.q.as_ref().unwrap(), s.qd.as_ref().unwrap());
    let mut moved = 0.0_f64;
    for k in 0..s.t.len() {
        let at = |cols: &Vec<Vec<f64>>| DVector::from_fn(6, |j, _| cols[j][k]);
        let column = |cols: &Vec<Vec<f64>>| cols.iter().map(|c| c[k]).collect::<Vec<_>>();
        let (p, pd) = (column(frames), column(desired));
        assert_eq!(p, points(&arm, &at(q)), "frames at sample {k}");
        assert_eq!(pd, points(&arm, &at(qd)), "frames_desired at sample {k}");
        let d = (18..21).map(|c| (p[c] - pd[c]).powi(2)).sum::<f64>().sqrt();
        assert!((error[k] - d).abs() <= 1e-15, "ee_error at sample {k}");
        moved = moved.max(error[k]);
    }
    assert!(moved > 1e-3, "the PUMA preset starts off its reference: the error is seen ({moved})");
    // Not recorded unless asked for, and counted in the answer's size when asked.
    let plain = preset("puma560-ctc");
    assert!(!plain.record.series.contains(&SeriesName::Frames));
    assert_eq!(spec.recorded_columns(), 1 + 6 + 6 + 21 + 21 + 1);
}

/// The Cartesian metrics are those of the `ee_error` of every step: checked
/// here with the trapezoidal rule written out over a run recorded at every step.
#[test]
fn the_cartesian_metrics_are_the_end_effector_error_of_every_step() {
    for name in ["puma560-ctc", "paper-case-3"] {
        let mut spec = preset(name);
        spec.simulation.t_end = 1.0;
        spec.metrics.tail_window = 0.25;
        spec.record.every = 1;
        spec.record.series = vec![SeriesName::EeError];
        let r = run(&spec);
        let (t, e) = (&r.series.t, r.series.ee_error.as_ref().unwrap());
        assert_eq!(t.len(), 1001, "every step");
        let integral = |from: f64| {
            let mut sum = 0.0;
            for k in 1..t.len() {
                if t[k - 1] >= from - 1e-12 {
                    sum += 0.5 * (e[k - 1].powi(2) + e[k].powi(2)) * (t[k] - t[k - 1]);
                }
            }
            sum
        };
        let m = r.cartesian.as_ref().expect("asked for with ee_error");
        let close = |a: f64, b: f64, what: &str| {
            assert!((a - b).abs() <= 1e-12 * b.abs().max(1e-12), "{name}: {what}: {a} vs {b}")
        };
        close(m.rms_error, (integral(0.0) / 1.0).sqrt(), "rms");
        close(m.rms_error_tail, (integral(0.75) / 0.25).sqrt(), "tail rms");
        close(m.max_error, e.iter().cloned().fold(0.0, f64::max), "max");
        let tail_max =
            t.iter().zip(e).filter(|(t, _)| **t >= 0.75 - 1e-12).map(|(_, e)| *e).fold(0.0, f64::max);
        close(m.max_error_tail, tail_max, "tail max");
        close(m.final_error, *e.last().unwrap(), "final");
        assert!(m.max_error > 1e-3, "{name}: a visible error ({})", m.max_error);
        // Not asked for, not computed.
        spec.record.series = vec![SeriesName::Q];
        assert!(run(&spec).cartesian.is_none());
    }
}
