//! Infeasibility certificates of the hard MPC problem (terminal equality S_H U = d inside
//! the input box): the exact re-check of a stored Farkas vector, and the search for one
//! when neither the active-set solver nor a previous certificate settles the question.

/// Margin of the re-check, relative to the size of the terms it compares: the lower bound
/// of yᵀ(EU − d) over the box must exceed CERT_MARGIN · (Σ_i |w_i|·max(|lo_i|, |hi_i|) +
/// |yᵀd|), w = Eᵀy. Scale-free (E, d, the box and y may each be scaled by anything), and
/// far above the rounding of the sums (~nu·1e-16 of the same size) and above Clarabel's
/// feasibility tolerance (1e-8), so a near-feasible problem is never proven infeasible.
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
    /// box has yᵀ(EU − d) ≥ Σ_i min(w_i·lo_i, w_i·hi_i) − yᵀd, w = Eᵀy; the problem is
    /// proven infeasible if that lower bound (or the same for −y) exceeds the margin
    /// δ = CERT_MARGIN · (Σ_i |w_i|·max(|lo_i|, |hi_i|) + |yᵀd|): relative to the terms
    /// compared, so neither the data's scale nor rounding in the sums decides, and a problem
    /// that is infeasible by less than that (relatively) is left to the solvers.
    pub(crate) fn proves_infeasible(&mut self, t: &Terminal<'_>) -> bool {
        if !self.has {
            return false;
        }
        let (nu, ne) = (self.nu, self.ne);
        if !self.y.iter().any(|&v| v != 0.0) {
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
        let (mut lo_sum, mut hi_sum, mut size) = (0.0, 0.0, yd.abs());
        for i in 0..nu {
            let (a, b) = (self.w[i] * t.lo[i], self.w[i] * t.hi[i]);
            lo_sum += a.min(b);
            hi_sum += a.max(b);
            size += a.abs().max(b.abs());
        }
        let delta = CERT_MARGIN * size;
        let (min_r, max_r) = (lo_sum - yd, hi_sum - yd);
        (min_r > delta || max_r < -delta) && delta.is_finite() && min_r.is_finite() && max_r.is_finite()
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
            if !crate::linalg::cholesky(&mut self.jac, ne) {
                return (false, iters);
            }
            self.dy.copy_from_slice(&self.f);
            crate::linalg::chol_solve(&self.jac, ne, &mut self.dy);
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// A random terminal map: E (ne×nu) with entries of size `se`, the box [−sb, sb]
    /// (shifted per variable by up to half its width) and d = 0 (set by the caller).
    fn terminal(rng: &mut Rng, ne: usize, nu: usize, se: f64, sb: f64) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let e = (0..ne * nu).map(|_| se * rng.normal()).collect();
        let shift: Vec<f64> = (0..nu).map(|_| rng.uniform_range(-0.5, 0.5) * sb).collect();
        let lo = shift.iter().map(|s| s - sb).collect();
        let hi = shift.iter().map(|s| s + sb).collect();
        (e, lo, hi)
    }

    fn matvec(e: &[f64], u: &[f64], ne: usize) -> Vec<f64> {
        let nu = u.len();
        (0..ne).map(|r| (0..nu).map(|j| e[r * nu + j] * u[j]).sum()).collect()
    }

    /// The vertex of the box that maximizes y0ᵀEU, and the size Σ|w_i|·max(|lo_i|, |hi_i|).
    fn extreme_vertex(e: &[f64], lo: &[f64], hi: &[f64], y0: &[f64]) -> (Vec<f64>, f64) {
        let nu = lo.len();
        let w: Vec<f64> = (0..nu).map(|i| (0..y0.len()).map(|r| y0[r] * e[r * nu + i]).sum()).collect();
        let u = (0..nu).map(|i| if w[i] >= 0.0 { hi[i] } else { lo[i] }).collect();
        let size = (0..nu).map(|i| w[i].abs() * lo[i].abs().max(hi[i].abs())).sum();
        (u, size)
    }

    const SCALES: [f64; 5] = [1e-6, 1e-3, 1.0, 1e3, 1e6];

    #[test]
    fn clearly_infeasible_is_proven_at_every_scale() {
        // d beyond the reachable set by 10 % of the terms' size along y0, for E and the box
        // each scaled by 1e-6 … 1e6: the stored y0 proves it, and so does the search.
        let (ne, nu) = (2, 8);
        for (k, &se) in SCALES.iter().enumerate() {
            for (l, &sb) in SCALES.iter().enumerate() {
                let mut rng = Rng::new(10 * k as u64 + l as u64);
                let (e, lo, hi) = terminal(&mut rng, ne, nu, se, sb);
                let y0: Vec<f64> = (0..ne).map(|_| rng.normal()).collect();
                let (u, size) = extreme_vertex(&e, &lo, &hi, &y0);
                let y2: f64 = y0.iter().map(|v| v * v).sum();
                let d: Vec<f64> = matvec(&e, &u, ne).iter().zip(&y0).map(|(v, y)| v + 0.1 * size * y / y2).collect();
                let t = Terminal { e: &e, d: &d, lo: &lo, hi: &hi };
                let mut c = Certificate::new(nu, ne);
                c.store(&y0);
                assert!(c.proves_infeasible(&t), "se {se:e} sb {sb:e}: the stored direction");
                // y0 scaled by anything proves it too (the margin is relative to y as well).
                c.store(&y0.iter().map(|v| v * 1e-9).collect::<Vec<_>>());
                assert!(c.proves_infeasible(&t), "se {se:e} sb {sb:e}: y scaled by 1e-9");
                let mut c = Certificate::new(nu, ne);
                let (proved, _) = c.search(&t, |_| 0.0);
                assert!(proved, "se {se:e} sb {sb:e}: the search");
            }
        }
    }

    #[test]
    fn near_feasible_is_not_proven() {
        // By hand: E = [1e3, 1e3], U in [−1e3, 0]²: E U reaches [−2e6, 0]; d = 1e-4 misses it
        // by 5e-11 of the terms' size, within what rounding of sums of that size and
        // Clarabel's tolerances leave undecided. A margin relative to 1 + |d| (1e-6) took
        // y = −1 as proof.
        let (e, lo, hi, d) = ([1e3, 1e3], [-1e3, -1e3], [0.0, 0.0], [1e-4]);
        let t = Terminal { e: &e, d: &d, lo: &lo, hi: &hi };
        let mut c = Certificate::new(2, 1);
        c.store(&[-1.0]);
        assert!(!c.proves_infeasible(&t));
        // The same with d = 1e3 (5e-4 of the size): proven.
        let d = [1e3];
        assert!(c.proves_infeasible(&Terminal { e: &e, d: &d, lo: &lo, hi: &hi }));

        // Random: d beyond the reachable set by 1e-9 of the terms' size, at every scale;
        // neither the exact separating direction nor the search proves it.
        let (ne, nu) = (2, 8);
        for (k, &se) in SCALES.iter().enumerate() {
            for (l, &sb) in SCALES.iter().enumerate() {
                let mut rng = Rng::new(100 + 10 * k as u64 + l as u64);
                let (e, lo, hi) = terminal(&mut rng, ne, nu, se, sb);
                let y0: Vec<f64> = (0..ne).map(|_| rng.normal()).collect();
                let (u, size) = extreme_vertex(&e, &lo, &hi, &y0);
                let y2: f64 = y0.iter().map(|v| v * v).sum();
                let d: Vec<f64> = matvec(&e, &u, ne).iter().zip(&y0).map(|(v, y)| v + 1e-9 * size * y / y2).collect();
                let t = Terminal { e: &e, d: &d, lo: &lo, hi: &hi };
                let mut c = Certificate::new(nu, ne);
                c.store(&y0);
                assert!(!c.proves_infeasible(&t), "se {se:e} sb {sb:e}: stored direction");
                let mut c = Certificate::new(nu, ne);
                assert!(!c.search(&t, |i| if i % 2 == 0 { lo[i] } else { hi[i] }).0, "se {se:e} sb {sb:e}: search");
            }
        }
    }

    #[test]
    fn feasible_problems_are_never_proven() {
        // d = E U* for U* in the box (interior, or a vertex: the feasible set may be a single
        // corner), random directions y and searches from random starts, at every scale.
        let mut tried = 0;
        for seed in 0..300u64 {
            let mut rng = Rng::new(1000 + seed);
            let (ne, nu) = (1 + rng.below(4), 4 + rng.below(12));
            let (se, sb) = (SCALES[rng.below(5)], SCALES[rng.below(5)]);
            let (e, lo, hi) = terminal(&mut rng, ne, nu, se, sb);
            let u: Vec<f64> = if seed % 2 == 0 {
                (0..nu).map(|i| rng.uniform_range(lo[i], hi[i])).collect()
            } else {
                let y0: Vec<f64> = (0..ne).map(|_| rng.normal()).collect();
                extreme_vertex(&e, &lo, &hi, &y0).0
            };
            let d = matvec(&e, &u, ne);
            let t = Terminal { e: &e, d: &d, lo: &lo, hi: &hi };
            let mut c = Certificate::new(nu, ne);
            for _ in 0..20 {
                let y: Vec<f64> = (0..ne).map(|_| rng.normal() * 10f64.powi(rng.below(13) as i32 - 6)).collect();
                c.store(&y);
                assert!(!c.proves_infeasible(&t), "seed {seed}: y = {y:?}");
                tried += 1;
            }
            let start: Vec<f64> = (0..nu).map(|i| rng.uniform_range(lo[i], hi[i])).collect();
            let mut c = Certificate::new(nu, ne);
            assert!(!c.search(&t, |i| start[i]).0, "seed {seed}: search");
        }
        assert_eq!(tried, 6000);
    }
}
