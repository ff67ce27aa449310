//! Condensed MPC of SPEC §5, solved with Clarabel.
//!
//! Decision U = (ū_0 … ū_{H−1}) ∈ R^{m·H}; from ĝ_0 = ψ(x̄_k), ĝ_{t+1} = Â ĝ_t + B̂ ū_t:
//!
//! ```text
//! min  Σ_{t=1}^{H−1} ‖Ĉĝ_t − r̄‖²_Q + Σ_{t=1}^{H−1} ‖ū_t − ū_{t−1}‖²_R  [+ ‖ū_0 − ū_prev‖²_R]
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
//! Clarabel form: min ½UᵀPU + qᵀU s.t. A U + s = b. Hard: rows [S_H(terminal rows); I; −I]
//! with cones [ZeroCone(n_eq), Nonneg(2mH)], b = [r̄ − f_H; ū_hi; −ū_lo]; soft: [I; −I] only.
//! One persistent solver per problem; P, A are pushed (in CSC value order, the dense
//! upper-triangular pattern with its zeros) only after `set_model`, q, b every solve.
//! No regularization is added to P: Clarabel regularizes its KKT system itself, and the box
//! keeps every problem bounded even where P is only semidefinite.

mod condense;

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::time::Instant;

use clarabel::algebra::*;
use clarabel::solver::*;

use crate::error::{check_finite, check_len, MakoError, Result};

/// Which problems a step tries.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TerminalMode {
    /// Hard terminal equality first; the soft problem if that is not solved (SPEC default).
    HardThenSoft,
    /// The soft problem only (what the published evaluation effectively applied).
    SoftOnly,
    /// The hard problem only; a failure goes straight to the fallback plan.
    HardOnly,
}

/// Which components of Ĉĝ_H = r̄ the hard problem imposes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TerminalComponents {
    /// All n components (paper, default).
    All,
    /// Only the components with Q_i > 0.
    Weighted,
}

/// Controller settings; everything in normalized coordinates.
#[derive(Clone, Debug, PartialEq)]
pub struct MpcConfig {
    /// H (16 in SPEC).
    pub horizon: usize,
    /// diag Q, length n, ≥ 0.
    pub q: Vec<f64>,
    /// diag R, length m, ≥ 0.
    pub r: Vec<f64>,
    pub u_low: Vec<f64>,
    pub u_high: Vec<f64>,
    pub mode: TerminalMode,
    pub terminal: TerminalComponents,
    /// e_w of the soft problem's terminal cost (1 / 10 / 1).
    pub end_weight: f64,
    /// Also penalize ‖ū_0 − ū_prev‖²_R (off by default).
    pub penalize_first_move: bool,
    /// Clarabel iteration limit per solve.
    pub max_iter: u32,
    /// Clarabel's duality-gap tolerance (absolute and relative). The QP objective omits
    /// the constant Σ‖f_t − r̄‖²_Q, so a relative gap is relative to a number that can be
    /// much larger than the cost itself; Clarabel's 1e-8 then leaves plans accurate to only
    /// ~1e-4 on ill-conditioned problems. 1e-10 costs about one more iteration.
    pub tol_gap: f64,
    /// Clarabel's primal/dual feasibility tolerance.
    pub tol_feas: f64,
}

impl MpcConfig {
    /// SPEC defaults (H = 16, hard-then-soft on all components, e_w = 1) for the given
    /// weights and box.
    pub fn new(q: Vec<f64>, r: Vec<f64>, u_low: Vec<f64>, u_high: Vec<f64>) -> Self {
        MpcConfig {
            horizon: 16,
            q,
            r,
            u_low,
            u_high,
            mode: TerminalMode::HardThenSoft,
            terminal: TerminalComponents::All,
            end_weight: 1.0,
            penalize_first_move: false,
            max_iter: 200,
            tol_gap: 1e-10,
            tol_feas: 1e-8,
        }
    }

    pub fn validate(&self, n: usize, m: usize) -> Result<()> {
        let bad = |what: &str, reason: &str| MakoError::InvalidConfig { what: what.into(), reason: reason.into() };
        if self.horizon == 0 {
            return Err(bad("horizon", "must be at least 1"));
        }
        if self.max_iter == 0 {
            return Err(bad("max_iter", "must be at least 1"));
        }
        check_len("Q", &self.q, n)?;
        check_len("R", &self.r, m)?;
        check_len("u_low", &self.u_low, m)?;
        check_len("u_high", &self.u_high, m)?;
        for (what, v) in [("Q", &self.q), ("R", &self.r), ("u_low", &self.u_low), ("u_high", &self.u_high)] {
            check_finite(what, v)?;
        }
        if self.q.iter().chain(&self.r).any(|&w| w < 0.0) {
            return Err(bad("Q/R", "weights must be >= 0"));
        }
        if self.u_low.iter().zip(&self.u_high).any(|(lo, hi)| lo > hi) {
            return Err(bad("input box", "u_low must be <= u_high"));
        }
        for (name, v) in [("tol_gap", self.tol_gap), ("tol_feas", self.tol_feas)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(MakoError::InvalidParameter { name: name.into(), value: v, reason: "must be positive".into() });
            }
        }
        if !(self.end_weight.is_finite() && self.end_weight >= 0.0) {
            return Err(MakoError::InvalidParameter {
                name: "end_weight".into(),
                value: self.end_weight,
                reason: "must be finite and >= 0".into(),
            });
        }
        Ok(())
    }
}

/// Which problem produced the applied plan.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Problem {
    Hard,
    Soft,
    Fallback,
}

impl Problem {
    pub fn as_str(self) -> &'static str {
        match self {
            Problem::Hard => "hard",
            Problem::Soft => "soft",
            Problem::Fallback => "fallback",
        }
    }
}

/// Outcome of one QP attempt: Clarabel's statuses plus the ways an attempt can fail
/// before or around the solver.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum QpStatus {
    Solved,
    AlmostSolved,
    PrimalInfeasible,
    DualInfeasible,
    AlmostPrimalInfeasible,
    AlmostDualInfeasible,
    MaxIterations,
    MaxTime,
    NumericalError,
    InsufficientProgress,
    CallbackTerminated,
    Unsolved,
    /// P, q, A or b contained inf/NaN (e.g. an exploding model); the solver was not called.
    NonFiniteData,
    /// The solver reported success but returned a non-finite point.
    NonFiniteSolution,
    /// Clarabel refused the setup or the data update.
    SetupFailed,
    /// Clarabel panicked; the solver is rebuilt on its next use.
    Panicked,
}

impl QpStatus {
    /// Solved and AlmostSolved count as solved.
    pub fn is_solved(self) -> bool {
        matches!(self, QpStatus::Solved | QpStatus::AlmostSolved)
    }

    pub fn as_str(self) -> &'static str {
        match self {
            QpStatus::Solved => "Solved",
            QpStatus::AlmostSolved => "AlmostSolved",
            QpStatus::PrimalInfeasible => "PrimalInfeasible",
            QpStatus::DualInfeasible => "DualInfeasible",
            QpStatus::AlmostPrimalInfeasible => "AlmostPrimalInfeasible",
            QpStatus::AlmostDualInfeasible => "AlmostDualInfeasible",
            QpStatus::MaxIterations => "MaxIterations",
            QpStatus::MaxTime => "MaxTime",
            QpStatus::NumericalError => "NumericalError",
            QpStatus::InsufficientProgress => "InsufficientProgress",
            QpStatus::CallbackTerminated => "CallbackTerminated",
            QpStatus::Unsolved => "Unsolved",
            QpStatus::NonFiniteData => "NonFiniteData",
            QpStatus::NonFiniteSolution => "NonFiniteSolution",
            QpStatus::SetupFailed => "SetupFailed",
            QpStatus::Panicked => "Panicked",
        }
    }

    fn from_clarabel(s: SolverStatus) -> Self {
        match s {
            SolverStatus::Solved => QpStatus::Solved,
            SolverStatus::AlmostSolved => QpStatus::AlmostSolved,
            SolverStatus::PrimalInfeasible => QpStatus::PrimalInfeasible,
            SolverStatus::DualInfeasible => QpStatus::DualInfeasible,
            SolverStatus::AlmostPrimalInfeasible => QpStatus::AlmostPrimalInfeasible,
            SolverStatus::AlmostDualInfeasible => QpStatus::AlmostDualInfeasible,
            SolverStatus::MaxIterations => QpStatus::MaxIterations,
            SolverStatus::MaxTime => QpStatus::MaxTime,
            SolverStatus::NumericalError => QpStatus::NumericalError,
            SolverStatus::InsufficientProgress => QpStatus::InsufficientProgress,
            SolverStatus::CallbackTerminated => QpStatus::CallbackTerminated,
            SolverStatus::Unsolved => QpStatus::Unsolved,
        }
    }
}

impl std::fmt::Display for QpStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// What one `solve` did. Times are seconds, measured here (Clarabel's own `solve_time`
/// accumulates over an updated solver's lifetime).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MpcInfo {
    pub problem: Problem,
    /// Status of the problem whose plan was applied; for a fallback, of the last attempt.
    pub status: QpStatus,
    /// Per-problem statuses; `None` where that problem was not attempted.
    pub hard_status: Option<QpStatus>,
    pub soft_status: Option<QpStatus>,
    /// Interior-point iterations, summed over the attempts.
    pub iterations: u32,
    /// Forming q and b and pushing data into the solvers (and their first setup).
    pub build_time: f64,
    /// Time inside Clarabel's `solve`, summed over the attempts.
    pub solve_time: f64,
}

/// One persistent Clarabel problem with its own value buffers (CSC order).
struct Qp {
    solver: Option<DefaultSolver<f64>>,
    /// P and A changed since they were last pushed.
    dirty: bool,
    p_vals: Vec<f64>,
    a_vals: Vec<f64>,
    q: Vec<f64>,
    b: Vec<f64>,
    /// Rows of the ZeroCone (0 for the soft problem).
    n_eq: usize,
}

impl Qp {
    fn new(nu: usize, n_eq: usize) -> Self {
        Qp {
            solver: None,
            dirty: true,
            p_vals: vec![0.0; nu * (nu + 1) / 2],
            a_vals: vec![0.0; nu * (n_eq + 2)],
            q: vec![0.0; nu],
            b: vec![0.0; n_eq + 2 * nu],
            n_eq,
        }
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

    fn build(&mut self, nu: usize, cfg: &MpcConfig) -> std::result::Result<(), ()> {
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
        let solver = DefaultSolver::new(&p, &self.q, &a, &self.b, &cones, settings).map_err(|_| ())?;
        if !solver.is_data_update_allowed() {
            return Err(());
        }
        self.solver = Some(solver);
        self.dirty = false;
        Ok(())
    }

    /// Push the current data and solve. Returns (status, iterations, seconds in solve).
    fn run(&mut self, nu: usize, cfg: &MpcConfig, data_finite: bool, build_s: &mut f64) -> (QpStatus, u32, f64) {
        let t0 = Instant::now();
        if !(data_finite && self.q.iter().chain(&self.b).all(|v| v.is_finite())) {
            return (QpStatus::NonFiniteData, 0, 0.0);
        }
        if self.solver.is_none() {
            // Built on first use with real data: Clarabel equilibrates once, at setup, and
            // keeps that scaling for every later update, so a representative problem (not
            // a placeholder) should set it.
            if self.build(nu, cfg).is_err() {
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
            ok &= solver.update_q(&self.q).is_ok();
            ok &= solver.update_b(&self.b).is_ok();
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

    fn x(&self) -> &[f64] {
        &self.solver.as_ref().expect("solved").solution.x
    }
}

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
    c: Vec<f64>,
    has_model: bool,
    /// P and A are finite (false after an overflowing model).
    model_finite: bool,
    markov: Vec<f64>,
    w0: Vec<f64>,
    w1: Vec<f64>,
    p_hard: Vec<f64>,
    p_term: Vec<f64>,
    q_term: Vec<f64>,
    g_cur: Vec<f64>,
    g_next: Vec<f64>,
    err: Vec<f64>,
    hard: Qp,
    soft: Qp,
    plan: Vec<f64>,
    has_plan: bool,
}

impl Mpc {
    /// A controller for n states, m inputs and h observables. Validates the configuration;
    /// the Clarabel solvers are set up on their first use.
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
        let term_idx: Vec<usize> = match config.terminal {
            TerminalComponents::All => (0..n).collect(),
            TerminalComponents::Weighted => (0..n).filter(|&i| config.q[i] > 0.0).collect(),
        };
        let mut hard = Qp::new(nu, term_idx.len());
        let mut soft = Qp::new(nu, 0);
        // Constant parts: the box rows of A and b.
        for qp in [&mut hard, &mut soft] {
            let ne = qp.n_eq;
            for c in 0..nu {
                qp.a_vals[c * (ne + 2) + ne] = 1.0;
                qp.a_vals[c * (ne + 2) + ne + 1] = -1.0;
                qp.b[ne + c] = config.u_high[c % m];
                qp.b[ne + nu + c] = -config.u_low[c % m];
            }
        }
        Ok(Mpc {
            n,
            m,
            h,
            nu,
            term_idx,
            a: vec![0.0; h * h],
            c: vec![0.0; n * h],
            has_model: false,
            model_finite: false,
            markov: vec![0.0; hz * n * m],
            w0: vec![0.0; h * m],
            w1: vec![0.0; h * m],
            p_hard: vec![0.0; nu * nu],
            p_term: vec![0.0; nu * nu],
            q_term: vec![0.0; nu],
            g_cur: vec![0.0; h],
            g_next: vec![0.0; h],
            err: vec![0.0; hz * n],
            hard,
            soft,
            plan: vec![0.0; nu],
            has_plan: false,
            cfg: config,
        })
    }

    pub fn config(&self) -> &MpcConfig {
        &self.cfg
    }
    /// (n, m, h, H)
    pub fn dims(&self) -> (usize, usize, usize, usize) {
        (self.n, self.m, self.h, self.cfg.horizon)
    }
    /// Number of terminal-equality rows of the hard problem.
    pub fn terminal_rows(&self) -> usize {
        self.term_idx.len()
    }

    /// The last applied plan (row-major (H, m)), if any since construction or `reset`.
    pub fn last_plan(&self) -> Option<&[f64]> {
        self.has_plan.then_some(&self.plan[..])
    }

    /// Forget the previous plan (episode start).
    pub fn reset(&mut self) {
        self.has_plan = false;
    }

    /// Install Â (h×h), B̂ (h×m), Ĉ (n×h), row-major: Markov blocks, Hessians and the
    /// terminal rows are rebuilt into the preallocated buffers. Errors only for wrong
    /// shapes or non-finite entries; an overflow in the condensing is reported by the next
    /// `solve` as `NonFiniteData`.
    pub fn set_model(&mut self, a: &[f64], b: &[f64], c: &[f64]) -> Result<()> {
        let (n, m, h, hz, nu) = (self.n, self.m, self.h, self.cfg.horizon, self.nu);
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
        self.c.copy_from_slice(c);
        condense::markov_blocks((h, m, n, hz), a, b, c, &mut self.w0, &mut self.w1, &mut self.markov);
        condense::hessians(
            (m, n, hz),
            &self.markov,
            &self.cfg.q,
            &self.cfg.r,
            self.cfg.penalize_first_move,
            &mut self.p_hard,
            &mut self.p_term,
        );
        // Upper triangles in CSC order: column c, rows 0..=c.
        let ew = self.cfg.end_weight;
        let mut k = 0;
        for col in 0..nu {
            for row in 0..=col {
                let v = self.p_hard[row * nu + col];
                self.hard.p_vals[k] = v;
                self.soft.p_vals[k] = v + ew * self.p_term[row * nu + col];
                k += 1;
            }
        }
        // Terminal rows S_H[i, (j, p)] = M_{H−1−j}[i, p].
        let ne = self.term_idx.len();
        for j in 0..hz {
            let mk = &self.markov[(hz - 1 - j) * n * m..(hz - j) * n * m];
            for p in 0..m {
                let col = j * m + p;
                for (e, &i) in self.term_idx.iter().enumerate() {
                    self.hard.a_vals[col * (ne + 2) + e] = mk[i * m + p];
                }
            }
        }
        self.model_finite = self.hard.p_vals.iter().chain(&self.soft.p_vals).chain(&self.hard.a_vals).all(|v| v.is_finite());
        self.hard.dirty = true;
        self.soft.dirty = true;
        self.has_model = true;
        Ok(())
    }

    /// One control step: writes the plan (row-major (H, m)) into `out_u` and reports what
    /// happened. `u_prev` is the last applied input (for the optional first-move penalty and
    /// the hold fallback). Errors only for wrong lengths, non-finite arguments or a missing
    /// model — never for a solver outcome.
    pub fn solve(&mut self, g0: &[f64], r: &[f64], u_prev: &[f64], out_u: &mut [f64]) -> Result<MpcInfo> {
        let (n, m, h, hz, nu) = (self.n, self.m, self.h, self.cfg.horizon, self.nu);
        for (what, v, len) in [("g0", g0, h), ("r", r, n), ("u_prev", u_prev, m), ("out_u", &*out_u, nu)] {
            check_len(what, v, len)?;
        }
        check_finite("g0", g0)?;
        check_finite("r", r)?;
        check_finite("u_prev", u_prev)?;
        if !self.has_model {
            return Err(MakoError::InvalidConfig {
                what: "Mpc".into(),
                reason: "set_model must be called before solve".into(),
            });
        }
        let t0 = Instant::now();
        condense::free_errors((h, n, hz), &self.a, &self.c, g0, r, &mut self.g_cur, &mut self.g_next, &mut self.err);
        let up = self.cfg.penalize_first_move.then_some(u_prev);
        condense::gradients(
            (m, n, hz),
            &self.markov,
            &self.cfg.q,
            &self.cfg.r,
            &self.err,
            up,
            &mut self.hard.q,
            &mut self.q_term,
        );
        let ew = self.cfg.end_weight;
        for i in 0..nu {
            self.soft.q[i] = self.hard.q[i] + ew * self.q_term[i];
        }
        // Terminal equality S_H U = r̄ − f_H  ⇔  S_H U = −e_H.
        let e_h = &self.err[(hz - 1) * n..hz * n];
        for (e, &i) in self.term_idx.iter().enumerate() {
            self.hard.b[e] = -e_h[i];
        }
        let mut build_time = t0.elapsed().as_secs_f64();

        let (try_hard, try_soft) = match self.cfg.mode {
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
            build_time: 0.0,
            solve_time: 0.0,
        };
        let mut used: Option<Problem> = None;
        if try_hard {
            let (st, it, secs) = self.hard.run(nu, &self.cfg, self.model_finite, &mut build_time);
            info.hard_status = Some(st);
            info.status = st;
            info.iterations += it;
            info.solve_time += secs;
            if st.is_solved() {
                used = Some(Problem::Hard);
            }
        }
        if try_soft && used.is_none() {
            let (st, it, secs) = self.soft.run(nu, &self.cfg, self.model_finite, &mut build_time);
            info.soft_status = Some(st);
            info.status = st;
            info.iterations += it;
            info.solve_time += secs;
            if st.is_solved() {
                used = Some(Problem::Soft);
            }
        }
        match used {
            Some(p) => {
                let x = if p == Problem::Hard { self.hard.x() } else { self.soft.x() };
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
        self.has_plan = true;
        out_u.copy_from_slice(&self.plan);
        info.build_time = build_time;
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
    let mut mpc = Mpc::new(n, m, h, config.clone())?;
    mpc.set_model(a, b, c)?;
    let zeros = vec![0.0; m];
    let mut out = vec![0.0; m * config.horizon];
    let info = mpc.solve(g0, r, u_prev.unwrap_or(&zeros), &mut out)?;
    Ok((out, info))
}
