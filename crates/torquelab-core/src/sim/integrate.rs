//! One step of each integration scheme, on preallocated stage buffers.
//! Every function receives k1 = f(t, x) already evaluated by the caller.

use super::system::System;

/// Stage buffers for every scheme (allocated once per run).
#[derive(Debug, Clone)]
pub struct Stages {
    /// f(t, x), filled by the caller before each step.
    pub k1: Vec<f64>,
    k: [Vec<f64>; 6],
    tmp: Vec<f64>,
    /// The 5th-order solution of the last Dormand-Prince attempt.
    pub x_new: Vec<f64>,
}

impl Stages {
    /// Buffers for a state of length `len`.
    pub fn new(len: usize) -> Self {
        let v = || vec![0.0; len];
        Self { k1: v(), k: [v(), v(), v(), v(), v(), v()], tmp: v(), x_new: v() }
    }
}

/// tmp = x + h sum_i a_i k_i, the first nonzero term fused with the copy of x. Compiled a second
/// time with AVX, chosen at run time where the processor has it: four values to a register
/// instead of two, and the same sums (a multiply and an add each, never fused).
#[multiversion::multiversion(targets("x86_64+avx"))]
fn combine(tmp: &mut [f64], x: &[f64], h: f64, terms: &[(f64, &[f64])]) {
    let mut nonzero = terms.iter().filter(|(a, _)| *a != 0.0);
    match nonzero.next() {
        Some((a, k)) => {
            let ha = h * a;
            for ((t, xi), ki) in tmp.iter_mut().zip(x).zip(k.iter()) {
                *t = xi + ha * ki;
            }
        }
        None => tmp.copy_from_slice(x),
    }
    for (a, k) in nonzero {
        let ha = h * a;
        for (t, ki) in tmp.iter_mut().zip(k.iter()) {
            *t += ha * ki;
        }
    }
}

/// Classical RK4. Returns false when a stage could not be evaluated.
pub fn rk4(sys: &mut System, t: f64, h: f64, x: &mut [f64], st: &mut Stages) -> bool {
    let [k2, k3, k4, ..] = &mut st.k;
    combine(&mut st.tmp, x, h, &[(0.5, &st.k1)]);
    let mut ok = sys.derivative(t + 0.5 * h, &st.tmp, k2);
    combine(&mut st.tmp, x, h, &[(0.5, k2)]);
    ok &= sys.derivative(t + 0.5 * h, &st.tmp, k3);
    combine(&mut st.tmp, x, h, &[(1.0, k3)]);
    ok &= sys.derivative(t + h, &st.tmp, k4);
    rk4_update(x, h, &st.k1, k2, k3, k4);
    ok
}

/// x += h / 6 (k1 + 2 (k2 + k3) + k4), with AVX where there is (see [`combine`]).
#[multiversion::multiversion(targets("x86_64+avx"))]
fn rk4_update(x: &mut [f64], h: f64, k1: &[f64], k2: &[f64], k3: &[f64], k4: &[f64]) {
    for i in 0..x.len() {
        x[i] += h / 6.0 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i]);
    }
}

/// Explicit Euler.
pub fn euler(x: &mut [f64], h: f64, st: &Stages) {
    for (xi, ki) in x.iter_mut().zip(&st.k1) {
        *xi += h * ki;
    }
}

/// Semi-implicit Euler: qdot first, then q with the new qdot; the controller
/// state by explicit Euler.
pub fn semi_implicit_euler(x: &mut [f64], h: f64, n: usize, st: &Stages) {
    for i in n..x.len() {
        x[i] += h * st.k1[i];
    }
    for i in 0..n {
        x[i] += h * x[n + i];
    }
}

const C: [f64; 6] = [1.0 / 5.0, 3.0 / 10.0, 4.0 / 5.0, 8.0 / 9.0, 1.0, 1.0];
const A: [[f64; 6]; 6] = [
    [1.0 / 5.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    [3.0 / 40.0, 9.0 / 40.0, 0.0, 0.0, 0.0, 0.0],
    [44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0, 0.0, 0.0, 0.0],
    [19372.0 / 6561.0, -25360.0 / 2187.0, 64448.0 / 6561.0, -212.0 / 729.0, 0.0, 0.0],
    [9017.0 / 3168.0, -355.0 / 33.0, 46732.0 / 5247.0, 49.0 / 176.0, -5103.0 / 18656.0, 0.0],
    [35.0 / 384.0, 0.0, 500.0 / 1113.0, 125.0 / 192.0, -2187.0 / 6784.0, 11.0 / 84.0],
];
/// 5th-order weights minus the embedded 4th-order weights, stages 1..7.
const E: [f64; 7] = [
    35.0 / 384.0 - 5179.0 / 57600.0,
    0.0,
    500.0 / 1113.0 - 7571.0 / 16695.0,
    125.0 / 192.0 - 393.0 / 640.0,
    -2187.0 / 6784.0 + 92097.0 / 339200.0,
    11.0 / 84.0 - 187.0 / 2100.0,
    -1.0 / 40.0,
];

/// One Dormand-Prince 5(4) attempt from (t, x) with step h. Leaves the
/// 5th-order solution in `st.x_new` and returns the scaled error norm
/// (accept when <= 1), or None when a stage could not be evaluated.
pub fn dormand_prince(
    sys: &mut System,
    t: f64,
    h: f64,
    x: &[f64],
    st: &mut Stages,
    rtol: f64,
    atol: f64,
) -> Option<f64> {
    let mut ok = true;
    for s in 0..6 {
        let (done, rest) = st.k.split_at_mut(s);
        let mut terms: [(f64, &[f64]); 6] = [(0.0, &[]); 6];
        terms[0] = (A[s][0], &st.k1);
        for (j, k) in done.iter().enumerate() {
            terms[j + 1] = (A[s][j + 1], k);
        }
        combine(&mut st.tmp, x, h, &terms[..s + 1]);
        if s == 5 {
            st.x_new.copy_from_slice(&st.tmp);
        }
        ok &= sys.derivative(t + C[s] * h, &st.tmp, &mut rest[0]);
    }
    if !ok {
        return None;
    }
    let scaled_square = |i: usize| {
        let mut err = E[0] * st.k1[i];
        for s in 0..6 {
            err += E[s + 1] * st.k[s][i];
        }
        let scale = atol + rtol * x[i].abs().max(st.x_new[i].abs());
        (h * err / scale).powi(2)
    };
    let sum: f64 = match sys.sum_order() {
        Some(order) => order.iter().map(|&i| scaled_square(i)).sum(),
        None => (0..x.len()).map(scaled_square).sum(),
    };
    let norm = (sum / x.len() as f64).sqrt();
    norm.is_finite().then_some(norm)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(len: usize, seed: u64) -> Vec<f64> {
        (0..len).map(|i| ((i as u64 * 2654435761 + seed) % 1000) as f64 / 7.0 - 70.0).collect()
    }

    /// The versions chosen at run time (AVX where the processor has it) give what the plain
    /// loops give, bit for bit: the same products and sums, four to a register or one at a time.
    #[test]
    fn the_stage_sums_chosen_at_run_time_are_the_plain_loops_bit_for_bit() {
        for len in [1, 3, 4, 64, 551] {
            let (x, k1, k2, k3, k4) =
                (values(len, 1), values(len, 2), values(len, 3), values(len, 4), values(len, 5));
            let h = 1e-3;
            let mut ours = x.clone();
            rk4_update(&mut ours, h, &k1, &k2, &k3, &k4);
            let plain: Vec<f64> =
                (0..len).map(|i| x[i] + h / 6.0 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i])).collect();
            assert_eq!(
                ours.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                plain.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
            );
            let mut tmp = vec![0.0; len];
            combine(&mut tmp, &x, h, &[(0.0, &k1), (0.5, &k2), (-0.25, &k3)]);
            let plain: Vec<f64> = (0..len).map(|i| (x[i] + h * 0.5 * k2[i]) + h * -0.25 * k3[i]).collect();
            assert_eq!(
                tmp.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                plain.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
            );
        }
    }
}
