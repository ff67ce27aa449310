//! Condensed MPC of SPEC §5, solved by a dense active-set solver (`active_set`) with
//! Clarabel as its fallback (or by Clarabel alone: `QpSolver`).
//!
//! Decision U = (ū_0 … ū_{H−1}) ∈ R^{m·H}; from ĝ_0 = ψ(x̄_k), ĝ_{t+1} = Â ĝ_t + B̂ ū_t:
//!
//! ```text
//! min  Σ_{t=1}^{H−1} ‖Ĉĝ_t − r̄‖²_Q + Σ_{t=1}^{H−1} ‖ū_t − ū_{t−1}‖²_R  [+ ‖ū_0 − ū_prev‖²_R]
//!      [+ Σ_{t=0}^{H−1} ‖ū_t − ū_target‖²_{input_cost}]
//! s.t. ū_lo ≤ ū_t ≤ ū_hi
//!      hard: Ĉ ĝ_H = r̄ (all n components, or only those Q weights)
//!      soft: no terminal equality, + e_w ‖Ĉ ĝ_H − r̄‖²_Q in the cost
//! ```
//!
//! The predictions are condensed (`condense`): Ĉĝ_t = Φ_t ĝ_0 + Σ_{j<t} Ĉ Â^{t−1−j} B̂ ū_j,
//! so the QP is over U alone. Modes: hard-then-soft (default), soft only, hard only. If
//! every attempted problem fails, the previous plan shifted by one step (or ū_prev held) is
//! applied, clipped to the box, and reported as `Problem::Fallback`; a solver outcome is
//! never an error.
//!
//! Each problem is solved by a chain of stages behind one trait (`stage::QpStage`): with
//! `QpSolver::ActiveSet`, the active-set solver, then (hard problem, with
//! `infeasibility_shortcut`) the search for an infeasibility certificate, then Clarabel;
//! with `QpSolver::Clarabel`, Clarabel alone. The active-set solver works on the dense
//! problem (P, q, box, terminal rows) and is warm-started from the previous plan shifted by
//! one stage; what it does not converge on within `as_max_iter`, or a point whose relative
//! KKT residual exceeds its tolerance (`MpcInfo::kkt_rejections`), it passes on. The names
//! and settings (`config`) and the solve reports (`status`) live in their own modules,
//! re-exported here.
//!
//! Clarabel form: min ½UᵀPU + qᵀU s.t. A U + s = b. Hard: rows [S_H(terminal rows); I; −I]
//! with cones [ZeroCone(n_eq), Nonneg(2mH)], b = [r̄ − f_H; ū_hi; −ū_lo]; soft: [I; −I] only.
//! One persistent solver per problem; P, A are pushed (in CSC value order, the dense
//! upper-triangular pattern with its zeros) only after `set_model`, q, b every solve.
//! No regularization is added to P: Clarabel regularizes its KKT system itself, and the box
//! keeps every problem bounded even where P is only semidefinite.

mod active_set;
mod certificate;
mod clarabel_qp;
#[doc(hidden)]
pub mod condense;
mod config;
mod constraints;
mod dual_qp;
mod riccati;
mod stage;
mod status; // public for the benchmarks only (benches/kernels.rs)

use std::time::Instant;

pub use active_set::{ActiveSet, AsStatus};
use certificate::{Certificate, Terminal};
use clarabel_qp::{Qp, QpVectors};
pub use config::{MpcConfig, QpSolver, StateConstraints, TerminalComponents, TerminalCost, TerminalMode, MAX_HORIZON};
use constraints::{BoxQp, Constraints};
use dual_qp::DualStatus;
use riccati::RiccatiTerminal;
use stage::{QpStage, StageInput, StageOutcome};
pub use status::{MpcInfo, Problem, QpStatus};

pub use crate::dims::Dims;
use crate::error::{check_finite, check_len, MakoError, Result};

/// A condensed MPC controller: dimensions and weights fixed at construction, the model
/// replaced by `set_model` after every adaptation step, one `solve` per control step.
pub struct Mpc {
    n: usize,
    m: usize,
    h: usize,
    nu: usize,
    cfg: MpcConfig,
    /// Indices of the terminal-equality components.
    term_idx: Vec<usize>,
    a: Vec<f64>,
    b: Vec<f64>,
    c: Vec<f64>,
    has_model: bool,
    /// `set_model` stored a model whose condensing waits for the next `solve` (where it
    /// shares the passes over Â with the free response).
    model_pending: bool,
    /// P and A are finite (false after an overflowing model).
    model_finite: bool,
    markov: Vec<f64>,
    w0: Vec<f64>,
    w1: Vec<f64>,
    /// Ĉ times the propagated vectors, n·(m+1).
    y_c: Vec<f64>,
    p_hard: Vec<f64>,
    p_term: Vec<f64>,
    /// p_hard + e_w·p_term (full, for the active-set solver).
    p_soft: Vec<f64>,
    /// Terminal rows S_H (n_eq×nu, row-major).
    e_term: Vec<f64>,
    lo_full: Vec<f64>,
    hi_full: Vec<f64>,
    q_term: Vec<f64>,
    as_hard: ActiveSet,
    as_soft: ActiveSet,
    /// Farkas certificate (terminal rows) of the last proven-infeasible hard problem.
    cert: Certificate,
    g_cur: Vec<f64>,
    g_next: Vec<f64>,
    err: Vec<f64>,
    hard: QpVectors,
    soft: QpVectors,
    clarabel_hard: Qp,
    clarabel_soft: Qp,
    plan: Vec<f64>,
    has_plan: bool,
    /// State bounds and rate limits as rows of the QP (`constraints`), if any.
    cons: Option<Constraints>,
    /// The plan of the last problem solved with its rows (nu).
    cons_x: Vec<f64>,
    /// The Riccati terminal cost (`terminal_cost = riccati`), if selected.
    riccati: Option<RiccatiTerminal>,
}

/// Where the point of a solved problem lies.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Source {
    /// The box-only problem's solver (its rows, if any, were satisfied).
    Box(QpSolver),
    /// The problem with its rows (`cons_x`).
    Rows,
}

impl Mpc {
    /// A controller for n states, m inputs and h observables. Validates the configuration;
    /// the solvers are set up on their first use.
    pub fn new(n: usize, m: usize, h: usize, config: MpcConfig) -> Result<Self> {
        if n == 0 || m == 0 || h == 0 {
            return Err(MakoError::InvalidConfig {
                what: "dimensions".into(),
                reason: format!("n, m, h must be positive, got n={n}, m={m}, h={h}"),
            });
        }
        config.validate(n, m)?;
        let hz = config.horizon;
        let nu = m * hz;
        let term_idx: Vec<usize> = match config.terminal_components {
            TerminalComponents::All => (0..n).collect(),
            TerminalComponents::Weighted => (0..n).filter(|&i| config.q[i] > 0.0).collect(),
        };
        let ne = term_idx.len();
        let lo_full: Vec<f64> = (0..nu).map(|i| config.u_low[i % m]).collect();
        let hi_full: Vec<f64> = (0..nu).map(|i| config.u_high[i % m]).collect();
        Ok(Mpc {
            n,
            m,
            h,
            nu,
            term_idx,
            a: vec![0.0; h * h],
            b: vec![0.0; h * m],
            c: vec![0.0; n * h],
            has_model: false,
            model_pending: false,
            model_finite: false,
            markov: vec![0.0; hz * n * m],
            w0: vec![0.0; h * (m + 1)],
            w1: vec![0.0; h * (m + 1)],
            y_c: vec![0.0; n * (m + 1)],
            p_hard: vec![0.0; nu * nu],
            p_term: vec![0.0; nu * nu],
            p_soft: vec![0.0; nu * nu],
            e_term: vec![0.0; ne * nu],
            q_term: vec![0.0; nu],
            as_hard: ActiveSet::new(nu, ne),
            as_soft: ActiveSet::new(nu, 0),
            cert: Certificate::new(nu, ne),
            g_cur: vec![0.0; h],
            g_next: vec![0.0; h],
            err: vec![0.0; hz * n],
            hard: QpVectors::new(ne, &lo_full, &hi_full),
            soft: QpVectors::new(0, &lo_full, &hi_full),
            lo_full,
            hi_full,
            clarabel_hard: Qp::new(nu, ne),
            clarabel_soft: Qp::new(nu, 0),
            plan: vec![0.0; nu],
            has_plan: false,
            cons: Constraints::new(Dims { n, m, h, horizon: hz }, &config),
            cons_x: vec![0.0; nu],
            riccati: (config.terminal_cost == TerminalCost::Riccati)
                .then(|| RiccatiTerminal::new(Dims { n, m, h, horizon: hz }, &config.q, &config.r, &config.input_cost)),
            cfg: config,
        })
    }

    pub fn config(&self) -> &MpcConfig {
        &self.cfg
    }
    /// n, m, h and H.
    pub fn dims(&self) -> Dims {
        Dims { n: self.n, m: self.m, h: self.h, horizon: self.cfg.horizon }
    }
    /// Number of terminal-equality rows of the hard problem.
    pub fn terminal_rows(&self) -> usize {
        self.term_idx.len()
    }

    /// The last applied plan (row-major (H, m)), if any since construction or `reset`.
    pub fn last_plan(&self) -> Option<&[f64]> {
        self.has_plan.then_some(&self.plan[..])
    }

    /// Forget the previous plan and the solvers' warm starts (episode start).
    pub fn reset(&mut self) {
        self.has_plan = false;
        self.cert.reset();
        self.as_hard.reset();
        self.as_soft.reset();
        if let Some(c) = self.cons.as_mut() {
            c.reset();
        }
    }

    /// The lifting at the set point r̄ (n): ψ(r̄) (h) and its Jacobian J = ∂ψ/∂x̄ (h×n,
    /// row-major), which the Riccati terminal cost linearizes the model with (`riccati`);
    /// without them that cost stays the output one. Takes effect at the next model.
    pub fn set_terminal_linearization(&mut self, jac: &[f64], psi_ref: &[f64], r_ref: &[f64]) -> Result<()> {
        check_len("terminal jacobian", jac, self.h * self.n)?;
        check_len("terminal psi_ref", psi_ref, self.h)?;
        check_len("terminal r_ref", r_ref, self.n)?;
        for (what, v) in [("terminal jacobian", jac), ("terminal psi_ref", psi_ref), ("terminal r_ref", r_ref)] {
            check_finite(what, v)?;
        }
        if let Some(rt) = self.riccati.as_mut() {
            rt.set_jacobian(jac, psi_ref, r_ref);
            self.model_pending |= self.has_model;
        }
        Ok(())
    }

    /// The Riccati terminal weight W (n×n row-major, normalized) in use, if any.
    pub fn riccati_weight(&self) -> Option<&[f64]> {
        self.riccati.as_ref().and_then(|r| r.weight())
    }

    /// Models on which the Riccati terminal cost had no converged solution (the step kept
    /// the output cost); 0 without it.
    pub fn riccati_fallbacks(&self) -> u64 {
        self.riccati.as_ref().map_or(0, |r| r.fallbacks())
    }

    /// Riccati iterations spent on the last model (0 without it).
    pub fn riccati_iterations(&self) -> u32 {
        self.riccati.as_ref().map_or(0, |r| r.last_iterations())
    }

    /// Install Â (h×h), B̂ (h×m), Ĉ (n×h), row-major: Markov blocks, Hessians and the
    /// terminal rows are rebuilt into the preallocated buffers (at the next `solve`, fused
    /// with its free response). Errors only for wrong
    /// shapes or non-finite entries; an overflow in the condensing is reported by the next
    /// `solve` as `NonFiniteData`.
    pub fn set_model(&mut self, a: &[f64], b: &[f64], c: &[f64]) -> Result<()> {
        let (n, m, h) = (self.n, self.m, self.h);
        for (what, v, rows, cols) in [("A", a, h, h), ("B", b, h, m), ("C", c, n, h)] {
            if v.len() != rows * cols {
                return Err(MakoError::Shape {
                    what: what.into(),
                    expected: format!("({rows}, {cols})"),
                    got: format!("{} values", v.len()),
                });
            }
            check_finite(what, v)?;
        }
        self.a.copy_from_slice(a);
        self.b.copy_from_slice(b);
        self.c.copy_from_slice(c);
        self.model_pending = true;
        self.has_model = true;
        Ok(())
    }

    /// Everything that depends on the model alone, after the Markov blocks are fresh:
    /// Hessians and the terminal rows (Clarabel's CSC copies are packed only when it runs).
    fn finish_model(&mut self) {
        let (n, m, hz, nu) = (self.n, self.m, self.cfg.horizon, self.nu);
        condense::hessians(
            self.dims(),
            &self.markov,
            &self.cfg.q,
            &self.cfg.r,
            self.cfg.penalize_first_move,
            &mut self.p_hard,
            &mut self.p_term,
        );
        // The input's own cost, Σ_t ‖ū_t − ū_target‖²_{input_cost}: 2·c on every diagonal entry.
        for (i, &c) in self.cfg.input_cost.iter().enumerate() {
            for t in 0..hz {
                let d = t * m + i;
                self.p_hard[d * nu + d] += 2.0 * c;
            }
        }
        if let Some(rt) = self.riccati.as_mut() {
            if rt.update(&self.a, &self.b, &self.c) {
                rt.terminal_hessian(Dims { n, m, h: self.h, horizon: hz }, &self.markov, &mut self.p_term);
            }
        }
        let ew = self.cfg.end_weight;
        for (s, (ph, pt)) in self.p_soft.iter_mut().zip(self.p_hard.iter().zip(&self.p_term)) {
            *s = ph + ew * pt;
        }
        // Terminal rows S_H[i, (j, p)] = M_{H−1−j}[i, p].
        for j in 0..hz {
            let mk = &self.markov[(hz - 1 - j) * n * m..(hz - j) * n * m];
            for p in 0..m {
                let col = j * m + p;
                for (e, &i) in self.term_idx.iter().enumerate() {
                    self.e_term[e * nu + col] = mk[i * m + p];
                }
            }
        }
        if let Some(c) = self.cons.as_mut() {
            c.set_model(&self.markov);
        }
        self.model_finite = self.p_hard.iter().chain(&self.p_soft).chain(&self.e_term).all(|v| v.is_finite());
        self.clarabel_hard.stale = true;
        self.clarabel_soft.stale = true;
        self.model_pending = false;
    }

    /// Solve one problem with the configured chain of stages (`stage`): with the
    /// active-set solver, [active set, certificate search (hard problem, with
    /// `infeasibility_shortcut`), Clarabel]; with Clarabel, [Clarabel]. The first stage
    /// that settles the problem decides. Returns the status and the solver whose point is
    /// valid.
    fn attempt(&mut self, which: Problem, info: &mut MpcInfo) -> (QpStatus, QpSolver) {
        let hard = which == Problem::Hard;
        let (p, v, active_set, clarabel) = if hard {
            (&self.p_hard, &self.hard, &mut self.as_hard, &mut self.clarabel_hard)
        } else {
            (&self.p_soft, &self.soft, &mut self.as_soft, &mut self.clarabel_soft)
        };
        let input = StageInput {
            p,
            v,
            e: &self.e_term[..v.n_eq * self.nu],
            lo: &self.lo_full,
            hi: &self.hi_full,
            finite: self.model_finite && v.q.iter().chain(&v.b).all(|x| x.is_finite()),
            m: self.m,
            prev_plan: self.has_plan.then_some(&self.plan[..]),
            cfg: &self.cfg,
        };
        let certificate = (hard && self.cfg.infeasibility_shortcut).then_some(&mut self.cert);
        let chain: [Option<&mut dyn QpStage>; 3] = match self.cfg.solver {
            QpSolver::ActiveSet => [Some(active_set), certificate.map(|c| c as &mut dyn QpStage), Some(clarabel)],
            QpSolver::Clarabel => [Some(clarabel), None, None],
        };
        for (i, stage) in chain.into_iter().flatten().enumerate() {
            if i > 0 && stage.solver() == QpSolver::Clarabel {
                // Every stage before it passed the problem on.
                info.clarabel_fallbacks += 1;
            }
            if let StageOutcome::Settled(status) = stage.try_solve(&input, info) {
                return (status, stage.solver());
            }
        }
        // Unreachable while every chain ends with Clarabel, which always settles.
        (QpStatus::Unsolved, self.cfg.solver)
    }

    /// The point of a problem solved without its rows, by `solver`.
    fn box_x(&self, which: Problem, solver: QpSolver) -> &[f64] {
        match (which, solver) {
            (Problem::Hard, QpSolver::ActiveSet) => self.as_hard.x(),
            (_, QpSolver::ActiveSet) => self.as_soft.x(),
            (Problem::Hard, QpSolver::Clarabel) => self.clarabel_hard.x(),
            (_, QpSolver::Clarabel) => self.clarabel_soft.x(),
        }
    }

    /// `attempt`, then, where the plan violates a row (`constraints`), the problem with its
    /// rows (state rows as the mode says).
    fn attempt_with_rows(&mut self, which: Problem, info: &mut MpcInfo) -> (QpStatus, Source) {
        let (st, solver) = self.attempt(which, info);
        let Some(cons) = self.cons.as_ref() else {
            return (st, Source::Box(solver));
        };
        if !st.is_solved() || cons.satisfied(self.box_x(which, solver)) {
            return (st, Source::Box(solver));
        }
        // The hard terminal problem keeps its state rows hard: a slack must not buy the
        // terminal equality at the price of a violation (the soft problem comes next).
        let soft = cons.mode() != StateConstraints::Hard && which == Problem::Soft;
        (self.solve_rows(which, soft, solver == QpSolver::ActiveSet, info), Source::Rows)
    }

    /// Problem `which` with its rows (state rows soft or hard): the dual active-set solver
    /// (warm-started from the box-only solve's active set with `warm`)
    /// (with `QpSolver::ActiveSet`), Clarabel on what it passes on or on everything (with
    /// `QpSolver::Clarabel`). A proof of infeasibility settles it. The plan goes to `cons_x`.
    fn solve_rows(&mut self, which: Problem, soft: bool, warm: bool, info: &mut MpcInfo) -> QpStatus {
        let Mpc { cons, cons_x, cfg, p_hard, p_soft, hard, soft: soft_v, e_term, lo_full, hi_full, nu, as_hard, as_soft, .. } = self;
        let Some(cons) = cons.as_mut() else { return QpStatus::Unsolved };
        let nu = *nu;
        let is_hard = which == Problem::Hard;
        let (p, q) = if is_hard { (&p_hard[..], &hard.q[..]) } else { (&p_soft[..], &soft_v.q[..]) };
        let eq = (is_hard && hard.n_eq > 0).then(|| (&e_term[..hard.n_eq * nu], &hard.b[..hard.n_eq]));
        info.constrained = true;
        if !(self.model_finite && q.iter().all(|v| v.is_finite()) && eq.is_none_or(|(_, d)| d.iter().all(|v| v.is_finite()))) {
            return QpStatus::NonFiniteData;
        }
        if cfg.solver == QpSolver::ActiveSet {
            let t = Instant::now();
            let max_iter = 10 * (cons.rows() + nu) as u32 + cfg.as_max_iter;
            let warm: &[i8] = match (warm, is_hard) {
                (false, _) => &[],
                (true, true) => as_hard.bound_state(),
                (true, false) => as_soft.bound_state(),
            };
            let base = BoxQp { p, q, lo: lo_full, hi: hi_full, eq };
            let (st, it) = cons.solve(&base, soft, warm, max_iter);
            info.solve_time += t.elapsed().as_secs_f64();
            info.iterations += it;
            match st {
                DualStatus::Solved => {
                    cons_x.copy_from_slice(&cons.solver.x()[..nu]);
                    return QpStatus::Solved;
                }
                DualStatus::Infeasible => return QpStatus::PrimalInfeasible,
                other => {
                    info.kkt_rejections += (other == DualStatus::Inaccurate) as u32;
                    info.clarabel_fallbacks += 1;
                }
            }
        }
        let cfg = &*cfg;
        let base = BoxQp { p, q, lo: lo_full, hi: hi_full, eq };
        let (st, it, secs) = cons.with_problem(&base, soft, |qp, _dual| {
            let mut scratch = vec![0.0; qp.nv]; // Clarabel's path allocates anyway
            let out = clarabel_qp::solve_dense(qp, cfg, &mut scratch);
            if out.0.is_solved() {
                cons_x.copy_from_slice(&scratch[..nu]);
            }
            out
        });
        info.iterations += it;
        info.solve_time += secs;
        st
    }

    /// One control step: writes the plan (row-major (H, m)) into `out_u` and reports what
    /// happened. `u_prev` is the last applied input (for the optional first-move penalty and
    /// the hold fallback). Errors only for wrong lengths, non-finite arguments or a missing
    /// model — never for a solver outcome.
    pub fn solve(&mut self, g0: &[f64], r: &[f64], u_prev: &[f64], out_u: &mut [f64]) -> Result<MpcInfo> {
        let dims = self.dims();
        let (n, m, h, hz, nu) = (self.n, self.m, self.h, self.cfg.horizon, self.nu);
        for (what, v, len) in [("g0", g0, h), ("r", r, n), ("u_prev", u_prev, m), ("out_u", &*out_u, nu)] {
            check_len(what, v, len)?;
        }
        check_finite("g0", g0)?;
        check_finite("r", r)?;
        check_finite("u_prev", u_prev)?;
        if !self.has_model {
            return Err(MakoError::InvalidConfig { what: "Mpc".into(), reason: "set_model must be called before solve".into() });
        }
        let t0 = Instant::now();
        if self.model_pending {
            // A new model: Markov blocks and the free response in one pass over Â per step.
            let free = Some((g0, r, &mut self.err[..]));
            condense::markov_and_free(dims, &self.a, &self.b, &self.c, free, &mut self.w0, &mut self.w1, &mut self.y_c, &mut self.markov);
            self.finish_model();
        } else {
            condense::free_errors(dims, &self.a, &self.c, g0, r, &mut self.g_cur, &mut self.g_next, &mut self.err);
        }
        let up = self.cfg.penalize_first_move.then_some(u_prev);
        condense::gradients(dims, &self.markov, &self.cfg.q, &self.cfg.r, &self.err, up, &mut self.hard.q, &mut self.q_term);
        if let Some(rt) = self.riccati.as_mut().filter(|r| r.weight().is_some()) {
            rt.terminal_gradient(dims, &self.markov, &self.err[(hz - 1) * n..hz * n], &mut self.q_term);
        }
        if !self.cfg.u_target.is_empty() {
            for (i, (&c, &target)) in self.cfg.input_cost.iter().zip(&self.cfg.u_target).enumerate() {
                for t in 0..hz {
                    self.hard.q[t * m + i] -= 2.0 * c * target;
                }
            }
        }
        let ew = self.cfg.end_weight;
        for i in 0..nu {
            self.soft.q[i] = self.hard.q[i] + ew * self.q_term[i];
        }
        // Terminal equality S_H U = r̄ − f_H  ⇔  S_H U = −e_H.
        let e_h = &self.err[(hz - 1) * n..hz * n];
        for (e, &i) in self.term_idx.iter().enumerate() {
            self.hard.b[e] = -e_h[i];
        }
        if let Some(c) = self.cons.as_mut() {
            c.set_rhs(&self.err, r, u_prev);
        }
        let build_time = t0.elapsed().as_secs_f64();

        let (try_hard, try_soft) = match self.cfg.terminal {
            TerminalMode::HardThenSoft => (true, true),
            TerminalMode::SoftOnly => (false, true),
            TerminalMode::HardOnly => (true, false),
        };
        let mut info = MpcInfo {
            problem: Problem::Fallback,
            status: QpStatus::Unsolved,
            hard_status: None,
            soft_status: None,
            iterations: 0,
            solver: self.cfg.solver,
            clarabel_fallbacks: 0,
            kkt_rejections: 0,
            hard_certified: false,
            constrained: false,
            state_softened: false,
            state_violation: 0.0,
            build_time,
            solve_time: 0.0,
        };
        let mut used: Option<(Problem, Source)> = None;
        if try_hard {
            if self.cfg.infeasibility_shortcut && self.model_finite && {
                let t = Terminal { e: &self.e_term, d: &self.hard.b[..self.term_idx.len()], lo: &self.lo_full, hi: &self.hi_full };
                self.cert.proves_infeasible(&t)
            } {
                info.hard_status = Some(QpStatus::PrimalInfeasible);
                info.status = QpStatus::PrimalInfeasible;
                info.hard_certified = true;
            } else {
                let (st, source) = self.attempt_with_rows(Problem::Hard, &mut info);
                info.hard_status = Some(st);
                info.status = st;
                if st.is_solved() {
                    used = Some((Problem::Hard, source));
                } else if let Some(z) = self.clarabel_hard.certificate().filter(|_| source == Source::Box(QpSolver::Clarabel)) {
                    // Keep Clarabel's certificate for the next steps' re-check.
                    self.cert.store(z);
                }
            }
        }
        if try_soft && used.is_none() {
            let (st, source) = self.attempt_with_rows(Problem::Soft, &mut info);
            info.soft_status = Some(st);
            info.status = st;
            if st.is_solved() {
                used = Some((Problem::Soft, source));
            }
        }
        if used.is_none() && self.cons.as_ref().is_some_and(|c| c.has_state_rows() && c.mode() == StateConstraints::Hard) {
            // Hard state rows made every attempted problem infeasible: the last one with
            // soft state rows.
            let which = if try_soft { Problem::Soft } else { Problem::Hard };
            let st = self.solve_rows(which, true, false, &mut info);
            info.status = st;
            if st.is_solved() {
                info.state_softened = true;
                used = Some((which, Source::Rows));
            }
        }
        match used {
            Some((p, source)) => {
                info.solver = match source {
                    Source::Box(s) => s,
                    Source::Rows => self.cfg.solver,
                };
                let x = match source {
                    Source::Box(QpSolver::ActiveSet) if p == Problem::Hard => self.as_hard.x(),
                    Source::Box(QpSolver::ActiveSet) => self.as_soft.x(),
                    Source::Box(QpSolver::Clarabel) if p == Problem::Hard => self.clarabel_hard.x(),
                    Source::Box(QpSolver::Clarabel) => self.clarabel_soft.x(),
                    Source::Rows => &self.cons_x[..],
                };
                // Interior points may sit a tolerance outside the box; applied inputs never do.
                for (i, (o, &v)) in self.plan.iter_mut().zip(x).enumerate() {
                    *o = v.clamp(self.cfg.u_low[i % m], self.cfg.u_high[i % m]);
                }
                info.problem = p;
            }
            None => {
                if self.has_plan {
                    self.plan.copy_within(m.., 0);
                } else {
                    for t in 0..hz {
                        self.plan[t * m..(t + 1) * m].copy_from_slice(u_prev);
                    }
                }
                for (i, o) in self.plan.iter_mut().enumerate() {
                    *o = o.clamp(self.cfg.u_low[i % m], self.cfg.u_high[i % m]);
                }
                info.problem = Problem::Fallback;
            }
        }
        if let Some(cons) = self.cons.as_ref() {
            cons.clamp_rate(&mut self.plan, u_prev, &self.cfg.u_low, &self.cfg.u_high);
            info.state_violation = cons.max_state_violation(&self.plan);
        }
        self.has_plan = true;
        out_u.copy_from_slice(&self.plan);
        Ok(info)
    }
}

/// One-shot solve on given matrices (the kernel behind Python `mk.solve_mpc`): builds a
/// controller, installs the model and solves once. h = len(g0), n = len(r), m = len(R).
/// `u_prev = None` means zeros. Returns the row-major (H, m) plan and the step info.
#[allow(clippy::too_many_arguments)]
pub fn solve_mpc(
    a: &[f64],
    b: &[f64],
    c: &[f64],
    g0: &[f64],
    r: &[f64],
    u_prev: Option<&[f64]>,
    config: &MpcConfig,
) -> Result<(Vec<f64>, MpcInfo)> {
    let (h, n, m) = (g0.len(), r.len(), config.r.len());
    if config.terminal_cost == TerminalCost::Riccati {
        return Err(MakoError::InvalidConfig {
            what: "terminal_cost".into(),
            reason: "riccati needs the lifting's Jacobian at the set point, which only a Controller has (a one-shot solve on matrices cannot linearize its model)".into(),
        });
    }
    let mut mpc = Mpc::new(n, m, h, config.clone())?;
    mpc.set_model(a, b, c)?;
    let zeros = vec![0.0; m];
    let mut out = vec![0.0; m * config.horizon];
    let info = mpc.solve(g0, r, u_prev.unwrap_or(&zeros), &mut out)?;
    Ok((out, info))
}
