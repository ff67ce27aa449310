"""Scoring adaptation-law candidates on logged data (issue 16, "tune from logged data").

The Rust core replays the law along recorded episodes (crates/mako-core/src/replay.rs): from
the task-mean operators, every ``stride`` steps the adapted and the frozen operators predict
the next ``horizon`` states, then the law takes its step. A candidate's ratio adapted/frozen
below 1 means the law predicts better than no adaptation on that task's data — no plant and no
MPC needed, so a grid of (α, κ) takes seconds instead of closed-loop hours.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from mako_rs import _core
from mako_rs._control import controller_config, resolve_spec
from mako_rs._dataset import check_task_indices, load_dataset
from mako_rs._model import KoopmanModel
from mako_rs._progress import progress_bar
from mako_rs.exceptions import ConfigError, DatasetError, ShapeError

SPLITS = {"train": 0, "val": 1, "test": 2}
# Defaults sized for the shipped reactor model (h = 256, 20 tasks): 10 candidates in ~18 s
# on 2 shared cores (the law still updates at every step; only the scoring is strided).
# 2000 steps = four 500-step episodes carried over; a 1000-step budget ranked large steps
# (α = 1.1) too well against the whole test split (their error grows with the operators' life).
DEFAULT_STRIDE = 10
DEFAULT_MAX_STEPS_PER_TASK = 2000
CANDIDATE_KEYS = ("alpha", "input_weight", "law", "noise_set", "eps_w", "eps_v")


def _model(model: Any) -> KoopmanModel:
    if isinstance(model, KoopmanModel):
        return model
    if isinstance(model, (str, os.PathLike)):
        return KoopmanModel.load(model)
    raise ConfigError(f"model must be a mako_rs.KoopmanModel or a model file path, got {type(model).__name__}")


def split_episodes(dataset: dict[str, Any], split: str, n: int, m: int,
                   max_steps_per_task: int | None = None) -> tuple[list[tuple[np.ndarray, np.ndarray]], list[int]]:
    """The episodes (X (T+1, n), U (T, m)) of one split and their tasks, in file order; with
    ``max_steps_per_task``, each task's episodes are taken in order until that many
    transitions (the last one cut short)."""
    if split not in SPLITS:
        raise ConfigError(f"unknown split {split!r}; valid: {', '.join(SPLITS)}")
    try:
        x = np.ascontiguousarray(dataset["x"], dtype=np.float64)
        u = np.ascontiguousarray(dataset["u"], dtype=np.float64)
        start = np.asarray(dataset["episode_start"], dtype=np.int64)
        task = np.asarray(dataset["episode_task"], dtype=np.int64)
        which = np.asarray(dataset["episode_split"], dtype=np.int64)
    except KeyError as e:
        raise DatasetError(f"dataset without its {e.args[0]!r} field (docs/dataset_format.md)") from None
    if x.ndim != 2 or u.ndim != 2 or x.shape[1] != n or u.shape[1] != m or len(x) != len(u):
        raise ShapeError(f"dataset x {x.shape} and u {u.shape} do not fit the model (n = {n}, m = {m})")
    if len(start) != len(task) + 1 or len(task) != len(which):
        raise DatasetError("dataset episode_start / episode_task / episode_split lengths disagree")
    check_task_indices(dataset)
    episodes: list[tuple[np.ndarray, np.ndarray]] = []
    tasks: list[int] = []
    used: dict[int, int] = {}
    for ep in np.flatnonzero(which == SPLITS[split]):
        a, b, t = int(start[ep]), int(start[ep + 1]), int(task[ep])
        steps = b - a - 1
        if max_steps_per_task is not None:
            steps = min(steps, max_steps_per_task - used.get(t, 0))
        if steps < 1:
            continue
        used[t] = used.get(t, 0) + steps
        episodes.append((x[a:a + steps + 1], u[a:a + steps]))
        tasks.append(t)
    if not episodes:
        raise DatasetError(f"the dataset has no {split!r} episodes with at least one transition")
    return episodes, tasks


def _candidate(c: Any, defaults: dict[str, Any]) -> dict[str, Any]:
    if not isinstance(c, dict):
        raise ConfigError(f"a candidate is a dict with keys among {CANDIDATE_KEYS}, got {c!r}")
    unknown = sorted(set(c) - set(CANDIDATE_KEYS))
    if unknown:
        raise ConfigError(f"unknown candidate key(s) {unknown}; valid: {', '.join(CANDIDATE_KEYS)}")
    out = {"law": "robust", **{k: defaults[k] for k in CANDIDATE_KEYS if k != "law"}, **c}
    try:
        for k in ("alpha", "input_weight", "eps_w", "eps_v"):
            out[k] = float(out[k])
    except (TypeError, ValueError) as e:
        raise ConfigError(f"candidate {c!r}: {e}") from None
    if not isinstance(out["law"], str) or not isinstance(out["noise_set"], str):
        raise ConfigError(f"candidate {c!r}: law and noise_set are names")
    return out


def replay_table(model: Any, dataset: str | os.PathLike[str] | dict[str, Any],
                 candidates: Sequence[dict[str, Any]], split: str = "test", *,
                 stride: int = DEFAULT_STRIDE,
                 max_steps_per_task: int | None = DEFAULT_MAX_STEPS_PER_TASK,
                 horizon: int = _core.WINDOW - 1, carry_over: bool = True,
                 progress: bool = True) -> list[dict[str, Any]]:
    """Score each candidate law by replaying it along the ``split`` episodes of ``dataset``.

    ``model``: a :class:`~mako_rs.KoopmanModel` or a model file. ``dataset``: a dataset file
    (docs/dataset_format.md) or the dict :func:`mako_rs.load_dataset` returns. Each candidate
    is a dict with ``alpha`` and ``input_weight`` (κ) and optionally ``law`` ("robust" by
    default, or "nominal" / "none") and ``noise_set`` / ``eps_w`` / ``eps_v``; what is left
    out is the model's controller default (``controller_config(spec, "robust")``).

    Returns one row per candidate: ``alpha``, ``input_weight``, ``law``, ``ratio_per_task``
    (adapted / frozen mean ``horizon``-step squared error per task, ascending task id),
    ``ratio_mean``, ``ratio_max``, ``adapted_mean``, ``frozen_mean`` (over tasks), ``count``
    (predictions scored) and ``seconds``.
    """
    mdl = _model(model)
    data = load_dataset(dataset) if isinstance(dataset, (str, os.PathLike)) else dataset
    if not isinstance(data, dict):
        raise DatasetError(f"dataset must be a path or the dict load_dataset returns, got {type(data).__name__}")
    if "system" in data and str(data["system"]) != mdl.system:
        raise DatasetError(f"the dataset is for {str(data['system'])!r}, the model for {mdl.system!r}")
    for name, v in (("stride", stride), ("horizon", horizon), ("max_steps_per_task", max_steps_per_task)):
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1):
            raise ConfigError(f"{name} must be a positive integer, got {v!r}")
    defaults = controller_config(resolve_spec(mdl, None), "robust").to_dict()
    rows_in = [_candidate(c, defaults) for c in candidates]
    episodes, tasks = split_episodes(data, split, mdl.n, mdl.m, max_steps_per_task)

    bar = progress_bar(len(rows_in), f"{mdl.system} replay", progress, unit="candidate")
    rows = []
    try:
        for c in rows_in:
            t0 = time.perf_counter()
            r = _core.replay_prediction_error(
                mdl._inner, episodes, tasks, c["law"], c["alpha"], c["input_weight"], c["noise_set"],
                c["eps_w"], c["eps_v"], int(horizon), int(stride), bool(carry_over))
            scored = r["count"] > 0
            ratio = r["ratio"]
            rows.append({
                **c,
                "tasks": r["task"].tolist(),
                "ratio_per_task": ratio.tolist(),
                "ratio_mean": float(np.mean(ratio[scored])) if scored.any() else float("nan"),
                "ratio_max": float(np.max(ratio[scored])) if scored.any() else float("nan"),
                "adapted_mean": float(np.mean(r["adapted"][scored])) if scored.any() else float("nan"),
                "frozen_mean": float(np.mean(r["frozen"][scored])) if scored.any() else float("nan"),
                "count": int(r["count"].sum()),
                "seconds": time.perf_counter() - t0,
            })
            bar.update(1)
    finally:
        bar.close()
    return rows
