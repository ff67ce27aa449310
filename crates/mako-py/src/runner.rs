//! The one closed loop (`mako_core::closed_loop`) from Python: a shipped plant or a Python
//! plant, the MAKO controller or a Python policy, in any combination, with one episode
//! record format.
//!
//! - All-Rust batches run on a helper thread with the GIL released (rayon over the jobs).
//! - Batches with a Python part run on the calling thread with the GIL held, checking for
//!   Ctrl-C at every step; its cancel token still stops them from another thread.
//! - An exception raised by a Python callback ends the batch and is raised as it is (a
//!   bug in user code is not an episode that diverged).

use std::cell::RefCell;

use numpy::{PyArray1, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::control::{report_dict_into, PyController, PyControllerConfig};
use crate::convert::{mat, out1, out2, vec1};
use crate::errors::{PyMakoError, ShapeError};
use crate::interrupt::{interruptible_with, PyCancelToken};
use crate::model::PyKoopmanModel;
use mako_core::closed_loop::{run_batch, run_batch_local, BatchOutcome, Episode, EpisodeSeed, Job, Parts, Plant, Policy, ShippedPlant};
use mako_core::control::{Controller, StepReport};
use mako_core::scenario::Scenarios;
use mako_core::{Cancel, MakoError, PlantConfig, System};

/// The first Python error of a batch: the adapters stash it and end the batch.
type Stash = RefCell<Option<PyErr>>;

fn stash_err(stash: &Stash, e: PyErr) -> MakoError {
    let mut s = stash.borrow_mut();
    if s.is_none() {
        *s = Some(e);
    }
    MakoError::Interrupted
}

fn shape_err(stash: &Stash, msg: String) -> MakoError {
    stash_err(stash, ShapeError::new_err(msg))
}

/// A vector returned by Python: a float64 array fast, else through numpy.asarray.
fn read_vec(py: Python<'_>, v: &Bound<'_, PyAny>, out: &mut [f64], what: &str, stash: &Stash) -> mako_core::Result<()> {
    if let Ok(a) = v.extract::<PyReadonlyArray1<'_, f64>>() {
        let a = a.as_array();
        if a.len() != out.len() {
            return Err(shape_err(stash, format!("{what} returned shape ({},), expected ({},)", a.len(), out.len())));
        }
        out.iter_mut().zip(a.iter()).for_each(|(o, x)| *o = *x);
        return Ok(());
    }
    if out.len() == 1 {
        if let Ok(x) = v.extract::<f64>() {
            out[0] = x;
            return Ok(());
        }
    }
    let arr = (|| -> PyResult<Vec<f64>> {
        let np = py.import("numpy")?;
        // not numbers (e.g. ["a", "b"]): the ShapeError collect_dataset gives for the same
        let a = np.call_method1("asarray", (v, "float64")).map_err(|e| {
            let kind = v.get_type().name().map(|n| n.to_string()).unwrap_or_default();
            ShapeError::new_err(format!("{what} returned {kind}, not a numeric array ({})", e.value(py)))
        })?;
        let shape: Vec<usize> = a.getattr("shape")?.extract()?;
        if shape.len() > 1 && shape.iter().filter(|&&d| d != 1).count() > 1 {
            return Err(ShapeError::new_err(format!("{what} returned shape {shape:?}, expected ({},)", out.len())));
        }
        a.call_method0("ravel")?.extract()
    })()
    .map_err(|e| stash_err(stash, e))?;
    if arr.len() != out.len() {
        return Err(shape_err(stash, format!("{what} returned {} values, expected ({},)", arr.len(), out.len())));
    }
    out.copy_from_slice(&arr);
    Ok(())
}

fn check_signals(py: Python<'_>, stash: &Stash) -> mako_core::Result<()> {
    py.check_signals().map_err(|e| stash_err(stash, e))
}

/// A plant written in Python: an object with `n`, `m` and the methods `step(x, u, theta,
/// rng)`, `reset(theta, rng)`, `done(x)` and `cost(x, u)` (mako_rs.System builds it).
/// Episode e of setting s gets `numpy.random.default_rng([seed, s, e, 1])` as its noise
/// generator and `default_rng([seed, e])` for its initial state.
struct PyPlant<'py, 's> {
    py: Python<'py>,
    obj: Bound<'py, PyAny>,
    default_rng: Bound<'py, PyAny>,
    rng: Option<Bound<'py, PyAny>>,
    n: usize,
    m: usize,
    k: usize,
    stash: &'s Stash,
}

impl<'py, 's> PyPlant<'py, 's> {
    fn new(obj: Bound<'py, PyAny>, stash: &'s Stash) -> PyResult<Self> {
        let py = obj.py();
        let (n, m) = (obj.getattr("n")?.extract()?, obj.getattr("m")?.extract()?);
        let default_rng = py.import("numpy.random")?.getattr("default_rng")?;
        Ok(PyPlant { py, obj, default_rng, rng: None, n, m, k: 0, stash })
    }

    fn array(&self, v: &[f64]) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(self.py, v)
    }

    fn call(&self, name: &str, args: impl pyo3::call::PyCallArgs<'py>) -> mako_core::Result<Bound<'py, PyAny>> {
        self.obj.call_method1(name, args).map_err(|e| stash_err(self.stash, e))
    }
}

impl Plant for PyPlant<'_, '_> {
    fn n(&self) -> usize {
        self.n
    }
    fn m(&self) -> usize {
        self.m
    }
    fn initial_state(&mut self, theta: &[f64], seed: &EpisodeSeed, out: &mut [f64]) -> mako_core::Result<()> {
        let rng = self.default_rng.call1((vec![seed.eval_seed, seed.episode],)).map_err(|e| stash_err(self.stash, e))?;
        let x0 = self.call("reset", (self.array(theta), rng))?;
        read_vec(self.py, &x0, out, "reset(theta, rng)", self.stash)?;
        if let Some(i) = out.iter().position(|v| !v.is_finite()) {
            return Err(shape_err(self.stash, format!("reset(theta, rng) returned a non-finite state (component {i})")));
        }
        Ok(())
    }
    fn begin_episode(&mut self, seed: &EpisodeSeed) -> mako_core::Result<()> {
        let rng = self.default_rng.call1((vec![seed.eval_seed, seed.setting, seed.episode, 1],));
        self.rng = Some(rng.map_err(|e| stash_err(self.stash, e))?);
        self.k = 0;
        Ok(())
    }
    fn step(&mut self, x: &[f64], u: &[f64], theta: &[f64], out: &mut [f64]) -> mako_core::Result<()> {
        check_signals(self.py, self.stash)?;
        let rng = self.rng.clone().expect("begin_episode runs before the first step");
        let xn = self.call("step", (self.array(x), self.array(u), self.array(theta), rng))?;
        let what = format!("step(x, u, theta, rng) at step {}", self.k);
        self.k += 1;
        read_vec(self.py, &xn, out, &what, self.stash)
    }
    fn terminated(&mut self, x: &[f64]) -> mako_core::Result<bool> {
        self.call("done", (self.array(x),))?.is_truthy().map_err(|e| stash_err(self.stash, e))
    }
    fn stage_cost(&mut self, x: &[f64], u: &[f64], _terminating: bool) -> mako_core::Result<f64> {
        let c: f64 = self.call("cost", (self.array(x), self.array(u)))?.extract().map_err(|e| stash_err(self.stash, e))?;
        if !c.is_finite() {
            return Err(shape_err(
                self.stash,
                format!("cost(x, u) returned {c} at step {}: a stage cost must be a finite number", self.k - 1),
            ));
        }
        Ok(c)
    }
}

/// A policy written in Python: `factory(theta)` gives, per setting, an object with
/// `step(x) -> u` and optionally `reset()`.
struct PyPolicy<'py, 's> {
    py: Python<'py>,
    obj: Bound<'py, PyAny>,
    has_reset: bool,
    stash: &'s Stash,
}

impl Policy for PyPolicy<'_, '_> {
    fn reset(&mut self) -> mako_core::Result<()> {
        if self.has_reset {
            self.obj.call_method0("reset").map_err(|e| stash_err(self.stash, e))?;
        }
        Ok(())
    }
    fn step(&mut self, x: &[f64], u: &mut [f64]) -> mako_core::Result<Option<StepReport>> {
        check_signals(self.py, self.stash)?;
        let r = self.obj.call_method1("step", (PyArray1::from_slice(self.py, x),)).map_err(|e| stash_err(self.stash, e))?;
        read_vec(self.py, &r, u, "policy step(x)", self.stash)?;
        // a non-finite input ends the episode as `diverged`, as a non-finite state does
        // (the plant would otherwise clip an inf to its box and record it)
        if let Some(index) = u.iter().position(|v| !v.is_finite()) {
            return Err(MakoError::NonFinite { what: "policy step(x) input".into(), index });
        }
        Ok(None)
    }
}

/// Which controller a batch runs.
enum Ctrl<'py> {
    /// A fresh MAKO controller per job.
    Mako(std::sync::Arc<mako_core::KoopmanModel>, Box<PyControllerConfig>),
    /// An existing `_core.Controller` (its state carries on from call to call).
    Instance(Bound<'py, PyController>),
    Python(Bound<'py, PyAny>),
}

/// An existing controller, borrowed for one job.
struct InstancePolicy<'py>(PyRefMut<'py, PyController>);

impl Policy for InstancePolicy<'_> {
    fn reset(&mut self) -> mako_core::Result<()> {
        self.0.inner.reset(false);
        Ok(())
    }
    fn reset_cold(&mut self) -> mako_core::Result<()> {
        self.0.inner.reset(true);
        Ok(())
    }
    fn step(&mut self, x: &[f64], u: &mut [f64]) -> mako_core::Result<Option<StepReport>> {
        self.0.inner.step(x, u).map(Some)
    }
}

fn episode_dict<'py>(py: Python<'py>, ep: Episode, n: usize, m: usize) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let t = ep.steps();
    d.set_item("states", out2(py, ep.states, t + 1, n)?)?;
    d.set_item("inputs", out2(py, ep.inputs, t, m)?)?;
    d.set_item("costs", out1(py, ep.costs))?;
    d.set_item("terminated", ep.terminated)?;
    d.set_item("diverged", ep.diverged)?;
    d.set_item("error", ep.error)?;
    d.set_item("total_cost", ep.total_cost)?;
    let p = ep.params.len().checked_div(t).unwrap_or(0);
    d.set_item("params", out2(py, ep.params, t, p)?)?;
    if ep.reports.len() == t {
        report_dict_into(py, &d, &ep.reports)?;
    } else {
        // A policy without reports: the same keys, nothing to say about MPC or adaptation.
        let none = vec!["none"; t];
        for key in ["problem", "status", "solver"] {
            d.set_item(key, none.clone())?;
        }
        for key in ["iterations", "clarabel_fallbacks", "hard_certified", "guard_reset", "t_encode", "t_adapt", "t_build", "t_solve"] {
            d.set_item(key, out1(py, vec![0.0; t]))?;
        }
        for key in ["x_err_norm", "g_err_norm", "lambda"] {
            d.set_item(key, out1(py, vec![f64::NAN; t]))?;
        }
    }
    d.set_item("t_total", out1(py, ep.step_times))?;
    Ok(d)
}

/// Run closed-loop jobs through the one runner; returns (per job, its episode dicts; whether
/// the batch was cancelled — then the lists hold the episodes that finished).
///
/// `plant`: a shipped plant's name (with `noise`, `masscart`, `theta_threshold_deg`) or a
/// Python plant object (see `PyPlant`). `controller`: `(KoopmanModel, ControllerConfig)` or a
/// Python `factory(theta)` of policies. `jobs`: (params (p,), x0s (E, n) or None, episodes,
/// steps, setting index). `seed`: the evaluation seed (every stream is derived from it, the
/// setting index and the episode index). `scenario`: JSON of a scenario table or a list of
/// them (mako_core::scenario); `scale`: the states' normalization scale it needs for
/// measurement noise.
#[pyfunction(name = "run_batch")]
#[pyo3(signature = (plant, controller, jobs, seed=0, noise=true, masscart=1.4, theta_threshold_deg=20.0, threads=None, cancel=None,
                    scenario=None, scale=None))]
fn run_batch_py<'py>(
    py: Python<'py>,
    plant: Bound<'py, PyAny>,
    controller: Bound<'py, PyAny>,
    jobs: Vec<(PyReadonlyArray1<'py, f64>, Option<PyReadonlyArray2<'py, f64>>, usize, usize, u64)>,
    seed: u64,
    noise: bool,
    masscart: f64,
    theta_threshold_deg: f64,
    threads: Option<usize>,
    cancel: Option<&PyCancelToken>,
    scenario: Option<&str>,
    scale: Option<Vec<f64>>,
) -> PyResult<(Vec<Vec<Bound<'py, PyDict>>>, bool)> {
    let shipped: Option<System> = match plant.extract::<String>() {
        Ok(name) => Some(System::from_name(&name).map_err(PyMakoError::from)?),
        Err(_) => None,
    };
    let ctrl = match controller.extract::<(PyRef<'py, PyKoopmanModel>, PyRef<'py, PyControllerConfig>)>() {
        Ok((model, cfg)) => Ctrl::Mako(model.inner.clone(), Box::new((*cfg).clone())),
        Err(_) if controller.is_instance_of::<PyController>() => Ctrl::Instance(controller.cast::<PyController>()?.clone()),
        Err(_) if controller.is_callable() => Ctrl::Python(controller.clone()),
        Err(_) => {
            return Err(PyMakoError::from(MakoError::InvalidConfig {
                what: "controller".into(),
                reason: "expected (KoopmanModel, ControllerConfig), a Controller or a policy factory(theta)".into(),
            })
            .into())
        }
    };
    let (n, m) = match (&shipped, &ctrl) {
        (Some(s), _) => (s.info().n, s.info().m),
        (None, _) => (plant.getattr("n")?.extract()?, plant.getattr("m")?.extract()?),
    };
    let model = match &ctrl {
        Ctrl::Mako(model, _) => Some(model.clone()),
        Ctrl::Instance(c) => Some(c.borrow().inner.model().clone()),
        Ctrl::Python(_) => None,
    };
    if let Some(model) = model {
        if (model.n, model.m) != (n, m) {
            return Err(PyMakoError::from(MakoError::Shape {
                what: format!("model {}", model.path),
                expected: format!("n={n}, m={m} (the plant's)"),
                got: format!("n={}, m={}", model.n, model.m),
            })
            .into());
        }
    }
    let mut scenarios = match scenario {
        Some(text) => {
            let v: serde_json::Value = serde_json::from_str(text)
                .map_err(|e| PyMakoError::from(MakoError::InvalidConfig { what: "scenario".into(), reason: e.to_string() }))?;
            Scenarios::from_json(&v).map_err(PyMakoError::from)?
        }
        None => Scenarios::default(),
    };
    scenarios.scale = scale.unwrap_or_default();
    let mut parsed = Vec::with_capacity(jobs.len());
    for (p, x0s, episodes, steps, setting) in &jobs {
        let x0s = x0s.as_ref().map(|a| mat(a, "x0s", *episodes, n)).transpose()?;
        parsed.push(Job { params: vec1(p), x0s, episodes: *episodes, steps: *steps, setting: *setting, scenario: scenarios.clone() });
    }
    let plant_cfg = PlantConfig { noise, seed: 0, masscart, theta_threshold_deg, ..PlantConfig::default() };
    let outcome: BatchOutcome = match (shipped, &ctrl) {
        (Some(system), Ctrl::Mako(model, cfg)) => {
            // All Rust: a helper thread, the GIL released, jobs in parallel.
            let (spec, inner) = (cfg.spec.clone(), cfg.inner.clone());
            let make = |job: &Job| -> mako_core::Result<Parts<'static>> {
                let p = ShippedPlant::new(system, &job.params, plant_cfg.clone())?;
                let c = Controller::new(model.clone(), spec.clone(), inner.clone())?;
                Ok((Box::new(p), Box::new(c)))
            };
            let work = |cancel: &Cancel| run_batch(&parsed, seed, &make, cancel);
            match threads {
                Some(t) => {
                    let pool = rayon::ThreadPoolBuilder::new()
                        .num_threads(t.max(1))
                        .build()
                        .map_err(|e| PyMakoError::from(MakoError::InvalidConfig { what: "threads".into(), reason: e.to_string() }))?;
                    interruptible_with(py, cancel, |c| pool.install(|| work(c)))?
                }
                None => interruptible_with(py, cancel, work)?,
            }
        }
        (shipped, ctrl) => {
            // A Python part: this thread, the GIL held.
            let stash: Stash = RefCell::new(None);
            let token = cancel.cloned().unwrap_or_default();
            let make = |job: &Job| -> mako_core::Result<Parts<'_>> {
                let p: Box<dyn Plant + '_> = match shipped {
                    Some(system) => Box::new(ShippedPlant::new(system, &job.params, plant_cfg.clone())?),
                    None => Box::new(PyPlant::new(plant.clone(), &stash).map_err(|e| stash_err(&stash, e))?),
                };
                let c: Box<dyn Policy + '_> = match ctrl {
                    Ctrl::Mako(model, cfg) => Box::new(Controller::new(model.clone(), cfg.spec.clone(), cfg.inner.clone())?),
                    Ctrl::Instance(c) => Box::new(InstancePolicy(c.try_borrow_mut().map_err(|e| stash_err(&stash, e.into()))?)),
                    Ctrl::Python(factory) => {
                        let obj = factory.call1((out1(py, job.params.clone()),)).map_err(|e| stash_err(&stash, e))?;
                        let has_reset = obj.hasattr("reset").map_err(|e| stash_err(&stash, e))?;
                        if !obj.hasattr("step").map_err(|e| stash_err(&stash, e))? {
                            return Err(stash_err(
                                &stash,
                                PyErr::from(PyMakoError::from(MakoError::InvalidConfig {
                                    what: "policy".into(),
                                    reason: format!(
                                        "factory(theta) returned {}, which has no step(x) method",
                                        obj.repr().map(|r| r.to_string()).unwrap_or_default()
                                    ),
                                })),
                            ));
                        }
                        Box::new(PyPolicy { py, obj, has_reset, stash: &stash })
                    }
                };
                Ok((p, c))
            };
            let out = run_batch_local(&parsed, seed, &make, &token.inner);
            if let Some(e) = stash.borrow_mut().take() {
                if !e.is_instance_of::<pyo3::exceptions::PyKeyboardInterrupt>(py) {
                    return Err(e);
                }
                token.inner.cancel(); // Ctrl-C: the batch stopped; keep what finished
            }
            out.map_err(PyMakoError::from)?
        }
    };
    let cancelled = outcome.cancelled;
    let eps =
        outcome.episodes.into_iter().map(|eps| eps.into_iter().map(|ep| episode_dict(py, ep, n, m)).collect()).collect::<PyResult<_>>()?;
    Ok((eps, cancelled))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(run_batch_py, m)?)
}
