//! Reactor–separator process (SPEC §1.3): two CSTRs and a flash separator with recycle,
//! A→B→C. One control step of 0.005 h is 5 explicit Euler substeps of 0.001 h; with noise,
//! each substep adds e·0.001, e ~ N(0, diag(kw²)) clipped to ±bw.

use crate::rng::Rng;

const F10: f64 = 5.04;
const F20: f64 = 5.04;
const FR: f64 = 50.4;
const FP: f64 = 0.504;
const V1: f64 = 1.0;
const V2: f64 = 0.5;
const V3: f64 = 1.0;
const E1: f64 = 5e4;
const E2: f64 = 6e4;
const K1: f64 = 2.77e3 * 3600.0;
const K2: f64 = 2.6e3 * 3600.0;
const DH1: f64 = -6e4 / 0.25;
const DH2: f64 = -7e4 / 0.25;
const ALPHA_A: f64 = 3.5;
const ALPHA_B: f64 = 1.0;
const ALPHA_C: f64 = 0.5;
const CP: f64 = 4.2e3;
const R: f64 = 8.314;
const RHO: f64 = 1000.0;
const XA10: f64 = 1.0;
const XA20: f64 = 1.0;
const XB10: f64 = 0.0;
const XB20: f64 = 0.0;
const HVAP1: f64 = -35.3e3 * 2e3;
const HVAP2: f64 = -15.7e3 * 2e3;
const HVAP3: f64 = -40.68e3 * 2e3;
const SUBSTEP: f64 = 0.001;
const SUBSTEPS: usize = 5;
const KW: [f64; 3] = [0.005, 0.005, 0.01];
const BW: [f64; 3] = [0.05, 0.05, 5.0];

pub const X_S: [f64; 9] = [0.1763, 0.6731, 480.3165, 0.1965, 0.6536, 472.7863, 0.0651, 0.6703, 474.8877];
pub const Q_STEADY: [f64; 3] = [2.9e9, 1.0e9, 2.9e9];
/// Mass-fraction components the stage cost and Q weight.
pub const FRACTIONS: [usize; 6] = [0, 1, 3, 4, 6, 7];

/// Operating input u_s = 1.12·Q_steady.
pub fn u_s() -> [f64; 3] {
    Q_STEADY.map(|q| 1.12 * q)
}

/// Input box upper bound 1.5·u_s.
pub fn u_high() -> [f64; 3] {
    u_s().map(|u| 1.5 * u)
}

fn derivative(x: &[f64; 9], q: &[f64; 3], t10: f64, t20: f64) -> [f64; 9] {
    let [xa1, xb1, t1, xa2, xb2, t2, xa3, xb3, t3] = *x;
    let r1 = |t: f64| K1 * (-E1 / (R * t)).exp();
    let r2 = |t: f64| K2 * (-E2 / (R * t)).exp();
    let xc3 = 1.0 - xa3 - xb3;
    let s = ALPHA_A * xa3 + ALPHA_B * xb3 + ALPHA_C * xc3;
    let xar = ALPHA_A * xa3 / s;
    let xbr = ALPHA_B * xb3 / s;
    let xcr = ALPHA_C * xc3 / s;
    let f1 = F10 + FR;
    let f2 = f1 + F20;
    let (r1t1, r2t1, r1t2, r2t2) = (r1(t1), r2(t1), r1(t2), r2(t2));
    [
        F10 * (XA10 - xa1) / V1 + FR * (xar - xa1) / V1 - r1t1 * xa1,
        F10 * (XB10 - xb1) / V1 + FR * (xbr - xb1) / V1 + r1t1 * xa1 - r2t1 * xb1,
        F10 * (t10 - t1) / V1 + FR * (t3 - t1) / V1 - DH1 * r1t1 * xa1 / CP - DH2 * r2t1 * xb1 / CP + q[0] / (RHO * CP * V1),
        f1 * (xa1 - xa2) / V2 + F20 * (XA20 - xa2) / V2 - r1t2 * xa2,
        f1 * (xb1 - xb2) / V2 + F20 * (XB20 - xb2) / V2 + r1t2 * xa2 - r2t2 * xb2,
        f1 * (t1 - t2) / V2 + F20 * (t20 - t2) / V2 - DH1 * r1t2 * xa2 / CP - DH2 * r2t2 * xb2 / CP + q[1] / (RHO * CP * V2),
        f2 * (xa2 - xa3) / V3 - (FR + FP) * (xar - xa3) / V3,
        f2 * (xb2 - xb3) / V3 - (FR + FP) * (xbr - xb3) / V3,
        f2 * (t2 - t3) / V3 + q[2] / (RHO * CP * V3) + (FR + FP) * (xar * HVAP1 + xbr * HVAP2 + xcr * HVAP3) / (RHO * CP * V3),
    ]
}

pub fn step(x: &[f64], q: &[f64; 3], params: [f64; 2], mut rng: Option<&mut Rng>, out: &mut [f64]) {
    let [t10, t20] = params;
    let mut s: [f64; 9] = [0.0; 9];
    s.copy_from_slice(x);
    for _ in 0..SUBSTEPS {
        let d = derivative(&s, q, t10, t20);
        for i in 0..9 {
            s[i] += SUBSTEP * d[i];
        }
        if let Some(r) = rng.as_deref_mut() {
            for i in 0..9 {
                let e = (KW[i % 3] * r.normal()).clamp(-BW[i % 3], BW[i % 3]);
                s[i] += e * SUBSTEP;
            }
        }
    }
    out.copy_from_slice(&s);
}

pub fn cost(x: &[f64]) -> f64 {
    FRACTIONS.iter().map(|&d| (x[d] - X_S[d]).powi(2)).sum::<f64>().sqrt()
}
