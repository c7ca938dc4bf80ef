//! The life of a run under the job layer, without racing the clock: runs made
//! as long as a test needs by their step count (millions of steps, minutes of
//! work if nothing stopped them), and waits on progress (a run started, a
//! state reached), never on a sleep. Cancellation mid-run, the shutdown grace
//! period meeting a running run, the synchronous timeout, the in-flight answer,
//! the 409 of a run without a result, and the recorded-samples limit.

use std::time::{Duration, Instant};

use axum::body::Body;
use axum::http::Method;
use serde_json::{Value, json};
use torquelab::http::{AppState, ServeConfig};
use torquelab::jobs::{JobState, RunState};

use crate::service::{call, config, get, listen, post_json, short, wait_for_job};

/// Steps of [`endless`]: 10^7 steps of the paper's arm (tens of seconds of a
/// worker at least, on any machine this runs on), so that only a stop ends it
/// within the bounds these tests assert.
const ENDLESS_STEPS: u64 = 10_000_000;

/// A run of [`ENDLESS_STEPS`] steps that records little.
fn endless() -> Value {
    json!({
        "disturbances": [{"type": "paper"}],
        "simulation": {"t_end": 1000.0, "dt": 1e-4},
        "record": {"every": 100000, "series": ["e"]}
    })
}

/// A service that accepts [`endless`] runs.
fn long_config() -> ServeConfig {
    ServeConfig { max_steps: 2 * ENDLESS_STEPS, max_sync_steps: 2 * ENDLESS_STEPS, ..config() }
}

/// Waits until the service has started `count` runs on its workers in all.
async fn started(state: &AppState, count: u64) {
    let deadline = Instant::now() + Duration::from_secs(60);
    while state.node.executor.stats.runs_started.load(std::sync::atomic::Ordering::Relaxed) < count {
        assert!(Instant::now() < deadline, "fewer than {count} runs started");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

/// Waits until every run of the job at `location` has finished (a cancelled
/// job reads as cancelled at once, while its running runs wind down).
async fn settled(state: &AppState, location: &str) -> Value {
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let job = get(state, location).await.json();
        if job["progress"]["done"] == job["progress"]["total"] {
            return job;
        }
        assert!(Instant::now() < deadline, "runs still unfinished: {job}");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

async fn submit(state: &AppState, specs: Vec<Value>) -> String {
    let r = post_json(state, "/v1/jobs", &json!({"kind": "batch", "specs": specs})).await;
    assert_eq!(r.status, 202, "{}", String::from_utf8_lossy(&r.body));
    r.headers["location"].to_str().unwrap().to_string()
}

#[tokio::test]
async fn cancelling_a_running_simulation_stops_it_mid_run_with_its_partial_result() {
    for in_memory in [false, true] {
        let state = AppState::new(ServeConfig { in_memory, ..long_config() });
        let location = submit(&state, vec![endless()]).await;
        started(&state, 1).await;
        // A run without a result yet answers 409.
        call(&state, Method::GET, &format!("{location}/runs/0"), &[], Body::empty()).await.problem(409);
        let cancelled = Instant::now();
        assert_eq!(call(&state, Method::DELETE, &location, &[], Body::empty()).await.status, 202);
        // The job reads as cancelled at once; its running run stops within moments.
        assert_eq!(wait_for_job(&state, &location).await["progress"]["state"], "cancelled");
        let job = settled(&state, &location).await;
        assert!(cancelled.elapsed() < Duration::from_secs(20), "cancellation took {:?}", cancelled.elapsed());
        assert_eq!(job["progress"]["state"], "cancelled", "{job}");
        let row = &job["runs"][0];
        assert_eq!(row["state"], "cancelled");
        let message = row["message"].as_str().unwrap();
        assert!(message.starts_with("cancelled at t = "), "{message}");
        // The partial result: stopped where the message says, well before t_end.
        let result = get(&state, &format!("{location}/runs/0")).await.json();
        assert_eq!(result["status"], "cancelled");
        let stopped_at = result["stopped_at"].as_f64().unwrap();
        assert!(stopped_at > 0.0 && stopped_at < 1000.0, "{stopped_at}");
        assert!(message.contains(&format!("{stopped_at:.6}")), "{message} vs {stopped_at}");
        let steps = result["steps"].as_u64().unwrap();
        assert!(steps > 0 && steps < ENDLESS_STEPS, "{steps}");
    }
}

#[test]
fn a_cancelled_run_stops_within_one_check_of_the_flag() {
    // The simulation looks at its observer every 512 steps; stopping at the
    // first look after the flag is raised bounds a cancellation in steps,
    // whatever a step costs.
    struct StopAt(f64);
    impl torquelab::sim::Observer for StopAt {
        fn progress(&mut self, t: f64, _: f64) -> std::ops::ControlFlow<()> {
            if t >= self.0 { std::ops::ControlFlow::Break(()) } else { std::ops::ControlFlow::Continue(()) }
        }
    }
    let spec: torquelab::spec::SimulationSpec = serde_json::from_value(endless()).unwrap();
    let limits = torquelab::spec::Limits { max_steps: 2 * ENDLESS_STEPS, ..Default::default() };
    for flag_at in [0.01, 0.5, 2.0] {
        let prepared = torquelab::sim::prepare(&spec, &limits).unwrap();
        let result = torquelab::sim::run(prepared, &mut StopAt(flag_at));
        assert_eq!(result.status, torquelab::sim::RunStatus::Cancelled);
        let stopped_at = result.stopped_at.unwrap();
        assert!(
            stopped_at >= flag_at && stopped_at <= flag_at + 512.0 * 1e-4 + 1e-12,
            "{flag_at}: {stopped_at}"
        );
        assert_eq!(result.steps % 512, 0, "stopped at a check");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn the_grace_period_interrupts_a_running_run_and_a_restart_runs_it_again() {
    let data = crate::service::fresh_data_dir();
    let durable = || ServeConfig { data_dir: data.clone(), grace_period_s: 0.5, ..long_config() };
    let state = AppState::new(durable());
    let (_, stop, server) = listen(state.clone()).await;
    let location = submit(&state, vec![endless(), short(0.5)]).await;
    started(&state, 1).await;
    let stopping = Instant::now();
    stop.send(()).unwrap();
    tokio::time::timeout(Duration::from_secs(30), server).await.expect("server stopped").unwrap().unwrap();
    assert!(stopping.elapsed() < Duration::from_secs(15), "the grace period bounds the shutdown");
    // Interrupted, not mislabelled: the running run is queued again, not cancelled.
    let job = state.jobs().list(0, 1, None).await.unwrap().0.remove(0);
    assert_ne!(job.progress.state, JobState::Cancelled);
    let (rows, _) = state.jobs().table(&job, 0, 2).await.unwrap();
    assert_eq!(rows[0].state, RunState::Queued, "{rows:?}");
    drop((state, job));

    // The next start runs it again (from the spec stored with it).
    let state = AppState::new(durable());
    started(&state, 1).await;
    let view = get(&state, &location).await.json();
    assert_eq!(view["progress"]["state"], "running", "{view}");
    assert_eq!(call(&state, Method::DELETE, &location, &[], Body::empty()).await.status, 202);
    let job = settled(&state, &location).await;
    assert_eq!(job["runs"][0]["state"], "cancelled");

    // In memory there is no next start: the grace period cancels it.
    let state = AppState::new(ServeConfig { in_memory: true, grace_period_s: 0.5, ..long_config() });
    let (_, stop, server) = listen(state.clone()).await;
    let location = submit(&state, vec![endless()]).await;
    started(&state, 1).await;
    stop.send(()).unwrap();
    tokio::time::timeout(Duration::from_secs(30), server).await.expect("server stopped").unwrap().unwrap();
    let job = get(&state, &location).await.json();
    assert_eq!(job["progress"]["state"], "cancelled", "{job}");
    assert!(job["runs"][0]["message"].as_str().unwrap().starts_with("cancelled at t = "), "{job}");
}

#[tokio::test]
async fn the_synchronous_timeout_answers_503_and_frees_the_worker() {
    let state = AppState::new(ServeConfig { workers: Some(1), sync_timeout_s: 0.5, ..long_config() });
    let asked = Instant::now();
    let p = post_json(&state, "/v1/simulations", &endless()).await.problem(503);
    assert!(p["detail"].as_str().unwrap().contains("synchronous limit"), "{p}");
    assert!(asked.elapsed() < Duration::from_secs(10), "answered after {:?}", asked.elapsed());
    // The one worker is free again: the endless run was stopped, not left running.
    let freed = Instant::now();
    let r = post_json(&state, "/v1/simulations", &short(0.5)).await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    assert_eq!(r.json()["status"], "completed");
    assert!(freed.elapsed() < Duration::from_secs(10), "the worker was busy for {:?}", freed.elapsed());
    // Nothing is left on the pool (the short run's task returns just after it answers).
    let deadline = Instant::now() + Duration::from_secs(2);
    while state.node.executor.load() != (0, 0, 0) {
        assert!(Instant::now() < deadline, "still on the pool: {:?}", state.node.executor.load());
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

/// A run whose every step is slow (a 64-joint chain, about a millisecond a
/// step) is stopped by the synchronous deadline within a second of it, not at
/// the next check a fixed number of steps away.
#[tokio::test]
async fn a_slow_many_joint_run_frees_its_worker_within_a_second_of_the_deadline() {
    let state = AppState::new(ServeConfig {
        workers: Some(1),
        sync_timeout_s: 0.5,
        max_sync_cost: 1e6,
        max_run_cost: 1e6,
        ..long_config()
    });
    let arm = crate::service::chain(64);
    let spec = json!({"robot": {"nominal": arm, "actual": arm}, "simulation": {"t_end": 1000.0},
                      "record": {"every": 1000, "series": ["e"]}});
    let asked = Instant::now();
    let p = post_json(&state, "/v1/simulations", &spec).await.problem(503);
    assert!(p["detail"].as_str().unwrap().contains("synchronous limit"), "{p}");
    // Preparing a 64-joint run (its Riccati equation included) comes before the deadline starts.
    let answered = asked.elapsed();
    let deadline = Instant::now() + Duration::from_secs(1);
    while state.node.executor.load() != (0, 0, 0) {
        assert!(Instant::now() < deadline, "the worker was still busy a second after the 503");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    assert!(answered < Duration::from_secs(10), "answered after {answered:?}");
    let r = post_json(&state, "/v1/simulations", &short(0.2)).await;
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn shutdown_answers_a_run_in_flight_with_its_completed_result() {
    let state = AppState::new(ServeConfig { grace_period_s: 30.0, ..config() });
    let (base, stop, server) = listen(state.clone()).await;
    let client = reqwest::Client::new();
    let in_flight = {
        let url = format!("{base}/v1/simulations");
        tokio::spawn(async move { client.post(url).json(&short(20.0)).send().await.unwrap() })
    };
    started(&state, 1).await;
    stop.send(()).unwrap();
    let answered = in_flight.await.unwrap();
    assert_eq!(answered.status(), 200);
    let result: Value = answered.json().await.unwrap();
    assert_eq!(result["status"], "completed", "{}", result["message"]);
    assert_eq!(result["series"]["t"].as_array().unwrap().last().unwrap().as_f64(), Some(20.0));
    tokio::time::timeout(Duration::from_secs(30), server).await.expect("server stopped").unwrap().unwrap();
}

#[tokio::test]
async fn recorded_samples_over_the_limit_are_refused_before_the_run() {
    let state = AppState::new(ServeConfig { max_recorded_samples: 100, ..config() });
    let spec = json!({"simulation": {"t_end": 1.0}, "record": {"every": 1}});
    let p = post_json(&state, "/v1/simulations", &spec).await.problem(422);
    let errors = p["errors"].as_array().unwrap();
    assert!(errors.iter().any(|e| e["pointer"].as_str().unwrap().starts_with("/record")), "{p}");
    assert!(p.to_string().contains("100"), "the limit is named: {p}");
    assert_eq!(state.node.executor.stats.runs_started.load(std::sync::atomic::Ordering::Relaxed), 0);
    let within = json!({"simulation": {"t_end": 1.0}, "record": {"every": 20}});
    assert_eq!(post_json(&state, "/v1/simulations", &within).await.status, 200);
}

#[tokio::test]
async fn a_big_batch_does_not_delay_a_synchronous_run_by_more_than_the_run_in_flight() {
    // One worker: the synchronous run is taken before every queued job run, so
    // at most the job run on the worker when it arrived finishes before it,
    // however fast the machine.
    let state = AppState::new(ServeConfig { workers: Some(1), ..config() });
    let long = json!({"simulation": {"t_end": 200.0}, "record": {"every": 1000, "series": ["e"]}});
    let location = submit(&state, (0..30).map(|_| long.clone()).collect()).await;
    started(&state, 1).await;
    let before = get(&state, &location).await.json()["progress"]["done"].as_u64().unwrap();
    let sync = post_json(&state, "/v1/simulations", &short(0.5)).await;
    assert_eq!(sync.status, 200);
    let after = get(&state, &location).await.json()["progress"]["done"].as_u64().unwrap();
    assert!(after <= before + 1, "{} job runs finished while the synchronous run waited", after - before);
    call(&state, Method::DELETE, &location, &[], Body::empty()).await;
}
