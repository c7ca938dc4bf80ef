//! The HTTP service, through the router (no socket) and over real listeners.

use std::time::{Duration, Instant};

use axum::body::Body;
use axum::http::{Method, Request, StatusCode, header};
use serde_json::{Value, json};
use torquelab::http::{AppState, ServeConfig, app, serve_on};
use torquelab::jobs::RunState;
use torquelab::sim::SimulationResult;
use tower::ServiceExt;

/// Two workers and a job database of its own (so every test also goes through the store).
pub(crate) fn config() -> ServeConfig {
    ServeConfig { workers: Some(2), data_dir: fresh_data_dir(), ..ServeConfig::default() }
}

/// A new empty directory for one test's data. They live under
/// `target/tmp/run-PID/` (Cargo's directory for test data), kept while this
/// test process runs (servers started by tests may outlive their test's
/// scope); the first call removes those of earlier, finished runs.
pub fn fresh_data_dir() -> std::path::PathBuf {
    static RUN: std::sync::OnceLock<std::path::PathBuf> = std::sync::OnceLock::new();
    let run = RUN.get_or_init(|| {
        let root = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"));
        let finished = |name: &str| {
            name.strip_prefix("run-")
                .and_then(|pid| pid.parse::<u32>().ok())
                .is_some_and(|pid| !std::path::Path::new(&format!("/proc/{pid}")).exists())
        };
        for entry in std::fs::read_dir(root).into_iter().flatten().flatten() {
            if entry.file_name().to_str().is_some_and(finished) {
                let _ = std::fs::remove_dir_all(entry.path());
            }
        }
        let run = root.join(format!("run-{}", std::process::id()));
        std::fs::create_dir_all(&run).expect("the test data directory");
        run
    });
    tempfile::Builder::new().prefix("data-").tempdir_in(run).expect("temporary directory").keep()
}

pub(crate) struct Reply {
    pub(crate) status: StatusCode,
    pub(crate) headers: axum::http::HeaderMap,
    pub(crate) body: Vec<u8>,
}

impl Reply {
    pub(crate) fn json(&self) -> Value {
        serde_json::from_slice(&self.body)
            .unwrap_or_else(|e| panic!("not JSON ({e}): {}", String::from_utf8_lossy(&self.body)))
    }
    fn content_type(&self) -> &str {
        self.headers.get(header::CONTENT_TYPE).map_or("", |v| v.to_str().unwrap())
    }
    /// A problem document with this status; returns it.
    pub(crate) fn problem(&self, status: u16) -> Value {
        assert_eq!(self.status.as_u16(), status, "{}", String::from_utf8_lossy(&self.body));
        assert_eq!(self.content_type(), "application/problem+json");
        let p = self.json();
        assert_eq!(p["status"], status);
        assert!(p["title"].is_string() && p["detail"].is_string() && p["type"].is_string());
        p
    }
}

pub(crate) async fn call(
    state: &AppState,
    method: Method,
    uri: &str,
    headers: &[(&str, &str)],
    body: impl Into<Body>,
) -> Reply {
    let mut request = Request::builder().method(method).uri(uri);
    for (k, v) in headers {
        request = request.header(*k, *v);
    }
    let response = app(state.clone()).oneshot(request.body(body.into()).unwrap()).await.unwrap();
    let status = response.status();
    let headers = response.headers().clone();
    let body = axum::body::to_bytes(response.into_body(), usize::MAX).await.unwrap().to_vec();
    Reply { status, headers, body }
}

pub(crate) async fn post_json(state: &AppState, uri: &str, body: &Value) -> Reply {
    call(state, Method::POST, uri, &[("content-type", "application/json")], body.to_string()).await
}

pub(crate) async fn get(state: &AppState, uri: &str) -> Reply {
    call(state, Method::GET, uri, &[], Body::empty()).await
}

pub(crate) fn short(t_end: f64) -> Value {
    json!({"disturbances": [{"type": "paper"}], "simulation": {"t_end": t_end}, "record": {"every": 50}})
}

pub(crate) async fn wait_for_job(state: &AppState, location: &str) -> Value {
    wait_for(state, location, |job| {
        ["completed", "failed", "cancelled"].contains(&job["progress"]["state"].as_str().unwrap_or(""))
    })
    .await
}

/// Polls the job at `location` until `ready(view)`, for two minutes at most. A job that is not
/// there to read (404, or 410 once its time to live has ended) fails the test with its answer.
pub(crate) async fn wait_for(state: &AppState, location: &str, ready: impl Fn(&Value) -> bool) -> Value {
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let reply = get(state, location).await;
        let status = reply.status;
        let job = reply.json();
        assert_eq!(status, 200, "waiting for {location}, it answered {status}: {job}");
        if ready(&job) {
            return job;
        }
        assert!(Instant::now() < deadline, "job did not finish: {job}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

#[tokio::test]
async fn a_run_answers_json_or_csv() {
    let state = AppState::new(config());
    let r = post_json(&state, "/v1/simulations", &short(1.0)).await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    let result: SimulationResult = serde_json::from_slice(&r.body).unwrap();
    assert_eq!(result.series.t.len(), 21);
    let csv = call(
        &state,
        Method::POST,
        "/v1/simulations",
        &[("content-type", "application/json"), ("accept", "text/csv")],
        short(1.0).to_string(),
    )
    .await;
    assert_eq!(csv.status, 200);
    assert!(csv.content_type().starts_with("text/csv"));
    let text = String::from_utf8(csv.body).unwrap();
    assert!(text.starts_with("t,q_1,q_2,qdot_1"), "{}", &text[..80]);
    assert_eq!(text.lines().count(), 22);
    let refused = call(
        &state,
        Method::POST,
        "/v1/simulations",
        &[("content-type", "application/json"), ("accept", "image/png")],
        "{}",
    )
    .await;
    refused.problem(406);
}

#[tokio::test]
async fn the_same_spec_gives_the_same_result_as_the_library() {
    let state = AppState::new(config());
    let spec = torquelab::presets::find("paper-case-3-reproduced").unwrap().spec;
    let mut small = spec.clone();
    small.simulation.t_end = 2.0;
    let r = post_json(&state, "/v1/simulations", &serde_json::to_value(&small).unwrap()).await;
    let over_http: SimulationResult = serde_json::from_slice(&r.body).unwrap();
    let direct = torquelab::sim::simulate(&small, &torquelab::spec::Limits::default()).unwrap();
    assert!(over_http.series == direct.series, "series differ");
    assert!(over_http.metrics == direct.metrics, "metrics differ");
    assert_eq!(over_http.spec_hash, direct.spec_hash);
}

#[tokio::test]
async fn every_client_error_is_a_problem_document_with_pointers() {
    let state = AppState::new(ServeConfig { max_body_bytes: 4096, max_sync_steps: 10_000, ..config() });
    let json_header = [("content-type", "application/json")];
    let p = call(&state, Method::POST, "/v1/simulations", &json_header, r#"{"simulation": {"dt": 0.1"#)
        .await
        .problem(400);
    assert_eq!(p["errors"][0]["pointer"], "/simulation");
    let p = post_json(
        &state,
        "/v1/simulations",
        &json!({"controller": {"type": "ctc", "kp": [1, 1], "kv": [1, 1], "ki": 3}}),
    )
    .await
    .problem(422);
    assert_eq!(p["errors"][0]["pointer"], "/controller/ki");
    let p =
        post_json(&state, "/v1/simulations", &json!({"simulation": {"t_end": "long"}})).await.problem(422);
    assert_eq!(p["errors"][0]["pointer"], "/simulation/t_end");
    let p = post_json(
        &state,
        "/v1/simulations",
        &json!({"simulation": {"dt": -1, "t_end": 0}, "initial_state": {"q": [1, 2, 3]}}),
    )
    .await
    .problem(422);
    let pointers: Vec<&str> =
        p["errors"].as_array().unwrap().iter().map(|e| e["pointer"].as_str().unwrap()).collect();
    assert!(
        pointers.contains(&"/simulation/dt")
            && pointers.contains(&"/simulation/t_end")
            && pointers.contains(&"/initial_state/q"),
        "{pointers:?}"
    );
    let p = post_json(&state, "/v1/simulations", &json!({"simulation": {"t_end": 1}, "controller": {"type": "ctc_fuzzy", "riccati_q": {"diagonal": [30, 30, 30, 30]}}})).await.problem(422);
    assert_eq!(p["errors"][0]["pointer"], "/controller/riccati_q");
    let p = post_json(&state, "/v1/simulations", &json!({"simulation": {"t_end": 20}})).await.problem(422);
    assert!(p["detail"].as_str().unwrap().contains("POST /v1/jobs"), "{p}");
    call(&state, Method::POST, "/v1/simulations", &[("content-type", "text/plain")], "{}").await.problem(415);
    call(&state, Method::POST, "/v1/simulations", &[], "{}").await.problem(415);
    let big = format!("{{\"disturbances\": [{}]}}", vec!["{\"type\": \"paper\"}"; 400].join(","));
    call(&state, Method::POST, "/v1/simulations", &json_header, big).await.problem(413);
    let r = call(&state, Method::PUT, "/v1/simulations", &[], Body::empty()).await;
    r.problem(405);
    assert_eq!(r.headers.get(header::ALLOW).unwrap(), "POST");
    get(&state, "/v1/presets/paper-case-9").await.problem(404);
    get(&state, "/v1/jobs/00000000-0000-0000-0000-000000000000").await.problem(404);
    get(&state, "/v1/jobs/not-a-uuid").await.problem(404);
    get(&state, "/v2/anything").await.problem(404);
    call(&state, Method::DELETE, "/v1/jobs/00000000-0000-0000-0000-000000000000", &[], Body::empty())
        .await
        .problem(404);
}

#[tokio::test]
async fn a_full_queue_answers_503_with_retry_after() {
    let state = AppState::new(ServeConfig { max_queued_sync: 0, max_queued_runs: 2, ..config() });
    let r = post_json(&state, "/v1/simulations", &short(0.5)).await;
    r.problem(503);
    assert_eq!(r.headers.get(header::RETRY_AFTER).unwrap(), "1");
    let job = json!({"kind": "batch", "specs": [short(0.5), short(0.5), short(0.5)]});
    let r = post_json(&state, "/v1/jobs", &job).await;
    r.problem(503);
    assert!(r.headers.get(header::RETRY_AFTER).is_some());
}

#[tokio::test]
async fn bearer_token_guards_v1_but_not_health() {
    let state = AppState::new(ServeConfig { api_token: Some("s3cret".into()), ..config() });
    let r = get(&state, "/v1/presets").await;
    r.problem(401);
    assert_eq!(r.headers.get(header::WWW_AUTHENTICATE).unwrap(), "Bearer");
    call(&state, Method::GET, "/v1/presets", &[("authorization", "Bearer wrong")], Body::empty())
        .await
        .problem(401);
    let ok =
        call(&state, Method::GET, "/v1/presets", &[("authorization", "Bearer s3cret")], Body::empty()).await;
    assert_eq!(ok.status, 200);
    assert_eq!(get(&state, "/healthz").await.status, 200);
    assert_eq!(get(&state, "/readyz").await.status, 200);
    assert_eq!(get(&state, "/metrics").await.status, 200);
}

#[tokio::test]
async fn presets_health_metrics_and_docs_are_served() {
    let state = AppState::new(config());
    let list = get(&state, "/v1/presets").await.json();
    let names: Vec<&str> = list.as_array().unwrap().iter().map(|p| p["name"].as_str().unwrap()).collect();
    assert_eq!(
        names,
        [
            "paper-case-1",
            "paper-case-2",
            "paper-case-3",
            "paper-case-3-reproduced",
            "puma560-ctc",
            "puma560-ctc-fuzzy",
            "stanford-arm-ctc-fuzzy",
            "panda-ctc-fuzzy"
        ]
    );
    let one = get(&state, "/v1/presets/paper-case-2").await.json();
    assert_eq!(one["spec"]["disturbances"][0]["type"], "paper");
    let models = get(&state, "/v1/models").await.json();
    let names: Vec<&str> = models.as_array().unwrap().iter().map(|m| m["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["paper-elbow", "puma560", "stanford-arm", "panda"]);
    let puma = get(&state, "/v1/models/puma560").await.json();
    assert_eq!(puma["arm"]["links"].as_array().unwrap().len(), 6);
    assert!(puma["source"].as_str().unwrap().contains("Armstrong"));
    get(&state, "/v1/models/kuka").await.problem(404);
    post_json(&state, "/v1/simulations", &short(0.2)).await;
    let metrics = String::from_utf8(get(&state, "/metrics").await.body).unwrap();
    for name in [
        "torquelab_http_requests_total{",
        "torquelab_http_request_duration_seconds_bucket{",
        "torquelab_queue_depth_jobs",
        "torquelab_runs_finished_total 1",
        "torquelab_simulation_steps_per_second",
    ] {
        assert!(metrics.contains(name), "{name} missing from\n{metrics}");
    }
    assert!(metrics.contains(r#"route="/v1/simulations",method="POST",status="200""#), "{metrics}");
    let docs = get(&state, "/docs/").await;
    assert_eq!(docs.status, 200);
    assert!(String::from_utf8_lossy(&docs.body).contains("swagger"), "Swagger UI is served offline");
    let spec = get(&state, "/openapi.json").await.json();
    assert!(spec["paths"]["/v1/jobs/{id}/events"].is_object());
}

/// A request body in gzip or zstd is decoded, and the body limit holds for what it decodes to (a
/// small body that inflates past it is 413); any other Content-Encoding is 415, naming the ones
/// taken in Accept-Encoding.
#[tokio::test]
async fn compressed_request_bodies_are_decoded_and_other_encodings_are_refused_with_415() {
    use std::io::Write;
    let state = AppState::new(ServeConfig { max_body_bytes: 4096, ..config() });
    let body = short(0.5).to_string();
    let mut plain = post_json(&state, "/v1/simulations", &short(0.5)).await.json();
    plain["wall_time_s"] = json!(0);
    let gzip = |bytes: &[u8]| {
        let mut encoder = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
        encoder.write_all(bytes).unwrap();
        encoder.finish().unwrap()
    };
    let encoded = [("gzip", gzip(body.as_bytes())), ("zstd", zstd::encode_all(body.as_bytes(), 3).unwrap())];
    for (encoding, bytes) in encoded {
        let headers = [("content-type", "application/json"), ("content-encoding", encoding)];
        let r = call(&state, Method::POST, "/v1/simulations", &headers, bytes).await;
        assert_eq!(r.status, 200, "{encoding}: {}", String::from_utf8_lossy(&r.body));
        let mut decoded = r.json();
        decoded["wall_time_s"] = json!(0);
        assert_eq!(decoded, plain, "{encoding}");
    }
    let headers = [("content-type", "application/json"), ("content-encoding", "br")];
    let refused = call(&state, Method::POST, "/v1/simulations", &headers, body.clone()).await;
    refused.problem(415);
    let accepted = refused.headers.get(header::ACCEPT_ENCODING).unwrap().to_str().unwrap();
    assert!(accepted.contains("gzip") && accepted.contains("zstd"), "{accepted}");
    // 1 MB of JSON whitespace in a few kB of gzip: refused for what it decodes to.
    let mut bomb = vec![b' '; 1 << 20];
    bomb.extend_from_slice(body.as_bytes());
    let small = gzip(&bomb);
    assert!(small.len() < 4096, "{} bytes", small.len());
    let headers = [("content-type", "application/json"), ("content-encoding", "gzip")];
    call(&state, Method::POST, "/v1/simulations", &headers, small).await.problem(413);
}

#[tokio::test]
async fn compression_is_offered_and_decodes_to_the_same_result() {
    use std::io::Read;
    let state = AppState::new(config());
    let plain = post_json(&state, "/v1/simulations", &short(1.0)).await;
    assert!(plain.headers.get(header::CONTENT_ENCODING).is_none());
    let plain = plain.json();
    for encoding in ["zstd", "gzip"] {
        let headers = [("content-type", "application/json"), ("accept-encoding", encoding)];
        let r = call(&state, Method::POST, "/v1/simulations", &headers, short(1.0).to_string()).await;
        assert_eq!(r.headers.get(header::CONTENT_ENCODING).unwrap(), encoding);
        let decoded = match encoding {
            "zstd" => zstd::decode_all(&r.body[..]).unwrap(),
            _ => {
                let mut out = Vec::new();
                flate2::read::GzDecoder::new(&r.body[..]).read_to_end(&mut out).unwrap();
                out
            }
        };
        assert!(decoded.len() > r.body.len(), "{encoding} made the body smaller");
        let mut decoded: Value = serde_json::from_slice(&decoded).unwrap();
        let mut expected = plain.clone();
        // Everything but the wall time of the run is the same.
        for v in [&mut decoded, &mut expected] {
            v["wall_time_s"] = json!(0);
        }
        assert_eq!(decoded, expected, "{encoding}");
    }
}

fn sweep_request() -> Value {
    json!({
        "kind": "sweep",
        "base": short(1.0),
        "parameters": [
            {"pointer": "/controller/gamma/0", "values": {"type": "list", "values": [1, 9]}},
            {"pointer": "/robot/actual/m2", "values": {"type": "linspace", "start": 6, "stop": 10, "num": 3}}
        ]
    })
}

#[tokio::test]
async fn a_sweep_reports_parameters_and_equals_the_same_runs_made_singly() {
    let state = AppState::new(config());
    let r = post_json(&state, "/v1/jobs", &sweep_request()).await;
    assert_eq!(r.status, 202, "{}", String::from_utf8_lossy(&r.body));
    let location = r.headers.get(header::LOCATION).unwrap().to_str().unwrap().to_string();
    let job = wait_for_job(&state, &location).await;
    assert_eq!(job["progress"]["state"], "completed");
    assert_eq!(job["progress"]["total"], 6);
    let runs = job["runs"].as_array().unwrap();
    assert_eq!(
        runs[4]["parameters"],
        json!([{"pointer": "/controller/gamma/0", "value": 9.0}, {"pointer": "/robot/actual/m2", "value": 8.0}])
    );
    for (i, row) in runs.iter().enumerate() {
        assert_eq!(row["state"], "completed");
        let mut single = short(1.0);
        single["controller"] = json!({"type": "ctc_fuzzy", "gamma": [row["parameters"][0]["value"], 9.0]});
        let mut spec: torquelab::spec::SimulationSpec = serde_json::from_value(single).unwrap();
        let torquelab::spec::ArmSpec::TwoLinkPlanar(p) = &mut spec.robot.actual else { unreachable!() };
        p.m2 = row["parameters"][1]["value"].as_f64().unwrap();
        let alone: SimulationResult = serde_json::from_slice(
            &post_json(&state, "/v1/simulations", &serde_json::to_value(&spec).unwrap()).await.body,
        )
        .unwrap();
        let from_job: SimulationResult =
            serde_json::from_slice(&get(&state, &format!("{location}/runs/{i}")).await.body).unwrap();
        assert!(from_job.series == alone.series, "run {i}: series differ");
        assert!(from_job.metrics == alone.metrics, "run {i}: metrics differ");
    }
    let summary = &job["summary"]["metrics"]["rms_error_tail"][0];
    assert!(summary["best"].as_f64().unwrap() <= summary["median"].as_f64().unwrap());
    assert!(summary["median"].as_f64().unwrap() <= summary["max"].as_f64().unwrap());
    let csv =
        call(&state, Method::GET, &format!("{location}/runs/0"), &[("accept", "text/csv")], Body::empty())
            .await;
    assert!(String::from_utf8(csv.body).unwrap().starts_with("t,"));
    get(&state, &format!("{location}/runs/6")).await.problem(404);
    let list = get(&state, "/v1/jobs?limit=1").await.json();
    assert_eq!(list["total"], 1);
    assert_eq!(list["items"][0]["links"]["self"], location);
}

#[tokio::test]
async fn sweep_pointers_and_values_are_checked() {
    let state = AppState::new(config());
    let mut bad = sweep_request();
    bad["parameters"][0]["pointer"] = json!("/controller/gamma/7");
    bad["parameters"][1]["pointer"] = json!("/controller/type");
    let p = post_json(&state, "/v1/jobs", &bad).await.problem(422);
    assert_eq!(p["errors"][0]["pointer"], "/parameters/0/pointer");
    assert!(p["errors"][0]["detail"].as_str().unwrap().contains("/controller/gamma/7"));
    assert_eq!(p["errors"][1]["pointer"], "/parameters/1/pointer");
    assert!(p["errors"][1]["detail"].as_str().unwrap().contains("a string, not a number"), "{p}");
    let mut negative = sweep_request();
    negative["parameters"][1]["values"] = json!({"type": "list", "values": [8, -1]});
    let p = post_json(&state, "/v1/jobs", &negative).await.problem(422);
    assert_eq!(p["errors"][0]["pointer"], "/base/robot/actual/m2");
    assert!(p["errors"][0]["detail"].as_str().unwrap().contains("/robot/actual/m2 = -1"), "{p}");
    let too_many = json!({"kind": "monte_carlo", "samples": 1_000_000, "parameters": []});
    let p = post_json(&state, "/v1/jobs", &too_many).await.problem(422);
    assert_eq!(p["errors"][0]["pointer"], "/samples");
}

fn monte_carlo(seed: u64) -> Value {
    json!({
        "kind": "monte_carlo", "samples": 6, "seed": seed, "base": short(0.5),
        "parameters": [
            {"pointer": "/robot/actual/m1", "distribution": {"type": "uniform", "low": 6, "high": 10}},
            {"pointer": "/robot/actual/i2", "distribution": {"type": "log_uniform", "low": 0.2, "high": 0.8}},
            {"pointer": "/initial_state/q/0", "distribution": {"type": "normal", "mean": 4, "std": 0.1}}
        ]
    })
}

async fn job_results(state: &AppState, request: &Value) -> Vec<SimulationResult> {
    let r = post_json(state, "/v1/jobs", request).await;
    let location = r.headers.get(header::LOCATION).unwrap().to_str().unwrap().to_string();
    let job = wait_for_job(state, &location).await;
    let mut out = Vec::new();
    for i in 0..job["progress"]["total"].as_u64().unwrap() {
        out.push(serde_json::from_slice(&get(state, &format!("{location}/runs/{i}")).await.body).unwrap());
    }
    out
}

#[tokio::test]
async fn monte_carlo_is_reproducible_bit_for_bit_whatever_the_worker_count() {
    let one = AppState::new(ServeConfig { workers: Some(1), ..config() });
    let two = AppState::new(ServeConfig { workers: Some(2), ..config() });
    let a = job_results(&one, &monte_carlo(7)).await;
    let b = job_results(&two, &monte_carlo(7)).await;
    let c = job_results(&two, &monte_carlo(8)).await;
    for (x, y) in a.iter().zip(&b) {
        assert!(x.series == y.series && x.metrics == y.metrics, "one and two workers differ");
    }
    assert_ne!(a[0].spec_hash, c[0].spec_hash, "another seed draws other parameters");
    let m1: Vec<f64> = a
        .iter()
        .map(|r| match &r.resolved.spec.robot.actual {
            torquelab::spec::ArmSpec::TwoLinkPlanar(p) => p.m1,
            _ => unreachable!(),
        })
        .collect();
    assert!(m1.iter().all(|m| (6.0..10.0).contains(m)));
    assert!(m1.windows(2).any(|w| w[0] != w[1]));
}

#[tokio::test]
async fn cancelling_a_job_stops_its_runs() {
    let state = AppState::new(ServeConfig { max_steps: 20_000_000, ..config() });
    // Runs of 10^7 steps (tens of seconds each): none can finish before the cancel.
    let long =
        json!({"simulation": {"t_end": 1000.0, "dt": 1e-4}, "record": {"every": 100000, "series": ["e"]}});
    let r = post_json(&state, "/v1/jobs", &json!({"kind": "batch", "specs": vec![long; 40]})).await;
    let location = r.headers.get(header::LOCATION).unwrap().to_str().unwrap().to_string();
    // Cancelled once both threads are on a run (observed, not slept for).
    wait_for(&state, &location, |job| {
        job["runs"].as_array().unwrap().iter().filter(|r| r["state"] == "running").count() >= 2
    })
    .await;
    let started = Instant::now();
    let d = call(&state, Method::DELETE, &location, &[], Body::empty()).await;
    assert_eq!(d.status, 202);
    let job = wait_for(&state, &location, |job| job["progress"]["done"] == 40).await;
    assert!(started.elapsed() < Duration::from_secs(5), "cancellation took {:?}: {job}", started.elapsed());
    assert_eq!(job["progress"]["state"], "cancelled");
    let messages: Vec<&str> =
        job["runs"].as_array().unwrap().iter().map(|r| r["message"].as_str().unwrap()).collect();
    assert!(job["runs"].as_array().unwrap().iter().all(|r| r["state"] == "cancelled"), "{job}");
    // The running runs were stopped where they were; every other one never started.
    let stopped = messages.iter().filter(|m| m.starts_with("cancelled at t = ")).count();
    let skipped = messages.iter().filter(|m| **m == "cancelled before it started").count();
    assert!(stopped >= 2, "{messages:?}");
    assert_eq!(stopped + skipped, 40, "{messages:?}");
    call(&state, Method::DELETE, &location, &[], Body::empty()).await.problem(409);
}

pub(crate) async fn listen(
    state: AppState,
) -> (String, tokio::sync::oneshot::Sender<()>, tokio::task::JoinHandle<std::io::Result<()>>) {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let base = format!("http://{}", listener.local_addr().unwrap());
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(serve_on(listener, state, async move {
        let _ = stop_rx.await;
    }));
    (base, stop_tx, server)
}

/// Submits a batch of `runs` short runs of `t_end` seconds over a socket; returns its Location.
async fn submit_batch(client: &reqwest::Client, base: &str, runs: usize, t_end: f64) -> String {
    let specs: Vec<Value> = (0..runs).map(|_| short(t_end)).collect();
    let r = client
        .post(format!("{base}/v1/jobs"))
        .json(&json!({"kind": "batch", "specs": specs}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 202);
    r.headers()["location"].to_str().unwrap().to_string()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn events_stream_progress_to_completion_over_a_real_socket() {
    use futures_util::StreamExt;
    let (base, stop, server) = listen(AppState::new(config())).await;
    let client = reqwest::Client::new();
    let location = submit_batch(&client, &base, 8, 1.0).await;
    let events = client.get(format!("{base}{location}/events")).send().await.unwrap();
    assert!(events.headers()["content-type"].to_str().unwrap().starts_with("text/event-stream"));
    let mut text = String::new();
    let mut stream = events.bytes_stream();
    let deadline = tokio::time::Instant::now() + Duration::from_secs(60);
    while let Ok(Some(chunk)) = tokio::time::timeout_at(deadline, stream.next()).await {
        text.push_str(&String::from_utf8_lossy(&chunk.unwrap()));
    }
    assert!(text.contains("event: completed"), "{text}");
    let last = text.lines().rfind(|l| l.starts_with("data:")).unwrap();
    let progress: Value = serde_json::from_str(last.trim_start_matches("data:").trim()).unwrap();
    assert_eq!(progress, json!({"done": 8, "total": 8, "state": "completed"}));
    stop.send(()).unwrap();
    server.await.unwrap().unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn an_ended_jobs_events_are_one_final_event_and_then_the_stream_closes() {
    let (base, stop, server) = listen(AppState::new(config())).await;
    let client = reqwest::Client::new();
    let location = submit_batch(&client, &base, 2, 0.2).await;
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let view: Value = client.get(format!("{base}{location}")).send().await.unwrap().json().await.unwrap();
        if view["progress"]["state"] == "completed" {
            break;
        }
        assert!(Instant::now() < deadline, "the job did not end: {view}");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let events = client.get(format!("{base}{location}/events")).send().await.unwrap();
    assert_eq!(events.status(), 200);
    let body = tokio::time::timeout(Duration::from_secs(10), events.text())
        .await
        .expect("the stream of an ended job closes by itself")
        .unwrap();
    let names: Vec<&str> = body.lines().filter_map(|l| l.strip_prefix("event:")).map(str::trim).collect();
    assert_eq!(names, ["completed"], "{body}");
    let data: Vec<Value> = body
        .lines()
        .filter_map(|l| l.strip_prefix("data:"))
        .map(|d| serde_json::from_str(d.trim()).unwrap())
        .collect();
    assert_eq!(data, [json!({"done": 2, "total": 2, "state": "completed"})]);
    stop.send(()).unwrap();
    server.await.unwrap().unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn shutdown_finishes_work_in_flight_and_closes_event_streams() {
    // Durable: the long job's unfinished runs stay queued for the next start.
    let (state, job) = shut_down_with_work_in_flight(ServeConfig { grace_period_s: 1.0, ..config() }).await;
    assert_ne!(job.progress.state, torquelab::jobs::JobState::Cancelled);
    assert!(job.progress.done < 200);
    let (rows, _) = state.jobs().table(&job, 0, 200).await.unwrap();
    assert!(rows.iter().all(|r| matches!(r.state, RunState::Completed | RunState::Queued)), "{rows:?}");
    // In memory: they are cancelled.
    let (_, job) =
        shut_down_with_work_in_flight(ServeConfig { grace_period_s: 1.0, in_memory: true, ..config() }).await;
    assert_eq!(job.progress.state, torquelab::jobs::JobState::Cancelled);
    assert_eq!(job.progress.done, 200);
}

async fn shut_down_with_work_in_flight(config: ServeConfig) -> (AppState, torquelab::jobs::JobInfo) {
    use futures_util::StreamExt;
    let state = AppState::new(config);
    let (base, stop, server) = listen(state.clone()).await;
    let client = reqwest::Client::new();
    // A synchronous run in flight: sent first, and on the pool before anything else is.
    let started = || state.node.executor.stats.runs_started.load(std::sync::atomic::Ordering::Relaxed);
    let in_flight = {
        let client = client.clone();
        let url = format!("{base}/v1/simulations");
        tokio::spawn(async move { client.post(url).json(&short(60.0)).send().await.unwrap() })
    };
    let deadline = Instant::now() + Duration::from_secs(30);
    while started() == 0 {
        assert!(Instant::now() < deadline, "the synchronous run never started");
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    let location = submit_batch(&client, &base, 200, 20.0).await;
    let mut events = client.get(format!("{base}{location}/events")).send().await.unwrap().bytes_stream();
    // The stream is under way (its first event has arrived) before the stop.
    let first = tokio::time::timeout(Duration::from_secs(10), events.next()).await.expect("a first event");
    assert!(!first.expect("the stream is open").unwrap().is_empty());
    // Stopped once the job's runs are being claimed (observed, not slept for).
    while state.node.worker_stats.claimed.load(std::sync::atomic::Ordering::Relaxed) == 0 {
        assert!(Instant::now() < deadline, "no run of the job was claimed: {:?}", state.node.executor.load());
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    stop.send(()).unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    while !state.is_draining() {
        assert!(Instant::now() < deadline, "the server never began draining");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    // The in-flight request is answered, the event stream ends, the server returns.
    let answered = in_flight.await.unwrap();
    assert_eq!(answered.status(), 200);
    // The event stream ends with the shutdown.
    tokio::time::timeout(Duration::from_secs(10), events.collect::<Vec<_>>()).await.expect("stream closed");
    let waited = Instant::now();
    tokio::time::timeout(Duration::from_secs(30), server).await.expect("server stopped").unwrap().unwrap();
    assert!(waited.elapsed() < Duration::from_secs(15), "the grace period bounds the wait");
    assert!(client.get(format!("{base}/healthz")).send().await.is_err(), "no new connections after shutdown");
    // The long job could not finish in the grace period.
    let job = state.jobs().list(0, 1, None).await.unwrap().0.remove(0);
    (state, job)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn fifty_concurrent_clients_get_a_result_or_503_and_none_is_lost() {
    let state = AppState::new(ServeConfig { workers: Some(2), max_queued_sync: 8, ..config() });
    let (base, stop, server) = listen(state).await;
    let client = reqwest::Client::new();
    let tasks: Vec<_> = (0..50)
        .map(|i| {
            let client = client.clone();
            let url = format!("{base}/v1/simulations");
            let mut spec = short(1.0);
            spec["initial_state"] = json!({"q": [1.0 + i as f64 * 0.01, 0.0], "qdot": [0, 0]});
            tokio::spawn(async move {
                let r = client.post(url).json(&spec).send().await.unwrap();
                let status = r.status().as_u16();
                let body: Value = r.json().await.unwrap();
                (i, status, body)
            })
        })
        .collect();
    let (mut ok, mut busy) = (0, 0);
    for t in tasks {
        let (i, status, body) = t.await.unwrap();
        match status {
            200 => {
                ok += 1;
                let q0 = body["resolved"]["spec"]["initial_state"]["q"][0].as_f64().unwrap();
                assert!(
                    (q0 - (1.0 + i as f64 * 0.01)).abs() < 1e-12,
                    "client {i} got another client's answer"
                );
            }
            503 => {
                busy += 1;
                assert_eq!(body["status"], 503);
            }
            other => panic!("client {i}: status {other}: {body}"),
        }
    }
    assert_eq!(ok + busy, 50);
    // The first 8 requests to arrive always find room in the queue (its capacity);
    // how many more get in depends on how fast the workers drain it.
    assert!(ok >= 8, "only {ok} succeeded");
    stop.send(()).unwrap();
    server.await.unwrap().unwrap();
}

#[tokio::test]
async fn draining_turns_readiness_and_new_work_away() {
    let state = AppState::new(config());
    assert_eq!(get(&state, "/readyz").await.status, 200);
    state.begin_shutdown();
    let r = get(&state, "/readyz").await;
    assert_eq!(r.status, 503);
    assert_eq!(r.json()["status"], "draining");
    assert_eq!(get(&state, "/healthz").await.status, 200, "still alive while draining");
    post_json(&state, "/v1/simulations", &short(0.1)).await.problem(503);
    post_json(&state, "/v1/jobs", &json!({"kind": "batch", "specs": [short(0.1)]})).await.problem(503);
}

#[tokio::test]
async fn cors_is_off_by_default_and_answers_configured_origins() {
    let origin = [("origin", "https://lab.example"), ("access-control-request-method", "POST")];
    let off = AppState::new(config());
    let r = call(&off, Method::OPTIONS, "/v1/simulations", &origin, Body::empty()).await;
    assert!(r.headers.get("access-control-allow-origin").is_none());
    let on = AppState::new(ServeConfig { cors_origins: vec!["https://lab.example".into()], ..config() });
    let r = call(&on, Method::OPTIONS, "/v1/simulations", &origin, Body::empty()).await;
    assert_eq!(r.headers.get("access-control-allow-origin").unwrap(), "https://lab.example");
}

#[tokio::test]
async fn no_malformed_input_produces_a_server_error() {
    let state = AppState::new(ServeConfig { max_sync_steps: 20_000, ..config() });
    let valid = serde_json::to_string(&short(0.2)).unwrap();
    let mut seed = 0x9e37_79b9_7f4a_7c15u64;
    let mut next = move || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        seed
    };
    let replacements = [
        "",
        "-1",
        "1e308",
        "null",
        "\"x\"",
        "[]",
        "{}",
        "[1,2,3]",
        "0",
        "-0.0",
        "true",
        "\u{0}",
        "{\"type\":\"pd\"}",
    ];
    for i in 0..300 {
        let mut body = valid.clone().into_bytes();
        match i % 3 {
            // replace a random value-like span
            0 => {
                let at = (next() as usize) % body.len();
                let end = (at + 1 + (next() as usize) % 6).min(body.len());
                let with = replacements[(next() as usize) % replacements.len()];
                body.splice(at..end, with.bytes());
            }
            // flip a byte
            1 => {
                let at = (next() as usize) % body.len();
                body[at] = (next() % 256) as u8;
            }
            // truncate
            _ => body.truncate((next() as usize) % body.len()),
        }
        for uri in ["/v1/simulations", "/v1/jobs"] {
            let r =
                call(&state, Method::POST, uri, &[("content-type", "application/json")], body.clone()).await;
            assert!(
                r.status.as_u16() < 500 || r.status.as_u16() == 503,
                "{uri} answered {} to {:?}",
                r.status,
                String::from_utf8_lossy(&body)
            );
            if !r.status.is_success() {
                assert_eq!(r.content_type(), "application/problem+json");
            }
        }
    }
}

#[tokio::test]
async fn inspect_evaluates_a_model_sent_as_urdf() {
    let state = AppState::new(config());
    let urdf = r#"<robot name="pendulum"><link name="base"/>
      <link name="arm"><inertial><origin xyz="0.5 0 0"/><mass value="2"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial></link>
      <joint name="pivot" type="continuous"><parent link="base"/><child link="arm"/><axis xyz="0 0 1"/></joint></robot>"#;
    let r = post_json(
        &state,
        "/v1/inspect",
        &json!({"robot": {"model": "urdf", "urdf": urdf, "gravity": [0, -10, 0]}, "q": [0.0]}),
    )
    .await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    let v = r.json();
    // A point-like pendulum: M = I + m l^2 = 0.1 + 2 * 0.25; G = m g l cos q = 10.
    assert!((v["mass_matrix"][0][0].as_f64().unwrap() - 0.6).abs() < 1e-12, "{v}");
    assert!((v["gravity"][0].as_f64().unwrap() - 10.0).abs() < 1e-12, "{v}");
    let p =
        post_json(&state, "/v1/inspect", &json!({"robot": {"model": "urdf", "urdf": "<robot>"}, "q": [0.0]}))
            .await
            .problem(422);
    assert_eq!(p["errors"][0]["pointer"], "/robot/urdf");
}

#[tokio::test]
async fn an_internal_error_is_logged_and_answered_without_its_text_but_with_the_request_id() {
    use torquelab::http::error::{ApiError, internal_errors};
    use tower_http::request_id::{MakeRequestUuid, SetRequestIdLayer};
    let app = axum::Router::new()
        .route(
            "/broken",
            axum::routing::get(|| async {
                Err::<(), _>(ApiError::Internal(
                    "job store: UPDATE runs SET secret_column: disk I/O error".into(),
                ))
            }),
        )
        .layer(axum::middleware::from_fn(internal_errors))
        .layer(SetRequestIdLayer::new(axum::http::HeaderName::from_static("x-request-id"), MakeRequestUuid));
    let response = app.oneshot(Request::get("/broken").body(Body::empty()).unwrap()).await.unwrap();
    assert_eq!(response.status(), 500);
    assert_eq!(response.headers()[header::CONTENT_TYPE], "application/problem+json");
    let body = axum::body::to_bytes(response.into_body(), usize::MAX).await.unwrap();
    let text = String::from_utf8_lossy(&body);
    assert!(!text.contains("secret_column") && !text.contains("UPDATE"), "{text}");
    let problem: Value = serde_json::from_slice(&body).unwrap();
    let id = problem["request_id"].as_str().unwrap();
    assert_eq!(id.len(), 36, "a UUID: {problem}");
    assert!(problem["detail"].as_str().unwrap().contains(id), "{problem}");
}

#[tokio::test]
async fn a_jobs_run_table_is_served_as_csv_by_accept_and_406_for_what_it_cannot_serve() {
    let state = AppState::new(config());
    let r = post_json(&state, "/v1/jobs", &sweep_request()).await;
    let location = r.headers.get(header::LOCATION).unwrap().to_str().unwrap().to_string();
    let job = wait_for_job(&state, &location).await;
    let csv = call(&state, Method::GET, &location, &[("accept", "text/csv")], Body::empty()).await;
    assert_eq!(csv.status, 200);
    assert!(csv.content_type().starts_with("text/csv"));
    let text = String::from_utf8(csv.body).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(&header[..5], ["run", "/controller/gamma/0", "/robot/actual/m2", "state", "message"]);
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), 6);
    // Each row holds the JSON view's numbers.
    let column = header.iter().position(|h| *h == "rms_error_tail_2").unwrap();
    for (line, run) in rows.iter().zip(job["runs"].as_array().unwrap()) {
        let value: f64 = line.split(',').nth(column).unwrap().parse().unwrap();
        assert_eq!(value, run["metrics"]["rms_error_tail"][1].as_f64().unwrap());
    }
    call(&state, Method::GET, &location, &[("accept", "image/png")], Body::empty()).await.problem(406);
    let json = call(&state, Method::GET, &location, &[("accept", "application/json")], Body::empty()).await;
    assert_eq!(json.json()["progress"]["state"], "completed");
}

/// Every problem and run message a user sees for a corpus of bad inputs is a
/// sentence, never Rust's debug output.
#[tokio::test]
async fn no_message_the_bad_input_corpus_produces_shows_debug_output() {
    let state = AppState::new(config());
    let corpus: Vec<(&str, Value)> = vec![
        ("/v1/simulations", json!({"simulaton": {}, "controler": {}})),
        ("/v1/simulations", json!({"controller": {"type": "ctc_fuzy"}})),
        ("/v1/simulations", json!({"simulation": {"dt": -1, "t_end": "x"}})),
        ("/v1/simulations", json!({"simulation": {"dt": -1}, "initial_state": {"q": [1]}})),
        (
            "/v1/simulations",
            json!({"controller": {"type": "ctc_fuzzy", "riccati_q": {"diagonal": [30, 30, 30, 30]}}}),
        ),
        (
            "/v1/simulations",
            json!({"robot": {"actual": {"model": "urdf", "urdf": "<robot name='x'></robot>"}}}),
        ),
        (
            "/v1/simulations",
            json!({"robot": {"actual": {"model": "two_link_planar", "m1": -1, "m2": 8, "l1": 0.5, "l2": 0.5, "i1": 0.4, "i2": 0.4}}}),
        ),
        (
            "/v1/jobs",
            json!({"kind": "sweep", "base": {}, "parameters": [{"pointer": "/robot/actual/mm2", "values": {"type": "list", "values": [1]}}]}),
        ),
        ("/v1/jobs", json!({"kind": "monte_carlo", "base": {}, "samples": 0, "seed": 1, "parameters": []})),
        ("/v1/jobs", json!({"kind": "batch", "specs": []})),
        ("/v1/jobs", json!({"kind": "swep"})),
        ("/v1/inspect", json!({"model": "nope"})),
    ];
    let mut seen = Vec::new();
    for (uri, body) in corpus {
        let r = post_json(&state, uri, &body).await;
        assert!(r.status.is_client_error(), "{uri} {body}: {}", r.status);
        let p = r.json();
        seen.push(p["detail"].as_str().unwrap().to_string());
        for e in p["errors"].as_array().into_iter().flatten() {
            seen.push(e["detail"].as_str().unwrap().to_string());
        }
    }
    // A run refused inside a job (a Q without a Riccati solution, swept in): its message.
    let job = json!({"kind": "sweep", "base": {"simulation": {"t_end": 0.1}},
        "parameters": [{"pointer": "/controller/riccati_q/diagonal/0", "values": {"type": "list", "values": [1, 1e6]}}]});
    let r = post_json(&state, "/v1/jobs", &job).await;
    if r.status == 202 {
        let location = r.headers.get(header::LOCATION).unwrap().to_str().unwrap().to_string();
        let done = wait_for_job(&state, &location).await;
        for run in done["runs"].as_array().unwrap() {
            seen.push(run["message"].as_str().unwrap_or("").to_string());
        }
    } else {
        seen.extend(
            r.json()["errors"]
                .as_array()
                .into_iter()
                .flatten()
                .map(|e| e["detail"].as_str().unwrap().to_string()),
        );
    }
    assert!(seen.len() > 15, "{seen:?}");
    for message in &seen {
        for debug in ["{", "Problem {", "Some(", "None", "\\\""] {
            assert!(!message.contains(debug), "debug text {debug:?} in {message:?}");
        }
    }
}

/// A long chain of small links (what a request of a few hundred kB can describe).
pub(crate) fn chain(joints: usize) -> Value {
    let link = json!({"a": 0.1, "mass": 1.0, "com": [0.05, 0, 0], "inertia": [0.01, 0.01, 0.01, 0, 0, 0]});
    json!({"model": "serial", "links": vec![link; joints]})
}

#[tokio::test]
async fn arms_beyond_the_joint_limit_are_refused_before_any_work_and_the_limit_is_configurable() {
    let state = AppState::new(config());
    let started = Instant::now();
    let inspect = json!({"robot": chain(3000), "q": vec![0.0; 3000]});
    let p = post_json(&state, "/v1/inspect", &inspect).await.problem(422);
    assert!(p.to_string().contains("3000 joints, more than the limit of 64"), "{p}");
    assert!(!p.to_string().contains("one value per joint"), "no cascade: {p}");
    let spec = json!({"robot": {"nominal": chain(65), "actual": chain(65)}, "simulation": {"t_end": 0.01}});
    let p = post_json(&state, "/v1/simulations", &spec).await.problem(422);
    assert_eq!(p["errors"][0]["pointer"], "/robot/nominal", "{p}");
    let p =
        post_json(&state, "/v1/jobs", &json!({"kind": "batch", "specs": [spec.clone()]})).await.problem(422);
    assert!(p.to_string().contains("more than the limit of 64"), "{p}");
    assert!(started.elapsed() < Duration::from_secs(10), "refused at once: {:?}", started.elapsed());
    // Raised by configuration: the same 65-joint arm runs, from the defaults fitted to it.
    let state = AppState::new(ServeConfig { max_joints: 100, ..config() });
    let r = post_json(&state, "/v1/simulations", &spec).await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn slow_clients_are_timed_out_connections_are_capped_and_event_streams_outlive_the_timeout() {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let state = AppState::new(ServeConfig { header_read_timeout_s: 0.5, max_connections: 8, ..config() });
    let (base, stop, server) = listen(state.clone()).await;
    let address = base.trim_start_matches("http://").to_string();
    // Eight clients that start a request and never finish its headers: they fill the cap.
    let mut slow = Vec::new();
    for _ in 0..8 {
        let mut c = tokio::net::TcpStream::connect(&address).await.unwrap();
        c.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\n").await.unwrap();
        slow.push(c);
    }
    tokio::time::sleep(Duration::from_millis(100)).await;
    // Past the cap a connection is closed at once.
    let mut extra = tokio::net::TcpStream::connect(&address).await.unwrap();
    let _ = extra.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n").await;
    let mut buf = [0u8; 64];
    let read =
        tokio::time::timeout(Duration::from_secs(2), extra.read(&mut buf)).await.expect("closed, not held");
    assert!(matches!(read, Ok(0) | Err(_)), "answered past the cap: {read:?}");
    // The header-read timeout closes the slow ones.
    for mut c in slow {
        let read = tokio::time::timeout(Duration::from_secs(5), c.read(&mut buf))
            .await
            .expect("timed out by the server");
        let text = String::from_utf8_lossy(match &read {
            Ok(n) => &buf[..*n],
            Err(_) => &[],
        });
        assert!(!text.contains("200 OK"), "{text}");
    }
    // Room again: an ordinary request works, and an event stream outlives the timeout.
    let client = reqwest::Client::new();
    assert_eq!(client.get(format!("{base}/healthz")).send().await.unwrap().status(), 200);
    let long = json!({"simulation": {"t_end": 300.0}, "record": {"every": 1000, "series": ["e"]}});
    let job: Value = client
        .post(format!("{base}/v1/jobs"))
        .json(&json!({"kind": "batch", "specs": vec![long; 4]}))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let started = Instant::now();
    let events =
        client.get(format!("{base}/v1/jobs/{}/events", job["id"].as_str().unwrap())).send().await.unwrap();
    let text = tokio::time::timeout(Duration::from_secs(120), events.text()).await.unwrap().unwrap();
    assert!(text.contains("event: completed"), "{text}");
    assert!(
        started.elapsed() > Duration::from_millis(500),
        "the stream lasted {:?}; make the runs longer",
        started.elapsed()
    );
    let metrics = client.get(format!("{base}/metrics")).send().await.unwrap().text().await.unwrap();
    assert!(metrics.contains("torquelab_refused_connections_total 1"), "{metrics}");
    stop.send(()).unwrap();
    server.await.unwrap().unwrap();
}

/// `GET /v1/controllers`: one controller of every type the document names, sized for the arm,
/// each of which runs on it; a joint count out of range is refused.
#[tokio::test]
async fn the_controllers_to_start_from_cover_every_type_and_run_on_the_arm_they_are_sized_for() {
    let state = AppState::new(config());
    let document = torquelab::http::openapi();
    let tags: Vec<String> = document["components"]["schemas"]["ControllerSpec"]["oneOf"]
        .as_array()
        .unwrap()
        .iter()
        .map(|branch| {
            let schema = match branch.get("$ref") {
                Some(r) => {
                    &document["components"]["schemas"][r.as_str().unwrap().rsplit('/').next().unwrap()]
                }
                None => branch,
            };
            schema["properties"]["type"]["enum"][0].as_str().unwrap().to_string()
        })
        .collect();
    for (joints, preset) in [(2, "paper-case-3"), (6, "puma560-ctc")] {
        let answer = get(&state, &format!("/v1/controllers?joints={joints}")).await;
        assert_eq!(answer.status, 200);
        let body = answer.json();
        assert_eq!(body["joints"], joints);
        let controllers = body["controllers"].as_array().unwrap();
        let types: Vec<&str> = controllers.iter().map(|c| c["type"].as_str().unwrap()).collect();
        assert_eq!(types, tags, "one of each type, in the document's order");
        let mut spec = serde_json::to_value(torquelab::presets::find(preset).unwrap().spec).unwrap();
        spec["simulation"]["t_end"] = json!(0.05);
        spec["simulation"]["control_period"] = json!(0.001);
        for controller in controllers {
            spec["controller"] = controller.clone();
            let run = post_json(&state, "/v1/simulations", &spec).await;
            assert_eq!(run.status, 200, "{controller} on {preset}: {}", String::from_utf8_lossy(&run.body));
            assert_eq!(run.json()["status"], "completed", "{controller} on {preset}");
        }
    }
    assert_eq!(get(&state, "/v1/controllers").await.json()["joints"], 2, "the elbow by default");
    let refused = get(&state, "/v1/controllers?joints=0").await.problem(422);
    assert!(
        refused["detail"].as_str().unwrap().contains("joints must be from 1 to 64")
            || refused.to_string().contains("joints must be from 1 to 64"),
        "{refused}"
    );
    get(&state, "/v1/controllers?joints=65").await.problem(422);
    get(&state, "/v1/controllers?joints=two").await.problem(400);
}
