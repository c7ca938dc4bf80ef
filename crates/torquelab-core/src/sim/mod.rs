//! Running a simulation: building the closed loop from a spec, integrating it,
//! recording and scoring it. No I/O happens here.

pub mod cartesian;
#[cfg(test)]
mod comparators;
mod integrate;
pub mod metrics;
mod plant;
pub mod record;
pub mod spectrum;
pub mod system;
pub mod warnings;

use std::ops::ControlFlow;
use std::time::Instant;

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::control::Controller;
use crate::disturbance::Disturbances;
use crate::model::Arm;
use crate::spec::{IntegratorKind, Limits, Problem, SeriesName, SimulationSpec};
use crate::trajectory::Trajectory;
pub use cartesian::{CartesianMetrics, CartesianTracker};
use integrate::Stages;
pub use metrics::{Metrics, MetricsAccumulator};
pub use plant::Plant;
pub use record::{Recorder, Series};
pub use spectrum::{SpectrumAccumulator, TorqueSpectrum};
pub use system::System;

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum RunStatus {
    /// Reached t_end.
    Completed,
    /// Stopped early because the state left the divergence bound or stopped being finite.
    Diverged,
    /// Stopped by the caller.
    Cancelled,
}

/// Everything a run used that the request may have left implicit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Resolved {
    /// The spec with every default filled in.
    pub spec: SimulationSpec,
    /// Number of joints.
    pub dof: usize,
    /// Fixed-step integrators: the number of steps planned. Adaptive: null.
    pub planned_steps: Option<u64>,
    /// Record period, s.
    pub record_period: f64,
    /// The fuzzy compensator as built, when there is one.
    pub fuzzy: Option<ResolvedFuzzy>,
    /// Statements about conventions that are not spec fields.
    pub conventions: Vec<String>,
}

/// The fuzzy compensator's derived quantities.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ResolvedFuzzy {
    /// Number of inputs (signals x joints).
    pub inputs: usize,
    /// Number of rules N (columns of W_hat).
    pub rules: usize,
    /// The effective per-joint adaptation rate multiplying B^T P x xi^T.
    pub adaptation_rate: Vec<f64>,
    /// P of eq. (22), row by row, ordered [e; edot].
    pub riccati_p: Vec<Vec<f64>>,
    /// ||A^T P + P A + P B B^T P + Q||_F.
    pub riccati_residual: f64,
    /// The residual relative to ||Q||_F.
    pub riccati_relative_residual: f64,
}

/// The result of one run: the same document from the command line and the API.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct SimulationResult {
    /// How the run ended.
    pub status: RunStatus,
    /// One sentence: "completed at t = 20 s", "diverged at t = 3.2 s: ...".
    pub message: String,
    /// Time of divergence or cancellation, s.
    pub stopped_at: Option<f64>,
    /// Per-joint metrics over the part of the run that was simulated.
    pub metrics: Metrics,
    /// Recorded series.
    pub series: Series,
    /// Defaults and conventions used, and the solved P.
    pub resolved: Resolved,
    /// Integration steps taken (accepted steps for Dormand-Prince).
    pub steps: u64,
    /// Rejected Dormand-Prince steps.
    pub rejected_steps: u64,
    /// Wall-clock time of the integration, s.
    pub wall_time_s: f64,
    /// torquelab version.
    pub version: String,
    /// SHA-256 of the resolved spec's JSON.
    pub spec_hash: String,
    /// Settings that are legal but suspect (a step too coarse for the closed
    /// loop, a control period too coarse for the trajectory, a torque limit
    /// reached too often), each at its field.
    #[serde(default)]
    pub warnings: Vec<warnings::Warning>,
    /// The applied torque's power spectrum from every step, when
    /// `record.spectrum_segment` asks for it and at least one segment was run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spectrum: Option<TorqueSpectrum>,
    /// Metrics of the end effector's Cartesian tracking error over every step,
    /// when `record.series` asks for `ee_error`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cartesian: Option<CartesianMetrics>,
}

/// Receives progress; may stop the run.
pub trait Observer {
    /// Called every few hundred steps with the current time.
    fn progress(&mut self, t: f64, t_end: f64) -> ControlFlow<()>;

    /// Asked after every step: true stops the run there. A deadline or a
    /// cancellation is obeyed within one step whatever a step costs (a step of a
    /// many-joint arm can take longer than hundreds of steps of the elbow).
    /// Keep it cheap: an atomic load.
    fn stop_now(&self) -> bool {
        false
    }
}

/// An observer that never stops the run.
pub struct NoObserver;

impl Observer for NoObserver {
    fn progress(&mut self, _: f64, _: f64) -> ControlFlow<()> {
        ControlFlow::Continue(())
    }
}

/// Dormand-Prince stops, diverged, when its step falls below this times max(t, 1 s):
/// a step a few hundred ulps of t long no longer advances time.
pub const MIN_RELATIVE_STEP: f64 = 1e-14;

/// A validated, built run, ready to integrate.
#[derive(Debug, Clone)]
pub struct Prepared {
    spec: SimulationSpec,
    system: System,
    resolved: Resolved,
    spec_hash: String,
    warnings: Vec<warnings::Warning>,
}

impl Prepared {
    /// The resolved spec.
    pub fn spec(&self) -> &SimulationSpec {
        &self.spec
    }
}

/// Validates and builds a run. Every problem is reported at once, including a
/// Q for which eq. (22) has no solution.
pub fn prepare(spec: &SimulationSpec, limits: &Limits) -> Result<Prepared, Vec<Problem>> {
    let Built { spec, system, fitted } = build(spec.clone(), limits)?;
    let mut resolved = resolve(&spec, &system);
    resolved.conventions.extend(fitted);
    let json = serde_json::to_vec(&spec).expect("a spec always serialises");
    let spec_hash = Sha256::digest(&json).iter().map(|b| format!("{b:02x}")).collect();
    let warnings = warnings::before_run(&spec, &system.nominal);
    Ok(Prepared { spec, system, resolved, spec_hash, warnings })
}

/// A validated spec with the arm's defaults filled in, its system built, and the defaults fitted.
struct Built {
    spec: SimulationSpec,
    system: System,
    fitted: Option<String>,
}

fn build(mut spec: SimulationSpec, limits: &Limits) -> Result<Built, Vec<Problem>> {
    let fitted = spec.fit_defaults_to_arm();
    spec.validate(limits)?;
    let n = spec.dof();
    let nominal = Arm::from_spec(&spec.robot.nominal);
    let controller = Controller::from_spec(&spec.controller, &nominal, spec.simulation.control_period)
        .map_err(|problem| vec![problem])?;
    let system = System::new(
        nominal,
        Plant::new(&spec.robot),
        controller,
        Trajectory::from_spec(&spec.trajectory),
        Disturbances::from_spec(&spec.disturbances, n),
        spec.simulation.torque_limit.clone(),
        spec.simulation.control_period,
    )
    .sharing_dynamics(spec.shares_nominal_dynamics());
    Ok(Built { spec, system, fitted })
}

/// How a run ended and its metrics: what a study's table keeps of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct RunOutcome {
    /// How the run ended.
    pub status: RunStatus,
    /// One sentence, as [`SimulationResult::message`].
    pub message: String,
    /// Per-joint metrics over the part of the run that was simulated.
    pub metrics: Metrics,
    /// Integration steps taken.
    pub steps: u64,
    /// Wall-clock time of the integration, s.
    pub wall_time_s: f64,
}

/// Validates, builds and runs a spec for its metrics alone: the status, message and metrics
/// that [`prepare`] and [`run`] give, bit for bit, without recording series and without the
/// spec's hash, its resolved conventions and its warnings (a study's short runs cost a tenth of
/// a millisecond, and those were a third as much again). It takes the spec, which a study has
/// just made for this run, rather than copy it.
pub fn run_for_metrics(
    spec: SimulationSpec,
    limits: &Limits,
    observer: &mut dyn Observer,
) -> Result<RunOutcome, Vec<Problem>> {
    let Built { mut spec, system, .. } = build(spec, limits)?;
    spec.record.series.clear();
    spec.record.spectrum_segment = None;
    let done = integrate(&spec, system, observer);
    Ok(RunOutcome {
        status: done.status,
        message: done.message,
        metrics: done.runner.metrics.finish(),
        steps: done.runner.steps,
        wall_time_s: done.wall_time_s,
    })
}

fn record_period(spec: &SimulationSpec) -> f64 {
    spec.record.period.unwrap_or(spec.record.every as f64 * spec.simulation.dt)
}

fn planned_steps(spec: &SimulationSpec) -> u64 {
    spec.simulation.planned_steps() as u64
}

fn resolve(spec: &SimulationSpec, system: &System) -> Resolved {
    let fixed = spec.simulation.integrator != IntegratorKind::DormandPrince45;
    let fuzzy = system.controller.fuzzy().map(|c| ResolvedFuzzy {
        inputs: c.basis.input_count(),
        rules: c.basis.size(),
        adaptation_rate: c.adaptation_rate().to_vec(),
        riccati_p: c.riccati.p.row_iter().map(|r| r.iter().copied().collect()).collect(),
        riccati_residual: c.riccati.residual,
        riccati_relative_residual: c.riccati.relative_residual,
    });
    let mut conventions = vec![
        "f enters the plant on the left-hand side: M(q) qddot + C(q, qdot) qdot + G(q) + f = tau".to_string(),
        "x = [e; edot] with e = q - q_d; metrics use the true state, the controller the measured one"
            .to_string(),
    ];
    if fuzzy.is_some() {
        conventions.push(
            "acceleration input 'previous_sample' = the plant acceleration at the start of the previous step (zero before the first)"
                .to_string(),
        );
        conventions
            .push("lyapunov = x^T P x only (the Tr(W~^T Gamma W~) term needs the unknown W*)".to_string());
    }
    Resolved {
        spec: spec.clone(),
        dof: system.n,
        planned_steps: fixed.then(|| planned_steps(spec)),
        record_period: record_period(spec),
        fuzzy,
        conventions,
    }
}

/// Validates, builds and runs a spec with no observer.
pub fn simulate(spec: &SimulationSpec, limits: &Limits) -> Result<SimulationResult, Vec<Problem>> {
    Ok(run(prepare(spec, limits)?, &mut NoObserver))
}

/// Integrates a prepared run to the end, to divergence or to cancellation.
pub fn run(prepared: Prepared, observer: &mut dyn Observer) -> SimulationResult {
    let Prepared { spec, system, resolved, spec_hash, mut warnings } = prepared;
    let Integrated { status, message, stopped_at, runner, wall_time_s } = integrate(&spec, system, observer);
    let ws = &runner.system.ws;
    warnings.extend(warnings::after_run(ws.saturated, ws.evaluations));
    SimulationResult {
        status,
        message,
        stopped_at,
        warnings,
        metrics: runner.metrics.finish(),
        series: runner.recorder.series,
        resolved,
        steps: runner.steps,
        rejected_steps: runner.rejected,
        wall_time_s,
        version: env!("CARGO_PKG_VERSION").to_string(),
        spec_hash,
        spectrum: runner.spectrum.and_then(SpectrumAccumulator::finish),
        cartesian: runner.cartesian.as_ref().map(CartesianTracker::finish),
    }
}

/// An integrated run: how it ended, and its runner with what it accumulated.
struct Integrated<'a> {
    status: RunStatus,
    message: String,
    stopped_at: Option<f64>,
    runner: Runner<'a>,
    wall_time_s: f64,
}

fn integrate<'a>(spec: &SimulationSpec, system: System, observer: &'a mut dyn Observer) -> Integrated<'a> {
    let started = Instant::now();
    let s = &spec.simulation;
    let x = system.initial_state(&spec.initial_state.q, &spec.initial_state.qdot);
    let period = record_period(spec);
    let capacity = (s.t_end / period).floor() as usize + 2;
    let n = system.n;
    let mut runner = Runner {
        stages: Stages::new(x.len()),
        metrics: MetricsAccumulator::new(n, s.t_end, spec.metrics.tail_window, spec.metrics.settling_band),
        recorder: Recorder::new(&spec.record.series, n, capacity, &system.controller, system.plant.arm()),
        spectrum: spec
            .record
            .spectrum_segment
            .map(|segment| SpectrumAccumulator::new(n, segment as usize, 1.0 / s.dt)),
        cartesian: spec
            .record
            .series
            .contains(&SeriesName::EeError)
            .then(|| CartesianTracker::new(system.plant.arm(), s.t_end, spec.metrics.tail_window)),
        system,
        x,
        steps: 0,
        rejected: 0,
        limit: s.divergence_limit,
        observer,
    };
    let end = match s.integrator {
        IntegratorKind::DormandPrince45 => runner.adaptive(spec, period),
        kind => runner.fixed(spec, kind),
    };
    let (status, message, stopped_at) = match end {
        End::Completed => (RunStatus::Completed, format!("completed at t = {} s", s.t_end), None),
        End::Diverged(t, why) => (RunStatus::Diverged, format!("diverged at t = {t:.6} s: {why}"), Some(t)),
        End::Cancelled(t) => (RunStatus::Cancelled, format!("cancelled at t = {t:.6} s"), Some(t)),
    };
    Integrated { status, message, stopped_at, runner, wall_time_s: started.elapsed().as_secs_f64() }
}

enum End {
    Completed,
    Diverged(f64, String),
    Cancelled(f64),
}

/// How often the observer hears of progress, in steps.
const PROGRESS_EVERY: u64 = 512;

struct Runner<'a> {
    system: System,
    x: Vec<f64>,
    stages: Stages,
    metrics: MetricsAccumulator,
    recorder: Recorder,
    spectrum: Option<SpectrumAccumulator>,
    cartesian: Option<CartesianTracker>,
    steps: u64,
    rejected: u64,
    limit: f64,
    observer: &'a mut dyn Observer,
}

/// Whether every value is finite, checked without a branch per value: 0 x is zero for a finite
/// x and NaN otherwise, and a NaN stays in a sum, so eight running sums side by side (which the
/// compiler puts in vector registers) tell at the end. For the controller's state, checked at
/// every step (540 weights on a 6-joint arm).
fn all_finite(values: &[f64]) -> bool {
    const LANES: usize = 8;
    let mut sums = [0.0; LANES];
    let chunks = values.chunks_exact(LANES);
    let rest = chunks.remainder();
    for chunk in chunks {
        for (sum, v) in sums.iter_mut().zip(chunk) {
            *sum += v * 0.0;
        }
    }
    sums.iter().all(|s| *s == 0.0) && rest.iter().all(|v| v.is_finite())
}

impl Runner<'_> {
    /// Evaluates f(t, x) into k1 and accounts for the sample (metrics, record).
    fn sample(&mut self, t: f64, record: bool) -> Result<(), String> {
        self.system.begin_sample(t, &self.x);
        let ok = self.system.derivative(t, &self.x, &mut self.stages.k1);
        self.system.end_first_stage();
        self.check(ok)?;
        let ws = &self.system.ws;
        let e = ws.q.iter().zip(ws.reference.q.iter()).map(|(q, qd)| q - qd);
        self.metrics.push(t, e, ws.tau.as_slice());
        if let Some(spectrum) = &mut self.spectrum {
            spectrum.push(ws.tau.as_slice());
        }
        if let Some(cartesian) = &mut self.cartesian {
            cartesian.push(t, self.system.plant.arm(), &ws.q, &ws.reference.q);
        }
        if record {
            let placed = self.cartesian.as_ref().map(CartesianTracker::end_effector);
            self.recorder.push(t, &self.system, &self.x, placed);
            if let Some((name, j, v)) = self.recorder.last_non_finite() {
                let why = match name {
                    SeriesName::Rho => {
                        " (rho = M0^-1 [...] overflowed: the nominal inertia matrix M0 is nearly singular)"
                    }
                    _ => " (a quantity of the nominal model or the controller's state overflowed)",
                };
                self.recorder.discard_last();
                return Err(format!("the recorded {} [{}] is {v}{why}", name.key(), j + 1));
            }
        }
        Ok(())
    }

    fn check(&self, ok: bool) -> Result<(), String> {
        let n = self.system.n;
        if !ok {
            return Err(self.describe_breakdown());
        }
        let plant_ok = self.x[..2 * n].iter().all(|v| v.abs() <= self.limit);
        let rest_ok = all_finite(&self.x[2 * n..]);
        if !(plant_ok && rest_ok) {
            return Err(self.describe_bad_state());
        }
        let ws = &self.system.ws;
        if let Some(j) = ws.tau.iter().position(|v| !v.is_finite()) {
            return Err(format!(
                "the controller's torque on joint {} is {} (the control law overflowed: its gains or its state)",
                j + 1,
                ws.tau[j]
            ));
        }
        if let Some(j) = ws.qddot.iter().position(|v| !v.is_finite()) {
            return Err(format!(
                "the acceleration of joint {} is {} (M(q)^-1 (tau - H - f) overflowed)",
                j + 1,
                ws.qddot[j]
            ));
        }
        Ok(())
    }

    /// Why an evaluation of the dynamics failed, from what it left in the
    /// workspace: the first quantity that stopped being finite, in the order
    /// they are computed (state, torque), and only then the inertia matrix.
    fn describe_breakdown(&self) -> String {
        let ws = &self.system.ws;
        let first_bad = |v: &nalgebra::DVector<f64>| v.iter().position(|x| !x.is_finite());
        if let Some(j) = first_bad(&ws.q).or_else(|| first_bad(&ws.qdot)) {
            return format!(
                "the state of joint {} stopped being finite inside a step (an integration stage overflowed: the torque or the step is too large for the dynamics)",
                j + 1
            );
        }
        if let Some(j) = first_bad(&ws.tau) {
            return format!("the torque on joint {} is not finite (it overflowed)", j + 1);
        }
        "the plant's inertia matrix M(q) is not positive definite".into()
    }

    /// Names the first state entry that is out of bounds or not finite.
    fn describe_bad_state(&self) -> String {
        let n = self.system.n;
        for (i, v) in self.x.iter().enumerate() {
            let (what, index) = match i {
                i if i < n => ("q", i),
                i if i < 2 * n => ("qdot", i - n),
                _ => ("the controller's state", i - 2 * n),
            };
            if !v.is_finite() {
                return format!("{what}[{index}] is {v} (it overflowed inside a step)");
            }
            if i < 2 * n && v.abs() > self.limit {
                // The absolute value is what is compared; the signed value says which way it went.
                return format!(
                    "|{what}_{}| = {:.3e} exceeds the divergence limit {} ({what}_{} = {v:.3e})",
                    index + 1,
                    v.abs(),
                    self.limit,
                    index + 1
                );
            }
        }
        "the state left its bounds".into()
    }

    fn keep_going(&mut self, t: f64, t_end: f64) -> bool {
        !self.observer.stop_now()
            && (!self.steps.is_multiple_of(PROGRESS_EVERY) || self.observer.progress(t, t_end).is_continue())
    }

    fn fixed(&mut self, spec: &SimulationSpec, kind: IntegratorKind) -> End {
        let s = &spec.simulation;
        let total = planned_steps(spec);
        let stride = match spec.record.period {
            Some(p) => (p / s.dt).round().max(1.0) as u64,
            None => spec.record.every,
        };
        let n = self.system.n;
        for k in 0..=total {
            let t = if k == total { s.t_end } else { k as f64 * s.dt };
            if let Err(why) = self.sample(t, k % stride == 0) {
                return End::Diverged(t, why);
            }
            if k == total {
                break;
            }
            let h = ((k + 1) as f64 * s.dt).min(s.t_end) - t;
            let ok = match kind {
                IntegratorKind::Rk4 => integrate::rk4(&mut self.system, t, h, &mut self.x, &mut self.stages),
                IntegratorKind::Euler => {
                    integrate::euler(&mut self.x, h, &self.stages);
                    true
                }
                _ => {
                    integrate::semi_implicit_euler(&mut self.x, h, n, &self.stages);
                    true
                }
            };
            self.steps += 1;
            if !ok {
                return End::Diverged(t, self.describe_breakdown());
            }
            if !self.keep_going(t + h, s.t_end) {
                return End::Cancelled(t + h);
            }
        }
        End::Completed
    }

    fn adaptive(&mut self, spec: &SimulationSpec, period: f64) -> End {
        let s = &spec.simulation;
        let max_step = s.max_step.unwrap_or(f64::INFINITY);
        let max_attempts = 50_000_000u64;
        let (mut t, mut h) = (0.0, s.dt);
        let mut next_record = 1u64;
        if let Err(why) = self.sample(0.0, true) {
            return End::Diverged(0.0, why);
        }
        while t < s.t_end {
            let record_time = (next_record as f64 * period).min(s.t_end);
            let bound = match s.control_period {
                Some(cp) => record_time.min(((t / cp + 1e-9).floor() + 1.0) * cp),
                None => record_time,
            };
            let h_try = h.min(max_step).min(bound - t);
            let Some(err) = integrate::dormand_prince(
                &mut self.system,
                t,
                h_try,
                &self.x,
                &mut self.stages,
                s.rtol,
                s.atol,
            ) else {
                return End::Diverged(t, self.describe_breakdown());
            };
            if !err.is_finite() {
                return End::Diverged(
                    t,
                    format!(
                        "the error estimate is not finite at step size {h_try:.3e} s: the tolerances cannot be met in f64"
                    ),
                );
            }
            let factor = if err == 0.0 { 5.0 } else { (0.9 * err.powf(-0.2)).clamp(0.2, 5.0) };
            if err <= 1.0 {
                self.x.copy_from_slice(&self.stages.x_new);
                let landed = t + h_try >= bound - 1e-12 * bound.max(1.0);
                t = if landed { bound } else { t + h_try };
                self.steps += 1;
                let record = landed && bound == record_time;
                if record {
                    next_record += 1;
                }
                if let Err(why) = self.sample(t, record) {
                    return End::Diverged(t, why);
                }
                h = if h_try < h { h.max(h_try * factor) } else { h_try * factor };
                if !self.keep_going(t, s.t_end) {
                    return End::Cancelled(t);
                }
            } else {
                self.rejected += 1;
                h = h_try * factor.min(1.0);
            }
            if h < MIN_RELATIVE_STEP * t.max(1.0) {
                return End::Diverged(
                    t,
                    format!(
                        "Dormand-Prince's step size fell to {h:.3e} s, below the minimum of {MIN_RELATIVE_STEP:e} max(t, 1 s): \
                         the tolerances cannot be met here (a stiff or discontinuous closed loop)"
                    ),
                );
            }
            if self.steps + self.rejected > max_attempts {
                return End::Diverged(t, format!("more than {max_attempts} step attempts"));
            }
        }
        End::Completed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn all_finite_finds_any_infinite_or_nan_value_wherever_it_is() {
        for len in [0, 1, 7, 8, 9, 16, 540, 543] {
            let mut v: Vec<f64> = (0..len).map(|i| (i as f64 - 200.0) * 1e300).collect();
            assert!(all_finite(&v), "len {len}");
            for i in 0..len {
                for bad in [f64::INFINITY, f64::NEG_INFINITY, f64::NAN] {
                    let kept = std::mem::replace(&mut v[i], bad);
                    assert!(!all_finite(&v), "len {len}: {bad} at {i}");
                    v[i] = kept;
                }
            }
        }
        // The extremes of the finite values are finite.
        assert!(all_finite(&[f64::MAX, -f64::MAX, f64::MIN_POSITIVE, 0.0, -0.0, 5e-324, 1.0, 2.0]));
    }

    /// The metrics-only path gives what a full run gives of the same spec, bit for bit: a
    /// completed run, a diverged one, and one with series and a spectrum asked for.
    #[test]
    fn a_run_for_metrics_alone_ends_and_measures_as_the_full_run() {
        let limits = Limits::default();
        let mut completed = SimulationSpec::default();
        completed.simulation.t_end = 0.3;
        completed.record.series = vec![SeriesName::E, SeriesName::Tau];
        completed.record.spectrum_segment = Some(64);
        let mut diverged = completed.clone();
        diverged.simulation.divergence_limit = 1e-3;
        for spec in [completed, diverged] {
            let full = simulate(&spec, &limits).unwrap();
            let lean = run_for_metrics(spec.clone(), &limits, &mut NoObserver).unwrap();
            assert_eq!(lean.status, full.status);
            assert_eq!(lean.message, full.message);
            assert_eq!(lean.steps, full.steps);
            assert_eq!(
                serde_json::to_string(&lean.metrics).unwrap(),
                serde_json::to_string(&full.metrics).unwrap()
            );
        }
        let mut refused = SimulationSpec::default();
        refused.simulation.dt = -1.0;
        assert!(run_for_metrics(refused, &limits, &mut NoObserver).is_err());
    }

    /// Says stop once it has been asked `after` times.
    struct StopAfter {
        after: u64,
        asked: std::cell::Cell<u64>,
    }

    impl Observer for StopAfter {
        fn progress(&mut self, _: f64, _: f64) -> ControlFlow<()> {
            ControlFlow::Continue(())
        }
        fn stop_now(&self) -> bool {
            self.asked.set(self.asked.get() + 1);
            self.asked.get() > self.after
        }
    }

    /// A result as JSON without its wall time (the only field two identical runs may differ in).
    fn without_wall_time(result: &SimulationResult) -> serde_json::Value {
        let mut value = serde_json::to_value(result).unwrap();
        value.as_object_mut().unwrap().remove("wall_time_s");
        value
    }

    #[test]
    fn a_plant_equal_to_the_nominal_model_shares_its_dynamics_bit_for_bit() {
        // Arms of every kind (closed-form elbow, DH and URDF chains) under every law of the CTC
        // family (CTC, with the fuzzy or sliding-mode compensator, with the disturbance observer):
        // the run that takes M(q) and H from the controller equals, bit for bit, the run that
        // computes them again.
        let specs = ["paper-case-3", "puma560-ctc", "puma560-ctc-fuzzy", "panda-ctc-fuzzy"].map(|name| {
            let mut spec = crate::presets::find(name).unwrap().spec;
            spec.robot.actual = spec.robot.nominal.clone();
            (spec.robot.payload, spec.robot.variations) = (None, Vec::new());
            spec.simulation.t_end = spec.simulation.t_end.min(2.0);
            (name, spec)
        });
        let mut adaptive = specs[0].1.clone();
        adaptive.simulation.integrator = IntegratorKind::DormandPrince45;
        // The UR5 as published (URDF), in the PUMA's six-joint run.
        let mut ur5 = specs[2].1.clone();
        let arm = crate::spec::ArmSpec::Urdf(crate::spec::UrdfArmSpec {
            urdf: crate::model::urdf::shared_urdf("ur5_robot.urdf"),
            locked_joints: Default::default(),
            gravity: [0.0, 0.0, -9.81],
        });
        (ur5.robot.nominal, ur5.robot.actual) = (arm.clone(), arm);
        // The other two laws of the CTC family, on the elbow.
        let law = |json: serde_json::Value| {
            let mut spec = specs[0].1.clone();
            spec.controller = serde_json::from_value(json).unwrap();
            spec
        };
        let smc = law(serde_json::json!({"type": "ctc_smc", "kp": [25.0, 25.0], "kv": [10.0, 10.0],
            "lambda": [5.0, 5.0], "gain": [2.0, 2.0], "boundary_layer": [0.05, 0.05]}));
        let ndob = law(serde_json::json!({"type": "ctc_ndob", "kp": [25.0, 25.0], "kv": [10.0, 10.0],
            "observer_gain": [5.0, 5.0]}));
        let more = [
            ("paper-case-3, Dormand-Prince", adaptive),
            ("UR5 (URDF), CTC + fuzzy", ur5),
            ("paper-case-3, CTC + sliding mode", smc),
            ("paper-case-3, CTC + disturbance observer", ndob),
        ];
        for (name, spec) in specs.into_iter().chain(more) {
            let shared = prepare(&spec, &Limits::default()).unwrap();
            assert!(shared.system.shares_dynamics(), "{name}");
            let mut apart = prepare(&spec, &Limits::default()).unwrap();
            apart.system = apart.system.sharing_dynamics(false);
            let (a, b) = (run(shared, &mut NoObserver), run(apart, &mut NoObserver));
            assert_eq!(a.status, RunStatus::Completed, "{name}");
            assert!(a.steps > 100, "{name}");
            assert_eq!(without_wall_time(&a), without_wall_time(&b), "{name}");
        }
    }

    #[test]
    fn a_plant_that_differs_from_the_nominal_model_computes_its_own_dynamics() {
        // The paper's case (the actual arm twice as heavy), a payload, measurement noise and a
        // zero-order hold each keep the plant's dynamics apart; PD never computes M0.
        let paper = crate::presets::find("paper-case-3").unwrap().spec;
        let equal = {
            let mut s = paper.clone();
            s.robot.actual = s.robot.nominal.clone();
            s
        };
        let mut cases = vec![("paper", paper)];
        let mut s = equal.clone();
        s.robot.payload =
            Some(serde_json::from_value(serde_json::json!({"mass": 1.0, "attach_at": 1.0})).unwrap());
        cases.push(("payload", s));
        let mut s = equal.clone();
        s.disturbances.push(
            serde_json::from_value(serde_json::json!({
                "type": "measurement_noise", "q_std": [1e-4, 1e-4], "qdot_std": [1e-3, 1e-3], "sample_period": 0.001
            }))
            .unwrap(),
        );
        cases.push(("measurement noise", s));
        let mut s = equal.clone();
        s.simulation.control_period = Some(0.002);
        cases.push(("zero-order hold", s));
        let mut s = equal;
        s.controller =
            serde_json::from_value(serde_json::json!({"type": "pd", "kp": [50.0, 50.0], "kv": [10.0, 10.0]}))
                .unwrap();
        cases.push(("pd", s));
        for (name, spec) in cases {
            let prepared = prepare(&spec, &Limits::default()).unwrap();
            assert!(!prepared.system.shares_dynamics(), "{name}");
        }
    }

    #[test]
    fn a_stop_is_obeyed_at_the_next_step_not_the_next_progress_report() {
        for (integrator, after) in [(IntegratorKind::Rk4, 37), (IntegratorKind::DormandPrince45, 11)] {
            let mut spec = SimulationSpec::default();
            spec.simulation.integrator = integrator;
            let prepared = prepare(&spec, &Limits::default()).unwrap();
            let mut observer = StopAfter { after, asked: std::cell::Cell::new(0) };
            let result = run(prepared, &mut observer);
            assert_eq!(result.status, RunStatus::Cancelled, "{integrator:?}");
            // Asked after each step: the (after + 1)-th answer, true, ends the run after step after + 1.
            assert_eq!(result.steps, after + 1, "{integrator:?}: stopped at step {}", result.steps);
        }
    }
}
