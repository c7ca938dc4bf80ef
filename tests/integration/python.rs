//! Python against the live server: `tests/python/contract.py` checks the
//! OpenAPI document as a contract (openapi-spec-validator, and JSON Schema
//! validation of what the server sends and accepts), and schemathesis runs
//! every check of all its phases (stateful included) on it. Its packages come from
//! PyPI, pinned in `tests/python/requirements.txt`, into a venv under
//! `target/` that this test makes when it is missing (as `.ci/run` does).

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::cli::Server;

/// The venv's python, made and filled from the requirements when missing.
pub(crate) fn python() -> PathBuf {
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
    let python = python();
    let server = Server::start(&[]);
    let out = Command::new(&python)
        .arg(root.join("tests/python/contract.py"))
        .arg(server.url(""))
        .arg(root.join("openapi/openapi.json"))
        .arg(root.join("examples"))
        .output()
        .expect("python runs");
    server.terminate();
    let log = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "contract.py failed:\n{log}");
    assert!(log.contains("all checks passed"), "{log}");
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
