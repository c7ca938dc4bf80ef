//! Tune jobs beyond the per-store rules (`conformance.rs`): the same result on
//! SQLite and on PostgreSQL with the runs done by separate worker processes;
//! bad requests refused whole, every problem named, before anything runs.

use std::time::{Duration, Instant};

use serde_json::{Value, json};
use torquelab::http::AppState;

use crate::cli::Server;
use crate::cluster::Worker;
use crate::conformance::{small_tune, tune_result};
use crate::durability::http;
use crate::postgres::Postgres;
use crate::service::{config, get, post_json};

fn finished(server: &Server, id: &str) -> Value {
    let deadline = Instant::now() + Duration::from_secs(300);
    loop {
        let v: Value = http().get(server.url(&format!("/v1/jobs/{id}"))).send().unwrap().json().unwrap();
        if v["progress"]["done"] == v["progress"]["total"] && v["tune"]["finished"] == true {
            return v;
        }
        assert!(Instant::now() < deadline, "the tune did not finish: {v}");
        std::thread::sleep(Duration::from_millis(25));
    }
}

fn submit(server: &Server, body: &Value) -> String {
    let r = http().post(server.url("/v1/jobs")).json(body).send().unwrap();
    assert_eq!(r.status(), 202);
    r.json::<Value>().unwrap()["id"].as_str().unwrap().to_string()
}

#[test]
fn a_tune_gives_the_same_result_on_sqlite_and_on_postgresql_with_its_runs_on_worker_processes() {
    let pg = Postgres::start();
    let api = Server::start(&["--database-url", &pg.url, "--api-only"]);
    let _workers = [Worker::start(&pg.url, &[]), Worker::start(&pg.url, &[])];
    let single = Server::start(&[]);
    let shared = submit(&api, &small_tune());
    let local = submit(&single, &small_tune());
    let (shared, local) = (finished(&api, &shared), finished(&single, &local));
    assert_eq!(shared["progress"]["state"], "completed");
    assert_eq!(tune_result(&shared), tune_result(&local));
    let report = &shared["tune"];
    assert_eq!(report["evaluated"].as_u64().unwrap() + report["pruned"].as_u64().unwrap(), 18);
    let saved = report["runs_saved_by_pruning"].as_u64().unwrap();
    let skipped = shared["runs"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r["message"].as_str().is_some_and(|m| m.starts_with("pruned")))
        .count();
    assert_eq!(saved as usize, skipped, "the report counts the runs pruning skipped");
}

#[tokio::test]
async fn bad_tune_requests_are_refused_whole_with_every_problem_named() {
    let state = AppState::new(config());
    let bad = json!({
        "kind": "tune",
        "parameters": [
            {"pointer": "/controller/kp/0", "low": 50, "high": 10},
            {"pointer": "/controller/kv/0", "low": 0, "high": 10, "scale": "log"},
            {"pointer": "/controller/type", "low": 1, "high": 2},
            {"pointer": "/controller/kpp/1", "low": 1, "high": 2},
            {"pointer": "/simulation/t_end", "pointers": ["/simulation/dt"], "low": 1, "high": 2}
        ],
        "uncertainty": {},
        "objective": {"metric": "rms_eror_tail", "over": {"cvar": 1.5}},
        "constraints": [{"metric": "max_abs_torque", "at_most": -1}],
        "optimiser": {"population": 1}
    });
    let r = post_json(&state, "/v1/jobs", &bad).await;
    let p = r.problem(422);
    let pointers: Vec<&str> =
        p["errors"].as_array().unwrap().iter().map(|e| e["pointer"].as_str().unwrap()).collect();
    for expected in [
        "/parameters/0/high",
        "/parameters/1/low",
        "/parameters/2/pointer",
        "/parameters/3/pointer",
        "/parameters/4",
        "/uncertainty",
        "/objective/metric",
        "/objective/over/cvar",
        "/constraints/0/at_most",
        "/optimiser/population",
    ] {
        assert!(pointers.contains(&expected), "{expected} missing from {pointers:?}: {p}");
    }
    let text = p.to_string();
    assert!(text.contains("did you mean \\\"rms_error_tail\\\""), "{text}");
    assert!(text.contains("did you mean \\\"/controller/kp/1\\\""), "{text}");

    let mut none = small_tune();
    none["parameters"] = json!([]);
    let p = post_json(&state, "/v1/jobs", &none).await.problem(422);
    assert_eq!(p["errors"][0]["pointer"], "/parameters", "{p}");

    // Above --study-above-runs a tune is a study, held to --max-study-runs (10^7): 4 x 10^6
    // candidates on three members are over it.
    let mut over_budget = small_tune();
    over_budget["optimiser"]["budget"] = json!({"evaluations": 4_000_000});
    let p = post_json(&state, "/v1/jobs", &over_budget).await.problem(422);
    assert_eq!(p["errors"][0]["pointer"], "/optimiser/budget", "{p}");
    assert!(p.to_string().contains("over the limit of 10000000 runs"), "{p}");

    let mut corner = small_tune();
    corner["parameters"][1]["low"] = json!(-5.0);
    corner["parameters"][1]["scale"] = json!("linear");
    let p = post_json(&state, "/v1/jobs", &corner).await.problem(422);
    assert!(p.to_string().contains("low end"), "a negative Kv at the low end is refused: {p}");

    // Absurd sizes are refused from their counts, before a member is built.
    let mut absurd = small_tune();
    absurd["uncertainty"]["monte_carlo"]["samples"] = json!(1_000_000_000_000_000u64);
    absurd["optimiser"]["population"] = json!(u64::MAX);
    let p = post_json(&state, "/v1/jobs", &absurd).await.problem(422);
    assert!(p.to_string().contains("more than 2^64"), "{p}");

    // A scenario that replaces what a tuned pointer addresses is refused, not run without it.
    let mut replaced = small_tune();
    replaced["base"]["robot"] = json!({"payload": {"mass": 1.0}});
    replaced["parameters"]
        .as_array_mut()
        .unwrap()
        .push(json!({"pointer": "/robot/payload/mass", "low": 0.5, "high": 2.0}));
    replaced["uncertainty"]["scenarios"][0]["patch"] = json!({"robot": {"payload": null}});
    let p = post_json(&state, "/v1/jobs", &replaced).await.problem(422);
    assert!(p.to_string().contains("addresses no real number in scenario heavy forearm"), "{p}");

    let list = get(&state, "/v1/jobs").await.json();
    assert_eq!(list["total"], 0, "nothing was stored");
}

/// Every tuning example plans within the target's 3,000 runs from its preset
/// (so `cargo xtask docs tuning` runs what the page says).
#[test]
fn the_tuning_examples_start_from_their_presets_within_three_thousand_runs() {
    for (file, preset) in
        [("paper-case-3.json", "paper-case-3-reproduced"), ("puma560-ctc-fuzzy.json", "puma560-ctc-fuzzy")]
    {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/tuning").join(file);
        let request: torquelab::job::JobRequest =
            torquelab::document::parse_json_all(&std::fs::read(&path).unwrap()).unwrap();
        let torquelab::job::JobRequest::Tune(spec) = request else { panic!("{file} is no tune") };
        assert_eq!(spec.base, torquelab::presets::find(preset).unwrap().spec, "{file}");
        let plan = torquelab::tune::TunePlan::new(&spec, &torquelab::spec::Limits::default(), 3000).unwrap();
        assert!(plan.validation_layout().end <= 3000, "{file}");
        // Each is also judged on a shifted set, beyond every training draw of what it shifts.
        let shifted = spec.validation.as_ref().and_then(|v| v.shifted.as_ref()).expect("a shifted set");
        assert!(!plan.shifted.is_empty() && !shifted.parameters.is_empty(), "{file}");
        let training = &spec.uncertainty.monte_carlo.as_ref().unwrap().parameters;
        for p in &shifted.parameters {
            let low = |d: &torquelab::sweep::Distribution| match d {
                torquelab::sweep::Distribution::Uniform { low, high } => (*low, *high),
                other => panic!("{file}: a uniform shift, not {other:?}"),
            };
            let (shifted_low, _) = low(&p.distribution);
            if let Some(t) = training.iter().find(|t| t.pointer == p.pointer) {
                assert!(
                    shifted_low >= low(&t.distribution).1,
                    "{file}: {} overlaps its training range",
                    p.pointer
                );
            }
        }
    }
}

/// The first generation of the PUMA example holds gains whose 24 x 24
/// Hamiltonian the unbounded eigenvalue iteration never finished on (the
/// tune's driver hung there): checking every run of it now returns.
#[test]
fn checking_the_riccati_equation_of_every_first_generation_candidate_returns() {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/tuning/puma560-ctc-fuzzy.json");
    let request: torquelab::job::JobRequest =
        torquelab::document::parse_json_all(&std::fs::read(path).unwrap()).unwrap();
    let torquelab::job::JobRequest::Tune(spec) = request else { panic!() };
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let plan = torquelab::tune::TunePlan::new(&spec, &torquelab::spec::Limits::default(), 3000).unwrap();
        let (_, next) = torquelab::tune::study::replay(&plan, &[], false);
        let _ = tx.send((next.append.len(), next.not_run));
    });
    let (appended, not_run) = rx.recv_timeout(Duration::from_secs(120)).expect("the Riccati checks hang");
    assert_eq!(appended, 9 + 8 * 9, "the reference's runs and generation 0's");
    assert!(not_run.iter().all(|(_, why)| why.starts_with("not run: ")), "{not_run:?}");
}

/// A node's driver of tunes ends with the node. It used to live on after `Node::shutdown`,
/// holding the store (and so its writer thread) until the runtime ended: one more for each node a
/// process starts on one runtime (`benches/tuning.rs` starts one per iteration; the service's
/// nodes take the same stop from their shutdown signal).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_local_node_stops_its_driver_of_tunes_and_lets_its_store_go() {
    use std::sync::Arc;
    use torquelab::job::JobRequest;
    use torquelab::jobs::{Lookup, Submission};
    use torquelab::spec::Limits;

    let limits = Limits::default();
    let node = torquelab::node::Node::local(1, limits).unwrap();
    let request: JobRequest = serde_json::from_value(small_tune()).unwrap();
    let expanded = torquelab::job::expand_job(&request, &limits, 10_000).unwrap();
    let submission = Submission {
        request: Some(request.clone()),
        planned_total: Some(expanded.total),
        ..Submission::of(request.kind())
    };
    let (job, _) = node.jobs.submit(submission, expanded.runs).await.unwrap();
    // Stopped while the tune is under way: some of its runs are done, not all of them.
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let Lookup::Found(now) = node.jobs.lookup(job.id).await.unwrap() else { panic!("the tune vanished") };
        if now.progress.done >= 2 {
            assert!(now.progress.done < now.progress.total, "the tune ended before the node was stopped");
            break;
        }
        assert!(Instant::now() < deadline, "no run of the tune finished");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let store = Arc::clone(node.jobs.store());
    tokio::time::timeout(Duration::from_secs(30), node.shutdown()).await.expect("the node stops");
    assert_eq!(Arc::strong_count(&store), 1, "something of the stopped node still holds its store");
}
