//! Weighted least squares (Gautier, 1997): an ordinary fit of W theta_b = tau gives each
//! joint's residual variance sigma_j^2; the rows of joint j are weighted by 1 / sigma_j and the
//! fit is made again, with covariance (W^T Sigma^-1 W)^-1. W is never held whole: rows are
//! taken in blocks into a running QR factor (R and Q^T tau), so memory stays that of one block
//! whatever the log's length, and no normal equations square the condition number.

use nalgebra::{DMatrix, DVector};

use super::Problem;
use super::base::BaseParameters;
use super::filter::Prepared;
use super::parameters::Parameterisation;

/// Samples per block of rows.
const BLOCK: usize = 512;

/// Relative size of the smallest singular value of W (columns at unit norm) below which a log
/// does not determine its base parameters.
const RANK_BELOW: f64 = 1e-9;

/// A fit of the base parameters to a log.
#[derive(Debug, Clone)]
pub struct Fit {
    /// theta_b.
    pub theta: DVector<f64>,
    /// Its covariance.
    pub covariance: DMatrix<f64>,
    /// Each joint's torque noise, estimated from the ordinary fit's residuals.
    pub noise_std: Vec<f64>,
    /// cond(W) with W's columns scaled to unit norm (the scaling removes the parameters' units).
    pub condition_number: f64,
    /// R of the weighted fit (upper triangular, covariance = R^-1 R^-T): the weighted residual's
    /// squares of base values b are those of `theta` plus |R (b - theta)|^2.
    pub information_factor: DMatrix<f64>,
}

/// Rows of W (the base columns of the regressor) for the samples of `data`, block by block.
struct Rows<'a> {
    model: &'a Parameterisation,
    base: &'a BaseParameters,
    data: &'a Prepared,
}

impl Rows<'_> {
    /// Whether joint j's equation at sample k is fitted (outside the dead band).
    fn kept(&self, j: usize, k: usize) -> bool {
        self.data.qdot[j][k].abs() >= self.data.dead_band
    }

    /// Calls `f(first sample, W block, tau block)` for each block of samples.
    fn each_block(&self, mut f: impl FnMut(usize, &DMatrix<f64>, &DVector<f64>)) {
        let (n, p, r) = (self.model.joints(), self.model.count(), self.base.count());
        let samples = self.data.t.len();
        let mut ws = self.model.workspace();
        let mut y = DMatrix::zeros(n, p);
        let (mut q, mut qd, mut qdd) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        let mut first = 0;
        while first < samples {
            let count = BLOCK.min(samples - first);
            let mut w = DMatrix::zeros(count * n, r);
            let mut tau = DVector::zeros(count * n);
            for s in 0..count {
                let k = first + s;
                for j in 0..n {
                    (q[j], qd[j], qdd[j]) = (self.data.q[j][k], self.data.qdot[j][k], self.data.qddot[j][k]);
                    tau[s * n + j] = self.data.tau[j][k];
                }
                self.model.regressor(&mut ws, &q, &qd, &qdd, &mut y);
                for (c, &l) in self.base.leaders.iter().enumerate() {
                    for j in 0..n {
                        w[(s * n + j, c)] = y[(j, l)];
                    }
                }
            }
            f(first, &w, &tau);
            first += count;
        }
    }
}

/// A running least-squares factor: R (r x r) and z = Q^T tau.
struct Factor {
    r: DMatrix<f64>,
    z: DVector<f64>,
}

impl Factor {
    fn new(r: usize) -> Self {
        Self { r: DMatrix::zeros(r, r), z: DVector::zeros(r) }
    }

    /// Takes rows `w` with right-hand side `tau`, each row i scaled by `weight[i]`.
    fn add(&mut self, w: &DMatrix<f64>, tau: &DVector<f64>, weight: impl Fn(usize) -> f64) {
        let r = self.r.ncols();
        let rows = w.nrows();
        let mut stacked = DMatrix::zeros(r + rows, r);
        let mut rhs = DVector::zeros(r + rows);
        stacked.view_mut((0, 0), (r, r)).copy_from(&self.r);
        rhs.rows_mut(0, r).copy_from(&self.z);
        for i in 0..rows {
            let s = weight(i);
            for c in 0..r {
                stacked[(r + i, c)] = s * w[(i, c)];
            }
            rhs[r + i] = s * tau[i];
        }
        let qr = stacked.qr();
        qr.q_tr_mul(&mut rhs);
        self.r = qr.r();
        self.z = rhs.rows(0, r).into_owned();
    }
}

/// The base parameters of `model` fitted to `data` by weighted least squares.
pub fn fit(model: &Parameterisation, base: &BaseParameters, data: &Prepared) -> Result<Fit, Vec<Problem>> {
    let (n, r) = (model.joints(), base.count());
    let samples = data.t.len();
    if samples * n < 2 * r {
        return Err(vec![Problem::log(format!(
            "has {samples} samples ({} equations) for {r} base parameters: at least {} samples are needed, \
             and many more for a useful fit",
            samples * n,
            (2 * r).div_ceil(n)
        ))]);
    }
    let rows = Rows { model, base, data };
    let mut ordinary = Factor::new(r);
    let on = |first: usize, i: usize| if rows.kept(i % n, first + i / n) { 1.0 } else { 0.0 };
    rows.each_block(|first, w, tau| ordinary.add(w, tau, |i| on(first, i)));
    let condition_number = determined(&ordinary.r, &base.names)?;
    let theta = solve(&ordinary)?;
    // Each joint's residual variance, with the degrees of freedom shared among the joints.
    let mut squares = vec![0.0; n];
    let mut torque_squares = vec![0.0; n];
    let mut counted = vec![0usize; n];
    rows.each_block(|first, w, tau| {
        let residual = tau - w * &theta;
        for (i, e) in residual.iter().enumerate() {
            if on(first, i) > 0.0 {
                squares[i % n] += e * e;
                torque_squares[i % n] += tau[i] * tau[i];
                counted[i % n] += 1;
            }
        }
    });
    let equations: usize = counted.iter().sum();
    // Each joint's residual variance, the fit's r degrees of freedom shared in proportion.
    let noise_std: Vec<f64> = (0..n)
        .map(|j| {
            let freedom = counted[j] as f64 * (1.0 - r as f64 / equations as f64);
            (squares[j] / freedom.max(1.0)).sqrt()
        })
        .collect();
    // A noise-free log leaves rounding: weights stay finite, in proportion to each joint's torque.
    let floor: Vec<f64> = (0..n)
        .map(|j| 1e-13 * (torque_squares[j] / counted[j].max(1) as f64).sqrt().max(f64::MIN_POSITIVE))
        .collect();
    let weight: Vec<f64> = (0..n).map(|j| 1.0 / noise_std[j].max(floor[j])).collect();
    let mut weighted = Factor::new(r);
    rows.each_block(|first, w, tau| weighted.add(w, tau, |i| on(first, i) * weight[i % n]));
    let theta = solve(&weighted)?;
    let r_inverse =
        weighted.r.clone().try_inverse().ok_or_else(|| {
            vec![Problem::log("does not determine the base parameters (R is singular)".into())]
        })?;
    let covariance = &r_inverse * r_inverse.transpose();
    Ok(Fit { theta, covariance, noise_std, condition_number, information_factor: weighted.r })
}

/// The torque residual's RMS per joint of `theta` on `data` (the equations fitted).
pub fn residual_rms(
    model: &Parameterisation,
    base: &BaseParameters,
    theta: &DVector<f64>,
    data: &Prepared,
) -> Vec<f64> {
    let n = model.joints();
    let (mut squares, mut counted) = (vec![0.0; n], vec![0usize; n]);
    let rows = Rows { model, base, data };
    rows.each_block(|first, w, tau| {
        for (i, e) in (tau - w * theta).iter().enumerate() {
            if rows.kept(i % n, first + i / n) {
                squares[i % n] += e * e;
                counted[i % n] += 1;
            }
        }
    });
    (0..n).map(|j| (squares[j] / counted[j].max(1) as f64).sqrt()).collect()
}

fn solve(factor: &Factor) -> Result<DVector<f64>, Vec<Problem>> {
    factor
        .r
        .solve_upper_triangular(&factor.z)
        .ok_or_else(|| vec![Problem::log("does not determine the base parameters (R is singular)".into())])
}

/// The whole stacked base regressor of `data` (for short designs; fits take it in blocks).
pub fn stacked(model: &Parameterisation, base: &BaseParameters, data: &Prepared) -> DMatrix<f64> {
    let n = model.joints();
    let mut w = DMatrix::zeros(data.t.len() * n, base.count());
    Rows { model, base, data }.each_block(|first, block, _| {
        w.view_mut((first * n, 0), (block.nrows(), block.ncols())).copy_from(block);
    });
    w
}

/// cond(W D), D scaling W's columns to unit norm (the one condition number identification
/// reports and excitation minimises); infinite when a column is zero or W is rank deficient.
pub fn unit_column_condition(w: &DMatrix<f64>) -> f64 {
    let norms: Vec<f64> = (0..w.ncols()).map(|c| w.column(c).norm()).collect();
    if norms.contains(&0.0) {
        return f64::INFINITY;
    }
    let scaled = DMatrix::from_fn(w.nrows(), w.ncols(), |i, c| w[(i, c)] / norms[c]);
    let s = scaled.singular_values();
    if s.min() > 0.0 { s.max() / s.min() } else { f64::INFINITY }
}

/// cond(W D), D scaling W's columns to unit norm, from R (W D = Q R D); or the base parameters
/// the log cannot tell apart, from the singular vectors of the smallest singular values.
fn determined(r: &DMatrix<f64>, names: &[String]) -> Result<f64, Vec<Problem>> {
    let norms: Vec<f64> = (0..r.ncols()).map(|c| r.column(c).norm()).collect();
    if let Some(c) = norms.iter().position(|n| *n == 0.0) {
        return Err(vec![Problem::parameters(
            vec![names[c].clone()],
            "no sample of the log moves it: the joints it depends on never move, or never accelerate".into(),
        )]);
    }
    let scaled = DMatrix::from_fn(r.nrows(), r.ncols(), |i, c| r[(i, c)] / norms[c]);
    let svd = scaled.svd(false, true);
    let largest = svd.singular_values.max();
    let v_t = svd.v_t.as_ref().expect("asked for");
    let mut weak: Vec<String> = Vec::new();
    for (k, s) in svd.singular_values.iter().enumerate() {
        if *s <= RANK_BELOW * largest {
            let row = v_t.row(k);
            let top = row.iter().map(|v| v.abs()).fold(0.0, f64::max);
            for (c, v) in row.iter().enumerate() {
                if v.abs() >= 0.3 * top && !weak.contains(&names[c]) {
                    weak.push(names[c].clone());
                }
            }
        }
    }
    if !weak.is_empty() {
        return Err(vec![Problem::parameters(
            weak,
            "the log does not excite these base parameters apart (the stacked regressor is rank deficient \
             on it): move the joints they depend on through more of their range, with more varied \
             velocities and accelerations"
                .into(),
        )]);
    }
    Ok(largest / svd.singular_values.min())
}
