"""Seams with the Rust side; skipped where ``mako_rs`` is not importable.

A real (small) dataset from ``mako_rs.generate_dataset`` trains, and the exported model
loads in ``mako_rs.KoopmanModel`` and encodes/predicts as torch does (the torch-vs-Rust
parity of docs/model_format.md).
"""

from __future__ import annotations

from pathlib import Path

import mako_train as mt
import numpy as np
import pytest
import torch
from safetensors import safe_open

mk = pytest.importorskip("mako_rs")


@pytest.mark.slow
@pytest.mark.parametrize("system", ["cartpole", "grn", "reactor_separator"])
def test_generated_dataset_trains_and_loads_in_rust(tmp_path: Path, system: str) -> None:
    path = tmp_path / f"{system}.npz"
    mk.generate_dataset(
        system,
        str(path),
        num_tasks=2,
        train_windows=400,
        val_windows=100,
        test_windows=100,
        seed=1,
        progress=False,
    )
    ds = mt.MakoDataset.load(path)
    assert ds.system == system and ds.num_tasks == 2
    res = mt.train(mt.preset(system, "tiny"), ds)
    assert res.metrics["best_val_pred"] < res.metrics["initial_val_pred"]
    paths = mt.export_all(res, tmp_path)

    rust = mk.KoopmanModel.load(str(paths["model"]))
    assert (rust.n, rust.m, rust.h, rust.num_tasks) == (ds.n, ds.m, 16, 2)
    if ds.spec_json is not None:  # format version 2: the system's spec travels verbatim
        # (and the Rust loader, which checks it against n and m, accepted the file above)
        assert ds.spec is not None and ds.spec["name"] == system
        with safe_open(str(paths["model"]), framework="pt") as f:
            assert (f.metadata() or {}).get("spec") == ds.spec_json
    np.testing.assert_array_equal(rust.x_std, ds.x_std)
    rows = ds.x[ds.splits["test"].windows[:20]]
    with torch.no_grad():
        g_torch = (
            res.model.encode(torch.as_tensor((rows - ds.x_mean) / ds.x_std, dtype=torch.float32))
            .double()
            .numpy()
        )
    g_rust = np.asarray(rust.encode(rows))
    np.testing.assert_allclose(g_rust, g_torch, rtol=1e-4, atol=1e-5 * np.abs(g_torch).max())
    # multi-step predictions of each task: Rust's rollout vs torch's, on real test windows
    H = 16
    for task in range(ds.num_tasks):
        r = int(ds.splits["test"].windows[task])
        xbar = (ds.x[r : r + H] - ds.x_mean) / ds.x_std
        ubar = (ds.u[r : r + H - 1] - ds.u_mean) / ds.u_std
        with torch.no_grad():
            g0 = res.model.encode(torch.as_tensor(xbar[None, None, 0], dtype=torch.float32))
            u_t = torch.as_tensor(ubar[None, None], dtype=torch.float32)
            _, xhat = res.model.rollout(g0, u_t, torch.tensor([task]))
        want = xhat[0, 0].double().numpy()
        got = np.asarray(rust.predict(task, xbar[0], ubar))
        assert got.shape == (H - 1, ds.n)
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5 * max(1.0, np.abs(want).max()))
    A, _, C = rust.mean_operators()
    np.testing.assert_allclose(
        A, res.model.A.detach().double().mean(0).numpy(), rtol=1e-5, atol=1e-6
    )
    np.testing.assert_allclose(
        C, res.model.C.detach().double().mean(0).numpy(), rtol=1e-5, atol=1e-6
    )


@pytest.mark.parametrize("eligible", [False, True])
def test_post_training_tuning_records_only_an_eligible_candidate(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], eligible: bool
) -> None:
    """Before: the replay tuning wrote alpha = 1.995 into a user's file although its record
    said eligible: False ('kept the least harmful alpha')."""
    import shutil

    import mako_rs.tuning as tuning
    from mako_train import cli

    model = tmp_path / "m.safetensors"
    shutil.copy(mk.pretrained_path("grn", "mako"), model)
    tuning.write_tuning(model, None)
    record = {"version": 1, "method": "replay", "chosen": {"alpha": 1.995, "input_weight": 1.0},
              "eligible": eligible, "ratio_gmean": 1.01, "ratio_max": 1.2, "table": [{}], "seconds": 0.1}
    seen = {}

    def fake(model_, data, *, progress, write):
        seen["write"] = write
        return record

    monkeypatch.setattr(tuning, "tune_from_replay", fake)
    cli._tune(model, tmp_path / "d.npz", "replay", quiet=True)
    out = capsys.readouterr().out
    assert seen["write"] is False  # the tuner itself writes nothing
    rec = mk.KoopmanModel.load(str(model)).metadata.get("adaptation_tuning")
    if eligible:
        assert rec is not None and rec["chosen"]["alpha"] == 1.995 and "recorded in" in out
    else:
        assert rec is None
        assert "nothing is recorded and the spec's defaults apply" in out and "mako tune" in out
