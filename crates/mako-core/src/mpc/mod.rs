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

mod active_set;
mod certificate;
mod clarabel_qp;
#[doc(hidden)]
pub mod condense; // public for the benchmarks only (benches/kernels.rs)

use std::time::Instant;

use clarabel::solver::SolverStatus;

pub use active_set::{ActiveSet, AsStatus};
use certificate::{Certificate, Terminal};
use clarabel_qp::Qp;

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

impl TerminalMode {
    /// Parse a name: `hard_then_soft`, `soft` (or `soft_only`), `hard` (or `hard_only`).
    pub fn from_name(s: &str) -> Result<Self> {
        match s {
            "hard_then_soft" => Ok(TerminalMode::HardThenSoft),
            "soft" | "soft_only" => Ok(TerminalMode::SoftOnly),
            "hard" | "hard_only" => Ok(TerminalMode::HardOnly),
            _ => Err(crate::error::bad_name("terminal", s, "hard_then_soft, soft, hard")),
        }
    }

    /// The canonical name (`from_name` reads it back).
    pub fn as_str(self) -> &'static str {
        match self {
            TerminalMode::HardThenSoft => "hard_then_soft",
            TerminalMode::SoftOnly => "soft",
            TerminalMode::HardOnly => "hard",
        }
    }
}

/// Which components of Ĉĝ_H = r̄ the hard problem imposes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TerminalComponents {
    /// All n components (paper, default).
    All,
    /// Only the components with Q_i > 0.
    Weighted,
}

impl TerminalComponents {
    /// Parse a name: `all` or `weighted`.
    pub fn from_name(s: &str) -> Result<Self> {
        match s {
            "all" => Ok(TerminalComponents::All),
            "weighted" => Ok(TerminalComponents::Weighted),
            _ => Err(crate::error::bad_name("terminal_components", s, "all, weighted")),
        }
    }

    /// The canonical name (`from_name` reads it back).
    pub fn as_str(self) -> &'static str {
        match self {
            TerminalComponents::All => "all",
            TerminalComponents::Weighted => "weighted",
        }
    }
}

/// Which QP solver a step uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum QpSolver {
    /// The dense primal–dual active-set solver (`active_set.rs`), warm-started from the
    /// previous plan; Clarabel solves any problem it does not converge on (default).
    ActiveSet,
    /// Clarabel's interior-point method on every problem (the reference).
    Clarabel,
}

impl QpSolver {
    pub const NAMES: &'static str = "active_set, clarabel";

    pub fn as_str(self) -> &'static str {
        match self {
            QpSolver::ActiveSet => "active_set",
            QpSolver::Clarabel => "clarabel",
        }
    }

    pub fn from_name(s: &str) -> Result<Self> {
        match s {
            "active_set" => Ok(QpSolver::ActiveSet),
            "clarabel" => Ok(QpSolver::Clarabel),
            _ => Err(MakoError::InvalidConfig { what: "solver".into(), reason: format!("unknown value {s:?}; valid: {}", Self::NAMES) }),
        }
    }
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
    /// The QP solver (active-set by default, Clarabel as its fallback).
    pub solver: QpSolver,
    /// Iteration cap of the active-set solver (each iteration is one Cholesky); past it
    /// the problem goes to Clarabel.
    pub as_max_iter: u32,
    /// Skip the hard problem when the infeasibility certificate of an earlier step still
    /// proves, on the new data, that no input in the box meets the terminal equality
    /// (exact: it never changes which problem is applied).
    pub infeasibility_shortcut: bool,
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
            solver: QpSolver::ActiveSet,
            as_max_iter: 50,
            infeasibility_shortcut: true,
            tol_gap: 1e-10,
            tol_feas: 1e-8,
        }
    }

    pub fn validate(&self, n: usize, m: usize) -> Result<()> {
        let bad = |what: &str, reason: &str| MakoError::InvalidConfig { what: what.into(), reason: reason.into() };
        if self.horizon == 0 {
            return Err(bad("horizon", "must be at least 1"));
        }
        if self.horizon > MAX_HORIZON {
            return Err(bad(
                "horizon",
                &format!("{} exceeds the limit {MAX_HORIZON}: the condensed QP has m·H variables and dense m·H × m·H matrices, so cost and memory grow as H² to H³ (SPEC's H is 16)", self.horizon),
            ));
        }
        if self.max_iter == 0 {
            return Err(bad("max_iter", "must be at least 1"));
        }
        if self.as_max_iter == 0 {
            return Err(bad("as_max_iter", "must be at least 1"));
        }
        check_len("Q", &self.q, n)?;
        check_len("R", &self.r, m)?;
        check_len("u_low", &self.u_low, m)?;
        check_len("u_high", &self.u_high, m)?;
        for (what, v) in [("Q", &self.q), ("R", &self.r), ("u_low", &self.u_low), ("u_high", &self.u_high)] {
            check_finite(what, v)?;
        }
        for (what, w) in [("Q", &self.q), ("R", &self.r)] {
            if let Some(i) = w.iter().position(|&v| v < 0.0) {
                return Err(MakoError::InvalidParameter {
                    name: format!("{what}[{i}]"),
                    value: w[i],
                    reason: "weights must be >= 0".into(),
                });
            }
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

/// Largest horizon accepted. The controller keeps about ten dense (m·H)² matrices and the
/// active-set solver factors (m·H)³/6 per iteration: at H = 256 and m = 3 that is ~45 MB and
/// ~80 Mflop per iteration — already far from real time (SPEC's H is 16); beyond it a typo
/// (H = 10000: 7 GB per matrix) would exhaust memory instead of failing.
pub const MAX_HORIZON: usize = 256;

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
    /// Solver iterations (interior-point iterations, or active-set factorizations),
    /// summed over the attempts.
    pub iterations: u32,
    /// The solver of the applied plan (for a fallback plan: the configured solver).
    pub solver: QpSolver,
    /// Attempts of this step that the active-set solver handed to Clarabel.
    pub clarabel_fallbacks: u32,
    /// The hard problem was skipped: an earlier certificate proved it infeasible again.
    pub hard_certified: bool,
    /// Forming q and b and pushing data into the solvers (and their first setup).
    pub build_time: f64,
    /// Time inside Clarabel's `solve`, summed over the attempts.
    pub solve_time: f64,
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
        let ne = term_idx.len();
        let mut hard = Qp::new(nu, ne);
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
            lo_full: (0..nu).map(|i| config.u_low[i % m]).collect(),
            hi_full: (0..nu).map(|i| config.u_high[i % m]).collect(),
            q_term: vec![0.0; nu],
            as_hard: ActiveSet::new(nu, ne),
            as_soft: ActiveSet::new(nu, 0),
            cert: Certificate::new(nu, ne),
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

    /// Forget the previous plan and the solvers' warm starts (episode start).
    pub fn reset(&mut self) {
        self.has_plan = false;
        self.cert.reset();
        self.as_hard.reset();
        self.as_soft.reset();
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
            (m, n, hz),
            &self.markov,
            &self.cfg.q,
            &self.cfg.r,
            self.cfg.penalize_first_move,
            &mut self.p_hard,
            &mut self.p_term,
        );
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
        self.model_finite = self.p_hard.iter().chain(&self.p_soft).chain(&self.e_term).all(|v| v.is_finite());
        self.hard.stale = true;
        self.soft.stale = true;
        self.model_pending = false;
    }

    /// Solve one problem with the configured solver (the active-set solver hands what it
    /// does not converge on to Clarabel). Returns the status and the solver whose point
    /// is valid.
    fn attempt(&mut self, which: Problem, info: &mut MpcInfo, build_time: &mut f64) -> (QpStatus, QpSolver) {
        let nu = self.nu;
        if self.cfg.solver == QpSolver::ActiveSet {
            let (qp, solver, p) = match which {
                Problem::Hard => (&self.hard, &mut self.as_hard, &self.p_hard),
                _ => (&self.soft, &mut self.as_soft, &self.p_soft),
            };
            if !(self.model_finite && qp.q.iter().chain(&qp.b).all(|v| v.is_finite())) {
                return (QpStatus::NonFiniteData, QpSolver::ActiveSet);
            }
            let ne = qp.n_eq;
            let eq = (ne > 0).then(|| (&self.e_term[..], &qp.b[..ne]));
            let t = Instant::now();
            solver.shift_warm_start(self.m);
            let (st, it) = solver.solve(p, &qp.q, &self.lo_full, &self.hi_full, eq, self.cfg.as_max_iter);
            info.solve_time += t.elapsed().as_secs_f64();
            info.iterations += it;
            if st == AsStatus::Solved && solver.x().iter().all(|v| v.is_finite()) {
                return (QpStatus::Solved, QpSolver::ActiveSet);
            }
            if which == Problem::Hard && self.cfg.infeasibility_shortcut {
                let t = Instant::now();
                // Start the search from the previous plan shifted by one stage.
                let (nu, m) = (self.nu, self.m);
                let (plan, has_plan) = (&self.plan, self.has_plan);
                let terminal = Terminal { e: &self.e_term, d: &self.hard.b[..self.term_idx.len()], lo: &self.lo_full, hi: &self.hi_full };
                let (proved, it) = self.cert.search(&terminal, |i| if has_plan { plan[(i + m).min(nu - m + i % m)] } else { 0.0 });
                info.solve_time += t.elapsed().as_secs_f64();
                info.iterations += it;
                if proved {
                    info.hard_certified = true;
                    return (QpStatus::PrimalInfeasible, QpSolver::ActiveSet);
                }
            }
            info.clarabel_fallbacks += 1;
        }
        let (qp, p) = if which == Problem::Hard { (&mut self.hard, &self.p_hard) } else { (&mut self.soft, &self.p_soft) };
        if qp.stale {
            let t = Instant::now();
            qp.load(nu, p, &self.e_term);
            *build_time += t.elapsed().as_secs_f64();
        }
        let (st, it, secs) = qp.run(nu, &self.cfg, self.model_finite, build_time);
        info.iterations += it;
        info.solve_time += secs;
        (st, QpSolver::Clarabel)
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
            return Err(MakoError::InvalidConfig { what: "Mpc".into(), reason: "set_model must be called before solve".into() });
        }
        let t0 = Instant::now();
        if self.model_pending {
            // A new model: Markov blocks and the free response in one pass over Â per step.
            let free = Some((g0, r, &mut self.err[..]));
            condense::markov_and_free(
                (h, m, n, hz),
                &self.a,
                &self.b,
                &self.c,
                free,
                &mut self.w0,
                &mut self.w1,
                &mut self.y_c,
                &mut self.markov,
            );
            self.finish_model();
        } else {
            condense::free_errors((h, n, hz), &self.a, &self.c, g0, r, &mut self.g_cur, &mut self.g_next, &mut self.err);
        }
        let up = self.cfg.penalize_first_move.then_some(u_prev);
        condense::gradients((m, n, hz), &self.markov, &self.cfg.q, &self.cfg.r, &self.err, up, &mut self.hard.q, &mut self.q_term);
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
            solver: self.cfg.solver,
            clarabel_fallbacks: 0,
            hard_certified: false,
            build_time: 0.0,
            solve_time: 0.0,
        };
        let mut used: Option<(Problem, QpSolver)> = None;
        if try_hard {
            if self.cfg.infeasibility_shortcut && self.model_finite && {
                let t = Terminal { e: &self.e_term, d: &self.hard.b[..self.term_idx.len()], lo: &self.lo_full, hi: &self.hi_full };
                self.cert.proves_infeasible(&t)
            } {
                info.hard_status = Some(QpStatus::PrimalInfeasible);
                info.status = QpStatus::PrimalInfeasible;
                info.hard_certified = true;
            } else {
                let (st, solver) = self.attempt(Problem::Hard, &mut info, &mut build_time);
                info.hard_status = Some(st);
                info.status = st;
                if st.is_solved() {
                    used = Some((Problem::Hard, solver));
                } else if let Some(z) = self.hard.certificate().filter(|_| solver == QpSolver::Clarabel) {
                    // Keep Clarabel's certificate for the next steps' re-check.
                    self.cert.store(z);
                }
            }
        }
        if try_soft && used.is_none() {
            let (st, solver) = self.attempt(Problem::Soft, &mut info, &mut build_time);
            info.soft_status = Some(st);
            info.status = st;
            if st.is_solved() {
                used = Some((Problem::Soft, solver));
            }
        }
        match used {
            Some((p, solver)) => {
                info.solver = solver;
                let x = match (p, solver) {
                    (Problem::Hard, QpSolver::ActiveSet) => self.as_hard.x(),
                    (_, QpSolver::ActiveSet) => self.as_soft.x(),
                    (Problem::Hard, QpSolver::Clarabel) => self.hard.x(),
                    (_, QpSolver::Clarabel) => self.soft.x(),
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
