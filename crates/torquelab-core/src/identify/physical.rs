//! The physically consistent arm with the identified base parameters: among the full
//! parameter vectors whose base parameters are the estimate, the one nearest the given arm
//! whose every link has a positive definite pseudo-inertia J = [[tr(I)/2 1 - I, h], [h^T, m]]
//! (Wensing, Kim and Slotine, RA-L 2018; I about the link frame's origin, h = m c), with a
//! rotor inertia and viscous friction >= 0 and Coulomb levels of the right sign.
//!
//! Both sets are convex (an affine set, and a product of semidefinite cones and half-lines),
//! so Dykstra's alternating projections converge to the point of their intersection nearest
//! the start, in the metric both projections share: the Frobenius norm of each link's J (the
//! projection onto the cone clips J's eigenvalues), plain squares for the other parameters.
//! When the intersection is empty (no physical arm has these base parameters, as noise can
//! make happen) the iteration does not settle, and the answer says so.

use nalgebra::{DMatrix, DVector, Matrix4, SymmetricEigen};

use super::base::BaseParameters;
use super::parameters::{FrictionForm, Parameterisation};

/// Rounds over which the gap between the iterates must shrink by 2% for the search to go on.
const STALL: usize = 2000;

/// Projection rounds at most: the Panda of `tests/integration/identify.rs` takes about 11,500.
const ROUNDS: usize = 30_000;

/// Each link's J is projected onto eigenvalues of at least this fraction of its largest: a
/// margin inside the cone, so that the iterates on the affine set, which approach the
/// intersection from outside, become strictly physical after a few thousand rounds rather
/// than only in the limit. (A link of the library as thin as this is thickened by at most
/// this fraction of its largest second moment.)
pub(super) const MARGIN: f64 = 1e-4;

/// A link's pseudo-inertia from its ten parameters [m, hx, hy, hz, Ixx, Ixy, Iyy, Ixz, Iyz, Izz].
pub(super) fn pseudo_inertia(p: &[f64]) -> Matrix4<f64> {
    let (m, h) = (p[0], [p[1], p[2], p[3]]);
    let (ixx, ixy, iyy, ixz, iyz, izz) = (p[4], p[5], p[6], p[7], p[8], p[9]);
    let half = 0.5 * (ixx + iyy + izz);
    Matrix4::new(
        half - ixx,
        -ixy,
        -ixz,
        h[0],
        -ixy,
        half - iyy,
        -iyz,
        h[1],
        -ixz,
        -iyz,
        half - izz,
        h[2],
        h[0],
        h[1],
        h[2],
        m,
    )
}

/// The ten parameters of a pseudo-inertia (its inverse map).
fn parameters_of(j: &Matrix4<f64>, p: &mut [f64]) {
    let (sxx, syy, szz) = (j[(0, 0)], j[(1, 1)], j[(2, 2)]);
    p[0] = j[(3, 3)];
    p[1..4].copy_from_slice(&[j[(0, 3)], j[(1, 3)], j[(2, 3)]]);
    p[4] = syy + szz;
    p[5] = -j[(0, 1)];
    p[6] = sxx + szz;
    p[7] = -j[(0, 2)];
    p[8] = -j[(1, 2)];
    p[9] = sxx + syy;
}

/// The metric: per link the Gram matrix of the map to J under tr(J J'), 1 elsewhere.
pub(super) fn metric(model: &Parameterisation) -> DMatrix<f64> {
    let (p, per) = (model.count(), model.per_joint());
    let mut g = DMatrix::identity(p, p);
    let unit = |a: usize| {
        let mut e = [0.0; 10];
        e[a] = 1.0;
        pseudo_inertia(&e)
    };
    for j in 0..model.joints() {
        for a in 0..10 {
            for b in 0..10 {
                g[(j * per + a, j * per + b)] = (unit(a) * unit(b)).trace();
            }
        }
    }
    g
}

/// The nearest physically consistent full parameters whose base parameters are `base_values`,
/// or why there are none.
pub(super) fn consistent(
    model: &Parameterisation,
    base: &BaseParameters,
    base_values: &DVector<f64>,
    prior: &[f64],
) -> Result<Vec<f64>, String> {
    let c = &base.combination;
    let g = metric(model);
    let g_inv = g.clone().try_inverse().ok_or("the metric is singular")?;
    let gc = &g_inv * c.transpose();
    let gram = (c * &gc).cholesky().ok_or("the base map has dependent rows")?;
    let onto_base = |x: &DVector<f64>| -> DVector<f64> { x + &gc * gram.solve(&(base_values - c * x)) };
    let mut x = DVector::from_column_slice(prior);
    let mut q = DVector::zeros(x.len());
    let mut last_violation = f64::INFINITY;
    for round in 0..ROUNDS {
        let y = onto_base(&x);
        let z = &y + &q;
        let projected = onto_physical(model, &z);
        q = &z - &projected;
        // The iterates on the affine set approach the intersection; the first that is
        // physical is the answer (within the margin of the nearest).
        if physical(model, &y) {
            return Ok(y.as_slice().to_vec());
        }
        // Between sets that do not meet, the iterates' violation of the cones settles at a
        // positive level: stop once it has shrunk by less than 2% over the last STALL rounds.
        if round % STALL == STALL - 1 {
            let now = violation(model, &y);
            if now > 0.98 * last_violation {
                break;
            }
            last_violation = now;
        }
        x = projected;
    }
    Err("no physically consistent arm has the estimated base parameters (the estimate is not \
         physical, and the nearest physical arms do not reach it: noise, or a model that lacks \
         something the robot has)"
        .into())
}

/// Each link's J clipped to eigenvalues >= MARGIN of its largest; rotor inertia and viscous
/// friction >= 0, Coulomb levels of their sign.
fn onto_physical(model: &Parameterisation, x: &DVector<f64>) -> DVector<f64> {
    let per = model.per_joint();
    let inertial = if model.rotor { 11 } else { 10 };
    let mut out = x.clone();
    for j in 0..model.joints() {
        let p = &mut out.as_mut_slice()[j * per..(j + 1) * per];
        let eigen = SymmetricEigen::new(pseudo_inertia(&p[..10]));
        let floor = MARGIN * eigen.eigenvalues.amax();
        let clipped = eigen.eigenvalues.map(|v| v.max(floor));
        let j4 = eigen.eigenvectors * Matrix4::from_diagonal(&clipped) * eigen.eigenvectors.transpose();
        parameters_of(&j4, &mut p[..10]);
        if model.rotor {
            p[10] = p[10].max(0.0);
        }
        p[inertial] = p[inertial].max(0.0);
        match model.friction {
            FrictionForm::Asymmetric => {
                p[inertial + 1] = p[inertial + 1].max(0.0);
                p[inertial + 2] = p[inertial + 2].min(0.0);
            }
            FrictionForm::Symmetric => p[inertial + 1] = p[inertial + 1].max(0.0),
        }
    }
    out
}

/// How far the worst link's J is from positive semidefinite: minus its smallest eigenvalue.
fn violation(model: &Parameterisation, x: &DVector<f64>) -> f64 {
    let per = model.per_joint();
    (0..model.joints())
        .map(|j| -pseudo_inertia(&x.as_slice()[j * per..j * per + 10]).symmetric_eigenvalues().min())
        .fold(f64::NEG_INFINITY, f64::max)
}

/// Whether every link's J is positive definite and the drive parameters have their signs.
pub(super) fn physical(model: &Parameterisation, x: &DVector<f64>) -> bool {
    let per = model.per_joint();
    let inertial = if model.rotor { 11 } else { 10 };
    (0..model.joints()).all(|j| {
        let p = &x.as_slice()[j * per..(j + 1) * per];
        let eigen = pseudo_inertia(&p[..10]).symmetric_eigenvalues();
        let drives = (!model.rotor || p[10] >= 0.0) && p[inertial] >= 0.0;
        let coulomb = match model.friction {
            FrictionForm::Asymmetric => p[inertial + 1] >= 0.0 && p[inertial + 2] <= 0.0,
            FrictionForm::Symmetric => p[inertial + 1] >= 0.0,
        };
        eigen.min() > 0.0 && drives && coulomb
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_pseudo_inertia_map_inverts() {
        let p = [2.0, 0.1, -0.2, 0.3, 0.5, 0.01, 0.6, -0.02, 0.03, 0.7];
        let mut back = [0.0; 10];
        parameters_of(&pseudo_inertia(&p), &mut back);
        for (a, b) in p.iter().zip(back) {
            assert!((a - b).abs() < 1e-15);
        }
    }
}
