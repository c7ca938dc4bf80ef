//! `cargo xtask`: the project's own tasks, apart from the shipped binary. `cargo xtask docs`
//! regenerates the documentation pages whose every number comes from runs:
//!
//! - `docs/reproduction.md` and `docs/figures/fig*.svg`: the paper's three cases and every reading
//!   of its ambiguities (simulated here, through the `torquelab` library);
//! - `docs/tuning.md` and `docs/figures/tune-*.svg`: the tuning examples, each run by the shipped
//!   binary as a user would (`torquelab tune FILE --report REPORT`);
//! - `docs/league.md` and `docs/figures/league-*.svg`: the league of comparators
//!   (`torquelab league FILE --report REPORT`);
//! - `docs/identification.md`: the worked loop of `examples/identify/` (excite, simulate a log,
//!   identify, tune on the identified and the library nominal, judge on the true arm).
//!
//! The prose of each page is a Markdown template in `xtask/templates/`.

mod identification;
mod league;
mod reproduction;
mod template;
mod tuning;

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::Context;
use clap::{Parser, Subcommand, ValueEnum};

#[derive(Parser)]
#[command(about = "torquelab's own tasks (not part of the shipped binary)")]
struct Xtask {
    #[command(subcommand)]
    task: Task,
}

#[derive(Subcommand)]
enum Task {
    /// Regenerate documentation pages and their figures from runs.
    Docs {
        /// Which page (default: every one).
        #[arg(value_enum, default_value_t = Page::All)]
        page: Page,
        /// Output directory: the pages go to DIR, their figures to DIR/figures.
        #[arg(long, default_value = "docs")]
        out: PathBuf,
        /// Worker threads of the tunes and the league (default: the number of cores).
        #[arg(long)]
        workers: Option<usize>,
    },
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Page {
    All,
    Reproduction,
    Tuning,
    League,
    Identification,
}

fn main() -> anyhow::Result<()> {
    // Paths in the templates and the examples are relative to the workspace's root.
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("xtask/ sits in the workspace");
    std::env::set_current_dir(root).context("entering the workspace")?;
    let Task::Docs { page, out, workers } = Xtask::parse().task;
    let figures = out.join("figures");
    std::fs::create_dir_all(&figures).with_context(|| format!("creating {}", figures.display()))?;
    if matches!(page, Page::All | Page::Reproduction) {
        reproduction::write(&out)?;
    }
    if matches!(page, Page::All | Page::Tuning | Page::League | Page::Identification) {
        let binary = shipped_binary()?;
        if matches!(page, Page::All | Page::Tuning) {
            tuning::write(&binary, &out, workers)?;
        }
        if matches!(page, Page::All | Page::League) {
            league::write(&binary, &out, workers)?;
        }
        if matches!(page, Page::All | Page::Identification) {
            identification::write(&binary, &out, workers)?;
        }
    }
    Ok(())
}

/// The shipped binary, built as a release would be, which runs the examples as a user would.
fn shipped_binary() -> anyhow::Result<PathBuf> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let built = Command::new(cargo)
        .args(["build", "--release", "--locked", "--package", "torquelab", "--bin", "torquelab"])
        .status()
        .context("running cargo build")?;
    anyhow::ensure!(built.success(), "cargo build --release --bin torquelab failed");
    Ok(PathBuf::from("target/release/torquelab"))
}

/// Runs `binary` with `args` (a tune or a league, with `--report` to `report`) and returns what
/// it printed and the report it wrote. Exit codes 0 and 1 are answers (1: a tune found no
/// feasible candidate); any other is a failure.
fn run_example(binary: &Path, args: &[&str], report: &Path) -> anyhow::Result<(String, serde_json::Value)> {
    let out = Command::new(binary)
        .args(args)
        .arg("--report")
        .arg(report)
        .stderr(std::process::Stdio::inherit())
        .output()
        .with_context(|| format!("running {}", binary.display()))?;
    anyhow::ensure!(
        matches!(out.status.code(), Some(0 | 1)),
        "`torquelab {}` failed ({})",
        args.join(" "),
        out.status
    );
    let text = std::fs::read_to_string(report).with_context(|| format!("reading {}", report.display()))?;
    Ok((String::from_utf8(out.stdout)?, serde_json::from_str(&text)?))
}
