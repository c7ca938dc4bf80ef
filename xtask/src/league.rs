//! `cargo xtask docs league`: runs the leagues the page documents with the shipped binary and
//! writes `league.md` from its templates: one table and one figure per scenario, the tuned
//! gains, the standings, why some cells have no score, and how long it took. Every number on
//! the page comes from those runs.

use std::path::Path;
use std::time::Instant;

use anyhow::Context;
use plotters::prelude::*;

use torquelab::document::parse_json_all;
use torquelab::job::JobRequest;
use torquelab::league::{LeaguePlan, LeagueReport};
use torquelab::spec::Limits;

use crate::template::fill;

/// The leagues the page documents.
pub const LEAGUES: [&str; 1] = ["examples/league/comparators.json"];

const PAGE: &str = include_str!("../templates/league.md");
const SECTION: &str = include_str!("../templates/league-section.md");

/// Runs the leagues with `binary` and writes the page under `out`, its figures under `out/figures`.
pub fn write(binary: &Path, out: &Path, workers: Option<usize>) -> anyhow::Result<()> {
    let figures = out.join("figures");
    let mut leagues = String::new();
    for file in LEAGUES {
        leagues.push_str(&section(binary, &figures, file, workers)?);
    }
    let files = LEAGUES.iter().map(|f| format!("`{f}`")).collect::<Vec<_>>().join(", ");
    let page = fill(PAGE, &[("files", files), ("leagues", leagues)])?;
    let path = out.join("league.md");
    std::fs::write(&path, page.trim_end().to_string() + "\n")
        .with_context(|| format!("writing {}", path.display()))?;
    eprintln!("wrote {}", path.display());
    Ok(())
}

fn section(binary: &Path, figures: &Path, file: &str, workers: Option<usize>) -> anyhow::Result<String> {
    let text = std::fs::read(file).with_context(|| format!("reading {file}"))?;
    let request: JobRequest = parse_json_all(&text).map_err(|e| {
        anyhow::anyhow!("{file}: {}", e.iter().map(|e| e.problem.to_string()).collect::<Vec<_>>().join("; "))
    })?;
    let JobRequest::League(spec) = &request else { anyhow::bail!("{file} is no league") };
    let plan = LeaguePlan::new(spec, &Limits::default(), usize::MAX).map_err(|p| anyhow::anyhow!("{p:?}"))?;
    let report_path =
        std::env::temp_dir().join(format!("torquelab-xtask-league-{}.json", std::process::id()));
    let cores = workers.unwrap_or_else(|| std::thread::available_parallelism().map_or(2, |n| n.get()));
    let threads = cores.to_string();
    let args = ["league", file, "--quiet", "--max-runs-per-job", "100000000", "--workers", &threads];
    let started = Instant::now();
    let (described, report) = crate::run_example(binary, &args, &report_path)?;
    let elapsed = started.elapsed().as_secs_f64();
    let report: LeagueReport = serde_json::from_value(report)?;
    let stem = Path::new(file).file_stem().and_then(|s| s.to_str()).unwrap_or("league").to_string();
    let mut drawn = String::new();
    for (s, scenario) in spec.scenarios.iter().enumerate() {
        let figure = format!("league-{stem}-{}.svg", s + 1);
        scenario_chart(&figures.join(&figure), &report, &scenario.name)?;
        drawn.push_str(&format!("![{}](figures/{figure})\n\n", scenario.name));
    }
    fill(
        SECTION,
        &[
            ("name", spec.name.clone().unwrap_or_else(|| file.to_string())),
            ("file", file.to_string()),
            ("controllers", spec.controllers.len().to_string()),
            ("scenarios", spec.scenarios.len().to_string()),
            ("runs", plan.total().to_string()),
            ("cells", report.cells.len().to_string()),
            ("seeds", spec.seeds.to_string()),
            ("seconds", format!("{elapsed:.0}")),
            ("cores", cores.to_string()),
            ("over", torquelab::tune::name_of(&spec.objective.over)),
            ("metric", spec.objective.metric.to_string()),
            ("budget", budget(spec)),
            ("held_out", spec.validation.samples.to_string()),
            ("describe", described),
            ("figures", drawn),
            ("gains", tuned_gains(&report)),
            ("causes", causes(&report)),
        ],
    )
}

fn budget(spec: &torquelab::league::LeagueSpec) -> String {
    let o = &spec.optimiser;
    let population = o.population.map_or("default".into(), |p| p.to_string());
    let generations = o.budget.generations.map_or("default".into(), |g| g.to_string());
    format!("{}, population {population}, {generations} generations", torquelab::tune::name_of(&o.method))
}

/// The rows of the tuned-gains table, one per cell.
fn tuned_gains(report: &LeagueReport) -> String {
    let mut rows = String::new();
    for c in &report.cells {
        let values = c.tuned.as_ref().map_or("none feasible".to_string(), |t| {
            t.iter().map(|(k, v)| format!("`{k}` = {v:.4}")).collect::<Vec<_>>().join(", ")
        });
        rows.push_str(&format!("| {} | {} | {values} |\n", c.scenario, c.controller));
    }
    rows
}

/// Why some cells have no score, as a section (empty when every cell has one).
fn causes(report: &LeagueReport) -> String {
    let unscored: Vec<_> =
        report.cells.iter().filter_map(|c| Some((c, c.judged.as_ref()?.cause.as_ref()?))).collect();
    if unscored.is_empty() {
        return String::new();
    }
    let mut out = String::from("### Why some have no score\n\n");
    for (c, cause) in unscored {
        out.push_str(&format!("- {} on {}: {cause}\n", c.controller, c.scenario));
    }
    out.push('\n');
    out
}

/// Held-out p50 (bar) and p95 (tick) of the tail RMS error per controller, log scale.
fn scenario_chart(path: &Path, report: &LeagueReport, scenario: &str) -> anyhow::Result<()> {
    let cells: Vec<_> = report.cells.iter().filter(|c| c.scenario == scenario).collect();
    let values: Vec<(f64, f64)> = cells
        .iter()
        .map(|c| {
            let j = c.judged.as_ref();
            let p50 = j.and_then(|j| j.rms_error_tail.p50).unwrap_or(f64::NAN);
            let p95 = j.and_then(|j| j.rms_error_tail.p95).unwrap_or(f64::NAN);
            (p50, p95)
        })
        .collect();
    let finite = values.iter().flat_map(|(a, b)| [*a, *b]).filter(|v| v.is_finite() && *v > 0.0);
    let (lo, hi) = finite.fold((f64::INFINITY, 0.0f64), |(lo, hi), v| (lo.min(v), hi.max(v)));
    let (lo, hi) = if lo.is_finite() { (lo / 2.0, hi * 2.0) } else { (1e-6, 1.0) };
    let rows = cells.len();
    let root = SVGBackend::new(path, (820, 60 + 34 * rows as u32)).into_drawing_area();
    root.fill(&WHITE)?;
    let names: Vec<String> = cells.iter().map(|c| c.controller.clone()).collect();
    let mut chart = ChartBuilder::on(&root)
        .caption(format!("{scenario}: held-out tail RMS error (bar p50, tick p95)"), ("sans-serif", 15))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(190)
        .build_cartesian_2d((lo..hi).log_scale(), 0.0..rows as f64)?;
    chart
        .configure_mesh()
        .disable_y_mesh()
        .y_labels(rows * 2 + 1)
        .y_label_formatter(&|y| {
            // Row k spans [k, k + 1], drawn from the top: its label at its middle.
            let k = y.floor() as usize;
            let middle = (y - k as f64 - 0.5).abs() < 0.26;
            if middle {
                names.get(rows.saturating_sub(k + 1)).cloned().unwrap_or_default()
            } else {
                String::new()
            }
        })
        .x_desc("rad (worst joint, tail window)")
        .draw()?;
    let blue = RGBColor(31, 119, 180);
    let red = RGBColor(214, 39, 40);
    for (k, (p50, p95)) in values.iter().enumerate() {
        let y = (rows - k - 1) as f64;
        if p50.is_finite() {
            chart.draw_series(std::iter::once(Rectangle::new(
                [(lo, y + 0.2), (*p50, y + 0.8)],
                blue.filled(),
            )))?;
        }
        if p95.is_finite() {
            let tick = PathElement::new(vec![(*p95, y + 0.1), (*p95, y + 0.9)], red.stroke_width(3));
            chart.draw_series(std::iter::once(tick))?;
        }
    }
    root.present()?;
    Ok(())
}
