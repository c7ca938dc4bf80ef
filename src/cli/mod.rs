//! Command-line entry points: parse arguments (clap), read files, call the
//! library, write results. Errors go to stderr with a non-zero exit code.

mod gates;
mod identify;
mod jobfile;
mod jobs;
mod league;
mod report;
mod sweep;
mod tune;
mod worker;

use std::io::{IsTerminal, Write};
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, bail};
use clap::{Parser, Subcommand, ValueEnum};

use torquelab::columnar::{self, Columnar};
use torquelab::http::read_request;
use torquelab::spec::{Limits, Problem, SimulationSpec};
use torquelab::{output, presets, sim};

#[derive(Parser)]
#[command(
    name = "torquelab",
    version,
    about = "Simulate robot manipulators under model-based tracking control"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run one simulation from a spec file or a preset and print the result.
    Run(RunArgs),
    /// List the presets, or print one preset's spec as JSON.
    Presets {
        /// Print this preset's full spec.
        name: Option<String>,
    },
    /// List the model library (published arms and their sources), or print one model as JSON.
    Models {
        /// Print this model in full (its arm, source and notes).
        name: Option<String>,
    },
    /// Start the HTTP service (REST API; OpenAPI docs and Swagger UI at /docs).
    Serve(torquelab::http::ServeConfig),
    /// Work the shared PostgreSQL job queue: claim runs, simulate them, write their results (HTTP only for health and metrics, with --listen).
    Worker(WorkerArgs),
    /// Run a sweep, Monte Carlo study or batch (locally or on --server) and gate on its metrics.
    Sweep(sweep::SweepArgs),
    /// Tune parameters over an uncertainty set (locally or on --server): CMA-ES, Sobol or random search
    Tune(tune::TuneArgs),
    /// A league: controllers against scenarios, each cell tuned with the same budget and judged on
    /// the same held-out samples (locally or on --server)
    League(league::LeagueArgs),
    /// Read the jobs stored on a server: list, show (summary), table (CSV or Parquet), best
    /// (a tune's best spec), wait, cancel.
    Jobs(jobs::JobsArgs),
    /// Exit 0 when a torquelab server answers GET /healthz (for container health checks).
    Healthcheck {
        /// The server's base URL.
        #[arg(long, env = "TORQUELAB_HEALTHCHECK_URL", default_value = "http://127.0.0.1:8080")]
        url: String,
    },
    /// Print M(q), C(q, qdot) qdot and G(q) of a model as JSON.
    Inspect(InspectArgs),
    /// Identify an arm's base parameters and joint friction from a log (CSV or Parquet) by
    /// weighted least squares, with their covariance; the identified arm drops into `robot.nominal`.
    Identify(identify::IdentifyArgs),
    /// Design an excitation trajectory for identification: a Fourier series per joint whose
    /// regressor is as well conditioned as CMA-ES finds, within position, velocity and acceleration limits.
    Excite(identify::ExciteArgs),
    /// Print a spec or job file as it is read: library arms, the actual arm given as the nominal
    /// with changes, and presets resolved, every default filled in (exit 2 when it does not read).
    Resolve {
        /// The spec or job file (a job file has a `kind`), or `-` for standard input.
        file: PathBuf,
    },
    /// Print the service's OpenAPI document.
    Openapi,
}

#[derive(clap::Args)]
#[command(
    after_help = "Exit codes: 0 the run completed; 1 an error (a file that cannot be read or written); 2 the spec \
    is invalid (every problem is listed); 4 the run diverged (its result, with the cause, is written all the same)."
)]
struct RunArgs {
    /// Spec file (JSON); `-` reads standard input.
    #[arg(conflicts_with = "preset", required_unless_present = "preset")]
    spec: Option<PathBuf>,
    /// Run a preset instead of a file.
    #[arg(long)]
    preset: Option<String>,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Json)]
    format: Format,
    /// Write the result here instead of standard output.
    #[arg(long, short)]
    output: Option<PathBuf>,
    /// Most integration steps a run may take.
    #[arg(long, default_value_t = Limits::default().max_steps)]
    max_steps: u64,
    /// Never show a progress bar.
    #[arg(long)]
    quiet: bool,
}

#[derive(clap::Args)]
struct WorkerArgs {
    /// PostgreSQL URL of the shared job queue (the one the API nodes were given).
    #[arg(long, env = "TORQUELAB_DATABASE_URL", hide_env_values = true)]
    database_url: String,
    /// Simulation threads (default: the number of cores).
    #[arg(long, env = "TORQUELAB_WORKERS")]
    workers: Option<usize>,
    /// On SIGTERM, how long held runs may continue before they are stopped and put back in the queue, seconds.
    #[arg(long, env = "TORQUELAB_GRACE_PERIOD_S", default_value_t = 30.0)]
    grace_period_s: f64,
    /// Serve /healthz, /readyz and /metrics (Prometheus) on this address; nothing else. Default: no HTTP.
    #[arg(long, env = "TORQUELAB_LISTEN")]
    listen: Option<std::net::SocketAddr>,
    /// Where studies' tables are kept (the URL the API nodes were given, `s3://BUCKET/PREFIX` or
    /// `file:///DIR` on a shared filesystem); without it this worker runs no study's shards.
    #[arg(long, env = "TORQUELAB_RESULTS_URL")]
    results_url: Option<String>,
    /// Exit (status 0) once nothing has waited or run on this worker for this long, seconds: a
    /// batch of workers (a Kubernetes Indexed Job) that ends when the queue is empty. Default:
    /// work until SIGTERM.
    #[arg(long, env = "TORQUELAB_EXIT_WHEN_IDLE_S")]
    exit_when_idle_s: Option<f64>,
    #[command(flatten)]
    claims: torquelab::http::config::ClaimArgs,
}

#[derive(clap::Args)]
struct InspectArgs {
    /// The nominal arm of this preset.
    #[arg(long, conflicts_with_all = ["arm", "urdf", "model"])]
    preset: Option<String>,
    /// A model of the library (`torquelab models` lists them).
    #[arg(long, conflicts_with_all = ["arm", "urdf"])]
    model: Option<String>,
    /// A JSON file holding an arm (`{"model": "two_link_planar" | "serial" | "urdf", ...}`).
    #[arg(long, conflicts_with = "urdf")]
    arm: Option<PathBuf>,
    /// A URDF file.
    #[arg(long)]
    urdf: Option<PathBuf>,
    /// Lock a URDF joint at a value, NAME=VALUE (repeatable), e.g. for gripper fingers.
    #[arg(long = "lock", value_parser = parse_lock)]
    locked: Vec<(String, f64)>,
    /// Joint positions, comma-separated.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true, required = true)]
    q: Vec<f64>,
    /// Joint velocities, comma-separated (default zeros).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    qdot: Vec<f64>,
}

pub(crate) fn parse_lock(s: &str) -> Result<(String, f64), String> {
    let (name, value) = s.split_once('=').ok_or("expected NAME=VALUE")?;
    Ok((name.to_string(), value.parse().map_err(|_| format!("{value:?} is not a number"))?))
}

fn inspect(args: InspectArgs) -> anyhow::Result<ExitCode> {
    use torquelab::spec::{ArmSpec, UrdfArmSpec};
    let robot = if let Some(name) = &args.preset {
        presets::find(name).ok_or_else(|| anyhow::anyhow!("no preset named {name:?}"))?.spec.robot.nominal
    } else if let Some(name) = &args.model {
        torquelab::library::find(name).ok_or_else(|| anyhow::anyhow!("no model named {name:?}"))?.arm
    } else if let Some(path) = &args.arm {
        let text = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        torquelab::document::parse_json::<ArmSpec>(&text)
            .map_err(|e| anyhow::anyhow!("{}: {}", path.display(), e.problem))?
    } else if let Some(path) = &args.urdf {
        let urdf = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        ArmSpec::Urdf(UrdfArmSpec {
            urdf,
            locked_joints: args.locked.iter().cloned().collect(),
            gravity: [0.0, 0.0, -9.81],
        })
    } else {
        bail!("give --preset, --model, --arm or --urdf");
    };
    let request = torquelab::inspect::InspectRequest {
        robot,
        q: args.q,
        qdot: if args.qdot.is_empty() { None } else { Some(args.qdot) },
    };
    // Local: the user's own machine, so no joint limit.
    match torquelab::inspect::inspect(&request, &Limits { max_joints: usize::MAX, ..Limits::default() }) {
        Ok(result) => {
            println!("{}", serde_json::to_string_pretty(&result)?);
            Ok(ExitCode::SUCCESS)
        }
        Err(problems) => Ok(print_problems(&problems)),
    }
}

#[derive(Clone, Copy, ValueEnum)]
enum Format {
    Json,
    Csv,
    /// The recorded series as an Arrow IPC stream (one row per sample).
    Arrow,
    /// The recorded series as Parquet (one row per sample).
    Parquet,
}

/// Entry point.
pub fn main() -> ExitCode {
    quiet_on_closed_pipe();
    let cli = Cli::parse();
    let outcome = match cli.command {
        Command::Run(args) => run(args),
        Command::Presets { name } => list_presets(name),
        Command::Models { name } => list_models(name),
        Command::Serve(config) => serve(config),
        Command::Worker(args) => worker(args),
        Command::Sweep(args) => Ok(jobfile::exit_code(sweep::run(args))),
        Command::Tune(args) => Ok(jobfile::exit_code(tune::run(args))),
        Command::League(args) => Ok(jobfile::exit_code(league::run(args))),
        Command::Jobs(args) => Ok(jobs::run(args)),
        Command::Healthcheck { url } => healthcheck(&url),
        Command::Inspect(args) => inspect(args),
        Command::Identify(args) => identify::run(args),
        Command::Excite(args) => identify::excite(args),
        Command::Resolve { file } => resolve(&file),
        Command::Openapi => {
            println!(
                "{}",
                serde_json::to_string_pretty(&torquelab::http::openapi()).expect("the document serialises")
            );
            Ok(ExitCode::SUCCESS)
        }
    };
    outcome.unwrap_or_else(|err| {
        if is_closed_pipe(&err) {
            return ExitCode::SUCCESS;
        }
        eprintln!("error: {err:#}");
        ExitCode::FAILURE
    })
}

/// A reader that goes away (`torquelab openapi | head -c 10`) ends the command quietly with exit
/// 0, as it does other Unix tools. Rust ignores SIGPIPE, so a write to the closed pipe fails:
/// `print!` panics with the error (this hook turns that panic into the exit, without a
/// backtrace), and a write that returns it ends in [`is_closed_pipe`].
fn quiet_on_closed_pipe() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let payload = info.payload();
        let message = payload
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| payload.downcast_ref::<&str>().copied());
        if message.is_some_and(|m| m.contains("failed printing to stdout") && m.contains("Broken pipe")) {
            std::process::exit(0);
        }
        default(info);
    }));
}

/// True when `err` is (or was caused by) a write to a pipe whose reader has gone, directly or
/// through the JSON writer.
fn is_closed_pipe(err: &anyhow::Error) -> bool {
    use std::io::ErrorKind::BrokenPipe;
    err.chain().any(|e| {
        e.downcast_ref::<std::io::Error>().is_some_and(|io| io.kind() == BrokenPipe)
            || e.downcast_ref::<serde_json::Error>().and_then(serde_json::Error::io_error_kind)
                == Some(BrokenPipe)
    })
}

/// Exit code for a spec that fails parsing or validation.
const INVALID_SPEC: u8 = 2;
/// Exit code of `torquelab run` for a run that diverged (its result is written all the same).
const DIVERGED: u8 = 4;

fn print_problems(problems: &[Problem]) -> ExitCode {
    eprintln!(
        "error: the spec is invalid ({} problem{}):",
        problems.len(),
        if problems.len() == 1 { "" } else { "s" }
    );
    for p in problems {
        eprintln!("  {p}");
    }
    ExitCode::from(INVALID_SPEC)
}

fn resolve(path: &Path) -> anyhow::Result<ExitCode> {
    let text = read_input(path)?;
    let document: serde_json::Value = match serde_json::from_str(&text) {
        Ok(document) => document,
        Err(e) => return Ok(print_problems(&[Problem::new("", e.to_string())])),
    };
    let read = if document.get("kind").is_some() {
        read_request::<torquelab::job::JobRequest>(text.as_bytes()).map(serde_json::to_value)
    } else {
        read_request::<SimulationSpec>(text.as_bytes()).map(serde_json::to_value)
    };
    match read {
        Ok(resolved) => {
            println!("{}", serde_json::to_string_pretty(&resolved?)?);
            Ok(ExitCode::SUCCESS)
        }
        Err(problems) => Ok(print_problems(&problems)),
    }
}

/// The text of a file, or of standard input for `-`.
fn read_input(path: &Path) -> anyhow::Result<String> {
    if path.as_os_str() == "-" {
        std::io::read_to_string(std::io::stdin()).context("reading standard input")
    } else {
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))
    }
}

fn load_spec(args: &RunArgs) -> anyhow::Result<Result<SimulationSpec, Vec<Problem>>> {
    if let Some(name) = &args.preset {
        return match presets::find(name) {
            Some(p) => Ok(Ok(p.spec)),
            None => bail!("no preset named {name:?}; `torquelab presets` lists them"),
        };
    }
    let path = args.spec.as_ref().expect("clap requires a spec or a preset");
    let text = read_input(path)?;
    // Compiling the document's schemas costs a run of a small spec about 50 ms and 20 MB, so a
    // spec serde reads runs at once; one it refuses is read again as the server reads it, for
    // the server's problems at the server's pointers.
    Ok(torquelab::document::parse_json(text.as_bytes()).or_else(|_| read_request(text.as_bytes())))
}

fn run(args: RunArgs) -> anyhow::Result<ExitCode> {
    if matches!(args.format, Format::Arrow | Format::Parquet)
        && args.output.is_none()
        && std::io::stdout().is_terminal()
    {
        bail!("--format arrow and parquet are binary: give --output FILE or redirect standard output");
    }
    let spec = match load_spec(&args)? {
        Ok(spec) => spec,
        Err(problems) => return Ok(print_problems(&problems)),
    };
    let limits = Limits { max_steps: args.max_steps, ..Limits::default() };
    let prepared = match sim::prepare(&spec, &limits) {
        Ok(p) => p,
        Err(problems) => return Ok(print_problems(&problems)),
    };
    let show_bar = !args.quiet && std::io::stderr().is_terminal() && spec.simulation.planned_steps() > 2e5;
    let mut bar = ProgressBar::new(show_bar);
    let result = sim::run(prepared, &mut bar);
    bar.0.finish_and_clear();
    if result.status != sim::RunStatus::Completed {
        eprintln!("warning: {}", result.message);
    }
    for w in &result.warnings {
        eprintln!("warning: {}: {}", w.pointer, w.message);
    }
    let body = Body::encode(&result, args.format)?;
    match &args.output {
        Some(path) => {
            let file = std::fs::File::create(path).with_context(|| format!("writing {}", path.display()))?;
            body.write(file, false).with_context(|| format!("writing {}", path.display()))?;
        }
        None => body.write(std::io::stdout().lock(), true)?,
    }
    Ok(if result.status == sim::RunStatus::Diverged { ExitCode::from(DIVERGED) } else { ExitCode::SUCCESS })
}

/// What `torquelab run` writes: JSON is streamed from the result through a buffer rather than
/// built whole in memory first (a 20 s run at the default recording is about 1 MB of it); the other
/// formats are encoded before the output is opened, so a failed encoding leaves no file behind.
enum Body<'a> {
    Json(&'a sim::SimulationResult),
    Text(String),
    Binary(Vec<u8>),
}

impl<'a> Body<'a> {
    fn encode(result: &'a sim::SimulationResult, format: Format) -> anyhow::Result<Self> {
        let series = |format| columnar::encode(&columnar::series_batch(result), format);
        Ok(match format {
            Format::Json => Body::Json(result),
            Format::Csv => Body::Text(output::series_csv(result)),
            Format::Arrow => Body::Binary(series(Columnar::Arrow)?),
            Format::Parquet => Body::Binary(series(Columnar::Parquet)?),
        })
    }

    /// Writes the body to `out`; text ends with a newline when `newline` (standard output).
    fn write(&self, out: impl Write, newline: bool) -> anyhow::Result<()> {
        let mut out = std::io::BufWriter::with_capacity(1 << 16, out);
        match self {
            Body::Json(result) => serde_json::to_writer(&mut out, result)?,
            Body::Text(text) => out.write_all(text.as_bytes())?,
            Body::Binary(bytes) => out.write_all(bytes)?,
        }
        if newline && !matches!(self, Body::Binary(_)) {
            out.write_all(b"\n")?;
        }
        out.flush()?;
        Ok(())
    }
}

/// A terminal progress bar over simulated time (indicatif), hidden when not wanted.
struct ProgressBar(indicatif::ProgressBar);

impl ProgressBar {
    fn new(visible: bool) -> Self {
        if !visible {
            return Self(indicatif::ProgressBar::hidden());
        }
        let bar = indicatif::ProgressBar::new(1000);
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{bar:40} {percent:>3}% simulated, {elapsed} elapsed, ETA {eta}",
            )
            .expect("static template"),
        );
        Self(bar)
    }
}

impl sim::Observer for ProgressBar {
    fn progress(&mut self, t: f64, t_end: f64) -> ControlFlow<()> {
        self.0.set_position((1000.0 * t / t_end) as u64);
        ControlFlow::Continue(())
    }
}

fn serve(config: torquelab::http::ServeConfig) -> anyhow::Result<ExitCode> {
    init_logging();
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    runtime.block_on(torquelab::http::serve(config)).context("serving")?;
    Ok(ExitCode::SUCCESS)
}

fn worker(args: WorkerArgs) -> anyhow::Result<ExitCode> {
    init_logging();
    let threads = args.workers.unwrap_or_else(|| std::thread::available_parallelism().map_or(2, |n| n.get()));
    let config = args.claims.worker(Some(args.grace_period_s));
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    let results = args.results_url.as_deref().map(torquelab::results::ResultsStore::from_url).transpose()?;
    let idle = match args.exit_when_idle_s {
        Some(s) if s.is_finite() && s >= 0.0 => Some(std::time::Duration::from_secs_f64(s)),
        Some(s) => anyhow::bail!("--exit-when-idle-s {s}: not a number of seconds"),
        None => None,
    };
    let work = worker::run(
        &args.database_url,
        threads.max(1),
        config,
        args.listen,
        results,
        worker::Stop { signal: torquelab::http::termination(), idle },
    );
    runtime.block_on(work).context("working the shared queue")?;
    Ok(ExitCode::SUCCESS)
}

fn init_logging() {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("TORQUELAB_LOG")
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,tower_http=info")),
        )
        .with_writer(std::io::stderr)
        // Colour for a terminal only: a log file or a collector gets plain text.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
}

fn healthcheck(url: &str) -> anyhow::Result<ExitCode> {
    let client = reqwest::blocking::Client::builder().timeout(std::time::Duration::from_secs(3)).build()?;
    let response = client.get(format!("{}/healthz", url.trim_end_matches('/'))).send()?;
    Ok(if response.status().is_success() { ExitCode::SUCCESS } else { ExitCode::FAILURE })
}

fn list_models(name: Option<String>) -> anyhow::Result<ExitCode> {
    match name {
        Some(name) => match torquelab::library::find(&name) {
            Some(m) => println!("{}", serde_json::to_string_pretty(&m)?),
            None => bail!("no model named {name:?}; `torquelab models` lists them"),
        },
        None => {
            for m in torquelab::library::all() {
                println!("{:<14} {:>2} joints  {}", m.name, m.home.len(), m.title);
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn list_presets(name: Option<String>) -> anyhow::Result<ExitCode> {
    match name {
        Some(name) => match presets::find(&name) {
            Some(p) => println!("{}", serde_json::to_string_pretty(&p.spec)?),
            None => bail!("no preset named {name:?}; `torquelab presets` lists them"),
        },
        None => {
            for p in presets::all() {
                println!("{:<28} {}", p.name, p.description);
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}
