//! Condensing of the MPC of SPEC §5: everything the QP needs, as plain loops over row-major
//! slices written into caller buffers (no allocation).
//!
//! With ĝ_{t+1} = Â ĝ_t + B̂ ū_t the predictions are
//! y_t = Ĉ ĝ_t = f_t + Σ_{j<t} M_{t−1−j} ū_j, with the free response f_t = Φ_t ĝ_0 = Ĉ Â^t ĝ_0
//! and the Markov blocks M_k = Ĉ Â^k B̂ (n×m), so y_t = f_t + S_t U.
//!
//! Cost (×2, Clarabel minimizes ½UᵀPU + qᵀU):
//! P = 2 Σ_{t=1}^{H−1} S_tᵀ Q S_t + 2 D_R  [+ 2 e_w S_Hᵀ Q S_H in the soft problem]
//! q = 2 Σ_{t=1}^{H−1} S_tᵀ Q (f_t − r̄)    [+ 2 e_w S_Hᵀ Q (f_H − r̄)]  [− 2 R ū_prev on ū_0]
//! where D_R is the block-tridiagonal matrix of Σ_{t=1}^{H−1} ‖ū_t − ū_{t−1}‖²_R
//! [+ ‖ū_0 − ū_prev‖²_R].
//!
//! Why Φ_t is never formed: Φ_t ĝ_0 is evaluated as Ĉ(Â^t ĝ_0) by propagating ĝ (H·h² per
//! solve), and the Markov blocks by propagating the m columns of B̂ (H·h²·m per model),
//! instead of the H·n·h² of forming Ĉ Â^t; n > m + 1 on every system.

pub use crate::dims::Dims;

/// Markov blocks M_k = Ĉ Â^k B̂ for k = 0..H−1 into `markov` (H·n·m, block k row-major n×m)
/// and, with `g0`, the free-response errors e_t = ĈÂ^tĝ_0 − r̄ (t = 1..H) into `err`, from
/// one pass over Â per step of the horizon for all m + 1 vectors (`propagate`). `w0`, `w1`
/// are scratch of length h·(m+1); the vectors are stored one after another (B̂'s columns,
/// then ĝ) so that every product is a contiguous dot product.
pub fn markov_and_free(
    dims: Dims,
    a: &[f64],
    b: &[f64],
    c: &[f64],
    free: Option<(&[f64], &[f64], &mut [f64])>,
    w0: &mut [f64],
    w1: &mut [f64],
    y: &mut [f64],
    markov: &mut [f64],
) {
    let Dims { n, m, h, horizon } = dims;
    for j in 0..m {
        for l in 0..h {
            w0[j * h + l] = b[l * m + j];
        }
    }
    let k = if let Some((g0, _, _)) = &free {
        w0[m * h..(m + 1) * h].copy_from_slice(g0);
        m + 1
    } else {
        m
    };
    let (mut cur, mut next) = (w0, w1);
    let (r_err, mut err) = match free {
        Some((_, r, err)) => (Some(r), Some(err)),
        None => (None, None),
    };
    // Block 0 = Ĉ B̂; then per step one pass over Â for every vector and one pass over Ĉ
    // (`linalg::matvec`, y[j·n + i] = (Ĉ v_j)_i) for the next block and the free error.
    crate::linalg::matvec(c, n, h, &cur[..m * h], &mut y[..m * n]);
    for i in 0..n {
        for j in 0..m {
            markov[i * m + j] = y[j * n + i];
        }
    }
    for t in 0..horizon {
        // ĝ_{t+1} = Â ĝ_t (free response) always; B̂'s columns only while blocks remain.
        let lo = if t + 1 < horizon { 0 } else { m };
        if lo < k {
            propagate(a, h, &cur[lo * h..k * h], &mut next[lo * h..k * h]);
            std::mem::swap(&mut cur, &mut next);
            crate::linalg::matvec(c, n, h, &cur[lo * h..k * h], &mut y[lo * n..k * n]);
        }
        if t + 1 < horizon {
            let mk = &mut markov[(t + 1) * n * m..(t + 2) * n * m];
            for i in 0..n {
                for j in 0..m {
                    mk[i * m + j] = y[j * n + i];
                }
            }
        }
        if let (Some(r), Some(err)) = (r_err, err.as_deref_mut()) {
            for i in 0..n {
                err[t * n + i] = y[m * n + i] - r[i];
            }
        }
    }
}

/// Markov blocks alone (see `markov_and_free`).
pub fn markov_blocks(dims: Dims, a: &[f64], b: &[f64], c: &[f64], w0: &mut [f64], w1: &mut [f64], markov: &mut [f64]) {
    let Dims { n, m, .. } = dims;
    let mut y = vec![0.0; n * (m + 1)]; // allocates: tests and one-off use only
    markov_and_free(dims, a, b, c, None, w0, w1, &mut y, markov)
}

/// Dense Hessians (nu×nu row-major, nu = m·H, exactly symmetric by construction):
/// `p_hard` = 2 Σ_{t=1}^{H−1} S_tᵀQS_t + 2 D_R, `p_term` = 2 S_HᵀQS_H.
///
/// Block (i, j), i ≤ j, lag d = j − i: Σ_{k=0}^{H−2−j} T_d(k) with T_d(k) = M_{k+d}ᵀ Q M_k,
/// and the terminal block is T_d(H−1−j). Walking j down from H−1 for each lag, the hard
/// block is the running sum of the T_d(k) already seen — each T_d(k) is formed once
/// (O(H²·n·m²) instead of O(H³·n·m²)), added in the same order as the direct sum.
pub fn hessians(dims: Dims, markov: &[f64], q: &[f64], r: &[f64], first_move: bool, p_hard: &mut [f64], p_term: &mut [f64]) {
    let Dims { n, m, horizon, .. } = dims;
    let nu = m * horizon;
    let blk = |k: usize| &markov[k * n * m..(k + 1) * n * m];
    // (M_aᵀ Q M_b)[p][s]
    let mqm = |a: usize, b: usize, p: usize, s: usize| -> f64 {
        let (ma, mb) = (blk(a), blk(b));
        (0..n).map(|c| ma[c * m + p] * q[c] * mb[c * m + s]).sum()
    };
    for d in 0..horizon {
        for p in 0..m {
            for s in 0..m {
                let mut acc = 0.0;
                for j in (d..horizon).rev() {
                    let (i, kt) = (j - d, horizon - 1 - j);
                    let term = mqm(kt + d, kt, p, s);
                    let (row, col) = (i * m + p, j * m + s);
                    p_hard[row * nu + col] = 2.0 * acc;
                    p_hard[col * nu + row] = 2.0 * acc;
                    p_term[row * nu + col] = 2.0 * term;
                    p_term[col * nu + row] = 2.0 * term;
                    acc += term;
                }
            }
        }
    }
    for t in 0..horizon {
        let count = (t > 0) as usize + (t + 1 < horizon) as usize + (t == 0 && first_move) as usize;
        for p in 0..m {
            let d = t * m + p;
            p_hard[d * nu + d] += 2.0 * r[p] * count as f64;
            if t > 0 {
                let o = (t - 1) * m + p;
                p_hard[d * nu + o] -= 2.0 * r[p];
                p_hard[o * nu + d] -= 2.0 * r[p];
            }
        }
    }
}

/// Free-response errors e_t = Ĉ Â^t ĝ_0 − r̄ for t = 1..H into `err` (row t−1, n each).
#[allow(clippy::too_many_arguments)]
pub fn free_errors(dims: Dims, a: &[f64], c: &[f64], g0: &[f64], r: &[f64], g_cur: &mut [f64], g_next: &mut [f64], err: &mut [f64]) {
    let Dims { n, h, horizon, .. } = dims;
    g_cur.copy_from_slice(g0);
    let (mut cur, mut next) = (g_cur, g_next);
    for t in 1..=horizon {
        propagate(a, h, cur, next);
        std::mem::swap(&mut cur, &mut next);
        for i in 0..n {
            err[(t - 1) * n + i] = dot(&c[i * h..(i + 1) * h], cur) - r[i];
        }
    }
}

/// Linear terms: `q_hard` = 2 Σ_{t=1}^{H−1} S_tᵀQe_t [− 2Rū_prev on ū_0] and
/// `q_term` = 2 S_HᵀQe_H.
#[allow(clippy::too_many_arguments)]
pub fn gradients(
    dims: Dims,
    markov: &[f64],
    q: &[f64],
    r: &[f64],
    err: &[f64],
    u_prev: Option<&[f64]>,
    q_hard: &mut [f64],
    q_term: &mut [f64],
) {
    let Dims { n, m, horizon, .. } = dims;
    let blk = |k: usize| &markov[k * n * m..(k + 1) * n * m];
    // (M_kᵀ Q e)[p]
    let mqe = |k: usize, t: usize, p: usize| -> f64 {
        let (mk, e) = (blk(k), &err[(t - 1) * n..t * n]);
        (0..n).map(|c| mk[c * m + p] * q[c] * e[c]).sum()
    };
    for j in 0..horizon {
        for p in 0..m {
            let mut acc = 0.0;
            for t in (j + 1)..horizon {
                acc += mqe(t - 1 - j, t, p);
            }
            q_hard[j * m + p] = 2.0 * acc;
            q_term[j * m + p] = 2.0 * mqe(horizon - 1 - j, horizon, p);
        }
    }
    if let Some(up) = u_prev {
        for p in 0..m {
            q_hard[p] -= 2.0 * r[p] * up[p];
        }
    }
}

/// out_j = Â v_j for the K = len/h vectors stored one after another in `vin` (Â h×h
/// row-major): one pass over Â for every vector (`linalg::matvec`).
pub fn propagate(a: &[f64], h: usize, vin: &[f64], out: &mut [f64]) {
    crate::linalg::matvec(a, h, h, vin, out)
}

pub use crate::linalg::dot;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn propagate_matches_naive() {
        // Every vector count 1..=6 and sizes with and without a tail of h % 8, h % 4.
        let shapes: Vec<(usize, usize)> = [1usize, 3, 4, 7, 8, 13, 16, 37, 128].iter().map(|&h| (h, h)).collect();
        crate::linalg::tests::check_against_naive(&shapes, |a, h, _, v, out| propagate(a, h, v, out));
    }

    #[test]
    fn markov_and_free_match_separate_kernels() {
        let (h, m, n, hz) = (13usize, 2usize, 3usize, 5usize);
        let a: Vec<f64> = (0..h * h).map(|i| ((i * 31) % 17) as f64 / 40.0 - 0.2).collect();
        let b: Vec<f64> = (0..h * m).map(|i| ((i * 7) % 5) as f64 - 2.0).collect();
        let c: Vec<f64> = (0..n * h).map(|i| ((i * 3) % 11) as f64 / 10.0).collect();
        let g0: Vec<f64> = (0..h).map(|i| i as f64 / 10.0 - 0.5).collect();
        let r = vec![0.3, -0.1, 0.2];
        let (mut w0, mut w1) = (vec![0.0; h * (m + 1)], vec![0.0; h * (m + 1)]);
        let (mut mk1, mut mk2) = (vec![0.0; hz * n * m], vec![0.0; hz * n * m]);
        let (mut e1, mut e2) = (vec![0.0; hz * n], vec![0.0; hz * n]);
        let mut y = vec![0.0; n * (m + 1)];
        markov_and_free(Dims { n, m, h, horizon: hz }, &a, &b, &c, Some((&g0, &r, &mut e1)), &mut w0, &mut w1, &mut y, &mut mk1);
        markov_blocks(Dims { n, m, h, horizon: hz }, &a, &b, &c, &mut w0, &mut w1, &mut mk2);
        let (mut gc, mut gn) = (vec![0.0; h], vec![0.0; h]);
        free_errors(Dims { n, m, h, horizon: hz }, &a, &c, &g0, &r, &mut gc, &mut gn, &mut e2);
        assert_eq!(mk1, mk2);
        for (a, b) in e1.iter().zip(&e2) {
            assert!((a - b).abs() <= 1e-12 * (1.0 + b.abs()), "{a} vs {b}");
        }
    }

    #[test]
    fn markov_by_hand() {
        // h = 2, m = 1, n = 1: A = [[0, 1], [0, 0]] (shift), B = [0; 1], C = [1, 0].
        let (a, b, c) = ([0.0, 1.0, 0.0, 0.0], [0.0, 1.0], [1.0, 0.0]);
        let (mut w0, mut w1, mut mk) = ([0.0; 4], [0.0; 4], [0.0; 3]);
        markov_blocks(Dims { n: 1, m: 1, h: 2, horizon: 3 }, &a, &b, &c, &mut w0, &mut w1, &mut mk);
        assert_eq!(mk, [0.0, 1.0, 0.0]); // CB = 0, CAB = 1, CA²B = 0
    }
}
