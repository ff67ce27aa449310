//! Criterion benchmarks of the control step's kernels and their scaling in h and H:
//!
//!     cargo bench -p mako-core --bench kernels            # everything (a few minutes)
//!     cargo bench -p mako-core --bench kernels -- qp/     # one group
//!
//! Groups: `propagate` (Â times K vectors, h ∈ {64, 128, 256, 512}), `condense` (Markov
//! blocks + free response + Hessians: h at H = 16, and H at h = 128), `qp` (one soft MPC
//! solve, active-set vs Clarabel, H ∈ {8, 16, 32, 64}, m = 3), `encode` and `adapt`
//! (h ∈ {64 … 512}). Random stable models; n = 6, m = 3 (the GRN's sizes) unless stated.

use std::collections::BTreeMap;
use std::hint::black_box;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use mako_core::adapt::{AdaptConfig, Adapter, Law, NoiseSet};
use mako_core::model::{EncoderLayer, KoopmanModel};
use mako_core::mpc::condense;
use mako_core::mpc::{Mpc, MpcConfig, QpSolver, TerminalMode};
use mako_core::rng::Rng;

const HS: [usize; 4] = [64, 128, 256, 512];
const HORIZONS: [usize; 4] = [8, 16, 32, 64];

fn randn(rng: &mut Rng, len: usize, s: f64) -> Vec<f64> {
    (0..len).map(|_| s * rng.normal()).collect()
}

fn stable(rng: &mut Rng, h: usize) -> Vec<f64> {
    randn(rng, h * h, 0.95 / (h as f64).sqrt())
}

fn bench_propagate(c: &mut Criterion) {
    let mut g = c.benchmark_group("propagate");
    let mut rng = Rng::new(1);
    for h in HS {
        let a = stable(&mut rng, h);
        for k in [1usize, 2, 4] {
            let v = randn(&mut rng, k * h, 1.0);
            let mut out = vec![0.0; k * h];
            g.bench_with_input(BenchmarkId::new(format!("k{k}"), h), &h, |b, &h| {
                b.iter(|| condense::propagate(black_box(&a), h, black_box(&v), &mut out))
            });
        }
    }
    g.finish();
}

fn condense_once(
    h: usize,
    hz: usize,
    rng: &mut Rng,
    c: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    id: BenchmarkId,
) {
    let (n, m) = (6, 3);
    let a = stable(rng, h);
    let b = randn(rng, h * m, 0.1);
    let cm = randn(rng, n * h, 1.0 / (h as f64).sqrt());
    let g0 = randn(rng, h, 1.0);
    let r = vec![0.3; n];
    let q = vec![0., 0., 0., 1., 0., 0.];
    let rw = vec![0.01; m];
    let (mut w0, mut w1) = (vec![0.0; h * (m + 1)], vec![0.0; h * (m + 1)]);
    let mut markov = vec![0.0; hz * n * m];
    let mut y = vec![0.0; n * (m + 1)];
    let mut err = vec![0.0; hz * n];
    let nu = m * hz;
    let (mut ph, mut pt) = (vec![0.0; nu * nu], vec![0.0; nu * nu]);
    c.bench_function(id, |bch| {
        bch.iter(|| {
            condense::markov_and_free(
                condense::Dims { n, m, h, horizon: hz },
                &a,
                &b,
                &cm,
                Some((&g0, &r, &mut err[..])),
                &mut w0,
                &mut w1,
                &mut y,
                &mut markov,
            );
            condense::hessians(condense::Dims { n, m, h, horizon: hz }, &markov, &q, &rw, true, &mut ph, &mut pt);
            black_box(&ph);
        })
    });
}

fn bench_condense(c: &mut Criterion) {
    let mut g = c.benchmark_group("condense");
    let mut rng = Rng::new(2);
    for h in HS {
        condense_once(h, 16, &mut rng, &mut g, BenchmarkId::new("h", h));
    }
    for hz in HORIZONS {
        condense_once(128, hz, &mut rng, &mut g, BenchmarkId::new("H", hz));
    }
    g.finish();
}

fn bench_qp(c: &mut Criterion) {
    let mut g = c.benchmark_group("qp");
    let (h, n, m) = (128, 6, 3);
    for hz in HORIZONS {
        for solver in [QpSolver::ActiveSet, QpSolver::Clarabel] {
            let mut rng = Rng::new(3);
            let a = stable(&mut rng, h);
            let b = randn(&mut rng, h * m, 0.3);
            let cm = randn(&mut rng, n * h, 1.0 / (h as f64).sqrt());
            let mut cfg = MpcConfig::new(vec![0., 0., 0., 1., 0., 0.], vec![0.01; m], vec![-1.0; m], vec![1.0; m]);
            cfg.horizon = hz;
            cfg.terminal = TerminalMode::SoftOnly;
            cfg.penalize_first_move = true;
            cfg.solver = solver;
            let mut mpc = Mpc::new(n, m, h, cfg).unwrap();
            mpc.set_model(&a, &b, &cm).unwrap();
            let g0 = randn(&mut rng, h, 1.0);
            let r = vec![2.0; n]; // far enough that the box binds
            let mut out = vec![0.0; m * hz];
            mpc.solve(&g0, &r, &[0.0; 3], &mut out).unwrap();
            // Time the solve alone: the model stays, so `solve` is free response + QP.
            g.bench_with_input(BenchmarkId::new(solver.as_str(), hz), &hz, |bch, _| {
                bch.iter(|| black_box(mpc.solve(black_box(&g0), &r, &[0.0; 3], &mut out).unwrap()))
            });
        }
    }
    g.finish();
}

fn encoder_model(rng: &mut Rng, n: usize, m: usize, h: usize) -> KoopmanModel {
    let widths = vec![n, 128, 128, h];
    let encoder = widths
        .windows(2)
        .map(|w| EncoderLayer { in_dim: w[0], out_dim: w[1], weight: randn(rng, w[0] * w[1], 0.1), bias: randn(rng, w[1], 0.1) })
        .collect();
    KoopmanModel {
        system: "grn".into(),
        kind: "mako".into(),
        n,
        m,
        h,
        num_tasks: 1,
        encoder_widths: widths,
        encoder,
        a: stable(rng, h),
        b: randn(rng, h * m, 0.1),
        c: randn(rng, n * h, 0.1),
        x_mean: vec![0.0; n],
        x_std: vec![1.0; n],
        u_mean: vec![0.0; m],
        u_std: vec![1.0; m],
        metadata: BTreeMap::new(),
        path: "<bench>".into(),
        lifted: None,
    }
}

fn bench_encode_adapt(c: &mut Criterion) {
    let mut g = c.benchmark_group("encode");
    let mut rng = Rng::new(4);
    for h in HS {
        let model = encoder_model(&mut rng, 6, 3, h);
        let mut scratch = model.scratch();
        let x = randn(&mut rng, 6, 1.0);
        let mut out = vec![0.0; h];
        g.bench_with_input(BenchmarkId::from_parameter(h), &h, |bch, _| {
            bch.iter(|| model.encode_normalized_into(black_box(&x), &mut scratch, &mut out))
        });
    }
    g.finish();
    let mut g = c.benchmark_group("adapt");
    for h in HS {
        let (n, m) = (6, 3);
        let a = stable(&mut rng, h);
        let b = randn(&mut rng, h * m, 0.1);
        let cm = randn(&mut rng, n * h, 0.1);
        let law = Law::Robust { set: NoiseSet::Ball, eps_w: 1e-6, eps_v: 1e-4 };
        let mut ad = Adapter::new(h, m, n, &a, &b, &cm, AdaptConfig::new(law, 1.1).unwrap()).unwrap();
        let (gp, gn) = (randn(&mut rng, h, 1.0), randn(&mut rng, h, 1.0));
        let (u, x) = (randn(&mut rng, m, 1.0), randn(&mut rng, n, 1.0));
        g.bench_with_input(BenchmarkId::from_parameter(h), &h, |bch, _| {
            bch.iter(|| black_box(ad.update(black_box(&gp), &u, &gn, &x).unwrap()))
        });
    }
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20).warm_up_time(std::time::Duration::from_millis(300)).measurement_time(std::time::Duration::from_secs(1));
    targets = bench_propagate, bench_condense, bench_qp, bench_encode_adapt
}
criterion_main!(benches);
