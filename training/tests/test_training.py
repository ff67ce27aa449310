"""mako_train on a small synthetic linear dataset: data, training, export, seeding, CLI."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import mako_train as mt
import numpy as np
import pytest
import torch
from mako_synthetic import make_linear_dataset
from mako_train import config as mcfg
from mako_train import trainer as mtrainer
from mako_train.cli import main as cli_main
from mako_train.data import (
    DatasetFormatError,
    MakoDataset,
    TaskBatchSampler,
    WindowGatherer,
    per_task_batch,
)
from mako_train.export import ModelExportError, load_model, save_model
from safetensors import safe_open

torch.set_num_threads(2)


def tiny(kind: str = "mako", **sets: object) -> mt.TrainConfig:
    return mt.override(mt.preset("cartpole", "tiny", kind=kind), dict(sets))


# ------------------------------------------------------------------ data


def test_dataset_loads_and_gathers_normalized_windows(linear_npz: Path) -> None:
    ds = MakoDataset.load(linear_npz)
    assert (ds.n, ds.m, ds.num_tasks, ds.window) == (4, 1, 3, 16)
    g = WindowGatherer(ds)
    starts = torch.as_tensor(np.stack([w[:5] for w in ds.splits["train"].by_task]))
    batch = g.gather(starts, torch.arange(3))
    assert batch.x.shape == (3, 5, 16, 4) and batch.u.shape == (3, 5, 15, 1)
    x, u, task = batch.flat()
    assert (
        x.shape == (15, 16, 4)
        and u.shape == (15, 15, 1)
        and task.tolist() == [0] * 5 + [1] * 5 + [2] * 5
    )
    r = int(starts[1, 2])
    want_x = (ds.x[r : r + 16] - ds.x_mean) / ds.x_std
    want_u = (ds.u[r : r + 15] - ds.u_mean) / ds.u_std
    np.testing.assert_allclose(batch.x[1, 2].numpy(), want_x, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(batch.u[1, 2].numpy(), want_u, rtol=1e-5, atol=1e-6)


def test_sampler_takes_every_task_every_step_and_covers_an_epoch() -> None:
    by_task = [np.arange(100), np.arange(1000, 1040), np.arange(2000, 2070)]
    b = per_task_batch(128, 3)
    assert b == 43
    s = TaskBatchSampler(by_task, b, np.random.default_rng(0))
    assert s.steps_per_epoch == math.ceil(100 / 43)
    plan = s.epoch_plan()
    assert plan.shape == (3, 3, 43)
    assert set(plan[:, 0].ravel()) == set(range(100))  # largest task: every window once
    for i, w in enumerate(by_task):
        assert np.isin(plan[:, i], w).all()
    capped = TaskBatchSampler(by_task, b, np.random.default_rng(0), max_steps=2)
    assert capped.epoch_plan().shape == (2, 3, 43)


def test_dataset_validation_rejects_bad_files(tmp_path: Path, linear_npz: Path) -> None:
    with np.load(linear_npz) as z:
        arrays = {k: z[k] for k in z.files}
    bad = dict(arrays)
    bad["train_windows"] = arrays["train_windows"].copy()
    bad["train_windows"][0] = arrays["episode_start"][1] - 3  # crosses an episode boundary
    with pytest.raises(DatasetFormatError, match="crosses"):
        MakoDataset(bad)
    bad = dict(arrays, format_version=np.array(3))
    with pytest.raises(DatasetFormatError, match="format_version 3"):
        MakoDataset(bad)
    bad = dict(arrays)
    del bad["x_std"]
    with pytest.raises(DatasetFormatError, match="missing"):
        MakoDataset(bad)


# ------------------------------------------------------------------ config


def test_config_overrides() -> None:
    cfg = mt.preset("reactor_separator", "full")
    assert cfg.mako.h == 256 and cfg.epochs == 400 and cfg.optim.lr == 1e-4
    assert mt.preset("grn", "full").mako.h == 128
    c2 = mt.override(
        cfg,
        [
            "lr=1e-3",
            "mako.hidden=64,64",
            "h=32",
            "optim.max_steps_per_epoch=10",
            "eval_max_windows=none",
            "progress=false",
        ],
    )
    assert c2.optim.lr == 1e-3 and c2.mako.hidden == (64, 64) and c2.mako.h == 32
    assert c2.optim.max_steps_per_epoch == 10 and c2.eval_max_windows is None and not c2.progress
    assert mt.override(mt.preset("grn", kind="desko"), ["h=12"]).desko.h == 12
    assert mcfg.from_dict(json.loads(mcfg.to_json(c2))) == c2
    with pytest.raises(ValueError, match="unknown config key"):
        mt.override(cfg, ["nope=1"])
    with pytest.raises(ValueError):
        mt.override(cfg, ["kind=other"])


# ------------------------------------------------------------------ training


@pytest.mark.slow
def test_tiny_training_loss_decreases(linear_npz: Path) -> None:
    ds = MakoDataset.load(linear_npz)
    res = mt.train(tiny(epochs=6), ds)
    h = res.history
    assert len(h["epoch"]) == 6
    assert h["train_loss"][-1] < h["train_loss"][0]
    assert res.metrics["best_val_pred"] < 0.8 * res.metrics["initial_val_pred"]
    assert all(math.isfinite(v) for v in h["val_pred"] + h["test_pred"])


@pytest.mark.slow
def test_linear_system_is_fit_well(linear_npz: Path) -> None:
    """A linear plant is Koopman-exact: a few hundred steps reach a small error."""
    ds = MakoDataset.load(linear_npz)
    cfg = tiny(
        epochs=12,
        **{
            "optim.lr": 1e-2,
            "optim.lr_decay": 0.9,
            "mako.h": 8,
            "mako.l2": 0.0,
            "optim.batch_size": 48,
        },
    )
    res = mt.train(cfg, ds)
    assert res.metrics["best_val_pred"] < 0.1
    assert res.metrics["best_val_pred"] < 0.05 * res.metrics["initial_val_pred"]


@pytest.mark.slow
def test_best_validation_checkpoint_is_kept(
    linear_npz: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    ds = MakoDataset.load(linear_npz)
    scripted = iter([5.0, 0.5, 0.2, 0.9, 0.4])  # initial, then epochs 1..4
    snaps: list[dict[str, torch.Tensor]] = []
    real = mtrainer.prediction_error
    calls = {"n": 0}

    def fake(model, gatherer, by_task, chunk):  # type: ignore[no-untyped-def]
        calls["n"] += 1
        if calls["n"] % 2 == 1:  # validation call (test follows)
            snaps.append({k: v.detach().clone() for k, v in model.state_dict().items()})
            return next(scripted)
        return real(model, gatherer, by_task, chunk)

    monkeypatch.setattr(mtrainer, "prediction_error", fake)
    res = mt.train(tiny(epochs=4), ds)
    assert res.metrics["best_epoch"] == 2 and res.metrics["best_val_pred"] == 0.2
    assert res.metrics["final_val_pred"] == 0.4
    best = snaps[2]  # snaps[0] is before training
    for k, v in res.model.state_dict().items():
        assert torch.equal(v, best[k]), k
    assert not torch.equal(res.final_state["A"], best["A"])
    assert torch.equal(res.final_state["A"], snaps[4]["A"])


@pytest.mark.slow
def test_seed_reproduces_weights(linear_npz: Path) -> None:
    ds = MakoDataset.load(linear_npz)
    a = mt.train(tiny(seed=3), ds).model.state_dict()
    b = mt.train(tiny(seed=3), ds).model.state_dict()
    c = mt.train(tiny(seed=4), ds).model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not torch.equal(a["A"], c["A"])


@pytest.mark.slow
def test_desko_trains_on_a_single_task(tmp_path: Path) -> None:
    p = make_linear_dataset(tmp_path / "nominal.npz", num_tasks=1, episodes=(8, 2, 2), seed=5)
    ds = MakoDataset.load(p)
    res = mt.train(tiny("desko", epochs=5), ds)
    assert res.model.A.shape == (1, 8, 8) and res.metrics["per_task_batch"] == 128
    assert res.metrics["best_val_pred"] < res.metrics["initial_val_pred"]
    assert "train_entropy" in res.history and "train_alpha" in res.history
    paths = mt.export_all(res, tmp_path / "out")
    with safe_open(str(paths["model"]), framework="pt") as f:
        meta = f.metadata()
        names = set(f.keys())
    assert meta["kind"] == "desko" and meta["num_tasks"] == "1" and meta["h"] == "8"
    assert json.loads(meta["encoder_widths"]) == [4, 32, 8]
    assert {"aux.logsigma_encoder.0.weight", "aux.log_alpha", "encoder.1.bias"} <= names
    model, _, _ = load_model(paths["model"])
    assert torch.equal(model.log_alpha.detach(), res.model.log_alpha.detach())


def test_system_mismatch_is_an_error(linear_npz: Path) -> None:
    ds = MakoDataset.load(linear_npz)
    with pytest.raises(ValueError, match="is for 'cartpole'"):
        mt.train(mt.preset("grn", "tiny"), ds)


# ------------------------------------------------------------------ export


@pytest.mark.slow
def test_export_follows_model_format(tmp_path: Path, linear_npz: Path) -> None:
    ds = MakoDataset.load(linear_npz)
    res = mt.train(tiny(seed=7), ds)
    paths = mt.export_all(res, tmp_path)
    assert paths["model"].name == "cartpole_mako.safetensors"
    assert paths["record"].exists() and paths["curves"].exists()
    assert paths["curves"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    umask = os.umask(0)
    os.umask(umask)
    # the mode open() gives a new file (safetensors' writer made the model file 0600)
    assert {k: oct(p.stat().st_mode & 0o777) for k, p in paths.items()} == dict.fromkeys(paths, oct(0o666 & ~umask))

    n, m, h, N = 4, 1, 16, 3
    widths = [4, 32, 32, 16]
    with safe_open(str(paths["model"]), framework="pt") as f:
        meta = f.metadata()
        t = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118 (not a dict)
    expect = {"operators.A": (N, h, h), "operators.B": (N, h, m), "operators.C": (N, n, h)}
    for i in range(len(widths) - 1):
        expect[f"encoder.{i}.weight"] = (widths[i + 1], widths[i])
        expect[f"encoder.{i}.bias"] = (widths[i + 1],)
    for name, shape in expect.items():
        assert t[name].dtype == torch.float32 and tuple(t[name].shape) == shape, name
    for name, dim in (("x_mean", n), ("x_std", n), ("u_mean", m), ("u_std", m)):
        assert t[f"norm.{name}"].dtype == torch.float64 and tuple(t[f"norm.{name}"].shape) == (dim,)
        np.testing.assert_array_equal(t[f"norm.{name}"].numpy(), getattr(ds, name))
    assert set(t) == set(expect) | {f"norm.{k}" for k in ("x_mean", "x_std", "u_mean", "u_std")}
    assert all(bool(torch.isfinite(v).all()) for v in t.values())

    assert meta["format"] == "mako-koopman" and meta["format_version"] == "1"
    assert "spec" not in meta and "param_names" not in meta  # a version-1 dataset has none
    assert (meta["system"], meta["kind"], meta["activation"]) == ("cartpole", "mako", "relu")
    assert (meta["n"], meta["m"], meta["h"], meta["num_tasks"], meta["seed"]) == (
        "4",
        "1",
        "16",
        "3",
        "7",
    )
    assert json.loads(meta["encoder_widths"]) == widths
    np.testing.assert_allclose(json.loads(meta["task_params"]), ds.task_params)
    cfg = json.loads(meta["config"])
    assert cfg["seed"] == 7 and mcfg.from_dict(cfg) == res.config
    metrics = json.loads(meta["metrics"])
    for k in (
        "final_val_pred",
        "final_test_pred",
        "best_val_pred",
        "best_test_pred",
        "epochs",
        "wall_time_s",
    ):
        assert k in metrics
    hist = json.loads(meta["history"])
    assert len(hist["train_loss"]) == len(hist["val_pred"]) == len(hist["test_pred"]) == 4

    record = json.loads(paths["record"].read_text())
    assert record["seed"] == 7 and record["metrics"]["best_epoch"] == metrics["best_epoch"]

    # round trip: the file predicts what the trained model predicts
    model, _, _ = load_model(paths["model"])
    g = WindowGatherer(ds)
    batch = g.gather(
        torch.as_tensor(ds.splits["test"].by_task[1][:7]).unsqueeze(0), torch.tensor([1])
    )
    with torch.no_grad():
        a = res.model.rollout(res.model.encode(batch.x[:, :, 0]), batch.u, batch.task)[1]
        b = model.rollout(model.encode(batch.x[:, :, 0]), batch.u, batch.task)[1]
    assert torch.equal(a, b)


def test_export_refuses_non_finite_weights(tmp_path: Path, linear_npz: Path) -> None:
    ds = MakoDataset.load(linear_npz)
    res = mt.train(tiny(epochs=1), ds)
    with torch.no_grad():
        res.model.A[0, 0, 0] = float("nan")
    with pytest.raises(ModelExportError, match="operators.A"):
        save_model(res, tmp_path / "bad.safetensors")


@pytest.mark.slow
def test_cli_writes_the_three_files(
    tmp_path: Path, linear_npz: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    rc = cli_main(
        [
            "cartpole",
            "--data",
            str(linear_npz),
            "--out",
            str(out),
            "--preset",
            "tiny",
            "--seed",
            "2",
            "--epochs",
            "2",
            "--set",
            "optim.lr=2e-3",
            "--quiet",
        ]
    )
    assert rc == 0
    for ext in ("safetensors", "json", "png"):
        assert (out / f"cartpole_mako.{ext}").exists()
    rec = json.loads((out / "cartpole_mako.json").read_text())
    assert rec["config"]["optim"]["lr"] == 2e-3 and rec["config"]["epochs"] == 2
    assert cli_main(["cartpole", "--preset", "tiny", "--print-config"]) == 0
    assert '"preset": "tiny"' in capsys.readouterr().out
    # a SYSTEM that is not the dataset's is a usage error (the custom-system tests cover
    # the message)
    assert (
        cli_main(
            ["grn", "--data", str(linear_npz), "--out", str(out), "--preset", "tiny", "--quiet"]
        )
        == 2
    )
    assert cli_main(["cartpole", "--set", "bogus=1", "--print-config"]) == 2
