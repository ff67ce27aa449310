//! The core crate's one error type. Every variant carries the context a user needs to fix
//! the input; validation happens at entry points, hot paths assume validated data.

use thiserror::Error;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum MakoError {
    #[error("unknown system {name:?}; valid systems are {valid}")]
    UnknownSystem { name: String, valid: String },

    #[error("shape mismatch for {what}: expected {expected}, got {got}")]
    Shape { what: String, expected: String, got: String },

    #[error("{what} contains a non-finite value (NaN or inf) at index {index}")]
    NonFinite { what: String, index: usize },

    #[error("invalid parameter {name} = {value}: {reason}")]
    InvalidParameter { name: String, value: f64, reason: String },

    #[error("invalid configuration {what}: {reason}")]
    InvalidConfig { what: String, reason: String },

    #[error("model file {path}: {reason}")]
    ModelFormat { path: String, reason: String },

    #[error("I/O error on {path}: {reason}")]
    Io { path: String, reason: String },

    #[error("solver failure: {reason}")]
    Solver { reason: String },

    /// A long call was cancelled (Ctrl-C in Python) through its `Cancel` token.
    #[error("interrupted")]
    Interrupted,
}

/// A cancellation token for long calls (dataset generation, closed-loop runs): the caller
/// sets it from another thread; the work checks it between steps and returns
/// `MakoError::Interrupted`.
#[derive(Debug, Default)]
pub struct Cancel(std::sync::atomic::AtomicBool);

impl Cancel {
    pub fn new() -> Self {
        Cancel::default()
    }
    pub fn cancel(&self) {
        self.0.store(true, std::sync::atomic::Ordering::Relaxed)
    }
    pub fn is_cancelled(&self) -> bool {
        self.0.load(std::sync::atomic::Ordering::Relaxed)
    }
    /// `Err(Interrupted)` once cancelled.
    pub fn check(&self) -> Result<()> {
        if self.is_cancelled() {
            Err(MakoError::Interrupted)
        } else {
            Ok(())
        }
    }
}

pub type Result<T> = std::result::Result<T, MakoError>;

/// The error for an unknown name of a configuration enum (each enum parses and prints its
/// own canonical names, next to its definition).
pub fn bad_name(what: &str, got: &str, valid: &str) -> MakoError {
    MakoError::InvalidConfig { what: what.into(), reason: format!("unknown value {got:?}; valid: {valid}") }
}

/// Check that `v` has `expected` entries.
pub fn check_len(what: &str, v: &[f64], expected: usize) -> Result<()> {
    if v.len() != expected {
        return Err(MakoError::Shape { what: what.to_string(), expected: format!("({expected},)"), got: format!("({},)", v.len()) });
    }
    Ok(())
}

/// Reject NaN and infinities with the index of the first offender.
pub fn check_finite(what: &str, v: &[f64]) -> Result<()> {
    match v.iter().position(|x| !x.is_finite()) {
        Some(index) => Err(MakoError::NonFinite { what: what.to_string(), index }),
        None => Ok(()),
    }
}

/// Length and finiteness together: the usual entry-point check for a vector.
pub fn check_vec(what: &str, v: &[f64], expected: usize) -> Result<()> {
    check_len(what, v, expected)?;
    check_finite(what, v)
}
