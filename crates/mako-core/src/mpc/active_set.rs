//! A dense primal–dual active-set solver for the MPC's QPs (SPEC §5):
//!
//! ```text
//! min ½UᵀPU + qᵀU   s.t.  lo ≤ U ≤ hi,   [E U = d]
//! ```
//!
//! with P symmetric positive definite on every face the iteration visits (the MPC's P is
//! 2·(Σ SᵀQS + D_R) with R > 0), a few dozen variables and at most n equality rows.
//!
//! Method (the primal–dual active-set method of Hintermüller, Ito and Kunisch, a semismooth
//! Newton method on the KKT system): guess which bounds are active, solve the equality-
//! constrained problem on the free variables (one Cholesky of P_FF, plus a Schur complement
//! for the equality rows), and re-guess every bound from the projected Newton point
//! v_i = U_i − ∇_i L / P_ii. When the guess repeats, the point satisfies the KKT conditions
//! exactly (to rounding): free variables inside the box, multipliers of the right sign,
//! equalities solved — it is the optimum of the convex problem. The guess is warm-started
//! from the previous step's active set shifted by one stage.
//!
//! The method can cycle on problems that are not M-matrix-like, and it cannot prove
//! infeasibility: both show as `MaxIterations`, a failed factorization (P_FF not positive
//! definite, or more equality rows than independent free columns) as `Factorization`. The
//! caller then solves with Clarabel. Everything is preallocated at construction; `solve`
//! allocates nothing.

/// What one active-set solve ended with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AsStatus {
    /// The active set repeated: the KKT conditions hold.
    Solved,
    /// The iteration cap was reached (cycling, or an infeasible equality-constrained problem).
    MaxIterations,
    /// P_FF or the Schur complement of the equality rows was not positive definite.
    Factorization,
}

/// Bound state of one variable.
const FREE: i8 = 0;
const LOW: i8 = -1;
const HIGH: i8 = 1;

/// Tolerance of the active-set decisions, relative to the box width. Hysteresis (a free
/// variable must leave the box by more than this, an active one must want to leave its
/// bound by more than this) keeps rounding from flipping a variable back and forth.
const TAU: f64 = 1e-11;

pub struct ActiveSet {
    nu: usize,
    n_eq: usize,
    state: Vec<i8>,
    next_state: Vec<i8>,
    has_warm: bool,
    free: Vec<usize>,
    /// Cholesky factor of P_FF (lower, row-major nf×nf, leading dimension nu).
    l: Vec<f64>,
    /// L⁻¹ E_Fᵀ, column e of length nf stored at e·nu.
    w: Vec<f64>,
    /// Schur complement WᵀW and its factor (n_eq×n_eq).
    s: Vec<f64>,
    rhs: Vec<f64>,
    z: Vec<f64>,
    d_eff: Vec<f64>,
    nu_mult: Vec<f64>,
    x: Vec<f64>,
    grad: Vec<f64>,
    /// KKT residual of the last solve (∞-norm of stationarity on the free set, box and
    /// equality violations).
    pub last_residual: f64,
}

/// Lower Cholesky of a small dense n×n matrix in place (row-major); false if not definite.
pub(crate) fn cholesky(a: &mut [f64], n: usize) -> bool {
    cholesky_in_place(a, n, n)
}

/// Solve (LLᵀ) x = b in place with the factor of `cholesky`.
pub(crate) fn chol_solve(l: &[f64], n: usize, b: &mut [f64]) {
    forward(l, n, n, b);
    backward(l, n, n, b);
}

fn cholesky_in_place(a: &mut [f64], n: usize, ld: usize) -> bool {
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
fn forward(l: &[f64], n: usize, ld: usize, b: &mut [f64]) {
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= l[i * ld + k] * b[k];
        }
        b[i] = s / l[i * ld + i];
    }
}

/// Solve Lᵀ x = b in place.
fn backward(l: &[f64], n: usize, ld: usize, b: &mut [f64]) {
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in (i + 1)..n {
            s -= l[k * ld + i] * b[k];
        }
        b[i] = s / l[i * ld + i];
    }
}

impl ActiveSet {
    /// A solver for `nu` variables and `n_eq` equality rows (0 for a box-only problem).
    pub fn new(nu: usize, n_eq: usize) -> Self {
        ActiveSet {
            nu,
            n_eq,
            state: vec![FREE; nu],
            next_state: vec![FREE; nu],
            has_warm: false,
            free: Vec::with_capacity(nu),
            l: vec![0.0; nu * nu],
            w: vec![0.0; n_eq.max(1) * nu],
            s: vec![0.0; n_eq * n_eq],
            rhs: vec![0.0; nu],
            z: vec![0.0; nu],
            d_eff: vec![0.0; n_eq],
            nu_mult: vec![0.0; n_eq],
            x: vec![0.0; nu],
            grad: vec![0.0; nu],
            last_residual: f64::NAN,
        }
    }

    /// The last solution (valid after `Solved`).
    pub fn x(&self) -> &[f64] {
        &self.x
    }

    /// Forget the warm start (episode start).
    pub fn reset(&mut self) {
        self.has_warm = false;
    }

    /// Shift the remembered active set by `shift` variables (one stage of m inputs), the
    /// last stage repeating, so the next solve starts from the previous plan's guess.
    pub fn shift_warm_start(&mut self, shift: usize) {
        if !self.has_warm || shift == 0 || shift >= self.nu {
            return;
        }
        self.state.copy_within(shift.., 0);
        let tail = self.nu - shift;
        for i in tail..self.nu {
            self.state[i] = self.state[i - shift];
        }
    }

    /// Solve the QP. `p`: full symmetric nu×nu row-major; `eq`: (E row-major n_eq×nu, d).
    /// Returns the status and the number of iterations (factorizations).
    pub fn solve(&mut self, p: &[f64], q: &[f64], lo: &[f64], hi: &[f64], eq: Option<(&[f64], &[f64])>, max_iter: u32) -> (AsStatus, u32) {
        let nu = self.nu;
        let n_eq = if eq.is_some() { self.n_eq } else { 0 };
        debug_assert_eq!(p.len(), nu * nu);
        if !self.has_warm {
            self.state.iter_mut().for_each(|s| *s = FREE);
        }
        let mut iters = 0;
        let mut status = AsStatus::MaxIterations;
        while iters < max_iter {
            iters += 1;
            // Active variables at their bounds; the free index list.
            self.free.clear();
            for i in 0..nu {
                match self.state[i] {
                    LOW => self.x[i] = lo[i],
                    HIGH => self.x[i] = hi[i],
                    _ => self.free.push(i),
                }
            }
            let nf = self.free.len();
            if nf < n_eq {
                status = AsStatus::Factorization;
                break;
            }
            // rhs_F = −(q_F + P_FA x_A); P_FF into l.
            for (a, &i) in self.free.iter().enumerate() {
                let row = &p[i * nu..(i + 1) * nu];
                let mut s = q[i];
                for j in 0..nu {
                    if self.state[j] != FREE {
                        s += row[j] * self.x[j];
                    }
                }
                self.rhs[a] = -s;
                for (b, &j) in self.free[..=a].iter().enumerate() {
                    self.l[a * nu + b] = row[j];
                }
            }
            if !cholesky_in_place(&mut self.l, nf, nu) {
                status = AsStatus::Factorization;
                break;
            }
            self.z[..nf].copy_from_slice(&self.rhs[..nf]);
            forward(&self.l, nf, nu, &mut self.z[..nf]);
            if let Some((e, d)) = eq {
                // W = L⁻¹E_Fᵀ, d' = d − E_A x_A, S = WᵀW, ν = S⁻¹(Wᵀz − d'), y = z − Wν.
                for r in 0..n_eq {
                    let erow = &e[r * nu..(r + 1) * nu];
                    let mut s = d[r];
                    for j in 0..nu {
                        if self.state[j] != FREE {
                            s -= erow[j] * self.x[j];
                        }
                    }
                    self.d_eff[r] = s;
                    let col = &mut self.w[r * nu..r * nu + nf];
                    for (a, &i) in self.free.iter().enumerate() {
                        col[a] = erow[i];
                    }
                    forward(&self.l, nf, nu, col);
                }
                for r in 0..n_eq {
                    for c in 0..=r {
                        let (wr, wc) = (&self.w[r * nu..r * nu + nf], &self.w[c * nu..c * nu + nf]);
                        self.s[r * n_eq + c] = wr.iter().zip(wc).map(|(a, b)| a * b).sum();
                    }
                    let wr = &self.w[r * nu..r * nu + nf];
                    self.nu_mult[r] = wr.iter().zip(&self.z[..nf]).map(|(a, b)| a * b).sum::<f64>() - self.d_eff[r];
                }
                if !cholesky_in_place(&mut self.s, n_eq, n_eq) {
                    status = AsStatus::Factorization;
                    break;
                }
                forward(&self.s, n_eq, n_eq, &mut self.nu_mult);
                backward(&self.s, n_eq, n_eq, &mut self.nu_mult);
                for r in 0..n_eq {
                    let nr = self.nu_mult[r];
                    let wr = &self.w[r * nu..r * nu + nf];
                    for a in 0..nf {
                        self.z[a] -= wr[a] * nr;
                    }
                }
            }
            backward(&self.l, nf, nu, &mut self.z[..nf]);
            for (a, &i) in self.free.iter().enumerate() {
                self.x[i] = self.z[a];
            }
            // ∇L = P x + q + Eᵀν.
            for i in 0..nu {
                let row = &p[i * nu..(i + 1) * nu];
                self.grad[i] = q[i] + row.iter().zip(&self.x).map(|(a, b)| a * b).sum::<f64>();
            }
            if let Some((e, _)) = eq {
                for r in 0..n_eq {
                    let nr = self.nu_mult[r];
                    for (g, &ev) in self.grad.iter_mut().zip(&e[r * nu..(r + 1) * nu]) {
                        *g += ev * nr;
                    }
                }
            }
            // New guess from the projected Newton point v = x − ∇L/P_ii.
            let mut changed = false;
            for i in 0..nu {
                let tol = TAU * (1.0 + (hi[i] - lo[i]).abs());
                let v = self.x[i] - self.grad[i] / p[i * nu + i];
                let ns = match self.state[i] {
                    HIGH if v < lo[i] - tol => LOW,
                    HIGH if v >= hi[i] - tol => HIGH,
                    LOW if v > hi[i] + tol => HIGH,
                    LOW if v <= lo[i] + tol => LOW,
                    _ if v > hi[i] + tol && self.x[i] > hi[i] + tol => HIGH,
                    _ if v < lo[i] - tol && self.x[i] < lo[i] - tol => LOW,
                    _ => FREE,
                };
                changed |= ns != self.state[i];
                self.next_state[i] = ns;
            }
            std::mem::swap(&mut self.state, &mut self.next_state);
            if !changed {
                status = AsStatus::Solved;
                break;
            }
        }
        if status == AsStatus::Solved {
            let mut res = 0.0f64;
            for i in 0..nu {
                res = res.max((self.x[i] - hi[i]).max(lo[i] - self.x[i]).max(0.0));
                if self.state[i] == FREE {
                    res = res.max(self.grad[i].abs());
                }
            }
            if let Some((e, d)) = eq {
                for r in 0..n_eq {
                    let v: f64 = e[r * nu..(r + 1) * nu].iter().zip(&self.x).map(|(a, b)| a * b).sum();
                    res = res.max((v - d[r]).abs());
                }
            }
            if !res.is_finite() {
                status = AsStatus::Factorization;
            }
            self.last_residual = res;
            self.has_warm = status == AsStatus::Solved;
        } else {
            self.has_warm = false;
        }
        (status, iters)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_qp_by_hand() {
        // min ½(x² + y²) − 2x + 0.5y on [−1, 1]²: x → 1 (upper), y → −0.5 (free).
        let p = [1.0, 0.0, 0.0, 1.0];
        let q = [-2.0, 0.5];
        let mut s = ActiveSet::new(2, 0);
        let (st, _) = s.solve(&p, &q, &[-1.0, -1.0], &[1.0, 1.0], None, 20);
        assert_eq!(st, AsStatus::Solved);
        assert!((s.x()[0] - 1.0).abs() < 1e-15 && (s.x()[1] + 0.5).abs() < 1e-15);
    }

    #[test]
    fn equality_by_hand() {
        // min ½‖x‖² s.t. x0 + x1 = 1, 0 ≤ x ≤ 0.4 on x1: x = (0.6, 0.4).
        let p = [1.0, 0.0, 0.0, 1.0];
        let mut s = ActiveSet::new(2, 1);
        let (st, _) = s.solve(&p, &[0.0, 0.0], &[0.0, 0.0], &[1.0, 0.4], Some((&[1.0, 1.0], &[1.0])), 20);
        assert_eq!(st, AsStatus::Solved);
        assert!((s.x()[0] - 0.6).abs() < 1e-14 && (s.x()[1] - 0.4).abs() < 1e-14, "{:?}", s.x());
    }

    #[test]
    fn infeasible_equality_is_not_solved() {
        // x0 + x1 = 5 with x in [0, 1]²: no solution, never "Solved".
        let p = [1.0, 0.0, 0.0, 1.0];
        let mut s = ActiveSet::new(2, 1);
        let (st, _) = s.solve(&p, &[0.0, 0.0], &[0.0, 0.0], &[1.0, 1.0], Some((&[1.0, 1.0], &[5.0])), 30);
        assert_ne!(st, AsStatus::Solved);
    }
}
