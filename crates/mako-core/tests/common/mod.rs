//! Shared by the integration tests that check the no-allocation promises: a global
//! allocator that counts allocations per thread (so parallel tests do not disturb each
//! other), and the random-matrix helpers of the property tests. Each test binary that uses
//! it declares `mod common;`.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use mako_core::rng::Rng;

pub struct Counting;

thread_local! { static ALLOCS: Cell<usize> = const { Cell::new(0) }; }

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, s: usize) -> *mut u8 {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(p, l, s) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocations made by this thread so far.
pub fn allocs() -> usize {
    ALLOCS.with(|c| c.get())
}

/// `len` independent N(0, scale²) draws.
#[allow(dead_code)] // not every test binary uses every helper
pub fn randn(rng: &mut Rng, len: usize, scale: f64) -> Vec<f64> {
    (0..len).map(|_| scale * rng.normal()).collect()
}

/// A random orthogonal h×h matrix, row-major (Gram–Schmidt on a Gaussian one).
#[allow(dead_code)]
pub fn orthogonal(rng: &mut Rng, h: usize) -> Vec<f64> {
    let mut q = randn(rng, h * h, 1.0);
    for i in 0..h {
        for j in 0..i {
            let d: f64 = (0..h).map(|k| q[i * h + k] * q[j * h + k]).sum();
            for k in 0..h {
                q[i * h + k] -= d * q[j * h + k];
            }
        }
        let norm = (0..h).map(|k| q[i * h + k].powi(2)).sum::<f64>().sqrt();
        (0..h).for_each(|k| q[i * h + k] /= norm);
    }
    q
}
