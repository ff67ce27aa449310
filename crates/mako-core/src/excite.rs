//! Excitation for identification (`excitation` of the controller options): a bounded dither
//! on an input that the plan has held at a bound.
//!
//! An input held at a bound is a constant, and a constant input is collinear with the lifted
//! model's constant: the closed-loop data then hold no information on B along that input,
//! and no adaptation law can learn what the input does. After a parameter jump that needs
//! the input at the other bound, the plan keeps it where it was (the reactor's `param_step`
//! at (400, 400) → (200, 200), docs/studies/adaptation_law.md). The dither moves such an
//! input inward, on a pseudo-random half of the steps, by `excitation` × its range, once it
//! has sat at a bound for `HOLD_STEPS` steps; an input inside its box is never touched, so
//! a plan that does not saturate pays nothing.
//!
//! Per step: m comparisons and at most one draw, no allocation.

use crate::error::{MakoError, Result};
use crate::rng::Rng;

/// Steps an input must sit at a bound before it is dithered.
pub(crate) const HOLD_STEPS: u32 = 10;
/// The dither's seed (fixed: the same history gives the same inputs).
const SEED: u64 = 0x6d61_6b6f_6469_7468;

/// `excitation` in range: finite, in [0, 0.5].
pub(crate) fn validate(excitation: f64) -> Result<()> {
    if !(excitation.is_finite() && (0.0..=0.5).contains(&excitation)) {
        return Err(MakoError::InvalidParameter {
            name: "excitation".into(),
            value: excitation,
            reason: "must lie in [0, 0.5] (a fraction of each input's range)".into(),
        });
    }
    Ok(())
}

/// The dither of one controller (normalized input box `lo`, `hi`).
#[derive(Clone, Debug)]
pub(crate) struct Dither {
    amplitude: f64,
    held: Vec<u32>,
    rng: Rng,
}

impl Dither {
    pub(crate) fn new(excitation: f64, m: usize) -> Self {
        Dither { amplitude: excitation, held: vec![0; m], rng: Rng::new(SEED) }
    }

    /// Whether it acts (`excitation` > 0).
    pub(crate) fn enabled(&self) -> bool {
        self.amplitude > 0.0
    }

    /// An episode starts: no input has been held yet.
    pub(crate) fn restart(&mut self) {
        self.held.iter_mut().for_each(|h| *h = 0);
    }

    /// Dither `u` (normalized, already clamped to [lo, hi]) in place; true when it moved an
    /// input.
    pub(crate) fn apply(&mut self, u: &mut [f64], lo: &[f64], hi: &[f64]) -> bool {
        let mut moved = false;
        for i in 0..u.len() {
            let span = hi[i] - lo[i];
            let tol = 1e-9 * span;
            let side = if u[i] <= lo[i] + tol {
                1.0
            } else if u[i] >= hi[i] - tol {
                -1.0
            } else {
                self.held[i] = 0;
                continue;
            };
            self.held[i] = self.held[i].saturating_add(1);
            if self.held[i] > HOLD_STEPS && self.rng.next_u64() & 1 == 1 {
                u[i] += side * self.amplitude * span;
                moved = true;
            }
        }
        moved
    }
}
