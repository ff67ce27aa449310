//! Boundary test of the adaptation law (SPEC §4): the paper's Theorems 1 and 2 as
//! properties on random systems with exact Koopman operators, plus degenerate data and the
//! no-allocation promise of `Adapter::update`.

use mako_core::adapt::{adapt_step, remove_projection, AdaptConfig, Adapter, Law, NoiseSet};
use mako_core::rng::Rng;
use proptest::prelude::*;
use proptest::test_runner::{Config as PtConfig, RngSeed};

mod common;
use common::{allocs, orthogonal, randn};

fn pt_config(cases: u32) -> PtConfig {
    PtConfig { cases, rng_seed: RngSeed::Fixed(0x4d414b4f), failure_persistence: None, ..PtConfig::default() }
}

/// A true system (A stable-ish, B, C) and a perturbed initial estimate.
struct Case {
    h: usize,
    m: usize,
    n: usize,
    a: Vec<f64>,
    b: Vec<f64>,
    c: Vec<f64>,
    a0: Vec<f64>,
    b0: Vec<f64>,
    c0: Vec<f64>,
    rng: Rng,
}

/// `well_conditioned`: A = s·(orthogonal) + small noise, so that g_{k+1} = Ψ X excites
/// every direction (the convergence claims need persistent excitation; monotonicity of V
/// does not, and is tested on plain Gaussian A as well).
fn case_with(seed: u64, h: usize, m: usize, n: usize, perturb: f64, well_conditioned: bool) -> Case {
    let mut rng = Rng::new(seed);
    let a = if well_conditioned {
        let s = rng.uniform_range(0.5, 0.95);
        let q = orthogonal(&mut rng, h);
        q.iter().map(|v| s * v + 0.05 / (h as f64).sqrt() * rng.normal()).collect()
    } else {
        randn(&mut rng, h * h, 0.9 / (h as f64).sqrt())
    };
    let b = randn(&mut rng, h * m, 1.0);
    let c = randn(&mut rng, n * h, 1.0 / (h as f64).sqrt());
    let add = |rng: &mut Rng, v: &[f64]| v.iter().map(|x| x + perturb * rng.normal()).collect::<Vec<_>>();
    let (a0, b0, c0) = (add(&mut rng, &a), add(&mut rng, &b), add(&mut rng, &c));
    Case { h, m, n, a, b, c, a0, b0, c0, rng }
}

fn case(seed: u64, h: usize, m: usize, n: usize, perturb: f64) -> Case {
    case_with(seed, h, m, n, perturb, false)
}

fn sqdist(x: &[f64], y: &[f64]) -> f64 {
    x.iter().zip(y).map(|(a, b)| (a - b).powi(2)).sum()
}

/// V = ‖Ψ − Ψ̂‖²_F + ‖C − Ĉ‖²_F
fn lyapunov(cs: &Case, ad: &Adapter) -> f64 {
    sqdist(&cs.a, ad.a()) + sqdist(&cs.b, ad.b()) + sqdist(&cs.c, ad.c())
}

/// Once V is at rounding level (each O(1) entry known to ~1e-16) it can only jitter:
/// allow (number of entries)·(1e-15)² on top of the 1e-12 relative slack.
/// The data themselves are rounded, so the truth fits them only to ~1e-16: near
/// convergence V can move by the cross term 2‖Ψ̃‖·O(1e-16) per entry.
fn roundoff_floor(cs: &Case, v: f64) -> f64 {
    let entries = (cs.h * (cs.h + cs.m) + cs.n * cs.h) as f64;
    1e-14 * (v * entries).sqrt() + entries * 1e-30
}

fn matvec(mat: &[f64], v: &[f64], rows: usize) -> Vec<f64> {
    let cols = v.len();
    (0..rows).map(|i| mat[i * cols..(i + 1) * cols].iter().zip(v).map(|(a, b)| a * b).sum()).collect()
}

/// Uniform in the set of radius eps (ball: random direction, radius eps·U^{1/4} to put
/// mass near the boundary; box: each component in [−eps, eps]).
fn bounded_noise(rng: &mut Rng, len: usize, eps: f64, set: NoiseSet) -> Vec<f64> {
    match set {
        NoiseSet::Ball => {
            let d = randn(rng, len, 1.0);
            let norm = d.iter().map(|x| x * x).sum::<f64>().sqrt().max(1e-300);
            let rad = eps * rng.uniform().powf(0.25);
            d.iter().map(|x| x / norm * rad).collect()
        }
        NoiseSet::Box => (0..len).map(|_| rng.uniform_range(-eps, eps)).collect(),
    }
}

/// One data point: X = [g_prev; u_prev], g_next = ΨX + w, x_next = C g_next + v.
fn data(cs: &mut Case, noise: Option<(NoiseSet, f64, f64)>) -> (Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>) {
    let (h, m, n) = (cs.h, cs.m, cs.n);
    let g_prev = randn(&mut cs.rng, h, 1.0);
    let u_prev: Vec<f64> = (0..m).map(|_| cs.rng.uniform_range(-1.0, 1.0)).collect();
    let mut g_next: Vec<f64> = matvec(&cs.a, &g_prev, h).iter().zip(matvec(&cs.b, &u_prev, h)).map(|(x, y)| x + y).collect();
    if let Some((set, ew, _)) = noise {
        let w = bounded_noise(&mut cs.rng, h, ew, set);
        g_next.iter_mut().zip(&w).for_each(|(g, w)| *g += w);
    }
    let mut x_next = matvec(&cs.c, &g_next, n);
    if let Some((set, _, ev)) = noise {
        let v = bounded_noise(&mut cs.rng, n, ev, set);
        x_next.iter_mut().zip(&v).for_each(|(x, v)| *x += v);
    }
    (g_prev, u_prev, g_next, x_next)
}

/// Theorem 1: exact operators, nominal law — V never increases and x̃ → 0.
fn theorem1(seed: u64, h: usize, m: usize, n: usize, alpha: f64, steps: usize, check_convergence: bool) {
    let mut cs = case_with(seed, h, m, n, 0.5, check_convergence);
    let cfg = AdaptConfig::new(Law::Nominal, alpha).unwrap();
    let mut ad = Adapter::new(h, m, n, &cs.a0, &cs.b0, &cs.c0, cfg).unwrap();
    let v0 = lyapunov(&cs, &ad);
    let mut v_prev = v0;
    let mut last_xerr = f64::INFINITY;
    for k in 0..steps {
        let (gp, up, gn, xn) = data(&mut cs, None);
        let info = ad.update(&gp, &up, &gn, &xn).unwrap();
        let v = lyapunov(&cs, &ad);
        let slack = 1e-12 * v_prev + roundoff_floor(&cs, v_prev);
        assert!(v <= v_prev + slack, "step {k}: V rose from {v_prev:e} to {v:e}");
        // The proof's inequality: V drops by at least αλ(‖g̃‖² + ‖x̃‖²).
        let e2 = info.g_err_norm.powi(2) + info.x_err_norm.powi(2);
        assert!(v_prev - v >= alpha * info.lambda * e2 * (1.0 - 1e-9) - slack, "step {k}: decrease too small");
        assert!(info.lambda.is_finite() && info.x_err_norm.is_finite());
        v_prev = v;
        last_xerr = info.x_err_norm;
    }
    if check_convergence {
        assert!(last_xerr < 1e-6, "x̃ did not converge: {last_xerr:e} (V {v0:e} -> {v_prev:e})");
        assert!(v_prev < 1e-10 * v0.max(1.0), "V did not converge: {v0:e} -> {v_prev:e}");
    }
}

proptest! {
    #![proptest_config(pt_config(24))]

    #[test]
    fn thm1_lyapunov_nonincreasing(seed in any::<u64>(), h in 1usize..=10, m in 1usize..=3, n in 1usize..=5,
                                   alpha in 0.01f64..1.99) {
        theorem1(seed, h, m, n, alpha, 200, false);
    }

    #[test]
    fn thm1_prediction_error_converges(seed in any::<u64>(), h in 2usize..=8, m in 1usize..=3, n in 1usize..=4,
                                       alpha in 0.3f64..1.7) {
        theorem1(seed, h, m, n, alpha, 3000, true);
    }

    /// Theorem 2: bounded residuals, robust law with the matching set — V never increases,
    /// it drops by at least αλ(‖g̃ − Π_W g̃‖² + ‖x̃ − Π_V x̃‖²) per step (the proof's key
    /// inequality), and eventually ‖x̃‖ ≤ ε_v (+ a tolerance: the dead zone makes the tail
    /// slow, so after 4000 steps we allow 10 % of ε_v).
    #[test]
    fn thm2_robust_bounded_residuals(seed in any::<u64>(), h in 2usize..=8, m in 1usize..=3, n in 1usize..=4,
                                     alpha in 0.3f64..1.3, log_ew in -4.0f64..-2.0, log_ev in -4.0f64..-2.0,
                                     boxed in any::<bool>()) {
        let set = if boxed { NoiseSet::Box } else { NoiseSet::Ball };
        let (eps_w, eps_v) = (10f64.powf(log_ew), 10f64.powf(log_ev));
        let mut cs = case_with(seed, h, m, n, 0.5, true);
        let cfg = AdaptConfig::new(Law::Robust { set, eps_w, eps_v }, alpha).unwrap();
        let mut ad = Adapter::new(h, m, n, &cs.a0, &cs.b0, &cs.c0, cfg).unwrap();
        let mut v_prev = lyapunov(&cs, &ad);
        let steps = 4000;
        let mut worst_tail: f64 = 0.0;
        for k in 0..steps {
            let (gp, up, gn, xn) = data(&mut cs, Some((set, eps_w, eps_v)));
            // The projected residuals, from the matrices before the update.
            let mut eg: Vec<f64> = (0..h)
                .map(|i| gn[i] - matvec(&ad.a()[i * h..(i + 1) * h], &gp, 1)[0] - matvec(&ad.b()[i * m..(i + 1) * m], &up, 1)[0])
                .collect();
            let mut ex: Vec<f64> = (0..n).map(|i| xn[i] - matvec(&ad.c()[i * h..(i + 1) * h], &gn, 1)[0]).collect();
            remove_projection(set, eps_w, &mut eg);
            remove_projection(set, eps_v, &mut ex);
            let e2 = eg.iter().chain(&ex).map(|v| v * v).sum::<f64>();

            let info = ad.update(&gp, &up, &gn, &xn).unwrap();
            let v = lyapunov(&cs, &ad);
            let slack = 1e-12 * v_prev + roundoff_floor(&cs, v_prev);
            prop_assert!(v <= v_prev + slack, "step {}: V rose from {:e} to {:e}", k, v_prev, v);
            prop_assert!(v_prev - v >= alpha * info.lambda * e2 * (1.0 - 1e-9) - slack,
                         "step {}: decrease {:e} < αλ‖e‖² = {:e}", k, v_prev - v, alpha * info.lambda * e2);
            v_prev = v;
            if k >= steps - 200 {
                // The box set bounds each component, so its x̃ bound is ε_v·√n.
                let bound = if boxed { eps_v * (n as f64).sqrt() } else { eps_v };
                worst_tail = worst_tail.max(info.x_err_norm - bound);
            }
        }
        prop_assert!(worst_tail <= 0.1 * eps_v, "lim sup ‖x̃‖ − ε_v = {:e} (ε_v = {:e})", worst_tail, eps_v);
    }
}

#[test]
fn noise_free_robust_equals_nominal_when_eps_zero() {
    let mut cs = case(11, 5, 2, 3, 0.3);
    let nominal = AdaptConfig::new(Law::Nominal, 1.5).unwrap();
    let robust = AdaptConfig::new(Law::Robust { set: NoiseSet::Ball, eps_w: 0.0, eps_v: 0.0 }, 1.5).unwrap();
    let mut a1 = Adapter::new(5, 2, 3, &cs.a0, &cs.b0, &cs.c0, nominal).unwrap();
    let mut a2 = Adapter::new(5, 2, 3, &cs.a0, &cs.b0, &cs.c0, robust).unwrap();
    for _ in 0..20 {
        let (gp, up, gn, xn) = data(&mut cs, None);
        a1.update(&gp, &up, &gn, &xn).unwrap();
        a2.update(&gp, &up, &gn, &xn).unwrap();
    }
    assert_eq!(a1.a(), a2.a());
    assert_eq!(a1.c(), a2.c());
}

#[test]
fn law_none_changes_nothing_but_reports_errors() {
    let mut cs = case(12, 4, 1, 2, 0.3);
    let cfg = AdaptConfig::new(Law::None, 1.0).unwrap();
    let mut ad = Adapter::new(4, 1, 2, &cs.a0, &cs.b0, &cs.c0, cfg).unwrap();
    let (gp, up, gn, xn) = data(&mut cs, None);
    let info = ad.update(&gp, &up, &gn, &xn).unwrap();
    assert!(info.g_err_norm > 0.0 && info.x_err_norm > 0.0);
    assert_eq!(info.lambda, 0.0);
    assert!(!info.updated_psi && !info.updated_c);
    assert_eq!(ad.a(), &cs.a0[..]);
}

#[test]
fn one_shot_matches_adapter() {
    let mut cs = case(13, 6, 2, 3, 0.3);
    let cfg = AdaptConfig::new(Law::Robust { set: NoiseSet::Box, eps_w: 1e-3, eps_v: 1e-3 }, 1.1).unwrap();
    let mut ad = Adapter::new(6, 2, 3, &cs.a0, &cs.b0, &cs.c0, cfg).unwrap();
    let (mut a, mut b, mut c) = (cs.a0.clone(), cs.b0.clone(), cs.c0.clone());
    for _ in 0..5 {
        let (gp, up, gn, xn) = data(&mut cs, None);
        let i1 = ad.update(&gp, &up, &gn, &xn).unwrap();
        let i2 = adapt_step(&mut a, &mut b, &mut c, &gp, &up, &gn, &xn, &cfg).unwrap();
        assert_eq!(i1, i2);
    }
    assert_eq!((ad.a(), ad.b(), ad.c()), (&a[..], &b[..], &c[..]));
}

fn all_finite(ad: &Adapter) -> bool {
    ad.a().iter().chain(ad.b()).chain(ad.c()).all(|v| v.is_finite())
}

#[test]
fn degenerate_data_stays_finite() {
    let (h, m, n) = (4, 2, 3);
    let cs = case(14, h, m, n, 0.3);
    for law in [Law::Nominal, Law::Robust { set: NoiseSet::Ball, eps_w: 1e-6, eps_v: 1e-4 }] {
        let cfg = AdaptConfig::new(law, 1.995).unwrap();
        let mut ad = Adapter::new(h, m, n, &cs.a0, &cs.b0, &cs.c0, cfg).unwrap();
        // Everything zero: nothing to learn from.
        let info = ad.update(&[0.0; 4], &[0.0; 2], &[0.0; 4], &[0.0; 3]).unwrap();
        assert!(!info.updated_psi && !info.updated_c && info.lambda == 0.0);
        assert_eq!(ad.a(), &cs.a0[..]);
        // Zero observables and zero input with a nonzero state: X = 0 and g = 0.
        let info = ad.update(&[0.0; 4], &[0.0; 2], &[0.0; 4], &[1.0, 2.0, 3.0]).unwrap();
        assert!(!info.updated_psi && !info.updated_c && info.x_err_norm > 0.0);
        // Zero input only: Ψ still learns from g_prev.
        let info = ad.update(&[1.0, 0.0, 0.0, 0.0], &[0.0; 2], &[0.5, 0.1, 0.0, 0.0], &[1.0, 0.0, 0.0]).unwrap();
        assert!(info.updated_psi && info.updated_c && info.lambda.is_finite());
        // X = 0 but g_next ≠ 0: only Ĉ moves.
        let a_before = ad.a().to_vec();
        let info = ad.update(&[0.0; 4], &[0.0; 2], &[0.0, 1.0, 0.0, 0.0], &[1.0, 0.0, 0.0]).unwrap();
        assert!(!info.updated_psi && info.updated_c);
        assert_eq!(ad.a(), &a_before[..]);
        // Tiny and huge (finite) data never produce inf/NaN.
        for s in [1e-200, 1e-160, 1e150, 1e200, 1e300] {
            let info = ad.update(&[s; 4], &[s; 2], &[-s; 4], &[s; 3]).unwrap();
            assert!(info.lambda.is_finite(), "scale {s}");
            assert!(all_finite(&ad), "scale {s}");
        }
        // Non-finite data is an error, not a silent NaN.
        assert!(ad.update(&[f64::NAN; 4], &[0.0; 2], &[0.0; 4], &[0.0; 3]).is_err());
        assert!(ad.update(&[0.0; 4], &[f64::INFINITY; 2], &[0.0; 4], &[0.0; 3]).is_err());
        assert!(all_finite(&ad));
    }
}

#[test]
fn update_does_not_allocate() {
    let (h, m, n) = (256, 3, 9);
    let mut cs = case(15, h, m, n, 0.1);
    let cfg = AdaptConfig::new(Law::Robust { set: NoiseSet::Ball, eps_w: 1e-8, eps_v: 1e-8 }, 1.98).unwrap();
    let mut ad = Adapter::new(h, m, n, &cs.a0, &cs.b0, &cs.c0, cfg).unwrap();
    let (gp, up, gn, xn) = data(&mut cs, None);
    ad.update(&gp, &up, &gn, &xn).unwrap();
    let before = allocs();
    for _ in 0..10 {
        ad.update(&gp, &up, &gn, &xn).unwrap();
    }
    assert_eq!(allocs() - before, 0);
}
