//! Velocities and accelerations a log lacks, from its positions: a zero-phase low-pass filter
//! (a second-order Butterworth section from the `biquad` crate, run forward then backward, so a
//! fourth-order magnitude response with no delay) and central differences. The torques go
//! through the same filter ("parallel filtering", Gautier 1997), so that both sides of
//! tau = Y theta see the same bandwidth. Samples within a few filter time constants of either
//! end are dropped: there the filter's start-up and the one-sided differences are not exact.

use biquad::{Biquad, Coefficients, DirectForm2Transposed, Q_BUTTERWORTH_F64, ToHertz, Type};

use super::Problem;
use super::log::Log;

/// How far the sample intervals may stray from their mean (relative) for a log whose
/// derivatives are estimated: the filter and the differences assume uniform sampling.
const UNIFORM_WITHIN: f64 = 1e-3;

/// A log with every series present, ready to fit.
#[derive(Debug, Clone, PartialEq)]
pub struct Prepared {
    /// Time of each sample kept.
    pub t: Vec<f64>,
    /// Per joint, per sample.
    pub q: Vec<Vec<f64>>,
    /// Per joint, per sample.
    pub qdot: Vec<Vec<f64>>,
    /// Per joint, per sample.
    pub qddot: Vec<Vec<f64>>,
    /// Per joint, per sample.
    pub tau: Vec<Vec<f64>>,
    /// The filter's cutoff, Hz, when derivatives were estimated (None: every series logged).
    pub cutoff_hz: Option<f64>,
    /// Samples dropped at each end.
    pub trimmed: usize,
    /// Joint j's equation at a sample is left out of the fit where |qdot_j| is below this
    /// (rad/s or m/s): 0 when velocities were logged.
    pub dead_band: f64,
}

/// `log` with its missing derivatives estimated (filter cutoff `cutoff_hz`).
pub fn prepare(log: &Log, cutoff_hz: f64, dead_band: f64) -> Result<Prepared, Vec<Problem>> {
    if let (Some(qdot), Some(qddot)) = (&log.qdot, &log.qddot) {
        return Ok(Prepared {
            t: log.t.clone(),
            q: log.q.clone(),
            qdot: qdot.clone(),
            qddot: qddot.clone(),
            tau: log.tau.clone(),
            cutoff_hz: None,
            trimmed: 0,
            dead_band: 0.0,
        });
    }
    let n = log.t.len();
    let dt = (log.t[n - 1] - log.t[0]) / (n - 1) as f64;
    let mut problems = Vec::new();
    if let Some(row) = (1..n).find(|&k| ((log.t[k] - log.t[k - 1]) - dt).abs() > UNIFORM_WITHIN * dt) {
        problems.push(Problem::cell(
            "t",
            row,
            format!(
                "is {} s after the row before, where the log's mean interval is {dt} s: velocities and \
                 accelerations are estimated only from uniformly sampled positions (or log qdot and qddot)",
                log.t[row] - log.t[row - 1]
            ),
        ));
    }
    let nyquist = 0.5 / dt;
    if !(cutoff_hz > 0.0 && cutoff_hz < nyquist) {
        problems.push(Problem::setting(
            "cutoff_hz",
            format!("is {cutoff_hz} Hz; it must lie between 0 and the log's Nyquist frequency, {nyquist} Hz"),
        ));
    }
    let trimmed = ((2.0 / (cutoff_hz * dt)).ceil() as usize).max(2);
    if n <= 2 * trimmed + 3 {
        problems.push(Problem::log(format!(
            "has {n} rows; estimating derivatives drops {trimmed} at each end (two periods of the {cutoff_hz} Hz \
             cutoff), which leaves too few"
        )));
    }
    if !problems.is_empty() {
        return Err(problems);
    }
    let coefficients =
        Coefficients::<f64>::from_params(Type::LowPass, (1.0 / dt).hz(), cutoff_hz.hz(), Q_BUTTERWORTH_F64)
            .expect("the cutoff is below Nyquist (checked)");
    let smooth = |x: &[f64]| zero_phase(coefficients, x, trimmed);
    let q: Vec<Vec<f64>> = log.q.iter().map(|x| smooth(x)).collect();
    let qdot: Vec<Vec<f64>> = match &log.qdot {
        Some(v) => v.iter().map(|x| smooth(x)).collect(),
        None => q.iter().map(|x| derivative(x, dt)).collect(),
    };
    let qddot: Vec<Vec<f64>> = qdot.iter().map(|x| derivative(x, dt)).collect();
    let tau = &log.tau;
    let keep = |x: &[f64]| x[trimmed..n - trimmed].to_vec();
    Ok(Prepared {
        t: keep(&log.t),
        q: q.iter().map(|x| keep(x)).collect(),
        qdot: qdot.iter().map(|x| keep(x)).collect(),
        qddot: qddot.iter().map(|x| keep(x)).collect(),
        tau: tau.iter().map(|x| keep(x)).collect(),
        cutoff_hz: Some(cutoff_hz),
        trimmed,
        dead_band,
    })
}

/// `x` filtered forward then backward, each pass started on `pad` samples of its signal
/// reflected about its first value (odd extension, as `filtfilt` does), so it starts in step.
fn zero_phase(coefficients: Coefficients<f64>, x: &[f64], pad: usize) -> Vec<f64> {
    let pass = |x: &[f64]| -> Vec<f64> {
        let pad = pad.min(x.len() - 1);
        let mut filter = DirectForm2Transposed::<f64>::new(coefficients);
        // Settle on the first value of the extension, then run through it and the signal.
        let start = 2.0 * x[0] - x[pad];
        for _ in 0..(4 * pad).max(64) {
            filter.run(start);
        }
        for k in (1..=pad).rev() {
            filter.run(2.0 * x[0] - x[k]);
        }
        x.iter().map(|v| filter.run(*v)).collect()
    };
    let mut forward = pass(x);
    forward.reverse();
    let mut backward = pass(&forward);
    backward.reverse();
    backward
}

/// Central differences (one-sided at the ends, which are trimmed afterwards).
fn derivative(x: &[f64], dt: f64) -> Vec<f64> {
    let n = x.len();
    (0..n)
        .map(|k| match k {
            0 => (x[1] - x[0]) / dt,
            k if k == n - 1 => (x[k] - x[k - 1]) / dt,
            k => (x[k + 1] - x[k - 1]) / (2.0 * dt),
        })
        .collect()
}
