//! The paper's two-link planar elbow (Section 4), in closed form.

use nalgebra::{DMatrix, DVector};

use serde::{Deserialize, Serialize};

use super::{Dynamics, JointTrig, ModelData};

/// Parameters of the two-link planar elbow. Angles are measured so that gravity
/// enters through cos(q1) and cos(q1 + q2) (the paper's convention).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct TwoLinkParams {
    /// Mass of link 1, kg.
    #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0, maximum = 1e5))]
    pub m1: f64,
    /// Mass of link 2, kg.
    #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0, maximum = 1e5))]
    pub m2: f64,
    /// Length of link 1, m.
    #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0, maximum = 1e3))]
    pub l1: f64,
    /// Length of link 2, m.
    #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0, maximum = 1e3))]
    pub l2: f64,
    /// Moment of inertia of link 1 about its centre of mass, kg m^2.
    #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0, maximum = 1e6))]
    pub i1: f64,
    /// Moment of inertia of link 2 about its centre of mass, kg m^2.
    #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0, maximum = 1e6))]
    pub i2: f64,
    /// Distance from joint 1 to link 1's centre of mass, m. Default l1 / 2.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[cfg_attr(feature = "openapi", schema(minimum = 0, maximum = 1e3))]
    pub lc1: Option<f64>,
    /// Distance from joint 2 to link 2's centre of mass, m. Default l2 / 2.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[cfg_attr(feature = "openapi", schema(minimum = 0, maximum = 1e3))]
    pub lc2: Option<f64>,
    /// Gravitational acceleration, m/s^2. Default 9.81 (the paper's presets set 10).
    #[serde(default = "standard_gravity")]
    #[cfg_attr(feature = "openapi", schema(minimum = -1e3, maximum = 1e3))]
    pub g: f64,
}

fn standard_gravity() -> f64 {
    9.81
}

impl TwoLinkParams {
    /// Table 1, nominal column: m = 4 kg, l = 0.5 m, I = 0.2 kg m^2, g = 10 m/s^2.
    pub fn paper_nominal() -> Self {
        Self { m1: 4.0, m2: 4.0, l1: 0.5, l2: 0.5, i1: 0.2, i2: 0.2, lc1: None, lc2: None, g: 10.0 }
    }

    /// Table 1, actual column: m = 8 kg, I = 0.4 kg m^2, lengths unchanged.
    pub fn paper_actual() -> Self {
        Self { m1: 8.0, m2: 8.0, i1: 0.4, i2: 0.4, ..Self::paper_nominal() }
    }
}

/// Closed-form dynamics of the two-link planar elbow. With centre-of-mass
/// offsets lc_i (the paper: lc_i = l_i / 2):
///
/// - theta1 = I1 + m1 lc1^2 + m2 l1^2, theta2 = m2 l1 lc2, theta3 = I2 + m2 lc2^2
/// - M = [[theta1 + theta3 + 2 theta2 cos q2, theta3 + theta2 cos q2], [theta3 + theta2 cos q2, theta3]]
/// - C = [[-theta2 s2 qdot2, -theta2 s2 (qdot1 + qdot2)], [theta2 s2 qdot1, 0]], s2 = sin q2
/// - G = [g111 + g12, g12], g111 = (m1 lc1 + m2 l1) g cos q1, g12 = m2 lc2 g cos(q1 + q2)
///
/// which is the paper's printed form for lc_i = l_i / 2.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TwoLinkPlanar {
    /// theta1 = I1 + m1 lc1^2 + m2 l1^2, kg m^2.
    pub theta1: f64,
    /// theta2 = m2 l1 lc2, kg m^2.
    pub theta2: f64,
    /// theta3 = I2 + m2 lc2^2, kg m^2.
    pub theta3: f64,
    /// (m1 lc1 + m2 l1) g, N m.
    pub gravity1: f64,
    /// m2 lc2 g, N m.
    pub gravity2: f64,
    /// Link lengths l1 and l2, m (the kinematics; the dynamics use only the constants above).
    pub lengths: [f64; 2],
}

impl TwoLinkPlanar {
    /// Derives the model constants from physical parameters.
    pub fn new(p: &TwoLinkParams) -> Self {
        let lc1 = p.lc1.unwrap_or(p.l1 / 2.0);
        let lc2 = p.lc2.unwrap_or(p.l2 / 2.0);
        Self {
            theta1: p.i1 + p.m1 * lc1 * lc1 + p.m2 * p.l1 * p.l1,
            theta2: p.m2 * p.l1 * lc2,
            theta3: p.i2 + p.m2 * lc2 * lc2,
            gravity1: (p.m1 * lc1 + p.m2 * p.l1) * p.g,
            gravity2: p.m2 * lc2 * p.g,
            lengths: [p.l1, p.l2],
        }
    }

    /// The base, the elbow and the tip at q, in the plane of motion (x along
    /// q = 0, y against gravity, z = 0), m: `out[3 k + c]` as in
    /// [`crate::model::Arm::frame_points`].
    pub fn frame_points(&self, q: &DVector<f64>, out: &mut [f64]) {
        let [l1, l2] = self.lengths;
        let (s1, c1) = q[0].sin_cos();
        let (s12, c12) = (q[0] + q[1]).sin_cos();
        let elbow = [l1 * c1, l1 * s1];
        let tip = [elbow[0] + l2 * c12, elbow[1] + l2 * s12];
        out[..9].copy_from_slice(&[0.0, 0.0, 0.0, elbow[0], elbow[1], 0.0, tip[0], tip[1], 0.0]);
    }
}

/// Length of the elbow's parameter vector [theta1, theta2, theta3, gravity1, gravity2].
pub const TWO_LINK_PARAMETERS: usize = 5;

impl TwoLinkPlanar {
    /// The base parameters [theta1, theta2, theta3, gravity1, gravity2], in which
    /// the dynamics are linear.
    pub fn parameters(&self, out: &mut [f64]) {
        out.copy_from_slice(&[self.theta1, self.theta2, self.theta3, self.gravity1, self.gravity2]);
    }

    /// Y(q, qdot, qdot_r, qddot_r) (2 x 5), in closed form: Y a = M qddot_r +
    /// C(q, qdot) qdot_r + G with the C of this model (the Christoffel one).
    pub fn regressor(
        &self,
        q: &JointTrig,
        qdot: &DVector<f64>,
        qdot_r: &DVector<f64>,
        qddot_r: &DVector<f64>,
        y: &mut DMatrix<f64>,
    ) {
        let (s1, c1, s2, c2) = (q.sin[0], q.cos[0], q.sin[1], q.cos[1]);
        let c12 = c1 * c2 - s1 * s2;
        let (a1, a2) = (qddot_r[0], qddot_r[1]);
        let row0 = [
            a1,
            2.0 * c2 * a1 + c2 * a2 - s2 * qdot[1] * qdot_r[0] - s2 * (qdot[0] + qdot[1]) * qdot_r[1],
            a1 + a2,
            c1,
            c12,
        ];
        let row1 = [0.0, c2 * a1 + s2 * qdot[0] * qdot_r[0], a1 + a2, 0.0, c12];
        for j in 0..TWO_LINK_PARAMETERS {
            y[(0, j)] = row0[j];
            y[(1, j)] = row1[j];
        }
    }
}

impl Dynamics for TwoLinkPlanar {
    fn dof(&self) -> usize {
        2
    }

    fn mass_matrix(&self, _: &mut ModelData, q: &DVector<f64>, m: &mut DMatrix<f64>) {
        let c2 = q[1].cos();
        let off = self.theta3 + self.theta2 * c2;
        m[(0, 0)] = self.theta1 + self.theta3 + 2.0 * self.theta2 * c2;
        m[(0, 1)] = off;
        m[(1, 0)] = off;
        m[(1, 1)] = self.theta3;
    }

    fn coriolis_matrix(
        &self,
        _: &mut ModelData,
        q: &DVector<f64>,
        qdot: &DVector<f64>,
        c: &mut DMatrix<f64>,
    ) {
        let h = self.theta2 * q[1].sin();
        c[(0, 0)] = -h * qdot[1];
        c[(0, 1)] = -h * (qdot[0] + qdot[1]);
        c[(1, 0)] = h * qdot[0];
        c[(1, 1)] = 0.0;
    }

    fn gravity(&self, _: &mut ModelData, q: &DVector<f64>, g: &mut DVector<f64>) {
        let g12 = self.gravity2 * (q[0] + q[1]).cos();
        g[0] = self.gravity1 * q[0].cos() + g12;
        g[1] = g12;
    }

    fn bias(&self, _: &mut ModelData, q: &DVector<f64>, qdot: &DVector<f64>, h: &mut DVector<f64>) {
        let (s2, _) = q[1].sin_cos();
        let k = self.theta2 * s2;
        let g12 = self.gravity2 * (q[0] + q[1]).cos();
        h[0] = -k * (2.0 * qdot[0] * qdot[1] + qdot[1] * qdot[1]) + self.gravity1 * q[0].cos() + g12;
        h[1] = k * qdot[0] * qdot[0] + g12;
    }

    #[inline]
    fn mass_and_bias(
        &self,
        _: &mut ModelData,
        q: &JointTrig,
        qdot: &DVector<f64>,
        m: &mut DMatrix<f64>,
        h: &mut DVector<f64>,
    ) {
        let ([m00, m10, m01, m11], [h0, h1], [qd0, qd1]) =
            (m.as_mut_slice(), h.as_mut_slice(), qdot.as_slice())
        else {
            panic!("the elbow has two joints: M is 2 x 2 (column-major), H and qdot have two entries")
        };
        let (s1, c1, s2, c2) = (q.sin[0], q.cos[0], q.sin[1], q.cos[1]);
        let c12 = c1 * c2 - s1 * s2;
        let off = self.theta3 + self.theta2 * c2;
        *m00 = self.theta1 + self.theta3 + 2.0 * self.theta2 * c2;
        *m01 = off;
        *m10 = off;
        *m11 = self.theta3;
        let k = self.theta2 * s2;
        let g12 = self.gravity2 * c12;
        *h0 = -k * (2.0 * *qd0 * *qd1 + *qd1 * *qd1) + self.gravity1 * c1 + g12;
        *h1 = k * *qd0 * *qd0 + g12;
    }

    fn energy(&self, _: &mut ModelData, q: &DVector<f64>, qdot: &DVector<f64>) -> (f64, f64) {
        let c2 = q[1].cos();
        let m11 = self.theta1 + self.theta3 + 2.0 * self.theta2 * c2;
        let m12 = self.theta3 + self.theta2 * c2;
        let kinetic =
            0.5 * (m11 * qdot[0] * qdot[0] + 2.0 * m12 * qdot[0] * qdot[1] + self.theta3 * qdot[1] * qdot[1]);
        // dV/dq = G: V = gravity1 sin q1 + gravity2 sin(q1 + q2).
        let potential = self.gravity1 * q[0].sin() + self.gravity2 * (q[0] + q[1]).sin();
        (kinetic, potential)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_closed_form_regressor_is_m_qddot_r_plus_c_qdot_r_plus_g() {
        let arm = TwoLinkPlanar::new(&TwoLinkParams::paper_nominal());
        let mut theta = [0.0; TWO_LINK_PARAMETERS];
        arm.parameters(&mut theta);
        let theta = DVector::from_row_slice(&theta);
        let mut trig = JointTrig::zeros(2);
        let mut y = DMatrix::zeros(2, TWO_LINK_PARAMETERS);
        let data = &mut ModelData::default();
        for (q, qdot, qdot_r, qddot_r) in [
            ([0.3, -1.2], [0.7, 2.1], [-0.4, 1.5], [3.0, -2.0]),
            ([2.0, 0.9], [-1.3, 0.2], [0.8, -0.6], [-1.0, 0.5]),
        ] {
            let v = DVector::from_row_slice;
            trig.set::<0>(&v(&q));
            arm.regressor(&trig, &v(&qdot), &v(&qdot_r), &v(&qddot_r), &mut y);
            let (mut m, mut c, mut g) = (DMatrix::zeros(2, 2), DMatrix::zeros(2, 2), DVector::zeros(2));
            arm.mass_matrix(data, &v(&q), &mut m);
            arm.coriolis_matrix(data, &v(&q), &v(&qdot), &mut c);
            arm.gravity(data, &v(&q), &mut g);
            let expected = m * v(&qddot_r) + c * v(&qdot_r) + g;
            assert!((&y * &theta - &expected).amax() < 1e-12 * expected.amax().max(1.0));
        }
    }
}
