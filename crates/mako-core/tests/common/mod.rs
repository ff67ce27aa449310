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

/// A random lifted model ĝ_{t+1} = Âĝ_t + B̂ū_t, y_t = Ĉĝ_t (row-major): Â = s·(orthogonal) +
/// small noise, s drawn from `spectral`, B̂ with entries of scale `b_scale`.
#[allow(dead_code)]
pub struct LinModel {
    pub h: usize,
    pub m: usize,
    pub n: usize,
    pub a: Vec<f64>,
    pub b: Vec<f64>,
    pub c: Vec<f64>,
}

#[allow(dead_code)]
pub fn lin_model(rng: &mut Rng, h: usize, m: usize, n: usize, spectral: (f64, f64), b_scale: f64) -> LinModel {
    let q = orthogonal(rng, h);
    let s = rng.uniform_range(spectral.0, spectral.1);
    let a = q.iter().map(|v| s * v + 0.05 / (h as f64).sqrt() * rng.normal()).collect();
    LinModel { h, m, n, a, b: randn(rng, h * m, b_scale), c: randn(rng, n * h, 1.0 / (h as f64).sqrt()) }
}

/// Predictions y_t = Ĉĝ_t for t = 1..H by plain rollout (row t−1).
#[allow(dead_code)]
pub fn rollout(md: &LinModel, g0: &[f64], u: &[f64], hz: usize) -> Vec<Vec<f64>> {
    let (h, m, n) = (md.h, md.m, md.n);
    let mut g = g0.to_vec();
    let mut ys = Vec::new();
    for t in 0..hz {
        let gn: Vec<f64> = (0..h)
            .map(|i| (0..h).map(|l| md.a[i * h + l] * g[l]).sum::<f64>() + (0..m).map(|j| md.b[i * m + j] * u[t * m + j]).sum::<f64>())
            .collect();
        g = gn;
        ys.push((0..n).map(|i| (0..h).map(|l| md.c[i * h + l] * g[l]).sum()).collect());
    }
    ys
}
