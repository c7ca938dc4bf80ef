//! The adaptive fuzzy compensator of Section 3: rho_hat = W_hat xi(z) (eq. 16),
//! tau_c = -M0(q) rho_hat (eq. 17), and the update law (21)
//! W_hat_dot = Gamma^-1 B^T P x xi^T, with P from eq. (22).

mod basis;

pub use basis::{BasisWorkspace, FuzzyBasis};

use nalgebra::{DMatrix, DVector};

use super::riccati::{self, RiccatiError, RiccatiSolution};
use crate::spec::Problem;
use crate::spec::{CtcFuzzySpec, FuzzySignal, GammaConvention, RiccatiQ};

/// The compensator's constant data. Its state W_hat (n x N, row-major) lives
/// in the integrated state vector.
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
    /// xi(z).
    pub xi: Vec<f64>,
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
    pub fn new(spec: &CtcFuzzySpec, n: usize) -> Result<Self, Problem> {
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
        let initial_weights = match &spec.initial_weights {
            Some(rows) => rows.iter().flatten().copied().collect(),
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

    /// W_hat(0), row-major.
    pub fn initial_state(&self) -> &[f64] {
        &self.initial_weights
    }

    /// Scratch space sized for this compensator.
    pub fn workspace(&self) -> FuzzyWorkspace {
        FuzzyWorkspace {
            z: vec![0.0; self.basis.input_count()],
            xi: vec![0.0; self.basis.size()],
            basis: self.basis.workspace(),
        }
    }

    /// Fills z (eq. 14) from the signals the controller sees.
    pub fn fill_inputs(&self, ws: &mut FuzzyWorkspace, values: &Signals<'_>) {
        let n = self.n;
        for (s, kind) in self.signals.iter().enumerate() {
            let v = values.get(*kind);
            crate::model::copy_small(&mut ws.z[s * n..(s + 1) * n], v.as_slice());
        }
    }

    /// Evaluates rho_hat = W_hat xi(z) and the update law dW_hat/dt.
    /// `x` is [e; edot]; `w` and `dw` are W_hat and its derivative, row-major.
    pub fn evaluate(
        &self,
        ws: &mut FuzzyWorkspace,
        x: &[f64],
        w: &[f64],
        dw: &mut [f64],
        rho_hat: &mut DVector<f64>,
    ) {
        let n = self.n;
        let size = self.basis.size();
        self.basis.evaluate(&ws.z, &mut ws.basis, &mut ws.xi);
        // rho_hat = W_hat xi, each row's sum in the order of its elements, up to eight rows at a
        // time so that their sums advance side by side (two to a vector register) instead of one
        // after another.
        let mut done = 0;
        while done < n {
            let rows = (n - done).min(8);
            let block = &w[done * size..(done + rows) * size];
            let rho = &mut rho_hat.as_mut_slice()[done..done + rows];
            match rows {
                8 => rows_dot_xi::<8>(block, &ws.xi, rho),
                7 => rows_dot_xi::<7>(block, &ws.xi, rho),
                6 => rows_dot_xi::<6>(block, &ws.xi, rho),
                5 => rows_dot_xi::<5>(block, &ws.xi, rho),
                4 => rows_dot_xi::<4>(block, &ws.xi, rho),
                3 => rows_dot_xi::<3>(block, &ws.xi, rho),
                2 => rows_dot_xi::<2>(block, &ws.xi, rho),
                _ => rows_dot_xi::<1>(block, &ws.xi, rho),
            }
            done += rows;
        }
        // dW_i = gain_i xi - sigma W_i with gain_i = rate_i (B^T P x)_i, a loop the compiler
        // vectorises.
        for (i, (w_row, dw_row)) in w.chunks_exact(size).zip(dw.chunks_exact_mut(size)).enumerate() {
            let bt_p = &self.bt_p[i * 2 * n..(i + 1) * 2 * n];
            let s: f64 = bt_p.iter().zip(x).map(|(a, b)| a * b).sum();
            let gain = self.adaptation_rate[i] * s;
            // Without sigma-modification (the paper's law) the -sigma W term is skipped.
            if self.sigma == 0.0 {
                for (d, &xi) in dw_row.iter_mut().zip(&ws.xi) {
                    *d = gain * xi;
                }
            } else {
                for ((d, &xi), &wij) in dw_row.iter_mut().zip(&ws.xi).zip(w_row) {
                    *d = gain * xi - self.sigma * wij;
                }
            }
        }
        if let Some(radius) = self.projection_radius {
            project(w, dw, radius);
        }
    }

    /// x^T P x.
    pub fn lyapunov(&self, x: &[f64]) -> f64 {
        let p = &self.riccati.p;
        let m = x.len();
        (0..m).map(|i| x[i] * (0..m).map(|k| p[(i, k)] * x[k]).sum::<f64>()).sum()
    }
}

/// out_r = W_r . xi for the `R` rows of `w` (row-major, each as long as `xi`), every sum in the
/// order of its elements.
fn rows_dot_xi<const R: usize>(w: &[f64], xi: &[f64], out: &mut [f64]) {
    let size = xi.len();
    let rows: [&[f64]; R] = std::array::from_fn(|r| &w[r * size..(r + 1) * size]);
    let mut sums = [-0.0; R];
    for (j, &x) in xi.iter().enumerate() {
        for (sum, row) in sums.iter_mut().zip(&rows) {
            *sum += row[j] * x;
        }
    }
    out.copy_from_slice(&sums);
}

/// Projection onto the Frobenius ball ||W|| <= radius: on or outside the
/// boundary, the outward component of dW is removed.
fn project(w: &[f64], dw: &mut [f64], radius: f64) {
    let norm2: f64 = w.iter().map(|v| v * v).sum();
    if norm2 < radius * radius {
        return;
    }
    let outward: f64 = w.iter().zip(dw.iter()).map(|(a, b)| a * b).sum();
    if outward > 0.0 {
        let k = outward / norm2;
        for (d, a) in dw.iter_mut().zip(w) {
            *d -= k * a;
        }
    }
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
