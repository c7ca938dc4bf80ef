//! An identification's covariance as an uncertainty block: a correlated normal over the
//! identified DH arm's link masses, rotor inertias and friction, ready for a tune's
//! `uncertainty.monte_carlo.parameters` or a Monte Carlo study's `parameters` (with the
//! identified arm as `robot.actual`, which its pointers address).
//!
//! The covariance of the full parameters is the base parameters' carried by the linear
//! minimum-change lift, in the metric the physical arm is chosen in ([`super::physical`]):
//! L = G^-1 C^T (C G^-1 C^T)^-1, cov(theta) = L cov(theta_b) L^T. What the log cannot
//! determine gets no variance here; a quantity whose variance is zero, or that the others
//! already fix (the group's covariance would be singular), is left out.

use nalgebra::DMatrix;

use super::base::BaseParameters;
use super::parameters::Parameterisation;
use crate::spec::SerialArmSpec;
use crate::sweep::{Distribution, RandomParameter};

/// The name of the correlated group written.
pub const GROUP: &str = "identified";

/// The uncertainty block of an identified DH arm `arm` (parameters `full`, base covariance
/// `covariance`).
pub(super) fn of(
    model: &Parameterisation,
    base: &BaseParameters,
    covariance: &DMatrix<f64>,
    full: &[f64],
    arm: &SerialArmSpec,
) -> Vec<RandomParameter> {
    let g_inv = super::physical::metric(model).try_inverse().expect("the metric is positive definite");
    let c = &base.combination;
    let gc = &g_inv * c.transpose();
    let Some(gram) = (c * &gc).cholesky() else { return Vec::new() };
    let lift = &gc * gram.inverse();
    let full_covariance = &lift * covariance * lift.transpose();
    let per = model.per_joint();
    // (pointer, index into the full vector, factor from the parameter to the spec's field, sign
    // its draws keep: +1 at least 0, -1 at most 0)
    let mut quantities: Vec<Quantity> = Vec::new();
    for (j, link) in arm.links.iter().enumerate() {
        let g = if link.gear_ratio == 0.0 { 1.0 } else { link.gear_ratio };
        let at = |field: &str| format!("/robot/actual/links/{j}/{field}");
        quantities.push((at("mass"), j * per, 1.0, 1.0));
        quantities.push((at("motor_inertia"), j * per + 10, 1.0 / (g * g), 1.0));
        quantities.push((at("viscous_friction"), j * per + 11, 1.0 / (g * g), 1.0));
        quantities.push((at("coulomb_friction/0"), j * per + 12, 1.0 / g.abs(), 1.0));
        quantities.push((at("coulomb_friction/1"), j * per + 13, 1.0 / g.abs(), -1.0));
    }
    // Keep each quantity the ones before it do not already fix (a well-conditioned group), and
    // whose mean is strictly of its sign (the group is truncated there).
    let mut kept: Vec<Quantity> = Vec::new();
    for q in quantities {
        let variance = full_covariance[(q.1, q.1)] * q.2 * q.2;
        if variance.is_nan() || variance <= 0.0 || full[q.1] * q.2 * q.3 <= 0.0 {
            continue;
        }
        let mut trial = kept.clone();
        trial.push(q.clone());
        let sigma = group_covariance(&full_covariance, &trial);
        let well_conditioned = sigma.clone().cholesky().is_some_and(|l| {
            let d = l.l().diagonal();
            d.min() > 1e-6 * d.max()
        });
        if well_conditioned {
            kept = trial;
        }
    }
    let sigma = group_covariance(&full_covariance, &kept);
    kept.iter()
        .enumerate()
        .map(|(r, (pointer, index, factor, sign))| RandomParameter {
            pointer: pointer.clone(),
            distribution: Distribution::CorrelatedNormal {
                group: GROUP.into(),
                mean: full[*index] * factor,
                covariance: (0..kept.len()).map(|c| 0.5 * (sigma[(r, c)] + sigma[(c, r)])).collect(),
                low: (*sign > 0.0).then_some(0.0),
                high: (*sign < 0.0).then_some(0.0),
            },
        })
        .collect()
}

/// A quantity of the block: (pointer, index into the full vector, factor from the parameter to
/// the spec's field, the sign its draws keep).
type Quantity = (String, usize, f64, f64);

fn group_covariance(full: &DMatrix<f64>, members: &[Quantity]) -> DMatrix<f64> {
    let m = members.len();
    DMatrix::from_fn(m, m, |r, c| full[(members[r].1, members[c].1)] * members[r].2 * members[c].2)
}
