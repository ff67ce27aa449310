//! One persistent Clarabel problem per MPC problem (hard, soft): the reference solver, and
//! the last stage after the active-set solver (`stage`). It owns its packed copies of P and
//! A and the solver; q and b (`QpVectors`) are the caller's, passed in at each `run`.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::time::Instant;

use clarabel::algebra::*;
use clarabel::solver::*;

use super::config::MpcConfig;
use super::status::QpStatus;

/// The vectors of one QP that change every step, in Clarabel's form and read by every stage:
/// q (nu) and b = [d; ū_hi; −ū_lo], d = r̄ − f_H the terminal right-hand side (n_eq rows,
/// none for the soft problem; the box part is constant).
pub(crate) struct QpVectors {
    pub(crate) q: Vec<f64>,
    pub(crate) b: Vec<f64>,
    /// Rows of d.
    pub(crate) n_eq: usize,
}

impl QpVectors {
    /// For `n_eq` terminal rows and the box `lo_full`, `hi_full` (nu each).
    pub(crate) fn new(n_eq: usize, lo_full: &[f64], hi_full: &[f64]) -> Self {
        let mut b = vec![0.0; n_eq];
        b.extend_from_slice(hi_full);
        b.extend(lo_full.iter().map(|v| -v));
        QpVectors { q: vec![0.0; lo_full.len()], b, n_eq }
    }
}

/// One persistent Clarabel problem with its own value buffers of P and A (CSC order).
pub(crate) struct Qp {
    pub(crate) solver: Option<DefaultSolver<f64>>,
    /// P and A changed since they were last pushed.
    pub(crate) dirty: bool,
    /// The model changed since `load` last packed P and A (they are packed only when
    /// Clarabel is about to run).
    pub(crate) stale: bool,
    pub(crate) p_vals: Vec<f64>,
    pub(crate) a_vals: Vec<f64>,
    /// Rows of the ZeroCone (0 for the soft problem).
    pub(crate) n_eq: usize,
}

impl Qp {
    /// A problem for `nu` variables and `n_eq` terminal rows; A's box rows (the constant
    /// I and −I) are set here, its terminal rows by `load`.
    pub(crate) fn new(nu: usize, n_eq: usize) -> Self {
        let mut a_vals = vec![0.0; nu * (n_eq + 2)];
        for c in 0..nu {
            a_vals[c * (n_eq + 2) + n_eq] = 1.0;
            a_vals[c * (n_eq + 2) + n_eq + 1] = -1.0;
        }
        Qp { solver: None, dirty: true, stale: true, p_vals: vec![0.0; nu * (nu + 1) / 2], a_vals, n_eq }
    }

    /// Pack the dense P (nu×nu row-major) and the terminal rows E (n_eq×nu row-major) into
    /// the CSC value buffers: P's upper triangle column by column, and per column of A the
    /// n_eq terminal rows (the box rows are constant).
    pub(crate) fn load(&mut self, nu: usize, p: &[f64], e: &[f64]) {
        let mut k = 0;
        for col in 0..nu {
            for row in 0..=col {
                self.p_vals[k] = p[row * nu + col];
                k += 1;
            }
        }
        let ne = self.n_eq;
        for col in 0..nu {
            for r in 0..ne {
                self.a_vals[col * (ne + 2) + r] = e[r * nu + col];
            }
        }
        self.stale = false;
        self.dirty = true;
    }

    fn matrices(&self, nu: usize) -> (CscMatrix<f64>, CscMatrix<f64>) {
        // The dense upper triangle of P, column by column, zeros included.
        let mut colptr = Vec::with_capacity(nu + 1);
        let mut rowval = Vec::with_capacity(self.p_vals.len());
        colptr.push(0);
        for c in 0..nu {
            rowval.extend(0..=c);
            colptr.push(rowval.len());
        }
        let p = CscMatrix::new(nu, nu, colptr, rowval, self.p_vals.clone());
        // A: per column the n_eq terminal rows, then the rows of I and −I.
        let ne = self.n_eq;
        let mut colptr = Vec::with_capacity(nu + 1);
        let mut rowval = Vec::with_capacity(self.a_vals.len());
        colptr.push(0);
        for c in 0..nu {
            rowval.extend(0..ne);
            rowval.push(ne + c);
            rowval.push(ne + nu + c);
            colptr.push(rowval.len());
        }
        let a = CscMatrix::new(ne + 2 * nu, nu, colptr, rowval, self.a_vals.clone());
        (p, a)
    }

    fn build(&mut self, nu: usize, cfg: &MpcConfig, v: &QpVectors) -> std::result::Result<(), ()> {
        let (p, a) = self.matrices(nu);
        let mut cones = Vec::with_capacity(2);
        if self.n_eq > 0 {
            cones.push(ZeroConeT(self.n_eq));
        }
        cones.push(NonnegativeConeT(2 * nu));
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .presolve_enable(false)
            .input_sparse_dropzeros(false)
            .max_iter(cfg.max_iter)
            .tol_gap_abs(cfg.tol_gap)
            .tol_gap_rel(cfg.tol_gap)
            .tol_feas(cfg.tol_feas)
            .build()
            .map_err(|_| ())?;
        let solver = DefaultSolver::new(&p, &v.q, &a, &v.b, &cones, settings).map_err(|_| ())?;
        if !solver.is_data_update_allowed() {
            return Err(());
        }
        self.solver = Some(solver);
        self.dirty = false;
        Ok(())
    }

    /// Push the current data (P and A if they changed, q and b always) and solve.
    /// `data_finite`: P, A, q and b are all finite (otherwise nothing runs). Returns
    /// (status, iterations, seconds in solve); the time to push and set up is added to
    /// `build_s`.
    pub(crate) fn run(&mut self, cfg: &MpcConfig, v: &QpVectors, data_finite: bool, build_s: &mut f64) -> (QpStatus, u32, f64) {
        let t0 = Instant::now();
        if !data_finite {
            return (QpStatus::NonFiniteData, 0, 0.0);
        }
        if self.solver.is_none() {
            // Built on first use with real data: Clarabel equilibrates once, at setup, and
            // keeps that scaling for every later update, so a representative problem (not
            // a placeholder) should set it.
            if self.build(v.q.len(), cfg, v).is_err() {
                self.solver = None;
                *build_s += t0.elapsed().as_secs_f64();
                return (QpStatus::SetupFailed, 0, 0.0);
            }
        } else {
            let solver = self.solver.as_mut().expect("checked above");
            let mut ok = true;
            if self.dirty {
                ok &= solver.update_P(&self.p_vals).is_ok();
                ok &= solver.update_A(&self.a_vals).is_ok();
            }
            ok &= solver.update_q(&v.q).is_ok();
            ok &= solver.update_b(&v.b).is_ok();
            if !ok {
                self.solver = None;
                self.dirty = true;
                *build_s += t0.elapsed().as_secs_f64();
                return (QpStatus::SetupFailed, 0, 0.0);
            }
            self.dirty = false;
        }
        *build_s += t0.elapsed().as_secs_f64();

        let solver = self.solver.as_mut().expect("built above");
        let t1 = Instant::now();
        // Clarabel does not panic on finite data, but a control step must never unwind.
        let outcome = catch_unwind(AssertUnwindSafe(|| solver.solve()));
        let secs = t1.elapsed().as_secs_f64();
        if outcome.is_err() {
            self.solver = None;
            self.dirty = true;
            return (QpStatus::Panicked, 0, secs);
        }
        let sol = &solver.solution;
        let mut status = QpStatus::from_clarabel(sol.status);
        if status.is_solved() && !sol.x.iter().all(|v| v.is_finite()) {
            status = QpStatus::NonFiniteSolution;
        }
        (status, sol.iterations, secs)
    }

    /// After a primal-infeasible outcome: Clarabel's Farkas certificate restricted to the
    /// equality rows (the box rows' part is recomputed from it when it is re-checked).
    pub(crate) fn certificate(&self) -> Option<&[f64]> {
        let sol = &self.solver.as_ref()?.solution;
        matches!(sol.status, SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible).then(|| &sol.z[..self.n_eq])
    }

    pub(crate) fn x(&self) -> &[f64] {
        &self.solver.as_ref().expect("solved").solution.x
    }
}

/// Clarabel on a problem with rows (`dual_qp::DenseQp`: P, q, a box with ±∞, E x = d,
/// G x ≤ h), set up for this one solve: the fallback behind the dual active-set solver on
/// the constrained problem, and the reference its tests compare against. Only finite bounds
/// become rows. It allocates (the matrices and the solver), so it is for the rare step the
/// dual solver passes on. Writes the point into `x_out` (nv values) when solved; returns the
/// status, the iterations and the seconds in `solve`.
pub(crate) fn solve_dense(qp: &super::dual_qp::DenseQp<'_>, cfg: &MpcConfig, x_out: &mut [f64]) -> (QpStatus, u32, f64) {
    let nv = qp.nv;
    let finite = qp.p[..nv * nv].iter().chain(&qp.q[..nv]).all(|v| v.is_finite())
        && qp.eq.a.iter().chain(qp.eq.rhs).chain(qp.ineq.a).chain(qp.ineq.rhs).all(|v| v.is_finite())
        && qp.lo[..nv].iter().chain(&qp.hi[..nv]).all(|v| !v.is_nan());
    if !finite {
        return (QpStatus::NonFiniteData, 0, 0.0);
    }
    // P's upper triangle, column by column.
    let mut colptr = vec![0usize];
    let (mut rowval, mut nzval) = (Vec::new(), Vec::new());
    for c in 0..nv {
        for r in 0..=c {
            rowval.push(r);
            nzval.push(qp.p[r * nv + c]);
        }
        colptr.push(rowval.len());
    }
    let p = CscMatrix::new(nv, nv, colptr, rowval, nzval);
    // Rows: E (zero cone), then G, upper bounds, −lower bounds (nonnegative cone).
    let mut dense_rows: Vec<(Vec<f64>, f64)> = Vec::new();
    let (ne, ng) = (qp.eq.rhs.len(), qp.ineq.rhs.len());
    for (rows, nr) in [(qp.eq, ne), (qp.ineq, ng)] {
        for r in 0..nr {
            let mut row = vec![0.0; nv];
            row[..rows.cols].copy_from_slice(&rows.a[r * rows.stride..r * rows.stride + rows.cols]);
            dense_rows.push((row, rows.rhs[r]));
        }
    }
    for i in 0..nv {
        if qp.hi[i].is_finite() {
            let mut row = vec![0.0; nv];
            row[i] = 1.0;
            dense_rows.push((row, qp.hi[i]));
        }
        if qp.lo[i].is_finite() {
            let mut row = vec![0.0; nv];
            row[i] = -1.0;
            dense_rows.push((row, -qp.lo[i]));
        }
    }
    let nrows = dense_rows.len();
    let mut colptr = vec![0usize];
    let (mut rowval, mut nzval) = (Vec::new(), Vec::new());
    for c in 0..nv {
        for (r, (row, _)) in dense_rows.iter().enumerate() {
            if row[c] != 0.0 {
                rowval.push(r);
                nzval.push(row[c]);
            }
        }
        colptr.push(rowval.len());
    }
    let a = CscMatrix::new(nrows, nv, colptr, rowval, nzval);
    let b: Vec<f64> = dense_rows.iter().map(|(_, v)| *v).collect();
    let mut cones = Vec::new();
    if ne > 0 {
        cones.push(ZeroConeT(ne));
    }
    if nrows > ne {
        cones.push(NonnegativeConeT(nrows - ne));
    }
    let Ok(settings) = DefaultSettingsBuilder::default()
        .verbose(false)
        .max_iter(cfg.max_iter)
        .tol_gap_abs(cfg.tol_gap)
        .tol_gap_rel(cfg.tol_gap)
        .tol_feas(cfg.tol_feas)
        .build()
    else {
        return (QpStatus::SetupFailed, 0, 0.0);
    };
    let Ok(mut solver) = DefaultSolver::new(&p, &qp.q[..nv], &a, &b, &cones, settings) else {
        return (QpStatus::SetupFailed, 0, 0.0);
    };
    let t = Instant::now();
    let outcome = catch_unwind(AssertUnwindSafe(|| solver.solve()));
    let secs = t.elapsed().as_secs_f64();
    if outcome.is_err() {
        return (QpStatus::Panicked, 0, secs);
    }
    let sol = &solver.solution;
    let mut status = QpStatus::from_clarabel(sol.status);
    if status.is_solved() {
        if sol.x.iter().all(|v| v.is_finite()) {
            x_out[..nv].copy_from_slice(&sol.x);
        } else {
            status = QpStatus::NonFiniteSolution;
        }
    }
    (status, sol.iterations, secs)
}
