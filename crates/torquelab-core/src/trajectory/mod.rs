//! Reference trajectories q_d(t) with analytic first and second derivatives.
//! Evaluation writes into caller buffers and never allocates.

use nalgebra::{DMatrix, DVector};

use crate::spec::{SinusoidSum, TrajectorySpec};

/// A desired joint trajectory.
#[derive(Debug, Clone)]
pub enum Trajectory {
    /// Section 4's q_d.
    Paper,
    /// Sums of sinusoids per joint.
    Sinusoids(Vec<SinusoidSum>),
    /// Quintic point-to-point.
    Quintic { start: Vec<f64>, goal: Vec<f64>, duration: f64, t0: f64 },
    /// C2 quintic spline through waypoints, one per joint.
    Spline(Vec<QuinticSpline>),
    /// A fixed set point.
    Constant(Vec<f64>),
}

/// The reference at one instant: q_d, qd_dot, qd_ddot.
#[derive(Debug, Clone)]
pub struct Reference {
    /// q_d, rad.
    pub q: DVector<f64>,
    /// qd_dot, rad/s.
    pub qdot: DVector<f64>,
    /// qd_ddot, rad/s^2.
    pub qddot: DVector<f64>,
}

impl Reference {
    /// Zeroed buffers for `n` joints.
    pub fn zeros(n: usize) -> Self {
        Self { q: DVector::zeros(n), qdot: DVector::zeros(n), qddot: DVector::zeros(n) }
    }
}

impl Trajectory {
    /// Builds a validated trajectory spec.
    pub fn from_spec(spec: &TrajectorySpec) -> Self {
        match spec {
            TrajectorySpec::Paper {} => Trajectory::Paper,
            TrajectorySpec::Sinusoids { joints } => Trajectory::Sinusoids(joints.clone()),
            TrajectorySpec::Fourier { period, joints } => {
                Trajectory::Sinusoids(joints.iter().map(|j| j.as_sinusoids(*period)).collect())
            }
            TrajectorySpec::Quintic { start, goal, duration, t0 } => {
                Trajectory::Quintic { start: start.clone(), goal: goal.clone(), duration: *duration, t0: *t0 }
            }
            TrajectorySpec::Spline { times, points } => {
                let n = points[0].len();
                Trajectory::Spline(
                    (0..n)
                        .map(|j| {
                            QuinticSpline::through(times, &points.iter().map(|p| p[j]).collect::<Vec<_>>())
                        })
                        .collect(),
                )
            }
            TrajectorySpec::Constant { position } => Trajectory::Constant(position.clone()),
        }
    }

    /// Evaluates q_d(t), qd_dot(t) and qd_ddot(t) into `r` at the time of `time`, taking sin t
    /// and cos t from it, which the other terms of that time (the paper's load torque) share.
    pub fn eval(&self, time: &mut TimeTrig, r: &mut Reference) {
        let t = time.t();
        match self {
            Trajectory::Paper => paper(time.sin_cos(), r),
            Trajectory::Sinusoids(joints) => {
                for (j, s) in joints.iter().enumerate() {
                    let (mut q, mut v, mut a) = (s.offset, 0.0, 0.0);
                    for c in &s.components {
                        let (sn, cs) = (c.omega * t + c.phase).sin_cos();
                        q += c.amplitude * sn;
                        v += c.amplitude * c.omega * cs;
                        a -= c.amplitude * c.omega * c.omega * sn;
                    }
                    (r.q[j], r.qdot[j], r.qddot[j]) = (q, v, a);
                }
            }
            Trajectory::Quintic { start, goal, duration, t0 } => {
                let s = ((t - t0) / duration).clamp(0.0, 1.0);
                let p = s * s * s * (10.0 + s * (-15.0 + 6.0 * s));
                let dp = 30.0 * s * s * (1.0 - s) * (1.0 - s);
                let ddp = 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s);
                for j in 0..start.len() {
                    let d = goal[j] - start[j];
                    r.q[j] = start[j] + d * p;
                    r.qdot[j] = d * dp / duration;
                    r.qddot[j] = d * ddp / (duration * duration);
                }
            }
            Trajectory::Spline(splines) => {
                for (j, s) in splines.iter().enumerate() {
                    (r.q[j], r.qdot[j], r.qddot[j]) = s.eval(t);
                }
            }
            Trajectory::Constant(p) => {
                for (j, &v) in p.iter().enumerate() {
                    (r.q[j], r.qdot[j], r.qddot[j]) = (v, 0.0, 0.0);
                }
            }
        }
    }
}

/// A time, with its sine and cosine computed when first asked: the paper's reference (eq. 25)
/// and the paper's load torque f = [sin t, cos t] call the same function with the same argument,
/// so they share one result and every value is what it would be alone. `System` makes one at
/// each new time, where it evaluates every term that depends on time alone.
#[derive(Debug, Clone, Copy)]
pub struct TimeTrig {
    t: f64,
    sin_cos: Option<(f64, f64)>,
}

impl TimeTrig {
    /// The time `t`, its sine and cosine not yet computed.
    pub fn at(t: f64) -> Self {
        Self { t, sin_cos: None }
    }

    /// The time.
    pub fn t(&self) -> f64 {
        self.t
    }

    /// (sin t, cos t), computed at the first call.
    #[inline]
    pub fn sin_cos(&mut self) -> (f64, f64) {
        let t = self.t;
        *self.sin_cos.get_or_insert_with(|| sin_cos_of(t))
    }
}

/// `t.sin_cos()`, kept out of line: inlined, the compiler takes the call for a cheap pure one
/// and makes it ahead of the check of `TimeTrig::sin_cos`, at every call, computed or not.
#[inline(never)]
fn sin_cos_of(t: f64) -> (f64, f64) {
    t.sin_cos()
}

/// q1d = 0.5 cos t + 0.2 sin 3t, q2d = -0.2 sin 2t - 0.5 cos t, from (sin t, cos t).
fn paper((s1, c1): (f64, f64), r: &mut Reference) {
    // Multiple-angle identities: one sin_cos instead of three.
    let (s2, c2) = (2.0 * s1 * c1, c1 * c1 - s1 * s1);
    let (s3, c3) = (s1 * (3.0 - 4.0 * s1 * s1), c1 * (4.0 * c1 * c1 - 3.0));
    r.q[0] = 0.5 * c1 + 0.2 * s3;
    r.qdot[0] = -0.5 * s1 + 0.6 * c3;
    r.qddot[0] = -0.5 * c1 - 1.8 * s3;
    r.q[1] = -0.2 * s2 - 0.5 * c1;
    r.qdot[1] = -0.4 * c2 + 0.5 * s1;
    r.qddot[1] = 0.8 * s2 + 0.5 * c1;
}

/// A C2 spline through waypoints, held constant outside them. Each segment is
/// a quintic matching position, velocity and acceleration at both ends: at
/// interior waypoints the velocity and acceleration of the clamped cubic spline
/// through the same points, at the first and last waypoint zero velocity and
/// zero acceleration, so that the hold before and after joins smoothly.
#[derive(Debug, Clone)]
pub struct QuinticSpline {
    times: Vec<f64>,
    /// Per segment: polynomial coefficients in s = (t - t_i) / h_i, lowest first.
    coefficients: Vec<[f64; 6]>,
}

impl QuinticSpline {
    /// The spline through (times[k], values[k]); times strictly increasing, at least two.
    pub fn through(times: &[f64], values: &[f64]) -> Self {
        let m = times.len();
        let (velocity, acceleration) = clamped_cubic_knots(times, values);
        let coefficients = (0..m - 1)
            .map(|i| {
                let h = times[i + 1] - times[i];
                let (v0, a0) = if i == 0 { (0.0, 0.0) } else { (velocity[i], acceleration[i]) };
                let (v1, a1) =
                    if i + 1 == m - 1 { (0.0, 0.0) } else { (velocity[i + 1], acceleration[i + 1]) };
                let (c0, c1, c2) = (values[i], v0 * h, 0.5 * a0 * h * h);
                let p = values[i + 1] - (c0 + c1 + c2);
                let v = v1 * h - (c1 + 2.0 * c2);
                let a = a1 * h * h - 2.0 * c2;
                [
                    c0,
                    c1,
                    c2,
                    10.0 * p - 4.0 * v + 0.5 * a,
                    -15.0 * p + 7.0 * v - a,
                    6.0 * p - 3.0 * v + 0.5 * a,
                ]
            })
            .collect();
        Self { times: times.to_vec(), coefficients }
    }

    /// (position, velocity, acceleration) at `t`.
    pub fn eval(&self, t: f64) -> (f64, f64, f64) {
        let last = self.times.len() - 1;
        if t <= self.times[0] {
            return (self.coefficients[0][0], 0.0, 0.0);
        }
        if t >= self.times[last] {
            let c = &self.coefficients[last - 1];
            return (c.iter().sum(), 0.0, 0.0);
        }
        let i = self.times.partition_point(|&x| x <= t) - 1;
        let h = self.times[i + 1] - self.times[i];
        let s = (t - self.times[i]) / h;
        let c = &self.coefficients[i];
        let q = c[0] + s * (c[1] + s * (c[2] + s * (c[3] + s * (c[4] + s * c[5]))));
        let ds = c[1] + s * (2.0 * c[2] + s * (3.0 * c[3] + s * (4.0 * c[4] + s * 5.0 * c[5])));
        let dds = 2.0 * c[2] + s * (6.0 * c[3] + s * (12.0 * c[4] + s * 20.0 * c[5]));
        (q, ds / h, dds / (h * h))
    }
}

/// Velocities and accelerations at the knots of the clamped (zero end slope)
/// cubic spline through the points.
fn clamped_cubic_knots(times: &[f64], values: &[f64]) -> (Vec<f64>, Vec<f64>) {
    let m = times.len();
    let h: Vec<f64> = times.windows(2).map(|w| w[1] - w[0]).collect();
    let slope: Vec<f64> = (0..m - 1).map(|i| (values[i + 1] - values[i]) / h[i]).collect();
    let mut a = DMatrix::zeros(m, m);
    let mut b = DVector::zeros(m);
    a[(0, 0)] = 2.0 * h[0];
    a[(0, 1)] = h[0];
    b[0] = 6.0 * slope[0];
    for i in 1..m - 1 {
        a[(i, i - 1)] = h[i - 1];
        a[(i, i)] = 2.0 * (h[i - 1] + h[i]);
        a[(i, i + 1)] = h[i];
        b[i] = 6.0 * (slope[i] - slope[i - 1]);
    }
    a[(m - 1, m - 2)] = h[m - 2];
    a[(m - 1, m - 1)] = 2.0 * h[m - 2];
    b[m - 1] = -6.0 * slope[m - 2];
    let curvature = a.lu().solve(&b).expect("the clamped spline system is diagonally dominant");
    // S'(t_i) from the left end of segment i: slope_i - h_i (2 M_i + M_i+1) / 6.
    let mut velocity: Vec<f64> =
        (0..m - 1).map(|i| slope[i] - h[i] * (2.0 * curvature[i] + curvature[i + 1]) / 6.0).collect();
    velocity.push(0.0);
    (velocity, curvature.as_slice().to_vec())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_trig_is_sin_cos_of_its_time_computed_once() {
        for t in [0.0, -0.0, 0.0005, 0.001, 17.25, 1e-300] {
            let mut time = TimeTrig::at(t);
            let (s_direct, c_direct) = t.sin_cos();
            for _ in 0..2 {
                let (s, c) = time.sin_cos();
                assert_eq!(
                    (s.to_bits(), c.to_bits()),
                    (s_direct.to_bits(), c_direct.to_bits()),
                    "at t = {t:e}"
                );
            }
        }
    }

    #[test]
    fn the_paper_reference_is_eq_25_and_the_same_shared_or_not() {
        let (mut shared, mut alone) = (Reference::zeros(2), Reference::zeros(2));
        for k in 0..2000 {
            let t = k as f64 * 0.0137;
            // Shared: sin t and cos t already computed (by the load torque) when the reference asks.
            let mut time = TimeTrig::at(t);
            time.sin_cos();
            Trajectory::Paper.eval(&mut time, &mut shared);
            Trajectory::Paper.eval(&mut TimeTrig::at(t), &mut alone);
            for v in [(&shared.q, &alone.q), (&shared.qdot, &alone.qdot), (&shared.qddot, &alone.qddot)] {
                assert_eq!(v.0.map(f64::to_bits), v.1.map(f64::to_bits), "at t = {t}");
            }
            // eq. (25) with the multiple angles evaluated directly, and its derivatives.
            let q = [0.5 * t.cos() + 0.2 * (3.0 * t).sin(), -0.2 * (2.0 * t).sin() - 0.5 * t.cos()];
            let qdot = [-0.5 * t.sin() + 0.6 * (3.0 * t).cos(), -0.4 * (2.0 * t).cos() + 0.5 * t.sin()];
            let qddot = [-0.5 * t.cos() - 1.8 * (3.0 * t).sin(), 0.8 * (2.0 * t).sin() + 0.5 * t.cos()];
            for j in 0..2 {
                assert!((shared.q[j] - q[j]).abs() < 1e-14, "q_{j} at t = {t}");
                assert!((shared.qdot[j] - qdot[j]).abs() < 1e-14, "qdot_{j} at t = {t}");
                assert!((shared.qddot[j] - qddot[j]).abs() < 1e-13, "qddot_{j} at t = {t}");
            }
        }
    }
}
