//! Long Rust calls that Ctrl-C can stop (dataset generation, closed-loop runs), and the
//! cancel token that lets Python stop runs it started on other threads.

use std::sync::Arc;

use pyo3::prelude::*;

use crate::errors::PyMakoError;

/// A flag shared by the runs it is passed to (`cancel=`): `cancel()` stops every one of
/// them at its next control step (they raise KeyboardInterrupt). Ctrl-C on the main thread
/// during a run given this token cancels it too. A run on a worker thread cannot see
/// Ctrl-C (Python delivers signals to the main thread only): the main thread cancels the
/// token instead.
#[pyclass(name = "CancelToken", module = "mako_rs._core", frozen, skip_from_py_object)]
#[derive(Clone, Default)]
pub struct PyCancelToken {
    pub inner: Arc<mako_core::Cancel>,
}

#[pymethods]
impl PyCancelToken {
    #[new]
    fn new() -> Self {
        Self::default()
    }

    fn cancel(&self) {
        self.inner.cancel()
    }

    #[getter]
    fn cancelled(&self) -> bool {
        self.inner.is_cancelled()
    }
}

/// Run `work` on a helper thread with the GIL released, checking for Ctrl-C every 50 ms:
/// a pending signal cancels the work through its token (it stops at its next check) and is
/// raised here (KeyboardInterrupt). Other Python threads keep running meanwhile.
pub fn interruptible<R: Send>(py: Python<'_>, work: impl FnOnce(&mako_core::Cancel) -> mako_core::Result<R> + Send) -> PyResult<R> {
    interruptible_with(py, None, work)
}

/// `interruptible` with an optional shared token (`CancelToken`): the work also stops
/// when another thread cancels it.
pub fn interruptible_with<R: Send>(
    py: Python<'_>,
    token: Option<&PyCancelToken>,
    work: impl FnOnce(&mako_core::Cancel) -> mako_core::Result<R> + Send,
) -> PyResult<R> {
    let cancel: Arc<mako_core::Cancel> = token.map(|t| t.inner.clone()).unwrap_or_default();
    let cancel = &*cancel;
    std::thread::scope(|s| {
        let handle = s.spawn(|| work(cancel));
        loop {
            let finished = py.detach(|| {
                let t0 = std::time::Instant::now();
                while !handle.is_finished() && t0.elapsed() < std::time::Duration::from_millis(50) {
                    std::thread::sleep(std::time::Duration::from_micros(500));
                }
                handle.is_finished()
            });
            if finished {
                break;
            }
            if let Err(e) = py.check_signals() {
                cancel.cancel();
                let _ = handle.join();
                return Err(e);
            }
        }
        match handle.join() {
            Ok(r) => r.map_err(|e| PyErr::from(PyMakoError::from(e))),
            Err(panic) => std::panic::resume_unwind(panic),
        }
    })
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyCancelToken>()
}
