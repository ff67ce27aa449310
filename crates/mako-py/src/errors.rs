//! Core errors → Python exceptions, through a local newtype (as polars does).

use mako_core::MakoError;
use pyo3::exceptions::PyException;
use pyo3::prelude::*;

pyo3::create_exception!(mako_rs._core, MakoBaseError, PyException, "Base of every mako error.");
pyo3::create_exception!(mako_rs._core, UnknownSystemError, MakoBaseError, "No such system.");
pyo3::create_exception!(mako_rs._core, ShapeError, MakoBaseError, "An array has the wrong shape.");
pyo3::create_exception!(mako_rs._core, NonFiniteError, MakoBaseError, "NaN or inf in an input.");
pyo3::create_exception!(mako_rs._core, InvalidParameterError, MakoBaseError, "A physical parameter out of range.");
pyo3::create_exception!(mako_rs._core, ConfigError, MakoBaseError, "An invalid configuration value.");
pyo3::create_exception!(mako_rs._core, ModelFormatError, MakoBaseError, "A model file that cannot be used.");
pyo3::create_exception!(mako_rs._core, SolverError, MakoBaseError, "A solver could not be set up.");
pyo3::create_exception!(mako_rs._core, MakoIOError, MakoBaseError, "A file could not be read or written.");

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
            MakoError::Io { .. } => MakoIOError::new_err(msg),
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
    m.add("MakoIOError", py.get_type::<MakoIOError>())?;
    Ok(())
}
