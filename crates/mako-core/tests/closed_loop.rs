//! Boundary tests for the closed loop: a controller built on an exact-width Koopman model
//! (the cartpole linearized at rest, ψ = identity) keeps the pole up in all 9 evaluation
//! settings, parallel runs give the same numbers whatever the thread count, a failing step
//! marks only its episode diverged, and a cancelled batch keeps its finished episodes.

use std::collections::BTreeMap;
use std::sync::Arc;

use mako_core::closed_loop::{run_batch, run_batch_local, run_shipped, Episode, EpisodeSeed, Job, Parts, Plant as LoopPlant, Policy};
use mako_core::control::{Adaptation, ControllerConfig, StepReport};
use mako_core::model::{EncoderLayer, KoopmanModel};
use mako_core::rng::Rng;
use mako_core::{Cancel, MakoError, Plant, PlantConfig, Result, System};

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
        lifted: None,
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
            Job { params: p.clone(), x0s: Some(x0s), episodes, steps, setting: i as u64, scenario: Default::default() }
        })
        .collect()
}

fn run_jobs(model: &Arc<KoopmanModel>, system: System, cfg: &ControllerConfig, jobs: &[Job]) -> Result<Vec<Vec<Episode>>> {
    let plant = PlantConfig { noise: true, ..Default::default() };
    let out = run_shipped(model, system, cfg, &plant, jobs, 7, &Cancel::new())?;
    assert!(!out.cancelled);
    Ok(out.episodes)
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

/// x_{k+1} = x_k + u_k (one state, one input), stage cost x².
struct Integrator;

impl LoopPlant for Integrator {
    fn n(&self) -> usize {
        1
    }
    fn m(&self) -> usize {
        1
    }
    fn initial_state(&mut self, _theta: &[f64], seed: &EpisodeSeed, out: &mut [f64]) -> Result<()> {
        out[0] = 1.0 + seed.episode as f64;
        Ok(())
    }
    fn begin_episode(&mut self, _seed: &EpisodeSeed) -> Result<()> {
        Ok(())
    }
    fn step(&mut self, x: &[f64], u: &[f64], _theta: &[f64], out: &mut [f64]) -> Result<()> {
        out[0] = x[0] + u[0];
        Ok(())
    }
    fn terminated(&mut self, _x: &[f64]) -> Result<bool> {
        Ok(false)
    }
    fn stage_cost(&mut self, x: &[f64], _u: &[f64], _terminating: bool) -> Result<f64> {
        Ok(x[0] * x[0])
    }
}

/// u = −x/2; fails at step `fail_at` of episode `fail_in`, or cancels `cancel` there.
struct Halver {
    episode: i64,
    k: usize,
    fail_in: i64,
    fail_at: usize,
    cancel: Option<Arc<Cancel>>,
}

impl Policy for Halver {
    fn reset(&mut self) -> Result<()> {
        self.episode += 1;
        self.k = 0;
        Ok(())
    }
    fn step(&mut self, x: &[f64], u: &mut [f64]) -> Result<Option<StepReport>> {
        if self.episode == self.fail_in && self.k == self.fail_at {
            match &self.cancel {
                Some(c) => c.cancel(),
                None => return Err(MakoError::Solver { reason: "no plan".into() }),
            }
        }
        self.k += 1;
        u[0] = -0.5 * x[0];
        Ok(None)
    }
}

fn integrator_jobs(settings: usize) -> Vec<Job> {
    (0..settings)
        .map(|s| Job { params: vec![s as f64], x0s: None, episodes: 3, steps: 10, setting: s as u64, scenario: Default::default() })
        .collect()
}

#[test]
fn a_failing_step_marks_its_episode_diverged_and_the_batch_goes_on() {
    let make = |job: &Job| -> Result<Parts<'static>> {
        let fail_in = if job.setting == 1 { 1 } else { -1 };
        Ok((Box::new(Integrator), Box::new(Halver { episode: -1, k: 0, fail_in, fail_at: 4, cancel: None })))
    };
    let out = run_batch(&integrator_jobs(3), 0, &make, &Cancel::new()).unwrap();
    assert!(!out.cancelled);
    for (s, eps) in out.episodes.iter().enumerate() {
        assert_eq!(eps.len(), 3, "setting {s}: every episode ran");
        for (e, ep) in eps.iter().enumerate() {
            let failed = s == 1 && e == 1;
            assert_eq!(ep.diverged, failed, "setting {s} episode {e}");
            assert_eq!(ep.steps(), if failed { 4 } else { 10 });
            assert_eq!(ep.error.is_some(), failed);
            assert_eq!(ep.states[0], 1.0 + e as f64, "initial state from the plant");
            assert_eq!(ep.step_times.len(), ep.steps());
        }
    }
    assert!(out.episodes[1][1].error.as_deref().unwrap().contains("no plan"));
}

#[test]
fn a_cancelled_batch_keeps_the_episodes_that_finished() {
    let cancel = Arc::new(Cancel::new());
    let c = cancel.clone();
    let make = move |job: &Job| -> Result<Parts<'static>> {
        let fail_in = if job.setting == 1 { 2 } else { -1 };
        Ok((Box::new(Integrator), Box::new(Halver { episode: -1, k: 0, fail_in, fail_at: 3, cancel: Some(c.clone()) })))
    };
    let out = run_batch_local(&integrator_jobs(3), 0, &make, &cancel).unwrap();
    assert!(out.cancelled);
    assert_eq!(out.episodes.len(), 3);
    assert_eq!(out.episodes[0].len(), 3, "the first setting finished");
    assert_eq!(out.episodes[1].len(), 2, "two episodes of the second setting finished");
    assert!(out.episodes[2].is_empty(), "the third setting never started");
    assert!(out.episodes.iter().flatten().all(|ep| ep.steps() == 10 && !ep.diverged));
}

#[test]
fn collect_episode_runs_the_given_inputs_and_stops_where_the_plant_ends() {
    use mako_core::closed_loop::{collect_episode, ShippedPlant};
    let seed = EpisodeSeed { eval_seed: 3, setting: 0, episode: 1 };
    let params = [0.15, 0.75];
    let cfg = PlantConfig { noise: false, ..PlantConfig::default() };
    let mut rng = Rng::new(7);
    let inputs: Vec<f64> = (0..200).map(|_| rng.uniform_range(-10.0, 10.0)).collect();
    // without the stop: every input applied, the states those of the plant's own simulation
    let mut plant = ShippedPlant::new(System::Cartpole, &params, cfg.clone()).unwrap();
    let xs = collect_episode(&mut plant, &params, &seed, &inputs, false, &Cancel::new()).unwrap();
    assert_eq!(xs.len(), 201 * 4);
    let mut sim = Plant::new(System::Cartpole, Some(&params), cfg.clone()).unwrap();
    assert_eq!(sim.simulate(&xs[..4], &inputs).unwrap(), xs);
    // with it: the episode ends at the first state where the cart-pole terminates
    let mut plant = ShippedPlant::new(System::Cartpole, &params, cfg.clone()).unwrap();
    let stopped = collect_episode(&mut plant, &params, &seed, &inputs, true, &Cancel::new()).unwrap();
    let end = (1..=200).find(|&k| sim.terminated(&xs[k * 4..(k + 1) * 4])).expect("random pushes topple the pole");
    assert_eq!(stopped, xs[..(end + 1) * 4]);
    // a cancel stops it before the first step
    let cancel = Cancel::new();
    cancel.cancel();
    let mut plant = ShippedPlant::new(System::Cartpole, &params, cfg).unwrap();
    assert!(matches!(collect_episode(&mut plant, &params, &seed, &inputs, false, &cancel), Err(MakoError::Interrupted)));
}
