//! Gene regulatory network (SPEC §1.2), repressilator with light inputs:
//! ṁ1 = c1/(K + p3²) − c2·m1 + b1·u1, ṗ1 = c3·m1 − c4·p1 (and cyclically for 2, 3 with b2, b3),
//! one explicit Euler step of dt, then U(−σ, σ) noise per state, then clipping at 0.

use crate::rng::Rng;

const C1: f64 = 1.6;
const C2: f64 = 0.16;
const C3: f64 = 0.16;
const C4: f64 = 0.06;
const B2: f64 = 5.0;
const B3: f64 = 5.0;
const DT: f64 = 1.0;

pub fn step(x: &[f64], u: &[f64; 3], params: [f64; 2], sigma: f64, rng: &mut Rng, out: &mut [f64]) {
    let [k, b1] = params;
    let (m1, m2, m3, p1, p2, p3) = (x[0], x[1], x[2], x[3], x[4], x[5]);
    let dx = [
        C1 / (k + p3 * p3) - C2 * m1 + b1 * u[0],
        C1 / (k + p1 * p1) - C2 * m2 + B2 * u[1],
        C1 / (k + p2 * p2) - C2 * m3 + B3 * u[2],
        C3 * m1 - C4 * p1,
        C3 * m2 - C4 * p2,
        C3 * m3 - C4 * p3,
    ];
    for i in 0..6 {
        let mut v = x[i] + DT * dx[i];
        if sigma > 0.0 {
            v += rng.uniform_range(-sigma, sigma);
        }
        out[i] = v.max(0.0);
    }
}
