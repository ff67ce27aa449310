//! Dense kernels shared by the encoder, the adaptation law and the condensing: a dot product
//! and a matrix times several vectors, with an AVX2/FMA path chosen at run time (set
//! `MAKO_NO_SIMD=1` to force the portable path). Results are exact to rounding either way;
//! the two paths sum in different orders.

/// out_j = A v_j for the K = vin.len()/cols vectors stored one after another in `vin`
/// (A rows×cols row-major; out_j of length rows, stored one after another). One pass over
/// A serves every vector; the SIMD path keeps 8 FMA chains in flight.
pub fn matvec(a: &[f64], rows: usize, cols: usize, vin: &[f64], out: &mut [f64]) {
    // The SIMD kernel reads and writes within these bounds only.
    assert!(cols > 0 && a.len() == rows * cols && vin.len() % cols == 0 && out.len() == vin.len() / cols * rows);
    #[cfg(target_arch = "x86_64")]
    {
        if simd::try_matvec(a, rows, cols, vin, out) {
            return;
        }
    }
    let k = vin.len() / cols;
    for i in 0..rows {
        let row = &a[i * cols..(i + 1) * cols];
        for j in 0..k {
            out[j * rows + i] = dot(row, &vin[j * cols..(j + 1) * cols]);
        }
    }
}

/// Which matvec kernel this process uses: "avx2_fma" or "portable" (the CPU lacks AVX2/FMA,
/// `MAKO_NO_SIMD` is set, or not x86-64). The two sum in different orders, so results that
/// must match bit for bit (cached sweep cells) record it.
pub fn kernel_path() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    {
        if simd::available() {
            return "avx2_fma";
        }
    }
    "portable"
}

#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod simd {
    use std::arch::x86_64::*;
    use std::sync::atomic::{AtomicU8, Ordering};

    static STATE: AtomicU8 = AtomicU8::new(0); // 0 unknown, 1 yes, 2 no

    /// The AVX2/FMA kernel when the CPU has it (false: nothing was written).
    pub(super) fn try_matvec(a: &[f64], rows: usize, cols: usize, vin: &[f64], out: &mut [f64]) -> bool {
        if !available() {
            return false;
        }
        // SAFETY: AVX2 and FMA are present (checked at run time, cached); the caller
        // asserted a.len() == rows·cols, vin.len() == k·cols, out.len() == k·rows.
        unsafe { matvec(a, rows, cols, vin, out) };
        true
    }

    #[inline]
    pub(super) fn available() -> bool {
        match STATE.load(Ordering::Relaxed) {
            1 => true,
            2 => false,
            _ => {
                let ok = std::env::var_os("MAKO_NO_SIMD").is_none() && is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma");
                STATE.store(if ok { 1 } else { 2 }, Ordering::Relaxed);
                ok
            }
        }
    }

    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn hsum(v: __m256d) -> f64 {
        let lo = _mm256_castpd256_pd128(v);
        let hi = _mm256_extractf128_pd(v, 1);
        let s = _mm_add_pd(lo, hi);
        let sh = _mm_unpackhi_pd(s, s);
        _mm_cvtsd_f64(_mm_add_sd(s, sh))
    }

    /// Rows i0..i0+R of A times vectors j0..j0+K: one accumulator per (row, vector) pair
    /// over 4-wide chunks, R·K ≥ 8 independent FMA chains to hide the FMA latency; each
    /// chunk of a row and of a vector is loaded once for the whole block.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn block<const R: usize, const K: usize>(
        ap: *const f64,
        vp: *const f64,
        op: *mut f64,
        (rows, h): (usize, usize),
        i0: usize,
        j0: usize,
    ) {
        let full = h / 4 * 4;
        let mut acc = [[_mm256_setzero_pd(); K]; R];
        let mut c = 0;
        while c < full {
            let mut x = [_mm256_setzero_pd(); K];
            for j in 0..K {
                x[j] = _mm256_loadu_pd(vp.add((j0 + j) * h + c));
            }
            for r in 0..R {
                let a = _mm256_loadu_pd(ap.add((i0 + r) * h + c));
                for j in 0..K {
                    acc[r][j] = _mm256_fmadd_pd(a, x[j], acc[r][j]);
                }
            }
            c += 4;
        }
        for r in 0..R {
            for j in 0..K {
                let mut s = hsum(acc[r][j]);
                for cc in full..h {
                    s += *ap.add((i0 + r) * h + cc) * *vp.add((j0 + j) * h + cc);
                }
                *op.add((j0 + j) * rows + i0 + r) = s;
            }
        }
    }

    /// All rows for vectors j0..j0+K, R rows per block and single rows for the remainder.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn all_rows<const R: usize, const K: usize>(ap: *const f64, vp: *const f64, op: *mut f64, dims: (usize, usize), j0: usize) {
        let rows = dims.0;
        let mut i = 0;
        while i + R <= rows {
            block::<R, K>(ap, vp, op, dims, i, j0);
            i += R;
        }
        while i < rows {
            block::<1, K>(ap, vp, op, dims, i, j0);
            i += 1;
        }
    }

    #[target_feature(enable = "avx2,fma")]
    unsafe fn matvec(a: &[f64], rows: usize, cols: usize, vin: &[f64], out: &mut [f64]) {
        let k = vin.len() / cols;
        let (ap, vp, op) = (a.as_ptr(), vin.as_ptr(), out.as_mut_ptr());
        let d = (rows, cols);
        let mut j0 = 0;
        while j0 < k {
            match k - j0 {
                1 => all_rows::<8, 1>(ap, vp, op, d, j0),
                2 => all_rows::<4, 2>(ap, vp, op, d, j0),
                3 => all_rows::<3, 3>(ap, vp, op, d, j0),
                _ => all_rows::<2, 4>(ap, vp, op, d, j0),
            }
            j0 += (k - j0).min(4);
        }
    }
}

#[inline]
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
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

// Dense Cholesky and triangular solves (the active-set QP, the infeasibility certificate,
// the RLS prior), row-major with a leading dimension.

/// Lower Cholesky of a small dense n×n matrix in place (row-major); false if not definite.
pub(crate) fn cholesky(a: &mut [f64], n: usize) -> bool {
    cholesky_in_place(a, n, n)
}

/// Solve (LLᵀ) x = b in place with the factor of `cholesky`.
pub(crate) fn chol_solve(l: &[f64], n: usize, b: &mut [f64]) {
    forward(l, n, n, b);
    backward(l, n, n, b);
}

pub(crate) fn cholesky_in_place(a: &mut [f64], n: usize, ld: usize) -> bool {
    // Lower Cholesky, row-major with leading dimension `ld`; only the lower triangle is read.
    for j in 0..n {
        let mut d = a[j * ld + j];
        for k in 0..j {
            d -= a[j * ld + k] * a[j * ld + k];
        }
        if !(d > 0.0 && d.is_finite()) {
            return false;
        }
        let d = d.sqrt();
        a[j * ld + j] = d;
        let inv = 1.0 / d;
        for i in (j + 1)..n {
            let (ri, rj) = (i * ld, j * ld);
            let mut s = a[ri + j];
            for k in 0..j {
                s -= a[ri + k] * a[rj + k];
            }
            a[ri + j] = s * inv;
        }
    }
    true
}

/// Solve L y = b in place (L lower, row-major, leading dimension ld).
pub(crate) fn forward(l: &[f64], n: usize, ld: usize, b: &mut [f64]) {
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= l[i * ld + k] * b[k];
        }
        b[i] = s / l[i * ld + i];
    }
}

/// Solve Lᵀ x = b in place.
pub(crate) fn backward(l: &[f64], n: usize, ld: usize, b: &mut [f64]) {
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in (i + 1)..n {
            s -= l[k * ld + i] * b[k];
        }
        b[i] = s / l[i * ld + i];
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A batched-matvec kernel against the naive sum, for 1..=6 vectors of each shape (test
    /// helper shared with the MPC's propagation).
    pub(crate) fn check_against_naive(shapes: &[(usize, usize)], kernel: impl Fn(&[f64], usize, usize, &[f64], &mut [f64])) {
        for &(rows, cols) in shapes {
            let a: Vec<f64> = (0..rows * cols).map(|i| ((i * 7919) % 101) as f64 / 50.0 - 1.0).collect();
            for k in 1..=6usize {
                let v: Vec<f64> = (0..k * cols).map(|i| ((i * 104_729) % 89) as f64 / 44.0 - 1.0).collect();
                let mut out = vec![0.0; k * rows];
                kernel(&a, rows, cols, &v, &mut out);
                for j in 0..k {
                    for i in 0..rows {
                        let want: f64 = (0..cols).map(|l| a[i * cols + l] * v[j * cols + l]).sum();
                        let got = out[j * rows + i];
                        assert!((got - want).abs() <= 1e-12 * (1.0 + want.abs()), "{rows}x{cols} k {k}: {got} vs {want}");
                    }
                }
            }
        }
    }

    #[test]
    fn matvec_matches_naive() {
        check_against_naive(&[(1, 1), (3, 7), (4, 4), (9, 13), (17, 8), (128, 6), (37, 128), (64, 130)], matvec);
    }

    #[test]
    fn kernel_path_names_the_kernel_in_use() {
        #[cfg(target_arch = "x86_64")]
        let simd = std::env::var_os("MAKO_NO_SIMD").is_none() && is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma");
        #[cfg(not(target_arch = "x86_64"))]
        let simd = false;
        assert_eq!(kernel_path(), if simd { "avx2_fma" } else { "portable" });
    }

    #[test]
    fn dot_matches_naive() {
        let a: Vec<f64> = (0..11).map(|i| i as f64 * 0.5 - 2.0).collect();
        let b: Vec<f64> = (0..11).map(|i| (i * i) as f64 * 0.1).collect();
        let naive: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
        assert!((dot(&a, &b) - naive).abs() < 1e-12);
    }
}
