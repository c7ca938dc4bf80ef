//! Named tokens with quotas on a shared instance: the request rate (429 with
//! Retry-After), active jobs and queued CPU-seconds per token; the token's name
//! as the `token` label of its jobs and in the server's log.

use std::io::Read;
use std::time::{Duration, Instant};

use axum::body::Body;
use axum::http::Method;
use serde_json::{Value, json};
use torquelab::http::quota::{TokenSpec, Tokens};
use torquelab::http::{AppState, ServeConfig};

use crate::service::{Reply, call, config};

fn token(name: &str, edit: impl FnOnce(&mut TokenSpec)) -> TokenSpec {
    let mut spec = TokenSpec {
        name: name.into(),
        token: format!("{name}-secret-0123456789"),
        requests_per_second: None,
        burst: None,
        max_active_jobs: None,
        max_queued_cpu_s: None,
    };
    edit(&mut spec);
    spec
}

async fn as_caller(state: &AppState, name: &str, method: Method, uri: &str, body: Option<&Value>) -> Reply {
    let bearer = format!("Bearer {name}-secret-0123456789");
    let mut headers = vec![("authorization", bearer.as_str())];
    if body.is_some() {
        headers.push(("content-type", "application/json"));
    }
    let body = body.map_or(Body::empty(), |b| Body::from(serde_json::to_vec(b).unwrap()));
    call(state, method, uri, &headers, body).await
}

fn long_job() -> Value {
    json!({"kind": "batch", "specs": [{"simulation": {"t_end": 4000.0}, "record": {"every": 10000, "series": ["e"]}}]})
}

#[tokio::test]
async fn each_token_has_its_own_rate_and_job_quotas_answered_with_429_and_retry_after() {
    let tokens = vec![
        token("alice", |t| {
            t.requests_per_second = std::num::NonZeroU32::new(1);
            t.burst = std::num::NonZeroU32::new(2);
        }),
        token("bob", |t| t.max_active_jobs = Some(1)),
        token("carol", |t| t.max_queued_cpu_s = Some(1.0)),
    ];
    let state = AppState::new(ServeConfig { tokens, workers: Some(1), ..config() });
    // Unknown or missing tokens are refused; health stays open.
    assert_eq!(call(&state, Method::GET, "/v1/presets", &[], Body::empty()).await.status, 401);
    assert_eq!(as_caller(&state, "mallory", Method::GET, "/v1/presets", None).await.status, 401);
    assert_eq!(call(&state, Method::GET, "/healthz", &[], Body::empty()).await.status, 200);
    // Alice's burst of two, then 429 with a Retry-After; Bob is not slowed by her.
    for _ in 0..2 {
        assert_eq!(as_caller(&state, "alice", Method::GET, "/v1/presets", None).await.status, 200);
    }
    let refused = as_caller(&state, "alice", Method::GET, "/v1/presets", None).await;
    let p = refused.problem(429);
    assert_eq!(p["type"], "urn:torquelab:problem:too-many-requests", "{p}");
    let retry: u64 = refused.headers["retry-after"].to_str().unwrap().parse().unwrap();
    assert!((1..=2).contains(&retry), "{retry}");
    assert_eq!(as_caller(&state, "bob", Method::GET, "/v1/presets", None).await.status, 200);
    // Bob's one active job: a second is refused until the first has ended.
    let mut body = long_job();
    body["labels"] = json!({"token": "not-bob", "team": "x"});
    let first = as_caller(&state, "bob", Method::POST, "/v1/jobs", Some(&body)).await;
    assert_eq!(first.status, 202, "{}", String::from_utf8_lossy(&first.body));
    let first = first.json();
    assert_eq!(first["labels"], json!({"token": "bob", "team": "x"}), "the server names the token");
    let second = as_caller(&state, "bob", Method::POST, "/v1/jobs", Some(&long_job())).await;
    let p = second.problem(429);
    assert!(
        p["detail"].as_str().unwrap().contains("token bob has 1 jobs not yet ended, its limit is 1"),
        "{p}"
    );
    assert!(second.headers.contains_key("retry-after"));
    let listed = as_caller(&state, "bob", Method::GET, "/v1/jobs?label=token=bob", None).await.json();
    assert_eq!(listed["total"], 1);
    assert_eq!(listed["items"][0]["id"], first["id"]);
    let location = format!("/v1/jobs/{}", first["id"].as_str().unwrap());
    assert_eq!(as_caller(&state, "bob", Method::DELETE, &location, None).await.status, 202);
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let v = as_caller(&state, "bob", Method::GET, &location, None).await.json();
        if v["progress"]["done"] == v["progress"]["total"] {
            break;
        }
        assert!(Instant::now() < deadline, "{v}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let again =
        as_caller(&state, "bob", Method::POST, "/v1/jobs", Some(&json!({"kind": "batch", "specs": [{}]})))
            .await;
    assert_eq!(again.status, 202, "{}", String::from_utf8_lossy(&again.body));
    // Carol's queued CPU-seconds: a job predicted past her limit is refused, a small one is not.
    let p = as_caller(&state, "carol", Method::POST, "/v1/jobs", Some(&long_job())).await.problem(429);
    assert!(p["detail"].as_str().unwrap().contains("passes its limit of 1 CPU-s"), "{p}");
    let small = json!({"kind": "batch", "specs": [{"simulation": {"t_end": 1.0}}]});
    assert_eq!(as_caller(&state, "carol", Method::POST, "/v1/jobs", Some(&small)).await.status, 202);
}

#[test]
fn a_tokens_file_is_checked_and_the_token_name_is_in_the_servers_log() {
    let dir = crate::service::fresh_data_dir();
    let bad = dir.join("bad.json");
    let twice = [token("dave", |_| ()), token("dave", |t| t.token = "another-secret-0123456789".into())];
    std::fs::write(&bad, serde_json::to_string(&twice.iter().map(as_json).collect::<Vec<_>>()).unwrap())
        .unwrap();
    let refused = Tokens::read_file(&bad).unwrap_err();
    assert!(refused.contains("repeats a name or a secret"), "{refused}");
    let good = dir.join("tokens.json");
    std::fs::write(&good, serde_json::to_string(&[as_json(&token("erin", |_| ()))]).unwrap()).unwrap();
    assert_eq!(Tokens::read_file(&good).unwrap().len(), 1);
    // A real server with the file: erin's job is logged under her name.
    let log = dir.join("serve.log");
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_torquelab"))
        .args(["serve", "--in-memory", "--listen", &format!("127.0.0.1:{port}")])
        .arg("--tokens-file")
        .arg(&good)
        .env("TORQUELAB_LOG", "info")
        .stderr(std::fs::File::create(&log).unwrap())
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let client = reqwest::blocking::Client::new();
    let url = format!("http://127.0.0.1:{port}/v1/jobs");
    let deadline = Instant::now() + Duration::from_secs(20);
    let answer = loop {
        match client
            .post(&url)
            .bearer_auth("erin-secret-0123456789")
            .json(&json!({"kind": "batch", "specs": [{}]}))
            .send()
        {
            Ok(r) => break r,
            Err(_) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(50)),
            Err(e) => panic!("{e}"),
        }
    };
    assert_eq!(answer.status(), 202);
    let id = answer.json::<Value>().unwrap()["id"].as_str().unwrap().to_string();
    child.kill().unwrap();
    child.wait().unwrap();
    let mut text = String::new();
    std::fs::File::open(&log).unwrap().read_to_string(&mut text).unwrap();
    let line = text.lines().find(|l| l.contains("job accepted")).unwrap_or_else(|| panic!("{text}"));
    assert!(line.contains("token=erin") && line.contains(&id), "{line}");
}

fn as_json(t: &TokenSpec) -> Value {
    json!({"name": t.name, "token": t.token})
}

/// A token's quota holds under submissions sent at once: with room for one active job, eight
/// concurrent submissions make exactly one job (the store checks the quota in the transaction
/// that inserts it), and its owner column counts only its unfinished jobs.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_quota_holds_when_submissions_race() {
    let tokens = vec![token("dave", |t| t.max_active_jobs = Some(1))];
    let state = AppState::new(ServeConfig { tokens, workers: Some(1), ..config() });
    let body = long_job();
    let sent: Vec<_> = (0..8)
        .map(|_| {
            let (state, body) = (state.clone(), body.clone());
            tokio::spawn(
                async move { as_caller(&state, "dave", Method::POST, "/v1/jobs", Some(&body)).await },
            )
        })
        .collect();
    let mut statuses = Vec::new();
    for reply in sent {
        statuses.push(reply.await.unwrap().status.as_u16());
    }
    statuses.sort_unstable();
    assert_eq!(statuses, [202, 429, 429, 429, 429, 429, 429, 429], "{statuses:?}");
    let (jobs, total) = state.jobs().list(0, 10, Some(("token".into(), Some("dave".into())))).await.unwrap();
    assert_eq!((jobs.len(), total), (1, 1));
    // Once it is cancelled (ended), the token has room again.
    let id = jobs[0].id;
    assert_eq!(as_caller(&state, "dave", Method::DELETE, &format!("/v1/jobs/{id}"), None).await.status, 202);
    let again = as_caller(&state, "dave", Method::POST, "/v1/jobs", Some(&body)).await;
    assert_eq!(again.status, 202, "{}", String::from_utf8_lossy(&again.body));
    assert_eq!(
        as_caller(
            &state,
            "dave",
            Method::DELETE,
            &format!("/v1/jobs/{}", again.json()["id"].as_str().unwrap()),
            None
        )
        .await
        .status,
        202
    );
}
