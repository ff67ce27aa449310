//! Long Rust calls that Ctrl-C can stop (dataset generation, closed-loop runs).

use pyo3::prelude::*;

use crate::errors::PyMakoError;

/// Run `work` on a helper thread with the GIL released, checking for Ctrl-C every 50 ms:
/// a pending signal cancels the work through its token (it stops at its next check) and is
/// raised here (KeyboardInterrupt). Other Python threads keep running meanwhile.
pub fn interruptible<R: Send>(py: Python<'_>, work: impl FnOnce(&mako_core::Cancel) -> mako_core::Result<R> + Send) -> PyResult<R> {
    let cancel = mako_core::Cancel::new();
    std::thread::scope(|s| {
        let handle = s.spawn(|| work(&cancel));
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
