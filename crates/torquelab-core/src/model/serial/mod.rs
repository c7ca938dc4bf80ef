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
use serde::{Deserialize, Serialize};

/// Which Denavit-Hartenberg convention a table uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum DhConvention {
    /// Standard (distal) DH: T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i); link frame i at the
    /// far end of link i, joint i moves about z_(i-1).
    #[default]
    Standard,
    /// Modified (proximal, Craig) DH: T_i = Rx(alpha_i-1) Tx(a_i-1) Rz(theta_i) Tz(d_i); link
    /// frame i at joint i. Each row holds a_(i-1) and alpha_(i-1) as `a` and `alpha`.
    Modified,
}

/// A joint type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum JointKind {
    /// q is added to theta (rad).
    #[default]
    Revolute,
    /// q is added to d (m).
    Prismatic,
}

/// One row of a DH table with its link's inertial parameters, as [`SerialChain::from_dh`]
/// takes it (the spec's `DhLink` gives one with its mass scale applied).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DhRow {
    /// The joint's type.
    pub joint: JointKind,
    /// a, m (modified DH: a_(i-1)).
    pub a: f64,
    /// alpha, rad (modified DH: alpha_(i-1)).
    pub alpha: f64,
    /// d, m (the joint variable's offset for a prismatic joint).
    pub d: f64,
    /// theta, rad (the joint variable's offset for a revolute joint).
    pub theta: f64,
    /// Mass, kg.
    pub mass: f64,
    /// Centre of mass in the link frame, m.
    pub com: [f64; 3],
    /// Inertia about the centre of mass in the link frame: xx, yy, zz, xy, xz, yz, kg m^2.
    pub inertia: [f64; 6],
    /// Gear ratio g from motor to joint.
    pub gear_ratio: f64,
    /// Rotor inertia on the motor side (g^2 of it is seen at the joint), kg m^2.
    pub motor_inertia: f64,
    /// Viscous friction on the motor side (g^2 of it at the joint).
    pub viscous_friction: f64,
    /// Coulomb friction on the motor side, positive and negative direction (|g| of it at the joint).
    pub coulomb_friction: [f64; 2],
}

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
    /// Which fixed parts of the transform do something (set by `SerialChain::from_links`).
    shape: LinkShape,
}

/// What `place` can skip for one link: a fixed rotation that is the identity, a
/// translation that is zero (every URDF joint's post-transform, every standard DH
/// pre-transform), and the general rotation when the joint axis is a coordinate axis.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct LinkShape {
    pre_rotates: bool,
    pre_moves: bool,
    post_rotates: bool,
    post_moves: bool,
    /// k when the axis is +-e_k.
    coordinate_axis: Option<usize>,
    /// (k, sin, cos) when the pre-transform's rotation turns about e_k and its other entries
    /// are exactly 0 and 1 (a URDF rpy of one angle): r R is two columns of r turned.
    pre_turn: Option<(usize, f64, f64)>,
}

impl LinkShape {
    fn of(link: &Link) -> Self {
        let identity = Rotation3::identity();
        let a = link.axis.as_ref();
        let coordinate = |k: usize| a[k].abs() == 1.0 && (0..3).all(|j| j == k || a[j] == 0.0);
        let pre_rotates = link.pre.0 != identity;
        Self {
            pre_rotates,
            pre_moves: link.pre.1 != Vector3::zeros(),
            post_rotates: link.post.0 != identity,
            post_moves: link.post.1 != Vector3::zeros(),
            coordinate_axis: (0..3).find(|&k| coordinate(k)),
            pre_turn: pre_rotates.then(|| turn_about_axis(link.pre.0.matrix())).flatten(),
        }
    }
}

/// (k, sin, cos) when `m` is a rotation about e_k whose other entries are exactly 0 and 1, so
/// that r m is [`turn_by`] (the products skipped are with those zeros and ones).
fn turn_about_axis(m: &Matrix3<f64>) -> Option<(usize, f64, f64)> {
    (0..3).find_map(|k| {
        let (i, j) = ((k + 1) % 3, (k + 2) % 3);
        let fixed = m[(k, k)] == 1.0 && [i, j].iter().all(|&o| m[(k, o)] == 0.0 && m[(o, k)] == 0.0);
        let (c, s) = (m[(i, i)], m[(j, i)]);
        (fixed && m[(j, j)] == c && m[(i, j)] == -s).then_some((k, s, c))
    })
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
    /// The link's inertia about its centre of mass, in the world frame (R I R^T).
    inertia: Matrix3<f64>,
    /// axis x origin (the CRBA's moment arm term).
    axis_cross_origin: Vector3<f64>,
    /// Origin of the link frame (DH: the link's far end; URDF: its joint's frame).
    position: Vector3<f64>,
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

/// The parallel-axis term m (|r|^2 1 - r r^T), written out (a symmetric matrix).
fn parallel_axis(m: f64, r: Vector3<f64>) -> Matrix3<f64> {
    let (x, y, z) = (r.x, r.y, r.z);
    let d = r.dot(&r);
    let (xy, xz, yz) = (-(m * (x * y)), -(m * (x * z)), -(m * (y * z)));
    Matrix3::new(m * (d - x * x), xy, xz, xy, m * (d - y * y), yz, xz, yz, m * (d - z * z))
}

/// r <- r R(e_k, theta): only two columns of r change, each pair turned in its
/// plane. It agrees with the general rotation to rounding (the general one's own
/// entry for the axis is c + (1 - c), one ulp from 1 at worst).
fn turn_about_coordinate_axis(r: &mut Matrix3<f64>, k: usize, theta: f64) {
    let (s, c) = theta.sin_cos();
    turn_by(r, k, s, c);
}

/// [`turn_about_coordinate_axis`] by the angle whose sine and cosine are `s` and `c`.
fn turn_by(r: &mut Matrix3<f64>, k: usize, s: f64, c: f64) {
    // The two columns turned, in the order (i, j) with (i, j, k) cyclic; made concrete so
    // the six cells are at fixed places.
    match k {
        0 => turn_columns::<1, 2>(r, s, c),
        1 => turn_columns::<2, 0>(r, s, c),
        _ => turn_columns::<0, 1>(r, s, c),
    }
}

/// Columns I and J of r turned in their plane: r_I <- c r_I + s r_J, r_J <- c r_J - s r_I.
fn turn_columns<const I: usize, const J: usize>(r: &mut Matrix3<f64>, s: f64, c: f64) {
    for row in 0..3 {
        let (ri, rj) = (r[(row, I)], r[(row, J)]);
        r[(row, I)] = c * ri + s * rj;
        r[(row, J)] = c * rj - s * ri;
    }
}

/// R I R^T, symmetric by construction: the upper triangle of (R I) R^T, mirrored. For an
/// inertia on its principal axes (diagonal, as in most URDF files) R I scales R's columns
/// instead of multiplying out the zeros: the same products, and sums that differ only where
/// adding a zero would change the sign of a zero.
fn rotate_inertia(r: &Matrix3<f64>, inertia: &Matrix3<f64>) -> Matrix3<f64> {
    let diagonal = (0..3).all(|i| (0..3).all(|k| i == k || inertia[(i, k)] == 0.0));
    let a = if diagonal { Matrix3::from_fn(|i, k| r[(i, k)] * inertia[(k, k)]) } else { r * inertia };
    let cell = |i: usize, j: usize| a[(i, 0)] * r[(j, 0)] + a[(i, 1)] * r[(j, 1)] + a[(i, 2)] * r[(j, 2)];
    let (xy, xz, yz) = (cell(0, 1), cell(0, 2), cell(1, 2));
    Matrix3::new(cell(0, 0), xy, xz, xy, cell(1, 1), yz, xz, yz, cell(2, 2))
}

fn rot_x(a: f64) -> Rotation3<f64> {
    Rotation3::from_axis_angle(&Vector3::x_axis(), a)
}

impl SerialChain {
    /// The first link parameter beyond the plausible ranges given (mass, kg; length or
    /// offset, m; inertia, kg m^2), in words. The spec's validation checks an arm read from
    /// URDF with its own ranges (`spec::MAX_MASS` and the others) after it is built.
    pub fn implausible(&self, max_mass: f64, max_length: f64, max_inertia: f64) -> Option<String> {
        for (k, l) in self.links.iter().enumerate() {
            let offsets =
                l.pre.1.iter().chain(l.post.1.iter()).chain(l.com.iter()).chain(std::iter::once(&l.fixed));
            let checks = [
                ("mass", l.mass.abs(), max_mass),
                ("length or offset", offsets.fold(0.0_f64, |m, v| m.max(v.abs())), max_length),
                ("inertia", l.inertia.iter().fold(l.motor.abs(), |m, v| m.max(v.abs())), max_inertia),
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

    /// The chain of a DH table in `convention`, under `gravity` (m/s^2, base frame).
    pub fn from_dh(convention: DhConvention, rows: &[DhRow], gravity: [f64; 3]) -> Self {
        let links = rows
            .iter()
            .map(|l| {
                let (pre, post) = match convention {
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
                    mass: l.mass,
                    com: Vector3::from_column_slice(&l.com),
                    inertia: Matrix3::new(i[0], i[3], i[4], i[3], i[1], i[5], i[4], i[5], i[2]),
                    motor: l.gear_ratio * l.gear_ratio * l.motor_inertia,
                    friction: Friction {
                        viscous: l.gear_ratio * l.gear_ratio * l.viscous_friction,
                        coulomb_positive: l.gear_ratio.abs() * l.coulomb_friction[0],
                        coulomb_negative: l.gear_ratio.abs() * l.coulomb_friction[1],
                    },
                    shape: LinkShape::default(),
                }
            })
            .collect();
        Self::from_links(links, Vector3::from_column_slice(&gravity))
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
                shape: LinkShape::default(),
            })
            .collect();
        Self::from_links(links, gravity)
    }

    fn from_links(mut links: Vec<Link>, gravity: Vector3<f64>) -> Self {
        for link in &mut links {
            link.shape = LinkShape::of(link);
        }
        Self { links, gravity }
    }

    /// Adds a point mass (and inertia `extra_inertia` about its own centre) at
    /// `at`, a point in the last link's frame: the payload of the plant.
    pub fn add_tip_mass(&mut self, mass: f64, extra_inertia: f64, at: Vector3<f64>) {
        let last = self.links.last_mut().expect("at least one link");
        let total = last.mass + mass;
        let com = (last.com * last.mass + at * mass) / total;
        last.inertia += parallel_axis(last.mass, last.com - com)
            + parallel_axis(mass, at - com)
            + Matrix3::identity() * extra_inertia;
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
    /// What a link's [`LinkShape`] says does nothing is skipped: multiplying by an
    /// identity or adding a zero would change nothing but the sign of a zero.
    fn place(&self, data: &mut ChainData, q: &DVector<f64>) {
        self.place_at(data, q, None);
    }

    /// [`SerialChain::place`], taking the sines and cosines of q from `trig` where a joint turns
    /// by exactly q about a coordinate axis (no offset, the axis +-e_k): sin(+-q) = +-sin q and
    /// cos(+-q) = cos q, so the frames are the same, without evaluating them again (at q = -0
    /// exactly the sine's zero keeps its sign, where 0 + q would have dropped it; a zero's sign
    /// is all that can differ).
    fn place_at(&self, data: &mut ChainData, q: &DVector<f64>, trig: Option<&JointTrig>) {
        data.fit(self.links.len());
        let frames = &mut data.frames;
        let (mut r, mut p) = (Matrix3::<f64>::identity(), Vector3::<f64>::zeros());
        for (i, link) in self.links.iter().enumerate() {
            let shape = link.shape;
            // Pre-transform, then the joint motion about/along the local z axis.
            if shape.pre_moves {
                p += r * link.pre.1;
            }
            if shape.pre_rotates {
                match shape.pre_turn {
                    Some((k, s, c)) => turn_by(&mut r, k, s, c),
                    None => r *= link.pre.0.matrix(),
                }
            }
            let (theta, d) = match link.joint {
                JointKind::Revolute => (link.offset + q[i], link.fixed),
                JointKind::Prismatic => (link.fixed, link.offset + q[i]),
            };
            // About +-e_k the axis is +-column k of r (r e_k written out adds only zeros).
            let axis = match shape.coordinate_axis {
                Some(k) => r.column(k) * link.axis[k],
                None => r * link.axis.into_inner(),
            };
            let joint_point = p;
            match (shape.coordinate_axis, trig) {
                (Some(k), Some(trig))
                    if link.joint == JointKind::Revolute
                        && link.offset == 0.0
                        && link.axis[k].abs() == 1.0 =>
                {
                    turn_by(&mut r, k, link.axis[k] * trig.sin[i], trig.cos[i])
                }
                (Some(k), _) => turn_about_coordinate_axis(&mut r, k, link.axis[k] * theta),
                (None, _) => r *= Rotation3::from_axis_angle(&link.axis, theta).matrix(),
            }
            p += axis * d;
            // For a revolute joint the origin on the axis is where it crosses the
            // previous frame; for a prismatic one it moves with the link.
            let origin = if link.joint == JointKind::Revolute { joint_point } else { p };
            if shape.post_moves {
                p += r * link.post.1;
            }
            if shape.post_rotates {
                r *= link.post.0.matrix();
            }
            let inertia = rotate_inertia(&r, &link.inertia);
            let axis_cross_origin = axis.cross(&origin);
            frames[i] = Frame {
                axis,
                origin,
                com: p + r * link.com,
                rotation: r,
                inertia,
                axis_cross_origin,
                position: p,
            };
        }
    }

    /// The base (the origin) and every link frame's origin at q, world frame, m:
    /// `out[3 k + c]` is coordinate c of point k (see [`crate::model::Arm::frame_points`]).
    pub fn frame_points(&self, data: &mut ChainData, q: &DVector<f64>, out: &mut [f64]) {
        self.place(data, q);
        out[..3].fill(0.0);
        for (f, point) in data.frames.iter().zip(out[3..].chunks_exact_mut(3)) {
            point.copy_from_slice(f.position.as_slice());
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
        self.rnea_placed(data, qdot, qddot, gravity_scale, tau);
    }

    /// The RNEA with the frames already placed at q.
    fn rnea_placed(
        &self,
        data: &mut ChainData,
        qdot: Option<&DVector<f64>>,
        qddot: Option<&DVector<f64>>,
        gravity_scale: f64,
        tau: &mut DVector<f64>,
    ) {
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
            let inertia = f.inertia;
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

    /// CRBA: M(q) from composite bodies, tip to base: each composite's mass m, first moment
    /// h = sum m_k c_k and inertia J_O about the world origin, all sums (no division, no
    /// composite centre to move).
    fn crba(&self, data: &mut ChainData, q: &DVector<f64>, m: &mut DMatrix<f64>) {
        self.place(data, q);
        self.crba_placed(data, m);
    }

    /// The CRBA with the frames already placed at q.
    fn crba_placed(&self, data: &ChainData, m: &mut DMatrix<f64>) {
        let frames = &data.frames;
        let n = self.links.len();
        let (mut mass, mut first_moment, mut inertia) = (0.0, Vector3::zeros(), Matrix3::zeros());
        for j in (0..n).rev() {
            let (f, link) = (&frames[j], &self.links[j]);
            // Add link j to the composite of links j+1..n.
            mass += link.mass;
            first_moment += f.com * link.mass;
            inertia += f.inertia + parallel_axis(link.mass, f.com);
            // The composite's momentum for a unit velocity of joint j: its linear part (force)
            // and its angular part about the world origin (moment). Turning about a through o,
            // a point x moves at a x (x - o): force = a x h - m (a x o), moment = J_O a - h x (a x o).
            // Sliding along a: force = m a, moment = h x a.
            let (force, moment) = match link.joint {
                JointKind::Revolute => (
                    f.axis.cross(&first_moment) - f.axis_cross_origin * mass,
                    inertia * f.axis - first_moment.cross(&f.axis_cross_origin),
                ),
                JointKind::Prismatic => (f.axis * mass, first_moment.cross(&f.axis)),
            };
            // About joint i's origin o_i the moment is moment - o_i x force, whose component
            // along a_i is a_i . moment - (a_i x o_i) . force (the frame keeps a_i x o_i).
            for i in 0..=j {
                let fi = &frames[i];
                let value = match self.links[i].joint {
                    JointKind::Revolute => fi.axis.dot(&moment) - fi.axis_cross_origin.dot(&force),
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
            let inertia = f.inertia;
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
        // Placed once for both.
        self.place_at(&mut data.chain, &q.q, Some(q));
        self.crba_placed(&data.chain, m);
        self.rnea_placed(&mut data.chain, Some(qdot), None, 1.0, h);
    }
}

impl SerialChain {
    /// Joint `k`'s friction, at the joint (gear ratios applied).
    pub fn joint_friction(&self, k: usize) -> Friction {
        self.links[k].friction
    }

    /// Joint `k`'s axis in link `k`'s frame (the frame its inertial parameters are given in).
    pub fn axis_in_link_frame(&self, k: usize) -> Vector3<f64> {
        let l = &self.links[k];
        l.post.0.inverse() * l.axis.into_inner()
    }

    /// Joint `k`'s kind.
    pub fn joint_kind(&self, k: usize) -> JointKind {
        self.links[k].joint
    }

    /// Sets joint `k`'s friction, at the joint.
    pub fn set_joint_friction(&mut self, k: usize, friction: Friction) {
        self.links[k].friction = friction;
    }

    /// Link `k`'s mass, centre of mass and inertia about the centre of mass, in its frame.
    pub fn link_inertial(&self, k: usize) -> (f64, Vector3<f64>, Matrix3<f64>) {
        let l = &self.links[k];
        (l.mass, l.com, l.inertia)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every library arm (DH, offsets, prismatic joints), the shared UR5 and Panda (URDF, axes
    /// +-e_k), the UR5 with its axes reversed, and the Panda with a prismatic finger.
    fn test_chains() -> Vec<SerialChain> {
        let mut chains: Vec<SerialChain> = crate::library::all()
            .into_iter()
            .filter_map(|m| match crate::model::Arm::from_spec(&m.arm) {
                crate::model::Arm::Serial(chain) => Some(*chain),
                crate::model::Arm::TwoLink(_) => None,
            })
            .collect();
        // The Panda with one finger locked: the other stays a prismatic joint.
        let one_finger = [("panda_finger_joint2".to_string(), 0.02)].into_iter().collect();
        let ur5 = crate::model::urdf::shared_urdf("ur5_robot.urdf");
        // And the UR5 with its joints turning the other way about their axes (-e_y, -e_z).
        let reversed = ur5
            .replace(r#"<axis xyz="0 0 1"/>"#, r#"<axis xyz="0 0 -1"/>"#)
            .replace(r#"<axis xyz="0 1 0"/>"#, r#"<axis xyz="0 -1 0"/>"#);
        assert_ne!(reversed, ur5);
        let panda = crate::model::urdf::shared_urdf("panda.urdf");
        for (text, locked) in [(ur5, Default::default()), (reversed, Default::default()), (panda, one_finger)]
        {
            chains.push(crate::model::chain_from_urdf(&text, &locked, [0.0, 0.0, -9.81]).expect("a chain"));
        }
        assert!(chains.len() >= 5, "the library's chains and the two URDF arms");
        chains
    }

    /// The CRBA's M(q) (composites summed about the world origin) against its columns from the
    /// RNEA (M e_k: qddot = e_k, no velocity, no gravity), an independent code: within 4e-15 of
    /// M's largest entry on every test chain. A wrong sign or term would be off by the term. The
    /// worst seen is 1.1e-15, and 1.3e-15 for the CRBA about composite centres it replaced, so
    /// summing about the origin (whose m |c|^2 terms exceed a wrist's entries) lost nothing
    /// measurable.
    #[test]
    fn the_crba_equals_the_rnea_columns_to_rounding() {
        for chain in &test_chains() {
            let n = chain.dof();
            let mut data = chain.data();
            let (mut m, mut column) = (DMatrix::zeros(n, n), DVector::zeros(n));
            for sample in 0..20 {
                let q = DVector::from_fn(n, |i, _| ((sample * 5 + i * 2) as f64 * 0.83).sin() * 2.5);
                chain.mass_matrix(&mut data, &q, &mut m);
                let mut worst: f64 = 0.0;
                for k in 0..n {
                    let unit = DVector::from_fn(n, |i, _| if i == k { 1.0 } else { 0.0 });
                    chain.rnea(&mut data.chain, &q, None, Some(&unit), 0.0, &mut column);
                    worst = worst.max((m.column(k) - &column).amax());
                }
                assert!(worst <= 4e-15 * m.amax(), "{n} joints at {q}: {worst:e} against |M| {:e}", m.amax());
            }
        }
    }

    /// M(q) and H placed with the sines and cosines of q already taken (`mass_and_bias`) are
    /// those placed from q alone (`mass_matrix`, `bias`), bit for bit, on every test chain.
    #[test]
    fn placing_with_the_joints_trigonometry_gives_the_same_frames_bit_for_bit() {
        let chains = test_chains();
        for chain in &chains {
            let n = chain.dof();
            let mut data = chain.data();
            for sample in 0..20 {
                let q = DVector::from_fn(n, |i, _| ((sample * 7 + i * 3) as f64 * 0.91).sin() * 2.5);
                let qdot = DVector::from_fn(n, |i, _| ((sample + i) as f64 * 0.37).cos());
                let mut trig = JointTrig::zeros(n);
                trig.set::<0>(&q);
                let (mut m1, mut h1) = (DMatrix::zeros(n, n), DVector::zeros(n));
                chain.mass_and_bias(&mut data, &trig, &qdot, &mut m1, &mut h1);
                let (mut m2, mut h2) = (DMatrix::zeros(n, n), DVector::zeros(n));
                chain.mass_matrix(&mut data, &q, &mut m2);
                chain.bias(&mut data, &q, &qdot, &mut h2);
                let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(m1.as_slice()), bits(m2.as_slice()), "M(q) of a {n}-joint chain at {q}");
                assert_eq!(bits(h1.as_slice()), bits(h2.as_slice()), "H of a {n}-joint chain at {q}");
            }
        }
    }

    /// A fixed rotation about a coordinate axis (the rpy of one angle: the Panda's Rx(+-pi/2) and
    /// its hand's Rz(-pi/4), the UR5's Ry(pi/2)) is applied as a turn of two columns, with the
    /// same numbers as the full product (`==`, so a zero's sign aside) for frames at random. The
    /// URDF arms' count of such turns is checked exactly, so a detection that stopped firing (or
    /// took an identity for a turn) fails here.
    #[test]
    fn a_fixed_turn_about_a_coordinate_axis_is_the_full_product() {
        let mut turns = Vec::new();
        for chain in &test_chains() {
            turns.push(chain.links.iter().filter(|link| link.shape.pre_turn.is_some()).count());
            for (l, link) in chain.links.iter().enumerate() {
                let Some((k, s, c)) = link.shape.pre_turn else { continue };
                for sample in 0..10 {
                    let angle = |i: usize| ((sample * 3 + l + i) as f64 * 1.3).sin() * 3.0;
                    let r0 = *Rotation3::from_euler_angles(angle(0), angle(1), angle(2)).matrix();
                    let mut turned = r0;
                    turn_by(&mut turned, k, s, c);
                    assert_eq!(turned, r0 * link.pre.0.matrix(), "link {l} about e_{k}");
                }
            }
        }
        // The last three test chains: the UR5, the UR5 reversed, the Panda (identities are no turn).
        assert_eq!(
            turns[turns.len() - 3..],
            [2, 2, 7],
            "the UR5's two Ry(pi/2); the Panda's six Rx(+-pi/2) and its hand's Rz(-pi/4) before the finger"
        );
        let general = Rotation3::from_euler_angles(0.1, 0.2, 0.3);
        assert_eq!(turn_about_axis(general.matrix()), None, "a rotation about no coordinate axis");
    }

    #[test]
    fn turning_about_a_coordinate_axis_is_the_general_rotation() {
        let r0 = *Rotation3::from_euler_angles(0.3, -1.1, 2.0).matrix();
        let axes = [
            Vector3::x(),
            Vector3::y(),
            Vector3::z(),
            -Vector3::x(),
            -Vector3::y(),
            -Vector3::z(),
            Vector3::new(0.3, -0.4, 0.5),
        ];
        for axis in axes {
            let axis = nalgebra::Unit::new_normalize(axis);
            let link = Link {
                joint: JointKind::Revolute,
                pre: (Rotation3::identity(), Vector3::zeros()),
                post: (Rotation3::identity(), Vector3::zeros()),
                axis,
                offset: 0.0,
                fixed: 0.0,
                mass: 1.0,
                com: Vector3::zeros(),
                inertia: Matrix3::identity(),
                motor: 0.0,
                friction: Friction::default(),
                shape: LinkShape::default(),
            };
            let shape = LinkShape::of(&link);
            assert_eq!(shape.coordinate_axis.is_some(), axis.iter().filter(|a| **a == 0.0).count() == 2);
            assert!(!shape.pre_rotates && !shape.pre_moves && !shape.post_rotates && !shape.post_moves);
            for theta in [0.0, 0.7, -2.9, 1e-9, 3.1] {
                let mut turned = r0;
                match shape.coordinate_axis {
                    Some(k) => turn_about_coordinate_axis(&mut turned, k, axis[k] * theta),
                    None => turned *= Rotation3::from_axis_angle(&axis, theta).matrix(),
                }
                let general = r0 * Rotation3::from_axis_angle(&axis, theta).matrix();
                assert!(
                    (turned - general).amax() < 4.0 * f64::EPSILON,
                    "{axis:?} {theta}: {turned} vs {general}"
                );
            }
        }
    }

    #[test]
    fn a_rotated_inertia_is_r_i_r_transpose() {
        let r = *Rotation3::from_euler_angles(0.3, -1.1, 2.0).matrix();
        let inertia = Matrix3::new(0.3, 0.01, -0.02, 0.01, 0.2, 0.03, -0.02, 0.03, 0.1);
        let principal = Matrix3::from_diagonal(&Vector3::new(0.3, 0.2, 0.1));
        for inertia in [inertia, principal] {
            let rotated = rotate_inertia(&r, &inertia);
            assert!((rotated - r * inertia * r.transpose()).amax() < 4.0 * f64::EPSILON);
        }
    }
}
