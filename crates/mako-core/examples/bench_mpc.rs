//! Per-step cost of the adaptation and condensed MPC at the three systems' sizes, on random
//! stable models (no trained model needed). Prints median and p99; asserts nothing.
//!
//!     cargo run -p mako-core --release --example bench_mpc [-- STEPS]
//!
//! Each step mimics the controller: one robust adaptation update on random data, then
//! `Mpc::set_model` (condensing: Markov blocks, Hessians, terminal rows) and `Mpc::solve`
//! (free response, q, b, Clarabel), for the default hard-then-soft mode and for soft only.

use std::time::Instant;

use mako_core::adapt::{AdaptConfig, Adapter, Law, NoiseSet};
use mako_core::mpc::{Mpc, MpcConfig, Problem, TerminalMode};
use mako_core::rng::Rng;

fn randn(rng: &mut Rng, len: usize, s: f64) -> Vec<f64> {
    (0..len).map(|_| s * rng.normal()).collect()
}

fn quantiles(v: &mut [f64]) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    (q(0.5), q(0.99))
}

fn machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| s.lines().find(|l| l.starts_with("model name")).map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string()))
        .unwrap_or_else(|| "unknown CPU".into());
    let threads = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(0);
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    format!("{cpu}, {threads} threads, load average {}", load.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
}

fn main() {
    let steps: usize = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(300);
    let warmup = 20;
    println!("machine: {}", machine());
    println!("{steps} timed steps after {warmup} warm-up steps per row; times in ms (median / p99)\n");
    println!(
        "{:<18} {:<13} {:>15} {:>15} {:>15} {:>15} {:>7}  problems used",
        "system (h,n,m)", "mode", "adapt", "set_model", "solve (total)", "  in Clarabel", "iters"
    );
    // (name, h, n, m, diag Q, R, α) with the SPEC defaults.
    type Sys = (&'static str, usize, usize, usize, Vec<f64>, f64, f64);
    let systems: [Sys; 3] = [
        ("cartpole", 128, 4, 1, vec![0.01, 0.0, 1.0, 0.2], 0.01, 1.995),
        ("grn", 128, 6, 3, vec![0., 0., 0., 1., 0., 0.], 0.01, 1.1),
        ("reactor", 256, 9, 3, vec![1., 1., 0., 1., 1., 0., 1., 1., 0.], 1e-3, 1.98),
    ];
    for (name, h, n, m, q, r, alpha) in systems {
        for mode in [TerminalMode::HardThenSoft, TerminalMode::SoftOnly] {
            let mut rng = Rng::new(2024);
            // Â: a random Gaussian matrix scaled to spectral radius ≈ 0.95 (circular law).
            let a = randn(&mut rng, h * h, 0.95 / (h as f64).sqrt());
            let b = randn(&mut rng, h * m, 0.1);
            let c = randn(&mut rng, n * h, 1.0 / (h as f64).sqrt());
            let law = Law::Robust { set: NoiseSet::Ball, eps_w: 1e-6, eps_v: 1e-4 };
            let mut ad = Adapter::new(h, m, n, &a, &b, &c, AdaptConfig::new(law, alpha).unwrap()).unwrap();
            // Normalized inputs of a uniform box have |ū| ≤ √3.
            let mut cfg = MpcConfig::new(q.clone(), vec![r; m], vec![-3f64.sqrt(); m], vec![3f64.sqrt(); m]);
            cfg.terminal = mode;
            cfg.end_weight = if name == "grn" { 10.0 } else { 1.0 };
            let mut mpc = Mpc::new(n, m, h, cfg).unwrap();
            let r_bar = randn(&mut rng, n, 0.5);
            let mut out = vec![0.0; m * 16];
            let mut u_prev = vec![0.0; m];
            let mut g = randn(&mut rng, h, 1.0);
            let (mut t_ad, mut t_set, mut t_solve, mut t_clar) = (vec![], vec![], vec![], vec![]);
            let (mut iters, mut used) = (vec![], [0usize; 3]);
            for k in 0..steps + warmup {
                // Data from a slightly different "true" system, so the update is not trivial.
                let g_next: Vec<f64> = (0..h).map(|i| 0.9 * g[i] + 0.1 * rng.normal()).collect();
                let x_next = randn(&mut rng, n, 1.0);
                let t0 = Instant::now();
                ad.update(&g, &u_prev, &g_next, &x_next).unwrap();
                let t1 = Instant::now();
                mpc.set_model(ad.a(), ad.b(), ad.c()).unwrap();
                let t2 = Instant::now();
                let info = mpc.solve(&g_next, &r_bar, &u_prev, &mut out).unwrap();
                let t3 = Instant::now();
                u_prev.copy_from_slice(&out[..m]);
                g = g_next;
                if k >= warmup {
                    t_ad.push((t1 - t0).as_secs_f64() * 1e3);
                    t_set.push((t2 - t1).as_secs_f64() * 1e3);
                    t_solve.push((t3 - t2).as_secs_f64() * 1e3);
                    t_clar.push(info.solve_time * 1e3);
                    iters.push(info.iterations as f64);
                    used[match info.problem {
                        Problem::Hard => 0,
                        Problem::Soft => 1,
                        Problem::Fallback => 2,
                    }] += 1;
                }
            }
            let f = |v: &mut Vec<f64>| {
                let (a, b) = quantiles(v);
                format!("{a:.3} / {b:.3}")
            };
            let (it_med, _) = quantiles(&mut iters);
            println!(
                "{:<18} {:<13} {:>15} {:>15} {:>15} {:>15} {:>7}  hard {} soft {} fallback {}",
                format!("{name} ({h},{n},{m})"),
                format!("{mode:?}"),
                f(&mut t_ad),
                f(&mut t_set),
                f(&mut t_solve),
                f(&mut t_clar),
                it_med,
                used[0],
                used[1],
                used[2]
            );
        }
    }
}
