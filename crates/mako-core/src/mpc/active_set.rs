//! A dense primal–dual active-set solver for the MPC's QPs (SPEC §5):
//!
//! ```text
//! min ½UᵀPU + qᵀU   s.t.  lo ≤ U ≤ hi,   [E U = d]
//! ```
//!
//! with P symmetric positive definite on every face the iteration visits (the MPC's P is
//! 2·(Σ SᵀQS + D_R) with R > 0, which `MpcConfig::validate` enforces), a few dozen
//! variables and at most n equality rows.
//!
//! Method (the primal–dual active-set method of Hintermüller, Ito and Kunisch, a semismooth
//! Newton method on the KKT system): guess which bounds are active, solve the equality-
//! constrained problem on the free variables (one Cholesky of P_FF, plus a Schur complement
//! for the equality rows), and re-guess every bound from the projected Newton point
//! v_i = U_i − ∇_i L / P_ii. When the guess repeats, the point satisfies the KKT conditions
//! in exact arithmetic: free variables inside the box, multipliers of the right sign,
//! equalities solved — it is the optimum of the convex problem. In floating point it does
//! so only to the accuracy of the factorizations, so the point is accepted (`Solved`) only
//! when its relative KKT residual is within `KKT_TOL`; otherwise `Inaccurate`. The guess is
//! warm-started from the previous step's active set shifted by one stage.
//!
//! The method can cycle on problems that are not M-matrix-like, and it cannot prove
//! infeasibility: both show as `MaxIterations`, a failed factorization (P_FF not positive
//! definite, or more equality rows than independent free columns) as `Factorization`. On
//! anything but `Solved` the caller solves with Clarabel. Everything is preallocated at construction; `solve`
//! allocates nothing.

use crate::linalg;

/// What one active-set solve ended with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AsStatus {
    /// The active set repeated and the point's relative KKT residual is within `KKT_TOL`.
    Solved,
    /// The iteration cap was reached (cycling, or an infeasible equality-constrained problem).
    MaxIterations,
    /// P_FF or the Schur complement of the equality rows was not positive definite.
    Factorization,
    /// The active set repeated, but the point's relative KKT residual exceeds `KKT_TOL`
    /// (rounding in an ill-conditioned factorization): the point is not used.
    Inaccurate,
}

/// Bound state of one variable.
const FREE: i8 = 0;
const LOW: i8 = -1;
const HIGH: i8 = 1;

/// Tolerance of the active-set decisions, relative to the box width. Hysteresis (a free
/// variable must leave the box by more than this, an active one must want to leave its
/// bound by more than this) keeps rounding from flipping a variable back and forth.
const TAU: f64 = 1e-11;

/// Largest relative KKT residual (`ActiveSet::kkt_residual`) of a point reported as
/// `Solved`. A backward-stable solve leaves ~1e-15; the Schur complement of the equality
/// rows squares their condition number, and this is what catches it. Far below Clarabel's
/// own tolerances (1e-8 feasibility, 1e-10 gap by default), so a point that passes is at
/// least as accurate as the one Clarabel would return.
pub(crate) const KKT_TOL: f64 = 1e-9;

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
    /// Relative KKT residual of the last solve's point (`kkt_residual`; NaN when the
    /// iteration did not end on a repeated active set).
    pub last_residual: f64,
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

    /// The bound state of each variable after the last solve (−1 lower, +1 upper, 0 free).
    pub fn bound_state(&self) -> &[i8] {
        &self.state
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
        let n_eq = if eq.is_some() { self.n_eq } else { 0 };
        debug_assert_eq!(p.len(), self.nu * self.nu);
        if !self.has_warm {
            self.state.iter_mut().for_each(|s| *s = FREE);
        }
        let mut iters = 0;
        let mut status = AsStatus::MaxIterations;
        while iters < max_iter {
            iters += 1;
            if let Err(failed) = self.newton_point(p, q, lo, hi, eq, n_eq) {
                status = failed;
                break;
            }
            self.gradient(p, q, eq, n_eq);
            if !self.next_guess(p, lo, hi) {
                status = AsStatus::Solved;
                break;
            }
        }
        let status = self.check_solution(status, p, q, lo, hi, eq);
        self.has_warm = status == AsStatus::Solved;
        (status, iters)
    }

    /// One Newton point for the current guess: the active variables at their bounds, the
    /// free ones from the equality-constrained problem on them (into `x`, with the
    /// multipliers ν of the equality rows in `nu_mult`). `Err(Factorization)` when there are
    /// fewer free variables than equality rows or a factorization fails.
    fn newton_point(
        &mut self,
        p: &[f64],
        q: &[f64],
        lo: &[f64],
        hi: &[f64],
        eq: Option<(&[f64], &[f64])>,
        n_eq: usize,
    ) -> Result<(), AsStatus> {
        self.fix_active(lo, hi);
        let (nu, nf) = (self.nu, self.free.len());
        if nf < n_eq {
            return Err(AsStatus::Factorization);
        }
        self.reduced_system(p, q);
        if !linalg::cholesky_in_place(&mut self.l, nf, nu) {
            return Err(AsStatus::Factorization);
        }
        self.z[..nf].copy_from_slice(&self.rhs[..nf]);
        linalg::forward(&self.l, nf, nu, &mut self.z[..nf]);
        if let Some((e, d)) = eq {
            if !self.eliminate_equalities(e, d, n_eq) {
                return Err(AsStatus::Factorization);
            }
        }
        linalg::backward(&self.l, nf, nu, &mut self.z[..nf]);
        for (a, &i) in self.free.iter().enumerate() {
            self.x[i] = self.z[a];
        }
        Ok(())
    }

    /// Active variables at their bounds; the free index list.
    fn fix_active(&mut self, lo: &[f64], hi: &[f64]) {
        self.free.clear();
        for i in 0..self.nu {
            match self.state[i] {
                LOW => self.x[i] = lo[i],
                HIGH => self.x[i] = hi[i],
                _ => self.free.push(i),
            }
        }
    }

    /// rhs_F = −(q_F + P_FA x_A); P_FF into l.
    fn reduced_system(&mut self, p: &[f64], q: &[f64]) {
        let nu = self.nu;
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
    }

    /// The equality rows by their Schur complement, z = L⁻¹rhs_F given: W = L⁻¹E_Fᵀ,
    /// d' = d − E_A x_A, S = WᵀW, ν = S⁻¹(Wᵀz − d'), z ← z − Wν. False if S is not definite.
    fn eliminate_equalities(&mut self, e: &[f64], d: &[f64], n_eq: usize) -> bool {
        let (nu, nf) = (self.nu, self.free.len());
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
            linalg::forward(&self.l, nf, nu, col);
        }
        for r in 0..n_eq {
            for c in 0..=r {
                let (wr, wc) = (&self.w[r * nu..r * nu + nf], &self.w[c * nu..c * nu + nf]);
                self.s[r * n_eq + c] = wr.iter().zip(wc).map(|(a, b)| a * b).sum();
            }
            let wr = &self.w[r * nu..r * nu + nf];
            self.nu_mult[r] = wr.iter().zip(&self.z[..nf]).map(|(a, b)| a * b).sum::<f64>() - self.d_eff[r];
        }
        if !linalg::cholesky_in_place(&mut self.s, n_eq, n_eq) {
            return false;
        }
        linalg::forward(&self.s, n_eq, n_eq, &mut self.nu_mult);
        linalg::backward(&self.s, n_eq, n_eq, &mut self.nu_mult);
        for r in 0..n_eq {
            let nr = self.nu_mult[r];
            let wr = &self.w[r * nu..r * nu + nf];
            for a in 0..nf {
                self.z[a] -= wr[a] * nr;
            }
        }
        true
    }

    /// ∇L = P x + q + Eᵀν into `grad`.
    fn gradient(&mut self, p: &[f64], q: &[f64], eq: Option<(&[f64], &[f64])>, n_eq: usize) {
        let nu = self.nu;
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
    }

    /// New guess from the projected Newton point v = x − ∇L/P_ii (it becomes `state`);
    /// true if any variable changed its bound state.
    fn next_guess(&mut self, p: &[f64], lo: &[f64], hi: &[f64]) -> bool {
        let nu = self.nu;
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
        changed
    }

    /// A repeated active set is `Solved` only if its point passes the KKT check
    /// (`kkt_residual` within `KKT_TOL`), else `Inaccurate`; records `last_residual`.
    fn check_solution(&mut self, status: AsStatus, p: &[f64], q: &[f64], lo: &[f64], hi: &[f64], eq: Option<(&[f64], &[f64])>) -> AsStatus {
        if status != AsStatus::Solved {
            self.last_residual = f64::NAN;
            return status;
        }
        let res = self.kkt_residual(p, q, lo, hi, eq);
        self.last_residual = res;
        if res.is_nan() || res > KKT_TOL {
            // A repeated active set whose point does not satisfy the KKT conditions
            // (rounding in an ill-conditioned factorization, non-finite values).
            AsStatus::Inaccurate
        } else {
            AsStatus::Solved
        }
    }

    /// The relative KKT residual of the current point (x, ν, and the bound states), the
    /// largest of
    /// - stationarity and the multiplier signs: |∇_iL| on the free variables, and on the
    ///   active ones the wrong-sign part of ∇_iL beyond what the decisions' hysteresis
    ///   lets through (TAU·(1 + w_i)·P_ii), relative to the size of the terms of ∇L,
    ///   maxᵢ (|q_i| + Σ_j |P_ij x_j| + Σ_r |E_ri ν_r|);
    /// - primal feasibility: the box violation relative to 1 + w_i (the scale of the
    ///   decisions), and |E_r x − d_r| relative to max_r (|d_r| + Σ_j |E_rj x_j|).
    ///
    /// Complementarity holds by construction (an active variable sits exactly on its
    /// bound, a free one has no bound multiplier), so it needs no term of its own. NaN if
    /// anything is not finite. O(nu² + n_eq·nu): one product with P, no allocation.
    fn kkt_residual(&self, p: &[f64], q: &[f64], lo: &[f64], hi: &[f64], eq: Option<(&[f64], &[f64])>) -> f64 {
        let nu = self.nu;
        let (mut stat, mut stat_scale, mut box_rel) = (0.0f64, 0.0f64, 0.0f64);
        for i in 0..nu {
            let row = &p[i * nu..(i + 1) * nu];
            let mut size = q[i].abs() + row.iter().zip(&self.x).map(|(a, b)| (a * b).abs()).sum::<f64>();
            if let Some((e, _)) = eq {
                size += (0..self.n_eq).map(|r| (e[r * nu + i] * self.nu_mult[r]).abs()).sum::<f64>();
            }
            stat_scale = stat_scale.max(size);
            let w = 1.0 + (hi[i] - lo[i]).abs();
            let slack = TAU * w * p[i * nu + i].abs();
            let g = self.grad[i];
            let v = match self.state[i] {
                LOW => (-g - slack).max(0.0),
                HIGH => (g - slack).max(0.0),
                _ => g.abs(),
            };
            stat = stat.max(v);
            box_rel = box_rel.max((self.x[i] - hi[i]).max(lo[i] - self.x[i]).max(0.0) / w);
        }
        let mut res = box_rel.max(if stat_scale > 0.0 { stat / stat_scale } else { stat });
        if let Some((e, d)) = eq {
            let (mut eq_res, mut eq_scale) = (0.0f64, 0.0f64);
            for r in 0..self.n_eq {
                let row = &e[r * nu..(r + 1) * nu];
                let ex: f64 = row.iter().zip(&self.x).map(|(a, b)| a * b).sum();
                let size = d[r].abs() + row.iter().zip(&self.x).map(|(a, b)| (a * b).abs()).sum::<f64>();
                eq_res = eq_res.max((ex - d[r]).abs());
                eq_scale = eq_scale.max(size);
            }
            res = res.max(if eq_scale > 0.0 { eq_res / eq_scale } else { eq_res });
        }
        let n_eq = if eq.is_some() { self.n_eq } else { 0 };
        if res.is_finite() && self.x.iter().chain(&self.nu_mult[..n_eq]).all(|v| v.is_finite()) {
            res
        } else {
            f64::NAN
        }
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

    /// min ½xᵀPx + qᵀx on [−1, 1]⁶ s.t. E x = E x₀ (x₀ inside the box, so feasible), P a
    /// random Gram matrix; E's third row is its first plus δ·noise (nearly dependent) and
    /// its second is scaled by `row2`.
    fn near_dependent(seed: u64, delta: f64, row2: f64) -> (Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>) {
        let (nu, ne) = (6, 3);
        let mut rng = crate::rng::Rng::new(seed);
        let mut e: Vec<f64> = (0..ne * nu).map(|_| rng.normal()).collect();
        for j in 0..nu {
            e[2 * nu + j] = e[j] + delta * e[2 * nu + j];
            e[nu + j] *= row2;
        }
        let x0: Vec<f64> = (0..nu).map(|_| rng.uniform_range(-0.5, 0.5)).collect();
        let d = (0..ne).map(|r| (0..nu).map(|j| e[r * nu + j] * x0[j]).sum()).collect();
        let g: Vec<f64> = (0..nu * nu).map(|_| rng.normal()).collect();
        let mut p = vec![0.0; nu * nu];
        for a in 0..nu {
            for b in 0..nu {
                p[a * nu + b] = (0..nu).map(|c| g[a * nu + c] * g[b * nu + c]).sum::<f64>() + if a == b { 1e-3 } else { 0.0 };
            }
        }
        let q = (0..nu).map(|_| rng.normal()).collect();
        (p, q, e, d)
    }

    /// max_r |E_r x − d_r| / max_r (|d_r| + Σ_j |E_rj x_j|), computed here.
    fn eq_residual(e: &[f64], d: &[f64], x: &[f64]) -> f64 {
        let nu = x.len();
        let (mut res, mut scale) = (0.0f64, 0.0f64);
        for (r, dr) in d.iter().enumerate() {
            let row = &e[r * nu..(r + 1) * nu];
            res = res.max((row.iter().zip(x).map(|(a, b)| a * b).sum::<f64>() - dr).abs());
            scale = scale.max(dr.abs() + row.iter().zip(x).map(|(a, b)| (a * b).abs()).sum::<f64>());
        }
        res / scale
    }

    #[test]
    fn kkt_check_rejects_an_inaccurate_fixed_point() {
        // Nearly dependent terminal rows (δ = 1e-6, one row scaled by 1e-6): the active set
        // repeats after one factorization, but the Schur complement of the rows is so badly
        // conditioned that the point misses the equalities by ~1e-7 of their size.
        let (p, q, e, d) = near_dependent(396, 1e-6, 1e-6);
        let (lo, hi) = (vec![-1.0; 6], vec![1.0; 6]);
        let mut s = ActiveSet::new(6, 3);
        let (st, _) = s.solve(&p, &q, &lo, &hi, Some((&e, &d)), 50);
        let eq_res = eq_residual(&e, &d, s.x());
        assert!(eq_res > 10.0 * KKT_TOL, "the instance must be inaccurate: {eq_res:e}");
        assert_eq!(st, AsStatus::Inaccurate, "residual {:e}", s.last_residual);
        assert!(s.last_residual >= eq_res);
        // The same problem with independent rows: accepted, residual at rounding level.
        let (p, q, e, d) = near_dependent(396, 1.0, 1.0);
        let (st, _) = s.solve(&p, &q, &lo, &hi, Some((&e, &d)), 50);
        assert_eq!(st, AsStatus::Solved);
        assert!(s.last_residual < 1e-13 && eq_residual(&e, &d, s.x()) < 1e-13, "{:e}", s.last_residual);
    }

    #[test]
    fn solved_points_pass_an_independent_kkt_check() {
        // Box-only random problems across conditioning: whatever is reported Solved has
        // stationarity on the free set and multipliers of the right sign (checked here).
        let mut solved = 0;
        for seed in 0..200u64 {
            let mut rng = crate::rng::Rng::new(seed);
            let nu = 8;
            let spread = 10f64.powi(-((seed % 9) as i32));
            let g: Vec<f64> = (0..nu * nu).map(|_| rng.normal()).collect();
            let mut p = vec![0.0; nu * nu];
            for a in 0..nu {
                for b in 0..nu {
                    p[a * nu + b] = (0..nu).map(|c| g[a * nu + c] * g[b * nu + c]).sum::<f64>() + if a == b { spread } else { 0.0 };
                }
            }
            let q: Vec<f64> = (0..nu).map(|_| 3.0 * rng.normal()).collect();
            let (lo, hi) = (vec![-0.5; nu], vec![0.5; nu]);
            let mut s = ActiveSet::new(nu, 0);
            if s.solve(&p, &q, &lo, &hi, None, 50).0 != AsStatus::Solved {
                continue;
            }
            solved += 1;
            let x = s.x();
            let scale = (0..nu).map(|i| q[i].abs() + (0..nu).map(|j| (p[i * nu + j] * x[j]).abs()).sum::<f64>()).fold(0.0, f64::max);
            for i in 0..nu {
                let gi = q[i] + (0..nu).map(|j| p[i * nu + j] * x[j]).sum::<f64>();
                let slack = KKT_TOL * scale + 1e-10 * p[i * nu + i];
                assert!(x[i] >= lo[i] - 1e-10 && x[i] <= hi[i] + 1e-10, "seed {seed}: x[{i}] = {}", x[i]);
                if x[i] == lo[i] {
                    assert!(gi >= -slack, "seed {seed}: lower multiplier of x[{i}] has the wrong sign: {gi:e}");
                } else if x[i] == hi[i] {
                    assert!(gi <= slack, "seed {seed}: upper multiplier of x[{i}] has the wrong sign: {gi:e}");
                } else {
                    assert!(gi.abs() <= slack, "seed {seed}: stationarity of x[{i}]: {gi:e}");
                }
            }
        }
        assert!(solved > 150, "{solved}");
    }
}
