//! What a run will cost, predicted from its spec before it runs: CPU-seconds
//! on the reference machine (the 2-core machine of docs/performance.md, one
//! core per run). The service's limits on work (`--max-run-cost`,
//! `--max-sync-cost`, `--max-job-cost`) are expressed in it, and
//! `cargo bench --bench cost` checks it against measured times over a spread
//! of specs (each within a factor of 2).
//!
//! The model counts what the integration loop does:
//!
//! - steps: t_end / dt; for Dormand-Prince, whose step count is not known
//!   before the run, one step per record period (or per `max_step` if
//!   smaller): its steps end on the record grid, and a smooth run takes no
//!   more (a stiff one can, and is bounded by the deadlines instead);
//! - model evaluations per step: 4 for RK4, 1 for the Euler schemes, 6 for
//!   Dormand-Prince; each evaluates the plant (its inertia matrix, bias and a
//!   Cholesky solve) and the controller;
//! - the plant: the elbow's closed form, or a serial chain of n joints, whose
//!   CRBA, RNEA and Cholesky factorisation cost a + b n + c n^2 + d n^3;
//! - the controller, evaluated at every stage or once per control period: the
//!   nominal model for the model-based laws, the fuzzy basis (rules x
//!   (inputs + joints)), the RBF network (centres x 6 n), Slotine-Li's
//!   regressor (11 n^2 entries, each a few Newton-Euler passes);
//! - recording: per sample, per recorded column, and the nominal model again
//!   when rho is recorded;
//! - the arm's forward kinematics (a + b n, at q and at q_d): at every step
//!   when `ee_error` is recorded (its Cartesian metrics integrate over the
//!   steps, and the recorded frames are read from that placement), else at
//!   every recorded sample when `frames` or `frames_desired` is;
//! - the torque spectrum: per step and joint, a sample kept and, amortised,
//!   its share of Welch's FFTs (two per segment length with half-overlapping
//!   segments, each c L log2 L), so c' log2 L a step and joint.

use serde::{Deserialize, Serialize};

use crate::spec::{ArmSpec, ControllerSpec, IntegratorKind, SeriesName, SimulationSpec};

/// A run's predicted cost and what drives it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct RunCost {
    /// Predicted CPU-seconds on the reference machine.
    pub cpu_s: f64,
    /// Integration steps (t_end / dt).
    pub steps: f64,
    /// Predicted seconds per step.
    pub step_s: f64,
    /// Recorded samples.
    pub samples: f64,
    /// The term that costs most, in words, e.g. "the plant: 64 joints".
    pub driver: String,
    /// The spec field to change to cost less (a JSON Pointer).
    pub pointer: String,
}

// Coefficients, seconds, fitted on the reference machine by `cargo bench --bench cost`.
/// One evaluation of the elbow's closed-form dynamics.
const ELBOW_S: f64 = 110e-9;
/// A serial chain's evaluation: a + b n + c n^2 + d n^3.
const CHAIN_S: [f64; 4] = [100e-9, 200e-9, 4e-9, 0.05e-9];
/// Per fuzzy rule and (input + joint).
const RULE_S: f64 = 1.1e-9;
/// Per RBF centre and input (6 n inputs and outputs).
const CENTRE_S: f64 = 2.7e-9;
/// Per regressor entry (n x 11 n) of Slotine-Li.
const REGRESSOR_S: f64 = 15e-9;
/// The elbow's closed-form regressor.
const ELBOW_REGRESSOR_S: f64 = 100e-9;
/// Per step: the metrics, the reference, disturbances (per joint).
const STEP_JOINT_S: f64 = 40e-9;
/// Per recorded value (sample x column).
const RECORDED_S: f64 = 3e-9;
/// A serial arm's forward kinematics (every frame's origin): a + b n.
const KINEMATICS_S: [f64; 2] = [40e-9, 40e-9];
/// The elbow's forward kinematics (two sines and cosines).
const ELBOW_KINEMATICS_S: f64 = 15e-9;
/// Per step and joint of the torque spectrum: a + b log2(segment).
const SPECTRUM_S: [f64; 2] = [5e-9, 2e-9];

impl RunCost {
    /// The prediction for a validated spec (defaults fitted to its arm).
    pub fn of(spec: &SimulationSpec) -> Self {
        Estimate::of(spec).worded(spec)
    }

    /// Its predicted CPU-seconds alone, without the words (what each run of a study checks).
    pub fn cpu_s_of(spec: &SimulationSpec) -> f64 {
        Estimate::of(spec).cpu_s
    }
}

/// The prediction's numbers, before they are put in words.
struct Estimate {
    cpu_s: f64,
    steps: f64,
    step_s: f64,
    samples: f64,
    record_s: f64,
    /// The plant's and the control law's seconds a step.
    plant_s: f64,
    law_s: f64,
}

impl Estimate {
    fn of(spec: &SimulationSpec) -> Self {
        let n = spec.dof();
        let s = &spec.simulation;
        let samples = spec.recorded_samples();
        let steps = match s.integrator {
            // Its steps end on the record grid (and at max_step): at least one a record period.
            IntegratorKind::DormandPrince45 => {
                let period = s.t_end / (samples - 1.0).max(1.0);
                (s.t_end / period.min(s.max_step.unwrap_or(f64::INFINITY))).ceil()
            }
            _ => s.planned_steps(),
        };
        let stages = stages(s.integrator);
        // A plant that is the nominal model takes M and H from the controller's evaluation.
        let plant = if spec.shares_nominal_dynamics() { 0.0 } else { model_s(&spec.robot.actual, n) };
        let nominal = model_s(&spec.robot.nominal, n);
        let elbow = matches!(spec.robot.nominal, ArmSpec::TwoLinkPlanar(_));
        let controller = controller_s(&spec.controller, nominal, elbow, n);
        // With a control period the law runs once per period, not at every stage.
        let law_evaluations = match s.control_period {
            Some(period) if period > 0.0 => (s.dt / period).min(1.0),
            _ => stages,
        };
        let (step_kinematics, sample_kinematics) = kinematics_s(spec, n);
        let spectrum = spec
            .record
            .spectrum_segment
            .map_or(0.0, |segment| (SPECTRUM_S[0] + SPECTRUM_S[1] * (segment as f64).log2()) * n as f64);
        let step_s = stages * plant
            + law_evaluations * controller
            + STEP_JOINT_S * n as f64
            + step_kinematics
            + spectrum;
        let columns = spec.recorded_columns();
        let rho = if spec.record.series.contains(&SeriesName::Rho) { nominal } else { 0.0 };
        let record_s = samples * (RECORDED_S * columns as f64 + rho + sample_kinematics);
        let cpu_s = steps * step_s + record_s;
        Self {
            cpu_s,
            steps,
            step_s,
            samples,
            record_s,
            plant_s: stages * plant,
            law_s: law_evaluations * controller,
        }
    }

    /// The prediction with what drives it in words and the field to change.
    fn worded(self, spec: &SimulationSpec) -> RunCost {
        let n = spec.dof();
        let Self { cpu_s, steps, step_s, samples, record_s, plant_s, law_s } = self;
        let (driver, pointer) = if record_s > 0.5 * cpu_s {
            let columns = spec.recorded_columns();
            (format!("recording: {samples} samples of {columns} columns"), "/record/every")
        } else {
            let (term, pointer) = if plant_s >= law_s {
                let stages = stages(spec.simulation.integrator);
                (format!("the plant: {n} joints, {stages} evaluations a step"), "/robot/actual")
            } else {
                let elbow = matches!(spec.robot.nominal, ArmSpec::TwoLinkPlanar(_));
                controller_words(&spec.controller, elbow, n)
            };
            (format!("{steps} steps of {:.3e} s, most of it {term}", step_s), pointer)
        };
        RunCost { cpu_s, steps, step_s, samples, driver, pointer: pointer.to_string() }
    }
}

/// Model evaluations a step.
fn stages(integrator: IntegratorKind) -> f64 {
    match integrator {
        IntegratorKind::Rk4 => 4.0,
        IntegratorKind::DormandPrince45 => 6.0,
        _ => 1.0,
    }
}

impl RunCost {
    /// Why a run of this cost is refused under `limit` CPU-seconds (`which`:
    /// "per run", "for a synchronous run").
    pub fn refusal(&self, limit: f64, which: &str) -> String {
        format!(
            "the run's estimated cost of {:.3} CPU-s exceeds the limit of {limit} CPU-s {which}: {}; \
             shorten t_end, enlarge dt or simplify what drives the cost",
            self.cpu_s, self.driver
        )
    }
}

/// The forward kinematics a run does at q and q_d, seconds: per step (for
/// `ee_error`'s Cartesian metrics, which the recorded series reuse) or per
/// recorded sample (for the frames alone).
fn kinematics_s(spec: &SimulationSpec, n: usize) -> (f64, f64) {
    let once = match spec.robot.actual {
        ArmSpec::TwoLinkPlanar(_) => ELBOW_KINEMATICS_S,
        _ => KINEMATICS_S[0] + KINEMATICS_S[1] * n as f64,
    };
    let both = 2.0 * once;
    let per_step = if spec.record.series.contains(&SeriesName::EeError) { both } else { 0.0 };
    let frames = spec.record.series.iter().any(|s| s.kinematic());
    let per_sample = if frames && per_step == 0.0 { both } else { 0.0 };
    (per_step, per_sample)
}

/// One evaluation of an arm's dynamics (inertia matrix, bias, solve).
fn model_s(arm: &ArmSpec, n: usize) -> f64 {
    match arm {
        ArmSpec::TwoLinkPlanar(_) => ELBOW_S,
        _ => {
            let x = n as f64;
            CHAIN_S[0] + CHAIN_S[1] * x + CHAIN_S[2] * x * x + CHAIN_S[3] * x * x * x
        }
    }
}

/// One evaluation of the control law, seconds.
fn controller_s(controller: &ControllerSpec, nominal: f64, elbow: bool, n: usize) -> f64 {
    let x = n as f64;
    match controller {
        ControllerSpec::Pd(p) => {
            if p.gravity_compensation {
                0.5 * nominal
            } else {
                0.0
            }
        }
        ControllerSpec::Pid(p) => {
            if p.gravity_compensation {
                0.5 * nominal
            } else {
                0.0
            }
        }
        ControllerSpec::Ctc(_)
        | ControllerSpec::CtcSmc(_)
        | ControllerSpec::CtcNdob(_)
        | ControllerSpec::Adrc(_) => nominal,
        ControllerSpec::Tde(_) => 0.0,
        ControllerSpec::CtcFuzzy(f) => {
            nominal + RULE_S * f.rule_count(n) as f64 * (f.input_count(n) as f64 + x)
        }
        ControllerSpec::RbfNn(r) => {
            let model = if r.nominal_model { nominal } else { 0.0 };
            model + CENTRE_S * r.centres as f64 * 6.0 * x
        }
        ControllerSpec::SlotineLi(_) if elbow => ELBOW_REGRESSOR_S,
        ControllerSpec::SlotineLi(_) => REGRESSOR_S * 11.0 * x * x,
    }
}

/// What the control law's cost is, in words, and where to change it.
fn controller_words(controller: &ControllerSpec, elbow: bool, n: usize) -> (String, &'static str) {
    match controller {
        ControllerSpec::Pd(_) => ("PD".into(), "/controller"),
        ControllerSpec::Pid(_) => ("PID".into(), "/controller"),
        ControllerSpec::Ctc(_)
        | ControllerSpec::CtcSmc(_)
        | ControllerSpec::CtcNdob(_)
        | ControllerSpec::Adrc(_) => (format!("the nominal model: {n} joints"), "/robot/nominal"),
        ControllerSpec::Tde(_) => ("TDE".into(), "/controller"),
        ControllerSpec::CtcFuzzy(f) => {
            (format!("the fuzzy compensator: {} rules", f.rule_count(n) as f64), "/controller/sets")
        }
        ControllerSpec::RbfNn(r) => {
            (format!("the RBF network: {} centres", r.centres), "/controller/centres")
        }
        ControllerSpec::SlotineLi(_) if elbow => ("Slotine-Li's regressor".into(), "/controller"),
        ControllerSpec::SlotineLi(_) => {
            (format!("Slotine-Li's regressor: {n} x {} entries", 11 * n), "/robot/nominal")
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn puma() -> SimulationSpec {
        crate::presets::find("puma560-ctc").expect("preset").spec
    }

    #[test]
    fn a_plant_that_is_the_nominal_model_costs_nothing_more() {
        // The PUMA preset carries a 2 kg payload: its plant is computed at every stage.
        let with_payload = puma();
        assert!(!with_payload.shares_nominal_dynamics());
        let mut plain = with_payload.clone();
        plain.robot.payload = None;
        assert!(plain.shares_nominal_dynamics());
        let saved = RunCost::of(&with_payload).step_s - RunCost::of(&plain).step_s;
        let want = 4.0 * model_s(&with_payload.robot.actual, 6);
        assert!((saved - want).abs() < 1e-12 * want, "{saved} against {want}");
    }

    #[test]
    fn the_arms_kinematics_cost_two_placements_a_step_for_ee_error_or_two_a_sample_for_frames() {
        let base = puma();
        let steps = base.simulation.planned_steps();
        let samples = base.recorded_samples();
        let both = 2.0 * (KINEMATICS_S[0] + KINEMATICS_S[1] * 6.0);
        let mut frames = base.clone();
        frames.record.series.push(SeriesName::Frames);
        let extra_columns = (frames.recorded_columns() - base.recorded_columns()) as f64;
        let added = RunCost::of(&frames).cpu_s - RunCost::of(&base).cpu_s;
        let want = samples * (both + RECORDED_S * extra_columns);
        assert!((added - want).abs() < 1e-12 * want.max(1.0), "frames: {added} against {want}");
        let mut error = base.clone();
        error.record.series.push(SeriesName::EeError);
        let added = RunCost::of(&error).cpu_s - RunCost::of(&base).cpu_s;
        let want = steps * both + samples * RECORDED_S;
        assert!((added - want).abs() < 1e-9 * want, "ee_error: {added} against {want}");
        // With ee_error, the recorded frames reuse its placement at every step.
        let mut both_kinds = error.clone();
        both_kinds.record.series.push(SeriesName::Frames);
        let added = RunCost::of(&both_kinds).cpu_s - RunCost::of(&error).cpu_s;
        let want = samples * RECORDED_S * extra_columns;
        assert!((added - want).abs() < 1e-9 * want, "frames beside ee_error: {added} against {want}");
    }

    #[test]
    fn a_spectrum_costs_a_log_of_its_segment_per_step_and_joint() {
        let base = puma();
        let steps = base.simulation.planned_steps();
        let cost = |segment: u64| {
            let mut spec = base.clone();
            spec.record.spectrum_segment = Some(segment);
            RunCost::of(&spec).cpu_s - RunCost::of(&base).cpu_s
        };
        let per = |segment: f64| steps * 6.0 * (SPECTRUM_S[0] + SPECTRUM_S[1] * segment.log2());
        for segment in [64, 4096] {
            assert!(
                (cost(segment) - per(segment as f64)).abs() < 1e-9 * per(segment as f64),
                "segment {segment}"
            );
        }
        assert!(cost(4096) > cost(64));
    }
}
