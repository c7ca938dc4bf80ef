//! Identification: from a robot's log (time, joint positions and torques, velocities and
//! accelerations optional) and its kinematics, the arm's base parameters and joint friction
//! by weighted least squares, with their covariance; the identified arm as a spec arm, ready
//! for `robot.nominal`.
//!
//! The flow: [`Parameterisation`] lists the parameters the arm's format can carry (ten
//! inertial ones per link about its frame's origin, the rotor inertia for DH rows, viscous
//! and Coulomb friction); [`BaseParameters`] finds the combinations the torques depend on;
//! [`filter::prepare`] estimates what the log lacks; [`estimate::fit`] fits; the physically
//! consistent full parameters nearest the given arm's that have the fitted base values
//! ([`physical`]) become the identified arm (what no log can determine stays as near the
//! given arm as physics allows), each link checked for physical consistency.

mod arm;
pub mod base;
mod constrained;
pub mod estimate;
pub mod excite;
pub mod filter;
pub mod log;
pub mod parameters;
mod physical;
pub mod uncertainty;

use nalgebra::DVector;
use serde::{Deserialize, Serialize};

pub use base::BaseParameters;
pub use excite::{Excitation, ExciteSettings, excite};
pub use log::Log;
pub use parameters::{FrictionForm, Parameterisation};

use crate::spec::ArmSpec;

/// Where a problem with an identification's input lies.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum Place {
    /// A column of the log, by name.
    Column {
        /// Its name.
        column: String,
    },
    /// One cell of the log.
    Cell {
        /// The column's name.
        column: String,
        /// The row, from 0 (the first row after the header).
        row: usize,
    },
    /// The log as a whole.
    Log,
    /// A setting, by name.
    Setting {
        /// Its name.
        name: String,
    },
    /// The arm.
    Arm,
    /// Base parameters, by name.
    Parameters {
        /// Their names.
        names: Vec<String>,
    },
}

/// One problem with an identification's input.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Problem {
    /// Where.
    pub place: Place,
    /// What is wrong, in words.
    pub message: String,
    /// Whether it is in the held-out log (else in the log fitted, the settings or the arm).
    pub held_out: bool,
}

impl Problem {
    /// A problem with a whole column.
    pub fn column(column: &str, message: String) -> Self {
        Self { place: Place::Column { column: column.to_string() }, message, held_out: false }
    }
    /// A problem with one cell.
    pub fn cell(column: &str, row: usize, message: String) -> Self {
        Self { place: Place::Cell { column: column.to_string(), row }, message, held_out: false }
    }
    /// A problem with the log as a whole.
    pub fn log(message: String) -> Self {
        Self { place: Place::Log, message, held_out: false }
    }
    fn setting(name: &str, message: String) -> Self {
        Self { place: Place::Setting { name: name.to_string() }, message, held_out: false }
    }
    fn arm(message: String) -> Self {
        Self { place: Place::Arm, message, held_out: false }
    }
    fn parameters(names: Vec<String>, message: String) -> Self {
        Self { place: Place::Parameters { names }, message, held_out: false }
    }

    /// The same problem, found in the held-out log.
    fn in_held_out(self) -> Self {
        Self { held_out: true, ..self }
    }

    /// A JSON Pointer to where the problem lies in a request whose log is at `log` (its
    /// held-out log at `/held_out`) and whose settings and arm are at `/settings` and `/arm`:
    /// `/log/tau_3`, `/log/q_2/17`.
    pub fn pointer(&self, log: &str) -> String {
        let log = if self.held_out { "/held_out" } else { log };
        match &self.place {
            Place::Column { column } => format!("{log}/{column}"),
            Place::Cell { column, row } => format!("{log}/{column}/{row}"),
            Place::Log | Place::Parameters { .. } => log.to_string(),
            Place::Setting { name } => format!("/settings/{name}"),
            Place::Arm => "/arm".to_string(),
        }
    }
}

impl std::fmt::Display for Problem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.held_out {
            write!(f, "held-out log: ")?;
        }
        match &self.place {
            Place::Column { column } => write!(f, "column {column} {}", self.message),
            // Rows as a person counts them in a file: the header is line 1.
            Place::Cell { column, row } => {
                write!(f, "column {column}, row {row} (line {} of a CSV file) {}", row + 2, self.message)
            }
            Place::Log => write!(f, "the log {}", self.message),
            Place::Setting { name } => write!(f, "setting {name} {}", self.message),
            Place::Arm => write!(f, "the arm: {}", self.message),
            Place::Parameters { names } => {
                write!(f, "base parameters {}: {}", names.join(", "), self.message)
            }
        }
    }
}

/// How to identify.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields, default)]
pub struct Settings {
    /// Cutoff of the zero-phase low-pass filter, Hz, used only when the log lacks velocities
    /// or accelerations (they are then estimated from the filtered positions, and the torques
    /// filtered alike). Default 10 Hz.
    #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0))]
    pub cutoff_hz: f64,
    /// Where velocities are estimated, joint j's equation at a sample is left out of the fit
    /// when |qdot_j| is below this, rad/s (m/s for a prismatic joint): near rest an estimated
    /// velocity's sign, on which Coulomb friction turns, is not reliable. Not applied to
    /// logged velocities. Default 0.01.
    #[cfg_attr(feature = "openapi", schema(minimum = 0))]
    pub dead_band: f64,
}

impl Default for Settings {
    fn default() -> Self {
        Self { cutoff_hz: 10.0, dead_band: 0.01 }
    }
}

/// One base parameter's estimate.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct BaseEstimate {
    /// The combination, e.g. `Ixx_2 - Iyy_2 + 0.18 m_3`.
    pub name: String,
    /// The parameter leading it (its coefficient is 1).
    pub leader: String,
    /// The unit of the leader (every term has it).
    pub unit: String,
    /// The estimate.
    pub estimate: f64,
    /// Its standard deviation (from the covariance).
    pub std: f64,
    /// 100 std / |estimate|: large values mark parameters the log excites poorly.
    pub relative_std_percent: f64,
    /// The value the given arm has for this combination.
    pub given: f64,
}

/// A link's physical consistency: positive mass and an inertia about the centre of mass that
/// is positive definite and satisfies the triangle inequalities (equivalently, a positive
/// definite pseudo-inertia).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct LinkCheck {
    /// The joint, from 1.
    pub joint: usize,
    /// Whether the link is physical.
    pub physical: bool,
    /// Why not, when it is not.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub why: Option<String>,
}

/// A full parameter and its identified value.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct NamedValue {
    /// E.g. `mx_3`.
    pub name: String,
    /// Its value.
    pub value: f64,
    /// Its unit.
    pub unit: String,
}

/// What identification found.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Identification {
    /// The identified arm, in the given arm's format: drop it into `robot.nominal`.
    #[cfg_attr(feature = "openapi", schema(value_type = Object))]
    pub arm: ArmSpec,
    /// The base parameters with their estimates.
    pub base_parameters: Vec<BaseEstimate>,
    /// Covariance of the base parameters' estimates (in their order). It takes the regressor
    /// as exact and the torque noise as white: when velocities and accelerations were
    /// estimated from positions (`cutoff_hz` is present) their errors are not in it, and its
    /// intervals are too narrow (docs/identification.md, the worked loop).
    pub covariance: Vec<Vec<f64>>,
    /// Parameters no torque depends on (kept as the given arm has them).
    pub without_effect: Vec<String>,
    /// Parameters folded into base parameters (their split among the base parameter's terms
    /// is the given arm's).
    pub folded: Vec<String>,
    /// Every parameter of the identified arm.
    pub parameters: Vec<NamedValue>,
    /// Each joint's torque noise as the fit's residuals estimate it.
    pub noise_std: Vec<f64>,
    /// cond(W), W the stacked base regressor with its columns scaled to unit norm.
    pub condition_number: f64,
    /// Samples fitted (after any trimming).
    pub samples: usize,
    /// The filter's cutoff, Hz, when velocities or accelerations were estimated (absent: they
    /// were logged).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cutoff_hz: Option<f64>,
    /// Samples dropped at each end of the log when derivatives were estimated.
    pub trimmed: usize,
    /// RMS of the torque residual per joint on the fitted log.
    pub residual_rms: Vec<f64>,
    /// RMS of the torque residual per joint on the held-out log, when one was given.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub held_out_residual_rms: Option<Vec<f64>>,
    /// Each link's physical consistency.
    pub links: Vec<LinkCheck>,
    /// Why no physically consistent arm has the estimated base parameters, when none has: the
    /// arm is then `consistent_estimate`'s, or (when that fails too, said here) the nearest
    /// arm of any kind, and `links` says which links are not physical.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub not_physical: Option<String>,
    /// The physically consistent estimate, made when the least-squares one is not physical:
    /// the best-fitting arm whose every link has a positive definite pseudo-inertia (and
    /// drives of the right signs). `arm` and `parameters` are then this estimate's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub consistent_estimate: Option<ConsistentEstimate>,
    /// The covariance as an uncertainty block (DH arms): a correlated normal over the
    /// identified arm's link masses, rotor inertias and friction, for a tune's
    /// `uncertainty.monte_carlo.parameters` or a Monte Carlo study's `parameters`, with this
    /// `arm` as `robot.actual`. Empty for URDF arms (pointers cannot address URDF text).
    pub uncertainty: Vec<crate::sweep::RandomParameter>,
}

/// The best-fitting physically consistent arm's base parameters and fit, when the least-squares
/// estimate is not physical.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ConsistentEstimate {
    /// Its base parameters' values, in `base_parameters`' order.
    pub base_values: Vec<f64>,
    /// RMS of its torque residual per joint on the fitted log (at least the least-squares one).
    pub residual_rms: Vec<f64>,
    /// RMS of its torque residual per joint on the held-out log, when one was given.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub held_out_residual_rms: Option<Vec<f64>>,
    /// How much the weighted residual's sum of squares grew over the least-squares fit's, in
    /// units of the noise's variance (the chi-square distance of the two estimates: compare
    /// with the number of base parameters).
    pub added_squares: f64,
    /// Rounds of cutting planes the solver took (each a quadratic program solved by Clarabel).
    pub rounds: usize,
    /// Half-spaces standing for the links' pseudo-inertia LMIs at the end.
    pub cuts: usize,
}

/// Identifies `arm`'s parameters from `log` (and checks them on `held_out` when given).
pub fn identify(
    arm: &ArmSpec,
    log: &Log,
    held_out: Option<&Log>,
    settings: &Settings,
) -> Result<Identification, Vec<Problem>> {
    let model = Parameterisation::of(arm).map_err(|e| vec![Problem::arm(e)])?;
    let base = BaseParameters::of(&model).map_err(|e| vec![Problem::arm(e)])?;
    let data = filter::prepare(log, settings.cutoff_hz, settings.dead_band)?;
    let fit = estimate::fit(&model, &base, &data)?;
    let held_out = match held_out {
        Some(h) => Some(
            filter::prepare(h, settings.cutoff_hz, settings.dead_band)
                .map_err(|found| found.into_iter().map(Problem::in_held_out).collect::<Vec<_>>())?,
        ),
        None => None,
    };
    let residuals = |theta: &DVector<f64>| {
        let on_held_out = held_out.as_ref().map(|h| estimate::residual_rms(&model, &base, theta, h));
        (estimate::residual_rms(&model, &base, theta, &data), on_held_out)
    };
    let (residual_rms, held_out_residual_rms) = residuals(&fit.theta);
    let given = model.values();
    // The physically consistent arm nearest the given one with the estimate's base parameters;
    // when there is none, the best-fitting physical arm (the consistent estimate); when that
    // fails too, the nearest arm of any kind, said to be not physical link by link.
    let (full, not_physical, consistent_estimate) =
        match physical::consistent(&model, &base, &fit.theta, &given) {
            Ok(full) => (full, None, None),
            Err(why) => match constrained::estimate(&model, &base, &fit, &given) {
                Ok(found) => {
                    let base_values = base.of_values(&found.theta);
                    let (residual_rms, held_out_residual_rms) = residuals(&base_values);
                    let estimate = ConsistentEstimate {
                        base_values: base_values.as_slice().to_vec(),
                        residual_rms,
                        held_out_residual_rms,
                        added_squares: found.added_squares,
                        rounds: found.rounds,
                        cuts: found.cuts,
                    };
                    (found.theta, Some(why), Some(estimate))
                }
                Err(failed) => (base.lift(&fit.theta, &given), Some(format!("{why}; {failed}")), None),
            },
        };
    let (names, units) = (model.names(), model.units());
    let given_base = base.of_values(&given);
    let base_parameters = (0..base.count())
        .map(|i| {
            let (estimate, std) = (fit.theta[i], fit.covariance[(i, i)].sqrt());
            BaseEstimate {
                name: base.names[i].clone(),
                leader: names[base.leaders[i]].clone(),
                unit: units[base.leaders[i]].to_string(),
                estimate,
                std,
                relative_std_percent: 100.0 * std / estimate.abs(),
                given: given_base[i],
            }
        })
        .collect();
    let identified = arm::write(arm, &model, &full).map_err(|e| vec![Problem::arm(e)])?;
    let uncertainty = match &identified {
        ArmSpec::Serial(spec) => uncertainty::of(&model, &base, &fit.covariance, &full, spec),
        _ => Vec::new(),
    };
    let links = arm::checks(&model.chain_with(&full));
    let covariance = (0..base.count()).map(|i| fit.covariance.row(i).iter().copied().collect()).collect();
    let named = |which: &[usize]| which.iter().map(|&c| names[c].clone()).collect();
    Ok(Identification {
        arm: identified,
        base_parameters,
        covariance,
        without_effect: named(&base.without_effect),
        folded: named(&base.folded()),
        parameters: (0..full.len())
            .map(|c| NamedValue { name: names[c].clone(), value: full[c], unit: units[c].to_string() })
            .collect(),
        noise_std: fit.noise_std,
        condition_number: fit.condition_number,
        samples: data.t.len(),
        cutoff_hz: data.cutoff_hz,
        trimmed: data.trimmed,
        residual_rms,
        held_out_residual_rms,
        links,
        not_physical,
        consistent_estimate,
        uncertainty,
    })
}

/// A request to identify an arm from a log given as columns (`POST /v1/identify`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct IdentifyRequest {
    /// The arm the log is of (a DH table or URDF): its kinematics, and the values of every
    /// parameter the log cannot determine.
    pub arm: ArmSpec,
    /// The log, column by column: `t` (s), `q_J` and `tau_J` for every joint J from 1, and
    /// optionally `qdot_J` and `qddot_J` (otherwise estimated). Other columns are ignored.
    #[cfg_attr(feature = "openapi", schema(value_type = std::collections::BTreeMap<String, Vec<f64>>))]
    pub log: std::collections::BTreeMap<String, Vec<f64>>,
    /// A log not fitted, to check the identified model's predictions on (same columns).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[cfg_attr(feature = "openapi", schema(value_type = Option<std::collections::BTreeMap<String, Vec<f64>>>))]
    pub held_out: Option<std::collections::BTreeMap<String, Vec<f64>>>,
    /// How to identify.
    #[serde(default)]
    pub settings: Settings,
}

/// [`identify`] of a request, every problem given a JSON Pointer into it (`/arm/...`,
/// `/log/q_2/17`, `/settings/cutoff_hz`).
pub fn identify_request(
    request: &IdentifyRequest,
    limits: &crate::spec::Limits,
) -> Result<Identification, Vec<crate::spec::Problem>> {
    let problems = crate::inspect::arm_problems(&request.arm, limits, "/arm");
    if !problems.is_empty() {
        return Err(problems);
    }
    Parameterisation::of(&request.arm).map_err(|e| vec![crate::spec::Problem::new("/arm", e)])?;
    let n = request.arm.dof();
    let at = |pointer: &'static str| move |found: Vec<Problem>| pointed(found, pointer);
    let columns = |c: &std::collections::BTreeMap<String, Vec<f64>>| {
        c.iter().map(|(k, v)| (k.clone(), v.clone())).collect()
    };
    let log = Log::from_columns(columns(&request.log), n).map_err(at("/log"))?;
    let held_out =
        match &request.held_out {
            Some(h) => Some(Log::from_columns(columns(h), n).map_err(|found| {
                pointed(found.into_iter().map(Problem::in_held_out).collect(), "/held_out")
            })?),
            None => None,
        };
    identify(&request.arm, &log, held_out.as_ref(), &request.settings).map_err(at("/log"))
}

/// Problems with pointers into a request whose log is at `log`.
pub fn pointed(found: Vec<Problem>, log: &str) -> Vec<crate::spec::Problem> {
    found.into_iter().map(|p| crate::spec::Problem::new(p.pointer(log), p.to_string())).collect()
}

/// The log `arm` would give following `motion` at times `t`: `motion(t, q, qdot, qddot)`
/// fills the state, the torques are the arm's inverse dynamics there (friction included) plus
/// zero-mean normal noise of standard deviation `noise[j]` on joint j (from `seed`). For
/// synthetic checks of identification, and for designing experiments.
pub fn inverse_dynamics_log(
    arm: &ArmSpec,
    t: &[f64],
    mut motion: impl FnMut(f64, &mut [f64], &mut [f64], &mut [f64]),
    noise: &[f64],
    seed: u64,
) -> Result<Log, String> {
    use crate::model::Dynamics;
    use rand::SeedableRng;
    use rand_distr::Distribution;
    let crate::model::Arm::Serial(chain) = crate::model::Arm::from_spec(arm) else {
        return Err("only serial arms (DH or URDF) are identified".into());
    };
    let n = chain.dof();
    if noise.len() != n {
        return Err(format!("{} noise levels for {n} joints", noise.len()));
    }
    let mut data = chain.data();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let (mut q, mut qd, mut qdd, mut tau) =
        (DVector::zeros(n), DVector::zeros(n), DVector::zeros(n), DVector::zeros(n));
    let mut log = Log {
        t: t.to_vec(),
        q: vec![Vec::with_capacity(t.len()); n],
        qdot: Some(vec![Vec::with_capacity(t.len()); n]),
        qddot: Some(vec![Vec::with_capacity(t.len()); n]),
        tau: vec![Vec::with_capacity(t.len()); n],
    };
    let (qdot_log, qddot_log) = (log.qdot.as_mut().expect("set"), log.qddot.as_mut().expect("set"));
    for &time in t {
        motion(time, q.as_mut_slice(), qd.as_mut_slice(), qdd.as_mut_slice());
        chain.inverse_dynamics(&mut data, &q, &qd, &qdd, &mut tau);
        for j in 0..n {
            let e = match rand_distr::Normal::new(0.0, noise[j]) {
                Ok(d) if noise[j] > 0.0 => d.sample(&mut rng),
                _ => 0.0,
            };
            log.q[j].push(q[j]);
            qdot_log[j].push(qd[j]);
            qddot_log[j].push(qdd[j]);
            log.tau[j].push(tau[j] + e);
        }
    }
    Ok(log)
}

/// Each link's physical consistency in `chain` (as [`Identification::links`] reports it).
pub fn link_checks(chain: &crate::model::SerialChain) -> Vec<LinkCheck> {
    arm::checks(chain)
}

/// The base parameters' values of `arm` (in [`BaseParameters::of`]'s order), e.g. the truth a
/// test compares an identification with.
pub fn base_values(arm: &ArmSpec) -> Result<DVector<f64>, String> {
    let model = Parameterisation::of(arm)?;
    let base = BaseParameters::of(&model)?;
    Ok(base.of_values(&model.values()))
}

#[cfg(test)]
mod tests;
