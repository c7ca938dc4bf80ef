//! What a spec leaves to its arm, filled in by a stated rule: the initial state, the reference
//! and the controller's members sized for the arm's joints (the one home of that rule; the
//! values come from the controller templates, [`crate::spec::controller_templates`]).

use crate::spec::*;

impl SimulationSpec {
    /// Fits what the spec leaves to the arm, by a stated rule, and says what it chose. On an arm
    /// of n joints other than the elbow (whose defaults are the paper's):
    /// - `initial_state.q` left at the elbow's [4, 4]: the library model's `home` pose when the
    ///   nominal arm is a library arm, else zeros; `qdot` left at [0, 0]: zeros;
    /// - `trajectory` left at the paper's: per joint i (from 0), q_d,i = q_i(0) + 0.3 sin((1 +
    ///   0.25 i) t) rad, so that the arm starts on its reference;
    /// - the controller: see [`ControllerSpec::fit_to_joints`] (every per-joint vector not given
    ///   takes the controller's template for n joints, on any arm; a CTC + fuzzy left entirely
    ///   at its default is CTC + fuzzy with Kp = 25, Kv = 10, the tracking error, its rate and
    ///   the desired acceleration as fuzzy inputs normalised per input, Gamma = 9 as a rate, and
    ///   Q = 15 I in eq. (22)).
    ///
    /// What the request set stays as it is. Returns None when nothing changed.
    pub fn fit_defaults_to_arm(&mut self) -> Option<String> {
        let n = self.dof();
        if n == 0 {
            return None;
        }
        let mut fitted = Vec::new();
        if n != 2 {
            self.fit_initial_state(n, &mut fitted);
            if self.trajectory == TrajectorySpec::default() {
                let joints = (0..n)
                    .map(|i| SinusoidSum {
                        offset: self.initial_state.q.get(i).copied().unwrap_or(0.0),
                        components: vec![SinusoidComponent {
                            amplitude: 0.3,
                            omega: 1.0 + 0.25 * i as f64,
                            phase: 0.0,
                        }],
                    })
                    .collect();
                self.trajectory = TrajectorySpec::Sinusoids { joints };
                fitted.push(
                    "trajectory: q_d,i = q_i(0) + 0.3 sin((1 + 0.25 i) t) rad per joint i from 0".into(),
                );
            }
        }
        if matches!(self.controller, ControllerSpec::Tde(_)) && self.simulation.control_period.is_none() {
            // TDE's delay L is one control sample: without a period it has none.
            self.simulation.control_period = Some(self.simulation.dt);
            fitted.push(format!(
                "simulation.control_period = dt = {} s (TDE's delay is one sample)",
                self.simulation.dt
            ));
        }
        let (nominal, q0) = (&self.robot.nominal, &self.initial_state.q);
        let filled = self.controller.fit_to_joints(n, || nominal_inertia_diagonal(nominal, q0));
        if !filled.is_empty() {
            let kind = self.controller.kind();
            fitted.push(format!(
                "controller {kind}: {} from its template (GET /v1/controllers)",
                filled.join(", ")
            ));
        }
        (!fitted.is_empty()).then(|| format!("defaults fitted to the {n}-joint arm: {}", fitted.join("; ")))
    }

    fn fit_initial_state(&mut self, n: usize, fitted: &mut Vec<String>) {
        let elbow = InitialState::default();
        if self.initial_state.q == elbow.q {
            match crate::library::all().into_iter().find(|m| m.arm == self.robot.nominal && m.home.len() == n)
            {
                Some(model) => {
                    fitted.push(format!("q(0) = the {} home pose {:?}", model.name, model.home));
                    self.initial_state.q = model.home;
                }
                None => {
                    fitted.push("q(0) = 0".into());
                    self.initial_state.q = vec![0.0; n];
                }
            }
        }
        if self.initial_state.qdot == elbow.qdot {
            self.initial_state.qdot = vec![0.0; n];
            fitted.push("qdot(0) = 0".into());
        }
    }
}

/// diag M0(q) of the nominal arm at `q` (ones where `q` does not fit the arm or the arm does not
/// build: validation names those).
fn nominal_inertia_diagonal(nominal: &ArmSpec, q: &[f64]) -> Vec<f64> {
    use crate::model::{Arm, Dynamics};
    let n = nominal.dof();
    if q.len() != n || !q.iter().all(|x| x.is_finite()) || !crate::spec::structure_known(nominal) {
        return vec![1.0; n];
    }
    let arm = Arm::from_spec(nominal);
    let mut m = nalgebra::DMatrix::zeros(n, n);
    arm.mass_matrix(&mut arm.data(), &nalgebra::DVector::from_column_slice(q), &mut m);
    (0..n).map(|i| if m[(i, i)].is_finite() && m[(i, i)] > 0.0 { m[(i, i)] } else { 1.0 }).collect()
}
