//! The rows of the condensed QP beyond the input box (DESIGN.md, "Constraints"): state
//! bounds on the predicted outputs and input-rate limits, built here from the prediction
//! matrices and solved, when they bind, by the dual active-set solver (`dual_qp`) with
//! Clarabel behind it.
//!
//! With y_t = Ĉĝ_t = f_t + S_t U (`condense`), for t = 1..H and every state i with a finite
//! bound:
//!
//! ```text
//! hard:   S_t[i] U ≤ x̄_hi,i − f_t,i          −S_t[i] U ≤ f_t,i − x̄_lo,i
//! soft:   S_t[i] U − ε_i ≤ x̄_hi,i − f_t,i    −S_t[i] U − ε_i ≤ f_t,i − x̄_lo,i,   ε_i ≥ 0,
//!         + ρ Σ_i (ε_i + ε_i²) in the cost (an exact L1 penalty plus a quadratic term)
//! rate:   |ū_t,j − ū_{t−1},j| ≤ Δū_j  (t = 0..H−1, ū_{−1} = ū_prev; always hard)
//! ```
//!
//! One slack per bounded state component bounds its largest violation over the horizon,
//! so the soft problem has at most n more variables. The bounds act on Ĉĝ_t: exact for the
//! `rls` law's state-inclusive lifted model (Ĉ selects x̄), the encoder's reconstruction
//! for the paper's laws.
//!
//! The box-only problem is solved first, as without rows (`Mpc::attempt`); only when its
//! plan violates a row does this module solve the problem with its rows. So limits that do
//! not bind leave the plan bit for bit what it was without them.

use super::config::{MpcConfig, StateConstraints};
use super::dual_qp::{Con, DenseQp, DualQp, DualStatus, Rows};
use crate::dims::Dims;

/// Relative tolerance of the check that a box-only plan satisfies the rows (the dual
/// solver's own feasibility tolerance, `dual_qp::FEAS_TOL`, is tighter).
const ROW_TOL: f64 = 1e-9;

#[derive(Clone, Copy, Debug)]
struct StateRow {
    /// 1..=H
    t: usize,
    i: usize,
    upper: bool,
    slack: usize,
}

#[derive(Clone, Copy, Debug)]
struct RateRow {
    /// 0..H
    t: usize,
    j: usize,
    upper: bool,
}

/// The problem without its rows: P (nu×nu), q, the box [, the terminal rows (E, d)].
#[derive(Clone, Copy)]
pub(crate) struct BoxQp<'a> {
    pub p: &'a [f64],
    pub q: &'a [f64],
    pub lo: &'a [f64],
    pub hi: &'a [f64],
    pub eq: Option<(&'a [f64], &'a [f64])>,
}

pub(crate) struct Constraints {
    dims: Dims,
    nu: usize,
    mode: StateConstraints,
    weight: f64,
    x_lo: Vec<f64>,
    x_hi: Vec<f64>,
    du: Vec<f64>,
    state_rows: Vec<StateRow>,
    rate_rows: Vec<RateRow>,
    /// Bounded state components (one slack each in the soft problem).
    n_slack: usize,
    /// Rows (state rows, then rate rows) × (nu + n_slack), row-major.
    g: Vec<f64>,
    h: Vec<f64>,
    p_ext: Vec<f64>,
    q_ext: Vec<f64>,
    lo_ext: Vec<f64>,
    hi_ext: Vec<f64>,
    pub(crate) solver: DualQp,
    /// Row of state bound (t, i, side) at index ((t−1)·n + i)·2 + side (side 0 upper, 1
    /// lower), of rate limit (t, j, side) at rate_index[(t·m + j)·2 + side]; usize::MAX: none.
    state_index: Vec<usize>,
    rate_index: Vec<usize>,
    /// The active set of the last problem solved with its rows, and which problem it was
    /// (hard terminal, soft state rows): the next step's guess, shifted by one stage.
    prev: Vec<Con>,
    prev_kind: Option<(bool, bool)>,
    warm: Vec<Con>,
}

impl Constraints {
    /// The rows the configuration asks for, or `None` when it asks for none (no finite state
    /// bound with `state_constraints` on, no finite rate limit).
    pub(crate) fn new(dims: Dims, cfg: &MpcConfig) -> Option<Self> {
        let Dims { n, m, horizon: hz, .. } = dims;
        let nu = m * hz;
        let states_on = cfg.state_constraints != StateConstraints::Off && !cfg.x_low.is_empty();
        let mut state_rows = Vec::new();
        let mut n_slack = 0;
        if states_on {
            for i in 0..n {
                let (lo, hi) = (cfg.x_low[i], cfg.x_high[i]);
                if !(lo.is_finite() || hi.is_finite()) {
                    continue;
                }
                for t in 1..=hz {
                    if hi.is_finite() {
                        state_rows.push(StateRow { t, i, upper: true, slack: n_slack });
                    }
                    if lo.is_finite() {
                        state_rows.push(StateRow { t, i, upper: false, slack: n_slack });
                    }
                }
                n_slack += 1;
            }
        }
        let mut rate_rows = Vec::new();
        for t in 0..hz {
            for (j, &d) in cfg.du_max.iter().enumerate() {
                if d.is_finite() {
                    rate_rows.push(RateRow { t, j, upper: true });
                    rate_rows.push(RateRow { t, j, upper: false });
                }
            }
        }
        let rows = state_rows.len() + rate_rows.len();
        if rows == 0 {
            return None;
        }
        let nv = nu + n_slack;
        let mut g = vec![0.0; rows * nv];
        for (k, r) in state_rows.iter().enumerate() {
            g[k * nv + nu + r.slack] = -1.0;
        }
        for (k, r) in rate_rows.iter().enumerate() {
            let row = &mut g[(state_rows.len() + k) * nv..(state_rows.len() + k + 1) * nv];
            let s = if r.upper { 1.0 } else { -1.0 };
            row[r.t * m + r.j] = s;
            if r.t > 0 {
                row[(r.t - 1) * m + r.j] = -s;
            }
        }
        let mut state_index = vec![usize::MAX; hz * n * 2];
        for (k, r) in state_rows.iter().enumerate() {
            state_index[((r.t - 1) * n + r.i) * 2 + (!r.upper) as usize] = k;
        }
        let mut rate_index = vec![usize::MAX; hz * m * 2];
        for (k, r) in rate_rows.iter().enumerate() {
            rate_index[(r.t * m + r.j) * 2 + (!r.upper) as usize] = state_rows.len() + k;
        }
        let cap = nv + rows + 1;
        Some(Constraints {
            state_index,
            rate_index,
            prev: Vec::with_capacity(cap),
            prev_kind: None,
            warm: Vec::with_capacity(2 * cap),
            dims,
            nu,
            mode: cfg.state_constraints,
            weight: cfg.constraint_weight,
            x_lo: cfg.x_low.clone(),
            x_hi: cfg.x_high.clone(),
            du: cfg.du_max.clone(),
            state_rows,
            rate_rows,
            n_slack,
            g,
            h: vec![0.0; rows],
            p_ext: vec![0.0; nv * nv],
            q_ext: vec![0.0; nv],
            lo_ext: vec![0.0; nv],
            hi_ext: vec![f64::INFINITY; nv],
            solver: DualQp::new(nv, rows),
        })
    }

    fn nv(&self) -> usize {
        self.nu + self.n_slack
    }

    /// Rows in all (state, then rate).
    pub(crate) fn rows(&self) -> usize {
        self.h.len()
    }

    /// There are state rows (which `hard` mode can make infeasible).
    pub(crate) fn has_state_rows(&self) -> bool {
        !self.state_rows.is_empty()
    }

    pub(crate) fn mode(&self) -> StateConstraints {
        self.mode
    }

    /// The state rows' coefficients from fresh Markov blocks: S_t[i, (j, p)] = M_{t−1−j}[i, p]
    /// for j < t.
    pub(crate) fn set_model(&mut self, markov: &[f64]) {
        let Dims { n, m, .. } = self.dims;
        let (nu, nv) = (self.nu, self.nv());
        for (k, r) in self.state_rows.iter().enumerate() {
            let row = &mut self.g[k * nv..k * nv + nu];
            let s = if r.upper { 1.0 } else { -1.0 };
            for j in 0..self.dims.horizon {
                for p in 0..m {
                    row[j * m + p] = if j < r.t { s * markov[(r.t - 1 - j) * n * m + r.i * m + p] } else { 0.0 };
                }
            }
        }
    }

    /// Right-hand sides from this step's free-response errors e_t = f_t − r̄ (`err`, t = 1..H),
    /// the set point and the last applied input.
    pub(crate) fn set_rhs(&mut self, err: &[f64], r: &[f64], u_prev: &[f64]) {
        let Dims { n, m, .. } = self.dims;
        for (k, row) in self.state_rows.iter().enumerate() {
            let f = err[(row.t - 1) * n + row.i] + r[row.i];
            self.h[k] = if row.upper { self.x_hi[row.i] - f } else { f - self.x_lo[row.i] };
        }
        let ns = self.state_rows.len();
        for (k, row) in self.rate_rows.iter().enumerate() {
            let prev = if row.t == 0 { u_prev[row.j] } else { 0.0 };
            let d = self.du[row.j];
            self.h[ns + k] = if row.upper { d + prev } else { d - prev };
            debug_assert!(m > row.j);
        }
    }

    /// A plan U (nu values, no slacks) satisfies every row (relative tolerance `ROW_TOL`).
    pub(crate) fn satisfied(&self, u: &[f64]) -> bool {
        let (nu, nv) = (self.nu, self.nv());
        (0..self.rows()).all(|k| {
            let row = &self.g[k * nv..k * nv + nu];
            let (mut gx, mut size) = (0.0, 0.0);
            for (a, b) in row.iter().zip(u) {
                gx += a * b;
                size += (a * b).abs();
            }
            gx - self.h[k] <= ROW_TOL * (1.0 + self.h[k].abs() + size)
        })
    }

    /// Clamp the plan's moves to the rate limits in order from ū_prev, within the box: the
    /// applied plan never leaves them by a rounding error (a plan that satisfies them is
    /// unchanged).
    pub(crate) fn clamp_rate(&self, plan: &mut [f64], u_prev: &[f64], lo: &[f64], hi: &[f64]) {
        if self.rate_rows.is_empty() {
            return;
        }
        let m = self.dims.m;
        for t in 0..self.dims.horizon {
            for j in 0..m {
                let d = self.du[j];
                if !d.is_finite() {
                    continue;
                }
                let prev = if t == 0 { u_prev[j] } else { plan[(t - 1) * m + j] };
                let v = plan[t * m + j];
                let c = v.clamp(prev - d, prev + d).clamp(lo[j], hi[j]);
                if c != v {
                    plan[t * m + j] = c;
                }
            }
        }
    }

    /// The largest violation of a state bound by the plan's predictions (normalized
    /// units; 0 when none is violated).
    pub(crate) fn max_state_violation(&self, u: &[f64]) -> f64 {
        let (nu, nv) = (self.nu, self.nv());
        (0..self.state_rows.len())
            .map(|k| {
                let row = &self.g[k * nv..k * nv + nu];
                (row.iter().zip(u).map(|(a, b)| a * b).sum::<f64>() - self.h[k]).max(0.0)
            })
            .fold(0.0, f64::max)
    }

    /// The problem (P, q, box [, terminal rows E U = d]) with the rows, state rows soft or
    /// hard, handed to `f` with the dual active-set solver (the caller runs it, or
    /// Clarabel): in the soft problem the variables are (U, ε), so a point's first nu
    /// entries are the plan.
    pub(crate) fn with_problem<R>(&mut self, base: &BoxQp<'_>, soft: bool, f: impl FnOnce(&DenseQp<'_>, &mut DualQp) -> R) -> R {
        let BoxQp { p, q, lo, hi, eq } = *base;
        let nu = self.nu;
        let soft = soft && self.n_slack > 0;
        let stride = self.nv();
        let nv = if soft { stride } else { nu };
        if soft {
            for i in 0..nu {
                self.p_ext[i * nv..i * nv + nu].copy_from_slice(&p[i * nu..(i + 1) * nu]);
                self.p_ext[i * nv + nu..(i + 1) * nv].iter_mut().for_each(|v| *v = 0.0);
            }
            for s in 0..self.n_slack {
                let row = &mut self.p_ext[(nu + s) * nv..(nu + s + 1) * nv];
                row.iter_mut().for_each(|v| *v = 0.0);
                row[nu + s] = 2.0 * self.weight;
            }
            self.q_ext[..nu].copy_from_slice(q);
            self.q_ext[nu..].iter_mut().for_each(|v| *v = self.weight);
            self.lo_ext[..nu].copy_from_slice(lo);
            self.hi_ext[..nu].copy_from_slice(hi);
            self.lo_ext[nu..].iter_mut().for_each(|v| *v = 0.0);
            self.hi_ext[nu..].iter_mut().for_each(|v| *v = f64::INFINITY);
        }
        let eq = match eq {
            Some((e, d)) => Rows { a: e, rhs: d, stride: nu, cols: nu },
            None => Rows::NONE,
        };
        // The hard problem reads the rows' first nu columns only (not the slacks').
        let ineq = Rows { a: &self.g, rhs: &self.h, stride, cols: nv };
        let qp = if soft {
            DenseQp { nv, p: &self.p_ext, q: &self.q_ext, lo: &self.lo_ext, hi: &self.hi_ext, eq, ineq }
        } else {
            DenseQp { nv, p, q, lo, hi, eq, ineq }
        };
        f(&qp, &mut self.solver)
    }

    /// The dual solver's status on the problem of `with_problem`, warm-started (`DualQp::
    /// solve_from`) from the last such solve's active set shifted by one stage when it was
    /// of the same problem, else from the bounds `box_state` marks active (the box-only
    /// solve's; empty: none).
    pub(crate) fn solve(&mut self, base: &BoxQp<'_>, soft: bool, box_state: &[i8], max_iter: u32) -> (DualStatus, u32) {
        let soft = soft && self.n_slack > 0;
        let kind = (base.eq.is_some(), soft);
        self.guess(kind, box_state);

        let mut warm = std::mem::take(&mut self.warm);
        let out = self.with_problem(base, soft, |qp, s| s.solve_from(qp, &warm, max_iter));

        warm.clear();
        self.warm = warm;
        self.prev.clear();
        if out.0 == DualStatus::Solved {
            self.prev.extend(self.solver.active().iter().filter(|c| !matches!(c, Con::Eq(_))));
            self.prev_kind = Some(kind);
        } else {
            self.prev_kind = None;
        }
        out
    }

    /// Forget the last active set (episode start).
    pub(crate) fn reset(&mut self) {
        self.prev.clear();
        self.prev_kind = None;
    }

    /// The warm start into `warm`: the previous active set one stage on (a bound on stage
    /// t's input → stage t − 1's, the last stage kept as well; a state row at t → t − 1,
    /// the last kept; a rate row at t → t − 1), or the box-only solve's active bounds.
    fn guess(&mut self, kind: (bool, bool), box_state: &[i8]) {
        let Dims { n, m, horizon: hz, .. } = self.dims;
        let nu = self.nu;
        self.warm.clear();
        if self.prev_kind == Some(kind) {
            for &c in &self.prev {
                match c {
                    Con::Lower(i) | Con::Upper(i) => {
                        let mk = |j: usize| if matches!(c, Con::Lower(_)) { Con::Lower(j) } else { Con::Upper(j) };
                        if i >= nu {
                            self.warm.push(c); // a slack's bound
                        } else {
                            if i >= m {
                                self.warm.push(mk(i - m));
                            }
                            if i >= nu - m {
                                self.warm.push(c);
                            }
                        }
                    }
                    Con::Row(r) if r < self.state_rows.len() => {
                        let row = self.state_rows[r];
                        let side = (!row.upper) as usize;
                        if row.t >= 2 {
                            self.warm.push(Con::Row(self.state_index[((row.t - 2) * n + row.i) * 2 + side]));
                        }
                        if row.t == hz {
                            self.warm.push(c);
                        }
                    }
                    Con::Row(r) => {
                        let row = self.rate_rows[r - self.state_rows.len()];
                        if row.t >= 1 {
                            self.warm.push(Con::Row(self.rate_index[((row.t - 1) * m + row.j) * 2 + (!row.upper) as usize]));
                        }
                    }
                    Con::Eq(_) => {}
                }
            }
        } else {
            for (i, &st) in box_state.iter().enumerate() {
                match st {
                    -1 => self.warm.push(Con::Lower(i)),
                    1 => self.warm.push(Con::Upper(i)),
                    _ => {}
                }
            }
        }
    }
}
