//! The dynamics of a serial chain as linear in its links' inertial parameters:
//! Y(q, qdot, qdot_r, qddot_r) a = M(q) qddot_r + C(q, qdot) qdot_r + G(q), with
//! C the Christoffel factorisation (Mdot - 2C skew-symmetric), as Slotine-Li
//! adaptive control needs.
//!
//! The one-velocity regressor Y1(q, v, w) a = M(q) w + C(q, v) v + g G(q) comes from
//! the Newton-Euler recursion written per inertial parameter (Atkeson, An and
//! Hollerbach, IJRR 5(3), 1986): the forward pass gives every link's angular
//! velocity, angular acceleration and the acceleration of its frame's origin;
//! each of the link's ten parameters then contributes a known wrench, which the
//! joints inboard of it feel. The two-velocity regressor follows exactly from it
//! by polarisation: C(q, u) w (Christoffel) is the symmetric bilinear form
//! B(u, w) whose diagonal B(v, v) is the velocity product C(q, v) v, so
//! B(u, w) = (B(u + w, u + w) - B(u - w, u - w)) / 4 and
//! Y = Y1(q, 0, qddot_r) + (Y1_0(q, qdot + qdot_r, 0) - Y1_0(q, qdot - qdot_r, 0)) / 4,
//! Y1_0 without gravity. (Niemeyer and Slotine, 1991, reach the same Y with one
//! modified recursion; this form reuses the standard one and is exact to rounding.)

use nalgebra::{DMatrix, DVector, Matrix3, Vector3};

use super::JointKind;
use super::{ChainData, SerialChain};

/// Parameters per link: [m, m c_x, m c_y, m c_z, I_xx, I_xy, I_yy, I_xz, I_yz,
/// I_zz, I_a], the inertia about the link frame's origin in the link frame
/// (Pinocchio's order), and I_a the reflected rotor inertia G^2 J_m.
pub const PARAMETERS_PER_LINK: usize = 11;

/// The six symmetric unit tensors in the order xx, xy, yy, xz, yz, zz.
fn inertia_basis() -> [Matrix3<f64>; 6] {
    let e = |i: usize, j: usize| {
        let mut m = Matrix3::zeros();
        m[(i, j)] = 1.0;
        m[(j, i)] = 1.0;
        m
    };
    [e(0, 0), e(0, 1), e(1, 1), e(0, 2), e(1, 2), e(2, 2)]
}

impl SerialChain {
    /// The chain's parameter vector a (see [`PARAMETERS_PER_LINK`]), into `out` (11 n entries).
    pub fn parameters(&self, out: &mut [f64]) {
        for (k, link) in self.links.iter().enumerate() {
            let (m, c) = (link.mass, link.com);
            let origin = link.inertia + m * (Matrix3::identity() * c.dot(&c) - c * c.transpose());
            let p = &mut out[PARAMETERS_PER_LINK * k..PARAMETERS_PER_LINK * (k + 1)];
            p[0] = m;
            p[1..4].copy_from_slice((c * m).as_slice());
            let i = origin;
            p[4..10].copy_from_slice(&[i[(0, 0)], i[(0, 1)], i[(1, 1)], i[(0, 2)], i[(1, 2)], i[(2, 2)]]);
            p[10] = link.motor;
        }
    }

    /// Y(q, qdot, qdot_r, qddot_r) (n x 11 n) into `y`: Y a = M qddot_r + C(q, qdot) qdot_r + G
    /// (friction is not part of it). Allocates nothing with data from [`crate::model::Dynamics::data`].
    pub fn regressor(
        &self,
        data: &mut ChainData,
        q: &DVector<f64>,
        qdot: &DVector<f64>,
        qdot_r: &DVector<f64>,
        qddot_r: &DVector<f64>,
        y: &mut DMatrix<f64>,
    ) {
        y.fill(0.0);
        self.place(data, q);
        self.add_one_velocity(data, |_| 0.0, |i| qddot_r[i], 1.0, 1.0, y);
        self.add_one_velocity(data, |i| qdot[i] + qdot_r[i], |_| 0.0, 0.0, 0.25, y);
        self.add_one_velocity(data, |i| qdot[i] - qdot_r[i], |_| 0.0, 0.0, -0.25, y);
    }

    /// Adds `scale` Y1(q, v, w) to `y`, the frames already placed at q:
    /// Y1 a = M(q) w + C(q, v) v + gravity_scale G(q).
    fn add_one_velocity(
        &self,
        data: &mut ChainData,
        v: impl Fn(usize) -> f64,
        w: impl Fn(usize) -> f64,
        gravity_scale: f64,
        scale: f64,
        y: &mut DMatrix<f64>,
    ) {
        let ChainData { frames, scratch } = data;
        let n = self.links.len();
        let (mut omega, mut domega, mut a) =
            (Vector3::zeros(), Vector3::zeros(), -self.gravity * gravity_scale);
        let mut prev_origin = Vector3::zeros();
        // Forward: per link, in its own frame, omega, domega and the acceleration of the frame origin.
        for i in 0..n {
            let (f, link) = (&frames[i], &self.links[i]);
            let r = f.origin - prev_origin;
            a += domega.cross(&r) + omega.cross(&omega.cross(&r));
            match link.joint {
                JointKind::Revolute => {
                    domega += f.axis * w(i) + omega.cross(&(f.axis * v(i)));
                    omega += f.axis * v(i);
                }
                JointKind::Prismatic => a += f.axis * w(i) + 2.0 * omega.cross(&(f.axis * v(i))),
            }
            let frame_origin = f.com - f.rotation * link.com;
            let to_frame = frame_origin - f.origin;
            let a_frame = a + domega.cross(&to_frame) + omega.cross(&omega.cross(&to_frame));
            let rt = f.rotation.transpose();
            scratch[i] = [rt * omega, rt * domega, rt * a_frame, frame_origin, Vector3::zeros()];
            prev_origin = f.origin;
        }
        let basis = inertia_basis();
        let axes = [Vector3::x(), Vector3::y(), Vector3::z()];
        for k in 0..n {
            let [w_l, dw_l, a_l, p_k, _] = scratch[k];
            let r = frames[k].rotation;
            // The wrench (force, moment about the frame origin) of each unit parameter, link frame.
            let mut wrenches = [(Vector3::zeros(), Vector3::zeros()); 10];
            wrenches[0] = (a_l, Vector3::zeros());
            for (j, e) in axes.iter().enumerate() {
                wrenches[1 + j] = (dw_l.cross(e) + w_l.cross(&w_l.cross(e)), e.cross(&a_l));
            }
            for (j, b) in basis.iter().enumerate() {
                wrenches[4 + j] = (Vector3::zeros(), b * dw_l + w_l.cross(&(b * w_l)));
            }
            for (j, (force, moment)) in wrenches.iter().enumerate() {
                let (force, moment) = (r * force, r * moment);
                let column = PARAMETERS_PER_LINK * k + j;
                for i in 0..=k {
                    let fi = &frames[i];
                    let value = match self.links[i].joint {
                        JointKind::Revolute => fi.axis.dot(&(moment + (p_k - fi.origin).cross(&force))),
                        JointKind::Prismatic => fi.axis.dot(&force),
                    };
                    y[(i, column)] += scale * value;
                }
            }
            y[(k, PARAMETERS_PER_LINK * k + 10)] += scale * w(k);
        }
    }
}

impl SerialChain {
    /// Sets every link's inertial parameters from a vector a laid out as [`Self::parameters`]
    /// writes it: the mass, the centre of mass m c / m, the inertia moved from the frame's
    /// origin to the centre of mass, the rotor inertia. A link of zero mass gets its centre at
    /// the origin (its first moment must then be zero for the round trip to hold).
    pub fn set_parameters(&mut self, a: &[f64]) {
        for (k, link) in self.links.iter_mut().enumerate() {
            let p = &a[PARAMETERS_PER_LINK * k..PARAMETERS_PER_LINK * (k + 1)];
            let m = p[0];
            let c = if m != 0.0 { Vector3::new(p[1], p[2], p[3]) / m } else { Vector3::zeros() };
            let origin = Matrix3::new(p[4], p[5], p[7], p[5], p[6], p[8], p[7], p[8], p[9]);
            link.mass = m;
            link.com = c;
            link.inertia = origin - m * (Matrix3::identity() * c.dot(&c) - c * c.transpose());
            link.motor = p[10];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::urdf::shared_urdf;
    use crate::model::{Arm, Dynamics};

    fn arms() -> Vec<(&'static str, SerialChain)> {
        let urdf = |file: &str, locked: &[&str]| {
            let locked = locked.iter().map(|j| (j.to_string(), 0.02)).collect();
            crate::model::chain_from_urdf(&shared_urdf(file), &locked, [0.0, 0.0, -9.81]).unwrap()
        };
        let puma = match Arm::from_spec(&crate::library::find("puma560").unwrap().arm) {
            Arm::Serial(chain) => *chain,
            Arm::TwoLink(_) => unreachable!(),
        };
        let fingers = ["panda_finger_joint1", "panda_finger_joint2"];
        vec![
            ("UR5", urdf("ur5_robot.urdf", &[])),
            ("Panda", urdf("panda.urdf", &fingers)),
            ("PUMA 560 (DH, rotor inertia)", puma),
        ]
    }

    /// The chain's parameter vector, and a regressor buffer for it.
    fn parameters_and_buffer(chain: &SerialChain) -> (DVector<f64>, DMatrix<f64>) {
        let n = chain.dof();
        let mut theta = vec![0.0; PARAMETERS_PER_LINK * n];
        chain.parameters(&mut theta);
        (DVector::from_vec(theta), DMatrix::zeros(n, PARAMETERS_PER_LINK * n))
    }

    fn vector(n: usize, seed: f64) -> DVector<f64> {
        DVector::from_fn(n, |i, _| (seed * (i as f64 + 1.3)).sin() * 1.7)
    }

    /// With qdot_r = qdot the regressor is the inverse dynamics' (friction aside), to 1e-12.
    #[test]
    fn the_regressor_times_the_parameters_is_the_inverse_dynamics() {
        for (name, chain) in arms() {
            let n = chain.dof();
            let mut data = chain.data();
            let (theta, mut y) = parameters_and_buffer(&chain);
            for seed in [0.3, 1.1, 2.9] {
                let (q, qdot, qddot) = (vector(n, seed), vector(n, seed + 0.5), vector(n, seed + 1.7));
                chain.regressor(&mut data.chain, &q, &qdot, &qdot, &qddot, &mut y);
                let mut tau = DVector::zeros(n);
                chain.inverse_dynamics(&mut data, &q, &qdot, &qddot, &mut tau);
                let mut friction = DVector::zeros(n);
                chain.friction(&qdot, &mut friction);
                let expected = tau - friction;
                let error = (&y * &theta - &expected).amax() / expected.amax().max(1.0);
                assert!(error < 1e-12, "{name}: relative error {error:e}");
            }
        }
    }

    /// With two velocities: Y a = M qddot_r + C(q, qdot) qdot_r + G, C from the
    /// Christoffel symbols of M (by central differences, hence the 1e-6).
    #[test]
    fn the_two_velocity_regressor_uses_the_christoffel_factorisation() {
        for (name, chain) in arms() {
            let n = chain.dof();
            let mut data = chain.data();
            let (theta, mut y) = parameters_and_buffer(&chain);
            let (q, qdot, qdot_r, qddot_r) =
                (vector(n, 0.7), vector(n, 1.9), vector(n, -0.4), vector(n, 2.3));
            chain.regressor(&mut data.chain, &q, &qdot, &qdot_r, &qddot_r, &mut y);
            let (mut m, mut c, mut g) = (DMatrix::zeros(n, n), DMatrix::zeros(n, n), DVector::zeros(n));
            chain.mass_matrix(&mut data, &q, &mut m);
            chain.coriolis_matrix(&mut data, &q, &qdot, &mut c);
            chain.gravity(&mut data, &q, &mut g);
            let expected = &m * &qddot_r + &c * &qdot_r + &g;
            let error = (&y * &theta - &expected).amax() / expected.amax().max(1.0);
            assert!(error < 1e-6, "{name}: relative error {error:e}");
            // And it is not the one-velocity inverse dynamics M qddot_r + C(q, qdot) qdot + G.
            let one_velocity = &m * &qddot_r + &c * &qdot + &g;
            assert!(
                (&one_velocity - &expected).amax() > 1e-3,
                "{name}: the test cannot tell the forms apart"
            );
        }
    }
}
