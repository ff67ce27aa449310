//! The stages of one QP solve, behind one trait: the active-set solver, the search for an
//! infeasibility certificate (hard problem only) and Clarabel. `Mpc` runs them as a chain
//! (`Mpc::attempt`): each stage either settles the problem or passes it on to the next.
//! The solvers' own modules know nothing of the chain; this module is where each one is
//! told what to read, what to count and when to give up.

use std::time::Instant;

use super::active_set::{ActiveSet, AsStatus};
use super::certificate::{Certificate, Terminal};
use super::clarabel_qp::{Qp, QpVectors};
use super::config::{MpcConfig, QpSolver};
use super::status::{MpcInfo, QpStatus};

/// One QP as every stage reads it, min ½UᵀPU + qᵀU s.t. lo ≤ U ≤ hi [, E U = d], and what
/// the stages need besides. Read-only for every stage.
pub(crate) struct StageInput<'a> {
    /// P, full symmetric nu×nu, row-major.
    pub p: &'a [f64],
    /// q, and b = [d; ū_hi; −ū_lo] (Clarabel's form; d = −e_H, n_eq rows).
    pub v: &'a QpVectors,
    /// The terminal rows E = S_H, n_eq×nu row-major (empty for the soft problem).
    pub e: &'a [f64],
    /// The box, per variable (nu).
    pub lo: &'a [f64],
    pub hi: &'a [f64],
    /// P, E, q and b are all finite.
    pub finite: bool,
    /// Inputs per stage: the warm starts shift by m variables.
    pub m: usize,
    /// The previously applied plan, if any (the certificate search starts from it, shifted).
    pub prev_plan: Option<&'a [f64]>,
    pub cfg: &'a MpcConfig,
}

impl StageInput<'_> {
    fn q(&self) -> &[f64] {
        &self.v.q
    }
    /// The terminal right-hand side d (n_eq).
    fn d(&self) -> &[f64] {
        &self.v.b[..self.v.n_eq]
    }
}

/// What a stage made of the problem.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum StageOutcome {
    /// This is the problem's status, solved or not (a proof of infeasibility, data that is
    /// not finite, Clarabel's verdict); the chain stops. If solved, the stage's own point
    /// is the solution.
    Settled(QpStatus),
    /// Nothing concluded: the next stage tries.
    PassOn,
}

/// One stage of the chain.
///
/// A stage may mutate only its own state (the active-set solver its warm start and point,
/// the certificate search its workspace and stored certificate, Clarabel its packed copies
/// of P and A and its solver), and may only add to the counters of `MpcInfo`: `iterations`,
/// `solve_time`, `build_time`, `kkt_rejections`, `hard_certified`. It may not change the
/// problem (`StageInput` is shared and read-only) nor `MpcInfo`'s statuses, `problem`,
/// `solver` or `clarabel_fallbacks`, which belong to the chain and its caller. Data that is
/// not finite (`!input.finite`) is settled as `NonFiniteData` by the first stage that
/// sees it.
pub(crate) trait QpStage {
    /// The solver reported for what this stage settles (the certificate search reports
    /// the active-set solver, whose configuration it belongs to).
    fn solver(&self) -> QpSolver;
    fn try_solve(&mut self, input: &StageInput<'_>, info: &mut MpcInfo) -> StageOutcome;
}

/// The dense active-set solver, warm-started from its previous active set shifted by one
/// stage. Passes on what it does not converge on and a point that fails the KKT check
/// (counted in `kkt_rejections`).
impl QpStage for ActiveSet {
    fn solver(&self) -> QpSolver {
        QpSolver::ActiveSet
    }

    fn try_solve(&mut self, input: &StageInput<'_>, info: &mut MpcInfo) -> StageOutcome {
        if !input.finite {
            return StageOutcome::Settled(QpStatus::NonFiniteData);
        }
        let eq = (input.v.n_eq > 0).then(|| (input.e, input.d()));
        let t = Instant::now();
        self.shift_warm_start(input.m);
        let (st, it) = self.solve(input.p, input.q(), input.lo, input.hi, eq, input.cfg.as_max_iter);
        info.solve_time += t.elapsed().as_secs_f64();
        info.iterations += it;
        if st == AsStatus::Solved && self.x().iter().all(|v| v.is_finite()) {
            return StageOutcome::Settled(QpStatus::Solved);
        }
        // A repeated active set whose point failed the KKT check: not used (counted).
        info.kkt_rejections += (st == AsStatus::Inaccurate) as u32;
        StageOutcome::PassOn
    }
}

/// The search for a Farkas certificate of the hard problem's terminal rows, from the
/// previous plan shifted by one stage: settles the problem as `PrimalInfeasible` (and sets
/// `hard_certified`) when it proves it, passes it on otherwise.
impl QpStage for Certificate {
    fn solver(&self) -> QpSolver {
        QpSolver::ActiveSet
    }

    fn try_solve(&mut self, input: &StageInput<'_>, info: &mut MpcInfo) -> StageOutcome {
        if !input.finite {
            return StageOutcome::Settled(QpStatus::NonFiniteData);
        }
        let (nu, m) = (input.q().len(), input.m);
        let terminal = Terminal { e: input.e, d: input.d(), lo: input.lo, hi: input.hi };
        let t = Instant::now();
        let (proved, it) = self.search(&terminal, |i| input.prev_plan.map_or(0.0, |plan| plan[(i + m).min(nu - m + i % m)]));
        info.solve_time += t.elapsed().as_secs_f64();
        info.iterations += it;
        if proved {
            info.hard_certified = true;
            return StageOutcome::Settled(QpStatus::PrimalInfeasible);
        }
        StageOutcome::PassOn
    }
}

/// Clarabel, the last stage: packs P and A first when the model changed since, and always
/// settles (its status, whatever it is, is the problem's).
impl QpStage for Qp {
    fn solver(&self) -> QpSolver {
        QpSolver::Clarabel
    }

    fn try_solve(&mut self, input: &StageInput<'_>, info: &mut MpcInfo) -> StageOutcome {
        if self.stale {
            let t = Instant::now();
            self.load(input.q().len(), input.p, input.e);
            info.build_time += t.elapsed().as_secs_f64();
        }
        let (st, it, secs) = self.run(input.cfg, input.v, input.finite, &mut info.build_time);
        info.iterations += it;
        info.solve_time += secs;
        StageOutcome::Settled(st)
    }
}
