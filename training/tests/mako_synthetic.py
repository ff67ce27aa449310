"""Synthetic datasets in the documented .npz format (docs/dataset_format.md)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np


def toy_spec(name: str, n: int, m: int, param_names: list[str]) -> dict[str, Any]:
    """A system description with the keys of mako_rs.SystemSpec (dataset format version 2)."""
    return {
        "name": name,
        "state_dim": n,
        "input_dim": m,
        "u_low": [-1.0] * m,
        "u_high": [1.0] * m,
        "x_ref": [0.0] * n,
        "q": [1.0] * n,
        "r": [0.1] * m,
        "u_ref": None,
        "alpha": 1.5,
        "noise_set": "ball",
        "eps_w": 1e-6,
        "eps_v": 1e-4,
        "horizon": 16,
        "terminal": "hard_then_soft",
        "terminal_components": "all",
        "end_weight": 1.0,
        "penalize_first_move": True,
        "state_names": [f"x{i}" for i in range(n)],
        "input_names": [f"u{i}" for i in range(m)],
        "param_names": param_names,
    }


def make_linear_dataset(
    path: Path,
    num_tasks: int = 3,
    n: int = 4,
    m: int = 1,
    episodes: tuple[int, int, int] = (6, 2, 2),
    length: int = 60,
    seed: int = 0,
    system: str = "cartpole",
    num_params: int = 2,
    spec: dict[str, Any] | None = None,
) -> Path:
    """x_{k+1} = M_i x_k + N_i u_k per task i; Koopman-exact with the identity encoder.

    Format version 1, or version 2 when ``spec`` (a system description) is given.
    Each task has ``num_params`` ≥ 2 parameters; the first two shape M_i and N_i.
    """
    rng = np.random.default_rng(seed)
    H = 16
    # smooth, slowly rotating and decaying modes, like a sampled continuous-time plant
    S = rng.normal(size=(n, n))
    L = 0.15 * (S - S.T) - 0.05 * np.eye(n)
    base = np.eye(n)
    term = np.eye(n)
    for k in range(1, 12):  # expm(L)
        term = term @ L / k
        base = base + term
    xs, us, starts, ep_task, ep_split = [], [], [0], [], []
    win: dict[str, list[int]] = {"train": [], "val": [], "test": []}
    wtask: dict[str, list[int]] = {"train": [], "val": [], "test": []}
    params = []
    row = 0
    for i in range(num_tasks):
        th = rng.uniform(0.5, 1.5, size=num_params)
        params.append(th)
        M = base * (0.97 + 0.03 * th[0] / 1.5)
        N = rng.normal(size=(n, m)) * 0.3 * th[1]
        for code, split in enumerate(("train", "val", "test")):
            for _ in range(episodes[code]):
                x = np.empty((length, n))
                u = rng.uniform(-1, 1, size=(length, m))
                u[-1] = 0.0
                x[0] = rng.uniform(-1, 1, size=n)
                for k in range(length - 1):
                    x[k + 1] = M @ x[k] + N @ u[k] + 0.001 * rng.normal(size=n)
                xs.append(x)
                us.append(u)
                for j in range(length - H + 1):
                    win[split].append(row + j)
                    wtask[split].append(i)
                row += length
                starts.append(row)
                ep_task.append(i)
                ep_split.append(code)
    X = np.concatenate(xs)
    U = np.concatenate(us)
    tw = np.array(win["train"], dtype=np.int64)
    allx = X[tw[:, None] + np.arange(H)].reshape(-1, n)
    allu = U[tw[:, None] + np.arange(H - 1)].reshape(-1, m)
    xstd = allx.std(0)
    ustd = allu.std(0)
    arrays = {
        "format": np.array("mako-dataset"),
        "format_version": np.array(1, dtype=np.int64),
        "system": np.array(system),
        "config": np.array(json.dumps({"seed": seed})),
        "window": np.array(H, dtype=np.int64),
        "task_params": np.array(params, dtype=np.float64),
        "x": X,
        "u": U,
        "episode_start": np.array(starts, dtype=np.int64),
        "episode_task": np.array(ep_task, dtype=np.int32),
        "episode_split": np.array(ep_split, dtype=np.uint8),
        "x_mean": allx.mean(0),
        "x_std": np.where(xstd < 1e-6, 1.0, xstd),
        "u_mean": allu.mean(0),
        "u_std": np.where(ustd < 1e-6, 1.0, ustd),
    }
    for s in ("train", "val", "test"):
        arrays[f"{s}_windows"] = np.array(win[s], dtype=np.int64)
        arrays[f"{s}_task"] = np.array(wtask[s], dtype=np.int32)
    if spec is not None:
        arrays["format_version"] = np.array(2, dtype=np.int64)
        arrays["spec"] = np.array(json.dumps(spec))
    np.savez(path, **arrays)
    return path
