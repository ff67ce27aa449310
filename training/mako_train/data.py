"""Dataset loading and window batches (format: docs/dataset_format.md).

The file stores episodes plus a window index (SPEC §2); a window is the row ``r`` of its
first state: states ``x[r:r+H]`` and inputs ``u[r:r+H-1]``. Windows are never materialized
for the whole set: the normalized episode rows live once on the device as float32, and a
batch of windows is one gather ``rows[start[:, None] + arange(H)]``.

Training batches follow SPEC §3: every step takes ⌈batch_size/N⌉ windows from *every* task.
They are grouped by task: ``Batch.x`` has shape (G, b, H, n) with ``Batch.task`` (G,) the
task of each group, so per-task operators apply as one batched matmul. ``Batch.flat()``
gives the (B, H, n) / (B, H-1, m) / (B,) view.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .config import SYSTEM_NAME

SPLITS = ("train", "val", "test")
FORMAT = "mako-dataset"
FORMAT_VERSION = 2  # the version written today; every version in READ_VERSIONS is read
READ_VERSIONS = (1, 2)  # version 2 = version 1 + the `spec` key

_REQUIRED = (
    "format",
    "format_version",
    "system",
    "config",
    "window",
    "task_params",
    "x",
    "u",
    "episode_start",
    "episode_task",
    "episode_split",
    "train_windows",
    "val_windows",
    "test_windows",
    "train_task",
    "val_task",
    "test_task",
    "x_mean",
    "x_std",
    "u_mean",
    "u_std",
)


class DatasetFormatError(ValueError):
    """The .npz does not follow docs/dataset_format.md."""


def _scalar_str(v: np.ndarray) -> str:
    s = v[()] if isinstance(v, np.ndarray) else v
    if isinstance(s, bytes):
        return s.decode()
    return str(s)


@dataclass
class Split:
    """Window starts of one split and their tasks, also grouped per task."""

    windows: np.ndarray  # (W,) int64
    task: np.ndarray  # (W,) int64
    by_task: list[np.ndarray]  # N arrays of window starts

    @property
    def size(self) -> int:
        return int(self.windows.shape[0])


class MakoDataset:
    """One system's dataset: episodes, window index per split, normalization."""

    def __init__(
        self, arrays: dict[str, np.ndarray], path: str | Path = "<memory>", validate: bool = True
    ) -> None:
        self.path = str(path)
        missing = [k for k in _REQUIRED if k not in arrays]
        if missing:
            raise DatasetFormatError(f"{self.path}: missing keys {missing}")
        fmt = _scalar_str(arrays["format"])
        if fmt != FORMAT:
            raise DatasetFormatError(f"{self.path}: format is {fmt!r}, expected {FORMAT!r}")
        version = int(arrays["format_version"])
        if version not in READ_VERSIONS:
            raise DatasetFormatError(
                f"{self.path}: format_version {version}, this reader supports {READ_VERSIONS}"
            )
        self.format_version = version
        self.system = _scalar_str(arrays["system"])
        if not SYSTEM_NAME.fullmatch(self.system):
            raise DatasetFormatError(
                f"{self.path}: system {self.system!r} is not a valid name ([A-Za-z0-9_.-]+)"
            )
        # version 2: the system's description (mako_rs.SystemSpec) as JSON, kept verbatim
        self.spec_json: str | None = None
        self.spec: dict[str, Any] | None = None
        if version >= 2:
            if "spec" not in arrays:
                raise DatasetFormatError(
                    f"{self.path}: missing key 'spec' (required by format_version {version})"
                )
            self.spec_json = _scalar_str(arrays["spec"])
            self.spec = self._parse_spec(self.spec_json)
        cfg_text = _scalar_str(arrays["config"])
        try:
            self.config: dict[str, Any] = json.loads(cfg_text) if cfg_text else {}
        except json.JSONDecodeError as e:
            raise DatasetFormatError(f"{self.path}: config is not JSON: {e}") from None
        self.window = int(arrays["window"])
        self.task_params = np.asarray(arrays["task_params"], dtype=np.float64)
        self.x = np.asarray(arrays["x"], dtype=np.float64)
        self.u = np.asarray(arrays["u"], dtype=np.float64)
        self.episode_start = np.asarray(arrays["episode_start"], dtype=np.int64)
        self.episode_task = np.asarray(arrays["episode_task"], dtype=np.int64)
        self.episode_split = np.asarray(arrays["episode_split"], dtype=np.int64)
        self.x_mean = np.asarray(arrays["x_mean"], dtype=np.float64)
        self.x_std = np.asarray(arrays["x_std"], dtype=np.float64)
        self.u_mean = np.asarray(arrays["u_mean"], dtype=np.float64)
        self.u_std = np.asarray(arrays["u_std"], dtype=np.float64)
        if self.task_params.ndim != 2 or 0 in self.task_params.shape:
            raise DatasetFormatError(
                f"{self.path}: task_params has shape {self.task_params.shape}, expected (N, p) "
                "with N >= 1 tasks and p >= 1 parameters"
            )
        self.num_tasks = int(self.task_params.shape[0])
        if self.spec is not None:
            self._check_spec_against_arrays(self.spec)
        self.splits: dict[str, Split] = {}
        for name in SPLITS:
            w = np.asarray(arrays[f"{name}_windows"], dtype=np.int64)
            t = np.asarray(arrays[f"{name}_task"], dtype=np.int64)
            if w.shape != t.shape or w.ndim != 1:
                raise DatasetFormatError(
                    f"{self.path}: {name}_windows {w.shape} and {name}_task {t.shape} differ"
                )
            if t.size and (t.min() < 0 or t.max() >= self.num_tasks):
                raise DatasetFormatError(f"{self.path}: {name}_task out of range")
            by_task = [w[t == i] for i in range(self.num_tasks)]
            self.splits[name] = Split(w, t, by_task)
        if validate:
            self._validate()

    def _parse_spec(self, text: str) -> dict[str, Any]:
        """The `spec` JSON object; its full rules are mako_rs.SystemSpec's, checked there."""
        try:
            spec = json.loads(text)
        except json.JSONDecodeError as e:
            raise DatasetFormatError(f"{self.path}: spec is not JSON: {e}") from None
        if not isinstance(spec, dict):
            raise DatasetFormatError(
                f"{self.path}: spec is JSON {type(spec).__name__}, expected an object"
            )
        missing = [k for k in ("name", "state_dim", "input_dim") if k not in spec]
        if missing:
            raise DatasetFormatError(f"{self.path}: spec lacks keys {missing}")
        if spec["name"] != self.system:
            raise DatasetFormatError(
                f"{self.path}: spec names system {spec['name']!r}, but system is {self.system!r}"
            )
        for k in ("state_dim", "input_dim"):
            if not isinstance(spec[k], int) or isinstance(spec[k], bool) or spec[k] < 1:
                raise DatasetFormatError(
                    f"{self.path}: spec {k} = {spec[k]!r} is not a positive integer"
                )
        return spec

    def _check_spec_against_arrays(self, spec: dict[str, Any]) -> None:
        shapes = (self.x.shape, self.u.shape)
        if self.x.ndim != 2 or self.u.ndim != 2:
            raise DatasetFormatError(f"{self.path}: x {shapes[0]} and u {shapes[1]} are not 2-d")
        if (spec["state_dim"], spec["input_dim"]) != (self.x.shape[1], self.u.shape[1]):
            raise DatasetFormatError(
                f"{self.path}: spec says state_dim={spec['state_dim']}, "
                f"input_dim={spec['input_dim']}, but x is {shapes[0]} and u is {shapes[1]}"
            )
        names = spec.get("param_names")
        if names is None:
            return
        if not isinstance(names, list) or not all(isinstance(v, str) for v in names):
            raise DatasetFormatError(f"{self.path}: spec param_names is not a list of strings")
        if names and len(names) != self.task_params.shape[1]:
            raise DatasetFormatError(
                f"{self.path}: spec has {len(names)} param_names, but task_params has "
                f"{self.task_params.shape[1]} columns"
            )

    @classmethod
    def load(cls, path: str | Path, validate: bool = True) -> MakoDataset:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        return cls(arrays, path, validate)

    # ------------------------------------------------------------ properties
    @property
    def n(self) -> int:
        return int(self.x.shape[1])

    @property
    def m(self) -> int:
        return int(self.u.shape[1])

    @property
    def param_names(self) -> list[str] | None:
        """Names of the p task parameters, from the spec (None: no spec or no names)."""
        names = self.spec.get("param_names") if self.spec else None
        return list(names) if names else None

    def summary(self) -> dict[str, Any]:
        return {
            "path": self.path,
            "system": self.system,
            "n": self.n,
            "m": self.m,
            "num_tasks": self.num_tasks,
            "rows": int(self.x.shape[0]),
            "episodes": int(self.episode_task.shape[0]),
            "window": self.window,
            **{f"{s}_windows": self.splits[s].size for s in SPLITS},
            "generation_config": self.config,
        }

    def data_range(self) -> dict[str, list[float]]:
        """Per-dimension min/max of the states and inputs the model is trained on: the
        controller warns when a spec's set point or input box leaves them."""
        return {"x_min": self.x.min(axis=0).tolist(), "x_max": self.x.max(axis=0).tolist(),
                "u_min": self.u.min(axis=0).tolist(), "u_max": self.u.max(axis=0).tolist()}

    # ------------------------------------------------------------ checks
    def _validate(self) -> None:
        p, H = self.path, self.window
        if H < 2:
            raise DatasetFormatError(f"{p}: window {H} < 2")
        if self.x.ndim != 2 or self.u.ndim != 2 or self.x.shape[0] != self.u.shape[0]:
            raise DatasetFormatError(f"{p}: x {self.x.shape} and u {self.u.shape} mismatch")
        for name, arr, dim in (
            ("x_mean", self.x_mean, self.n),
            ("x_std", self.x_std, self.n),
            ("u_mean", self.u_mean, self.m),
            ("u_std", self.u_std, self.m),
        ):
            if arr.shape != (dim,):
                raise DatasetFormatError(f"{p}: {name} has shape {arr.shape}, expected ({dim},)")
            if not np.all(np.isfinite(arr)):
                raise DatasetFormatError(f"{p}: {name} is not finite")
        if not np.all(np.isfinite(self.task_params)):
            raise DatasetFormatError(f"{p}: task_params has non-finite values")
        if np.any(self.x_std <= 0) or np.any(self.u_std <= 0):
            raise DatasetFormatError(f"{p}: a std entry is not positive")
        if not (np.all(np.isfinite(self.x)) and np.all(np.isfinite(self.u))):
            raise DatasetFormatError(f"{p}: x or u has non-finite values")
        es = self.episode_start
        E = self.episode_task.shape[0]
        if (
            es.shape != (E + 1,)
            or es[0] != 0
            or es[-1] != self.x.shape[0]
            or np.any(np.diff(es) < 0)
        ):
            raise DatasetFormatError(f"{p}: episode_start is not a valid row-offset array")
        if self.episode_split.shape != (E,):
            raise DatasetFormatError(f"{p}: episode_split shape {self.episode_split.shape}")
        tasks = np.unique(self.episode_task)
        if tasks.size != self.num_tasks or (
            tasks.size and (tasks[0] != 0 or tasks[-1] != self.num_tasks - 1)
        ):
            raise DatasetFormatError(
                f"{p}: task_params has N={self.num_tasks} rows, but episode_task holds "
                f"tasks {tasks.tolist()[:10]}{' …' if tasks.size > 10 else ''} "
                f"(expected every task 0..{self.num_tasks - 1})"
            )
        for code, name in enumerate(SPLITS):
            s = self.splits[name]
            if s.size == 0:
                continue
            e = np.searchsorted(es, s.windows, side="right") - 1
            if np.any(s.windows < 0) or np.any(e >= E):
                raise DatasetFormatError(f"{p}: {name}_windows out of range")
            if np.any(s.windows + H > es[e + 1]):
                raise DatasetFormatError(f"{p}: a {name} window crosses an episode boundary")
            if np.any(self.episode_split[e] != code):
                raise DatasetFormatError(
                    f"{p}: a {name} window lies in an episode of another split"
                )
            if np.any(self.episode_task[e] != s.task):
                raise DatasetFormatError(f"{p}: {name}_task disagrees with episode_task")
        if self.splits["train"].size == 0:
            raise DatasetFormatError(f"{p}: no training windows")
        empty = [i for i, w in enumerate(self.splits["train"].by_task) if w.size == 0]
        if empty:
            raise DatasetFormatError(f"{p}: tasks {empty} have no training windows")

    # ------------------------------------------------------------ tensors
    def normalized_rows(
        self, device: torch.device | str = "cpu"
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(x̄, ū) of every row as float32 tensors on ``device``."""
        xn = (self.x - self.x_mean) / self.x_std
        un = (self.u - self.u_mean) / self.u_std
        return (
            torch.as_tensor(xn, dtype=torch.float32, device=device),
            torch.as_tensor(un, dtype=torch.float32, device=device),
        )


@dataclass
class Batch:
    """Windows grouped by task: x (G, b, H, n), u (G, b, H-1, m), task (G,)."""

    x: torch.Tensor
    u: torch.Tensor
    task: torch.Tensor
    all_tasks: bool = False  # True: G = N and task == arange(N)

    @property
    def rollout_task(self) -> torch.Tensor | None:
        """What the model indexes its operators with; None when every task is present in order."""
        return None if self.all_tasks else self.task

    def flat(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        G, b, H, n = self.x.shape
        return (
            self.x.reshape(G * b, H, n),
            self.u.reshape(G * b, H - 1, -1),
            self.task.repeat_interleave(b),
        )


class WindowGatherer:
    """Gathers windows from normalized episode rows held on one device."""

    def __init__(self, dataset: MakoDataset, device: torch.device | str = "cpu") -> None:
        self.device = torch.device(device)
        self.H = dataset.window
        self.xn, self.un = dataset.normalized_rows(self.device)
        self._offsets = torch.arange(self.H, device=self.device)

    def gather(self, starts: torch.Tensor, task: torch.Tensor | None = None) -> Batch:
        """``starts`` (G, b) window starts of tasks ``task`` (G,) → a Batch.

        ``task=None``: G is the number of tasks and group i is task i (training batches).
        """
        rows = starts.to(self.device).unsqueeze(-1) + self._offsets  # (G, b, H)
        all_tasks = task is None
        if task is None:
            task = torch.arange(starts.shape[0], device=self.device)
        return Batch(self.xn[rows], self.un[rows[..., :-1]], task.to(self.device), all_tasks)


def per_task_batch(batch_size: int, num_tasks: int) -> int:
    """⌈batch_size / N⌉ windows from every task per step (SPEC §3)."""
    return max(1, math.ceil(batch_size / num_tasks))


class TaskBatchSampler:
    """Per-epoch plans of training window starts, shape (steps, N, b).

    An epoch is one pass over the task with the most training windows:
    ``steps = ⌈W_max / b⌉`` (capped by ``max_steps``); each task's windows are visited in a
    fresh random order, tasks with fewer windows wrap around into a new permutation.
    """

    def __init__(
        self,
        by_task: list[np.ndarray],
        per_task: int,
        rng: np.random.Generator,
        max_steps: int | None = None,
    ) -> None:
        self.by_task = by_task
        self.per_task = per_task
        self.rng = rng
        w_max = max(int(w.size) for w in by_task)
        steps = math.ceil(w_max / per_task)
        self.steps_per_epoch = min(steps, max_steps) if max_steps else steps

    def epoch_plan(self) -> np.ndarray:
        need = self.steps_per_epoch * self.per_task
        plan = np.empty((len(self.by_task), need), dtype=np.int64)
        for i, w in enumerate(self.by_task):
            parts, have = [], 0
            while have < need:
                parts.append(w[self.rng.permutation(w.size)])
                have += w.size
            plan[i] = np.concatenate(parts)[:need]
        return plan.reshape(len(self.by_task), self.steps_per_epoch, self.per_task).transpose(
            1, 0, 2
        )


def eval_subset(split: Split, max_per_task: int | None, seed: int) -> list[np.ndarray]:
    """Per-task window starts to evaluate on: all, or a fixed seeded subsample per task."""
    if max_per_task is None:
        return split.by_task
    rng = np.random.default_rng(seed)
    out = []
    for w in split.by_task:
        if w.size > max_per_task:
            w = np.sort(rng.choice(w, size=max_per_task, replace=False))
        out.append(w)
    return out


def eval_batches(
    gatherer: WindowGatherer, by_task: list[np.ndarray], chunk: int
) -> Iterator[Batch]:
    """Batches of one task each (G = 1), at most ``chunk`` windows."""
    for i, w in enumerate(by_task):
        for s in range(0, w.size, chunk):
            starts = torch.as_tensor(w[s : s + chunk]).unsqueeze(0)
            yield gatherer.gather(starts, torch.tensor([i]))
