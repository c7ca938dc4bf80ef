//! Studies (sweeps and Monte Carlo studies planned in shards, their tables Parquet objects in
//! the results store): the whole table read back as Parquet, pages as JSON, the summary from
//! merged sketches against the exact statistics of the table, a run's full result computed again
//! bit for bit, cancellation, and a server killed mid-shard that finishes the study after a
//! restart with a table byte-identical to an uninterrupted one.

use std::time::{Duration, Instant};

use serde_json::{Value, json};
use torquelab::jobs::RunRow;
use torquelab::jobs::study::MIN_SHARDS;

use crate::cli::Server;
use crate::durability::http;
use crate::service::fresh_data_dir;

/// A Monte Carlo study of the elbow: `samples` runs of `t_end` seconds, two random masses.
fn study(samples: usize, t_end: f64) -> Value {
    json!({
        "kind": "monte_carlo", "samples": samples, "seed": 11,
        "base": {"simulation": {"t_end": t_end}, "record": {"series": ["e"]}},
        "parameters": [
            {"pointer": "/robot/actual/m2", "distribution": {"type": "uniform", "low": 6.0, "high": 10.0}},
            {"pointer": "/robot/actual/m1", "distribution": {"type": "uniform", "low": 9.0, "high": 11.0}}
        ]
    })
}

fn submit(server: &Server, body: &Value) -> String {
    let job: Value = http().post(server.url("/v1/jobs")).json(body).send().unwrap().json().unwrap();
    job["id"].as_str().unwrap_or_else(|| panic!("{job}")).to_string()
}

fn view(server: &Server, id: &str, query: &str) -> Value {
    http().get(server.url(&format!("/v1/jobs/{id}{query}"))).send().unwrap().json().unwrap()
}

fn wait_ended(server: &Server, id: &str) -> Value {
    let deadline = Instant::now() + Duration::from_secs(240);
    loop {
        let v = view(server, id, "?limit=0");
        if v["progress"]["done"] == v["progress"]["total"] {
            return v;
        }
        assert!(Instant::now() < deadline, "the study did not end: {v}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// `path` as Parquet.
fn parquet_at(server: &Server, path: &str) -> Vec<u8> {
    let reply =
        http().get(server.url(path)).header("accept", "application/vnd.apache.parquet").send().unwrap();
    assert_eq!(reply.status(), 200);
    assert_eq!(reply.headers()["content-type"], "application/vnd.apache.parquet");
    reply.bytes().unwrap().to_vec()
}

fn parquet_table(server: &Server, id: &str) -> Vec<u8> {
    parquet_at(server, &format!("/v1/jobs/{id}"))
}

fn rows_of(parquet: Vec<u8>) -> Vec<RunRow> {
    torquelab::columnar::parquet_batches(parquet.into())
        .unwrap()
        .iter()
        .flat_map(|b| torquelab::jobs::table::rows_of_batch(b).unwrap())
        .collect()
}

#[test]
fn a_study_reads_back_whole_as_parquet_paged_as_json_and_summarised_within_its_sketch_bound() {
    let data = fresh_data_dir();
    let server = Server::start_in(&data, &["--study-above-runs", "100"]);
    let runs = 3000;
    let id = submit(&server, &study(runs, 0.02));
    let ended = wait_ended(&server, &id);
    assert_eq!(ended["progress"]["state"], "completed", "{ended}");
    let rows = rows_of(parquet_table(&server, &id));
    assert_eq!(
        rows.iter().map(|r| r.index).collect::<Vec<_>>(),
        (0..runs).collect::<Vec<_>>(),
        "every run once, in order"
    );
    assert!(rows.iter().all(|r| r.state == torquelab::jobs::RunState::Completed && r.parameters.len() == 2));
    // A page of JSON is the same rows.
    let page = view(&server, &id, "?offset=1000&limit=3");
    assert_eq!(page["runs_offset"], 1000);
    let paged: Vec<RunRow> = serde_json::from_value(page["runs"].clone()).unwrap();
    assert_eq!(paged.len(), 3);
    for row in &paged {
        let whole = &rows[row.index];
        assert_eq!(serde_json::to_value(row).unwrap(), serde_json::to_value(whole).unwrap());
    }
    // The summary: exact counts, extremes and means; median and p95 within the stated bound.
    let summary = &page["summary"];
    assert_eq!(summary["completed"], runs);
    assert_eq!(summary["quantile_relative_error"], 0.01);
    let finished: Vec<_> = rows
        .iter()
        .map(|r| (r.index, torquelab::sim::RunStatus::Completed, r.metrics.clone().unwrap()))
        .collect();
    let exact = torquelab::jobs::Summary::of(&finished);
    for (name, joints) in &exact.metrics {
        for (j, e) in joints.iter().enumerate() {
            let (Some(e), s) = (e, &summary["metrics"][name][j]) else { continue };
            assert_eq!(s["best_run"], e.best_run, "{name} {j}");
            assert_eq!(s["worst_run"], e.worst_run, "{name} {j}");
            assert_eq!(s["best"].as_f64().unwrap(), e.best, "{name} {j}");
            assert_eq!(s["max"].as_f64().unwrap(), e.max, "{name} {j}");
            assert!(
                (s["mean"].as_f64().unwrap() - e.mean).abs() <= 1e-9 * e.mean.abs().max(1e-300),
                "{name} {j}"
            );
            for q in ["median", "p95"] {
                let (got, want) = (s[q].as_f64().unwrap(), if q == "median" { e.median } else { e.p95 });
                assert!(
                    (got - want).abs() <= 0.01 * want.abs() + 1e-12,
                    "{name} {j} {q}: {got} against {want}"
                );
            }
        }
    }
    // CSV: every run (not a page), streamed, exactly the CSV of the whole table's rows.
    let csv = http()
        .get(server.url(&format!("/v1/jobs/{id}?limit=3")))
        .header("accept", "text/csv")
        .send()
        .unwrap()
        .text()
        .unwrap();
    assert_eq!(csv, torquelab::output::runs_csv(&rows).unwrap());
    assert_eq!(csv.lines().count(), runs + 1);
    // A run's full result is computed again: the table's status and metrics, bit for bit, and its series.
    let run: Value =
        http().get(server.url(&format!("/v1/jobs/{id}/runs/1234"))).send().unwrap().json().unwrap();
    assert_eq!(run["metrics"], serde_json::to_value(&rows[1234].metrics).unwrap());
    assert!(run["series"]["e"].is_array(), "{}", run["series"]);
    let beyond = http().get(server.url(&format!("/v1/jobs/{id}/runs/{runs}"))).send().unwrap();
    assert_eq!(beyond.status(), 404);
    // The summary this node merged shard by shard while it was polled is bit for bit the one a
    // node that never saw the study merges at once from the same shards.
    assert!(server.terminate().success());
    let fresh = Server::start_in(&data, &["--study-above-runs", "100"]);
    assert_eq!(view(&fresh, &id, "?limit=0")["summary"], *summary);
    fresh.terminate();
}

/// The kept series of a study, read back as `GET /v1/jobs/{id}/series` gives them: per run, its
/// `e` series (joint 1) as (t, value).
fn kept_series(server: &Server, id: &str) -> std::collections::BTreeMap<u64, Vec<(f64, f64)>> {
    use arrow_array::{Array, Float64Array, StringArray, UInt32Array, UInt64Array};
    let file = parquet_at(server, &format!("/v1/jobs/{id}/series"));
    let mut runs = std::collections::BTreeMap::<u64, Vec<(f64, f64)>>::new();
    for batch in torquelab::columnar::parquet_batches(file.into()).unwrap() {
        let column = |name: &str| batch.column_by_name(name).unwrap().clone();
        let (run, series, index, t, value) =
            (column("run"), column("series"), column("index"), column("t"), column("value"));
        let run = run.as_any().downcast_ref::<UInt64Array>().unwrap();
        let series = series.as_any().downcast_ref::<StringArray>().unwrap();
        let index = index.as_any().downcast_ref::<UInt32Array>().unwrap();
        let t = t.as_any().downcast_ref::<Float64Array>().unwrap();
        let value = value.as_any().downcast_ref::<Float64Array>().unwrap();
        for r in 0..batch.num_rows() {
            if series.value(r) == "e" && !index.is_null(r) && index.value(r) == 1 {
                runs.entry(run.value(r)).or_default().push((t.value(r), value.value(r)));
            }
        }
    }
    runs
}

/// A study keeps series for the runs its request names: its worst by a measure (the exact worst
/// of its table), a uniform sample and explicit indices, each equal to the run computed again;
/// by default its worst 10 by `rms_error`; a request whose kept series would pass the limit is
/// refused at submission with the numbers.
#[test]
fn a_study_keeps_series_for_its_worst_sampled_and_named_runs() {
    let server = Server::start(&["--study-above-runs", "100", "--max-kept-series-values", "10000"]);
    let runs = 3000;
    let mut request = study(runs, 0.02);
    request["keep_series"] =
        json!({"worst": {"metric": "rms_error_tail", "count": 5}, "sample": 4, "indices": [17, 2999, 17]});
    let id = submit(&server, &request);
    assert_eq!(wait_ended(&server, &id)["progress"]["state"], "completed");
    let rows = rows_of(parquet_table(&server, &id));
    let kept = view(&server, &id, "?limit=0")["summary"]["kept_series"].clone();
    // The worst five: the table's five largest rms_error_tail over joints, worst first.
    let mut by_value: Vec<(f64, usize)> = rows
        .iter()
        .map(|r| (r.metrics.as_ref().unwrap().rms_error_tail.iter().copied().fold(0.0, f64::max), r.index))
        .collect();
    by_value.sort_by(|a, b| b.0.total_cmp(&a.0).then(b.1.cmp(&a.1)));
    let expected: Vec<Value> = by_value[..5].iter().map(|(v, run)| json!({"run": run, "value": v})).collect();
    assert_eq!(kept["worst"], json!(expected), "{kept}");
    assert_eq!(kept["measure"], "rms_error_tail (joints: max)");
    assert_eq!(kept["named"], json!([17, 2999]));
    let sampled: Vec<u64> = serde_json::from_value(kept["sampled"].clone()).unwrap();
    assert_eq!(sampled.len(), 4);
    // Every named, sampled and worst run has its series, and nothing else is stored but the
    // shards' own worst (5 a shard).
    let series = kept_series(&server, &id);
    let wanted =
        sampled.iter().copied().chain([17, 2999]).chain(by_value[..5].iter().map(|(_, r)| *r as u64));
    for run in wanted {
        assert!(series.contains_key(&run), "run {run} has no kept series");
    }
    assert_eq!(series.len() as u64, kept["stored"].as_u64().unwrap());
    assert!(series.len() <= MIN_SHARDS * 5 + 6, "{} runs kept", series.len());
    // A kept series is the run's own: the same as running it again.
    for run in [17, by_value[0].1 as u64] {
        let again: Value =
            http().get(server.url(&format!("/v1/jobs/{id}/runs/{run}"))).send().unwrap().json().unwrap();
        let t: Vec<f64> = serde_json::from_value(again["series"]["t"].clone()).unwrap();
        let e: Vec<f64> = serde_json::from_value(again["series"]["e"][0].clone()).unwrap();
        let stored: Vec<(f64, f64)> = t.into_iter().zip(e).collect();
        assert_eq!(series[&run], stored, "run {run}");
    }
    // By default: the worst 10 by rms_error.
    let id = submit(&server, &study(200, 0.01));
    wait_ended(&server, &id);
    let kept = view(&server, &id, "?limit=0")["summary"]["kept_series"].clone();
    assert_eq!(kept["measure"], "rms_error (joints: max)");
    assert_eq!(kept["worst"].as_array().unwrap().len(), 10);
    // Refused at submission: every run's series past the limit, a sample larger than the study,
    // an index beyond it, a misspelt metric.
    let mut all = study(runs, 0.02);
    all["keep_series"] = json!({"sample": runs});
    let refused = http().post(server.url("/v1/jobs")).json(&all).send().unwrap();
    assert_eq!(refused.status(), 422);
    let problem: Value = refused.json().unwrap();
    let detail = problem.to_string();
    assert!(
        detail.contains("/keep_series") && detail.contains("up to 3000 runs keep their series"),
        "{detail}"
    );
    assert!(detail.contains("--max-kept-series-values"), "{detail}");
    all["keep_series"] =
        json!({"sample": runs + 1, "indices": [runs], "worst": {"metric": "rms", "count": 1}});
    let problem: Value = http().post(server.url("/v1/jobs")).json(&all).send().unwrap().json().unwrap();
    let at: Vec<&str> =
        problem["errors"].as_array().unwrap().iter().map(|e| e["pointer"].as_str().unwrap()).collect();
    assert_eq!(
        at,
        ["/keep_series/worst/metric", "/keep_series/sample", "/keep_series/indices/0"],
        "{problem}"
    );
    server.terminate();
}

#[test]
fn a_cancelled_study_skips_its_queued_shards_and_counts_every_run_once() {
    let server = Server::start(&["--study-above-runs", "100", "--workers", "1"]);
    let id = submit(&server, &study(20_000, 0.5));
    std::thread::sleep(Duration::from_millis(300));
    let cancelled = http().delete(server.url(&format!("/v1/jobs/{id}"))).send().unwrap();
    assert_eq!(cancelled.status(), 202);
    let ended = wait_ended(&server, &id);
    assert_eq!(ended["progress"]["state"], "cancelled", "{ended}");
    let rows = rows_of(parquet_table(&server, &id));
    assert_eq!(rows.len(), 20_000, "every run in the table once");
    let skipped = rows.iter().filter(|r| r.message.as_deref() == Some(torquelab::jobs::SKIPPED)).count();
    assert!(skipped > 10_000, "queued shards are skipped: {skipped} of 20000");
    server.terminate();
}

#[test]
fn a_study_killed_mid_shard_finishes_after_a_restart_with_a_table_byte_identical_to_one_never_killed() {
    let request = study(4000, 1.0);
    let calm = Server::start(&["--study-above-runs", "100"]);
    let calm_id = submit(&calm, &request);
    wait_ended(&calm, &calm_id);
    let expected = parquet_table(&calm, &calm_id);
    calm.terminate();

    let data = fresh_data_dir();
    let server = Server::start_in(&data, &["--study-above-runs", "100"]);
    let id = submit(&server, &request);
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let v = view(&server, &id, "?limit=0");
        let done = v["progress"]["done"].as_u64().unwrap();
        if done > 0 {
            assert!(done < 4000, "the study ended before the kill; make its runs longer");
            break;
        }
        assert!(Instant::now() < deadline, "no shard committed: {v}");
        std::thread::sleep(Duration::from_millis(20));
    }
    server.kill();
    let server = Server::start_in(&data, &["--study-above-runs", "100"]);
    let ended = wait_ended(&server, &id);
    assert_eq!(ended["progress"]["done"], 4000);
    assert_eq!(ended["progress"]["state"], "completed", "{ended}");
    assert!(parquet_table(&server, &id) == expected, "the table differs from the uninterrupted study's");
    server.terminate();
}

/// moto's S3 server from the suite's venv, with a bucket `studies`, and the `AWS_*` settings
/// that reach it.
struct S3 {
    server: std::process::Child,
    endpoint: String,
}

impl S3 {
    fn start() -> Self {
        let python = crate::python::python();
        let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
        let server = std::process::Command::new(python.with_file_name("moto_server"))
            .args(["-H", "127.0.0.1", "-p", &port.to_string()])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("starting moto_server from the suite's venv");
        let endpoint = format!("http://127.0.0.1:{port}");
        let deadline = Instant::now() + Duration::from_secs(60);
        while http().get(&endpoint).send().is_err() {
            assert!(Instant::now() < deadline, "moto's server did not start");
            std::thread::sleep(Duration::from_millis(100));
        }
        let made = http().put(format!("{endpoint}/studies")).send().unwrap();
        assert!(made.status().is_success(), "making the bucket: {}", made.status());
        Self { server, endpoint }
    }

    fn env(&self) -> [(&str, &str); 5] {
        [
            ("AWS_ENDPOINT_URL", self.endpoint.as_str()),
            ("AWS_ALLOW_HTTP", "true"),
            ("AWS_REGION", "us-east-1"),
            ("AWS_ACCESS_KEY_ID", "testing"),
            ("AWS_SECRET_ACCESS_KEY", "testing"),
        ]
    }

    /// The keys under `prefix` in the bucket.
    fn keys(&self, prefix: &str) -> usize {
        let listing = http()
            .get(format!("{}/studies?list-type=2&prefix={prefix}", self.endpoint))
            .send()
            .unwrap()
            .text()
            .unwrap();
        listing.matches("<Key>").count()
    }
}

impl Drop for S3 {
    fn drop(&mut self) {
        let _ = self.server.kill();
        let _ = self.server.wait();
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// A study's table in S3-compatible object storage: the objects listed there, the table read back whole.
#[test]
fn a_study_keeps_its_shards_in_s3_compatible_object_storage() {
    let s3 = S3::start();
    let extra = ["--study-above-runs", "100", "--results-url", "s3://studies/torquelab"];
    let server = Server::start_with_env(&fresh_data_dir(), free_port(), &extra, &s3.env());
    let id = submit(&server, &study(1500, 0.02));
    let ended = wait_ended(&server, &id);
    assert_eq!(ended["progress"]["state"], "completed", "{ended}");
    let rows = rows_of(parquet_table(&server, &id));
    assert_eq!(rows.iter().map(|r| r.index).collect::<Vec<_>>(), (0..1500).collect::<Vec<_>>());
    assert_eq!(s3.keys(&format!("torquelab/jobs/{id}/")), MIN_SHARDS, "one object a shard");
    server.terminate();
}

/// PostgreSQL and the S3 test server, an API node and two workers, one SIGKILLed while it holds
/// a shard: every run counted once, and the table byte-identical to a single SQLite node's.
#[test]
fn two_workers_share_a_study_through_postgresql_and_one_killed_mid_shard_loses_nothing() {
    use crate::cluster::Worker;
    let request = study(4000, 1.0);
    let single = Server::start(&["--study-above-runs", "100"]);
    let single_id = submit(&single, &request);
    wait_ended(&single, &single_id);
    let expected = parquet_table(&single, &single_id);
    single.terminate();

    let (pg, s3) = (crate::postgres::Postgres::start(), S3::start());
    let results = ["--results-url", "s3://studies/shared"];
    let api_args =
        [&["--database-url", &pg.url, "--api-only", "--study-above-runs", "100"][..], &results[..]].concat();
    let api = Server::start_with_env(&fresh_data_dir(), free_port(), &api_args, &s3.env());
    let worker_args = [&["--lease-s", "2"][..], &results[..]].concat();
    let doomed = Worker::start_with_env(&pg.url, &worker_args, &s3.env());
    let survivor = Worker::start_with_env(&pg.url, &worker_args, &s3.env());
    let id = submit(&api, &request);
    let owner = format!("%:{}:%", doomed.pid());
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let held = pg.query(&format!(
            "SELECT count(*) FROM shards WHERE state = 'running' AND lease_owner LIKE '{owner}'"
        ));
        if held[0] != "0" {
            break;
        }
        assert!(Instant::now() < deadline, "the doomed worker never held a shard");
        std::thread::sleep(Duration::from_millis(10));
    }
    doomed.kill();
    let ended = wait_ended(&api, &id);
    assert_eq!(ended["progress"]["state"], "completed", "{ended}");
    assert_eq!(ended["progress"]["done"], 4000);
    let again = pg.query(&format!("SELECT count(*) FROM shards WHERE job_id = '{id}' AND attempts > 1"));
    assert_ne!(again[0], "0", "the killed worker's shard was claimed again");
    assert!(parquet_table(&api, &id) == expected, "the shared study's table differs from one node's");
    assert_eq!(s3.keys(&format!("shared/jobs/{id}/")), MIN_SHARDS, "one object a shard, none twice");
    assert!(survivor.terminate().success());
    api.terminate();
}

/// Workers told to exit when idle (a Kubernetes Indexed Job's) run a study submitted before they
/// start, then exit 0 on their own once the queue has nothing for them; a wrong idle time is
/// refused before the worker connects.
#[test]
fn workers_that_exit_when_idle_finish_a_study_then_exit_on_their_own() {
    use crate::cluster::Worker;
    let pg = crate::postgres::Postgres::start();
    let results = fresh_data_dir().join("results");
    let results_url = format!("file://{}", results.display());
    let api_args =
        ["--database-url", &pg.url, "--api-only", "--study-above-runs", "100", "--results-url", &results_url];
    let api = Server::start_with_env(&fresh_data_dir(), free_port(), &api_args, &[]);
    let id = submit(&api, &study(2000, 0.02));
    let worker_args = ["--exit-when-idle-s", "1", "--results-url", &results_url];
    let mut workers = [Worker::start(&pg.url, &worker_args), Worker::start(&pg.url, &worker_args)];
    let ended = wait_ended(&api, &id);
    assert_eq!(ended["progress"]["state"], "completed", "{ended}");
    assert_eq!(ended["progress"]["done"], 2000);
    for worker in &mut workers {
        let status = worker.exit_within(Duration::from_secs(20)).expect("an idle worker did not exit");
        assert!(status.success(), "{status}");
    }
    let refused = std::process::Command::new(env!("CARGO_BIN_EXE_torquelab"))
        .args(["worker", "--database-url", &pg.url, "--exit-when-idle-s=-1"])
        .output()
        .unwrap();
    assert!(!refused.status.success());
    let said = String::from_utf8_lossy(&refused.stderr);
    assert!(said.contains("--exit-when-idle-s -1: not a number of seconds"), "{said}");
    api.terminate();
}

/// A study past its time to live answers 410 and its objects are removed from the results store.
#[test]
fn an_expired_study_leaves_no_objects_behind() {
    let data = fresh_data_dir();
    let server = Server::start_in(&data, &["--study-above-runs", "100", "--result-ttl-s", "2"]);
    let id = submit(&server, &study(500, 0.02));
    wait_ended(&server, &id);
    let objects = data.join("results").join("jobs").join(&id);
    assert_eq!(std::fs::read_dir(&objects).unwrap().count(), MIN_SHARDS, "one object a shard");
    let series = data.join("results").join("series").join(&id);
    assert_eq!(
        std::fs::read_dir(&series).unwrap().count(),
        MIN_SHARDS,
        "one series object a shard (its worst 10)"
    );
    let deadline = Instant::now() + Duration::from_secs(30);
    while http().get(server.url(&format!("/v1/jobs/{id}"))).send().unwrap().status() != 410 {
        assert!(Instant::now() < deadline, "the study never expired");
        std::thread::sleep(Duration::from_millis(50));
    }
    let deadline = Instant::now() + Duration::from_secs(10);
    while [&objects, &series].iter().any(|d| std::fs::read_dir(d).is_ok_and(|d| d.count() > 0)) {
        assert!(Instant::now() < deadline, "the expired study's objects are still in {}", objects.display());
        std::thread::sleep(Duration::from_millis(50));
    }
    server.terminate();
}

/// A tune's and a league's members on each candidate, as the report lists them.
fn member_runs(v: &Value) -> Vec<(u64, String, Value)> {
    let mut runs = Vec::new();
    for candidate in v["tune"]["candidates"].as_array().unwrap() {
        if candidate["state"] != "evaluated" {
            continue;
        }
        for m in candidate["members"].as_array().unwrap() {
            runs.push((
                m["run"].as_u64().unwrap(),
                m["state"].as_str().unwrap().into(),
                m["metrics"].clone(),
            ));
        }
    }
    runs
}

/// A tune of more runs than `--study-above-runs` rides shards (its runs a study's rows: its
/// bases, draws and tuned values as columns, its generations appended as shards): the same
/// candidates, history, incumbent, validation and Pareto set as run by run, and every evaluated
/// candidate's runs with the same metrics; its table reads back from its shards' objects.
#[test]
fn a_tune_above_the_study_threshold_rides_shards_with_the_result_it_has_run_by_run() {
    use crate::conformance::{small_tune, tune_result};
    let by_rows = Server::start(&[]);
    let by_shards = Server::start(&["--study-above-runs", "0"]);
    let tune = small_tune();
    let (a, b) = (submit(&by_rows, &tune), submit(&by_shards, &tune));
    let (rows, shards) = (wait_tuned(&by_rows, &a), wait_tuned(&by_shards, &b));
    assert_eq!(shards["progress"]["state"], "completed", "{shards}");
    assert_eq!(shards["progress"]["total"], rows["progress"]["total"]);
    assert_eq!(tune_result(&shards), tune_result(&rows));
    assert!(shards["summary"]["quantile_relative_error"].is_number(), "a study's summary: {shards}");
    assert!(rows["summary"]["quantile_relative_error"].is_null(), "run by run: {rows}");
    assert_eq!(shards["tune"]["runs_saved_by_pruning"], 0, "a shard commits its runs together");
    let (with_rows, with_shards) =
        (view(&by_rows, &a, "?members=true"), view(&by_shards, &b, "?members=true"));
    let on_shards = member_runs(&with_shards);
    for run in member_runs(&with_rows) {
        assert!(on_shards.contains(&run), "run {} differs on shards", run.0);
    }
    assert!(!on_shards.is_empty());
    let table = rows_of(parquet_table(&by_shards, &b));
    assert_eq!(table.len() as u64, shards["progress"]["total"].as_u64().unwrap());
    assert!(table.iter().enumerate().all(|(k, r)| r.index == k && r.metrics.is_some()));
}

fn wait_tuned(server: &Server, id: &str) -> Value {
    let deadline = Instant::now() + Duration::from_secs(300);
    loop {
        let v = view(server, id, "");
        if v["progress"]["done"] == v["progress"]["total"] && v["tune"]["finished"] == true {
            return v;
        }
        assert!(Instant::now() < deadline, "the tune did not finish: {v}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The same tune on shards across a PostgreSQL queue, two worker processes and S3-compatible
/// object storage: the result a single node has.
#[test]
fn a_tune_on_shards_gives_one_nodes_result_across_workers_on_postgresql() {
    use crate::cluster::Worker;
    use crate::conformance::{small_tune, tune_result};
    let single = Server::start(&["--study-above-runs", "0"]);
    let local = submit(&single, &small_tune());
    let local = wait_tuned(&single, &local);
    let (pg, s3) = (crate::postgres::Postgres::start(), S3::start());
    let results = ["--results-url", "s3://studies/tunes"];
    let api_args =
        [&["--database-url", &pg.url, "--api-only", "--study-above-runs", "0"][..], &results[..]].concat();
    let api = Server::start_with_env(&fresh_data_dir(), free_port(), &api_args, &s3.env());
    let workers = [
        Worker::start_with_env(&pg.url, &results, &s3.env()),
        Worker::start_with_env(&pg.url, &results, &s3.env()),
    ];
    let id = submit(&api, &small_tune());
    let shared = wait_tuned(&api, &id);
    assert_eq!(shared["progress"]["state"], "completed", "{shared}");
    assert_eq!(tune_result(&shared), tune_result(&local));
    let shards = pg.query(&format!("SELECT count(*) FROM shards WHERE job_id = '{id}'"));
    assert!(shards[0].parse::<usize>().unwrap() > 1, "its generations were appended as shards");
    let rows = pg.query(&format!("SELECT count(*) FROM runs WHERE job_id = '{id}'"));
    assert_eq!(rows[0], "0", "no run row");
    for w in workers {
        assert!(w.terminate().success());
    }
    api.terminate();
}
