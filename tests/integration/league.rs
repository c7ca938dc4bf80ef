//! Leagues end to end: the same league locally and on a server gives the same
//! tables; a bad league is refused whole, every problem at its place.

use serde_json::{Value, json};
use torquelab::http::AppState;

use crate::service::{config, fresh_data_dir, post_json};

const BIN: &str = env!("CARGO_BIN_EXE_torquelab");
const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn small_league() -> Value {
    let text = std::fs::read_to_string(format!("{ROOT}/examples/league/elbow-small.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn torquelab(args: &[&str]) -> std::process::Output {
    std::process::Command::new(BIN).args(args).current_dir(ROOT).output().unwrap()
}

#[test]
fn a_league_runs_locally_and_on_a_server_with_the_same_tables() {
    let dir = fresh_data_dir();
    let (report, csv) = (dir.join("league.json"), dir.join("league.csv"));
    let file = format!("{ROOT}/examples/league/elbow-small.json");
    let local = torquelab(&[
        "league",
        &file,
        "--quiet",
        "--report",
        report.to_str().unwrap(),
        "--csv",
        csv.to_str().unwrap(),
    ]);
    assert!(local.status.success(), "{}", String::from_utf8_lossy(&local.stderr));
    let text = String::from_utf8_lossy(&local.stdout).to_string();
    assert!(text.contains("3 controllers on 2 scenarios") && text.contains("standings"), "{text}");
    let report: Value = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(report["finished"], true);
    let cells = report["cells"].as_array().unwrap();
    assert_eq!(cells.len(), 6);
    for cell in cells {
        assert_eq!(cell["state"], "done", "{cell}");
        assert_eq!(cell["judged"]["samples"], 3);
        assert!(cell["rank"].as_u64().is_some_and(|r| (1..=3).contains(&r)), "{cell}");
        // Three optimiser seeds per cell (the default): the score is their median, with their range.
        let seeds = cell["seeds"].as_array().unwrap();
        let numbers: Vec<u64> = seeds.iter().map(|s| s["seed"].as_u64().unwrap()).collect();
        assert_eq!(numbers.len(), 3, "{cell}");
        assert!(numbers.windows(2).all(|w| w[1] == w[0] + 1), "consecutive seeds: {numbers:?}");
        let mut scores: Vec<f64> = seeds.iter().filter_map(|s| s["held_out"].as_f64()).collect();
        scores.sort_by(f64::total_cmp);
        let judged = &cell["judged"];
        if scores.len() == 3 {
            assert_eq!(judged["score"].as_f64(), Some(scores[1]), "{cell}");
            assert_eq!(judged["score_range"], json!([scores[0], scores[2]]), "{cell}");
        }
        assert_eq!(judged["infeasible_tunes"], 3 - scores.len(), "{cell}");
        let converged = seeds.iter().all(|s| s["converged"] == true);
        assert_eq!(judged["converged"], converged, "{cell}");
    }
    assert!(text.contains("3 optimiser seeds") && text.contains("median [range] of seeds"), "{text}");
    // Slotine-Li breaks the torque constraint there: no score, its cause said, ranked last.
    let infeasible: Vec<&Value> = cells.iter().filter(|c| c["judged"]["score"].is_null()).collect();
    for c in &infeasible {
        assert!(c["judged"]["cause"].as_str().is_some_and(|s| !s.is_empty()), "{c}");
        assert_eq!(c["rank"], 3);
    }
    let csv = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(csv.lines().count(), 7, "{csv}");
    assert!(csv.starts_with("scenario,controller,state,rank,score,"));
    let server = crate::cli::Server::start(&[]);
    let remote = torquelab(&["league", &file, "--quiet", "--server", &server.url("")]);
    assert!(remote.status.success(), "{}", String::from_utf8_lossy(&remote.stderr));
    assert_eq!(String::from_utf8_lossy(&remote.stdout), text, "the same league, the same tables");
    // Above --study-above-runs its cells' runs ride shards: the same tables again.
    let studies = crate::cli::Server::start(&["--study-above-runs", "0"]);
    let on_shards = torquelab(&["league", &file, "--quiet", "--server", &studies.url("")]);
    assert!(on_shards.status.success(), "{}", String::from_utf8_lossy(&on_shards.stderr));
    assert_eq!(String::from_utf8_lossy(&on_shards.stdout), text, "a league on shards, the same tables");
    let refused = torquelab(&["tune", &file]);
    assert_eq!(refused.status.code(), Some(2), "a league file is no tune");
    let refused = torquelab(&["sweep", &file]);
    assert_eq!(refused.status.code(), Some(2), "a league file is no sweep");
    assert!(String::from_utf8_lossy(&refused.stderr).contains("torquelab league"));
}

#[tokio::test]
async fn bad_league_requests_are_refused_whole_with_every_problem_named() {
    let state = AppState::new(config());
    let mut bad = small_league();
    bad["controllers"][1]["name"] = json!("CTC");
    let p = post_json(&state, "/v1/jobs", &bad).await.problem(422);
    assert_eq!(p["errors"][0]["pointer"], "/controllers/1/name", "{p}");
    let mut bad = small_league();
    bad["controllers"][0]["parameters"][0]["pointers"][0] = json!("/controller/kpp/1");
    bad["controllers"][2]["controller"]["gamma"] = json!([1.0, 2.0]);
    bad["scenarios"][1]["base"]["simulation"]["t_end"] = json!(-2);
    bad["validation"]["samples"] = json!(0);
    let p = post_json(&state, "/v1/jobs", &bad).await.problem(422);
    let pointers: Vec<&str> =
        p["errors"].as_array().unwrap().iter().map(|e| e["pointer"].as_str().unwrap()).collect();
    for expected in [
        "/controllers/0/parameters/0/pointers/0",
        "/controllers/2/controller/gamma",
        "/scenarios/1/base/simulation/t_end",
    ] {
        assert!(pointers.contains(&expected), "{expected} missing from {pointers:?}");
    }
    let mut bad = small_league();
    bad["scenarios"][1]["base"]["robot"] = json!({"nominal": {"model": "serial", "links": []}});
    let r = post_json(&state, "/v1/jobs", &bad).await;
    assert_eq!(r.status.as_u16(), 422, "{}", String::from_utf8_lossy(&r.body));
}

/// The documented league (docs/league.md) and the test league plan within the
/// default limits of a server (so `POST /v1/jobs` takes them as they are).
#[test]
fn the_example_leagues_plan_within_the_default_limits() {
    for file in ["comparators.json", "elbow-small.json"] {
        let text = std::fs::read(format!("{ROOT}/examples/league/{file}")).unwrap();
        let request: torquelab::job::JobRequest = torquelab::document::parse_json_all(&text).unwrap();
        let torquelab::job::JobRequest::League(spec) = request else { panic!("{file} is no league") };
        let plan = torquelab::league::LeaguePlan::new(&spec, &torquelab::spec::Limits::default(), 20_000)
            .unwrap_or_else(|p| panic!("{file}: {p:?}"));
        assert_eq!(plan.cells.len(), spec.controllers.len() * spec.scenarios.len() * spec.seeds);
        assert_eq!(spec.seeds, 3, "{file}: the default number of optimiser seeds");
    }
}
