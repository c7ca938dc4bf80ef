//! Durable jobs (SQLite in the data directory): a server killed mid-sweep and
//! restarted finishes the sweep with its earlier results unchanged;
//! idempotent submissions; retention (410 Gone); compressed results;
//! migrations from an older schema.

use std::time::{Duration, Instant};

use axum::http::{Method, StatusCode};
use serde_json::{Value, json};
use torquelab::http::{AppState, ServeConfig};

use crate::cli::Server;
use crate::service::{call, config, fresh_data_dir, get, post_json, short, wait_for_job};

/// A sweep of `runs` values of Gamma_1, each run `t_end` seconds.
pub(crate) fn sweep(runs: usize, t_end: f64) -> Value {
    json!({
        "kind": "sweep",
        "base": {"disturbances": [{"type": "paper"}], "simulation": {"t_end": t_end}, "record": {"every": 20}},
        "parameters": [{"pointer": "/controller/gamma/0", "values": {"type": "linspace", "start": 1, "stop": 24, "num": runs}}]
    })
}

pub(crate) fn http() -> reqwest::blocking::Client {
    reqwest::blocking::Client::builder().timeout(Duration::from_secs(60)).build().unwrap()
}

/// Runs of job `id` not finished in the database of `data` (read directly, e.g. right after a kill).
fn unfinished(data: &std::path::Path, id: &str) -> i64 {
    let db = rusqlite::Connection::open(data.join("torquelab.db")).unwrap();
    db.query_row(
        "SELECT count(*) FROM runs WHERE job_id = ?1 AND state IN ('queued', 'running')",
        [id],
        |r| r.get(0),
    )
    .unwrap()
}

fn job_view(server: &Server, id: &str) -> Value {
    http().get(server.url(&format!("/v1/jobs/{id}"))).send().unwrap().json().unwrap()
}

#[test]
fn a_server_killed_mid_sweep_finishes_it_after_a_restart_with_earlier_results_unchanged() {
    let data = fresh_data_dir();
    let server = Server::start_in(&data, &[]);
    let job: Value =
        http().post(server.url("/v1/jobs")).json(&sweep(24, 30.0)).send().unwrap().json().unwrap();
    let id = job["id"].as_str().unwrap().to_string();
    // Wait for a few runs to finish, then crash the server.
    let deadline = Instant::now() + Duration::from_secs(120);
    let before = loop {
        let view = job_view(&server, &id);
        if view["progress"]["done"].as_u64().unwrap() >= 4 {
            break view;
        }
        assert!(Instant::now() < deadline, "no progress: {view}");
        std::thread::sleep(Duration::from_millis(20));
    };
    let finished: Vec<u64> = before["runs"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r["state"] == "completed")
        .map(|r| r["index"].as_u64().unwrap())
        .collect();
    let earlier: Vec<(u64, Value)> = finished
        .iter()
        .map(|i| {
            (*i, http().get(server.url(&format!("/v1/jobs/{id}/runs/{i}"))).send().unwrap().json().unwrap())
        })
        .collect();
    server.kill();
    // Read at the kill, from the database itself: the resume path runs only if
    // runs were still unfinished then.
    assert!(unfinished(&data, &id) > 0, "the sweep finished before the crash; make its runs longer");

    // The same data directory: the job is there under the same id and completes.
    let server = Server::start_in(&data, &[]);
    let deadline = Instant::now() + Duration::from_secs(240);
    let after = loop {
        let view = job_view(&server, &id);
        if view["progress"]["state"] == "completed" {
            break view;
        }
        assert!(Instant::now() < deadline, "the sweep did not resume: {view}");
        std::thread::sleep(Duration::from_millis(50));
    };
    let runs = after["runs"].as_array().unwrap();
    let indices: Vec<u64> = runs.iter().map(|r| r["index"].as_u64().unwrap()).collect();
    assert_eq!(indices, (0..24).collect::<Vec<_>>(), "every run present exactly once");
    assert!(runs.iter().all(|r| r["state"] == "completed"), "{after}");
    assert_eq!(after["progress"]["done"], 24);
    for (i, result) in &earlier {
        let now: Value =
            http().get(server.url(&format!("/v1/jobs/{id}/runs/{i}"))).send().unwrap().json().unwrap();
        assert_eq!(&now, result, "run {i} changed across the restart");
    }
    // A run that was interrupted or queued gives what the same spec gives alone.
    let last: Value =
        http().get(server.url(&format!("/v1/jobs/{id}/runs/23"))).send().unwrap().json().unwrap();
    let alone: Value = http()
        .post(server.url("/v1/simulations"))
        .json(&last["resolved"]["spec"])
        .send()
        .unwrap()
        .json()
        .unwrap();
    assert_eq!(last["metrics"], alone["metrics"]);
    assert_eq!(last["series"], alone["series"]);
    server.terminate();
}

async fn submit(state: &AppState, key: &str, body: &Value) -> crate::service::Reply {
    let headers = [("content-type", "application/json"), ("idempotency-key", key)];
    call(state, Method::POST, "/v1/jobs", &headers, body.to_string()).await
}

#[tokio::test]
async fn a_retried_submission_with_its_idempotency_key_returns_the_same_job_even_after_a_restart() {
    let data = fresh_data_dir();
    let config = || ServeConfig { data_dir: data.clone(), ..config() };
    let state = AppState::new(config());
    let body = json!({"kind": "batch", "specs": [short(0.2)]});
    let first = submit(&state, "order-66", &body).await;
    assert_eq!(first.status, StatusCode::ACCEPTED);
    let id = first.json()["id"].clone();
    let again = submit(&state, "order-66", &body).await;
    assert_eq!(again.status, StatusCode::OK);
    assert_eq!(again.headers["idempotent-replayed"], "true");
    assert_eq!(again.json()["id"], id);
    let other = json!({"kind": "batch", "specs": [short(0.3)]});
    let refused = submit(&state, "order-66", &other).await.problem(422);
    assert!(refused["detail"].as_str().unwrap().contains("different request"), "{refused}");
    assert_eq!(submit(&state, "order-67", &other).await.status, StatusCode::ACCEPTED);
    wait_for_job(&state, &format!("/v1/jobs/{}", id.as_str().unwrap())).await;
    drop(state);
    let restarted = AppState::new(config());
    let replay = submit(&restarted, "order-66", &body).await;
    assert_eq!(replay.status, StatusCode::OK);
    assert_eq!(replay.json()["id"], id);
    submit(&restarted, "order-66", &other).await.problem(422);
}

#[tokio::test]
async fn a_job_past_its_time_to_live_answers_410_gone_also_after_a_restart() {
    let data = fresh_data_dir();
    let config = || ServeConfig { data_dir: data.clone(), result_ttl_s: Some(2.0), ..config() };
    let state = AppState::new(config());
    let created =
        post_json(&state, "/v1/jobs", &json!({"kind": "batch", "specs": [short(0.2)]})).await.json();
    let location = created["links"]["self"].as_str().unwrap().to_string();
    let done = wait_for_job(&state, &location).await;
    assert_eq!(done["progress"]["state"], "completed");
    assert_eq!(get(&state, &format!("{location}/runs/0")).await.status, StatusCode::OK);
    // Gone once its time to live (2 s, so that a loaded machine still reads the run
    // first) has passed, and not before it finished.
    let deadline = Instant::now() + Duration::from_secs(10);
    while get(&state, &location).await.status != StatusCode::GONE {
        assert!(Instant::now() < deadline, "never expired");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let gone = get(&state, &location).await.problem(410);
    assert!(gone["detail"].as_str().unwrap().contains("time to live"), "{gone}");
    get(&state, &format!("{location}/runs/0")).await.problem(410);
    get(&state, &format!("{location}/events")).await.problem(410);
    assert_eq!(get(&state, "/v1/jobs").await.json()["total"], 0);
    drop(state);
    let restarted = AppState::new(config());
    get(&restarted, &location).await.problem(410);
    get(&restarted, "/v1/jobs/00000000-0000-4000-8000-000000000000").await.problem(404);
}

#[tokio::test]
async fn stored_results_are_compressed_and_read_back_identical() {
    let data = fresh_data_dir();
    let state = AppState::new(ServeConfig { data_dir: data.clone(), ..config() });
    let spec = json!({"simulation": {"t_end": 2.0}, "record": {"every": 1}});
    let created = post_json(&state, "/v1/jobs", &json!({"kind": "batch", "specs": [spec]})).await.json();
    let location = created["links"]["self"].as_str().unwrap().to_string();
    wait_for_job(&state, &location).await;
    let served = get(&state, &format!("{location}/runs/0")).await;
    let db = rusqlite::Connection::open(data.join("torquelab.db")).unwrap();
    let blob: Vec<u8> = db
        .query_row(
            "SELECT result FROM runs WHERE job_id = ?1 AND idx = 0",
            [created["id"].as_str().unwrap()],
            |r| r.get(0),
        )
        .expect("a stored result");
    let stored = torquelab::codec::decode_result(&blob).unwrap();
    assert_eq!(serde_json::to_value(&stored).unwrap(), served.json(), "bit for bit, through the store");
    let raw =
        8 * stored.series.t.len() * (1 + stored.series.present().iter().map(|(_, c)| c.len()).sum::<usize>());
    // Smaller than the raw samples (their low mantissa bytes are noise), and than half the JSON.
    assert!(blob.len() * 10 < raw * 9, "{} stored bytes for {raw} bytes of samples", blob.len());
    assert!(
        blob.len() * 2 < served.body.len(),
        "{} stored bytes for {} of JSON",
        blob.len(),
        served.body.len()
    );
    assert!(
        torquelab::codec::decode_result(&blob[..blob.len() - 10]).is_err(),
        "a truncated blob is refused"
    );
}

#[test]
fn a_database_written_by_the_first_schema_opens_with_the_current_one() {
    let path = fresh_data_dir().join("old.db");
    {
        let mut conn = rusqlite::Connection::open(&path).unwrap();
        torquelab::store::migrations(1).to_latest(&mut conn).unwrap();
        let request = json!({"kind": "batch", "specs": [{}]}).to_string();
        conn.execute(
            "INSERT INTO jobs (id, kind, created_at, request, total) VALUES (?1, 'batch', 1.0, ?2, 1)",
            rusqlite::params!["6a1f0b8e-4a4b-4c5e-9d7e-2f1b3c4d5e6f", request],
        )
        .unwrap();
        conn.execute(
            "INSERT INTO runs (job_id, idx, parameters, state) VALUES (?1, 0, '[]', 'queued')",
            rusqlite::params!["6a1f0b8e-4a4b-4c5e-9d7e-2f1b3c4d5e6f"],
        )
        .unwrap();
    }
    // Opened with nothing to plan its run from: the run fails, and is counted.
    drop(torquelab::store::SqliteStore::open(&path, &|_| None).unwrap());
    let db = rusqlite::Connection::open(&path).unwrap();
    let (total, done, failed, key): (i64, i64, i64, Option<String>) = db
        .query_row("SELECT total, done, failed, idempotency_key FROM jobs", [], |r| {
            Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?))
        })
        .unwrap();
    assert_eq!((total, done, failed, key), (1, 1, 1, None));
    let (state, message): (String, String) =
        db.query_row("SELECT state, message FROM runs", [], |r| Ok((r.get(0)?, r.get(1)?))).unwrap();
    assert_eq!(state, "failed");
    assert!(message.contains("planned again"), "{message}");
    let tombstones: i64 = db.query_row("SELECT count(*) FROM expired_jobs", [], |r| r.get(0)).unwrap();
    assert_eq!(tombstones, 0, "the second migration's table exists");
}

/// A league stored before leagues tuned each cell with several optimiser seeds had one tune per
/// cell: after the upgrade its request says `"seeds": 1`, so its stored runs replay as the plan
/// they were made by (the default of 3 would put every outcome in the wrong tune).
#[test]
fn a_league_stored_before_seeds_replays_with_one_seed_per_cell() {
    let path = fresh_data_dir().join("league.db");
    let league: Value = serde_json::from_str(
        &std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/examples/league/elbow-small.json"))
            .unwrap(),
    )
    .unwrap();
    let mut old = league.clone();
    old.as_object_mut().unwrap().remove("seeds");
    let mut new = league;
    new["seeds"] = json!(2);
    {
        let mut conn = rusqlite::Connection::open(&path).unwrap();
        // The schema before 0010_league_seeds.sql.
        torquelab::store::migrations(9).to_latest(&mut conn).unwrap();
        for (id, request) in
            [("6a1f0b8e-4a4b-4c5e-9d7e-2f1b3c4d5e60", &old), ("6a1f0b8e-4a4b-4c5e-9d7e-2f1b3c4d5e61", &new)]
        {
            conn.execute(
                "INSERT INTO jobs (id, kind, created_at, request, total) VALUES (?1, 'league', 1.0, ?2, 0)",
                rusqlite::params![id, request.to_string()],
            )
            .unwrap();
        }
    }
    drop(torquelab::store::SqliteStore::open(&path, &|_| None).unwrap());
    let db = rusqlite::Connection::open(&path).unwrap();
    let seeds = |id: &str| -> Value {
        let text: String =
            db.query_row("SELECT request FROM jobs WHERE id = ?1", [id], |r| r.get(0)).unwrap();
        serde_json::from_str::<Value>(&text).unwrap()["seeds"].clone()
    };
    assert_eq!(seeds("6a1f0b8e-4a4b-4c5e-9d7e-2f1b3c4d5e60"), json!(1), "the old league: one tune per cell");
    assert_eq!(seeds("6a1f0b8e-4a4b-4c5e-9d7e-2f1b3c4d5e61"), json!(2), "a league that says keeps its word");
}

/// A study's shards stored with their values in their rows (before 0011_shard_values.sql) keep
/// every value byte for byte in `shard_values` after the upgrade, and the rows no longer carry them.
#[test]
fn a_study_stored_before_shard_values_had_their_table_keeps_its_values() {
    let path = fresh_data_dir().join("study.db");
    let id = "6a1f0b8e-4a4b-4c5e-9d7e-2f1b3c4d5e70";
    let values: Vec<u8> = (0..4000u32).flat_map(|k| (k as f64 * 0.5).to_le_bytes()).collect();
    {
        let mut conn = rusqlite::Connection::open(&path).unwrap();
        torquelab::store::migrations(10).to_latest(&mut conn).unwrap();
        conn.execute(
            "INSERT INTO jobs (id, kind, created_at, request, total, study) VALUES (?1, 'monte_carlo', 1.0, '{}', 4000, '{}')",
            rusqlite::params![id],
        )
        .unwrap();
        for shard in 0..2i64 {
            conn.execute(
                "INSERT INTO shards (job_id, shard, job_seq, first, count, vals) VALUES (?1, ?2, 1, ?3, 2000, ?4)",
                rusqlite::params![id, shard, shard * 2000, &values[shard as usize * 16000..(shard as usize + 1) * 16000]],
            )
            .unwrap();
        }
    }
    drop(torquelab::store::SqliteStore::open(&path, &|_| None).unwrap());
    let db = rusqlite::Connection::open(&path).unwrap();
    let kept: Vec<u8> = (0..2i64)
        .flat_map(|shard| {
            db.query_row(
                "SELECT vals FROM shard_values WHERE job_id = ?1 AND shard = ?2",
                rusqlite::params![id, shard],
                |r| r.get::<_, Vec<u8>>(0),
            )
            .unwrap()
        })
        .collect();
    assert_eq!(kept, values);
    let columns: Vec<String> = db
        .prepare("SELECT name FROM pragma_table_info('shards')")
        .unwrap()
        .query_map([], |r| r.get(0))
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    assert!(columns.contains(&"stats".to_string()) && !columns.contains(&"vals".to_string()), "{columns:?}");
}

#[test]
fn a_server_stopped_with_sigterm_mid_sweep_resumes_it_at_the_next_start() {
    let data = fresh_data_dir();
    let server = Server::start_in(&data, &["--grace-period-s", "0.2"]);
    let job: Value =
        http().post(server.url("/v1/jobs")).json(&sweep(40, 10.0)).send().unwrap().json().unwrap();
    let id = job["id"].as_str().unwrap().to_string();
    let deadline = Instant::now() + Duration::from_secs(120);
    while job_view(&server, &id)["progress"]["done"].as_u64().unwrap() < 2 {
        assert!(Instant::now() < deadline, "no progress");
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(server.terminate().success(), "a clean exit on SIGTERM");
    let server = Server::start_in(&data, &[]);
    let resumed = job_view(&server, &id);
    assert!(resumed["progress"]["done"].as_u64().unwrap() < 40, "the sweep was stopped part-way: {resumed}");
    assert!(resumed["runs"].as_array().unwrap().iter().all(|r| r["state"] != "cancelled"), "{resumed}");
    let deadline = Instant::now() + Duration::from_secs(240);
    let after = loop {
        let view = job_view(&server, &id);
        if view["progress"]["state"].as_str().unwrap() != "running" && view["progress"]["state"] != "queued" {
            break view;
        }
        assert!(Instant::now() < deadline, "the sweep did not resume: {view}");
        std::thread::sleep(Duration::from_millis(50));
    };
    assert_eq!(after["progress"]["state"], "completed", "a restart is not a cancellation: {after}");
    assert!(after["runs"].as_array().unwrap().iter().all(|r| r["state"] == "completed"), "{after}");
    server.terminate();
}

#[test]
fn a_restart_after_an_upgrade_runs_the_specs_that_were_accepted_not_a_new_planning() {
    let data = fresh_data_dir();
    let server = Server::start_in(&data, &[]);
    let job: Value =
        http().post(server.url("/v1/jobs")).json(&sweep(12, 3.0)).send().unwrap().json().unwrap();
    let id = job["id"].as_str().unwrap().to_string();
    server.kill();
    // An upgrade that changes what the stored request plans to (as a changed
    // default would): planning it again now gives 1 s runs, not 3 s ones.
    let db = rusqlite::Connection::open(data.join("torquelab.db")).unwrap();
    assert!(unfinished(&data, &id) > 0, "every run finished before the kill");
    let mut changed = sweep(12, 3.0);
    changed["base"]["simulation"]["t_end"] = json!(1.0);
    db.execute("UPDATE jobs SET request = ?2 WHERE id = ?1", rusqlite::params![id, changed.to_string()])
        .unwrap();
    drop(db);
    let server = Server::start_in(&data, &[]);
    let deadline = Instant::now() + Duration::from_secs(120);
    while job_view(&server, &id)["progress"]["state"] != "completed" {
        assert!(Instant::now() < deadline, "the job did not finish: {}", job_view(&server, &id));
        std::thread::sleep(Duration::from_millis(50));
    }
    for i in 0..12 {
        let run: Value =
            http().get(server.url(&format!("/v1/jobs/{id}/runs/{i}"))).send().unwrap().json().unwrap();
        assert_eq!(run["resolved"]["spec"]["simulation"]["t_end"], 3.0, "run {i}");
        assert_eq!(run["series"]["t"].as_array().unwrap().last().unwrap(), 3.0, "run {i}");
    }
    server.terminate();
}

#[tokio::test]
async fn an_unfinished_job_of_the_first_schema_is_planned_again_and_runs() {
    let data = fresh_data_dir();
    let id = "6a1f0b8e-4a4b-4c5e-9d7e-2f1b3c4d5e6f";
    {
        let mut conn = rusqlite::Connection::open(data.join("torquelab.db")).unwrap();
        torquelab::store::migrations(1).to_latest(&mut conn).unwrap();
        let request = json!({"kind": "batch", "specs": [short(0.5)]}).to_string();
        conn.execute(
            "INSERT INTO jobs (id, kind, created_at, request, total) VALUES (?1, 'batch', 1.0, ?2, 1)",
            rusqlite::params![id, request],
        )
        .unwrap();
        conn.execute(
            "INSERT INTO runs (job_id, idx, parameters, state) VALUES (?1, 0, '[]', 'queued')",
            [id],
        )
        .unwrap();
    }
    let state = AppState::new(ServeConfig { data_dir: data, ..config() });
    let job = wait_for_job(&state, &format!("/v1/jobs/{id}")).await;
    assert_eq!(job["progress"]["state"], "completed", "{job}");
    let run = get(&state, &format!("/v1/jobs/{id}/runs/0")).await.json();
    assert_eq!(run["resolved"]["spec"]["simulation"]["t_end"], 0.5);
}

#[tokio::test]
async fn an_idempotency_key_is_free_again_once_its_job_has_expired() {
    let state = AppState::new(ServeConfig { result_ttl_s: Some(0.2), ..config() });
    let body = json!({"kind": "batch", "specs": [short(0.1)]});
    let first = submit(&state, "again", &body).await;
    assert_eq!(first.status, StatusCode::ACCEPTED);
    let location = first.headers["location"].to_str().unwrap().to_string();
    wait_for_job(&state, &location).await;
    let deadline = Instant::now() + Duration::from_secs(10);
    while get(&state, &location).await.status != StatusCode::GONE {
        assert!(Instant::now() < deadline, "never expired");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    // No purge has run (no server loop here): the expired job still holds the key in the store.
    let second = submit(&state, "again", &body).await;
    assert_eq!(second.status, StatusCode::ACCEPTED, "{}", String::from_utf8_lossy(&second.body));
    assert_ne!(second.json()["id"], first.json()["id"]);
}
