//! Serial chains of revolute and prismatic joints described by standard or
//! modified Denavit-Hartenberg tables, with the recursive Newton-Euler
//! algorithm (RNEA) for inverse dynamics and the bias and gravity terms, and
//! the composite-rigid-body algorithm (CRBA) for M(q).
//!
//! Both algorithms work with world-frame 3-vectors (nalgebra's stack-allocated
//! `Vector3`/`Matrix3`). The chain itself is constant (`Send + Sync`, shared
//! freely); the per-link frames of the current q and the RNEA's per-link
//! quantities live in a [`ChainData`] inside the caller's [`ModelData`], filled
//! in place, so with data sized by [`Dynamics::data`] `mass_matrix`, `bias`,
//! `gravity`, `energy` and `inverse_dynamics` never allocate.
//! `coriolis_matrix` (numerical Christoffel symbols, for tests and inspection) does.

mod regressor;

use nalgebra::{DMatrix, DVector, Matrix3, Rotation3, Vector3};

pub use regressor::PARAMETERS_PER_LINK;

use super::{Dynamics, JointTrig, ModelData};
use crate::spec::{DhConvention, JointKind, SerialArmSpec};

/// One link: its joint, the fixed parts of its DH transform, its inertia.
#[derive(Debug, Clone, PartialEq)]
struct Link {
    joint: JointKind,
    /// Fixed transform before the joint motion (modified DH: Rx(alpha) Tx(a)).
    pre: (Rotation3<f64>, Vector3<f64>),
    /// Fixed transform after the joint motion (standard DH: Tx(a) Rx(alpha)).
    post: (Rotation3<f64>, Vector3<f64>),
    /// Joint axis in the joint frame (DH: z).
    axis: nalgebra::Unit<Vector3<f64>>,
    /// Joint offset: theta for revolute joints, d for prismatic ones.
    offset: f64,
    /// The other DH parameter along z: d for revolute joints, theta for prismatic ones.
    fixed: f64,
    mass: f64,
    /// Centre of mass in the link frame.
    com: Vector3<f64>,
    /// Inertia about the centre of mass, in the link frame.
    inertia: Matrix3<f64>,
    /// Reflected motor inertia G^2 Jm, added to M_ii.
    motor: f64,
    /// Joint friction, reflected through the gear.
    friction: Friction,
}

/// Friction at one joint (joint side): viscous and direction-dependent Coulomb.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Friction {
    /// Viscous coefficient, N m s/rad (or N s/m).
    pub viscous: f64,
    /// Coulomb level for positive velocity (>= 0).
    pub coulomb_positive: f64,
    /// Coulomb level for negative velocity (<= 0).
    pub coulomb_negative: f64,
}

impl Friction {
    /// The friction torque at joint velocity `qdot` (zero at rest).
    pub fn torque(&self, qdot: f64) -> f64 {
        let coulomb = if qdot > 0.0 {
            self.coulomb_positive
        } else if qdot < 0.0 {
            self.coulomb_negative
        } else {
            0.0
        };
        self.viscous * qdot + coulomb
    }
}

/// One movable joint and the rigid body it moves, for [`SerialChain::from_joints`].
#[derive(Debug, Clone, PartialEq)]
pub struct GeneralJoint {
    /// Revolute or prismatic.
    pub kind: JointKind,
    /// Rotation from the previous body's frame to this joint's frame.
    pub rotation: Rotation3<f64>,
    /// Position of this joint's frame in the previous body's frame.
    pub translation: Vector3<f64>,
    /// Joint axis in the joint frame (normalised on use).
    pub axis: Vector3<f64>,
    /// Mass of the body, kg.
    pub mass: f64,
    /// Its centre of mass in the joint frame.
    pub com: Vector3<f64>,
    /// Its inertia about the centre of mass, in the joint frame.
    pub inertia: Matrix3<f64>,
    /// The joint's friction.
    pub friction: Friction,
}

/// Kinematics of one link at the current q, in the world frame.
#[derive(Debug, Clone, Copy, Default)]
struct Frame {
    /// Joint axis (unit).
    axis: Vector3<f64>,
    /// Joint origin (a point of link i on the axis).
    origin: Vector3<f64>,
    /// Centre of mass.
    com: Vector3<f64>,
    /// Rotation of the link frame.
    rotation: Matrix3<f64>,
}

/// A serial arm: its links and gravity, nothing that changes with q (that is
/// in [`ChainData`]).
#[derive(Debug, Clone, PartialEq)]
pub struct SerialChain {
    links: Vec<Link>,
    gravity: Vector3<f64>,
}

/// A serial chain's scratch space: the frames of the last q placed, and per
/// link the RNEA's (angular velocity, angular acceleration, origin
/// acceleration, force, moment).
#[derive(Debug, Clone, Default)]
pub struct ChainData {
    frames: Vec<Frame>,
    scratch: Vec<[Vector3<f64>; 5]>,
}

impl ChainData {
    /// Sized for `n` links (allocates only when the size changes).
    fn fit(&mut self, n: usize) {
        if self.frames.len() != n {
            self.frames.resize(n, Frame::default());
            self.scratch.resize(n, [Vector3::zeros(); 5]);
        }
    }
}

fn rot_x(a: f64) -> Rotation3<f64> {
    Rotation3::from_axis_angle(&Vector3::x_axis(), a)
}

impl SerialChain {
    /// The first link parameter beyond its plausible range (the ranges of
    /// `spec::validate`: [`crate::spec::MAX_MASS`] and the others), in words; an
    /// arm read from URDF is checked with it after it is built.
    pub fn implausible(&self) -> Option<String> {
        use crate::spec::{MAX_INERTIA, MAX_LENGTH, MAX_MASS};
        for (k, l) in self.links.iter().enumerate() {
            let offsets =
                l.pre.1.iter().chain(l.post.1.iter()).chain(l.com.iter()).chain(std::iter::once(&l.fixed));
            let checks = [
                ("mass", l.mass.abs(), MAX_MASS),
                ("length or offset", offsets.fold(0.0_f64, |m, v| m.max(v.abs())), MAX_LENGTH),
                ("inertia", l.inertia.iter().fold(l.motor.abs(), |m, v| m.max(v.abs())), MAX_INERTIA),
            ];
            if let Some((what, v, high)) = checks.into_iter().find(|(_, v, high)| v > high) {
                return Some(format!(
                    "joint {} (from 1): a {what} of {v:e} is beyond the plausible range [0, {high:e}]",
                    k + 1
                ));
            }
        }
        None
    }

    /// Builds a validated spec.
    pub fn new(spec: &SerialArmSpec) -> Self {
        let links = spec
            .links
            .iter()
            .map(|l| {
                let (pre, post) = match spec.convention {
                    DhConvention::Standard => (
                        (Rotation3::identity(), Vector3::zeros()),
                        (rot_x(l.alpha), Vector3::new(l.a, 0.0, 0.0)),
                    ),
                    DhConvention::Modified => (
                        (rot_x(l.alpha), Vector3::new(l.a, 0.0, 0.0)),
                        (Rotation3::identity(), Vector3::zeros()),
                    ),
                };
                let (offset, fixed) = match l.joint {
                    JointKind::Revolute => (l.theta, l.d),
                    JointKind::Prismatic => (l.d, l.theta),
                };
                let i = &l.inertia;
                Link {
                    joint: l.joint,
                    pre,
                    post,
                    axis: Vector3::z_axis(),
                    offset,
                    fixed,
                    mass: l.mass * l.mass_scale,
                    com: Vector3::from_column_slice(&l.com),
                    inertia: Matrix3::new(i[0], i[3], i[4], i[3], i[1], i[5], i[4], i[5], i[2])
                        * l.mass_scale,
                    motor: l.gear_ratio * l.gear_ratio * l.motor_inertia,
                    friction: Friction {
                        viscous: l.gear_ratio * l.gear_ratio * l.viscous_friction,
                        coulomb_positive: l.gear_ratio.abs() * l.coulomb_friction[0],
                        coulomb_negative: l.gear_ratio.abs() * l.coulomb_friction[1],
                    },
                }
            })
            .collect();
        Self::from_links(links, Vector3::from_column_slice(&spec.gravity))
    }

    /// A chain from general joints: for each, the fixed transform from the
    /// previous body's frame to the joint frame, the joint axis in that frame,
    /// and the body's mass, centre of mass and inertia (about the centre) in the
    /// joint frame. Used for URDF models.
    pub fn from_joints(joints: Vec<GeneralJoint>, gravity: Vector3<f64>) -> Self {
        let links = joints
            .into_iter()
            .map(|j| Link {
                joint: j.kind,
                pre: (j.rotation, j.translation),
                post: (Rotation3::identity(), Vector3::zeros()),
                axis: nalgebra::Unit::new_normalize(j.axis),
                offset: 0.0,
                fixed: 0.0,
                mass: j.mass,
                com: j.com,
                inertia: j.inertia,
                motor: 0.0,
                friction: j.friction,
            })
            .collect();
        Self::from_links(links, gravity)
    }

    fn from_links(links: Vec<Link>, gravity: Vector3<f64>) -> Self {
        Self { links, gravity }
    }

    /// Adds a point mass (and inertia `extra_inertia` about its own centre) at
    /// `at`, a point in the last link's frame: the payload of the plant.
    pub fn add_tip_mass(&mut self, mass: f64, extra_inertia: f64, at: Vector3<f64>) {
        let last = self.links.last_mut().expect("at least one link");
        let total = last.mass + mass;
        let com = (last.com * last.mass + at * mass) / total;
        let shift = |m: f64, r: Vector3<f64>| m * (Matrix3::identity() * r.dot(&r) - r * r.transpose());
        last.inertia +=
            shift(last.mass, last.com - com) + shift(mass, at - com) + Matrix3::identity() * extra_inertia;
        last.mass = total;
        last.com = com;
    }

    /// Mass of link `k`, kg.
    pub fn link_mass(&self, k: usize) -> f64 {
        self.links[k].mass
    }

    /// Gives every link the mass, centre of mass and inertia it has in `base`
    /// (a chain of the same structure), in place.
    pub fn copy_inertials_from(&mut self, base: &SerialChain) {
        for (link, b) in self.links.iter_mut().zip(&base.links) {
            (link.mass, link.com, link.inertia) = (b.mass, b.com, b.inertia);
        }
    }

    /// Multiplies link `k`'s mass and inertia tensor by `factor` (same shape, another density).
    pub fn scale_link(&mut self, k: usize, factor: f64) {
        self.links[k].mass *= factor;
        self.links[k].inertia *= factor;
    }

    /// Places every link at configuration q (world frame, base at the origin).
    fn place(&self, data: &mut ChainData, q: &DVector<f64>) {
        data.fit(self.links.len());
        let frames = &mut data.frames;
        let (mut r, mut p) = (Matrix3::<f64>::identity(), Vector3::<f64>::zeros());
        for (i, link) in self.links.iter().enumerate() {
            // Pre-transform, then the joint motion about/along the local z axis.
            p += r * link.pre.1;
            r *= link.pre.0.matrix();
            let (theta, d) = match link.joint {
                JointKind::Revolute => (link.offset + q[i], link.fixed),
                JointKind::Prismatic => (link.fixed, link.offset + q[i]),
            };
            let axis = r * link.axis.into_inner();
            let joint_point = p;
            r *= Rotation3::from_axis_angle(&link.axis, theta).matrix();
            p += axis * d;
            // For a revolute joint the origin on the axis is where it crosses the
            // previous frame; for a prismatic one it moves with the link.
            let origin = if link.joint == JointKind::Revolute { joint_point } else { p };
            p += r * link.post.1;
            r *= link.post.0.matrix();
            frames[i] = Frame { axis, origin, com: p + r * link.com, rotation: r };
        }
    }

    /// RNEA: tau = M(q) qddot + C(q, qdot) qdot + gravity_scale * G(q) + F(qdot)
    /// (with the motor inertia in M and the joint friction F).
    fn rnea(
        &self,
        data: &mut ChainData,
        q: &DVector<f64>,
        qdot: Option<&DVector<f64>>,
        qddot: Option<&DVector<f64>>,
        gravity_scale: f64,
        tau: &mut DVector<f64>,
    ) {
        self.place(data, q);
        let ChainData { frames, scratch: s } = data;
        let n = self.links.len();
        let (mut w, mut dw, mut a) = (Vector3::zeros(), Vector3::zeros(), -self.gravity * gravity_scale);
        let mut prev_origin = Vector3::zeros();
        for i in 0..n {
            let (f, link) = (&frames[i], &self.links[i]);
            let (qd, qdd) = (qdot.map_or(0.0, |v| v[i]), qddot.map_or(0.0, |v| v[i]));
            let r = f.origin - prev_origin;
            a += dw.cross(&r) + w.cross(&w.cross(&r));
            match link.joint {
                JointKind::Revolute => {
                    dw += f.axis * qdd + w.cross(&(f.axis * qd));
                    w += f.axis * qd;
                }
                JointKind::Prismatic => a += f.axis * qdd + 2.0 * w.cross(&(f.axis * qd)),
            }
            let rho = f.com - f.origin;
            let a_com = a + dw.cross(&rho) + w.cross(&w.cross(&rho));
            let inertia = f.rotation * link.inertia * f.rotation.transpose();
            s[i] = [w, dw, a, a_com * link.mass, inertia * dw + w.cross(&(inertia * w))];
            prev_origin = f.origin;
        }
        let (mut force, mut moment) = (Vector3::zeros(), Vector3::zeros());
        let mut next_origin = Vector3::zeros();
        for i in (0..n).rev() {
            let (f, link) = (&frames[i], &self.links[i]);
            let [_, _, _, f_i, n_i] = s[i];
            // Moment about this joint's origin of everything outboard.
            moment = n_i + (f.com - f.origin).cross(&f_i) + moment + (next_origin - f.origin).cross(&force);
            force += f_i;
            next_origin = f.origin;
            tau[i] = match link.joint {
                JointKind::Revolute => f.axis.dot(&moment),
                JointKind::Prismatic => f.axis.dot(&force),
            } + link.motor * qddot.map_or(0.0, |v| v[i])
                + link.friction.torque(qdot.map_or(0.0, |v| v[i]));
        }
    }

    /// Inverse dynamics: the torques that produce `qddot` at (q, qdot), friction included.
    pub fn inverse_dynamics(
        &self,
        data: &mut ModelData,
        q: &DVector<f64>,
        qdot: &DVector<f64>,
        qddot: &DVector<f64>,
        tau: &mut DVector<f64>,
    ) {
        self.rnea(&mut data.chain, q, Some(qdot), Some(qddot), 1.0, tau);
    }

    /// CRBA: M(q) from composite bodies (mass, centre, inertia about the centre), tip to base.
    fn crba(&self, data: &mut ChainData, q: &DVector<f64>, m: &mut DMatrix<f64>) {
        self.place(data, q);
        let frames = &data.frames;
        let n = self.links.len();
        let (mut mass, mut centre, mut inertia) = (0.0, Vector3::zeros(), Matrix3::zeros());
        let shift = |m: f64, r: Vector3<f64>| m * (Matrix3::identity() * r.dot(&r) - r * r.transpose());
        for j in (0..n).rev() {
            let (f, link) = (&frames[j], &self.links[j]);
            // Add link j to the composite of links j+1..n.
            let total = mass + link.mass;
            let c = if total > 0.0 { (centre * mass + f.com * link.mass) / total } else { f.com };
            let i_link = f.rotation * link.inertia * f.rotation.transpose();
            inertia = inertia + shift(mass, centre - c) + i_link + shift(link.mass, f.com - c);
            (mass, centre) = (total, c);
            // Force and moment (about the composite centre) for a unit acceleration of joint j.
            let (force, torque_c) = match link.joint {
                JointKind::Revolute => (f.axis.cross(&(centre - f.origin)) * mass, inertia * f.axis),
                JointKind::Prismatic => (f.axis * mass, Vector3::zeros()),
            };
            for i in 0..=j {
                let fi = &frames[i];
                let value = match self.links[i].joint {
                    JointKind::Revolute => fi.axis.dot(&(torque_c + (centre - fi.origin).cross(&force))),
                    JointKind::Prismatic => fi.axis.dot(&force),
                };
                m[(i, j)] = value;
                m[(j, i)] = value;
            }
            m[(j, j)] += link.motor;
        }
    }
}

impl Dynamics for SerialChain {
    fn dof(&self) -> usize {
        self.links.len()
    }

    fn data(&self) -> ModelData {
        let mut data = ModelData::default();
        data.chain.fit(self.links.len());
        data
    }

    fn mass_matrix(&self, data: &mut ModelData, q: &DVector<f64>, m: &mut DMatrix<f64>) {
        self.crba(&mut data.chain, q, m);
    }

    /// C(q, qdot) from the Christoffel symbols of M, by central differences of
    /// the CRBA in q (a diagnostic, used by tests and inspection, not by simulation).
    fn coriolis_matrix(
        &self,
        data: &mut ModelData,
        q: &DVector<f64>,
        qdot: &DVector<f64>,
        c: &mut DMatrix<f64>,
    ) {
        let n = self.dof();
        let h = 1e-6;
        let mut dm = vec![DMatrix::zeros(n, n); n];
        let (mut plus, mut minus) = (DMatrix::zeros(n, n), DMatrix::zeros(n, n));
        for (k, dmk) in dm.iter_mut().enumerate() {
            let mut qp = q.clone();
            qp[k] += h;
            let mut qm = q.clone();
            qm[k] -= h;
            self.crba(&mut data.chain, &qp, &mut plus);
            self.crba(&mut data.chain, &qm, &mut minus);
            *dmk = (&plus - &minus) / (2.0 * h);
        }
        for i in 0..n {
            for j in 0..n {
                c[(i, j)] =
                    (0..n).map(|k| 0.5 * (dm[k][(i, j)] + dm[j][(i, k)] - dm[i][(j, k)]) * qdot[k]).sum();
            }
        }
    }

    fn gravity(&self, data: &mut ModelData, q: &DVector<f64>, g: &mut DVector<f64>) {
        // At rest: no velocities (and no vector of zeros to allocate).
        self.rnea(&mut data.chain, q, None, None, 1.0, g);
    }

    fn friction(&self, qdot: &DVector<f64>, f: &mut DVector<f64>) {
        for (i, link) in self.links.iter().enumerate() {
            f[i] = link.friction.torque(qdot[i]);
        }
    }

    fn bias(&self, data: &mut ModelData, q: &DVector<f64>, qdot: &DVector<f64>, h: &mut DVector<f64>) {
        self.rnea(&mut data.chain, q, Some(qdot), None, 1.0, h);
    }

    fn energy(&self, data: &mut ModelData, q: &DVector<f64>, qdot: &DVector<f64>) -> (f64, f64) {
        self.place(&mut data.chain, q);
        let frames = &data.chain.frames;
        let (mut w, mut kinetic, mut potential) = (Vector3::zeros(), 0.0, 0.0);
        let mut velocity_origin = Vector3::zeros();
        let mut prev_origin = Vector3::zeros();
        let mut w_prev = Vector3::zeros();
        for (i, (f, link)) in frames.iter().zip(&self.links).enumerate() {
            velocity_origin += w_prev.cross(&(f.origin - prev_origin));
            match link.joint {
                JointKind::Revolute => w += f.axis * qdot[i],
                JointKind::Prismatic => velocity_origin += f.axis * qdot[i],
            }
            let v_com = velocity_origin + w.cross(&(f.com - f.origin));
            let inertia = f.rotation * link.inertia * f.rotation.transpose();
            kinetic += 0.5 * link.mass * v_com.norm_squared()
                + 0.5 * w.dot(&(inertia * w))
                + 0.5 * link.motor * qdot[i] * qdot[i];
            potential -= link.mass * self.gravity.dot(&f.com);
            (prev_origin, w_prev) = (f.origin, w);
        }
        (kinetic, potential)
    }

    fn mass_and_bias(
        &self,
        data: &mut ModelData,
        q: &JointTrig,
        qdot: &DVector<f64>,
        m: &mut DMatrix<f64>,
        h: &mut DVector<f64>,
    ) {
        self.crba(&mut data.chain, &q.q, m);
        self.rnea(&mut data.chain, &q.q, Some(qdot), None, 1.0, h);
    }
}
