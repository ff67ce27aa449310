//! Core errors → Python exceptions, through a local newtype (as polars does).

use mako_core::MakoError;
use pyo3::exceptions::{PyException, PyOSError};
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyDict, PyTuple, PyType};

pyo3::create_exception!(mako_rs._core, MakoBaseError, PyException, "Base of every mako error.");
pyo3::create_exception!(mako_rs._core, UnknownSystemError, MakoBaseError, "No such system.");
pyo3::create_exception!(mako_rs._core, ShapeError, MakoBaseError, "An array has the wrong shape.");
pyo3::create_exception!(mako_rs._core, NonFiniteError, MakoBaseError, "NaN or inf in an input.");
pyo3::create_exception!(mako_rs._core, InvalidParameterError, MakoBaseError, "A physical parameter out of range.");
pyo3::create_exception!(mako_rs._core, ConfigError, MakoBaseError, "An invalid configuration value.");
pyo3::create_exception!(mako_rs._core, ModelFormatError, MakoBaseError, "A model file that cannot be used.");
pyo3::create_exception!(mako_rs._core, SolverError, MakoBaseError, "A solver could not be set up.");

/// `MakoIOError(MakoError, OSError)`: an I/O problem is caught by `except OSError` like any
/// other, and by `except MakoError` like every mako error. `create_exception!` takes one
/// base, so the class is made by `type()` once, here, and raised by Rust and Python alike.
static IO_ERROR: PyOnceLock<Py<PyType>> = PyOnceLock::new();

fn io_error_type(py: Python<'_>) -> PyResult<&Bound<'_, PyType>> {
    IO_ERROR
        .get_or_try_init(py, || -> PyResult<Py<PyType>> {
            let bases = PyTuple::new(py, [py.get_type::<MakoBaseError>(), py.get_type::<PyOSError>()])?;
            let ns = PyDict::new(py);
            ns.set_item("__module__", "mako_rs._core")?;
            ns.set_item("__doc__", "A file could not be read or written (also an OSError).")?;
            let ty = py.get_type::<PyType>().call1(("MakoIOError", bases, ns))?;
            Ok(ty.cast_into::<PyType>()?.unbind())
        })
        .map(|t| t.bind(py))
}

pub struct PyMakoError(pub MakoError);

impl From<MakoError> for PyMakoError {
    fn from(e: MakoError) -> Self {
        PyMakoError(e)
    }
}

impl From<PyMakoError> for PyErr {
    fn from(e: PyMakoError) -> PyErr {
        let msg = e.0.to_string();
        match e.0 {
            MakoError::UnknownSystem { .. } => UnknownSystemError::new_err(msg),
            MakoError::Shape { .. } => ShapeError::new_err(msg),
            MakoError::NonFinite { .. } => NonFiniteError::new_err(msg),
            MakoError::InvalidParameter { .. } => InvalidParameterError::new_err(msg),
            MakoError::InvalidConfig { .. } => ConfigError::new_err(msg),
            MakoError::ModelFormat { .. } => ModelFormatError::new_err(msg),
            MakoError::Io { .. } => Python::attach(|py| match io_error_type(py) {
                Ok(ty) => PyErr::from_type(ty.clone(), msg),
                Err(e) => e,
            }),
            MakoError::Solver { .. } => SolverError::new_err(msg),
            MakoError::Interrupted => pyo3::exceptions::PyKeyboardInterrupt::new_err(msg),
        }
    }
}

pub type PyMakoResult<T> = Result<T, PyMakoError>;

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("MakoError", py.get_type::<MakoBaseError>())?;
    m.add("UnknownSystemError", py.get_type::<UnknownSystemError>())?;
    m.add("ShapeError", py.get_type::<ShapeError>())?;
    m.add("NonFiniteError", py.get_type::<NonFiniteError>())?;
    m.add("InvalidParameterError", py.get_type::<InvalidParameterError>())?;
    m.add("ConfigError", py.get_type::<ConfigError>())?;
    m.add("ModelFormatError", py.get_type::<ModelFormatError>())?;
    m.add("SolverError", py.get_type::<SolverError>())?;
    m.add("MakoIOError", io_error_type(py)?)?;
    Ok(())
}
