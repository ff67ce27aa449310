//! Plant, simulate, system facts and dataset generation.

use numpy::{PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::convert::{check_cols, out1, out2, vec1, vec2};
use crate::errors::{PyMakoError, PyMakoResult};
use crate::interrupt::interruptible;
use mako_core::dataset::{self, DatasetConfig};
use mako_core::rng::Rng;
use mako_core::{MakoError, Plant, PlantConfig, System};

fn plant_config(noise: bool, seed: u64, masscart: f64, theta_threshold_deg: f64) -> PlantConfig {
    PlantConfig { noise, seed, masscart, theta_threshold_deg, ..PlantConfig::default() }
}

#[pyclass(name = "Plant", module = "mako_rs._core")]
pub struct PyPlant {
    inner: Plant,
}

#[pymethods]
impl PyPlant {
    #[new]
    #[pyo3(signature = (system, params=None, noise=false, seed=0, masscart=1.4, theta_threshold_deg=20.0))]
    fn new(
        system: &str,
        params: Option<PyReadonlyArray1<'_, f64>>,
        noise: bool,
        seed: u64,
        masscart: f64,
        theta_threshold_deg: f64,
    ) -> PyMakoResult<Self> {
        let sys = System::from_name(system)?;
        let p = params.map(|p| vec1(&p));
        let inner = Plant::new(sys, p.as_deref(), plant_config(noise, seed, masscart, theta_threshold_deg))?;
        Ok(PyPlant { inner })
    }

    #[getter]
    fn system(&self) -> &'static str {
        self.inner.system().name()
    }
    #[getter]
    fn n(&self) -> usize {
        self.inner.n()
    }
    #[getter]
    fn m(&self) -> usize {
        self.inner.m()
    }
    #[getter]
    fn params<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        out1(py, self.inner.params().to_vec())
    }
    #[getter]
    fn noise(&self) -> bool {
        self.inner.config().noise
    }

    fn set_params(&mut self, params: PyReadonlyArray1<'_, f64>) -> PyMakoResult<()> {
        Ok(self.inner.set_params(&vec1(&params))?)
    }

    fn reseed(&mut self, seed: u64) {
        self.inner.reseed(seed)
    }

    fn step<'py>(
        &mut self,
        py: Python<'py>,
        x: PyReadonlyArray1<'_, f64>,
        u: PyReadonlyArray1<'_, f64>,
    ) -> PyMakoResult<Bound<'py, PyArray1<f64>>> {
        Ok(out1(py, self.inner.step(&vec1(&x), &vec1(&u))?))
    }

    fn simulate<'py>(
        &mut self,
        py: Python<'py>,
        x0: PyReadonlyArray1<'_, f64>,
        us: PyReadonlyArray2<'_, f64>,
    ) -> PyMakoResult<Bound<'py, PyArray2<f64>>> {
        let (u, rows, cols) = vec2(&us);
        check_cols("U", cols, self.inner.m(), rows)?;
        let xs = self.inner.simulate(&vec1(&x0), &u)?;
        out2(py, xs, rows + 1, self.inner.n())
    }

    #[pyo3(signature = (x, terminating=false))]
    fn stage_cost(&self, x: PyReadonlyArray1<'_, f64>, terminating: bool) -> PyMakoResult<f64> {
        let x = vec1(&x);
        mako_core::error::check_vec("x", &x, self.inner.n())?;
        Ok(self.inner.stage_cost(&x, terminating))
    }

    fn terminated(&self, x: PyReadonlyArray1<'_, f64>) -> PyMakoResult<bool> {
        let x = vec1(&x);
        mako_core::error::check_vec("x", &x, self.inner.n())?;
        Ok(self.inner.terminated(&x))
    }
}

/// Static facts of a system as a dict.
#[pyfunction]
fn system_info<'py>(py: Python<'py>, system: &str) -> PyResult<Bound<'py, PyDict>> {
    let s = System::from_name(system).map_err(PyMakoError::from)?.info();
    let d = PyDict::new(py);
    d.set_item("name", s.name)?;
    d.set_item("n", s.n)?;
    d.set_item("m", s.m)?;
    d.set_item("state_names", s.state_names.clone())?;
    d.set_item("param_names", s.param_names.clone())?;
    d.set_item("u_low", out1(py, s.u_low.clone()))?;
    d.set_item("u_high", out1(py, s.u_high.clone()))?;
    d.set_item("nominal_params", out1(py, s.nominal.clone()))?;
    d.set_item("train_low", out1(py, s.train_low.clone()))?;
    d.set_item("train_high", out1(py, s.train_high.clone()))?;
    d.set_item("x_s", out1(py, s.x_s.clone()))?;
    d.set_item("episode_len", s.episode_len)?;
    d.set_item("num_tasks", s.num_tasks)?;
    let grid: Vec<f64> = s.eval_grid.iter().flatten().copied().collect();
    d.set_item("eval_grid", out2(py, grid, s.eval_grid.len(), 2)?)?;
    Ok(d)
}

/// An initial state drawn from the system's reset distribution with a fresh RNG seeded by `seed`.
#[pyfunction]
fn sample_initial_state<'py>(py: Python<'py>, system: &str, seed: u64) -> PyMakoResult<Bound<'py, PyArray1<f64>>> {
    let sys = System::from_name(system)?;
    let mut x = vec![0.0; sys.info().n];
    sys.sample_initial_state(&mut Rng::new(seed), &mut x);
    Ok(out1(py, x))
}

/// An evaluation seed (closed_loop::derive_seed): stream "initial_state" or "plant_noise".
#[pyfunction]
fn derive_seed(seed: u64, stream: &str, index: u64) -> PyMakoResult<u64> {
    use mako_core::closed_loop::SeedStream;
    let s = match stream {
        "initial_state" => SeedStream::InitialState,
        "plant_noise" => SeedStream::PlantNoise,
        _ => {
            return Err(MakoError::InvalidConfig {
                what: "stream".into(),
                reason: format!("unknown {stream:?}; valid: initial_state, plant_noise"),
            }
            .into())
        }
    };
    Ok(mako_core::closed_loop::derive_seed(seed, s, index))
}

/// Generate a meta-training dataset; returns a dict of arrays (docs/dataset_format.md).
#[pyfunction]
#[pyo3(signature = (system, num_tasks=None, train_windows=50_000, val_windows=5_000, test_windows=5_000,
                    seed=0, noise=true, task_params=None, masscart=1.4, theta_threshold_deg=20.0, progress=true))]
fn generate_dataset<'py>(
    py: Python<'py>,
    system: &str,
    num_tasks: Option<usize>,
    train_windows: usize,
    val_windows: usize,
    test_windows: usize,
    seed: u64,
    noise: bool,
    task_params: Option<PyReadonlyArray2<'_, f64>>,
    masscart: f64,
    theta_threshold_deg: f64,
    progress: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let sys = System::from_name(system).map_err(PyMakoError::from)?;
    let tp = match task_params {
        Some(a) => {
            let (v, rows, cols) = vec2(&a);
            check_cols("task_params", cols, 2, rows)?;
            Some(v.chunks(2).map(|c| [c[0], c[1]]).collect::<Vec<_>>())
        }
        None => None,
    };
    let base = DatasetConfig::for_system(sys);
    let cfg = DatasetConfig {
        num_tasks: tp.as_ref().map(|t| t.len()).or(num_tasks).unwrap_or(base.num_tasks),
        train_windows,
        val_windows,
        test_windows,
        seed,
        noise,
        plant: plant_config(false, 0, masscart, theta_threshold_deg),
        task_params: tp,
    };
    Plant::new(sys, None, cfg.plant.clone()).map_err(PyMakoError::from)?; // validates plant options before the long run
    let mut ds = interruptible(py, |cancel| dataset::generate_cancellable(sys, &cfg, progress, cancel))?;
    let tp = out2(py, std::mem::take(&mut ds.task_params), cfg.num_tasks, 2)?;
    let d = dataset_dict(py, ds)?;
    d.set_item("task_params", tp)?;
    Ok(d)
}

/// Episodes, windows and normalization as numpy arrays (the keys of docs/dataset_format.md).
fn dataset_dict(py: Python<'_>, ds: dataset::Dataset) -> PyResult<Bound<'_, PyDict>> {
    let d = PyDict::new(py);
    let rows = ds.x.len() / ds.n;
    d.set_item("x", out2(py, ds.x, rows, ds.n)?)?;
    d.set_item("u", out2(py, ds.u, rows, ds.m)?)?;
    d.set_item("episode_start", PyArray1::from_vec(py, ds.episode_start))?;
    d.set_item("episode_task", PyArray1::from_vec(py, ds.episode_task))?;
    d.set_item("episode_split", PyArray1::from_vec(py, ds.episode_split))?;
    let [w0, w1, w2] = ds.windows;
    let [t0, t1, t2] = ds.window_task;
    for (name, w, t) in [("train", w0, t0), ("val", w1, t1), ("test", w2, t2)] {
        d.set_item(format!("{name}_windows"), PyArray1::from_vec(py, w))?;
        d.set_item(format!("{name}_task"), PyArray1::from_vec(py, t))?;
    }
    d.set_item("x_mean", out1(py, ds.x_mean))?;
    d.set_item("x_std", out1(py, ds.x_std))?;
    d.set_item("u_mean", out1(py, ds.u_mean))?;
    d.set_item("u_std", out1(py, ds.u_std))?;
    Ok(d)
}

/// Index episodes collected elsewhere (windows per split, normalization): the core's
/// `dataset::index_episodes`. `x` (S, n), `u` (S, m), `episode_start` (E+1,), `episode_task`
/// and `episode_split` (E,), `take` (E,) windows per episode or None for all.
#[pyfunction]
#[pyo3(signature = (x, u, episode_start, episode_task, episode_split, take=None))]
fn index_episodes<'py>(
    py: Python<'py>,
    x: PyReadonlyArray2<'_, f64>,
    u: PyReadonlyArray2<'_, f64>,
    episode_start: Vec<i64>,
    episode_task: Vec<i32>,
    episode_split: Vec<u8>,
    take: Option<Vec<usize>>,
) -> PyResult<Bound<'py, PyDict>> {
    let (xv, xr, n) = vec2(&x);
    let (uv, ur, m) = vec2(&u);
    if xr != ur {
        return Err(PyMakoError::from(MakoError::Shape {
            what: "u".into(),
            expected: format!("({xr}, m): one row per state"),
            got: format!("({ur}, {m})"),
        })
        .into());
    }
    let ds = py
        .detach(|| dataset::index_episodes(n, m, xv, uv, episode_start, episode_task, episode_split, take.as_deref()))
        .map_err(PyMakoError::from)?;
    dataset_dict(py, ds)
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyPlant>()?;
    m.add_function(wrap_pyfunction!(index_episodes, m)?)?;
    m.add_function(wrap_pyfunction!(system_info, m)?)?;
    m.add_function(wrap_pyfunction!(sample_initial_state, m)?)?;
    m.add_function(wrap_pyfunction!(derive_seed, m)?)?;
    m.add_function(wrap_pyfunction!(generate_dataset, m)?)?;
    Ok(())
}
