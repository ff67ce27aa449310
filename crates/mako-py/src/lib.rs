//! PyO3 bindings for mako-core. Each exposed function converts its arguments, calls one core
//! function and converts the result back; errors map to the `mako_rs.exceptions` hierarchy.

use pyo3::prelude::*;

mod control;
mod convert;
mod errors;
mod interrupt;
mod model;
mod plant;
mod python_plant;
mod replay;
mod runner;

/// The matvec kernel this process uses ("avx2_fma" | "portable"); part of a sweep cell's
/// engine fingerprint, since the two paths round differently.
#[pyfunction]
fn kernel_path() -> &'static str {
    mako_core::linalg::kernel_path()
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    errors::register(m)?;
    plant::register(m)?;
    model::register(m)?;
    control::register(m)?;
    replay::register(m)?;
    interrupt::register(m)?;
    runner::register(m)?;
    python_plant::register(m)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    // One home per constant: Python reads these from the core instead of restating them.
    m.add("SYSTEMS", mako_core::System::ALL.iter().map(|s| s.name()).collect::<Vec<_>>())?;
    m.add("WINDOW", mako_core::dataset::WINDOW)?;
    m.add("MAX_HORIZON", mako_core::mpc::MAX_HORIZON)?;
    m.add_function(wrap_pyfunction!(kernel_path, m)?)?;
    Ok(())
}
