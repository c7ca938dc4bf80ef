//! Library arms, the actual arm as the nominal with changes, and presets by name: a spec, tune or
//! league written with them is the one written out in full (the same run, the same hash), on the
//! server and the CLI alike, and every wrong name or pointer is named at once.

use serde_json::{Value, json};
use torquelab::http::AppState;

use crate::service::{config, get, post_json, wait_for_job};

const BIN: &str = env!("CARGO_BIN_EXE_torquelab");

/// The PUMA 560 preset for a fifth of a second, its actual arm 20% heavier link by link and
/// its drives' viscous friction doubled: as references.
fn with_references() -> Value {
    json!({
        "preset": "puma560-ctc",
        "robot": {
            "nominal": {"model": "library", "name": "puma560"},
            "actual": {"model": "nominal", "set": {"/links/*/mass_scale": 1.2},
                       "scale": {"/links/*/viscous_friction": 2.0}}
        },
        "simulation": {"t_end": 0.2},
        "record": {"every": 20}
    })
}

/// The same, written out in full.
fn in_full() -> Value {
    let mut spec = serde_json::to_value(torquelab::presets::find("puma560-ctc").unwrap().spec).unwrap();
    let puma = serde_json::to_value(torquelab::library::find("puma560").unwrap().arm).unwrap();
    let mut actual = puma.clone();
    for link in actual["links"].as_array_mut().unwrap() {
        link["mass_scale"] = json!(1.2);
        link["viscous_friction"] = json!(2.0 * link["viscous_friction"].as_f64().unwrap());
    }
    spec["robot"]["nominal"] = puma;
    spec["robot"]["actual"] = actual;
    spec["simulation"]["t_end"] = json!(0.2);
    spec["record"]["every"] = json!(20);
    spec
}

#[tokio::test]
async fn a_spec_with_references_is_the_spec_written_out() {
    let state = AppState::new(config());
    let short = post_json(&state, "/v1/simulations", &with_references()).await;
    assert_eq!(short.status, 200, "{}", String::from_utf8_lossy(&short.body));
    assert_eq!(short.json()["resolved"]["spec"], in_full(), "the answer shows the arm in full");
    let full = post_json(&state, "/v1/simulations", &in_full()).await;
    assert_eq!(full.status, 200, "{}", String::from_utf8_lossy(&full.body));
    let (short, full) = (short.json(), full.json());
    assert_eq!(short["spec_hash"], full["spec_hash"], "the same spec");
    assert_eq!(short["metrics"], full["metrics"]);
    assert_eq!(short["status"], "completed");
    // The heavier arm is the plant: the run differs from the preset's own.
    let mut preset = serde_json::to_value(torquelab::presets::find("puma560-ctc").unwrap().spec).unwrap();
    preset["simulation"]["t_end"] = json!(0.2);
    preset["record"]["every"] = json!(20);
    let own = post_json(&state, "/v1/simulations", &preset).await.json();
    assert_ne!(own["metrics"]["rms_error"], short["metrics"]["rms_error"]);
}

#[test]
fn the_cli_resolves_and_runs_references_as_the_server_does() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("spec.json");
    std::fs::write(&path, with_references().to_string()).unwrap();
    let out = std::process::Command::new(BIN).arg("resolve").arg(&path).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let resolved: Value = serde_json::from_slice(&out.stdout).unwrap();
    let full: torquelab::spec::SimulationSpec = serde_json::from_value(in_full()).unwrap();
    assert_eq!(resolved, serde_json::to_value(full).unwrap(), "the resolved spec shows the arm in full");
    let out = std::process::Command::new(BIN).args(["run", "--format", "json"]).arg(&path).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let run: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(run["status"], "completed");

    std::fs::write(&path, json!({"robot": {"nominal": {"model": "library", "name": "puma"}}}).to_string())
        .unwrap();
    for command in ["resolve", "run"] {
        let out = std::process::Command::new(BIN).arg(command).arg(&path).output().unwrap();
        assert_eq!(out.status.code(), Some(2), "{command}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("/robot/nominal/name: no library model named \"puma\""), "{command}: {err}");
    }
}

#[tokio::test]
async fn every_wrong_reference_is_named_at_once_with_what_would_do() {
    let state = AppState::new(config());
    let body = json!({
        "robot": {
            "nominal": {"model": "library", "name": "pumaa560"},
            "actual": {"model": "library", "name": "puma560", "scale": {"/links/6/mass_scale": 1.2}}
        },
        "controller": {"type": "ctc", "kp": [1]}
    });
    let r = post_json(&state, "/v1/simulations", &body).await;
    let problem = r.problem(422);
    let errors = problem["errors"].as_array().unwrap();
    let at = |pointer: &str| {
        errors
            .iter()
            .find(|e| e["pointer"] == pointer)
            .unwrap_or_else(|| panic!("nothing at {pointer}: {problem}"))["detail"]
            .as_str()
            .unwrap()
            .to_string()
    };
    assert!(at("/robot/nominal/name").contains("did you mean \"puma560\""), "{problem}");
    assert!(at("/robot/actual/scale/~1links~16~1mass_scale").contains("\"/links\" has 6 items"), "{problem}");
    // The document's schema names the library's models, so a validator refuses the typo too.
    let doc = torquelab::http::openapi();
    let names = &doc["components"]["schemas"]["ArmSpec_library"]["properties"]["name"]["enum"];
    assert!(names.as_array().unwrap().contains(&json!("puma560")), "{names}");
    assert!(!names.as_array().unwrap().contains(&json!("pumaa560")));
    // A preset that is not one, and a change to a tagged member that does not say its kind.
    let body = json!({"preset": "puma560-ctc", "controller": {"kp": [1, 1, 1, 1, 1, 1]}});
    let problem = post_json(&state, "/v1/simulations", &body).await.problem(422);
    assert_eq!(problem["errors"][0]["pointer"], "/controller", "{problem}");
}

/// A sweep whose base is a preset and whose pointers are wildcards: stored, run and read back with
/// the arm in full.
#[tokio::test]
async fn a_job_takes_a_preset_as_its_base_and_stores_it_resolved() {
    let state = AppState::new(config());
    let sweep = json!({
        "kind": "sweep",
        "base": {"preset": "puma560-ctc", "simulation": {"t_end": 0.1}, "record": {"every": 50},
                 "robot": {"actual": {"model": "nominal", "set": {"/links/2/mass_scale": 1.5}}}},
        "parameters": [{"pointer": "/controller/kp/*", "values": {"type": "list", "values": [20.0, 40.0]}}]
    });
    let r = post_json(&state, "/v1/jobs", &sweep).await;
    assert_eq!(r.status, 202, "{}", String::from_utf8_lossy(&r.body));
    let location = r.headers["location"].to_str().unwrap().to_string();
    let job = wait_for_job(&state, &location).await;
    assert_eq!(job["progress"]["state"], "completed", "{job}");
    assert_eq!(job["progress"]["done"], 2, "{job}");
    let run = get(&state, &format!("{location}/runs/1")).await.json();
    assert_eq!(run["status"], "completed", "{run}");
    let spec = &run["resolved"]["spec"];
    assert_eq!(spec["robot"]["actual"]["model"], "serial", "the arm in full: {spec}");
    assert_eq!(spec["robot"]["actual"]["links"][2]["mass_scale"], 1.5, "{spec}");
    assert_eq!(spec["robot"]["actual"]["links"][1]["mass_scale"], 1.0, "{spec}");
    assert_eq!(spec["controller"]["kp"], json!([40.0, 40.0, 40.0, 40.0, 40.0, 40.0]));
}
