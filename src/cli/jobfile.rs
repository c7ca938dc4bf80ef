//! Running a job file, locally on the service's own job layer (a store in
//! memory, its worker and pool) or on a server: what `torquelab sweep` and
//! `torquelab tune` share. Exit codes: 2 for an invalid command line or job
//! file, 3 for infrastructure (`docs/ci.md`).

use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use torquelab::jobs::{JobInfo, Jobs, Lookup, Submission};
use torquelab::spec::Limits;
use torquelab::sweep::PlannedRun;

/// How to reach a torquelab server: the options every command that asks one shares.
#[derive(clap::Args)]
pub struct Connection {
    /// Bearer token for the server.
    #[arg(long, env = "TORQUELAB_API_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// A PEM file of CA certificates to trust for an https:// server, besides
    /// the system's (a private CA).
    #[arg(long, env = "TORQUELAB_CA_CERT")]
    pub ca_cert: Option<PathBuf>,
    /// Tries again at a server that answers 503 (after its Retry-After, at most 30 s) this many times.
    #[arg(long, default_value_t = 3)]
    pub retries: u32,
}

/// Where a job file runs, and under which limits: the options `torquelab sweep`
/// and `torquelab tune` share.
#[derive(clap::Args)]
pub struct Target {
    /// Run on this torquelab server instead of locally, e.g. http://127.0.0.1:8080.
    #[arg(long, env = "TORQUELAB_SERVER")]
    pub server: Option<String>,
    /// How the server is asked.
    #[command(flatten)]
    pub connection: Connection,
    /// Local worker threads (default: the number of cores).
    #[arg(long)]
    pub workers: Option<usize>,
    /// Most runs of a local job (the server's default limit; raise it here).
    #[arg(long, default_value_t = 20_000)]
    pub max_runs_per_job: usize,
    /// Most integration steps of a local run (the server's default limit; raise it here).
    #[arg(long, default_value_t = 5_000_000)]
    pub max_steps: u64,
    /// Show no progress at all.
    #[arg(long)]
    pub quiet: bool,
}

impl Target {
    /// The limits a local run is held to.
    pub fn limits(&self) -> Limits {
        Limits { max_steps: self.max_steps, ..Limits::default() }
    }
}

/// The exit code of a job file's verdict: 0 passed, 1 failed, else the failure's (its message printed).
pub fn exit_code(verdict: Result<bool, Failure>) -> std::process::ExitCode {
    match verdict {
        Ok(true) => std::process::ExitCode::SUCCESS,
        Ok(false) => std::process::ExitCode::FAILURE,
        Err(failure) => {
            eprintln!("error: {}", failure.message());
            std::process::ExitCode::from(failure.code())
        }
    }
}

/// What a server's refusal of a GET or DELETE of `path` means: the caller's mistake (exit 2:
/// no such job, expired, not a tune, no token) with the server's own words, or infrastructure.
fn refusal(path: &str, response: reqwest::blocking::Response) -> Failure {
    let status = response.status().as_u16();
    let problem: serde_json::Value = response.json().unwrap_or_default();
    let detail = problem["detail"].as_str().unwrap_or("").to_string();
    let path = path.split('?').next().unwrap_or(path);
    match status {
        401 => invalid("the server wants a bearer token (--token or TORQUELAB_API_TOKEN)"),
        400 | 404 | 406 | 409 | 410 | 422 => invalid(format!("{path}: {detail} ({status})")),
        _ => infrastructure(format!("reading {path}: the server answered {status}: {detail}")),
    }
}

/// Why a job file ended without a verdict.
#[derive(Debug)]
pub enum Failure {
    /// The command line or the job file is invalid (exit 2): every problem.
    Invalid(Vec<String>),
    /// The job could not be run (exit 3).
    Infrastructure(String),
}

impl Failure {
    /// The exit code.
    pub fn code(&self) -> u8 {
        match self {
            Failure::Invalid(_) => 2,
            Failure::Infrastructure(_) => 3,
        }
    }

    /// What to print.
    pub fn message(&self) -> String {
        match self {
            Failure::Invalid(problems) if problems.len() == 1 => problems[0].clone(),
            Failure::Invalid(problems) => format!(
                "{} problems:\n{}",
                problems.len(),
                problems.iter().map(|p| format!("  {p}")).collect::<Vec<_>>().join("\n")
            ),
            Failure::Infrastructure(why) => why.clone(),
        }
    }
}

pub fn invalid(problem: impl Into<String>) -> Failure {
    Failure::Invalid(vec![problem.into()])
}

pub fn infrastructure(why: impl std::fmt::Display) -> Failure {
    Failure::Infrastructure(why.to_string())
}

/// Progress on stderr: a bar on a terminal, otherwise a line every few seconds.
pub struct Progress {
    bar: Option<indicatif::ProgressBar>,
    lines: bool,
    started: Instant,
    last_line: std::cell::Cell<Instant>,
}

/// How often progress is printed off a terminal.
const PROGRESS_LINE_EVERY: Duration = Duration::from_secs(5);

impl Progress {
    pub fn new(quiet: bool) -> Self {
        let terminal = std::io::stderr().is_terminal();
        let bar = (!quiet && terminal).then(|| {
            let bar = indicatif::ProgressBar::new(0);
            bar.set_style(
                indicatif::ProgressStyle::with_template(
                    "{bar:40} {pos}/{len} runs, {elapsed} elapsed, ETA {eta} {msg}",
                )
                .expect("static template"),
            );
            bar
        });
        // The first update prints a line at once; then one every PROGRESS_LINE_EVERY.
        let long_ago = Instant::now().checked_sub(PROGRESS_LINE_EVERY).unwrap_or_else(Instant::now);
        Self {
            bar,
            lines: !quiet && !terminal,
            started: Instant::now(),
            last_line: std::cell::Cell::new(long_ago),
        }
    }

    pub fn update(&self, done: usize, total: usize) {
        if let Some(bar) = &self.bar {
            bar.set_length(total as u64);
            bar.set_position(done as u64);
        }
        let due = self.last_line.get().elapsed() >= PROGRESS_LINE_EVERY || (done == total && total > 0);
        if self.lines && due {
            self.last_line.set(Instant::now());
            eprintln!(
                "progress: {done}/{total} runs ({:.0}%), {:.0} s elapsed",
                100.0 * done as f64 / total.max(1) as f64,
                self.started.elapsed().as_secs_f64()
            );
        }
    }

    /// Shows `message` beside the bar (on a terminal) or prints it (off one, with the next line).
    pub fn note(&self, message: String) {
        if let Some(bar) = &self.bar {
            bar.set_message(message);
        } else if self.lines && self.last_line.get().elapsed() < Duration::from_millis(10) {
            eprintln!("  {message}");
        }
    }

    pub fn finish(&self) {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
    }
}

/// A job file: its bytes (as sent to a server), its request, and its name for messages;
/// every problem of a file that does not parse, each with the file's name.
pub fn read_job_file(
    path: &std::path::Path,
) -> Result<(Vec<u8>, torquelab::job::JobRequest, String), Failure> {
    let text = std::fs::read(path).map_err(|e| invalid(format!("reading {}: {e}", path.display())))?;
    let file = path.display().to_string();
    let request = torquelab::http::read_request(&text).map_err(|problems| {
        Failure::Invalid(problems.iter().map(|problem| format!("{file}: {problem}")).collect())
    })?;
    Ok((text, request, file))
}

/// Runs a job on the service's own job layer in this process, on a store in
/// memory with `workers` threads (default: the cores), showing progress; the
/// job as it ended and the rules it ran under (to read its table or report).
pub fn run_locally<T>(
    submission: Submission,
    runs: Vec<PlannedRun>,
    limits: Limits,
    workers: Option<usize>,
    progress: &Progress,
    read: impl AsyncFnOnce(&Jobs, &JobInfo) -> Result<T, Failure>,
    mut tick: impl FnMut(&Jobs, &JobInfo),
) -> Result<T, Failure> {
    let workers = workers.unwrap_or_else(|| std::thread::available_parallelism().map_or(2, |n| n.get()));
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .map_err(infrastructure)?;
    runtime.block_on(async move {
        let node = torquelab::node::Node::local(workers, limits).map_err(infrastructure)?;
        let jobs = &node.jobs;
        let (job, _) = jobs
            .submit(submission, runs)
            .await
            .map_err(|e| infrastructure(format!("the local queue refused the job: {e}")))?;
        let job = loop {
            let Lookup::Found(now) = jobs.lookup(job.id).await.map_err(infrastructure)? else {
                return Err(infrastructure("the local job vanished"));
            };
            progress.update(now.progress.done, now.progress.total);
            tick(jobs, &now);
            if now.progress.done == now.progress.total {
                break now;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        };
        let answer = read(jobs, &job).await;
        node.shutdown().await;
        answer
    })
}

/// An error and every cause under it (reqwest's own text stops at "error
/// sending request"; the cause, such as an unknown certificate issuer, is below).
fn causes(error: &dyn std::error::Error) -> String {
    let mut text = error.to_string();
    let mut source = error.source();
    while let Some(cause) = source {
        let more = cause.to_string();
        if !text.contains(&more) {
            text.push_str(": ");
            text.push_str(&more);
        }
        source = cause.source();
    }
    text
}

/// A torquelab server, asked with a bearer token if one is given, trying
/// again after its Retry-After when it answers 503.
pub struct Remote<'a> {
    client: reqwest::blocking::Client,
    base: &'a str,
    token: Option<&'a str>,
    retries: u32,
}

impl<'a> Remote<'a> {
    /// The server at `server` (http:// or https://: reqwest's rustls, verifying
    /// with the system's roots and those of `--ca-cert`), asked as `connection` says.
    pub fn new(server: &'a str, connection: &'a Connection) -> Result<Self, Failure> {
        let mut builder = reqwest::blocking::Client::builder().timeout(Duration::from_secs(600));
        if let Some(path) = &connection.ca_cert {
            let pem =
                std::fs::read(path).map_err(|e| invalid(format!("--ca-cert {}: {e}", path.display())))?;
            let certificates = reqwest::Certificate::from_pem_bundle(&pem)
                .map_err(|e| invalid(format!("--ca-cert {}: not PEM certificates: {e}", path.display())))?;
            if certificates.is_empty() {
                return Err(invalid(format!("--ca-cert {}: holds no certificate", path.display())));
            }
            builder = builder.tls_certs_merge(certificates);
        }
        let client = builder.build().map_err(infrastructure)?;
        Ok(Self {
            client,
            base: server.trim_end_matches('/'),
            token: connection.token.as_deref(),
            retries: connection.retries,
        })
    }

    fn authorised(&self, r: reqwest::blocking::RequestBuilder) -> reqwest::blocking::RequestBuilder {
        match self.token {
            Some(t) => r.bearer_auth(t),
            None => r,
        }
    }

    fn send(
        &self,
        request: &dyn Fn() -> reqwest::blocking::RequestBuilder,
        what: &str,
    ) -> Result<reqwest::blocking::Response, Failure> {
        let base = self.base;
        for attempt in 1..=self.retries + 1 {
            let response = request().send().map_err(|e| {
                infrastructure(format!("{what}: the server at {base} does not answer: {}", causes(&e)))
            })?;
            if response.status().as_u16() != 503 {
                return Ok(response);
            }
            let wait = response
                .headers()
                .get("retry-after")
                .and_then(|v| v.to_str().ok()?.parse::<u64>().ok())
                .unwrap_or(2)
                .min(30);
            if attempt == self.retries + 1 {
                let detail = response.text().unwrap_or_default();
                return Err(infrastructure(format!(
                    "{what}: the server is unavailable (503) after {attempt} tries: {detail}"
                )));
            }
            std::thread::sleep(Duration::from_secs(wait));
        }
        unreachable!("the loop returns")
    }

    /// Posts a job file; the job's path (its Location).
    pub fn submit(&self, body: &[u8]) -> Result<String, Failure> {
        let post = || {
            self.authorised(self.client.post(format!("{}/v1/jobs", self.base)))
                .header("content-type", "application/json")
                .body(body.to_vec())
        };
        let response = self.send(&post, "posting the job")?;
        match response.status().as_u16() {
            202 | 200 => {}
            400 | 413 | 415 | 422 => {
                let problem: serde_json::Value = response.json().unwrap_or_default();
                let mut problems: Vec<String> = problem["errors"]
                    .as_array()
                    .into_iter()
                    .flatten()
                    .map(|e| {
                        format!(
                            "{}: {}",
                            e["pointer"].as_str().unwrap_or(""),
                            e["detail"].as_str().unwrap_or("")
                        )
                    })
                    .collect();
                if problems.is_empty() {
                    problems
                        .push(problem["detail"].as_str().unwrap_or("the server refused the job").to_string());
                }
                return Err(Failure::Invalid(problems));
            }
            401 => return Err(invalid("the server wants a bearer token (--token or TORQUELAB_API_TOKEN)")),
            status => {
                return Err(infrastructure(format!(
                    "the server refused the job ({status}): {}",
                    response.text().unwrap_or_default()
                )));
            }
        }
        response
            .headers()
            .get("location")
            .and_then(|v| v.to_str().ok())
            .map(str::to_string)
            .ok_or_else(|| infrastructure("the server's answer has no Location header"))
    }

    /// Asks the server for `path` with `method`, accepting `accept`: the response, its status
    /// checked (a refusal as [`refusal`] says).
    fn answered(
        &self,
        method: reqwest::Method,
        path: &str,
        accept: &str,
        what: &str,
    ) -> Result<reqwest::blocking::Response, Failure> {
        let request = || {
            self.authorised(self.client.request(method.clone(), format!("{}{path}", self.base)))
                .header("accept", accept)
        };
        let response = self.send(&request, what)?;
        if !response.status().is_success() {
            return Err(refusal(path, response));
        }
        Ok(response)
    }

    /// GETs a path of the server as JSON.
    pub fn get(&self, path: &str) -> Result<serde_json::Value, Failure> {
        let response = self.answered(reqwest::Method::GET, path, "application/json", "reading the job")?;
        response.json().map_err(infrastructure)
    }

    /// GETs a path of the server as `media` (a table as Parquet, say): the response, its status checked.
    pub fn get_media(&self, path: &str, media: &str) -> Result<reqwest::blocking::Response, Failure> {
        self.answered(reqwest::Method::GET, path, media, "reading the job's table")
    }

    /// GETs a path of the server as the bytes of `media`.
    pub fn get_bytes(&self, path: &str, media: &str) -> Result<bytes::Bytes, Failure> {
        self.get_media(path, media)?.bytes().map_err(infrastructure)
    }

    /// Every run of the job at `location` (of `total` runs): its table read as Parquet, whole.
    pub fn table_rows(&self, location: &str, total: u64) -> Result<Vec<torquelab::jobs::RunRow>, Failure> {
        let table = self.get_bytes(&format!("{location}?limit={total}"), torquelab::columnar::PARQUET)?;
        let batches = torquelab::columnar::parquet_batches(table)
            .and_then(|batches| {
                batches.iter().map(torquelab::jobs::table::rows_of_batch).collect::<Result<Vec<_>, _>>()
            })
            .map_err(|e| infrastructure(format!("reading the job's table: {e}")))?;
        Ok(batches.into_iter().flatten().collect())
    }

    /// DELETEs a path of the server; its answer as JSON.
    pub fn delete(&self, path: &str) -> Result<serde_json::Value, Failure> {
        let response =
            self.answered(reqwest::Method::DELETE, path, "application/json", "cancelling the job")?;
        response.json().map_err(infrastructure)
    }

    /// Polls a job until all its runs are done, showing progress; its view (without runs).
    pub fn wait(
        &self,
        location: &str,
        progress: &Progress,
        mut tick: impl FnMut(&serde_json::Value),
    ) -> Result<serde_json::Value, Failure> {
        loop {
            let now = self.get(&format!("{location}?limit=0"))?;
            let p: torquelab::jobs::Progress =
                serde_json::from_value(now["progress"].clone()).map_err(infrastructure)?;
            progress.update(p.done, p.total);
            tick(&now);
            if p.done == p.total {
                if p.state == torquelab::jobs::JobState::Cancelled {
                    return Err(infrastructure("the job was cancelled on the server"));
                }
                return Ok(now);
            }
            std::thread::sleep(Duration::from_millis(200));
        }
    }
}
