//! `cargo xtask docs identification`: the worked loop of `examples/identify/`, run with the
//! shipped binary as a user would. A PUMA 560 "as built" (`examples/identify/truth.json`:
//! heavier links, a 1 kg tool, three times the friction) is simulated by torquelab under CTC on
//! the library's model along an optimised excitation (`torquelab excite`); the log gets torque
//! noise and 16-bit encoder quantisation, and keeps positions and torques only. `torquelab
//! identify` fits it; then CTC and CTC + fuzzy are tuned twice each: on the identified nominal
//! with the identified uncertainty, and on the library nominal with a guessed one (link masses
//! +-30%). Each tuned controller runs on the true arm along a held-out trajectory. Every number
//! of `identification.md`'s worked loop comes from this.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::Context;
use rand::SeedableRng;
use rand_distr::Distribution;
use serde_json::{Value, json};

use crate::template::fill;

const PAGE: &str = include_str!("../templates/identification.md");
const DIR: &str = "examples/identify";

/// The torque noise added to the log, N m per joint (standard deviations).
const NOISE: [f64; 6] = [0.2, 0.5, 0.2, 0.02, 0.02, 0.01];
/// Encoder counts per joint revolution.
const COUNTS: f64 = 65536.0;
/// The target: the held-out tail error on the library nominal over that on the identified one.
pub const TARGET_RATIO: f64 = 2.0;

/// Runs the loop with `binary` and writes the page under `out`.
pub fn write(binary: &Path, out: &Path, workers: Option<usize>) -> anyhow::Result<()> {
    let work = std::env::temp_dir().join(format!("torquelab-xtask-identify-{}", std::process::id()));
    std::fs::create_dir_all(&work)?;
    let run = |args: &[&str]| -> anyhow::Result<String> {
        let out = Command::new(binary).args(args).stderr(std::process::Stdio::inherit()).output()?;
        anyhow::ensure!(matches!(out.status.code(), Some(0 | 1)), "`torquelab {}` failed", args.join(" "));
        Ok(String::from_utf8(out.stdout)?)
    };
    let preset: Value = serde_json::from_str(&run(&["presets", "puma560-ctc"])?)?;
    let fuzzy: Value = serde_json::from_str(&run(&["presets", "puma560-ctc-fuzzy"])?)?;
    let library = preset["robot"]["nominal"].clone();
    let truth: Value = read(&Path::new(DIR).join("truth.json"))?;

    let excite_path = Path::new(DIR).join("excite.json");
    let excite_args = [
        "excite",
        "--arm",
        "puma560",
        "--period",
        "10",
        "--harmonics",
        "5",
        "--range",
        "1",
        "--velocity-limit",
        "1.5",
        "--acceleration-limit",
        "4",
    ];
    let design: Value =
        serde_json::from_str(&run(
            &[&excite_args[..], &["--trajectory-out", path_str(&excite_path)?]].concat()
        )?)?;
    let excite_text = format!(
        "the design's condition number is {:.2}, a plain sinusoid's under the same limits {:.2}",
        design["condition_number"].as_f64().unwrap_or(f64::NAN),
        design["sinusoid_condition_number"].as_f64().unwrap_or(f64::NAN)
    );
    let excite: Value = read(&excite_path)?;
    let held_out = held_out_trajectory(&preset["trajectory"]);

    let log = work.join("excite-log.csv");
    let held_log = work.join("held-log.csv");
    make_log(&run, &preset, &library, &truth, &excite, 30.0, &log, 1, false)?;
    make_log(&run, &preset, &library, &truth, &held_out, 20.0, &held_log, 2, false)?;
    // The same log with the simulation's velocities and accelerations in it: what the
    // estimated derivatives cost the intervals.
    let logged = work.join("excite-log-with-derivatives.csv");
    make_log(&run, &preset, &library, &truth, &excite, 30.0, &logged, 1, true)?;
    let with_derivatives: Value = serde_json::from_str(&run(&[
        "identify",
        path_str(&logged)?,
        "--arm",
        "puma560",
        "--format",
        "json",
    ])?)?;
    let identified_path = Path::new(DIR).join("identified.json");
    let identification: Value = serde_json::from_str(&run(&[
        "identify",
        path_str(&log)?,
        "--arm",
        "puma560",
        "--held-out",
        path_str(&held_log)?,
        "--arm-out",
        path_str(&identified_path)?,
        "--format",
        "json",
    ])?)?;
    let identified: Value = read(&identified_path)?;

    let guessed: Vec<Value> = (1..6)
        .map(|k| {
            let m = library["links"][k]["mass"].as_f64().unwrap_or(0.0);
            json!({"pointer": format!("/robot/actual/links/{k}/mass"),
                   "distribution": {"type": "uniform", "low": 0.7 * m, "high": 1.3 * m}})
        })
        .collect();
    let ctc = json!({"type": "ctc", "kp": vec![25.0; 6], "kv": vec![10.0; 6]});
    let mut rows = String::new();
    let mut ratios = Vec::new();
    for (family, controller) in [("CTC", ctc), ("CTC + fuzzy", fuzzy["controller"].clone())] {
        let mut tails = Vec::new();
        for (model, nominal, uncertainty) in [
            ("identified", &identified, identification["uncertainty"].clone()),
            ("library", &library, Value::Array(guessed.clone())),
        ] {
            let stem = format!("{}-{}", model, if family == "CTC" { "ctc" } else { "ctc-fuzzy" });
            let tune_path = Path::new(DIR).join(format!("tune-{stem}.json"));
            let spec = tune_spec(&preset, nominal, uncertainty, &controller, &stem);
            std::fs::write(&tune_path, serde_json::to_string_pretty(&spec)? + "\n")?;
            let best_path = work.join(format!("{stem}.best.json"));
            let mut args = vec!["tune", path_str(&tune_path)?, "--quiet", "--output", path_str(&best_path)?];
            let w = workers.map(|w| w.to_string());
            if let Some(w) = &w {
                args.extend(["--workers", w]);
            }
            run(&args)?;
            let mut best: Value = read(&best_path)?;
            best["robot"]["actual"] = truth.clone();
            best["trajectory"] = held_out.clone();
            best["initial_state"]["q"] = offsets(&held_out);
            best["simulation"]["t_end"] = json!(20.0);
            let held_path = work.join(format!("{stem}.held.json"));
            std::fs::write(&held_path, serde_json::to_string(&best)?)?;
            let result: Value = serde_json::from_str(&run(&["run", path_str(&held_path)?])?)?;
            let tail = max_of(&result["metrics"]["rms_error_tail"]);
            rows.push_str(&format!(
                "| {family} | {model} nominal, {} | {:.1} | {:.1} | {} | {tail:.3e} |\n",
                if model == "identified" { "identified uncertainty" } else { "masses +-30% (guessed)" },
                best["controller"]["kp"][0].as_f64().unwrap_or(f64::NAN),
                best["controller"]["kv"][0].as_f64().unwrap_or(f64::NAN),
                result["status"].as_str().unwrap_or("?"),
            ));
            tails.push(tail);
        }
        ratios.push((family, tails[1] / tails[0]));
    }
    let verdict = ratios
        .iter()
        .map(|(family, r)| {
            let met = if *r >= TARGET_RATIO { "met" } else { "NOT met" };
            format!("- {family}: the library nominal's held-out tail error is {r:.1} times the identified one's ({met}; target at least {TARGET_RATIO})\n")
        })
        .collect::<String>();
    let page = fill(
        PAGE,
        &[
            ("noise", list(&NOISE, 2)),
            ("counts", format!("{COUNTS}")),
            ("excite_args", excite_args.join(" ")),
            ("excite_text", excite_text),
            ("estimates", estimates(&identification, &truth)?),
            ("coverage_logged", coverage(&with_derivatives, &truth)?),
            ("fit", fit_lines(&identification)),
            ("tunes", rows),
            ("verdict", verdict),
        ],
    )?;
    let path = out.join("identification.md");
    std::fs::write(&path, page.trim_end().to_string() + "\n")
        .with_context(|| format!("writing {}", path.display()))?;
    eprintln!("wrote {}", path.display());
    let _ = std::fs::remove_dir_all(&work);
    Ok(())
}

fn read(path: &Path) -> anyhow::Result<Value> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    Ok(serde_json::from_str(&text)?)
}

fn path_str(path: &Path) -> anyhow::Result<&str> {
    path.to_str().with_context(|| format!("{} is not UTF-8", path.display()))
}

fn offsets(trajectory: &Value) -> Value {
    trajectory["joints"].as_array().map_or(json!([]), |j| j.iter().map(|j| j["offset"].clone()).collect())
}

fn max_of(v: &Value) -> f64 {
    v.as_array().map_or(f64::NAN, |a| a.iter().filter_map(Value::as_f64).fold(f64::NEG_INFINITY, f64::max))
}

fn list(v: &[f64], digits: usize) -> String {
    v.iter().map(|x| format!("{x:.digits$}")).collect::<Vec<_>>().join(", ")
}

/// The held-out trajectory: two sines per joint about the preset's offsets, of other
/// frequencies and larger amplitudes than the preset's.
fn held_out_trajectory(preset: &Value) -> Value {
    let mut held = preset.clone();
    if let Some(joints) = held["joints"].as_array_mut() {
        for (j, joint) in joints.iter_mut().enumerate() {
            let j = j as f64;
            joint["components"] = json!([
                {"amplitude": 0.5, "omega": 0.8 + 0.3 * j, "phase": 0.5 * j},
                {"amplitude": 0.2, "omega": 2.1 + 0.2 * j, "phase": 0.0}
            ]);
        }
    }
    held
}

/// Simulates the true arm under CTC on the library model along `trajectory` and writes the
/// log a robot would give: time, quantised positions and noisy torques, at 100 Hz.
#[allow(clippy::too_many_arguments)]
fn make_log(
    run: &impl Fn(&[&str]) -> anyhow::Result<String>,
    preset: &Value,
    library: &Value,
    truth: &Value,
    trajectory: &Value,
    t_end: f64,
    out: &Path,
    seed: u64,
    derivatives: bool,
) -> anyhow::Result<()> {
    let mut spec = preset.clone();
    spec["robot"] = json!({"nominal": library, "actual": truth});
    spec["disturbances"] = json!([]);
    spec["trajectory"] = trajectory.clone();
    if trajectory["type"] == "sinusoids" {
        spec["initial_state"]["q"] = offsets(trajectory);
    }
    spec["controller"] = json!({"type": "ctc", "kp": vec![100.0; 6], "kv": vec![20.0; 6]});
    spec["simulation"]["t_end"] = json!(t_end);
    spec["record"] = json!({"every": 10, "series": ["q", "qdot", "qddot", "tau"]});
    let spec_path: PathBuf = out.with_extension("spec.json");
    std::fs::write(&spec_path, serde_json::to_string(&spec)?)?;
    let csv = run(&["run", path_str(&spec_path)?, "--format", "csv"])?;
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().context("an empty CSV")?.split(',').collect();
    let column =
        |name: &str| header.iter().position(|h| *h == name).with_context(|| format!("no column {name}"));
    let t = column("t")?;
    let q: Vec<usize> = (1..=6).map(|j| column(&format!("q_{j}"))).collect::<anyhow::Result<_>>()?;
    let tau: Vec<usize> = (1..=6).map(|j| column(&format!("tau_{j}"))).collect::<anyhow::Result<_>>()?;
    let mut exact: Vec<(String, usize)> = Vec::new();
    if derivatives {
        for name in ["qdot", "qddot"] {
            for j in 1..=6 {
                let c = format!("{name}_{j}");
                exact.push((c.clone(), column(&c)?));
            }
        }
    }
    let step = std::f64::consts::TAU / COUNTS;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let noise: Vec<rand_distr::Normal<f64>> =
        NOISE.iter().map(|&s| rand_distr::Normal::new(0.0, s)).collect::<Result<_, _>>()?;
    let mut text = String::from("t");
    (1..=6).for_each(|j| text.push_str(&format!(",q_{j}")));
    (1..=6).for_each(|j| text.push_str(&format!(",tau_{j}")));
    exact.iter().for_each(|(name, _)| text.push_str(&format!(",{name}")));
    text.push('\n');
    for line in lines.filter(|l| !l.is_empty()) {
        let cells: Vec<f64> = line.split(',').map(|c| c.parse().unwrap_or(f64::NAN)).collect();
        anyhow::ensure!(
            cells.len() == header.len(),
            "a row of {} cells in the run's CSV: {line:?}",
            cells.len()
        );
        text.push_str(&format!("{}", cells[t]));
        for &c in &q {
            text.push_str(&format!(",{}", (cells[c] / step).round() * step));
        }
        for (j, &c) in tau.iter().enumerate() {
            text.push_str(&format!(",{}", cells[c] + noise[j].sample(&mut rng)));
        }
        for (_, c) in &exact {
            text.push_str(&format!(",{}", cells[*c]));
        }
        text.push('\n');
    }
    std::fs::write(out, text)?;
    Ok(())
}

/// A tune of `controller`'s gains over `uncertainty` on `nominal` (the plant drawn about it).
fn tune_spec(preset: &Value, nominal: &Value, uncertainty: Value, controller: &Value, name: &str) -> Value {
    let mut base = preset.clone();
    base["robot"] = json!({"nominal": nominal, "actual": nominal});
    base["disturbances"] = json!([]);
    base["controller"] = controller.clone();
    let mut parameters = vec![
        json!({"pointers": ["/controller/kp/*"], "low": 5, "high": 400, "scale": "log"}),
        json!({"pointers": ["/controller/kv/*"], "low": 2, "high": 80, "scale": "log"}),
    ];
    if controller["type"] != "ctc" {
        parameters
            .push(json!({"pointers": ["/controller/gamma/*"], "low": 0.5, "high": 200, "scale": "log"}));
    }
    json!({
        "kind": "tune",
        "name": name,
        "base": base,
        "parameters": parameters,
        "uncertainty": {"monte_carlo": {"samples": 8, "seed": 1, "parameters": uncertainty}},
        "objective": {"metric": "rms_error_tail", "joints": "max", "over": "p95"},
        "constraints": [{"metric": "torque_variation", "joints": "max", "over": "p95", "at_most_times_reference": 2.0}],
        "reference": {"controller": {"type": "ctc", "kp": vec![25.0; 6], "kv": vec![10.0; 6]}},
        "optimiser": {"method": "cma_es", "population": 8, "initial_step": 0.3, "budget": {"generations": 10}, "seed": 1},
        "validation": {"samples": 8, "seed": 2}
    })
}

/// For each base parameter: the truth's value, and whether it lies in the estimate's 95% interval.
fn against_truth(identification: &Value, truth: &Value) -> anyhow::Result<Vec<(f64, bool)>> {
    let arm: torquelab::spec::ArmSpec = serde_json::from_value(truth.clone())?;
    let want = torquelab::identify::base_values(&arm).map_err(|e| anyhow::anyhow!(e))?;
    let base = identification["base_parameters"].as_array().context("no base_parameters")?;
    anyhow::ensure!(
        base.len() == want.len(),
        "{} base parameters against the truth's {}",
        base.len(),
        want.len()
    );
    Ok(base
        .iter()
        .zip(want.iter())
        .map(|(b, &truth)| {
            let (estimate, std) =
                (b["estimate"].as_f64().unwrap_or(f64::NAN), b["std"].as_f64().unwrap_or(f64::NAN));
            (truth, (estimate - truth).abs() <= 1.96 * std)
        })
        .collect())
}

/// How many of the true base parameters lie within their 95% intervals, in words.
fn coverage(identification: &Value, truth: &Value) -> anyhow::Result<String> {
    let found = against_truth(identification, truth)?;
    Ok(format!("{} of {}", found.iter().filter(|(_, inside)| *inside).count(), found.len()))
}

/// The base parameters' estimates with their 95% intervals against the truth's values.
fn estimates(identification: &Value, truth: &Value) -> anyhow::Result<String> {
    let found = against_truth(identification, truth)?;
    let base = identification["base_parameters"].as_array().context("no base_parameters")?;
    let consistent = identification["consistent_estimate"]["base_values"].as_array();
    let mut s = String::from(
        "| base parameter | truth | estimate +- 1.96 std | inside | consistent estimate | library |\n|---|---|---|---|---|---|\n",
    );
    for (i, (b, (truth, inside))) in base.iter().zip(&found).enumerate() {
        let c = consistent.and_then(|c| c[i].as_f64()).map_or("-".into(), |c| format!("{c:.4e}"));
        s.push_str(&format!(
            "| `{}` | {truth:.4e} | {:.4e} +- {:.2e} | {} | {c} | {:.4e} |\n",
            b["name"].as_str().unwrap_or("?"),
            b["estimate"].as_f64().unwrap_or(f64::NAN),
            1.96 * b["std"].as_f64().unwrap_or(f64::NAN),
            if *inside { "yes" } else { "no" },
            b["given"].as_f64().unwrap_or(f64::NAN)
        ));
    }
    s.push_str(&format!(
        "\n{} true values lie inside their 95% interval.\n",
        coverage(identification, truth)?
    ));
    Ok(s)
}

fn fit_lines(id: &Value) -> String {
    let numbers = |v: &Value| {
        v.as_array()
            .map(|a| {
                a.iter()
                    .map(|x| format!("{:.3}", x.as_f64().unwrap_or(f64::NAN)))
                    .collect::<Vec<_>>()
                    .join(", ")
            })
            .unwrap_or_else(|| "-".into())
    };
    let mut s = format!(
        "- condition number (unit columns): {:.2}; samples fitted: {} (derivatives estimated at a {} Hz cutoff)\n",
        id["condition_number"].as_f64().unwrap_or(f64::NAN),
        id["samples"],
        id["cutoff_hz"]
    );
    s.push_str(&format!("- estimated torque noise per joint (N m): {}\n", numbers(&id["noise_std"])));
    s.push_str(&format!("- residual RMS on the log (N m): {}\n", numbers(&id["residual_rms"])));
    s.push_str(&format!(
        "- residual RMS on the held-out log (N m): {}\n",
        numbers(&id["held_out_residual_rms"])
    ));
    match id.get("consistent_estimate") {
        Some(c) => s.push_str(&format!(
            "- least squares is not physical; the consistent estimate (the arm written) adds {:.2} to the weighted squares and has held-out residual RMS {}\n",
            c["added_squares"].as_f64().unwrap_or(f64::NAN),
            numbers(&c["held_out_residual_rms"])
        )),
        None => s.push_str("- the least-squares estimate is physical\n"),
    }
    s
}
