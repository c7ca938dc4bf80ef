//! `cargo xtask docs tuning`: runs the tuning examples (`examples/tuning/`) with the shipped
//! binary and writes `tuning.md` from its templates with the tuned gains against the preset's,
//! the convergence, the Pareto set and the held-out validation, and SVG figures. Every number on
//! the page comes from these tunes.

use std::path::Path;

use anyhow::Context;
use plotters::prelude::*;

use torquelab::document::parse_json_all;
use torquelab::job::JobRequest;
use torquelab::spec::Limits;
use torquelab::tune::TunePlan;
use torquelab::tune::study::TuneReport;

use crate::template::fill;

/// An example: its file, and the preset it starts from.
const EXAMPLES: [(&str, &str); 2] = [
    ("examples/tuning/paper-case-3.json", "paper-case-3-reproduced"),
    ("examples/tuning/puma560-ctc-fuzzy.json", "puma560-ctc-fuzzy"),
];

/// The held-out objective of the tuned controller must be at most this
/// fraction of the preset's (issue 13's target).
pub const TARGET_RATIO: f64 = 0.5;
/// Within this many runs.
pub const TARGET_RUNS: usize = 3000;

const PAGE: &str = include_str!("../templates/tuning.md");
const EXAMPLE: &str = include_str!("../templates/tuning-example.md");
const VERDICT: &str = include_str!("../templates/tuning-verdict.md");

/// Runs every example with `binary` and writes the page under `out`, its figures under `out/figures`.
pub fn write(binary: &Path, out: &Path, workers: Option<usize>) -> anyhow::Result<()> {
    let figures = out.join("figures");
    let mut examples = String::new();
    for (file, preset) in EXAMPLES {
        examples.push_str(&section(binary, &figures, file, preset, workers)?);
    }
    let page = fill(
        PAGE,
        &[
            ("target_ratio", TARGET_RATIO.to_string()),
            ("target_runs", TARGET_RUNS.to_string()),
            ("examples", examples),
        ],
    )?;
    let path = out.join("tuning.md");
    std::fs::write(&path, page.trim_end().to_string() + "\n")
        .with_context(|| format!("writing {}", path.display()))?;
    eprintln!("wrote {}", path.display());
    Ok(())
}

fn section(
    binary: &Path,
    figures: &Path,
    file: &str,
    preset: &str,
    workers: Option<usize>,
) -> anyhow::Result<String> {
    let text = std::fs::read(file).with_context(|| format!("reading {file}"))?;
    let request: JobRequest = parse_json_all(&text).map_err(|e| {
        anyhow::anyhow!("{file}: {}", e.iter().map(|e| e.problem.to_string()).collect::<Vec<_>>().join("; "))
    })?;
    let JobRequest::Tune(spec) = &request else { anyhow::bail!("{file} is no tune") };
    let plan =
        TunePlan::new(spec, &Limits::default(), usize::MAX).map_err(|p| anyhow::anyhow!("{file}: {p:?}"))?;
    let preset_spec = torquelab::presets::find(preset).with_context(|| format!("no preset {preset}"))?.spec;
    anyhow::ensure!(spec.base == preset_spec, "{file}'s base is not the {preset} preset any more");
    let report_path = std::env::temp_dir().join(format!("torquelab-xtask-tune-{}.json", std::process::id()));
    let workers = workers.map(|w| w.to_string());
    let mut args = vec!["tune", file, "--quiet", "--max-runs-per-job", "1000000"];
    if let Some(w) = &workers {
        args.extend(["--workers", w]);
    }
    let (described, report) = crate::run_example(binary, &args, &report_path)?;
    let report: TuneReport = serde_json::from_value(report)?;
    let runs = plan.validation_layout().end;
    let plural = |n: usize, one: &str| format!("{n} {one}{}", if n == 1 { "" } else { "s" });
    let stem = Path::new(file).file_stem().and_then(|s| s.to_str()).unwrap_or("tune").to_string();
    let convergence = format!("tune-{stem}-convergence.svg");
    convergence_chart(&figures.join(&convergence), &report)?;
    let pareto = match &spec.pareto {
        Some(second) => {
            let name = format!("tune-{stem}-pareto.svg");
            pareto_chart(&figures.join(&name), &report, &spec.objective.metric, &second.metric)?;
            format!("![Pareto set of {stem}](figures/{name})\n\n")
        }
        None => String::new(),
    };
    let reference = match &report.reference {
        Some(r) => format!(
            "The reference controller ({}) scores {} on the training set; the torque-variation bound it sets is {}.\n\n",
            serde_json::to_string(&spec.reference.as_ref().expect("a reference").controller)?,
            r.score.map_or("-".into(), |s| format!("{s:.6}")),
            r.bounds.iter().map(|b| format!("{b:.3}")).collect::<Vec<_>>().join(", ")
        ),
        None => String::new(),
    };
    // The section ends with its figures' blank line; the next section follows it directly.
    fill(
        EXAMPLE.trim_end_matches('\n'),
        &[
            ("name", spec.name.clone().unwrap_or_else(|| file.to_string())),
            ("file", file.to_string()),
            ("preset", preset.to_string()),
            ("values", plural(plan.dimensions.len(), "value")),
            ("members", plural(plan.members.len(), "member")),
            ("scenarios", plural(spec.uncertainty.scenarios.len(), "scenario")),
            (
                "samples",
                plural(spec.uncertainty.monte_carlo.as_ref().map_or(0, |m| m.samples), "Monte Carlo sample"),
            ),
            ("runs", runs.to_string()),
            ("saved", report.runs_saved_by_pruning.to_string()),
            ("describe", described),
            ("reference", reference),
            ("verdict", verdict(&report, runs)?),
            ("stem", stem),
            ("convergence", convergence),
            ("pareto", pareto),
        ],
    )
}

/// Whether the tune met the target, in words.
fn verdict(report: &TuneReport, runs: usize) -> anyhow::Result<String> {
    let Some(v) = &report.validation else {
        return Ok("No validation: the target cannot be judged.".into());
    };
    match (v.best_held_out, v.base_held_out) {
        (Some(best), Some(base)) => {
            let ratio = best / base;
            let met = ratio <= TARGET_RATIO && runs <= TARGET_RUNS;
            let page = fill(
                VERDICT,
                &[
                    ("best", format!("{best:.6}")),
                    ("base", format!("{base:.6}")),
                    ("ratio", format!("{ratio:.3}")),
                    ("runs", runs.to_string()),
                    ("target_ratio", TARGET_RATIO.to_string()),
                    ("target_runs", TARGET_RUNS.to_string()),
                    ("met", if met { "met" } else { "**not met**" }.to_string()),
                    ("training", v.best_training.map_or("-".into(), |t| format!("{t:.6}"))),
                ],
            )?;
            Ok(page.trim_end().to_string() + &shifted_verdict(v))
        }
        _ => Ok(format!(
            "**Held out:** infeasible ({}); the target is **not met**.",
            v.cause.as_deref().unwrap_or("no score")
        )),
    }
}

/// The shifted set's scores and whether the target holds there, in words (empty without one).
fn shifted_verdict(v: &torquelab::tune::study::ValidationView) -> String {
    let Some(s) = &v.shifted else { return String::new() };
    match (s.best, s.base) {
        (Some(best), Some(base)) => {
            let ratio = best / base;
            let met = if ratio <= TARGET_RATIO { "met" } else { "**not met**" };
            let breaks = |who: &str, cause: &Option<String>| {
                cause.as_ref().map_or(String::new(), |c| {
                    format!(" There the {who} breaks {c} (the training set's bound).")
                })
            };
            format!(
                "\n\n**Shifted** ({}, {} draws the tune never saw the like of): the tuned controller scores \
                 {best:.6} against the preset's {base:.6}, a ratio of {ratio:.3}: the target (at most \
                 {TARGET_RATIO}) is {met} there.{}{}",
                s.name,
                s.samples,
                breaks("tuned controller", &s.cause),
                breaks("preset", &s.base_cause)
            )
        }
        _ => format!(
            "\n\n**Shifted** ({}): the tuned controller is infeasible there ({}); the target is **not met**.",
            s.name,
            s.cause.as_deref().unwrap_or("no score")
        ),
    }
}

fn convergence_chart(path: &Path, report: &TuneReport) -> anyhow::Result<()> {
    let root = SVGBackend::new(path, (720, 360)).into_drawing_area();
    root.fill(&WHITE)?;
    let points = |f: &dyn Fn(&torquelab::tune::study::GenerationView) -> Option<f64>| -> Vec<(f64, f64)> {
        report.history.iter().filter_map(|h| f(h).map(|v| (h.generation as f64, v))).collect()
    };
    let best = points(&|h| h.best);
    let incumbent = points(&|h| h.incumbent);
    let (lo, hi) = best
        .iter()
        .chain(&incumbent)
        .fold((f64::INFINITY, 0.0f64), |(lo, hi), (_, v)| (lo.min(*v), hi.max(*v)));
    let (lo, hi) = if lo.is_finite() { (lo * 0.9, hi * 1.1) } else { (0.0, 1.0) };
    let mut c = ChartBuilder::on(&root)
        .caption("Convergence: best of each generation and best so far", ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..(report.history.len().max(2) - 1) as f64, (lo..hi).log_scale())?;
    c.configure_mesh().x_desc("generation").y_desc("objective").draw()?;
    let blue = RGBColor(31, 119, 180);
    let orange = RGBColor(255, 127, 14);
    c.draw_series(LineSeries::new(best, blue.stroke_width(2)))?
        .label("best of the generation")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], blue.stroke_width(2)));
    c.draw_series(LineSeries::new(incumbent, orange.stroke_width(2)))?
        .label("best so far")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], orange.stroke_width(2)));
    c.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw()?;
    root.present()?;
    Ok(())
}

fn pareto_chart(path: &Path, report: &TuneReport, objective: &str, second: &str) -> anyhow::Result<()> {
    let root = SVGBackend::new(path, (720, 360)).into_drawing_area();
    root.fill(&WHITE)?;
    let all: Vec<(f64, f64, usize)> =
        report.candidates.iter().filter_map(|c| Some((c.pareto_value?, c.score?, c.candidate))).collect();
    let front: Vec<(f64, f64)> = report
        .pareto
        .iter()
        .filter_map(|k| all.iter().find(|(_, _, c)| c == k).map(|(x, y, _)| (*x, *y)))
        .collect();
    let (x_hi, y_lo, y_hi) = all
        .iter()
        .fold((0.0f64, f64::INFINITY, 0.0f64), |(x, lo, hi), (a, b, _)| (x.max(*a), lo.min(*b), hi.max(*b)));
    let y_lo = if y_lo.is_finite() { y_lo * 0.9 } else { 1e-6 };
    let mut c = ChartBuilder::on(&root)
        .caption("Feasible candidates, and the Pareto set", ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..(x_hi * 1.05).max(1e-9), (y_lo..(y_hi * 1.1).max(y_lo * 2.0)).log_scale())?;
    c.configure_mesh().x_desc(second).y_desc(objective).draw()?;
    let grey = RGBColor(150, 150, 150);
    let red = RGBColor(214, 39, 40);
    c.draw_series(all.iter().map(|(x, y, _)| Circle::new((*x, *y), 3, grey.filled())))?
        .label("feasible candidate")
        .legend(move |(x, y)| Circle::new((x + 10, y), 3, grey.filled()));
    c.draw_series(LineSeries::new(front.clone(), red.stroke_width(2)))?
        .label("Pareto set")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], red.stroke_width(2)));
    c.draw_series(front.iter().map(|(x, y)| Circle::new((*x, *y), 4, red.filled())))?;
    c.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw()?;
    root.present()?;
    Ok(())
}
