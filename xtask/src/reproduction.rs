//! `cargo xtask docs reproduction`: runs the paper's three cases and every reading of its
//! ambiguities, and writes `reproduction.md` from its template with tables and SVG figures
//! equivalent to Figures 4-11. Every number on the page comes from these runs.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::Context;
use plotters::prelude::*;

use torquelab::presets;
use torquelab::sim::{self, SimulationResult};
use torquelab::spec::{
    AccelerationSource, ControllerSpec, GammaConvention, Limits, Normalisation, SimulationSpec,
};

use crate::template::fill;

const PAGE: &str = include_str!("../templates/reproduction.md");

/// One reading of the case-3 ambiguities.
#[derive(Clone, Copy)]
struct Reading {
    normalisation: Normalisation,
    convention: GammaConvention,
    acceleration: AccelerationSource,
}

impl Reading {
    fn label(&self) -> String {
        let n = match self.normalisation {
            Normalisation::Global => "global",
            Normalisation::PerInput => "per_input",
            Normalisation::None => "none",
        };
        let c = match self.convention {
            GammaConvention::InverseGain => "inverse_gain",
            GammaConvention::Rate => "rate",
        };
        let a = match self.acceleration {
            AccelerationSource::PreviousSample => "previous_sample",
            AccelerationSource::Desired => "desired",
        };
        format!("{n} / {c} / {a}")
    }

    fn spec(&self) -> SimulationSpec {
        let mut spec = preset("paper-case-3");
        if let ControllerSpec::CtcFuzzy(f) = &mut spec.controller {
            f.normalisation = self.normalisation;
            f.gamma_convention = self.convention;
            f.acceleration_source = self.acceleration;
        }
        spec
    }
}

fn preset(name: &str) -> SimulationSpec {
    presets::find(name).unwrap_or_else(|| panic!("preset {name} exists")).spec
}

fn simulate(spec: &SimulationSpec) -> anyhow::Result<SimulationResult> {
    sim::simulate(spec, &Limits::default()).map_err(|p| anyhow::anyhow!("preset spec invalid: {p:?}"))
}

fn readings() -> Vec<Reading> {
    let mut out = Vec::new();
    for normalisation in [Normalisation::Global, Normalisation::PerInput, Normalisation::None] {
        for convention in [GammaConvention::InverseGain, GammaConvention::Rate] {
            for acceleration in [AccelerationSource::PreviousSample, AccelerationSource::Desired] {
                out.push(Reading { normalisation, convention, acceleration });
            }
        }
    }
    out
}

/// Tail-RMS improvement over case 2 below which a reading does not show "greatly improves".
const GREAT_IMPROVEMENT: f64 = 5.0;
/// Torque variation (chattering index) above this multiple of case 2's counts as not smooth.
const SMOOTH_FACTOR: f64 = 2.0;

/// Writes the page and its figures under `out`.
pub fn write(out: &Path) -> anyhow::Result<()> {
    let figures = out.join("figures");
    let case1 = simulate(&preset("paper-case-1"))?;
    let case2 = simulate(&preset("paper-case-2"))?;
    let reproduced = simulate(&preset("paper-case-3-reproduced"))?;
    let mut rows = Vec::new();
    for r in readings() {
        rows.push((r, simulate(&r.spec())?));
    }
    let literal = &rows[0].1;
    let [cut_1, cut_2] = improvement(&case2, literal);
    let mut drawn = String::new();
    figures_section(&mut drawn, &figures, &case1, &case2, literal, &reproduced)?;
    let page = fill(
        PAGE,
        &[
            ("columns", COLUMNS.to_string()),
            ("cases", cases_rows(&case1, &case2, literal, &reproduced)),
            ("readings", readings_rows(&case2, &rows)),
            ("literal_cut_1", format!("{cut_1:.2}")),
            ("literal_cut_2", format!("{cut_2:.2}")),
            ("great", great_readings(&case2, &rows)),
            ("great_factor", GREAT_IMPROVEMENT.to_string()),
            ("smooth_factor", SMOOTH_FACTOR.to_string()),
            ("reproduced_is", if reproduces(&case2, &reproduced) { "is" } else { "is **not**" }.to_string()),
            ("figures", drawn),
        ],
    )?;
    let path = out.join("reproduction.md");
    std::fs::write(&path, page.trim_end().to_string() + "\n")
        .with_context(|| format!("writing {}", path.display()))?;
    eprintln!("wrote {} and {}/fig*.svg", path.display(), figures.display());
    Ok(())
}

fn fmt(v: f64) -> String {
    if v != 0.0 && (v.abs() < 1e-3 || v.abs() >= 1e4) { format!("{v:.2e}") } else { format!("{v:.4}") }
}

fn metric_cells(r: &SimulationResult) -> String {
    let m = &r.metrics;
    format!(
        "{} | {} | {} | {} | {} | {} | {} | {}",
        fmt(m.rms_error[0]),
        fmt(m.rms_error[1]),
        fmt(m.rms_error_tail[0]),
        fmt(m.rms_error_tail[1]),
        fmt(m.max_abs_torque[0]),
        fmt(m.max_abs_torque[1]),
        fmt(m.torque_variation[0]),
        fmt(m.torque_variation[1]),
    )
}

const COLUMNS: &str =
    "RMS e1 | RMS e2 | tail RMS e1 | tail RMS e2 | peak tau1 | peak tau2 | TV tau1 | TV tau2";

/// The rows of the three cases' table.
fn cases_rows(
    c1: &SimulationResult,
    c2: &SimulationResult,
    lit: &SimulationResult,
    rep: &SimulationResult,
) -> String {
    let mut rows = String::new();
    for (name, r) in [
        ("1: CTC, exact model (`paper-case-1`)", c1),
        ("2: CTC, 2 x plant + f (`paper-case-2`)", c2),
        ("3: + fuzzy, literal reading (`paper-case-3`)", lit),
        ("3: + fuzzy, reproducing reading (`paper-case-3-reproduced`)", rep),
    ] {
        let _ = writeln!(rows, "| {name} | {} |", metric_cells(r));
    }
    rows
}

fn improvement(c2: &SimulationResult, r: &SimulationResult) -> [f64; 2] {
    [0, 1].map(|j| c2.metrics.rms_error_tail[j] / r.metrics.rms_error_tail[j])
}

/// The rows of the readings' table.
fn readings_rows(c2: &SimulationResult, rows: &[(Reading, SimulationResult)]) -> String {
    let mut out = String::new();
    for (r, res) in rows {
        let [a, b] = improvement(c2, res);
        let _ = writeln!(out, "| {} | {} | {:.1}x | {:.1}x |", r.label(), metric_cells(res), a, b);
    }
    out
}

fn reproduces(c2: &SimulationResult, r: &SimulationResult) -> bool {
    let tv = |r: &SimulationResult| r.metrics.torque_variation[0].max(r.metrics.torque_variation[1]);
    improvement(c2, r).iter().all(|&f| f >= GREAT_IMPROVEMENT) && tv(r) <= SMOOTH_FACTOR * tv(c2)
}

/// The readings that cut the error at least `GREAT_IMPROVEMENT` times on both joints, as a list.
fn great_readings(c2: &SimulationResult, rows: &[(Reading, SimulationResult)]) -> String {
    let tv2 = c2.metrics.torque_variation[0].max(c2.metrics.torque_variation[1]);
    let great: Vec<_> =
        rows.iter().filter(|(_, r)| improvement(c2, r).iter().all(|&f| f >= GREAT_IMPROVEMENT)).collect();
    if great.is_empty() {
        return format!("No reading cuts the tail error by {GREAT_IMPROVEMENT}x on both joints.\n");
    }
    let mut out =
        format!("Readings that cut the tail RMS error at least {GREAT_IMPROVEMENT}x on both joints:\n\n");
    for (r, res) in &great {
        let tv = res.metrics.torque_variation[0].max(res.metrics.torque_variation[1]);
        let smooth = if tv <= SMOOTH_FACTOR * tv2 {
            format!("smooth: within {SMOOTH_FACTOR}x")
        } else {
            format!("not smooth: above {SMOOTH_FACTOR}x")
        };
        let [a, b] = improvement(c2, res);
        let _ = writeln!(
            out,
            "- {}: {a:.1}x / {b:.1}x, torque variation {} N m/s against case 2's {} ({smooth})",
            r.label(),
            fmt(tv),
            fmt(tv2)
        );
    }
    out
}

struct Line<'a> {
    label: &'a str,
    t: &'a [f64],
    y: &'a [f64],
    color: RGBColor,
}

fn chart(path: &Path, title: &str, y_label: &str, lines: &[Line<'_>]) -> anyhow::Result<()> {
    let root = SVGBackend::new(path, (720, 360)).into_drawing_area();
    root.fill(&WHITE)?;
    let (lo, hi) = lines
        .iter()
        .flat_map(|l| l.y.iter())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| (lo.min(v), hi.max(v)));
    let pad = 0.05 * (hi - lo).max(1e-9);
    let t_end = lines.iter().filter_map(|l| l.t.last()).fold(0.0f64, |a, &b| a.max(b));
    let mut c = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(55)
        .build_cartesian_2d(0.0..t_end, (lo - pad)..(hi + pad))?;
    c.configure_mesh().x_desc("t (s)").y_desc(y_label).draw()?;
    for l in lines {
        let color = l.color;
        c.draw_series(LineSeries::new(l.t.iter().copied().zip(l.y.iter().copied()), color.stroke_width(2)))?
            .label(l.label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
    }
    c.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw()?;
    root.present()?;
    Ok(())
}

fn joint(series: &Option<Vec<Vec<f64>>>, j: usize) -> &[f64] {
    series.as_ref().map(|s| s[j].as_slice()).unwrap_or(&[])
}

/// Numbered figures written to a directory and linked from the page.
struct Figures<'p> {
    dir: &'p Path,
    page: &'p mut String,
    next: usize,
}

impl Figures<'_> {
    fn add(&mut self, title: &str, y_label: &str, lines: &[Line<'_>]) -> anyhow::Result<()> {
        let (fig, name) = (self.next, format!("fig{}.svg", self.next));
        chart(&self.dir.join(&name), &format!("Fig. {fig}: {title}"), y_label, lines)?;
        let _ = writeln!(self.page, "![Fig. {fig}](figures/{name})\n");
        self.next += 1;
        Ok(())
    }
}

fn figures_section(
    page: &mut String,
    dir: &Path,
    c1: &SimulationResult,
    c2: &SimulationResult,
    lit: &SimulationResult,
    rep: &SimulationResult,
) -> anyhow::Result<()> {
    const DESIRED: RGBColor = RGBColor(0, 0, 0);
    const ACTUAL: RGBColor = RGBColor(31, 119, 180);
    const OTHER: RGBColor = RGBColor(214, 39, 40);
    let mut figures = Figures { dir, page, next: 4 };
    for (case, r) in [("case 1 (CTC, exact model)", c1), ("case 2 (CTC, uncertain)", c2)] {
        for j in 0..2 {
            figures.add(
                &format!("joint {} tracking, {case}", j + 1),
                "q (rad)",
                &[
                    Line { label: "q_d", t: &r.series.t, y: joint(&r.series.qd, j), color: DESIRED },
                    Line { label: "q", t: &r.series.t, y: joint(&r.series.q, j), color: ACTUAL },
                ],
            )?;
        }
    }
    for j in 0..2 {
        figures.add(
            &format!("joint {} tracking, case 3 (CTC + fuzzy)", j + 1),
            "q (rad)",
            &[
                Line { label: "q_d", t: &rep.series.t, y: joint(&rep.series.qd, j), color: DESIRED },
                Line {
                    label: "q, reproducing reading",
                    t: &rep.series.t,
                    y: joint(&rep.series.q, j),
                    color: ACTUAL,
                },
                Line {
                    label: "q, literal reading",
                    t: &lit.series.t,
                    y: joint(&lit.series.q, j),
                    color: OTHER,
                },
            ],
        )?;
    }
    for j in 0..2 {
        figures.add(
            &format!("control input u{}, case 3", j + 1),
            "tau (N m)",
            &[
                Line {
                    label: "reproducing reading",
                    t: &rep.series.t,
                    y: joint(&rep.series.tau, j),
                    color: ACTUAL,
                },
                Line {
                    label: "literal reading",
                    t: &lit.series.t,
                    y: joint(&lit.series.tau, j),
                    color: OTHER,
                },
            ],
        )?;
    }
    Ok(())
}
