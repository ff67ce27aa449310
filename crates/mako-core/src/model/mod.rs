//! The trained Koopman model (SPEC §3): the encoder ψ and the operators of each training
//! task. The file format and its loader live in `format` (docs/model_format.md).
//!
//! Encoder, with x̄ = (x − x_mean) / x_std and ReLU(z) = max(z, 0):
//!
//! ```text
//! z_0 = x̄,   z_{i+1} = ReLU(W_i z_i + b_i)  (i < L-1),   ψ(x̄) = z_L = W_{L-1} z_{L-1} + b_{L-1}
//! ```
//!
//! Dynamics of task i in normalized coordinates (column vectors): g_0 = ψ(x̄_0),
//! g_{t+1} = A_i g_t + B_i ū_t, x̂_t = C_i g_t, with ū = (u − u_mean) / u_std.
//!
//! Weights and operators are stored F32 in the file and converted once to f64 at load; all
//! matrices are kept row-major (numpy / torch / safetensors order).

mod format;

pub use format::{FORMAT_NAME, FORMAT_VERSION, MIN_STD};

use std::collections::BTreeMap;

use crate::error::{check_vec, MakoError, Result};

/// The state-inclusive lifted model of the `rls` law (`crate::rls`): z = [x̄; ψ(x̄); 1] of
/// dimension p = n + h + 1, z⁺ ≈ A z + B ū, x̄ = [I 0 0] z, fitted by ridge least squares on
/// the meta-training data after training (`mako_rs.lifted`). The constant's row of A is e_pᵀ
/// and of B zero.
#[derive(Debug, Clone, PartialEq)]
pub struct LiftedOperators {
    /// (p, p) row-major.
    pub a: Vec<f64>,
    /// (p, m) row-major.
    pub b: Vec<f64>,
    /// (p + m, p + m): the second moment ZᵀZ/N of the fit's regressors [z; ū], from which
    /// the RLS prior is built (`rls::prior_covariance`).
    pub moment: Vec<f64>,
}

/// One `nn.Linear` layer of the encoder: y = W x + b, W row-major (out_dim × in_dim).
#[derive(Debug, Clone, PartialEq)]
pub struct EncoderLayer {
    pub in_dim: usize,
    pub out_dim: usize,
    /// Row-major (out_dim, in_dim).
    pub weight: Vec<f64>,
    /// (out_dim,).
    pub bias: Vec<f64>,
}

impl EncoderLayer {
    /// out = W x + b, then ReLU if `relu`. `x.len() == in_dim`, `out.len() == out_dim`.
    #[inline]
    fn forward(&self, x: &[f64], out: &mut [f64], relu: bool) {
        let out = &mut out[..self.out_dim];
        crate::linalg::matvec(&self.weight, self.out_dim, self.in_dim, &x[..self.in_dim], out);
        for (o, b) in out.iter_mut().zip(&self.bias) {
            let s = *o + b;
            *o = if relu && s < 0.0 { 0.0 } else { s };
        }
    }
}

/// Work buffers for the encoder, sized for one model by [`KoopmanModel::scratch`]; reusing
/// one across calls makes [`KoopmanModel::encode_into`] allocation-free.
#[derive(Debug, Clone)]
pub struct EncoderScratch {
    cur: Vec<f64>,
    next: Vec<f64>,
}

/// A trained (meta-)Koopman model: encoder ψ, per-task operators and normalization.
///
/// Fields are public for reading; everything was validated at load (see the module docs).
/// Code that builds or edits a model by hand should call [`KoopmanModel::check`] afterwards:
/// the hot paths (`encode_into`, …) assume consistent shapes.
#[derive(Debug, Clone, PartialEq)]
pub struct KoopmanModel {
    /// `system` metadata (`cartpole`, `grn`, `reactor_separator`).
    pub system: String,
    /// `kind` metadata (`mako` or `desko`).
    pub kind: String,
    /// State dimension.
    pub n: usize,
    /// Input dimension.
    pub m: usize,
    /// Lifted (Koopman) dimension.
    pub h: usize,
    /// Number of tasks N (operator sets).
    pub num_tasks: usize,
    /// `[d_0 = n, …, d_L = h]`.
    pub encoder_widths: Vec<usize>,
    /// L layers; ReLU after all but the last.
    pub encoder: Vec<EncoderLayer>,
    /// (N, h, h) row-major: task i's A is `a[i*h*h..(i+1)*h*h]`.
    pub a: Vec<f64>,
    /// (N, h, m) row-major.
    pub b: Vec<f64>,
    /// (N, n, h) row-major.
    pub c: Vec<f64>,
    pub x_mean: Vec<f64>,
    pub x_std: Vec<f64>,
    pub u_mean: Vec<f64>,
    pub u_std: Vec<f64>,
    /// The whole `__metadata__` map, verbatim.
    pub metadata: BTreeMap<String, String>,
    /// The lifted model of the `rls` law, when the file carries one (`lifted.*` tensors).
    pub lifted: Option<LiftedOperators>,
    /// Where the model came from (file path, or the label given to `from_bytes`).
    pub path: String,
}

impl KoopmanModel {
    // -----------------------------------------------------------------------------------
    // Encoder
    // -----------------------------------------------------------------------------------

    /// Work buffers sized for this model's encoder.
    pub fn scratch(&self) -> EncoderScratch {
        let wmax = self.encoder_widths.iter().copied().max().unwrap_or(0);
        EncoderScratch { cur: vec![0.0; wmax], next: vec![0.0; wmax] }
    }

    /// out = ψ((x − x_mean) / x_std) for a state `x` in physical units. No allocation.
    /// Hot path: `x.len() == n`, `out.len() == h`, `scratch` from [`Self::scratch`] (panics
    /// on a too-small scratch or out; not validated beyond debug assertions).
    pub fn encode_into(&self, x: &[f64], scratch: &mut EncoderScratch, out: &mut [f64]) {
        debug_assert_eq!(x.len(), self.n);
        debug_assert_eq!(out.len(), self.h);
        self.normalize_x(x, &mut scratch.cur[..self.n]);
        self.run_encoder(scratch, out);
    }

    /// out = ψ(x̄) for an already-normalized state x̄. No allocation; same contract as
    /// [`Self::encode_into`].
    pub fn encode_normalized_into(&self, xbar: &[f64], scratch: &mut EncoderScratch, out: &mut [f64]) {
        debug_assert_eq!(xbar.len(), self.n);
        debug_assert_eq!(out.len(), self.h);
        scratch.cur[..self.n].copy_from_slice(&xbar[..self.n]);
        self.run_encoder(scratch, out);
    }

    /// The MLP on the input held in `scratch.cur[..n]`.
    fn run_encoder(&self, scratch: &mut EncoderScratch, out: &mut [f64]) {
        let EncoderScratch { cur, next } = scratch;
        let last = self.encoder.len() - 1;
        for (i, layer) in self.encoder.iter().enumerate() {
            if i == last {
                layer.forward(&cur[..layer.in_dim], out, false);
            } else {
                layer.forward(&cur[..layer.in_dim], &mut next[..layer.out_dim], true);
                std::mem::swap(cur, next);
            }
        }
    }

    /// ψ(x̄) for a physical-units state `x`, validated (length n, finite). Allocates.
    pub fn encode(&self, x: &[f64]) -> Result<Vec<f64>> {
        check_vec("x", x, self.n)?;
        let mut scratch = self.scratch();
        let mut out = vec![0.0; self.h];
        self.encode_into(x, &mut scratch, &mut out);
        Ok(out)
    }

    /// ψ(x̄) for an already-normalized state, validated (length n, finite). Allocates.
    pub fn encode_normalized(&self, xbar: &[f64]) -> Result<Vec<f64>> {
        check_vec("xbar", xbar, self.n)?;
        let mut scratch = self.scratch();
        let mut out = vec![0.0; self.h];
        self.encode_normalized_into(xbar, &mut scratch, &mut out);
        Ok(out)
    }

    // -----------------------------------------------------------------------------------
    // Normalization (row-wise: x may hold several states back to back, len a multiple of n)
    // -----------------------------------------------------------------------------------

    /// out = (x − x_mean) / x_std, row by row (`x.len()` a multiple of n, `out` as long).
    pub fn normalize_x(&self, x: &[f64], out: &mut [f64]) {
        affine_rows(x, out, &self.x_mean, &self.x_std, false);
    }

    /// out = x̄ · x_std + x_mean, row by row.
    pub fn denormalize_x(&self, xbar: &[f64], out: &mut [f64]) {
        affine_rows(xbar, out, &self.x_mean, &self.x_std, true);
    }

    /// out = (u − u_mean) / u_std, row by row (`u.len()` a multiple of m).
    pub fn normalize_u(&self, u: &[f64], out: &mut [f64]) {
        affine_rows(u, out, &self.u_mean, &self.u_std, false);
    }

    /// out = ū · u_std + u_mean, row by row.
    pub fn denormalize_u(&self, ubar: &[f64], out: &mut [f64]) {
        affine_rows(ubar, out, &self.u_mean, &self.u_std, true);
    }

    // -----------------------------------------------------------------------------------
    // Operators
    // -----------------------------------------------------------------------------------

    /// The lifted dimension p = n + h + 1 of the `rls` law's model.
    pub fn lifted_dim(&self) -> usize {
        self.n + self.h + 1
    }

    /// Means over the N tasks of A (h×h), B (h×m), C (n×h), row-major.
    pub fn mean_operators(&self) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let mean = |all: &[f64], size: usize| -> Vec<f64> {
            let mut acc = vec![0.0; size];
            for task in all.chunks_exact(size) {
                for (s, v) in acc.iter_mut().zip(task) {
                    *s += v;
                }
            }
            let inv = 1.0 / self.num_tasks as f64;
            acc.iter_mut().for_each(|s| *s *= inv);
            acc
        };
        let (n, m, h) = (self.n, self.m, self.h);
        (mean(&self.a, h * h), mean(&self.b, h * m), mean(&self.c, n * h))
    }

    /// Task i's (A, B, C), row-major h×h, h×m, n×h slices into the model.
    pub fn task_operators(&self, task: usize) -> Result<(&[f64], &[f64], &[f64])> {
        if task >= self.num_tasks {
            return Err(MakoError::InvalidParameter {
                name: "task".to_string(),
                value: task as f64,
                reason: format!("the model has {} tasks (0..{})", self.num_tasks, self.num_tasks),
            });
        }
        let (n, m, h) = (self.n, self.m, self.h);
        Ok((
            &self.a[task * h * h..(task + 1) * h * h],
            &self.b[task * h * m..(task + 1) * h * m],
            &self.c[task * n * h..(task + 1) * n * h],
        ))
    }

    /// Multi-step prediction with task `task`'s operators, entirely in normalized
    /// coordinates: `xbar0` (n,) is a normalized state, `ubar` (T×m, row-major) normalized
    /// inputs. g_0 = ψ(x̄_0), g_{t+1} = A g_t + B ū_t, x̂_{t+1} = C g_{t+1}; returns
    /// x̂_1..x̂_T as T×n row-major normalized states (the torch model's rollout output).
    pub fn predict(&self, task: usize, xbar0: &[f64], ubar: &[f64]) -> Result<Vec<f64>> {
        let (a, b, c) = self.task_operators(task)?;
        check_vec("xbar0", xbar0, self.n)?;
        if ubar.len() % self.m != 0 {
            return Err(MakoError::Shape {
                what: "ubar".to_string(),
                expected: format!("(T, {}) flattened", self.m),
                got: format!("({},)", ubar.len()),
            });
        }
        crate::error::check_finite("ubar", ubar)?;
        let (n, m, h) = (self.n, self.m, self.h);
        let steps = ubar.len() / m;
        let mut g = self.encode_normalized(xbar0)?;
        let mut g_next = vec![0.0; h];
        let mut out = vec![0.0; steps * n];
        for (u, xhat) in ubar.chunks_exact(m).zip(out.chunks_exact_mut(n)) {
            for ((gn, arow), brow) in g_next.iter_mut().zip(a.chunks_exact(h)).zip(b.chunks_exact(m)) {
                let mut s = 0.0;
                for (aij, gj) in arow.iter().zip(&g) {
                    s += aij * gj;
                }
                for (bij, uj) in brow.iter().zip(u) {
                    s += bij * uj;
                }
                *gn = s;
            }
            std::mem::swap(&mut g, &mut g_next);
            for (xi, crow) in xhat.iter_mut().zip(c.chunks_exact(h)) {
                *xi = crow.iter().zip(&g).map(|(cij, gj)| cij * gj).sum();
            }
        }
        Ok(out)
    }

    /// [`Self::predict`] in physical units: normalizes `x0` and `us` (T×m), rolls out and
    /// denormalizes the T×n predicted states.
    pub fn predict_physical(&self, task: usize, x0: &[f64], us: &[f64]) -> Result<Vec<f64>> {
        check_vec("x0", x0, self.n)?;
        if us.len() % self.m != 0 {
            return Err(MakoError::Shape {
                what: "us".to_string(),
                expected: format!("(T, {}) flattened", self.m),
                got: format!("({},)", us.len()),
            });
        }
        let mut xbar0 = vec![0.0; self.n];
        self.normalize_x(x0, &mut xbar0);
        let mut ubar = vec![0.0; us.len()];
        self.normalize_u(us, &mut ubar);
        let pred = self.predict(task, &xbar0, &ubar)?;
        let mut out = vec![0.0; pred.len()];
        self.denormalize_x(&pred, &mut out);
        Ok(out)
    }
}

/// Row-wise affine map: out = (v − mean) / std, or its inverse v · std + mean.
fn affine_rows(v: &[f64], out: &mut [f64], mean: &[f64], std: &[f64], inverse: bool) {
    let d = mean.len();
    debug_assert_eq!(v.len() % d, 0);
    debug_assert_eq!(out.len(), v.len());
    for (vr, or) in v.chunks_exact(d).zip(out.chunks_exact_mut(d)) {
        for ((o, x), (mu, s)) in or.iter_mut().zip(vr).zip(mean.iter().zip(std)) {
            *o = if inverse { x * s + mu } else { (x - mu) / s };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// n = 2, m = 1, h = 2, widths [2, 3, 2], two tasks, hand-picked numbers.
    fn tiny() -> KoopmanModel {
        KoopmanModel {
            system: "toy".into(), // not a shipped system: its dimensions are free
            kind: "mako".into(),
            n: 2,
            m: 1,
            h: 2,
            num_tasks: 2,
            encoder_widths: vec![2, 3, 2],
            encoder: vec![
                EncoderLayer { in_dim: 2, out_dim: 3, weight: vec![1.0, 0.0, 0.0, 1.0, -1.0, -1.0], bias: vec![0.0, 0.5, 0.0] },
                EncoderLayer { in_dim: 3, out_dim: 2, weight: vec![1.0, 1.0, 1.0, 2.0, 0.0, -1.0], bias: vec![0.1, -0.2] },
            ],
            a: vec![1.0, 0.0, 0.0, 1.0, 0.0, 1.0, 1.0, 0.0],
            b: vec![1.0, 0.0, 0.0, 2.0],
            c: vec![1.0, 0.0, 0.0, 1.0, 2.0, 0.0, 0.0, 2.0],
            x_mean: vec![1.0, -1.0],
            x_std: vec![2.0, 0.5],
            u_mean: vec![0.5],
            u_std: vec![4.0],
            metadata: BTreeMap::new(),
            path: "tiny".into(),
            lifted: None,
        }
    }

    #[test]
    fn tiny_is_consistent() {
        tiny().check().unwrap();
    }

    #[test]
    fn shipped_system_names_must_match_dimensions_and_std_must_be_sane() {
        let mut m = tiny();
        m.system = "grn".into();
        let err = m.check().unwrap_err().to_string();
        assert!(err.contains("grn") && err.contains("n=2"), "{err}");
        let mut m = tiny();
        m.x_std[1] = 1e-320;
        let err = m.check().unwrap_err().to_string();
        assert!(err.contains("norm.x_std[1]") && err.contains("below"), "{err}");
    }

    #[test]
    fn encoder_by_hand() {
        let model = tiny();
        // x = (3, -0.5) → x̄ = ((3-1)/2, (-0.5+1)/0.5) = (1, 1)
        // layer 0: (1, 1+0.5, -2) → ReLU (1, 1.5, 0)
        // layer 1: (1+1.5+0+0.1, 2·1 + 0 - 0 - 0.2) = (2.6, 1.8)
        let g = model.encode(&[3.0, -0.5]).unwrap();
        assert!((g[0] - 2.6).abs() < 1e-15 && (g[1] - 1.8).abs() < 1e-15, "{g:?}");
        let g2 = model.encode_normalized(&[1.0, 1.0]).unwrap();
        assert_eq!(g, g2);
        // Negative pre-activation is clipped: x̄ = (-1, -1) → (-1, -0.5, 2) → (0, 0, 2)
        // → (0+0+2+0.1, 0 - 2 - 0.2) = (2.1, -2.2)
        let g3 = model.encode_normalized(&[-1.0, -1.0]).unwrap();
        assert!((g3[0] - 2.1).abs() < 1e-15 && (g3[1] + 2.2).abs() < 1e-15, "{g3:?}");
        // scratch reuse gives identical results
        let mut s = model.scratch();
        let mut out = [0.0; 2];
        for _ in 0..3 {
            model.encode_into(&[3.0, -0.5], &mut s, &mut out);
            assert_eq!(out.to_vec(), g);
        }
    }

    #[test]
    fn encode_validates() {
        let model = tiny();
        assert!(matches!(model.encode(&[1.0]), Err(MakoError::Shape { .. })));
        assert!(matches!(model.encode(&[1.0, f64::NAN]), Err(MakoError::NonFinite { .. })));
    }

    #[test]
    fn normalization_round_trip() {
        let model = tiny();
        let x = [3.0, -0.5, 1.0, -1.0];
        let mut xb = [0.0; 4];
        model.normalize_x(&x, &mut xb);
        assert_eq!(xb, [1.0, 1.0, 0.0, 0.0]);
        let mut back = [0.0; 4];
        model.denormalize_x(&xb, &mut back);
        assert_eq!(back, x);
        let mut ub = [0.0; 2];
        model.normalize_u(&[4.5, 0.5], &mut ub);
        assert_eq!(ub, [1.0, 0.0]);
        let mut u = [0.0; 2];
        model.denormalize_u(&ub, &mut u);
        assert_eq!(u, [4.5, 0.5]);
    }

    #[test]
    fn operators_and_predict() {
        let model = tiny();
        let (a, b, c) = model.mean_operators();
        assert_eq!(a, vec![0.5, 0.5, 0.5, 0.5]);
        assert_eq!(b, vec![0.5, 1.0]);
        assert_eq!(c, vec![1.5, 0.0, 0.0, 1.5]);
        let (a1, _, _) = model.task_operators(1).unwrap();
        assert_eq!(a1, &[0.0, 1.0, 1.0, 0.0]);
        assert!(model.task_operators(2).is_err());
        // task 1 (A = swap, B = (0, 2)ᵀ, C = 2I): g0 = (2.6, 1.8);
        // ū = 1:    g1 = (1.8, 2.6) + (0, 2)  = (1.8, 4.6); x̂1 = (3.6, 9.2)
        // ū = -0.5: g2 = (4.6, 1.8) + (0, -1) = (4.6, 0.8); x̂2 = (9.2, 1.6)
        let p = model.predict(1, &[1.0, 1.0], &[1.0, -0.5]).unwrap();
        let want = [3.6, 9.2, 9.2, 1.6];
        for (g, w) in p.iter().zip(want) {
            assert!((g - w).abs() < 1e-12, "{p:?}");
        }
        // physical version: x0 = (3, -0.5) ↔ x̄0 = (1,1); u = 4.5 ↔ 1, u = -1.5 ↔ -0.5
        let pp = model.predict_physical(1, &[3.0, -0.5], &[4.5, -1.5]).unwrap();
        let mut wantp = [0.0; 4];
        model.denormalize_x(&p, &mut wantp);
        assert_eq!(pp, wantp.to_vec());
        assert!(model.predict(0, &[1.0, 1.0], &[]).unwrap().is_empty());
        assert!(model.predict(5, &[1.0, 1.0], &[1.0]).is_err());
    }

    #[test]
    fn check_rejects_bad_std_and_nan() {
        let mut model = tiny();
        model.u_std[0] = 0.0;
        let err = model.check().unwrap_err().to_string();
        assert!(err.contains("norm.u_std[0]") && err.contains("not positive"), "{err}");
        let mut model = tiny();
        model.a[3] = f64::INFINITY;
        let err = model.check().unwrap_err().to_string();
        assert!(err.contains("operators.A") && err.contains("non-finite"), "{err}");
    }
}
