//! The state estimator in front of the plan (docs/constraints.md, "Measurements"): a
//! steady-state Kalman filter per state on the controller's own one-step prediction.
//!
//! With x̂_{k−1} the last estimate (normalized), g(x̂_{k−1}) its lifted state (what the MPC
//! planned from) and ū_{k−1} the applied input, the prediction is the controller's current
//! model, x̂⁻_k = Ĉ(Â g(x̂_{k−1}) + B̂ ū_{k−1}), and the estimate
//!
//!   x̂_k = x̂⁻_k + L ⊙ (ȳ_k − x̂⁻_k),
//!
//! ȳ_k the normalized measurement. Each state's gain is the steady state of the scalar
//! Kalman filter of a random walk with process variance q_i and measurement variance r_i:
//! P⁻ = (q + √(q² + 4qr))/2, L = P⁻/(P⁻ + r). q_i = c·s_i², s_i the one-step residual
//! standard deviation of the training data under the law's model (the model file's
//! `process_noise`, written by `mako lift`), c the option `process_noise_scale`; r_i =
//! (σ_i / x_std,i)², σ_i the option `measurement_std` (physical units).
//!
//! Measured against the alternatives of the prototype (a lifted Kalman filter with
//! its covariance propagated every step, an EKF on x̄): the diagonal steady-state gain costs
//! one matrix-vector product per step and needs no covariance (docs/constraints.md has the
//! figures). The first step of an episode takes the measurement as the estimate.

use crate::error::{MakoError, Result};
use crate::linalg::matvec;

/// Which estimator runs in front of the plan (option `estimator`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EstimatorKind {
    /// The Kalman filter when `measurement_std` is given, none otherwise (default).
    Auto,
    /// None: the plan starts from the measurement (today's behaviour).
    None,
    /// The steady-state Kalman filter (module docs); needs `measurement_std`.
    Kalman,
}

impl EstimatorKind {
    pub const NAMES: &'static str = "auto, none, kalman";

    pub fn from_name(s: &str) -> Result<Self> {
        match s {
            "auto" => Ok(EstimatorKind::Auto),
            "none" => Ok(EstimatorKind::None),
            "kalman" => Ok(EstimatorKind::Kalman),
            _ => Err(crate::error::bad_name("estimator", s, Self::NAMES)),
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            EstimatorKind::Auto => "auto",
            EstimatorKind::None => "none",
            EstimatorKind::Kalman => "kalman",
        }
    }

    /// Whether a filter runs, given the measurement noise levels (empty: none given).
    pub fn active(self, measurement_std: &[f64]) -> bool {
        match self {
            EstimatorKind::Auto => !measurement_std.is_empty(),
            EstimatorKind::None => false,
            EstimatorKind::Kalman => true,
        }
    }
}

/// What the adaptation law learns from when a filter runs (option `adapt_on`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AdaptOn {
    /// The raw measurements; only the plan starts from the estimate.
    Measurement,
    /// The estimates: the law, the guard and the plan all see x̂ (default).
    Estimate,
}

impl AdaptOn {
    pub const NAMES: &'static str = "measurement, estimate";

    pub fn from_name(s: &str) -> Result<Self> {
        match s {
            "measurement" => Ok(AdaptOn::Measurement),
            "estimate" => Ok(AdaptOn::Estimate),
            _ => Err(crate::error::bad_name("adapt_on", s, Self::NAMES)),
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            AdaptOn::Measurement => "measurement",
            AdaptOn::Estimate => "estimate",
        }
    }
}

/// The steady-state gain of the scalar Kalman filter of a random walk: process variance
/// `q`, measurement variance `r` (both ≥ 0). r = 0 trusts the measurement (1), q = 0 the
/// prediction (0).
pub fn steady_gain(q: f64, r: f64) -> f64 {
    if r <= 0.0 {
        return 1.0;
    }
    if q <= 0.0 {
        return 0.0;
    }
    let p = 0.5 * (q + (q * q + 4.0 * q * r).sqrt());
    p / (p + r)
}

/// `d` taken modulo `period` into [−period/2, period/2] (`period` 0: `d` itself): the
/// difference of two values of a periodic state.
pub fn wrap_difference(d: f64, period: f64) -> f64 {
    if period > 0.0 {
        d - period * (d / period).round()
    } else {
        d
    }
}

/// The checks of the estimator's options for n states: `measurement_std` empty or n finite
/// values ≥ 0, `process_noise_scale` finite > 0, and `kalman` only with `measurement_std`.
pub fn validate(kind: EstimatorKind, measurement_std: &[f64], scale: f64, n: usize) -> Result<()> {
    let bad = |what: &str, reason: String| MakoError::InvalidConfig { what: what.into(), reason };
    if !measurement_std.is_empty() && measurement_std.len() != n {
        return Err(MakoError::Shape {
            what: "measurement_std (one noise level per state, physical units)".into(),
            expected: format!("({n},)"),
            got: format!("({},)", measurement_std.len()),
        });
    }
    if let Some(s) = measurement_std.iter().find(|s| !(s.is_finite() && **s >= 0.0)) {
        return Err(bad("measurement_std", format!("{s} must be finite and >= 0")));
    }
    if !(scale.is_finite() && scale > 0.0) {
        return Err(bad("process_noise_scale", format!("{scale} must be finite and > 0")));
    }
    if kind == EstimatorKind::Kalman && measurement_std.is_empty() {
        return Err(bad("estimator", "kalman needs the measurement noise: give measurement_std (physical units, per state)".into()));
    }
    Ok(())
}

/// The filter (module docs): its gains and the buffers of one step, allocated once.
#[derive(Clone, Debug)]
pub struct Kalman {
    gain: Vec<f64>,
    /// Â g + B̂ ū (the lifted prediction).
    z_pred: Vec<f64>,
    /// x̂⁻ (normalized).
    x_pred: Vec<f64>,
    /// The period of each state in normalized units (0: not periodic): the innovation of a
    /// periodic state (an angle) is taken modulo its period.
    periods: Vec<f64>,
}

impl Kalman {
    /// Gains from the process residual standard deviations `process_std` (normalized, n
    /// values), the scale c and the normalized measurement standard deviations `meas_std`;
    /// `periods` per state (normalized, 0: not periodic).
    pub fn new(process_std: &[f64], scale: f64, meas_std: &[f64], periods: &[f64], lifted_dim: usize) -> Result<Self> {
        if process_std.len() != meas_std.len() || process_std.iter().any(|s| !(s.is_finite() && *s >= 0.0)) {
            return Err(MakoError::InvalidConfig {
                what: "process_noise".into(),
                reason: format!("expected {} finite values >= 0, got {process_std:?}", meas_std.len()),
            });
        }
        let gain = process_std.iter().zip(meas_std).map(|(s, v)| steady_gain(scale * s * s, v * v)).collect();
        debug_assert_eq!(periods.len(), meas_std.len());
        Ok(Kalman { gain, z_pred: vec![0.0; lifted_dim], x_pred: vec![0.0; meas_std.len()], periods: periods.to_vec() })
    }

    pub fn gain(&self) -> &[f64] {
        &self.gain
    }

    /// Each state's period in normalized units (0: not periodic).
    pub fn periods(&self) -> &[f64] {
        &self.periods
    }

    /// The estimate x̂ (into `xhat`) from the measurement `ybar`, the last planned-from lifted
    /// state `g_prev`, the applied input `u_prev` and the operators (row-major: A p×p, B p×m,
    /// C n×p). No allocation.
    #[allow(clippy::too_many_arguments)]
    pub fn update(&mut self, ybar: &[f64], g_prev: &[f64], u_prev: &[f64], a: &[f64], b: &[f64], c: &[f64], xhat: &mut [f64]) {
        let (p, m) = (g_prev.len(), u_prev.len());
        matvec(a, p, p, g_prev, &mut self.z_pred);
        for (i, z) in self.z_pred.iter_mut().enumerate() {
            *z += b[i * m..(i + 1) * m].iter().zip(u_prev).map(|(bij, u)| bij * u).sum::<f64>();
        }
        matvec(c, ybar.len(), p, &self.z_pred, &mut self.x_pred);
        for ((((x, y), pr), l), per) in xhat.iter_mut().zip(ybar).zip(&self.x_pred).zip(&self.gain).zip(&self.periods) {
            *x = pr + l * wrap_difference(y - pr, *per);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The gain is the fixed point of the scalar Riccati recursion of a random walk.
    #[test]
    fn steady_gain_is_the_riccati_fixed_point() {
        for (q, r) in [(1e-4, 2.5e-3), (1.0, 1.0), (10.0, 0.1), (1e-8, 1.0)] {
            let mut p: f64 = 1.0;
            for _ in 0..100_000 {
                let post = p * r / (p + r);
                p = post + q;
            }
            let l = p / (p + r);
            assert!((steady_gain(q, r) - l).abs() < 1e-9, "{q} {r}: {} vs {l}", steady_gain(q, r));
        }
        assert_eq!(steady_gain(1.0, 0.0), 1.0);
        assert_eq!(steady_gain(0.0, 1.0), 0.0);
    }

    #[test]
    fn update_blends_prediction_and_measurement() {
        // p = 2 lifted states, n = 1, m = 1: z⁺ = A z + B u, x = C z
        let (a, b, c) = ([0.5, 0.0, 0.0, 1.0], [1.0, 0.0], [1.0, 1.0]);
        let mut k = Kalman::new(&[1.0], 1.0, &[1.0], &[0.0], 2).unwrap();
        let l = k.gain()[0];
        let mut xhat = [0.0];
        k.update(&[3.0], &[2.0, 1.0], &[0.5], &a, &b, &c, &mut xhat);
        let pred = (0.5 * 2.0 + 0.5) + 1.0;
        assert!((xhat[0] - (pred + l * (3.0 - pred))).abs() < 1e-15);
        // a periodic state: a measurement one period away gives the same estimate
        let mut per = Kalman::new(&[1.0], 1.0, &[1.0], &[10.0], 2).unwrap();
        let mut wrapped = [0.0];
        per.update(&[3.0 - 10.0], &[2.0, 1.0], &[0.5], &a, &b, &c, &mut wrapped);
        assert!((wrapped[0] - xhat[0]).abs() < 1e-12, "{wrapped:?} vs {xhat:?}");
    }

    #[test]
    fn options_are_checked() {
        assert!(validate(EstimatorKind::Auto, &[], 1.0, 2).is_ok());
        assert!(validate(EstimatorKind::Kalman, &[], 1.0, 2).unwrap_err().to_string().contains("measurement_std"));
        assert!(validate(EstimatorKind::Auto, &[0.1], 1.0, 2).unwrap_err().to_string().contains("measurement_std"));
        assert!(validate(EstimatorKind::Auto, &[0.1, f64::NAN], 1.0, 2).is_err());
        assert!(validate(EstimatorKind::Auto, &[0.1, -1.0], 1.0, 2).is_err());
        assert!(validate(EstimatorKind::Auto, &[0.1, 0.1], 0.0, 2).is_err());
        assert!(EstimatorKind::Auto.active(&[0.1]) && !EstimatorKind::Auto.active(&[]) && !EstimatorKind::None.active(&[0.1]));
        assert_eq!(EstimatorKind::from_name("kalman").unwrap(), EstimatorKind::Kalman);
        assert!(EstimatorKind::from_name("ekf").is_err() && AdaptOn::from_name("x").is_err());
    }
}
