//! The command line and the README, run as a user would: the real binary,
//! a real server, the README's own commands.

use std::io::Write;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_torquelab");
const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn torquelab(args: &[&str]) -> std::process::Output {
    Command::new(BIN).args(args).current_dir(ROOT).output().unwrap()
}

/// `torquelab ARGS` with `input` on its standard input.
fn torquelab_with_input(args: &[&str], input: &[u8]) -> std::process::Output {
    let mut child = Command::new(BIN)
        .args(args)
        .current_dir(ROOT)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child.stdin.take().unwrap().write_all(input).unwrap();
    child.wait_with_output().unwrap()
}

#[test]
fn run_prints_json_or_csv_and_refuses_bad_specs_with_pointers() {
    let out = torquelab(&["run", "--preset", "paper-case-1"]);
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["status"], "completed");
    let out = torquelab(&["run", "--preset", "paper-case-2", "--format", "csv"]);
    assert!(String::from_utf8(out.stdout).unwrap().starts_with("t,q_1,q_2"));
    let out =
        torquelab_with_input(&["run", "-"], br#"{"simulation": {"dt": -1}, "initial_state": {"q": [1]}}"#);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.contains("/simulation/dt: time step must be positive, got -1"), "{err}");
    assert!(err.contains("/initial_state/q:"), "{err}");
    let out = torquelab(&["run", "--preset", "nope"]);
    assert_eq!(out.status.code(), Some(1));
    let out = torquelab(&["presets"]);
    assert!(String::from_utf8(out.stdout).unwrap().contains("paper-case-3-reproduced"));
}

/// `run --output FILE` writes what standard output gets, in every format, without the newline a
/// terminal or pipe is given after text; JSON is streamed to the file, not built whole first.
#[test]
fn run_writes_every_format_to_a_file_as_it_prints_it() {
    let dir = tempfile::tempdir().unwrap();
    let without_wall_time = |bytes: &[u8]| {
        let mut v: serde_json::Value = serde_json::from_slice(bytes).unwrap();
        v.as_object_mut().unwrap().remove("wall_time_s").expect("a wall time");
        v
    };
    for format in ["json", "csv", "arrow", "parquet"] {
        let path = dir.path().join(format!("result.{format}"));
        let file = path.to_str().unwrap();
        let to_file = torquelab(&["run", "--preset", "paper-case-3", "--format", format, "--output", file]);
        assert!(to_file.status.success(), "{format}: {}", String::from_utf8_lossy(&to_file.stderr));
        assert!(to_file.stdout.is_empty(), "{format}: nothing on standard output");
        let printed = torquelab(&["run", "--preset", "paper-case-3", "--format", format]);
        assert!(printed.status.success(), "{format}");
        let written = std::fs::read(&path).unwrap();
        match format {
            "json" => {
                assert_eq!(printed.stdout.last(), Some(&b'\n'));
                assert_eq!(written.last(), Some(&b'}'), "no newline in the file");
                let v = without_wall_time(&written);
                assert_eq!(v, without_wall_time(&printed.stdout));
                assert_eq!(v["status"], "completed");
                assert_eq!(v["series"]["t"].as_array().unwrap().len(), 2001);
            }
            "csv" => {
                assert_eq!(printed.stdout, [written.as_slice(), b"\n"].concat());
                assert_eq!(String::from_utf8(written).unwrap().lines().count(), 2002);
            }
            // An Arrow IPC stream opens with the continuation marker, Parquet with its magic.
            "arrow" => {
                assert_eq!(written[..4], [0xff; 4]);
                assert_eq!(printed.stdout, written);
            }
            _ => {
                assert_eq!(&written[..4], b"PAR1");
                assert_eq!(&written[written.len() - 4..], b"PAR1");
                assert_eq!(printed.stdout, written);
            }
        }
    }
    let unwritable = dir.path().join("no such directory").join("result.json");
    let out = torquelab(&["run", "--preset", "paper-case-1", "--output", unwritable.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.contains("writing") && err.contains("no such directory"), "{err}");
}

#[test]
fn sweep_gates_exit_non_zero_naming_each_failing_run_and_write_reports() {
    let dir = std::env::temp_dir().join(format!("torquelab-sweep-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let junit = dir.join("report.xml");
    let csv = dir.join("runs.csv");
    let out = torquelab(&[
        "sweep",
        "examples/sweeps/gamma-grid.json",
        "--fail-if",
        "rms_error_tail[1] > 0.05",
        "--junit",
        junit.to_str().unwrap(),
        "--csv",
        csv.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(
        err.contains(
            "FAIL run 0 (/controller/gamma/0 = 1, /controller/gamma/1 = 3): rms_error_tail[1] = 0.1"
        ),
        "{err}"
    );
    assert!(!err.contains("FAIL run 7"), "run 7 meets the gate: {err}");
    let xml = std::fs::read_to_string(&junit).unwrap();
    assert!(xml.contains("tests=\"8\"") && xml.contains("<failure"));
    let table = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(table.lines().count(), 9);
    assert!(table.starts_with("run,/controller/gamma/0,/controller/gamma/1,state,message,rms_error_1"));
    let ok = torquelab(&["sweep", "examples/sweeps/gamma-grid.json", "--fail-if", "rms_error_tail > 1"]);
    assert!(ok.status.success(), "{}", String::from_utf8_lossy(&ok.stderr));
    std::fs::remove_dir_all(dir).unwrap();
}

pub(crate) struct Server {
    child: Child,
    pub(crate) port: u16,
}

impl Server {
    pub(crate) fn start(extra: &[&str]) -> Self {
        Self::start_in(&crate::service::fresh_data_dir(), extra)
    }

    /// A server keeping its jobs in `data_dir`.
    pub(crate) fn start_in(data_dir: &std::path::Path, extra: &[&str]) -> Self {
        let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
        Self::start_on(data_dir, port, extra)
    }

    /// A server keeping its jobs in `data_dir`, listening on `port` (a restart on the port
    /// its clients know).
    pub(crate) fn start_on(data_dir: &std::path::Path, port: u16, extra: &[&str]) -> Self {
        Self::start_with_env(data_dir, port, extra, &[])
    }

    /// [`Server::start_on`] with these environment variables set for the server alone.
    pub(crate) fn start_with_env(
        data_dir: &std::path::Path,
        port: u16,
        extra: &[&str],
        env: &[(&str, &str)],
    ) -> Self {
        let listen = format!("127.0.0.1:{port}");
        let child = Command::new(BIN)
            .envs(env.iter().copied())
            .args(["serve", "--listen", &listen])
            .args(if extra.contains(&"--workers") { &[][..] } else { &["--workers", "2"][..] })
            .args(if extra.contains(&"--grace-period-s") { &[][..] } else { &["--grace-period-s", "5"][..] })
            .arg("--data-dir")
            .arg(data_dir)
            .args(extra)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let deadline = Instant::now() + Duration::from_secs(20);
        while reqwest::blocking::get(format!("http://{listen}/healthz")).is_err() {
            assert!(Instant::now() < deadline, "server did not start");
            std::thread::sleep(Duration::from_millis(50));
        }
        Self { child, port }
    }

    /// SIGKILL: the process dies at once, as in a crash.
    pub(crate) fn kill(mut self) {
        self.child.kill().unwrap();
        self.child.wait().unwrap();
    }

    pub(crate) fn url(&self, path: &str) -> String {
        format!("http://127.0.0.1:{}{path}", self.port)
    }

    pub(crate) fn terminate(mut self) -> std::process::ExitStatus {
        Command::new("kill").args(["-TERM", &self.child.id().to_string()]).status().unwrap();
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                return status;
            }
            assert!(Instant::now() < deadline, "server ignored SIGTERM");
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Server {
    /// A test that fails leaves no server behind.
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The ```sh blocks of the README, in order.
fn readme_examples() -> Vec<String> {
    let text = std::fs::read_to_string(format!("{ROOT}/README.md")).unwrap();
    let mut blocks = Vec::new();
    let mut current: Option<String> = None;
    for line in text.lines() {
        match (&mut current, line.trim_start()) {
            (None, "```sh") => current = Some(String::new()),
            (Some(block), "```") => {
                blocks.push(std::mem::take(block));
                current = None;
            }
            (Some(block), _) => {
                block.push_str(line);
                block.push('\n');
            }
            _ => {}
        }
    }
    blocks
}

#[test]
fn the_readme_examples_work_as_written_against_a_live_server() {
    let server = Server::start(&[]);
    let dir = std::env::temp_dir().join(format!("torquelab-readme-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let blocks = readme_examples();
    assert_eq!(blocks.len(), 7, "README examples changed: update the expectations below");
    let expectations = [
        vec!["\"status\":\"completed\"", "\"rms_error_tail\""],
        vec!["t,q_1,q_2"],
        vec!["/robot/actual/m1", "mass must be positive, got -1", "\"status\":422"],
        vec!["event: completed", "\"summary\"", "t,e_1,e_2"],
        vec!["run", "state"],
        vec!["held-out set", "best: candidate", "\"status\":\"completed\""],
        vec!["Stribeck friction (p50 / p95 over held-out samples)", "standings (mean rank over scenarios)"],
    ];
    for (block, expect) in blocks.iter().zip(expectations) {
        let script = block
            .replace("localhost:8080", &format!("localhost:{}", server.port))
            .replace("127.0.0.1:8080", &format!("127.0.0.1:{}", server.port))
            .replace("cargo run --release --", BIN)
            .replace("sweep-report.xml", dir.join("sweep-report.xml").to_str().unwrap())
            .replace("tuned.json", dir.join("tuned.json").to_str().unwrap())
            .replace("league.csv", dir.join("league.csv").to_str().unwrap());
        let out = Command::new("bash")
            .args(["-euo", "pipefail", "-c", &script])
            .current_dir(ROOT)
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "README example failed:\n{block}\nstdout: {stdout}\nstderr: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        for e in expect {
            assert!(stdout.contains(e), "README example\n{block}\nprinted no {e:?}:\n{stdout}");
        }
    }
    assert!(std::fs::read_to_string(dir.join("sweep-report.xml")).unwrap().contains("<testsuite"));
    std::fs::remove_dir_all(dir).unwrap();
    let status = server.terminate();
    assert!(status.success(), "SIGTERM must end the server cleanly: {status:?}");
}

#[test]
fn sigterm_lets_a_running_request_finish() {
    let server = Server::start(&[]);
    let url = format!("http://127.0.0.1:{}/v1/simulations", server.port);
    let request = std::thread::spawn(move || {
        reqwest::blocking::Client::new()
            .post(url)
            .header("content-type", "application/json")
            .body(r#"{"disturbances": [{"type": "paper"}], "simulation": {"t_end": 200}, "record": {"every": 1000}}"#)
            .send()
            .unwrap()
    });
    // SIGTERM once the run is on a worker (its start is counted), not after a guess at the time.
    let metrics = format!("http://127.0.0.1:{}/metrics", server.port);
    let deadline = Instant::now() + Duration::from_secs(30);
    while !reqwest::blocking::get(&metrics)
        .unwrap()
        .text()
        .unwrap()
        .contains("torquelab_runs_started_total 1")
    {
        assert!(Instant::now() < deadline, "the run never started");
        std::thread::sleep(Duration::from_millis(5));
    }
    let status = server.terminate();
    assert!(status.success());
    let answered = request.join().unwrap();
    assert_eq!(answered.status(), 200, "the in-flight run was answered");
    let result: serde_json::Value = answered.json().unwrap();
    assert_eq!(result["status"], "completed", "with its whole result: {}", result["message"]);
}

#[test]
fn tune_runs_locally_and_on_a_server_with_the_same_best_spec() {
    let dir = crate::service::fresh_data_dir();
    let file = dir.join("tune.json");
    std::fs::write(&file, crate::conformance::small_tune().to_string()).unwrap();
    let (local_best, remote_best, report) =
        (dir.join("local.json"), dir.join("remote.json"), dir.join("report.json"));
    let local = torquelab(&[
        "tune",
        file.to_str().unwrap(),
        "--quiet",
        "--output",
        local_best.to_str().unwrap(),
        "--report",
        report.to_str().unwrap(),
    ]);
    assert!(local.status.success(), "{}", String::from_utf8_lossy(&local.stderr));
    let text = String::from_utf8_lossy(&local.stdout);
    assert!(text.contains("cma_es over 3 generations of 6 candidates on 3 members"), "{text}");
    assert!(text.contains("held-out set") && text.contains("/controller/kp/0 (+1 tied)"), "{text}");
    let server = Server::start(&[]);
    let remote = torquelab(&[
        "tune",
        file.to_str().unwrap(),
        "--quiet",
        "--server",
        &server.url(""),
        "--output",
        remote_best.to_str().unwrap(),
    ]);
    assert!(remote.status.success(), "{}", String::from_utf8_lossy(&remote.stderr));
    assert_eq!(String::from_utf8_lossy(&remote.stdout), text, "the same tune, the same table");
    let (a, b) =
        (std::fs::read_to_string(&local_best).unwrap(), std::fs::read_to_string(&remote_best).unwrap());
    assert_eq!(a, b);
    let spec: serde_json::Value = serde_json::from_str(&a).unwrap();
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(spec["controller"]["kp"][0], report["incumbent"]["values"][0]);
    let run = torquelab(&["run", local_best.to_str().unwrap()]);
    assert!(run.status.success(), "the best spec runs: {}", String::from_utf8_lossy(&run.stderr));
    // A sweep file is no tune, and a tune file no sweep: each says which command to use.
    let refused = torquelab(&["sweep", file.to_str().unwrap()]);
    assert_eq!(refused.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&refused.stderr).contains("torquelab tune"));
}

/// `torquelab jobs` reads what a server keeps: the list, a job's summary, its whole table (the
/// same CSV `sweep --csv` wrote, and Parquet), a tune's best spec; `wait` ends with the job's
/// state (0 completed, 1 cancelled, 124 at its timeout); an unknown or malformed id is exit 2.
#[test]
fn stored_jobs_are_read_from_the_command_line() {
    let dir = crate::service::fresh_data_dir();
    let server = Server::start(&[]);
    let url = server.url("");
    let jobs = |args: &[&str]| {
        let mut all = vec!["jobs", "--server", &url];
        all.extend_from_slice(args);
        torquelab(&all)
    };
    let text = |out: &std::process::Output| String::from_utf8_lossy(&out.stdout).to_string();
    let csv = dir.join("sweep.csv");
    let sweep = torquelab(&[
        "sweep",
        "examples/sweeps/gamma-grid.json",
        "--quiet",
        "--server",
        &url,
        "--csv",
        csv.to_str().unwrap(),
    ]);
    assert!(sweep.status.success(), "{}", String::from_utf8_lossy(&sweep.stderr));
    let (tune_file, best_file) = (dir.join("tune.json"), dir.join("best.json"));
    std::fs::write(&tune_file, crate::conformance::small_tune().to_string()).unwrap();
    let tune = torquelab(&[
        "tune",
        tune_file.to_str().unwrap(),
        "--quiet",
        "--server",
        &url,
        "--output",
        best_file.to_str().unwrap(),
    ]);
    assert!(tune.status.success(), "{}", String::from_utf8_lossy(&tune.stderr));

    let listed: serde_json::Value = serde_json::from_str(&text(&jobs(&["list", "--json"]))).unwrap();
    assert_eq!(listed["total"], 2);
    let (tune_id, sweep_id) =
        (listed["items"][0]["id"].as_str().unwrap(), listed["items"][1]["id"].as_str().unwrap());
    assert_eq!(listed["items"][0]["kind"], "tune");
    let table = text(&jobs(&["list"]));
    assert!(table.contains(sweep_id) && table.contains("8/8") && table.contains("completed"), "{table}");

    let shown = text(&jobs(&["show", sweep_id]));
    assert!(shown.contains("state: completed, 8 of 8 runs done"), "{shown}");
    assert!(shown.contains("rms_error_tail [rad]") && shown.contains("summary over 8 completed"), "{shown}");
    let read_back = jobs(&["table", sweep_id]);
    assert!(read_back.status.success());
    assert_eq!(text(&read_back), std::fs::read_to_string(&csv).unwrap(), "the table as sweep --csv wrote it");
    let parquet = dir.join("table.parquet");
    let written = jobs(&["table", sweep_id, "--format", "parquet", "--output", parquet.to_str().unwrap()]);
    assert!(written.status.success(), "{}", String::from_utf8_lossy(&written.stderr));
    let batches = torquelab::columnar::parquet_batches(std::fs::read(&parquet).unwrap().into()).unwrap();
    let rows: Vec<_> =
        batches.iter().flat_map(|b| torquelab::jobs::table::rows_of_batch(b).unwrap()).collect();
    assert_eq!(rows.len(), 8);
    assert_eq!(torquelab::output::runs_csv(&rows).unwrap(), std::fs::read_to_string(&csv).unwrap());

    let best = jobs(&["best", tune_id]);
    assert!(best.status.success(), "{}", String::from_utf8_lossy(&best.stderr));
    let best: serde_json::Value = serde_json::from_slice(&best.stdout).unwrap();
    let tuned: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&best_file).unwrap()).unwrap();
    assert_eq!(best, tuned, "the best spec, as `tune --output` wrote it");
    let shown = text(&jobs(&["show", tune_id]));
    assert!(shown.contains("held-out set") && shown.contains("best: candidate"), "{shown}");
    assert!(shown.contains("/controller/kp/0"), "the tuned values by name: {shown}");

    let not_a_tune = jobs(&["best", sweep_id]);
    assert_eq!(not_a_tune.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&not_a_tune.stderr).contains("not a tune"));
    let unknown = jobs(&["show", "00000000-0000-0000-0000-000000000000"]);
    assert_eq!(unknown.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&unknown.stderr).contains("no job"),
        "{}",
        String::from_utf8_lossy(&unknown.stderr)
    );
    assert_eq!(jobs(&["show", "nonsense"]).status.code(), Some(2));
    assert_eq!(jobs(&["wait", sweep_id, "--quiet"]).status.code(), Some(0));

    // A job of long runs: wait gives up at its timeout, then sees the cancellation.
    let long = serde_json::json!({"kind": "sweep", "base": {"simulation": {"t_end": 200.0}},
        "parameters": [{"pointer": "/controller/gamma/0", "values": {"type": "list", "values": [1, 2, 3, 4]}}]});
    let posted = crate::durability::http().post(server.url("/v1/jobs")).json(&long).send().unwrap();
    assert_eq!(posted.status(), 202);
    let id = posted.json::<serde_json::Value>().unwrap()["id"].as_str().unwrap().to_string();
    let waited = jobs(&["wait", &id, "--timeout", "0.3", "--quiet"]);
    assert_eq!(waited.status.code(), Some(124), "{}", String::from_utf8_lossy(&waited.stderr));
    assert!(jobs(&["cancel", &id]).status.success());
    let cancelled = jobs(&["wait", &id, "--quiet"]);
    assert_eq!(cancelled.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&cancelled.stderr).contains("cancelled"));
}

/// A job file's problems are the server's, at the server's pointers, and show the accepted
/// forms (issue 40, item 4): a sweep's `values` as a plain array is a list; a wrong tag names
/// the nearest; a value of no accepted form lists them; a wrong item is named at its index.
#[test]
fn a_job_files_problems_are_the_servers_and_show_the_accepted_forms() {
    let dir = crate::service::fresh_data_dir();
    let server = Server::start(&[]);
    let sweep = |values: serde_json::Value| {
        serde_json::json!({"kind": "sweep", "base": {"simulation": {"t_end": 0.1}},
                           "parameters": [{"pointer": "/controller/gamma/0", "values": values}]})
    };
    let file = dir.join("sweep.json");
    let write = |job: &serde_json::Value| std::fs::write(&file, job.to_string()).unwrap();

    write(&sweep(serde_json::json!([1.0, 2.0])));
    let resolved = torquelab(&["resolve", file.to_str().unwrap()]);
    assert!(resolved.status.success(), "{}", String::from_utf8_lossy(&resolved.stderr));
    let resolved: serde_json::Value = serde_json::from_slice(&resolved.stdout).unwrap();
    assert_eq!(
        resolved["parameters"][0]["values"],
        serde_json::json!({"type": "list", "values": [1.0, 2.0]})
    );
    let ran = torquelab(&["sweep", file.to_str().unwrap(), "--quiet"]);
    assert!(ran.status.success(), "a plain array is a list: {}", String::from_utf8_lossy(&ran.stderr));

    let cases = [
        (
            serde_json::json!({"type": "lnspace", "start": 1, "stop": 2, "num": 3}),
            "/parameters/0/values/type",
            "did you mean \"linspace\"?",
        ),
        (
            serde_json::json!(5),
            "/parameters/0/values",
            "is the number 5, which fits none of the accepted forms: an array of numbers; {\"type\": \"list\", values}; {\"type\": \"linspace\", start, stop, num}",
        ),
        (serde_json::json!(["a"]), "/parameters/0/values/0", "not of type \"number\""),
        (
            serde_json::json!({"start": 1}),
            "/parameters/0/values",
            "has no \"type\": give one of \"list\", \"linspace\", \"logspace\"",
        ),
    ];
    for (values, pointer, text) in cases {
        let job = sweep(values);
        write(&job);
        let local = torquelab(&["sweep", file.to_str().unwrap(), "--quiet"]);
        assert_eq!(local.status.code(), Some(2));
        let stderr = String::from_utf8_lossy(&local.stderr);
        let answer = crate::durability::http().post(server.url("/v1/jobs")).json(&job).send().unwrap();
        assert_eq!(answer.status(), 422);
        let problem: serde_json::Value = answer.json().unwrap();
        let errors = problem["errors"].as_array().unwrap();
        assert_eq!(errors.len(), 1, "{problem}");
        assert_eq!(errors[0]["pointer"], pointer, "{problem}");
        let detail = errors[0]["detail"].as_str().unwrap();
        assert!(detail.contains(text), "{detail}");
        assert!(
            stderr.contains(&format!("{pointer}: {detail}")),
            "the CLI says what the server says: {stderr}"
        );
    }
    // A wrong tag of a reference is named with the reference among the forms.
    let spec = r#"{"robot": {"nominal": {"model": "libary", "name": "puma560"}}}"#;
    let out = torquelab_with_input(&["run", "-"], spec.as_bytes());
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("/robot/nominal/model: is \"libary\"")
            && stderr.contains("did you mean \"library\"?"),
        "{stderr}"
    );
}

/// A reader that goes away is normal use: every command stops quietly with exit 0 (issue 40),
/// whether it prints (`openapi`, `presets`, `models`) or writes (`run`).
#[test]
fn a_closed_pipe_ends_a_command_quietly_with_exit_0() {
    use std::io::Read;
    let commands: [&[&str]; 4] =
        [&["openapi"], &["run", "--preset", "paper-case-3"], &["presets"], &["models", "puma560"]];
    for args in commands {
        let mut child =
            Command::new(BIN).args(args).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
        let mut out = child.stdout.take().unwrap();
        let mut first = [0u8; 10];
        out.read_exact(&mut first).unwrap();
        drop(out);
        let done = child.wait_with_output().unwrap();
        let stderr = String::from_utf8_lossy(&done.stderr);
        assert_eq!(done.status.code(), Some(0), "torquelab {args:?}: {stderr}");
        assert!(stderr.is_empty(), "torquelab {args:?} said: {stderr}");
    }
}

/// A diverged run is a result, written in full, and its own exit code (4), apart from an invalid
/// spec (2) and success (0); `torquelab run --help` documents them.
#[test]
fn a_diverged_run_writes_its_result_and_exits_4() {
    // The elbow with a tiny divergence bound: it leaves the bound at once.
    let spec = r#"{"simulation": {"t_end": 1.0, "divergence_limit": 0.5}, "record": {"every": 100}}"#;
    let out = torquelab_with_input(&["run", "-"], spec.as_bytes());
    assert_eq!(out.status.code(), Some(4), "{}", String::from_utf8_lossy(&out.stderr));
    let result: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(result["status"], "diverged");
    assert!(result["message"].as_str().unwrap().starts_with("diverged at t = "), "{result}");
    let completed =
        Command::new(BIN).args(["run", "--preset", "paper-case-1", "--format", "csv"]).output().unwrap();
    assert_eq!(completed.status.code(), Some(0));
    let help = String::from_utf8(Command::new(BIN).args(["run", "--help"]).output().unwrap().stdout).unwrap();
    assert!(help.contains("4 the run diverged"), "{help}");
}
