//! The power spectrum of the applied torque, so that chattering shows as a
//! frequency band: Welch's estimate from every integrator step (not the
//! recorded samples, which would alias it), accumulated online with a fixed
//! buffer per joint, so memory does not grow with the run and nothing is
//! allocated per step.
//!
//! The conventions are those of `scipy.signal.welch` with its defaults, which
//! the suite compares against: segments of `segment` samples overlapping by
//! half (`segment / 2`, rounded down), each with its mean removed and a
//! periodic Hann window, one-sided density scaling `|X_k|^2 / (fs sum w^2)`
//! with every bin but 0 (and N/2 for an even N) doubled, averaged over segments.

use std::sync::Arc;

use rustfft::num_complex::Complex;
use rustfft::{Fft, FftPlanner};
use serde::{Deserialize, Serialize};

/// The applied torque's one-sided power spectral density per joint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct TorqueSpectrum {
    /// Frequencies of the bins, Hz: k fs / segment for k = 0 ..= segment / 2.
    pub frequency: Vec<f64>,
    /// Power spectral density of each joint's applied torque (after any
    /// torque limit) at each frequency, (N m)^2/Hz ((N)^2/Hz at a prismatic joint).
    pub tau: Vec<Vec<f64>>,
    /// Samples per segment (`record.spectrum_segment`).
    pub segment: u64,
    /// Segments averaged.
    pub segments: u64,
    /// Sample rate, Hz: one sample per integrator step, 1 / dt.
    pub sample_rate: f64,
}

/// Welch's estimate built sample by sample (see the module's conventions).
pub struct SpectrumAccumulator {
    segment: usize,
    hop: usize,
    sample_rate: f64,
    /// Per joint, the last `segment` samples (a ring: the oldest at `pushed % segment`).
    rings: Vec<Vec<f64>>,
    pushed: usize,
    fft: Arc<dyn Fft<f64>>,
    buffer: Vec<Complex<f64>>,
    scratch: Vec<Complex<f64>>,
    window: Vec<f64>,
    /// Per joint, the sum over segments of |X_k|^2, k = 0 ..= segment / 2.
    power: Vec<Vec<f64>>,
    segments: u64,
}

impl std::fmt::Debug for SpectrumAccumulator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SpectrumAccumulator")
            .field("segment", &self.segment)
            .field("pushed", &self.pushed)
            .field("segments", &self.segments)
            .finish_non_exhaustive()
    }
}

impl SpectrumAccumulator {
    /// For `joints` signals sampled at `sample_rate` Hz, in segments of `segment` (>= 2) samples.
    pub fn new(joints: usize, segment: usize, sample_rate: f64) -> Self {
        let fft = FftPlanner::new().plan_fft_forward(segment);
        let scratch = vec![Complex::default(); fft.get_inplace_scratch_len()];
        let periodic_hann = (0..segment)
            .map(|i| 0.5 - 0.5 * (std::f64::consts::TAU * i as f64 / segment as f64).cos())
            .collect();
        Self {
            segment,
            hop: segment - segment / 2,
            sample_rate,
            rings: vec![vec![0.0; segment]; joints],
            pushed: 0,
            fft,
            buffer: vec![Complex::default(); segment],
            scratch,
            window: periodic_hann,
            power: vec![vec![0.0; segment / 2 + 1]; joints],
            segments: 0,
        }
    }

    /// Adds one sample of every joint.
    pub fn push(&mut self, values: &[f64]) {
        let slot = self.pushed % self.segment;
        for (ring, v) in self.rings.iter_mut().zip(values) {
            ring[slot] = *v;
        }
        self.pushed += 1;
        if self.pushed >= self.segment && (self.pushed - self.segment).is_multiple_of(self.hop) {
            self.add_segment();
        }
    }

    /// |X_k|^2 of the last `segment` samples of every joint, mean removed and windowed.
    fn add_segment(&mut self) {
        let oldest = self.pushed % self.segment;
        for (ring, power) in self.rings.iter().zip(self.power.iter_mut()) {
            let mean = ring.iter().sum::<f64>() / self.segment as f64;
            let ordered = ring[oldest..].iter().chain(&ring[..oldest]);
            for ((b, v), w) in self.buffer.iter_mut().zip(ordered).zip(&self.window) {
                *b = Complex::new((v - mean) * w, 0.0);
            }
            self.fft.process_with_scratch(&mut self.buffer, &mut self.scratch);
            for (p, x) in power.iter_mut().zip(&self.buffer) {
                *p += x.norm_sqr();
            }
        }
        self.segments += 1;
    }

    /// The estimate, or None when no segment was completed.
    pub fn finish(self) -> Option<TorqueSpectrum> {
        if self.segments == 0 {
            return None;
        }
        let n = self.segment;
        let window_power: f64 = self.window.iter().map(|w| w * w).sum();
        let scale = 1.0 / (self.sample_rate * window_power * self.segments as f64);
        let one_sided = |k: usize| if k == 0 || (n.is_multiple_of(2) && k == n / 2) { 1.0 } else { 2.0 };
        let tau = self
            .power
            .into_iter()
            .map(|p| p.iter().enumerate().map(|(k, v)| v * scale * one_sided(k)).collect())
            .collect();
        Some(TorqueSpectrum {
            frequency: (0..=n / 2).map(|k| k as f64 * self.sample_rate / n as f64).collect(),
            tau,
            segment: n as u64,
            segments: self.segments,
            sample_rate: self.sample_rate,
        })
    }
}

/// Welch's estimate of one signal (the accumulator fed sample by sample).
pub fn welch(signal: &[f64], sample_rate: f64, segment: usize) -> Option<(Vec<f64>, Vec<f64>)> {
    let mut acc = SpectrumAccumulator::new(1, segment, sample_rate);
    for v in signal {
        acc.push(std::slice::from_ref(v));
    }
    acc.finish().map(|s| (s.frequency, s.tau.into_iter().next().expect("one signal")))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sinusoid_plus_offset(fs: f64, len: usize, f0: f64, amplitude: f64) -> Vec<f64> {
        (0..len).map(|i| 3.0 + amplitude * (std::f64::consts::TAU * f0 * i as f64 / fs).sin()).collect()
    }

    #[test]
    fn a_sinusoid_peaks_at_its_frequency_with_its_power() {
        // 50 Hz on a bin (fs / N = 1000 / 256 ~ 3.9 Hz: 50 Hz is between bins 12 and 13),
        // and 62.5 Hz exactly on bin 16.
        for (f0, amplitude) in [(62.5, 2.0), (50.0, 0.5)] {
            let (f, p) = welch(&sinusoid_plus_offset(1000.0, 20_000, f0, amplitude), 1000.0, 256).unwrap();
            let df = f[1] - f[0];
            let peak = (0..p.len()).max_by(|&a, &b| p[a].total_cmp(&p[b])).unwrap();
            assert!((f[peak] - f0).abs() <= df / 2.0 + 1e-9, "peak at {} Hz, not {f0} Hz", f[peak]);
            // Parseval: the density integrates to the mean power A^2 / 2 (the
            // constant offset is removed with each segment's mean).
            let total: f64 = p.iter().sum::<f64>() * df;
            assert!((total / (amplitude * amplitude / 2.0) - 1.0).abs() < 0.01, "total power {total}");
            // Far from the tone the Hann window leaks below -60 dB (a rectangular one, about -30 dB).
            let far = f
                .iter()
                .zip(&p)
                .filter(|(fk, _)| (**fk - f0).abs() > 50.0)
                .map(|(_, v)| *v)
                .fold(0.0, f64::max);
            assert!(far < 1e-6 * p[peak], "leakage {far} against the peak {}", p[peak]);
        }
    }

    #[test]
    fn white_noise_is_flat_at_twice_its_variance_over_the_sample_rate() {
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let noise = Normal::new(0.0, 0.3).unwrap();
        let x: Vec<f64> = (0..200_000).map(|_| noise.sample(&mut rng)).collect();
        let (_, p) = welch(&x, 500.0, 128).unwrap();
        let level = 2.0 * 0.09 / 500.0;
        let inner = &p[1..p.len() - 1];
        let mean = inner.iter().sum::<f64>() / inner.len() as f64;
        assert!((mean / level - 1.0).abs() < 0.02, "mean level {mean}, expected {level}");
        assert!(inner.iter().all(|v| (v / level - 1.0).abs() < 0.35), "every bin near the level");
    }

    #[test]
    fn segments_overlap_by_half_and_a_short_signal_has_none() {
        let count = |len: usize, n: usize| {
            let mut acc = SpectrumAccumulator::new(1, n, 1.0);
            (0..len).for_each(|i| acc.push(&[i as f64]));
            acc.segments
        };
        // scipy: (len - n / 2) / (n - n / 2) segments.
        assert_eq!(count(1000, 100), 19);
        assert_eq!(count(1000, 101), 18);
        assert_eq!(count(100, 100), 1);
        assert!(welch(&[1.0; 99], 1.0, 100).is_none());
    }
}
