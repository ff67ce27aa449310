//! Closed-loop episodes: plant → controller → plant, with the cartpole's early termination
//! (a terminating step costs 100 and ends the episode). Episodes of one parameter setting
//! share one controller (operators carry over unless configured otherwise) and run in
//! order; settings run in parallel with rayon. Every run is seeded by its job, so results
//! do not depend on the thread count.

use std::sync::Arc;

use rayon::prelude::*;

use crate::control::{Controller, ControllerConfig, StepReport};
use crate::error::{check_vec, Cancel, MakoError, Result};
use crate::model::KoopmanModel;
use crate::plant::{Plant, PlantConfig, System};

/// The seeds of an evaluation, derived in one place from its seed: episode e's initial
/// state (`SeedStream::InitialState`, index e, shared by every method and setting) and the
/// plant noise of setting s (`SeedStream::PlantNoise`, index s; episode e of the setting
/// then uses that seed + e).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SeedStream {
    InitialState = 1,
    PlantNoise = 2,
}

/// A seed of `stream` for `index`, from the evaluation seed (independent streams).
pub fn derive_seed(seed: u64, stream: SeedStream, index: u64) -> u64 {
    crate::rng::Rng::derive(seed ^ ((stream as u64) << 56), index).next_u64()
}

/// One parameter setting: its episodes' initial states, run with one controller.
#[derive(Clone, Debug)]
pub struct Job {
    pub params: Vec<f64>,
    /// Initial states, one per episode, row-major (E, n).
    pub x0s: Vec<f64>,
    pub steps: usize,
    /// Seed of the plant's process noise (episode e uses seed + e).
    pub seed: u64,
    pub plant: PlantConfig,
}

#[derive(Clone, Debug, Default)]
pub struct Episode {
    /// (T+1, n) states, T ≤ steps (shorter when terminated or diverged).
    pub states: Vec<f64>,
    /// (T, m) applied inputs (physical).
    pub inputs: Vec<f64>,
    /// (T,) stage costs of the reached states.
    pub costs: Vec<f64>,
    pub reports: Vec<StepReport>,
    pub terminated: bool,
    /// The plant state became non-finite (the episode stops there).
    pub diverged: bool,
    pub total_cost: f64,
}

impl Episode {
    pub fn steps(&self) -> usize {
        self.costs.len()
    }
}

/// Run one episode from `x0` for at most `steps` steps.
pub fn run_episode(plant: &mut Plant, ctrl: &mut Controller, x0: &[f64], steps: usize) -> Result<Episode> {
    run_episode_cancellable(plant, ctrl, x0, steps, &Cancel::new())
}

/// `run_episode`, checking `cancel` before every step.
pub fn run_episode_cancellable(plant: &mut Plant, ctrl: &mut Controller, x0: &[f64], steps: usize, cancel: &Cancel) -> Result<Episode> {
    let (n, m) = (plant.n(), plant.m());
    check_vec("x0", x0, n)?;
    let mut ep = Episode {
        states: Vec::with_capacity((steps + 1) * n),
        inputs: Vec::with_capacity(steps * m),
        costs: Vec::with_capacity(steps),
        reports: Vec::with_capacity(steps),
        ..Default::default()
    };
    ep.states.extend_from_slice(x0);
    let mut x = x0.to_vec();
    let mut xn = vec![0.0; n];
    let mut u = vec![0.0; m];
    for _ in 0..steps {
        cancel.check()?;
        let rep = ctrl.step(&x, &mut u)?;
        plant.step_into(&x, &u, &mut xn);
        if xn.iter().any(|v| !v.is_finite()) {
            ep.diverged = true;
            break;
        }
        let term = plant.terminated(&xn);
        let c = plant.stage_cost(&xn, term);
        ep.inputs.extend_from_slice(&u);
        ep.states.extend_from_slice(&xn);
        ep.costs.push(c);
        ep.reports.push(rep);
        ep.total_cost += c;
        std::mem::swap(&mut x, &mut xn);
        if term {
            ep.terminated = true;
            break;
        }
    }
    Ok(ep)
}

/// Run one job: a fresh controller, its episodes in order.
pub fn run_job(model: &Arc<KoopmanModel>, system: System, cfg: &ControllerConfig, job: &Job) -> Result<Vec<Episode>> {
    run_job_cancellable(model, system, cfg, job, &Cancel::new())
}

/// `run_job` with a cancellation token.
pub fn run_job_cancellable(
    model: &Arc<KoopmanModel>,
    system: System,
    cfg: &ControllerConfig,
    job: &Job,
    cancel: &Cancel,
) -> Result<Vec<Episode>> {
    let n = system.info().n;
    if job.x0s.is_empty() || job.x0s.len() % n != 0 {
        return Err(MakoError::Shape { what: "x0s".into(), expected: format!("(E, {n})"), got: format!("{} values", job.x0s.len()) });
    }
    let mut plant = Plant::new(system, Some(&job.params), job.plant.clone())?;
    let mut ctrl = Controller::new(model.clone(), system.control_spec(), cfg.clone())?;
    job.x0s
        .chunks(n)
        .enumerate()
        .map(|(e, x0)| {
            plant.reseed(job.seed.wrapping_add(e as u64));
            ctrl.reset(false);
            run_episode_cancellable(&mut plant, &mut ctrl, x0, job.steps, cancel)
        })
        .collect()
}

/// Run many jobs in parallel (rayon); results in job order.
pub fn run_jobs(model: &Arc<KoopmanModel>, system: System, cfg: &ControllerConfig, jobs: &[Job]) -> Result<Vec<Vec<Episode>>> {
    run_jobs_cancellable(model, system, cfg, jobs, &Cancel::new())
}

/// `run_jobs` with a cancellation token (checked before every control step).
pub fn run_jobs_cancellable(
    model: &Arc<KoopmanModel>,
    system: System,
    cfg: &ControllerConfig,
    jobs: &[Job],
    cancel: &Cancel,
) -> Result<Vec<Vec<Episode>>> {
    jobs.par_iter().map(|j| run_job_cancellable(model, system, cfg, j, cancel)).collect()
}
