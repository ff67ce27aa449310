//! The MPC's rows beyond the input box (state bounds, rate limits: `mpc::constraints`),
//! checked from outside: predictions by plain rollout, the active-set path against Clarabel
//! alone on random constrained problems (feasible and infeasible), bit for bit with limits
//! that do not bind, and the soft rows' weight.

use mako_core::mpc::{Mpc, MpcConfig, MpcInfo, Problem, QpSolver, StateConstraints, TerminalMode};
use mako_core::rng::Rng;

mod common;
use common::{allocs, lin_model, randn, rollout, LinModel};

type Model = LinModel;

fn model(rng: &mut Rng, h: usize, m: usize, n: usize) -> Model {
    lin_model(rng, h, m, n, (0.7, 1.02), 0.5)
}

/// The soft rows' penalty measure Σ_i (ε_i + ε_i²), ε_i the largest violation of state i's
/// bounds over the horizon (absolute, as the slack is).
fn penalty_measure(md: &Model, cfg: &MpcConfig, g0: &[f64], u: &[f64]) -> f64 {
    let ys = rollout(md, g0, u, cfg.horizon);
    (0..md.n)
        .map(|i| {
            let e = ys.iter().map(|y| (y[i] - cfg.x_high[i]).max(cfg.x_low[i] - y[i]).max(0.0)).fold(0.0, f64::max);
            e + e * e
        })
        .sum()
}

/// The largest violation of the state bounds by the plan's predictions, relative to
/// 1 + |bound|.
fn state_violation(md: &Model, cfg: &MpcConfig, g0: &[f64], u: &[f64]) -> f64 {
    let mut worst = 0.0f64;
    for y in rollout(md, g0, u, cfg.horizon) {
        for i in 0..md.n {
            let (lo, hi) = (cfg.x_low[i], cfg.x_high[i]);
            if hi.is_finite() {
                worst = worst.max((y[i] - hi) / (1.0 + hi.abs()));
            }
            if lo.is_finite() {
                worst = worst.max((lo - y[i]) / (1.0 + lo.abs()));
            }
        }
    }
    worst
}

/// The QP's objective at plan U with its optimal slacks (SPEC §5 by direct evaluation,
/// plus ρ Σ(ε + ε²) for soft state rows).
fn objective(c: &Case, u: &[f64], soft_terminal: bool) -> f64 {
    let (md, cfg) = (&c.md, &c.cfg);
    let (m, hz) = (md.m, cfg.horizon);
    let ys = rollout(md, &c.g0, u, hz);
    let qn = |y: &[f64]| -> f64 { y.iter().zip(&c.r).zip(&cfg.q).map(|((y, r), q)| q * (y - r).powi(2)).sum() };
    let mut j = 0.0;
    for t in 1..hz {
        j += qn(&ys[t - 1]);
        j += (0..m).map(|p| cfg.r[p] * (u[t * m + p] - u[(t - 1) * m + p]).powi(2)).sum::<f64>();
    }
    if cfg.penalize_first_move {
        j += (0..m).map(|p| cfg.r[p] * (u[p] - c.u_prev[p]).powi(2)).sum::<f64>();
    }
    if soft_terminal {
        j += cfg.end_weight * qn(&ys[hz - 1]);
    }
    if cfg.state_constraints != StateConstraints::Off {
        j += cfg.constraint_weight * penalty_measure(md, cfg, &c.g0, u);
    }
    j
}

fn rate_violation(cfg: &MpcConfig, u_prev: &[f64], u: &[f64]) -> f64 {
    let m = u_prev.len();
    let mut worst = 0.0f64;
    for t in 0..cfg.horizon {
        for j in 0..m {
            let prev = if t == 0 { u_prev[j] } else { u[(t - 1) * m + j] };
            if cfg.du_max[j].is_finite() {
                worst = worst.max((u[t * m + j] - prev).abs() - cfg.du_max[j]);
            }
        }
    }
    worst
}

struct Case {
    md: Model,
    cfg: MpcConfig,
    g0: Vec<f64>,
    r: Vec<f64>,
    u_prev: Vec<f64>,
}

/// A random MPC-sized problem whose unconstrained plan runs past the state bounds: the
/// bounds are set inside the range the box-only plan's predictions cover.
fn case(seed: u64, mode: StateConstraints, terminal: TerminalMode, tight: f64) -> Case {
    case_with(seed, mode, terminal, tight, false)
}

/// `hard_feasible`: the bounds also keep the first prediction inside (it hardly depends on
/// the plan), so that hard rows are feasible more often.
fn case_with(seed: u64, mode: StateConstraints, terminal: TerminalMode, tight: f64, hard_feasible: bool) -> Case {
    let mut rng = Rng::new(seed);
    let (h, m, n) = (4 + (seed % 5) as usize, 1 + (seed % 3) as usize, 2 + (seed % 3) as usize);
    let md = model(&mut rng, h, m, n);
    let hz = 6 + (seed % 7) as usize;
    let mut cfg = MpcConfig::new(
        (0..n).map(|_| rng.uniform_range(0.0, 2.0)).collect(),
        (0..m).map(|_| rng.uniform_range(0.01, 0.5)).collect(),
        vec![-1.0; m],
        vec![1.0; m],
    );
    cfg.horizon = hz;
    cfg.terminal = terminal;
    let g0 = randn(&mut rng, h, 1.5);
    let r = randn(&mut rng, n, 0.5);
    let u_prev = (0..m).map(|_| rng.uniform_range(-0.8, 0.8)).collect::<Vec<_>>();
    // The box-only plan's predicted range per state.
    let mut mpc = Mpc::new(n, m, h, cfg.clone()).unwrap();
    mpc.set_model(&md.a, &md.b, &md.c).unwrap();
    let mut u = vec![0.0; m * hz];
    mpc.solve(&g0, &r, &u_prev, &mut u).unwrap();
    let ys = rollout(&md, &g0, &u, hz);
    let (mut lo, mut hi) = (vec![f64::INFINITY; n], vec![f64::NEG_INFINITY; n]);
    for y in &ys {
        for i in 0..n {
            lo[i] = lo[i].min(y[i]);
            hi[i] = hi[i].max(y[i]);
        }
    }
    // The first prediction hardly depends on the plan: keep it inside (feasible more often).
    let (mut x_low, mut x_high) = (vec![f64::NEG_INFINITY; n], vec![f64::INFINITY; n]);
    for i in 0..n {
        let span = (hi[i] - lo[i]).max(1e-3);
        let first = ys[0][i];
        let (lo_i, hi_i) = (lo[i], hi[i]);
        let r_i = r[i];
        // Cut the range from one side or both, by `tight` of its span; keep r inside.
        let keep_hi = if hard_feasible { r_i.max(first) + 0.01 } else { r_i + 0.01 };
        let keep_lo = if hard_feasible { r_i.min(first) - 0.01 } else { r_i - 0.01 };
        match rng.next_u64() % 3 {
            0 => x_high[i] = (hi_i - tight * span).max(keep_hi),
            1 => x_low[i] = (lo_i + tight * span).min(keep_lo),
            _ => {
                x_high[i] = (hi_i - 0.5 * tight * span).max(keep_hi);
                x_low[i] = (lo_i + 0.5 * tight * span).min(keep_lo);
            }
        }
    }
    cfg.x_low = x_low;
    cfg.x_high = x_high;
    cfg.state_constraints = mode;
    if seed % 4 == 0 {
        cfg.du_max = (0..m).map(|_| rng.uniform_range(0.05, 0.4)).collect();
    }
    Case { md, cfg, g0, r, u_prev }
}

fn run(c: &Case, solver: QpSolver) -> (Vec<f64>, MpcInfo) {
    // Clarabel as the reference: tolerances tight enough for a 1e-6 comparison.
    let (tol_gap, tol_feas) = if solver == QpSolver::Clarabel { (1e-12, 1e-11) } else { (c.cfg.tol_gap, c.cfg.tol_feas) };
    let cfg = MpcConfig { solver, tol_gap, tol_feas, ..c.cfg.clone() };
    let mut mpc = Mpc::new(c.md.n, c.md.m, c.md.h, cfg).unwrap();
    mpc.set_model(&c.md.a, &c.md.b, &c.md.c).unwrap();
    let mut u = vec![0.0; c.md.m * c.cfg.horizon];
    let info = mpc.solve(&c.g0, &c.r, &c.u_prev, &mut u).unwrap();
    (u, info)
}

fn rel_diff(a: &[f64], b: &[f64]) -> f64 {
    let d = a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
    d / (1.0 + b.iter().map(|v| v.abs()).fold(0.0, f64::max))
}

#[test]
fn hard_state_bounds_hold_in_every_feasible_plan() {
    let (mut bound, mut softened) = (0, 0);
    for seed in 0..200u64 {
        let c = case_with(seed, StateConstraints::Hard, TerminalMode::SoftOnly, 0.3, true);
        let (u, info) = run(&c, QpSolver::ActiveSet);
        assert!(u.iter().all(|v| v.is_finite()), "seed {seed}");
        assert!(info.status.is_solved(), "seed {seed}: {:?}", info.status);
        if info.state_softened {
            softened += 1;
            continue;
        }
        bound += info.constrained as usize;
        let v = state_violation(&c.md, &c.cfg, &c.g0, &u);
        assert!(v <= 1e-6, "seed {seed}: the plan violates a hard bound by {v:e}");
        if !c.cfg.du_max.is_empty() {
            assert!(rate_violation(&c.cfg, &c.u_prev, &u) <= 1e-9, "seed {seed}");
        }
    }
    // The instances are built so that the bounds bind in many of them.
    assert!(bound > 60 && bound + softened > 150, "bound in {bound} of 200 (softened {softened})");
}

#[test]
fn active_set_agrees_with_clarabel_alone_on_constrained_problems() {
    // ≥ 300 problems: soft and hard state rows, hard-then-soft terminal, rate limits on a
    // quarter, some hard problems infeasible (tight bounds, or a terminal equality the rows
    // contradict). The same plan to 1e-6, or the same verdict.
    let (mut compared, mut infeasible_hard, mut flat) = (0, 0, 0);
    for seed in 0..360u64 {
        let mode = if seed % 2 == 0 { StateConstraints::Hard } else { StateConstraints::Soft };
        let terminal = if seed % 3 == 0 { TerminalMode::HardThenSoft } else { TerminalMode::SoftOnly };
        let tight = [0.2, 0.5, 0.9][(seed % 3) as usize];
        let c = case(seed, mode, terminal, tight);
        let (ua, ia) = run(&c, QpSolver::ActiveSet);
        let (uc, ic) = run(&c, QpSolver::Clarabel);
        assert!(ua.iter().chain(&uc).all(|v| v.is_finite()), "seed {seed}");
        assert_eq!(ia.problem, ic.problem, "seed {seed}: {ia:?} vs {ic:?}");
        assert_eq!(ia.state_softened, ic.state_softened, "seed {seed}: {ia:?} vs {ic:?}");
        infeasible_hard += ia.state_softened as usize;
        if ia.problem != Problem::Fallback {
            let d = rel_diff(&ua, &uc);
            if d >= 1e-6 {
                // An ill-conditioned problem (a direction only R's small Δu weight sees):
                // then the active-set plan must be at least as good as Clarabel's.
                let soft_terminal = ia.problem == Problem::Soft;
                let (ja, jc) = (objective(&c, &ua, soft_terminal), objective(&c, &uc, soft_terminal));
                assert!(d < 1e-4 && ja <= jc + 1e-9 * jc.abs().max(1.0), "seed {seed}: plans differ by {d:e}, objectives {ja} vs {jc}");
                flat += 1;
            }
            compared += 1;
        }
    }
    println!("{compared} compared, {flat} within 1e-4 at an objective no worse than Clarabel's, {infeasible_hard} infeasible hard");
    assert!(compared >= 300 && flat * 20 <= compared, "{compared} compared, {flat} flat");
    assert!(infeasible_hard >= 10, "infeasible hard problems: {infeasible_hard}");
}

#[test]
fn limits_that_do_not_bind_leave_the_plan_bit_for_bit() {
    for seed in 0..60u64 {
        let mut c = case(seed, StateConstraints::Hard, TerminalMode::HardThenSoft, 0.3);
        let (n, m) = (c.md.n, c.md.m);
        let base = MpcConfig { x_low: vec![], x_high: vec![], du_max: vec![], ..c.cfg.clone() };
        let mut free = Mpc::new(n, m, c.md.h, base).unwrap();
        c.cfg.x_low = vec![-1e6; n];
        c.cfg.x_high = vec![1e6; n];
        c.cfg.du_max = vec![10.0; m];
        let mut wide = Mpc::new(n, m, c.md.h, c.cfg.clone()).unwrap();
        let mut g = c.g0.clone();
        let (mut ua, mut ub) = (vec![0.0; m * c.cfg.horizon], vec![0.0; m * c.cfg.horizon]);
        for step in 0..5 {
            for mpc in [&mut free, &mut wide] {
                mpc.set_model(&c.md.a, &c.md.b, &c.md.c).unwrap();
            }
            let ia = free.solve(&g, &c.r, &c.u_prev, &mut ua).unwrap();
            let ib = wide.solve(&g, &c.r, &c.u_prev, &mut ub).unwrap();
            assert_eq!(ua, ub, "seed {seed} step {step}");
            assert_eq!((ia.problem, ia.status), (ib.problem, ib.status));
            assert!(!ib.constrained && ib.state_violation == 0.0);
            g.iter_mut().enumerate().for_each(|(i, v)| *v = 0.8 * *v + 0.1 * ua[i % ua.len()]);
            c.u_prev.copy_from_slice(&ua[..m]);
        }
    }
}

#[test]
fn a_harder_soft_weight_never_gives_a_larger_violation() {
    let mut strictly = 0;
    for seed in 0..80u64 {
        let c = case(seed, StateConstraints::Soft, TerminalMode::SoftOnly, 0.5);
        let mut last = f64::INFINITY;
        for w in [1e-3, 1e-2, 0.1, 1.0, 10.0, 1e3] {
            let cc = Case {
                cfg: MpcConfig { constraint_weight: w, ..c.cfg.clone() },
                md: Model { a: c.md.a.clone(), b: c.md.b.clone(), c: c.md.c.clone(), ..c.md },
                g0: c.g0.clone(),
                r: c.r.clone(),
                u_prev: c.u_prev.clone(),
            };
            let (u, info) = run(&cc, QpSolver::ActiveSet);
            let v = penalty_measure(&cc.md, &cc.cfg, &cc.g0, &u);
            assert!(info.status.is_solved(), "seed {seed}");
            assert!(v <= last + 1e-9, "seed {seed}: weight {w} violates by {v:e} > {last:e}");
            strictly += (v < last - 1e-6) as usize;
            last = v;
        }
    }
    assert!(strictly > 40, "{strictly}");
}

#[test]
fn constrained_steps_allocate_nothing_on_the_active_set_path() {
    let c = case(3, StateConstraints::Soft, TerminalMode::HardThenSoft, 0.5);
    let mut mpc = Mpc::new(c.md.n, c.md.m, c.md.h, c.cfg.clone()).unwrap();
    let mut u = vec![0.0; c.md.m * c.cfg.horizon];
    mpc.set_model(&c.md.a, &c.md.b, &c.md.c).unwrap();
    mpc.solve(&c.g0, &c.r, &c.u_prev, &mut u).unwrap();
    let before = allocs();
    let mut constrained = 0;
    for _ in 0..20 {
        mpc.set_model(&c.md.a, &c.md.b, &c.md.c).unwrap();
        let info = mpc.solve(&c.g0, &c.r, &c.u_prev, &mut u).unwrap();
        assert_eq!(info.clarabel_fallbacks, 0);
        constrained += info.constrained as usize;
    }
    assert_eq!(allocs() - before, 0);
    assert_eq!(constrained, 20);
}

#[test]
fn warm_started_sequences_agree_with_clarabel() {
    // Receding-horizon sequences: each step warm-starts from the last active set.
    let mut worst = 0.0f64;
    let mut steps = 0;
    for seed in 0..60u64 {
        let c = case_with(seed, StateConstraints::Soft, TerminalMode::SoftOnly, 0.5, true);
        let (n, m, h) = (c.md.n, c.md.m, c.md.h);
        let mut ma = Mpc::new(n, m, h, c.cfg.clone()).unwrap();
        let mut mc = Mpc::new(n, m, h, MpcConfig { solver: QpSolver::Clarabel, tol_gap: 1e-12, tol_feas: 1e-11, ..c.cfg.clone() }).unwrap();
        let (mut g, mut u_prev) = (c.g0.clone(), c.u_prev.clone());
        let (mut ua, mut uc) = (vec![0.0; m * c.cfg.horizon], vec![0.0; m * c.cfg.horizon]);
        for step in 0..12 {
            ma.set_model(&c.md.a, &c.md.b, &c.md.c).unwrap();
            mc.set_model(&c.md.a, &c.md.b, &c.md.c).unwrap();
            let ia = ma.solve(&g, &c.r, &u_prev, &mut ua).unwrap();
            let ic = mc.solve(&g, &c.r, &u_prev, &mut uc).unwrap();
            let d = rel_diff(&ua, &uc);
            worst = worst.max(d);
            assert!(d < 1e-5, "seed {seed} step {step}: {d:e} ({ia:?} vs {ic:?})");
            assert_eq!(ia.clarabel_fallbacks, 0, "seed {seed} step {step}: {ia:?}");
            steps += ia.constrained as usize;
            // the plant: the model itself, one step with the applied input
            let gn: Vec<f64> = (0..h)
                .map(|i| (0..h).map(|l| c.md.a[i * h + l] * g[l]).sum::<f64>() + (0..m).map(|j| c.md.b[i * m + j] * ua[j]).sum::<f64>())
                .collect();
            g = gn;
            u_prev.copy_from_slice(&ua[..m]);
        }
    }
    println!("{steps} constrained steps, worst {worst:e}");
    assert!(steps > 100, "{steps}");
}
