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
            MembershipSpec::Gaussian { centre, width } => Membership::Gaussian {
                centre,
                inv_width: 1.0 / width,
            },
            MembershipSpec::Triangular { left, peak, right } => {
                Membership::Triangular { left, peak, right }
            }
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
                let mu = if z <= peak {
                    (z - left) / (peak - left)
                } else {
                    (right - z) / (right - peak)
                };
                if mu > 0.0 { mu.ln() } else { f64::NEG_INFINITY }
            }
        }
    }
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
}

/// Scratch space of [`FuzzyBasis::evaluate`].
#[derive(Debug, Clone)]
pub struct BasisWorkspace {
    ln_mu: Vec<f64>,
}

impl FuzzyBasis {
    /// A basis from per-input membership sets.
    pub fn new(
        sets: &[&[MembershipSpec]],
        rules: RuleStructure,
        normalisation: Normalisation,
    ) -> Self {
        let sets: Vec<Vec<Membership>> = sets
            .iter()
            .map(|s| s.iter().map(Membership::from_spec).collect())
            .collect();
        let total_sets = sets.iter().map(Vec::len).sum();
        let size = match rules {
            RuleStructure::SingleAntecedent => total_sets,
            RuleStructure::ProductGrid => sets.iter().map(Vec::len).product(),
        };
        Self {
            sets,
            rules,
            normalisation,
            size,
            total_sets,
        }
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
            ln_mu: vec![0.0; self.total_sets],
        }
    }

    /// Writes xi(z) (length N) into `xi`. Finite for every finite z.
    pub fn evaluate(&self, z: &[f64], ws: &mut BasisWorkspace, xi: &mut [f64]) {
        let mut k = 0;
        for (sets, &zi) in self.sets.iter().zip(z) {
            for m in sets {
                ws.ln_mu[k] = m.ln(zi);
                k += 1;
            }
        }
        match self.rules {
            RuleStructure::SingleAntecedent => self.single_antecedent(&ws.ln_mu, xi),
            RuleStructure::ProductGrid => self.product_grid(&mut ws.ln_mu, xi),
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
                    *l = if lse.is_finite() {
                        *l - lse
                    } else {
                        f64::NEG_INFINITY
                    };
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
        *x = (l - top).exp();
        sum += *x;
    }
    // sum >= 1 because the largest term is exp(0).
    for x in xi.iter_mut() {
        *x /= sum;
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
        let mut xi = vec![f64::NAN; b.size()];
        b.evaluate(z, &mut ws, &mut xi);
        xi
    }

    const INPUTS: [[f64; 6]; 4] = [
        [0.0, 0.3, -0.7, 1.2, 2.0, -2.5],
        [4.0, 4.0, -3.0, 0.0, 0.1, 0.2],
        [1e6, -1e6, 1e6, -1e6, 1e6, -1e6],
        [30.0, -45.0, 12.0, 80.0, -9.0, 200.0],
    ];

    #[test]
    fn global_normalisation_sums_to_one_even_when_everything_underflows() {
        let b = paper_basis(RuleStructure::SingleAntecedent, Normalisation::Global);
        assert_eq!(b.size(), 30);
        for z in INPUTS {
            let xi = eval(&b, &z);
            assert!(
                xi.iter().all(|v| v.is_finite() && *v >= 0.0),
                "{z:?}: {xi:?}"
            );
            assert!((xi.iter().sum::<f64>() - 1.0).abs() < 1e-12, "{z:?}");
        }
    }

    #[test]
    fn global_normalisation_is_eq_4_where_it_is_representable() {
        let b = paper_basis(RuleStructure::SingleAntecedent, Normalisation::Global);
        let z = INPUTS[0];
        let mu: Vec<f64> = z
            .iter()
            .flat_map(|&zi| {
                [-2.0, -1.0, 0.0, 1.0, 2.0].map(|c: f64| (-((zi - c) / 0.5f64).powi(2)).exp())
            })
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
            MembershipSpec::Triangular {
                left: -1.0,
                peak: 0.0,
                right: 1.0,
            },
            MembershipSpec::Triangular {
                left: 0.0,
                peak: 1.0,
                right: 2.0,
            },
        ];
        let per: Vec<&[MembershipSpec]> = vec![sets.as_slice(), sets.as_slice()];
        for norm in [
            Normalisation::Global,
            Normalisation::PerInput,
            Normalisation::None,
        ] {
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
