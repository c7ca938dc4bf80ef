//! `torquelab sweep` as a CI gate, through the binary: gates on runs and on
//! statistics, regressions against a baseline, the exit codes (0 pass, 1 a
//! gate failed, 2 invalid command line or job file, 3 infrastructure), the
//! reports, progress off a terminal, and the local limits.

use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_torquelab");
const ROOT: &str = env!("CARGO_MANIFEST_DIR");
const GRID: &str = "examples/sweeps/gamma-grid.json";

fn sweep(args: &[&str]) -> (Option<i32>, String, String) {
    let out = Command::new(BIN).arg("sweep").args(args).current_dir(ROOT).output().unwrap();
    (out.status.code(), String::from_utf8(out.stdout).unwrap(), String::from_utf8(out.stderr).unwrap())
}

fn scratch(name: &str) -> std::path::PathBuf {
    let dir = crate::service::fresh_data_dir();
    dir.join(name)
}

#[test]
fn a_gate_on_a_joint_the_arm_lacks_is_refused_before_anything_runs() {
    let (code, _, err) =
        sweep(&[GRID, "--fail-if", "rms_error_tail[7] > 0.05", "--fail-if", "p95(iae)[3] > 1"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("the arm has 2 joints, so joint 7 does not exist"), "{err}");
    assert!(err.contains("joint 3 does not exist"), "every problem at once: {err}");
    assert!(!err.contains("runs, all gates passed"), "nothing ran: {err}");
}

#[test]
fn parse_errors_name_the_operator_metric_or_statistic_and_exit_2() {
    let (code, _, err) =
        sweep(&[GRID, "--fail-if", "rms_error_tail => 0.05", "--fail-if", "rms_eror_tail > 1"]);
    assert_eq!(code, Some(2));
    assert!(
        err.contains("`=>` is not an operator; expected MEASURE OP VALUE with OP one of >, >=, <, <="),
        "{err}"
    );
    assert!(err.contains("unknown metric `rms_eror_tail` (did you mean `rms_error_tail`?)"), "{err}");
    let (code, _, err) = sweep(&[GRID, "--fail-if", "p96(rms_error_tail) > 1"]);
    assert_eq!(code, Some(2));
    assert!(err.contains("unknown statistic `p96`") && err.contains("p50, p95, mean, max"), "{err}");
    let (code, _, err) = sweep(&["no/such/file.json"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("reading no/such/file.json"), "{err}");
    let (code, _, err) = sweep(&[GRID, "--fail-if-regressed", "p95(rms_error_tail) > 5%"]);
    assert_eq!(code, Some(2));
    assert!(err.contains("needs --baseline"), "{err}");
}

#[test]
fn an_unreachable_server_is_infrastructure_not_a_regression() {
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let (code, _, err) = sweep(&[GRID, "--server", &format!("http://127.0.0.1:{port}")]);
    assert_eq!(code, Some(3), "{err}");
    assert!(err.contains("does not answer"), "{err}");
}

#[test]
fn statistics_over_the_runs_gate_the_study_and_the_summary_names_the_worst_run() {
    let report = scratch("report.md");
    let (code, out, err) =
        sweep(&[GRID, "--fail-if", "p95(rms_error_tail)[any] > 1", "--report", report.to_str().unwrap()]);
    assert_eq!(code, Some(0), "{err}");
    assert!(out.contains("summary over 8 runs (8 completed)"), "{out}");
    let worst = out.lines().find(|l| l.contains("rms_error_tail [rad]") && l.contains("    1 ")).unwrap();
    assert!(worst.contains("(/controller/gamma/0 = "), "the worst run with its parameters: {worst}");
    assert!(err.contains("ok   p95(rms_error_tail)[any] > 1 (holds for none)"), "{err}");
    let md = std::fs::read_to_string(&report).unwrap();
    assert!(
        md.contains("**All 1 gate checks passed.**") && md.contains("| rms_error_tail | rad | 1 |"),
        "{md}"
    );
    let (code, _, err) = sweep(&[GRID, "--fail-if", "p95(rms_error_tail)[1] > 0.001"]);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("FAIL p95(rms_error_tail)[1] = "), "{err}");
    assert!(err.contains("progress: 8/8 runs (100%)"), "progress off a terminal: {err}");
}

#[test]
fn a_regression_against_a_stored_baseline_fails_and_says_what_moved() {
    let baseline = scratch("baseline.json");
    let csv = scratch("runs.csv");
    let (code, _, err) =
        sweep(&[GRID, "--write-baseline", baseline.to_str().unwrap(), "--csv", csv.to_str().unwrap()]);
    assert_eq!(code, Some(0), "{err}");
    // The same study against itself: nothing moved, by statistics or run by run, from JSON or CSV.
    for base in [&baseline, &csv] {
        let (code, _, err) = sweep(&[
            GRID,
            "--baseline",
            base.to_str().unwrap(),
            "--fail-if-regressed",
            "p95(rms_error_tail) > 5%",
            "--fail-if-regressed",
            "rms_error_tail > 1e-9",
        ]);
        assert_eq!(code, Some(0), "{}: {err}", base.display());
        assert!(err.contains("(+0.0%), limit +5%"), "{err}");
    }
    // Slower adaptation on joint 1: its tail error grows.
    let mut worse: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(format!("{ROOT}/{GRID}")).unwrap()).unwrap();
    worse["parameters"][0]["values"] =
        serde_json::json!({"type": "logspace", "start": 0.1, "stop": 2.7, "num": 4});
    let file = scratch("worse.json");
    std::fs::write(&file, worse.to_string()).unwrap();
    let (code, _, err) = sweep(&[
        file.to_str().unwrap(),
        "--baseline",
        baseline.to_str().unwrap(),
        "--fail-if-regressed",
        "p95(rms_error_tail)[1] > 5%",
    ]);
    assert_eq!(code, Some(1), "{err}");
    let line = err
        .lines()
        .find(|l| l.starts_with("FAIL p95(rms_error_tail)[1] > 5%"))
        .unwrap_or_else(|| panic!("{err}"));
    assert!(line.contains(" -> ") && line.contains("%), limit +5%"), "{line}");
    // Run by run needs the same runs: other parameters are refused with the way out.
    let (code, _, err) = sweep(&[
        file.to_str().unwrap(),
        "--baseline",
        baseline.to_str().unwrap(),
        "--fail-if-regressed",
        "rms_error_tail > 5%",
    ]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("do not match the baseline") && err.contains("p95(rms_error_tail)"), "{err}");
}

#[test]
fn the_local_cli_applies_the_servers_limits_and_can_raise_them() {
    let (code, _, err) = sweep(&[GRID, "--max-runs-per-job", "4"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("8 runs exceed the limit of 4 runs per job") && err.contains("--max-runs-per-job"),
        "{err}"
    );
    // Each refusal names the option that raises its own limit, not the other one (issue 40).
    assert!(!err.contains("--max-steps"), "{err}");
    let (code, _, err) = sweep(&[GRID, "--max-steps", "1000"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("exceeds the limit of 1000 steps") && err.contains("--max-steps"), "{err}");
    assert!(!err.contains("--max-runs-per-job"), "{err}");
    let (code, _, err) = sweep(&[GRID, "--max-runs-per-job", "8"]);
    assert_eq!(code, Some(0), "{err}");
}

#[test]
fn junit_carries_each_runs_parameters_and_the_study_gates() {
    let junit = scratch("report.xml");
    let (code, _, err) =
        sweep(&[GRID, "--fail-if", "p50(max_abs_torque) > 1e9", "--junit", junit.to_str().unwrap()]);
    assert_eq!(code, Some(0), "{err}");
    let xml = std::fs::read_to_string(&junit).unwrap();
    assert!(xml.contains("tests=\"9\" failures=\"0\""), "{xml}");
    assert!(xml.contains("<property name=\"/controller/gamma/1\" value=\"3\"/>"), "{xml}");
    assert!(
        xml.contains(
            "classname=\"torquelab.sweep.study\" name=\"p50(max_abs_torque) &gt; 1e9 (holds for none)\""
        ),
        "{xml}"
    );
}

#[test]
fn a_server_that_stays_unavailable_is_infrastructure_and_a_refused_job_is_invalid() {
    let server = crate::cli::Server::start(&["--max-queued-runs", "1"]);
    let url = format!("http://127.0.0.1:{}", server.port);
    // Eight runs into a queue of one: 503 with Retry-After, not retried here.
    let (code, _, err) = sweep(&[GRID, "--server", &url, "--retries", "0"]);
    assert_eq!(code, Some(3), "{err}");
    assert!(err.contains("unavailable (503) after 1 tries"), "{err}");
    // A job the server refuses (422) is the job file's fault: every problem listed.
    let bad = scratch("bad.json");
    std::fs::write(&bad, r#"{"kind": "sweep", "base": {}, "parameters": [{"pointer": "/robot/actual/mm2", "values": {"type": "list", "values": [1]}}, {"pointer": "/nope", "values": {"type": "list", "values": [1]}}]}"#).unwrap();
    let (code, _, err) = sweep(&[bad.to_str().unwrap(), "--server", &url]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("/parameters/0/pointer") && err.contains("/parameters/1/pointer"), "{err}");
    assert!(err.contains("did you mean \"/robot/actual/m2\"?"), "{err}");
    drop(server);
}

/// A sweep of many runs prints its summary, not a row per run, and names at most 20 failing
/// runs (the JUnit file names every one).
#[test]
fn a_large_sweep_prints_its_summary_and_the_first_failures_not_every_run() {
    let job = scratch("many.json");
    std::fs::write(
        &job,
        r#"{"kind": "sweep", "base": {"simulation": {"t_end": 0.01}},
            "parameters": [{"pointer": "/controller/gamma/0", "values": {"type": "linspace", "start": 1, "stop": 30, "num": 300}}]}"#,
    )
    .unwrap();
    let junit = scratch("many.xml");
    let (code, out, err) =
        sweep(&[job.to_str().unwrap(), "--fail-if", "rms_error >= 0", "--junit", junit.to_str().unwrap()]);
    assert_eq!(code, Some(1), "{err}");
    assert!(out.contains("300 runs: the per-run table is printed for at most 200"), "{out}");
    assert!(out.lines().count() < 100, "{} lines printed", out.lines().count());
    assert!(out.contains("summary over 300 runs"), "{out}");
    let named = err.lines().filter(|l| l.starts_with("FAIL run ")).count();
    assert_eq!(named, 20, "{err}");
    assert!(err.contains("FAIL ... and 280 more runs (every one in --junit)"), "{err}");
    assert!(err.contains("300 gate failures over 300 runs"), "{err}");
    let xml = std::fs::read_to_string(&junit).unwrap();
    assert_eq!(xml.matches("<failure").count(), 300, "the JUnit file names every failing run");
}
