//! The adaptive fuzzy compensator of Section 3: rho_hat = W_hat xi(z) (eq. 16),
//! tau_c = -M0(q) rho_hat (eq. 17), and the update law (21)
//! W_hat_dot = Gamma^-1 B^T P x xi^T, with P from eq. (22).

mod basis;

pub use basis::{BasisWorkspace, FuzzyBasis};

use nalgebra::{DMatrix, DVector};

use super::riccati::{self, RiccatiError, RiccatiSolution};
use crate::spec::Problem;
use crate::spec::{CtcFuzzySpec, FuzzySignal, GammaConvention, RiccatiQ};

/// The compensator's constant data. Its state W_hat (n x N) lives in the
/// integrated state vector, rule-major ([`FuzzyCompensator::weight_index`]).
#[derive(Debug, Clone)]
pub struct FuzzyCompensator {
    /// The fuzzy basis xi(z).
    pub basis: FuzzyBasis,
    /// Signals feeding z, each giving one input per joint.
    pub signals: Vec<FuzzySignal>,
    /// Per-joint adaptation rate: 1 / Gamma_i (inverse-gain convention) or Gamma_i (rate).
    adaptation_rate: Vec<f64>,
    /// The solution of eq. (22).
    pub riccati: RiccatiSolution,
    /// B^T P (n x 2n, row-major): the rows of P belonging to edot.
    bt_p: Vec<f64>,
    projection_radius: Option<f64>,
    sigma: f64,
    initial_weights: Vec<f64>,
    n: usize,
}

/// Scratch space of the compensator.
#[derive(Debug, Clone)]
pub struct FuzzyWorkspace {
    /// z of eq. (14).
    pub z: Vec<f64>,
    /// rate_i (B^T P x)_i.
    gain: Vec<f64>,
    basis: BasisWorkspace,
}

impl FuzzyCompensator {
    /// The effective per-joint adaptation rate multiplying B^T P x xi^T (Gamma_i, or 1 / Gamma_i
    /// under the inverse-gain convention).
    pub fn adaptation_rate(&self) -> &[f64] {
        &self.adaptation_rate
    }

    /// Builds a validated spec for `n` joints; fails when eq. (22) has no
    /// solution, with the problem at `/controller/riccati_q` (the Q the user chose).
    ///
    /// The compensator is a pure function of (spec, n), and the runs of a study or a tune's
    /// members mostly share one: the last one built on this thread is kept and cloned when
    /// asked for again (its basis and eq. (22) cost a short run several percent of its time).
    pub fn new(spec: &CtcFuzzySpec, n: usize) -> Result<Self, Problem> {
        thread_local! {
            static LAST: std::cell::RefCell<Option<(CtcFuzzySpec, usize, FuzzyCompensator)>> =
                const { std::cell::RefCell::new(None) };
        }
        LAST.with_borrow_mut(|last| {
            if let Some((s, k, built)) = last.as_ref()
                && *k == n
                && s == spec
            {
                return Ok(built.clone());
            }
            let built = Self::build(spec, n)?;
            *last = Some((spec.clone(), n, built.clone()));
            Ok(built)
        })
    }

    fn build(spec: &CtcFuzzySpec, n: usize) -> Result<Self, Problem> {
        let sets: Vec<_> = (0..spec.input_count(n)).map(|i| spec.sets_of_input(i)).collect();
        let basis = FuzzyBasis::new(&sets, spec.rules, spec.normalisation);
        let riccati = riccati::solve(&spec.kp, &spec.kv, &q_matrix(&spec.riccati_q, n))
            .map_err(|e| riccati_problem(&spec.riccati_q, &e))?;
        let adaptation_rate = spec
            .gamma
            .iter()
            .map(|&g| match spec.gamma_convention {
                GammaConvention::InverseGain => 1.0 / g,
                GammaConvention::Rate => g,
            })
            .collect();
        let size = basis.size();
        // Rule-major: rule j's weights of every joint together.
        let initial_weights = match &spec.initial_weights {
            Some(rows) => (0..size).flat_map(|j| rows.iter().map(move |row| row[j])).collect(),
            None => vec![0.0; n * size],
        };
        let m = 2 * n;
        let bt_p =
            (0..n).flat_map(|i| (0..m).map(move |k| (i, k))).map(|(i, k)| riccati.p[(n + i, k)]).collect();
        Ok(Self {
            bt_p,
            basis,
            signals: spec.inputs.clone(),
            adaptation_rate,
            riccati,
            projection_radius: spec.projection_radius,
            sigma: spec.sigma.unwrap_or(0.0),
            initial_weights,
            n,
        })
    }

    /// Length of the compensator state (n N).
    pub fn state_len(&self) -> usize {
        self.n * self.basis.size()
    }

    /// W_hat(0), rule-major.
    pub fn initial_state(&self) -> &[f64] {
        &self.initial_weights
    }

    /// Scratch space sized for this compensator.
    pub fn workspace(&self) -> FuzzyWorkspace {
        FuzzyWorkspace {
            z: vec![0.0; self.basis.input_count()],
            gain: vec![0.0; self.n],
            basis: self.basis.workspace(),
        }
    }

    /// Fills z (eq. 14) from the signals the controller sees, for `N` joints known when compiling,
    /// or (`N` = 0) any number.
    pub fn fill_inputs<const N: usize>(&self, ws: &mut FuzzyWorkspace, values: &Signals<'_>) {
        let n = crate::model::joints::<N>(self.n);
        for (z, kind) in ws.z.chunks_exact_mut(n).zip(&self.signals) {
            z.copy_from_slice(&values.get(*kind).as_slice()[..n]);
        }
    }

    /// Evaluates rho_hat = W_hat xi(z) and the update law dW_hat/dt.
    /// `x` is [e; edot]; `w` and `dw` are W_hat and its derivative, rule-major
    /// ([`FuzzyCompensator::weight_index`]).
    /// `N` is the number of joints when it is known when compiling, or 0 for any number.
    pub fn evaluate<const N: usize>(
        &self,
        ws: &mut FuzzyWorkspace,
        x: &[f64],
        w: &[f64],
        dw: &mut [f64],
        rho_hat: &mut DVector<f64>,
    ) {
        let n = crate::model::joints::<N>(self.n);
        let xi = self.basis.evaluate(&ws.z, &mut ws.basis);
        // gain_i = rate_i (B^T P x)_i, so that dW_i = gain_i xi - sigma W_i.
        for (i, gain) in ws.gain[..n].iter_mut().enumerate() {
            let bt_p = &self.bt_p[i * 2 * n..(i + 1) * 2 * n];
            let s: f64 = bt_p.iter().zip(&x[..2 * n]).map(|(a, b)| a * b).sum();
            *gain = self.adaptation_rate[i] * s;
        }
        // One pass over the rules for both rho_hat = W_hat xi (each row's sum in the order of the
        // rules) and the update law, up to eight rows at a time: a rule's weights of those rows
        // are side by side in memory, so both go two (four with AVX) to a vector register.
        // With the number of joints known, all rows are one block of that size.
        let mut done = if N != 0 && N <= 8 {
            let block = RowBlock { n, first: 0, sigma: self.sigma, gain: &ws.gain[..n] };
            rho_and_update::<N>(&block, w, dw, xi, &mut rho_hat.as_mut_slice()[..n]);
            n
        } else {
            0
        };
        while done < n {
            let rows = (n - done).min(8);
            let block = RowBlock { n, first: done, sigma: self.sigma, gain: &ws.gain[done..done + rows] };
            let rho = &mut rho_hat.as_mut_slice()[done..done + rows];
            match rows {
                8 => rho_and_update::<8>(&block, w, dw, xi, rho),
                7 => rho_and_update::<7>(&block, w, dw, xi, rho),
                6 => rho_and_update::<6>(&block, w, dw, xi, rho),
                5 => rho_and_update::<5>(&block, w, dw, xi, rho),
                4 => rho_and_update::<4>(&block, w, dw, xi, rho),
                3 => rho_and_update::<3>(&block, w, dw, xi, rho),
                2 => rho_and_update::<2>(&block, w, dw, xi, rho),
                _ => rho_and_update::<1>(&block, w, dw, xi, rho),
            }
            done += rows;
        }
        if let Some(radius) = self.projection_radius {
            self.project(w, dw, radius);
        }
    }

    /// Where W_hat(i, j) (joint i, rule j) sits in the state: rule-major, so that one rule's
    /// weights of every joint are side by side.
    pub fn weight_index(&self, i: usize, j: usize) -> usize {
        j * self.n + i
    }

    /// The state's indices of W_hat row by row (joint by joint, rules in order): the order in
    /// which sums over all weights are taken.
    pub fn row_order(&self) -> impl Iterator<Item = usize> + '_ {
        (0..self.n).flat_map(move |i| (0..self.basis.size()).map(move |j| self.weight_index(i, j)))
    }

    /// ||W_hat||_F, summed row by row.
    pub fn weights_norm(&self, w: &[f64]) -> f64 {
        self.row_order().map(|k| w[k] * w[k]).sum::<f64>().sqrt()
    }

    /// Projection onto the Frobenius ball ||W|| <= radius: on or outside the
    /// boundary, the outward component of dW is removed.
    fn project(&self, w: &[f64], dw: &mut [f64], radius: f64) {
        let norm2: f64 = self.row_order().map(|k| w[k] * w[k]).sum();
        if norm2 < radius * radius {
            return;
        }
        let outward: f64 = self.row_order().map(|k| w[k] * dw[k]).sum();
        if outward > 0.0 {
            let k = outward / norm2;
            for (d, a) in dw.iter_mut().zip(w) {
                *d -= k * a;
            }
        }
    }

    /// x^T P x.
    pub fn lyapunov(&self, x: &[f64]) -> f64 {
        let p = &self.riccati.p;
        let m = x.len();
        (0..m).map(|i| x[i] * (0..m).map(|k| p[(i, k)] * x[k]).sum::<f64>()).sum()
    }
}

/// Rows `first..first + R` of W_hat for [`FuzzyCompensator::evaluate`].
#[derive(Clone, Copy)]
struct RowBlock<'a> {
    n: usize,
    first: usize,
    sigma: f64,
    /// gain_i of these rows.
    gain: &'a [f64],
}

/// rho_r = W_r . xi (each sum in the order of the rules, from -0) and dW_r = gain_r xi - sigma
/// W_r for the `R` rows of `block`. Compiled a second time with AVX, chosen at run time where the
/// processor has it (four weights to a register instead of two; the same products and sums).
#[multiversion::multiversion(targets("x86_64+avx"))]
fn rho_and_update<const R: usize>(
    block: &RowBlock<'_>,
    w: &[f64],
    dw: &mut [f64],
    xi: &[f64],
    rho: &mut [f64],
) {
    let RowBlock { n, first, sigma, gain } = *block;
    let gain: [f64; R] = gain.try_into().expect("R gains");
    let mut sums = [-0.0; R];
    let columns = w.chunks_exact(n).zip(dw.chunks_exact_mut(n));
    for ((w_col, dw_col), &x) in columns.zip(xi) {
        let w_rows: &[f64; R] = w_col[first..first + R].try_into().expect("R rows");
        let dw_rows: &mut [f64; R] = (&mut dw_col[first..first + R]).try_into().expect("R rows");
        for r in 0..R {
            sums[r] += w_rows[r] * x;
        }
        // Without sigma-modification (the paper's law) the -sigma W term is skipped.
        if sigma == 0.0 {
            for r in 0..R {
                dw_rows[r] = gain[r] * x;
            }
        } else {
            for r in 0..R {
                dw_rows[r] = gain[r] * x - sigma * w_rows[r];
            }
        }
    }
    rho.copy_from_slice(&sums);
}

/// The signals the controller sees, for building z.
pub struct Signals<'a> {
    /// Acceleration (from `acceleration_source`).
    pub qddot: &'a DVector<f64>,
    /// Measured velocity.
    pub qdot: &'a DVector<f64>,
    /// Measured position.
    pub q: &'a DVector<f64>,
    /// Error.
    pub e: &'a DVector<f64>,
    /// Error rate.
    pub edot: &'a DVector<f64>,
}

impl Signals<'_> {
    fn get(&self, kind: FuzzySignal) -> &DVector<f64> {
        match kind {
            FuzzySignal::Qddot => self.qddot,
            FuzzySignal::Qdot => self.qdot,
            FuzzySignal::Q => self.q,
            FuzzySignal::E => self.e,
            FuzzySignal::Edot => self.edot,
        }
    }
}

/// Q of eq. (22) as a matrix.
pub fn q_matrix(q: &RiccatiQ, n: usize) -> DMatrix<f64> {
    match q {
        RiccatiQ::Diagonal(d) => DMatrix::from_diagonal(&DVector::from_column_slice(d)),
        RiccatiQ::Full(rows) => DMatrix::from_fn(2 * n, 2 * n, |i, j| rows[i][j]),
    }
}

/// Whether eq. (22) has a solution for this validated spec on `n` joints (the
/// check `new` makes, without building the rest of the compensator).
pub fn check_riccati(spec: &CtcFuzzySpec, n: usize) -> Result<(), Problem> {
    riccati::solve(&spec.kp, &spec.kv, &q_matrix(&spec.riccati_q, n))
        .map(|_| ())
        .map_err(|e| riccati_problem(&spec.riccati_q, &e))
}

/// A refused Q as the problem a client sees: at its field, naming the Q as given.
fn riccati_problem(q: &RiccatiQ, error: &RiccatiError) -> Problem {
    let q = match q {
        RiccatiQ::Diagonal(d) => {
            format!("diag({})", d.iter().map(|v| v.to_string()).collect::<Vec<_>>().join(", "))
        }
        RiccatiQ::Full(rows) => format!(
            "[{}]",
            rows.iter()
                .map(|r| format!("[{}]", r.iter().map(|v| v.to_string()).collect::<Vec<_>>().join(", ")))
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    Problem::new("/controller/riccati_q", format!("Q = {q}: {error}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// rho_hat and dW_hat from the version chosen at run time (AVX where the processor has it,
    /// in blocks of up to eight rows) are the plain sums, bit for bit.
    #[test]
    fn rho_hat_and_the_update_law_are_the_plain_sums_bit_for_bit() {
        for (n, sigma) in [(1, None), (2, None), (6, None), (6, Some(0.1)), (9, Some(0.1))] {
            let crate::spec::ControllerSpec::CtcFuzzy(mut spec) = crate::spec::ControllerSpec::default_for(n)
            else {
                unreachable!("the default controller is CTC + fuzzy")
            };
            spec.sigma = sigma;
            let c = FuzzyCompensator::new(&spec, n).expect("a compensator");
            let size = c.basis.size();
            let w: Vec<f64> = (0..n * size).map(|k| ((k * 37 % 101) as f64 - 50.0) / 13.0).collect();
            let x: Vec<f64> = (0..2 * n).map(|i| (i as f64 * 0.3).cos()).collect();
            let mut ws = c.workspace();
            for (i, z) in ws.z.iter_mut().enumerate() {
                *z = (i as f64 * 0.37).sin() * 2.0;
            }
            let (mut dw, mut rho) = (vec![0.0; n * size], DVector::zeros(n));
            c.evaluate::<0>(&mut ws, &x, &w, &mut dw, &mut rho);
            let xi = c.basis.evaluate(&ws.z, &mut c.basis.workspace()).to_vec();
            for i in 0..n {
                let mut sum = -0.0;
                for (j, xj) in xi.iter().enumerate() {
                    sum += w[c.weight_index(i, j)] * xj;
                }
                assert_eq!(rho[i].to_bits(), sum.to_bits(), "n = {n}, row {i}");
                let s: f64 = (0..2 * n).map(|k| c.bt_p[i * 2 * n + k] * x[k]).sum();
                let gain = c.adaptation_rate[i] * s;
                for (j, xj) in xi.iter().enumerate() {
                    let k = c.weight_index(i, j);
                    let plain = match sigma {
                        None => gain * xj,
                        Some(sigma) => gain * xj - sigma * w[k],
                    };
                    assert_eq!(dw[k].to_bits(), plain.to_bits(), "n = {n}, W({i}, {j})");
                }
            }
        }
    }

    #[test]
    fn w_hat_is_stored_rule_major_and_summed_row_by_row() {
        let n = 2;
        let rows: Vec<Vec<f64>> = (0..n).map(|i| (0..30).map(|j| (100 * i + j) as f64).collect()).collect();
        let spec = CtcFuzzySpec { initial_weights: Some(rows.clone()), ..CtcFuzzySpec::default() };
        let c = FuzzyCompensator::new(&spec, n).expect("the paper's compensator");
        let w = c.initial_state();
        assert_eq!(w.len(), 60);
        for (i, row) in rows.iter().enumerate() {
            for (j, &v) in row.iter().enumerate() {
                assert_eq!(c.weight_index(i, j), j * n + i);
                assert_eq!(w[c.weight_index(i, j)], v, "W_hat({i}, {j})");
            }
        }
        // Row by row: the order the sums over W_hat kept when it was stored row-major.
        let order: Vec<usize> = c.row_order().collect();
        let row_major: Vec<f64> = order.iter().map(|&k| w[k]).collect();
        assert_eq!(row_major, rows.concat());
        let norm = rows.concat().iter().map(|v| v * v).sum::<f64>().sqrt();
        assert_eq!(c.weights_norm(w).to_bits(), norm.to_bits());
    }
}
