//! Error and torque metrics, accumulated online at every integrator step
//! (trapezoidal rule), so memory does not grow with the number of steps.

use serde::{Deserialize, Serialize};

/// Per-joint metrics of one run (arrays indexed by joint).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Metrics {
    /// sqrt(1/T integral e^2 dt), rad.
    pub rms_error: Vec<f64>,
    /// RMS error over the tail window (the last `tail_window` seconds), rad.
    pub rms_error_tail: Vec<f64>,
    /// max |e|, rad.
    pub max_abs_error: Vec<f64>,
    /// max |e| over the tail window, rad.
    pub max_abs_error_tail: Vec<f64>,
    /// Integral of |e|, rad s.
    pub iae: Vec<f64>,
    /// Integral of e^2, rad^2 s.
    pub ise: Vec<f64>,
    /// Integral of t |e|, rad s^2.
    pub itae: Vec<f64>,
    /// |e| at the end of the run, rad.
    pub final_abs_error: Vec<f64>,
    /// First time after which |e| stays within the settling band, s; null if it never settles.
    pub settling_time: Vec<Option<f64>>,
    /// sqrt(1/T integral tau^2 dt), N m.
    pub rms_torque: Vec<f64>,
    /// max |tau|, N m.
    pub max_abs_torque: Vec<f64>,
    /// Total variation of tau per second, sum |tau_k - tau_k-1| / T, N m/s (a chattering index).
    pub torque_variation: Vec<f64>,
    /// Integral of tau^2, N^2 m^2 s.
    pub control_energy: Vec<f64>,
}

#[derive(Debug, Clone, Default)]
struct Joint {
    ise: f64,
    iae: f64,
    itae: f64,
    tail_ise: f64,
    max_e: f64,
    max_e_tail: f64,
    energy: f64,
    max_tau: f64,
    variation: f64,
    last_e: f64,
    last_tau: f64,
    settled_since: Option<f64>,
}

/// Online accumulator of [`Metrics`].
#[derive(Debug, Clone)]
pub struct MetricsAccumulator {
    joints: Vec<Joint>,
    tail_start: f64,
    band: f64,
    t_first: Option<f64>,
    t_last: f64,
}

impl MetricsAccumulator {
    /// For `n` joints, a run ending at `t_end`, a tail window and a settling band.
    pub fn new(n: usize, t_end: f64, tail_window: f64, band: f64) -> Self {
        Self {
            joints: vec![Joint::default(); n],
            tail_start: (t_end - tail_window).max(0.0),
            band,
            t_first: None,
            t_last: 0.0,
        }
    }

    /// Adds the sample (t, e, tau); samples come in increasing t.
    pub fn push(&mut self, t: f64, e: impl Iterator<Item = f64>, tau: &[f64]) {
        let first = self.t_first.is_none();
        let h = t - self.t_last;
        let in_tail = t >= self.tail_start - 1e-12;
        let segment_in_tail = !first && self.t_last >= self.tail_start - 1e-12;
        for ((j, e), &tau) in self.joints.iter_mut().zip(e).zip(tau) {
            let ae = e.abs();
            if !first {
                let trap = |a: f64, b: f64| 0.5 * (a + b) * h;
                j.ise += trap(j.last_e * j.last_e, e * e);
                j.iae += trap(j.last_e.abs(), ae);
                j.itae += trap(self.t_last * j.last_e.abs(), t * ae);
                j.energy += trap(j.last_tau * j.last_tau, tau * tau);
                j.variation += (tau - j.last_tau).abs();
                if segment_in_tail {
                    j.tail_ise += trap(j.last_e * j.last_e, e * e);
                }
            }
            j.max_e = j.max_e.max(ae);
            j.max_tau = j.max_tau.max(tau.abs());
            if in_tail {
                j.max_e_tail = j.max_e_tail.max(ae);
            }
            if ae > self.band {
                j.settled_since = None;
            } else if j.settled_since.is_none() {
                j.settled_since = Some(t);
            }
            j.last_e = e;
            j.last_tau = tau;
        }
        self.t_first.get_or_insert(t);
        self.t_last = t;
    }

    /// The metrics over everything pushed so far.
    pub fn finish(&self) -> Metrics {
        let span = self.t_last - self.t_first.unwrap_or(0.0);
        let tail_span = self.t_last - self.tail_start.max(self.t_first.unwrap_or(0.0));
        let per_time = |integral: f64, fallback: f64| {
            if span > 0.0 { integral / span } else { fallback }
        };
        let col = |f: &dyn Fn(&Joint) -> f64| self.joints.iter().map(f).collect::<Vec<_>>();
        Metrics {
            rms_error: col(&|j| per_time(j.ise, j.last_e * j.last_e).sqrt()),
            rms_error_tail: col(&|j| {
                if tail_span > 0.0 { (j.tail_ise / tail_span).sqrt() } else { j.last_e.abs() }
            }),
            max_abs_error: col(&|j| j.max_e),
            max_abs_error_tail: col(&|j| j.max_e_tail),
            iae: col(&|j| j.iae),
            ise: col(&|j| j.ise),
            itae: col(&|j| j.itae),
            final_abs_error: col(&|j| j.last_e.abs()),
            settling_time: self.joints.iter().map(|j| j.settled_since).collect(),
            rms_torque: col(&|j| per_time(j.energy, j.last_tau * j.last_tau).sqrt()),
            max_abs_torque: col(&|j| j.max_tau),
            torque_variation: col(&|j| per_time(j.variation, 0.0)),
            control_energy: col(&|j| j.energy),
        }
    }
}

impl Metrics {
    /// Metric `name` of one joint, as [`Metrics::by_name`] gives it, without copying the metric.
    pub fn at(&self, name: &str, joint: usize) -> Option<f64> {
        let values = match name {
            "rms_error" => &self.rms_error,
            "rms_error_tail" => &self.rms_error_tail,
            "max_abs_error" => &self.max_abs_error,
            "max_abs_error_tail" => &self.max_abs_error_tail,
            "iae" => &self.iae,
            "ise" => &self.ise,
            "itae" => &self.itae,
            "final_abs_error" => &self.final_abs_error,
            "settling_time" => return self.settling_time.get(joint).map(|s| s.unwrap_or(f64::INFINITY)),
            "rms_torque" => &self.rms_torque,
            "max_abs_torque" => &self.max_abs_torque,
            "torque_variation" => &self.torque_variation,
            "control_energy" => &self.control_energy,
            _ => return None,
        };
        values.get(joint).copied()
    }

    /// The per-joint values of a metric by its JSON name (settling time: null
    /// becomes +inf here, for comparisons only).
    pub fn by_name(&self, name: &str) -> Option<Vec<f64>> {
        Some(match name {
            "rms_error" => self.rms_error.clone(),
            "rms_error_tail" => self.rms_error_tail.clone(),
            "max_abs_error" => self.max_abs_error.clone(),
            "max_abs_error_tail" => self.max_abs_error_tail.clone(),
            "iae" => self.iae.clone(),
            "ise" => self.ise.clone(),
            "itae" => self.itae.clone(),
            "final_abs_error" => self.final_abs_error.clone(),
            "settling_time" => self.settling_time.iter().map(|s| s.unwrap_or(f64::INFINITY)).collect(),
            "rms_torque" => self.rms_torque.clone(),
            "max_abs_torque" => self.max_abs_torque.clone(),
            "torque_variation" => self.torque_variation.clone(),
            "control_energy" => self.control_energy.clone(),
            _ => return None,
        })
    }

    /// The unit of metric `name` (from [`Metrics::NAMES`]) at a revolute and at a prismatic joint.
    pub fn unit(name: &str) -> Option<crate::spec::Unit> {
        let per = |revolute, prismatic| Some(crate::spec::Unit { revolute, prismatic });
        match name {
            "rms_error" | "rms_error_tail" | "max_abs_error" | "max_abs_error_tail" | "final_abs_error" => {
                per("rad", "m")
            }
            "iae" => per("rad s", "m s"),
            "ise" => per("rad^2 s", "m^2 s"),
            "itae" => per("rad s^2", "m s^2"),
            "settling_time" => per("s", "s"),
            "rms_torque" | "max_abs_torque" => per("N m", "N"),
            "torque_variation" => per("N m/s", "N/s"),
            "control_energy" => per("N^2 m^2 s", "N^2 s"),
            _ => None,
        }
    }

    /// Names of every metric, in output order.
    pub const NAMES: [&'static str; 13] = [
        "rms_error",
        "rms_error_tail",
        "max_abs_error",
        "max_abs_error_tail",
        "iae",
        "ise",
        "itae",
        "final_abs_error",
        "settling_time",
        "rms_torque",
        "max_abs_torque",
        "torque_variation",
        "control_energy",
    ];
}
