//! Limits on work, in what it costs: a run, a synchronous answer and a job are
//! refused by their predicted CPU-seconds, the 422 saying the estimate, the
//! limit and what drives it at the field to change, before any work is done;
//! an accepted job's answer carries its estimate.

use std::time::{Duration, Instant};

use serde_json::{Value, json};
use torquelab::http::{AppState, ServeConfig};
use torquelab::spec::SimulationSpec;
use torquelab::spec::cost::RunCost;

use crate::service::{config, post_json};

/// The elbow under the fuzzy compensator on a 15,625-rule product grid (five
/// sets on each of six inputs): about half a millisecond a step.
fn rule_grid(t_end: f64) -> Value {
    json!({
        "controller": {"type": "ctc_fuzzy", "kp": [8, 8], "kv": [5.5, 5.5], "rules": "product_grid",
                       "inputs": ["e", "edot", "qddot"]},
        "simulation": {"t_end": t_end},
        "record": {"every": 100, "series": ["e"]}
    })
}

fn fitted(spec: &Value) -> SimulationSpec {
    let mut spec: SimulationSpec = serde_json::from_value(spec.clone()).unwrap();
    spec.fit_defaults_to_arm();
    spec
}

#[tokio::test]
async fn a_run_costlier_than_the_synchronous_limit_is_sent_to_the_jobs_endpoint_with_its_estimate() {
    let state = AppState::new(config());
    let spec = rule_grid(100.0);
    let cost = RunCost::of(&fitted(&spec));
    assert!(cost.cpu_s > 30.0 && cost.steps == 1e5, "{cost:?}");
    let started = Instant::now();
    let p = post_json(&state, "/v1/simulations", &spec).await.problem(422);
    assert!(started.elapsed() < Duration::from_secs(5), "refused before any work: {:?}", started.elapsed());
    assert_eq!(p["errors"][0]["pointer"], "/controller/sets", "the rules drive the cost: {p}");
    let detail = p["errors"][0]["detail"].as_str().unwrap();
    for part in [&format!("{:.3} CPU-s", cost.cpu_s), "limit of 30 CPU-s", "15625 rules", "POST /v1/jobs"] {
        assert!(detail.contains(part), "{part:?} missing from {detail:?}");
    }
    // Under a higher synchronous limit the same run is refused by the per-run limit alone
    // when that is lower, and accepted as a job when it is not.
    let state = AppState::new(ServeConfig { max_sync_cost: 1e6, max_run_cost: 10.0, ..config() });
    let p = post_json(&state, "/v1/simulations", &spec).await.problem(422);
    assert!(p.to_string().contains("limit of 10 CPU-s per run"), "{p}");
    let p =
        post_json(&state, "/v1/jobs", &json!({"kind": "batch", "specs": [spec.clone()]})).await.problem(422);
    assert_eq!(p["errors"][0]["pointer"], "/specs/0/controller/sets", "{p}");
    let state = AppState::new(config());
    let accepted = post_json(&state, "/v1/jobs", &json!({"kind": "batch", "specs": [rule_grid(0.01)]})).await;
    assert_eq!(accepted.status, 202);
}

#[tokio::test]
async fn a_job_that_orders_days_of_compute_is_refused_and_an_accepted_one_states_its_estimate() {
    let state = AppState::new(config());
    // 20,000 runs of 5,000,000 steps each: every run within every per-run limit.
    let long = json!({"simulation": {"t_end": 5000.0}, "record": {"every": 1000, "series": ["e"]}});
    let per_run = RunCost::of(&fitted(&long)).cpu_s;
    assert!(per_run < 600.0, "{per_run}");
    let study = json!({"kind": "monte_carlo", "base": long, "samples": 20000, "seed": 1,
                       "parameters": [{"pointer": "/robot/actual/m2", "distribution": {"type": "uniform", "low": 7, "high": 9}}]});
    let started = Instant::now();
    let p = post_json(&state, "/v1/jobs", &study).await.problem(422);
    assert!(started.elapsed() < Duration::from_secs(30), "{:?}", started.elapsed());
    assert_eq!(p["errors"][0]["pointer"], "/samples", "{p}");
    let detail = p["errors"][0]["detail"].as_str().unwrap();
    assert!(detail.contains("20000 runs") && detail.contains("limit of 36000 CPU-s per job"), "{detail}");
    assert!(20000.0 * per_run > 36000.0);
    let list = crate::service::get(&state, "/v1/jobs").await.json();
    assert_eq!(list["total"], 0, "nothing was queued");
    // An accepted job answers with the sum of its runs' estimates.
    let specs = [json!({"simulation": {"t_end": 2.0}}), rule_grid(0.05)];
    let answer = post_json(&state, "/v1/jobs", &json!({"kind": "batch", "specs": specs})).await;
    assert_eq!(answer.status, 202);
    let want: f64 = specs.iter().map(|s| RunCost::of(&fitted(s)).cpu_s).sum();
    let got = answer.json()["estimated_cpu_s"].as_f64().unwrap();
    assert!((got - want).abs() <= 1e-12 * want, "{got} vs {want}");
    // A tune's estimate counts every run it plans, its later generations too.
    let tune: Value = serde_json::from_str(
        &std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/examples/tuning/elbow-gains.json"))
            .unwrap(),
    )
    .unwrap();
    let answer = post_json(&state, "/v1/jobs", &tune).await;
    assert_eq!(answer.status, 202);
    let brief = answer.json();
    let runs = brief["progress"]["total"].as_f64().unwrap();
    let one = RunCost::of(&fitted(&tune["base"])).cpu_s;
    let estimate = brief["estimated_cpu_s"].as_f64().unwrap();
    assert!(
        estimate > 0.5 * runs * one && estimate < 2.0 * runs * one,
        "{estimate} for {runs} runs of {one}"
    );
}

#[tokio::test]
async fn answers_are_bounded_in_numbers_and_the_refusal_says_how_to_ask_for_less() {
    let state = AppState::new(ServeConfig { max_joints: 5000, ..config() });
    // The PUMA 560, every series at every step for 100 s: 100,001 samples of 192 columns.
    let mut puma = serde_json::to_value(torquelab::presets::find("puma560-ctc").unwrap().spec).unwrap();
    puma["simulation"]["t_end"] = json!(100.0);
    puma["record"] = json!({"every": 1});
    let started = Instant::now();
    let p =
        post_json(&state, "/v1/jobs", &json!({"kind": "batch", "specs": [puma.clone()]})).await.problem(422);
    assert_eq!(p["errors"][0]["pointer"], "/specs/0/record/every", "{p}");
    let detail = p["errors"][0]["detail"].as_str().unwrap();
    assert!(
        detail.contains("more than the limit of 4000000") && detail.contains("/record/series"),
        "{detail}"
    );
    let columns = fitted(&puma).recorded_columns();
    assert!(detail.contains(&format!("100001 samples of {columns} columns")), "{detail}");
    // Fewer series fit.
    puma["record"] = json!({"every": 1, "series": ["e", "tau"]});
    let accepted = post_json(&state, "/v1/jobs", &json!({"kind": "batch", "specs": [puma]})).await;
    assert_eq!(accepted.status, 202, "{}", String::from_utf8_lossy(&accepted.body));
    // An inspection of 3,000 joints would answer 9 million numbers (166 MB of JSON).
    let inspect = json!({"robot": crate::service::chain(3000), "q": vec![0.0; 3000]});
    let p = post_json(&state, "/v1/inspect", &inspect).await.problem(422);
    assert_eq!(p["errors"][0]["pointer"], "/robot", "{p}");
    assert!(p.to_string().contains("holds 9012002 numbers"), "{p}");
    assert!(started.elapsed() < Duration::from_secs(10), "refused before any work: {:?}", started.elapsed());
    let inspect = json!({"robot": crate::service::chain(300), "q": vec![0.0; 300]});
    assert_eq!(post_json(&state, "/v1/inspect", &inspect).await.status, 200);
}

/// A URDF of `links` links joined by fixed joints but the last, a revolute one.
fn urdf_of_fixed_links(links: usize) -> String {
    let mut text = String::from("<robot name=\"long\">");
    for k in 0..links {
        text += &format!(
            "<link name=\"l{k}\"><inertial><mass value=\"1\"/><inertia ixx=\"0.01\" iyy=\"0.01\" izz=\"0.01\" ixy=\"0\" ixz=\"0\" iyz=\"0\"/></inertial></link>"
        );
        if k > 0 {
            text += &format!(
                "<joint name=\"j{k}\" type=\"{}\"><parent link=\"l{}\"/><child link=\"l{k}\"/><axis xyz=\"0 0 1\"/></joint>",
                if k + 1 == links { "revolute" } else { "fixed" },
                k - 1
            );
        }
    }
    text + "</robot>"
}

#[tokio::test]
async fn urdf_beyond_its_size_or_link_limit_is_refused_before_it_is_parsed() {
    let state = AppState::new(ServeConfig { max_urdf_links: 100, ..config() });
    let arm = |links| json!({"model": "urdf", "urdf": urdf_of_fixed_links(links)});
    let p = post_json(&state, "/v1/inspect", &json!({"robot": arm(101), "q": []})).await.problem(422);
    assert_eq!(p["errors"][0]["pointer"], "/robot/urdf", "{p}");
    assert!(p.to_string().contains("101 <link> elements, more than the limit of 100"), "{p}");
    let spec = json!({"robot": {"nominal": arm(101), "actual": arm(2)}});
    let p = post_json(&state, "/v1/simulations", &spec).await.problem(422);
    assert_eq!(p["errors"][0]["pointer"], "/robot/nominal/urdf", "{p}");
    let state = AppState::new(ServeConfig { max_urdf_bytes: 10_000, ..config() });
    let big = arm(80);
    let p = post_json(&state, "/v1/inspect", &json!({"robot": big, "q": []})).await.problem(422);
    assert!(p.to_string().contains("more than the limit of 10000 bytes"), "{p}");
    // Within both limits the fixed links merge into one body on one joint.
    let state = AppState::new(config());
    let r = post_json(&state, "/v1/inspect", &json!({"robot": arm(101), "q": [0.0]})).await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    assert_eq!(r.json()["dof"], 1);
}
