//! Replay of the adaptation law along logged episodes (issue 16): per-task prediction errors
//! of the adapted and the frozen mean operators.

use numpy::{PyArray1, PyReadonlyArray2};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::convert::{out1, vec2};
use crate::errors::{PyMakoError, PyMakoResult};
use crate::model::PyKoopmanModel;
use mako_core::adapt::{AdaptConfig, NoiseSet};
use mako_core::control::Adaptation;
use mako_core::replay::{replay_prediction_error as core_replay, ReplayConfig, ReplayEpisode, DEFAULT_HORIZON};
use mako_core::MakoError;

/// Replay the law along `episodes` (each (X (T+1, n), U (T, m)), physical units), `tasks[i]`
/// the task of episode i. Returns per task, in ascending task order: `task`, `adapted`,
/// `frozen` (mean P-step MSE, normalized coordinates), `count` (predictions) and `ratio`.
#[pyfunction]
#[pyo3(signature = (model, episodes, tasks, law, alpha, input_weight, noise_set, eps_w, eps_v,
                    horizon=DEFAULT_HORIZON, stride=1, carry_over=true, max_steps=None))]
#[allow(clippy::too_many_arguments)]
fn replay_prediction_error<'py>(
    py: Python<'py>,
    model: &PyKoopmanModel,
    episodes: Vec<(PyReadonlyArray2<'py, f64>, PyReadonlyArray2<'py, f64>)>,
    tasks: Vec<i64>,
    law: &str,
    alpha: f64,
    input_weight: f64,
    noise_set: &str,
    eps_w: f64,
    eps_v: f64,
    horizon: usize,
    stride: usize,
    carry_over: bool,
    max_steps: Option<usize>,
) -> PyResult<Bound<'py, PyDict>> {
    let mdl = model.inner.clone();
    let law = Adaptation::from_name(law).and_then(|a| a.law(NoiseSet::from_name(noise_set)?, eps_w, eps_v)).map_err(PyMakoError::from)?;
    let mut adapt = AdaptConfig::new(law, alpha).map_err(PyMakoError::from)?;
    adapt.input_weight = input_weight;
    let cfg = ReplayConfig { adapt, horizon, stride, max_steps, carry_over };
    let tasks: Vec<usize> = tasks
        .iter()
        .map(|&t| {
            usize::try_from(t).map_err(|_| {
                PyMakoError::from(MakoError::InvalidParameter {
                    name: "tasks".into(),
                    value: t as f64,
                    reason: "task ids must be >= 0".into(),
                })
            })
        })
        .collect::<PyMakoResult<_>>()?;
    let data: Vec<(Vec<f64>, Vec<f64>)> = episodes
        .iter()
        .enumerate()
        .map(|(i, (x, u))| {
            let ((xv, xr, xc), (uv, ur, uc)) = (vec2(x), vec2(u));
            if xc != mdl.n || uc != mdl.m || xr != ur + 1 {
                return Err(PyMakoError::from(MakoError::Shape {
                    what: format!("episode {i} (X, U)"),
                    expected: format!("X (T+1, {}) and U (T, {})", mdl.n, mdl.m),
                    got: format!("X ({xr}, {xc}) and U ({ur}, {uc})"),
                }));
            }
            Ok((xv, uv))
        })
        .collect::<PyMakoResult<_>>()?;
    let out = py
        .detach(|| {
            let views: Vec<ReplayEpisode<'_>> = data.iter().map(|(x, u)| ReplayEpisode { x, u }).collect();
            core_replay(&mdl, &views, &tasks, &cfg)
        })
        .map_err(PyMakoError::from)?;
    let d = PyDict::new(py);
    d.set_item("task", PyArray1::from_vec(py, out.iter().map(|r| r.task as i64).collect()))?;
    d.set_item("adapted", out1(py, out.iter().map(|r| r.adapted).collect()))?;
    d.set_item("frozen", out1(py, out.iter().map(|r| r.frozen).collect()))?;
    d.set_item("count", PyArray1::from_vec(py, out.iter().map(|r| r.count as i64).collect()))?;
    d.set_item("ratio", out1(py, out.iter().map(|r| r.ratio()).collect()))?;
    Ok(d)
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(replay_prediction_error, m)?)?;
    Ok(())
}
