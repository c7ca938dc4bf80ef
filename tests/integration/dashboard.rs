//! The dashboard in a real browser: headless Chromium (Debian's package)
//! driven by playwright-core (web/package-lock.json) runs
//! web/tests/dashboard.mjs against the real server binary. `.ci/run` installs
//! both (and this test installs them when they are missing and it can).

use std::path::Path;
use std::process::Command;

use crate::cli::Server;

#[test]
fn the_dashboard_runs_compares_and_sweeps_in_a_real_browser() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let chromium = std::env::var("CHROMIUM").unwrap_or_else(|_| "/usr/bin/chromium".into());
    if !Path::new(&chromium).exists() {
        // On a fresh Debian machine (as root) install the browser, as .ci/run does.
        let _ = Command::new("apt-get").args(["install", "-y", "-qq", "chromium"]).status();
    }
    assert!(
        Path::new(&chromium).exists(),
        "{chromium} is missing: install Debian's chromium (apt-get install chromium), as .ci/run does"
    );
    if !root.join("web/node_modules/playwright-core").exists() {
        // build.rs installed only uPlot; the test driver comes from the same lockfile.
        let status = Command::new("npm")
            .args(["ci", "--no-audit", "--no-fund"])
            .current_dir(root.join("web"))
            .status();
        assert!(status.is_ok_and(|s| s.success()), "`npm ci` in web/ failed");
    }
    let shots = root.join("target/dashboard-screenshots");
    let browse = |script: &str, server: Server, extra: &[&str]| {
        let out = Command::new("node")
            .arg(root.join("web/tests").join(script))
            .arg(format!("http://127.0.0.1:{}", server.port))
            .args(extra)
            .arg(&shots)
            .env("CHROMIUM", &chromium)
            .output()
            .expect("node runs");
        server.terminate();
        let log = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
        assert!(out.status.success(), "{script} failed (screenshots in {}):\n{log}", shots.display());
        assert!(log.contains("all checks passed"), "{log}");
    };
    browse("dashboard.mjs", Server::start(&[]), &[]);
    for shot in
        ["run-paper-case-3.png", "invalid-field.png", "sweep.png", "opened-run.png", "tune.png", "narrow.png"]
    {
        assert!(shots.join(shot).exists(), "{shot} was not written");
    }
    browse("dashboard-token.mjs", Server::start(&["--api-token", "s3cret-token"]), &["s3cret-token"]);
    // The same checks against a node whose jobs live in PostgreSQL (progress from NOTIFY).
    let pg = crate::postgres::Postgres::start();
    browse("dashboard.mjs", Server::start(&["--database-url", &pg.url]), &[]);
}
