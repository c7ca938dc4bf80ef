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

/// One torque term of f.
#[derive(Debug, Clone)]
enum Term {
    Paper,
    Sinusoid { amplitude: Vec<f64>, omega: Vec<f64>, phase: Vec<f64> },
    Step { magnitude: Vec<f64>, at: f64 },
    Viscous(Vec<f64>),
    Coulomb { level: Vec<f64>, sharpness: f64 },
    Stribeck { coulomb: Vec<f64>, stiction: Vec<f64>, velocity: Vec<f64>, viscous: Vec<f64>, sharpness: f64 },
    Noise(HeldGaussian),
}

impl Term {
    /// True for terms that depend on time only (not on the state).
    fn time_only(&self) -> bool {
        matches!(self, Term::Paper | Term::Sinusoid { .. } | Term::Step { .. } | Term::Noise(_))
    }
}

impl Term {
    /// Adds this term's torque at (t, qdot) to `f`, with sin t and cos t from `time`.
    fn add(&mut self, t: f64, time: &mut TimeTrig, qdot: &DVector<f64>, f: &mut [f64]) {
        match self {
            Term::Paper => {
                let (s, c) = time.of(t);
                f[0] += s;
                f[1] += c;
            }
            Term::Sinusoid { amplitude, omega, phase } => {
                for i in 0..f.len() {
                    f[i] += amplitude[i] * (omega[i] * t + phase[i]).sin();
                }
            }
            Term::Step { magnitude, at } if t >= *at => {
                for (fi, m) in f.iter_mut().zip(magnitude.iter()) {
                    *fi += m;
                }
            }
            Term::Step { .. } => {}
            Term::Viscous(b) => {
                for i in 0..f.len() {
                    f[i] += b[i] * qdot[i];
                }
            }
            Term::Coulomb { level, sharpness } => {
                for i in 0..f.len() {
                    f[i] += level[i] * (*sharpness * qdot[i]).tanh();
                }
            }
            Term::Stribeck { coulomb, stiction, velocity, viscous, sharpness } => {
                for i in 0..f.len() {
                    let v = qdot[i] / velocity[i];
                    let level = coulomb[i] + (stiction[i] - coulomb[i]) * (-v * v).exp();
                    f[i] += level * (*sharpness * qdot[i]).tanh() + viscous[i] * qdot[i];
                }
            }
            Term::Noise(noise) => {
                for (fi, w) in f.iter_mut().zip(noise.sample(t)) {
                    *fi += w;
                }
            }
        }
    }
}

/// All disturbances of a run, with their noise caches.
#[derive(Debug, Clone, Default)]
pub struct Disturbances {
    terms: Vec<Term>,
    measurement: Option<HeldGaussian>,
    /// Sum of the time-only terms at `time_part_at` (RK4's two mid-step stages share a time).
    time_part: Vec<f64>,
    time_part_at: Option<f64>,
}

impl Disturbances {
    /// Builds a validated list for `n` joints.
    pub fn from_spec(specs: &[DisturbanceSpec], n: usize) -> Self {
        let mut out = Self::default();
        for s in specs {
            let term = match s {
                DisturbanceSpec::Paper {} => Term::Paper,
                DisturbanceSpec::Sinusoid { amplitude, omega, phase } => Term::Sinusoid {
                    amplitude: amplitude.clone(),
                    omega: omega.clone(),
                    phase: phase.clone().unwrap_or_else(|| vec![0.0; n]),
                },
                DisturbanceSpec::Step { magnitude, at } => {
                    Term::Step { magnitude: magnitude.clone(), at: *at }
                }
                DisturbanceSpec::Viscous { coefficient } => Term::Viscous(coefficient.clone()),
                DisturbanceSpec::Coulomb { level, sharpness } => {
                    Term::Coulomb { level: level.clone(), sharpness: *sharpness }
                }
                DisturbanceSpec::Stribeck { coulomb, stiction, stribeck_velocity, viscous, sharpness } => {
                    Term::Stribeck {
                        coulomb: coulomb.clone(),
                        stiction: stiction.clone(),
                        velocity: stribeck_velocity.clone(),
                        viscous: viscous.clone().unwrap_or_else(|| vec![0.0; n]),
                        sharpness: *sharpness,
                    }
                }
                DisturbanceSpec::TorqueNoise { std, sample_period, seed } => {
                    Term::Noise(HeldGaussian::new(*seed, *sample_period, std.clone()))
                }
                DisturbanceSpec::MeasurementNoise { q_std, qdot_std, sample_period, seed } => {
                    let std = q_std.iter().chain(qdot_std).copied().collect();
                    out.measurement = Some(HeldGaussian::new(*seed, *sample_period, std));
                    continue;
                }
            };
            out.terms.push(term);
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
        self.terms.is_empty()
    }

    /// Writes f(qdot, t) into `f` (no term here depends on q), with sin t and cos t from `time`,
    /// which the reference of the same evaluation may have computed already.
    pub fn load_torque(&mut self, t: f64, time: &mut TimeTrig, qdot: &DVector<f64>, f: &mut DVector<f64>) {
        if self.time_part_at != Some(t) {
            self.time_part.fill(0.0);
            for term in self.terms.iter_mut().filter(|term| term.time_only()) {
                term.add(t, time, qdot, &mut self.time_part);
            }
            self.time_part_at = Some(t);
        }
        crate::model::copy_small(f.as_mut_slice(), &self.time_part);
        for term in self.terms.iter_mut().filter(|term| !term.time_only()) {
            term.add(t, time, qdot, f.as_mut_slice());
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
        let (mut time, mut reference) = (TimeTrig::default(), Reference::zeros(2));
        // RK4's stage times: t, t + h/2 twice, then t + h (the next step's first).
        let times = (0..200).flat_map(|k| {
            let t = k as f64 * 1e-3;
            [t, t + 5e-4, t + 5e-4]
        });
        for t in times {
            Trajectory::Paper.eval(t, &mut time, &mut reference);
            shared.load_torque(t, &mut time, &qdot, &mut f_shared);
            alone.load_torque(t, &mut TimeTrig::default(), &qdot, &mut f_alone);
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
