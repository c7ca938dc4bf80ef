//! Rigid-body dynamics of manipulators: M(q), C(q, qdot), G(q).
//!
//! Follows Pinocchio's split: a model holds what never changes during a run,
//! and every buffer an algorithm writes lives in caller-owned outputs, so no
//! call allocates. This module knows nothing of controllers, time or requests:
//! the spec builds models from its descriptions (`Arm::from_spec` and
//! `SerialChain::new` live in `spec/robot.rs`), not the other way round.

mod serial;
mod two_link;
pub(crate) mod urdf;

pub use serial::{DhConvention, DhRow, Friction, GeneralJoint, JointKind, PARAMETERS_PER_LINK, SerialChain};
pub use two_link::{TWO_LINK_PARAMETERS, TwoLinkParams, TwoLinkPlanar};
pub use urdf::{UrdfBody, chain_from_urdf, with_bodies};

use nalgebra::{DMatrix, DVector};

/// Dynamics of an n-joint arm, M(q) qddot + C(q, qdot) qdot + G(q) = tau.
/// Implementations write into caller-owned buffers and never allocate.
pub trait Dynamics {
    /// Number of joints n.
    fn dof(&self) -> usize;
    /// Scratch space sized for this model, for every call below: with it no
    /// call allocates. (A default [`ModelData`] also works; it grows on its first use.)
    fn data(&self) -> ModelData {
        ModelData::default()
    }
    /// The inertia matrix M(q) (symmetric positive definite), n x n.
    fn mass_matrix(&self, data: &mut ModelData, q: &DVector<f64>, m: &mut DMatrix<f64>);
    /// The Coriolis/centripetal matrix C(q, qdot), in the factorisation for which
    /// Mdot - 2C is skew-symmetric.
    fn coriolis_matrix(
        &self,
        data: &mut ModelData,
        q: &DVector<f64>,
        qdot: &DVector<f64>,
        c: &mut DMatrix<f64>,
    );
    /// The gravity vector G(q).
    fn gravity(&self, data: &mut ModelData, q: &DVector<f64>, g: &mut DVector<f64>);
    /// Joint friction F(qdot) that the model carries (zero unless it has some).
    fn friction(&self, qdot: &DVector<f64>, f: &mut DVector<f64>) {
        let _ = qdot;
        f.fill(0.0);
    }
    /// The bias H(q, qdot) = C(q, qdot) qdot + G(q) of eq. (6), plus the model's
    /// own joint friction F(qdot) when it has some.
    fn bias(&self, data: &mut ModelData, q: &DVector<f64>, qdot: &DVector<f64>, h: &mut DVector<f64>);
    /// Kinetic and potential energy, J.
    fn energy(&self, data: &mut ModelData, q: &DVector<f64>, qdot: &DVector<f64>) -> (f64, f64);
    /// M(q) and H(q, qdot) together, given the joint angles' sines and cosines
    /// (computed once per configuration and shared by every model evaluated
    /// there); models override this to share work between the two.
    fn mass_and_bias(
        &self,
        data: &mut ModelData,
        q: &JointTrig,
        qdot: &DVector<f64>,
        m: &mut DMatrix<f64>,
        h: &mut DVector<f64>,
    ) {
        self.mass_matrix(data, &q.q, m);
        self.bias(data, &q.q, qdot, h);
    }
}

/// A model's per-run scratch space, apart from the model itself (Pinocchio's
/// `Data` beside its `Model`): models stay constant, `Send + Sync` and
/// shareable between runs and threads, and each run keeps one of these in its
/// workspace. Serial chains keep their per-link frames and recursion buffers
/// here; the closed-form elbow needs none.
#[derive(Debug, Clone, Default)]
pub struct ModelData {
    pub(crate) chain: serial::ChainData,
}

/// A configuration q with the sine and cosine of every joint coordinate,
/// computed once by [`JointTrig::set`] and read by every model evaluated at q.
#[derive(Debug, Clone, PartialEq)]
pub struct JointTrig {
    /// The configuration.
    pub q: DVector<f64>,
    /// sin q_i.
    pub sin: DVector<f64>,
    /// cos q_i.
    pub cos: DVector<f64>,
}

impl JointTrig {
    /// For `n` joints, at q = 0.
    pub fn zeros(n: usize) -> Self {
        Self { q: DVector::zeros(n), sin: DVector::zeros(n), cos: DVector::from_element(n, 1.0) }
    }

    /// Moves to configuration `q`, of `N` joints ([`joints`]).
    pub fn set<const N: usize>(&mut self, q: &DVector<f64>) {
        let n = joints::<N>(q.len());
        let q = &q.as_slice()[..n];
        self.q.as_mut_slice()[..n].copy_from_slice(q);
        let (sin, cos) = (&mut self.sin.as_mut_slice()[..n], &mut self.cos.as_mut_slice()[..n]);
        for i in 0..n {
            (sin[i], cos[i]) = q[i].sin_cos();
        }
    }
}

/// The number of joints of a function generic over `N`: `N` when it is known when compiling
/// (the engine makes 2, 6 and 7 concrete, so that per-joint loops have a constant bound), else
/// (`N` = 0) the count read at run time. One rule for every such function.
#[inline(always)]
pub const fn joints<const N: usize>(at_run_time: usize) -> usize {
    if N == 0 { at_run_time } else { N }
}

/// Any supported arm, dispatched without trait objects.
#[derive(Debug, Clone, PartialEq)]
pub enum Arm {
    /// The paper's two-link planar elbow.
    TwoLink(TwoLinkPlanar),
    /// A serial chain from a DH table.
    Serial(Box<SerialChain>),
}

impl Arm {
    /// Points of [`Arm::frame_points`]: the base and one per link.
    pub fn frame_point_count(&self) -> usize {
        self.dof() + 1
    }

    /// Forward kinematics for drawing and Cartesian errors: the base and the
    /// origin of every link frame at q, in the world frame, m, as
    /// `out[3 k + c]` (point k, coordinate c), so `3 (n + 1)` values. The last
    /// point is the end effector: the elbow's tip, a DH chain's last frame, a
    /// URDF chain's last joint frame (where a payload sits). Allocates nothing.
    pub fn frame_points(&self, data: &mut ModelData, q: &DVector<f64>, out: &mut [f64]) {
        match self {
            Arm::TwoLink(arm) => arm.frame_points(q, out),
            Arm::Serial(chain) => chain.frame_points(&mut data.chain, q, out),
        }
    }

    /// Length of the parameter vector a in which the dynamics are linear.
    pub fn parameter_count(&self) -> usize {
        match self {
            Arm::TwoLink(_) => TWO_LINK_PARAMETERS,
            Arm::Serial(a) => PARAMETERS_PER_LINK * a.dof(),
        }
    }

    /// The model's parameter vector a (`parameter_count` entries).
    pub fn parameters(&self) -> Vec<f64> {
        let mut out = vec![0.0; self.parameter_count()];
        match self {
            Arm::TwoLink(a) => a.parameters(&mut out),
            Arm::Serial(a) => a.parameters(&mut out),
        }
        out
    }

    /// The regressor Y(q, qdot, qdot_r, qddot_r) (n x `parameter_count`):
    /// Y a = M(q) qddot_r + C(q, qdot) qdot_r + G(q), C the Christoffel
    /// factorisation, friction apart. Allocates nothing with data from [`Dynamics::data`].
    pub fn regressor(
        &self,
        data: &mut ModelData,
        q: &JointTrig,
        qdot: &DVector<f64>,
        qdot_r: &DVector<f64>,
        qddot_r: &DVector<f64>,
        y: &mut DMatrix<f64>,
    ) {
        match self {
            Arm::TwoLink(a) => a.regressor(q, qdot, qdot_r, qddot_r, y),
            Arm::Serial(a) => a.regressor(&mut data.chain, &q.q, qdot, qdot_r, qddot_r, y),
        }
    }
}

impl Dynamics for Arm {
    fn dof(&self) -> usize {
        match self {
            Arm::TwoLink(a) => a.dof(),
            Arm::Serial(a) => a.dof(),
        }
    }
    fn data(&self) -> ModelData {
        match self {
            Arm::TwoLink(a) => a.data(),
            Arm::Serial(a) => a.data(),
        }
    }
    fn mass_matrix(&self, data: &mut ModelData, q: &DVector<f64>, m: &mut DMatrix<f64>) {
        match self {
            Arm::TwoLink(a) => a.mass_matrix(data, q, m),
            Arm::Serial(a) => a.mass_matrix(data, q, m),
        }
    }
    fn coriolis_matrix(
        &self,
        data: &mut ModelData,
        q: &DVector<f64>,
        qdot: &DVector<f64>,
        c: &mut DMatrix<f64>,
    ) {
        match self {
            Arm::TwoLink(a) => a.coriolis_matrix(data, q, qdot, c),
            Arm::Serial(a) => a.coriolis_matrix(data, q, qdot, c),
        }
    }
    fn gravity(&self, data: &mut ModelData, q: &DVector<f64>, g: &mut DVector<f64>) {
        match self {
            Arm::TwoLink(a) => a.gravity(data, q, g),
            Arm::Serial(a) => a.gravity(data, q, g),
        }
    }
    fn bias(&self, data: &mut ModelData, q: &DVector<f64>, qdot: &DVector<f64>, h: &mut DVector<f64>) {
        match self {
            Arm::TwoLink(a) => a.bias(data, q, qdot, h),
            Arm::Serial(a) => a.bias(data, q, qdot, h),
        }
    }
    fn friction(&self, qdot: &DVector<f64>, f: &mut DVector<f64>) {
        match self {
            Arm::TwoLink(a) => a.friction(qdot, f),
            Arm::Serial(a) => a.friction(qdot, f),
        }
    }
    fn energy(&self, data: &mut ModelData, q: &DVector<f64>, qdot: &DVector<f64>) -> (f64, f64) {
        match self {
            Arm::TwoLink(a) => a.energy(data, q, qdot),
            Arm::Serial(a) => a.energy(data, q, qdot),
        }
    }
    #[inline]
    fn mass_and_bias(
        &self,
        data: &mut ModelData,
        q: &JointTrig,
        qdot: &DVector<f64>,
        m: &mut DMatrix<f64>,
        h: &mut DVector<f64>,
    ) {
        match self {
            Arm::TwoLink(a) => a.mass_and_bias(data, q, qdot, m, h),
            Arm::Serial(a) => a.mass_and_bias(data, q, qdot, m, h),
        }
    }
}

/// Solves M x = b in place for a symmetric positive-definite M, using
/// `scratch` (n x n) for the Cholesky factor L (M = L L^T). Returns false, with
/// `b` unspecified, when M is not positive definite (or not finite).
///
/// Written out rather than calling `nalgebra::Cholesky`: that API consumes and
/// returns its matrix, and for the small dynamic sizes here its generic views
/// cost about 8% of a whole paper-case-3 run (profiled with `perf`); this loop
/// does the same arithmetic in the same order without them.
pub fn solve_spd_in_place(m: &DMatrix<f64>, scratch: &mut DMatrix<f64>, b: &mut DVector<f64>) -> bool {
    solve_spd_for::<0>(m, scratch, b)
}

/// [`solve_spd_in_place`] for an `N` x `N` matrix, `N` known when compiling, or (`N` = 0) of any
/// size.
#[inline]
pub fn solve_spd_for<const N: usize>(
    m: &DMatrix<f64>,
    scratch: &mut DMatrix<f64>,
    b: &mut DVector<f64>,
) -> bool {
    if N == 2 {
        return solve_spd_2x2(&m.as_slice()[..4], &mut b.as_mut_slice()[..2]);
    }
    let n = m.nrows();
    let a = m.as_slice();
    if n == 2 {
        return solve_spd_2x2(a, b.as_mut_slice());
    }
    let (l, b) = (scratch.as_mut_slice(), b.as_mut_slice());
    // The common arms' sizes made concrete, so that the loops unroll.
    match n {
        3 => cholesky_solve::<3>(a, l, b),
        4 => cholesky_solve::<4>(a, l, b),
        5 => cholesky_solve::<5>(a, l, b),
        6 => cholesky_solve::<6>(a, l, b),
        7 => cholesky_solve::<7>(a, l, b),
        _ => cholesky_solve::<0>(a, l, b),
    }
}

/// The factorisation and the two triangular solves of [`solve_spd_in_place`] for an n x n
/// column-major `a`, n = `N` when it is known when compiling, else (`N` = 0) the length of `b`.
#[inline(always)]
fn cholesky_solve<const N: usize>(a: &[f64], l: &mut [f64], b: &mut [f64]) -> bool {
    let n = joints::<N>(b.len());
    let (a, l, b) = (&a[..n * n], &mut l[..n * n], &mut b[..n]);
    // Column-major: element (i, j) at i + j n.
    for j in 0..n {
        let mut d = a[j + j * n];
        for k in 0..j {
            d -= l[j + k * n] * l[j + k * n];
        }
        if !(d > 0.0 && d.is_finite()) {
            return false;
        }
        let d = d.sqrt();
        l[j + j * n] = d;
        for i in j + 1..n {
            let mut s = a[i + j * n];
            for k in 0..j {
                s -= l[i + k * n] * l[j + k * n];
            }
            l[i + j * n] = s / d;
        }
    }
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= l[i + k * n] * b[k];
        }
        b[i] = s / l[i + i * n];
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            s -= l[k + i * n] * b[k];
        }
        b[i] = s / l[i + i * n];
    }
    true
}

/// n = 2 (the paper's arm): positive definiteness from the leading minors, and
/// the solve by the adjugate (one division; for a 2 x 2 SPD matrix this is as
/// accurate as the factorisation).
#[inline]
fn solve_spd_2x2(a: &[f64], b: &mut [f64]) -> bool {
    let (a11, a21, a22) = (a[0], a[1], a[3]);
    let det = a11 * a22 - a21 * a21;
    if !(a11 > 0.0 && det > 0.0 && det.is_finite()) {
        return false;
    }
    let inv = 1.0 / det;
    let (b0, b1) = (b[0], b[1]);
    b[0] = (a22 * b0 - a21 * b1) * inv;
    b[1] = (a11 * b1 - a21 * b0) * inv;
    true
}

/// Copies `src` into `dst` (equal lengths). Writes two elements directly: for
/// the paper's arm a call to `memcpy` per small copy showed up in the profile.
#[inline]
pub fn copy_small(dst: &mut [f64], src: &[f64]) {
    if dst.len() == 2 && src.len() == 2 {
        dst[0] = src[0];
        dst[1] = src[1];
    } else {
        dst.copy_from_slice(src);
    }
}

/// out = m v, column by column in the order of nalgebra's `mul_to` (out_i = m_i0 v_0,
/// then out_i += m_ij v_j), so the result is bit-identical to it, without the generic
/// dimension checks and strides that showed up in the profile for 2 x 2 matrices.
#[inline]
pub fn mat_vec_small(m: &DMatrix<f64>, v: &DVector<f64>, out: &mut DVector<f64>) {
    let n = out.len();
    debug_assert!(m.nrows() == n && m.ncols() == v.len());
    let (m, v, out) = (m.as_slice(), v.as_slice(), out.as_mut_slice());
    if let ([m00, m10, m01, m11], [v0, v1], [o0, o1]) = (m, v, &mut *out) {
        *o0 = m00 * v0 + m01 * v1;
        *o1 = m10 * v0 + m11 * v1;
        return;
    }
    // Square matrices of the common arms made concrete, so that the loops unroll.
    match (n, v.len()) {
        (3, 3) => columns_times::<3>(m, v, out),
        (4, 4) => columns_times::<4>(m, v, out),
        (5, 5) => columns_times::<5>(m, v, out),
        (6, 6) => columns_times::<6>(m, v, out),
        (7, 7) => columns_times::<7>(m, v, out),
        _ => columns_times::<0>(m, v, out),
    }
}

/// [`mat_vec_small`] for an `N` x `N` matrix, `N` known when compiling, or (`N` = 0) of any size.
#[inline]
pub fn mat_vec_for<const N: usize>(m: &DMatrix<f64>, v: &DVector<f64>, out: &mut DVector<f64>) {
    if N == 0 {
        return mat_vec_small(m, v, out);
    }
    debug_assert!(m.nrows() == N && m.ncols() == N && v.len() == N && out.len() == N);
    columns_times::<N>(&m.as_slice()[..N * N], &v.as_slice()[..N], &mut out.as_mut_slice()[..N]);
}

/// out = m v for a column-major `m`, column by column (see [`mat_vec_small`]). `N` is the
/// length of a column when it is known when compiling, 0 when it is not.
#[inline(always)]
fn columns_times<const N: usize>(m: &[f64], v: &[f64], out: &mut [f64]) {
    let n = joints::<N>(out.len());
    for (i, o) in out[..n].iter_mut().enumerate() {
        *o = m[i] * v[0];
    }
    for (column, &vj) in m.chunks_exact(n).zip(v).skip(1) {
        for (o, &mij) in out[..n].iter_mut().zip(&column[..n]) {
            *o += mij * vj;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_small_matrix_vector_product_is_nalgebras_bit_for_bit() {
        // 2 and 3-7 are made concrete, 1 and 8-9 take the general loop.
        for n in 1..=9 {
            let m = DMatrix::from_fn(n, n, |i, j| ((i * 7 + j * 3) as f64).sin() * 1e3 + 0.1);
            let v = DVector::from_fn(n, |i, _| ((i * 5) as f64).cos() / 3.0);
            let (mut ours, mut theirs) = (DVector::zeros(n), DVector::zeros(n));
            mat_vec_small(&m, &v, &mut ours);
            m.mul_to(&v, &mut theirs);
            assert_eq!(ours, theirs, "n = {n}");
            // The sizes the engine makes concrete by a const parameter give the same.
            let mut concrete = DVector::zeros(n);
            match n {
                2 => mat_vec_for::<2>(&m, &v, &mut concrete),
                6 => mat_vec_for::<6>(&m, &v, &mut concrete),
                7 => mat_vec_for::<7>(&m, &v, &mut concrete),
                _ => mat_vec_for::<0>(&m, &v, &mut concrete),
            }
            assert_eq!(concrete, theirs, "n = {n}, concrete");
        }
    }

    #[test]
    fn spd_solve_matches_nalgebra_and_refuses_indefinite_matrices() {
        let m = DMatrix::from_row_slice(3, 3, &[4.0, 1.0, 0.5, 1.0, 3.0, 0.2, 0.5, 0.2, 2.0]);
        let b = DVector::from_vec(vec![1.0, -2.0, 0.5]);
        let expected = m.clone().cholesky().unwrap().solve(&b);
        let (mut x, mut scratch) = (b.clone(), DMatrix::zeros(3, 3));
        assert!(solve_spd_in_place(&m, &mut scratch, &mut x));
        assert!((x - expected).amax() < 1e-14);
        let m2 = DMatrix::from_row_slice(2, 2, &[3.0, 0.7, 0.7, 1.5]);
        let b2 = DVector::from_vec(vec![0.3, -1.1]);
        let mut x2 = b2.clone();
        assert!(solve_spd_in_place(&m2, &mut DMatrix::zeros(2, 2), &mut x2));
        assert!((x2 - m2.clone().cholesky().unwrap().solve(&b2)).amax() < 1e-15);
        let indefinite = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]);
        let mut y = DVector::from_vec(vec![1.0, 1.0]);
        assert!(!solve_spd_in_place(&indefinite, &mut DMatrix::zeros(2, 2), &mut y));
        // Every size, the concrete ones (3-7) and the general loop (1, 8, 9).
        for n in 1..=9 {
            let root = DMatrix::from_fn(n, n, |i, j| ((i * 5 + j * 3 + 1) as f64).sin());
            let m = &root * root.transpose() + DMatrix::identity(n, n) * 0.5;
            let b = DVector::from_fn(n, |i, _| (i as f64 * 0.7).cos());
            let (mut x, mut scratch) = (b.clone(), DMatrix::zeros(n, n));
            assert!(solve_spd_in_place(&m, &mut scratch, &mut x), "n = {n}");
            let expected = m.clone().cholesky().unwrap().solve(&b);
            assert!((&x - &expected).amax() < 1e-12 * expected.amax(), "n = {n}");
            // The sizes the engine makes concrete by a const parameter give the same, bit for bit.
            let mut concrete = b.clone();
            assert!(match n {
                2 => solve_spd_for::<2>(&m, &mut scratch, &mut concrete),
                6 => solve_spd_for::<6>(&m, &mut scratch, &mut concrete),
                7 => solve_spd_for::<7>(&m, &mut scratch, &mut concrete),
                _ => solve_spd_for::<0>(&m, &mut scratch, &mut concrete),
            });
            assert_eq!(concrete, x, "n = {n}, concrete");
            let mut indefinite = m.clone();
            indefinite[(n - 1, n - 1)] = -1.0;
            assert!(!solve_spd_in_place(&indefinite, &mut scratch, &mut b.clone()), "n = {n}");
        }
    }

    #[test]
    fn the_concrete_sizes_of_the_spd_solve_do_the_general_loops_arithmetic() {
        let n = 6;
        let root = DMatrix::from_fn(n, n, |i, j| ((i * 3 + j * 7 + 2) as f64).cos() * 1e2);
        let m = &root * root.transpose() + DMatrix::identity(n, n);
        let b: Vec<f64> = (0..n).map(|i| (i as f64).sin() * 1e-3 + 1.0).collect();
        let (mut concrete, mut general) = (b.clone(), b);
        let (mut l1, mut l2) = (vec![0.0; n * n], vec![0.0; n * n]);
        assert!(cholesky_solve::<6>(m.as_slice(), &mut l1, &mut concrete));
        assert!(cholesky_solve::<0>(m.as_slice(), &mut l2, &mut general));
        assert_eq!(l1, l2);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&concrete), bits(&general));
    }
}
