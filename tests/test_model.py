"""KoopmanModel from Python: loading, encoding, operators, and clear errors for bad files."""


import mako_rs as mk
import numpy as np
import pytest
from mako_rs import exceptions as ex
from model_factory import write_model
from safetensors import safe_open
from safetensors.numpy import load_file, save_file

n, m, h, N = 4, 1, 8, 3


def _random_model(path, rng=None):
    rng = rng or np.random.default_rng(0)
    layers = [(rng.normal(size=(16, n)) / 2, rng.normal(size=16) / 4),
              (rng.normal(size=(h, 16)) / 4, rng.normal(size=h) / 4)]
    A = rng.normal(size=(N, h, h)) / np.sqrt(h)
    B = rng.normal(size=(N, h, m))
    C = rng.normal(size=(N, n, h))
    return write_model(path, "cartpole", layers, A, B, C, rng.normal(size=n), rng.uniform(0.5, 2, n),
                       rng.normal(size=m), rng.uniform(0.5, 2, m)), layers, (A, B, C)


@pytest.fixture
def model_file(tmp_path):
    return _random_model(tmp_path / "m.safetensors")


def _forward(layers, xbar):
    z = xbar
    for i, (W, b) in enumerate(layers):
        z = W.astype(np.float32).astype(float) @ z + b.astype(np.float32).astype(float)
        if i < len(layers) - 1:
            z = np.maximum(z, 0)
    return z


def test_load_and_encode(model_file):
    path, layers, (A, _B, _C) = model_file
    model = mk.KoopmanModel.load(path)
    assert (model.n, model.m, model.h, model.num_tasks) == (n, m, h, N)
    assert model.kind == "mako" and model.system == "cartpole"
    assert model.metadata["encoder_widths"] == [4, 16, 8]
    x = np.array([0.3, -0.2, 0.1, 0.5])
    g = model.encode(x)
    np.testing.assert_allclose(g, _forward(layers, (x - model.x_mean) / model.x_std), rtol=1e-12, atol=1e-12)
    G = model.encode(np.stack([x, 2 * x]))
    assert G.shape == (2, h)
    np.testing.assert_allclose(G[0], g)
    Am, Bm, Cm = model.mean_operators()
    np.testing.assert_allclose(Am, A.astype(np.float32).astype(float).mean(0), rtol=1e-6)
    assert Bm.shape == (h, m) and Cm.shape == (n, h)
    At, _, _ = model.task_operators()
    assert At.shape == (N, h, h)


def test_predict_matches_numpy(model_file):
    path, layers, (A, B, C) = model_file
    model = mk.KoopmanModel.load(path)
    xbar0 = np.array([0.1, 0.2, -0.3, 0.0])
    ubar = np.array([[0.5], [-0.5], [1.0]])
    pred = model.predict(1, xbar0, ubar)
    A1, B1, C1 = (M[1].astype(np.float32).astype(float) for M in (A, B, C))
    g = _forward(layers, xbar0)
    for t in range(3):
        g = A1 @ g + B1 @ ubar[t]
        np.testing.assert_allclose(pred[t], C1 @ g, rtol=1e-10, atol=1e-12)


def _rewrite(src, dst, tensors=None, drop=(), meta=None):
    t = load_file(str(src))
    with safe_open(str(src), "np") as f:
        md = dict(f.metadata())
    for k in drop:
        t.pop(k)
    t.update(tensors or {})
    md.update(meta or {})
    save_file(t, str(dst), metadata=md)
    return dst


def test_truncated_file(model_file, tmp_path):
    data = model_file[0].read_bytes()
    for cut in (0, 7, 100, len(data) // 2, len(data) - 1):
        p = tmp_path / f"cut{cut}.safetensors"
        p.write_bytes(data[:cut])
        with pytest.raises(ex.ModelFormatError, match="cut"):
            mk.KoopmanModel.load(p)


def test_wrong_dtype(model_file, tmp_path):
    t = load_file(str(model_file[0]))
    p = _rewrite(model_file[0], tmp_path / "d.safetensors",
                 {"operators.A": t["operators.A"].astype(np.float64)})
    with pytest.raises(ex.ModelFormatError, match="operators.A"):
        mk.KoopmanModel.load(p)


def test_missing_tensor(model_file, tmp_path):
    p = _rewrite(model_file[0], tmp_path / "x.safetensors", drop=("operators.C",))
    with pytest.raises(ex.ModelFormatError, match="operators.C"):
        mk.KoopmanModel.load(p)


def test_mismatched_shapes(model_file, tmp_path):
    p = _rewrite(model_file[0], tmp_path / "s.safetensors",
                 {"operators.C": np.zeros((N, n + 1, h), dtype=np.float32)})
    with pytest.raises(ex.ModelFormatError, match="operators.C"):
        mk.KoopmanModel.load(p)
    p2 = _rewrite(model_file[0], tmp_path / "s2.safetensors", meta={"h": "9"})
    with pytest.raises(ex.ModelFormatError):
        mk.KoopmanModel.load(p2)


def test_wrong_version(model_file, tmp_path):
    p = _rewrite(model_file[0], tmp_path / "v.safetensors", meta={"format_version": "2"})
    with pytest.raises(ex.ModelFormatError, match="version"):
        mk.KoopmanModel.load(p)


def test_missing_file_and_garbage(tmp_path):
    with pytest.raises(ex.MakoError):
        mk.KoopmanModel.load(tmp_path / "nope.safetensors")
    (tmp_path / "g.safetensors").write_bytes(b"\x00" * 64)
    with pytest.raises(ex.ModelFormatError):
        mk.KoopmanModel.load(tmp_path / "g.safetensors")


def test_encode_bad_input(model_file):
    model = mk.KoopmanModel.load(model_file[0])
    with pytest.raises(ex.ShapeError):
        model.encode([1.0, 2.0])
    with pytest.raises(ex.NonFiniteError):
        model.encode([1.0, np.inf, 0.0, 0.0])


def test_pretrained_errors():
    with pytest.raises(ex.UnknownSystemError):
        mk.pretrained("pendulum")
    with pytest.raises(ex.ConfigError, match="mako, desko"):
        mk.pretrained("cartpole", kind="lqr")


@pytest.mark.parametrize("system", mk.SYSTEMS)
@pytest.mark.parametrize("kind", ["mako", "desko"])
def test_shipped_models_load(system, kind):
    model = mk.pretrained(system, kind)
    info = mk.system_info(system)
    assert (model.system, model.kind, model.n, model.m) == (system, kind, info.n, info.m)
    metrics = model.metadata["metrics"]
    assert isinstance(metrics, dict) and "best_test_pred" in metrics
    if kind == "mako":  # SPEC §8: MAKO's 16-step prediction error is below 1e-2
        assert metrics["best_test_pred"] < 1e-2
    if kind == "mako":
        assert model.num_tasks == info.num_tasks
