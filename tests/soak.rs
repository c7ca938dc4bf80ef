//! The soak test (its own test binary, so that its load does not slow the
//! timing-sensitive integration tests): a real server on loopback, then
//!
//! 1. eight clients, each about 20 requests a second, for `TORQUELAB_SOAK_S` seconds (default 60) sending a mix of
//!    valid, invalid, malformed, too expensive, long-then-cancelled and read-only
//!    requests: no 5xx but the documented 503, every accepted job ends completed
//!    or cancelled, resident memory back near its baseline afterwards, and the
//!    server's `/metrics` counting exactly the answers the clients saw;
//! 2. 64 clients at once asking for the largest answer the configured limits
//!    allow: the peak resident memory stays within the stated bound of 64
//!    answers of 40 bytes a recorded value (docs/deploy.md).

use std::collections::BTreeMap;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde_json::{Value, json};

const BIN: &str = env!("CARGO_BIN_EXE_torquelab");
/// The answer limit the server runs with here, values.
const MAX_VALUES: u64 = 200_000;

struct Server {
    child: Child,
    base: String,
}

impl Server {
    fn start(data_dir: &std::path::Path) -> Self {
        let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
        let base = format!("http://127.0.0.1:{port}");
        let child = Command::new(BIN)
            .args(["serve", "--listen", &format!("127.0.0.1:{port}"), "--workers", "2"])
            .args(["--max-response-values", &MAX_VALUES.to_string(), "--max-queued-sync", "64"])
            .arg("--data-dir")
            .arg(data_dir)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let deadline = Instant::now() + Duration::from_secs(20);
        while reqwest::blocking::get(format!("{base}/healthz")).is_err() {
            assert!(Instant::now() < deadline, "server did not start");
            std::thread::sleep(Duration::from_millis(50));
        }
        Self { child, base }
    }

    /// (current, peak) resident memory, bytes.
    fn memory(&self) -> (u64, u64) {
        let status = std::fs::read_to_string(format!("/proc/{}/status", self.child.id())).unwrap();
        let field = |name: &str| -> u64 {
            let line = status.lines().find(|l| l.starts_with(name)).unwrap();
            line.split_whitespace().nth(1).unwrap().parse::<u64>().unwrap() * 1024
        };
        (field("VmRSS:"), field("VmHWM:"))
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// What the clients saw: answers by status, on /v1.
type Seen = Arc<Mutex<BTreeMap<u16, u64>>>;

fn client() -> reqwest::blocking::Client {
    reqwest::blocking::Client::builder().timeout(Duration::from_secs(120)).build().unwrap()
}

/// One request of kind `k` (two for a long job and its cancellation): their statuses;
/// accepted job ids go to `jobs`.
fn request(http: &reqwest::blocking::Client, base: &str, k: usize, jobs: &Mutex<Vec<String>>) -> Vec<u16> {
    let post = |path: &str, body: &Value| http.post(format!("{base}{path}")).json(body).send().unwrap();
    let status = match k % 8 {
        0 => post("/v1/simulations", &json!({"simulation": {"t_end": 0.5}})).status(),
        1 => post("/v1/simulations", &json!({"simulation": {"dt": -1}, "initial_state": {"q": [1]}})).status(),
        2 => http
            .post(format!("{base}/v1/simulations"))
            .header("content-type", "application/json")
            .body("{\"simulation\": ")
            .send()
            .unwrap()
            .status(),
        3 => post(
            "/v1/simulations",
            &json!({"controller": {"type": "ctc_fuzzy", "kp": [8, 8], "kv": [5.5, 5.5], "rules": "product_grid",
                                   "inputs": ["e", "edot", "qddot"]}, "simulation": {"t_end": 100}}),
        )
        .status(),
        4 => {
            let r = post("/v1/jobs", &json!({"kind": "batch", "specs": vec![json!({"simulation": {"t_end": 1.0}}); 3]}));
            let status = r.status();
            if status == 202 {
                jobs.lock().unwrap().push(r.json::<Value>().unwrap()["id"].as_str().unwrap().to_string());
            }
            status
        }
        5 => {
            let long = json!({"simulation": {"t_end": 3000.0}, "record": {"every": 10000, "series": ["e"]}});
            let r = post("/v1/jobs", &json!({"kind": "batch", "specs": vec![long; 3]}));
            let status = r.status();
            if status == 202 {
                let id = r.json::<Value>().unwrap()["id"].as_str().unwrap().to_string();
                let cancelled = http.delete(format!("{base}/v1/jobs/{id}")).send().unwrap().status();
                assert!(cancelled == 202 || cancelled == 409, "cancel answered {cancelled}");
                jobs.lock().unwrap().push(id);
                return vec![status.as_u16(), cancelled.as_u16()];
            }
            status
        }
        6 => http.get(format!("{base}/v1/jobs?limit=5")).send().unwrap().status(),
        _ => http.get(format!("{base}/v1/jobs/{}", uuid_like(k))).send().unwrap().status(),
    };
    vec![status.as_u16()]
}

fn uuid_like(k: usize) -> String {
    format!("6a1f0b8e-4a4b-4c5e-9d7e-{k:012x}")
}

/// Sums `torquelab_http_requests_total` on /v1 routes by status.
fn counted(base: &str) -> BTreeMap<u16, u64> {
    let text = reqwest::blocking::get(format!("{base}/metrics")).unwrap().text().unwrap();
    let mut out = BTreeMap::new();
    for line in text.lines().filter(|l| l.starts_with("torquelab_http_requests_total{")) {
        let (labels, value) = line.rsplit_once(' ').unwrap();
        if !labels.contains("route=\"/v1") {
            continue;
        }
        let status = labels.split("status=\"").nth(1).unwrap().split('"').next().unwrap().parse().unwrap();
        *out.entry(status).or_insert(0) += value.parse::<f64>().unwrap() as u64;
    }
    out
}

#[test]
fn mixed_clients_for_a_minute_then_sixty_four_worst_case_answers_at_once() {
    let seconds: u64 = std::env::var("TORQUELAB_SOAK_S").ok().and_then(|v| v.parse().ok()).unwrap_or(60);
    let dir = std::env::temp_dir().join(format!("torquelab-soak-{}", std::process::id()));
    let server = Server::start(&dir);
    let base = server.base.clone();
    let jobs = Arc::new(Mutex::new(Vec::new()));
    // Warm up every kind once, then take the baseline.
    let http = client();
    let mut also_seen: BTreeMap<u16, u64> = BTreeMap::new();
    for k in 0..8 {
        for status in request(&http, &base, k, &jobs) {
            *also_seen.entry(status).or_insert(0) += 1;
        }
    }
    std::thread::sleep(Duration::from_secs(1));
    let (baseline, _) = server.memory();
    let seen: Seen = Arc::default();
    let deadline = Instant::now() + Duration::from_secs(seconds);
    let clients: Vec<_> = (0..8)
        .map(|c| {
            let (base, jobs, seen) = (base.clone(), Arc::clone(&jobs), Arc::clone(&seen));
            std::thread::spawn(move || {
                let http = client();
                let mut k = c;
                while Instant::now() < deadline {
                    let statuses = request(&http, &base, k, &jobs);
                    let mut seen = seen.lock().unwrap();
                    for s in statuses {
                        *seen.entry(s).or_insert(0) += 1;
                    }
                    drop(seen);
                    k += 1;
                    // About 20 requests a second per client: a steady load, not a flood
                    // whose queued jobs take minutes to drain after the minute.
                    std::thread::sleep(Duration::from_millis(50));
                }
            })
        })
        .collect();
    for c in clients {
        c.join().unwrap();
    }
    let seen = seen.lock().unwrap().clone();
    eprintln!("soak: {seconds} s, answers by status {seen:?}");
    for status in seen.keys() {
        assert!(*status < 500 || *status == 503, "a {status} answer");
    }
    for status in [200, 202, 400, 404, 422] {
        assert!(seen.get(&status).copied().unwrap_or(0) > 0, "no {status} answer in the mix: {seen:?}");
    }
    // Every accepted job ends, completed or cancelled.
    let http = client();
    let ids = jobs.lock().unwrap().clone();
    let until = Instant::now() + Duration::from_secs(120);
    for id in &ids {
        loop {
            let r = http.get(format!("{base}/v1/jobs/{id}")).send().unwrap();
            *also_seen.entry(r.status().as_u16()).or_insert(0) += 1;
            let v: Value = r.json().unwrap();
            if v["progress"]["done"] == v["progress"]["total"] {
                let state = v["progress"]["state"].as_str().unwrap();
                assert!(state == "completed" || state == "cancelled", "job {id} ended {state}");
                break;
            }
            assert!(Instant::now() < until, "job {id} did not end: {}", v["progress"]);
            std::thread::sleep(Duration::from_millis(100));
        }
    }
    // The server counted exactly the answers the clients saw (the warm-up's and these reads' too).
    let mut all_seen = seen.clone();
    for (status, n) in also_seen {
        *all_seen.entry(status).or_insert(0) += n;
    }
    assert_eq!(counted(&base), all_seen, "/metrics against what the clients saw");
    std::thread::sleep(Duration::from_secs(2));
    let (after, peak) = server.memory();
    eprintln!(
        "soak: resident memory {} MB at baseline, {} MB after, peak {} MB",
        baseline >> 20,
        after >> 20,
        peak >> 20
    );
    assert!(
        after <= baseline + (96 << 20),
        "memory did not come back: {} MB -> {} MB",
        baseline >> 20,
        after >> 20
    );

    // 64 clients at once, each asking for the largest answer the limit allows: the elbow's
    // every series recorded at every step.
    let samples = MAX_VALUES / torquelab::spec::SimulationSpec::default().recorded_columns() as u64;
    let worst = json!({"simulation": {"t_end": (samples - 1) as f64 * 1e-3}, "record": {"every": 1}});
    let (before, _) = server.memory();
    let answers: Vec<_> = (0..64)
        .map(|_| {
            let (base, worst) = (base.clone(), worst.clone());
            std::thread::spawn(move || {
                let r = client().post(format!("{base}/v1/simulations")).json(&worst).send().unwrap();
                let status = r.status().as_u16();
                let _ = r.bytes();
                status
            })
        })
        .collect();
    let statuses: Vec<u16> = answers.into_iter().map(|t| t.join().unwrap()).collect();
    assert!(statuses.iter().all(|s| *s == 200 || *s == 503), "{statuses:?}");
    assert!(statuses.iter().filter(|s| **s == 200).count() >= 32, "{statuses:?}");
    let (_, peak) = server.memory();
    let bound = 64 * MAX_VALUES * 40;
    eprintln!(
        "soak: 64 worst-case answers: peak {} MB over {} MB before, bound {} MB",
        peak >> 20,
        before >> 20,
        bound >> 20
    );
    assert!(
        peak <= before.max(baseline) + bound,
        "peak {} MB beyond {} MB + the bound {} MB",
        peak >> 20,
        before >> 20,
        bound >> 20
    );
    drop(server);
    let _ = std::fs::remove_dir_all(dir);
}
