//! Identification end to end: logs of the UR5 and the Panda (URDF) and of the PUMA 560 (DH,
//! simulated by torquelab itself, read back through the CLI), the HTTP endpoint, and the
//! refusals of bad logs.

use std::collections::BTreeMap;
use std::process::Command;

use nalgebra::DVector;
use serde_json::{Value, json};
use torquelab::http::AppState;
use torquelab::identify::{self, Log, Settings};
use torquelab::model::{Arm, Dynamics};
use torquelab::spec::{ArmSpec, UrdfArmSpec};

use crate::serial::shared_model;
use crate::service::{config, post_json};

const BIN: &str = env!("CARGO_BIN_EXE_torquelab");

/// Sums of three sines per joint, at distinct frequencies.
fn sines(phase: f64) -> impl Fn(f64, &mut [f64], &mut [f64], &mut [f64]) {
    move |t, q, qd, qdd| {
        for j in 0..q.len() {
            (q[j], qd[j], qdd[j]) = (0.0, 0.0, 0.0);
            for h in 1..=3 {
                let w = 0.6 * (1.0 + 0.41 * j as f64) * h as f64;
                let (a, arg) = (0.7 / h as f64, w * t + phase + 1.1 * (j * h) as f64);
                q[j] += a * arg.sin();
                qd[j] += a * w * arg.cos();
                qdd[j] -= a * w * w * arg.sin();
            }
        }
    }
}

fn times(samples: usize, dt: f64) -> Vec<f64> {
    (0..samples).map(|k| k as f64 * dt).collect()
}

fn urdf(file: &str, locked: &[(&str, f64)]) -> ArmSpec {
    ArmSpec::Urdf(UrdfArmSpec {
        urdf: shared_model(file),
        locked_joints: locked.iter().map(|(n, v)| (n.to_string(), *v)).collect(),
        gravity: [0.0, 0.0, -9.81],
    })
}

/// The same URDF with every link 20% heavier (mass and inertia) and friction on every joint:
/// another robot of the same kinematics, the truth of a log.
fn heavier(arm: &ArmSpec) -> ArmSpec {
    let ArmSpec::Urdf(u) = arm else { panic!("a URDF arm") };
    let Arm::Serial(chain) = Arm::from_spec(arm) else { unreachable!() };
    let bodies: Vec<torquelab::model::UrdfBody> = (0..chain.dof())
        .map(|j| {
            let (mass, com, inertia) = chain.link_inertial(j);
            let com = com + nalgebra::Vector3::new(0.005, -0.003, 0.002);
            torquelab::model::UrdfBody {
                mass: 1.2 * mass,
                com,
                inertia: 1.2 * inertia,
                damping: 0.3 + 0.1 * j as f64,
                friction: 0.8,
            }
        })
        .collect();
    let text = torquelab::model::with_bodies(&u.urdf, &u.locked_joints, &bodies).unwrap();
    ArmSpec::Urdf(UrdfArmSpec { urdf: text, ..u.clone() })
}

/// Every base parameter within `relative` of the truth (an absolute floor for those near zero).
fn assert_base_close(id: &identify::Identification, truth: &ArmSpec, relative: f64) {
    let want = identify::base_values(truth).unwrap();
    assert_eq!(want.len(), id.base_parameters.len());
    for (i, b) in id.base_parameters.iter().enumerate() {
        let scale = want[i].abs().max(1e-3);
        assert!(
            (b.estimate - want[i]).abs() <= relative * scale,
            "{}: {} against {}",
            b.name,
            b.estimate,
            want[i]
        );
    }
}

/// The identified arm's inverse dynamics against the log's torques, at every sample.
fn assert_predicts(arm: &ArmSpec, log: &Log, relative: f64) {
    let Arm::Serial(chain) = Arm::from_spec(arm) else { panic!("a serial arm") };
    let n = chain.dof();
    let mut data = chain.data();
    let mut tau = DVector::zeros(n);
    let at = |s: &Vec<Vec<f64>>, k: usize| DVector::from_iterator(n, s.iter().map(|x| x[k]));
    for k in 0..log.len() {
        let (qd, qdd) = (log.qdot.as_ref().unwrap(), log.qddot.as_ref().unwrap());
        chain.inverse_dynamics(&mut data, &at(&log.q, k), &at(qd, k), &at(qdd, k), &mut tau);
        for j in 0..n {
            let scale = log.tau[j][k].abs().max(1.0);
            assert!(
                (tau[j] - log.tau[j][k]).abs() <= relative * scale,
                "sample {k} joint {}: {} against {}",
                j + 1,
                tau[j],
                log.tau[j][k]
            );
        }
    }
}

#[test]
fn noise_free_logs_of_the_ur5_and_the_panda_give_their_base_parameters_to_round_off() {
    let fingers = [("panda_finger_joint1", 0.0), ("panda_finger_joint2", 0.0)];
    let mut unphysical_plain = 0;
    for given in [urdf("ur5_robot.urdf", &[]), urdf("panda.urdf", &fingers)] {
        let truth = heavier(&given);
        let n = truth.dof();
        let log =
            identify::inverse_dynamics_log(&truth, &times(1500, 0.01), sines(0.0), &vec![0.0; n], 1).unwrap();
        let id = identify::identify(&given, &log, None, &Settings::default()).unwrap();
        assert_base_close(&id, &truth, 1e-8);
        // The identified URDF, built again, predicts the torques of a log it was not fitted on.
        let held =
            identify::inverse_dynamics_log(&truth, &times(500, 0.013), sines(2.0), &vec![0.0; n], 1).unwrap();
        assert_predicts(&id.arm, &held, 1e-9);
        assert!(id.links.iter().all(|l| l.physical), "{:?}", id.links);
        assert!(id.not_physical.is_none());
        // The plain least-change completion of the same base parameters (least squares in
        // the parameters' own units) is not physical: the consistent one is, with the same
        // torques (same base parameters, so the same residual).
        let model = identify::Parameterisation::of(&given).unwrap();
        let base = identify::BaseParameters::of(&model).unwrap();
        let estimate = DVector::from_iterator(base.count(), id.base_parameters.iter().map(|b| b.estimate));
        let plain = model.chain_with(&base.lift(&estimate, &model.values()));
        unphysical_plain += identify::link_checks(&plain).iter().filter(|l| !l.physical).count();
    }
    assert!(unphysical_plain > 0, "the plain completion was physical: the test shows nothing");
}

/// Where the PUMA's run starts and its sines are centred.
const HOME: [f64; 6] = [0.0, 0.785, 3.0, 0.0, 0.785, 0.0];

#[test]
fn noisy_urdf_logs_whose_least_squares_is_not_physical_get_a_physical_arm_that_fits_within_5_percent() {
    let fingers = [("panda_finger_joint1", 0.0), ("panda_finger_joint2", 0.0)];
    for given in [urdf("ur5_robot.urdf", &[]), urdf("panda.urdf", &fingers)] {
        let truth = heavier(&given);
        let n = truth.dof();
        // A short log with noise of 1% to 3% of the torques: the light wrist links' least-squares
        // parameters are outside every physical arm.
        let noise: Vec<f64> = (0..n).map(|j| if j < 3 { 0.3 } else { 0.03 }).collect();
        let log = identify::inverse_dynamics_log(&truth, &times(400, 0.01), sines(0.0), &noise, 5).unwrap();
        let id = identify::identify(&given, &log, None, &Settings::default()).unwrap();
        assert!(id.not_physical.is_some(), "least squares should not be physical on this log");
        let consistent = id.consistent_estimate.as_ref().expect("a consistent estimate");
        assert!(id.links.iter().all(|l| l.physical), "{:?}", id.links);
        // The URDF written is the consistent arm: built again, its links are physical.
        let ArmSpec::Urdf(_) = &id.arm else { panic!("a URDF arm in, a URDF arm out") };
        let Arm::Serial(chain) = Arm::from_spec(&id.arm) else { unreachable!() };
        assert!(identify::link_checks(&chain).iter().all(|l| l.physical));
        for j in 0..n {
            let (c, ls) = (consistent.residual_rms[j], id.residual_rms[j]);
            assert!(c <= 1.05 * ls, "joint {}: {c} against least squares' {ls}", j + 1);
        }
    }
}

/// A spec that runs the PUMA 560 (the library's kinematics, `truth`'s masses) under CTC along
/// sines, recording what a log holds.
fn puma_run(truth: &ArmSpec, t_end: f64) -> Value {
    let joints: Vec<Value> = (0..6)
        .map(|j| {
            let w = 0.8 + 0.35 * j as f64;
            let offset = HOME[j];
            json!({"offset": offset, "components": [
                {"amplitude": 0.5, "omega": w, "phase": 0.0},
                {"amplitude": 0.3, "omega": 2.3 * w, "phase": 1.0}]})
        })
        .collect();
    json!({
        "robot": {"nominal": truth, "actual": truth},
        "initial_state": {"q": HOME, "qdot": vec![0.0; 6]},
        "trajectory": {"type": "sinusoids", "joints": joints},
        "controller": {"type": "ctc", "kp": vec![25.0; 6], "kv": vec![10.0; 6]},
        "simulation": {"t_end": t_end, "dt": 0.001},
        "record": {"every": 10, "series": ["q", "qdot", "qddot", "tau"]}
    })
}

fn perturbed_puma() -> ArmSpec {
    let mut arm = torquelab::library::find("puma560").unwrap().arm;
    let ArmSpec::Serial(s) = &mut arm else { unreachable!() };
    for (j, l) in s.links.iter_mut().enumerate() {
        l.mass_scale = 1.0 + 0.08 * j as f64;
        l.com[2] += 0.01;
        l.coulomb_friction[0] *= 1.3;
    }
    arm
}

#[test]
fn a_simulated_puma_log_read_through_the_cli_gives_its_base_parameters() {
    let dir = tempfile::tempdir().unwrap();
    let truth = perturbed_puma();
    let spec = dir.path().join("run.json");
    std::fs::write(&spec, puma_run(&truth, 12.0).to_string()).unwrap();
    let log = dir.path().join("log.csv");
    let run = Command::new(BIN)
        .args(["run", spec.to_str().unwrap(), "--format", "csv", "--output", log.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let arm_out = dir.path().join("arm.json");
    let out = Command::new(BIN)
        .args([
            "identify",
            log.to_str().unwrap(),
            "--arm",
            "puma560",
            "--format",
            "json",
            "--arm-out",
            arm_out.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let id: Value = serde_json::from_slice(&out.stdout).unwrap();
    let want = identify::base_values(&truth).unwrap();
    for (i, b) in id["base_parameters"].as_array().unwrap().iter().enumerate() {
        let got = b["estimate"].as_f64().unwrap();
        assert!(
            (got - want[i]).abs() <= 1e-8 * want[i].abs().max(1e-3),
            "{}: {got} against {}",
            b["name"],
            want[i]
        );
    }
    // The arm written beside it is a spec arm: it runs as the nominal model of the same spec.
    let arm: ArmSpec = serde_json::from_slice(&std::fs::read(&arm_out).unwrap()).unwrap();
    let columns = torquelab::logs::read(&std::fs::read(&log).unwrap()).unwrap();
    let log = Log::from_columns(columns, 6).unwrap();
    assert_predicts(&arm, &log, 1e-9);
    let mut spec: torquelab::spec::SimulationSpec = serde_json::from_value(puma_run(&truth, 0.5)).unwrap();
    spec.robot.nominal = arm;
    spec.validate(&torquelab::spec::Limits::default()).unwrap();
}

#[test]
fn the_cli_refuses_a_misnamed_column_with_exit_2_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("log.csv");
    let header = "t,q_1,q_2,q_3,q_4,q_5,q_6,tau_1,tau_2,tau_3,tau_4,torque_5,tau_6";
    let rows: String = (0..20).map(|k| format!("{},{}\n", k as f64 * 0.01, ["0.1"; 12].join(","))).collect();
    std::fs::write(&log, format!("{header}\n{rows}")).unwrap();
    let out =
        Command::new(BIN).args(["identify", log.to_str().unwrap(), "--arm", "puma560"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("column tau_5 is missing"), "{stderr}");
}

/// A log as the HTTP request's columns.
fn columns(log: &Log) -> BTreeMap<String, Vec<f64>> {
    let mut c = BTreeMap::from([("t".to_string(), log.t.clone())]);
    for j in 0..log.q.len() {
        c.insert(format!("q_{}", j + 1), log.q[j].clone());
        c.insert(format!("qdot_{}", j + 1), log.qdot.as_ref().unwrap()[j].clone());
        c.insert(format!("qddot_{}", j + 1), log.qddot.as_ref().unwrap()[j].clone());
        c.insert(format!("tau_{}", j + 1), log.tau[j].clone());
    }
    c
}

#[tokio::test]
async fn post_identify_answers_with_the_estimates_and_refuses_bad_logs_by_pointer() {
    let state = AppState::new(config());
    let truth = perturbed_puma();
    let noise = [0.2, 0.3, 0.1, 0.02, 0.02, 0.01];
    let log = identify::inverse_dynamics_log(&truth, &times(1200, 0.01), sines(0.0), &noise, 3).unwrap();
    let held = identify::inverse_dynamics_log(&truth, &times(600, 0.01), sines(1.5), &noise, 4).unwrap();
    let given = torquelab::library::find("puma560").unwrap().arm;
    let request = json!({"arm": given, "log": columns(&log), "held_out": columns(&held)});
    let reply = post_json(&state, "/v1/identify", &request).await;
    assert_eq!(reply.status, 200, "{}", String::from_utf8_lossy(&reply.body));
    let id = reply.json();
    let r = id["base_parameters"].as_array().unwrap().len();
    assert_eq!(id["covariance"].as_array().unwrap().len(), r);
    for (j, rms) in id["held_out_residual_rms"].as_array().unwrap().iter().enumerate() {
        assert!(rms.as_f64().unwrap() <= 1.2 * noise[j], "joint {}: {rms}", j + 1);
    }
    // Every problem of a log at once, each at its pointer.
    let mut bad = columns(&log);
    bad.remove("tau_2");
    bad.get_mut("t").unwrap()[7] = bad["t"][6];
    bad.insert("q_7".into(), vec![0.0; log.len()]);
    let reply = post_json(&state, "/v1/identify", &json!({"arm": given, "log": bad})).await;
    let problem = reply.problem(422);
    let pointers: Vec<&str> =
        problem["errors"].as_array().unwrap().iter().map(|e| e["pointer"].as_str().unwrap()).collect();
    for want in ["/log/tau_2", "/log/q_7"] {
        assert!(pointers.contains(&want), "{want} in {pointers:?}");
    }
    // Time is checked once the columns are all there.
    let mut bad = columns(&log);
    bad.get_mut("t").unwrap()[7] = bad["t"][6];
    let problem = post_json(&state, "/v1/identify", &json!({"arm": given, "log": bad})).await.problem(422);
    assert_eq!(problem["errors"][0]["pointer"], "/log/t/7");
    // A joint that never moves: the parameters it carries are named.
    let mut still = log.clone();
    for k in 0..still.len() {
        still.q[5][k] = 0.0;
        still.qdot.as_mut().unwrap()[5][k] = 0.0;
        still.qddot.as_mut().unwrap()[5][k] = 0.0;
    }
    let problem =
        post_json(&state, "/v1/identify", &json!({"arm": given, "log": columns(&still)})).await.problem(422);
    let detail = problem["errors"][0]["detail"].as_str().unwrap();
    assert!(detail.contains("_6"), "{detail}");
    // The elbow's closed form has no links to identify.
    let elbow = torquelab::library::find("paper-elbow").unwrap().arm;
    let problem =
        post_json(&state, "/v1/identify", &json!({"arm": elbow, "log": columns(&log)})).await.problem(422);
    assert_eq!(problem["errors"][0]["pointer"], "/arm");
    // A bad setting.
    let mut only_q = columns(&log);
    only_q.retain(|k, _| !k.starts_with("qd"));
    let request = json!({"arm": given, "log": only_q, "settings": {"cutoff_hz": 80.0}});
    let problem = post_json(&state, "/v1/identify", &request).await.problem(422);
    assert_eq!(problem["errors"][0]["pointer"], "/settings/cutoff_hz");
}

#[test]
fn excite_writes_a_fourier_trajectory_that_runs_and_beats_a_plain_sinusoid() {
    let dir = tempfile::tempdir().unwrap();
    let trajectory = dir.path().join("trajectory.json");
    let out = Command::new(BIN)
        .args(["excite", "--arm", "puma560", "--harmonics", "3", "--samples", "60", "--generations", "30"])
        .args(["--trajectory-out", trajectory.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let design: Value = serde_json::from_slice(&out.stdout).unwrap();
    let (optimised, plain) =
        (design["condition_number"].as_f64().unwrap(), design["sinusoid_condition_number"].as_f64().unwrap());
    assert!(optimised <= 0.5 * plain, "{optimised} against {plain}");
    // The trajectory runs as a spec's reference, starting where it starts.
    let fourier: Value = serde_json::from_slice(&std::fs::read(&trajectory).unwrap()).unwrap();
    assert_eq!(fourier["type"], "fourier");
    let mut spec = puma_run(&torquelab::library::find("puma560").unwrap().arm, 0.2);
    spec["trajectory"] = fourier;
    let spec_path = dir.path().join("spec.json");
    std::fs::write(&spec_path, spec.to_string()).unwrap();
    let run =
        Command::new(BIN).args(["run", spec_path.to_str().unwrap(), "--format", "csv"]).output().unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    // Settings out of range are refused by name, exit 2.
    let out = Command::new(BIN).args(["excite", "--arm", "puma560", "--range=-1"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("/settings/range"));
}
