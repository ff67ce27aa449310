//! The Riccati terminal cost (option `terminal_cost = "riccati"`): the soft problem's
//! terminal term e_w‖Ĉĝ_H − r̄‖²_Q becomes e_w (Ĉĝ_H − r̄)ᵀ W (Ĉĝ_H − r̄), W the infinite-horizon
//! cost-to-go of the MPC's own stage cost under the current model linearized at the set
//! point (the reference code's backup problem weights its terminal state with a DLQR
//! solution; issue 35).
//!
//! Why a reduced model: on the lifted model itself the Riccati equation is often
//! undefined (the `rls` law's fit on the pendulum has modes of modulus 1.084 that the input
//! does not reach) and the lifted set point is not a fixed point of the model
//! (docs/studies/adaptation_any_plant.md, benchmarks/riccati_terminal_prototype.py). In the
//! n states the plan is judged on, the model's local linearization at r̄,
//!
//! ```text
//! A_r = Ĉ Â J,  B_r = Ĉ B̂,  J = ∂ψ/∂x̄ at r̄ (h×n, the lifting's Jacobian, set by the controller)
//! ```
//!
//! is small (n + m ≤ a dozen) and, where the model is faithful near r̄, as stabilizable as
//! the plant's own linearization (what an engineer's LQR is designed on). The stage
//! cost penalizes input *changes* (R) and optionally the input (`input_cost`), so the state
//! is augmented with the last input, s = [e; v] (v = ū_{t−1} − ū_ss), input w = Δū:
//!
//! ```text
//! A_a = [A_r  B_r; 0  I],  B_a = [B_r; I],  Q_a = diag(Q, input_cost),  R_a = diag(R)
//! P   = Q_a + A_aᵀPA_a − A_aᵀPB_a (R_a + B_aᵀPB_a)⁻¹ B_aᵀPA_a
//! ```
//!
//! The terminal cost is then the exact cost-to-go of the linearized model,
//! s_Hᵀ P s_H with s_H = [Ĉĝ_H − r̄; ū_{H−1} − ū_ss], ū_ss the model's steady input at r̄
//! (least squares on B_r ū = r̄ − ĈÂψ(r̄)): on a linear model whose constraints do not bind,
//! the plan's first move is the LQR's at any horizon (tests/test_riccati_terminal.py). The
//! input cost's target is the spec's ū_ref in the stages and ū_ss in P (they agree at a
//! rest point). W, P's state block, is what `Controller::riccati_weight` reports.
//!
//! P is found on every new model by the structure-preserving doubling algorithm
//! (quadratic convergence, as `mako_rs.baselines.linear.dare`; a warm-started Riccati
//! recursion from the last model's solution was tried and did not settle in 6 steps on the
//! GRN, whose closed loop is slow). Only a converged P is used; where it does not converge (no
//! stabilizing solution), the step keeps the output terminal cost and counts a fallback.
//! No allocation after `new`.

use crate::dims::Dims;
use crate::linalg::{chol_solve, cholesky, dot, matvec};

/// Doubling steps at most (quadratic convergence: 8–12 per model on the shipped plants).
const ITER_DOUBLING: u32 = 60;
/// Converged: max |P⁺ − P| ≤ TOL · max(1, max |P⁺|).
const TOL: f64 = 1e-10;
/// Diverged: max |P| above this × max(1, max Q_a).
const BLOWUP: f64 = 1e12;

pub(crate) struct RiccatiTerminal {
    n: usize,
    m: usize,
    h: usize,
    /// Jᵀ (n×h row-major: column k of J contiguous), J = ∂ψ/∂x̄ at r̄.
    jt: Vec<f64>,
    has_jac: bool,
    /// (Â J)ᵀ, n×h.
    ajt: Vec<f64>,
    /// Per row of Ĉ, the observable it selects, if it is a unit row (n).
    sel: Vec<Option<usize>>,
    /// A_a, (n+m)², B_a, (n+m)×m, diag Q_a, diag R_a.
    aa: Vec<f64>,
    ba: Vec<f64>,
    qa: Vec<f64>,
    ra: Vec<f64>,
    p: Vec<f64>,
    /// The doubling algorithm's A_k, G_k, H_k, I + G_k H_k (its LU), [X_A X_G] = W⁻¹[A_k G_k]
    /// (N×2N), the transposes X_Aᵀ, X_Gᵀ, A_kᵀ, and two products (N² each), with the LU's
    /// pivots.
    da: Vec<f64>,
    dg: Vec<f64>,
    dh: Vec<f64>,
    dw: Vec<f64>,
    drhs: Vec<f64>,
    xat: Vec<f64>,
    xgt: Vec<f64>,
    dat: Vec<f64>,
    dt1: Vec<f64>,
    dt2: Vec<f64>,
    piv: Vec<usize>,
    /// W = P's n×n state block, row-major (valid while `active`).
    w: Vec<f64>,
    /// ψ(r̄) (h) and r̄ (n), set with J; Âψ(r̄) (h), scratch.
    psi_ref: Vec<f64>,
    r_ref: Vec<f64>,
    apsi: Vec<f64>,
    /// ū_ss (m): the model's steady input at r̄ (least squares), and its normal equations
    /// (m×m, then its factor).
    uss: Vec<f64>,
    ne: Vec<f64>,
    /// Gᵀ = [S_H; E]ᵀ and (P G)ᵀ (nu×N each, G's columns contiguous) and P s₀ (N): scratch
    /// of the terminal terms.
    gt: Vec<f64>,
    pgt: Vec<f64>,
    ps: Vec<f64>,
    active: bool,
    fallbacks: u64,
    last_iterations: u32,
}

impl RiccatiTerminal {
    /// For n states, m inputs and h observables, the stage weights diag Q (n), diag R (m)
    /// and the input's own weight (m values, or empty).
    pub(crate) fn new(dims: Dims, q: &[f64], r: &[f64], input_cost: &[f64]) -> Self {
        let Dims { n, m, h, horizon } = dims;
        let nn = n + m;
        let mut qa = vec![0.0; nn];
        qa[..n].copy_from_slice(q);
        if !input_cost.is_empty() {
            qa[n..].copy_from_slice(input_cost);
        }
        let mut aa = vec![0.0; nn * nn];
        let mut ba = vec![0.0; nn * m];
        for j in 0..m {
            aa[(n + j) * nn + n + j] = 1.0;
            ba[(n + j) * m + j] = 1.0;
        }
        RiccatiTerminal {
            n,
            m,
            h,
            jt: vec![0.0; n * h],
            has_jac: false,
            ajt: vec![0.0; n * h],
            sel: vec![None; n],
            aa,
            ba,
            qa,
            ra: r.to_vec(),
            p: vec![0.0; nn * nn],
            da: vec![0.0; nn * nn],
            dg: vec![0.0; nn * nn],
            dh: vec![0.0; nn * nn],
            dw: vec![0.0; nn * nn],
            drhs: vec![0.0; nn * 2 * nn],
            xat: vec![0.0; nn * nn],
            xgt: vec![0.0; nn * nn],
            dat: vec![0.0; nn * nn],
            dt1: vec![0.0; nn * nn],
            dt2: vec![0.0; nn * nn],
            piv: vec![0; nn],
            w: vec![0.0; n * n],
            psi_ref: vec![0.0; h],
            r_ref: vec![0.0; n],
            apsi: vec![0.0; h],
            uss: vec![0.0; m],
            ne: vec![0.0; m * m],
            gt: vec![0.0; nn * m * horizon],
            pgt: vec![0.0; nn * m * horizon],
            ps: vec![0.0; nn],
            active: false,
            fallbacks: 0,
            last_iterations: 0,
        }
    }

    /// J (h×n row-major) at the set point r̄ (n), and ψ(r̄) (h).
    pub(crate) fn set_jacobian(&mut self, jac: &[f64], psi_ref: &[f64], r_ref: &[f64]) {
        let (n, h) = (self.n, self.h);
        self.psi_ref.copy_from_slice(psi_ref);
        self.r_ref.copy_from_slice(r_ref);
        for l in 0..h {
            for k in 0..n {
                self.jt[k * h + l] = jac[l * n + k];
            }
        }
        self.has_jac = true;
    }

    /// W (n×n row-major) while the last update converged.
    pub(crate) fn weight(&self) -> Option<&[f64]> {
        self.active.then_some(&self.w[..])
    }

    /// Model updates whose step kept the output terminal cost (no converged solution).
    pub(crate) fn fallbacks(&self) -> u64 {
        self.fallbacks
    }

    /// Riccati iterations of the last update.
    pub(crate) fn last_iterations(&self) -> u32 {
        self.last_iterations
    }

    /// The reduced model of (Â, B̂, Ĉ) and its Riccati solution; true when W is usable.
    pub(crate) fn update(&mut self, a: &[f64], b: &[f64], c: &[f64]) -> bool {
        let (n, m, h, nn) = (self.n, self.m, self.h, self.n + self.m);
        self.active = false;
        self.last_iterations = 0;
        if !self.has_jac {
            return false;
        }
        // A_r = Ĉ (Â J) and B_r = Ĉ B̂ into A_a's and B_a's top rows. Where every row of Ĉ
        // selects one observable (the `rls` law's Ĉ = [I 0]), A_r's rows are those of Â
        // times J (n²h) and ĈÂψ(r̄) those of Âψ(r̄); else (Â J)ᵀ and Âψ(r̄) first (h²n).
        for i in 0..n {
            self.sel[i] = unit_row(&c[i * h..(i + 1) * h]);
        }
        let select = self.sel.iter().all(Option::is_some);
        if !select {
            for i in 0..h {
                let row = &a[i * h..(i + 1) * h];
                for k in 0..n {
                    self.ajt[k * h + i] = dot(row, &self.jt[k * h..(k + 1) * h]);
                }
            }
            crate::linalg::matvec(a, h, h, &self.psi_ref, &mut self.apsi);
        }
        for i in 0..n {
            let ci = &c[i * h..(i + 1) * h];
            let row = self.sel[i].filter(|_| select).map(|j| &a[j * h..(j + 1) * h]);
            for k in 0..n {
                let jk = &self.jt[k * h..(k + 1) * h];
                self.aa[i * nn + k] = match row {
                    Some(aj) => dot(aj, jk),
                    None => dot(ci, &self.ajt[k * h..(k + 1) * h]),
                };
            }
            for j in 0..m {
                let v: f64 = (0..h).map(|l| ci[l] * b[l * m + j]).sum();
                self.aa[i * nn + n + j] = v;
                self.ba[i * m + j] = v;
            }
            // ū_ss's right-hand side r̄ − Ĉ Â ψ(r̄), row i.
            let pred = match row {
                Some(aj) => dot(aj, &self.psi_ref),
                None => dot(ci, &self.apsi),
            };
            self.ps[i] = self.r_ref[i] - pred;
        }
        // ū_ss: B_r ū = r̄ − Ĉ Â ψ(r̄) in the least-squares sense (a tiny ridge where B_r
        // is rank-deficient).
        let mut diag = 0.0f64;
        for p in 0..m {
            for q in 0..m {
                self.ne[p * m + q] = (0..n).map(|i| self.ba[i * m + p] * self.ba[i * m + q]).sum();
            }
            diag = diag.max(self.ne[p * m + p]);
            self.uss[p] = (0..n).map(|i| self.ba[i * m + p] * self.ps[i]).sum();
        }
        for p in 0..m {
            self.ne[p * m + p] += 1e-12 * diag.max(1e-300);
        }
        if !cholesky(&mut self.ne, m) {
            self.uss.fill(0.0);
        } else {
            chol_solve(&self.ne, m, &mut self.uss);
        }
        if !self.aa.iter().chain(&self.ba).chain(&self.uss).all(|v| v.is_finite()) {
            self.fallbacks += 1;
            return false;
        }
        let qmax = self.qa.iter().fold(1.0f64, |a, &v| a.max(v));
        let ok = self.doubling(qmax);
        if !ok {
            self.fallbacks += 1;
            return false;
        }
        for i in 0..n {
            self.w[i * n..(i + 1) * n].copy_from_slice(&self.p[i * nn..i * nn + n]);
        }
        self.active = true;
        true
    }

    /// The terminal cost sᵀPs of s = [e_H; ū_{H−1} − ū_ss] = s₀ + G U, G = [S_H; E] with
    /// S_H[i, (j, p)] = M_{H−1−j}[i, p] (the Markov blocks of `condense`) and E selecting
    /// ū_{H−1}: p_term = 2 GᵀPG (nu×nu), in place of the output cost's 2 S_HᵀQS_H. Call
    /// only while `weight()` is `Some`.
    pub(crate) fn terminal_hessian(&mut self, dims: Dims, markov: &[f64], p_term: &mut [f64]) {
        let Dims { n, m, horizon, .. } = dims;
        let (nu, nn) = (m * horizon, n + m);
        // Gᵀ row (j, p) = column (j, p) of G: [M_{H−1−j}[·, p]; e_p where j = H−1].
        self.gt.fill(0.0);
        for j in 0..horizon {
            let blk = &markov[(horizon - 1 - j) * n * m..(horizon - j) * n * m];
            for p in 0..m {
                let row = &mut self.gt[(j * m + p) * nn..(j * m + p + 1) * nn];
                for (i, g) in row[..n].iter_mut().enumerate() {
                    *g = blk[i * m + p];
                }
            }
        }
        for j in 0..m {
            self.gt[(nu - m + j) * nn + n + j] = 1.0;
        }
        // (P G)ᵀ: P times every column of G; then GᵀPG[a, b] = G[·, a] · (P G)[·, b].
        matvec(&self.p, nn, nn, &self.gt, &mut self.pgt);
        matvec(&self.pgt, nu, nn, &self.gt, p_term);
        for r in 0..nu {
            for c in r..nu {
                let v = p_term[r * nu + c] + p_term[c * nu + r];
                p_term[r * nu + c] = v;
                p_term[c * nu + r] = v;
            }
        }
    }

    /// q_term = 2 GᵀP s₀ (nu), s₀ = [e_H of the free response; −ū_ss], in place of
    /// 2 S_HᵀQe_H. Call only while `weight()` is `Some`.
    pub(crate) fn terminal_gradient(&mut self, dims: Dims, markov: &[f64], e_h: &[f64], q_term: &mut [f64]) {
        let Dims { n, m, horizon, .. } = dims;
        let (nu, nn) = (m * horizon, n + m);
        for i in 0..nn {
            let pi = &self.p[i * nn..(i + 1) * nn];
            self.ps[i] = (0..n).map(|k| pi[k] * e_h[k]).sum::<f64>() - (0..m).map(|j| pi[n + j] * self.uss[j]).sum::<f64>();
        }
        for (col, q) in q_term.iter_mut().enumerate().take(nu) {
            let blk = &markov[(horizon - 1 - col / m) * n * m..];
            let mut v: f64 = (0..n).map(|i| blk[i * m + col % m] * self.ps[i]).sum();
            if col >= nu - m {
                v += self.ps[n + col - (nu - m)];
            }
            *q = 2.0 * v;
        }
    }

    /// The doubling algorithm from (A_a, B_a R_a⁻¹ B_aᵀ, Q_a) into `p`; true if it converged.
    /// Per step: W = I + G H, X = W⁻¹ [A G], H⁺ = H + Aᵀ H X_A, G⁺ = G + A X_G Aᵀ, A⁺ = A X_A.
    fn doubling(&mut self, qmax: f64) -> bool {
        let (m, nn) = (self.m, self.n + self.m);
        let w2 = 2 * nn;
        self.da.copy_from_slice(&self.aa);
        for i in 0..nn {
            for j in 0..nn {
                self.dg[i * nn + j] = (0..m).map(|k| self.ba[i * m + k] * self.ba[j * m + k] / self.ra[k]).sum();
            }
        }
        self.dh.fill(0.0);
        for i in 0..nn {
            self.dh[i * nn + i] = self.qa[i];
        }
        let mut prev = f64::INFINITY;
        for _ in 0..ITER_DOUBLING {
            self.last_iterations += 1;
            mul(&self.dg, &self.dh, &mut self.dw, nn); // G H (H = Hᵀ)
            for i in 0..nn {
                self.dw[i * nn + i] += 1.0;
            }
            for i in 0..nn {
                self.drhs[i * w2..i * w2 + nn].copy_from_slice(&self.da[i * nn..(i + 1) * nn]);
                self.drhs[i * w2 + nn..(i + 1) * w2].copy_from_slice(&self.dg[i * nn..(i + 1) * nn]);
            }
            if !lu_in_place(&mut self.dw, nn, &mut self.piv) {
                return false;
            }
            lu_solve(&self.dw, nn, &self.piv, &mut self.drhs, w2);
            // X_Aᵀ, X_Gᵀ out of [X_A X_G], and Aᵀ.
            for i in 0..nn {
                let row = &self.drhs[i * w2..(i + 1) * w2];
                for j in 0..nn {
                    self.xat[j * nn + i] = row[j];
                    self.xgt[j * nn + i] = row[nn + j];
                    self.dat[j * nn + i] = self.da[i * nn + j];
                }
            }
            // H⁺ = H + Aᵀ (H X_A): dt1 = (H X_A)ᵀ = X_Aᵀ H, dt2 = Aᵀ (H X_A).
            mul(&self.xat, &self.dh, &mut self.dt1, nn);
            mul(&self.dat, &self.dt1, &mut self.dt2, nn);
            let (mut diff, mut big) = (0.0f64, 0.0f64);
            for i in 0..nn {
                for j in 0..nn {
                    let v = 0.5 * (self.dt2[i * nn + j] + self.dt2[j * nn + i]);
                    diff = diff.max(v.abs());
                    let h = self.dh[i * nn + j] + v;
                    big = big.max(h.abs());
                    self.p[i * nn + j] = h; // H⁺ (p is free until the swap below)
                }
            }
            // G⁺ = G + (A X_G) Aᵀ: dt1 = A X_G, dt2 = dt1 Aᵀ.
            mul(&self.da, &self.xgt, &mut self.dt1, nn);
            mul(&self.dt1, &self.da, &mut self.dt2, nn);
            for i in 0..nn {
                for j in 0..nn {
                    self.dg[i * nn + j] += 0.5 * (self.dt2[i * nn + j] + self.dt2[j * nn + i]);
                }
            }
            // A⁺ = A X_A.
            mul(&self.da, &self.xat, &mut self.dt1, nn);
            std::mem::swap(&mut self.da, &mut self.dt1);
            std::mem::swap(&mut self.dh, &mut self.p);
            if !(big.is_finite() && big <= BLOWUP * qmax) {
                return false;
            }
            // Converged when this increment, or the next one predicted from the quadratic
            // convergence (e_{k+1} = e_k³ / e_{k−1}² for e_k = C a^(2^k)), is within TOL:
            // the prediction saves the last doubling step, which would only confirm it.
            let tol = TOL * big.max(1.0);
            if diff <= tol || (prev.is_finite() && diff < prev && diff * (diff / prev) * (diff / prev) <= tol) {
                self.p.copy_from_slice(&self.dh);
                return true;
            }
            prev = diff;
        }
        false
    }
}

/// out = X Y for N×N row-major X and Y, given X and Yᵀ (`linalg::matvec` with the rows of
/// Yᵀ as its matrix and the rows of X as its vectors: out's row j is Y applied from the
/// left to X's row j, i.e. Yᵀ xⱼ).
fn mul(x: &[f64], yt: &[f64], out: &mut [f64], nn: usize) {
    matvec(yt, nn, nn, x, out);
}

/// The index j where `row` is the unit vector e_j, if it is one exactly.
fn unit_row(row: &[f64]) -> Option<usize> {
    let j = row.iter().position(|&v| v != 0.0)?;
    (row[j] == 1.0 && row[j + 1..].iter().all(|&v| v == 0.0)).then_some(j)
}

/// LU with partial pivoting of a small dense n×n matrix in place (row-major); false if
/// singular or not finite.
fn lu_in_place(a: &mut [f64], n: usize, piv: &mut [usize]) -> bool {
    for k in 0..n {
        let (mut p, mut best) = (k, a[k * n + k].abs());
        for i in (k + 1)..n {
            if a[i * n + k].abs() > best {
                (p, best) = (i, a[i * n + k].abs());
            }
        }
        if !(best > 0.0 && best.is_finite()) {
            return false;
        }
        piv[k] = p;
        if p != k {
            for j in 0..n {
                a.swap(k * n + j, p * n + j);
            }
        }
        let inv = 1.0 / a[k * n + k];
        for i in (k + 1)..n {
            let f = a[i * n + k] * inv;
            a[i * n + k] = f;
            for j in (k + 1)..n {
                a[i * n + j] -= f * a[k * n + j];
            }
        }
    }
    true
}

/// Solve (LU) X = B in place for the `cols` columns of B (n×cols row-major).
fn lu_solve(lu: &[f64], n: usize, piv: &[usize], b: &mut [f64], cols: usize) {
    for k in 0..n {
        if piv[k] != k {
            for j in 0..cols {
                b.swap(k * cols + j, piv[k] * cols + j);
            }
        }
    }
    // Row operations on whole rows of B (contiguous: they vectorize).
    for i in 1..n {
        let (done, rest) = b.split_at_mut(i * cols);
        let row = &mut rest[..cols];
        for k in 0..i {
            let f = lu[i * n + k];
            for (x, y) in row.iter_mut().zip(&done[k * cols..(k + 1) * cols]) {
                *x -= f * y;
            }
        }
    }
    for i in (0..n).rev() {
        let (head, tail) = b.split_at_mut((i + 1) * cols);
        let row = &mut head[i * cols..];
        for k in (i + 1)..n {
            let f = lu[i * n + k];
            for (x, y) in row.iter_mut().zip(&tail[(k - i - 1) * cols..(k - i) * cols]) {
                *x -= f * y;
            }
        }
        let inv = 1.0 / lu[i * n + i];
        for x in row.iter_mut() {
            *x *= inv;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The augmented equation's state block against scipy.linalg.solve_discrete_are on
    /// A_a, B_a, Q_a, R_a built by hand (values printed by scipy 1.x, to 1e-8 relative).
    #[test]
    fn the_state_block_matches_scipy() {
        // n = m = h = 1, ψ = identity (J = 1), Ĉ = 1: A_r = 1.2, B_r = 0.5, Q = 2, R = 0.3.
        let mut rt = RiccatiTerminal::new(Dims { n: 1, m: 1, h: 1, horizon: 2 }, &[2.0], &[0.3], &[]);
        rt.set_jacobian(&[1.0], &[0.0], &[0.0]);
        assert!(rt.update(&[1.2], &[0.5], &[1.0]));
        let w = rt.weight().unwrap()[0];
        assert!((w - 3.326238685324281).abs() <= 1e-8 * w, "{w}");
        // n = m = 2 with an input cost, through a lifting: h = 3, ψ(x) = [x; 0], Ĉ = [I 0],
        // Â = [A_r 0; 0 0.5], B̂ = [B_r; 1 1], so Ĉ Â J = A_r and Ĉ B̂ = B_r.
        let ar = [1.6327352971081461, -2.0445320250513457, 0.3344790773806231, -0.4542156849023439];
        let br = [-0.45264929211044586, -0.2155971630897659, -2.019986129147251, -0.23193237764418947];
        let a = [ar[0], ar[1], 0.0, ar[2], ar[3], 0.0, 0.0, 0.0, 0.5];
        let b = [br[0], br[1], br[2], br[3], 1.0, 1.0];
        let c = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0];
        let jac = [1.0, 0.0, 0.0, 1.0, 0.0, 0.0];
        let mut rt = RiccatiTerminal::new(Dims { n: 2, m: 2, h: 3, horizon: 4 }, &[1.0, 0.5], &[0.2, 0.1], &[0.05, 0.0]);
        rt.set_jacobian(&jac, &[0.0; 3], &[0.0; 2]);
        assert!(rt.update(&a, &b, &c));
        let want = [3.7471601098367753, -3.4234562343163626, -3.4234562343163626, 4.766382518075938];
        for (w, v) in rt.weight().unwrap().iter().zip(want) {
            assert!((w - v).abs() <= 1e-8 * v.abs(), "{w} vs {v}");
        }
    }

    #[test]
    fn an_unreachable_unstable_mode_falls_back() {
        // x1⁺ = 1.1 x1 (no input), x2⁺ = x2 + u: no stabilizing solution with Q on x1.
        let a = [1.1, 0.0, 0.0, 1.0];
        let b = [0.0, 1.0];
        let c = [1.0, 0.0, 0.0, 1.0];
        let mut rt = RiccatiTerminal::new(Dims { n: 2, m: 1, h: 2, horizon: 2 }, &[1.0, 1.0], &[0.1], &[]);
        rt.set_jacobian(&[1.0, 0.0, 0.0, 1.0], &[0.0; 2], &[0.0; 2]);
        assert!(!rt.update(&a, &b, &c));
        assert!(rt.weight().is_none());
        assert_eq!(rt.fallbacks(), 1);
        // The same plant with the mode stable: solved.
        let a2 = [0.9, 0.0, 0.0, 1.0];
        assert!(rt.update(&a2, &b, &c));
        assert!(rt.last_iterations() < ITER_DOUBLING, "{}", rt.last_iterations());
        assert_eq!(rt.fallbacks(), 1);
    }

    #[test]
    fn without_a_jacobian_nothing_is_used() {
        let mut rt = RiccatiTerminal::new(Dims { n: 1, m: 1, h: 1, horizon: 2 }, &[1.0], &[1.0], &[]);
        assert!(!rt.update(&[0.5], &[1.0], &[1.0]));
        assert!(rt.weight().is_none());
    }
}
