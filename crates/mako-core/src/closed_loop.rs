//! One closed loop for any plant and any controller: plant → policy → plant.
//!
//! - [`Plant`]: a plant the loop drives (the shipped Rust plants, a user's plant written in
//!   Python through the bindings, a scenario wrapping either).
//! - [`Policy`]: a controller (the MAKO controller for every law and frozen, the
//!   DeSKO-style model under the same controller, a Python policy through the bindings).
//! - [`run_episode`]: one episode; [`run_batch`]: many jobs (one job = one parameter setting:
//!   a fresh plant and policy, its episodes in order, the policy's state carried over).
//! - [`collect_episode`]: one episode of a plant under given inputs, the data collection of
//!   a plant the crate does not ship (the same loop as the shipped plants' data).
//!
//! Seeds are derived in one place ([`EpisodeSeed`]), so results do not depend on the
//! thread count or the schedule. A step error inside one episode marks that episode
//! `diverged` (with the error's text) and the batch goes on; a cancelled batch (Ctrl-C,
//! [`Cancel`]) stops at the next control step of every worker and keeps the episodes that
//! finished. Jobs run in parallel with rayon when the plant and policy allow it (the
//! bindings run jobs with Python parts on the calling thread).

use std::sync::Arc;
use std::time::Instant;

use rayon::prelude::*;

use crate::control::{Controller, ControllerConfig, StepReport};
use crate::dataset;
use crate::error::{check_vec, Cancel, MakoError, Result};
use crate::model::KoopmanModel;
use crate::plant::{self, PlantConfig, System};
use crate::rng::Rng;
use crate::scenario::Scenarios;

/// The seed streams of an evaluation: episode e's initial state (index e, shared by every
/// method and setting) and the plant noise of setting s (index s; episode e of the setting
/// then uses that seed + e).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SeedStream {
    InitialState = 1,
    PlantNoise = 2,
    /// The measurement noise of a scenario (setting s, episode e: index s·2³² + e).
    Measurement = 3,
}

/// A seed of `stream` for `index`, from the evaluation seed (independent streams).
pub fn derive_seed(seed: u64, stream: SeedStream, index: u64) -> u64 {
    crate::rng::Rng::derive(seed ^ ((stream as u64) << 56), index).next_u64()
}

/// Where one episode's randomness comes from: the evaluation's seed, the setting's index
/// and the episode's index. Every plant derives its streams from these three numbers, and
/// only here (the Python plant adapter derives numpy generators from the same fields).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EpisodeSeed {
    pub eval_seed: u64,
    pub setting: u64,
    pub episode: u64,
}

impl EpisodeSeed {
    /// The process-noise seed of a Rust plant.
    pub fn plant_noise(&self) -> u64 {
        derive_seed(self.eval_seed, SeedStream::PlantNoise, self.setting).wrapping_add(self.episode)
    }

    /// The initial-state seed of a Rust plant (the same for every setting).
    pub fn initial_state(&self) -> u64 {
        derive_seed(self.eval_seed, SeedStream::InitialState, self.episode)
    }

    /// The seed of a scenario's measurement noise (the same for every method).
    pub fn measurement(&self) -> u64 {
        derive_seed(self.eval_seed, SeedStream::Measurement, (self.setting << 32).wrapping_add(self.episode))
    }
}

/// A plant the closed loop drives, one control step per call.
pub trait Plant {
    fn n(&self) -> usize;
    fn m(&self) -> usize;
    /// Draw the initial state of an episode at parameters `theta`.
    fn initial_state(&mut self, theta: &[f64], seed: &EpisodeSeed, out: &mut [f64]) -> Result<()>;
    /// Restart the plant's noise for an episode.
    fn begin_episode(&mut self, seed: &EpisodeSeed) -> Result<()>;
    /// x_{k+1} into `out` from x_k, the applied input u_k and the parameters in force.
    fn step(&mut self, x: &[f64], u: &[f64], theta: &[f64], out: &mut [f64]) -> Result<()>;
    /// The episode ends at the reached state `x` (the cartpole leaving its bounds).
    fn terminated(&mut self, x: &[f64]) -> Result<bool>;
    /// The stage cost of reaching `x` under `u`; `terminating` marks an early end.
    fn stage_cost(&mut self, x: &[f64], u: &[f64], terminating: bool) -> Result<f64>;
}

/// A controller: reset at the start of each episode, then one input per measured state.
pub trait Policy {
    /// Start an episode (the MAKO controller keeps its operators unless configured not to).
    fn reset(&mut self) -> Result<()>;
    /// Start an episode from scratch (the `cold_start` scenario: the MAKO controller's
    /// operators back to the means). Default: `reset`.
    fn reset_cold(&mut self) -> Result<()> {
        self.reset()
    }
    /// The input for the measured state `x`, into `u`; the step's report if the policy
    /// makes one (MPC problem used, solver, adaptation, timings).
    fn step(&mut self, x: &[f64], u: &mut [f64]) -> Result<Option<StepReport>>;
    /// After a step: the error of the policy's state estimate against the true state `x`
    /// (root mean square over the states, normalized units), if the policy estimates.
    fn estimation_error(&self, _x: &[f64]) -> Option<f64> {
        None
    }
}

impl Policy for Controller {
    fn reset(&mut self) -> Result<()> {
        Controller::reset(self, false);
        Ok(())
    }

    fn reset_cold(&mut self) -> Result<()> {
        Controller::reset(self, true);
        Ok(())
    }

    fn step(&mut self, x: &[f64], u: &mut [f64]) -> Result<Option<StepReport>> {
        Controller::step(self, x, u).map(Some)
    }

    fn estimation_error(&self, x: &[f64]) -> Option<f64> {
        Controller::estimation_error(self, x)
    }
}

/// A shipped plant ([`plant::Plant`]) in the loop, with the evaluation's seed streams.
pub struct ShippedPlant {
    inner: plant::Plant,
}

impl ShippedPlant {
    /// The plant at the setting `params` (validated; the noise switch and options in
    /// `config`).
    pub fn new(system: System, params: &[f64], config: PlantConfig) -> Result<Self> {
        Ok(ShippedPlant { inner: plant::Plant::new(system, Some(params), config)? })
    }
}

impl Plant for ShippedPlant {
    fn n(&self) -> usize {
        self.inner.n()
    }
    fn m(&self) -> usize {
        self.inner.m()
    }
    fn initial_state(&mut self, _theta: &[f64], seed: &EpisodeSeed, out: &mut [f64]) -> Result<()> {
        self.inner.system().sample_initial_state(&mut Rng::new(seed.initial_state()), out);
        Ok(())
    }
    fn begin_episode(&mut self, seed: &EpisodeSeed) -> Result<()> {
        self.inner.reseed(seed.plant_noise());
        Ok(())
    }
    fn step(&mut self, x: &[f64], u: &[f64], theta: &[f64], out: &mut [f64]) -> Result<()> {
        if theta != self.inner.params() {
            self.inner.set_params(theta)?; // a scenario changed the parameters (validated)
        }
        self.inner.step_into(x, u, out);
        Ok(())
    }
    fn terminated(&mut self, x: &[f64]) -> Result<bool> {
        Ok(self.inner.terminated(x))
    }
    fn stage_cost(&mut self, x: &[f64], _u: &[f64], terminating: bool) -> Result<f64> {
        Ok(self.inner.stage_cost(x, terminating))
    }
}

#[derive(Clone, Debug, Default)]
pub struct Episode {
    /// (T+1, n) states, T ≤ steps (shorter when terminated or diverged).
    pub states: Vec<f64>,
    /// (T, m) applied inputs (as the policy returned them; the plant clips to its box).
    pub inputs: Vec<f64>,
    /// (T,) stage costs of the reached states.
    pub costs: Vec<f64>,
    /// One per step when the policy reports (the MAKO controller), else empty.
    pub reports: Vec<StepReport>,
    /// (T,) wall time of each policy step, s (measured by the loop for every policy).
    pub step_times: Vec<f64>,
    /// (T,) the policy's estimation error at each step (`Policy::estimation_error`), empty
    /// when it does not estimate.
    pub estimation_errors: Vec<f64>,
    /// (T, p) the parameters the plant saw at each step (the setting's, or a scenario's).
    pub params: Vec<f64>,
    pub terminated: bool,
    /// The plant state became non-finite, or a step failed (`error` says why); the episode
    /// stops there.
    pub diverged: bool,
    /// The error that ended the episode, if one did.
    pub error: Option<String>,
    pub total_cost: f64,
}

impl Episode {
    pub fn steps(&self) -> usize {
        self.costs.len()
    }
}

/// Errors that end a whole batch instead of one episode: a cancel, or an error the
/// bindings raise as it is (a Python callback's exception is stashed and this returned).
fn aborts_batch(e: &MakoError) -> bool {
    matches!(e, MakoError::Interrupted)
}

/// One episode from `x0` for at most `steps` steps at parameters `theta`, checking
/// `cancel` before every step. The plant's noise and the policy are not reset here (see
/// [`run_batch`]).
pub fn run_episode(
    plant: &mut dyn Plant,
    policy: &mut dyn Policy,
    theta: &[f64],
    x0: &[f64],
    steps: usize,
    cancel: &Cancel,
) -> Result<Episode> {
    run_episode_in(plant, policy, theta, x0, steps, &Scenarios::default(), 0, cancel)
}

/// [`run_episode`] under `scenario` (parameter schedules, input offsets, measurement noise
/// drawn from `measurement_seed`); without scenarios the arithmetic is exactly that of the
/// plain loop.
#[allow(clippy::too_many_arguments)]
pub fn run_episode_in(
    plant: &mut dyn Plant,
    policy: &mut dyn Policy,
    theta: &[f64],
    x0: &[f64],
    steps: usize,
    scenario: &Scenarios,
    measurement_seed: u64,
    cancel: &Cancel,
) -> Result<Episode> {
    let (n, m, p) = (plant.n(), plant.m(), theta.len());
    check_vec("x0", x0, n)?;
    let mut ep = Episode {
        states: Vec::with_capacity((steps + 1) * n),
        inputs: Vec::with_capacity(steps * m),
        costs: Vec::with_capacity(steps),
        reports: Vec::with_capacity(steps),
        step_times: Vec::with_capacity(steps),
        estimation_errors: Vec::with_capacity(steps),
        params: Vec::with_capacity(steps * p),
        ..Default::default()
    };
    ep.states.extend_from_slice(x0);
    let mut x = x0.to_vec();
    let mut xn = vec![0.0; n];
    let mut u = vec![0.0; m];
    let plain = scenario.is_empty();
    let (mut th, mut ua, mut xm) = (theta.to_vec(), vec![0.0; m], vec![0.0; n]);
    let mut rng = Rng::new(measurement_seed);
    for k in 0..steps {
        cancel.check()?;
        if !plain {
            scenario.theta(k, steps, theta, &mut th);
        }
        // `None`: the plant state became non-finite.
        let step = (|| -> Result<Option<(Option<StepReport>, f64, bool, f64, Option<f64>)>> {
            let t0 = Instant::now();
            let rep = if plain || !scenario.has_noise() {
                policy.step(&x, &mut u)?
            } else {
                scenario.measure(&x, &mut rng, &mut xm);
                policy.step(&xm, &mut u)?
            };
            let dt = rep.map(|r| r.t_total).unwrap_or_else(|| t0.elapsed().as_secs_f64());
            let est = policy.estimation_error(&x);
            if plain {
                plant.step(&x, &u, &th, &mut xn)?;
            } else {
                scenario.input(k, steps, &u, &mut ua);
                plant.step(&x, &ua, &th, &mut xn)?;
            }
            if xn.iter().any(|v| !v.is_finite()) {
                return Ok(None);
            }
            let term = plant.terminated(&xn)?;
            let c = plant.stage_cost(&xn, if plain { &u } else { &ua }, term)?;
            Ok(Some((rep, dt, term, c, est)))
        })();
        let (rep, dt, term, c, est) = match step {
            Ok(Some(s)) => s,
            Ok(None) => {
                ep.diverged = true;
                break;
            }
            Err(e) if aborts_batch(&e) => return Err(e),
            Err(e) => {
                ep.diverged = true;
                ep.error = Some(e.to_string());
                break;
            }
        };
        ep.inputs.extend_from_slice(if plain { &u } else { &ua });
        ep.states.extend_from_slice(&xn);
        ep.params.extend_from_slice(&th);
        ep.costs.push(c);
        if let Some(r) = rep {
            ep.reports.push(r);
        }
        ep.step_times.push(dt);
        if let Some(e) = est {
            ep.estimation_errors.push(e);
        }
        ep.total_cost += c;
        std::mem::swap(&mut x, &mut xn);
        if term {
            ep.terminated = true;
            break;
        }
    }
    Ok(ep)
}

/// One episode of data collection from `plant` at `theta` (SPEC §2 for a plant the crate
/// does not ship: a user's simulator through the bindings): the initial state from the
/// plant, then the inputs `inputs` ((T, m) row-major) in order, until they run out or, with
/// `stop`, the plant ends the episode at a reached state ([`Plant::terminated`]). The loop
/// is the shipped plants' ([`crate::dataset::episode`]). Returns the states, (T'+1, n)
/// row-major with T' ≤ T. An error of the plant ends it and is returned; `cancel` is
/// checked before every step.
pub fn collect_episode(
    plant: &mut dyn Plant,
    theta: &[f64],
    seed: &EpisodeSeed,
    inputs: &[f64],
    stop: bool,
    cancel: &Cancel,
) -> Result<Vec<f64>> {
    let (n, m) = (plant.n(), plant.m());
    if m == 0 || inputs.len() % m != 0 {
        return Err(MakoError::Shape { what: "inputs".into(), expected: format!("(T, {m})"), got: format!("{} values", inputs.len()) });
    }
    let steps = inputs.len() / m;
    let mut x0 = vec![0.0; n];
    plant.initial_state(theta, seed, &mut x0)?;
    plant.begin_episode(seed)?;
    let mut xs = Vec::with_capacity((steps + 1) * n);
    let mut us = Vec::with_capacity(steps * m);
    let input = |k: usize, u: &mut [f64]| {
        u.copy_from_slice(&inputs[k * m..(k + 1) * m]);
        Ok(())
    };
    let step = |_k: usize, x: &[f64], u: &[f64], xn: &mut [f64]| {
        cancel.check()?;
        plant.step(x, u, theta, xn)?;
        if stop {
            plant.terminated(xn)
        } else {
            Ok(false)
        }
    };
    dataset::episode(&x0, m, steps, input, step, &mut xs, &mut us)?;
    Ok(xs)
}

/// One parameter setting: a fresh plant and policy, `episodes` episodes in order.
#[derive(Clone, Debug)]
pub struct Job {
    pub params: Vec<f64>,
    /// Initial states, one per episode, row-major (E, n); `None` draws them from the
    /// plant ([`Plant::initial_state`]).
    pub x0s: Option<Vec<f64>>,
    pub episodes: usize,
    pub steps: usize,
    /// The setting's index in the evaluation (its seed streams, [`EpisodeSeed`]).
    pub setting: u64,
    /// What changes while its episodes run (none: the plain loop).
    pub scenario: Scenarios,
}

/// What a batch returns: per job, the episodes that finished (all of them unless the
/// batch was cancelled).
#[derive(Clone, Debug, Default)]
pub struct BatchOutcome {
    pub episodes: Vec<Vec<Episode>>,
    pub cancelled: bool,
}

/// A plant and a policy for one job.
pub type Parts<'a> = (Box<dyn Plant + 'a>, Box<dyn Policy + 'a>);

fn run_job<'a>(job: &Job, eval_seed: u64, make: &dyn Fn(&Job) -> Result<Parts<'a>>, cancel: &Cancel) -> Result<(Vec<Episode>, bool)> {
    let (mut plant, mut policy) = make(job)?;
    let n = plant.n();
    job.scenario.check(job.params.len(), n, plant.m())?;
    if let Some(x0s) = &job.x0s {
        if x0s.len() != job.episodes * n {
            return Err(MakoError::Shape {
                what: "x0s".into(),
                expected: format!("({}, {n})", job.episodes),
                got: format!("{} values", x0s.len()),
            });
        }
    }
    let mut out = Vec::with_capacity(job.episodes);
    let mut x0 = vec![0.0; n];
    for e in 0..job.episodes {
        let seed = EpisodeSeed { eval_seed, setting: job.setting, episode: e as u64 };
        let run = (|| -> Result<Episode> {
            match &job.x0s {
                Some(x0s) => x0.copy_from_slice(&x0s[e * n..(e + 1) * n]),
                None => plant.initial_state(&job.params, &seed, &mut x0)?,
            }
            plant.begin_episode(&seed)?;
            if job.scenario.cold_start() {
                policy.reset_cold()?;
            } else {
                policy.reset()?;
            }
            run_episode_in(&mut *plant, &mut *policy, &job.params, &x0, job.steps, &job.scenario, seed.measurement(), cancel)
        })();
        match run {
            Ok(ep) => out.push(ep),
            Err(MakoError::Interrupted) => return Ok((out, true)),
            Err(e) => return Err(e),
        }
    }
    Ok((out, false))
}

/// Run `jobs` in parallel (rayon, the current pool); `make` builds each job's plant and
/// policy. Results in job order.
pub fn run_batch<'a>(
    jobs: &[Job],
    eval_seed: u64,
    make: &(dyn Fn(&Job) -> Result<Parts<'a>> + Sync),
    cancel: &Cancel,
) -> Result<BatchOutcome> {
    collect(jobs.len(), jobs.par_iter().map(|j| run_job(j, eval_seed, make, cancel)).collect())
}

/// [`run_batch`] in order on this thread, for plants and policies that must stay on it
/// (Python ones); it stops at the first job that was cancelled or failed.
pub fn run_batch_local<'a>(
    jobs: &[Job],
    eval_seed: u64,
    make: &dyn Fn(&Job) -> Result<Parts<'a>>,
    cancel: &Cancel,
) -> Result<BatchOutcome> {
    let mut results = Vec::with_capacity(jobs.len());
    for j in jobs {
        let r = run_job(j, eval_seed, make, cancel);
        let stop = matches!(r, Ok((_, true)) | Err(_));
        results.push(r);
        if stop {
            break;
        }
    }
    collect(jobs.len(), results)
}

fn collect(jobs: usize, results: Vec<Result<(Vec<Episode>, bool)>>) -> Result<BatchOutcome> {
    let mut outcome = BatchOutcome { episodes: Vec::with_capacity(jobs), cancelled: false };
    for r in results {
        let (eps, cancelled) = r?;
        outcome.cancelled |= cancelled;
        outcome.episodes.push(eps);
    }
    outcome.episodes.resize_with(jobs, Vec::new);
    Ok(outcome)
}

/// The MAKO controller (any law, or frozen; also the DeSKO-style model) on a shipped
/// plant: a convenience over [`run_batch`] for Rust callers and tests.
pub fn run_shipped(
    model: &Arc<KoopmanModel>,
    system: System,
    cfg: &ControllerConfig,
    plant: &PlantConfig,
    jobs: &[Job],
    eval_seed: u64,
    cancel: &Cancel,
) -> Result<BatchOutcome> {
    let spec = system.control_spec();
    let make = |job: &Job| -> Result<Parts<'static>> {
        let p = ShippedPlant::new(system, &job.params, plant.clone())?;
        let c = Controller::new(model.clone(), spec.clone(), cfg.clone())?;
        Ok((Box::new(p), Box::new(c)))
    };
    run_batch(jobs, eval_seed, &make, cancel)
}
