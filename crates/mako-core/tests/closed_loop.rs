//! Boundary test for the closed loop: a controller built on an exact-width Koopman model
//! (the cartpole linearized at rest, ψ = identity) keeps the pole up in all 9 evaluation
//! settings, and parallel runs give the same numbers whatever the thread count.

use std::collections::BTreeMap;
use std::sync::Arc;

use mako_core::closed_loop::{run_jobs, Job};
use mako_core::control::{Adaptation, ControllerConfig};
use mako_core::model::{EncoderLayer, KoopmanModel};
use mako_core::rng::Rng;
use mako_core::{Plant, PlantConfig, System};

fn linear_cartpole() -> KoopmanModel {
    let (n, m) = (4, 1);
    let mut plant = Plant::new(System::Cartpole, None, PlantConfig::default()).unwrap();
    let x0 = [0.0; 4];
    let f0 = plant.step(&x0, &[0.0]).unwrap();
    let sx = [1.0, 1.0, 0.2, 1.0];
    let su = 10.0;
    let eps = 1e-6;
    // A_bar = S⁻¹ A S, B_bar = S⁻¹ B su, by finite differences of the plant.
    let mut a = vec![0.0; n * n];
    let mut b = vec![0.0; n * m];
    for j in 0..n {
        let mut x = x0;
        x[j] += eps;
        let f = plant.step(&x, &[0.0]).unwrap();
        for i in 0..n {
            a[i * n + j] = (f[i] - f0[i]) / eps * sx[j] / sx[i];
        }
    }
    let f = plant.step(&x0, &[eps]).unwrap();
    for i in 0..n {
        b[i] = (f[i] - f0[i]) / eps * su / sx[i];
    }
    let eye: Vec<f64> = (0..n * n).map(|k| if k % (n + 1) == 0 { 1.0 } else { 0.0 }).collect();
    let model = KoopmanModel {
        system: "cartpole".into(),
        kind: "mako".into(),
        n,
        m,
        h: n,
        num_tasks: 1,
        encoder_widths: vec![n, n],
        encoder: vec![EncoderLayer { in_dim: n, out_dim: n, weight: eye.clone(), bias: vec![0.0; n] }],
        a,
        b,
        c: eye,
        x_mean: vec![0.0; n],
        x_std: sx.to_vec(),
        u_mean: vec![0.0],
        u_std: vec![su],
        metadata: BTreeMap::new(),
        path: "<linearized cartpole>".into(),
    };
    model.check().unwrap();
    model
}

fn jobs(steps: usize, episodes: usize) -> Vec<Job> {
    let spec = System::Cartpole.info();
    spec.eval_grid
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let mut rng = Rng::new(100 + i as u64);
            let mut x0s = vec![0.0; 4 * episodes];
            for e in 0..episodes {
                System::Cartpole.sample_initial_state(&mut rng, &mut x0s[4 * e..4 * e + 4]);
            }
            Job { params: p.clone(), x0s, steps, seed: i as u64, plant: PlantConfig { noise: true, ..Default::default() } }
        })
        .collect()
}

#[test]
fn robust_controller_keeps_the_pole_up_in_every_setting() {
    let model = Arc::new(linear_cartpole());
    let cfg = ControllerConfig::for_system(System::Cartpole, Adaptation::Robust);
    let results = run_jobs(&model, System::Cartpole, &cfg, &jobs(250, 2)).unwrap();
    assert_eq!(results.len(), 9);
    for (i, eps) in results.iter().enumerate() {
        for ep in eps {
            assert!(!ep.terminated && !ep.diverged, "setting {i} terminated after {} steps", ep.steps());
            assert_eq!(ep.steps(), 250);
            assert_eq!(ep.states.len(), 251 * 4);
            let u = &ep.inputs;
            assert!(u.iter().all(|v| (-20.0..=20.0).contains(v)));
            assert!(ep.total_cost.is_finite() && ep.total_cost < 5.0, "cost {}", ep.total_cost);
        }
    }
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    let model = Arc::new(linear_cartpole());
    let cfg = ControllerConfig::for_system(System::Cartpole, Adaptation::Nominal);
    let js = jobs(80, 2);
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| run_jobs(&model, System::Cartpole, &cfg, &js).unwrap())
    };
    let (one, two) = (run(1), run(2));
    for (a, b) in one.iter().flatten().zip(two.iter().flatten()) {
        assert_eq!(a.states, b.states);
        assert_eq!(a.inputs, b.inputs);
        assert_eq!(a.costs, b.costs);
    }
}

#[test]
fn operators_carry_over_between_episodes_unless_configured() {
    let model = Arc::new(linear_cartpole());
    let mut cfg = ControllerConfig::for_system(System::Cartpole, Adaptation::Nominal);
    let mut js = jobs(60, 2);
    js.truncate(1);
    js[0].params = vec![0.2, 1.0];
    let carried = run_jobs(&model, System::Cartpole, &cfg, &js).unwrap();
    cfg.options.carry_over = false;
    let reset = run_jobs(&model, System::Cartpole, &cfg, &js).unwrap();
    // the first episode is the same, the second starts from different operators
    assert_eq!(carried[0][0].states, reset[0][0].states);
    assert_ne!(carried[0][1].states, reset[0][1].states);
}
