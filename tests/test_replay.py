"""Replay of the adaptation law along logged data (issue 16): `replay_table` and the binding
`_core.replay_prediction_error`, on an exact linear Koopman model (ψ = identity, C = I)
whose task means are wrong, plus a small generated GRN dataset on the shipped model."""

from __future__ import annotations

import mako_rs as mk
import numpy as np
import pytest
from mako_rs import _core
from mako_rs._replay import replay_table, split_episodes
from mako_rs.exceptions import (
    ConfigError,
    DatasetError,
    InvalidParameterError,
    MakoError,
    ShapeError,
)
from model_factory import write_model

N, M = 4, 1  # named "cartpole" for the spec's controller defaults (ε of the robust law)
X_MEAN, X_STD = np.array([0.1, -0.2, 0.0, 0.3]), np.array([1.0, 2.0, 0.2, 1.5])
U_MEAN, U_STD = np.array([0.5]), np.array([10.0])


def _stable(rng):
    q, _ = np.linalg.qr(rng.normal(size=(N, N)))
    return 0.8 * q, rng.normal(size=(N, M))


@pytest.fixture(scope="module")
def exact(tmp_path_factory):
    """(model path, dataset dict): data of task 0's (A, B); the model's tasks 0 and 1 differ."""
    rng = np.random.default_rng(3)
    (a0, b0), (a1, b1) = _stable(rng), _stable(rng)
    path = tmp_path_factory.mktemp("replay") / "lin.safetensors"
    write_model(path, "cartpole", [(np.eye(N), np.zeros(N))], np.stack([a0, a1]), np.stack([b0, b1]),
                np.stack([np.eye(N)] * 2), X_MEAN, X_STD, U_MEAN, U_STD)
    xs, us, start, task, split = [], [], [0], [], []
    # float32 operators in the file: generate with what the model holds
    a0, b0 = a0.astype(np.float32).astype(float), b0.astype(np.float32).astype(float)
    for e in range(8):
        t_len = 60
        xb = rng.normal(size=N)
        ub = rng.normal(size=(t_len, M))
        traj = [xb]
        for k in range(t_len):
            traj.append(a0 @ traj[-1] + b0 @ ub[k])
        xs.append(X_MEAN + X_STD * np.array(traj))
        us.append(np.vstack([U_MEAN + U_STD * ub, np.zeros((1, M))]))  # last row of an episode is 0
        start.append(start[-1] + t_len + 1)
        task.append(e % 2)  # labels only: both "tasks" are task 0's data
        split.append(2 if e < 6 else 0)
    data = {"system": "cartpole", "x": np.vstack(xs), "u": np.vstack(us),
            "episode_start": np.array(start), "episode_task": np.array(task, dtype=np.int32),
            "episode_split": np.array(split, dtype=np.uint8)}
    return path, data


def test_rows_shapes_and_keys(exact):
    path, data = exact
    cands = [{"alpha": 1.0, "input_weight": 1.0}, {"alpha": 1.9, "input_weight": 0.3, "law": "nominal"}]
    rows = replay_table(path, data, cands, stride=2, progress=False)
    assert len(rows) == 2
    for row, c in zip(rows, cands):
        assert {"alpha", "input_weight", "law", "ratio_per_task", "ratio_mean", "ratio_max",
                "adapted_mean", "frozen_mean", "count"} <= set(row)
        assert (row["alpha"], row["input_weight"]) == (c["alpha"], c["input_weight"])
        assert row["tasks"] == [0, 1] and len(row["ratio_per_task"]) == 2
        assert row["ratio_max"] == max(row["ratio_per_task"])
        # 3 test episodes per task, 60 steps: k = 0, 2, .., 44 → 23 predictions each
        assert row["count"] == 2 * 3 * 23
    assert rows[0]["law"] == "robust" and rows[1]["law"] == "nominal"
    assert rows[0]["frozen_mean"] == rows[1]["frozen_mean"]  # the frozen model is the same
    # exact operators, wrong means: the law helps on every task
    assert rows[0]["ratio_max"] < 0.5


def test_tiny_step_is_the_frozen_model(exact):
    path, data = exact
    rows = replay_table(mk.KoopmanModel.load(path), data,
                        [{"alpha": 2 - 1e-7, "input_weight": 1.0}, {"alpha": 1.0, "input_weight": 1.0, "law": "none"}],
                        progress=False)
    assert rows[0]["ratio_mean"] == pytest.approx(1.0, abs=1e-4)
    assert rows[1]["ratio_per_task"] == [1.0, 1.0]


def test_binding_and_split_episodes(exact):
    path, data = exact
    model = mk.KoopmanModel.load(path)
    eps, tasks = split_episodes(data, "test", N, M)
    assert len(eps) == 6 and tasks == [0, 1, 0, 1, 0, 1]
    assert all(x.shape == (61, N) and u.shape == (60, M) for x, u in eps)
    r = _core.replay_prediction_error(model._inner, eps, tasks, "nominal", 1.5, 1.0, "ball", 0.0, 0.0,
                                      horizon=15, stride=1, carry_over=False)
    assert set(r) == {"task", "adapted", "frozen", "count", "ratio"}
    assert r["count"].dtype == np.int64 and r["count"].tolist() == [3 * 46, 3 * 46]
    np.testing.assert_allclose(r["ratio"], r["adapted"] / r["frozen"])
    # max_steps_per_task: the task's episodes in order until the budget
    eps, tasks = split_episodes(data, "test", N, M, max_steps_per_task=100)
    assert [len(u) for u in (u for _, u in eps)] == [60, 60, 40, 40] and tasks == [0, 1, 0, 1]
    assert len(split_episodes(data, "train", N, M)[0]) == 2


def test_shipped_grn_on_a_small_generated_dataset():
    d = mk.generate_dataset("grn", num_tasks=2, train_windows=20, val_windows=20, test_windows=300,
                            progress=False)
    rows = replay_table(mk.pretrained("grn"), d, [{"alpha": 1.5, "input_weight": 1.0}], progress=False)
    (row,) = rows
    assert row["tasks"] == [0, 1] and np.all(np.isfinite(row["ratio_per_task"]))
    assert row["frozen_mean"] > 0 and row["count"] > 0


def test_bad_arguments_are_mako_errors(exact, tmp_path):
    path, data = exact
    good = [{"alpha": 1.0, "input_weight": 1.0}]
    cases = [
        (InvalidParameterError, {"candidates": [{"alpha": 2.5, "input_weight": 1.0}]}),
        (InvalidParameterError, {"candidates": [{"alpha": 1.0, "input_weight": 0.0}]}),
        (ConfigError, {"candidates": [{"alpha": 1.0, "law": "fancy"}]}),
        (ConfigError, {"candidates": [{"alpha": 1.0, "noise_set": "disc"}]}),
        (ConfigError, {"candidates": [{"alpha": 1.0, "beta": 2}]}),
        (ConfigError, {"candidates": [{"alpha": "fast"}]}),
        (ConfigError, {"candidates": [1.0]}),
        (ConfigError, {"split": "holdout"}),
        (ConfigError, {"stride": 0}),
        (ConfigError, {"max_steps_per_task": -1}),
        (DatasetError, {"dataset": tmp_path / "missing.npz"}),
        (DatasetError, {"dataset": {**data, "system": "grn"}}),
        (DatasetError, {"dataset": {k: v for k, v in data.items() if k != "episode_split"}}),
        (ShapeError, {"dataset": {**data, "x": data["x"][:, :3]}}),
    ]
    for err, kw in cases:
        args = {"model": path, "dataset": data, "candidates": good, "progress": False, **kw}
        with pytest.raises(err):
            replay_table(**args)
    model = mk.KoopmanModel.load(path)
    eps, tasks = split_episodes(data, "test", N, M)
    x, u = eps[0]
    for err, e, t in [(ShapeError, [(x[:-1], u)], [0]), (ShapeError, eps, tasks[:-1]),
                      (InvalidParameterError, [(x, u)], [-1])]:
        with pytest.raises(err):
            _core.replay_prediction_error(model._inner, e, t, "robust", 1.5, 1.0, "ball", 0.0, 0.0)
    bad = x.copy()
    bad[3, 1] = np.nan
    with pytest.raises(MakoError, match="episode 0 X"):
        _core.replay_prediction_error(model._inner, [(bad, u)], [0], "robust", 1.5, 1.0, "ball", 0.0, 0.0)
