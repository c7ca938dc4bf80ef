//! Many nodes on one PostgreSQL queue (a real server from the Debian
//! package, started here): API nodes and worker processes share sweeps; a
//! worker SIGKILLed mid-sweep loses nothing; every node answers the same;
//! a restart of PostgreSQL mid-sweep loses nothing either.

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::{Value, json};
use torquelab::jobs::store::JobStore;

use crate::cli::Server;
use crate::durability::{http, sweep};
use crate::postgres::Postgres;

const BIN: &str = env!("CARGO_BIN_EXE_torquelab");

/// A `torquelab worker` process.
pub(crate) struct Worker(Child);

impl Worker {
    pub(crate) fn start(url: &str, extra: &[&str]) -> Self {
        Self::start_with_env(url, extra, &[])
    }

    /// [`Worker::start`] with these environment variables set for the worker alone.
    pub(crate) fn start_with_env(url: &str, extra: &[&str], env: &[(&str, &str)]) -> Self {
        let child = Command::new(BIN)
            .envs(env.iter().copied())
            .args(["worker", "--database-url", url, "--workers", "1", "--poll-s", "0.05"])
            .args(extra)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        Self(child)
    }

    pub(crate) fn pid(&self) -> u32 {
        self.0.id()
    }

    /// SIGKILL, as in a crash.
    pub(crate) fn kill(mut self) {
        self.0.kill().unwrap();
        self.0.wait().unwrap();
    }

    /// SIGTERM, and the exit status.
    pub(crate) fn terminate(mut self) -> std::process::ExitStatus {
        Command::new("kill").args(["-TERM", &self.0.id().to_string()]).status().unwrap();
        self.exit_within(Duration::from_secs(30)).expect("worker ignored SIGTERM")
    }

    /// Its exit status once it has exited, if it does within `timeout`.
    pub(crate) fn exit_within(&mut self, timeout: Duration) -> Option<std::process::ExitStatus> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(status) = self.0.try_wait().unwrap() {
                return Some(status);
            }
            if Instant::now() >= deadline {
                return None;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn get(server: &Server, path: &str) -> Value {
    http().get(server.url(path)).send().unwrap().json().unwrap()
}

fn submit(server: &Server, body: &Value, key: Option<&str>) -> reqwest::blocking::Response {
    let mut request = http().post(server.url("/v1/jobs")).json(body);
    if let Some(key) = key {
        request = request.header("idempotency-key", key);
    }
    request.send().unwrap()
}

/// Polls the job on `server` until `done(view)`, for at most `limit`.
fn wait_until(server: &Server, id: &str, limit: Duration, done: impl Fn(&Value) -> bool) -> Value {
    let deadline = Instant::now() + limit;
    loop {
        let view = get(server, &format!("/v1/jobs/{id}"));
        if done(&view) {
            return view;
        }
        assert!(Instant::now() < deadline, "timed out: {view}");
        std::thread::sleep(Duration::from_millis(25));
    }
}

fn finished(view: &Value) -> bool {
    view["progress"]["state"] != "queued" && view["progress"]["state"] != "running"
}

#[test]
fn two_workers_share_a_sweep_and_one_killed_mid_sweep_loses_nothing() {
    let pg = Postgres::start();
    let api = Server::start(&["--database-url", &pg.url, "--api-only"]);
    let lease = ["--lease-s", "2", "--claim-chunk", "2"];
    let (doomed, survivor) = (Worker::start(&pg.url, &lease), Worker::start(&pg.url, &lease));
    // Both workers are connected before the sweep arrives (each names itself after its pid).
    let deadline = Instant::now() + Duration::from_secs(60);
    for worker in [&doomed, &survivor] {
        let named = format!(
            "SELECT count(*) FROM pg_stat_activity WHERE application_name LIKE '%:{}:%'",
            worker.pid()
        );
        while pg.query(&named)[0] == "0" {
            assert!(Instant::now() < deadline, "worker {} did not connect", worker.pid());
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    let body = sweep(24, 10.0);
    let job: Value = submit(&api, &body, None).json().unwrap();
    let id = job["id"].as_str().unwrap().to_string();

    // Once a few runs are done, crash a worker that holds runs.
    let owner = format!("%:{}:%", doomed.pid());
    let deadline = Instant::now() + Duration::from_secs(120);
    let held = loop {
        let view = get(&api, &format!("/v1/jobs/{id}"));
        let held = pg.query(&format!(
            "SELECT count(*) FROM runs WHERE state = 'running' AND lease_owner LIKE '{owner}'"
        ))[0]
            .parse::<u32>()
            .unwrap();
        if view["progress"]["done"].as_u64().unwrap() >= 4 && held > 0 {
            break held;
        }
        assert!(view["progress"]["state"] == "running" || view["progress"]["state"] == "queued", "{view}");
        assert!(Instant::now() < deadline, "no progress: {view}");
        std::thread::sleep(Duration::from_millis(10));
    };
    doomed.kill();

    let after = wait_until(&api, &id, Duration::from_secs(240), finished);
    assert_eq!(after["progress"]["state"], "completed", "{after}");
    assert_eq!(after["progress"]["done"], 24);
    let runs = after["runs"].as_array().unwrap();
    let indices: Vec<u64> = runs.iter().map(|r| r["index"].as_u64().unwrap()).collect();
    assert_eq!(indices, (0..24).collect::<Vec<_>>(), "every run present exactly once");
    assert!(runs.iter().all(|r| r["state"] == "completed"), "{after}");
    // The killed worker's runs were claimed again once its leases ran out.
    let again: u32 = pg.query(&format!("SELECT count(*) FROM runs WHERE job_id = '{id}' AND attempts > 1"))
        [0]
    .parse()
    .unwrap();
    assert!(again >= 1, "{held} runs were held by the killed worker, none claimed again");
    let finishers = pg.query(&format!("SELECT DISTINCT finished_by FROM runs WHERE job_id = '{id}'"));
    assert!(finishers.len() >= 2, "both workers should have finished runs: {finishers:?}");

    // The same sweep on one node (SQLite) gives the same results, run for run.
    let single = Server::start(&[]);
    let alone: Value = submit(&single, &body, None).json().unwrap();
    let alone_id = alone["id"].as_str().unwrap();
    let alone_view = wait_until(&single, alone_id, Duration::from_secs(240), finished);
    assert_eq!(alone_view["progress"]["state"], "completed");
    assert_eq!(alone_view["summary"], after["summary"]);
    for i in 0..24 {
        let shared = get(&api, &format!("/v1/jobs/{id}/runs/{i}"));
        let local = get(&single, &format!("/v1/jobs/{alone_id}/runs/{i}"));
        assert_eq!(shared["metrics"], local["metrics"], "run {i}");
        assert_eq!(shared["series"], local["series"], "run {i}");
        assert_eq!(shared["resolved"], local["resolved"], "run {i}");
    }
    assert!(survivor.terminate().success());
    single.terminate();
    api.terminate();
}

#[test]
fn every_api_node_answers_the_same_about_shared_jobs() {
    let pg = Postgres::start();
    // One node runs jobs itself; the other only serves the API, with a time to live.
    let a = Server::start(&["--database-url", &pg.url, "--lease-s", "2"]);
    let b = Server::start(&["--database-url", &pg.url, "--api-only", "--result-ttl-s", "2"]);
    let body = sweep(6, 1.0);

    // Idempotency across nodes.
    let first = submit(&a, &body, Some("study-1"));
    assert_eq!(first.status(), 202);
    let id = first.json::<Value>().unwrap()["id"].as_str().unwrap().to_string();
    let replay = submit(&b, &body, Some("study-1"));
    assert_eq!(replay.status(), 200);
    assert_eq!(replay.headers()["idempotent-replayed"], "true");
    assert_eq!(replay.json::<Value>().unwrap()["id"], id.as_str());
    let other = submit(&b, &sweep(5, 1.0), Some("study-1"));
    assert_eq!(other.status(), 422);
    assert!(other.text().unwrap().contains("different request"));

    // Progress events from the node that did not take the job.
    let events = http().get(b.url(&format!("/v1/jobs/{id}/events"))).send().unwrap().text().unwrap();
    assert!(events.contains("event: completed"), "{events}");
    let last = events.lines().rfind(|l| l.starts_with("data:")).unwrap();
    let progress: Value = serde_json::from_str(last.trim_start_matches("data:").trim()).unwrap();
    assert_eq!(progress, json!({"done": 6, "total": 6, "state": "completed"}));
    let (view_a, view_b) = (get(&a, &format!("/v1/jobs/{id}")), get(&b, &format!("/v1/jobs/{id}")));
    assert_eq!(view_a, view_b);
    assert_eq!(view_a["summary"]["completed"], 6);
    assert_eq!(get(&a, "/v1/jobs")["items"][0]["id"], id.as_str());
    assert_eq!(get(&b, "/v1/jobs")["total"], 1);
    let result = get(&b, &format!("/v1/jobs/{id}/runs/5"));
    assert_eq!(result["status"], "completed");
    let csv = http()
        .get(b.url(&format!("/v1/jobs/{id}/runs/5")))
        .header("accept", "text/csv")
        .send()
        .unwrap()
        .text()
        .unwrap();
    assert!(csv.starts_with("t,"), "{csv}");
    let none = http().get(b.url(&format!("/v1/jobs/{id}/runs/6"))).send().unwrap();
    assert_eq!(none.status(), 404);

    // Cancellation through one node, seen by the other.
    let long: Value = submit(&a, &sweep(24, 20.0), None).json().unwrap();
    let long_id = long["id"].as_str().unwrap().to_string();
    wait_until(&a, &long_id, Duration::from_secs(60), |v| v["progress"]["state"] == "running");
    let metrics = http().get(b.url("/metrics")).send().unwrap().text().unwrap();
    let count = |state: &str| -> u64 {
        let prefix = format!("torquelab_shared_queue_runs{{state=\"{state}\"}} ");
        let line = metrics.lines().find(|l| l.starts_with(&prefix)).unwrap_or_else(|| panic!("{metrics}"));
        line[prefix.len()..].parse().unwrap()
    };
    // The long sweep is under way: some of its 24 runs wait or run, on node a, seen from node b.
    assert!(count("queued") + count("running") > 0, "{metrics}");
    let cancelled = http().delete(b.url(&format!("/v1/jobs/{long_id}"))).send().unwrap();
    assert_eq!(cancelled.status(), 202);
    let seen = wait_until(&a, &long_id, Duration::from_secs(60), |v| {
        v["progress"]["done"] == v["progress"]["total"]
    });
    assert_eq!(seen["progress"]["state"], "cancelled");
    let states: Vec<&str> =
        seen["runs"].as_array().unwrap().iter().map(|r| r["state"].as_str().unwrap()).collect();
    assert!(states.iter().all(|s| *s == "completed" || *s == "cancelled"), "{states:?}");
    let skipped =
        seen["runs"].as_array().unwrap().iter().filter(|r| r["message"] == "cancelled before it started");
    assert!(skipped.count() > 0, "{seen}");
    let again = http().delete(a.url(&format!("/v1/jobs/{long_id}"))).send().unwrap();
    assert_eq!(again.status(), 409);

    // Retention set by the submitting node, seen by every node.
    let brief: Value = submit(&b, &sweep(2, 0.5), None).json().unwrap();
    let short_id = brief["id"].as_str().unwrap().to_string();
    wait_until(&a, &short_id, Duration::from_secs(60), finished);
    let deadline = Instant::now() + Duration::from_secs(30);
    while http().get(a.url(&format!("/v1/jobs/{short_id}"))).send().unwrap().status() != 410 {
        assert!(Instant::now() < deadline, "the job never expired");
        std::thread::sleep(Duration::from_millis(100));
    }
    assert_eq!(http().get(b.url(&format!("/v1/jobs/{short_id}/runs/0"))).send().unwrap().status(), 410);
    assert_eq!(http().get(b.url(&format!("/v1/jobs/{id}"))).send().unwrap().status(), 200);
    a.terminate();
    b.terminate();
}

#[test]
fn a_worker_stopped_with_sigterm_puts_its_unfinished_runs_back_in_the_queue() {
    let pg = Postgres::start();
    let api = Server::start(&["--database-url", &pg.url, "--api-only"]);
    let worker = Worker::start(&pg.url, &["--grace-period-s", "0", "--claim-chunk", "3"]);
    let job: Value = submit(&api, &sweep(8, 20.0), None).json().unwrap();
    let id = job["id"].as_str().unwrap().to_string();
    let deadline = Instant::now() + Duration::from_secs(60);
    while pg.query(&format!("SELECT count(*) FROM runs WHERE job_id = '{id}' AND state = 'running'"))[0]
        == "0"
    {
        assert!(Instant::now() < deadline, "the worker claimed nothing");
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(worker.terminate().success());
    // Nothing is left running or leased: the runs wait for the next worker.
    let states = pg.query(&format!(
        "SELECT state, count(*) FROM runs WHERE job_id = '{id}' AND lease_owner IS NOT NULL GROUP BY state"
    ));
    assert!(states.is_empty(), "runs still leased after a clean stop: {states:?}");
    let view = get(&api, &format!("/v1/jobs/{id}"));
    assert!(view["progress"]["done"].as_u64().unwrap() < 8, "{view}");
    assert!(
        view["runs"].as_array().unwrap().iter().all(|r| r["state"] == "queued" || r["state"] == "completed")
    );
    // Without its database the node is not ready, and job requests get 503, not a hang.
    assert_eq!(get(&api, "/readyz")["status"], "ok");
    drop(pg);
    let unready = http().get(api.url("/readyz")).send().unwrap();
    assert_eq!(unready.status(), 503);
    assert_eq!(unready.json::<Value>().unwrap()["status"], "database unreachable");
    let refused = http().get(api.url(&format!("/v1/jobs/{id}"))).send().unwrap();
    assert_eq!(refused.status(), 503);
    assert!(refused.headers().contains_key("retry-after"));
    api.terminate();
}

#[test]
fn nodes_reach_postgresql_over_tls_and_refuse_a_certificate_they_cannot_verify() {
    let pg = Postgres::start_with_tls();
    let verified = format!("{}?sslmode=verify-full&sslrootcert={}", pg.url, pg.ca().display());
    let node = Server::start(&["--database-url", &verified]);
    let job: Value =
        submit(&node, &json!({"kind": "batch", "specs": [{"simulation": {"t_end": 0.5}}]}), None)
            .json()
            .unwrap();
    let view = wait_until(&node, job["id"].as_str().unwrap(), Duration::from_secs(60), finished);
    assert_eq!(view["progress"]["state"], "completed");
    let encrypted = pg.query(
        "SELECT bool_and(s.ssl), count(*) FROM pg_stat_ssl s JOIN pg_stat_activity a USING (pid) \
         WHERE a.application_name LIKE 'torquelab serve%'",
    );
    assert!(encrypted[0].starts_with("t|"), "the node's connections: {encrypted:?}");
    // Without the CA, the server's certificate cannot be verified: the worker stops at once.
    let unverified = format!("{}?sslmode=verify-full", pg.url);
    let started = Instant::now();
    let out = Command::new(BIN).args(["worker", "--database-url", &unverified]).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.to_lowercase().contains("certificate"), "{err}");
    assert!(started.elapsed() < Duration::from_secs(20), "a verification failure is not retried: {err}");
    node.terminate();
}

#[tokio::test(flavor = "multi_thread")]
async fn the_database_announces_each_start_finish_and_cancellation_of_a_job() {
    let pg = Postgres::start();
    let cluster = torquelab::cluster::Cluster::connect(&pg.url, 4, "torquelab test").await.unwrap();
    announces_each_change_with_its_kind(std::sync::Arc::new(cluster)).await;
}

#[tokio::test(flavor = "multi_thread")]
async fn a_node_database_announces_each_change_with_its_kind() {
    let store = torquelab::store::SqliteStore::in_memory().unwrap();
    announces_each_change_with_its_kind(std::sync::Arc::new(store)).await;
}

/// Submission, a start, a finish and a cancellation are each announced once, with their kind;
/// a refused second write announces nothing. The worker renews its leases only on a
/// cancellation, so a kind announced wrongly would either miss a cancellation or renew on
/// every finished run.
async fn announces_each_change_with_its_kind(store: std::sync::Arc<dyn JobStore>) {
    use torquelab::jobs::store::{Change, ChangeKind};
    use torquelab::jobs::{Finished, RunState, Submission};
    use torquelab::spec::Limits;
    let jobs = torquelab::jobs::Jobs::new(std::sync::Arc::clone(&store), Limits::default(), None, 100);
    let mut changes = store.changes();
    let request: torquelab::job::JobRequest =
        serde_json::from_value(json!({"kind": "batch", "specs": [{}, {}]})).unwrap();
    let runs = torquelab::job::expand(&request, &Limits::default(), 10).unwrap();
    let submission = Submission { request: Some(request), ..Submission::of(torquelab::job::JobKind::Batch) };
    let (job, created) = jobs.submit(submission.clone(), runs.clone()).await.unwrap();
    assert!(created);
    let change = |kind| Change { job: job.id, kind };
    assert_eq!(announced(&mut changes).await, change(ChangeKind::Submitted), "the job was submitted");
    let claimed = store.claim("test-worker", 1, 30.0).await.unwrap();
    assert_eq!((claimed.len(), claimed[0].job, claimed[0].index), (1, job.id, 0));
    assert_eq!(announced(&mut changes).await, change(ChangeKind::Progress), "the job started");
    let finished = Finished {
        state: RunState::Failed,
        message: "a test".into(),
        metrics: None,
        result: None,
        cpu_s: 0.0,
    };
    assert!(store.finish("test-worker", job.id, 0, finished.clone()).await.unwrap());
    assert_eq!(announced(&mut changes).await, change(ChangeKind::Progress), "a run finished");
    // A second write of the same run is refused, and announces nothing.
    assert!(!store.finish("another-worker", job.id, 0, finished).await.unwrap());
    assert!(jobs.cancel(job.id).await.unwrap().is_some());
    assert_eq!(announced(&mut changes).await, change(ChangeKind::Cancelled), "the job was cancelled");
    let torquelab::jobs::Lookup::Found(info) = jobs.lookup(job.id).await.unwrap() else { panic!("no job") };
    let progress = info.progress;
    assert_eq!((progress.done, progress.total), (2, 2));
    assert!(changes.try_recv().is_err(), "nothing else was announced");
}

/// The job rules over `cluster`, with a queue of `max_queued` runs.
fn jobs_on(cluster: &torquelab::cluster::Cluster, max_queued: usize) -> torquelab::jobs::Jobs {
    let store: std::sync::Arc<dyn JobStore> = std::sync::Arc::new(cluster.clone());
    torquelab::jobs::Jobs::new(store, torquelab::spec::Limits::default(), None, max_queued)
}

/// Claims through the store, with what each claimed run asks of its worker.
async fn claim(
    cluster: &torquelab::cluster::Cluster,
    worker: &str,
    count: usize,
    lease_s: f64,
) -> Result<Vec<torquelab::cluster::Claimed>, torquelab::jobs::StoreError> {
    Ok(JobStore::claim(cluster, worker, count, lease_s)
        .await?
        .into_iter()
        .map(torquelab::jobs::work_for)
        .collect())
}

async fn announced(
    changes: &mut tokio::sync::broadcast::Receiver<torquelab::jobs::store::Change>,
) -> torquelab::jobs::store::Change {
    tokio::time::timeout(Duration::from_secs(10), changes.recv()).await.expect("announced in time").unwrap()
}

#[tokio::test(flavor = "multi_thread")]
async fn a_run_whose_workers_keep_dying_is_failed_after_five_attempts_and_a_released_run_is_not_counted() {
    use torquelab::cluster::{Cluster, MAX_ATTEMPTS, Work};
    use torquelab::jobs::Submission;
    use torquelab::spec::Limits;
    let pg = Postgres::start();
    let cluster = Cluster::connect(&pg.url, 4, "torquelab test").await.unwrap();
    let request: torquelab::job::JobRequest =
        serde_json::from_value(json!({"kind": "batch", "specs": [{}]})).unwrap();
    let runs = torquelab::job::expand(&request, &Limits::default(), 10).unwrap();
    let submission = Submission { request: Some(request), ..Submission::of(torquelab::job::JobKind::Batch) };
    let (job, _) = jobs_on(&cluster, 100).submit(submission.clone(), runs.clone()).await.unwrap();
    // Released on purpose (a clean shutdown) twice: not counted as attempts.
    for _ in 0..2 {
        let claimed = claim(&cluster, "polite", 1, 30.0).await.unwrap();
        assert!(matches!(claimed[0].work, Work::Run(_)));
        JobStore::release(&cluster, "polite", job.id, 0).await.unwrap();
    }
    // Leases of no length: each claim finds the previous claimer gone.
    for attempt in 1..=MAX_ATTEMPTS {
        let claimed = claim(&cluster, &format!("doomed-{attempt}"), 1, 0.0).await.unwrap();
        assert_eq!(claimed.len(), 1, "attempt {attempt}");
        assert!(matches!(claimed[0].work, Work::Run(_)), "attempt {attempt}");
    }
    let last = claim(&cluster, "survivor", 1, 30.0).await.unwrap();
    let Work::Broken(why) = &last[0].work else { panic!("claimed again after {MAX_ATTEMPTS} attempts") };
    assert!(why.contains("not tried again"), "{why}");
}

#[tokio::test(flavor = "multi_thread")]
async fn concurrent_submissions_never_fill_the_shared_queue_past_its_limit() {
    use torquelab::cluster::Cluster;
    use torquelab::jobs::{Refused, Submission};
    use torquelab::spec::Limits;
    let pg = Postgres::start();
    // Two API nodes' worth of connections, each submission on its own.
    let nodes = [
        Cluster::connect(&pg.url, 8, "torquelab test a").await.unwrap(),
        Cluster::connect(&pg.url, 8, "torquelab test b").await.unwrap(),
    ];
    // Every connection open before the race starts.
    futures_util::future::join_all((0..16).map(|i| JobStore::ping(&nodes[i % 2]))).await;
    let request: torquelab::job::JobRequest =
        serde_json::from_value(json!({"kind": "batch", "specs": vec![json!({}); 300]})).unwrap();
    let runs = torquelab::job::expand(&request, &Limits::default(), 300).unwrap();
    let submission = Submission { request: Some(request), ..Submission::of(torquelab::job::JobKind::Batch) };
    // 16 submissions of 300 runs at once into a queue of 1000: three fit.
    let start = std::sync::Arc::new(tokio::sync::Barrier::new(16));
    let attempts: Vec<_> = (0..16)
        .map(|i| {
            let (cluster, submission, runs) = (nodes[i % 2].clone(), submission.clone(), runs.clone());
            let start = start.clone();
            tokio::spawn(async move {
                start.wait().await;
                jobs_on(&cluster, 1000).submit(submission.clone(), runs.clone()).await
            })
        })
        .collect();
    let mut accepted = 0;
    for attempt in attempts {
        match attempt.await.unwrap() {
            Ok((_, created)) => {
                assert!(created);
                accepted += 1;
            }
            Err(Refused::QueueFull) => {}
            Err(other) => panic!("refused for another reason: {other:?}"),
        }
    }
    assert_eq!(accepted, 3);
    assert_eq!(pg.query("SELECT count(*) FROM runs WHERE state = 'queued'"), ["900"]);
}

#[test]
fn a_sweep_survives_a_restart_of_postgresql_and_every_node_carries_on() {
    let mut pg = Postgres::start();
    // A node with its own worker, and a worker process, sharing the sweep.
    let node = Server::start(&["--database-url", &pg.url, "--lease-s", "3", "--poll-s", "0.05"]);
    let mut worker = Worker::start(&pg.url, &["--lease-s", "3"]);
    let job: Value = submit(&node, &sweep(200, 10.0), None).json().unwrap();
    let id = job["id"].as_str().unwrap().to_string();
    let done = format!(
        "SELECT count(*) FROM runs WHERE job_id = '{id}' AND state <> 'queued' AND state <> 'running'"
    );
    let deadline = Instant::now() + Duration::from_secs(60);
    while pg.query(&done)[0].parse::<u32>().unwrap() < 10 {
        assert!(Instant::now() < deadline, "no progress before the restart");
        std::thread::sleep(Duration::from_millis(10));
    }
    pg.restart(Duration::from_secs(2));
    let before = pg.query(&done)[0].parse::<u32>().unwrap();
    assert!(before < 200, "the sweep ended before the restart; make it longer");
    let by_worker = format!(
        "SELECT count(*) FROM runs WHERE job_id = '{id}' AND finished_by LIKE '%:{}:%'",
        worker.pid()
    );
    let worker_before = pg.query(&by_worker)[0].parse::<u32>().unwrap();

    let after = wait_until(&node, &id, Duration::from_secs(240), finished);
    assert_eq!(after["progress"]["state"], "completed", "{after}");
    assert_eq!(after["progress"]["done"], 200);
    let runs = after["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 200);
    assert!(runs.iter().all(|r| r["state"] == "completed"), "{after}");
    let worker_after = pg.query(&by_worker)[0].parse::<u32>().unwrap();
    assert!(worker_after > worker_before, "the worker process finished nothing after the restart");
    assert!(worker.0.try_wait().unwrap().is_none(), "the worker exited when its database went away");
    assert_eq!(get(&node, "/readyz")["status"], "ok");
    assert!(worker.terminate().success());
    node.terminate();
}

#[tokio::test(flavor = "multi_thread")]
async fn announcements_resume_once_a_restarted_database_is_back() {
    use torquelab::cluster::Cluster;
    use torquelab::jobs::Submission;
    use torquelab::spec::Limits;
    let mut pg = Postgres::start();
    let cluster = Cluster::connect(&pg.url, 4, "torquelab test").await.unwrap();
    let mut changes = JobStore::changes(&cluster);
    tokio::task::block_in_place(|| pg.restart(Duration::from_secs(1)));
    let request: torquelab::job::JobRequest =
        serde_json::from_value(json!({"kind": "batch", "specs": [{}]})).unwrap();
    let runs = torquelab::job::expand(&request, &Limits::default(), 10).unwrap();
    let submission = Submission { request: Some(request), ..Submission::of(torquelab::job::JobKind::Batch) };
    // The pool's connections died with the server, and the listener's: the
    // first uses may fail, then both reconnect. The listener misses what
    // happened while it was away, but hears what happens after.
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        assert!(Instant::now() < deadline, "announcements did not resume");
        let Ok((job, _)) = jobs_on(&cluster, 100).submit(submission.clone(), runs.clone()).await else {
            tokio::time::sleep(Duration::from_millis(100)).await;
            continue;
        };
        if jobs_on(&cluster, 100).cancel(job.id).await.is_ok_and(|c| c.is_some()) {
            let heard = tokio::time::timeout(Duration::from_millis(500), changes.recv()).await;
            if heard.is_ok_and(|change| change.is_ok_and(|change| change.job == job.id)) {
                break;
            }
        }
    }
}

/// The value of an unlabelled metric in a Prometheus text exposition.
fn metric(exposition: &str, name: &str) -> f64 {
    exposition
        .lines()
        .find_map(|line| line.strip_prefix(name)?.strip_prefix(' ')?.parse().ok())
        .unwrap_or_else(|| panic!("no {name} in:\n{exposition}"))
}

fn text(url: &str) -> (u16, String) {
    let response = http().get(url).send().unwrap();
    (response.status().as_u16(), response.text().unwrap())
}

#[test]
fn workers_answer_health_and_readiness_and_count_what_they_did_in_their_metrics() {
    let pg = Postgres::start();
    let api = Server::start(&["--database-url", &pg.url, "--api-only"]);
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let worker = Worker::start(&pg.url, &["--listen", &format!("127.0.0.1:{port}")]);
    let at = |path: &str| format!("http://127.0.0.1:{port}{path}");
    let deadline = Instant::now() + Duration::from_secs(30);
    while http().get(at("/healthz")).send().is_err() {
        assert!(Instant::now() < deadline, "the worker did not listen");
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_eq!(text(&at("/readyz")), (200, r#"{"status":"ok"}"#.to_string()));

    // The worker alone runs a sweep: its metrics count every run.
    let job: Value = submit(&api, &sweep(6, 2.0), None).json().unwrap();
    wait_until(&api, job["id"].as_str().unwrap(), Duration::from_secs(120), finished);
    let expected = [
        ("torquelab_worker_runs_claimed_total", 6.0),
        ("torquelab_worker_results_written_total", 6.0),
        ("torquelab_worker_results_refused_total", 0.0),
        ("torquelab_worker_runs_held", 0.0),
        ("torquelab_runs_finished_total", 6.0),
        ("torquelab_workers", 1.0),
    ];
    // The job is finished once its last result is committed; the worker counts the write and
    // lets go of the run just after it hears of the commit, so its gauges settle a moment later.
    let deadline = Instant::now() + Duration::from_secs(10);
    let scraped = loop {
        let (status, scraped) = text(&at("/metrics"));
        assert_eq!(status, 200);
        if expected.iter().all(|&(name, value)| metric(&scraped, name) == value) || Instant::now() > deadline
        {
            break scraped;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    for (name, value) in expected {
        assert_eq!(metric(&scraped, name), value, "{name}");
    }
    assert!(scraped.contains(r#"torquelab_shared_queue_runs{state="queued"} 0"#), "{scraped}");
    // An API-only node runs nothing, so it has no worker to count.
    let (_, api_metrics) = text(&api.url("/metrics"));
    assert!(!api_metrics.contains("torquelab_worker_"), "{api_metrics}");

    // A node that runs jobs counts its own worker's share of a sweep.
    let node = Server::start(&["--database-url", &pg.url]);
    let job: Value = submit(&node, &sweep(8, 2.0), None).json().unwrap();
    wait_until(&node, job["id"].as_str().unwrap(), Duration::from_secs(120), finished);
    // (Counted as each write returns, so the two counters may trail the job's end a moment.)
    let written = || {
        let by_node = metric(&text(&node.url("/metrics")).1, "torquelab_worker_results_written_total");
        let by_worker = metric(&text(&at("/metrics")).1, "torquelab_worker_results_written_total") - 6.0;
        by_node + by_worker
    };
    let deadline = Instant::now() + Duration::from_secs(10);
    while written() != 8.0 && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_eq!(written(), 8.0);

    // Without its database the worker is alive but not ready, and counts its failed claims.
    node.terminate();
    drop(pg);
    assert_eq!(text(&at("/healthz")).0, 200);
    assert_eq!(text(&at("/readyz")), (503, r#"{"status":"database unreachable"}"#.to_string()));
    let deadline = Instant::now() + Duration::from_secs(30);
    while metric(&text(&at("/metrics")).1, "torquelab_worker_claim_errors_total") == 0.0 {
        assert!(Instant::now() < deadline, "no failed claim counted");
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(worker.terminate().success());
    api.terminate();
}
