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

/// Markov blocks M_k = Ĉ Â^k B̂ for k = 0..H−1 into `markov` (H·n·m, block k row-major n×m).
/// `w0`, `w1` are scratch of length h·m; B̂'s columns are kept column-major (m×h) in them so
/// that every product is a contiguous dot product.
#[allow(clippy::too_many_arguments)]
pub(crate) fn markov_blocks(
    (h, m, n, horizon): (usize, usize, usize, usize),
    a: &[f64],
    b: &[f64],
    c: &[f64],
    w0: &mut [f64],
    w1: &mut [f64],
    markov: &mut [f64],
) {
    for j in 0..m {
        for l in 0..h {
            w0[j * h + l] = b[l * m + j];
        }
    }
    let (mut cur, mut next) = (w0, w1);
    for k in 0..horizon {
        let mk = &mut markov[k * n * m..(k + 1) * n * m];
        for i in 0..n {
            let ci = &c[i * h..(i + 1) * h];
            for j in 0..m {
                mk[i * m + j] = dot(ci, &cur[j * h..(j + 1) * h]);
            }
        }
        if k + 1 < horizon {
            for j in 0..m {
                let col = &cur[j * h..(j + 1) * h];
                for i in 0..h {
                    next[j * h + i] = dot(&a[i * h..(i + 1) * h], col);
                }
            }
            std::mem::swap(&mut cur, &mut next);
        }
    }
}

/// Dense Hessians (nu×nu row-major, nu = m·H, exactly symmetric by construction):
/// `p_hard` = 2 Σ_{t=1}^{H−1} S_tᵀQS_t + 2 D_R, `p_term` = 2 S_HᵀQS_H.
pub(crate) fn hessians(
    (m, n, horizon): (usize, usize, usize),
    markov: &[f64],
    q: &[f64],
    r: &[f64],
    first_move: bool,
    p_hard: &mut [f64],
    p_term: &mut [f64],
) {
    let nu = m * horizon;
    let blk = |k: usize| &markov[k * n * m..(k + 1) * n * m];
    // (M_aᵀ Q M_b)[p][s]
    let mqm = |a: usize, b: usize, p: usize, s: usize| -> f64 {
        let (ma, mb) = (blk(a), blk(b));
        (0..n).map(|c| ma[c * m + p] * q[c] * mb[c * m + s]).sum()
    };
    for i in 0..horizon {
        for j in i..horizon {
            for p in 0..m {
                for s in 0..m {
                    // Block (i, j), i ≤ j: Σ_{t=j+1}^{H−1} M_{t−1−i}ᵀ Q M_{t−1−j}.
                    let mut acc = 0.0;
                    for t in (j + 1)..horizon {
                        acc += mqm(t - 1 - i, t - 1 - j, p, s);
                    }
                    let term = mqm(horizon - 1 - i, horizon - 1 - j, p, s);
                    let (row, col) = (i * m + p, j * m + s);
                    p_hard[row * nu + col] = 2.0 * acc;
                    p_hard[col * nu + row] = 2.0 * acc;
                    p_term[row * nu + col] = 2.0 * term;
                    p_term[col * nu + row] = 2.0 * term;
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
pub(crate) fn free_errors(
    (h, n, horizon): (usize, usize, usize),
    a: &[f64],
    c: &[f64],
    g0: &[f64],
    r: &[f64],
    g_cur: &mut [f64],
    g_next: &mut [f64],
    err: &mut [f64],
) {
    g_cur.copy_from_slice(g0);
    let (mut cur, mut next) = (g_cur, g_next);
    for t in 1..=horizon {
        for i in 0..h {
            next[i] = dot(&a[i * h..(i + 1) * h], cur);
        }
        std::mem::swap(&mut cur, &mut next);
        for i in 0..n {
            err[(t - 1) * n + i] = dot(&c[i * h..(i + 1) * h], cur) - r[i];
        }
    }
}

/// Linear terms: `q_hard` = 2 Σ_{t=1}^{H−1} S_tᵀQe_t [− 2Rū_prev on ū_0] and
/// `q_term` = 2 S_HᵀQe_H.
#[allow(clippy::too_many_arguments)]
pub(crate) fn gradients(
    (m, n, horizon): (usize, usize, usize),
    markov: &[f64],
    q: &[f64],
    r: &[f64],
    err: &[f64],
    u_prev: Option<&[f64]>,
    q_hard: &mut [f64],
    q_term: &mut [f64],
) {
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

#[inline]
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    // Four accumulators: lets the compiler vectorize the h = 128/256 dot products.
    let mut s = [0.0f64; 4];
    let ca = a.chunks_exact(4);
    let cb = b.chunks_exact(4);
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        s[0] += x[0] * y[0];
        s[1] += x[1] * y[1];
        s[2] += x[2] * y[2];
        s[3] += x[3] * y[3];
    }
    let mut tail = 0.0;
    for (x, y) in ra.iter().zip(rb) {
        tail += x * y;
    }
    (s[0] + s[1]) + (s[2] + s[3]) + tail
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dot_matches_naive() {
        let a: Vec<f64> = (0..11).map(|i| i as f64 * 0.5 - 2.0).collect();
        let b: Vec<f64> = (0..11).map(|i| (i * i) as f64 * 0.1).collect();
        let naive: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
        assert!((dot(&a, &b) - naive).abs() < 1e-12);
    }

    #[test]
    fn markov_by_hand() {
        // h = 2, m = 1, n = 1: A = [[0, 1], [0, 0]] (shift), B = [0; 1], C = [1, 0].
        let (a, b, c) = ([0.0, 1.0, 0.0, 0.0], [0.0, 1.0], [1.0, 0.0]);
        let (mut w0, mut w1, mut mk) = ([0.0; 2], [0.0; 2], [0.0; 3]);
        markov_blocks((2, 1, 1, 3), &a, &b, &c, &mut w0, &mut w1, &mut mk);
        assert_eq!(mk, [0.0, 1.0, 0.0]); // CB = 0, CAB = 1, CA²B = 0
    }
}
