"""The rls adaptation law (crates/mako-core/src/rls.rs) and its lifted model (mako_rs.lifted):
the engine's law against an independent numpy RLS on the same transitions, the file round
trip, and the errors a user meets."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import mako_rs as mk
import numpy as np
import pytest
from mako_rs import lifted
from mako_rs.exceptions import ConfigError, ModelFormatError


@pytest.fixture(scope="module")
def grn_lifted(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, lifted.RidgeFit]:
    """A copy of the shipped GRN model with a lifted model fitted on a small dataset."""
    out = tmp_path_factory.mktemp("lifted") / "grn_mako.safetensors"
    model = mk.pretrained("grn")
    data = mk.generate_dataset("grn", num_tasks=2, seed=3, train_windows=400, val_windows=64, test_windows=16,
                               progress=False)
    fit = lifted.fit(model, data)
    lifted.write(mk.pretrained_path("grn", "mako"), fit, {"data": "test"}, out)
    return out, fit


def _tensors(path: Path) -> dict[str, bytes]:
    data = path.read_bytes()
    (hlen,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8:8 + hlen])
    header.pop("__metadata__")
    return {k: data[8 + hlen + v["data_offsets"][0]:8 + hlen + v["data_offsets"][1]] for k, v in header.items()}


@pytest.mark.slow
def test_write_keeps_every_other_tensor_and_reads_back(grn_lifted: tuple[Path, lifted.RidgeFit]) -> None:
    path, fit = grn_lifted
    old, new = _tensors(Path(mk.pretrained_path("grn", "mako"))), _tensors(path)
    assert {k: v for k, v in new.items() if not k.startswith("lifted.")} == {
        k: v for k, v in old.items() if not k.startswith("lifted.")}
    model = mk.KoopmanModel.load(path)
    A, B, M = model.lifted_operators()
    p = model.n + model.h + 1
    assert A.shape == (p, p) and B.shape == (p, model.m) and M.shape == (p + model.m,) * 2
    np.testing.assert_array_equal(A, fit.A)
    np.testing.assert_array_equal(A[-1], np.eye(p)[-1])
    assert json.loads(model.metadata["lifted"])["data"] == "test"
    # writing again replaces the lifted tensors instead of adding a second set
    lifted.write(path, fit, {"data": "again"})
    assert sorted(_tensors(path)) == sorted(new)


def test_a_broken_constant_row_is_refused(grn_lifted: tuple[Path, lifted.RidgeFit], tmp_path: Path) -> None:
    path, fit = grn_lifted
    bad = lifted.RidgeFit(A=fit.A.copy(), B=fit.B, C=fit.C, moment=fit.moment, ridge=fit.ridge,
                          val_error=fit.val_error, pairs=fit.pairs)
    bad.A[-1, 0] = 0.5
    with pytest.raises(ModelFormatError, match="constant"):
        lifted.write(path, bad, dst=tmp_path / "bad.safetensors")
    assert not (tmp_path / "bad.safetensors").exists()


def test_rls_needs_a_lifted_model() -> None:
    with pytest.raises(ConfigError, match="mako lift"):
        mk.Controller(mk.pretrained("cartpole").__class__.load(_without_lifted()), "cartpole", adaptation="rls")


def _without_lifted() -> str:
    # the shipped cartpole may carry a lifted model; a copy without one
    import tempfile

    src = Path(mk.pretrained_path("cartpole", "mako"))
    data = src.read_bytes()
    (hlen,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8:8 + hlen])
    if not any(k.startswith("lifted.") for k in header):
        return str(src)
    meta = header.pop("__metadata__")
    kept = sorted(((k, v) for k, v in header.items() if not k.startswith("lifted.")),
                  key=lambda kv: kv[1]["data_offsets"][0])
    body, new, off = [], {}, 0
    for k, v in kept:
        lo, hi = v["data_offsets"]
        body.append(data[8 + hlen + lo:8 + hlen + hi])
        new[k] = {**v, "data_offsets": [off, off + hi - lo]}
        off += hi - lo
    meta.pop("lifted", None)
    new["__metadata__"] = meta
    text = json.dumps(new).encode()
    text += b" " * (-len(text) % 8)
    out = Path(tempfile.mkdtemp()) / "cartpole_mako.safetensors"
    out.write_bytes(struct.pack("<Q", len(text)) + text + b"".join(body))
    return str(out)


def test_the_engines_law_is_recursive_least_squares(grn_lifted: tuple[Path, lifted.RidgeFit]) -> None:
    """The controller's operators after a closed-loop run equal a numpy RLS (the recursion of
    crates/mako-core/src/rls.rs, written independently) fed the same transitions."""
    path, fit = grn_lifted
    model = mk.KoopmanModel.load(path)
    lam, n0, rho = 0.99, 5.0, 1e-2
    ctrl = mk.Controller(model, "grn", adaptation="rls", forgetting=lam, prior_samples=n0, prior_ridge=rho,
                         guard=False)
    plant = mk.Plant("grn", params=[3.0, 7.0], noise=True, seed=1)
    x = plant.sample_initial_state(0)
    zs, us = [], []
    for _ in range(60):
        u = ctrl.step(x)
        zs.append(lifted.features(model, model.normalize_x(x)))
        us.append(model.normalize_u(u))
        x = plant.step(x, u)
    u = ctrl.step(x)  # the last update: the transition into x
    zs.append(lifted.features(model, model.normalize_x(x)))
    # the reference
    A, B = fit.A.copy(), fit.B.copy()
    q = A.shape[0] + B.shape[1]
    P = np.linalg.inv(0.5 * (fit.moment + fit.moment.T) + rho * np.eye(q)) / n0
    P = 0.5 * (P + P.T)
    cap = np.trace(P)
    for k in range(1, len(zs)):
        phi = np.concatenate([zs[k - 1], us[k - 1]])
        theta = np.concatenate([A[:-1], B[:-1]], axis=1)
        pi = P @ phi
        d = lam + phi @ pi
        e = zs[k][:-1] - theta @ phi
        theta = theta + np.outer(e, pi) / d
        P = P - np.outer(pi, pi) / d
        if np.trace(P) / lam <= cap:
            P = P / lam
        A[:-1], B[:-1] = theta[:, :A.shape[0]], theta[:, A.shape[0]:]
    Ae, Be, Ce = ctrl.operators()
    np.testing.assert_allclose(Ae, A, rtol=1e-7, atol=1e-9 * np.abs(A).max())
    np.testing.assert_allclose(Be, B, rtol=1e-7, atol=1e-9 * np.abs(B).max())
    np.testing.assert_array_equal(Ce, np.eye(model.n, A.shape[0]))
    assert np.abs(Ae - fit.A).max() > 1e-3, "the law must have moved the operators"
    # reset keeps them (carry-over); a forced reset goes back to the fit
    ctrl.reset(reset_operators=True)
    np.testing.assert_array_equal(ctrl.operators()[0], fit.A)


def test_rls_options_are_validated(grn_lifted: tuple[Path, lifted.RidgeFit]) -> None:
    model = mk.KoopmanModel.load(grn_lifted[0])
    for opts in ({"forgetting": 0.0}, {"forgetting": 1.5}, {"prior_samples": 0.0}, {"prior_ridge": -1.0}):
        with pytest.raises(mk.exceptions.MakoError, match=next(iter(opts))):
            mk.Controller(model, "grn", adaptation="rls", **opts)


@pytest.mark.slow
def test_mako_lift_cli(tmp_path: Path) -> None:
    from mako_rs.cli import main

    data = tmp_path / "d.npz"
    mk.generate_dataset("cartpole", data, num_tasks=2, seed=0, train_windows=300, val_windows=64, test_windows=16,
                        progress=False)
    out = tmp_path / "m.safetensors"
    assert main(["lift", str(_without_lifted()), "--data", str(data), "--out", str(out)]) == 0
    model = mk.KoopmanModel.load(out)
    assert model.lifted_operators() is not None
    ev = mk.evaluation.evaluate(mk.evaluation.EvalConfig("cartpole", methods=("mako_rls",), settings=[(0.1, 0.5)],
                                                         episodes=1, steps=30, models={"mako": str(out)}),
                                progress=False)
    (ep,) = ev["results"]["mako_rls"][0]
    assert np.isfinite(ep["total_cost"])
    with pytest.raises(SystemExit) as e:  # argparse: the missing file named, exit 2
        main(["lift", str(out), "--data", str(tmp_path / "missing.npz")])
    assert e.value.code == 2


def test_shipped_models_carry_their_data_range() -> None:
    """The set-point and input-box check fires for the shipped files too (issue 28, item 6),
    and stays quiet for the shipped specs themselves."""
    import warnings

    from mako_rs._diagnose import OutOfDataRangeWarning

    for system in mk.SYSTEMS:
        model = mk.pretrained(system)
        rng = model.metadata["data_range"]
        assert len(rng["x_min"]) == model.n and len(rng["u_max"]) == model.m
        with warnings.catch_warnings():
            warnings.simplefilter("error", OutOfDataRangeWarning)
            mk.Controller(model, system)
    spec = mk.system_spec("cartpole")
    far = mk.SystemSpec(**{**spec.to_dict(), "x_ref": [50.0, 0.0, 0.0, 0.0]})
    with pytest.warns(OutOfDataRangeWarning, match="set point"):
        mk.Controller(mk.pretrained("cartpole"), far)


@pytest.mark.slow
def test_measurement_noise_on_a_shipped_system_needs_no_model_argument() -> None:
    """Baselines alone under measurement noise (σ relative to the MAKO model's x_std) take the
    shipped model's scales (issue 28: it asked for models={'mako': path})."""
    from mako_rs.evaluation import EvalConfig, evaluate

    ev = evaluate(EvalConfig("cartpole", methods=("edmdc_rls",), settings=[(0.1, 0.5)], episodes=1, steps=5,
                             method_options={"edmdc_rls": {"train_windows": 300}},
                             scenario={"name": "measurement_noise", "sigma": 0.05}), progress=False)
    (ep,) = ev["results"]["edmdc_rls"][0]
    assert np.isfinite(ep["total_cost"])


def _as_user_model(src: str, out: Path, dataset: dict | None) -> Path:
    """The cartpole file as a user's model ('mycart', its spec in the file) whose training
    record names ``dataset``."""
    from safetensors import safe_open
    from safetensors.numpy import save_file

    with safe_open(src, "np") as f:
        meta = dict(f.metadata())
        tensors = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118
    spec = json.loads(mk.system_spec("cartpole").to_json())
    spec["name"] = "mycart"
    meta.update(system="mycart", spec=json.dumps(spec))
    meta.pop("dataset", None)
    if dataset is not None:
        meta["dataset"] = json.dumps(dataset)
    save_file(tensors, str(out), metadata=meta)
    return out


@pytest.mark.slow
def test_mako_lift_finds_a_user_models_dataset(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Before: 'mycart is not a shipped system: give its dataset (--data)' although the
    file's training record names the dataset."""
    from mako_rs.cli import main

    (tmp_path / "data").mkdir()
    (tmp_path / "run").mkdir()
    d = mk.generate_dataset("cartpole", None, num_tasks=2, seed=0, train_windows=300, val_windows=64,
                            test_windows=16, progress=False)
    np.savez(tmp_path / "data" / "d.npz", **{**d, "system": np.array("mycart")})
    # recorded as given to mako-train from tmp_path: found from the model's folder's parent
    model = _as_user_model(_without_lifted(), tmp_path / "run" / "m.safetensors", {"path": "data/d.npz"})
    assert main(["lift", str(model)]) == 0
    assert "training record: " in capsys.readouterr().err
    assert mk.KoopmanModel.load(model).lifted_operators() is not None
    # a record whose dataset is gone, or none: one line that says what to pass
    gone = _as_user_model(_without_lifted(), tmp_path / "run" / "g.safetensors", {"path": "data/gone.npz"})
    assert main(["lift", str(gone)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "data/gone.npz is not there" in err[0] and "--data" in err[0]
    bare = _as_user_model(_without_lifted(), tmp_path / "run" / "b.safetensors", None)
    assert main(["lift", str(bare)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "records no training dataset" in err[0] and "--data" in err[0]
