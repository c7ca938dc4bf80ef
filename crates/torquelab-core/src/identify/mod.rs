//! Identification: from a robot's log (time, joint positions and torques, velocities and
//! accelerations optional) and its kinematics, the arm's base parameters and joint friction
//! by weighted least squares, with their covariance; the identified arm as a spec arm, ready
//! for `robot.nominal`.
//!
//! The flow: [`Parameterisation`] lists the parameters the arm's format can carry (ten
//! inertial ones per link about its frame's origin, the rotor inertia for DH rows, viscous
//! and Coulomb friction); [`BaseParameters`] finds the combinations the torques depend on;
//! [`filter::prepare`] estimates what the log lacks; [`estimate::fit`] fits; the full
//! parameters closest to the given arm's that have the fitted base values become the
//! identified arm (what no log can determine stays as the given arm has it), each link
//! checked for physical consistency.

mod arm;
pub mod base;
pub mod estimate;
pub mod filter;
pub mod log;
pub mod parameters;

use nalgebra::DVector;
use serde::{Deserialize, Serialize};

pub use base::BaseParameters;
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
}

impl Problem {
    fn column(column: &str, message: String) -> Self {
        Self { place: Place::Column { column: column.to_string() }, message }
    }
    fn cell(column: &str, row: usize, message: String) -> Self {
        Self { place: Place::Cell { column: column.to_string(), row }, message }
    }
    fn log(message: String) -> Self {
        Self { place: Place::Log, message }
    }
    fn setting(name: &str, message: String) -> Self {
        Self { place: Place::Setting { name: name.to_string() }, message }
    }
    fn arm(message: String) -> Self {
        Self { place: Place::Arm, message }
    }
    fn parameters(names: Vec<String>, message: String) -> Self {
        Self { place: Place::Parameters { names }, message }
    }

    /// A JSON Pointer to where the problem lies in a request whose log is at `log` and whose
    /// settings and arm are at `/settings` and `/arm`: `/log/tau_3`, `/log/q_2/17`.
    pub fn pointer(&self, log: &str) -> String {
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
    /// Covariance of the base parameters' estimates (in their order).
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
    let residual_rms = estimate::residual_rms(&model, &base, &fit.theta, &data);
    let held_out_residual_rms = match held_out {
        Some(h) => {
            let prepared = filter::prepare(h, settings.cutoff_hz, settings.dead_band)?;
            Some(estimate::residual_rms(&model, &base, &fit.theta, &prepared))
        }
        None => None,
    };
    let given = model.values();
    let full = base.lift(&fit.theta, &given);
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
    })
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
