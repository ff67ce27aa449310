//! Online adaptation of the Koopman operators (SPEC §4, paper Theorems 1 and 2).
//!
//! At control step k ≥ 1, with g_{k−1} = ψ(x̄_{k−1}), ū_{k−1} the applied input, g_k = ψ(x̄_k),
//! X = [g_{k−1}; ū_{k−1}] ∈ R^{h+m} and Ψ̂ = [Â, B̂] ∈ R^{h×(h+m)}:
//!
//! ```text
//! g̃ = g_k − Ψ̂ X                 x̃ = x̄_k − Ĉ g_k
//! λ = min((2−α)/(XᵀX), (2−α)/(g_kᵀ g_k)),   0 < α < 2
//! nominal:  Ψ̂ ← Ψ̂ + λ g̃ Xᵀ,   Ĉ ← Ĉ + λ x̃ g_kᵀ          (both from the old matrices)
//! robust:   the same with g̃ − Π_W(g̃) and x̃ − Π_V(x̃)
//!           W = {‖w‖ ≤ ε_w}, V = {‖v‖ ≤ ε_v} (ball) or |w_j| ≤ ε_w, |v_j| ≤ ε_v (box)
//! ```
//!
//! Why the step is safe: with exact data g̃ = Ψ̃X (Ψ̃ = Ψ − Ψ̂), the update changes
//! ‖Ψ̃‖²_F by −λ‖g̃‖²(2 − λXᵀX) ≤ −αλ‖g̃‖², and likewise for Ĉ with g_kᵀg_k; the two parts
//! are independent, so a part whose regressor is (numerically) zero is simply skipped and
//! λ is the minimum over the remaining parts. The robust residuals e = g̃ − Π(g̃) satisfy
//! eᵀ(g̃ − w) ≥ ‖e‖² for any w in the set, which gives the same decrease under bounded noise.
//!
//! Â is stored h×h, B̂ h×m and Ĉ n×h, all row-major, so that they can be handed to the MPC
//! (`crate::mpc::Mpc::set_model`) without copying; Ψ̂ = [Â, B̂] is never materialized.

use crate::error::{check_finite, check_len, MakoError, Result};

/// The bounded-noise sets W and V of the robust law.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NoiseSet {
    /// ‖·‖₂ ≤ ε (paper).
    Ball,
    /// |·_j| ≤ ε (published implementation).
    Box,
}

impl NoiseSet {
    /// Parse a name: `ball` or `box`.
    pub fn from_name(s: &str) -> Result<Self> {
        match s {
            "ball" => Ok(NoiseSet::Ball),
            "box" => Ok(NoiseSet::Box),
            _ => Err(crate::error::bad_name("noise_set", s, "ball, box")),
        }
    }

    /// The canonical name (`from_name` reads it back).
    pub fn as_str(self) -> &'static str {
        match self {
            NoiseSet::Ball => "ball",
            NoiseSet::Box => "box",
        }
    }
}

/// Which adaptation law runs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Law {
    /// No adaptation (MAKO-frozen); the prediction errors are still computed and reported.
    None,
    Nominal,
    Robust {
        set: NoiseSet,
        eps_w: f64,
        eps_v: f64,
    },
}

/// Which adaptation law the controller runs (`crate::control`; re-exported there): one
/// of [`Law`]'s, or `Rls` on the lifted model (`crate::rls`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Adaptation {
    None,
    Nominal,
    Robust,
    /// Recursive least squares on the state-inclusive lifted model (`crate::rls`); needs a
    /// model file with `lifted.*` operators.
    Rls,
}

impl Adaptation {
    pub fn from_name(s: &str) -> Result<Self> {
        match s {
            "none" | "frozen" => Ok(Adaptation::None),
            "nominal" => Ok(Adaptation::Nominal),
            "robust" => Ok(Adaptation::Robust),
            "rls" => Ok(Adaptation::Rls),
            _ => Err(MakoError::InvalidConfig {
                what: "adaptation".into(),
                reason: format!("unknown law {s:?}; valid: none, nominal, robust, rls"),
            }),
        }
    }

    /// The canonical name (`from_name` reads it back).
    pub fn as_str(self) -> &'static str {
        match self {
            Adaptation::None => "none",
            Adaptation::Nominal => "nominal",
            Adaptation::Robust => "robust",
            Adaptation::Rls => "rls",
        }
    }

    /// The law of `adapt` this choice runs (the noise sets matter only for `Robust`); `Rls`
    /// is not one of them (it runs on the lifted model, `crate::rls`) and is refused.
    pub fn law(self, set: NoiseSet, eps_w: f64, eps_v: f64) -> Result<Law> {
        match self {
            Adaptation::None => Ok(Law::None),
            Adaptation::Nominal => Ok(Law::Nominal),
            Adaptation::Robust => Ok(Law::Robust { set, eps_w, eps_v }),
            Adaptation::Rls => Err(MakoError::InvalidConfig {
                what: "adaptation".into(),
                reason: "the rls law runs on a model's lifted operators inside a Controller; this kernel takes nominal, robust or none"
                    .into(),
            }),
        }
    }
}

/// Adaptation settings: the law, the step-size margin α and the degeneracy floor.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdaptConfig {
    pub law: Law,
    /// 0 < α < 2 (SPEC defaults 1.995 / 1.1 / 1.98).
    pub alpha: f64,
    /// Regressors with XᵀX (or g_kᵀg_k) below this are treated as zero and their part of
    /// the update is skipped: the direction they carry is noise at double precision, and
    /// (2−α)/XᵀX would blow the step up.
    pub min_norm_sq: f64,
    /// κ, the weight of the input in the regressor X = [g; κū] (1 = the paper's law). The
    /// update is the projection onto {Ψ: ΨX = g_k} in the metric ‖ΔÂ‖² + ‖ΔB̂‖²/κ²: it
    /// splits a correction between Â and B̂ as ‖g‖² : κ²‖ū‖², and is exactly the law of
    /// the model with lifted coordinates rescaled by 1/κ (docs/studies/robust_law.md).
    pub input_weight: f64,
}

impl AdaptConfig {
    pub const DEFAULT_MIN_NORM_SQ: f64 = 1e-12;

    /// A validated configuration with the default degeneracy floor.
    pub fn new(law: Law, alpha: f64) -> Result<Self> {
        let cfg = AdaptConfig { law, alpha, min_norm_sq: Self::DEFAULT_MIN_NORM_SQ, input_weight: 1.0 };
        cfg.validate()?;
        Ok(cfg)
    }

    pub fn validate(&self) -> Result<()> {
        if !(self.alpha.is_finite() && self.alpha > 0.0 && self.alpha < 2.0) {
            return Err(MakoError::InvalidParameter {
                name: "alpha".into(),
                value: self.alpha,
                reason: "must satisfy 0 < alpha < 2".into(),
            });
        }
        if !(self.min_norm_sq.is_finite() && self.min_norm_sq > 0.0) {
            return Err(MakoError::InvalidParameter {
                name: "min_norm_sq".into(),
                value: self.min_norm_sq,
                reason: "must be a positive finite number".into(),
            });
        }
        if !(self.input_weight.is_finite() && self.input_weight > 0.0) {
            return Err(MakoError::InvalidParameter {
                name: "input_weight".into(),
                value: self.input_weight,
                reason: "must be a positive finite number".into(),
            });
        }
        if let Law::Robust { eps_w, eps_v, .. } = self.law {
            for (name, v) in [("eps_w", eps_w), ("eps_v", eps_v)] {
                if !(v.is_finite() && v >= 0.0) {
                    return Err(MakoError::InvalidParameter { name: name.into(), value: v, reason: "must be finite and >= 0".into() });
                }
            }
        }
        Ok(())
    }
}

/// What one update saw and did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct AdaptInfo {
    /// ‖g̃‖ = ‖g_k − Ψ̂X‖ before the update (before any projection).
    pub g_err_norm: f64,
    /// ‖x̃‖ = ‖x̄_k − Ĉg_k‖ before the update.
    pub x_err_norm: f64,
    /// The step size applied (0 when nothing was updated).
    pub lambda: f64,
    /// Whether Ψ̂ resp. Ĉ changed.
    pub updated_psi: bool,
    pub updated_c: bool,
}

/// Subtract the Euclidean projection onto the set in place: v ← v − Π(v).
/// Ball: v·max(0, 1 − ε/‖v‖); box: the soft threshold sign(v_j)·max(|v_j| − ε, 0).
pub fn remove_projection(set: NoiseSet, eps: f64, v: &mut [f64]) {
    match set {
        NoiseSet::Ball => {
            let norm = norm2(v);
            let s = if norm > eps { 1.0 - eps / norm } else { 0.0 };
            v.iter_mut().for_each(|x| *x *= s);
        }
        NoiseSet::Box => v.iter_mut().for_each(|x| *x = x.signum() * (x.abs() - eps).max(0.0)),
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn norm2(v: &[f64]) -> f64 {
    dot(v, v).sqrt()
}

/// The law on caller-owned operators and scratch (`eg` of length h, `ex` of length n);
/// shapes are the caller's responsibility. Allocates nothing.
#[allow(clippy::too_many_arguments)]
fn update_slices(
    cfg: &AdaptConfig,
    (h, m, n): (usize, usize, usize),
    a: &mut [f64],
    b: &mut [f64],
    c: &mut [f64],
    eg: &mut [f64],
    ex: &mut [f64],
    prior: Option<&mut [f64]>,
    g_prev: &[f64],
    u_prev: &[f64],
    g_next: &[f64],
    x_next: &[f64],
) -> AdaptInfo {
    // g̃ = g_k − Â g_{k−1} − B̂ ū_{k−1}
    crate::linalg::matvec(a, h, h, g_prev, eg);
    for i in 0..h {
        eg[i] = g_next[i] - eg[i] - dot(&b[i * m..(i + 1) * m], u_prev);
    }
    // x̃ = x̄_k − Ĉ g_k
    crate::linalg::matvec(c, n, h, g_next, ex);
    for i in 0..n {
        ex[i] = x_next[i] - ex[i];
    }
    let mut info = AdaptInfo { g_err_norm: norm2(eg), x_err_norm: norm2(ex), ..AdaptInfo::default() };
    // The a priori one-step output error of the operators before this update:
    // x̄_k − Ĉ(Â g_{k−1} + B̂ ū_{k−1}) = x̃ + Ĉ g̃ (n×h, no second h×h product).
    if let Some(e1) = prior {
        crate::linalg::matvec(c, n, h, eg, e1);
        e1.iter_mut().zip(ex.iter()).for_each(|(e, x)| *e += x);
    }

    match cfg.law {
        Law::None => return info,
        Law::Nominal => {}
        Law::Robust { set, eps_w, eps_v } => {
            remove_projection(set, eps_w, eg);
            remove_projection(set, eps_v, ex);
        }
    }

    let k2 = cfg.input_weight * cfg.input_weight;
    let xx = dot(g_prev, g_prev) + k2 * dot(u_prev, u_prev);
    let gg = dot(g_next, g_next);
    let ok_psi = xx.is_finite() && xx >= cfg.min_norm_sq;
    let ok_c = gg.is_finite() && gg >= cfg.min_norm_sq;
    let num = 2.0 - cfg.alpha;
    let lambda = match (ok_psi, ok_c) {
        (true, true) => (num / xx).min(num / gg),
        (true, false) => num / xx,
        (false, true) => num / gg,
        (false, false) => return info,
    };
    // Finite inputs can still overflow in the rank-one product; never write inf/NaN.
    let psi_step = lambda * norm2(eg) * xx.sqrt();
    let c_step = lambda * norm2(ex) * gg.sqrt();
    let do_psi = ok_psi && psi_step.is_finite() && psi_step > 0.0;
    let do_c = ok_c && c_step.is_finite() && c_step > 0.0;

    if do_psi {
        for i in 0..h {
            let s = lambda * eg[i];
            if s == 0.0 {
                continue;
            }
            a[i * h..(i + 1) * h].iter_mut().zip(g_prev).for_each(|(aij, &gj)| *aij += s * gj);
            let sb = s * k2;
            b[i * m..(i + 1) * m].iter_mut().zip(u_prev).for_each(|(bij, &uj)| *bij += sb * uj);
        }
    }
    if do_c {
        for i in 0..n {
            let s = lambda * ex[i];
            if s == 0.0 {
                continue;
            }
            c[i * h..(i + 1) * h].iter_mut().zip(g_next).for_each(|(cij, &gj)| *cij += s * gj);
        }
    }
    info.updated_psi = do_psi;
    info.updated_c = do_c;
    if do_psi || do_c {
        info.lambda = lambda;
    }
    info
}

fn check_matrix(what: &str, v: &[f64], rows: usize, cols: usize) -> Result<()> {
    if v.len() != rows * cols {
        return Err(MakoError::Shape { what: what.to_string(), expected: format!("({rows}, {cols})"), got: format!("{} values", v.len()) });
    }
    check_finite(what, v)
}

fn check_data(h: usize, m: usize, n: usize, g_prev: &[f64], u_prev: &[f64], g_next: &[f64], x_next: &[f64]) -> Result<()> {
    for (what, v, len) in [("g_prev", g_prev, h), ("u_prev", u_prev, m), ("g_next", g_next, h), ("x_next", x_next, n)] {
        check_len(what, v, len)?;
        check_finite(what, v)?;
    }
    Ok(())
}

/// Current operator estimates with the adaptation law and its scratch.
#[derive(Clone, Debug)]
pub struct Adapter {
    h: usize,
    m: usize,
    n: usize,
    config: AdaptConfig,
    a: Vec<f64>,
    b: Vec<f64>,
    c: Vec<f64>,
    eg: Vec<f64>,
    ex: Vec<f64>,
    /// The last update's a priori one-step output error (see [`Adapter::prior_error`]).
    prior: Vec<f64>,
}

impl Adapter {
    /// Start from Â (h×h), B̂ (h×m), Ĉ (n×h), row-major — usually the task means.
    pub fn new(h: usize, m: usize, n: usize, a: &[f64], b: &[f64], c: &[f64], config: AdaptConfig) -> Result<Self> {
        config.validate()?;
        let mut ad = Adapter {
            h,
            m,
            n,
            config,
            a: vec![0.0; h * h],
            b: vec![0.0; h * m],
            c: vec![0.0; n * h],
            eg: vec![0.0; h],
            ex: vec![0.0; n],
            prior: vec![0.0; n],
        };
        ad.set_operators(a, b, c)?;
        Ok(ad)
    }

    /// Overwrite the estimates (e.g. reset to the means at an episode start).
    pub fn set_operators(&mut self, a: &[f64], b: &[f64], c: &[f64]) -> Result<()> {
        check_matrix("A", a, self.h, self.h)?;
        check_matrix("B", b, self.h, self.m)?;
        check_matrix("C", c, self.n, self.h)?;
        self.a.copy_from_slice(a);
        self.b.copy_from_slice(b);
        self.c.copy_from_slice(c);
        Ok(())
    }

    /// One step of the law (see the module header). Errors only for wrong lengths or
    /// non-finite data; degenerate data (zero observables or inputs) updates nothing or
    /// only the part it can, and never produces NaN. Allocates nothing.
    pub fn update(&mut self, g_prev: &[f64], u_prev: &[f64], g_next: &[f64], x_next: &[f64]) -> Result<AdaptInfo> {
        check_data(self.h, self.m, self.n, g_prev, u_prev, g_next, x_next)?;
        Ok(update_slices(
            &self.config,
            (self.h, self.m, self.n),
            &mut self.a,
            &mut self.b,
            &mut self.c,
            &mut self.eg,
            &mut self.ex,
            Some(&mut self.prior),
            g_prev,
            u_prev,
            g_next,
            x_next,
        ))
    }

    /// The last update's a priori one-step output error x̄_k − Ĉ(Â g_{k−1} + B̂ ū_{k−1}),
    /// with the operators as they were before that update (normalized coordinates, length n).
    pub fn prior_error(&self) -> &[f64] {
        &self.prior
    }
    pub fn a(&self) -> &[f64] {
        &self.a
    }
    pub fn b(&self) -> &[f64] {
        &self.b
    }
    pub fn c(&self) -> &[f64] {
        &self.c
    }
    /// (h, m, n)
    pub fn dims(&self) -> (usize, usize, usize) {
        (self.h, self.m, self.n)
    }
    pub fn config(&self) -> &AdaptConfig {
        &self.config
    }
    pub fn set_config(&mut self, config: AdaptConfig) -> Result<()> {
        config.validate()?;
        self.config = config;
        Ok(())
    }
}

/// One-shot update on caller-owned operators, in place (the kernel behind Python
/// `mk.adapt`). Dimensions are inferred: h = len(g_prev), m = len(u_prev), n = len(x_next).
#[allow(clippy::too_many_arguments)]
pub fn adapt_step(
    a: &mut [f64],
    b: &mut [f64],
    c: &mut [f64],
    g_prev: &[f64],
    u_prev: &[f64],
    g_next: &[f64],
    x_next: &[f64],
    config: &AdaptConfig,
) -> Result<AdaptInfo> {
    config.validate()?;
    let (h, m, n) = (g_prev.len(), u_prev.len(), x_next.len());
    check_matrix("A", a, h, h)?;
    check_matrix("B", b, h, m)?;
    check_matrix("C", c, n, h)?;
    check_data(h, m, n, g_prev, u_prev, g_next, x_next)?;
    let mut eg = vec![0.0; h];
    let mut ex = vec![0.0; n];
    Ok(update_slices(config, (h, m, n), a, b, c, &mut eg, &mut ex, None, g_prev, u_prev, g_next, x_next))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn projections_closed_form() {
        let mut v = [3.0, 4.0];
        remove_projection(NoiseSet::Ball, 1.0, &mut v);
        assert!((v[0] - 2.4).abs() < 1e-15 && (v[1] - 3.2).abs() < 1e-15);
        let mut v = [0.3, -0.4];
        remove_projection(NoiseSet::Ball, 1.0, &mut v);
        assert_eq!(v, [0.0, 0.0]);
        let mut v = [2.0, -0.5, -3.0];
        remove_projection(NoiseSet::Box, 1.0, &mut v);
        assert_eq!(v, [1.0, 0.0, -2.0]);
        let mut v = [0.0; 3];
        remove_projection(NoiseSet::Ball, 0.0, &mut v);
        assert_eq!(v, [0.0; 3]);
    }

    #[test]
    fn config_validation() {
        assert!(AdaptConfig::new(Law::Nominal, 2.0).is_err());
        assert!(AdaptConfig::new(Law::Nominal, 0.0).is_err());
        assert!(AdaptConfig::new(Law::Nominal, f64::NAN).is_err());
        assert!(AdaptConfig::new(Law::Robust { set: NoiseSet::Ball, eps_w: -1.0, eps_v: 0.0 }, 1.0).is_err());
        assert!(AdaptConfig::new(Law::Robust { set: NoiseSet::Box, eps_w: 0.0, eps_v: 1e-4 }, 1.9).is_ok());
    }

    #[test]
    fn one_step_matches_formula() {
        // h = 1, m = 1, n = 1 by hand: A = 0, B = 0, C = 0.
        let (mut a, mut b, mut c) = (vec![0.0], vec![0.0], vec![0.0]);
        let cfg = AdaptConfig::new(Law::Nominal, 1.0).unwrap();
        let info = adapt_step(&mut a, &mut b, &mut c, &[1.0], &[1.0], &[2.0], &[4.0], &cfg).unwrap();
        // XᵀX = 2, gᵀg = 4 → λ = min(1/2, 1/4) = 1/4; g̃ = 2, x̃ = 4.
        assert_eq!(info.lambda, 0.25);
        assert_eq!((a[0], b[0], c[0]), (0.5, 0.5, 2.0));
    }

    #[test]
    fn shape_errors() {
        let (mut a, mut b, mut c) = (vec![0.0; 4], vec![0.0; 2], vec![0.0; 2]);
        let cfg = AdaptConfig::new(Law::Nominal, 1.0).unwrap();
        assert!(adapt_step(&mut a, &mut b, &mut c, &[1.0; 2], &[1.0], &[1.0; 3], &[1.0], &cfg).is_err());
        assert!(adapt_step(&mut a, &mut b, &mut c, &[1.0; 2], &[f64::NAN], &[1.0; 2], &[1.0], &cfg).is_err());
    }
}
