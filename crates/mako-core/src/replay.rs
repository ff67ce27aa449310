//! Replaying the adaptation law along logged data (issue 16, "tune from logged data").
//!
//! A candidate adaptation law (law, α, κ) is scored without a plant or an MPC: along each
//! recorded episode (x_0..x_T physical states, u_0..u_{T−1} the applied inputs) the law runs
//! exactly as in the controller (SPEC §4), and every `stride` steps both the adapted and the
//! frozen mean operators predict the next P states:
//!
//! ```text
//! start: (Â, B̂, Ĉ) = model.mean_operators()         (reset per episode, or carried over
//!                                                   across the episodes of one task)
//! for k = 0..T−1:
//!   if k % stride == 0 and k + P ≤ T:                 g_0 = ψ(x̄_k)
//!     g_{t+1} = Â g_t + B̂ ū_{k+t},  x̂_{k+t+1} = Ĉ g_{t+1}   (t = 0..P−1)
//!     e_adapted += 1/(P n) Σ_t ‖x̂_{k+t+1} − x̄_{k+t+1}‖²     (and e_frozen with Ā, B̄, C̄)
//!   update (Â, B̂, Ĉ) with (g_k = ψ(x̄_k), ū_k, g_{k+1} = ψ(x̄_{k+1}), x̄_{k+1})
//! ```
//!
//! The prediction at k uses operators that have seen the data up to x_k only (causal, as the
//! MPC of step k would). Per task: the mean of both errors over its predictions, their count,
//! and the ratio adapted / frozen (< 1: the law helps on this data). Tasks run in parallel
//! (rayon); within a task the episodes run in their given order, so carry-over is exact.
//! The inner loop allocates nothing: a task's buffers are sized once and grow only when an
//! episode is longer than all before it.

use rayon::prelude::*;

use crate::adapt::{AdaptConfig, Adapter, Law};
use crate::dataset::WINDOW;
use crate::error::{MakoError, Result};
use crate::linalg::{dot, matvec};
use crate::model::{EncoderScratch, KoopmanModel};

/// P of the replay by default: the training rollout's length (a window's 15 transitions).
pub const DEFAULT_HORIZON: usize = WINDOW - 1;

/// What to replay and how often to score it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReplayConfig {
    /// The law under test (law, α, κ, noise sets); `Law::None` replays the frozen model.
    pub adapt: AdaptConfig,
    /// Prediction horizon P ≥ 1.
    pub horizon: usize,
    /// Score a prediction at every `stride`-th step (≥ 1); the law still updates every step.
    pub stride: usize,
    /// Use only the first `max_steps` transitions of each episode (None: all of them).
    pub max_steps: Option<usize>,
    /// Keep the adapted operators from one episode of a task to the next (the controller's
    /// default); false resets them to the means at every episode start.
    pub carry_over: bool,
}

impl ReplayConfig {
    /// P = 15, every step, whole episodes, carry-over on.
    pub fn new(adapt: AdaptConfig) -> Self {
        ReplayConfig { adapt, horizon: DEFAULT_HORIZON, stride: 1, max_steps: None, carry_over: true }
    }

    pub fn validate(&self) -> Result<()> {
        self.adapt.validate()?;
        for (name, v) in [("horizon", self.horizon), ("stride", self.stride)] {
            if v == 0 {
                return Err(MakoError::InvalidParameter { name: name.into(), value: 0.0, reason: "must be at least 1".into() });
            }
        }
        if self.max_steps == Some(0) {
            return Err(MakoError::InvalidParameter {
                name: "max_steps".into(),
                value: 0.0,
                reason: "must be at least 1 (or None for whole episodes)".into(),
            });
        }
        Ok(())
    }
}

/// One logged episode in physical units: `x` is (T+1)×n row-major, `u` is T×m (u_k applied
/// at x_k).
#[derive(Clone, Copy, Debug)]
pub struct ReplayEpisode<'a> {
    pub x: &'a [f64],
    pub u: &'a [f64],
}

impl ReplayEpisode<'_> {
    /// T, the number of transitions (from the input rows).
    pub fn steps(&self, m: usize) -> usize {
        self.u.len() / m
    }

    fn check(&self, index: usize, n: usize, m: usize) -> Result<()> {
        let shape = |what: &str, expected: String, got: String| MakoError::Shape { what: format!("episode {index} {what}"), expected, got };
        if self.u.len() % m != 0 {
            return Err(shape("U", format!("(T, {m})"), format!("{} values", self.u.len())));
        }
        let t = self.u.len() / m;
        if self.x.len() != (t + 1) * n {
            return Err(shape("X", format!("(T+1, {n}) = ({}, {n}) for T = {t} inputs", t + 1), format!("{} values", self.x.len())));
        }
        for (what, v) in [("X", self.x), ("U", self.u)] {
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(MakoError::NonFinite { what: format!("episode {index} {what}"), index: i });
            }
        }
        Ok(())
    }
}

/// The replay's result for one task.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TaskReplay {
    pub task: usize,
    /// Mean over the predictions of the P-step mean squared error (normalized
    /// coordinates) with the adapted operators; NaN when `count` is 0.
    pub adapted: f64,
    /// The same with the frozen mean operators.
    pub frozen: f64,
    /// Number of predictions scored.
    pub count: usize,
}

impl TaskReplay {
    /// adapted / frozen (< 1: adaptation predicts better than the frozen means).
    pub fn ratio(&self) -> f64 {
        self.adapted / self.frozen
    }
}

/// Per-task buffers, sized once (the episode buffers grow with the longest episode).
struct Scratch {
    enc: EncoderScratch,
    xbar: Vec<f64>,
    ubar: Vec<f64>,
    g: Vec<f64>,
    g_next: Vec<f64>,
    roll: Vec<f64>,
    roll_next: Vec<f64>,
    xhat: Vec<f64>,
}

impl Scratch {
    fn new(model: &KoopmanModel) -> Self {
        let (n, h) = (model.n, model.h);
        Scratch {
            enc: model.scratch(),
            xbar: Vec::new(),
            ubar: Vec::new(),
            g: vec![0.0; h],
            g_next: vec![0.0; h],
            roll: vec![0.0; h],
            roll_next: vec![0.0; h],
            xhat: vec![0.0; n],
        }
    }
}

/// 1/(P n) Σ_{t=1..P} ‖C g_t − x̄_t‖² for the rollout g_{t+1} = A g_t + B ū_t from `g0`;
/// `ubar` holds ū_0..ū_{P−1} (P×m) and `xbar` the targets x̄_1..x̄_P (P×n).
#[allow(clippy::too_many_arguments)]
fn rollout_mse(
    (a, b, c): (&[f64], &[f64], &[f64]),
    (h, m, n): (usize, usize, usize),
    g0: &[f64],
    ubar: &[f64],
    xbar: &[f64],
    roll: &mut [f64],
    roll_next: &mut [f64],
    xhat: &mut [f64],
) -> f64 {
    let p = ubar.len() / m;
    let (mut cur, mut next) = (roll, roll_next);
    cur.copy_from_slice(g0);
    let mut sum = 0.0;
    for (u, target) in ubar.chunks_exact(m).zip(xbar.chunks_exact(n)) {
        matvec(a, h, h, cur, next);
        for (gi, brow) in next.iter_mut().zip(b.chunks_exact(m)) {
            *gi += dot(brow, u);
        }
        std::mem::swap(&mut cur, &mut next);
        matvec(c, n, h, cur, xhat);
        sum += xhat.iter().zip(target).map(|(p, q)| (p - q) * (p - q)).sum::<f64>();
    }
    sum / (p * n) as f64
}

/// Replay the law along the episodes of one task, in their order (see the module docs).
/// Errors for a wrong shape or non-finite value in an episode or an invalid config.
pub fn replay_task(model: &KoopmanModel, task: usize, episodes: &[ReplayEpisode<'_>], cfg: &ReplayConfig) -> Result<TaskReplay> {
    cfg.validate()?;
    let (n, m, h) = (model.n, model.m, model.h);
    for (i, ep) in episodes.iter().enumerate() {
        ep.check(i, n, m)?;
    }
    let (a0, b0, c0) = model.mean_operators();
    let mut adapter = Adapter::new(h, m, n, &a0, &b0, &c0, cfg.adapt)?;
    let adapting = cfg.adapt.law != Law::None;
    let mut s = Scratch::new(model);
    let p = cfg.horizon;
    let (mut sum_adapted, mut sum_frozen, mut count) = (0.0, 0.0, 0usize);
    for (i, ep) in episodes.iter().enumerate() {
        if i > 0 && !cfg.carry_over {
            adapter.set_operators(&a0, &b0, &c0)?;
        }
        let t_len = cfg.max_steps.map_or(ep.steps(m), |k| k.min(ep.steps(m)));
        // Normalize the (used part of the) episode once; the buffers only grow.
        s.xbar.resize((t_len + 1) * n, 0.0);
        s.ubar.resize(t_len * m, 0.0);
        model.normalize_x(&ep.x[..(t_len + 1) * n], &mut s.xbar);
        model.normalize_u(&ep.u[..t_len * m], &mut s.ubar);
        model.encode_normalized_into(&s.xbar[..n], &mut s.enc, &mut s.g);
        for k in 0..t_len {
            if k % cfg.stride == 0 && k + p <= t_len {
                let ub = &s.ubar[k * m..(k + p) * m];
                let xb = &s.xbar[(k + 1) * n..(k + 1 + p) * n];
                let frozen = rollout_mse((&a0, &b0, &c0), (h, m, n), &s.g, ub, xb, &mut s.roll, &mut s.roll_next, &mut s.xhat);
                let adapted = if adapting {
                    let ops = (adapter.a(), adapter.b(), adapter.c());
                    rollout_mse(ops, (h, m, n), &s.g, ub, xb, &mut s.roll, &mut s.roll_next, &mut s.xhat)
                } else {
                    frozen
                };
                sum_adapted += adapted;
                sum_frozen += frozen;
                count += 1;
            }
            let x_next = &s.xbar[(k + 1) * n..(k + 2) * n];
            model.encode_normalized_into(x_next, &mut s.enc, &mut s.g_next);
            if adapting {
                adapter.update(&s.g, &s.ubar[k * m..(k + 1) * m], &s.g_next, x_next)?;
            }
            std::mem::swap(&mut s.g, &mut s.g_next);
        }
    }
    let mean = |sum: f64| if count == 0 { f64::NAN } else { sum / count as f64 };
    Ok(TaskReplay { task, adapted: mean(sum_adapted), frozen: mean(sum_frozen), count })
}

/// Replay the law along all episodes, `tasks[i]` the task of `episodes[i]`: one
/// [`TaskReplay`] per distinct task, in ascending task order, the tasks in parallel. With
/// carry-over the episodes of a task follow each other in their order in `episodes`.
pub fn replay_prediction_error(
    model: &KoopmanModel,
    episodes: &[ReplayEpisode<'_>],
    tasks: &[usize],
    cfg: &ReplayConfig,
) -> Result<Vec<TaskReplay>> {
    cfg.validate()?;
    if tasks.len() != episodes.len() {
        return Err(MakoError::Shape {
            what: "tasks".into(),
            expected: format!("one task per episode ({},)", episodes.len()),
            got: format!("({},)", tasks.len()),
        });
    }
    // Every episode checked here, in order, so the first bad one is the one reported.
    for (i, ep) in episodes.iter().enumerate() {
        ep.check(i, model.n, model.m)?;
    }
    let mut ids: Vec<usize> = tasks.to_vec();
    ids.sort_unstable();
    ids.dedup();
    let groups: Vec<(usize, Vec<ReplayEpisode<'_>>)> =
        ids.iter().map(|&t| (t, episodes.iter().zip(tasks).filter(|(_, &k)| k == t).map(|(e, _)| *e).collect())).collect();
    groups.par_iter().map(|(task, eps)| replay_task(model, *task, eps, cfg)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::adapt::NoiseSet;

    #[test]
    fn config_validation() {
        let adapt = AdaptConfig::new(Law::Nominal, 1.5).unwrap();
        assert!(ReplayConfig::new(adapt).validate().is_ok());
        assert!(ReplayConfig { horizon: 0, ..ReplayConfig::new(adapt) }.validate().is_err());
        assert!(ReplayConfig { stride: 0, ..ReplayConfig::new(adapt) }.validate().is_err());
        assert!(ReplayConfig { max_steps: Some(0), ..ReplayConfig::new(adapt) }.validate().is_err());
        let bad = AdaptConfig { law: Law::Robust { set: NoiseSet::Ball, eps_w: -1.0, eps_v: 0.0 }, ..adapt };
        assert!(ReplayConfig::new(bad).validate().is_err());
    }

    #[test]
    fn rollout_mse_by_hand() {
        // h = n = m = 1: A = 2, B = 1, C = 3; g0 = 1, ū = (1, 0) → g = 3, 6 → x̂ = 9, 18.
        let e = rollout_mse((&[2.0], &[1.0], &[3.0]), (1, 1, 1), &[1.0], &[1.0, 0.0], &[8.0, 20.0], &mut [0.0], &mut [0.0], &mut [0.0]);
        assert_eq!(e, (1.0 + 4.0) / 2.0);
    }
}
