//! The physically consistent estimate: the full parameters that fit the log best among those
//! whose every link has a positive definite pseudo-inertia (a linear matrix inequality,
//! Wensing, Kim and Slotine, RA-L 2018), with rotor inertia and viscous friction >= 0 and
//! Coulomb levels of their sign. For when noise (or a short log) puts the least-squares base
//! parameters out of every physical arm's reach, so that [`super::physical`] finds none.
//!
//! The problem: minimise |R (C theta - b)|^2 + lambda |theta - prior|_G^2, where b and R are
//! the weighted fit's estimate and factor (so the first term is how much the weighted residual's
//! squares grow), C the base map, G the metric [`super::physical`] chooses arms in, and lambda
//! small: it only picks, among the arms that fit equally, the one nearest the given arm.
//!
//! Solved with Clarabel (an interior-point conic solver) by cutting planes: each round solves the
//! quadratic program with every link's LMI replaced by the half-spaces v^T J v >= margin for the
//! eigenvectors v that earlier rounds found violating it, and adds a half-space per negative
//! eigenvalue of the new solution, until every link's J is positive definite. The half-spaces
//! contain the LMI's set, so the last round's optimum is at least as good as the best arm whose
//! links keep the margin, and it is physical: it is that problem's solution within the margin.
//! (Clarabel's own semidefinite cones need a system BLAS and LAPACK, which would make building
//! torquelab need more than cargo; its quadratic programs are pure Rust.)

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, ZeroConeT};
use nalgebra::{DMatrix, DVector, Matrix4, SymmetricEigen, Vector4};

use super::base::BaseParameters;
use super::estimate::Fit;
use super::parameters::{FrictionForm, Parameterisation};
use super::physical::{metric, physical, pseudo_inertia};

/// Rounds of cutting planes at most (the tests' logs need a few dozen).
const ROUNDS: usize = 400;

/// The regulariser's whole weight at the least-squares arm nearest the given one, in the
/// fit's units (the noise's variance): it only breaks ties among the arms that fit alike,
/// and can cost the fit at most about this much.
const NEAREST: f64 = 1e-4;

/// Each link's cuts ask for v^T J v of at least this fraction of the given arm's J's largest
/// eigenvalue: a margin inside the cone so that the cuts' optimum, approached from outside,
/// becomes strictly physical in finitely many rounds.
const CUT_MARGIN: f64 = 1e-6;

/// What the consistent estimate found.
#[derive(Debug, Clone)]
pub(super) struct Constrained {
    /// The full parameters.
    pub theta: Vec<f64>,
    /// How much the weighted residual's sum of squares grew over the least-squares fit's, in
    /// units of the noise's variance.
    pub added_squares: f64,
    /// Rounds of cutting planes taken.
    pub rounds: usize,
    /// Half-spaces that stood for the links' LMIs at the end.
    pub cuts: usize,
}

/// One linear constraint a . theta >= bound.
struct AtLeast {
    a: Vec<(usize, f64)>,
    bound: f64,
}

/// The problem in x = theta - start, start the least-squares arm nearest the given one, and
/// y = R C x (the weighted residual's growth is |y|^2): variables [x, y], minimise
/// |y|^2 + lambda |start + x - prior|_G^2 subject to R C x - y = 0 and the cuts.
struct Problem {
    start: DVector<f64>,
    /// P, upper triangle.
    hessian: CscMatrix<f64>,
    linear: Vec<f64>,
    /// [R C, -I].
    equalities: DMatrix<f64>,
}

impl Problem {
    fn new(model: &Parameterisation, base: &BaseParameters, fit: &Fit, prior: &[f64]) -> Self {
        let (p, r) = (model.count(), base.count());
        let start = DVector::from_column_slice(&base.lift(&fit.theta, prior));
        let g = metric(model);
        let away = &start - DVector::from_column_slice(prior);
        let lambda = NEAREST / (away.dot(&(&g * &away))).max(f64::MIN_POSITIVE);
        let mut hessian = DMatrix::zeros(p + r, p + r);
        hessian.view_mut((0, 0), (p, p)).copy_from(&(2.0 * lambda * &g));
        hessian.view_mut((p, p), (r, r)).fill_diagonal(2.0);
        let mut linear = vec![0.0; p + r];
        linear[..p].copy_from_slice((2.0 * lambda * &g * &away).as_slice());
        let mut equalities = DMatrix::zeros(r, p + r);
        equalities.view_mut((0, 0), (r, p)).copy_from(&(&fit.information_factor * &base.combination));
        equalities.view_mut((0, p), (r, r)).fill_diagonal(-1.0);
        Self { start, hessian: csc(&hessian, true), linear, equalities }
    }

    /// theta under `constraints`.
    fn solve(&self, constraints: &[AtLeast]) -> Result<DVector<f64>, String> {
        let (r, columns) = (self.equalities.nrows(), self.equalities.ncols());
        let p = self.start.len();
        let mut a = DMatrix::zeros(r + constraints.len(), columns);
        a.view_mut((0, 0), (r, columns)).copy_from(&self.equalities);
        let mut b = vec![0.0; r];
        // a . (start + x) >= bound  <=>  -a . x + s = a . start - bound, s >= 0.
        for (i, c) in constraints.iter().enumerate() {
            let mut at_start = 0.0;
            for &(k, coefficient) in &c.a {
                a[(r + i, k)] = -coefficient;
                at_start += coefficient * self.start[k];
            }
            b.push(at_start - c.bound);
        }
        let cones = [ZeroConeT(r), NonnegativeConeT(constraints.len())];
        let settings = DefaultSettings { verbose: false, ..DefaultSettings::default() };
        let mut solver =
            DefaultSolver::new(&self.hessian, &self.linear, &csc(&a, false), &b, &cones, settings)
                .map_err(|e| format!("the solver refused the consistent estimate's problem: {e}"))?;
        solver.solve();
        match solver.solution.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {
                Ok(&self.start + DVector::from_column_slice(&solver.solution.x[..p]))
            }
            other => Err(format!("the consistent estimate's solver stopped: {other:?}")),
        }
    }
}

/// The best-fitting physical arm (nearest `prior` among those), or why none was found.
pub(super) fn estimate(
    model: &Parameterisation,
    base: &BaseParameters,
    fit: &Fit,
    prior: &[f64],
) -> Result<Constrained, String> {
    let per = model.per_joint();
    let problem = Problem::new(model, base, fit, prior);
    let margins: Vec<f64> = (0..model.joints())
        .map(|j| {
            let largest = pseudo_inertia(&prior[j * per..j * per + 10]).symmetric_eigenvalues().amax();
            CUT_MARGIN * largest.max(1e-9)
        })
        .collect();
    let mut constraints = drive_signs(model);
    // Start with each link's diagonal of J: the unit vectors' half-spaces.
    for (j, &margin) in margins.iter().enumerate() {
        for k in 0..4 {
            constraints.push(cut(j * per, &Vector4::ith(k, 1.0), margin));
        }
    }
    let mut link_cuts = 4 * model.joints();
    for round in 1..=ROUNDS {
        let theta = problem.solve(&constraints)?;
        let mut violated = false;
        for (j, &margin) in margins.iter().enumerate() {
            let eigen = SymmetricEigen::new(pseudo_inertia(&theta.as_slice()[j * per..j * per + 10]));
            for (k, &value) in eigen.eigenvalues.iter().enumerate() {
                if value <= 0.5 * margin {
                    violated |= value <= 0.0;
                    constraints.push(cut(j * per, &eigen.eigenvectors.column(k).into_owned(), margin));
                    link_cuts += 1;
                }
            }
        }
        if !violated {
            let theta = with_drive_signs(model, theta);
            if !physical(model, &theta) {
                return Err("the consistent estimate's solution is not physical".into());
            }
            let grown = &fit.information_factor * (&fit.theta - &base.combination * &theta);
            return Ok(Constrained {
                theta: theta.as_slice().to_vec(),
                added_squares: grown.norm_squared(),
                rounds: round,
                cuts: link_cuts,
            });
        }
    }
    Err(format!("the consistent estimate did not settle in {ROUNDS} rounds of cutting planes"))
}

/// v^T J(theta_link) v >= margin, for the link whose parameters start at `first`.
fn cut(first: usize, v: &Vector4<f64>, margin: f64) -> AtLeast {
    let a = (0..10)
        .map(|k| {
            let mut e = [0.0; 10];
            e[k] = 1.0;
            let j: Matrix4<f64> = pseudo_inertia(&e);
            (first + k, (v.transpose() * j * v)[0])
        })
        .filter(|(_, c)| *c != 0.0)
        .collect();
    AtLeast { a, bound: margin }
}

/// Rotor inertia and viscous friction >= 0, Coulomb levels of their sign.
fn drive_signs(model: &Parameterisation) -> Vec<AtLeast> {
    let per = model.per_joint();
    let inertial = if model.rotor { 11 } else { 10 };
    let mut out = Vec::new();
    for j in 0..model.joints() {
        let at = |k: usize, sign: f64| AtLeast { a: vec![(j * per + k, sign)], bound: 0.0 };
        if model.rotor {
            out.push(at(10, 1.0));
        }
        out.push(at(inertial, 1.0));
        out.push(at(inertial + 1, 1.0));
        if model.friction == FrictionForm::Asymmetric {
            out.push(at(inertial + 2, -1.0));
        }
    }
    out
}

/// The drive parameters with the solver's round-off across zero removed.
fn with_drive_signs(model: &Parameterisation, mut theta: DVector<f64>) -> DVector<f64> {
    for c in drive_signs(model) {
        let (k, sign) = c.a[0];
        if sign * theta[k] < 0.0 {
            theta[k] = 0.0;
        }
    }
    theta
}

/// A dense matrix in compressed sparse columns (its upper triangle only when `upper`).
fn csc(m: &DMatrix<f64>, upper: bool) -> CscMatrix<f64> {
    let (rows, cols) = m.shape();
    let (mut colptr, mut rowval, mut nzval) = (vec![0], Vec::new(), Vec::new());
    for c in 0..cols {
        for r in 0..rows {
            if (!upper || r <= c) && m[(r, c)] != 0.0 {
                rowval.push(r);
                nzval.push(m[(r, c)]);
            }
        }
        colptr.push(rowval.len());
    }
    CscMatrix::new(rows, cols, colptr, rowval, nzval)
}
