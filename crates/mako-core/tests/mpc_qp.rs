//! Boundary test of the condensed MPC (SPEC §5) against independent references: the QP is
//! rebuilt here from plain rollouts of ĝ_{t+1} = Âĝ_t + B̂ū_t (no Markov-block algebra),
//! then solved by dense Cholesky (unconstrained), a dense KKT solve (terminal equality), or
//! an accelerated projected-gradient method with active-set polishing (box constraints).

use mako_core::mpc::{solve_mpc, Mpc, MpcConfig, Problem, QpStatus, TerminalComponents, TerminalMode};
use mako_core::rng::Rng;
use mako_core::MakoError;

mod common;
use common::{allocs, lin_model, randn, rollout, LinModel};

// ---------------------------------------------------------------------------------------
// random problems

type Model = LinModel;

fn model(rng: &mut Rng, h: usize, m: usize, n: usize) -> Model {
    lin_model(rng, h, m, n, (0.6, 0.9), 1.0)
}

/// The MPC cost of SPEC §5 by direct evaluation.
fn cost(md: &Model, cfg: &MpcConfig, g0: &[f64], r: &[f64], u_prev: &[f64], u: &[f64], soft: bool) -> f64 {
    let (m, hz) = (md.m, cfg.horizon);
    let ys = rollout(md, g0, u, hz);
    let qn = |y: &[f64]| -> f64 { y.iter().zip(r).zip(&cfg.q).map(|((y, r), q)| q * (y - r).powi(2)).sum() };
    let mut j = 0.0;
    for t in 1..hz {
        j += qn(&ys[t - 1]);
        j += (0..m).map(|p| cfg.r[p] * (u[t * m + p] - u[(t - 1) * m + p]).powi(2)).sum::<f64>();
    }
    if cfg.penalize_first_move {
        j += (0..m).map(|p| cfg.r[p] * (u[p] - u_prev[p]).powi(2)).sum::<f64>();
    }
    if soft {
        j += cfg.end_weight * qn(&ys[hz - 1]);
    }
    j
}

/// The cost as ½UᵀHU + gᵀU + const, recovered exactly from the (quadratic) cost function:
/// g_i = (J(e_i) − J(−e_i))/2, H_ii = J(e_i) + J(−e_i) − 2J(0),
/// H_ij = J(e_i + e_j) − J(e_i) − J(e_j) + J(0) (exact for a quadratic, up to rounding).
fn quadratic_form(md: &Model, cfg: &MpcConfig, g0: &[f64], r: &[f64], u_prev: &[f64], soft: bool) -> (Vec<f64>, Vec<f64>) {
    let nu = md.m * cfg.horizon;
    let j = |u: &[f64]| cost(md, cfg, g0, r, u_prev, u, soft);
    let z = vec![0.0; nu];
    let j0 = j(&z);
    let unit = |i: usize, s: f64| {
        let mut u = z.clone();
        u[i] = s;
        u
    };
    let jp: Vec<f64> = (0..nu).map(|i| j(&unit(i, 1.0))).collect();
    let jm: Vec<f64> = (0..nu).map(|i| j(&unit(i, -1.0))).collect();
    let g: Vec<f64> = (0..nu).map(|i| 0.5 * (jp[i] - jm[i])).collect();
    let mut hm = vec![0.0; nu * nu];
    for i in 0..nu {
        hm[i * nu + i] = jp[i] + jm[i] - 2.0 * j0;
        for k in 0..i {
            let mut u = unit(i, 1.0);
            u[k] = 1.0;
            let v = j(&u) - jp[i] - jp[k] + j0;
            hm[i * nu + k] = v;
            hm[k * nu + i] = v;
        }
    }
    (hm, g)
}

/// Terminal rows: y_H(U) = y_H(0) + E U, E from rollouts of unit inputs.
fn terminal_map(md: &Model, g0: &[f64], hz: usize) -> (Vec<f64>, Vec<Vec<f64>>) {
    let nu = md.m * hz;
    let y0 = rollout(md, g0, &vec![0.0; nu], hz)[hz - 1].clone();
    let cols = (0..nu)
        .map(|i| {
            let mut u = vec![0.0; nu];
            u[i] = 1.0;
            let yi = &rollout(md, g0, &u, hz)[hz - 1];
            yi.iter().zip(&y0).map(|(a, b)| a - b).collect()
        })
        .collect();
    (y0, cols)
}

/// Dense Gaussian elimination with partial pivoting (the reference linear solver).
fn gauss(mut a: Vec<f64>, mut b: Vec<f64>) -> Vec<f64> {
    let n = b.len();
    for k in 0..n {
        let p = (k..n).max_by(|&i, &j| a[i * n + k].abs().total_cmp(&a[j * n + k].abs())).unwrap();
        if p != k {
            for j in 0..n {
                a.swap(k * n + j, p * n + j);
            }
            b.swap(k, p);
        }
        for i in (k + 1)..n {
            let f = a[i * n + k] / a[k * n + k];
            for j in k..n {
                a[i * n + j] -= f * a[k * n + j];
            }
            b[i] -= f * b[k];
        }
    }
    let mut x = vec![0.0; n];
    for i in (0..n).rev() {
        let s: f64 = ((i + 1)..n).map(|j| a[i * n + j] * x[j]).sum();
        x[i] = (b[i] - s) / a[i * n + i];
    }
    x
}

/// Cholesky solve of H x = b (H symmetric positive definite).
fn cholesky_solve(hm: &[f64], b: &[f64]) -> Vec<f64> {
    let n = b.len();
    let mut l = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..=i {
            let s: f64 = (0..j).map(|k| l[i * n + k] * l[j * n + k]).sum();
            if i == j {
                let d = hm[i * n + i] - s;
                assert!(d > 0.0, "reference Hessian not positive definite");
                l[i * n + i] = d.sqrt();
            } else {
                l[i * n + j] = (hm[i * n + j] - s) / l[j * n + j];
            }
        }
    }
    let mut y = vec![0.0; n];
    for i in 0..n {
        y[i] = (b[i] - (0..i).map(|k| l[i * n + k] * y[k]).sum::<f64>()) / l[i * n + i];
    }
    let mut x = vec![0.0; n];
    for i in (0..n).rev() {
        x[i] = (y[i] - ((i + 1)..n).map(|k| l[k * n + i] * x[k]).sum::<f64>()) / l[i * n + i];
    }
    x
}

fn matvec(hm: &[f64], x: &[f64]) -> Vec<f64> {
    let n = x.len();
    (0..n).map(|i| (0..n).map(|j| hm[i * n + j] * x[j]).sum()).collect()
}

/// min ½xᵀHx + gᵀx s.t. lo ≤ x ≤ hi: FISTA with adaptive restart to a projected-gradient
/// residual of 1e-12, then polished on the identified active set (an exact reduced solve).
fn box_qp(hm: &[f64], g: &[f64], lo: &[f64], hi: &[f64]) -> Vec<f64> {
    let n = g.len();
    let lip = (0..n).map(|i| (0..n).map(|j| hm[i * n + j].abs()).sum::<f64>()).fold(0.0, f64::max);
    let proj = |x: &mut [f64]| x.iter_mut().enumerate().for_each(|(i, v)| *v = v.clamp(lo[i], hi[i]));
    let grad = |x: &[f64]| -> Vec<f64> { matvec(hm, x).iter().zip(g).map(|(a, b)| a + b).collect() };
    let resid = |x: &[f64]| -> f64 {
        let gr = grad(x);
        (0..n).map(|i| (x[i] - (x[i] - gr[i]).clamp(lo[i], hi[i])).abs()).fold(0.0, f64::max)
    };
    let mut x = vec![0.0; n];
    proj(&mut x);
    let mut y = x.clone();
    let mut t = 1.0f64;
    for _ in 0..2_000_000 {
        let gr = grad(&y);
        let mut xn: Vec<f64> = (0..n).map(|i| y[i] - gr[i] / lip).collect();
        proj(&mut xn);
        let tn = 0.5 * (1.0 + (1.0 + 4.0 * t * t).sqrt());
        // Restart when the momentum points uphill.
        let uphill: f64 = (0..n).map(|i| (y[i] - xn[i]) * (xn[i] - x[i])).sum();
        if uphill > 0.0 {
            t = 1.0;
            y = xn.clone();
        } else {
            y = (0..n).map(|i| xn[i] + (t - 1.0) / tn * (xn[i] - x[i])).collect();
            t = tn;
        }
        x = xn;
        if resid(&x) < 1e-12 {
            break;
        }
    }
    // Polish: free variables solve the reduced system with the active ones fixed.
    let gr = grad(&x);
    let tol = 1e-9;
    let active: Vec<bool> = (0..n).map(|i| (x[i] - lo[i] < tol && gr[i] > 0.0) || (hi[i] - x[i] < tol && gr[i] < 0.0)).collect();
    let free: Vec<usize> = (0..n).filter(|&i| !active[i]).collect();
    if !free.is_empty() {
        let mut xa = x.clone();
        for &i in &free {
            xa[i] = 0.0;
        }
        let rhs: Vec<f64> = free.iter().map(|&i| -(g[i] + (0..n).map(|j| hm[i * n + j] * xa[j]).sum::<f64>())).collect();
        let hff: Vec<f64> = free.iter().flat_map(|&i| free.iter().map(move |&j| hm[i * n + j])).collect();
        let xf = gauss(hff, rhs);
        let mut xp = xa;
        for (k, &i) in free.iter().enumerate() {
            xp[i] = xf[k];
        }
        if (0..n).all(|i| xp[i] >= lo[i] - 1e-12 && xp[i] <= hi[i] + 1e-12) && resid(&xp) <= resid(&x).max(1e-13) {
            x = xp;
        }
    }
    x
}

fn rel_err(a: &[f64], b: &[f64]) -> f64 {
    let d = a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>().sqrt();
    let s = b.iter().map(|x| x * x).sum::<f64>().sqrt();
    d / s.max(1.0)
}

struct Problem1 {
    md: Model,
    cfg: MpcConfig,
    g0: Vec<f64>,
    r: Vec<f64>,
    u_prev: Vec<f64>,
}

fn problem(seed: u64, box_half: Option<(f64, f64)>, mode: TerminalMode) -> Problem1 {
    let mut rng = Rng::new(seed);
    let h = 3 + rng.below(10);
    let m = 1 + rng.below(3);
    let n = 1 + rng.below(4);
    let md = model(&mut rng, h, m, n);
    let q: Vec<f64> = (0..n).map(|_| rng.uniform_range(0.5, 2.0)).collect();
    let r: Vec<f64> = (0..m).map(|_| rng.uniform_range(0.05, 0.5)).collect();
    let (lo, hi): (Vec<f64>, Vec<f64>) = match box_half {
        None => (vec![-1e3; m], vec![1e3; m]),
        Some((a, b)) => (0..m).map(|_| (-rng.uniform_range(a, b), rng.uniform_range(a, b))).unzip(),
    };
    let mut cfg = MpcConfig::new(q, r, lo, hi);
    cfg.terminal = mode;
    // The problems these tests were calibrated on (MpcConfig::new's old default); the
    // tests that need the penalty set it.
    cfg.penalize_first_move = false;
    cfg.end_weight = rng.uniform_range(0.5, 10.0);
    let g0 = randn(&mut rng, h, 1.0);
    let rr = randn(&mut rng, n, 2.0);
    let u_prev: Vec<f64> = (0..m).map(|_| rng.uniform_range(-0.5, 0.5)).collect();
    Problem1 { md, cfg, g0, r: rr, u_prev }
}

fn run(p: &Problem1) -> (Vec<f64>, mako_core::mpc::MpcInfo) {
    let Model { h, m, n, .. } = p.md;
    let mut mpc = Mpc::new(n, m, h, p.cfg.clone()).unwrap();
    mpc.set_model(&p.md.a, &p.md.b, &p.md.c).unwrap();
    let mut out = vec![0.0; m * p.cfg.horizon];
    let info = mpc.solve(&p.g0, &p.r, &p.u_prev, &mut out).unwrap();
    (out, info)
}

// ---------------------------------------------------------------------------------------
// (a) no active bounds: closed-form least squares (soft) and the KKT solution (hard)

#[test]
fn soft_unconstrained_equals_least_squares() {
    for seed in 0..20u64 {
        for first_move in [false, true] {
            let mut p = problem(seed, None, TerminalMode::SoftOnly);
            p.cfg.penalize_first_move = first_move;
            let (u, info) = run(&p);
            assert_eq!(info.problem, Problem::Soft, "seed {seed}");
            assert!(info.status.is_solved());
            let (hm, g) = quadratic_form(&p.md, &p.cfg, &p.g0, &p.r, &p.u_prev, true);
            let want = cholesky_solve(&hm, &g.iter().map(|v| -v).collect::<Vec<_>>());
            let e = rel_err(&u, &want);
            assert!(e < 1e-6, "seed {seed} first_move {first_move}: rel err {e:e}");
        }
    }
}

#[test]
fn hard_unconstrained_equals_kkt_solution() {
    for seed in 100..120u64 {
        for terminal in [TerminalComponents::All, TerminalComponents::Weighted] {
            let mut p = problem(seed, None, TerminalMode::HardThenSoft);
            p.cfg.terminal_components = terminal;
            if terminal == TerminalComponents::Weighted && p.md.n > 1 {
                p.cfg.q[0] = 0.0; // one unweighted component: fewer terminal rows
            }
            let (u, info) = run(&p);
            assert_eq!(info.problem, Problem::Hard, "seed {seed}: {info:?}");
            assert_eq!(info.hard_status.map(QpStatus::is_solved), Some(true));
            assert_eq!(info.soft_status, None);
            let nu = p.md.m * p.cfg.horizon;
            let (hm, g) = quadratic_form(&p.md, &p.cfg, &p.g0, &p.r, &p.u_prev, false);
            let (y0, cols) = terminal_map(&p.md, &p.g0, p.cfg.horizon);
            let rows: Vec<usize> = (0..p.md.n).filter(|&i| terminal == TerminalComponents::All || p.cfg.q[i] > 0.0).collect();
            let k = nu + rows.len();
            let mut kkt = vec![0.0; k * k];
            let mut rhs = vec![0.0; k];
            for i in 0..nu {
                for j in 0..nu {
                    kkt[i * k + j] = hm[i * nu + j];
                }
                rhs[i] = -g[i];
            }
            for (e, &c) in rows.iter().enumerate() {
                for j in 0..nu {
                    kkt[(nu + e) * k + j] = cols[j][c];
                    kkt[j * k + nu + e] = cols[j][c];
                }
                rhs[nu + e] = p.r[c] - y0[c];
            }
            let want = gauss(kkt, rhs)[..nu].to_vec();
            let e = rel_err(&u, &want);
            assert!(e < 1e-6, "seed {seed}: rel err {e:e}");
            // The terminal equality holds on the imposed components.
            let yh = &rollout(&p.md, &p.g0, &u, p.cfg.horizon)[p.cfg.horizon - 1];
            for &c in &rows {
                assert!((yh[c] - p.r[c]).abs() < 1e-6 * (1.0 + p.r[c].abs()), "seed {seed}: terminal row {c}");
            }
        }
    }
}

// (b) bounds are never violated

#[test]
fn bounds_never_violated() {
    for seed in 200..260u64 {
        for mode in [TerminalMode::HardThenSoft, TerminalMode::SoftOnly] {
            let p = problem(seed, Some((0.01, 0.3)), mode);
            let (u, info) = run(&p);
            assert_ne!(info.problem, Problem::Fallback, "seed {seed}: {info:?}");
            let m = p.md.m;
            for (i, v) in u.iter().enumerate() {
                assert!(*v >= p.cfg.u_low[i % m] && *v <= p.cfg.u_high[i % m], "seed {seed}: u[{i}] = {v}");
            }
        }
    }
}

// (c) an unreachable terminal condition falls back to the soft problem

#[test]
fn infeasible_terminal_falls_back_to_soft() {
    for seed in 300..310u64 {
        let mut p = problem(seed, Some((0.01, 0.02)), TerminalMode::HardThenSoft);
        p.r.iter_mut().for_each(|v| *v = 100.0);
        let (u, info) = run(&p);
        assert_eq!(info.problem, Problem::Soft, "seed {seed}: {info:?}");
        assert!(!info.hard_status.unwrap().is_solved());
        assert!(info.soft_status.unwrap().is_solved());
        assert_eq!(info.status, info.soft_status.unwrap());
        // Same plan as the soft problem alone.
        p.cfg.terminal = TerminalMode::SoftOnly;
        let (u2, info2) = run(&p);
        assert_eq!(info2.problem, Problem::Soft);
        assert!(rel_err(&u, &u2) < 1e-9);
    }
}

// (d) agreement with an independent box-constrained QP solver

#[test]
fn agrees_with_independent_box_qp_solver() {
    let mut active_problems = 0;
    let total = 30;
    let mut worst: f64 = 0.0;
    for seed in 400..400 + total {
        let p = problem(seed, Some((0.05, 0.6)), TerminalMode::SoftOnly);
        let (u, info) = run(&p);
        assert!(info.status.is_solved(), "seed {seed}: {info:?}");
        let (hm, g) = quadratic_form(&p.md, &p.cfg, &p.g0, &p.r, &p.u_prev, true);
        let m = p.md.m;
        let nu = g.len();
        let lo: Vec<f64> = (0..nu).map(|i| p.cfg.u_low[i % m]).collect();
        let hi: Vec<f64> = (0..nu).map(|i| p.cfg.u_high[i % m]).collect();
        let want = box_qp(&hm, &g, &lo, &hi);
        let e = rel_err(&u, &want);
        worst = worst.max(e);
        let j = |x: &[f64]| cost(&p.md, &p.cfg, &p.g0, &p.r, &p.u_prev, x, true);
        assert!(e < 1e-5, "seed {seed}: rel err {e:e}");
        assert!((j(&u) - j(&want)).abs() <= 1e-6 * j(&want).abs().max(1.0), "seed {seed}: cost");
        if (0..nu).any(|i| (want[i] - lo[i]).abs() < 1e-9 || (want[i] - hi[i]).abs() < 1e-9) {
            active_problems += 1;
        }
    }
    eprintln!("worst relative difference to the reference: {worst:e}");
    // The comparison is only meaningful if the box actually binds.
    assert!(active_problems >= total / 2, "only {active_problems} of {total} problems had active bounds");
}

// (e) both problems fail: the shifted previous plan (or the held input), clipped

#[test]
fn fallback_shifts_previous_plan_or_holds_input() {
    let mut p = problem(500, Some((0.2, 0.5)), TerminalMode::HardOnly);
    let Model { h, m, n, .. } = p.md;
    let hz = p.cfg.horizon;
    let mut mpc = Mpc::new(n, m, h, p.cfg.clone()).unwrap();
    mpc.set_model(&p.md.a, &p.md.b, &p.md.c).unwrap();
    let mut out = vec![0.0; m * hz];

    // Unreachable terminal and no plan yet: hold ū_prev, clipped to the box.
    let far = vec![1e3; n];
    let u_prev: Vec<f64> = (0..m).map(|p| if p % 2 == 0 { 10.0 } else { -10.0 }).collect();
    let info = mpc.solve(&p.g0, &far, &u_prev, &mut out).unwrap();
    assert_eq!(info.problem, Problem::Fallback);
    assert!(!info.status.is_solved() && info.soft_status.is_none());
    for t in 0..hz {
        for j in 0..m {
            assert_eq!(out[t * m + j], u_prev[j].clamp(p.cfg.u_low[j], p.cfg.u_high[j]));
        }
    }

    // A reachable terminal (the end point of an admissible plan) is solved...
    mpc.reset();
    let mut rng = Rng::new(7);
    let u_adm: Vec<f64> = (0..m * hz).map(|i| rng.uniform_range(p.cfg.u_low[i % m], p.cfg.u_high[i % m]) * 0.5).collect();
    p.r = rollout(&p.md, &p.g0, &u_adm, hz)[hz - 1].clone();
    let info = mpc.solve(&p.g0, &p.r, &p.u_prev, &mut out).unwrap();
    assert_eq!(info.problem, Problem::Hard, "{info:?}");
    let plan = out.clone();
    assert_eq!(mpc.last_plan(), Some(&plan[..]));
    // ...then an unreachable one applies that plan shifted by one step.
    let info = mpc.solve(&p.g0, &far, &p.u_prev, &mut out).unwrap();
    assert_eq!(info.problem, Problem::Fallback);
    let mut want = plan[m..].to_vec();
    want.extend_from_slice(&plan[(hz - 1) * m..]);
    assert_eq!(out, want);
    // Consecutive fallbacks keep shifting.
    mpc.solve(&p.g0, &far, &p.u_prev, &mut out).unwrap();
    assert_eq!(&out[..(hz - 2) * m], &plan[2 * m..]);
}

#[test]
fn pathological_model_reports_fallback_without_panic() {
    let p = problem(600, Some((0.2, 0.5)), TerminalMode::HardThenSoft);
    let Model { h, m, n, .. } = p.md;
    let mut mpc = Mpc::new(n, m, h, p.cfg.clone()).unwrap();
    // Finite entries whose condensed products overflow.
    let a: Vec<f64> = p.md.a.iter().map(|v| v * 1e200).collect();
    let b: Vec<f64> = p.md.b.iter().map(|v| v * 1e200).collect();
    mpc.set_model(&a, &b, &p.md.c).unwrap();
    let mut out = vec![0.0; m * p.cfg.horizon];
    let info = mpc.solve(&p.g0, &p.r, &p.u_prev, &mut out).unwrap();
    assert_eq!(info.problem, Problem::Fallback);
    assert_eq!(info.hard_status, Some(QpStatus::NonFiniteData));
    assert_eq!(info.soft_status, Some(QpStatus::NonFiniteData));
    assert!(out.iter().all(|v| v.is_finite()));
    // A sane model afterwards is solved again by the same controller.
    mpc.set_model(&p.md.a, &p.md.b, &p.md.c).unwrap();
    let info = mpc.solve(&p.g0, &p.r, &p.u_prev, &mut out).unwrap();
    assert_ne!(info.problem, Problem::Fallback, "{info:?}");
    // Zero model: the hard problem cannot move the terminal state, soft still solves.
    let z = |len: usize| vec![0.0; len];
    mpc.set_model(&z(h * h), &z(h * m), &z(n * h)).unwrap();
    let info = mpc.solve(&p.g0, &vec![1.0; n], &p.u_prev, &mut out).unwrap();
    assert_eq!(info.problem, Problem::Soft, "{info:?}");
}

// ---------------------------------------------------------------------------------------
// persistence, API edges, allocation

#[test]
fn persistent_solver_matches_fresh_solves() {
    let p0 = problem(700, Some((0.1, 0.4)), TerminalMode::HardThenSoft);
    let Model { h, m, n, .. } = p0.md;
    let mut mpc = Mpc::new(n, m, h, p0.cfg.clone()).unwrap();
    let mut rng = Rng::new(701);
    let mut out = vec![0.0; m * p0.cfg.horizon];
    let mut cur = model(&mut rng, h, m, n);
    for step in 0..12 {
        // Same shapes, new model (an "adaptation step") on most steps; new state and
        // reference on every step.
        if step % 3 != 2 {
            cur = model(&mut rng, h, m, n);
            mpc.set_model(&cur.a, &cur.b, &cur.c).unwrap();
        } else if step == 2 {
            mpc.set_model(&cur.a, &cur.b, &cur.c).unwrap();
        }
        let g0 = randn(&mut rng, h, 1.0);
        let r = randn(&mut rng, n, 1.0);
        let info = mpc.solve(&g0, &r, &p0.u_prev, &mut out).unwrap();
        let (fresh, finfo) = solve_mpc(&cur.a, &cur.b, &cur.c, &g0, &r, Some(&p0.u_prev), &p0.cfg).unwrap();
        assert_eq!(info.problem, finfo.problem, "step {step}");
        // The persistent solver keeps the first step's equilibration: agreement is at
        // solver tolerance, not bitwise.
        assert!(rel_err(&out, &fresh) < 1e-5, "step {step}: {:e}", rel_err(&out, &fresh));
    }
}

#[test]
fn api_errors_and_edges() {
    let p = problem(800, Some((0.1, 0.4)), TerminalMode::HardThenSoft);
    let Model { h, m, n, .. } = p.md;
    let mut mpc = Mpc::new(n, m, h, p.cfg.clone()).unwrap();
    let mut out = vec![0.0; m * p.cfg.horizon];
    // solve before set_model, wrong shapes, NaN input: errors, not panics.
    assert!(mpc.solve(&p.g0, &p.r, &p.u_prev, &mut out).is_err());
    assert!(mpc.set_model(&p.md.a[1..], &p.md.b, &p.md.c).is_err());
    let mut bad = p.md.a.clone();
    bad[0] = f64::NAN;
    assert!(mpc.set_model(&bad, &p.md.b, &p.md.c).is_err());
    mpc.set_model(&p.md.a, &p.md.b, &p.md.c).unwrap();
    assert!(mpc.solve(&p.g0[1..], &p.r, &p.u_prev, &mut out).is_err());
    assert!(mpc.solve(&p.g0, &p.r, &p.u_prev, &mut out[1..]).is_err());
    assert!(mpc.solve(&p.g0, &[f64::NAN; 4][..n], &p.u_prev, &mut out).is_err());
    // Invalid configurations.
    let mut cfg = p.cfg.clone();
    cfg.u_low[0] = cfg.u_high[0] + 1.0;
    assert!(Mpc::new(n, m, h, cfg).is_err());
    let mut cfg = p.cfg.clone();
    cfg.q[0] = -1.0;
    assert!(Mpc::new(n, m, h, cfg).is_err());
    let mut cfg = p.cfg.clone();
    cfg.horizon = 0;
    assert!(Mpc::new(n, m, h, cfg).is_err());
    // R must be > 0 (R = 0 leaves the Hessian singular); Q may be 0 per component.
    for bad in [0.0, -1e-3] {
        let mut cfg = p.cfg.clone();
        cfg.r[m - 1] = bad;
        let want = format!("R[{}]", m - 1);
        assert!(matches!(Mpc::new(n, m, h, cfg.clone()), Err(MakoError::InvalidParameter { ref name, .. }) if *name == want));
        let one_shot = solve_mpc(&p.md.a, &p.md.b, &p.md.c, &p.g0, &p.r, None, &cfg);
        assert!(matches!(one_shot, Err(MakoError::InvalidParameter { ref name, .. }) if *name == want), "{:?}", one_shot.err());
    }
    let mut cfg = p.cfg.clone();
    cfg.q[0] = 0.0;
    assert!(Mpc::new(n, m, h, cfg).is_ok());
    assert!(Mpc::new(n + 1, m, h, p.cfg.clone()).is_err());
    // Weighted terminal with Q = 0 everywhere: no terminal rows; horizon 1 works.
    let mut cfg = p.cfg.clone();
    cfg.q.iter_mut().for_each(|v| *v = 0.0);
    cfg.terminal_components = TerminalComponents::Weighted;
    cfg.horizon = 1;
    let mut mpc = Mpc::new(n, m, h, cfg.clone()).unwrap();
    assert_eq!(mpc.terminal_rows(), 0);
    mpc.set_model(&p.md.a, &p.md.b, &p.md.c).unwrap();
    let mut out1 = vec![0.0; m];
    let info = mpc.solve(&p.g0, &p.r, &p.u_prev, &mut out1).unwrap();
    assert_eq!(info.problem, Problem::Hard, "{info:?}");
    // One-shot API returns (H, m).
    let (plan, info) = solve_mpc(&p.md.a, &p.md.b, &p.md.c, &p.g0, &p.r, None, &p.cfg).unwrap();
    assert_eq!(plan.len(), p.cfg.horizon * m);
    assert!(info.build_time >= 0.0 && info.solve_time > 0.0 && info.iterations > 0);
}

#[test]
fn set_model_allocates_nothing_and_solve_reports() {
    let (h, m, n) = (128, 3, 6);
    let mut rng = Rng::new(900);
    let md = model(&mut rng, h, m, n);
    let cfg = MpcConfig::new(vec![0., 0., 0., 1., 0., 0.], vec![0.01; 3], vec![-1.0; 3], vec![1.0; 3]);
    let mut mpc = Mpc::new(n, m, h, cfg).unwrap();
    let g0 = randn(&mut rng, h, 1.0);
    let r = vec![0.5; n];
    let mut out = vec![0.0; m * 16];
    mpc.set_model(&md.a, &md.b, &md.c).unwrap();
    mpc.solve(&g0, &r, &[0.0; 3], &mut out).unwrap(); // sets the solvers up
    mpc.solve(&g0, &r, &[0.0; 3], &mut out).unwrap();
    let before = allocs();
    mpc.set_model(&md.a, &md.b, &md.c).unwrap();
    assert_eq!(allocs() - before, 0, "set_model allocated");
    let before = allocs();
    let info = mpc.solve(&g0, &r, &[0.0; 3], &mut out).unwrap();
    // Clarabel's own allocations inside solve, if any, are reported, not asserted.
    eprintln!("allocations in one solve ({:?}, {} iterations): {}", info.problem, info.iterations, allocs() - before);
}

// ---------------------------------------------------------------------------------------
// the active-set solver against Clarabel, on the same problems

#[test]
fn active_set_agrees_with_clarabel_on_hard_and_soft_problems() {
    use mako_core::mpc::QpSolver;
    let (mut compared, mut hard_solved, mut active) = (0, 0, 0);
    let mut worst: f64 = 0.0;
    for seed in 1000..1200u64 {
        for (mode, box_half) in [(TerminalMode::HardThenSoft, Some((0.3, 3.0))), (TerminalMode::SoftOnly, Some((0.05, 0.6)))] {
            let mut p = problem(seed, box_half, mode);
            p.cfg.terminal_components = if seed % 2 == 0 { TerminalComponents::All } else { TerminalComponents::Weighted };
            p.cfg.penalize_first_move = seed % 3 == 0;
            p.cfg.solver = QpSolver::Clarabel;
            let (u_ref, info_ref) = run(&p);
            p.cfg.solver = QpSolver::ActiveSet;
            let (u, info) = run(&p);
            assert_eq!(info.problem, info_ref.problem, "seed {seed} {mode:?}: {info:?} vs {info_ref:?}");
            if info.problem == Problem::Fallback {
                continue;
            }
            // Clarabel stops at its tolerances; the active-set point is exact to rounding, so
            // it is never worse in the objective, and close in the plan.
            let soft = info.problem == Problem::Soft;
            let (j, j_ref) =
                (cost(&p.md, &p.cfg, &p.g0, &p.r, &p.u_prev, &u, soft), cost(&p.md, &p.cfg, &p.g0, &p.r, &p.u_prev, &u_ref, soft));
            assert!(j <= j_ref + 1e-9 * j_ref.abs().max(1.0), "seed {seed} {mode:?}: cost {j} > Clarabel's {j_ref}");
            let e = rel_err(&u, &u_ref);
            assert!(e < 1e-3, "seed {seed} {mode:?}: rel err {e:e} ({info:?})");
            worst = worst.max(e);
            compared += 1;
            hard_solved += (info.problem == Problem::Hard) as usize;
            let m = p.md.m;
            active +=
                u.iter().enumerate().any(|(i, v)| (v - p.cfg.u_low[i % m]).abs() < 1e-9 || (v - p.cfg.u_high[i % m]).abs() < 1e-9) as usize;
        }
    }
    eprintln!("{compared} problems compared, {hard_solved} hard, {active} with active bounds; worst plan difference {worst:e}");
    assert!(compared > 300 && hard_solved > 20 && active > 100, "{compared} {hard_solved} {active}");
}

// ---------------------------------------------------------------------------------------
// property: across conditioning, the active-set plan is never worse than a tight Clarabel

#[test]
fn active_set_never_worse_than_tight_clarabel_across_conditioning() {
    use mako_core::mpc::QpSolver;
    let (mut compared, mut by_active_set, mut rejected, mut hard, mut no_reference) = (0, 0, 0, 0, 0);
    let (mut worst_as, mut worst_cl) = (f64::NEG_INFINITY, f64::NEG_INFINITY);
    for seed in 2000..2200u64 {
        let mode = if seed % 2 == 0 { TerminalMode::HardThenSoft } else { TerminalMode::SoftOnly };
        let mut p = problem(seed, Some((0.05, 2.0)), mode);
        // Conditioning: R from 1e-6 to 10 against Q ~ 1, B̂ scaled by 1e-2 … 1e2, some Q
        // components 0, with and without the first-move penalty.
        let r_scale = 10f64.powi((seed % 8) as i32 - 6);
        p.cfg.r.iter_mut().for_each(|v| *v *= r_scale);
        let b_scale = 10f64.powi(((seed / 8) % 5) as i32 - 2);
        p.md.b.iter_mut().for_each(|v| *v *= b_scale);
        if seed % 5 == 0 && p.md.n > 1 {
            p.cfg.q[0] = 0.0;
        }
        p.cfg.penalize_first_move = seed % 3 != 0;
        p.cfg.terminal_components = if seed % 4 < 2 { TerminalComponents::All } else { TerminalComponents::Weighted };
        let mut tight = p.cfg.clone();
        (tight.solver, tight.tol_gap, tight.tol_feas, tight.max_iter) = (QpSolver::Clarabel, 1e-12, 1e-10, 500);
        let run_with = |cfg: &MpcConfig| {
            run(&Problem1 {
                cfg: cfg.clone(),
                md: Model { a: p.md.a.clone(), b: p.md.b.clone(), c: p.md.c.clone(), ..p.md },
                g0: p.g0.clone(),
                r: p.r.clone(),
                u_prev: p.u_prev.clone(),
            })
        };
        let (u_ref, info_ref) = run_with(&tight);
        let mut clarabel = p.cfg.clone();
        clarabel.solver = QpSolver::Clarabel;
        let (u_cl, info_cl) = run_with(&clarabel);
        p.cfg.solver = QpSolver::ActiveSet;
        let (u_as, info_as) = run_with(&p.cfg);
        if info_ref.problem == Problem::Fallback {
            // The tight reference did not converge (InsufficientProgress at these
            // tolerances on the worst-conditioned problems): nothing to compare against.
            no_reference += 1;
            continue;
        }
        // The same problem is used by all three.
        assert_eq!(info_as.problem, info_ref.problem, "seed {seed}: {info_as:?} vs {info_ref:?}");
        assert_eq!(info_cl.problem, info_ref.problem, "seed {seed}: {info_cl:?} vs {info_ref:?}");
        let soft = info_ref.problem == Problem::Soft;
        let j = |u: &[f64]| cost(&p.md, &p.cfg, &p.g0, &p.r, &p.u_prev, u, soft);
        let (j_ref, j_as, j_cl) = (j(&u_ref), j(&u_as), j(&u_cl));
        let scale = j_ref.abs().max(1e-12);
        assert!(j_as <= j_ref + 1e-8 * scale, "seed {seed}: active-set cost {j_as:e} > tight Clarabel's {j_ref:e} ({info_as:?})");
        assert!(j_as <= j_cl + 1e-8 * scale, "seed {seed}: active-set cost {j_as:e} > Clarabel's {j_cl:e} ({info_as:?})");
        // Clarabel at its default tolerances stops at a duality gap relative to the QP's
        // objective, which omits the cost's constant: on problems whose cost is tiny it
        // can be ~1 % above the optimum, so only a loose bound here.
        assert!(j_cl <= j_ref + 2e-2 * scale + 1e-7, "seed {seed}: Clarabel cost {j_cl:e} > tight Clarabel's {j_ref:e}");
        worst_as = worst_as.max((j_as - j_ref) / scale);
        worst_cl = worst_cl.max((j_cl - j_ref) / scale);
        if !soft {
            // A lower cost must not come from missing the terminal equality.
            let hz = p.cfg.horizon;
            let (y_as, y_ref) = (&rollout(&p.md, &p.g0, &u_as, hz)[hz - 1], &rollout(&p.md, &p.g0, &u_ref, hz)[hz - 1]);
            for i in 0..p.md.n {
                if p.cfg.terminal_components == TerminalComponents::All || p.cfg.q[i] > 0.0 {
                    let tol = 1e-7 * (1.0 + p.r[i].abs() + y_ref[i].abs());
                    assert!((y_as[i] - p.r[i]).abs() <= tol, "seed {seed}: terminal row {i}: {} vs {}", y_as[i], p.r[i]);
                }
            }
            hard += 1;
        }
        compared += 1;
        by_active_set += (info_as.solver == QpSolver::ActiveSet) as usize;
        rejected += info_as.kkt_rejections as usize;
    }
    eprintln!("{compared} compared ({hard} hard), {no_reference} without a tight reference, {by_active_set} by the active-set solver, {rejected} KKT rejections; worst relative cost excess over the tight reference: active set {worst_as:e}, Clarabel {worst_cl:e}");
    assert!(no_reference < 20 && compared > 150 && hard > 10 && by_active_set > compared / 2, "{compared} {hard} {by_active_set}");
}
