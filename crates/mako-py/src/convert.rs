//! Array conversions shared by the binding modules. Inputs arrive as float64 numpy arrays
//! (the Python layer converts); non-contiguous arrays are copied. Option values travel as
//! JSON values (the core's option readers validate them).

use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};
use serde_json::{Map, Value};

use crate::errors::{PyMakoError, PyMakoResult};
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

/// The options whose values may be ±∞ (a state bound or a rate limit that is none).
const INFINITE_OK: [&str; 3] = ["x_low", "x_high", "du_max"];

/// A Python option value as JSON, for the core's validating option readers: None, bool,
/// int, float, str, lists/tuples of them, numpy scalars and arrays (through `tolist`).
/// Floats are carried exactly (no text round trip); a non-finite float is refused
/// (InvalidParameter), but ±∞ in the options of `INFINITE_OK` ("inf" / "-inf").
pub fn py_to_json(what: &str, obj: &Bound<'_, PyAny>) -> PyResult<Value> {
    if obj.is_none() {
        return Ok(Value::Null);
    }
    if obj.is_instance_of::<PyBool>() {
        return Ok(Value::Bool(obj.extract()?));
    }
    if obj.is_instance_of::<PyInt>() {
        return Ok(match obj.extract::<i64>() {
            Ok(i) => Value::from(i),
            Err(_) => Value::from(obj.extract::<u64>()?),
        });
    }
    if obj.is_instance_of::<PyFloat>() {
        let x: f64 = obj.extract()?;
        if x.is_infinite() && INFINITE_OK.contains(&what) {
            // A bound or a rate limit that is none: the core's JSON spelling of ±∞.
            return Ok(Value::String(if x > 0.0 { "inf" } else { "-inf" }.into()));
        }
        return serde_json::Number::from_f64(x)
            .map(Value::Number)
            // Out of range, as a negative weight or an α outside (0, 2): one class per kind.
            .ok_or_else(|| {
                PyMakoError::from(MakoError::InvalidParameter { name: format!("option {what}"), value: x, reason: "must be finite".into() })
                    .into()
            });
    }
    if let Ok(s) = obj.cast::<PyString>() {
        return Ok(Value::String(s.to_str()?.to_string()));
    }
    if obj.is_instance_of::<PyList>() || obj.is_instance_of::<PyTuple>() {
        return obj.try_iter()?.map(|item| py_to_json(what, &item?)).collect::<PyResult<Vec<_>>>().map(Value::Array);
    }
    if obj.hasattr("tolist")? {
        // numpy scalars and arrays
        return py_to_json(what, &obj.call_method0("tolist")?);
    }
    Err(PyMakoError::from(MakoError::InvalidConfig {
        what: format!("option {what}"),
        reason: format!("a value of type {} cannot be an option value", obj.get_type().name()?),
    })
    .into())
}

/// Keyword arguments as a JSON object of option values.
pub fn kwargs_to_json(kwargs: Option<&Bound<'_, PyDict>>) -> PyResult<Map<String, Value>> {
    let mut out = Map::new();
    for (k, v) in kwargs.into_iter().flat_map(|d| d.iter()) {
        let k: String = k.extract()?;
        let v = py_to_json(&k, &v)?;
        out.insert(k, v);
    }
    Ok(out)
}

/// A JSON value as the Python value it reads as (`json.loads` would give the same).
pub fn json_to_py<'py>(py: Python<'py>, v: &Value) -> PyResult<Bound<'py, PyAny>> {
    Ok(match v {
        Value::Null => py.None().into_bound(py),
        Value::Bool(b) => PyBool::new(py, *b).to_owned().into_any(),
        Value::Number(x) => match (x.as_u64(), x.as_i64()) {
            (Some(u), _) => u.into_pyobject(py)?.into_any(),
            (_, Some(i)) => i.into_pyobject(py)?.into_any(),
            _ => x.as_f64().unwrap_or(f64::NAN).into_pyobject(py)?.into_any(),
        },
        Value::String(s) => PyString::new(py, s).into_any(),
        Value::Array(a) => PyList::new(py, a.iter().map(|x| json_to_py(py, x)).collect::<PyResult<Vec<_>>>()?)?.into_any(),
        Value::Object(o) => json_object_to_py(py, o, o.keys().map(String::as_str))?.into_any(),
    })
}

/// The entries `keys` of a JSON object as a Python dict, in that order.
pub fn json_object_to_py<'a, 'py>(
    py: Python<'py>,
    obj: &Map<String, Value>,
    keys: impl IntoIterator<Item = &'a str>,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for k in keys {
        if let Some(v) = obj.get(k) {
            d.set_item(k, json_to_py(py, v)?)?;
        }
    }
    Ok(d)
}
