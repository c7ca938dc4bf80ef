//! `torquelab sweep`: runs a job file locally (the service's own pool code) or
//! on a server, shows progress, prints a table, writes CSV and JUnit reports,
//! and gates on metric conditions for CI.

use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, anyhow, bail};

use torquelab::jobs::{JobState, Jobs, Lookup, RunRow, RunState, Submission};
use torquelab::spec::{Limits, parse_json};
use torquelab::sweep::{self, JobRequest};

/// `torquelab sweep` arguments.
#[derive(clap::Args)]
pub struct SweepArgs {
    /// The job file: {"kind": "sweep" | "monte_carlo" | "batch", ...} as for POST /v1/jobs.
    file: PathBuf,
    /// Run on this torquelab server instead of locally, e.g. http://127.0.0.1:8080.
    #[arg(long, env = "TORQUELAB_SERVER")]
    server: Option<String>,
    /// Bearer token for the server.
    #[arg(long, env = "TORQUELAB_API_TOKEN", hide_env_values = true)]
    token: Option<String>,
    /// Local worker threads (default: the number of cores).
    #[arg(long)]
    workers: Option<usize>,
    /// Write the per-run table as CSV here.
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Write a JUnit XML report here (one test case per run).
    #[arg(long)]
    junit: Option<PathBuf>,
    /// Fail (exit 1) when a run meets this condition: `METRIC[JOINT] OP VALUE`, e.g.
    /// 'rms_error_tail > 0.05' (any joint), 'max_abs_torque[2] >= 80' (joint 2, from 1),
    /// 'rms_error[all] > 0.1' (every joint). Repeatable.
    #[arg(long = "fail-if")]
    fail_if: Vec<String>,
    /// Do not fail on runs that diverged.
    #[arg(long)]
    allow_diverged: bool,
    /// Never show a progress bar.
    #[arg(long)]
    quiet: bool,
}

/// Which joints a condition looks at.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Joints {
    Any,
    All,
    One(usize),
}

/// A parsed `--fail-if` condition.
#[derive(Debug, Clone, PartialEq)]
struct Condition {
    metric: String,
    joints: Joints,
    op: &'static str,
    value: f64,
    text: String,
}

impl Condition {
    fn parse(text: &str) -> anyhow::Result<Self> {
        let ops = [">=", "<=", ">", "<"];
        let (at, op) = ops
            .iter()
            .filter_map(|op| text.find(op).map(|i| (i, *op)))
            .min_by_key(|(i, op)| (*i, std::cmp::Reverse(op.len())))
            .ok_or_else(|| {
                anyhow!("--fail-if {text:?}: expected METRIC OP VALUE with OP one of >, >=, <, <=")
            })?;
        let lhs = text[..at].trim();
        let value: f64 = text[at + op.len()..]
            .trim()
            .parse()
            .map_err(|_| anyhow!("--fail-if {text:?}: the right-hand side must be a number"))?;
        let (metric, joints) = match lhs.split_once('[') {
            None => (lhs, Joints::Any),
            Some((m, rest)) => {
                let inside =
                    rest.strip_suffix(']').ok_or_else(|| anyhow!("--fail-if {text:?}: missing ']'"))?.trim();
                let joints = match inside {
                    "all" => Joints::All,
                    "any" => Joints::Any,
                    j => Joints::One(j.parse::<usize>().ok().filter(|j| *j >= 1).ok_or_else(|| {
                        anyhow!("--fail-if {text:?}: joint must be a number from 1, `any` or `all`")
                    })?),
                };
                (m.trim(), joints)
            }
        };
        if !torquelab::sim::Metrics::NAMES.contains(&metric) {
            bail!(
                "--fail-if {text:?}: unknown metric {metric:?}; metrics are {}",
                torquelab::sim::Metrics::NAMES.join(", ")
            );
        }
        Ok(Self { metric: metric.into(), joints, op, value, text: text.into() })
    }

    fn holds(&self, v: f64) -> bool {
        match self.op {
            ">" => v > self.value,
            ">=" => v >= self.value,
            "<" => v < self.value,
            _ => v <= self.value,
        }
    }

    /// The failures this condition finds in a run's row, as sentences.
    fn failures(&self, row: &RunRow) -> Vec<String> {
        let Some(values) = row.metrics.as_ref().and_then(|m| m.by_name(&self.metric)) else {
            return Vec::new();
        };
        let hits: Vec<(usize, f64)> =
            values.iter().copied().enumerate().filter(|(_, v)| self.holds(*v)).collect();
        let describe =
            |(j, v): (usize, f64)| format!("{}[{}] = {v:.6} {} {}", self.metric, j + 1, self.op, self.value);
        match self.joints {
            Joints::Any => hits.into_iter().map(describe).collect(),
            Joints::One(j) => hits.into_iter().filter(|(i, _)| *i + 1 == j).map(describe).collect(),
            Joints::All if !hits.is_empty() && hits.len() == values.len() => {
                vec![format!(
                    "{} on every joint: {}",
                    self.text,
                    hits.into_iter().map(describe).collect::<Vec<_>>().join(", ")
                )]
            }
            Joints::All => Vec::new(),
        }
    }
}

/// Runs the sweep; Ok(true) when every gate passed.
pub fn run(args: SweepArgs) -> anyhow::Result<bool> {
    let conditions = args.fail_if.iter().map(|c| Condition::parse(c)).collect::<anyhow::Result<Vec<_>>>()?;
    let text = std::fs::read(&args.file).with_context(|| format!("reading {}", args.file.display()))?;
    let request: JobRequest =
        parse_json(&text).map_err(|e| anyhow!("{}: {}", args.file.display(), e.problem))?;
    let bar = progress_bar(args.quiet);
    let rows = match &args.server {
        Some(server) => remote(server, args.token.as_deref(), &text, &bar)?,
        None => local(&request, args.workers, &bar)?,
    };
    bar.finish_and_clear();
    print!("{}", table(&rows));
    if let Some(path) = &args.csv {
        std::fs::write(path, csv(&rows)?).with_context(|| format!("writing {}", path.display()))?;
    }
    let failures: Vec<Vec<String>> =
        rows.iter().map(|r| run_failures(r, &conditions, args.allow_diverged)).collect();
    if let Some(path) = &args.junit {
        std::fs::write(path, junit(&rows, &failures))
            .with_context(|| format!("writing {}", path.display()))?;
    }
    let failed: Vec<(usize, &Vec<String>)> =
        failures.iter().enumerate().filter(|(_, f)| !f.is_empty()).collect();
    for (i, f) in &failed {
        eprintln!("FAIL run {i}{}: {}", params(&rows[*i]), f.join("; "));
    }
    if failed.is_empty() {
        eprintln!("{} runs, all gates passed", rows.len());
    } else {
        eprintln!("{} of {} runs failed the gates", failed.len(), rows.len());
    }
    Ok(failed.is_empty())
}

fn run_failures(row: &RunRow, conditions: &[Condition], allow_diverged: bool) -> Vec<String> {
    let mut out = match row.state {
        RunState::Completed => Vec::new(),
        RunState::Diverged if allow_diverged => Vec::new(),
        _ => vec![format!("run did not complete: {}", row.message.as_deref().unwrap_or("no result"))],
    };
    for c in conditions {
        out.extend(c.failures(row));
    }
    out
}

fn progress_bar(quiet: bool) -> indicatif::ProgressBar {
    use std::io::IsTerminal;
    if quiet || !std::io::stderr().is_terminal() {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(0);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} runs, {elapsed} elapsed, ETA {eta}")
            .expect("static template"),
    );
    bar
}

fn local(
    request: &JobRequest,
    workers: Option<usize>,
    bar: &indicatif::ProgressBar,
) -> anyhow::Result<Vec<RunRow>> {
    let limits = Limits::default();
    let runs = sweep::expand(request, &limits, usize::MAX).map_err(|problems| {
        anyhow!(
            "the job is invalid:\n{}",
            problems.iter().map(|p| format!("  {p}")).collect::<Vec<_>>().join("\n")
        )
    })?;
    let workers = workers.unwrap_or_else(|| std::thread::available_parallelism().map_or(2, |n| n.get()));
    // The service's own job layer, on a store in memory: the same rules, worker and pool.
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(1).enable_all().build()?;
    runtime.block_on(async move {
        let store: Arc<dyn torquelab::jobs::store::JobStore> =
            Arc::new(torquelab::store::SqliteStore::in_memory()?);
        let executor = Arc::new(torquelab::jobs::Executor::new(workers, 1));
        let jobs = Jobs::new(Arc::clone(&store), limits, None, usize::MAX);
        let config = torquelab::jobs::worker::WorkerConfig {
            lease_s: 30.0,
            chunk: 4,
            poll_s: 0.25,
            grace_period_s: 0.0,
        };
        let stats = Arc::default();
        let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
        let worker = tokio::spawn(async move {
            torquelab::jobs::worker::work(store, executor, "local", config, stats, async {
                let _ = stop_rx.await;
            })
            .await
        });
        let submission = Submission { kind: "sweep".into(), request: None, idempotency: None };
        let (job, _) = jobs
            .submit(submission, runs)
            .await
            .map_err(|e| anyhow!("the local queue refused the job: {e:?}"))?;
        bar.set_length(job.progress.total as u64);
        let job = loop {
            let Lookup::Found(now) = jobs.lookup(job.id).await? else { bail!("the local job vanished") };
            bar.set_position(now.progress.done as u64);
            if now.progress.done == now.progress.total {
                break now;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        };
        let (rows, _) = jobs.table(&job, 0, usize::MAX).await?;
        let _ = stop_tx.send(());
        let _ = worker.await;
        Ok(rows)
    })
}

fn remote(
    server: &str,
    token: Option<&str>,
    body: &[u8],
    bar: &indicatif::ProgressBar,
) -> anyhow::Result<Vec<RunRow>> {
    let client = reqwest::blocking::Client::builder().timeout(Duration::from_secs(600)).build()?;
    let base = server.trim_end_matches('/');
    let auth = |r: reqwest::blocking::RequestBuilder| match token {
        Some(t) => r.bearer_auth(t),
        None => r,
    };
    let response = auth(client.post(format!("{base}/v1/jobs")))
        .header("content-type", "application/json")
        .body(body.to_vec())
        .send()
        .with_context(|| format!("posting the job to {base}"))?;
    if response.status().as_u16() != 202 {
        bail!("the server refused the job ({}): {}", response.status(), response.text().unwrap_or_default());
    }
    let location = response
        .headers()
        .get("location")
        .and_then(|v| v.to_str().ok())
        .context("no Location header")?
        .to_string();
    loop {
        let view: serde_json::Value =
            auth(client.get(format!("{base}{location}?limit=0"))).send()?.error_for_status()?.json()?;
        let progress: torquelab::jobs::Progress = serde_json::from_value(view["progress"].clone())?;
        bar.set_length(progress.total as u64);
        bar.set_position(progress.done as u64);
        if progress.state.is_final() && progress.done == progress.total {
            if progress.state == JobState::Cancelled {
                bail!("the job was cancelled on the server");
            }
            break;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    let view: serde_json::Value =
        auth(client.get(format!("{base}{location}"))).send()?.error_for_status()?.json()?;
    Ok(serde_json::from_value(view["runs"].clone())?)
}

fn params(row: &RunRow) -> String {
    if row.parameters.is_empty() {
        return String::new();
    }
    let p: Vec<String> = row.parameters.iter().map(|p| format!("{} = {}", p.pointer, p.value)).collect();
    format!(" ({})", p.join(", "))
}

/// A fixed-width table: run, parameters, state, tail RMS error and peak torque per joint.
fn table(rows: &[RunRow]) -> String {
    let mut out = String::new();
    let pointers: Vec<&str> =
        rows.first().map(|r| r.parameters.iter().map(|p| p.pointer.as_str()).collect()).unwrap_or_default();
    let joints = rows.iter().find_map(|r| r.metrics.as_ref().map(|m| m.rms_error.len())).unwrap_or(0);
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

fn csv(rows: &[RunRow]) -> anyhow::Result<String> {
    let mut w = csv::Writer::from_writer(Vec::new());
    let pointers: Vec<String> =
        rows.first().map(|r| r.parameters.iter().map(|p| p.pointer.clone()).collect()).unwrap_or_default();
    let joints = rows.iter().find_map(|r| r.metrics.as_ref().map(|m| m.rms_error.len())).unwrap_or(0);
    let mut header: Vec<String> = vec!["run".into()];
    header.extend(pointers.iter().cloned());
    header.extend(["state".into(), "message".into()]);
    for name in torquelab::sim::Metrics::NAMES {
        header.extend((1..=joints).map(|j| format!("{name}_{j}")));
    }
    w.write_record(&header)?;
    for r in rows {
        let mut record = vec![r.index.to_string()];
        record.extend(r.parameters.iter().map(|p| p.value.to_string()));
        record.extend([r.state.as_str().to_string(), r.message.clone().unwrap_or_default()]);
        for name in torquelab::sim::Metrics::NAMES {
            let values = r.metrics.as_ref().and_then(|m| m.by_name(name)).unwrap_or_default();
            record.extend((0..joints).map(|j| values.get(j).map_or(String::new(), |v| v.to_string())));
        }
        w.write_record(&record)?;
    }
    Ok(String::from_utf8(w.into_inner()?)?)
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

fn junit(rows: &[RunRow], failures: &[Vec<String>]) -> String {
    let failed = failures.iter().filter(|f| !f.is_empty()).count();
    let mut out = format!(
        "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<testsuites>\n  <testsuite name=\"torquelab sweep\" tests=\"{}\" failures=\"{failed}\">\n",
        rows.len()
    );
    for (r, f) in rows.iter().zip(failures) {
        let name = xml_escape(&format!("run {}{}", r.index, params(r)));
        if f.is_empty() {
            let _ = writeln!(out, "    <testcase classname=\"torquelab.sweep\" name=\"{name}\"/>");
        } else {
            let message = xml_escape(&f.join("; "));
            let _ = writeln!(
                out,
                "    <testcase classname=\"torquelab.sweep\" name=\"{name}\">\n      <failure message=\"{message}\">{message}</failure>\n    </testcase>"
            );
        }
    }
    out.push_str("  </testsuite>\n</testsuites>\n");
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use torquelab::sim::Metrics;

    fn row(values: [f64; 2]) -> RunRow {
        let v = values.to_vec();
        RunRow {
            index: 3,
            parameters: vec![],
            state: RunState::Completed,
            message: None,
            metrics: Some(Metrics {
                rms_error: v.clone(),
                rms_error_tail: v.clone(),
                max_abs_error: v.clone(),
                max_abs_error_tail: v.clone(),
                iae: v.clone(),
                ise: v.clone(),
                itae: v.clone(),
                final_abs_error: v.clone(),
                settling_time: vec![None, Some(1.0)],
                rms_torque: v.clone(),
                max_abs_torque: v.clone(),
                torque_variation: v.clone(),
                control_energy: v,
            }),
        }
    }

    #[test]
    fn conditions_parse_and_apply_to_any_one_or_all_joints() {
        let r = row([0.1, 0.01]);
        let any = Condition::parse("rms_error_tail > 0.05").unwrap();
        assert_eq!(any.failures(&r).len(), 1);
        assert!(any.failures(&r)[0].contains("rms_error_tail[1] = 0.100000 > 0.05"));
        assert!(Condition::parse("rms_error_tail[2] > 0.05").unwrap().failures(&r).is_empty());
        assert_eq!(Condition::parse("rms_error_tail[1]>=0.1").unwrap().failures(&r).len(), 1);
        assert!(Condition::parse("rms_error_tail[all] > 0.05").unwrap().failures(&r).is_empty());
        assert_eq!(Condition::parse("iae[all] > 0.001").unwrap().failures(&r).len(), 1);
        assert_eq!(Condition::parse("max_abs_torque < 0.05").unwrap().failures(&r).len(), 1);
        assert!(Condition::parse("settling_time > 100").unwrap().failures(&r)[0].contains("inf"));
        for bad in [
            "rms > 1",
            "rms_error_tail",
            "rms_error_tail > x",
            "rms_error_tail[0] > 1",
            "rms_error_tail[1 > 1",
        ] {
            assert!(Condition::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn unfinished_runs_fail_unless_diverging_is_allowed() {
        let mut r = row([0.0, 0.0]);
        r.state = RunState::Diverged;
        r.message = Some("diverged at t = 1 s".into());
        assert_eq!(run_failures(&r, &[], false).len(), 1);
        assert!(run_failures(&r, &[], true).is_empty());
    }

    #[test]
    fn junit_escapes_and_counts_failures() {
        let rows = vec![row([0.1, 0.2]), row([0.0, 0.0])];
        let failures = vec![vec!["a < b & c".to_string()], vec![]];
        let xml = junit(&rows, &failures);
        assert!(xml.contains("tests=\"2\" failures=\"1\""));
        assert!(xml.contains("a &lt; b &amp; c"));
        assert_eq!(xml.matches("<testcase").count(), 2);
    }
}
