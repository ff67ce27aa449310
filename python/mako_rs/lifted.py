"""The state-inclusive lifted model of the ``rls`` adaptation law (docs/studies/adaptation_law.md).

z = [x̄; ψ(x̄); 1] (p = n + h + 1), ψ a MAKO model's encoder: the state is inside the lifted
state, so the output map C = [I 0 0] is exact and fixed. A_z, B_z are fitted after training,
by ridge least squares on one-step pairs of the meta-training data (every task pooled):
min (1/N)‖Y − [A B]Z‖² + ρ‖[A B]‖² over Z = [z_t; ū_t], Y = z_{t+1} less the constant's row
(fixed: 1 → 1, no input). ρ is picked from :data:`RIDGES` by the validation split's 15-step
prediction error (SPEC §3's error, the lifted model rolled out open loop over each window),
unless given. The file also keeps M = ZᵀZ/N, from which the engine builds the RLS prior
P_0 = (M + ρ_P I)⁻¹/n_0 (the controller options ``prior_ridge``, ``prior_samples``).

The same fit, with another dictionary, is the EDMDc baseline's (:mod:`mako_rs.baselines.edmdc`).

Written into the model file as tensors ``lifted.A``, ``lifted.B``, ``lifted.moment`` (F64)
and the metadata ``lifted`` (JSON: ridge, validation error, pairs, data); every other
tensor is copied byte for byte (docs/model_format.md).

Examples:
    ```python
    import mako_rs as mk
    from mako_rs import lifted

    model = mk.pretrained("grn")
    z = lifted.features(model, model.normalize_x([1.0, 1.0, 1.0, 6.0, 1.0, 1.0]))
    print(z.shape)  # (135,): n + h + 1, [x̄; ψ(x̄); 1]
    ```
"""

from __future__ import annotations

import json
import os
import struct
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mako_rs._dataset import generate_dataset
from mako_rs._model import KoopmanModel, read_model_file, rewrite_metadata, write_model_file
from mako_rs._plant import system_info
from mako_rs.exceptions import ConfigError, MakoIOError

RIDGES = (1e-8, 1e-6, 1e-4, 1e-2)
TENSORS = ("lifted.A", "lifted.B", "lifted.moment")


def features(model: KoopmanModel, xbar: Any) -> np.ndarray:
    """z = [x̄; ψ(x̄); 1] of one normalized state (n,) or of rows (k, n)."""
    x = np.asarray(xbar, dtype=float)
    one = x.ndim == 1
    x = np.atleast_2d(x)
    if np.all(np.isfinite(x)):
        g = model.encode_normalized(x)
    else:
        g = np.full((x.shape[0], model.h), np.nan)
    out = np.concatenate([x, g, np.ones((x.shape[0], 1))], axis=1)
    return out[0] if one else out


def pairs(d: Any, xbar: Callable[[Any], np.ndarray], ubar: Callable[[Any], np.ndarray],
          split: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x̄_t, ū_t, x̄_{t+1} of every consecutive pair in the episodes of ``split`` (0 train,
    1 validation) of a dataset ``d`` (the arrays of docs/dataset_format.md)."""
    starts = np.asarray(d["episode_start"])
    which = np.flatnonzero(np.asarray(d["episode_split"]) == split)
    rows = np.concatenate([np.arange(starts[e], starts[e + 1] - 1) for e in which]) if which.size else \
        np.zeros(0, dtype=np.int64)
    xb = xbar(np.asarray(d["x"]))
    ub = ubar(np.asarray(d["u"]))
    return xb[rows], ub[rows], xb[rows + 1]


def rollout_error(A: np.ndarray, B: np.ndarray, C: np.ndarray, d: Any, xbar: Callable[[Any], np.ndarray],
                  ubar: Callable[[Any], np.ndarray], lifter: Callable[[Any], np.ndarray]) -> float:
    """SPEC §3's prediction error on the validation windows: ``lifter(x̄_0)`` rolled out open
    loop under the window's inputs, mean of (x̄_t − C g_t)² over windows, t = 1..15, dims."""
    w0 = np.asarray(d["val_windows"], dtype=np.int64)
    win = int(np.asarray(d["window"])) if "window" in d else 16
    if w0.size == 0:
        return float("nan")
    xb = xbar(np.asarray(d["x"]))
    ub = ubar(np.asarray(d["u"]))
    g = lifter(xb[w0])
    err = 0.0
    with np.errstate(all="ignore"):
        for t in range(win - 1):
            g = g @ A.T + ub[w0 + t] @ B.T
            err += float(np.mean((g @ C.T - xb[w0 + t + 1]) ** 2))
    return err / (win - 1) if np.isfinite(err) else float("inf")


# The default fit data of a shipped system (the lifted model's and EDMDc-RLS's): SPEC §2's
# tasks, a tenth of its windows (5e4-1e5 pairs for at most 269 regressors, a few seconds).
TRAIN_WINDOWS = 5000


def default_dataset(system: str, train_windows: int = TRAIN_WINDOWS, num_tasks: int | None = None,
                    seed: int = 0, **plant: Any) -> dict[str, Any]:
    """The fit data of a shipped ``system``: ``num_tasks`` (default SPEC §2's) tasks of
    ``train_windows`` training windows, a tenth as many validation windows (at least 200),
    seed 0, generated in memory; ``plant``: the generator's plant options (masscart, ...)."""
    tasks = num_tasks or system_info(system).num_tasks
    return generate_dataset(system, num_tasks=tasks, seed=seed, train_windows=train_windows,
                            val_windows=max(train_windows // 10, 200), test_windows=16, progress=False, **plant)


@dataclass(frozen=True)
class RidgeFit:
    """A lifted linear model z⁺ = A z + B ū, x̄ = C z, fitted by ridge least squares."""

    A: np.ndarray  # (p, p), the constant's (last) row e_pᵀ
    B: np.ndarray  # (p, m), the constant's row 0
    C: np.ndarray  # (n, p)
    moment: np.ndarray  # (p + m, p + m): ZᵀZ/N of the regressors [z; ū] (symmetric to rounding)
    ridge: float
    val_error: float  # the validation windows' 15-step prediction error (mean squared x̄)
    pairs: int  # training pairs


def ridge_fit(d: Any, xbar: Callable[[Any], np.ndarray], ubar: Callable[[Any], np.ndarray],
              lifter: Callable[[Any], np.ndarray], ridge: float | None = None,
              exact_c: bool = False, center: np.ndarray | None = None,
              ridges: tuple[float, ...] = RIDGES) -> RidgeFit:
    """The ridge fit of ``lifter``'s dictionary (its last feature the constant 1) on the
    dataset ``d``: min (1/N)‖Y − ΘZ‖² + ρ‖Θ − Θ_0‖², Θ_0 = ``center`` ((p − 1, p + m), the
    rows but the constant's; None: 0). ``ridge`` None: ρ picked from ``ridges`` on
    validation. C: the selector [I 0 …] when ``exact_c`` (the state leads the dictionary),
    else least squares."""
    x0, u0, x1 = pairs(d, xbar, ubar, 0)
    l0 = lifter(x0)
    n, p, m = x0.shape[1] if x0.ndim == 2 else 0, l0.shape[1], u0.shape[1] if u0.ndim == 2 else 0
    if len(x0) < p + m:
        raise ConfigError(f"{len(x0)} training pairs are too few for {p + m} regressors")
    z = np.concatenate([l0, u0], axis=1)  # (N, p + m)
    y = lifter(x1)[:, :-1]  # the constant's row is fixed
    big_n = len(z)
    zz, yz = z.T @ z / big_n, y.T @ z / big_n
    if exact_c:
        C = np.zeros((n, p))
        C[:, :n] = np.eye(n)
    else:
        C = np.linalg.lstsq(l0, x0, rcond=None)[0].T  # (n, p)
    fits = []
    for rho in ridges if ridge is None else (float(ridge),):
        rhs = yz if center is None else yz + rho * center
        theta = np.linalg.solve(zz + rho * np.eye(p + m), rhs.T).T  # (p − 1, p + m)
        A = np.zeros((p, p))
        B = np.zeros((p, m))
        A[:-1], B[:-1] = theta[:, :p], theta[:, p:]
        A[-1, -1] = 1.0
        fits.append((rollout_error(A, B, C, d, xbar, ubar, lifter), rho, A, B))
    err, rho, A, B = min(fits, key=lambda f: f[0] if np.isfinite(f[0]) else np.inf)
    return RidgeFit(A=A, B=B, C=C, moment=zz, ridge=rho, val_error=err, pairs=big_n)


# Ridges toward the meta-model's mean operators: large ones stay close to MAKO-frozen
# (the cartpole's validation picks 1: its one-step least-squares fit predicts 15 steps worse
# than the mean operators do), small ones are the plain fit (GRN, reactor).
CENTERED_RIDGES = (*RIDGES, 1e-1, 1.0, 10.0, 100.0)


def embedded_mean(model: KoopmanModel) -> tuple[np.ndarray, np.ndarray]:
    """The meta-model's mean operators in the lifted coordinates z = [x̄; g; 1]:
    x̄⁺ = C̄(Āg + B̄ū), g⁺ = Āg + B̄ū, 1 → 1 (predicts exactly as MAKO-frozen)."""
    A, B, C = model.mean_operators()
    n, h, m = model.n, model.h, model.m
    p = n + h + 1
    Az, Bz = np.zeros((p, p)), np.zeros((p, m))
    Az[:n, n:n + h], Bz[:n] = C @ A, C @ B
    Az[n:n + h, n:n + h], Bz[n:n + h] = A, B
    Az[-1, -1] = 1.0
    return Az, Bz


def fit(model: KoopmanModel, data: Any, ridge: float | None = None, center: str = "mean") -> RidgeFit:
    """The lifted model of ``model`` on a dataset (a path or the arrays of
    docs/dataset_format.md, in physical units) of its system. ``center``: the ridge pulls
    toward the meta-model's mean operators (``"mean"``, :func:`embedded_mean`; ρ from
    CENTERED_RIDGES) or toward 0 (``"zero"``, ρ from RIDGES)."""
    d = load_arrays(data)
    got = str(np.asarray(d.get("system", model.system)))
    if got != model.system:
        raise ConfigError(f"the dataset is a {got} dataset, the model a {model.system} model")
    if center not in ("mean", "zero"):
        raise ConfigError(f"center must be 'mean' or 'zero', got {center!r}")
    theta0 = None
    if center == "mean":
        Az, Bz = embedded_mean(model)
        theta0 = np.concatenate([Az, Bz], axis=1)[:-1]
    return ridge_fit(d, model.normalize_x, model.normalize_u, lambda x: features(model, x), ridge, exact_c=True,
                     center=theta0, ridges=CENTERED_RIDGES if center == "mean" else RIDGES)


def process_noise(model: KoopmanModel, data: Any, lifted_ab: tuple[np.ndarray, np.ndarray] | None = None
                  ) -> dict[str, Any]:
    """The state estimator's process noise (docs/constraints.md, "Measurements"): per state,
    the root mean square of the one-step residual x̄_{t+1} − x̂⁻_{t+1} over the training
    pairs of ``data``, normalized units, under the meta-model's mean operators (``mean``:
    x̂⁻ = C̄(Āψ(x̄_t) + B̄ū_t), the paper's laws' model) and, with the lifted model's
    ``lifted_ab`` = (A_z, B_z), under it (``lifted``: the ``rls`` law's; x̂⁻ the first n
    entries of A_z z_t + B_z ū_t). Written into the model file as the metadata
    ``process_noise`` by :func:`write`."""
    d = load_arrays(data)
    x0, u0, x1 = pairs(d, model.normalize_x, model.normalize_u, 0)
    if len(x0) == 0:
        raise ConfigError("the dataset has no training pairs to measure the process noise on")
    A, B, C = model.mean_operators()
    pred = (model.encode_normalized(x0) @ A.T + u0 @ B.T) @ C.T
    out: dict[str, Any] = {"units": "normalized", "pairs": int(len(x0)),
                           "mean": np.sqrt(np.mean((x1 - pred) ** 2, axis=0)).tolist()}
    if lifted_ab is not None:
        az, bz = lifted_ab
        lifted_pred = (features(model, x0) @ az.T + u0 @ bz.T)[:, :model.n]  # C = [I 0 0]
        out["lifted"] = np.sqrt(np.mean((x1 - lifted_pred) ** 2, axis=0)).tolist()
    if not np.all(np.isfinite(out["mean"] + out.get("lifted", []))):
        raise ConfigError("the process noise is not finite on this dataset (a model that diverges on its data?)")
    return out


def write_process_noise(path: str | os.PathLike[str], data: Any, dst: str | os.PathLike[str] | None = None) -> dict[str, Any]:
    """Measure :func:`process_noise` of the model file ``path`` on ``data`` with the file's own
    lifted model (if it has one) and write it as the metadata ``process_noise`` (only the
    header is rewritten, atomically; ``dst``: a copy). Returns the record."""
    model = KoopmanModel.load(path)
    ops = model.lifted_operators()
    noise = process_noise(model, data, None if ops is None else (ops[0], ops[1]))

    def update(meta: dict[str, str]) -> None:
        meta["process_noise"] = json.dumps(noise, allow_nan=False)

    rewrite_metadata(path, update, dst)
    return noise


def training_dataset(model_path: str, model: KoopmanModel) -> str:
    """A user model's training data, from the file's training record (its ``dataset`` path,
    as given to mako-train: tried from here, from the model's folder and its parent), or a
    one-line error that says what to pass."""
    record = model.metadata.get("dataset")
    if isinstance(record, str):
        try:
            record = json.loads(record)
        except ValueError:
            record = None
    recorded = record.get("path") if isinstance(record, dict) else None
    if not recorded:
        raise ConfigError(f"{model_path}: {model.system} is not a shipped system and the file records no training "
                          "dataset: give its dataset (mako lift MODEL --data DATA.npz)")
    folder = Path(model_path).resolve().parent
    for candidate in (Path(recorded), folder / recorded, folder.parent / recorded, folder / Path(recorded).name):
        if candidate.is_file():
            return str(candidate)
    raise ConfigError(f"{model_path}: its training dataset {recorded} is not there (looked from here and from the "
                      f"model's folder): give it (mako lift {model_path} --data DATA.npz)")


def load_arrays(data: Any) -> dict[str, Any]:
    """A dataset's arrays (docs/dataset_format.md): read from a path, or ``data`` itself."""
    if isinstance(data, (str, os.PathLike)):
        try:
            with np.load(os.fspath(data)) as f:
                return {k: f[k] for k in f.files}
        except OSError as e:
            raise MakoIOError(f"{data}: cannot read the dataset: {e}") from None
    return dict(data)


def write(path: str | os.PathLike[str], result: RidgeFit, info: dict[str, Any] | None = None,
          dst: str | os.PathLike[str] | None = None, noise: dict[str, Any] | None = None) -> None:
    """Write ``result`` into the model file ``path`` (or a copy at ``dst``): the ``lifted.*``
    tensors (replacing any there), the ``lifted`` metadata and, when given, ``noise``
    (:func:`process_noise`) as the metadata ``process_noise``; every other tensor's bytes
    are copied verbatim; atomic, and the engine must load the result."""
    out = Path(path) if dst is None else Path(dst)
    header, body = read_model_file(path)
    meta = header.pop("__metadata__", {})
    kept = sorted(((k, v) for k, v in header.items() if not k.startswith("lifted.")),
                  key=lambda kv: kv[1]["data_offsets"][0])
    chunks, new_header, offset = [], {}, 0
    for k, v in kept:
        lo, hi = v["data_offsets"]
        chunks.append(body[lo:hi])
        new_header[k] = {**v, "data_offsets": [offset, offset + hi - lo]}
        offset += hi - lo
    sym = 0.5 * (result.moment + result.moment.T)
    for name, arr in zip(TENSORS, (result.A, result.B, sym)):
        raw = np.ascontiguousarray(arr, dtype="<f8").tobytes()
        chunks.append(raw)
        new_header[name] = {"dtype": "F64", "shape": list(arr.shape), "data_offsets": [offset, offset + len(raw)]}
        offset += len(raw)
    meta["lifted"] = json.dumps({"dictionary": "[x̄; ψ(x̄); 1]", "ridge": result.ridge,
                                 "val_error": result.val_error if np.isfinite(result.val_error) else None,
                                 "pairs": result.pairs, **(info or {})})
    if noise is not None:
        meta["process_noise"] = json.dumps(noise, allow_nan=False)
    new_header["__metadata__"] = meta
    text = json.dumps(new_header, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)
    write_model_file(out, struct.pack("<Q", len(text)) + text + b"".join(chunks))
