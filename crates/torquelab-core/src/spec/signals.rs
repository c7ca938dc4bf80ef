//! Reference trajectories and disturbances, as requested.

use serde::{Deserialize, Serialize};

/// The reference q_d(t); every kind gives q_d, qd_dot and qd_ddot analytically.
/// Default: the paper's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum TrajectorySpec {
    /// Section 4: q1d = 0.5 cos t + 0.2 sin 3t, q2d = -0.2 sin 2t - 0.5 cos t (two joints).
    /// (A variant with no fields written `{}` so that serde refuses unknown fields on it too.)
    Paper {},
    /// q_d,i(t) = offset_i + sum_k amplitude_k sin(omega_k t + phase_k), per joint.
    Sinusoids {
        /// One list of components per joint.
        joints: Vec<SinusoidSum>,
    },
    /// Quintic point-to-point from `start` to `goal` (rad) over `duration` (s),
    /// starting at `t0` (s), with zero velocity and acceleration at both ends.
    Quintic {
        /// Start position per joint, rad.
        start: Vec<f64>,
        /// Goal position per joint, rad.
        goal: Vec<f64>,
        /// Motion duration, s.
        #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0))]
        duration: f64,
        /// Start time of the motion, s. Default 0.
        #[serde(default)]
        #[cfg_attr(feature = "openapi", schema(minimum = 0))]
        t0: f64,
    },
    /// A C2 spline through waypoints at strictly increasing times: quintic
    /// segments taking the clamped cubic spline's velocity and acceleration at
    /// interior waypoints, zero velocity and acceleration at the first and last;
    /// held before the first and after the last.
    Spline {
        /// Waypoint times, s, strictly increasing, at least two.
        #[cfg_attr(feature = "openapi", schema(value_type = Vec<crate::spec::bounds::NonNegative>))]
        times: Vec<f64>,
        /// One position vector (rad, per joint) per waypoint.
        points: Vec<Vec<f64>>,
    },
    /// A finite Fourier series per joint (Swevers, Ganseman, Tukel, De Schutter and Van Brussel,
    /// IEEE TRA 13(5), 1997), periodic with `period`: q_d,j(t) = offset_j + sum_l
    /// [a_jl / (w_f l) sin(w_f l t) - b_jl / (w_f l) cos(w_f l t)], w_f = 2 pi / period; its
    /// velocity and acceleration analytic. The excitation trajectories of `torquelab excite`.
    Fourier {
        /// The period, s.
        #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0))]
        period: f64,
        /// One series per joint.
        joints: Vec<FourierSeries>,
    },
    /// Regulation to a fixed position (rad, per joint).
    Constant {
        /// The set point per joint, rad.
        position: Vec<f64>,
    },
}

/// A sum of sinusoids for one joint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct SinusoidSum {
    /// Constant offset, rad. Default 0.
    #[serde(default)]
    pub offset: f64,
    /// The components.
    pub components: Vec<SinusoidComponent>,
}

/// One joint's Fourier series: its offset and the coefficients of each harmonic l = 1, 2, ...
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct FourierSeries {
    /// q_j0, rad (or m). Default 0.
    #[serde(default)]
    pub offset: f64,
    /// a_jl, rad/s: the sine coefficients (the velocity's cosine amplitudes).
    pub a: Vec<f64>,
    /// b_jl, rad/s: the cosine coefficients (as many as `a`).
    pub b: Vec<f64>,
}

impl FourierSeries {
    /// The same motion as a sum of sinusoids (a sin x - b cos x = R sin(x - atan2(b, a))):
    /// the one evaluator of periodic references.
    pub fn as_sinusoids(&self, period: f64) -> SinusoidSum {
        let base = 2.0 * std::f64::consts::PI / period;
        let components = self
            .a
            .iter()
            .zip(&self.b)
            .enumerate()
            .map(|(l, (a, b))| {
                let omega = base * (l + 1) as f64;
                SinusoidComponent { amplitude: a.hypot(*b) / omega, omega, phase: -b.atan2(*a) }
            })
            .collect();
        SinusoidSum { offset: self.offset, components }
    }
}

/// amplitude * sin(omega t + phase).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct SinusoidComponent {
    /// Amplitude (rad for trajectories, N m for disturbances).
    pub amplitude: f64,
    /// Angular frequency, rad/s.
    pub omega: f64,
    /// Phase, rad. Default 0.
    #[serde(default)]
    pub phase: f64,
}

/// One term of the unmodelled dynamics f(q, qdot, t) of eq. (5). All torque
/// terms are summed into f, which enters the plant on the left-hand side,
/// M qddot + C qdot + G + f = tau: a positive f opposes a positive tau.
/// `measurement_noise` is the exception: it changes what the controller sees.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum DisturbanceSpec {
    /// The paper's f = [sin t, cos t] N m (two joints).
    Paper {},
    /// f_i = amplitude_i sin(omega_i t + phase_i), N m, per joint.
    Sinusoid {
        /// Amplitude per joint, N m.
        #[cfg_attr(feature = "openapi", schema(value_type = Vec<crate::spec::bounds::TorqueMagnitude>))]
        amplitude: Vec<f64>,
        /// Angular frequency per joint, rad/s.
        omega: Vec<f64>,
        /// Phase per joint, rad. Default zeros.
        #[serde(default)]
        phase: Option<Vec<f64>>,
    },
    /// f_i = magnitude_i for t >= at, N m.
    Step {
        /// Step size per joint, N m.
        #[cfg_attr(feature = "openapi", schema(value_type = Vec<crate::spec::bounds::TorqueMagnitude>))]
        magnitude: Vec<f64>,
        /// Step time, s.
        #[cfg_attr(feature = "openapi", schema(minimum = 0))]
        at: f64,
    },
    /// Viscous friction f_i = b_i qdot_i, b in N m s/rad.
    Viscous {
        /// Coefficient per joint, N m s/rad (>= 0).
        #[cfg_attr(feature = "openapi", schema(value_type = Vec<crate::spec::bounds::NonNegativeTorqueCoefficient>))]
        coefficient: Vec<f64>,
    },
    /// Coulomb friction f_i = fc_i tanh(k qdot_i). The sign function is smoothed
    /// by tanh with sharpness k (s/rad) because a discontinuous right-hand side
    /// destroys the order of fixed-step integrators and makes the stick phase
    /// chatter between signs at every step; tanh keeps it Lipschitz while
    /// approaching sign(qdot) for |qdot| >> 1/k.
    Coulomb {
        /// Coulomb level per joint, N m (>= 0).
        #[cfg_attr(feature = "openapi", schema(value_type = Vec<crate::spec::bounds::NonNegativeTorqueCoefficient>))]
        level: Vec<f64>,
        /// Sharpness k, s/rad. Default 100.
        #[serde(default = "default_sharpness")]
        #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0))]
        sharpness: f64,
    },
    /// Stribeck friction f_i = (fc_i + (fs_i - fc_i) exp(-(qdot_i / vs_i)^2)) tanh(k qdot_i) + b_i qdot_i.
    Stribeck {
        /// Coulomb level per joint, N m.
        #[cfg_attr(feature = "openapi", schema(value_type = Vec<crate::spec::bounds::NonNegativeTorqueCoefficient>))]
        coulomb: Vec<f64>,
        /// Static (breakaway) level per joint, N m (>= coulomb).
        #[cfg_attr(feature = "openapi", schema(value_type = Vec<crate::spec::bounds::NonNegativeTorqueCoefficient>))]
        stiction: Vec<f64>,
        /// Stribeck velocity per joint, rad/s (> 0).
        #[cfg_attr(feature = "openapi", schema(value_type = Vec<crate::spec::bounds::Positive>))]
        stribeck_velocity: Vec<f64>,
        /// Viscous coefficient per joint, N m s/rad. Default zeros.
        #[serde(default)]
        #[cfg_attr(feature = "openapi", schema(value_type = Option<Vec<crate::spec::bounds::NonNegative>>))]
        viscous: Option<Vec<f64>>,
        /// Sharpness k of the tanh, s/rad. Default 100.
        #[serde(default = "default_sharpness")]
        #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0))]
        sharpness: f64,
    },
    /// Zero-mean Gaussian torque noise, std_i in N m, drawn once per `sample_period`
    /// and held in between. The same seed gives the same noise, whatever the integrator.
    TorqueNoise {
        /// Standard deviation per joint, N m.
        #[cfg_attr(feature = "openapi", schema(value_type = Vec<crate::spec::bounds::NonNegativeTorqueCoefficient>))]
        std: Vec<f64>,
        /// Hold period, s (> 0).
        #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0))]
        sample_period: f64,
        /// Seed. Default 0.
        #[serde(default)]
        seed: u64,
    },
    /// Gaussian noise added to the q and qdot the controller measures (the plant
    /// and the metrics use the true state), held over `sample_period`.
    MeasurementNoise {
        /// Standard deviation on q per joint, rad.
        #[cfg_attr(feature = "openapi", schema(value_type = Vec<crate::spec::bounds::NonNegative>))]
        q_std: Vec<f64>,
        /// Standard deviation on qdot per joint, rad/s.
        #[cfg_attr(feature = "openapi", schema(value_type = Vec<crate::spec::bounds::NonNegative>))]
        qdot_std: Vec<f64>,
        /// Hold period, s (> 0).
        #[cfg_attr(feature = "openapi", schema(exclusive_minimum = 0))]
        sample_period: f64,
        /// Seed. Default 0.
        #[serde(default)]
        seed: u64,
    },
}

fn default_sharpness() -> f64 {
    100.0
}

impl Default for TrajectorySpec {
    fn default() -> Self {
        TrajectorySpec::Paper {}
    }
}
