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
        let w = if o.q.iter().any(|&q| q > 0.0) { o.q.clone() } else { vec![1.0; n] };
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
