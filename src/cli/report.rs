//! What `torquelab sweep` writes: the per-run table, the summary table (per
//! metric and joint: median, p95, the worst run and its parameters), the
//! Markdown report for a CI job summary, the per-run CSV (and reading it back
//! as a baseline), and JUnit XML with each run's parameters as properties.

use std::fmt::Write as _;

use torquelab::jobs::{RunRow, RunState, Summary};
use torquelab::sim::Metrics;

/// The metrics the summary shows first; the gates' metrics are added to them.
pub const SUMMARY_METRICS: [&str; 4] =
    ["rms_error_tail", "max_abs_error", "max_abs_torque", "torque_variation"];

/// The unit of a metric at a revolute joint, for tables: the one the document states as
/// `x-unit` (`Metrics::unit`, the one home of metric units).
pub fn unit(metric: &str) -> &'static str {
    Metrics::unit(metric).map_or("", |u| u.revolute)
}

/// ` "name" (p = v, ...)` of a run: its name, if it has one, and its parameters, if any.
pub fn params(row: &RunRow) -> String {
    let name = row.name.as_ref().map_or(String::new(), |n| format!(" {n:?}"));
    if row.parameters.is_empty() {
        return name;
    }
    let p: Vec<String> = row.parameters.iter().map(|p| format!("{} = {}", p.pointer, p.value)).collect();
    format!("{name} ({})", p.join(", "))
}

fn joints_of(rows: &[RunRow]) -> usize {
    rows.iter().find_map(|r| r.metrics.as_ref().map(|m| m.rms_error.len())).unwrap_or(0)
}

/// A fixed-width table: run, parameters, state, tail RMS error and peak torque per joint.
pub fn table(rows: &[RunRow]) -> String {
    let mut out = String::new();
    let pointers: Vec<&str> =
        rows.first().map(|r| r.parameters.iter().map(|p| p.pointer.as_str()).collect()).unwrap_or_default();
    let joints = joints_of(rows);
    let _ = write!(out, "{:>5}", "run");
    for p in &pointers {
        let _ = write!(out, " {p:>22}");
    }
    let _ = write!(out, " {:>10}", "state");
    for j in 1..=joints {
        let _ = write!(out, " {:>16} {:>16}", format!("rms_err_tail[{j}]"), format!("max_torque[{j}]"));
    }
    out.push('\n');
    for r in rows {
        let _ = write!(out, "{:>5}", r.index);
        for p in &r.parameters {
            let _ = write!(out, " {:>22.6}", p.value);
        }
        let _ = write!(out, " {:>10}", r.state.as_str());
        if let Some(m) = &r.metrics {
            for j in 0..joints {
                let _ = write!(out, " {:>16.6e} {:>16.4}", m.rms_error_tail[j], m.max_abs_torque[j]);
            }
        }
        out.push('\n');
    }
    out
}

/// One line of the summary: metric, joint, median, p95, worst value and the worst run.
struct SummaryLine {
    metric: String,
    joint: usize,
    median: f64,
    p95: f64,
    worst: f64,
    worst_run: String,
}

fn summary_lines(rows: &[RunRow], summary: &Summary, metrics: &[String]) -> Vec<SummaryLine> {
    let mut lines = Vec::new();
    for metric in metrics {
        for (j, s) in summary.metrics.get(metric).into_iter().flatten().enumerate() {
            let Some(s) = s else { continue };
            let worst = rows.iter().find(|r| r.index == s.worst_run);
            let worst_run = format!("{}{}", s.worst_run, worst.map(params).unwrap_or_default());
            lines.push(SummaryLine {
                metric: metric.clone(),
                joint: j + 1,
                median: s.median,
                p95: s.p95,
                worst: s.max,
                worst_run,
            });
        }
    }
    lines
}

/// The metrics a summary shows: [`SUMMARY_METRICS`], then those `gated` names.
pub fn summary_metrics<'a>(gated: impl IntoIterator<Item = &'a str>) -> Vec<String> {
    let mut out: Vec<String> = SUMMARY_METRICS.iter().map(|m| m.to_string()).collect();
    for m in gated {
        if !out.iter().any(|o| o == m) {
            out.push(m.to_string());
        }
    }
    out
}

/// Counts by state: "24 completed, 1 diverged".
pub fn counts(rows: &[RunRow]) -> String {
    let states = [RunState::Completed, RunState::Diverged, RunState::Failed, RunState::Cancelled];
    let parts: Vec<String> = states
        .iter()
        .filter_map(|s| {
            let n = rows.iter().filter(|r| r.state == *s).count();
            (n > 0).then(|| format!("{n} {}", s.as_str()))
        })
        .collect();
    if parts.is_empty() { "no runs".into() } else { parts.join(", ") }
}

/// The summary as fixed-width text (statistics over the completed runs).
pub fn summary_table(rows: &[RunRow], summary: &Summary, metrics: &[String]) -> String {
    let heading = format!("summary over {} runs ({}):\n", rows.len(), counts(rows));
    heading + &summary_lines_table(rows, summary, metrics)
}

/// The summary's lines as fixed-width text, under their column names; the worst run's
/// parameters shown when `rows` holds it.
pub fn summary_lines_table(rows: &[RunRow], summary: &Summary, metrics: &[String]) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:>20} {:>5} {:>13} {:>13} {:>13}  worst run",
        "metric", "joint", "median", "p95", "worst"
    );
    for l in summary_lines(rows, summary, metrics) {
        let _ = writeln!(
            out,
            "{:>20} {:>5} {:>13.6e} {:>13.6e} {:>13.6e}  {}",
            format!("{} [{}]", l.metric, unit(&l.metric)),
            l.joint,
            l.median,
            l.p95,
            l.worst,
            l.worst_run
        );
    }
    out
}

/// The report as Markdown, for a CI job summary: the gates' verdicts, then the summary table.
pub fn markdown(
    title: &str,
    rows: &[RunRow],
    summary: &Summary,
    metrics: &[String],
    verdicts: &[(String, bool)],
) -> String {
    let failed = verdicts.iter().filter(|(_, f)| *f).count();
    let mut out = format!("# {title}\n\n{} runs ({}).", rows.len(), counts(rows));
    if verdicts.is_empty() {
        out.push_str(" No gates.\n\n");
    } else if failed == 0 {
        let _ = write!(out, " **All {} gate checks passed.**\n\n", verdicts.len());
    } else {
        let _ = write!(out, " **{failed} of {} gate checks failed.**\n\n", verdicts.len());
    }
    if !verdicts.is_empty() {
        out.push_str("| gate | verdict |\n|---|---|\n");
        for (what, failed) in verdicts {
            let _ =
                writeln!(out, "| {} | {} |", what.replace('|', "\\|"), if *failed { "FAIL" } else { "pass" });
        }
        out.push('\n');
    }
    out.push_str(
        "| metric | unit | joint | median | p95 | worst | worst run |\n|---|---|---|---|---|---|---|\n",
    );
    for l in summary_lines(rows, summary, metrics) {
        let _ = writeln!(
            out,
            "| {} | {} | {} | {:.6e} | {:.6e} | {:.6e} | {} |",
            l.metric,
            unit(&l.metric),
            l.joint,
            l.median,
            l.p95,
            l.worst,
            l.worst_run.replace('|', "\\|")
        );
    }
    out
}

/// The per-run table as CSV (the one the server answers `GET /v1/jobs/{id}` with).
pub fn csv(rows: &[RunRow]) -> anyhow::Result<String> {
    Ok(torquelab::output::runs_csv(rows)?)
}

/// Reads a per-run CSV written by [`csv`] back into rows (a baseline).
pub fn rows_from_csv(text: &str) -> Result<Vec<RunRow>, String> {
    let mut reader = csv::Reader::from_reader(text.as_bytes());
    let header: Vec<String> =
        reader.headers().map_err(|e| e.to_string())?.iter().map(str::to_string).collect();
    let state_at =
        header.iter().position(|h| h == "state").ok_or("no `state` column: not a torquelab sweep CSV")?;
    if header.first().map(String::as_str) != Some("run")
        || header.get(state_at + 1).map(String::as_str) != Some("message")
    {
        return Err("not a torquelab sweep CSV (expected run, parameters..., state, message, metrics)".into());
    }
    let pointers = &header[1..state_at];
    let metric_columns = &header[state_at + 2..];
    let joints = metric_columns.iter().filter(|c| c.starts_with("rms_error_tail_")).count();
    let mut rows = Vec::new();
    for (line, record) in reader.records().enumerate() {
        let record = record.map_err(|e| e.to_string())?;
        let field = |i: usize| record.get(i).unwrap_or("");
        let bad = |what: &str| format!("line {}: {what}", line + 2);
        let index = field(0).parse().map_err(|_| bad("the run is not a number"))?;
        let parameters = pointers
            .iter()
            .enumerate()
            .map(|(k, pointer)| {
                let value = field(1 + k).parse::<f64>().map_err(|_| bad("a parameter is not a number"))?;
                serde_json::from_value(serde_json::json!({"pointer": pointer, "value": value}))
                    .map_err(|e| bad(&e.to_string()))
            })
            .collect::<Result<Vec<_>, String>>()?;
        let state = RunState::parse(field(state_at)).ok_or_else(|| bad("an unknown state"))?;
        let mut metrics = serde_json::Map::new();
        for name in Metrics::NAMES {
            let values: Vec<serde_json::Value> = (1..=joints)
                .map(|j| {
                    let column = header.iter().position(|h| *h == format!("{name}_{j}"));
                    column.map(field).and_then(|v| v.parse::<f64>().ok()).map_or(
                        serde_json::Value::Null,
                        |v| {
                            serde_json::Number::from_f64(v)
                                .map_or(serde_json::Value::Null, serde_json::Value::Number)
                        },
                    )
                })
                .collect();
            metrics.insert(name.to_string(), serde_json::Value::Array(values));
        }
        let has_metrics = matches!(state, RunState::Completed | RunState::Diverged);
        let metrics = if has_metrics {
            Some(
                serde_json::from_value(serde_json::Value::Object(metrics))
                    .map_err(|e| bad(&e.to_string()))?,
            )
        } else {
            None
        };
        let message = Some(field(state_at + 1).to_string()).filter(|m| !m.is_empty());
        rows.push(RunRow { index, name: None, parameters, state, message, metrics });
    }
    Ok(rows)
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

/// JUnit XML: one test case per run with its parameters as properties; aggregate
/// and regression gates as test cases of their own.
pub fn junit(rows: &[RunRow], failures: &[Vec<String>], study: &[(String, bool)]) -> String {
    let failed = failures.iter().filter(|f| !f.is_empty()).count() + study.iter().filter(|(_, f)| *f).count();
    let mut out = format!(
        "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<testsuites>\n  <testsuite name=\"torquelab sweep\" tests=\"{}\" failures=\"{failed}\">\n",
        rows.len() + study.len()
    );
    for (r, f) in rows.iter().zip(failures) {
        let name = xml_escape(&format!("run {}{}", r.index, params(r)));
        let _ = writeln!(out, "    <testcase classname=\"torquelab.sweep\" name=\"{name}\">");
        if !r.parameters.is_empty() {
            out.push_str("      <properties>\n");
            for p in &r.parameters {
                let _ = writeln!(
                    out,
                    "        <property name=\"{}\" value=\"{}\"/>",
                    xml_escape(&p.pointer),
                    p.value
                );
            }
            out.push_str("      </properties>\n");
        }
        if !f.is_empty() {
            let message = xml_escape(&f.join("; "));
            let _ = writeln!(out, "      <failure message=\"{message}\">{message}</failure>");
        }
        out.push_str("    </testcase>\n");
    }
    for (what, failed) in study {
        let name = xml_escape(what);
        if *failed {
            let _ = writeln!(
                out,
                "    <testcase classname=\"torquelab.sweep.study\" name=\"{name}\">\n      <failure message=\"{name}\">{name}</failure>\n    </testcase>"
            );
        } else {
            let _ = writeln!(out, "    <testcase classname=\"torquelab.sweep.study\" name=\"{name}\"/>");
        }
    }
    out.push_str("  </testsuite>\n</testsuites>\n");
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every metric's label in the CLI's tables is the unit the OpenAPI document states for it.
    #[test]
    fn the_tables_units_are_the_documents() {
        let document = torquelab::http::openapi();
        let properties = &document["components"]["schemas"]["Metrics"]["properties"];
        for name in Metrics::NAMES {
            assert_eq!(Some(unit(name)), properties[name]["x-unit"].as_str(), "{name}");
        }
        assert_eq!(unit("torque_variation"), "N m/s");
    }

    fn row(index: usize, gamma: f64, tail: [f64; 2]) -> RunRow {
        let text = serde_json::json!({
            "index": index,
            "parameters": [{"pointer": "/controller/gamma/0", "value": gamma}],
            "state": "completed",
            "message": "completed at t = 1 s",
            "metrics": {
                "rms_error": tail, "rms_error_tail": tail, "max_abs_error": tail, "max_abs_error_tail": tail,
                "iae": tail, "ise": tail, "itae": tail, "final_abs_error": tail, "settling_time": [null, 1.0],
                "rms_torque": tail, "max_abs_torque": tail, "torque_variation": tail, "control_energy": tail
            }
        });
        serde_json::from_value(text).unwrap()
    }

    #[test]
    fn a_csv_reads_back_as_the_rows_it_was_written_from() {
        let rows = vec![row(0, 1.5, [0.1, 0.2]), row(1, 3.0, [0.3, 0.4])];
        let back = rows_from_csv(&csv(&rows).unwrap()).unwrap();
        assert_eq!(serde_json::to_value(&back).unwrap(), serde_json::to_value(&rows).unwrap());
        assert!(rows_from_csv("a,b\n1,2\n").is_err());
    }

    #[test]
    fn junit_escapes_counts_failures_and_carries_parameters() {
        let rows = vec![row(0, 1.5, [0.1, 0.2]), row(1, 3.0, [0.0, 0.0])];
        let failures = vec![vec!["a < b & c".to_string()], vec![]];
        let study = vec![("p95(rms_error_tail)[1] = 2 > 1".to_string(), true)];
        let xml = junit(&rows, &failures, &study);
        assert!(xml.contains("tests=\"3\" failures=\"2\""), "{xml}");
        assert!(xml.contains("a &lt; b &amp; c"));
        assert!(xml.contains("<property name=\"/controller/gamma/0\" value=\"1.5\"/>"), "{xml}");
        assert_eq!(xml.matches("<testcase").count(), 3);
    }

    #[test]
    fn the_summary_names_the_worst_run_with_its_parameters() {
        let rows = vec![row(0, 1.5, [0.1, 0.2]), row(1, 3.0, [0.3, 0.1])];
        let summary = crate::cli::gates::summary_of(&rows);
        let text = summary_table(&rows, &summary, &summary_metrics([]));
        let line = text.lines().find(|l| l.contains("rms_error_tail") && l.contains("    1 ")).unwrap();
        assert!(line.contains("1 (/controller/gamma/0 = 3)"), "{text}");
        let md = markdown("t", &rows, &summary, &summary_metrics(["iae"]), &[("g".into(), false)]);
        assert!(md.contains("All 1 gate checks passed") && md.contains("| iae | rad s | 2 |"), "{md}");
    }
}
