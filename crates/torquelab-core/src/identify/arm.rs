//! The identified parameters written back into the given arm's format, and each link's
//! physical consistency.

use crate::model::{Dynamics, SerialChain, UrdfBody, with_bodies};
use crate::spec::{ArmSpec, SerialArmSpec, UrdfArmSpec};

use super::parameters::Parameterisation;

/// `arm` with every inertial and friction parameter from `full` (laid out as
/// [`Parameterisation::values`]).
pub(super) fn write(arm: &ArmSpec, model: &Parameterisation, full: &[f64]) -> Result<ArmSpec, String> {
    let chain = model.chain_with(full);
    let per = model.per_joint();
    match arm {
        ArmSpec::Serial(spec) => {
            let mut links = spec.links.clone();
            for (j, link) in links.iter_mut().enumerate() {
                let p = &full[j * per..(j + 1) * per];
                let (mass, com, i) = chain.link_inertial(j);
                let g = if link.gear_ratio == 0.0 { 1.0 } else { link.gear_ratio };
                link.gear_ratio = g;
                link.mass = mass;
                link.mass_scale = 1.0;
                link.com = [com.x, com.y, com.z];
                link.inertia = [i[(0, 0)], i[(1, 1)], i[(2, 2)], i[(0, 1)], i[(0, 2)], i[(1, 2)]];
                link.motor_inertia = p[10] / (g * g);
                link.viscous_friction = p[11] / (g * g);
                link.coulomb_friction = [p[12] / g.abs(), p[13] / g.abs()];
            }
            Ok(ArmSpec::Serial(SerialArmSpec { links, ..spec.clone() }))
        }
        ArmSpec::Urdf(spec) => {
            let bodies: Vec<UrdfBody> = (0..chain.dof())
                .map(|j| {
                    let p = &full[j * per..(j + 1) * per];
                    let (mass, com, inertia) = chain.link_inertial(j);
                    UrdfBody { mass, com, inertia, damping: p[10], friction: p[11] }
                })
                .collect();
            let urdf = with_bodies(&spec.urdf, &spec.locked_joints, &bodies)?;
            Ok(ArmSpec::Urdf(UrdfArmSpec { urdf, ..spec.clone() }))
        }
        ArmSpec::TwoLinkPlanar(_) => Err("the two-link elbow is not identified by link".into()),
    }
}

/// Each link's physical consistency: m > 0 and the principal moments about the centre of
/// mass positive and each at most the sum of the other two (the pseudo-inertia is then
/// positive definite).
pub(super) fn checks(chain: &SerialChain) -> Vec<super::LinkCheck> {
    (0..chain.dof())
        .map(|j| {
            let (mass, _, inertia) = chain.link_inertial(j);
            let moments = inertia.symmetric_eigenvalues();
            let (a, b, c) = (moments[0], moments[1], moments[2]);
            let scale = moments.iter().map(|v| v.abs()).fold(0.0, f64::max);
            let slack = 1e-12 * scale;
            let why = if mass <= 0.0 {
                Some(format!("its mass is {mass} kg"))
            } else if moments.min() <= -slack {
                Some(format!(
                    "a principal moment of inertia about its centre of mass is {} kg m^2",
                    moments.min()
                ))
            } else if a > b + c + slack || b > a + c + slack || c > a + b + slack {
                Some(format!("its principal moments [{a}, {b}, {c}] kg m^2 break the triangle inequality"))
            } else {
                None
            };
            super::LinkCheck { joint: j + 1, physical: why.is_none(), why }
        })
        .collect()
}
