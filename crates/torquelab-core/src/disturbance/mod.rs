//! Unmodelled dynamics f(q, qdot, t) of eq. (5) and measurement noise.
//!
//! Torque terms are summed into f, which enters the plant on the left-hand
//! side (M qddot + C qdot + G + f = tau). Noise is drawn from a counter-based
//! stream: the sample held over period k depends only on (seed, k), so the
//! same seed gives the same run whatever the integrator or its stage order.

use nalgebra::DVector;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::spec::DisturbanceSpec;
use crate::trajectory::TimeTrig;

/// A torque term of f that depends on time alone.
#[derive(Debug, Clone)]
enum TimeTerm {
    Paper,
    Sinusoid { amplitude: Vec<f64>, omega: Vec<f64>, phase: Vec<f64> },
    Step { magnitude: Vec<f64>, at: f64 },
    Noise(HeldGaussian),
}

impl TimeTerm {
    /// Adds this term's torque at the time of `time` to `f`, with sin t and cos t from `time`.
    fn add(&mut self, time: &mut TimeTrig, f: &mut [f64]) {
        let t = time.t();
        match self {
            TimeTerm::Paper => {
                let (s, c) = time.sin_cos();
                f[0] += s;
                f[1] += c;
            }
            TimeTerm::Sinusoid { amplitude, omega, phase } => {
                for i in 0..f.len() {
                    f[i] += amplitude[i] * (omega[i] * t + phase[i]).sin();
                }
            }
            TimeTerm::Step { magnitude, at } if t >= *at => {
                for (fi, m) in f.iter_mut().zip(magnitude.iter()) {
                    *fi += m;
                }
            }
            TimeTerm::Step { .. } => {}
            TimeTerm::Noise(noise) => {
                for (fi, w) in f.iter_mut().zip(noise.sample(t)) {
                    *fi += w;
                }
            }
        }
    }
}

/// A torque term of f that depends on the joint velocities (friction).
#[derive(Debug, Clone)]
enum StateTerm {
    Viscous(Vec<f64>),
    Coulomb { level: Vec<f64>, sharpness: f64 },
    Stribeck { coulomb: Vec<f64>, stiction: Vec<f64>, velocity: Vec<f64>, viscous: Vec<f64>, sharpness: f64 },
}

impl StateTerm {
    /// Adds this term's torque at `qdot` to `f`.
    fn add(&self, qdot: &DVector<f64>, f: &mut [f64]) {
        match self {
            StateTerm::Viscous(b) => {
                for i in 0..f.len() {
                    f[i] += b[i] * qdot[i];
                }
            }
            StateTerm::Coulomb { level, sharpness } => {
                for i in 0..f.len() {
                    f[i] += level[i] * (*sharpness * qdot[i]).tanh();
                }
            }
            StateTerm::Stribeck { coulomb, stiction, velocity, viscous, sharpness } => {
                for i in 0..f.len() {
                    let v = qdot[i] / velocity[i];
                    let level = coulomb[i] + (stiction[i] - coulomb[i]) * (-v * v).exp();
                    f[i] += level * (*sharpness * qdot[i]).tanh() + viscous[i] * qdot[i];
                }
            }
        }
    }
}

/// All disturbances of a run, with their noise caches.
#[derive(Debug, Clone, Default)]
pub struct Disturbances {
    /// In the spec's order, as are `state_terms`.
    time_terms: Vec<TimeTerm>,
    state_terms: Vec<StateTerm>,
    measurement: Option<HeldGaussian>,
    /// Sum of the time terms at the last time given to [`Disturbances::set_time`].
    time_part: Vec<f64>,
}

impl Disturbances {
    /// Builds a validated list for `n` joints.
    pub fn from_spec(specs: &[DisturbanceSpec], n: usize) -> Self {
        let mut out = Self::default();
        for s in specs {
            let time_term = match s {
                DisturbanceSpec::Paper {} => TimeTerm::Paper,
                DisturbanceSpec::Sinusoid { amplitude, omega, phase } => TimeTerm::Sinusoid {
                    amplitude: amplitude.clone(),
                    omega: omega.clone(),
                    phase: phase.clone().unwrap_or_else(|| vec![0.0; n]),
                },
                DisturbanceSpec::Step { magnitude, at } => {
                    TimeTerm::Step { magnitude: magnitude.clone(), at: *at }
                }
                DisturbanceSpec::TorqueNoise { std, sample_period, seed } => {
                    TimeTerm::Noise(HeldGaussian::new(*seed, *sample_period, std.clone()))
                }
                DisturbanceSpec::Viscous { coefficient } => {
                    out.state_terms.push(StateTerm::Viscous(coefficient.clone()));
                    continue;
                }
                DisturbanceSpec::Coulomb { level, sharpness } => {
                    out.state_terms.push(StateTerm::Coulomb { level: level.clone(), sharpness: *sharpness });
                    continue;
                }
                DisturbanceSpec::Stribeck { coulomb, stiction, stribeck_velocity, viscous, sharpness } => {
                    out.state_terms.push(StateTerm::Stribeck {
                        coulomb: coulomb.clone(),
                        stiction: stiction.clone(),
                        velocity: stribeck_velocity.clone(),
                        viscous: viscous.clone().unwrap_or_else(|| vec![0.0; n]),
                        sharpness: *sharpness,
                    });
                    continue;
                }
                DisturbanceSpec::MeasurementNoise { q_std, qdot_std, sample_period, seed } => {
                    let std = q_std.iter().chain(qdot_std).copied().collect();
                    out.measurement = Some(HeldGaussian::new(*seed, *sample_period, std));
                    continue;
                }
            };
            out.time_terms.push(time_term);
        }
        out.time_part = vec![0.0; n];
        out
    }

    /// True when the controller sees a noisy measurement.
    pub fn has_measurement_noise(&self) -> bool {
        self.measurement.is_some()
    }

    /// True when no torque term is present.
    pub fn is_torque_free(&self) -> bool {
        self.time_terms.is_empty() && self.state_terms.is_empty()
    }

    /// Sums the terms that depend on time alone at the time of `time` (with its sin t and cos t,
    /// which the reference of that time may have computed already). [`System`] calls it once per
    /// new time, with the other time terms: RK4's two mid-step stages share one.
    ///
    /// [`System`]: crate::sim::system::System
    pub fn set_time(&mut self, time: &mut TimeTrig) {
        self.time_part.fill(0.0);
        for term in &mut self.time_terms {
            term.add(time, &mut self.time_part);
        }
    }

    /// Writes f(qdot, t) into `f` (no term here depends on q): the time terms' sum at the last
    /// [`Disturbances::set_time`], then the velocity terms at `qdot`.
    pub fn load_torque(&self, qdot: &DVector<f64>, f: &mut DVector<f64>) {
        crate::model::copy_small(f.as_mut_slice(), &self.time_part);
        for term in &self.state_terms {
            term.add(qdot, f.as_mut_slice());
        }
    }

    /// Writes the measured state the controller sees.
    pub fn measure(
        &mut self,
        t: f64,
        q: &DVector<f64>,
        qdot: &DVector<f64>,
        q_meas: &mut DVector<f64>,
        qdot_meas: &mut DVector<f64>,
    ) {
        crate::model::copy_small(q_meas.as_mut_slice(), q.as_slice());
        crate::model::copy_small(qdot_meas.as_mut_slice(), qdot.as_slice());
        if let Some(noise) = &mut self.measurement {
            let n = q.len();
            let w = noise.sample(t);
            for i in 0..n {
                q_meas[i] += w[i];
                qdot_meas[i] += w[n + i];
            }
        }
    }
}

/// Zero-mean Gaussian samples with per-channel standard deviations, held over
/// `period`; the sample for period k is a pure function of (seed, k).
#[derive(Debug, Clone)]
pub struct HeldGaussian {
    seed: u64,
    period: f64,
    std: Vec<f64>,
    index: Option<i64>,
    value: Vec<f64>,
}

impl HeldGaussian {
    /// A new stream.
    pub fn new(seed: u64, period: f64, std: Vec<f64>) -> Self {
        let value = vec![0.0; std.len()];
        Self { seed, period, std, index: None, value }
    }

    /// The sample held at time `t`.
    pub fn sample(&mut self, t: f64) -> &[f64] {
        let k = (t / self.period + 1e-9).floor() as i64;
        if self.index != Some(k) {
            let mut key = [0u8; 32];
            key[..8].copy_from_slice(&self.seed.to_le_bytes());
            key[8..16].copy_from_slice(&k.to_le_bytes());
            let mut rng = ChaCha8Rng::from_seed(key);
            for (v, s) in self.value.iter_mut().zip(&self.std) {
                let z: f64 = StandardNormal.sample(&mut rng);
                *v = s * z;
            }
            self.index = Some(k);
        }
        &self.value
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trajectory::{Reference, Trajectory};

    #[test]
    fn the_paper_load_torque_is_sin_t_cos_t_whether_the_reference_computed_them_or_not() {
        let mut shared = Disturbances::from_spec(&[DisturbanceSpec::Paper {}], 2);
        let mut alone = shared.clone();
        let (qdot, mut f_shared, mut f_alone) = (DVector::zeros(2), DVector::zeros(2), DVector::zeros(2));
        let mut reference = Reference::zeros(2);
        for k in 0..400 {
            let t = k as f64 * 5e-4;
            let mut time = TimeTrig::at(t);
            Trajectory::Paper.eval(&mut time, &mut reference);
            shared.set_time(&mut time);
            shared.load_torque(&qdot, &mut f_shared);
            alone.set_time(&mut TimeTrig::at(t));
            alone.load_torque(&qdot, &mut f_alone);
            let (s, c) = t.sin_cos();
            assert_eq!(f_shared.map(f64::to_bits), f_alone.map(f64::to_bits), "at t = {t}");
            assert_eq!(
                [f_shared[0].to_bits(), f_shared[1].to_bits()],
                [s.to_bits(), c.to_bits()],
                "at t = {t}"
            );
        }
    }
}
