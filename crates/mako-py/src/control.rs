//! Controller, its configuration, the pure kernels (adapt, solve_mpc) and parallel closed-loop jobs.

use numpy::{PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::convert::{mat, out1, out2, vec1};
use crate::errors::{PyMakoError, PyMakoResult};
use crate::model::PyKoopmanModel;
use mako_core::adapt::NoiseSet;
use mako_core::adapt::{adapt_step, AdaptConfig};
use mako_core::control::{Adaptation, Controller, ControllerConfig, StepReport};
use mako_core::mpc::{solve_mpc as core_solve_mpc, MpcConfig, MpcInfo, QpSolver, TerminalComponents, TerminalMode};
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
    /// The shipped plant of that name, if it is one (what `run_closed_loop` simulates).
    pub system: Option<System>,
    pub inner: ControllerConfig,
}

#[pymethods]
impl PyControllerConfig {
    #[new]
    #[pyo3(signature = (system, adaptation="robust", *, spec=None, alpha=None, noise_set=None, eps_w=None, eps_v=None,
                        q=None, r=None, horizon=None, terminal=None, terminal_components=None,
                        end_weight=None, penalize_first_move=None, max_iter=None, carry_over=None,
                        solver=None, as_max_iter=None, infeasibility_shortcut=None, input_weight=None,
                        guard=None, guard_margin=None, guard_window=None))]
    fn new(
        system: &str,
        adaptation: &str,
        spec: Option<&str>,
        alpha: Option<f64>,
        noise_set: Option<&str>,
        eps_w: Option<f64>,
        eps_v: Option<f64>,
        q: Option<Vec<f64>>,
        r: Option<Vec<f64>>,
        horizon: Option<usize>,
        terminal: Option<&str>,
        terminal_components: Option<&str>,
        end_weight: Option<f64>,
        penalize_first_move: Option<bool>,
        max_iter: Option<u32>,
        carry_over: Option<bool>,
        solver: Option<&str>,
        as_max_iter: Option<u32>,
        infeasibility_shortcut: Option<bool>,
        input_weight: Option<f64>,
        guard: Option<bool>,
        guard_margin: Option<f64>,
        guard_window: Option<f64>,
    ) -> PyMakoResult<Self> {
        // `spec` (JSON of a SystemSpec) describes the plant; without it `system` names a
        // shipped one.
        let (spec, sys) = match spec {
            Some(text) => {
                let spec = SystemSpec::from_json_str(text)?;
                if spec.name != system {
                    return Err(MakoError::InvalidConfig {
                        what: "controller config".into(),
                        reason: format!("system {system:?} but the spec is {:?}", spec.name),
                    }
                    .into());
                }
                let sys = System::from_name(&spec.name).ok().filter(|s| (s.info().n, s.info().m) == (spec.n, spec.m));
                (spec, sys)
            }
            None => {
                let sys = System::from_name(system)?;
                (sys.control_spec(), Some(sys))
            }
        };
        let mut c = ControllerConfig::for_spec(&spec, Adaptation::from_name(adaptation)?);
        // Each option given overrides the spec's default.
        macro_rules! set_given {
            ($($field:ident = $value:expr),* $(,)?) => { $(if let Some(v) = $value { c.$field = v; })* };
        }
        set_given!(
            alpha = alpha,
            noise_set = noise_set.map(NoiseSet::from_name).transpose()?,
            eps_w = eps_w,
            eps_v = eps_v,
            q = q,
            r = r,
            horizon = horizon,
            mode = terminal.map(TerminalMode::from_name).transpose()?,
            terminal = terminal_components.map(TerminalComponents::from_name).transpose()?,
            end_weight = end_weight,
            penalize_first_move = penalize_first_move,
            max_iter = max_iter,
            carry_over = carry_over,
            solver = solver.map(QpSolver::from_name).transpose()?,
            as_max_iter = as_max_iter,
            infeasibility_shortcut = infeasibility_shortcut,
            input_weight = input_weight,
            guard = guard,
            guard_margin = guard_margin,
            guard_window = guard_window,
        );
        Ok(PyControllerConfig { spec, system: sys, inner: c })
    }

    /// The resolved configuration as a dict (what a run records next to its results).
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let c = &self.inner;
        let d = PyDict::new(py);
        d.set_item("system", self.spec.name.as_str())?;
        d.set_item("adaptation", c.adaptation.as_str())?;
        d.set_item("alpha", c.alpha)?;
        d.set_item("noise_set", c.noise_set.as_str())?;
        d.set_item("eps_w", c.eps_w)?;
        d.set_item("eps_v", c.eps_v)?;
        d.set_item("q", c.q.clone())?;
        d.set_item("r", c.r.clone())?;
        d.set_item("horizon", c.horizon)?;
        d.set_item("terminal", c.mode.as_str())?;
        d.set_item("terminal_components", c.terminal.as_str())?;
        d.set_item("end_weight", c.end_weight)?;
        d.set_item("penalize_first_move", c.penalize_first_move)?;
        d.set_item("max_iter", c.max_iter)?;
        d.set_item("carry_over", c.carry_over)?;
        d.set_item("solver", c.solver.as_str())?;
        d.set_item("as_max_iter", c.as_max_iter)?;
        d.set_item("infeasibility_shortcut", c.infeasibility_shortcut)?;
        d.set_item("input_weight", c.input_weight)?;
        d.set_item("guard", c.guard)?;
        d.set_item("guard_margin", c.guard_margin)?;
        d.set_item("guard_window", c.guard_window)?;
        Ok(d)
    }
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
    d.set_item("hard_certified", r.hard_certified)?;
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
        Ok((out2(py, a.to_vec(), k.h, k.h)?, out2(py, b.to_vec(), k.h, k.m)?, out2(py, c.to_vec(), k.n, k.h)?))
    }

    /// The last plan in physical units, (H, m).
    fn plan<'py>(&self, py: Python<'py>) -> PyMakoResult<Bound<'py, PyArray2<f64>>> {
        let m = self.inner.model().m;
        let hz = self.inner.config().horizon;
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
    let law =
        Adaptation::from_name(law).and_then(|a| Ok(a.law(NoiseSet::from_name(noise_set)?, eps_w, eps_v))).map_err(PyMakoError::from)?;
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

/// One condensed-MPC solve on given matrices (normalized coordinates).
#[pyfunction]
#[pyo3(signature = (a, b, c, g0, r, q, rw, u_low, u_high, horizon=16, terminal="hard_then_soft",
                    end_weight=1.0, terminal_components="all", u_prev=None, penalize_first_move=false, max_iter=200,
                    solver="active_set"))]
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
    horizon: usize,
    terminal: &str,
    end_weight: f64,
    terminal_components: &str,
    u_prev: Option<PyReadonlyArray1<'_, f64>>,
    penalize_first_move: bool,
    max_iter: u32,
    solver: &str,
) -> PyResult<(Bound<'py, PyArray2<f64>>, Bound<'py, PyDict>)> {
    let m = rw.len();
    let mut cfg = MpcConfig::new(q, rw, u_low, u_high);
    cfg.horizon = horizon;
    cfg.mode = TerminalMode::from_name(terminal).map_err(PyMakoError::from)?;
    cfg.terminal = TerminalComponents::from_name(terminal_components).map_err(PyMakoError::from)?;
    cfg.end_weight = end_weight;
    cfg.penalize_first_move = penalize_first_move;
    cfg.max_iter = max_iter;
    cfg.solver = QpSolver::from_name(solver).map_err(PyMakoError::from)?;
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
    Ok(())
}
