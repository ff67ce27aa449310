//! Recursive least squares on the state-inclusive lifted model (the `rls` adaptation law,
//! docs/studies/adaptation_law.md).
//!
//! The lifted state holds the normalized state itself, the encoder's features and a constant:
//!
//! ```text
//! z = [x̄; ψ(x̄); 1] ∈ R^p,  p = n + h + 1,     z_{k+1} ≈ A_z z_k + B_z ū_k,     x̄ = C_z z,  C_z = [I 0 0]
//! ```
//!
//! so C_z is exact and never adapted, and only Θ = [A_z B_z] (all rows but the constant's,
//! which stays 1 → 1 with no input) learns. A_z, B_z come from a ridge least-squares fit on
//! the meta-training data (the model file's `lifted.*` tensors, `mako_rs.lifted`), as does
//! M, the second moment of the fit's regressors. With φ = [z_{k−1}; ū_{k−1}] ∈ R^q, q = p + m,
//! at every step k ≥ 1, before the MPC solve:
//!
//! ```text
//! e = z_k − Θ φ,   π = P φ,   d = λ + φᵀ π
//! Θ ← Θ + e πᵀ / d,   P ← (P − π πᵀ / d) / λ      (the division by λ skipped when it would
//!                                                  take trace P above trace P_0)
//! P_0 = (M + ρ_P I)⁻¹ / n_0
//! ```
//!
//! Why it is built this way (every figure in the study page):
//! - least squares over a window of about 1/(1−λ) samples weights directions by their inverse
//!   covariance, where the normalized-LMS law of `adapt` refits the one direction the current
//!   regressor spans; near a set point, where regressors are nearly collinear, that is the
//!   difference between learning the local model and chasing the last sample;
//! - with x̄ inside z, the output map is exact and fixed: the LMS law must adapt Ĉ too, and
//!   a C that moves lets the one-step fit stay good while the multi-step prediction is wrong;
//! - P_0 is the fit's own covariance shape, worth n_0 samples; its ridge ρ_P is separate from
//!   the fit's (validated, often 1e-8): a near-singular M would make P_0 huge along poorly
//!   excited features, and then noisy samples move Θ freely along them. ρ_P is what keeps
//!   the law quiet under measurement noise;
//! - the trace cap keeps P from winding up in a closed loop that excites few directions.
//!
//! A transition with a non-finite value, or an update that would make Θ or P non-finite, is
//! skipped. Everything is allocated at construction; `update` allocates nothing. P is kept
//! exactly symmetric: its update subtracts (π_i π_j)/d, which is symmetric in i, j bit for bit.

use crate::adapt::AdaptInfo;
use crate::error::{check_finite, MakoError, Result};
use crate::linalg;

/// The law's options (the controller options `forgetting`, `prior_samples`, `prior_ridge`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RlsConfig {
    /// λ ∈ (0, 1]: the memory is about 1/(1 − λ) samples.
    pub forgetting: f64,
    /// n_0 > 0: how many samples the prior counts as.
    pub prior_samples: f64,
    /// ρ_P ≥ 0: the ridge of the prior P_0 = (M + ρ_P I)⁻¹ / n_0.
    pub prior_ridge: f64,
    /// r ≥ 0 (0 = off): reset P to P_0 (Θ kept) when the short average of the a priori
    /// one-step state error exceeds r × its long average: after a converged estimate meets a
    /// change (a parameter step, a new regime), P is small and the law would re-learn slowly.
    pub reset_ratio: f64,
    /// σ ∈ [0, 1) (0 = off): before each update Θ ← Θ − σ(Θ − Θ_0), a leak toward the offline
    /// fit Θ_0 (the σ-modification of adaptive control): directions the closed loop no
    /// longer excites drift back to the global fit instead of keeping what a past regime taught.
    pub leakage: f64,
}

/// Time constants (steps) of the change detector's short and long error averages.
const FAST_WINDOW: f64 = 5.0;
const SLOW_WINDOW: f64 = 100.0;

impl RlsConfig {
    pub fn validate(&self) -> Result<()> {
        let bad = |name: &str, value: f64, reason: &str| MakoError::InvalidParameter { name: name.into(), value, reason: reason.into() };
        if !(self.forgetting.is_finite() && self.forgetting > 0.0 && self.forgetting <= 1.0) {
            return Err(bad("forgetting", self.forgetting, "must satisfy 0 < forgetting <= 1"));
        }
        if !(self.prior_samples.is_finite() && self.prior_samples > 0.0) {
            return Err(bad("prior_samples", self.prior_samples, "must be a positive finite number"));
        }
        if !(self.prior_ridge.is_finite() && self.prior_ridge >= 0.0) {
            return Err(bad("prior_ridge", self.prior_ridge, "must be finite and >= 0"));
        }
        if !(self.leakage.is_finite() && (0.0..1.0).contains(&self.leakage)) {
            return Err(bad("leakage", self.leakage, "must satisfy 0 <= leakage < 1 (0 = off)"));
        }
        if !(self.reset_ratio.is_finite() && self.reset_ratio >= 0.0) {
            return Err(bad("covariance_reset", self.reset_ratio, "must be finite and >= 0 (0 = off)"));
        }
        Ok(())
    }
}

/// P_0 = (M + ρ I)⁻¹ / n_0 for a symmetric q×q moment M (row-major), symmetrized. An error
/// when M + ρI is not positive definite (raise `prior_ridge`).
pub fn prior_covariance(moment: &[f64], q: usize, cfg: &RlsConfig) -> Result<Vec<f64>> {
    if moment.len() != q * q {
        return Err(MakoError::Shape {
            what: "lifted moment".into(),
            expected: format!("({q}, {q})"),
            got: format!("{} values", moment.len()),
        });
    }
    check_finite("lifted moment", moment)?;
    let mut l = moment.to_vec();
    for i in 0..q {
        l[i * q + i] += cfg.prior_ridge;
    }
    if !linalg::cholesky(&mut l, q) {
        return Err(MakoError::InvalidParameter {
            name: "prior_ridge".into(),
            value: cfg.prior_ridge,
            reason: "M + prior_ridge·I is not positive definite for this model's lifted moment; raise prior_ridge".into(),
        });
    }
    let mut p = vec![0.0; q * q];
    let mut col = vec![0.0; q];
    for j in 0..q {
        col.iter_mut().enumerate().for_each(|(i, c)| *c = f64::from(u8::from(i == j)));
        linalg::chol_solve(&l, q, &mut col);
        for i in 0..q {
            p[i * q + j] = col[i] / cfg.prior_samples;
        }
    }
    for i in 0..q {
        for j in (i + 1)..q {
            let s = 0.5 * (p[i * q + j] + p[j * q + i]);
            p[i * q + j] = s;
            p[j * q + i] = s;
        }
    }
    check_finite("prior covariance", &p)?;
    Ok(p)
}

/// The lifted operators with their RLS covariance and scratch.
#[derive(Clone, Debug)]
pub struct Rls {
    p: usize,
    m: usize,
    n: usize,
    forgetting: f64,
    reset_ratio: f64,
    leakage: f64,
    a0: Vec<f64>,
    b0: Vec<f64>,
    fast: f64,
    slow: f64,
    seen: u32,
    resets: u64,
    a: Vec<f64>,
    b: Vec<f64>,
    c: Vec<f64>,
    cov: Vec<f64>,
    cov0: Vec<f64>,
    cap: f64,
    phi: Vec<f64>,
    pi: Vec<f64>,
    e: Vec<f64>,
    prior: Vec<f64>,
}

impl Rls {
    /// Start from A_z (p×p), B_z (p×m) and the prior P_0 ((p+m)², from [`prior_covariance`]),
    /// with `cfg`'s forgetting, change detector and leakage (its prior fields built `cov0`);
    /// C_z = [I_n 0 0]. The constant's row of A_z must be e_pᵀ and of B_z zero.
    pub fn new(n: usize, m: usize, a: &[f64], b: &[f64], cov0: Vec<f64>, cfg: &RlsConfig) -> Result<Self> {
        cfg.validate()?;
        let p = b.len() / m.max(1);
        let q = p + m;
        let shape = |what: &str, v: &[f64], want: usize, desc: String| -> Result<()> {
            if v.len() != want {
                return Err(MakoError::Shape { what: what.into(), expected: desc, got: format!("{} values", v.len()) });
            }
            check_finite(what, v)
        };
        if m == 0 || p <= n {
            return Err(MakoError::Shape {
                what: "lifted B".into(),
                expected: format!("(p > n = {n}, m > 0)"),
                got: format!("{} values, m = {m}", b.len()),
            });
        }
        shape("lifted A", a, p * p, format!("({p}, {p})"))?;
        shape("lifted B", b, p * m, format!("({p}, {m})"))?;
        shape("prior covariance", &cov0, q * q, format!("({q}, {q})"))?;
        let mut c = vec![0.0; n * p];
        for i in 0..n {
            c[i * p + i] = 1.0;
        }
        let cap = (0..q).map(|i| cov0[i * q + i]).sum();
        Ok(Rls {
            p,
            m,
            n,
            forgetting: cfg.forgetting,
            reset_ratio: cfg.reset_ratio,
            leakage: cfg.leakage,
            a0: a.to_vec(),
            b0: b.to_vec(),
            fast: 0.0,
            slow: 0.0,
            seen: 0,
            resets: 0,
            a: a.to_vec(),
            b: b.to_vec(),
            c,
            cov: cov0.clone(),
            cov0,
            cap,
            phi: vec![0.0; q],
            pi: vec![0.0; q],
            e: vec![0.0; p],
            prior: vec![0.0; n],
        })
    }

    /// Back to the starting operators and the prior covariance.
    pub fn restart(&mut self) {
        self.a.copy_from_slice(&self.a0);
        self.b.copy_from_slice(&self.b0);
        self.cov.copy_from_slice(&self.cov0);
        self.restart_detector();
    }

    /// Overwrite the current operators (the covariance is kept); shapes as at construction.
    pub fn set_operators(&mut self, a: &[f64], b: &[f64]) {
        self.a.copy_from_slice(a);
        self.b.copy_from_slice(b);
    }

    fn restart_detector(&mut self) {
        (self.fast, self.slow, self.seen) = (0.0, 0.0, 0);
    }

    /// Fold the a priori state error into the change detector; true when P must go back to P_0.
    fn change_detected(&mut self) -> bool {
        if self.reset_ratio <= 0.0 {
            return false;
        }
        let e2 = linalg::dot(&self.prior, &self.prior);
        if !e2.is_finite() {
            return false;
        }
        let (bf, bs) = (1.0 - 1.0 / FAST_WINDOW, 1.0 - 1.0 / SLOW_WINDOW);
        if self.seen == 0 {
            (self.fast, self.slow) = (e2, e2);
        } else {
            self.fast = bf * self.fast + (1.0 - bf) * e2;
            self.slow = bs * self.slow + (1.0 - bs) * e2;
        }
        self.seen = self.seen.saturating_add(1);
        self.seen as f64 >= SLOW_WINDOW / 2.0 && self.fast > self.reset_ratio * self.slow + 1e-300
    }

    /// How many times the change detector reset P since construction.
    pub fn covariance_resets(&self) -> u64 {
        self.resets
    }

    /// One RLS step on the transition (z_{k−1}, ū_{k−1}) → z_k (lengths p, m, p; the caller
    /// checks them). Allocates nothing.
    pub fn update(&mut self, z_prev: &[f64], u_prev: &[f64], z_next: &[f64]) -> AdaptInfo {
        let (p, m, n) = (self.p, self.m, self.n);
        let q = p + m;
        self.phi[..p].copy_from_slice(z_prev);
        self.phi[p..].copy_from_slice(u_prev);
        // e = z_k − A z_{k−1} − B ū_{k−1}; the constant's row is exact by construction.
        linalg::matvec(&self.a, p, p, z_prev, &mut self.e);
        for i in 0..p {
            self.e[i] = z_next[i] - self.e[i] - linalg::dot(&self.b[i * m..(i + 1) * m], u_prev);
        }
        self.e[p - 1] = 0.0;
        self.prior.copy_from_slice(&self.e[..n]);
        if self.change_detected() {
            self.cov.copy_from_slice(&self.cov0);
            self.restart_detector();
            self.resets += 1;
        }
        let mut info = AdaptInfo { g_err_norm: linalg::dot(&self.e, &self.e).sqrt(), x_err_norm: 0.0, ..AdaptInfo::default() };
        if !(self.phi.iter().all(|v| v.is_finite()) && info.g_err_norm.is_finite()) {
            return info;
        }
        linalg::matvec(&self.cov, q, q, &self.phi, &mut self.pi);
        let d = self.forgetting + linalg::dot(&self.phi, &self.pi);
        let emax = self.e.iter().fold(0.0f64, |s, v| s.max(v.abs()));
        let pmax = self.pi.iter().fold(0.0f64, |s, v| s.max(v.abs()));
        if !(d.is_finite() && d > 0.0 && (emax * pmax / d).is_finite() && (pmax * pmax / d).is_finite()) {
            return info;
        }
        let inv_d = 1.0 / d;
        if self.leakage > 0.0 {
            // Θ ← Θ − σ(Θ − Θ_0) (the constant's row equals Θ_0's and stays)
            let s = self.leakage;
            self.a.iter_mut().zip(&self.a0).for_each(|(v, v0)| *v -= s * (*v - v0));
            self.b.iter_mut().zip(&self.b0).for_each(|(v, v0)| *v -= s * (*v - v0));
        }
        // Θ ← Θ + e πᵀ/d (rows 0..p−1; the constant's error is 0)
        for i in 0..p - 1 {
            let s = self.e[i] * inv_d;
            if s == 0.0 {
                continue;
            }
            self.a[i * p..(i + 1) * p].iter_mut().zip(&self.pi[..p]).for_each(|(aij, &pj)| *aij += s * pj);
            self.b[i * m..(i + 1) * m].iter_mut().zip(&self.pi[p..]).for_each(|(bij, &pj)| *bij += s * pj);
        }
        // P ← (P − ππᵀ/d)/λ, the division skipped when it would take the trace above the cap
        let trace: f64 = (0..q).map(|i| self.cov[i * q + i] - self.pi[i] * self.pi[i] * inv_d).sum();
        let scale = if trace / self.forgetting <= self.cap { 1.0 / self.forgetting } else { 1.0 };
        for i in 0..q {
            let pii = self.pi[i];
            self.cov[i * q..(i + 1) * q].iter_mut().zip(&self.pi).for_each(|(c, &pj)| *c = (*c - (pii * pj) * inv_d) * scale);
        }
        info.lambda = inv_d;
        info.updated_psi = true;
        info
    }

    /// The last update's a priori one-step state error x̄_k − C_z(A_z z_{k−1} + B_z ū_{k−1}).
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
    /// The current covariance P, (p+m)² row-major.
    pub fn covariance(&self) -> &[f64] {
        &self.cov
    }
    /// The lifted dimension p = n + h + 1.
    pub fn lifted_dim(&self) -> usize {
        self.p
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(super) fn cfg() -> RlsConfig {
        RlsConfig { forgetting: 1.0, prior_samples: 1.0, prior_ridge: 0.0, reset_ratio: 0.0, leakage: 0.0 }
    }

    #[test]
    fn prior_is_the_inverse() {
        // M = [[2, 1], [1, 3]] → M⁻¹ = [[3, −1], [−1, 2]] / 5
        let p0 = prior_covariance(&[2.0, 1.0, 1.0, 3.0], 2, &cfg()).unwrap();
        let want = [0.6, -0.2, -0.2, 0.4];
        assert!(p0.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-15), "{p0:?}");
        assert!(prior_covariance(&[1.0, 2.0, 2.0, 1.0], 2, &cfg()).is_err(), "indefinite M must be refused");
        let bad = RlsConfig { forgetting: 0.0, ..cfg() };
        assert!(bad.validate().is_err());
    }

    #[test]
    fn recovers_an_exact_linear_system() {
        // n = 1, h = 1 (the feature is x² would be nonlinear; here z = [x; x; 1] with a
        // feature equal to the state), m = 1: x⁺ = 0.8 x + 0.5 u + 0.1. RLS with λ = 1 and
        // a weak prior must find the map to rounding from a few exciting samples.
        let (n, m, p) = (1, 1, 3);
        let a0 = vec![0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
        let b0 = vec![0.0; 3];
        let q = p + m;
        let mut cov0 = vec![0.0; q * q];
        for i in 0..q {
            cov0[i * q + i] = 1e6;
        }
        let mut rls = Rls::new(n, m, &a0, &b0, cov0, &cfg()).unwrap();
        let mut x: f64 = 0.3;
        for k in 0..40 {
            let u = ((k * 7919) % 13) as f64 / 6.0 - 1.0;
            let x1 = 0.8 * x + 0.5 * u + 0.1;
            rls.update(&[x, x, 1.0], &[u], &[x1, x1, 1.0]);
            x = x1;
        }
        let pred = |x: f64, u: f64| linalg::dot(&rls.a()[..3], &[x, x, 1.0]) + rls.b()[0] * u;
        for (x, u) in [(0.5, 0.2), (-1.0, 1.0), (2.0, -0.5)] {
            assert!((pred(x, u) - (0.8 * x + 0.5 * u + 0.1)).abs() < 1e-6, "{} vs {}", pred(x, u), 0.8 * x + 0.5 * u + 0.1);
        }
        assert_eq!(&rls.a()[6..], &[0.0, 0.0, 1.0], "the constant's row never moves");
        let cov = rls.covariance();
        assert!((0..q).all(|i| (0..q).all(|j| cov[i * q + j] == cov[j * q + i])), "P must stay exactly symmetric");
    }

    #[test]
    fn non_finite_transitions_are_skipped() {
        let a0 = vec![0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
        let mut rls = Rls::new(
            1,
            1,
            &a0,
            &[0.0; 3],
            vec![1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0],
            &RlsConfig { forgetting: 0.99, ..cfg() },
        )
        .unwrap();
        let before = rls.a().to_vec();
        let info = rls.update(&[f64::NAN, 0.0, 1.0], &[0.0], &[1.0, 1.0, 1.0]);
        assert!(!info.updated_psi);
        assert_eq!(rls.a(), &before[..]);
        let info = rls.update(&[1.0, 0.0, 1.0], &[0.0], &[1e308, 1e308, 1.0]);
        assert!(!info.updated_psi || rls.a().iter().all(|v| v.is_finite()));
    }
}

#[cfg(test)]
mod detector_tests {
    use super::*;

    /// x⁺ = a x + u on z = [x; x; 1]: a converged estimate meets a step in a; with the detector
    /// on, P goes back to P_0 once and the new a is learnt within a few samples.
    #[test]
    fn a_step_in_the_dynamics_resets_the_covariance() {
        let run = |ratio: f64| {
            let a0 = vec![0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
            let q = 4;
            let mut cov0 = vec![0.0; q * q];
            (0..q).for_each(|i| cov0[i * q + i] = 10.0);
            let mut rls =
                Rls::new(1, 1, &a0, &[0.0; 3], cov0, &RlsConfig { forgetting: 0.999, reset_ratio: ratio, ..super::tests::cfg() }).unwrap();
            let mut x: f64 = 0.5;
            let mut err_after = 0.0;
            for k in 0..1200 {
                let a = if k < 1000 { 0.9 } else { 0.5 };
                let u = (k as f64 * 0.7).sin();
                let x1 = a * x + u;
                rls.update(&[x, x, 1.0], &[u], &[x1, x1, 1.0]);
                if (1010..1030).contains(&k) {
                    err_after += rls.prior_error()[0].abs();
                }
                x = x1;
            }
            (rls.covariance_resets(), err_after)
        };
        let (resets_off, err_off) = run(0.0);
        let (resets_on, err_on) = run(10.0);
        assert_eq!(resets_off, 0);
        assert!(resets_on >= 1, "the step was not detected");
        assert!(err_on < err_off, "re-learning must be faster with the reset: {err_on} vs {err_off}");
    }

    #[test]
    fn leakage_pulls_the_operators_back_to_the_fit() {
        let a0 = vec![0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
        let mut cov0 = vec![0.0; 16];
        (0..4).for_each(|i| cov0[i * 4 + i] = 1.0);
        let mut rls = Rls::new(1, 1, &a0, &[0.0; 3], cov0, &RlsConfig { leakage: 0.5, ..super::tests::cfg() }).unwrap();
        let moved = vec![0.9, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
        rls.set_operators(&moved, &[0.0; 3]);
        // a regressor of zeros and the constant carries no information on the first entry
        rls.update(&[0.0, 0.0, 1.0], &[0.0], &[0.0, 0.0, 1.0]);
        assert!((rls.a()[0] - 0.7).abs() < 1e-12, "halfway back to 0.5: {}", rls.a()[0]);
        assert_eq!(&rls.a()[6..], &[0.0, 0.0, 1.0]);
        assert!(RlsConfig { leakage: 1.0, ..super::tests::cfg() }.validate().is_err());
    }
}
