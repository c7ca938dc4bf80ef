//! `torquelab identify LOG --arm ARM`: base parameters and friction from a log file;
//! `torquelab excite --arm ARM`: a Fourier trajectory that excites them.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use clap::{Args, ValueEnum};

use torquelab::identify::{self, ExciteSettings, Identification, Log, Settings};
use torquelab::spec::{ArmSpec, Limits, Problem, UrdfArmSpec};

#[derive(Args)]
pub struct IdentifyArgs {
    /// The log: CSV with a header row (`t`, `q_J` and `tau_J` for each joint J from 1, and
    /// optionally `qdot_J` and `qddot_J`; a run's `--format csv` output is one) or Parquet.
    log: PathBuf,
    /// The arm the log is of: a library model's name (`torquelab models`), a URDF file, or a JSON
    /// file holding an arm. Its values stand for what the log cannot determine.
    #[arg(long)]
    arm: String,
    /// Lock a URDF joint at a value, NAME=VALUE (repeatable), e.g. for gripper fingers.
    #[arg(long = "lock", value_parser = super::parse_lock)]
    locked: Vec<(String, f64)>,
    /// A log not fitted, to check the identified model's torque predictions on.
    #[arg(long)]
    held_out: Option<PathBuf>,
    /// Cutoff of the zero-phase low-pass filter, Hz, used when the log lacks velocities or
    /// accelerations.
    #[arg(long, default_value_t = Settings::default().cutoff_hz)]
    cutoff_hz: f64,
    /// Where velocities are estimated, a joint's equations with |qdot| below this (rad/s) are
    /// left out (Coulomb friction turns on the sign of a velocity near zero).
    #[arg(long, default_value_t = Settings::default().dead_band)]
    dead_band: f64,
    /// Also write the identified arm (JSON, ready for `robot.nominal`) to this file.
    #[arg(long)]
    arm_out: Option<PathBuf>,
    /// Output: a table for people, or the whole identification as JSON.
    #[arg(long, value_enum, default_value = "table")]
    format: IdentifyFormat,
}

#[derive(Clone, Copy, ValueEnum)]
enum IdentifyFormat {
    Table,
    Json,
}

/// The arm an `--arm` argument names: a file when one is there, else a library model.
pub fn resolve_arm(arg: &str, locked: &[(String, f64)]) -> anyhow::Result<ArmSpec> {
    let path = Path::new(arg);
    if path.is_file() {
        let text = std::fs::read_to_string(path).with_context(|| format!("reading {arg}"))?;
        if text.trim_start().starts_with('<') {
            return Ok(ArmSpec::Urdf(UrdfArmSpec {
                urdf: text,
                locked_joints: locked.iter().cloned().collect(),
                gravity: [0.0, 0.0, -9.81],
            }));
        }
        return torquelab::document::parse_json::<ArmSpec>(text.as_bytes())
            .map_err(|e| anyhow::anyhow!("{arg}: {}", e.problem));
    }
    match torquelab::library::find(arg) {
        Some(model) => Ok(model.arm),
        None => {
            let names: Vec<&str> = torquelab::library::all().iter().map(|m| m.name).collect();
            anyhow::bail!("--arm {arg:?} is neither a file nor a library model ({})", names.join(", "))
        }
    }
}

/// The arm `--arm` names, validated as a nominal arm (locally: no joint limit), or the exit
/// of its refusal.
fn checked_arm(arg: &str, locked: &[(String, f64)]) -> anyhow::Result<Result<ArmSpec, ExitCode>> {
    let arm = resolve_arm(arg, locked)?;
    let limits = Limits { max_joints: usize::MAX, ..Limits::default() };
    let problems = torquelab::inspect::arm_problems(&arm, &limits, "/arm");
    Ok(if problems.is_empty() { Ok(arm) } else { Err(refused("the arm", &problems)) })
}

fn read_log(path: &Path, joints: usize) -> anyhow::Result<Result<Log, Vec<identify::Problem>>> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    Ok(torquelab::logs::read(&bytes).and_then(|columns| Log::from_columns(columns, joints)))
}

pub fn run(args: IdentifyArgs) -> anyhow::Result<ExitCode> {
    let arm = match checked_arm(&args.arm, &args.locked)? {
        Ok(arm) => arm,
        Err(code) => return Ok(code),
    };
    let n = arm.dof();
    let log = match read_log(&args.log, n)? {
        Ok(log) => log,
        Err(found) => return Ok(refused(&args.log.display().to_string(), &as_problems(found))),
    };
    let held_out = match &args.held_out {
        Some(path) => match read_log(path, n)? {
            Ok(log) => Some(log),
            Err(found) => return Ok(refused(&path.display().to_string(), &as_problems(found))),
        },
        None => None,
    };
    let settings = Settings { cutoff_hz: args.cutoff_hz, dead_band: args.dead_band };
    let id = match identify::identify(&arm, &log, held_out.as_ref(), &settings) {
        Ok(id) => id,
        Err(found) => return Ok(refused(&args.log.display().to_string(), &as_problems(found))),
    };
    if let Some(path) = &args.arm_out {
        let text = serde_json::to_string_pretty(&id.arm)?;
        std::fs::write(path, text + "\n").with_context(|| format!("writing {}", path.display()))?;
    }
    let mut out = std::io::stdout().lock();
    match args.format {
        IdentifyFormat::Json => {
            serde_json::to_writer_pretty(&mut out, &id)?;
            std::io::Write::write_all(&mut out, b"\n")?;
        }
        IdentifyFormat::Table => std::io::Write::write_all(&mut out, table(&id).as_bytes())?,
    }
    Ok(ExitCode::SUCCESS)
}

/// Problems of the log as the CLI prints them: the message says where (column, row, line).
fn as_problems(found: Vec<identify::Problem>) -> Vec<Problem> {
    found.into_iter().map(|p| Problem::new(p.pointer("/log"), p.to_string())).collect()
}

fn refused(what: &str, problems: &[Problem]) -> ExitCode {
    eprintln!(
        "error: {what} cannot be identified from ({} problem{}):",
        problems.len(),
        if problems.len() == 1 { "" } else { "s" }
    );
    for p in problems {
        // A log's problems say where in their words; a setting's or an arm's by pointer.
        if p.pointer.is_empty() || p.pointer.starts_with("/log") || p.pointer.starts_with("/held_out") {
            eprintln!("  {}", p.message);
        } else {
            eprintln!("  {p}");
        }
    }
    ExitCode::from(super::INVALID_SPEC)
}

/// The identification for people: each base parameter with its standard deviation, then the
/// fit's figures.
fn table(id: &Identification) -> String {
    let mut s = String::new();
    let width = id.base_parameters.iter().map(|b| b.name.len()).max().unwrap_or(10).min(60);
    s.push_str(&format!(
        "{:<width$}  {:>14}  {:>12}  {:>8}  {:>14}  unit\n",
        "base parameter", "estimate", "std", "std %", "given"
    ));
    for b in &id.base_parameters {
        s.push_str(&format!(
            "{:<width$}  {:>14.6e}  {:>12.3e}  {:>8.2}  {:>14.6e}  {}\n",
            b.name, b.estimate, b.std, b.relative_std_percent, b.given, b.unit
        ));
    }
    let list = |v: &[f64]| v.iter().map(|x| format!("{x:.3e}")).collect::<Vec<_>>().join(", ");
    s.push_str(&format!("\ncondition number (unit columns): {:.3e}\n", id.condition_number));
    s.push_str(&format!("samples fitted: {}", id.samples));
    if let Some(fc) = id.cutoff_hz {
        s.push_str(&format!(
            " (velocities and accelerations estimated, cutoff {fc} Hz, {} dropped at each end)",
            id.trimmed
        ));
    }
    s.push_str(&format!("\ntorque noise per joint (N m): {}\n", list(&id.noise_std)));
    s.push_str(&format!("residual RMS per joint (N m): {}\n", list(&id.residual_rms)));
    if let Some(h) = &id.held_out_residual_rms {
        s.push_str(&format!("held-out residual RMS per joint (N m): {}\n", list(h)));
    }
    if !id.without_effect.is_empty() {
        s.push_str(&format!(
            "without effect on any torque (kept as given): {}\n",
            id.without_effect.join(", ")
        ));
    }
    if let Some(why) = &id.not_physical {
        s.push_str(&format!("least squares: {why}\n"));
    }
    if let Some(c) = &id.consistent_estimate {
        s.push_str(&format!(
            "physically consistent estimate (the arm written): weighted squares {:.3} above least \
             squares' (chi-square, {} base parameters), {} rounds of cutting planes\n",
            c.added_squares,
            c.base_values.len(),
            c.rounds
        ));
        s.push_str(&format!("  residual RMS per joint (N m): {}\n", list(&c.residual_rms)));
        if let Some(h) = &c.held_out_residual_rms {
            s.push_str(&format!("  held-out residual RMS per joint (N m): {}\n", list(h)));
        }
    }
    for l in id.links.iter().filter(|l| !l.physical) {
        s.push_str(&format!("link {} is not physical: {}\n", l.joint, l.why.as_deref().unwrap_or("")));
    }
    s
}

#[derive(Args)]
pub struct ExciteArgs {
    /// The arm: a library model's name, a URDF file, or a JSON file holding an arm.
    #[arg(long)]
    arm: String,
    /// Lock a URDF joint at a value, NAME=VALUE (repeatable).
    #[arg(long = "lock", value_parser = super::parse_lock)]
    locked: Vec<(String, f64)>,
    /// The period, s.
    #[arg(long, default_value_t = ExciteSettings::default().period)]
    period: f64,
    /// Harmonics per joint.
    #[arg(long, default_value_t = ExciteSettings::default().harmonics)]
    harmonics: usize,
    /// Samples of the period the condition number is computed on.
    #[arg(long, default_value_t = ExciteSettings::default().samples)]
    samples: usize,
    /// Each joint's centre, comma-separated (default: a library model's home pose, else zeros).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    centre: Vec<f64>,
    /// Largest excursion from the centre, rad (or m), every joint.
    #[arg(long, default_value_t = ExciteSettings::default().range)]
    range: f64,
    /// Largest |qdot|, rad/s, every joint.
    #[arg(long, default_value_t = ExciteSettings::default().velocity_limit)]
    velocity_limit: f64,
    /// Largest |qddot|, rad/s^2, every joint.
    #[arg(long, default_value_t = ExciteSettings::default().acceleration_limit)]
    acceleration_limit: f64,
    /// CMA-ES generations.
    #[arg(long, default_value_t = ExciteSettings::default().generations)]
    generations: usize,
    /// Seed of the search.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Also write the trajectory alone (JSON, for a spec's `trajectory`) to this file.
    #[arg(long)]
    trajectory_out: Option<PathBuf>,
}

/// `torquelab excite`: a Fourier excitation trajectory for identification.
pub fn excite(args: ExciteArgs) -> anyhow::Result<ExitCode> {
    let arm = match checked_arm(&args.arm, &args.locked)? {
        Ok(arm) => arm,
        Err(code) => return Ok(code),
    };
    let home = torquelab::library::find(&args.arm).map(|m| m.home);
    let centre = if args.centre.is_empty() { home } else { Some(args.centre) };
    let settings = ExciteSettings {
        period: args.period,
        harmonics: args.harmonics,
        samples: args.samples,
        centre,
        range: args.range,
        velocity_limit: args.velocity_limit,
        acceleration_limit: args.acceleration_limit,
        generations: args.generations,
        seed: args.seed,
    };
    let design = match identify::excite(&arm, &settings) {
        Ok(d) => d,
        Err(problems) => return Ok(refused("the excitation", &problems)),
    };
    if let Some(path) = &args.trajectory_out {
        let text = serde_json::to_string_pretty(&design.trajectory)?;
        std::fs::write(path, text + "\n").with_context(|| format!("writing {}", path.display()))?;
    }
    let mut out = std::io::stdout().lock();
    serde_json::to_writer_pretty(&mut out, &design)?;
    std::io::Write::write_all(&mut out, b"\n")?;
    Ok(ExitCode::SUCCESS)
}
