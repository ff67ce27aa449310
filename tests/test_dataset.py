"""Dataset generation (SPEC §2) and the .npz format of docs/dataset_format.md."""

import json

import mako_rs as mk
import numpy as np
import pytest
from mako_rs import exceptions as ex

H = 16


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    path = tmp_path_factory.mktemp("ds") / "grn.npz"
    mk.generate_dataset("grn", path, num_tasks=3, train_windows=400, val_windows=60,
                        test_windows=50, seed=5, progress=False)
    return mk.load_dataset(path)


def test_format_and_counts(small):
    d = small
    assert d["format"] == "mako-dataset" and int(d["format_version"]) == 2
    assert d["system"] == "grn" and int(d["window"]) == H
    assert mk.SystemSpec.from_json(d["spec"]) == mk.system_spec("grn")
    cfg = json.loads(d["config"])
    assert cfg["seed"] == 5 and cfg["num_tasks"] == 3
    assert d["x"].shape[1] == 6 and d["u"].shape == (d["x"].shape[0], 3)
    for split, count in [("train", 400), ("val", 60), ("test", 50)]:
        assert d[f"{split}_windows"].shape == (3 * count,)
        assert np.bincount(d[f"{split}_task"], minlength=3).tolist() == [count] * 3
    info = mk.system_info("grn")
    assert all(info.in_training_range(p) for p in d["task_params"])


def test_windows_respect_episodes_and_splits(small):
    d = small
    starts = d["episode_start"]
    for code, split in enumerate(["train", "val", "test"]):
        w = d[f"{split}_windows"]
        e = np.searchsorted(starts, w, side="right") - 1
        assert np.all(w + H <= starts[e + 1])
        assert np.all(d["episode_split"][e] == code)
        np.testing.assert_array_equal(d["episode_task"][e], d[f"{split}_task"])
    # validation and test episodes are disjoint from training episodes by construction
    assert set(np.unique(d["episode_split"])) == {0, 1, 2}


def test_windows_are_plant_trajectories(small):
    """Noise-free part: the state after a window step is within noise of the plant map."""
    d = small
    w = d["train_windows"][17]
    task = d["train_task"][17]
    p = mk.Plant("grn", d["task_params"][task])
    for r in range(w, w + H - 1):
        pred = p.step(d["x"][r], d["u"][r])
        assert np.max(np.abs(pred - d["x"][r + 1])) <= 0.001 + 1e-12
        assert np.all((d["u"][r] >= 0) & (d["u"][r] <= 1))


def test_normalization_over_training_windows(small):
    d = small
    w = d["train_windows"]
    X = d["x"][w[:, None] + np.arange(H)[None, :]].reshape(-1, 6)
    U = d["u"][w[:, None] + np.arange(H - 1)[None, :]].reshape(-1, 3)
    np.testing.assert_allclose(d["x_mean"], X.mean(0), rtol=1e-9)
    np.testing.assert_allclose(d["x_std"], X.std(0), rtol=1e-9)
    np.testing.assert_allclose(d["u_mean"], U.mean(0), rtol=1e-9)
    np.testing.assert_allclose(d["u_std"], U.std(0), rtol=1e-9)


def test_reproducible():
    kw = {"num_tasks": 2, "train_windows": 100, "val_windows": 20, "test_windows": 20, "progress": False}
    a = mk.generate_dataset("cartpole", seed=1, **kw)
    b = mk.generate_dataset("cartpole", seed=1, **kw)
    c = mk.generate_dataset("cartpole", seed=2, **kw)
    np.testing.assert_array_equal(a["x"], b["x"])
    assert a["x"].shape != c["x"].shape or not np.array_equal(a["x"], c["x"])


def test_fixed_task_params_and_errors():
    d = mk.generate_dataset("cartpole", task_params=[[0.1, 0.5]], train_windows=50,
                            val_windows=10, test_windows=10, progress=False)
    np.testing.assert_array_equal(d["task_params"], [[0.1, 0.5]])
    with pytest.raises(ex.InvalidParameterError):
        mk.generate_dataset("cartpole", task_params=[[-0.1, 0.5]], progress=False)
    with pytest.raises(ex.ShapeError):
        mk.generate_dataset("cartpole", task_params=[[0.1, 0.5, 1.0]], progress=False)
    with pytest.raises(ex.UnknownSystemError):
        mk.generate_dataset("pendulum", progress=False)
    with pytest.raises(ex.ConfigError):
        mk.generate_dataset("grn", num_tasks=0, progress=False)
