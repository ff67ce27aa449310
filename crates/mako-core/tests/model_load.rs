//! Boundary test for the model file contract (docs/model_format.md): valid files load with
//! the right fields, the encoder / operators / rollout agree with straightforward
//! re-implementations, and every kind of bad file gives a `ModelFormat` error naming the
//! problem (never a panic).

use std::collections::{BTreeMap, HashMap};

use mako_core::model::KoopmanModel;
use mako_core::rng::Rng;
use mako_core::MakoError;
use safetensors::tensor::{Dtype, TensorView};

const N_STATE: usize = 4;
const M_IN: usize = 1;
const H: usize = 8;
const TASKS: usize = 2;
const WIDTHS: [usize; 4] = [4, 16, 16, 8];
const LABEL: &str = "test-model.safetensors";

#[derive(Clone, Debug)]
enum Data {
    F32(Vec<f32>),
    F64(Vec<f64>),
}

#[derive(Clone, Debug)]
struct Tensor {
    shape: Vec<usize>,
    data: Data,
}

/// A model file under construction: tests edit it, then serialize it.
#[derive(Clone, Debug)]
struct Spec {
    tensors: BTreeMap<String, Tensor>,
    meta: HashMap<String, String>,
}

fn random_f32(rng: &mut Rng, len: usize, scale: f64) -> Vec<f32> {
    (0..len).map(|_| rng.uniform_range(-scale, scale) as f32).collect()
}

impl Spec {
    /// A valid model: n=4, m=1, h=8, N=2, widths [4, 16, 16, 8], random small weights.
    fn valid(seed: u64) -> Spec {
        let mut rng = Rng::new(seed);
        let mut tensors = BTreeMap::new();
        for i in 0..WIDTHS.len() - 1 {
            let (din, dout) = (WIDTHS[i], WIDTHS[i + 1]);
            let scale = 1.0 / (din as f64).sqrt();
            tensors.insert(
                format!("encoder.{i}.weight"),
                Tensor { shape: vec![dout, din], data: Data::F32(random_f32(&mut rng, dout * din, scale)) },
            );
            tensors.insert(format!("encoder.{i}.bias"), Tensor { shape: vec![dout], data: Data::F32(random_f32(&mut rng, dout, scale)) });
        }
        let mut put = |name: &str, shape: Vec<usize>, rng: &mut Rng| {
            let len = shape.iter().product();
            tensors.insert(name.to_string(), Tensor { shape, data: Data::F32(random_f32(rng, len, 0.3)) });
        };
        put("operators.A", vec![TASKS, H, H], &mut rng);
        put("operators.B", vec![TASKS, H, M_IN], &mut rng);
        put("operators.C", vec![TASKS, N_STATE, H], &mut rng);
        let f64s = |rng: &mut Rng, len: usize, lo: f64, hi: f64| -> Vec<f64> { (0..len).map(|_| rng.uniform_range(lo, hi)).collect() };
        for (name, len, lo, hi) in [
            ("norm.x_mean", N_STATE, -1.0, 1.0),
            ("norm.x_std", N_STATE, 0.5, 2.0),
            ("norm.u_mean", M_IN, -1.0, 1.0),
            ("norm.u_std", M_IN, 0.5, 2.0),
        ] {
            tensors.insert(name.to_string(), Tensor { shape: vec![len], data: Data::F64(f64s(&mut rng, len, lo, hi)) });
        }
        // An auxiliary tensor the loader must ignore.
        tensors.insert("aux.logsigma.0.weight".to_string(), Tensor { shape: vec![3], data: Data::F32(vec![1.0; 3]) });

        let mut meta = HashMap::new();
        for (k, v) in [
            ("format", "mako-koopman"),
            ("format_version", "1"),
            ("system", "cartpole"),
            ("kind", "mako"),
            ("n", "4"),
            ("m", "1"),
            ("h", "8"),
            ("num_tasks", "2"),
            ("encoder_widths", "[4, 16, 16, 8]"),
            ("activation", "relu"),
            ("task_params", "[[1.0, 0.5], [2.0, 0.7]]"),
            ("config", "{\"seed\": 7}"),
            ("seed", "7"),
            ("metrics", "{\"best_val_pred\": 0.001}"),
        ] {
            meta.insert(k.to_string(), v.to_string());
        }
        Spec { tensors, meta }
    }

    fn bytes(&self) -> Vec<u8> {
        let raw: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = self
            .tensors
            .iter()
            .map(|(name, t)| {
                let (dtype, bytes) = match &t.data {
                    Data::F32(v) => (Dtype::F32, v.iter().flat_map(|x| x.to_le_bytes()).collect()),
                    Data::F64(v) => (Dtype::F64, v.iter().flat_map(|x| x.to_le_bytes()).collect()),
                };
                (name.clone(), dtype, t.shape.clone(), bytes)
            })
            .collect();
        let views: Vec<(String, TensorView<'_>)> =
            raw.iter().map(|(name, dtype, shape, bytes)| (name.clone(), TensorView::new(*dtype, shape.clone(), bytes).unwrap())).collect();
        safetensors::serialize(views, Some(self.meta.clone())).unwrap()
    }

    fn f64s(&self, name: &str) -> Vec<f64> {
        match &self.tensors[name].data {
            Data::F32(v) => v.iter().map(|&x| x as f64).collect(),
            Data::F64(v) => v.clone(),
        }
    }

    fn f32_mut(&mut self, name: &str) -> &mut Vec<f32> {
        match &mut self.tensors.get_mut(name).unwrap().data {
            Data::F32(v) => v,
            Data::F64(_) => panic!("{name} is F64"),
        }
    }

    fn f64_mut(&mut self, name: &str) -> &mut Vec<f64> {
        match &mut self.tensors.get_mut(name).unwrap().data {
            Data::F64(v) => v,
            Data::F32(_) => panic!("{name} is F32"),
        }
    }

    /// Replace `name` by a random F32 tensor of `shape`.
    fn reshape_f32(&mut self, name: &str, shape: Vec<usize>) {
        let mut rng = Rng::new(99);
        let len = shape.iter().product();
        self.tensors.insert(name.to_string(), Tensor { shape, data: Data::F32(random_f32(&mut rng, len, 0.3)) });
    }

    fn load(&self) -> mako_core::Result<KoopmanModel> {
        KoopmanModel::from_bytes(&self.bytes(), LABEL)
    }
}

/// The load must fail with a ModelFormat error for LABEL whose reason contains every needle.
fn expect_format_err(result: mako_core::Result<KoopmanModel>, needles: &[&str]) {
    match result {
        Err(MakoError::ModelFormat { path, reason }) => {
            assert_eq!(path, LABEL);
            for needle in needles {
                assert!(reason.contains(needle), "reason {reason:?} does not mention {needle:?}");
            }
            // The Display form names the file too.
            let shown = MakoError::ModelFormat { path, reason }.to_string();
            assert!(shown.contains(LABEL), "{shown}");
        }
        Err(other) => panic!("expected ModelFormat error mentioning {needles:?}, got {other:?}"),
        Ok(_) => panic!("expected ModelFormat error mentioning {needles:?}, but the model loaded"),
    }
}

/// Independent encoder: plain nested loops on the spec's values.
fn reference_encode(spec: &Spec, x: &[f64]) -> Vec<f64> {
    let mean = spec.f64s("norm.x_mean");
    let std = spec.f64s("norm.x_std");
    let mut z: Vec<f64> = (0..N_STATE).map(|i| (x[i] - mean[i]) / std[i]).collect();
    let layers = WIDTHS.len() - 1;
    for l in 0..layers {
        let w = spec.f64s(&format!("encoder.{l}.weight"));
        let b = spec.f64s(&format!("encoder.{l}.bias"));
        let (din, dout) = (WIDTHS[l], WIDTHS[l + 1]);
        let mut y = vec![0.0; dout];
        for r in 0..dout {
            let mut s = b[r];
            for c in 0..din {
                s += w[r * din + c] * z[c];
            }
            y[r] = if l + 1 < layers { s.max(0.0) } else { s };
        }
        z = y;
    }
    z
}

fn close(a: &[f64], b: &[f64], tol: f64) {
    assert_eq!(a.len(), b.len());
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!((x - y).abs() <= tol * (1.0 + y.abs()), "index {i}: {x} vs {y}");
    }
}

// ------------------------------------------------------------------------------------------
// Valid files
// ------------------------------------------------------------------------------------------

#[test]
fn valid_file_loads_with_matching_fields() {
    let spec = Spec::valid(1);
    let model = spec.load().unwrap();
    assert_eq!(model.system, "cartpole");
    assert_eq!(model.kind, "mako");
    assert_eq!((model.n, model.m, model.h, model.num_tasks), (N_STATE, M_IN, H, TASKS));
    assert_eq!(model.encoder_widths, WIDTHS.to_vec());
    assert_eq!(model.encoder.len(), 3);
    for (i, layer) in model.encoder.iter().enumerate() {
        assert_eq!((layer.in_dim, layer.out_dim), (WIDTHS[i], WIDTHS[i + 1]));
        assert_eq!(layer.weight, spec.f64s(&format!("encoder.{i}.weight")));
        assert_eq!(layer.bias, spec.f64s(&format!("encoder.{i}.bias")));
    }
    assert_eq!(model.a, spec.f64s("operators.A"));
    assert_eq!(model.b, spec.f64s("operators.B"));
    assert_eq!(model.c, spec.f64s("operators.C"));
    assert_eq!(model.x_mean, spec.f64s("norm.x_mean"));
    assert_eq!(model.x_std, spec.f64s("norm.x_std"));
    assert_eq!(model.u_mean, spec.f64s("norm.u_mean"));
    assert_eq!(model.u_std, spec.f64s("norm.u_std"));
    assert_eq!(model.metadata.get("seed").map(String::as_str), Some("7"));
    assert_eq!(model.metadata.get("task_params").map(String::as_str), Some("[[1.0, 0.5], [2.0, 0.7]]"));
    assert_eq!(model.metadata.len(), spec.meta.len());
    assert_eq!(model.path, LABEL);
    model.check().unwrap();
}

#[test]
fn load_from_disk_and_missing_file() {
    let spec = Spec::valid(2);
    let path = std::env::temp_dir().join(format!("mako-model-load-{}.safetensors", std::process::id()));
    std::fs::write(&path, spec.bytes()).unwrap();
    let model = KoopmanModel::load(&path);
    std::fs::remove_file(&path).ok();
    let model = model.unwrap();
    assert_eq!(model.path, path.display().to_string());
    assert_eq!(model.a, spec.f64s("operators.A"));

    let missing = std::env::temp_dir().join("mako-definitely-missing-model.safetensors");
    match KoopmanModel::load(&missing) {
        Err(MakoError::Io { path, .. }) => assert!(path.contains("mako-definitely-missing-model")),
        other => panic!("expected Io error, got {other:?}"),
    }
}

#[test]
fn unaligned_buffer_loads() {
    let spec = Spec::valid(3);
    let bytes = spec.bytes();
    for pad in 1..8 {
        let mut shifted = vec![0u8; pad];
        shifted.extend_from_slice(&bytes);
        let model = KoopmanModel::from_bytes(&shifted[pad..], LABEL).unwrap();
        assert_eq!(model.x_std, spec.f64s("norm.x_std"));
        assert_eq!(model.c, spec.f64s("operators.C"));
    }
}

#[test]
fn encode_matches_hand_computed_mlp() {
    let spec = Spec::valid(4);
    let model = spec.load().unwrap();
    let mut rng = Rng::new(40);
    let mut scratch = model.scratch();
    let mut out = vec![0.0; H];
    let mut any_clipped = false;
    for _ in 0..50 {
        let x: Vec<f64> = (0..N_STATE).map(|_| rng.uniform_range(-3.0, 3.0)).collect();
        let want = reference_encode(&spec, &x);
        close(&model.encode(&x).unwrap(), &want, 1e-12);
        model.encode_into(&x, &mut scratch, &mut out);
        close(&out, &want, 1e-12);
        let mut xbar = vec![0.0; N_STATE];
        model.normalize_x(&x, &mut xbar);
        model.encode_normalized_into(&xbar, &mut scratch, &mut out);
        close(&out, &want, 1e-12);
        // ReLU must actually be exercised: some hidden unit negative somewhere.
        let w0 = spec.f64s("encoder.0.weight");
        let b0 = spec.f64s("encoder.0.bias");
        for r in 0..WIDTHS[1] {
            let s: f64 = b0[r] + (0..N_STATE).map(|c| w0[r * N_STATE + c] * xbar[c]).sum::<f64>();
            any_clipped |= s < 0.0;
        }
    }
    assert!(any_clipped);
    assert!(matches!(model.encode(&[0.0; 3]), Err(MakoError::Shape { .. })));
    assert!(matches!(model.encode(&[0.0, f64::NAN, 0.0, 0.0]), Err(MakoError::NonFinite { .. })));
}

#[test]
fn normalization_helpers_round_trip() {
    let model = Spec::valid(5).load().unwrap();
    let x = [0.3, -1.2, 2.0, 0.0, 1.0, 1.0, 1.0, 1.0]; // two states
    let mut xb = [0.0; 8];
    model.normalize_x(&x, &mut xb);
    for i in 0..8 {
        let d = i % N_STATE;
        assert!((xb[i] - (x[i] - model.x_mean[d]) / model.x_std[d]).abs() < 1e-15);
    }
    let mut back = [0.0; 8];
    model.denormalize_x(&xb, &mut back);
    close(&back, &x, 1e-14);
    let u = [0.7, -0.4];
    let mut ub = [0.0; 2];
    model.normalize_u(&u, &mut ub);
    assert!((ub[1] - (u[1] - model.u_mean[0]) / model.u_std[0]).abs() < 1e-15);
    let mut uback = [0.0; 2];
    model.denormalize_u(&ub, &mut uback);
    close(&uback, &u, 1e-14);
}

#[test]
fn mean_operators_is_the_task_average() {
    let spec = Spec::valid(6);
    let model = spec.load().unwrap();
    let (a, b, c) = model.mean_operators();
    for (got, name, size) in [(&a, "operators.A", H * H), (&b, "operators.B", H * M_IN), (&c, "operators.C", N_STATE * H)] {
        let all = spec.f64s(name);
        let want: Vec<f64> = (0..size).map(|k| (all[k] + all[size + k]) / 2.0).collect();
        close(got, &want, 1e-15);
    }
    for task in 0..TASKS {
        let (ta, tb, tc) = model.task_operators(task).unwrap();
        assert_eq!(ta, &spec.f64s("operators.A")[task * H * H..(task + 1) * H * H]);
        assert_eq!(tb, &spec.f64s("operators.B")[task * H * M_IN..(task + 1) * H * M_IN]);
        assert_eq!(tc, &spec.f64s("operators.C")[task * N_STATE * H..(task + 1) * N_STATE * H]);
    }
    assert!(matches!(model.task_operators(TASKS), Err(MakoError::InvalidParameter { .. })));
}

#[test]
fn predict_matches_manual_rollout() {
    let spec = Spec::valid(7);
    let model = spec.load().unwrap();
    let xbar0 = [0.5, -0.2, 0.1, 1.0];
    let ubar: Vec<f64> = (0..15).map(|t| ((t as f64) * 0.7).sin()).collect();
    for task in 0..TASKS {
        let (a, b, c) = model.task_operators(task).unwrap();
        let mut g = model.encode_normalized(&xbar0).unwrap();
        let mut want = Vec::new();
        for &u in &ubar {
            let mut gn = vec![0.0; H];
            for r in 0..H {
                gn[r] = (0..H).map(|k| a[r * H + k] * g[k]).sum::<f64>() + b[r] * u;
            }
            g = gn;
            for r in 0..N_STATE {
                want.push((0..H).map(|k| c[r * H + k] * g[k]).sum::<f64>());
            }
        }
        let got = model.predict(task, &xbar0, &ubar).unwrap();
        close(&got, &want, 1e-12);
        // Physical-units wrapper agrees.
        let mut x0 = [0.0; N_STATE];
        model.denormalize_x(&xbar0, &mut x0);
        let mut us = vec![0.0; ubar.len()];
        model.denormalize_u(&ubar, &mut us);
        let phys = model.predict_physical(task, &x0, &us).unwrap();
        let mut want_phys = vec![0.0; got.len()];
        model.denormalize_x(&got, &mut want_phys);
        close(&phys, &want_phys, 1e-10);
    }
    assert!(model.predict(0, &xbar0[..3], &ubar).is_err());
    assert!(model.predict(TASKS, &xbar0, &ubar).is_err());
}

// ------------------------------------------------------------------------------------------
// Bad files
// ------------------------------------------------------------------------------------------

#[test]
fn truncated_file_is_a_format_error() {
    let bytes = Spec::valid(8).bytes();
    // Every prefix, the empty file included, is rejected without a panic.
    for len in 0..bytes.len() {
        match KoopmanModel::from_bytes(&bytes[..len], LABEL) {
            Err(MakoError::ModelFormat { path, reason }) => {
                assert_eq!(path, LABEL);
                assert!(reason.contains("not a valid safetensors file"), "len {len}: {reason}");
            }
            other => panic!("truncated to {len} bytes: expected ModelFormat, got {other:?}"),
        }
    }
    expect_format_err(KoopmanModel::from_bytes(&bytes[..bytes.len() - 3], LABEL), &["safetensors"]);
}

#[test]
fn garbage_bytes_are_a_format_error() {
    let mut rng = Rng::new(9);
    for len in [1usize, 7, 8, 9, 64, 1000] {
        let junk: Vec<u8> = (0..len).map(|_| (rng.next_u64() & 0xff) as u8).collect();
        expect_format_err(KoopmanModel::from_bytes(&junk, LABEL), &["not a valid safetensors file"]);
    }
    // A plausible header length followed by non-JSON.
    let mut junk = 16u64.to_le_bytes().to_vec();
    junk.extend_from_slice(b"this is not json");
    expect_format_err(KoopmanModel::from_bytes(&junk, LABEL), &["not a valid safetensors file"]);
    // A huge claimed header length.
    let junk = u64::MAX.to_le_bytes().to_vec();
    expect_format_err(KoopmanModel::from_bytes(&junk, LABEL), &["not a valid safetensors file"]);
    // Header corrupted in place.
    let mut bytes = Spec::valid(9).bytes();
    for b in bytes.iter_mut().skip(8).take(40) {
        *b = b'#';
    }
    expect_format_err(KoopmanModel::from_bytes(&bytes, LABEL), &["not a valid safetensors file"]);
}

#[test]
fn corrupted_bytes_never_panic() {
    // Flip single bytes all over the header and the data: any outcome but a panic is fine,
    // and an error is always ModelFormat.
    let bytes = Spec::valid(10).bytes();
    let mut rng = Rng::new(10);
    for _ in 0..2000 {
        let mut b = bytes.clone();
        let pos = (rng.next_u64() as usize) % b.len();
        b[pos] ^= 1 << (rng.next_u64() % 8);
        if let Err(e) = KoopmanModel::from_bytes(&b, LABEL) {
            assert!(matches!(e, MakoError::ModelFormat { .. }), "{e:?}");
        }
    }
}

#[test]
fn wrong_dtype_is_rejected() {
    let mut spec = Spec::valid(11);
    let w = spec.f64s("encoder.1.weight");
    spec.tensors.get_mut("encoder.1.weight").unwrap().data = Data::F64(w);
    expect_format_err(spec.load(), &["encoder.1.weight", "dtype F64", "expected F32"]);

    let mut spec = Spec::valid(11);
    let a = spec.f64s("operators.A");
    spec.tensors.get_mut("operators.A").unwrap().data = Data::F64(a);
    expect_format_err(spec.load(), &["operators.A", "dtype F64", "expected F32"]);

    let mut spec = Spec::valid(11);
    let s: Vec<f32> = spec.f64s("norm.x_std").iter().map(|&v| v as f32).collect();
    spec.tensors.get_mut("norm.x_std").unwrap().data = Data::F32(s);
    expect_format_err(spec.load(), &["norm.x_std", "dtype F32", "expected F64"]);
}

#[test]
fn missing_tensor_is_rejected() {
    let required = [
        "encoder.0.weight",
        "encoder.0.bias",
        "encoder.1.weight",
        "encoder.1.bias",
        "encoder.2.weight",
        "encoder.2.bias",
        "operators.A",
        "operators.B",
        "operators.C",
        "norm.x_mean",
        "norm.x_std",
        "norm.u_mean",
        "norm.u_std",
    ];
    for name in required {
        let mut spec = Spec::valid(12);
        spec.tensors.remove(name);
        expect_format_err(spec.load(), &["missing tensor", name]);
    }
}

#[test]
fn mismatched_shapes_are_rejected() {
    // C with the wrong n.
    let mut spec = Spec::valid(13);
    spec.reshape_f32("operators.C", vec![TASKS, N_STATE + 1, H]);
    expect_format_err(spec.load(), &["operators.C", "[2, 5, 8]", "expected [2, 4, 8]"]);
    // A not square.
    let mut spec = Spec::valid(13);
    spec.reshape_f32("operators.A", vec![TASKS, H, H - 1]);
    expect_format_err(spec.load(), &["operators.A", "[2, 8, 7]", "expected [2, 8, 8]"]);
    // A with one task too few.
    let mut spec = Spec::valid(13);
    spec.reshape_f32("operators.A", vec![1, H, H]);
    expect_format_err(spec.load(), &["operators.A", "expected [2, 8, 8]"]);
    // B with the wrong m.
    let mut spec = Spec::valid(13);
    spec.reshape_f32("operators.B", vec![TASKS, H, 2]);
    expect_format_err(spec.load(), &["operators.B", "expected [2, 8, 1]"]);
    // A flattened to 2-D.
    let mut spec = Spec::valid(13);
    spec.reshape_f32("operators.A", vec![TASKS * H, H]);
    expect_format_err(spec.load(), &["operators.A", "expected [2, 8, 8]"]);
    // Norm vectors of the wrong length.
    let mut spec = Spec::valid(13);
    spec.tensors.get_mut("norm.x_mean").unwrap().shape = vec![3];
    spec.f64_mut("norm.x_mean").pop();
    expect_format_err(spec.load(), &["norm.x_mean", "expected [4]"]);
    // An encoder layer with the wrong shape.
    let mut spec = Spec::valid(13);
    spec.reshape_f32("encoder.1.weight", vec![16, 15]);
    expect_format_err(spec.load(), &["encoder.1.weight", "expected [16, 16]"]);
    let mut spec = Spec::valid(13);
    spec.reshape_f32("encoder.2.bias", vec![9]);
    expect_format_err(spec.load(), &["encoder.2.bias", "expected [8]"]);
    // Metadata n disagreeing with the tensors.
    let mut spec = Spec::valid(13);
    spec.meta.insert("n".into(), "5".into());
    expect_format_err(spec.load(), &["encoder_widths", "n = 5"]);
}

#[test]
fn inconsistent_widths_are_rejected() {
    // Widths describing fewer layers than the file holds.
    let mut spec = Spec::valid(14);
    spec.meta.insert("encoder_widths".into(), "[4, 16, 8]".into());
    expect_format_err(spec.load(), &["encoder.1.weight", "expected [8, 16]"]);
    // Widths whose first entry is not n.
    let mut spec = Spec::valid(14);
    spec.meta.insert("encoder_widths".into(), "[3, 16, 16, 8]".into());
    expect_format_err(spec.load(), &["encoder_widths", "starts with 3", "n = 4"]);
    // Widths whose last entry is not h.
    let mut spec = Spec::valid(14);
    spec.meta.insert("encoder_widths".into(), "[4, 16, 16, 9]".into());
    expect_format_err(spec.load(), &["encoder_widths", "ends with 9", "h = 8"]);
    // Hidden width that disagrees with the tensors.
    let mut spec = Spec::valid(14);
    spec.meta.insert("encoder_widths".into(), "[4, 32, 16, 8]".into());
    expect_format_err(spec.load(), &["encoder.0.weight", "expected [32, 4]"]);
    // An extra encoder layer the widths do not mention.
    let mut spec = Spec::valid(14);
    spec.reshape_f32("encoder.3.weight", vec![8, 8]);
    spec.reshape_f32("encoder.3.bias", vec![8]);
    expect_format_err(spec.load(), &["unexpected tensor encoder.3", "3 layers"]);
    // Not a JSON list.
    let mut spec = Spec::valid(14);
    spec.meta.insert("encoder_widths".into(), "4,16,16,8".into());
    expect_format_err(spec.load(), &["encoder_widths", "JSON"]);
    let mut spec = Spec::valid(14);
    spec.meta.insert("encoder_widths".into(), "[4]".into());
    expect_format_err(spec.load(), &["encoder_widths"]);
}

#[test]
fn wrong_format_or_version_is_rejected() {
    let mut spec = Spec::valid(15);
    spec.meta.insert("format_version".into(), "2".into());
    expect_format_err(spec.load(), &["format_version", "\"2\"", "\"1\""]);

    let mut spec = Spec::valid(15);
    spec.meta.remove("format_version");
    expect_format_err(spec.load(), &["missing metadata key \"format_version\""]);

    let mut spec = Spec::valid(15);
    spec.meta.insert("format".into(), "something-else".into());
    expect_format_err(spec.load(), &["format", "something-else", "mako-koopman"]);

    let mut spec = Spec::valid(15);
    spec.meta.clear();
    expect_format_err(spec.load(), &["missing metadata key \"format\""]);

    // No __metadata__ section at all (a plain safetensors file).
    let data = vec![0u8; 16];
    let view = TensorView::new(Dtype::F32, vec![4], &data).unwrap();
    let bytes = safetensors::serialize([("operators.A".to_string(), view)], None).unwrap();
    expect_format_err(KoopmanModel::from_bytes(&bytes, LABEL), &["__metadata__", "mako-koopman"]);

    let mut spec = Spec::valid(15);
    spec.meta.insert("activation".into(), "tanh".into());
    expect_format_err(spec.load(), &["activation", "tanh", "relu"]);

    let mut spec = Spec::valid(15);
    spec.meta.insert("h".into(), "eight".into());
    expect_format_err(spec.load(), &["metadata h", "eight", "positive integer"]);

    let mut spec = Spec::valid(15);
    spec.meta.insert("num_tasks".into(), "0".into());
    expect_format_err(spec.load(), &["num_tasks", "positive integer"]);

    for key in ["system", "kind", "n", "m", "num_tasks", "encoder_widths", "activation"] {
        let mut spec = Spec::valid(15);
        spec.meta.remove(key);
        expect_format_err(spec.load(), &["missing metadata key", key]);
    }
}

#[test]
fn non_finite_values_are_rejected() {
    let mut spec = Spec::valid(16);
    spec.f32_mut("encoder.2.weight")[5] = f32::NAN;
    expect_format_err(spec.load(), &["encoder.2.weight", "non-finite", "index 5"]);

    let mut spec = Spec::valid(16);
    spec.f32_mut("operators.B")[3] = f32::INFINITY;
    expect_format_err(spec.load(), &["operators.B", "non-finite", "index 3"]);

    let mut spec = Spec::valid(16);
    spec.f64_mut("norm.u_mean")[0] = f64::NEG_INFINITY;
    expect_format_err(spec.load(), &["norm.u_mean", "non-finite"]);

    let mut spec = Spec::valid(16);
    spec.f64_mut("norm.x_std")[1] = f64::NAN;
    expect_format_err(spec.load(), &["norm.x_std", "non-finite", "index 1"]);
}

#[test]
fn non_positive_std_is_rejected() {
    let mut spec = Spec::valid(17);
    spec.f64_mut("norm.x_std")[2] = 0.0;
    expect_format_err(spec.load(), &["norm.x_std[2]", "not positive"]);

    let mut spec = Spec::valid(17);
    spec.f64_mut("norm.u_std")[0] = -1.0;
    expect_format_err(spec.load(), &["norm.u_std[0]", "not positive"]);
}
