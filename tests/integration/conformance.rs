//! One body per job rule, run against both stores: a node on its own SQLite
//! database, and a node on a shared PostgreSQL queue (a real server, started
//! here). Each rule is what a client sees over HTTP: submission, idempotent
//! replay and conflict, progress and events, cancellation and the runs it
//! skips, time to live and tombstones, limits, restart recovery, summaries.
//! A rule that holds on one store and not the other fails here by name.

use std::time::{Duration, Instant};

use serde_json::{Value, json};

use crate::cli::Server;
use crate::durability::{http, sweep};
use crate::postgres::Postgres;

/// Where a node keeps its jobs; starts nodes on that store (again on the same
/// data for a restart).
enum Store {
    Sqlite(std::path::PathBuf),
    Postgres(Postgres),
    /// SQLite, every tune and league a study (`--study-above-runs 0`): its runs in shards.
    SqliteShards(std::path::PathBuf),
}

impl Store {
    fn sqlite() -> Self {
        Store::Sqlite(crate::service::fresh_data_dir())
    }

    fn postgres() -> Self {
        Store::Postgres(Postgres::start())
    }

    fn sqlite_shards() -> Self {
        Store::SqliteShards(crate::service::fresh_data_dir())
    }

    /// A node on this store, with `extra` flags.
    fn node(&self, extra: &[&str]) -> Server {
        match self {
            Store::Sqlite(dir) => Server::start_in(dir, extra),
            Store::SqliteShards(dir) => {
                Server::start_in(dir, &[&["--study-above-runs", "0"], extra].concat())
            }
            Store::Postgres(pg) => {
                let mut args = vec!["--database-url", pg.url.as_str(), "--poll-s", "0.05"];
                args.extend_from_slice(extra);
                Server::start(&args)
            }
        }
    }
}

impl Store {
    /// Runs of job `id` not yet done, read from the database itself (right after a kill, with
    /// no node to ask): queued or running, and, for a tune or league, those its driver has yet to
    /// append (the job's total less its done count).
    fn unfinished_runs(&self, id: &str) -> i64 {
        match self {
            Store::Sqlite(dir) | Store::SqliteShards(dir) => {
                let db = rusqlite::Connection::open(dir.join("torquelab.db")).unwrap();
                db.query_row("SELECT total - done FROM jobs WHERE id = ?1", [id], |r| r.get(0)).unwrap()
            }
            Store::Postgres(pg) => {
                pg.query(&format!("SELECT total - done FROM jobs WHERE id = '{id}'"))[0].parse().unwrap()
            }
        }
    }

    /// How many times each run of job `id` was claimed, in index order.
    fn attempts(&self, id: &str) -> Vec<i64> {
        match self {
            Store::Sqlite(dir) | Store::SqliteShards(dir) => {
                let db = rusqlite::Connection::open(dir.join("torquelab.db")).unwrap();
                let mut query =
                    db.prepare("SELECT attempts FROM runs WHERE job_id = ?1 ORDER BY idx").unwrap();
                query.query_map([id], |r| r.get(0)).unwrap().map(Result::unwrap).collect()
            }
            Store::Postgres(pg) => pg
                .query(&format!("SELECT attempts FROM runs WHERE job_id = '{id}' ORDER BY idx"))
                .iter()
                .map(|a| a.parse().unwrap())
                .collect(),
        }
    }

    /// Kills `node` and asserts that job `id` had runs not yet finished at that moment, so
    /// that what follows a restart is a resumption, not a job that had already ended.
    fn kill_mid_job(&self, node: Server, id: &str) {
        node.kill();
        let unfinished = self.unfinished_runs(id);
        assert!(unfinished > 0, "every run of {id} had finished before the kill: make its runs longer");
    }
}

fn get(node: &Server, path: &str) -> reqwest::blocking::Response {
    http().get(node.url(path)).send().unwrap()
}

fn view(node: &Server, id: &str) -> Value {
    get(node, &format!("/v1/jobs/{id}")).json().unwrap()
}

fn submit(node: &Server, body: &Value, key: Option<&str>) -> reqwest::blocking::Response {
    let mut request = http().post(node.url("/v1/jobs")).json(body);
    if let Some(key) = key {
        request = request.header("idempotency-key", key);
    }
    request.send().unwrap()
}

fn submitted(node: &Server, body: &Value) -> String {
    let r = submit(node, body, None);
    assert_eq!(r.status(), 202);
    r.json::<Value>().unwrap()["id"].as_str().unwrap().to_string()
}

/// Polls job `id` until `done(view)`, at most `limit`.
fn until(node: &Server, id: &str, limit: Duration, done: impl Fn(&Value) -> bool) -> Value {
    let deadline = Instant::now() + limit;
    loop {
        let v = view(node, id);
        if done(&v) {
            return v;
        }
        assert!(Instant::now() < deadline, "gave up waiting: {v}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn ended(v: &Value) -> bool {
    ["completed", "failed", "cancelled"].contains(&v["progress"]["state"].as_str().unwrap_or(""))
}

/// A batch of `n` runs that take tens of seconds each unless stopped.
fn long_batch(n: usize) -> Value {
    let spec =
        json!({"simulation": {"t_end": 1000.0, "dt": 1e-4}, "record": {"every": 100000, "series": ["e"]}});
    json!({"kind": "batch", "specs": vec![spec; n]})
}

const LONG: &[&str] = &["--max-steps", "20000000"];

fn a_job_completes_with_its_table_summary_and_results(store: Store) {
    let node = store.node(&[]);
    let id = submitted(&node, &sweep(6, 0.5));
    let done = until(&node, &id, Duration::from_secs(60), ended);
    assert_eq!(done["progress"], json!({"done": 6, "total": 6, "state": "completed"}));
    let runs = done["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 6);
    assert!(runs.iter().enumerate().all(|(i, r)| r["index"] == i && r["state"] == "completed"), "{done}");
    assert_eq!(done["summary"]["completed"], 6);
    let p95 = &done["summary"]["metrics"]["rms_error"][0]["p95"];
    assert!(p95.as_f64().unwrap() > 0.0, "{done}");
    assert_eq!(view(&node, &id)["summary"], done["summary"], "the kept summary is the computed one");
    let run: Value = get(&node, &format!("/v1/jobs/{id}/runs/3")).json().unwrap();
    assert_eq!(run["metrics"], runs[3]["metrics"]);
    assert_eq!(get(&node, &format!("/v1/jobs/{id}/runs/6")).status(), 404);
    assert_eq!(get(&node, "/v1/jobs/6a1f0b8e-4a4b-4c5e-9d7e-2f1b3c4d5e6f").status(), 404);
    let list: Value = get(&node, "/v1/jobs").json().unwrap();
    assert_eq!(list["items"][0]["id"], id.as_str());
    // Estimated against used: the estimate made at submission is kept, and the CPU-seconds
    // used are the sum of the runs' integration times.
    let estimate = done["estimated_cpu_s"].as_f64().unwrap();
    assert!(estimate > 0.0, "{done}");
    assert_eq!(list["items"][0]["estimated_cpu_s"], done["estimated_cpu_s"]);
    let used: f64 = (0..6)
        .map(|i| {
            let r: Value = get(&node, &format!("/v1/jobs/{id}/runs/{i}")).json().unwrap();
            r["wall_time_s"].as_f64().unwrap()
        })
        .sum();
    let recorded = done["used_cpu_s"].as_f64().unwrap();
    assert!(used > 0.0 && (recorded - used).abs() <= 1e-9 * used, "used {recorded}, runs {used}");
}

fn an_idempotency_key_replays_its_job_and_refuses_another_request(store: Store) {
    let node = store.node(&[]);
    let first = submit(&node, &sweep(2, 0.2), Some("k-1"));
    assert_eq!(first.status(), 202);
    let id = first.json::<Value>().unwrap()["id"].clone();
    let again = submit(&node, &sweep(2, 0.2), Some("k-1"));
    assert_eq!(again.status(), 200);
    assert_eq!(again.headers()["idempotent-replayed"], "true");
    assert_eq!(again.json::<Value>().unwrap()["id"], id);
    let other = submit(&node, &sweep(3, 0.2), Some("k-1"));
    assert_eq!(other.status(), 422);
    assert!(other.text().unwrap().contains(id.as_str().unwrap()));
    // After a restart the key still names the same job.
    drop(node);
    let node = store.node(&[]);
    assert_eq!(submit(&node, &sweep(2, 0.2), Some("k-1")).json::<Value>().unwrap()["id"], id);
}

/// Submissions with one Idempotency-Key sent at once (to one node on SQLite, split over two
/// nodes on PostgreSQL) make exactly one job: one answer 202, the others replay it.
fn concurrent_submissions_with_one_key_make_exactly_one_job(store: Store) {
    let nodes = match store {
        Store::Sqlite(_) | Store::SqliteShards(_) => vec![store.node(&[])],
        Store::Postgres(_) => vec![store.node(&[]), store.node(&[])],
    };
    let body = sweep(2, 0.2);
    let start = std::sync::Barrier::new(12);
    let answers: Vec<(u16, Value)> = std::thread::scope(|scope| {
        let sent: Vec<_> = (0..12)
            .map(|i| {
                let (node, body, start) = (&nodes[i % nodes.len()], &body, &start);
                scope.spawn(move || {
                    start.wait();
                    let r = submit(node, body, Some("one-key-at-once"));
                    (r.status().as_u16(), r.json::<Value>().unwrap())
                })
            })
            .collect();
        sent.into_iter().map(|t| t.join().unwrap()).collect()
    });
    let created = answers.iter().filter(|(status, _)| *status == 202).count();
    assert_eq!(created, 1, "{answers:?}");
    assert!(answers.iter().all(|(status, _)| [200, 202].contains(status)), "{answers:?}");
    let id = &answers.iter().find(|(status, _)| *status == 202).unwrap().1["id"];
    assert!(answers.iter().all(|(_, job)| &job["id"] == id), "{answers:?}");
    for node in &nodes {
        let list: Value = get(node, "/v1/jobs").json().unwrap();
        assert_eq!(list["total"], 1, "{list}");
    }
}

fn events_stream_progress_to_the_final_state(store: Store) {
    let node = store.node(&[]);
    let id = submitted(&node, &sweep(4, 0.5));
    let text = http().get(node.url(&format!("/v1/jobs/{id}/events"))).send().unwrap().text().unwrap();
    assert!(text.contains("event: completed"), "{text}");
    let last = text.lines().rfind(|l| l.starts_with("data:")).unwrap();
    let progress: Value = serde_json::from_str(last.trim_start_matches("data:").trim()).unwrap();
    assert_eq!(progress, json!({"done": 4, "total": 4, "state": "completed"}));
}

fn cancelling_stops_running_runs_and_skips_queued_ones(store: Store) {
    let node = store.node(LONG);
    let id = submitted(&node, &long_batch(8));
    until(&node, &id, Duration::from_secs(60), |v| v["progress"]["state"] == "running");
    assert_eq!(http().delete(node.url(&format!("/v1/jobs/{id}"))).send().unwrap().status(), 202);
    // The job reads as cancelled at once; its running runs stop within moments.
    assert_eq!(view(&node, &id)["progress"]["state"], "cancelled");
    let v = until(&node, &id, Duration::from_secs(30), |v| v["progress"]["done"] == 8);
    assert_eq!(v["progress"]["state"], "cancelled", "{v}");
    let messages: Vec<&str> =
        v["runs"].as_array().unwrap().iter().map(|r| r["message"].as_str().unwrap()).collect();
    assert!(v["runs"].as_array().unwrap().iter().all(|r| r["state"] == "cancelled"), "{v}");
    let stopped = messages.iter().filter(|m| m.starts_with("cancelled at t = ")).count();
    let skipped = messages.iter().filter(|m| **m == "cancelled before it started").count();
    assert!(stopped >= 1 && stopped + skipped == 8, "{messages:?}");
    assert_eq!(http().delete(node.url(&format!("/v1/jobs/{id}"))).send().unwrap().status(), 409);
    // A run stopped mid-way has its partial result; a skipped one has none (409).
    let first_stopped = messages.iter().position(|m| m.starts_with("cancelled at")).unwrap();
    let run: Value = get(&node, &format!("/v1/jobs/{id}/runs/{first_stopped}")).json().unwrap();
    assert_eq!(run["status"], "cancelled");
    if let Some(skipped) = messages.iter().position(|m| *m == "cancelled before it started") {
        assert_eq!(get(&node, &format!("/v1/jobs/{id}/runs/{skipped}")).status(), 409);
    }
}

fn a_job_past_its_time_to_live_is_gone_and_stays_gone(store: Store) {
    let node = store.node(&["--result-ttl-s", "1"]);
    let id = submitted(&node, &sweep(2, 0.2));
    until(&node, &id, Duration::from_secs(60), ended);
    let deadline = Instant::now() + Duration::from_secs(30);
    while get(&node, &format!("/v1/jobs/{id}")).status() != 410 {
        assert!(Instant::now() < deadline, "never expired");
        std::thread::sleep(Duration::from_millis(50));
    }
    assert_eq!(get(&node, &format!("/v1/jobs/{id}/runs/0")).status(), 410);
    assert_eq!(get(&node, &format!("/v1/jobs/{id}/events")).status(), 410);
    let list: Value = get(&node, "/v1/jobs").json().unwrap();
    assert!(list["items"].as_array().unwrap().iter().all(|j| j["id"] != id.as_str()), "{list}");
    drop(node);
    let node = store.node(&["--result-ttl-s", "1"]);
    assert_eq!(get(&node, &format!("/v1/jobs/{id}")).status(), 410, "the tombstone outlives a restart");
}

fn limits_refuse_a_job_before_anything_runs(store: Store) {
    let node = store.node(&["--max-runs-per-job", "5", "--max-steps", "1000"]);
    let too_many = submit(&node, &sweep(6, 0.2), None);
    assert_eq!(too_many.status(), 422);
    let too_long = submit(&node, &json!({"kind": "batch", "specs": [{"simulation": {"t_end": 2.0}}]}), None);
    assert_eq!(too_long.status(), 422);
    assert!(too_long.text().unwrap().contains("/simulation/dt"));
    let list: Value = get(&node, "/v1/jobs").json().unwrap();
    assert_eq!(list["items"].as_array().unwrap().len(), 0, "nothing was stored");
}

fn a_node_killed_mid_job_finishes_it_after_a_restart(store: Store) {
    let node = store.node(&["--lease-s", "1"]);
    // Runs of about 0.2 s of a core each: 16 of them on two threads outlast the poll below.
    let id = submitted(&node, &sweep(16, 200.0));
    until(&node, &id, Duration::from_secs(60), |v| v["progress"]["done"].as_u64().unwrap() >= 2);
    store.kill_mid_job(node, &id);
    let node = store.node(&["--lease-s", "1"]);
    let v = until(&node, &id, Duration::from_secs(120), ended);
    assert_eq!(v["progress"], json!({"done": 16, "total": 16, "state": "completed"}), "{v}");
    let indices: Vec<u64> =
        v["runs"].as_array().unwrap().iter().map(|r| r["index"].as_u64().unwrap()).collect();
    assert_eq!(indices, (0..16).collect::<Vec<_>>());
}

fn a_run_longer_than_its_lease_finishes_once_on_one_claim(store: Store) {
    // A lease of 1 s; a run of 2 x 10^6 steps takes several: only renewals keep it.
    let node = store.node(&["--lease-s", "1", "--max-steps", "20000000"]);
    let spec =
        json!({"simulation": {"t_end": 200.0, "dt": 1e-4}, "record": {"every": 100000, "series": ["e"]}});
    let id = submitted(&node, &json!({"kind": "batch", "specs": [spec.clone(), spec]}));
    let v = until(&node, &id, Duration::from_secs(300), ended);
    assert_eq!(v["progress"], json!({"done": 2, "total": 2, "state": "completed"}), "{v}");
    for i in 0..2 {
        let run: Value = get(&node, &format!("/v1/jobs/{id}/runs/{i}")).json().unwrap();
        let took = run["wall_time_s"].as_f64().unwrap();
        assert!(took > 1.5, "run {i} took {took} s, not long enough to outlast its 1 s lease");
    }
    assert_eq!(store.attempts(&id), [1, 1], "a run was claimed again while it ran");
}

fn jobs_and_runs_carry_names_and_labels_and_lists_filter_by_label(store: Store) {
    let node = store.node(&[]);
    let named = json!({"kind": "batch", "name": "payload study", "labels": {"team": "control", "arm": "elbow"},
        "specs": [{"name": "light", "simulation": {"t_end": 0.2}}, {"simulation": {"t_end": 0.2}}]});
    let id = submitted(&node, &named);
    let other = submitted(
        &node,
        &json!({"kind": "batch", "labels": {"team": "vision"}, "specs": [{"simulation": {"t_end": 0.2}}]}),
    );
    let plain = submitted(&node, &sweep(2, 0.2));
    let v = until(&node, &id, Duration::from_secs(60), ended);
    assert_eq!(v["name"], "payload study");
    assert_eq!(v["labels"], json!({"team": "control", "arm": "elbow"}));
    assert_eq!(v["runs"][0]["name"], "light");
    assert!(v["runs"][1].get("name").is_none(), "{v}");
    let ids = |query: &str| -> Vec<String> {
        let list: Value = get(&node, &format!("/v1/jobs{query}")).json().unwrap();
        list["items"].as_array().unwrap().iter().map(|j| j["id"].as_str().unwrap().to_string()).collect()
    };
    assert_eq!(ids("?label=team=control"), vec![id.clone()]);
    assert_eq!(ids("?label=team"), vec![other.clone(), id.clone()]);
    assert_eq!(ids("?label=team=nobody"), Vec::<String>::new());
    assert_eq!(ids(""), vec![plain, other, id]);
    let listed: Value = get(&node, "/v1/jobs?label=arm=elbow").json().unwrap();
    assert_eq!(listed["total"], 1);
    assert_eq!(listed["items"][0]["name"], "payload study");
    let bad = submit(&node, &json!({"kind": "batch", "labels": {"bad key": "x"}, "specs": [{}]}), None);
    assert_eq!(bad.status(), 422);
    assert!(bad.text().unwrap().contains("/labels/bad key"));
}

/// A small tune on the paper's elbow, `examples/tuning/elbow-gains.json` (the
/// README's): 3 generations of 6 candidates (Kp and Kv, each tied over both
/// joints) on 3 members (a heavier forearm, and two Monte Carlo draws of its
/// mass), then 2 held-out samples: 61 runs of 2 s.
pub(crate) fn small_tune() -> Value {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/tuning/elbow-gains.json");
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// What a tune found: every candidate's values, the history, the incumbent
/// and the validation (not which candidates were pruned: that depends on
/// when runs finish, and never changes these).
pub(crate) fn tune_result(v: &Value) -> Value {
    let tune = &v["tune"];
    let values: Vec<&Value> = tune["candidates"].as_array().unwrap().iter().map(|c| &c["values"]).collect();
    json!({"values": values, "history": tune["history"], "incumbent": tune["incumbent"],
           "validation": tune["validation"], "pareto": tune["pareto"]})
}

/// `small_tune` with runs five times longer (10 s, about 10 ms of a core), so that a kill
/// polled for finds runs of a generation still queued or running.
fn slower_tune() -> Value {
    let mut tune = small_tune();
    tune["base"]["simulation"]["t_end"] = json!(10.0);
    tune
}

fn a_tune_gives_one_result_across_a_kill_a_restart_and_worker_counts(store: Store) {
    let node = store.node(&["--lease-s", "1"]);
    let killed = submitted(&node, &slower_tune());
    // Into its second generation (runs 18 to 35), then a crash.
    until(&node, &killed, Duration::from_secs(120), |v| v["progress"]["done"].as_u64().unwrap() >= 20);
    store.kill_mid_job(node, &killed);
    let node = store.node(&["--lease-s", "1", "--workers", "1"]);
    let fresh = submitted(&node, &slower_tune());
    let a = until(&node, &killed, Duration::from_secs(300), ended);
    let b = until(&node, &fresh, Duration::from_secs(300), ended);
    for v in [&a, &b] {
        assert_eq!(v["progress"], json!({"done": 61, "total": 61, "state": "completed"}), "{v}");
        assert_eq!(v["tune"]["generations_done"], 3);
        assert_eq!(v["tune"]["finished"], true);
    }
    assert_eq!(
        tune_result(&a),
        tune_result(&b),
        "a killed and resumed tune differs from an uninterrupted one"
    );
    let best = &a["tune"]["incumbent"];
    assert_eq!(best["feasible"], true, "{a}");
    // Its score is the max over its members' runs of the larger joint's tail error.
    let first = best["first_run"].as_u64().unwrap() as usize;
    let runs = a["runs"].as_array().unwrap();
    let score = (first..first + 3)
        .flat_map(|i| runs[i]["metrics"]["rms_error_tail"].as_array().unwrap().clone())
        .map(|e| e.as_f64().unwrap())
        .fold(0.0, f64::max);
    assert_eq!(best["score"].as_f64().unwrap(), score);
    let validation = &a["tune"]["validation"];
    assert!(validation["best_held_out"].as_f64().unwrap() > 0.0, "{validation}");
    assert!(validation["base_held_out"].as_f64().unwrap() > validation["best_held_out"].as_f64().unwrap());
    // Per-member metrics on request: the incumbent's runs, by member.
    let with_members = view(&node, &format!("{killed}?members=true"));
    let candidate = best["candidate"].as_u64().unwrap() as usize;
    let members = &with_members["tune"]["candidates"][candidate]["members"];
    let labels: Vec<&str> =
        members.as_array().unwrap().iter().map(|m| m["member"].as_str().unwrap()).collect();
    assert_eq!(labels, ["scenario heavy forearm", "sample 0", "sample 1"]);
    for (k, m) in members.as_array().unwrap().iter().enumerate() {
        assert_eq!(m["run"], first + k);
        assert_eq!(m["metrics"], runs[first + k]["metrics"]);
    }
    assert!(a["tune"]["candidates"][0].get("members").is_none(), "members only when asked for");
    // The best spec runs on its own, with the incumbent's values.
    let spec: Value = get(&node, &format!("/v1/jobs/{killed}/best")).json().unwrap();
    assert_eq!(spec["controller"]["kp"][1], best["values"][0]);
    assert_eq!(spec["controller"]["kv"][0], best["values"][1]);
    let alone = http().post(node.url("/v1/simulations")).json(&spec).send().unwrap();
    assert_eq!(alone.status(), 200);
    let csv =
        http().get(node.url(&format!("/v1/jobs/{killed}"))).header("accept", "text/csv").send().unwrap();
    let csv = csv.text().unwrap();
    assert_eq!(csv.lines().count(), 62, "a header and 61 runs: {}", &csv[..csv.len().min(300)]);
}

fn cancelling_a_tune_ends_it_with_every_planned_run_counted(store: Store) {
    let node = store.node(&[]);
    let mut body = small_tune();
    body["optimiser"]["budget"] = json!({"generations": 50});
    let id = submitted(&node, &body);
    until(&node, &id, Duration::from_secs(60), |v| v["progress"]["done"].as_u64().unwrap() >= 3);
    assert_eq!(http().delete(node.url(&format!("/v1/jobs/{id}"))).send().unwrap().status(), 202);
    let v = until(&node, &id, Duration::from_secs(60), |v| v["progress"]["done"] == v["progress"]["total"]);
    assert_eq!(v["progress"]["state"], "cancelled");
    assert_eq!(v["progress"]["total"], 50 * 18 + 4 + 3);
    assert!(v["runs"].as_array().unwrap().len() < 50 * 18, "generations were appended after the cancel");
    assert_eq!(v["tune"]["finished"], true);
    let best = get(&node, &format!("/v1/jobs/{id}/best"));
    assert!([200, 409].contains(&best.status().as_u16()));
    std::thread::sleep(Duration::from_millis(1500));
    assert_eq!(
        view(&node, &id)["runs"].as_array().unwrap().len(),
        v["runs"].as_array().unwrap().len(),
        "still appending"
    );
}

/// The test league, `examples/league/elbow-small.json`: 3 controllers on 2
/// scenarios, each cell a small tune.
fn small_league() -> Value {
    let text =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/examples/league/elbow-small.json"))
            .unwrap();
    serde_json::from_str(&text).unwrap()
}

/// `small_league` with runs five times longer (10 s), for the same reason as `slower_tune`.
fn slower_league() -> Value {
    let mut league = small_league();
    for scenario in league["scenarios"].as_array_mut().unwrap() {
        scenario["base"]["simulation"]["t_end"] = json!(10.0);
    }
    league
}

fn a_league_gives_one_table_across_a_kill_a_restart_and_worker_counts(store: Store) {
    let node = store.node(&["--lease-s", "1"]);
    let killed = submitted(&node, &slower_league());
    // Into its second cell, then a crash.
    let started = until(&node, &killed, Duration::from_secs(120), |v| {
        v["league"]["cells"]
            .as_array()
            .is_some_and(|c| c.iter().filter(|c| c["state"] == "done").count() >= 1)
    });
    assert_eq!(started["kind"], "league");
    assert!(started["progress"]["done"].as_u64() < started["progress"]["total"].as_u64(), "{started}");
    store.kill_mid_job(node, &killed);
    let node = store.node(&["--lease-s", "1", "--workers", "1"]);
    let fresh = submitted(&node, &slower_league());
    let a = until(&node, &killed, Duration::from_secs(300), ended);
    let b = until(&node, &fresh, Duration::from_secs(300), ended);
    for v in [&a, &b] {
        assert_eq!(v["progress"]["state"], "completed", "{v}");
        assert_eq!(v["progress"]["done"], v["progress"]["total"]);
        assert_eq!(v["league"]["finished"], true);
        assert_eq!(v["league"]["cells"].as_array().unwrap().len(), 6);
    }
    assert_eq!(a["league"]["cells"], b["league"]["cells"], "a killed and resumed league differs");
    assert_eq!(a["league"]["standings"], b["league"]["standings"]);
    // Every cell was judged on the held-out samples with its median run in the job.
    let runs = a["runs"].as_array().unwrap().len() as u64;
    for cell in a["league"]["cells"].as_array().unwrap() {
        assert_eq!(cell["state"], "done", "{cell}");
        assert_eq!(cell["judged"]["samples"], 3);
        assert!(cell["judged"]["median_run"].as_u64().is_some_and(|r| r < runs), "{cell}");
    }
}

macro_rules! on_both_stores {
    ($($rule:ident),* $(,)?) => {
        mod sqlite {
            $(#[test] fn $rule() { super::$rule(super::Store::sqlite()) })*
        }
        mod postgres {
            $(#[test] fn $rule() { super::$rule(super::Store::postgres()) })*
        }
    };
}

on_both_stores!(
    a_job_completes_with_its_table_summary_and_results,
    an_idempotency_key_replays_its_job_and_refuses_another_request,
    concurrent_submissions_with_one_key_make_exactly_one_job,
    events_stream_progress_to_the_final_state,
    cancelling_stops_running_runs_and_skips_queued_ones,
    a_job_past_its_time_to_live_is_gone_and_stays_gone,
    limits_refuse_a_job_before_anything_runs,
    a_node_killed_mid_job_finishes_it_after_a_restart,
    a_run_longer_than_its_lease_finishes_once_on_one_claim,
    jobs_and_runs_carry_names_and_labels_and_lists_filter_by_label,
    a_tune_gives_one_result_across_a_kill_a_restart_and_worker_counts,
    cancelling_a_tune_ends_it_with_every_planned_run_counted,
    a_league_gives_one_table_across_a_kill_a_restart_and_worker_counts,
);

/// The rules of tunes and leagues again, their runs in shards.
mod sqlite_shards {
    #[test]
    fn a_tune_gives_one_result_across_a_kill_a_restart_and_worker_counts() {
        super::a_tune_gives_one_result_across_a_kill_a_restart_and_worker_counts(super::Store::sqlite_shards())
    }
    #[test]
    fn cancelling_a_tune_ends_it_with_every_planned_run_counted() {
        super::cancelling_a_tune_ends_it_with_every_planned_run_counted(super::Store::sqlite_shards())
    }
    #[test]
    fn a_league_gives_one_table_across_a_kill_a_restart_and_worker_counts() {
        super::a_league_gives_one_table_across_a_kill_a_restart_and_worker_counts(
            super::Store::sqlite_shards(),
        )
    }
}
