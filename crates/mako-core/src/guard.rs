//! The guard against harmful adaptation updates (`guard`, `guard_margin`, `guard_window` of
//! the controller options): it compares the adapted and the frozen mean model on the
//! measured data and tells the controller when to fall back to the means.

use crate::dims::Dims;
use crate::error::{MakoError, Result};
use crate::options::ControllerOptions;

/// The guard's options in range: `guard_margin` finite and ≥ 0, `guard_window` finite and
/// ≥ 1 step.
pub(crate) fn validate_options(o: &ControllerOptions) -> Result<()> {
    let bad = |name: &str, value: f64, reason: &str| MakoError::InvalidParameter { name: name.into(), value, reason: reason.into() };
    if !(o.guard_margin.is_finite() && o.guard_margin >= 0.0) {
        return Err(bad("guard_margin", o.guard_margin, "must be finite and >= 0"));
    }
    if !(o.guard_window.is_finite() && o.guard_window >= 1.0) {
        return Err(bad("guard_window", o.guard_window, "must be finite and >= 1 (steps)"));
    }
    Ok(())
}

/// The state weights both guards measure errors with: q, or 1 on every state where q is 0.
fn state_weights(o: &ControllerOptions, n: usize) -> Vec<f64> {
    if o.q.iter().any(|&q| q > 0.0) {
        o.q.clone()
    } else {
        vec![1.0; n]
    }
}

/// The guard against harmful updates. The adaptation law decreases the distance to *a*
/// model consistent with each sample; nothing stops a sequence of samples (saturated inputs,
/// a sensor glitch, a regime the encoder cannot represent) from dragging the operators to a
/// model that predicts worse than the meta-model's means. The guard keeps the frozen mean
/// model beside the adapted one and compares the two on the measured data, before each
/// update, with the a priori one-step output error on the Q-weighted components
///   e = Σ_i w_i (x̄_k,i − x̂_k,i)²,   x̂_k = Ĉ(Â g_{k−1} + B̂ ū_{k−1})   (w = q, or 1 if q = 0),
/// averaged exponentially (time constant `guard_window`). When the adapted average exceeds
/// (1 + margin) × the frozen one, the operators fall back to the means and the averages
/// restart. The frozen prediction uses C₀A₀ (n×h) and C₀B₀ (n×m), formed once, so a step
/// costs two n×h products: a few µs, no allocation.
#[derive(Clone, Debug)]
pub(crate) struct Guard {
    enabled: bool,
    margin: f64,
    beta: f64,
    warmup: u32,
    floor: f64,
    w: Vec<f64>,
    ca0: Vec<f64>,
    cb0: Vec<f64>,
    pred: Vec<f64>,
    e_adapted: f64,
    e_frozen: f64,
    steps: u32,
}

impl Guard {
    /// The guard of a controller with these options (`adaptive`: its law adapts; a frozen
    /// model needs no guard) for the mean operators Â₀ (h×h), B̂₀ (h×m), Ĉ₀ (n×h).
    pub(crate) fn new(o: &ControllerOptions, adaptive: bool, dims: Dims, a0: &[f64], b0: &[f64], c0: &[f64]) -> Self {
        let Dims { n, m, h, .. } = dims;
        let mut ca0 = vec![0.0; n * h];
        let mut cb0 = vec![0.0; n * m];
        for i in 0..n {
            for k in 0..h {
                let cik = c0[i * h + k];
                if cik != 0.0 {
                    ca0[i * h..(i + 1) * h].iter_mut().zip(&a0[k * h..(k + 1) * h]).for_each(|(o, a)| *o += cik * a);
                    cb0[i * m..(i + 1) * m].iter_mut().zip(&b0[k * m..(k + 1) * m]).for_each(|(o, b)| *o += cik * b);
                }
            }
        }
        let w = state_weights(o, n);
        Guard {
            enabled: o.guard && adaptive,
            margin: o.guard_margin,
            beta: 1.0 - 1.0 / o.guard_window,
            warmup: (o.guard_window / 2.0).ceil() as u32,
            floor: 1e-12 * w.iter().sum::<f64>(),
            w,
            ca0,
            cb0,
            pred: vec![0.0; n],
            e_adapted: 0.0,
            e_frozen: 0.0,
            steps: 0,
        }
    }

    /// Whether the guard acts (on, and the law adapts).
    pub(crate) fn enabled(&self) -> bool {
        self.enabled
    }

    /// Forget the averages (episode start, after a fallback).
    pub(crate) fn restart(&mut self) {
        self.e_adapted = 0.0;
        self.e_frozen = 0.0;
        self.steps = 0;
    }

    /// Fold in one step's errors; true when the adapted model must fall back to the means.
    pub(crate) fn observe(&mut self, prior_adapted: &[f64], g_prev: &[f64], u_prev: &[f64], xbar: &[f64]) -> bool {
        let (n, h, m) = (self.w.len(), g_prev.len(), u_prev.len());
        crate::linalg::matvec(&self.ca0, n, h, g_prev, &mut self.pred);
        let (mut ea, mut ef) = (0.0, 0.0);
        for i in 0..n {
            let pf = self.pred[i] + self.cb0[i * m..(i + 1) * m].iter().zip(u_prev).map(|(b, u)| b * u).sum::<f64>();
            ef += self.w[i] * (xbar[i] - pf).powi(2);
            ea += self.w[i] * prior_adapted[i].powi(2);
        }
        if !ea.is_finite() {
            return true; // the adapted model no longer predicts a finite output
        }
        if !ef.is_finite() {
            return false;
        }
        let (b, first) = (self.beta, self.steps == 0);
        self.e_adapted = if first { ea } else { b * self.e_adapted + (1.0 - b) * ea };
        self.e_frozen = if first { ef } else { b * self.e_frozen + (1.0 - b) * ef };
        self.steps += 1;
        // The floor keeps rounding noise (an exact frozen model: e_frozen = 0) from acting.
        self.steps >= self.warmup && self.e_adapted > (1.0 + self.margin) * self.e_frozen + self.floor
    }

    /// The averaged error ratio adapted / frozen (NaN before any evidence).
    pub(crate) fn ratio(&self) -> f64 {
        if self.e_frozen > 0.0 {
            self.e_adapted / self.e_frozen
        } else {
            f64::NAN
        }
    }
}

/// What the episode guard counts as regulated: an episode whose final error (the
/// exponential average below) exceeds this factor × its first step's error, and the floor,
/// ended farther from the set point than it started.
const ENDED_WORSE: f64 = 2.0;
/// The floor of that test, × Σw, in normalized units (the training data's standard
/// deviations): an RMS deviation of 0.1 σ on every weighted state is "at the set point"
/// whatever the first step was, so an episode started at the set point with measurement
/// noise is not called a failure.
const AT_SET_POINT: f64 = 1e-2;
/// Time constant (steps) of the final error's average.
const END_WINDOW: f64 = 20.0;

/// The episode guard behind the carry-over checkpoint (`checkpoint`, `region_low`,
/// `region_high`, `region_margin`). The one-step [`Guard`] cannot see a failure that builds
/// over many steps: a pendulum that falls from a start the torque bound cannot recover
/// feeds the law samples far from where the model was fitted, the operators learn that
/// regime, carry over, and the next, easy start falls too. This guard
/// - stops learning while the measured state lies outside the fitted region (widened by
///   `region_margin` × its span on each side; no region given: everywhere inside), and
/// - judges each episode when the next one starts: one that left the region, made the
///   one-step guard fall back, or ended farther from the set point than it started
///   (`ENDED_WORSE`, `AT_SET_POINT`) was not a good one, and the controller hands the next
///   episode the operators of the last good episode instead (`Controller::reset`).
///
/// Per step: n comparisons and one weighted norm, no allocation.
#[derive(Clone, Debug)]
pub(crate) struct EpisodeGuard {
    checkpoint: bool,
    lo: Vec<f64>,
    hi: Vec<f64>,
    w: Vec<f64>,
    floor: f64,
    beta: f64,
    left_region: bool,
    fell_back: bool,
    err_start: f64,
    err_end: f64,
    steps: u32,
    restores: u64,
}

/// The episode guard's options in range: the region's two bounds both empty or both n
/// finite values with low ≤ high, the margin finite and ≥ 0.
pub(crate) fn validate_region(o: &ControllerOptions, n: usize) -> Result<()> {
    let bad = |reason: String| MakoError::InvalidConfig { what: "options region_low / region_high".into(), reason };
    match (o.region_low.len(), o.region_high.len()) {
        (0, 0) => {}
        (a, b) if a == n && b == n => {
            if let Some(i) = (0..n).find(|&i| !(o.region_low[i].is_finite() && o.region_high[i].is_finite())) {
                return Err(bad(format!("region_low[{i}] = {}, region_high[{i}] = {} must be finite", o.region_low[i], o.region_high[i])));
            }
            if let Some(i) = (0..n).find(|&i| o.region_low[i] > o.region_high[i]) {
                return Err(bad(format!("region_low[{i}] = {} must be <= region_high[{i}] = {}", o.region_low[i], o.region_high[i])));
            }
        }
        (a, b) => return Err(bad(format!("give both or neither, n = {n} values each; got {a} and {b}"))),
    }
    if !(o.region_margin.is_finite() && o.region_margin >= 0.0) {
        return Err(MakoError::InvalidParameter {
            name: "region_margin".into(),
            value: o.region_margin,
            reason: "must be finite and >= 0".into(),
        });
    }
    Ok(())
}

impl EpisodeGuard {
    /// The episode guard of a controller with these options (`adaptive`: its law adapts)
    /// and n states; `w` the state weights of the set-point test (q, or 1 where q = 0).
    pub(crate) fn new(o: &ControllerOptions, adaptive: bool, n: usize) -> Self {
        let (lo, hi) = if o.region_low.len() == n && o.region_high.len() == n {
            (0..n)
                .map(|i| {
                    let pad = o.region_margin * (o.region_high[i] - o.region_low[i]);
                    (o.region_low[i] - pad, o.region_high[i] + pad)
                })
                .unzip()
        } else {
            (Vec::new(), Vec::new())
        };
        let w = state_weights(o, n);
        EpisodeGuard {
            checkpoint: o.checkpoint && adaptive,
            lo,
            hi,
            floor: AT_SET_POINT * w.iter().sum::<f64>(),
            w,
            beta: 1.0 - 1.0 / END_WINDOW,
            left_region: false,
            fell_back: false,
            err_start: 0.0,
            err_end: 0.0,
            steps: 0,
            restores: 0,
        }
    }

    /// Whether episodes are judged and bad ones rolled back (`checkpoint`, an adaptive law).
    pub(crate) fn checkpoint(&self) -> bool {
        self.checkpoint
    }

    /// Fold in one measured state (physical `x`, normalized `xbar`, set point `r_bar`);
    /// true when the law may learn from it (inside the widened region, or no region).
    pub(crate) fn observe(&mut self, x: &[f64], xbar: &[f64], r_bar: &[f64]) -> bool {
        let inside = self.lo.iter().zip(&self.hi).zip(x).all(|((lo, hi), v)| *lo <= *v && *v <= *hi);
        self.left_region |= !inside;
        let e: f64 = self.w.iter().zip(xbar.iter().zip(r_bar)).map(|(w, (x, r))| w * (x - r).powi(2)).sum();
        if e.is_finite() {
            if self.steps == 0 {
                (self.err_start, self.err_end) = (e, e);
            } else {
                self.err_end = self.beta * self.err_end + (1.0 - self.beta) * e;
            }
            self.steps += 1;
        } else {
            self.left_region = true;
        }
        inside
    }

    /// The one-step guard fell back during this episode.
    pub(crate) fn note_fallback(&mut self) {
        self.fell_back = true;
    }

    /// The episode so far was a good one to carry over (no evidence yet: good).
    pub(crate) fn episode_good(&self) -> bool {
        self.steps == 0 || !(self.left_region || self.fell_back || self.err_end > ENDED_WORSE * self.err_start + self.floor)
    }

    /// An episode starts: forget the last one's evidence (after [`Self::episode_good`]).
    pub(crate) fn restart(&mut self, restored: bool) {
        (self.left_region, self.fell_back, self.steps) = (false, false, 0);
        (self.err_start, self.err_end) = (0.0, 0.0);
        self.restores += restored as u64;
    }

    /// How many episodes were rolled back to the last good operators.
    pub(crate) fn restores(&self) -> u64 {
        self.restores
    }
}
