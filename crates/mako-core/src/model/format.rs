//! The model file: the safetensors layout of docs/model_format.md (format `mako-koopman`,
//! format_version `1`), its loader and the checks every model passes.
//!
//! File contract, in short:
//! - tensors `encoder.{i}.weight` F32 (d_{i+1}, d_i) and `encoder.{i}.bias` F32 (d_{i+1},)
//!   for i = 0..L-1 (torch `nn.Linear` layout, y = W x + b); `operators.A` F32 (N, h, h),
//!   `operators.B` F32 (N, h, m), `operators.C` F32 (N, n, h); `norm.x_mean`, `norm.x_std`
//!   F64 (n,), `norm.u_mean`, `norm.u_std` F64 (m,). `aux.*` and other unknown names are
//!   ignored, except `encoder.*` names that `encoder_widths` does not account for.
//! - optional, for the `rls` law: `lifted.A` F64 (p, p), `lifted.B` F64 (p, m),
//!   `lifted.moment` F64 (p+m, p+m), p = n + h + 1; any `lifted.*` name asks for all three.
//! - `__metadata__` strings: `format` = `mako-koopman`, `format_version` = `1`, `system`,
//!   `kind`, `n`, `m`, `h`, `num_tasks` (decimal), `encoder_widths` (JSON list
//!   `[d_0 = n, …, d_L = h]`), `activation` = `relu`, plus free-form `task_params`, `config`,
//!   `seed`, `metrics`, `history` kept verbatim in [`KoopmanModel::metadata`].
//! - The loader rejects, with [`MakoError::ModelFormat`] naming the file and the problem:
//!   unparsable/truncated files, a wrong format or version, missing tensors, wrong dtypes,
//!   shapes inconsistent with the metadata, non-finite values and non-positive std entries.

use std::collections::BTreeMap;
use std::path::Path;

use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use super::{EncoderLayer, KoopmanModel};
use crate::error::{MakoError, Result};

/// The only `format` value accepted.
pub const FORMAT_NAME: &str = "mako-koopman";
/// The only `format_version` this build reads.
pub const FORMAT_VERSION: &str = "1";

/// Smallest std entry a model file may hold (SPEC §2 floors std at 1e-6).
pub const MIN_STD: f64 = 1e-12;

fn format_err(path: &str, reason: impl Into<String>) -> MakoError {
    MakoError::ModelFormat { path: path.to_string(), reason: reason.into() }
}

fn meta_str<'a>(meta: &'a BTreeMap<String, String>, key: &str, path: &str) -> Result<&'a str> {
    meta.get(key).map(|s| s.as_str()).ok_or_else(|| format_err(path, format!("missing metadata key {key:?}")))
}

fn meta_dim(meta: &BTreeMap<String, String>, key: &str, path: &str) -> Result<usize> {
    let s = meta_str(meta, key, path)?;
    match s.trim().parse::<usize>() {
        Ok(v) if v > 0 => Ok(v),
        _ => Err(format_err(path, format!("metadata {key} = {s:?} is not a positive integer"))),
    }
}

/// Fetch a tensor and check its dtype and shape.
fn get_tensor<'a>(st: &SafeTensors<'a>, name: &str, dtype: Dtype, shape: &[usize], shape_desc: &str, path: &str) -> Result<TensorView<'a>> {
    let t = st.tensor(name).map_err(|_| format_err(path, format!("missing tensor {name}")))?;
    if t.dtype() != dtype {
        return Err(format_err(path, format!("tensor {name} has dtype {:?}, expected {dtype:?}", t.dtype())));
    }
    if t.shape() != shape {
        return Err(format_err(path, format!("tensor {name} has shape {:?}, expected {shape:?} {shape_desc}", t.shape())));
    }
    let numel: usize = shape.iter().product();
    let width = if dtype == Dtype::F64 { 8 } else { 4 };
    if t.data().len() != numel * width {
        return Err(format_err(path, format!("tensor {name} holds {} bytes, expected {}", t.data().len(), numel * width)));
    }
    Ok(t)
}

/// Little-endian F32 bytes → f64 (works on unaligned buffers).
fn decode_f32(data: &[u8]) -> Vec<f64> {
    data.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64).collect()
}

/// Little-endian F64 bytes → f64 (works on unaligned buffers).
fn decode_f64(data: &[u8]) -> Vec<f64> {
    data.chunks_exact(8).map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]])).collect()
}

fn read_f32(st: &SafeTensors<'_>, name: &str, shape: &[usize], desc: &str, path: &str) -> Result<Vec<f64>> {
    Ok(decode_f32(get_tensor(st, name, Dtype::F32, shape, desc, path)?.data()))
}

fn read_f64(st: &SafeTensors<'_>, name: &str, shape: &[usize], desc: &str, path: &str) -> Result<Vec<f64>> {
    Ok(decode_f64(get_tensor(st, name, Dtype::F64, shape, desc, path)?.data()))
}

impl KoopmanModel {
    /// Read and validate a model file.
    pub fn load(path: &Path) -> Result<Self> {
        let label = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|e| MakoError::Io { path: label.clone(), reason: e.to_string() })?;
        Self::from_bytes(&bytes, &label)
    }

    /// Parse and validate a model from the bytes of a safetensors file; `label` names the
    /// source in errors and becomes [`KoopmanModel::path`]. The buffer need not be aligned.
    pub fn from_bytes(bytes: &[u8], label: &str) -> Result<Self> {
        let path = label;
        let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| format_err(path, format!("not a valid safetensors file: {e}")))?;
        let st = SafeTensors::deserialize(bytes).map_err(|e| format_err(path, format!("not a valid safetensors file: {e}")))?;
        let meta: BTreeMap<String, String> = match header.metadata() {
            Some(m) => m.iter().map(|(k, v)| (k.clone(), v.clone())).collect(),
            None => return Err(format_err(path, format!("no __metadata__ header; not a {FORMAT_NAME} model file"))),
        };

        // --- format and version -------------------------------------------------------
        let format = meta_str(&meta, "format", path)?;
        if format != FORMAT_NAME {
            return Err(format_err(path, format!("format is {format:?}, expected {FORMAT_NAME:?}")));
        }
        let version = meta_str(&meta, "format_version", path)?;
        if version.trim() != FORMAT_VERSION {
            return Err(format_err(
                path,
                format!(
                    "unsupported format_version {version:?}: this build of mako-core reads only \
                     format_version {FORMAT_VERSION:?}"
                ),
            ));
        }

        // --- dimensions -----------------------------------------------------------------
        let system = meta_str(&meta, "system", path)?.to_string();
        let kind = meta_str(&meta, "kind", path)?.to_string();
        let n = meta_dim(&meta, "n", path)?;
        let m = meta_dim(&meta, "m", path)?;
        let h = meta_dim(&meta, "h", path)?;
        let num_tasks = meta_dim(&meta, "num_tasks", path)?;

        let widths_s = meta_str(&meta, "encoder_widths", path)?;
        let widths: Vec<usize> = serde_json::from_str(widths_s)
            .map_err(|e| format_err(path, format!("metadata encoder_widths = {widths_s:?} is not a JSON list of integers: {e}")))?;
        if widths.len() < 2 {
            return Err(format_err(path, format!("encoder_widths {widths:?} must list at least the input and output widths")));
        }
        if widths.contains(&0) {
            return Err(format_err(path, format!("encoder_widths {widths:?} contains a zero width")));
        }
        if widths[0] != n {
            return Err(format_err(path, format!("encoder_widths {widths:?} starts with {}, but n = {n}", widths[0])));
        }
        if widths[widths.len() - 1] != h {
            return Err(format_err(path, format!("encoder_widths {widths:?} ends with {}, but h = {h}", widths[widths.len() - 1])));
        }
        let activation = meta_str(&meta, "activation", path)?;
        if activation != "relu" {
            return Err(format_err(path, format!("activation is {activation:?}; only \"relu\" is supported")));
        }

        // --- encoder --------------------------------------------------------------------
        let num_layers = widths.len() - 1;
        let mut encoder = Vec::with_capacity(num_layers);
        for i in 0..num_layers {
            let (din, dout) = (widths[i], widths[i + 1]);
            let desc = format!("(encoder_widths[{}], encoder_widths[{i}]) from {widths:?}", i + 1);
            let weight = read_f32(&st, &format!("encoder.{i}.weight"), &[dout, din], &desc, path)?;
            let desc = format!("(encoder_widths[{}],) from {widths:?}", i + 1);
            let bias = read_f32(&st, &format!("encoder.{i}.bias"), &[dout], &desc, path)?;
            encoder.push(EncoderLayer { in_dim: din, out_dim: dout, weight, bias });
        }
        // Encoder tensors the widths do not account for mean widths and file disagree.
        let mut names: Vec<&str> = st.names();
        names.sort_unstable();
        for name in names {
            if let Some(rest) = name.strip_prefix("encoder.") {
                let known = rest
                    .split_once('.')
                    .and_then(|(idx, what)| idx.parse::<usize>().ok().map(|i| i < num_layers && (what == "weight" || what == "bias")))
                    .unwrap_or(false);
                if !known {
                    return Err(format_err(
                        path,
                        format!(
                            "unexpected tensor {name}: encoder_widths {widths:?} describes {num_layers} layers \
                             (encoder.0 .. encoder.{})",
                            num_layers - 1
                        ),
                    ));
                }
            }
        }

        // --- operators and normalization -------------------------------------------------
        let a = read_f32(&st, "operators.A", &[num_tasks, h, h], "(num_tasks, h, h)", path)?;
        let b = read_f32(&st, "operators.B", &[num_tasks, h, m], "(num_tasks, h, m)", path)?;
        let c = read_f32(&st, "operators.C", &[num_tasks, n, h], "(num_tasks, n, h)", path)?;
        let x_mean = read_f64(&st, "norm.x_mean", &[n], "(n,)", path)?;
        let x_std = read_f64(&st, "norm.x_std", &[n], "(n,)", path)?;
        let u_mean = read_f64(&st, "norm.u_mean", &[m], "(m,)", path)?;
        let u_std = read_f64(&st, "norm.u_std", &[m], "(m,)", path)?;

        let lifted = if st.names().iter().any(|k| k.starts_with("lifted.")) {
            let pz = n + h + 1;
            let q = pz + m;
            Some(super::LiftedOperators {
                a: read_f64(&st, "lifted.A", &[pz, pz], "(p, p), p = n + h + 1", path)?,
                b: read_f64(&st, "lifted.B", &[pz, m], "(p, m), p = n + h + 1", path)?,
                moment: read_f64(&st, "lifted.moment", &[q, q], "(p + m, p + m), p = n + h + 1", path)?,
            })
        } else {
            None
        };
        let model = KoopmanModel {
            system,
            kind,
            n,
            m,
            h,
            num_tasks,
            encoder_widths: widths,
            encoder,
            a,
            b,
            c,
            x_mean,
            x_std,
            u_mean,
            u_std,
            metadata: meta,
            path: path.to_string(),
            lifted,
        };
        model.check()?;
        Ok(model)
    }

    /// Internal consistency: buffer sizes agree with n, m, h, num_tasks and the widths, every
    /// value is finite and every std entry positive. Run by the loader; call it after
    /// building or editing a model by hand.
    pub fn check(&self) -> Result<()> {
        let path = self.path.as_str();
        let (n, m, h, nt) = (self.n, self.m, self.h, self.num_tasks);
        let w = &self.encoder_widths;
        if n == 0 || m == 0 || h == 0 || nt == 0 {
            return Err(format_err(path, format!("dimensions must be positive: n={n} m={m} h={h} num_tasks={nt}")));
        }
        if w.len() < 2 || w[0] != n || w[w.len() - 1] != h || w.contains(&0) {
            return Err(format_err(path, format!("encoder_widths {w:?} inconsistent with n={n}, h={h}")));
        }
        if self.encoder.len() != w.len() - 1 {
            return Err(format_err(
                path,
                format!("{} encoder layers, but encoder_widths {w:?} describes {}", self.encoder.len(), w.len() - 1),
            ));
        }
        let len_check = |what: &str, got: usize, want: usize| -> Result<()> {
            if got != want {
                Err(format_err(path, format!("{what} has {got} entries, expected {want}")))
            } else {
                Ok(())
            }
        };
        let finite_check = |what: &str, v: &[f64]| -> Result<()> {
            match v.iter().position(|x| !x.is_finite()) {
                Some(i) => Err(format_err(path, format!("tensor {what} contains a non-finite value ({}) at flat index {i}", v[i]))),
                None => Ok(()),
            }
        };
        for (i, layer) in self.encoder.iter().enumerate() {
            if layer.in_dim != w[i] || layer.out_dim != w[i + 1] {
                return Err(format_err(
                    path,
                    format!(
                        "encoder layer {i} maps {} -> {}, but encoder_widths {w:?} says {} -> {}",
                        layer.in_dim,
                        layer.out_dim,
                        w[i],
                        w[i + 1]
                    ),
                ));
            }
            let wn = format!("encoder.{i}.weight");
            let bn = format!("encoder.{i}.bias");
            len_check(&wn, layer.weight.len(), layer.in_dim * layer.out_dim)?;
            len_check(&bn, layer.bias.len(), layer.out_dim)?;
            finite_check(&wn, &layer.weight)?;
            finite_check(&bn, &layer.bias)?;
        }
        len_check("operators.A", self.a.len(), nt * h * h)?;
        len_check("operators.B", self.b.len(), nt * h * m)?;
        len_check("operators.C", self.c.len(), nt * n * h)?;
        len_check("norm.x_mean", self.x_mean.len(), n)?;
        len_check("norm.x_std", self.x_std.len(), n)?;
        len_check("norm.u_mean", self.u_mean.len(), m)?;
        len_check("norm.u_std", self.u_std.len(), m)?;
        for (name, v) in [
            ("operators.A", &self.a),
            ("operators.B", &self.b),
            ("operators.C", &self.c),
            ("norm.x_mean", &self.x_mean),
            ("norm.x_std", &self.x_std),
            ("norm.u_mean", &self.u_mean),
            ("norm.u_std", &self.u_std),
        ] {
            finite_check(name, v)?;
        }
        for (name, v) in [("norm.x_std", &self.x_std), ("norm.u_std", &self.u_std)] {
            if let Some(i) = v.iter().position(|&s| s <= 0.0) {
                return Err(format_err(path, format!("{name}[{i}] = {} is not positive", v[i])));
            }
            // SPEC §2 floors std at 1e-6 when computing it; anything far below is corrupt
            // (dividing by it overflows the normalized state).
            if let Some(i) = v.iter().position(|&s| s < MIN_STD) {
                return Err(format_err(path, format!("{name}[{i}] = {:e} is below {MIN_STD:e} (not a valid std)", v[i])));
            }
        }
        if let Some(l) = &self.lifted {
            let pz = n + h + 1;
            let q = pz + m;
            len_check("lifted.A", l.a.len(), pz * pz)?;
            len_check("lifted.B", l.b.len(), pz * m)?;
            len_check("lifted.moment", l.moment.len(), q * q)?;
            for (name, v) in [("lifted.A", &l.a), ("lifted.B", &l.b), ("lifted.moment", &l.moment)] {
                finite_check(name, v)?;
            }
            let last = &l.a[(pz - 1) * pz..];
            if last.iter().enumerate().any(|(j, &v)| v != f64::from(u8::from(j == pz - 1))) || l.b[(pz - 1) * m..].iter().any(|&v| v != 0.0)
            {
                return Err(format_err(path, "lifted.A/lifted.B: the constant's (last) row must map 1 to 1 with no input"));
            }
            if (0..q).any(|i| (0..i).any(|j| l.moment[i * q + j] != l.moment[j * q + i])) {
                return Err(format_err(path, "lifted.moment is not symmetric"));
            }
        }
        // The optional system description: parses, and agrees with the tensors and `system`.
        if let Some(spec) = self.spec()? {
            if (spec.n, spec.m) != (n, m) {
                return Err(format_err(
                    path,
                    format!("metadata spec says state_dim={}, input_dim={}, but the tensors have n={n}, m={m}", spec.n, spec.m),
                ));
            }
            if spec.name != self.system {
                return Err(format_err(path, format!("metadata spec names system {:?}, but `system` is {:?}", spec.name, self.system)));
            }
        }
        // A model that names one of the shipped systems must have its dimensions.
        if let Ok(sys) = crate::plant::System::from_name(&self.system) {
            let spec = sys.info();
            if (n, m) != (spec.n, spec.m) {
                return Err(format_err(
                    path,
                    format!("metadata says system {:?} (n={}, m={}), but the tensors have n={n}, m={m}", self.system, spec.n, spec.m),
                ));
            }
        }
        Ok(())
    }

    /// The system description the file carries (`spec` metadata, docs/model_format.md), if
    /// any. A malformed one is a `ModelFormat` error naming the file.
    pub fn spec(&self) -> Result<Option<crate::system::SystemSpec>> {
        let Some(text) = self.metadata.get("spec") else { return Ok(None) };
        crate::system::SystemSpec::from_json_str(text).map(Some).map_err(|e| format_err(&self.path, format!("metadata spec: {e}")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unaligned_decode() {
        let vals = [1.5f32, -2.25, 3.0];
        let mut bytes = vec![0u8];
        for v in vals {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        assert_eq!(decode_f32(&bytes[1..]), vec![1.5, -2.25, 3.0]);
    }
}
