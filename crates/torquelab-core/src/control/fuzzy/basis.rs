//! Fuzzy basis functions xi(z) of eqs. (2)-(4).
//!
//! Memberships are handled as logarithms and normalised by shifting with the
//! largest one before exponentiating (log-sum-exp). This is exact where the
//! direct formula is representable, and where every membership underflows (an
//! input far outside the sets, e.g. q(0) = 4 rad or qddot ~ 1e6) the nearest
//! sets still carry the weight instead of producing 0 / 0 = NaN. When no rule
//! fires at all (only possible with triangular sets) xi is defined as zero.

use crate::spec::{MembershipSpec, Normalisation, RuleStructure};

/// One membership function, prepared for evaluation.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Membership {
    Gaussian { centre: f64, inv_width: f64 },
    Triangular { left: f64, peak: f64, right: f64 },
}

impl Membership {
    fn from_spec(spec: &MembershipSpec) -> Self {
        match *spec {
            MembershipSpec::Gaussian { centre, width } => {
                Membership::Gaussian { centre, inv_width: 1.0 / width }
            }
            MembershipSpec::Triangular { left, peak, right } => Membership::Triangular { left, peak, right },
        }
    }

    /// ln mu(z); -inf where mu(z) = 0.
    fn ln(&self, z: f64) -> f64 {
        match *self {
            Membership::Gaussian { centre, inv_width } => {
                let u = (z - centre) * inv_width;
                -u * u
            }
            Membership::Triangular { left, peak, right } => {
                let mu = if z <= peak { (z - left) / (peak - left) } else { (right - z) / (right - peak) };
                if mu > 0.0 { mu.ln() } else { f64::NEG_INFINITY }
            }
        }
    }
}

/// Gaussians of one width at evenly spaced centres (the paper's sets). Their
/// memberships follow a recurrence: with u = (z - c0) / w and d = spacing / w,
/// mu_k+1 / mu_k = exp(2 (u - k d) d - d^2), and each ratio is the previous one
/// times exp(-2 d^2). Starting from the largest membership (the nearest centre)
/// this needs two or three exp calls per input instead of one per set, and
/// every factor is at most one, so nothing overflows.
#[derive(Debug, Clone, Copy, PartialEq)]
struct UniformGrid {
    first_centre: f64,
    inv_width: f64,
    /// spacing / width.
    step: f64,
    /// width / spacing.
    inv_step: f64,
    count: usize,
    /// exp(-2 step^2).
    ratio_decay: f64,
}

impl UniformGrid {
    fn detect(sets: &[Membership]) -> Option<Self> {
        let params: Vec<(f64, f64)> = sets
            .iter()
            .map(|m| match *m {
                Membership::Gaussian { centre, inv_width } => Some((centre, inv_width)),
                Membership::Triangular { .. } => None,
            })
            .collect::<Option<_>>()?;
        if params.len() < 2 {
            return None;
        }
        let (c0, inv_width) = params[0];
        let spacing = params[1].0 - c0;
        let uniform = spacing > 0.0
            && params.iter().enumerate().all(|(k, &(c, w))| {
                w == inv_width && (c - (c0 + k as f64 * spacing)).abs() <= 1e-12 * spacing.max(c.abs())
            });
        let step = spacing * inv_width;
        uniform.then_some(Self {
            first_centre: c0,
            inv_width,
            step,
            inv_step: 1.0 / step,
            count: params.len(),
            ratio_decay: (-2.0 * step * step).exp(),
        })
    }

    /// Where `z` falls on the grid: the nearest set, the scaled offset from its centre
    /// (u - k* d), and the first ratios above and below it.
    fn locate(&self, z: f64) -> GridPoint {
        let d = self.step;
        let u = (z - self.first_centre) * self.inv_width;
        // Truncation of x + 0.5 rounds half up for x >= 0; below zero it gives
        // 0, which the clamp would give anyway (and `as` saturates; NaN -> 0).
        let nearest = ((u * self.inv_step + 0.5) as i64).clamp(0, self.count as i64 - 1) as usize;
        let offset = u - nearest as f64 * d;
        let interior = nearest > 0 && nearest + 1 < self.count;
        let up = if nearest + 1 < self.count { (2.0 * offset * d - d * d).exp() } else { 0.0 };
        let down = if interior && 2.0 * d * d < 700.0 {
            self.ratio_decay / up
        } else if nearest > 0 {
            (-2.0 * offset * d - d * d).exp()
        } else {
            0.0
        };
        GridPoint { z_bits: Some(z.to_bits()), moved: true, nearest, offset, up, down }
    }

    /// Writes exp(ln mu_k - top) for every set (`out` holds this grid's sets), from where the
    /// input falls.
    fn fill(&self, point: &GridPoint, top: f64, out: &mut [f64]) {
        let GridPoint { nearest, offset, mut up, mut down, .. } = *point;
        let ln_top = -offset * offset - top;
        let centre = if ln_top == 0.0 { 1.0 } else { ln_top.exp() };
        out[nearest] = centre;
        // out[k] = out[k - 1] up_k above the nearest set, out[k] = out[k + 1] down_k below it.
        let mut previous = centre;
        for o in &mut out[nearest + 1..] {
            previous *= up;
            *o = previous;
            up *= self.ratio_decay;
        }
        previous = centre;
        for o in out[..nearest].iter_mut().rev() {
            previous *= down;
            *o = previous;
            down *= self.ratio_decay;
        }
    }
}

/// One input's place on its grid ([`UniformGrid::locate`]), kept with the input it was found
/// for: an input that has not changed since the last evaluation (the held acceleration through
/// a step's stages) is not located again.
#[derive(Debug, Clone, Copy, PartialEq)]
struct GridPoint {
    /// The input's bits (None before the first evaluation).
    z_bits: Option<u64>,
    /// Whether the last evaluation had to locate the input again (it had moved).
    moved: bool,
    nearest: usize,
    offset: f64,
    /// mu_nearest+1 / mu_nearest (0 at the top set).
    up: f64,
    /// mu_nearest-1 / mu_nearest (0 at the bottom set).
    down: f64,
}

impl GridPoint {
    const NONE: GridPoint =
        GridPoint { z_bits: None, moved: true, nearest: 0, offset: 0.0, up: 0.0, down: 0.0 };
}

/// The basis of one fuzzy system: membership sets per input, a rule structure
/// and a normalisation.
#[derive(Debug, Clone)]
pub struct FuzzyBasis {
    sets: Vec<Vec<Membership>>,
    rules: RuleStructure,
    normalisation: Normalisation,
    size: usize,
    total_sets: usize,
    /// Every input's grid, when the fast path of [`UniformGrid`] applies.
    grids: Option<Vec<UniformGrid>>,
}

/// Scratch space of [`FuzzyBasis::evaluate`], with its result.
#[derive(Debug, Clone)]
pub struct BasisWorkspace {
    /// xi(z) of the last evaluation.
    xi: Vec<f64>,
    ln_mu: Vec<f64>,
    /// Per input: where it falls on its grid (uniform grids).
    points: Vec<GridPoint>,
}

impl FuzzyBasis {
    /// A basis from per-input membership sets.
    pub fn new(sets: &[&[MembershipSpec]], rules: RuleStructure, normalisation: Normalisation) -> Self {
        let sets: Vec<Vec<Membership>> =
            sets.iter().map(|s| s.iter().map(Membership::from_spec).collect()).collect();
        let total_sets = sets.iter().map(Vec::len).sum();
        let size = match rules {
            RuleStructure::SingleAntecedent => total_sets,
            RuleStructure::ProductGrid => sets.iter().map(Vec::len).product(),
        };
        let fast = rules == RuleStructure::SingleAntecedent && normalisation != Normalisation::None;
        let grids = if fast { sets.iter().map(|s| UniformGrid::detect(s)).collect() } else { None };
        Self { sets, rules, normalisation, size, total_sets, grids }
    }

    /// The same basis evaluated set by set, without the uniform-grid recurrence
    /// (the reference the fast path is tested against).
    pub fn without_fast_path(mut self) -> Self {
        self.grids = None;
        self
    }

    /// Number of basis functions N (rules).
    pub fn size(&self) -> usize {
        self.size
    }

    /// Number of inputs.
    pub fn input_count(&self) -> usize {
        self.sets.len()
    }

    /// Scratch space sized for this basis.
    pub fn workspace(&self) -> BasisWorkspace {
        BasisWorkspace {
            xi: vec![0.0; self.size],
            ln_mu: vec![0.0; self.total_sets],
            points: vec![GridPoint::NONE; self.sets.len()],
        }
    }

    /// Evaluates xi(z) (length N) into the workspace and returns it. Finite for every finite z.
    pub fn evaluate<'w>(&self, z: &[f64], ws: &'w mut BasisWorkspace) -> &'w [f64] {
        if let Some(grids) = &self.grids {
            self.evaluate_grids(grids, z, &mut ws.points, &mut ws.xi);
        } else {
            self.evaluate_sets(z, &mut ws.ln_mu, &mut ws.xi);
        }
        &ws.xi
    }

    fn evaluate_sets(&self, z: &[f64], ln_mu: &mut [f64], xi: &mut [f64]) {
        let mut k = 0;
        for (sets, &zi) in self.sets.iter().zip(z) {
            for m in sets {
                ln_mu[k] = m.ln(zi);
                k += 1;
            }
        }
        match self.rules {
            RuleStructure::SingleAntecedent => self.single_antecedent(ln_mu, xi),
            RuleStructure::ProductGrid => self.product_grid(ln_mu, xi),
        }
    }

    /// The uniform-grid path. `xi` holds the last evaluation's result: under per-input
    /// normalisation an input's sets depend on that input alone, so an input that has not
    /// moved keeps its values from then.
    fn evaluate_grids(&self, grids: &[UniformGrid], z: &[f64], points: &mut [GridPoint], xi: &mut [f64]) {
        let global = self.normalisation == Normalisation::Global;
        let mut top = f64::NEG_INFINITY;
        for ((g, &zi), point) in grids.iter().zip(z).zip(points.iter_mut()) {
            point.moved = point.z_bits != Some(zi.to_bits());
            if point.moved {
                *point = g.locate(zi);
            }
            top = top.max(-point.offset * point.offset);
        }
        let mut start = 0;
        for (g, point) in grids.iter().zip(points.iter()) {
            let chunk = &mut xi[start..start + g.count];
            start += g.count;
            if global {
                g.fill(point, top, chunk);
            } else if point.moved {
                g.fill(point, -point.offset * point.offset, chunk);
                scale_to_unit_sum(chunk);
            }
        }
        if global {
            scale_to_unit_sum(xi);
        }
    }

    fn single_antecedent(&self, ln_mu: &[f64], xi: &mut [f64]) {
        match self.normalisation {
            Normalisation::Global => normalise_exp(ln_mu, xi),
            Normalisation::PerInput => {
                let mut start = 0;
                for sets in &self.sets {
                    let end = start + sets.len();
                    normalise_exp(&ln_mu[start..end], &mut xi[start..end]);
                    start = end;
                }
            }
            Normalisation::None => {
                for (x, &l) in xi.iter_mut().zip(ln_mu) {
                    *x = l.exp();
                }
            }
        }
    }

    /// Product inference over every combination of one set per input; rule
    /// index is row-major in the inputs (the last input varies fastest).
    fn product_grid(&self, ln_mu: &mut [f64], xi: &mut [f64]) {
        if self.normalisation != Normalisation::None {
            // Normalising each input's memberships makes the products sum to one,
            // which is eq. (4)'s global normalisation for a full grid.
            let mut start = 0;
            for sets in &self.sets {
                let end = start + sets.len();
                let chunk = &mut ln_mu[start..end];
                let lse = log_sum_exp(chunk);
                for l in chunk.iter_mut() {
                    *l = if lse.is_finite() { *l - lse } else { f64::NEG_INFINITY };
                }
                start = end;
            }
        }
        xi[0] = 0.0;
        let mut len = 1;
        let mut start = 0;
        for sets in &self.sets {
            let k = sets.len();
            for r in (0..len).rev() {
                let base = xi[r];
                for s in (0..k).rev() {
                    xi[r * k + s] = base + ln_mu[start + s];
                }
            }
            len *= k;
            start += k;
        }
        for x in xi.iter_mut() {
            *x = x.exp();
        }
    }
}

/// xi_j = exp(l_j - L) / sum_k exp(l_k - L), L = max l; all zero when every l is -inf.
fn normalise_exp(ln_mu: &[f64], xi: &mut [f64]) {
    let top = ln_mu.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if top == f64::NEG_INFINITY {
        xi.fill(0.0);
        return;
    }
    let mut sum = 0.0;
    for (x, &l) in xi.iter_mut().zip(ln_mu) {
        let d = l - top;
        // Below e^-60 a term is under 1e-26 of the largest: flushed to zero
        // without calling exp (it cannot change the sum in double precision).
        *x = if d > -60.0 { d.exp() } else { 0.0 };
        sum += *x;
    }
    // sum >= 1 because the largest term is exp(0).
    let inv = 1.0 / sum;
    for x in xi.iter_mut() {
        *x *= inv;
    }
}

/// Divides by the sum, which the callers guarantee is at least one.
fn scale_to_unit_sum(xi: &mut [f64]) {
    let inv = 1.0 / xi.iter().sum::<f64>();
    for x in xi.iter_mut() {
        *x *= inv;
    }
}

fn log_sum_exp(ln_mu: &[f64]) -> f64 {
    let top = ln_mu.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if top == f64::NEG_INFINITY {
        return top;
    }
    top + ln_mu.iter().map(|l| (l - top).exp()).sum::<f64>().ln()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spec::paper_membership_sets;

    fn paper_basis(rules: RuleStructure, normalisation: Normalisation) -> FuzzyBasis {
        let sets = paper_membership_sets();
        let per: Vec<&[MembershipSpec]> = (0..6).map(|_| sets.as_slice()).collect();
        FuzzyBasis::new(&per, rules, normalisation)
    }

    fn eval(b: &FuzzyBasis, z: &[f64]) -> Vec<f64> {
        let mut ws = b.workspace();
        ws.xi.fill(f64::NAN);
        b.evaluate(z, &mut ws).to_vec()
    }

    const INPUTS: [[f64; 6]; 4] = [
        [0.0, 0.3, -0.7, 1.2, 2.0, -2.5],
        [4.0, 4.0, -3.0, 0.0, 0.1, 0.2],
        [1e6, -1e6, 1e6, -1e6, 1e6, -1e6],
        [30.0, -45.0, 12.0, 80.0, -9.0, 200.0],
    ];

    #[test]
    fn the_uniform_grid_recurrence_equals_the_set_by_set_evaluation() {
        let mut rng_state = 12345u64;
        let mut next = || {
            rng_state = rng_state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (rng_state >> 11) as f64 / (1u64 << 53) as f64
        };
        // The paper's five sets and seven sets at another spacing and width.
        let seven: Vec<MembershipSpec> =
            (0..7).map(|k| MembershipSpec::Gaussian { centre: -2.4 + 0.8 * k as f64, width: 0.6 }).collect();
        let seven_inputs: Vec<&[MembershipSpec]> = (0..6).map(|_| seven.as_slice()).collect();
        let bases = [Normalisation::Global, Normalisation::PerInput].into_iter().flat_map(|norm| {
            [
                (norm, paper_basis(RuleStructure::SingleAntecedent, norm)),
                (norm, FuzzyBasis::new(&seven_inputs, RuleStructure::SingleAntecedent, norm)),
            ]
        });
        for (norm, fast) in bases {
            assert!(fast.grids.is_some(), "evenly spaced sets of one width are a uniform grid");
            let slow = fast.clone().without_fast_path();
            let mut inputs: Vec<[f64; 6]> = INPUTS.to_vec();
            for _ in 0..500 {
                inputs.push([0; 6].map(|_| 12.0 * next() - 6.0));
            }
            for z in inputs {
                let (a, b) = (eval(&fast, &z), eval(&slow, &z));
                for (x, y) in a.iter().zip(&b) {
                    // the set-by-set path flushes terms below e^-60 of the largest to zero
                    assert!((x - y).abs() <= 1e-13 * y + 1e-25, "{norm:?} {z:?}: {x} vs {y}");
                }
            }
        }
    }

    #[test]
    fn a_reused_workspace_gives_what_a_fresh_one_gives_when_some_inputs_stay_put() {
        // The grid path keeps each input's place, and under per-input normalisation its
        // values, while the input does not move: a sequence of evaluations in one workspace,
        // where each step moves some inputs and holds the rest, must give exactly what a fresh
        // workspace gives at every step.
        for norm in [Normalisation::Global, Normalisation::PerInput] {
            let b = paper_basis(RuleStructure::SingleAntecedent, norm);
            let mut ws = b.workspace();
            let mut z = INPUTS[0];
            for step in 0..200 {
                for (i, zi) in z.iter_mut().enumerate() {
                    if (step + i) % 3 == 0 {
                        *zi = ((step * 7 + i * 13) % 97) as f64 / 8.0 - 6.0;
                    }
                }
                let reused = b.evaluate(&z, &mut ws).to_vec();
                assert_eq!(reused, eval(&b, &z), "{norm:?} at step {step}, z = {z:?}");
            }
        }
    }

    #[test]
    fn global_normalisation_sums_to_one_even_when_everything_underflows() {
        let b = paper_basis(RuleStructure::SingleAntecedent, Normalisation::Global);
        assert_eq!(b.size(), 30);
        for z in INPUTS {
            let xi = eval(&b, &z);
            assert!(xi.iter().all(|v| v.is_finite() && *v >= 0.0), "{z:?}: {xi:?}");
            assert!((xi.iter().sum::<f64>() - 1.0).abs() < 1e-12, "{z:?}");
        }
    }

    #[test]
    fn global_normalisation_is_eq_4_where_it_is_representable() {
        let b = paper_basis(RuleStructure::SingleAntecedent, Normalisation::Global);
        let z = INPUTS[0];
        let mu: Vec<f64> = z
            .iter()
            .flat_map(|&zi| [-2.0, -1.0, 0.0, 1.0, 2.0].map(|c: f64| (-((zi - c) / 0.5f64).powi(2)).exp()))
            .collect();
        let total: f64 = mu.iter().sum();
        for (a, m) in eval(&b, &z).iter().zip(&mu) {
            assert!((a - m / total).abs() < 1e-14);
        }
    }

    #[test]
    fn per_input_normalisation_sums_to_one_per_input() {
        let b = paper_basis(RuleStructure::SingleAntecedent, Normalisation::PerInput);
        for z in INPUTS {
            let xi = eval(&b, &z);
            for chunk in xi.chunks(5) {
                assert!((chunk.iter().sum::<f64>() - 1.0).abs() < 1e-12, "{z:?}");
            }
            assert!((xi.iter().sum::<f64>() - 6.0).abs() < 1e-12);
        }
    }

    #[test]
    fn no_normalisation_gives_raw_memberships_and_underflows_to_zero() {
        let b = paper_basis(RuleStructure::SingleAntecedent, Normalisation::None);
        let xi = eval(&b, &[0.0, 1.0, -1.0, 2.0, -2.0, 0.5]);
        assert_eq!(xi[2], 1.0); // input 0 at centre 0
        assert!((xi[1] - (-4.0f64).exp()).abs() < 1e-15);
        let far = eval(&b, &INPUTS[2]);
        assert!(far.iter().all(|v| *v == 0.0));
    }

    #[test]
    fn product_grid_sums_to_one_and_handles_underflow() {
        let sets = paper_membership_sets();
        let per: Vec<&[MembershipSpec]> = (0..3).map(|_| sets.as_slice()).collect();
        let b = FuzzyBasis::new(&per, RuleStructure::ProductGrid, Normalisation::Global);
        assert_eq!(b.size(), 125);
        for z in [[0.1, -0.4, 1.7], [1e6, -1e6, 3.0]] {
            let xi = eval(&b, &z);
            assert!(xi.iter().all(|v| v.is_finite()));
            assert!((xi.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        }
        // Rule (k0, k1, k2) = (2, 2, 2) fires mu(0)^3 / norm at z = 0; the grid is row-major.
        let raw = FuzzyBasis::new(&per, RuleStructure::ProductGrid, Normalisation::None);
        let xi = eval(&raw, &[0.0, 0.0, 1.0]);
        assert!((xi[2 * 25 + 2 * 5 + 3] - 1.0).abs() < 1e-15);
    }

    #[test]
    fn triangular_sets_with_no_rule_firing_give_zero_not_nan() {
        let sets = vec![
            MembershipSpec::Triangular { left: -1.0, peak: 0.0, right: 1.0 },
            MembershipSpec::Triangular { left: 0.0, peak: 1.0, right: 2.0 },
        ];
        let per: Vec<&[MembershipSpec]> = vec![sets.as_slice(), sets.as_slice()];
        for norm in [Normalisation::Global, Normalisation::PerInput, Normalisation::None] {
            for rules in [RuleStructure::SingleAntecedent, RuleStructure::ProductGrid] {
                let b = FuzzyBasis::new(&per, rules, norm);
                let xi = eval(&b, &[10.0, -10.0]);
                assert!(xi.iter().all(|v| *v == 0.0), "{norm:?} {rules:?}: {xi:?}");
                let xi = eval(&b, &[0.5, 0.25]);
                assert!(xi.iter().all(|v| v.is_finite()));
            }
        }
    }
}
