//! Controller, its configuration, the pure kernels (adapt, solve_mpc) and parallel closed-loop jobs.

use numpy::{PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::convert::{json_object_to_py, kwargs_to_json, mat, out1, out2, vec1};
use crate::errors::{PyMakoError, PyMakoResult};
use crate::model::PyKoopmanModel;
use mako_core::adapt::NoiseSet;
use mako_core::adapt::{adapt_step, AdaptConfig};
use mako_core::control::{Adaptation, Controller, ControllerConfig, StepReport};
use mako_core::mpc::{solve_mpc as core_solve_mpc, MpcInfo};
use mako_core::options::{unknown_option, ControllerOptions, MPC_OPTIONS};
use mako_core::{MakoError, System, SystemSpec};

/// The resolved spec (defaults filled in, validated) of a JSON text, as JSON.
#[pyfunction]
fn resolve_system_spec(text: &str) -> PyMakoResult<String> {
    Ok(SystemSpec::from_json_str(text)?.to_json_string())
}

/// A shipped plant's spec, as JSON.
#[pyfunction]
fn system_spec(name: &str) -> PyMakoResult<String> {
    Ok(System::from_name(name)?.control_spec().to_json_string())
}

#[pyclass(name = "ControllerConfig", module = "mako_rs._core", frozen, skip_from_py_object)]
#[derive(Clone)]
pub struct PyControllerConfig {
    /// The plant the controller is for.
    pub spec: SystemSpec,
    /// The shipped plant of that name, if it is one.
    pub system: Option<System>,
    pub inner: ControllerConfig,
}

#[pymethods]
impl PyControllerConfig {
    /// The defaults of `system` (a shipped plant, or the plant `spec`, a SystemSpec's JSON,
    /// describes), then each option given as a keyword (the names of
    /// `controller_option_defaults()`), checked by the core: an unknown name or a value of
    /// the wrong type is a ConfigError naming it.
    #[new]
    #[pyo3(signature = (system, adaptation="robust", *, spec=None, **options))]
    fn new(system: &str, adaptation: &str, spec: Option<&str>, options: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        let (spec, sys) = match spec {
            Some(text) => {
                let spec = SystemSpec::from_json_str(text).map_err(PyMakoError::from)?;
                if spec.name != system {
                    return Err(PyMakoError::from(MakoError::InvalidConfig {
                        what: "controller config".into(),
                        reason: format!("system {system:?} but the spec is {:?}", spec.name),
                    })
                    .into());
                }
                let sys = System::from_name(&spec.name).ok().filter(|s| (s.info().n, s.info().m) == (spec.n, spec.m));
                (spec, sys)
            }
            None => {
                let sys = System::from_name(system).map_err(PyMakoError::from)?;
                (sys.control_spec(), Some(sys))
            }
        };
        let mut c = ControllerConfig::for_spec(&spec, Adaptation::from_name(adaptation).map_err(PyMakoError::from)?);
        c.options.apply_json(&kwargs_to_json(options)?).map_err(PyMakoError::from)?;
        c.validate(&spec).map_err(PyMakoError::from)?; // a bad value fails here, not at the first Controller
        Ok(PyControllerConfig { spec, system: sys, inner: c })
    }

    /// The resolved configuration as a dict (what a run records next to its results):
    /// `system`, `adaptation` and every option, in the core's order.
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let mut j = self.inner.to_json();
        j.insert("system".into(), self.spec.name.clone().into());
        json_object_to_py(py, &j, ["system", "adaptation"].into_iter().chain(ControllerOptions::NAMES.iter().copied()))
    }
}

/// Every controller option with its default (`ControllerOptions::default()`; `q` and `r`
/// are empty: a spec sets them), in the core's order.
#[pyfunction]
fn controller_option_defaults(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    json_object_to_py(py, &ControllerOptions::default().to_json(), ControllerOptions::NAMES.iter().copied())
}

/// The options `solve_mpc` takes as keywords (the MPC's, less q and r).
#[pyfunction]
fn mpc_option_names() -> Vec<&'static str> {
    MPC_OPTIONS.iter().copied().filter(|k| !matches!(*k, "q" | "r")).collect()
}

pub fn report_dict<'py>(py: Python<'py>, r: &StepReport) -> PyResult<Bound<'py, PyDict>> {
    let d = mpc_info_dict(py, &r.mpc)?;
    d.del_item("build_time")?;
    d.del_item("solve_time")?;
    d.set_item("adapted", r.adapted)?;
    d.set_item("g_err_norm", r.adapt.g_err_norm)?;
    d.set_item("x_err_norm", r.adapt.x_err_norm)?;
    d.set_item("lambda", r.adapt.lambda)?;
    d.set_item("guard_reset", r.guard_reset)?;
    d.set_item("guard_ratio", r.guard_ratio)?;
    d.set_item("outside_region", r.outside_region)?;
    d.set_item("dithered", r.dithered)?;
    d.set_item("t_encode", r.t_encode)?;
    d.set_item("t_adapt", r.t_adapt)?;
    d.set_item("t_build", r.t_build)?;
    d.set_item("t_solve", r.t_solve)?;
    d.set_item("t_total", r.t_total)?;
    Ok(d)
}

fn mpc_info_dict<'py>(py: Python<'py>, r: &MpcInfo) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("problem", r.problem.as_str())?;
    d.set_item("status", r.status.as_str())?;
    d.set_item("hard_status", r.hard_status.map(|s| s.as_str()))?;
    d.set_item("soft_status", r.soft_status.map(|s| s.as_str()))?;
    d.set_item("iterations", r.iterations)?;
    d.set_item("solver", r.solver.as_str())?;
    d.set_item("clarabel_fallbacks", r.clarabel_fallbacks)?;
    d.set_item("kkt_rejections", r.kkt_rejections)?;
    d.set_item("hard_certified", r.hard_certified)?;
    d.set_item("constrained", r.constrained)?;
    d.set_item("state_softened", r.state_softened)?;
    d.set_item("state_violation", r.state_violation)?;
    d.set_item("build_time", r.build_time)?;
    d.set_item("solve_time", r.solve_time)?;
    Ok(d)
}

#[pyclass(name = "Controller", module = "mako_rs._core")]
pub struct PyController {
    pub inner: Controller,
}

#[pymethods]
impl PyController {
    #[new]
    fn new(model: &PyKoopmanModel, config: &PyControllerConfig) -> PyMakoResult<Self> {
        Ok(PyController { inner: Controller::new(model.inner.clone(), config.spec.clone(), config.inner.clone())? })
    }

    #[pyo3(signature = (reset_operators=false))]
    fn reset(&mut self, reset_operators: bool) {
        self.inner.reset(reset_operators)
    }

    fn step<'py>(&mut self, py: Python<'py>, x: PyReadonlyArray1<'_, f64>) -> PyMakoResult<Bound<'py, PyArray1<f64>>> {
        let mut u = vec![0.0; self.inner.model().m];
        self.inner.step(&vec1(&x), &mut u)?;
        Ok(out1(py, u))
    }

    /// How many episodes the carry-over checkpoint rolled back to the last good operators.
    #[getter]
    fn checkpoint_restores(&self) -> u64 {
        self.inner.checkpoint_restores()
    }

    /// The Riccati terminal weight W in use (n×n, normalized coordinates; None without the
    /// option `terminal_cost = "riccati"` or while it has no converged solution).
    #[getter]
    fn riccati_weight<'py>(&self, py: Python<'py>) -> PyMakoResult<Option<Bound<'py, PyArray2<f64>>>> {
        let n = self.inner.model().n;
        self.inner.riccati_weight().map(|w| out2(py, w.to_vec(), n, n)).transpose()
    }

    /// Models on which the Riccati terminal cost had no converged solution (those steps
    /// kept the output terminal cost).
    #[getter]
    fn riccati_fallbacks(&self) -> u64 {
        self.inner.riccati_fallbacks()
    }

    /// The state estimator's last estimate x̂, physical units (None when no estimator runs).
    #[getter]
    fn estimate<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray1<f64>>> {
        self.inner.estimate().map(|xhat| {
            let mut out = vec![0.0; xhat.len()];
            self.inner.model().denormalize_x(xhat, &mut out);
            out1(py, out)
        })
    }

    #[getter]
    fn last_step<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        self.inner.last_step().map(|r| report_dict(py, r)).transpose()
    }

    fn operators<'py>(
        &self,
        py: Python<'py>,
    ) -> PyMakoResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>)> {
        let (a, b, c) = self.inner.operators();
        let k = self.inner.model();
        let h = b.len() / k.m; // the lifted dimension the law runs on (h, or n + h + 1 for rls)
        Ok((out2(py, a.to_vec(), h, h)?, out2(py, b.to_vec(), h, k.m)?, out2(py, c.to_vec(), k.n, h)?))
    }

    /// The last plan in physical units, (H, m).
    fn plan<'py>(&self, py: Python<'py>) -> PyMakoResult<Bound<'py, PyArray2<f64>>> {
        let m = self.inner.model().m;
        let hz = self.inner.config().options.horizon;
        let mut out = vec![0.0; m * hz];
        self.inner.plan_physical(&mut out);
        out2(py, out, hz, m)
    }
}

/// One adaptation step on copies of (A, B, C); returns the new matrices and the step info.
#[pyfunction]
#[pyo3(signature = (a, b, c, g_prev, u_prev, g_next, x_next, alpha, law="nominal", noise_set="ball", eps_w=0.0, eps_v=0.0))]
fn adapt<'py>(
    py: Python<'py>,
    a: PyReadonlyArray2<'_, f64>,
    b: PyReadonlyArray2<'_, f64>,
    c: PyReadonlyArray2<'_, f64>,
    g_prev: PyReadonlyArray1<'_, f64>,
    u_prev: PyReadonlyArray1<'_, f64>,
    g_next: PyReadonlyArray1<'_, f64>,
    x_next: PyReadonlyArray1<'_, f64>,
    alpha: f64,
    law: &str,
    noise_set: &str,
    eps_w: f64,
    eps_v: f64,
) -> PyResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>, Bound<'py, PyDict>)> {
    let law = Adaptation::from_name(law).and_then(|a| a.law(NoiseSet::from_name(noise_set)?, eps_w, eps_v)).map_err(PyMakoError::from)?;
    let cfg = AdaptConfig::new(law, alpha).map_err(PyMakoError::from)?;
    // Shapes from the vectors: h = len(g_prev), m = len(u_prev), n = len(x_next).
    let (h, m, n) = (g_prev.len()?, u_prev.len()?, x_next.len()?);
    let (ar, ac, br, bc, cr, cc) = (h, h, h, m, n, h);
    let mut av = mat(&a, "A", h, h)?;
    let mut bv = mat(&b, "B", h, m)?;
    let mut cv = mat(&c, "C", n, h)?;
    let info = adapt_step(&mut av, &mut bv, &mut cv, &vec1(&g_prev), &vec1(&u_prev), &vec1(&g_next), &vec1(&x_next), &cfg)
        .map_err(PyMakoError::from)?;
    let d = PyDict::new(py);
    d.set_item("g_err_norm", info.g_err_norm)?;
    d.set_item("x_err_norm", info.x_err_norm)?;
    d.set_item("lambda", info.lambda)?;
    d.set_item("updated_psi", info.updated_psi)?;
    d.set_item("updated_c", info.updated_c)?;
    Ok((out2(py, av, ar, ac)?, out2(py, bv, br, bc)?, out2(py, cv, cr, cc)?, d))
}

/// One condensed-MPC solve on given matrices (normalized coordinates). The keyword options
/// are those of `mpc_option_names()`; the rest take `ControllerOptions::default()`.
#[pyfunction]
#[pyo3(signature = (a, b, c, g0, r, q, rw, u_low, u_high, u_prev=None, **options))]
fn solve_mpc<'py>(
    py: Python<'py>,
    a: PyReadonlyArray2<'_, f64>,
    b: PyReadonlyArray2<'_, f64>,
    c: PyReadonlyArray2<'_, f64>,
    g0: PyReadonlyArray1<'_, f64>,
    r: PyReadonlyArray1<'_, f64>,
    q: Vec<f64>,
    rw: Vec<f64>,
    u_low: Vec<f64>,
    u_high: Vec<f64>,
    u_prev: Option<PyReadonlyArray1<'_, f64>>,
    options: Option<&Bound<'_, PyDict>>,
) -> PyResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyDict>)> {
    let m = rw.len();
    let given = kwargs_to_json(options)?;
    let valid = mpc_option_names();
    if let Some(k) = given.keys().find(|k| !valid.contains(&k.as_str())) {
        return Err(PyMakoError::from(unknown_option(k, &valid)).into());
    }
    let mut opts = ControllerOptions { q, r: rw, ..ControllerOptions::default() };
    opts.apply_json(&given).map_err(PyMakoError::from)?;
    let cfg = opts.mpc_config(u_low, u_high);
    let horizon = cfg.horizon;
    let (h, n) = (g0.len()?, r.len()?);
    let av = mat(&a, "A", h, h)?;
    let bv = mat(&b, "B", h, m)?;
    let cv = mat(&c, "C", n, h)?;
    let up = u_prev.map(|u| vec1(&u));
    let (g0v, rv) = (vec1(&g0), vec1(&r));
    let (plan, info) = py.detach(|| core_solve_mpc(&av, &bv, &cv, &g0v, &rv, up.as_deref(), &cfg)).map_err(PyMakoError::from)?;
    Ok((out2(py, plan, horizon, m)?, mpc_info_dict(py, &info)?))
}

/// The per-step report columns of an episode record, into `d` (one entry per step).
pub fn report_dict_into<'py>(py: Python<'py>, d: &Bound<'py, PyDict>, reports: &[StepReport]) -> PyResult<()> {
    let problems: Vec<&str> = reports.iter().map(|r| r.mpc.problem.as_str()).collect();
    let statuses: Vec<&str> = reports.iter().map(|r| r.mpc.status.as_str()).collect();
    d.set_item("problem", problems)?;
    d.set_item("status", statuses)?;
    let col = |f: fn(&StepReport) -> f64| out1(py, reports.iter().map(f).collect());
    d.set_item("iterations", col(|r| r.mpc.iterations as f64))?;
    d.set_item("clarabel_fallbacks", col(|r| r.mpc.clarabel_fallbacks as f64))?;
    d.set_item("hard_certified", col(|r| r.mpc.hard_certified as u8 as f64))?;
    d.set_item("constrained", col(|r| r.mpc.constrained as u8 as f64))?;
    d.set_item("state_softened", col(|r| r.mpc.state_softened as u8 as f64))?;
    d.set_item("state_violation", col(|r| r.mpc.state_violation))?;
    let solvers: Vec<&str> = reports.iter().map(|r| r.mpc.solver.as_str()).collect();
    d.set_item("solver", solvers)?;
    d.set_item("x_err_norm", col(|r| r.adapt.x_err_norm))?;
    d.set_item("g_err_norm", col(|r| r.adapt.g_err_norm))?;
    d.set_item("lambda", col(|r| r.adapt.lambda))?;
    d.set_item("guard_reset", col(|r| r.guard_reset as u8 as f64))?;
    d.set_item("t_encode", col(|r| r.t_encode))?;
    d.set_item("t_adapt", col(|r| r.t_adapt))?;
    d.set_item("t_build", col(|r| r.t_build))?;
    d.set_item("t_solve", col(|r| r.t_solve))?;
    Ok(())
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyControllerConfig>()?;
    m.add_class::<PyController>()?;
    m.add_function(wrap_pyfunction!(adapt, m)?)?;
    m.add_function(wrap_pyfunction!(solve_mpc, m)?)?;
    m.add_function(wrap_pyfunction!(resolve_system_spec, m)?)?;
    m.add_function(wrap_pyfunction!(system_spec, m)?)?;
    m.add_function(wrap_pyfunction!(controller_option_defaults, m)?)?;
    m.add_function(wrap_pyfunction!(mpc_option_names, m)?)?;
    Ok(())
}
