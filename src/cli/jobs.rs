//! `torquelab jobs`: the jobs stored on a server, read from the command line, so nobody
//! runs a study again or reaches for curl to read one. `list`, `show` (the summary; a tune's
//! tuned values and scores; a league's tables), `table` (every run, as CSV or Parquet),
//! `best` (a tune's best spec), `wait` (until the job ends) and `cancel`.
//!
//! Exit codes: 0 done; 1 `wait` saw the job end failed or cancelled, or `best` found no
//! feasible candidate; 2 the command line is invalid or the server refused it (no such job,
//! expired, not a tune, no token); 3 infrastructure; 124 `wait` reached its `--timeout`.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant, SystemTime};

use torquelab::columnar;
use torquelab::jobs::{JobState, Progress as JobProgress, Summary};

use super::jobfile::{Connection, Failure, Progress, Remote, infrastructure, invalid};
use super::{league, report, tune};

/// `torquelab jobs` arguments.
#[derive(clap::Args)]
#[command(
    after_help = "Exit codes: 0 done; 1 `wait`: the job ended failed or cancelled, `best`: no feasible \
    candidate; 2 the command line is invalid or the server refused it (no such job, expired, not a tune, no \
    token); 3 infrastructure (server unreachable or unavailable); 124 `wait` reached its --timeout."
)]
pub struct JobsArgs {
    #[command(subcommand)]
    command: JobsCommand,
    /// The torquelab server, e.g. http://127.0.0.1:8080.
    #[arg(long, env = "TORQUELAB_SERVER", global = true)]
    server: Option<String>,
    #[command(flatten)]
    connection: Connection,
}

#[derive(clap::Subcommand)]
enum JobsCommand {
    /// The jobs, newest first: id, kind, state, runs done, submitted, name.
    List {
        /// Only jobs with this label: `key=value`, or `key` for any value.
        #[arg(long)]
        label: Option<String>,
        /// Jobs to show.
        #[arg(long, default_value_t = 20)]
        limit: usize,
        /// Jobs to skip.
        #[arg(long, default_value_t = 0)]
        offset: usize,
        /// Print the server's JSON instead of the table.
        #[arg(long)]
        json: bool,
    },
    /// One job: state, progress, cost, and its summary (a sweep's statistics per metric, a
    /// tune's tuned values, scores and history, a league's tables and standings).
    Show {
        /// The job's id.
        id: String,
        /// Print the server's JSON (without the run table) instead.
        #[arg(long)]
        json: bool,
    },
    /// Every run of a job (parameters, state, metrics per joint), read whole as Parquet.
    Table {
        /// The job's id.
        id: String,
        /// csv or parquet.
        #[arg(long, value_enum, default_value_t = TableFormat::Csv)]
        format: TableFormat,
        /// Write it here instead of standard output.
        #[arg(long)]
        output: Option<PathBuf>,
    },
    /// A tune's best spec (the base with the incumbent's values), ready for `torquelab run`.
    Best {
        /// The tune's id.
        id: String,
        /// Write it here instead of standard output.
        #[arg(long)]
        output: Option<PathBuf>,
    },
    /// Wait until the job ends, showing progress; exit 0 if it completed.
    Wait {
        /// The job's id.
        id: String,
        /// Give up after this many seconds (exit 124).
        #[arg(long)]
        timeout: Option<f64>,
        /// Show no progress.
        #[arg(long)]
        quiet: bool,
    },
    /// Cancel a job: queued runs are skipped, running ones stop at their next step.
    Cancel {
        /// The job's id.
        id: String,
    },
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum TableFormat {
    Csv,
    Parquet,
}

/// The exit code `wait` gives when its timeout passes first (as timeout(1) does).
const TIMED_OUT: u8 = 124;

/// Runs a `jobs` command; its exit code.
pub fn run(args: JobsArgs) -> ExitCode {
    match command(args) {
        Ok(code) => ExitCode::from(code),
        Err(failure) => {
            eprintln!("error: {}", failure.message());
            ExitCode::from(failure.code())
        }
    }
}

fn command(args: JobsArgs) -> Result<u8, Failure> {
    let server =
        args.server.as_deref().ok_or_else(|| invalid("which server? --server URL or TORQUELAB_SERVER"))?;
    let remote = Remote::new(server, &args.connection)?;
    match args.command {
        JobsCommand::List { label, limit, offset, json } => list(&remote, label, limit, offset, json),
        JobsCommand::Show { id, json } => show(&remote, &job_path(&id)?, json),
        JobsCommand::Table { id, format, output } => table(&remote, &job_path(&id)?, format, output),
        JobsCommand::Best { id, output } => best(&remote, &job_path(&id)?, output),
        JobsCommand::Wait { id, timeout, quiet } => wait(&remote, &job_path(&id)?, timeout, quiet),
        JobsCommand::Cancel { id } => {
            let answer = remote.delete(&job_path(&id)?)?;
            let progress: JobProgress = progress_of(&answer)?;
            println!("{id}: {} ({} of {} runs done)", progress.state.as_str(), progress.done, progress.total);
            Ok(0)
        }
    }
}

/// `/v1/jobs/{id}`, the id checked to be one.
fn job_path(id: &str) -> Result<String, Failure> {
    let id = uuid::Uuid::parse_str(id).map_err(|e| invalid(format!("{id:?} is no job id: {e}")))?;
    Ok(format!("/v1/jobs/{id}"))
}

fn progress_of(view: &serde_json::Value) -> Result<JobProgress, Failure> {
    serde_json::from_value(view["progress"].clone())
        .map_err(|e| infrastructure(format!("the server's job has no progress: {e}")))
}

/// Where the output goes: the file, or standard output.
fn write_out(output: &Option<PathBuf>, body: &[u8]) -> Result<(), Failure> {
    match output {
        Some(path) => {
            std::fs::write(path, body).map_err(|e| infrastructure(format!("writing {}: {e}", path.display())))
        }
        None => std::io::stdout().lock().write_all(body).map_err(infrastructure),
    }
}

/// A submission time as RFC 3339 in UTC, to the second.
fn submitted(created_at: f64) -> String {
    let at = SystemTime::UNIX_EPOCH + Duration::from_secs_f64(created_at.max(0.0));
    humantime::format_rfc3339_seconds(at).to_string()
}

fn list(
    remote: &Remote,
    label: Option<String>,
    limit: usize,
    offset: usize,
    json: bool,
) -> Result<u8, Failure> {
    let mut query = url::form_urlencoded::Serializer::new(String::new());
    query.append_pair("limit", &limit.to_string()).append_pair("offset", &offset.to_string());
    if let Some(label) = &label {
        query.append_pair("label", label);
    }
    let page = remote.get(&format!("/v1/jobs?{}", query.finish()))?;
    if json {
        println!("{}", serde_json::to_string_pretty(&page).expect("JSON values serialise"));
        return Ok(0);
    }
    println!("{:<36} {:<12} {:<10} {:>17} {:<20}  name", "id", "kind", "state", "runs done", "submitted");
    let items = page["items"].as_array().cloned().unwrap_or_default();
    for item in &items {
        let progress = progress_of(item)?;
        println!(
            "{:<36} {:<12} {:<10} {:>17} {:<20}  {}",
            item["id"].as_str().unwrap_or("?"),
            item["kind"].as_str().unwrap_or("?"),
            progress.state.as_str(),
            format!("{}/{}", progress.done, progress.total),
            submitted(item["created_at"].as_f64().unwrap_or(0.0)),
            item["name"].as_str().unwrap_or("")
        );
    }
    let total = page["total"].as_u64().unwrap_or(0);
    eprintln!("{} of {total} jobs (from {offset}; --offset and --limit page)", items.len());
    Ok(0)
}

fn show(remote: &Remote, path: &str, json: bool) -> Result<u8, Failure> {
    let view = remote.get(&format!("{path}?limit=0"))?;
    if json {
        println!("{}", serde_json::to_string_pretty(&view).expect("JSON values serialise"));
        return Ok(0);
    }
    let progress = progress_of(&view)?;
    let kind = view["kind"].as_str().unwrap_or("?");
    println!(
        "job {} ({kind}{})",
        view["id"].as_str().unwrap_or("?"),
        match view["name"].as_str() {
            Some(name) => format!(", {name}"),
            None => String::new(),
        }
    );
    println!("state: {}, {} of {} runs done", progress.state.as_str(), progress.done, progress.total);
    println!("submitted: {}", submitted(view["created_at"].as_f64().unwrap_or(0.0)));
    let used = view["used_cpu_s"].as_f64().unwrap_or(0.0);
    match view["estimated_cpu_s"].as_f64() {
        Some(estimate) => println!("CPU: {used:.3} s used of {estimate:.3} s estimated"),
        None => println!("CPU: {used:.3} s used"),
    }
    if let Some(labels) = view["labels"].as_object().filter(|l| !l.is_empty()) {
        let labels: Vec<String> =
            labels.iter().map(|(k, v)| format!("{k}={}", v.as_str().unwrap_or(""))).collect();
        println!("labels: {}", labels.join(", "));
    }
    println!();
    if !view["tune"].is_null() {
        let report = serde_json::from_value(view["tune"].clone()).map_err(infrastructure)?;
        print!("{}", tune::describe_report(&report));
    } else if !view["league"].is_null() {
        let report = serde_json::from_value(view["league"].clone()).map_err(infrastructure)?;
        print!("{}", league::tables(&report));
    } else {
        let summary: Summary = serde_json::from_value(view["summary"].clone()).map_err(infrastructure)?;
        println!("summary over {} completed and {} diverged runs:", summary.completed, summary.diverged);
        print!("{}", report::summary_lines_table(&[], &summary, &report::summary_metrics([])));
        if let Some(error) = summary.quantile_relative_error {
            println!("(median and p95 from merged sketches, within {}% of the exact values)", error * 100.0);
        }
    }
    Ok(0)
}

fn table(remote: &Remote, path: &str, format: TableFormat, output: Option<PathBuf>) -> Result<u8, Failure> {
    let total = progress_of(&remote.get(&format!("{path}?limit=0"))?)?.total;
    match format {
        TableFormat::Parquet => {
            let mut response = remote.get_media(&format!("{path}?limit={total}"), columnar::PARQUET)?;
            match &output {
                Some(file) => {
                    let mut out = std::fs::File::create(file)
                        .map_err(|e| infrastructure(format!("writing {}: {e}", file.display())))?;
                    response.copy_to(&mut out)
                }
                None => response.copy_to(&mut std::io::stdout().lock()),
            }
            .map_err(|e| infrastructure(format!("reading the job's table: {e}")))?;
        }
        TableFormat::Csv => {
            let rows = remote.table_rows(path, total as u64)?;
            write_out(&output, report::csv(&rows).map_err(infrastructure)?.as_bytes())?;
        }
    }
    Ok(0)
}

fn best(remote: &Remote, path: &str, output: Option<PathBuf>) -> Result<u8, Failure> {
    let view = remote.get(&format!("{path}?limit=0"))?;
    let feasible = view["tune"]["incumbent"]["feasible"].as_bool() == Some(true);
    if !view["tune"].is_null() && !feasible {
        eprintln!("the tune has no feasible candidate (yet): no best spec");
        return Ok(1);
    }
    let spec = remote.get(&format!("{path}/best"))?;
    let mut json = serde_json::to_string_pretty(&spec).expect("JSON values serialise");
    json.push('\n');
    write_out(&output, json.as_bytes())?;
    Ok(0)
}

fn wait(remote: &Remote, path: &str, timeout: Option<f64>, quiet: bool) -> Result<u8, Failure> {
    let deadline = match timeout {
        Some(t) if t.is_finite() && t >= 0.0 => Some(Instant::now() + Duration::from_secs_f64(t)),
        Some(t) => return Err(invalid(format!("--timeout {t}: not a number of seconds"))),
        None => None,
    };
    let progress = Progress::new(quiet);
    loop {
        let now = progress_of(&remote.get(&format!("{path}?limit=0"))?)?;
        progress.update(now.done, now.total);
        if now.state.is_final() {
            progress.finish();
            eprintln!("{}: {} of {} runs done", now.state.as_str(), now.done, now.total);
            return Ok(if now.state == JobState::Completed { 0 } else { 1 });
        }
        if deadline.is_some_and(|d| Instant::now() >= d) {
            progress.finish();
            eprintln!(
                "still {} after --timeout: {} of {} runs done",
                now.state.as_str(),
                now.done,
                now.total
            );
            return Ok(TIMED_OUT);
        }
        std::thread::sleep(Duration::from_millis(250));
    }
}
