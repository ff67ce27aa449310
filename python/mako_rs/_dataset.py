"""Meta-training dataset generation (SPEC §2): Rust generates, numpy writes the .npz
described in docs/dataset_format.md."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from mako_rs import _core
from mako_rs._arrays import f64, seed_arg
from mako_rs._plant import system_info

FORMAT = "mako-dataset"
FORMAT_VERSION = 1


def generate_dataset(
    system: str,
    path: str | os.PathLike[str] | None = None,
    *,
    num_tasks: int | None = None,
    train_windows: int = 50_000,
    val_windows: int = 5_000,
    test_windows: int = 5_000,
    seed: int = 0,
    noise: bool = True,
    task_params: Any = None,
    masscart: float = 1.4,
    theta_threshold_deg: float = 20.0,
    progress: bool = True,
) -> dict[str, Any]:
    """Generate a dataset; write it to ``path`` (.npz) when given. Returns the arrays.

    ``task_params`` (N, 2) fixes the tasks (e.g. the nominal setting only, for the DeSKO
    baseline); otherwise N tasks are drawn from the training ranges.
    """
    info = system_info(system)
    tp = None if task_params is None else f64(task_params, "task_params", 2)
    t0 = time.perf_counter()
    d = _core.generate_dataset(
        system, num_tasks, train_windows, val_windows, test_windows, seed_arg(seed), noise, tp,
        masscart, theta_threshold_deg, progress,
    )
    elapsed = time.perf_counter() - t0
    config = {
        "system": system,
        "num_tasks": int(d["task_params"].shape[0]),
        "train_windows": train_windows,
        "val_windows": val_windows,
        "test_windows": test_windows,
        "seed": seed,
        "noise": noise,
        "task_params_given": task_params is not None,
        "masscart": masscart,
        "theta_threshold_deg": theta_threshold_deg,
        "n": info.n,
        "m": info.m,
        "generation_seconds": elapsed,
    }
    d.update(
        format=np.array(FORMAT),
        format_version=np.array(FORMAT_VERSION, dtype=np.int64),
        system=np.array(system),
        config=np.array(json.dumps(config)),
        window=np.array(16, dtype=np.int64),
    )
    if path is not None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, **d)
    return d


def load_dataset(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a dataset .npz back into a dict of arrays (strings as Python str)."""
    with np.load(path, allow_pickle=False) as z:
        d = {k: z[k] for k in z.files}
    for k in ("format", "system", "config"):
        d[k] = str(d[k])
    if d.get("format") != FORMAT:
        from mako_rs.exceptions import ConfigError

        raise ConfigError(f"{path}: not a mako dataset (format={d.get('format')!r})")
    return d
