//! Python against the live server: `tests/python/contract.py` checks the
//! OpenAPI document as a contract (openapi-spec-validator, and JSON Schema
//! validation of what the server sends and accepts). Its packages come from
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
