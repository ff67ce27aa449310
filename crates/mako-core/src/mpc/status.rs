//! What a solve reports: the problem whose plan was applied ([`Problem`]), each QP
//! attempt's outcome ([`QpStatus`]: Clarabel's statuses plus the ways an attempt fails
//! around a solver) and the step's summary ([`MpcInfo`]).

use clarabel::solver::SolverStatus;

use super::config::QpSolver;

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

    pub(crate) fn from_clarabel(s: SolverStatus) -> Self {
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
    /// Attempts of this step whose active set repeated but whose point failed the KKT
    /// check (`AsStatus::Inaccurate`): the point was not used; Clarabel (for the hard
    /// problem, the infeasibility-certificate search first) decided instead.
    pub kkt_rejections: u32,
    /// The hard problem was skipped: an earlier certificate proved it infeasible again.
    pub hard_certified: bool,
    /// The applied plan came from a problem solved with its rows (state bounds, rate
    /// limits: `constraints`), because the box-only plan violated one.
    pub constrained: bool,
    /// Hard state rows made every attempted problem infeasible, so the plan is the soft
    /// state rows' (`state_constraints = "hard"`).
    pub state_softened: bool,
    /// The largest violation of a state bound by the applied plan's predictions
    /// (normalized units; 0 without bounds).
    pub state_violation: f64,
    /// Forming q and b and pushing data into the solvers (and their first setup).
    pub build_time: f64,
    /// Time inside the QP solvers (the active-set solver, its infeasibility-certificate
    /// search, Clarabel's `solve`), summed over the attempts.
    pub solve_time: f64,
}
