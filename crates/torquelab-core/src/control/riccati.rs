//! The Riccati equation (22) of the paper, with its plus sign:
//! A^T P + P A + P B B^T P + Q = 0, A = [[0, I], [-Kp, -Kv]], B = [0; I].
//!
//! Solved through the stable invariant subspace of the Hamiltonian
//! H = [[A, B B^T], [-Q, -A^T]], found with the matrix sign function (Newton
//! iteration with determinant scaling). The result is checked: P symmetric
//! positive definite, A + B B^T P Hurwitz, and a small residual.

use nalgebra::DMatrix;

/// A solved eq. (22).
#[derive(Debug, Clone)]
pub struct RiccatiSolution {
    /// P, 2n x 2n, symmetric positive definite.
    pub p: DMatrix<f64>,
    /// ||A^T P + P A + P B B^T P + Q||_F.
    pub residual: f64,
    /// residual / ||Q||_F.
    pub relative_residual: f64,
}

/// Why eq. (22) has no usable solution.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RiccatiError {
    /// The Hamiltonian has eigenvalues on (or numerically at) the imaginary axis.
    #[error(
        "the Hamiltonian [[A, B B^T], [-Q, -A^T]] has an eigenvalue on the imaginary axis ({0}), so eq. (22) has no stabilising solution for this Q; reduce Q or raise Kp, Kv"
    )]
    ImaginaryAxisEigenvalue(String),
    /// The computed P is not positive definite or does not satisfy the equation.
    #[error("eq. (22) has no positive-definite stabilising solution for this Q ({0})")]
    NoSolution(String),
}

/// The error-dynamics matrices A (2n x 2n) and B (2n x n) of eq. (20).
pub fn error_dynamics(kp: &[f64], kv: &[f64]) -> (DMatrix<f64>, DMatrix<f64>) {
    let n = kp.len();
    let mut a = DMatrix::zeros(2 * n, 2 * n);
    let mut b = DMatrix::zeros(2 * n, n);
    for i in 0..n {
        a[(i, n + i)] = 1.0;
        a[(n + i, i)] = -kp[i];
        a[(n + i, n + i)] = -kv[i];
        b[(n + i, i)] = 1.0;
    }
    (a, b)
}

/// The residual A^T P + P A + P B B^T P + Q.
pub fn residual_matrix(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    p: &DMatrix<f64>,
) -> DMatrix<f64> {
    a.transpose() * p + p * a + p * b * b.transpose() * p + q
}

/// Most QR sweeps of the Hamiltonian's Schur decomposition (a 2n x 2n matrix
/// converges in a few times 2n sweeps when it converges at all).
const SCHUR_SWEEPS: usize = 10_000;

/// Solutions this thread solved last, by the bits of (Kp, Kv, Q): a study's runs share their
/// gains and Q (a Monte Carlo of masses solves eq. (22) once, not once a run), and solving it
/// was a third of building a run of the elbow (40 us of 105).
const REMEMBERED: usize = 8;

type Remembered = Vec<(Vec<u64>, Result<RiccatiSolution, RiccatiError>)>;

thread_local! {
    static SOLVED: std::cell::RefCell<Remembered> = const { std::cell::RefCell::new(Vec::new()) };
}

/// Solves eq. (22) for the CTC gains `kp`, `kv` (per joint) and a symmetric
/// positive-definite `q` (2n x 2n). The same inputs, bit for bit, give the same answer, so the
/// last few answers of this thread are remembered ([`REMEMBERED`]).
pub fn solve(kp: &[f64], kv: &[f64], q: &DMatrix<f64>) -> Result<RiccatiSolution, RiccatiError> {
    let key: Vec<u64> =
        kp.iter().chain(kv).chain(q.iter()).map(|v| v.to_bits()).chain([kp.len() as u64]).collect();
    if let Some(found) = SOLVED.with_borrow(|s| s.iter().find(|(k, _)| *k == key).map(|(_, r)| r.clone())) {
        return found;
    }
    let solved = solve_anew(kp, kv, q);
    SOLVED.with_borrow_mut(|s| {
        if s.len() == REMEMBERED {
            drop(s.remove(0));
        }
        s.push((key, solved.clone()));
    });
    solved
}

fn solve_anew(kp: &[f64], kv: &[f64], q: &DMatrix<f64>) -> Result<RiccatiSolution, RiccatiError> {
    let (a, b) = error_dynamics(kp, kv);
    let m = a.nrows();
    let mut h = DMatrix::zeros(2 * m, 2 * m);
    h.view_mut((0, 0), (m, m)).copy_from(&a);
    h.view_mut((0, m), (m, m)).copy_from(&(&b * b.transpose()));
    h.view_mut((m, 0), (m, m)).copy_from(&(-q));
    h.view_mut((m, m), (m, m)).copy_from(&(-a.transpose()));

    let scale = h.norm().max(1.0);
    // A bounded number of QR sweeps: nalgebra's `complex_eigenvalues` iterates
    // without a bound, and some Hamiltonians (a 6-joint arm's, for example) never
    // converge under it; such a Q is refused rather than hanging the caller.
    let schur = nalgebra::linalg::Schur::try_new(h.clone(), f64::EPSILON, SCHUR_SWEEPS).ok_or_else(|| {
        RiccatiError::NoSolution(format!(
            "the eigenvalues of the Hamiltonian did not converge in {SCHUR_SWEEPS} QR sweeps"
        ))
    })?;
    if let Some(lambda) = schur.complex_eigenvalues().iter().find(|l| l.re.abs() <= 1e-7 * scale) {
        return Err(RiccatiError::ImaginaryAxisEigenvalue(format!("{:.4} {:+.4}i", lambda.re, lambda.im)));
    }
    let w = matrix_sign(h)
        .ok_or_else(|| RiccatiError::NoSolution("the sign iteration did not converge".into()))?;

    // The stable subspace is ker(W + I); with columns [I; P] it gives
    // [W12; W22 + I] P = -[W11 + I; W21].
    let eye = DMatrix::<f64>::identity(m, m);
    let mut lhs = DMatrix::zeros(2 * m, m);
    lhs.view_mut((0, 0), (m, m)).copy_from(&w.view((0, m), (m, m)));
    lhs.view_mut((m, 0), (m, m)).copy_from(&(w.view((m, m), (m, m)) + &eye));
    let mut rhs = DMatrix::zeros(2 * m, m);
    rhs.view_mut((0, 0), (m, m)).copy_from(&(-(w.view((0, 0), (m, m)) + &eye)));
    rhs.view_mut((m, 0), (m, m)).copy_from(&(-w.view((m, 0), (m, m))));
    let p = lhs
        .svd(true, true)
        .solve(&rhs, 1e-14)
        .map_err(|e| RiccatiError::NoSolution(format!("least-squares solve failed: {e}")))?;
    let p = (&p + p.transpose()) * 0.5;

    check(&a, &b, q, p)
}

fn check(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    p: DMatrix<f64>,
) -> Result<RiccatiSolution, RiccatiError> {
    if p.iter().any(|v| !v.is_finite()) {
        return Err(RiccatiError::NoSolution("P is not finite".into()));
    }
    if p.clone().cholesky().is_none() {
        return Err(RiccatiError::NoSolution("the stabilising P is not positive definite".into()));
    }
    let residual = residual_matrix(a, b, q, &p).norm();
    let relative_residual = residual / q.norm();
    if relative_residual > 1e-8 {
        return Err(RiccatiError::NoSolution(format!(
            "relative residual {relative_residual:.2e} is too large"
        )));
    }
    Ok(RiccatiSolution { p, residual, relative_residual })
}

/// sign(H) by the scaled Newton iteration Z <- (c Z + (c Z)^-1) / 2,
/// c = |det Z|^(-1/dim). None when it fails to converge.
fn matrix_sign(mut z: DMatrix<f64>) -> Option<DMatrix<f64>> {
    let dim = z.nrows() as f64;
    for _ in 0..100 {
        let lu = z.clone().lu();
        let det = lu.determinant().abs();
        let inv = lu.try_inverse()?;
        let c = if det > 0.0 && det.is_finite() { det.powf(-1.0 / dim) } else { 1.0 };
        let next = (&z * c + inv / c) * 0.5;
        let change = (&next - &z).norm() / next.norm();
        z = next;
        if change < 1e-14 {
            return Some(z);
        }
    }
    let settled = (&z * &z - DMatrix::identity(z.nrows(), z.ncols())).norm() < 1e-8;
    settled.then_some(z)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn q_diag(v: f64, m: usize) -> DMatrix<f64> {
        DMatrix::identity(m, m) * v
    }

    #[test]
    fn paper_values_match_the_notes_with_tiny_residual() {
        let sol = solve(&[8.0, 8.0], &[5.5, 5.5], &q_diag(15.0, 4)).unwrap();
        assert!(sol.relative_residual < 1e-12, "residual {}", sol.relative_residual);
        // Per-joint block in the ordering [e, edot]: ~[[18.52, 1.00], [1.00, 1.86]].
        for j in 0..2 {
            assert!((sol.p[(j, j)] - 18.52).abs() < 0.01, "{}", sol.p);
            assert!((sol.p[(j, 2 + j)] - 1.00).abs() < 0.01, "{}", sol.p);
            assert!((sol.p[(2 + j, 2 + j)] - 1.86).abs() < 0.01, "{}", sol.p);
        }
        assert!(sol.p[(0, 1)].abs() < 1e-10, "joints must decouple");
    }

    #[test]
    fn a_remembered_answer_is_the_answer_solved_anew_and_only_for_the_same_inputs() {
        let (kp, kv) = ([8.0, 8.0], [5.5, 5.5]);
        let first = solve(&kp, &kv, &q_diag(15.0, 4)).unwrap();
        let again = solve(&kp, &kv, &q_diag(15.0, 4)).unwrap();
        let anew = solve_anew(&kp, &kv, &q_diag(15.0, 4)).unwrap();
        assert_eq!(again.p, anew.p);
        assert_eq!(first.p, anew.p);
        // One bit of Q more, or other gains: solved for what they are.
        let nudged = solve(&kp, &kv, &q_diag(f64::from_bits(15f64.to_bits() + 1), 4)).unwrap();
        assert_eq!(
            nudged.p,
            solve_anew(&kp, &kv, &q_diag(f64::from_bits(15f64.to_bits() + 1), 4)).unwrap().p
        );
        let other = solve(&[9.0, 9.0], &kv, &q_diag(15.0, 4)).unwrap();
        assert_ne!(other.p, first.p);
        // Refusals are remembered as refusals.
        for _ in 0..2 {
            assert!(solve(&kp, &kv, &q_diag(30.0, 4)).is_err());
        }
        // More distinct inputs than it keeps: each still answered for itself.
        for k in 0..2 * REMEMBERED {
            let kp = [8.0 + k as f64, 8.0];
            assert_eq!(
                solve(&kp, &kv, &q_diag(15.0, 4)).unwrap().p,
                solve_anew(&kp, &kv, &q_diag(15.0, 4)).unwrap().p
            );
        }
    }

    #[test]
    fn too_large_q_is_refused() {
        let err = solve(&[8.0, 8.0], &[5.5, 5.5], &q_diag(30.0, 4)).unwrap_err();
        assert!(matches!(err, RiccatiError::ImaginaryAxisEigenvalue(_)), "{err}");
        assert!(solve(&[8.0, 8.0], &[5.5, 5.5], &q_diag(20.0, 4)).is_ok());
    }

    #[test]
    fn full_q_with_coupling_is_solved() {
        let mut q = q_diag(10.0, 4);
        q[(0, 1)] = 2.0;
        q[(1, 0)] = 2.0;
        let sol = solve(&[8.0, 6.0], &[5.5, 4.0], &q).unwrap();
        let (a, b) = error_dynamics(&[8.0, 6.0], &[5.5, 4.0]);
        assert!(residual_matrix(&a, &b, &q, &sol.p).norm() < 1e-9);
        let closed = &a + &b * b.transpose() * &sol.p;
        assert!(closed.complex_eigenvalues().iter().all(|l| l.re < 0.0), "A + B B^T P must be Hurwitz");
    }
}
