//! Infeasibility certificates of the hard MPC problem (terminal equality S_H U = d inside
//! the input box): the exact re-check of a stored Farkas vector, and the search for one
//! when neither the active-set solver nor a previous certificate settles the question.

use super::active_set;

/// Margin of the re-check, relative to 1 + ‖d‖∞: the smallest terminal residual that
/// counts as proof (Clarabel's feasibility tolerance is 1e-8).
const CERT_MARGIN: f64 = 1e-6;
/// Iteration cap of one stage of the dual Newton search.
const DUAL_MAX_ITER: u32 = 30;

/// The hard problem's terminal rows and box, as the certificate code reads them.
pub(crate) struct Terminal<'a> {
    /// S_H, n_eq×nu row-major.
    pub e: &'a [f64],
    /// d (= −e_H), n_eq.
    pub d: &'a [f64],
    pub lo: &'a [f64],
    pub hi: &'a [f64],
}

impl Terminal<'_> {
    fn d_inf(&self) -> f64 {
        self.d.iter().fold(0.0f64, |acc, v| acc.max(v.abs()))
    }
}

/// A certificate y (n_eq) and the workspace of its search, preallocated.
pub(crate) struct Certificate {
    nu: usize,
    ne: usize,
    y: Vec<f64>,
    has: bool,
    w: Vec<f64>,
    u_ref: Vec<f64>,
    u: Vec<f64>,
    free: Vec<bool>,
    f: Vec<f64>,
    jac: Vec<f64>,
    dy: Vec<f64>,
    y_old: Vec<f64>,
}

impl Certificate {
    pub(crate) fn new(nu: usize, ne: usize) -> Self {
        Certificate {
            nu,
            ne,
            y: vec![0.0; ne],
            has: false,
            w: vec![0.0; nu],
            u_ref: vec![0.0; nu],
            u: vec![0.0; nu],
            free: vec![false; nu],
            f: vec![0.0; ne],
            jac: vec![0.0; ne * ne],
            dy: vec![0.0; ne],
            y_old: vec![0.0; ne],
        }
    }

    /// Forget the stored certificate (episode start).
    pub(crate) fn reset(&mut self) {
        self.has = false;
    }

    /// Keep a certificate found elsewhere (Clarabel's, restricted to the terminal rows).
    pub(crate) fn store(&mut self, y: &[f64]) {
        self.y.copy_from_slice(y);
        self.has = self.y.iter().all(|v| v.is_finite());
    }

    /// Does the stored y prove the problem infeasible on the current data? Every U in the
    /// box has yᵀ(EU − d) ≥ Σ_i min(w_i·lo_i, w_i·hi_i) − yᵀd, w = Eᵀy; if that lower bound
    /// (or the same for −y) exceeds δ‖y‖, no U in the box gets the terminal residual below
    /// δ. δ is far above Clarabel's feasibility tolerance, so a problem skipped here is one
    /// Clarabel would also have reported infeasible.
    pub(crate) fn proves_infeasible(&mut self, t: &Terminal<'_>) -> bool {
        if !self.has {
            return false;
        }
        let (nu, ne) = (self.nu, self.ne);
        let ynorm = self.y.iter().map(|v| v * v).sum::<f64>().sqrt();
        if !(ynorm > 0.0 && ynorm.is_finite()) {
            return false;
        }
        self.w.iter_mut().for_each(|w| *w = 0.0);
        for e in 0..ne {
            let row = &t.e[e * nu..(e + 1) * nu];
            for (w, &v) in self.w.iter_mut().zip(row) {
                *w += self.y[e] * v;
            }
        }
        let yd: f64 = (0..ne).map(|e| self.y[e] * t.d[e]).sum();
        let (mut lo_sum, mut hi_sum) = (0.0, 0.0);
        for i in 0..nu {
            let (a, b) = (self.w[i] * t.lo[i], self.w[i] * t.hi[i]);
            lo_sum += a.min(b);
            hi_sum += a.max(b);
        }
        let delta = CERT_MARGIN * (1.0 + t.d_inf()) * ynorm;
        let (min_r, max_r) = (lo_sum - yd, hi_sum - yd);
        (min_r > delta || max_r < -delta) && min_r.is_finite() && max_r.is_finite()
    }

    /// A certificate of our own. The terminal residual y = S_H U − d of
    /// U = argmin_{U in box} ½‖S_H U − d‖² + ½ρ‖U − U_ref‖² (`u_start` clipped to the box
    /// as U_ref, ρ small) points from the reachable set to the target; it is found by a
    /// semismooth Newton method on the dual, which has only n_eq unknowns:
    /// U(y) = clip(U_ref − S_Hᵀy/ρ), F(y) = S_H U(y) − d − y = 0, Jacobian
    /// −(I + S_F S_Fᵀ/ρ) (always definite), backtracking on the concave dual function, with
    /// continuation in ρ. `proves_infeasible` then accepts y only if no U in the box gets
    /// the residual below the margin; otherwise nothing is concluded.
    /// Returns (proved, Newton iterations).
    pub(crate) fn search(&mut self, t: &Terminal<'_>, u_start: impl Fn(usize) -> f64) -> (bool, u32) {
        let nu = self.nu;
        if self.ne == 0 {
            return (false, 0);
        }
        for i in 0..nu {
            self.u_ref[i] = u_start(i).clamp(t.lo[i], t.hi[i]);
        }
        let fro2: f64 = t.e.iter().map(|v| v * v).sum();
        if !(fro2 > 0.0 && fro2.is_finite()) {
            return (false, 0);
        }
        let tol = 1e-13 * (1.0 + t.d_inf());
        if !self.has {
            self.y.iter_mut().for_each(|v| *v = 0.0);
        }
        let mut iters = 0;
        // A large ρ converges in a few steps, each smaller one starts from the last
        // solution; the re-check after each stage stops as soon as it proves.
        for rho_rel in [1e-3, 1e-5, 1e-7] {
            let rho = rho_rel * fro2 / nu as f64;
            let (proved, it) = self.dual_newton(t, rho, tol);
            iters += it;
            if proved {
                return (true, iters);
            }
        }
        (false, iters)
    }

    /// One stage of `search` at a fixed ρ, from the current y; leaves the residual
    /// S_H U(y) − d in y and returns (proved, iterations).
    fn dual_newton(&mut self, t: &Terminal<'_>, rho: f64, tol: f64) -> (bool, u32) {
        let (nu, ne) = (self.nu, self.ne);
        let mut theta = self.dual_eval(t, rho);
        let mut iters = 0;
        while iters < DUAL_MAX_ITER {
            iters += 1;
            let fnorm = self.f.iter().fold(0.0f64, |a, v| a.max(v.abs()));
            if !fnorm.is_finite() {
                return (false, iters);
            }
            if fnorm <= tol {
                break;
            }
            // (I + S_F S_Fᵀ/ρ) Δ = F over the free variables of U(y).
            for r in 0..ne {
                for c in 0..=r {
                    let (er, ec) = (&t.e[r * nu..(r + 1) * nu], &t.e[c * nu..(c + 1) * nu]);
                    let v: f64 = (0..nu).filter(|&i| self.free[i]).map(|i| er[i] * ec[i]).sum();
                    self.jac[r * ne + c] = v / rho + if r == c { 1.0 } else { 0.0 };
                }
            }
            if !active_set::cholesky(&mut self.jac, ne) {
                return (false, iters);
            }
            self.dy.copy_from_slice(&self.f);
            active_set::chol_solve(&self.jac, ne, &mut self.dy);
            let slope: f64 = self.f.iter().zip(&self.dy).map(|(a, b)| a * b).sum();
            self.y_old.copy_from_slice(&self.y);
            let mut step = 1.0;
            let mut accepted = false;
            for _ in 0..30 {
                for r in 0..ne {
                    self.y[r] = self.y_old[r] + step * self.dy[r];
                }
                let th = self.dual_eval(t, rho);
                if th >= theta + 1e-4 * step * slope {
                    theta = th;
                    accepted = true;
                    break;
                }
                step *= 0.5;
            }
            if !accepted {
                break;
            }
        }
        // y = S_H U(y) − d is what the re-check needs (equal to y at convergence); the
        // next stage starts from it.
        for r in 0..ne {
            self.y[r] += self.f[r];
        }
        self.has = self.y.iter().all(|v| v.is_finite());
        (self.has && self.proves_infeasible(t), iters)
    }

    /// At the current y: U(y), its free set, F(y); returns the dual function Θ(y).
    fn dual_eval(&mut self, t: &Terminal<'_>, rho: f64) -> f64 {
        let (nu, ne) = (self.nu, self.ne);
        let mut theta = 0.0;
        for r in 0..ne {
            theta -= 0.5 * self.y[r] * self.y[r] + self.y[r] * t.d[r];
        }
        for i in 0..nu {
            let w: f64 = (0..ne).map(|r| t.e[r * nu + i] * self.y[r]).sum();
            let v = self.u_ref[i] - w / rho;
            let u = v.clamp(t.lo[i], t.hi[i]);
            self.free[i] = v > t.lo[i] && v < t.hi[i];
            self.u[i] = u;
            theta += w * u + 0.5 * rho * (u - self.u_ref[i]).powi(2);
        }
        for r in 0..ne {
            let su: f64 = t.e[r * nu..(r + 1) * nu].iter().zip(&self.u).map(|(a, b)| a * b).sum();
            self.f[r] = su - t.d[r] - self.y[r];
        }
        theta
    }
}
