//! The names and settings of the condensed MPC (SPEC §5): which problems a step tries
//! ([`TerminalMode`]), which terminal components the hard problem imposes
//! ([`TerminalComponents`]), which QP solver runs ([`QpSolver`]), and [`MpcConfig`] with its
//! defaults ([`MpcConfig::DEFAULT`]). The MPC knows nothing of the controller options: the
//! options layer (`crate::options`) takes its MPC defaults from here and builds an
//! `MpcConfig` (`ControllerOptions::mpc_config`).

use crate::error::{check_finite, check_len, MakoError, Result};

/// Which problems a step tries.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TerminalMode {
    /// Hard terminal equality first; the soft problem if that is not solved (SPEC §5, the
    /// shipped plants' default).
    HardThenSoft,
    /// The soft problem only (what the published evaluation effectively applied; the default
    /// of a user's plant).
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

/// The soft problem's terminal cost on e_H = Ĉĝ_H − r̄.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TerminalCost {
    /// e_w ‖e_H‖²_Q (SPEC §5, default).
    Output,
    /// e_w e_Hᵀ W e_H, W the Riccati cost-to-go of the MPC's stage cost under the current
    /// model linearized at the set point (`riccati`); the output cost wherever no converged
    /// solution exists.
    Riccati,
}

impl TerminalCost {
    pub const NAMES: &'static str = "output, riccati";

    pub fn from_name(s: &str) -> Result<Self> {
        match s {
            "output" => Ok(TerminalCost::Output),
            "riccati" => Ok(TerminalCost::Riccati),
            _ => Err(crate::error::bad_name("terminal_cost", s, Self::NAMES)),
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            TerminalCost::Output => "output",
            TerminalCost::Riccati => "riccati",
        }
    }
}

/// How the MPC treats the state bounds (`x_low`, `x_high`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StateConstraints {
    /// A slack per bounded state with an exact L1 penalty plus a quadratic term (weight
    /// `constraint_weight`): always feasible (default).
    Soft,
    /// Hard rows; a step whose problem they make infeasible solves the soft one instead and
    /// says so (`MpcInfo::state_softened`).
    Hard,
    /// The bounds are ignored by the MPC.
    Off,
}

impl StateConstraints {
    pub const NAMES: &'static str = "soft, hard, off";

    pub fn from_name(s: &str) -> Result<Self> {
        match s {
            "soft" => Ok(StateConstraints::Soft),
            "hard" => Ok(StateConstraints::Hard),
            "off" => Ok(StateConstraints::Off),
            _ => Err(crate::error::bad_name("state_constraints", s, Self::NAMES)),
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            StateConstraints::Soft => "soft",
            StateConstraints::Hard => "hard",
            StateConstraints::Off => "off",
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

/// The MPC's settings, everything in normalized coordinates. The controller builds it from
/// its options (`ControllerOptions::mpc_config`, whose MPC defaults are
/// [`MpcConfig::DEFAULT`]'s); the fields mean what the options of the same name mean
/// (`crate::options`).
#[derive(Clone, Debug, PartialEq)]
pub struct MpcConfig {
    /// H (16 in SPEC).
    pub horizon: usize,
    /// diag Q, length n, ≥ 0.
    pub q: Vec<f64>,
    /// diag R, length m, > 0 (`validate` rejects R_i ≤ 0).
    pub r: Vec<f64>,
    pub u_low: Vec<f64>,
    pub u_high: Vec<f64>,
    pub terminal: TerminalMode,
    pub terminal_components: TerminalComponents,
    /// e_w of the soft problem's terminal cost.
    pub end_weight: f64,
    /// What the soft problem's terminal cost weighs e_H with.
    pub terminal_cost: TerminalCost,
    /// Also penalize ‖ū_0 − ū_prev‖²_R.
    pub penalize_first_move: bool,
    /// Clarabel iteration limit per solve.
    pub max_iter: u32,
    pub solver: QpSolver,
    /// Iteration cap of the active-set solver; past it the problem goes to Clarabel.
    pub as_max_iter: u32,
    /// Skip the hard problem while an earlier infeasibility certificate still proves it
    /// infeasible (exact: it never changes which problem is applied).
    pub infeasibility_shortcut: bool,
    /// Clarabel's duality-gap and feasibility tolerances (see `ControllerOptions::tol_gap`).
    pub tol_gap: f64,
    pub tol_feas: f64,
    /// diag weights on ‖ū_t − ū_target‖² at every stage t = 0..H−1 (empty: none).
    pub input_cost: Vec<f64>,
    /// ū_target of `input_cost` (empty: 0, the data's mean input).
    pub u_target: Vec<f64>,
    /// Bounds on the predicted states Ĉĝ_t, t = 1..H (normalized; ±∞ per component; both
    /// empty: none). Rows of the QP (`constraints`).
    pub x_low: Vec<f64>,
    pub x_high: Vec<f64>,
    /// |ū_t − ū_{t−1}| ≤ du_max per input (normalized, ≥ 0, ∞ = none; empty: none), ū_{−1}
    /// the last applied input.
    pub du_max: Vec<f64>,
    pub state_constraints: StateConstraints,
    /// ρ > 0 of the soft state rows' penalty ρ Σ (ε + ε²).
    pub constraint_weight: f64,
}

impl MpcConfig {
    /// The one set of MPC defaults (the controller options' defaults of the same names are
    /// these): H = 16, the soft terminal problem on all components, e_w = 1, the first move
    /// penalized, the active-set solver. Empty weights and box: a configuration sets them.
    pub const DEFAULT: MpcConfig = MpcConfig {
        horizon: 16,
        q: Vec::new(),
        r: Vec::new(),
        u_low: Vec::new(),
        u_high: Vec::new(),
        terminal: TerminalMode::SoftOnly,
        terminal_components: TerminalComponents::All,
        end_weight: 1.0,
        terminal_cost: TerminalCost::Output,
        penalize_first_move: true,
        max_iter: 200,
        solver: QpSolver::ActiveSet,
        as_max_iter: 50,
        infeasibility_shortcut: true,
        tol_gap: 1e-10,
        tol_feas: 1e-8,
        input_cost: Vec::new(),
        u_target: Vec::new(),
        x_low: Vec::new(),
        x_high: Vec::new(),
        du_max: Vec::new(),
        state_constraints: StateConstraints::Soft,
        constraint_weight: 10.0,
    };

    /// The defaults ([`Self::DEFAULT`], those of `ControllerOptions::default()`) for the
    /// given weights and box. Before the options had one home, this constructor had its own
    /// defaults: hard-then-soft and no first-move penalty.
    pub fn new(q: Vec<f64>, r: Vec<f64>, u_low: Vec<f64>, u_high: Vec<f64>) -> Self {
        MpcConfig { q, r, u_low, u_high, ..Self::DEFAULT }
    }

    /// The state bounds (`validate_bounds`), the rate limits (≥ 0, inf: none) and the soft
    /// rows' weight (> 0): also what a system spec's limits are checked with.
    pub fn validate_limits(&self, n: usize, m: usize) -> Result<()> {
        validate_bounds(&self.x_low, &self.x_high, n)?;
        if !self.du_max.is_empty() {
            check_len("du_max", &self.du_max, m)?;
            if let Some(i) = self.du_max.iter().position(|v| v.is_nan() || *v < 0.0) {
                return Err(MakoError::InvalidParameter {
                    name: format!("du_max[{i}]"),
                    value: self.du_max[i],
                    reason: "a rate limit must be >= 0 (inf: none)".into(),
                });
            }
        }
        if !(self.constraint_weight.is_finite() && self.constraint_weight > 0.0) {
            return Err(MakoError::InvalidParameter {
                name: "constraint_weight".into(),
                value: self.constraint_weight,
                reason: "must be finite and > 0".into(),
            });
        }
        Ok(())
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
        if let Some(i) = self.q.iter().position(|&v| v < 0.0) {
            return Err(MakoError::InvalidParameter { name: format!("Q[{i}]"), value: self.q[i], reason: "weights must be >= 0".into() });
        }
        // R > 0: with it every diagonal entry of the condensed Hessian P is positive (for
        // H ≥ 2 or the first move penalized) and, with the first-move penalty, the Δu term
        // alone is definite. At R_i = 0, P can be singular (an input Q does not see, such
        // as the hard problem's last one, has a zero row and column), and the active-set
        // solver divides by P's diagonal and factors P_FF. Q may be 0 per component.
        if let Some(i) = self.r.iter().position(|&v| v <= 0.0) {
            return Err(MakoError::InvalidParameter {
                name: format!("R[{i}]"),
                value: self.r[i],
                reason: "input weights must be > 0 (the Δu penalty keeps the QP's Hessian definite)".into(),
            });
        }
        if self.u_low.iter().zip(&self.u_high).any(|(lo, hi)| lo > hi) {
            return Err(bad("input box", "u_low must be <= u_high"));
        }
        for (name, v) in [("tol_gap", self.tol_gap), ("tol_feas", self.tol_feas)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(MakoError::InvalidParameter { name: name.into(), value: v, reason: "must be positive".into() });
            }
        }
        if !self.input_cost.is_empty() {
            check_len("input_cost", &self.input_cost, m)?;
            check_finite("input_cost", &self.input_cost)?;
            if let Some(i) = self.input_cost.iter().position(|&v| v < 0.0) {
                return Err(MakoError::InvalidParameter {
                    name: format!("input_cost[{i}]"),
                    value: self.input_cost[i],
                    reason: "weights must be >= 0".into(),
                });
            }
        }
        if !self.u_target.is_empty() {
            check_len("u_target", &self.u_target, m)?;
            check_finite("u_target", &self.u_target)?;
        }
        self.validate_limits(n, m)?;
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

/// State bounds: both empty, or both of length n, no NaN, low ≤ high in every component
/// (±∞ allowed).
fn validate_bounds(lo: &[f64], hi: &[f64], n: usize) -> Result<()> {
    if lo.is_empty() && hi.is_empty() {
        return Ok(());
    }
    check_len("x_low", lo, n)?;
    check_len("x_high", hi, n)?;
    for (what, v) in [("x_low", lo), ("x_high", hi)] {
        if let Some(i) = v.iter().position(|x| x.is_nan()) {
            return Err(MakoError::InvalidParameter {
                name: format!("{what}[{i}]"),
                value: f64::NAN,
                reason: "a bound must be a number (inf: none)".into(),
            });
        }
    }
    if let Some(i) = (0..n).find(|&i| lo[i] > hi[i]) {
        return Err(MakoError::InvalidConfig {
            what: "state bounds".into(),
            reason: format!("x_low[{i}] = {} > x_high[{i}] = {}", lo[i], hi[i]),
        });
    }
    Ok(())
}

/// Largest horizon accepted. The controller keeps about ten dense (m·H)² matrices and the
/// active-set solver factors (m·H)³/6 per iteration: at H = 256 and m = 3 that is ~45 MB and
/// ~80 Mflop per iteration — already far from real time (SPEC's H is 16); beyond it a typo
/// (H = 10000: 7 GB per matrix) would exhaust memory instead of failing.
pub const MAX_HORIZON: usize = 256;
