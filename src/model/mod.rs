//! Rigid-body dynamics of manipulators: M(q), C(q, qdot), G(q).
//!
//! Follows Pinocchio's split: a model holds what never changes during a run,
//! and every buffer an algorithm writes lives in caller-owned outputs, so no
//! call allocates. This module knows nothing of controllers or time.

mod plant;
mod two_link;

pub use plant::Plant;
pub use two_link::TwoLinkPlanar;

use nalgebra::{DMatrix, DVector};

use crate::spec::ArmSpec;

/// Dynamics of an n-joint arm, M(q) qddot + C(q, qdot) qdot + G(q) = tau.
/// Implementations write into caller-owned buffers and never allocate.
pub trait Dynamics {
    /// Number of joints n.
    fn dof(&self) -> usize;
    /// The inertia matrix M(q) (symmetric positive definite), n x n.
    fn mass_matrix(&self, q: &DVector<f64>, m: &mut DMatrix<f64>);
    /// The Coriolis/centripetal matrix C(q, qdot), in the factorisation for which
    /// Mdot - 2C is skew-symmetric.
    fn coriolis_matrix(&self, q: &DVector<f64>, qdot: &DVector<f64>, c: &mut DMatrix<f64>);
    /// The gravity vector G(q).
    fn gravity(&self, q: &DVector<f64>, g: &mut DVector<f64>);
    /// The bias H(q, qdot) = C(q, qdot) qdot + G(q) of eq. (6).
    fn bias(&self, q: &DVector<f64>, qdot: &DVector<f64>, h: &mut DVector<f64>);
    /// Kinetic and potential energy, J.
    fn energy(&self, q: &DVector<f64>, qdot: &DVector<f64>) -> (f64, f64);
}

/// Any supported arm, dispatched without trait objects.
#[derive(Debug, Clone, PartialEq)]
pub enum Arm {
    /// The paper's two-link planar elbow.
    TwoLink(TwoLinkPlanar),
}

impl Arm {
    /// Builds the model of a validated arm spec.
    pub fn from_spec(spec: &ArmSpec) -> Self {
        match spec {
            ArmSpec::TwoLinkPlanar(p) => Arm::TwoLink(TwoLinkPlanar::new(p)),
        }
    }
}

impl Dynamics for Arm {
    fn dof(&self) -> usize {
        match self {
            Arm::TwoLink(a) => a.dof(),
        }
    }
    fn mass_matrix(&self, q: &DVector<f64>, m: &mut DMatrix<f64>) {
        match self {
            Arm::TwoLink(a) => a.mass_matrix(q, m),
        }
    }
    fn coriolis_matrix(&self, q: &DVector<f64>, qdot: &DVector<f64>, c: &mut DMatrix<f64>) {
        match self {
            Arm::TwoLink(a) => a.coriolis_matrix(q, qdot, c),
        }
    }
    fn gravity(&self, q: &DVector<f64>, g: &mut DVector<f64>) {
        match self {
            Arm::TwoLink(a) => a.gravity(q, g),
        }
    }
    fn bias(&self, q: &DVector<f64>, qdot: &DVector<f64>, h: &mut DVector<f64>) {
        match self {
            Arm::TwoLink(a) => a.bias(q, qdot, h),
        }
    }
    fn energy(&self, q: &DVector<f64>, qdot: &DVector<f64>) -> (f64, f64) {
        match self {
            Arm::TwoLink(a) => a.energy(q, qdot),
        }
    }
}

/// Solves M x = b in place with a Cholesky factor held in `scratch` (n x n),
/// without allocating: the matrix storage is moved in and out of nalgebra's
/// `Cholesky`. Returns false when M is not positive definite.
pub fn solve_spd_in_place(
    m: &DMatrix<f64>,
    scratch: &mut DMatrix<f64>,
    b: &mut DVector<f64>,
) -> bool {
    scratch.copy_from(m);
    let storage = std::mem::replace(scratch, DMatrix::zeros(0, 0));
    match nalgebra::Cholesky::new(storage) {
        Some(chol) => {
            chol.solve_mut(b);
            *scratch = chol.unpack();
            true
        }
        None => {
            *scratch = DMatrix::zeros(m.nrows(), m.ncols());
            false
        }
    }
}
