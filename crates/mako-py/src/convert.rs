//! Array conversions shared by the binding modules. Inputs arrive as float64 numpy arrays
//! (the Python layer converts); non-contiguous arrays are copied.

use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::prelude::*;

use crate::errors::PyMakoResult;
use mako_core::MakoError;

pub fn vec1(a: &PyReadonlyArray1<'_, f64>) -> Vec<f64> {
    a.as_array().iter().copied().collect()
}

/// Row-major copy of a 2-D array and its shape.
pub fn vec2(a: &PyReadonlyArray2<'_, f64>) -> (Vec<f64>, usize, usize) {
    let v = a.as_array();
    let (r, c) = v.dim();
    (v.iter().copied().collect(), r, c)
}

/// Row-major copy of a 2-D array that must have shape (rows, cols).
pub fn mat(a: &PyReadonlyArray2<'_, f64>, what: &str, rows: usize, cols: usize) -> PyMakoResult<Vec<f64>> {
    let (v, r, c) = vec2(a);
    if (r, c) != (rows, cols) {
        return Err(MakoError::Shape { what: what.into(), expected: format!("({rows}, {cols})"), got: format!("({r}, {c})") }.into());
    }
    Ok(v)
}

pub fn out1<'py>(py: Python<'py>, v: Vec<f64>) -> Bound<'py, PyArray1<f64>> {
    PyArray1::from_vec(py, v)
}

pub fn out2<'py>(py: Python<'py>, v: Vec<f64>, rows: usize, cols: usize) -> PyMakoResult<Bound<'py, PyArray2<f64>>> {
    let a = Array2::from_shape_vec((rows, cols), v).map_err(|e| MakoError::Shape {
        what: "output".into(),
        expected: format!("({rows}, {cols})"),
        got: e.to_string(),
    })?;
    Ok(a.into_pyarray(py))
}

pub fn check_cols(what: &str, cols: usize, expected: usize, rows: usize) -> PyMakoResult<()> {
    if cols != expected {
        return Err(MakoError::Shape { what: what.into(), expected: format!("(T, {expected})"), got: format!("({rows}, {cols})") }.into());
    }
    Ok(())
}
