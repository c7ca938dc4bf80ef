//! Semantic validation: every problem at once, each with its JSON Pointer.

use super::*;
use std::fmt::Display;

/// Configurable limits enforced at validation time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Most integration steps one run may take (t_end / dt for fixed steps).
    pub max_steps: u64,
    /// Most fuzzy rules (basis functions) per compensator.
    pub max_rules: usize,
    /// Most recorded samples per run.
    pub max_recorded_samples: u64,
    /// Most joints of an arm (a step's cost grows with n^2 to n^3, and inspection's answer with n^3).
    pub max_joints: usize,
    /// Most predicted CPU-seconds of one run ([`RunCost`](crate::spec::cost::RunCost)).
    /// Default: no limit (the service sets one).
    pub max_run_cost_s: f64,
    /// Most numbers in one answer: a run's recorded values (samples x columns)
    /// or an inspection's. Default: no limit (the service sets one).
    pub max_response_values: u64,
    /// Longest URDF text, bytes (checked before it is parsed).
    pub max_urdf_bytes: usize,
    /// Most `<link>` elements in a URDF (fixed links count: they are merged, at a cost).
    pub max_urdf_links: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_steps: 5_000_000,
            max_rules: 20_000,
            max_recorded_samples: 1_000_000,
            max_joints: 64,
            max_run_cost_s: f64::INFINITY,
            max_response_values: u64::MAX,
            max_urdf_bytes: 1 << 20,
            max_urdf_links: 512,
        }
    }
}

impl Limits {
    /// No limit at all: for planning again what was accepted under limits.
    pub fn unlimited() -> Self {
        Self {
            max_steps: u64::MAX,
            max_rules: usize::MAX,
            max_recorded_samples: u64::MAX,
            max_joints: usize::MAX,
            max_run_cost_s: f64::INFINITY,
            max_response_values: u64::MAX,
            max_urdf_bytes: usize::MAX,
            max_urdf_links: usize::MAX,
        }
    }

    /// Refuses URDF text beyond the size and link limits, before it is parsed.
    pub fn check_urdf(&self, pointer: &str, text: &str) -> Result<(), Problem> {
        if text.len() > self.max_urdf_bytes {
            return Err(Problem::new(
                pointer,
                format!(
                    "the URDF is {} bytes, more than the limit of {} bytes",
                    text.len(),
                    self.max_urdf_bytes
                ),
            ));
        }
        let links = text.matches("<link").count();
        if links > self.max_urdf_links {
            return Err(Problem::new(
                pointer,
                format!(
                    "the URDF has {links} <link> elements, more than the limit of {}",
                    self.max_urdf_links
                ),
            ));
        }
        Ok(())
    }
}

/// Collects problems while walking the spec.
#[derive(Default)]
pub(crate) struct Check {
    pub problems: Vec<Problem>,
    /// The arm's joint count is unknown (its description was refused): per-joint
    /// lengths are not checked, so that one root cause is not followed by a
    /// cascade of "needs one value per joint (0)".
    pub joints_unknown: bool,
}

impl Check {
    pub fn fail(&mut self, pointer: impl Display, message: impl Into<String>) {
        self.problems.push(Problem::new(pointer.to_string(), message));
    }

    fn finite(&mut self, p: impl Display + Copy, what: &str, v: f64) -> bool {
        if !v.is_finite() {
            self.fail(p, format!("{what} must be a finite number, got {v}"));
        }
        v.is_finite()
    }

    pub fn positive(&mut self, p: impl Display + Copy, what: &str, v: f64) {
        if self.finite(p, what, v) && v <= 0.0 {
            self.fail(p, format!("{what} must be positive, got {v}"));
        }
    }

    pub fn non_negative(&mut self, p: impl Display + Copy, what: &str, v: f64) {
        if self.finite(p, what, v) && v < 0.0 {
            self.fail(p, format!("{what} must not be negative, got {v}"));
        }
    }

    pub fn any_finite(&mut self, p: impl Display + Copy, what: &str, v: f64) {
        self.finite(p, what, v);
    }

    /// Checks the length, then applies `each` to every element with its pointer.
    pub fn joints(
        &mut self,
        p: impl Display + Copy,
        what: &str,
        v: &[f64],
        n: usize,
        each: fn(&mut Check, &dyn Display, &str, f64),
    ) {
        if self.joints_unknown {
            return;
        }
        if v.len() != n {
            self.fail(p, format!("{what} needs one value per joint ({n}), got {}", v.len()));
            return;
        }
        for (i, &x) in v.iter().enumerate() {
            each(self, &format_args!("{p}/{i}"), what, x);
        }
    }

    /// A finite value whose magnitude exceeds `high` (a physical parameter beyond
    /// its plausible range, [`MAX_MASS`] and the others) is refused with the range.
    pub fn plausible(&mut self, p: impl Display + Copy, what: &str, v: f64, high: f64) {
        if v.is_finite() && v.abs() > high {
            self.fail(p, format!("{what} {v:e} is beyond the plausible range [-{high:e}, {high:e}]"));
        }
    }

    /// Each of `values` (when one per joint) within [`Check::plausible`]'s range.
    pub fn plausible_each(
        &mut self,
        p: impl Display + Copy,
        what: &str,
        values: &[f64],
        n: usize,
        high: f64,
    ) {
        if values.len() == n {
            for (i, v) in values.iter().enumerate() {
                self.plausible(format_args!("{p}/{i}"), what, *v, high);
            }
        }
    }

    /// A finite value outside `[low, high]` is refused with the range and why.
    pub fn within(&mut self, p: impl Display + Copy, what: &str, v: f64, low: f64, high: f64, why: &str) {
        if v.is_finite() && v > 0.0 && !(low..=high).contains(&v) {
            self.fail(p, format!("{what} {v:e} is outside the supported range [{low:e}, {high:e}]: {why}"));
        }
    }

    /// Each value at most `high` (when the length is right): beyond it a
    /// computed torque overflows f64 long before the run could mean anything.
    pub fn at_most_each(&mut self, p: impl Display + Copy, what: &str, v: &[f64], n: usize, high: f64) {
        if v.len() != n {
            return;
        }
        for (i, &x) in v.iter().enumerate() {
            if x.is_finite() && x.abs() > high {
                self.fail(
                    format_args!("{p}/{i}"),
                    format!("{what} {x:e} is beyond the plausible range [0, {high:e}]: torques computed from it overflow"),
                );
            }
        }
    }

    fn opt_positive(&mut self, p: impl Display + Copy, what: &str, v: Option<f64>) {
        if let Some(v) = v {
            self.positive(p, what, v);
        }
    }
}

pub(crate) fn positive_each(c: &mut Check, p: &dyn Display, w: &str, v: f64) {
    c.positive(p, w, v)
}
pub(crate) fn non_negative_each(c: &mut Check, p: &dyn Display, w: &str, v: f64) {
    c.non_negative(p, w, v)
}
pub(crate) fn finite_each(c: &mut Check, p: &dyn Display, w: &str, v: f64) {
    c.any_finite(p, w, v)
}

/// The smallest relative tolerance Dormand-Prince accepts (about 450 times f64's epsilon).
pub const MIN_RTOL: f64 = 1e-13;
/// The smallest absolute tolerance Dormand-Prince accepts.
pub const MIN_ATOL: f64 = 1e-20;
/// The largest controller gain accepted (any of Kp, Kv, Ki, the switching gain, the slope).
pub const MAX_GAIN: f64 = 1e9;

/// The plausible range of a physical parameter: masses up to 1e5 kg, lengths
/// (link lengths, DH offsets, centre-of-mass offsets) up to 1e3 m in magnitude,
/// inertias up to 1e6 kg m^2, gravity up to 1e3 m/s^2. Arms beyond these are
/// not robots, and their dynamics reach magnitudes where torques lose every digit.
pub const MAX_MASS: f64 = 1e5;
/// See [`MAX_MASS`].
pub const MAX_LENGTH: f64 = 1e3;
/// See [`MAX_MASS`].
pub const MAX_INERTIA: f64 = 1e6;
/// See [`MAX_MASS`].
pub const MAX_GRAVITY: f64 = 1e3;
/// The plausible range of a disturbance or friction torque (amplitudes, step
/// magnitudes, Coulomb and stiction levels, noise deviations, torque limits), N m,
/// and of a viscous coefficient, N m s/rad.
pub const MAX_TORQUE: f64 = 1e9;

impl SimulationSpec {
    /// Number of joints (of the nominal arm).
    pub fn dof(&self) -> usize {
        self.robot.nominal.dof()
    }

    /// True when the plant is the nominal model itself (the same arm, no payload, no parameter
    /// variations), measured without noise and controlled at every stage (no zero-order hold) by
    /// a law that evaluates M0(q) and H0(q, qdot) there
    /// ([`ControllerSpec::evaluates_nominal_dynamics`]). The run then takes the plant's M(q) and
    /// H from the controller's evaluation instead of computing them again
    /// ([`crate::sim::System::shares_dynamics`]), and its predicted cost counts one model.
    pub fn shares_nominal_dynamics(&self) -> bool {
        let robot = &self.robot;
        robot.actual == robot.nominal
            && robot.payload.is_none()
            && robot.variations.is_empty()
            && self.simulation.control_period.is_none()
            && !self.disturbances.iter().any(|d| matches!(d, DisturbanceSpec::MeasurementNoise { .. }))
            && self.controller.evaluates_nominal_dynamics()
    }

    /// Checks everything that can be checked without building the run; returns
    /// every problem found. Building the run (`sim::prepare`) adds the checks that
    /// need computation, such as the existence of the Riccati solution.
    pub fn validate(&self, limits: &Limits) -> Result<(), Vec<Problem>> {
        // A URDF beyond its limits is not parsed at all (the joint count needs a parse).
        let oversized: Vec<Problem> =
            [("/robot/nominal", &self.robot.nominal), ("/robot/actual", &self.robot.actual)]
                .into_iter()
                .filter_map(|(p, arm)| match arm {
                    ArmSpec::Urdf(u) => limits.check_urdf(&format!("{p}/urdf"), &u.urdf).err(),
                    _ => None,
                })
                .collect();
        if !oversized.is_empty() {
            return Err(oversized);
        }
        let mut c = Check::default();
        let n = self.dof();
        self.check_robot(&mut c, n, limits);
        c.joints_unknown |= !structure_known(&self.robot.nominal);
        c.joints("/initial_state/q", "initial position", &self.initial_state.q, n, finite_each);
        c.joints("/initial_state/qdot", "initial velocity", &self.initial_state.qdot, n, finite_each);
        check_trajectory(&mut c, &self.trajectory, n);
        for (i, d) in self.disturbances.iter().enumerate() {
            check_disturbance(&mut c, &format!("/disturbances/{i}"), d, n);
        }
        let context = super::controller::ControllerContext {
            n,
            parameters: self.robot.nominal.parameter_count(n),
            control_period: self.simulation.control_period,
        };
        super::controller::check_controller(&mut c, &self.controller, &context, limits);
        self.check_simulation(&mut c, n, limits);
        if let Err(problems) = check_tags("", self.name.as_deref(), &self.labels) {
            c.problems.extend(problems);
        }
        c.positive("/metrics/tail_window", "tail window", self.metrics.tail_window);
        c.positive("/metrics/settling_band", "settling band", self.metrics.settling_band);
        if c.problems.is_empty() {
            self.check_cost(&mut c, limits.max_run_cost_s, "per run");
        }
        if c.problems.is_empty() { Ok(()) } else { Err(c.problems) }
    }

    /// Refuses a (valid) spec whose predicted cost exceeds `limit` CPU-seconds,
    /// saying the estimate, the limit and what drives it, at the field to change.
    pub(crate) fn check_cost(&self, c: &mut Check, limit: f64, which: &str) {
        if crate::spec::cost::RunCost::cpu_s_of(self) > limit {
            let cost = crate::spec::cost::RunCost::of(self);
            c.fail(cost.pointer.clone(), cost.refusal(limit, which));
        }
    }

    fn check_robot(&self, c: &mut Check, n: usize, limits: &Limits) {
        for (p, arm) in [("/robot/nominal", &self.robot.nominal), ("/robot/actual", &self.robot.actual)] {
            let joints = arm.dof();
            if joints > limits.max_joints {
                c.fail(
                    p,
                    format!(
                        "the arm has {joints} joints, more than the limit of {} (its cost per step grows with n^2 to n^3)",
                        limits.max_joints
                    ),
                );
                c.joints_unknown = true;
            }
        }
        if c.joints_unknown {
            return;
        }
        check_arm(c, "/robot/nominal", &self.robot.nominal);
        check_arm(c, "/robot/actual", &self.robot.actual);
        let both_known = structure_known(&self.robot.nominal) && structure_known(&self.robot.actual);
        if both_known && self.robot.actual.dof() != n {
            c.fail(
                "/robot/actual",
                format!("actual arm has {} joints, nominal has {n}", self.robot.actual.dof()),
            );
        }
        if let Some(p) = &self.robot.payload {
            c.positive("/robot/payload/mass", "payload mass", p.mass);
            c.plausible("/robot/payload/mass", "payload mass", p.mass, MAX_MASS);
            c.non_negative("/robot/payload/inertia", "payload inertia", p.inertia);
            c.plausible("/robot/payload/inertia", "payload inertia", p.inertia, MAX_INERTIA);
            c.non_negative("/robot/payload/attach_at", "attach time", p.attach_at);
            if let Some(d) = p.detach_at
                && !(d.is_finite() && d > p.attach_at)
            {
                c.fail(
                    "/robot/payload/detach_at",
                    format!("detach time must be after attach time {}, got {d}", p.attach_at),
                );
            }
        }
        if matches!(self.robot.actual, ArmSpec::Urdf(_)) && !self.robot.variations.is_empty() {
            c.fail(
                "/robot/variations",
                "parameter variations are supported for two_link_planar and serial arms",
            );
            return;
        }
        for (i, v) in self.robot.variations.iter().enumerate() {
            let p = format!("/robot/variations/{i}");
            let base_value = match variation_base(&self.robot.actual, v.parameter()) {
                Ok(value) => value,
                Err((suffix, message)) => {
                    c.fail(format!("{p}/parameter{suffix}"), message);
                    continue;
                }
            };
            match v {
                ParameterVariation::Step { at, value, .. } => {
                    c.non_negative(format_args!("{p}/at"), "step time", *at);
                    c.positive(format_args!("{p}/value"), "parameter value", *value);
                }
                ParameterVariation::Sinusoid { amplitude, frequency, phase, .. } => {
                    let p0 = base_value;
                    c.any_finite(format_args!("{p}/phase"), "phase", *phase);
                    c.non_negative(format_args!("{p}/frequency"), "frequency", *frequency);
                    if !(amplitude.is_finite() && amplitude.abs() < p0) {
                        c.fail(
                            format!("{p}/amplitude"),
                            format!(
                                "amplitude must be finite and smaller than the base value {p0} so the parameter stays positive, got {amplitude}"
                            ),
                        );
                    }
                }
            }
        }
    }

    fn check_simulation(&self, c: &mut Check, n: usize, limits: &Limits) {
        let s = &self.simulation;
        c.positive("/simulation/t_end", "end time", s.t_end);
        c.positive("/simulation/dt", "time step", s.dt);
        c.positive("/simulation/rtol", "relative tolerance", s.rtol);
        c.positive("/simulation/atol", "absolute tolerance", s.atol);
        if s.integrator == IntegratorKind::DormandPrince45 {
            c.within(
                "/simulation/rtol",
                "relative tolerance",
                s.rtol,
                MIN_RTOL,
                1.0,
                "below it the error estimate is f64 rounding and the step size collapses",
            );
            c.within(
                "/simulation/atol",
                "absolute tolerance",
                s.atol,
                MIN_ATOL,
                1e3,
                "below it the error estimate is f64 rounding and the step size collapses",
            );
        }
        c.opt_positive("/simulation/max_step", "maximum step", s.max_step);
        c.positive("/simulation/divergence_limit", "divergence limit", s.divergence_limit);
        if let Some(limit) = &s.torque_limit {
            c.joints("/simulation/torque_limit", "torque limit", limit, n, positive_each);
            c.plausible_each("/simulation/torque_limit", "torque limit", limit, n, MAX_TORQUE);
        }
        if !(s.t_end > 0.0 && s.dt > 0.0 && s.t_end.is_finite() && s.dt.is_finite()) {
            return;
        }
        if s.dt > s.t_end {
            // A step longer than the run records nothing past t = 0 (and its record period,
            // `record.every` steps, can overflow to infinity).
            c.fail(
                "/simulation/dt",
                format!("the time step {} s is longer than the run (t_end = {} s)", s.dt, s.t_end),
            );
            return;
        }
        let fixed = s.integrator != IntegratorKind::DormandPrince45;
        let steps = s.planned_steps();
        if fixed && steps > limits.max_steps as f64 {
            c.fail(
                "/simulation/dt",
                format!(
                    "t_end / dt = {steps} steps exceeds the limit of {} steps; use a larger dt or a shorter t_end",
                    limits.max_steps
                ),
            );
        }
        if let Some(period) = s.control_period {
            c.positive("/simulation/control_period", "control period", period);
            if fixed && period > 0.0 && !is_multiple(period, s.dt) {
                c.fail(
                    "/simulation/control_period",
                    format!("control period {period} s must be a whole multiple of dt = {} s", s.dt),
                );
            }
        }
        self.check_record(c, fixed, limits);
    }

    fn check_record(&self, c: &mut Check, fixed: bool, limits: &Limits) {
        let r = &self.record;
        let s = &self.simulation;
        if r.every == 0 {
            c.fail("/record/every", "record interval must be at least 1 step, got 0");
            return;
        }
        if let Some(period) = r.period {
            c.positive("/record/period", "record period", period);
            if !(period > 0.0 && period.is_finite()) {
                return;
            }
            if fixed && !is_multiple(period, s.dt) {
                c.fail(
                    "/record/period",
                    format!("record period {period} s must be a whole multiple of dt = {} s", s.dt),
                );
            }
        }
        if let Some(segment) = r.spectrum_segment {
            let at = "/record/spectrum_segment";
            if !(MIN_SPECTRUM_SEGMENT..=MAX_SPECTRUM_SEGMENT).contains(&segment) {
                c.fail(
                    at,
                    format!(
                        "a spectrum segment of {segment} samples is outside the range \
                         [{MIN_SPECTRUM_SEGMENT}, {MAX_SPECTRUM_SEGMENT}]"
                    ),
                );
            } else if !fixed {
                c.fail(at, "the torque spectrum needs a fixed-step integrator (one sample per step of dt)");
            } else if segment as f64 > s.planned_steps() + 1.0 {
                c.fail(
                    at,
                    format!(
                        "a segment of {segment} samples is longer than the run's {} steps + 1; shorten it or run longer",
                        s.planned_steps()
                    ),
                );
            }
        }
        let samples = self.recorded_samples();
        if samples > limits.max_recorded_samples as f64 {
            let at = if r.period.is_some() { "/record/period" } else { "/record/every" };
            c.fail(
                at,
                format!(
                    "{samples} recorded samples exceed the limit of {}; record less often",
                    limits.max_recorded_samples
                ),
            );
        }
        let values = samples * self.recorded_columns() as f64;
        if values > limits.max_response_values as f64 {
            let at = if r.period.is_some() { "/record/period" } else { "/record/every" };
            c.fail(
                at,
                format!(
                    "{samples} samples of {} columns are {values} recorded values, more than the limit of {} \
                     in one answer; record fewer series (/record/series) or less often",
                    self.recorded_columns(),
                    limits.max_response_values
                ),
            );
        } else if let Some(segment) = r.spectrum_segment {
            let bins = (self.dof() as f64 + 1.0) * (segment / 2 + 1) as f64;
            if values + bins > limits.max_response_values as f64 {
                c.fail(
                    "/record/spectrum_segment",
                    format!(
                        "{values} recorded values and {bins} spectrum values are more than the limit of {} in one \
                         answer; a shorter segment, fewer series (/record/series) or a sparser record",
                        limits.max_response_values
                    ),
                );
            }
        }
    }
}

impl SimulationSpec {
    /// Samples on the record grid: every `record.period` s, or every
    /// `record.every` steps, from t = 0 to t_end.
    pub fn recorded_samples(&self) -> f64 {
        let period = self.record.period.unwrap_or(self.record.every as f64 * self.simulation.dt);
        (self.simulation.t_end / period).floor() + 1.0
    }

    /// Columns of the recorded series at most, `t` included: one per joint of each
    /// per-joint series (per model parameter for `theta_hat`), one per scalar series.
    pub fn recorded_columns(&self) -> usize {
        let n = self.dof();
        let width = |name: &SeriesName| match name {
            SeriesName::ThetaHat => self.robot.nominal.parameter_count(n),
            name if name.kinematic() => 3 * (n + 1),
            name if name.scalar() => 1,
            _ => n,
        };
        1 + self.record.series.iter().map(width).sum::<usize>()
    }
}

/// Fewest samples in a torque-spectrum segment.
pub const MIN_SPECTRUM_SEGMENT: u64 = 8;
/// Most samples in a torque-spectrum segment: per joint a buffer of this many
/// samples (512 KiB), and half as many bins in the answer.
pub const MAX_SPECTRUM_SEGMENT: u64 = 1 << 16;

/// True when `a` is a whole multiple of `b` (to a relative 1e-9).
pub(crate) fn is_multiple(a: f64, b: f64) -> bool {
    let k = (a / b).round();
    k >= 1.0 && ((a - k * b).abs() <= 1e-9 * a.abs())
}

/// True when the arm's joints are known: its description builds a chain (a
/// refused URDF has none, and its problem is reported once, at `/urdf`).
pub fn structure_known(arm: &ArmSpec) -> bool {
    match arm {
        ArmSpec::Urdf(u) => crate::model::chain_from_urdf(&u.urdf, &u.locked_joints, u.gravity).is_ok(),
        ArmSpec::Serial(s) => !s.links.is_empty(),
        ArmSpec::TwoLinkPlanar(_) => true,
    }
}

fn check_arm(c: &mut Check, p: &str, arm: &ArmSpec) {
    match arm {
        ArmSpec::Serial(s) => check_serial(c, p, s),
        ArmSpec::Urdf(u) => {
            for (k, g) in u.gravity.iter().enumerate() {
                c.any_finite(format_args!("{p}/gravity/{k}"), "gravity", *g);
            }
            match crate::model::chain_from_urdf(&u.urdf, &u.locked_joints, u.gravity) {
                Err(e) => c.fail(format!("{p}/urdf"), e),
                Ok(chain) => {
                    if let Some(why) = chain.implausible(MAX_MASS, MAX_LENGTH, MAX_INERTIA) {
                        c.fail(format!("{p}/urdf"), why);
                    }
                }
            }
            for (k, g) in u.gravity.iter().enumerate() {
                c.plausible(format_args!("{p}/gravity/{k}"), "gravity", *g, MAX_GRAVITY);
            }
        }
        ArmSpec::TwoLinkPlanar(t) => {
            c.positive(format_args!("{p}/m1"), "mass", t.m1);
            c.positive(format_args!("{p}/m2"), "mass", t.m2);
            c.positive(format_args!("{p}/l1"), "length", t.l1);
            c.positive(format_args!("{p}/l2"), "length", t.l2);
            let why = "inertia (must be positive definite)";
            c.positive(format_args!("{p}/i1"), why, t.i1);
            c.positive(format_args!("{p}/i2"), why, t.i2);
            for (name, v, high) in [
                ("m1", t.m1, MAX_MASS),
                ("m2", t.m2, MAX_MASS),
                ("l1", t.l1, MAX_LENGTH),
                ("l2", t.l2, MAX_LENGTH),
                ("i1", t.i1, MAX_INERTIA),
                ("i2", t.i2, MAX_INERTIA),
                ("lc1", t.lc1.unwrap_or(0.0), MAX_LENGTH),
                ("lc2", t.lc2.unwrap_or(0.0), MAX_LENGTH),
                ("g", t.g, MAX_GRAVITY),
            ] {
                c.plausible(format_args!("{p}/{name}"), name, v, high);
            }
            if let Some(v) = t.lc1 {
                c.non_negative(format_args!("{p}/lc1"), "centre-of-mass offset", v);
            }
            if let Some(v) = t.lc2 {
                c.non_negative(format_args!("{p}/lc2"), "centre-of-mass offset", v);
            }
            c.any_finite(format_args!("{p}/g"), "gravity", t.g);
        }
    }
}

fn needs_two_joints(c: &mut Check, p: &str, what: &str, n: usize) {
    // An arm whose joints are not known (a URDF that does not read) has its own problem.
    if n != 2 && !c.joints_unknown {
        c.fail(p, format!("{what} is defined for two joints only, the arm has {n}"));
    }
}

fn check_trajectory(c: &mut Check, t: &TrajectorySpec, n: usize) {
    let p = "/trajectory";
    match t {
        TrajectorySpec::Paper {} => needs_two_joints(c, p, "the paper's trajectory", n),
        TrajectorySpec::Sinusoids { joints } => {
            for (j, s) in per_joint(c, p, joints, n, |s| s.offset) {
                check_components(c, &format!("{p}/joints/{j}/components"), &s.components);
            }
        }
        TrajectorySpec::Fourier { period, joints } => {
            c.positive(format_args!("{p}/period"), "period", *period);
            for (j, s) in per_joint(c, p, joints, n, |s| s.offset) {
                let pj = format!("{p}/joints/{j}");
                if s.a.len() != s.b.len() {
                    c.fail(
                        format!("{pj}/b"),
                        format!("needs one coefficient per harmonic of a ({}), got {}", s.a.len(), s.b.len()),
                    );
                }
                for (name, values) in [("a", &s.a), ("b", &s.b)] {
                    for (l, v) in values.iter().enumerate() {
                        c.any_finite(format_args!("{pj}/{name}/{l}"), "Fourier coefficient", *v);
                    }
                }
            }
        }
        TrajectorySpec::Quintic { start, goal, duration, t0 } => {
            c.joints(format_args!("{p}/start"), "start position", start, n, finite_each);
            c.joints(format_args!("{p}/goal"), "goal position", goal, n, finite_each);
            c.positive(format_args!("{p}/duration"), "duration", *duration);
            c.non_negative(format_args!("{p}/t0"), "start time", *t0);
        }
        TrajectorySpec::Spline { times, points } => check_spline(c, p, times, points, n),
        TrajectorySpec::Constant { position } => {
            c.joints(format_args!("{p}/position"), "set point", position, n, finite_each);
        }
    }
}

/// A periodic trajectory's per-joint entries: one per joint, each offset finite; the entries
/// with their index, for the checks of their own kind.
fn per_joint<'a, T>(
    c: &mut Check,
    p: &str,
    joints: &'a [T],
    n: usize,
    offset: impl Fn(&T) -> f64,
) -> std::iter::Enumerate<std::slice::Iter<'a, T>> {
    if joints.len() != n {
        c.fail(format!("{p}/joints"), format!("needs one entry per joint ({n}), got {}", joints.len()));
    }
    for (j, s) in joints.iter().enumerate() {
        c.any_finite(format_args!("{p}/joints/{j}/offset"), "offset", offset(s));
    }
    joints.iter().enumerate()
}

fn check_components(c: &mut Check, p: &str, components: &[SinusoidComponent]) {
    for (k, s) in components.iter().enumerate() {
        c.any_finite(format_args!("{p}/{k}/amplitude"), "amplitude", s.amplitude);
        c.any_finite(format_args!("{p}/{k}/omega"), "angular frequency", s.omega);
        c.any_finite(format_args!("{p}/{k}/phase"), "phase", s.phase);
    }
}

fn check_spline(c: &mut Check, p: &str, times: &[f64], points: &[Vec<f64>], n: usize) {
    if times.len() < 2 {
        c.fail(format!("{p}/times"), format!("a spline needs at least two waypoints, got {}", times.len()));
    }
    if points.len() != times.len() {
        c.fail(
            format!("{p}/points"),
            format!("needs one point per waypoint time ({}), got {}", times.len(), points.len()),
        );
    }
    for (k, w) in times.windows(2).enumerate() {
        if w[1].partial_cmp(&w[0]) != Some(std::cmp::Ordering::Greater) {
            c.fail(
                format!("{p}/times/{}", k + 1),
                format!("waypoint times must increase strictly, got {} after {}", w[1], w[0]),
            );
        }
    }
    for (k, &t) in times.iter().enumerate() {
        c.non_negative(format_args!("{p}/times/{k}"), "waypoint time", t);
    }
    for (k, pt) in points.iter().enumerate() {
        c.joints(format_args!("{p}/points/{k}"), "waypoint", pt, n, finite_each);
    }
}

fn check_disturbance(c: &mut Check, p: &str, d: &DisturbanceSpec, n: usize) {
    let f = |name: &str| format!("{p}/{name}");
    let torques: Vec<(&str, &str, &Vec<f64>)> = match d {
        DisturbanceSpec::Sinusoid { amplitude, .. } => vec![("amplitude", "amplitude", amplitude)],
        DisturbanceSpec::Step { magnitude, .. } => vec![("magnitude", "step magnitude", magnitude)],
        DisturbanceSpec::Viscous { coefficient } => vec![("coefficient", "viscous coefficient", coefficient)],
        DisturbanceSpec::Coulomb { level, .. } => vec![("level", "Coulomb level", level)],
        DisturbanceSpec::Stribeck { coulomb, stiction, .. } => {
            vec![("coulomb", "Coulomb level", coulomb), ("stiction", "stiction level", stiction)]
        }
        DisturbanceSpec::TorqueNoise { std, .. } => vec![("std", "standard deviation", std)],
        _ => Vec::new(),
    };
    for (name, what, values) in torques {
        c.plausible_each(&f(name), what, values, n, MAX_TORQUE);
    }
    match d {
        DisturbanceSpec::Paper {} => needs_two_joints(c, p, "the paper's disturbance", n),
        DisturbanceSpec::Sinusoid { amplitude, omega, phase } => {
            c.joints(&f("amplitude"), "amplitude", amplitude, n, finite_each);
            c.joints(&f("omega"), "angular frequency", omega, n, finite_each);
            if let Some(phase) = phase {
                c.joints(&f("phase"), "phase", phase, n, finite_each);
            }
        }
        DisturbanceSpec::Step { magnitude, at } => {
            c.joints(&f("magnitude"), "step magnitude", magnitude, n, finite_each);
            c.non_negative(&f("at"), "step time", *at);
        }
        DisturbanceSpec::Viscous { coefficient } => {
            c.joints(&f("coefficient"), "viscous coefficient", coefficient, n, non_negative_each);
        }
        DisturbanceSpec::Coulomb { level, sharpness } => {
            c.joints(&f("level"), "Coulomb level", level, n, non_negative_each);
            c.positive(&f("sharpness"), "sharpness", *sharpness);
        }
        DisturbanceSpec::Stribeck { coulomb, stiction, stribeck_velocity, viscous, sharpness } => {
            c.joints(&f("coulomb"), "Coulomb level", coulomb, n, non_negative_each);
            c.joints(&f("stiction"), "stiction level", stiction, n, non_negative_each);
            c.joints(&f("stribeck_velocity"), "Stribeck velocity", stribeck_velocity, n, positive_each);
            if let Some(v) = viscous {
                c.joints(&f("viscous"), "viscous coefficient", v, n, non_negative_each);
            }
            c.positive(&f("sharpness"), "sharpness", *sharpness);
        }
        DisturbanceSpec::TorqueNoise { std, sample_period, .. } => {
            c.joints(&f("std"), "standard deviation", std, n, non_negative_each);
            c.positive(&f("sample_period"), "sample period", *sample_period);
        }
        DisturbanceSpec::MeasurementNoise { q_std, qdot_std, sample_period, .. } => {
            c.joints(&f("q_std"), "standard deviation", q_std, n, non_negative_each);
            c.joints(&f("qdot_std"), "standard deviation", qdot_std, n, non_negative_each);
            c.positive(&f("sample_period"), "sample period", *sample_period);
        }
    }
}

/// The value before any variation of the parameter a variation names, or where
/// (below `/parameter`) and why it does not apply to this arm.
fn variation_base(arm: &ArmSpec, parameter: ArmParameter) -> Result<f64, (&'static str, String)> {
    match (arm, parameter) {
        (ArmSpec::TwoLinkPlanar(_), ArmParameter::LinkMass(_)) => {
            Err(("", "link_mass is for serial arms; the elbow has m1, m2, i1, i2".into()))
        }
        (ArmSpec::TwoLinkPlanar(base), named) => Ok(base.parameter(named)),
        (ArmSpec::Serial(s), ArmParameter::LinkMass(k)) => match s.links.get(k) {
            Some(link) if link.mass > 0.0 => Ok(link.mass),
            _ => Err((
                "/link_mass",
                format!("needs a link with positive mass (the arm has {} links), got {k}", s.links.len()),
            )),
        },
        _ => Err(("", "a serial arm varies link masses: {\"link_mass\": i}".into())),
    }
}

fn check_serial(c: &mut Check, p: &str, s: &SerialArmSpec) {
    if s.links.is_empty() {
        c.fail(format!("{p}/links"), "a serial arm needs at least one link");
    }
    for (k, g) in s.gravity.iter().enumerate() {
        c.any_finite(format_args!("{p}/gravity/{k}"), "gravity", *g);
        c.plausible(format_args!("{p}/gravity/{k}"), "gravity", *g, MAX_GRAVITY);
    }
    for (i, l) in s.links.iter().enumerate() {
        let at = |f: &str| format!("{p}/links/{i}/{f}");
        for (name, v) in [("a", l.a), ("alpha", l.alpha), ("d", l.d), ("theta", l.theta)] {
            c.any_finite(&at(name), "DH parameter", v);
        }
        c.plausible(&at("a"), "link length a", l.a, MAX_LENGTH);
        c.plausible(&at("d"), "link offset d", l.d, MAX_LENGTH);
        c.plausible(&at("mass"), "mass", l.mass * l.mass_scale, MAX_MASS);
        for (k, v) in l.com.iter().enumerate() {
            c.plausible(format_args!("{p}/links/{i}/com/{k}"), "centre of mass", *v, MAX_LENGTH);
        }
        for (k, v) in l.inertia.iter().enumerate() {
            c.plausible(format_args!("{p}/links/{i}/inertia/{k}"), "inertia", *v, MAX_INERTIA);
        }
        c.plausible(&at("motor_inertia"), "motor inertia", l.motor_inertia, MAX_INERTIA);
        c.non_negative(&at("mass"), "mass", l.mass);
        c.positive(&at("mass_scale"), "mass scale", l.mass_scale);
        for (k, v) in l.com.iter().enumerate() {
            c.any_finite(format_args!("{p}/links/{i}/com/{k}"), "centre of mass", *v);
        }
        c.non_negative(&at("motor_inertia"), "motor inertia", l.motor_inertia);
        if !(l.gear_ratio.is_finite() && l.gear_ratio != 0.0) {
            c.fail(
                at("gear_ratio"),
                format!("the gear ratio must be a finite non-zero number, got {}", l.gear_ratio),
            );
        }
        c.non_negative(&at("viscous_friction"), "viscous friction", l.viscous_friction);
        c.non_negative(
            &at("coulomb_friction/0"),
            "Coulomb friction for positive velocity",
            l.coulomb_friction[0],
        );
        if !(l.coulomb_friction[1].is_finite() && l.coulomb_friction[1] <= 0.0) {
            c.fail(
                at("coulomb_friction/1"),
                format!("Coulomb friction for negative velocity must be <= 0, got {}", l.coulomb_friction[1]),
            );
        }
        check_inertia_tensor(c, &at("inertia"), &l.inertia);
    }
}

/// A link's inertia tensor [Ixx, Iyy, Izz, Ixy, Ixz, Iyz] must be symmetric
/// positive semi-definite (a link that only spins about one axis, such as the
/// PUMA 560's first, may publish zeros for the others).
fn check_inertia_tensor(c: &mut Check, pointer: &str, m: &[f64; 6]) {
    let tensor = nalgebra::Matrix3::new(m[0], m[3], m[4], m[3], m[1], m[5], m[4], m[5], m[2]);
    let scale = m.iter().fold(0.0_f64, |a, v| a.max(v.abs()));
    let semi_definite = m.iter().all(|v| v.is_finite())
        && tensor.symmetric_eigenvalues().iter().all(|&e| e >= -1e-12 * scale.max(f64::MIN_POSITIVE));
    if !semi_definite {
        c.fail(pointer, format!("the inertia tensor must be positive semi-definite, got {m:?}"));
    }
}

/// Checks a name and labels (at `prefix` + `/name`, `/labels/KEY`).
pub fn check_tags(
    prefix: &str,
    name: Option<&str>,
    labels: &std::collections::BTreeMap<String, String>,
) -> Result<(), Vec<Problem>> {
    let mut problems = Vec::new();
    if let Some(name) = name
        && name.chars().count() > 200
    {
        problems.push(Problem::new(
            format!("{prefix}/name"),
            format!("a name has at most 200 characters, got {}", name.chars().count()),
        ));
    }
    if labels.len() > 32 {
        problems.push(Problem::new(
            format!("{prefix}/labels"),
            format!("at most 32 labels, got {}", labels.len()),
        ));
    }
    for (key, value) in labels {
        let at = format!("{prefix}/labels/{}", super::escape_token(key));
        let good_key = !key.is_empty()
            && key.len() <= 64
            && key.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'));
        if !good_key {
            problems.push(Problem::new(&at, "a label key is 1 to 64 letters, digits, `_`, `-` or `.`"));
        }
        if value.chars().count() > 100 {
            problems.push(Problem::new(
                &at,
                format!("a label value has at most 100 characters, got {}", value.chars().count()),
            ));
        }
    }
    if problems.is_empty() { Ok(()) } else { Err(problems) }
}
