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
use crate::errors::PyMakoError;
use crate::interrupt::{interruptible_with, PyCancelToken};
use crate::model::PyKoopmanModel;
use crate::python_plant::{check_signals, read_vec, stash_err, PythonPlant, Stash};
use mako_core::closed_loop::{run_batch, run_batch_local, BatchOutcome, Episode, Job, Parts, Plant, Policy, ShippedPlant};
use mako_core::control::{Controller, StepReport};
use mako_core::scenario::Scenarios;
use mako_core::{Cancel, MakoError, PlantConfig, System};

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
    fn estimation_error(&self, x: &[f64]) -> Option<f64> {
        self.0.inner.estimation_error(x)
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
        for key in [
            "iterations",
            "clarabel_fallbacks",
            "hard_certified",
            "constrained",
            "state_softened",
            "state_violation",
            "guard_reset",
            "t_encode",
            "t_adapt",
            "t_build",
            "t_solve",
        ] {
            d.set_item(key, out1(py, vec![0.0; t]))?;
        }
        for key in ["x_err_norm", "g_err_norm", "lambda"] {
            d.set_item(key, out1(py, vec![f64::NAN; t]))?;
        }
    }
    d.set_item("t_total", out1(py, ep.step_times))?;
    if ep.estimation_errors.len() == t && t > 0 {
        d.set_item("estimation_error", out1(py, ep.estimation_errors))?;
    }
    Ok(d)
}

/// Run closed-loop jobs through the one runner; returns (per job, its episode dicts; whether
/// the batch was cancelled — then the lists hold the episodes that finished).
///
/// `plant`: a shipped plant's name (with `noise`, `masscart`, `theta_threshold_deg`) or a
/// Python plant object (see `python_plant::PythonPlant`). `controller`: `(KoopmanModel, ControllerConfig)` or a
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
                    None => Box::new(PythonPlant::new(plant.clone(), &stash).map_err(|e| stash_err(&stash, e))?),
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
