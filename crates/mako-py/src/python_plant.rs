//! The one adapter of a plant written in Python ([`PythonPlant`]): the closed loop
//! (`runner`) and data collection (`collect_episode` here) drive it through the core's
//! `closed_loop::Plant`. A Python exception raised by a callback is stashed and ends the
//! run ([`MakoError::Interrupted`]); the binding raises it as it is.

use std::cell::RefCell;

use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::prelude::*;

use crate::convert::out2;
use crate::errors::{PyMakoError, ShapeError};
use mako_core::closed_loop::{collect_episode as core_collect_episode, EpisodeSeed, Plant};
use mako_core::{Cancel, MakoError};

/// The first Python error of a batch: the adapters stash it and end the batch.
pub(crate) type Stash = RefCell<Option<PyErr>>;

pub(crate) fn stash_err(stash: &Stash, e: PyErr) -> MakoError {
    let mut s = stash.borrow_mut();
    if s.is_none() {
        *s = Some(e);
    }
    MakoError::Interrupted
}

pub(crate) fn shape_err(stash: &Stash, msg: String) -> MakoError {
    stash_err(stash, ShapeError::new_err(msg))
}

/// A vector returned by Python: a float64 array fast, else through numpy.asarray.
pub(crate) fn read_vec(py: Python<'_>, v: &Bound<'_, PyAny>, out: &mut [f64], what: &str, stash: &Stash) -> mako_core::Result<()> {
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

pub(crate) fn check_signals(py: Python<'_>, stash: &Stash) -> mako_core::Result<()> {
    py.check_signals().map_err(|e| stash_err(stash, e))
}

/// A plant written in Python: an object with `n`, `m` and the methods `step(x, u, theta,
/// rng)`, `reset(theta, rng)`, `done(x)` and `cost(x, u)` (mako_rs.System builds it). The
/// one adapter of a Python plant, for the closed loop ([`PythonPlant::new`]) and for data
/// collection ([`PythonPlant::collecting`]).
///
/// In the closed loop, episode e of setting s gets `numpy.random.default_rng([seed, s, e,
/// 1])` as its noise generator and `default_rng([seed, e])` for its initial state.
pub(crate) struct PythonPlant<'py, 's> {
    py: Python<'py>,
    obj: Bound<'py, PyAny>,
    default_rng: Option<Bound<'py, PyAny>>,
    rng: Option<Bound<'py, PyAny>>,
    n: usize,
    m: usize,
    k: usize,
    stash: &'s Stash,
    collect: Option<Collecting<'py>>,
}

/// Data collection's terms: one generator for `reset` and `step`, the states checked by
/// `check(value, n, what)` (mako_rs._arrays.state_vector: its conversion and its messages)
/// unless they are finite float64 vectors of the right length, and `who` (task and
/// episode) in the messages.
struct Collecting<'py> {
    rng: Bound<'py, PyAny>,
    check: Bound<'py, PyAny>,
    who: String,
    /// The last state as `check` gives it (the object itself for an exact float64 vector):
    /// what the next `step` and `done` get as `x`, as a Python loop would pass it.
    last: Option<Bound<'py, PyAny>>,
}

impl<'py, 's> PythonPlant<'py, 's> {
    pub(crate) fn new(obj: Bound<'py, PyAny>, stash: &'s Stash) -> PyResult<Self> {
        let py = obj.py();
        let (n, m) = (obj.getattr("n")?.extract()?, obj.getattr("m")?.extract()?);
        let default_rng = Some(py.import("numpy.random")?.getattr("default_rng")?);
        Ok(PythonPlant { py, obj, default_rng, rng: None, n, m, k: 0, stash, collect: None })
    }

    /// The plant for data collection: `reset(theta, rng)` and `step(x, u, theta, rng)` get
    /// the generator `rng` itself (the caller's, carried over between episodes).
    pub(crate) fn collecting(
        obj: Bound<'py, PyAny>,
        stash: &'s Stash,
        rng: Bound<'py, PyAny>,
        check: Bound<'py, PyAny>,
        who: String,
    ) -> PyResult<Self> {
        let (n, m) = (obj.getattr("n")?.extract()?, obj.getattr("m")?.extract()?);
        let collect = Some(Collecting { rng, check, who, last: None });
        Ok(PythonPlant { py: obj.py(), obj, default_rng: None, rng: None, n, m, k: 0, stash, collect })
    }

    fn array(&self, v: &[f64]) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(self.py, v)
    }

    fn call<N: pyo3::IntoPyObject<'py, Target = pyo3::types::PyString>>(
        &self,
        name: N,
        args: impl pyo3::call::PyCallArgs<'py>,
    ) -> mako_core::Result<Bound<'py, PyAny>> {
        self.obj.call_method1(name, args).map_err(|e| stash_err(self.stash, e))
    }

    /// A state returned in data collection: a finite float64 vector of length n as it is,
    /// anything else through `check` (which converts it or raises its error).
    fn read_state(
        &self,
        c: &Collecting<'py>,
        v: Bound<'py, PyAny>,
        out: &mut [f64],
        what: impl FnOnce() -> String,
    ) -> mako_core::Result<Bound<'py, PyAny>> {
        // an exact ndarray, contiguous float64 of length n, finite: `check` would return it
        // as it is (copied here without the borrow bookkeeping of a readonly view)
        if v.is_exact_instance_of::<PyArray1<f64>>() {
            if let Ok(x) =
                v.cast::<PyArray1<f64>>().map_err(PyErr::from).and_then(|a| a.to_vec().map_err(|e| ShapeError::new_err(e.to_string())))
            {
                if x.len() == out.len() && x.iter().all(|x| x.is_finite()) {
                    out.copy_from_slice(&x);
                    return Ok(v);
                }
            }
        }
        let checked = c.check.call1((v, self.n, what())).map_err(|e| stash_err(self.stash, e))?;
        read_vec(self.py, &checked, out, "check", self.stash)?;
        Ok(checked)
    }

    /// `x` as the collection's callbacks get it: the last state's object, else a new array.
    fn state_arg(&self, x: &[f64]) -> Bound<'py, PyAny> {
        match self.collect.as_ref().and_then(|c| c.last.clone()) {
            Some(o) => o,
            None => self.array(x).into_any(),
        }
    }
}

impl Plant for PythonPlant<'_, '_> {
    fn n(&self) -> usize {
        self.n
    }
    fn m(&self) -> usize {
        self.m
    }
    fn initial_state(&mut self, theta: &[f64], seed: &EpisodeSeed, out: &mut [f64]) -> mako_core::Result<()> {
        if let Some(c) = &self.collect {
            let x0 = self.call(pyo3::intern!(self.py, "reset"), (self.array(theta), c.rng.clone()))?;
            let last = self.read_state(c, x0, out, || format!("reset(theta, rng) ({})", c.who))?;
            self.collect.as_mut().expect("collecting").last = Some(last);
            return Ok(());
        }
        let default_rng = self.default_rng.as_ref().expect("a closed-loop plant has default_rng");
        let rng = default_rng.call1((vec![seed.eval_seed, seed.episode],)).map_err(|e| stash_err(self.stash, e))?;
        let x0 = self.call("reset", (self.array(theta), rng))?;
        read_vec(self.py, &x0, out, "reset(theta, rng)", self.stash)?;
        if let Some(i) = out.iter().position(|v| !v.is_finite()) {
            return Err(shape_err(self.stash, format!("reset(theta, rng) returned a non-finite state (component {i})")));
        }
        Ok(())
    }
    fn begin_episode(&mut self, seed: &EpisodeSeed) -> mako_core::Result<()> {
        self.k = 0;
        if let Some(c) = &self.collect {
            self.rng = Some(c.rng.clone());
            return Ok(());
        }
        let default_rng = self.default_rng.as_ref().expect("a closed-loop plant has default_rng");
        let rng = default_rng.call1((vec![seed.eval_seed, seed.setting, seed.episode, 1],));
        self.rng = Some(rng.map_err(|e| stash_err(self.stash, e))?);
        Ok(())
    }
    fn step(&mut self, x: &[f64], u: &[f64], theta: &[f64], out: &mut [f64]) -> mako_core::Result<()> {
        check_signals(self.py, self.stash)?;
        let rng = self.rng.clone().expect("begin_episode runs before the first step");
        let xn = self.call(pyo3::intern!(self.py, "step"), (self.state_arg(x), self.array(u), self.array(theta), rng))?;
        let k = self.k;
        self.k += 1;
        if let Some(c) = &self.collect {
            let last = self.read_state(c, xn, out, || format!("step(x, u, theta, rng) ({}, step {k})", c.who))?;
            self.collect.as_mut().expect("collecting").last = Some(last);
            return Ok(());
        }
        let what = format!("step(x, u, theta, rng) at step {k}");
        read_vec(self.py, &xn, out, &what, self.stash)
    }
    fn terminated(&mut self, x: &[f64]) -> mako_core::Result<bool> {
        self.call(pyo3::intern!(self.py, "done"), (self.state_arg(x),))?.is_truthy().map_err(|e| stash_err(self.stash, e))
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

/// One episode of data collection from a Python plant (`plant`: n, m, step, reset, done),
/// through the core's `closed_loop::collect_episode`: `reset(theta, rng)`, then
/// `step(x, u, theta, rng)` under each row of `inputs` (T, m), ending early where
/// `stop` and `done(x)`; `rng` (a numpy Generator) goes to both. A state that is not a
/// finite float64 vector of length n goes through `check(value, n, what)` (its conversion,
/// or its error). `who` names the episode in the messages. Ctrl-C (checked before every
/// step) and a callback's exception are raised as they are. Returns the states (T'+1, n).
#[pyfunction]
#[pyo3(signature = (plant, theta, inputs, rng, who, check, stop=false))]
#[allow(clippy::too_many_arguments)]
fn collect_episode<'py>(
    py: Python<'py>,
    plant: Bound<'py, PyAny>,
    theta: PyReadonlyArray1<'py, f64>,
    inputs: PyReadonlyArray2<'py, f64>,
    rng: Bound<'py, PyAny>,
    who: String,
    check: Bound<'py, PyAny>,
    stop: bool,
) -> PyResult<Bound<'py, numpy::PyArray2<f64>>> {
    let stash: Stash = RefCell::new(None);
    let mut p = PythonPlant::collecting(plant, &stash, rng, check, who)?;
    let (n, m) = (p.n, p.m);
    let (u, _rows, cols) = crate::convert::vec2(&inputs);
    if cols != m {
        return Err(PyMakoError::from(MakoError::Shape {
            what: "inputs".into(),
            expected: format!("(T, {m})"),
            got: format!("(T, {cols})"),
        })
        .into());
    }
    let seed = EpisodeSeed { eval_seed: 0, setting: 0, episode: 0 }; // unused: the plant has its generator
    let out = core_collect_episode(&mut p, &crate::convert::vec1(&theta), &seed, &u, stop, &Cancel::new());
    if let Some(e) = stash.borrow_mut().take() {
        return Err(e);
    }
    let xs = out.map_err(PyMakoError::from)?;
    let rows = xs.len() / n;
    Ok(out2(py, xs, rows, n)?)
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(collect_episode, m)?)
}
