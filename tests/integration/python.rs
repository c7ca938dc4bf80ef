//! Python against the live server: `tests/python/contract.py` checks the
//! OpenAPI document as a contract (openapi-spec-validator, and JSON Schema
//! validation of what the server sends and accepts), and schemathesis runs
//! every check of all its phases (stateful included) on it. Its packages come from
//! PyPI, pinned in `tests/python/requirements.txt`, into a venv under
//! `target/` that this test makes when it is missing (as `.ci/run` does).

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::cli::Server;

/// The venv's python, made and filled from the requirements when missing: once
/// per test process, however many tests ask at once (two pip runs filling one
/// venv read each other's half-installed packages).
pub(crate) fn python() -> PathBuf {
    static VENV: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    VENV.get_or_init(make_venv).clone()
}

fn make_venv() -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let venv = root.join("target/py-venv");
    let python = venv.join("bin/python");
    let requirements = root.join("tests/python/requirements.txt");
    let stamp = venv.join("requirements.txt");
    let current = std::fs::read(&stamp).ok() == std::fs::read(&requirements).ok();
    if !(python.exists() && current) {
        let made = Command::new("python3").args(["-m", "venv"]).arg(&venv).status();
        assert!(
            made.is_ok_and(|s| s.success()),
            "python3 -m venv failed: install python3-venv, as .ci/run does"
        );
        let installed = Command::new(&python)
            .args(["-m", "pip", "install", "-q", "--disable-pip-version-check", "-r"])
            .arg(&requirements)
            .status();
        assert!(installed.is_ok_and(|s| s.success()), "pip install -r tests/python/requirements.txt failed");
        std::fs::copy(&requirements, &stamp).unwrap();
    }
    python
}

#[test]
fn the_openapi_document_is_valid_and_the_live_server_keeps_to_it() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let args = [root.join("openapi/openapi.json"), root.join("examples")];
    script_against_a_server("contract.py", &[], &args, "all checks passed");
}

/// Runs `tests/python/SCRIPT` with the venv's python against a server started with
/// `server_args`: its arguments are the server's URL, then `args`. It must succeed
/// and print `done`.
fn script_against_a_server(script: &str, server_args: &[&str], args: &[PathBuf], done: &str) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let python = python();
    let server = Server::start(server_args);
    let out = Command::new(&python)
        .arg(root.join("tests/python").join(script))
        .arg(server.url(""))
        .args(args)
        .output()
        .expect("python runs");
    server.terminate();
    let log = log_of(&out);
    assert!(out.status.success() && log.contains(done), "{script} failed:\n{log}");
}

/// schemathesis, all checks and phases (examples, coverage, fuzzing, stateful through
/// the document's links), with `schemathesis.toml` (a 422 may answer schema-valid data
/// that breaks a rule JSON Schema cannot state) and a fixed seed, so that a failure is
/// reproducible: zero failures.
#[test]
fn schemathesis_finds_nothing_with_every_check() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let python = python();
    let server = Server::start(&["--workers", "2", "--in-memory"]);
    let out = Command::new(&python)
        .args(["-m", "schemathesis.cli", "--config-file"])
        .arg(root.join("schemathesis.toml"))
        .args(["run", &server.url("/openapi.json"), "--checks", "all", "--max-examples", "10", "--seed", "1"])
        .args(["--request-timeout", "60", "--max-response-time", "60", "--no-color"])
        .output()
        .expect("schemathesis runs");
    server.terminate();
    let log = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "schemathesis found failures:\n{log}");
    assert!(log.contains("No issues found") || log.contains("passed"), "{log}");
}

/// The venv's `bin`, first on PATH (openapi-python-client runs ruff from there).
fn venv_path(python: &Path) -> std::ffi::OsString {
    let bin = python.parent().expect("the venv's python is in its bin");
    let mut paths = vec![bin.to_path_buf()];
    paths.extend(std::env::split_paths(&std::env::var_os("PATH").unwrap_or_default()));
    std::env::join_paths(paths).expect("PATH joins")
}

fn log_of(out: &std::process::Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))
}

/// openapi-python-client generates a client from the committed document with no
/// warning (`tests/python/generate_client.py` names the one generator bug it works
/// around); `tests/python/generated_client.py` lists presets, runs a PUMA 560,
/// is refused with a field's pointer, submits a sweep, follows it and reads a run.
#[test]
fn a_client_generated_from_the_document_runs_and_follows_a_sweep() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let python = python();
    let out_dir = root.join("target/generated-python-client");
    let generated = Command::new(&python)
        .arg(root.join("tests/python/generate_client.py"))
        .args(["generate", "--overwrite", "--path"])
        .arg(root.join("openapi/openapi.json"))
        .arg("--output-path")
        .arg(&out_dir)
        .arg("--config")
        .arg(root.join("tests/python/generator-config.yaml"))
        .env("PATH", venv_path(&python))
        .output()
        .expect("openapi-python-client runs");
    let log = log_of(&generated);
    assert!(generated.status.success(), "generation failed:\n{log}");
    assert!(!log.contains("Warning") && !log.contains("WARNING"), "the generator warned:\n{log}");
    let args = [out_dir];
    script_against_a_server(
        "generated_client.py",
        &["--workers", "2", "--in-memory"],
        &args,
        "generated client works",
    );
}

/// `pip install ./clients/python`, then its pytest suite against the live binary.
#[test]
fn the_python_package_passes_its_tests_against_the_live_binary() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let python = python();
    let installed = Command::new(&python)
        .args([
            "-m",
            "pip",
            "install",
            "-q",
            "--disable-pip-version-check",
            "--no-deps",
            "--no-build-isolation",
        ])
        .args(["--force-reinstall", "--no-cache-dir"])
        .arg(root.join("clients/python"))
        .output()
        .expect("pip runs");
    assert!(installed.status.success(), "pip install ./clients/python failed:\n{}", log_of(&installed));
    let results = tempfile::tempdir().unwrap();
    let results_url = format!("file://{}", results.path().display());
    let server = Server::start(&[
        "--workers",
        "2",
        "--in-memory",
        "--study-above-runs",
        "1000",
        "--results-url",
        &results_url,
    ]);
    // A second service that asks for tokens: "open" without limits, "slow" at one request a second.
    let tokens = tempfile::NamedTempFile::new().unwrap();
    let specs = serde_json::json!([
        {"name": "open", "token": "t-open-0123456789abcdef"},
        {"name": "slow", "token": "t-slow-0123456789abcdef", "requests_per_second": 1, "burst": 1}
    ]);
    std::fs::write(tokens.path(), specs.to_string()).unwrap();
    let guarded =
        Server::start(&["--workers", "1", "--in-memory", "--tokens-file", tokens.path().to_str().unwrap()]);
    let out = Command::new(&python)
        .args(["-m", "pytest", "-q", "-p", "no:cacheprovider"])
        .arg(root.join("clients/python/tests"))
        .env("TORQUELAB_URL", server.url(""))
        .env("TORQUELAB_GUARDED_URL", guarded.url(""))
        .env("TORQUELAB_RESULTS_URL", &results_url)
        .output()
        .expect("pytest runs");
    server.terminate();
    guarded.terminate();
    let log = log_of(&out);
    assert!(out.status.success(), "the package's tests failed ({}):\n{log}", out.status);
    assert!(log.contains(" passed") && !log.contains("skipped"), "{log}");
    a_wait_cut_by_a_restart_follows_the_job_to_its_end(&python);
}

/// `Client.wait` on a job whose service stops (SIGTERM: its event streams close, then it is
/// gone) and starts again on the same port and data: it follows the job to its end.
fn a_wait_cut_by_a_restart_follows_the_job_to_its_end(python: &Path) {
    use serde_json::{Value, json};
    let data = crate::service::fresh_data_dir();
    let server = Server::start_in(&data, &["--workers", "1", "--grace-period-s", "0.2"]);
    let port = server.port;
    // Eight runs of about 0.3 s of a core each, on one thread: a few seconds in all.
    let spec = json!({"simulation": {"t_end": 300.0}, "record": {"every": 1000, "series": ["e"]}});
    let job: Value = crate::durability::http()
        .post(server.url("/v1/jobs"))
        .json(&json!({"kind": "batch", "specs": vec![spec; 8]}))
        .send()
        .unwrap()
        .json()
        .unwrap();
    let id = job["id"].as_str().unwrap().to_string();
    let follow = "import sys, torquelab\n\
                  job = torquelab.Client(sys.argv[1]).wait(sys.argv[2], progress=False, timeout=120)\n\
                  print(job.state, job.done, job.total)\n";
    let waiting = Command::new(python)
        .args(["-c", follow, &server.url(""), &id])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // The restart comes once the client follows the stream (the server has counted its request
    // to /events) and the job is under way, not finished (both observed, not slept for).
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    loop {
        let metrics = crate::durability::http().get(server.url("/metrics")).send().unwrap().text().unwrap();
        let following =
            metrics.lines().any(|l| l.starts_with("torquelab_http_requests_total") && l.contains("/events"));
        let view: Value = crate::durability::http()
            .get(server.url(&format!("/v1/jobs/{id}")))
            .send()
            .unwrap()
            .json()
            .unwrap();
        let done = view["progress"]["done"].as_u64().unwrap();
        assert!(done < 8, "the job ended before the restart: make its runs longer: {view}");
        if following && done >= 1 {
            break;
        }
        assert!(std::time::Instant::now() < deadline, "the client never followed the job: {view}");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    assert!(server.terminate().success());
    std::thread::sleep(std::time::Duration::from_millis(700));
    let restarted = Server::start_on(&data, port, &["--workers", "1"]);
    let out = waiting.wait_with_output().unwrap();
    restarted.terminate();
    let log = log_of(&out);
    assert!(out.status.success(), "wait() did not follow the job across the restart:\n{log}");
    assert_eq!(log.trim(), "completed 8 8", "{log}");
}

/// Arrow IPC and Parquet from the server and the CLI, read with pyarrow and
/// pandas, equal the JSON of the same results (`tests/python/columnar.py`).
#[test]
fn arrow_and_parquet_round_trip_through_pyarrow_and_pandas() {
    let work = tempfile::tempdir().unwrap();
    let args = [PathBuf::from(env!("CARGO_BIN_EXE_torquelab")), work.path().to_path_buf()];
    script_against_a_server(
        "columnar.py",
        &["--workers", "2", "--in-memory"],
        &args,
        "columnar round-trips hold",
    );
}

/// Every numeric bound the document states for a spec is the server's, walked
/// over instances that reach every bounded place (`tests/python/bounds.py`).
#[test]
fn every_numeric_bound_of_the_document_is_enforced_at_its_pointer() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let args = [root.join("openapi/openapi.json"), root.join("examples")];
    script_against_a_server("bounds.py", &["--workers", "2", "--in-memory"], &args, "every bound holds");
}

/// The torque spectrum equals `scipy.signal.welch` of the same torque recorded at
/// every step, and what cannot be computed is refused at its field (`tests/python/spectrum.py`).
#[test]
fn the_torque_spectrum_equals_scipy_welch() {
    script_against_a_server("spectrum.py", &["--in-memory"], &[], "the spectrum is scipy's");
}
