//! M(q), C(q, qdot) qdot, G(q) and the joint friction of a model at one state, for checking a model
//! against other tools before trusting a simulation.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use crate::model::{Arm, Dynamics};
use crate::spec::{ArmSpec, Problem};

/// A request to evaluate a model at one state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct InspectRequest {
    /// The arm.
    pub robot: ArmSpec,
    /// Joint positions, rad or m (one per joint).
    pub q: Vec<f64>,
    /// Joint velocities, rad/s or m/s (one per joint). Default zeros.
    #[serde(default)]
    pub qdot: Option<Vec<f64>>,
}

/// The model's terms at (q, qdot).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Inspection {
    /// Number of joints.
    pub dof: usize,
    /// M(q), row by row, kg m^2.
    pub mass_matrix: Vec<Vec<f64>>,
    /// C(q, qdot) qdot, N m.
    pub coriolis: Vec<f64>,
    /// G(q), N m.
    pub gravity: Vec<f64>,
    /// Joint friction F(qdot) (viscous and Coulomb, at the joint), N m.
    pub friction: Vec<f64>,
    /// H = C(q, qdot) qdot + G(q) + F(qdot), N m.
    pub bias: Vec<f64>,
    /// Kinetic energy, J.
    pub kinetic_energy: f64,
    /// Potential energy (zero at the model's reference configuration), J.
    pub potential_energy: f64,
}

/// What the spec's validation finds wrong with `arm`, at pointers under `at` (the arm is
/// validated as a run's nominal arm would be).
pub fn arm_problems(arm: &crate::spec::ArmSpec, limits: &crate::spec::Limits, at: &str) -> Vec<Problem> {
    let mut spec = crate::spec::SimulationSpec::default();
    spec.robot.nominal = arm.clone();
    spec.robot.actual = arm.clone();
    match spec.validate(limits) {
        Ok(()) => Vec::new(),
        Err(found) => found
            .into_iter()
            .filter_map(|p| {
                p.pointer
                    .strip_prefix("/robot/nominal")
                    .map(|rest| Problem::new(format!("{at}{rest}"), p.message))
            })
            .collect(),
    }
}

/// Evaluates the request, or says what is wrong with it (pointers into the request).
/// Evaluates the model of `request` at its state, within `limits` (the arm's joint count).
pub fn inspect(request: &InspectRequest, limits: &crate::spec::Limits) -> Result<Inspection, Vec<Problem>> {
    let n = request.robot.dof();
    let qdot = request.qdot.clone().unwrap_or_else(|| vec![0.0; n]);
    let mut problems = arm_problems(&request.robot, limits, "/robot");
    let state_checks =
        if problems.is_empty() { [("q", &request.q), ("qdot", &qdot)].to_vec() } else { Vec::new() };
    for (name, v) in state_checks {
        if v.len() != n {
            problems.push(Problem::new(
                format!("/{name}"),
                format!("needs one value per joint ({n}), got {}", v.len()),
            ));
        } else if let Some(i) = v.iter().position(|x| !x.is_finite()) {
            problems.push(Problem::new(format!("/{name}/{i}"), "must be a finite number"));
        }
    }
    let values = (n * n + 4 * n + 2) as u64;
    if problems.is_empty() && values > limits.max_response_values {
        problems.push(Problem::new(
            "/robot",
            format!(
                "the answer for {n} joints holds {values} numbers (M(q) is n x n), more than the limit of {} in one answer; inspect fewer joints",
                limits.max_response_values
            ),
        ));
    }
    if !problems.is_empty() {
        return Err(problems);
    }
    let arm = Arm::from_spec(&request.robot);
    let (q, v) = (DVector::from_column_slice(&request.q), DVector::from_column_slice(&qdot));
    let mut m = DMatrix::zeros(n, n);
    let (mut g, mut h, mut f) = (DVector::zeros(n), DVector::zeros(n), DVector::zeros(n));
    let mut data = arm.data();
    arm.mass_matrix(&mut data, &q, &mut m);
    arm.gravity(&mut data, &q, &mut g);
    arm.friction(&v, &mut f);
    arm.bias(&mut data, &q, &v, &mut h);
    let (kinetic_energy, potential_energy) = arm.energy(&mut data, &q, &v);
    Ok(Inspection {
        dof: n,
        mass_matrix: m.row_iter().map(|r| r.iter().copied().collect()).collect(),
        coriolis: (&h - &g - &f).iter().copied().collect(),
        gravity: g.iter().copied().collect(),
        friction: f.iter().copied().collect(),
        bias: h.iter().copied().collect(),
        kinetic_energy,
        potential_energy,
    })
}
