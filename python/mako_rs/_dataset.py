"""Meta-training dataset generation (SPEC §2): Rust generates, numpy writes the .npz
described in docs/dataset_format.md (version 2: version 1 plus the system's spec)."""

from __future__ import annotations

import contextlib
import json
import os
import time
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from mako_rs import _core
from mako_rs._arrays import ensure_writable_dir, f64, seed_arg
from mako_rs._atomic import atomic_file, output_lock
from mako_rs._plant import system_info
from mako_rs._system import SystemSpec, system_spec
from mako_rs.exceptions import DatasetError, MakoIOError

FORMAT = "mako-dataset"
FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)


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

    Examples:
        ```python
        import mako_rs as mk

        data = mk.generate_dataset("grn", "data/grn_small.npz", num_tasks=3,
                                   train_windows=500, val_windows=50, test_windows=50,
                                   progress=False)
        print(data["task_params"].shape)  # (3, 2)
        ```
    """
    info = system_info(system)
    tp = None if task_params is None else f64(task_params, "task_params", 2)
    if path is not None:
        path = writable_npz(path)
    with dataset_lock(path):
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
        return finish_dataset(d, system_spec(system), config, path)


def dataset_lock(path: Path | None) -> Any:
    """One writer of the dataset file ``path`` at a time, held from before the work to the
    rename: a second writer fails at once with OutputBusyError naming the holder's PID
    (mako_rs._atomic); nothing to hold without a path."""
    return contextlib.nullcontext() if path is None else output_lock(path, "dataset")


def finish_dataset(d: dict[str, Any], spec: SystemSpec, config: dict[str, Any],
                   path: Path | None) -> dict[str, Any]:
    """Add the format keys, the spec and the config to the arrays; write them to ``path``
    (checked by :func:`writable_npz` before the work) when given."""
    d.update(
        format=np.array(FORMAT),
        format_version=np.array(FORMAT_VERSION, dtype=np.int64),
        system=np.array(spec.name),
        spec=np.array(spec.to_json()),
        config=np.array(json.dumps(config)),
        window=np.array(_core.WINDOW, dtype=np.int64),
    )
    if path is not None:
        # Written under a name unique to this process next to the target and renamed, under
        # the target's lock: an interrupted write never leaves a truncated file under the
        # final name, and two writers never share a temporary file.
        with output_lock(path, "dataset"), atomic_file(path, suffix=".npz") as tmp:
            np.savez(tmp, **d)
    return d


def writable_npz(path: str | os.PathLike[str]) -> Path:
    """Checked before any work: the path ends in .npz (numpy would append it silently) and
    its folder can be created and written."""
    p = Path(path)
    if p.suffix != ".npz":
        raise DatasetError(f"{p}: a dataset path must end in .npz")
    if p.is_dir():
        raise DatasetError(f"{p}: is a directory")
    try:
        ensure_writable_dir(p.parent)
    except OSError as e:
        raise MakoIOError(f"{p}: cannot write the dataset here ({e.strerror})") from None
    return p


def load_dataset(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a dataset .npz back into a dict of arrays (strings as Python str). A missing,
    foreign or damaged file is a DatasetError naming the path.

    Examples:
        ```python
        import mako_rs as mk

        mk.generate_dataset("grn", "data/grn_small.npz", num_tasks=2, train_windows=100,
                            val_windows=10, test_windows=10, progress=False)
        data = mk.load_dataset("data/grn_small.npz")
        print(data["system"], data["format_version"])
        ```
    """
    p = Path(path)
    if not p.is_file():
        raise DatasetError(f"{p}: no such dataset file")
    try:
        with np.load(p, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise DatasetError(f"{p}: not a readable .npz file ({e})") from None
    if "format" not in d or str(d["format"]) != FORMAT:
        found = str(d["format"]) if "format" in d else "no format field"
        raise DatasetError(f"{p}: not a mako dataset ({found}; docs/dataset_format.md)")
    version = int(d["format_version"]) if "format_version" in d else None
    if version not in READABLE_VERSIONS:
        raise DatasetError(f"{p}: dataset format_version {version}; this mako reads {READABLE_VERSIONS}")
    for k in ("format", "system", "config") + (("spec",) if version >= 2 else ()):
        if k not in d:
            raise DatasetError(f"{p}: mako dataset without its {k!r} field")
        d[k] = str(d[k])
    check_task_indices(d, str(p))
    return d


def check_task_indices(d: dict[str, Any], label: str = "dataset") -> None:
    """Every task index (``episode_task``, ``train_task``, ``val_task``, ``test_task``) names
    a row of ``task_params`` (docs/dataset_format.md: the tasks are 0..N-1): a DatasetError
    naming the field, the index and the task count otherwise. Checked where a dataset is
    read (load_dataset) and before a replay, so that no tuning is chosen from a task that
    does not exist."""
    if "task_params" not in d:
        return
    tp = np.asarray(d["task_params"])
    count = int(tp.shape[0]) if tp.ndim >= 1 else 0
    for key in ("episode_task", "train_task", "val_task", "test_task"):
        if key not in d:
            continue
        t = np.asarray(d[key])
        if t.size == 0:
            continue
        if not np.issubdtype(t.dtype, np.integer):
            raise DatasetError(f"{label}: {key} must hold integer task indices, got dtype {t.dtype}")
        bad = t[(t < 0) | (t >= count)]
        if bad.size:
            raise DatasetError(f"{label}: {key} holds task {int(bad[0])}, but task_params has {count} row(s) "
                               f"(tasks 0..{count - 1}; docs/dataset_format.md)")
