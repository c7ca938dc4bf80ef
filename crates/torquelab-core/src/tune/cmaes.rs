//! CMA-ES, the covariance matrix adaptation evolution strategy (Hansen,
//! "The CMA Evolution Strategy: A Tutorial", arXiv:1604.00772), in the
//! ask-and-tell form whose evaluations run elsewhere: [`CmaEs::ask`] gives a
//! generation's points, the caller evaluates them (here: as runs on the job
//! queue), and [`CmaEs::tell`] takes the best `mu` of them in order.
//!
//! Deterministic: generation g's samples depend only on (seed, g), so a tune
//! can be replayed from its stored evaluations after a restart and reach the
//! same state. Only positive recombination weights are used, so the update
//! depends on the `mu` best points alone: a candidate known to be outside
//! them can be pruned without changing anything.

use nalgebra::{DMatrix, DVector, SymmetricEigen};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution as _, StandardNormal};

/// The strategy's state.
#[derive(Debug, Clone)]
pub struct CmaEs {
    n: usize,
    lambda: usize,
    mu: usize,
    weights: Vec<f64>,
    mu_eff: f64,
    cc: f64,
    cs: f64,
    c1: f64,
    cmu: f64,
    damps: f64,
    chi_n: f64,
    mean: DVector<f64>,
    sigma: f64,
    c: DMatrix<f64>,
    pc: DVector<f64>,
    ps: DVector<f64>,
    b: DMatrix<f64>,
    d: DVector<f64>,
    generation: usize,
    seed: u64,
}

/// The default population size for `n` dimensions, 4 + floor(3 ln n).
pub fn default_population(n: usize) -> usize {
    4 + (3.0 * (n.max(1) as f64).ln()).floor() as usize
}

impl CmaEs {
    /// A strategy in `mean.len()` dimensions starting at `mean` with step `sigma`,
    /// `lambda` points per generation (at least 2), sampled from `seed`.
    pub fn new(mean: Vec<f64>, sigma: f64, lambda: usize, seed: u64) -> Self {
        let n = mean.len();
        let nf = n as f64;
        let lambda = lambda.max(2);
        let mu = lambda / 2;
        let raw: Vec<f64> = (1..=mu).map(|i| (mu as f64 + 0.5).ln() - (i as f64).ln()).collect();
        let total: f64 = raw.iter().sum();
        let weights: Vec<f64> = raw.iter().map(|w| w / total).collect();
        let mu_eff = 1.0 / weights.iter().map(|w| w * w).sum::<f64>();
        let cc = (4.0 + mu_eff / nf) / (nf + 4.0 + 2.0 * mu_eff / nf);
        let cs = (mu_eff + 2.0) / (nf + mu_eff + 5.0);
        let c1 = 2.0 / ((nf + 1.3).powi(2) + mu_eff);
        let cmu = (1.0 - c1).min(2.0 * (mu_eff - 2.0 + 1.0 / mu_eff) / ((nf + 2.0).powi(2) + mu_eff));
        let damps = 1.0 + 2.0 * (((mu_eff - 1.0) / (nf + 1.0)).sqrt() - 1.0).max(0.0) + cs;
        let chi_n = nf.sqrt() * (1.0 - 1.0 / (4.0 * nf) + 1.0 / (21.0 * nf * nf));
        CmaEs {
            n,
            lambda,
            mu,
            weights,
            mu_eff,
            cc,
            cs,
            c1,
            cmu,
            damps,
            chi_n,
            mean: DVector::from_vec(mean),
            sigma,
            c: DMatrix::identity(n, n),
            pc: DVector::zeros(n),
            ps: DVector::zeros(n),
            b: DMatrix::identity(n, n),
            d: DVector::from_element(n, 1.0),
            generation: 0,
            seed,
        }
    }

    /// Points per generation.
    pub fn lambda(&self) -> usize {
        self.lambda
    }

    /// Points that [`CmaEs::tell`] needs, the best of a generation.
    pub fn mu(&self) -> usize {
        self.mu
    }

    /// The overall step size now.
    pub fn sigma(&self) -> f64 {
        self.sigma
    }

    /// The distribution's mean now.
    pub fn mean(&self) -> &[f64] {
        self.mean.as_slice()
    }

    /// Generations told so far.
    pub fn generation(&self) -> usize {
        self.generation
    }

    /// The points of the current generation (the same on every call until told).
    pub fn ask(&self) -> Vec<Vec<f64>> {
        let mut key = [0u8; 32];
        key[..8].copy_from_slice(&self.seed.to_le_bytes());
        key[8..16].copy_from_slice(&(self.generation as u64).to_le_bytes());
        key[16..20].copy_from_slice(b"cmae");
        let mut rng = ChaCha8Rng::from_seed(key);
        (0..self.lambda)
            .map(|_| {
                let z = DVector::from_fn(self.n, |_, _| StandardNormal.sample(&mut rng));
                let y = &self.b * self.d.component_mul(&z);
                (&self.mean + self.sigma * y).as_slice().to_vec()
            })
            .collect()
    }

    /// Updates the distribution from the generation's `mu` best points, best
    /// first (as evaluated: a caller that repaired a point into its bounds
    /// passes the repaired point).
    pub fn tell(&mut self, best: &[Vec<f64>]) {
        assert!(best.len() >= self.mu, "tell needs the {} best points", self.mu);
        let old = self.mean.clone();
        let steps: Vec<DVector<f64>> =
            best[..self.mu].iter().map(|x| (DVector::from_column_slice(x) - &old) / self.sigma).collect();
        let y_w = steps.iter().zip(&self.weights).fold(DVector::zeros(self.n), |acc, (y, w)| acc + y * *w);
        self.mean = &old + self.sigma * &y_w;
        // C^(-1/2) y_w = B D^-1 B' y_w.
        let inv_sqrt_c_y = &self.b * (self.b.transpose() * &y_w).component_div(&self.d);
        self.ps =
            (1.0 - self.cs) * &self.ps + (self.cs * (2.0 - self.cs) * self.mu_eff).sqrt() * inv_sqrt_c_y;
        let gen1 = (self.generation + 1) as f64;
        let ps_norm = self.ps.norm() / (1.0 - (1.0 - self.cs).powf(2.0 * gen1)).sqrt();
        let hsig = ps_norm / self.chi_n < 1.4 + 2.0 / (self.n as f64 + 1.0);
        let h = if hsig { 1.0 } else { 0.0 };
        self.pc = (1.0 - self.cc) * &self.pc + h * (self.cc * (2.0 - self.cc) * self.mu_eff).sqrt() * &y_w;
        let rank_mu = steps
            .iter()
            .zip(&self.weights)
            .fold(DMatrix::zeros(self.n, self.n), |acc, (y, w)| acc + *w * y * y.transpose());
        let delta = (1.0 - h) * self.cc * (2.0 - self.cc);
        self.c = (1.0 - self.c1 - self.cmu) * &self.c
            + self.c1 * (&self.pc * self.pc.transpose() + delta * &self.c)
            + self.cmu * rank_mu;
        self.sigma *= ((self.cs / self.damps) * (self.ps.norm() / self.chi_n - 1.0)).exp();
        self.decompose();
        self.generation += 1;
    }

    /// C = B D^2 B', symmetrised first; eigenvalues kept positive.
    fn decompose(&mut self) {
        let sym = (&self.c + self.c.transpose()) * 0.5;
        let eigen = SymmetricEigen::new(sym.clone());
        self.c = sym;
        self.b = eigen.eigenvectors;
        self.d = eigen.eigenvalues.map(|v| v.max(1e-300).sqrt());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Minimises `f` from `start` for at most `generations`; the best value found.
    fn minimise(f: impl Fn(&[f64]) -> f64, start: Vec<f64>, sigma: f64, generations: usize) -> f64 {
        let n = start.len();
        let mut es = CmaEs::new(start, sigma, default_population(n), 7);
        let mut best = f64::INFINITY;
        for _ in 0..generations {
            let mut points: Vec<(f64, Vec<f64>)> = es.ask().into_iter().map(|x| (f(&x), x)).collect();
            points.sort_by(|a, b| a.0.total_cmp(&b.0));
            best = best.min(points[0].0);
            let ranked: Vec<Vec<f64>> = points.into_iter().map(|(_, x)| x).collect();
            es.tell(&ranked);
        }
        best
    }

    #[test]
    fn converges_on_the_sphere_in_ten_dimensions() {
        let sphere = |x: &[f64]| x.iter().map(|v| v * v).sum::<f64>();
        let best = minimise(sphere, vec![3.0; 10], 1.0, 400);
        assert!(best < 1e-12, "sphere: {best}");
    }

    #[test]
    fn converges_on_rosenbrock_in_five_dimensions() {
        let rosenbrock = |x: &[f64]| {
            x.windows(2).map(|w| 100.0 * (w[1] - w[0] * w[0]).powi(2) + (1.0 - w[0]).powi(2)).sum::<f64>()
        };
        let best = minimise(rosenbrock, vec![0.0; 5], 0.5, 1500);
        assert!(best < 1e-10, "rosenbrock: {best}");
    }

    #[test]
    fn the_same_seed_and_evaluations_give_the_same_generations() {
        let a = CmaEs::new(vec![0.5, 0.5], 0.2, 6, 3);
        let b = CmaEs::new(vec![0.5, 0.5], 0.2, 6, 3);
        assert_eq!(a.ask(), b.ask());
        assert_eq!(a.ask(), a.ask(), "asking twice gives the same points");
        assert_ne!(a.ask(), CmaEs::new(vec![0.5, 0.5], 0.2, 6, 4).ask());
    }
}
