//! Base parameters (Gautier and Khalil, 1990; Gautier, 1991): the combinations of an arm's
//! parameters that its torques depend on, found numerically from the regressor stacked over
//! random states. Columns are taken in the parameterisation's order of preference and scaled
//! to unit norm; an unpivoted QR then shows each column either adding a direction (|R_jj|
//! well above zero: it leads a base parameter) or lying in the span of those before it (it is
//! folded into them, with the coefficients of a least-squares fit that is then checked to be
//! exact). The rank is checked against the singular values of the same matrix.

use nalgebra::{DMatrix, DVector};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::parameters::Parameterisation;

/// Relative size of |R_jj| (of unit columns) below which a column is taken as dependent.
/// Exactly dependent columns give about 1e-15 here, independent ones of the arms in the
/// library 1e-4 or more.
const DEPENDENT_BELOW: f64 = 1e-8;

/// Coefficients smaller than this (in the parameters' own units) are rounding, set to zero.
const COEFFICIENT_ZERO: f64 = 1e-10;

/// An arm's base parameters: theta_b = combination x theta.
#[derive(Debug, Clone)]
pub struct BaseParameters {
    /// For each base parameter, the parameter leading it (index into the full vector).
    pub leaders: Vec<usize>,
    /// r x p: row i gives base parameter i as a combination of the full parameters (1 at its
    /// leader, the folded parameters' coefficients elsewhere).
    pub combination: DMatrix<f64>,
    /// Parameters that no torque depends on: their columns are zero.
    pub without_effect: Vec<usize>,
    /// Each base parameter in words, e.g. `Ixx_2 - Iyy_2` (from the full parameters' names).
    pub names: Vec<String>,
}

impl BaseParameters {
    /// The base parameters of `model`.
    pub fn of(model: &Parameterisation) -> Result<Self, String> {
        let n = model.joints();
        let p = model.count();
        let samples = (3 * p).div_ceil(n) + 20;
        let order = model.preference();
        let w = random_regressor(model, samples);
        // Columns in preference order, unit norm.
        let norms: Vec<f64> = order.iter().map(|&c| w.column(c).norm()).collect();
        let largest = norms.iter().cloned().fold(0.0, f64::max);
        if largest == 0.0 {
            return Err("no torque depends on any parameter".into());
        }
        let mut scaled = DMatrix::zeros(w.nrows(), p);
        for (k, &c) in order.iter().enumerate() {
            if norms[k] > 1e-12 * largest {
                scaled.set_column(k, &(w.column(c) / norms[k]));
            }
        }
        let r = scaled.clone().qr().r();
        let mut leaders = Vec::new();
        let mut folded = Vec::new();
        let mut without_effect = Vec::new();
        for (k, &c) in order.iter().enumerate() {
            if norms[k] <= 1e-12 * largest {
                without_effect.push(c);
            } else if r[(k, k)].abs() > DEPENDENT_BELOW {
                leaders.push(c);
            } else {
                folded.push(c);
            }
        }
        let singular = scaled.singular_values();
        let rank = singular.iter().filter(|s| **s > DEPENDENT_BELOW * singular.max()).count();
        if rank != leaders.len() {
            return Err(format!(
                "the regressor's rank ({rank} by its singular values) differs from the {} \
                 independent columns found: the arm's parameters are too badly scaled to separate",
                leaders.len()
            ));
        }
        // Each folded column as a combination of the leaders' columns: W_F = W_L K.
        let wl = columns(&w, &leaders);
        let wf = columns(&w, &folded);
        let svd = wl.clone().svd(true, true);
        let k = svd.solve(&wf, 0.0).map_err(|e| format!("folding dependent columns: {e}"))?;
        let misfit = (&wl * &k - &wf).norm();
        if misfit > 1e-9 * wf.norm().max(1.0) {
            return Err(format!("a dependent column is not an exact combination (misfit {misfit:e})"));
        }
        let mut combination = DMatrix::zeros(leaders.len(), p);
        for (i, &l) in leaders.iter().enumerate() {
            combination[(i, l)] = 1.0;
            for (j, &f) in folded.iter().enumerate() {
                let c = k[(i, j)];
                combination[(i, f)] = if c.abs() < COEFFICIENT_ZERO { 0.0 } else { c };
            }
        }
        let names = describe(&combination, &leaders, &model.names());
        Ok(Self { leaders, combination, without_effect, names })
    }

    /// Base parameters.
    pub fn count(&self) -> usize {
        self.leaders.len()
    }

    /// theta_b of a full parameter vector.
    pub fn of_values(&self, theta: &[f64]) -> DVector<f64> {
        &self.combination * DVector::from_column_slice(theta)
    }

    /// The full parameter vector closest to `prior` (least squares in the parameters' own
    /// units) whose base parameters are `base`: prior + C^T (C C^T)^-1 (base - C prior). What no
    /// log can determine stays as the prior has it.
    pub fn lift(&self, base: &DVector<f64>, prior: &[f64]) -> Vec<f64> {
        let c = &self.combination;
        let prior = DVector::from_column_slice(prior);
        let gap = base - c * &prior;
        let gram = c * c.transpose();
        let step = gram.cholesky().map(|g| g.solve(&gap)).expect("C has full row rank (a 1 at each leader)");
        (prior + c.transpose() * step).as_slice().to_vec()
    }

    /// The folded-in parameters: neither leaders nor without effect.
    pub fn folded(&self) -> Vec<usize> {
        let p = self.combination.ncols();
        (0..p).filter(|c| !self.leaders.contains(c) && !self.without_effect.contains(c)).collect()
    }
}

fn columns(w: &DMatrix<f64>, which: &[usize]) -> DMatrix<f64> {
    DMatrix::from_fn(w.nrows(), which.len(), |r, c| w[(r, which[c])])
}

/// The regressor stacked over random states: q uniform on a turn (or +-0.5 m), qdot and
/// qddot uniform on [-2, 2], from a fixed seed (the base parameters do not depend on it).
fn random_regressor(model: &Parameterisation, samples: usize) -> DMatrix<f64> {
    let (n, p) = (model.joints(), model.count());
    let mut rng = ChaCha8Rng::seed_from_u64(0x6261_7365);
    let mut ws = model.workspace();
    let mut y = DMatrix::zeros(n, p);
    let mut w = DMatrix::zeros(samples * n, p);
    let (mut q, mut qd, mut qdd) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    for s in 0..samples {
        for j in 0..n {
            let span = if model.prismatic(j) { 0.5 } else { std::f64::consts::PI };
            q[j] = rng.random_range(-span..span);
            qd[j] = rng.random_range(-2.0..2.0);
            qdd[j] = rng.random_range(-2.0..2.0);
        }
        model.regressor(&mut ws, &q, &qd, &qdd, &mut y);
        w.view_mut((s * n, 0), (n, p)).copy_from(&y);
    }
    w
}

/// Each base parameter written as its leader plus the folded parameters' terms.
fn describe(combination: &DMatrix<f64>, leaders: &[usize], names: &[String]) -> Vec<String> {
    (0..combination.nrows())
        .map(|i| {
            let lead = leaders[i];
            let mut text = names[lead].clone();
            for c in 0..combination.ncols() {
                let k = combination[(i, c)];
                if c == lead || k == 0.0 {
                    continue;
                }
                let sign = if k < 0.0 { " - " } else { " + " };
                text.push_str(sign);
                if (k.abs() - 1.0).abs() > 1e-12 {
                    text.push_str(&format!("{} ", significant(k.abs())));
                }
                text.push_str(&names[c]);
            }
            text
        })
        .collect()
}

/// A coefficient to six significant figures, without trailing zeros.
fn significant(v: f64) -> String {
    let text = format!("{:.*}", (5 - v.log10().floor() as i32).max(0) as usize, v);
    if text.contains('.') { text.trim_end_matches('0').trim_end_matches('.').to_string() } else { text }
}
