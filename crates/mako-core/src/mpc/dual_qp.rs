//! A dense dual active-set QP solver for problems with general inequality rows (the
//! constrained MPC, `constraints`):
//!
//! ```text
//! min ½xᵀPx + qᵀx   s.t.  lo ≤ x ≤ hi (±∞ allowed),   E x = d,   G x ≤ h
//! ```
//!
//! with P symmetric positive definite (the MPC's P is, `MpcConfig::validate`; a slack's
//! block has its quadratic weight).
//!
//! Method: Goldfarb and Idnani (1983), "A numerically stable dual method for solving
//! strictly convex quadratic programs", in the form of Powell's and quadprog's
//! implementations. It starts from the unconstrained minimum −P⁻¹q and adds one violated
//! constraint at a time, dropping an active one when its multiplier would turn negative;
//! every iterate is dual feasible, so the first primal-feasible point is the optimum. The
//! active normals N are kept as J = L⁻ᵀQ and the upper triangular R of QR(L⁻¹N) (P = LLᵀ),
//! updated by Givens rotations: adding or dropping a constraint costs O(nv²), no
//! refactorization. The method is finite; a step that no constraint limits and no primal
//! direction exists for is a proof that the constraints are inconsistent (`Infeasible`).
//!
//! In floating point a point is accepted (`Solved`) only when its relative KKT residual
//! (`kkt_residual`) is within `KKT_TOL`, the active-set solver's tolerance. Everything is
//! preallocated for the largest problem at construction; `solve` allocates nothing.

use super::active_set::KKT_TOL;
use crate::linalg;

/// What one solve ended with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DualStatus {
    /// Primal feasible, dual feasible, and the KKT residual within `KKT_TOL`.
    Solved,
    /// The constraints are inconsistent (a step no constraint limits and no primal
    /// direction for the violated constraint).
    Infeasible,
    /// The iteration cap was reached.
    MaxIterations,
    /// P is not positive definite, or the equality rows are linearly dependent.
    Factorization,
    /// The iteration ended but its point fails the KKT check (rounding).
    Inaccurate,
}

/// Rows of a dense block: `rows`×`stride` row-major, of which the first `cols` columns are
/// read (the rest of a row is zero: a row written for fewer variables than the problem has).
#[derive(Clone, Copy)]
pub struct Rows<'a> {
    pub a: &'a [f64],
    pub rhs: &'a [f64],
    pub stride: usize,
    pub cols: usize,
}

impl<'a> Rows<'a> {
    pub const NONE: Rows<'static> = Rows { a: &[], rhs: &[], stride: 0, cols: 0 };
    fn len(&self) -> usize {
        self.rhs.len()
    }
    fn row(&self, r: usize) -> &'a [f64] {
        &self.a[r * self.stride..r * self.stride + self.cols]
    }
}

/// One problem: P (nv×nv row-major), q, the box, the equality rows E x = d and the
/// inequality rows G x ≤ h.
#[derive(Clone, Copy)]
pub struct DenseQp<'a> {
    pub nv: usize,
    pub p: &'a [f64],
    pub q: &'a [f64],
    pub lo: &'a [f64],
    pub hi: &'a [f64],
    pub eq: Rows<'a>,
    pub ineq: Rows<'a>,
}

/// A constraint in the method's form nᵀx ≥ b (equalities nᵀx = b): an id is an equality
/// row (< n_eq), a bound (2·var [+1 for the upper]) or an inequality row.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum Con {
    Eq(usize),
    Lower(usize),
    Upper(usize),
    Row(usize),
}

/// Relative primal-feasibility tolerance of the violation test (per constraint, relative to
/// 1 + |b| + Σ|n_i x_i|).
const FEAS_TOL: f64 = 1e-10;

pub struct DualQp {
    nv_max: usize,
    ineq_max: usize,
    /// Jᵀ (row j = column j of J), nv×nv with leading dimension nv_max.
    jt: Vec<f64>,
    /// R upper triangular, column k = the k-th active constraint, leading dimension nv_max.
    r: Vec<f64>,
    r_norm: f64,
    d: Vec<f64>,
    z: Vec<f64>,
    rv: Vec<f64>,
    /// Multipliers of the active constraints (and, at index q, of the one being added).
    u: Vec<f64>,
    active: Vec<Con>,
    /// Per bound (2·nv) and inequality row: active, or excluded after a dependent add.
    bound_active: Vec<bool>,
    row_active: Vec<bool>,
    excluded_bound: Vec<bool>,
    excluded_row: Vec<bool>,
    x: Vec<f64>,
    /// Scratch: the constraint's normal for dense rows (nv).
    grad: Vec<f64>,
    /// Relative KKT residual of the last point (NaN when the iteration did not finish).
    pub last_residual: f64,
}

impl DualQp {
    /// A solver for up to `nv_max` variables and `ineq_max` inequality rows.
    pub fn new(nv_max: usize, ineq_max: usize) -> Self {
        let nv = nv_max.max(1);
        DualQp {
            nv_max: nv,
            ineq_max,
            jt: vec![0.0; nv * nv],
            r: vec![0.0; nv * nv],
            r_norm: 1.0,
            d: vec![0.0; nv],
            z: vec![0.0; nv],
            rv: vec![0.0; nv + 1],
            u: vec![0.0; nv + 1],
            active: Vec::with_capacity(nv + 1),
            bound_active: vec![false; 2 * nv],
            row_active: vec![false; ineq_max],
            excluded_bound: vec![false; 2 * nv],
            excluded_row: vec![false; ineq_max],
            x: vec![0.0; nv],
            grad: vec![0.0; nv],
            last_residual: f64::NAN,
        }
    }

    /// The last point (valid after `Solved`), nv values.
    pub fn x(&self) -> &[f64] {
        &self.x
    }

    /// Solve from the unconstrained minimum; returns the status and the number of
    /// constraints added or dropped.
    #[cfg(test)]
    pub fn solve(&mut self, qp: &DenseQp<'_>, max_iter: u32) -> (DualStatus, u32) {
        self.solve_from(qp, &[], max_iter)
    }

    /// Solve, starting from the inequalities `warm` (a guess of the active set: the box-only
    /// problem's active bounds, or the previous step's active set shifted by one stage).
    /// They are added first as equalities, so the point is the minimum with them active;
    /// then, while one of their multipliers is negative, the most negative is dropped and
    /// the point moves to the minimum without it (x − u_k z, the multipliers + u_k r: the
    /// reverse of an add). That leaves a dual-feasible iterate, from which the method goes
    /// on as from any other; a good guess saves most of the adds and drops of a start from
    /// the unconstrained minimum. Constraints of the guess that do not exist (an infinite
    /// bound, a row out of range) or depend on earlier ones are skipped.
    pub fn solve_from(&mut self, qp: &DenseQp<'_>, warm: &[Con], max_iter: u32) -> (DualStatus, u32) {
        let (st, it) = self.solve_guessed(qp, warm, max_iter);
        if warm.is_empty() || matches!(st, DualStatus::Solved | DualStatus::Infeasible) {
            return (st, it);
        }
        // A guess can leave an ill-conditioned start whose rounding the method does not
        // recover from (measured on the cartpole with a track bound: 51 of 1864
        // constrained steps); from the unconstrained minimum it usually does (4 of 1864).
        let (st, it2) = self.solve_guessed(qp, &[], max_iter);
        (st, it + it2)
    }

    fn solve_guessed(&mut self, qp: &DenseQp<'_>, warm: &[Con], max_iter: u32) -> (DualStatus, u32) {
        let nv = qp.nv;
        assert!(nv <= self.nv_max && qp.ineq.len() <= self.ineq_max && qp.eq.len() <= nv);
        self.last_residual = f64::NAN;
        if !self.factor(qp) {
            return (DualStatus::Factorization, 0);
        }
        self.active.clear();
        self.bound_active[..2 * nv].iter_mut().for_each(|b| *b = false);
        self.excluded_bound[..2 * nv].iter_mut().for_each(|b| *b = false);
        let nr = qp.ineq.len();
        self.row_active[..nr].iter_mut().for_each(|b| *b = false);
        self.excluded_row[..nr].iter_mut().for_each(|b| *b = false);
        self.r_norm = 1.0;
        let mut iters = 0u32;
        // Equalities first, each with a full step; then the guess, the same way.
        for i in 0..qp.eq.len() {
            if !self.add_as_equality(qp, Con::Eq(i)) {
                return (DualStatus::Factorization, iters);
            }
        }
        let n_eq = qp.eq.len();
        for &c in warm {
            let exists = match c {
                Con::Lower(i) => i < nv && qp.lo[i].is_finite() && !self.bound_active[2 * i],
                Con::Upper(i) => i < nv && qp.hi[i].is_finite() && !self.bound_active[2 * i + 1],
                Con::Row(r) => r < nr && !self.row_active[r],
                Con::Eq(_) => false,
            };
            if exists && self.active.len() < nv {
                iters += 1;
                self.add_guess(qp, c);
            }
        }
        // Dual feasibility of the guess: drop the most negative multiplier until none is.
        loop {
            let q = self.active.len();
            let scale = self.u[..q].iter().fold(1.0f64, |a, u| a.max(u.abs()));
            let worst = (n_eq..q).min_by(|&a, &b| self.u[a].total_cmp(&self.u[b]));
            let Some(k) = worst.filter(|&k| self.u[k] < -1e-12 * scale) else { break };
            if iters >= max_iter {
                return (DualStatus::MaxIterations, iters);
            }
            iters += 1;
            let (c, uk) = (self.active[k], self.u[k]);
            self.delete_constraint(nv, k);
            let q = self.active.len();
            self.compute_d(qp, c);
            self.update_z(nv, q);
            self.update_r(q);
            for i in 0..nv {
                self.x[i] -= uk * self.z[i];
            }
            for i in 0..q {
                self.u[i] += uk * self.rv[i];
            }
            self.u[q] = 0.0;
        }
        for u in &mut self.u[n_eq..self.active.len()] {
            *u = u.max(0.0);
        }
        let status = loop {
            if iters >= max_iter {
                break DualStatus::MaxIterations;
            }
            // Step 1: the most violated inequality (relative to its size).
            let Some((p, _)) = self.most_violated(qp) else {
                break DualStatus::Solved;
            };
            let mut s_p = self.slack(qp, p);
            self.u[self.active.len()] = 0.0;
            // Step 2: until p is added.
            let outcome = loop {
                iters += 1;
                if iters > max_iter {
                    break Some(DualStatus::MaxIterations);
                }
                let q = self.active.len();
                self.compute_d(qp, p);
                self.update_z(nv, q);
                self.update_r(q);
                // Partial step: the active inequality whose multiplier reaches 0 first.
                let (mut t1, mut drop) = (f64::INFINITY, usize::MAX);
                for k in n_eq..q {
                    if self.rv[k] > 0.0 {
                        let t = self.u[k] / self.rv[k];
                        if t < t1 {
                            (t1, drop) = (t, k);
                        }
                    }
                }
                let zn: f64 = self.d[q..nv].iter().map(|v| v * v).sum();
                let dn: f64 = self.d[..nv].iter().map(|v| v * v).sum();
                // No primal direction when the normal lies (to rounding) in the span of the
                // active ones: the same test `add_constraint` applies, with a margin, so that a
                // nearly dependent constraint takes dual steps instead of a full step it could
                // not then be added after.
                let t2 = if !self.dependent(zn, dn) { -s_p / zn } else { f64::INFINITY };
                let t = t1.min(t2);
                if !t.is_finite() {
                    break Some(DualStatus::Infeasible);
                }
                for k in 0..q {
                    self.u[k] -= t * self.rv[k];
                }
                self.u[q] += t;
                if t2.is_finite() {
                    for k in 0..nv {
                        self.x[k] += t * self.z[k];
                    }
                }
                if t == t2 {
                    if self.add_constraint(nv, q) {
                        self.active.push(p);
                        self.set_active(p, true);
                    } else {
                        // Dependent on the active set (rounding): leave it out.
                        self.u[q] = 0.0;
                        match p {
                            Con::Lower(i) => self.excluded_bound[2 * i] = true,
                            Con::Upper(i) => self.excluded_bound[2 * i + 1] = true,
                            Con::Row(r) => self.excluded_row[r] = true,
                            Con::Eq(_) => {}
                        }
                    }
                    break None;
                }
                self.delete_constraint(nv, drop);
                if t2.is_finite() {
                    s_p = self.slack(qp, p);
                }
            };
            if let Some(st) = outcome {
                break st;
            }
        };
        let status = if status == DualStatus::Solved {
            let res = self.kkt_residual(qp);
            self.last_residual = res;
            if res.is_finite() && res <= KKT_TOL {
                DualStatus::Solved
            } else {
                DualStatus::Inaccurate
            }
        } else {
            status
        };
        (status, iters)
    }

    /// Add `c` with a full step to its boundary, whatever the sign its multiplier gets (an
    /// equality, or a guessed active inequality). False if it depends on the active ones.
    fn add_as_equality(&mut self, qp: &DenseQp<'_>, c: Con) -> bool {
        self.add_full_step(qp, c, false)
    }

    /// A guessed active constraint, added as an equality unless it is nearly dependent on
    /// the ones before it (its normal's part outside their span below 1e-4 of its size):
    /// a full step along a nearly dependent normal is huge and ruins the multipliers, and
    /// the method itself adds such a constraint safely later if it is violated.
    fn add_guess(&mut self, qp: &DenseQp<'_>, c: Con) -> bool {
        self.add_full_step(qp, c, true)
    }

    fn add_full_step(&mut self, qp: &DenseQp<'_>, c: Con, strict: bool) -> bool {
        let nv = qp.nv;
        let q = self.active.len();
        self.compute_d(qp, c);
        self.update_z(nv, q);
        self.update_r(q);
        let s = self.slack(qp, c);
        let zn: f64 = self.d[q..nv].iter().map(|v| v * v).sum();
        let dn: f64 = self.d[..nv].iter().map(|v| v * v).sum();
        if zn.is_nan() || self.dependent(zn, dn) || (strict && zn < 1e-8 * dn) {
            return false;
        }
        let t2 = -s / zn;
        for k in 0..nv {
            self.x[k] += t2 * self.z[k];
        }
        for k in 0..q {
            self.u[k] -= t2 * self.rv[k];
        }
        self.u[q] = t2;
        if !self.add_constraint(nv, q) {
            return false;
        }
        self.active.push(c);
        self.set_active(c, true);
        true
    }

    /// The constraint whose d = Jᵀn has ‖d₂‖² = `zn` (its part outside the active normals'
    /// span) and ‖d‖² = `dn` counts as dependent on the active ones: ‖d₂‖ below 1e3·ε of the
    /// larger of ‖d‖ and R's largest diagonal (`add_constraint`'s own test is ε·R's).
    fn dependent(&self, zn: f64, dn: f64) -> bool {
        let tol = 1e3 * f64::EPSILON * self.r_norm.max(dn.sqrt());
        zn.is_nan() || zn.sqrt() <= tol
    }

    /// The active set of the last solve (equalities first).
    pub fn active(&self) -> &[Con] {
        &self.active
    }

    /// P = LLᵀ, Jᵀ = L⁻¹ (row j of Jᵀ: column j of J = L⁻ᵀ), x = −P⁻¹q = −J Jᵀ q.
    fn factor(&mut self, qp: &DenseQp<'_>) -> bool {
        let (nv, ld) = (qp.nv, self.nv_max);
        // The lower triangle of P into r (as scratch), factored in place.
        for i in 0..nv {
            for j in 0..=i {
                self.r[i * ld + j] = qp.p[i * nv + j];
            }
        }
        if !linalg::cholesky_in_place(&mut self.r, nv, ld) {
            return false;
        }
        // L⁻¹ by forward substitution, column by column: Jᵀ[j][c] = (L⁻¹)[j][c].
        for c in 0..nv {
            for j in 0..nv {
                let v = if j < c {
                    0.0
                } else {
                    let mut s = if j == c { 1.0 } else { 0.0 };
                    for k in c..j {
                        s -= self.r[j * ld + k] * self.jt[k * ld + c];
                    }
                    s / self.r[j * ld + j]
                };
                self.jt[j * ld + c] = v;
            }
        }
        // x = −J (Jᵀ q)
        for j in 0..nv {
            self.d[j] = linalg::dot(&self.jt[j * ld..j * ld + nv], &qp.q[..nv]);
        }
        self.x[..nv].iter_mut().for_each(|v| *v = 0.0);
        for j in 0..nv {
            let dj = self.d[j];
            let row = &self.jt[j * ld..j * ld + nv];
            for (xk, &jk) in self.x[..nv].iter_mut().zip(row) {
                *xk -= dj * jk;
            }
        }
        self.r[..ld * ld].iter_mut().for_each(|v| *v = 0.0);
        self.x[..nv].iter().all(|v| v.is_finite())
    }

    /// d = Jᵀ n for the constraint's normal n.
    fn compute_d(&mut self, qp: &DenseQp<'_>, c: Con) {
        let (nv, ld) = (qp.nv, self.nv_max);
        match c {
            Con::Lower(i) | Con::Upper(i) => {
                let s = if matches!(c, Con::Lower(_)) { 1.0 } else { -1.0 };
                for j in 0..nv {
                    self.d[j] = s * self.jt[j * ld + i];
                }
            }
            Con::Eq(r) | Con::Row(r) => {
                let (row, sign) = if let Con::Eq(_) = c { (qp.eq.row(r), 1.0) } else { (qp.ineq.row(r), -1.0) };
                let k = row.len();
                for j in 0..nv {
                    self.d[j] = sign * linalg::dot(&self.jt[j * ld..j * ld + k], row);
                }
            }
        }
    }

    /// z = J₂ d₂ = Σ_{j ≥ q} d_j · (column j of J): the primal step direction.
    fn update_z(&mut self, nv: usize, q: usize) {
        let ld = self.nv_max;
        self.z[..nv].iter_mut().for_each(|v| *v = 0.0);
        for j in q..nv {
            let dj = self.d[j];
            if dj != 0.0 {
                for (zk, &jk) in self.z[..nv].iter_mut().zip(&self.jt[j * ld..j * ld + nv]) {
                    *zk += dj * jk;
                }
            }
        }
    }

    /// r = R⁻¹ d₁ (R's leading q×q block): the change of the active multipliers.
    fn update_r(&mut self, q: usize) {
        let ld = self.nv_max;
        for i in (0..q).rev() {
            let mut s = self.d[i];
            for k in i + 1..q {
                s -= self.r[i * ld + k] * self.rv[k];
            }
            self.rv[i] = s / self.r[i * ld + i];
        }
    }

    /// Rotate d's components q+1.. into component q (J's columns with them); R gains column
    /// q. False if the new diagonal is negligible (the normal depends on the active ones).
    fn add_constraint(&mut self, nv: usize, q: usize) -> bool {
        let ld = self.nv_max;
        for j in (q + 1..nv).rev() {
            let (cc, ss) = (self.d[j - 1], self.d[j]);
            let h = (cc * cc + ss * ss).sqrt();
            if h == 0.0 {
                continue;
            }
            self.d[j] = 0.0;
            let (mut cc, mut ss) = (cc / h, ss / h);
            if cc < 0.0 {
                cc = -cc;
                ss = -ss;
                self.d[j - 1] = -h;
            } else {
                self.d[j - 1] = h;
            }
            let xny = ss / (1.0 + cc);
            let (a, b) = self.jt.split_at_mut(j * ld);
            let (cj1, cj) = (&mut a[(j - 1) * ld..(j - 1) * ld + nv], &mut b[..nv]);
            for k in 0..nv {
                let (t1, t2) = (cj1[k], cj[k]);
                cj1[k] = t1 * cc + t2 * ss;
                cj[k] = xny * (t1 + cj1[k]) - t2;
            }
        }
        for i in 0..=q {
            self.r[i * ld + q] = self.d[i];
        }
        let diag = self.d[q].abs();
        if diag <= f64::EPSILON * self.r_norm {
            for i in 0..=q {
                self.r[i * ld + q] = 0.0;
            }
            return false;
        }
        self.r_norm = self.r_norm.max(diag);
        true
    }

    /// Drop the active constraint at position `k` (its multiplier and R's column), and
    /// restore R's triangle by Givens rotations (applied to J's columns too). The
    /// multiplier at index q (of the constraint being added) moves down with the rest.
    fn delete_constraint(&mut self, nv: usize, k: usize) {
        let ld = self.nv_max;
        let q = self.active.len();
        let c = self.active.remove(k); // shifts in place: no allocation
        self.set_active(c, false);
        for i in k..q - 1 {
            self.u[i] = self.u[i + 1];
            for row in 0..q {
                self.r[row * ld + i] = self.r[row * ld + i + 1];
            }
        }
        self.u[q - 1] = self.u[q];
        self.u[q] = 0.0;
        for row in 0..q {
            self.r[row * ld + q - 1] = 0.0;
        }
        let q = q - 1;
        for j in k..q {
            let (cc, ss) = (self.r[j * ld + j], self.r[(j + 1) * ld + j]);
            let h = (cc * cc + ss * ss).sqrt();
            if h == 0.0 {
                continue;
            }
            let (mut cc, mut ss) = (cc / h, ss / h);
            self.r[(j + 1) * ld + j] = 0.0;
            if cc < 0.0 {
                self.r[j * ld + j] = -h;
                cc = -cc;
                ss = -ss;
            } else {
                self.r[j * ld + j] = h;
            }
            let xny = ss / (1.0 + cc);
            for col in j + 1..q {
                let (t1, t2) = (self.r[j * ld + col], self.r[(j + 1) * ld + col]);
                self.r[j * ld + col] = t1 * cc + t2 * ss;
                self.r[(j + 1) * ld + col] = xny * (t1 + self.r[j * ld + col]) - t2;
            }
            let (a, b) = self.jt.split_at_mut((j + 1) * ld);
            let (cj, cj1) = (&mut a[j * ld..j * ld + nv], &mut b[..nv]);
            for kk in 0..nv {
                let (t1, t2) = (cj[kk], cj1[kk]);
                cj[kk] = t1 * cc + t2 * ss;
                cj1[kk] = xny * (cj[kk] + t1) - t2;
            }
        }
    }

    fn set_active(&mut self, c: Con, on: bool) {
        match c {
            Con::Lower(i) => self.bound_active[2 * i] = on,
            Con::Upper(i) => self.bound_active[2 * i + 1] = on,
            Con::Row(r) => self.row_active[r] = on,
            Con::Eq(_) => {}
        }
    }

    /// nᵀx − b of a constraint (≥ 0 when satisfied; = 0 for an equality).
    fn slack(&self, qp: &DenseQp<'_>, c: Con) -> f64 {
        match c {
            Con::Lower(i) => self.x[i] - qp.lo[i],
            Con::Upper(i) => qp.hi[i] - self.x[i],
            Con::Eq(r) => linalg::dot(qp.eq.row(r), &self.x[..qp.eq.cols]) - qp.eq.rhs[r],
            Con::Row(r) => qp.ineq.rhs[r] - linalg::dot(qp.ineq.row(r), &self.x[..qp.ineq.cols]),
        }
    }

    /// The inactive, not excluded inequality with the largest relative violation, if any
    /// is violated beyond `FEAS_TOL`.
    fn most_violated(&self, qp: &DenseQp<'_>) -> Option<(Con, f64)> {
        let mut best: Option<(Con, f64)> = None;
        let mut consider = |c: Con, viol: f64, scale: f64| {
            let rel = viol / scale;
            if viol > FEAS_TOL * scale && best.is_none_or(|(_, b)| rel > b) {
                best = Some((c, rel));
            }
        };
        for i in 0..qp.nv {
            let xi = self.x[i];
            if qp.lo[i].is_finite() && !self.bound_active[2 * i] && !self.excluded_bound[2 * i] {
                consider(Con::Lower(i), qp.lo[i] - xi, 1.0 + qp.lo[i].abs());
            }
            if qp.hi[i].is_finite() && !self.bound_active[2 * i + 1] && !self.excluded_bound[2 * i + 1] {
                consider(Con::Upper(i), xi - qp.hi[i], 1.0 + qp.hi[i].abs());
            }
        }
        for r in 0..qp.ineq.len() {
            if self.row_active[r] || self.excluded_row[r] {
                continue;
            }
            let row = qp.ineq.row(r);
            let (mut gx, mut size) = (0.0, 0.0);
            for (a, b) in row.iter().zip(&self.x) {
                gx += a * b;
                size += (a * b).abs();
            }
            let h = qp.ineq.rhs[r];
            consider(Con::Row(r), gx - h, 1.0 + h.abs() + size);
        }
        best
    }

    /// The relative KKT residual of the current point: stationarity P x + q − Σ u_k n_k
    /// relative to the size of its terms, the multipliers' signs (≥ 0 for inequalities:
    /// kept by the method), and primal feasibility of every constraint relative to
    /// 1 + |b| + Σ|n_i x_i|. NaN if anything is not finite.
    fn kkt_residual(&mut self, qp: &DenseQp<'_>) -> f64 {
        let nv = qp.nv;
        for (o, x) in self.z[..nv].iter_mut().zip(qp.q) {
            *o = x.abs(); // the size of ∇L's terms, per variable
        }
        let mut scale = 0.0f64;
        for i in 0..nv {
            let row = &qp.p[i * nv..(i + 1) * nv];
            self.grad[i] = qp.q[i] + linalg::dot(row, &self.x[..nv]);
            self.z[i] += row.iter().zip(&self.x).map(|(a, b)| (a * b).abs()).sum::<f64>();
        }
        let mut sign = 0.0f64;
        for (k, &c) in self.active.iter().enumerate() {
            let u = self.u[k];
            if !matches!(c, Con::Eq(_)) {
                sign = sign.max(-u);
            }
            match c {
                Con::Lower(i) => {
                    self.grad[i] -= u;
                    self.z[i] += u.abs();
                }
                Con::Upper(i) => {
                    self.grad[i] += u;
                    self.z[i] += u.abs();
                }
                Con::Eq(r) | Con::Row(r) => {
                    let (row, s) = if let Con::Eq(_) = c { (qp.eq.row(r), 1.0) } else { (qp.ineq.row(r), -1.0) };
                    for (j, &a) in row.iter().enumerate() {
                        self.grad[j] -= s * u * a;
                        self.z[j] += (u * a).abs();
                    }
                }
            }
        }
        for i in 0..nv {
            scale = scale.max(self.z[i]);
        }
        let stat = self.grad[..nv].iter().fold(0.0f64, |a, g| a.max(g.abs()));
        let mut res = (if scale > 0.0 { stat / scale } else { stat }).max(if scale > 0.0 { sign / scale } else { sign });

        for i in 0..nv {
            let xi = self.x[i];
            if qp.lo[i].is_finite() {
                res = res.max((qp.lo[i] - xi) / (1.0 + qp.lo[i].abs()));
            }
            if qp.hi[i].is_finite() {
                res = res.max((xi - qp.hi[i]) / (1.0 + qp.hi[i].abs()));
            }
        }
        for (rows, is_eq) in [(qp.eq, true), (qp.ineq, false)] {
            for r in 0..rows.len() {
                let row = rows.row(r);
                let (mut ax, mut size) = (0.0, 0.0);
                for (a, b) in row.iter().zip(&self.x) {
                    ax += a * b;
                    size += (a * b).abs();
                }
                let b = rows.rhs[r];
                let v = if is_eq { (ax - b).abs() } else { (ax - b).max(0.0) };
                res = res.max(v / (1.0 + b.abs() + size));
            }
        }
        let finite = self.x[..nv].iter().all(|v| v.is_finite()) && self.u[..self.active.len()].iter().all(|v| v.is_finite());
        if res.is_finite() && finite {
            res
        } else {
            f64::NAN
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    fn gram(rng: &mut Rng, nv: usize, shift: f64) -> Vec<f64> {
        let g: Vec<f64> = (0..nv * nv).map(|_| rng.normal()).collect();
        let mut p = vec![0.0; nv * nv];
        for a in 0..nv {
            for b in 0..nv {
                p[a * nv + b] = (0..nv).map(|c| g[a * nv + c] * g[b * nv + c]).sum::<f64>() + if a == b { shift } else { 0.0 };
            }
        }
        p
    }

    #[test]
    fn by_hand() {
        // min ½‖x‖² − 2x₀ − 2x₁ s.t. x₀ + x₁ ≤ 1, x₀ ≤ 0.8: x = (0.5, 0.5).
        let p = [1.0, 0.0, 0.0, 1.0];
        let g = [1.0, 1.0];
        let qp = DenseQp {
            nv: 2,
            p: &p,
            q: &[-2.0, -2.0],
            lo: &[f64::NEG_INFINITY; 2],
            hi: &[0.8, f64::INFINITY],
            eq: Rows::NONE,
            ineq: Rows { a: &g, rhs: &[1.0], stride: 2, cols: 2 },
        };
        let mut s = DualQp::new(2, 1);
        let (st, _) = s.solve(&qp, 50);
        assert_eq!(st, DualStatus::Solved);
        assert!((s.x()[0] - 0.5).abs() < 1e-14 && (s.x()[1] - 0.5).abs() < 1e-14, "{:?}", s.x());
        // With x₀ − x₁ = 0.4 as well: x = (0.7, 0.3).
        let qp = DenseQp { eq: Rows { a: &[1.0, -1.0], rhs: &[0.4], stride: 2, cols: 2 }, ..qp };
        let (st, _) = s.solve(&qp, 50);
        assert_eq!(st, DualStatus::Solved);
        assert!((s.x()[0] - 0.7).abs() < 1e-14 && (s.x()[1] - 0.3).abs() < 1e-14, "{:?}", s.x());
        // Inconsistent: x₀ + x₁ ≤ 1 and x ≥ 0.6 each.
        let qp = DenseQp { lo: &[0.6, 0.6], eq: Rows::NONE, ..qp };
        assert_eq!(s.solve(&qp, 50).0, DualStatus::Infeasible);
    }

    #[test]
    fn agrees_with_the_box_solver_on_box_problems() {
        for seed in 0..100u64 {
            let mut rng = Rng::new(seed);
            let nv = 2 + (seed as usize % 12);
            let p = gram(&mut rng, nv, 0.1);
            let q: Vec<f64> = (0..nv).map(|_| 3.0 * rng.normal()).collect();
            let (lo, hi) = (vec![-0.5; nv], vec![0.7; nv]);
            let mut a = super::super::active_set::ActiveSet::new(nv, 0);
            let (st, _) = a.solve(&p, &q, &lo, &hi, None, 200);
            if st != super::super::active_set::AsStatus::Solved {
                continue;
            }
            let mut s = DualQp::new(nv, 0);
            let qp = DenseQp { nv, p: &p, q: &q, lo: &lo, hi: &hi, eq: Rows::NONE, ineq: Rows::NONE };
            let (st, _) = s.solve(&qp, 500);
            assert_eq!(st, DualStatus::Solved, "seed {seed}");
            let err = s.x().iter().zip(a.x()).map(|(u, v)| (u - v).abs()).fold(0.0, f64::max);
            assert!(err < 1e-9, "seed {seed}: {err:e}");
        }
    }

    #[test]
    fn any_warm_guess_reaches_the_cold_solution() {
        let (mut checked, mut inaccurate) = (0, 0);
        for seed in 0..300u64 {
            let mut rng = Rng::new(seed);
            let nv = 3 + (seed as usize % 10);
            let nr = 2 + (seed as usize % 15);
            let p = gram(&mut rng, nv, 0.05);
            let q: Vec<f64> = (0..nv).map(|_| 3.0 * rng.normal()).collect();
            let g: Vec<f64> = (0..nr * nv).map(|_| rng.normal()).collect();
            let h: Vec<f64> = (0..nr).map(|_| rng.uniform_range(0.0, 1.0)).collect();
            let (lo, hi) = (vec![-1.0; nv], vec![1.0; nv]);
            // one equality row through a point inside the box, on a third of the problems
            let e: Vec<f64> = (0..nv).map(|_| rng.normal()).collect();
            let d = [e.iter().map(|v| 0.1 * v).sum::<f64>()];
            let eq = if seed % 3 == 0 { Rows { a: &e, rhs: &d, stride: nv, cols: nv } } else { Rows::NONE };
            let qp = DenseQp { nv, p: &p, q: &q, lo: &lo, hi: &hi, eq, ineq: Rows { a: &g, rhs: &h, stride: nv, cols: nv } };
            let mut s = DualQp::new(nv, nr);
            let (st, _) = s.solve(&qp, 1000);
            if st != DualStatus::Solved {
                continue;
            }
            let cold = s.x().to_vec();
            let active = s.active().to_vec();
            // guesses: the true active set, a random subset of all constraints, the true set
            // with random extra ones
            for trial in 0..4 {
                let mut warm: Vec<Con> = Vec::new();
                for k in 0..nv {
                    if rng.uniform_range(0.0, 1.0) < 0.3 {
                        warm.push(if rng.uniform_range(0.0, 1.0) < 0.5 { Con::Lower(k) } else { Con::Upper(k) });
                    }
                }
                for r in 0..nr {
                    if rng.uniform_range(0.0, 1.0) < 0.3 {
                        warm.push(Con::Row(r));
                    }
                }
                if trial == 0 {
                    warm = active.clone();
                } else if trial == 1 {
                    warm.extend(active.iter().copied());
                }
                let (st, _) = s.solve_from(&qp, &warm, 1000);
                if st == DualStatus::Inaccurate && s.last_residual < 1e-6 {
                    inaccurate += 1; // rounding in an ill-conditioned intermediate set
                    continue;
                }
                assert_eq!(st, DualStatus::Solved, "seed {seed} trial {trial}: residual {:e}", s.last_residual);
                let err = s.x().iter().zip(&cold).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
                assert!(err < 1e-8, "seed {seed} trial {trial}: {err:e}");
                checked += 1;
            }
        }
        assert!(checked > 600 && inaccurate * 50 < checked, "{checked} {inaccurate}");
    }
}
