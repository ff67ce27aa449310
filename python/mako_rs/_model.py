"""The trained Koopman model (docs/model_format.md), loaded and run by the Rust engine."""

from __future__ import annotations

import json
import os
import struct
from collections.abc import Callable
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from mako_rs import _core
from mako_rs._arrays import f64
from mako_rs._plant import SYSTEMS
from mako_rs._system import SystemSpec
from mako_rs.exceptions import (
    ConfigError,
    InvalidParameterError,
    MakoIOError,
    ModelFormatError,
    UnknownSystemError,
)

KINDS = ("mako", "desko")
# Metadata entries whose values are JSON (docs/model_format.md).
_JSON_METADATA = ("config", "metrics", "history", "task_params", "encoder_widths", "spec", "param_names",
                  "adaptation_tuning", "data_range", "controller_choice")


class KoopmanModel:
    """A MAKO (or DeSKO-style) model: encoder ψ, per-task operators, normalization.

    Read from a file with :meth:`load` (docs/model_format.md) or :func:`pretrained`.

    Examples:
        ```python
        import mako_rs as mk

        model = mk.pretrained("cartpole")
        print(model)                                   # system, kind, n, m, h, num_tasks
        g = model.encode([0.0, 0.0, 0.05, 0.0])        # ψ: (n,) -> (h,)
        A, B, C = model.mean_operators()               # (h, h), (h, m), (n, h)
        ```
    """

    def __init__(self, inner: Any) -> None:
        self._inner = inner

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> KoopmanModel:
        """Load and validate a .safetensors model file (shapes, dtypes, metadata, version)."""
        model = cls(_core.KoopmanModel.load(os.fspath(path)))
        check_data_range(model)
        return model

    @classmethod
    def from_bytes(cls, data: bytes, label: str = "<bytes>") -> KoopmanModel:
        """:meth:`load` from the bytes of a file; ``label`` names it in errors."""
        model = cls(_core.KoopmanModel.from_bytes(data, label))
        check_data_range(model)
        return model

    n = property(lambda self: self._inner.n)
    m = property(lambda self: self._inner.m)
    h = property(lambda self: self._inner.h)
    num_tasks = property(lambda self: self._inner.num_tasks)
    system = property(lambda self: self._inner.system)
    kind = property(lambda self: self._inner.kind)
    path = property(lambda self: self._inner.path)
    encoder_widths = property(lambda self: tuple(self._inner.encoder_widths))
    x_mean = property(lambda self: self._inner.x_mean)
    x_std = property(lambda self: self._inner.x_std)
    u_mean = property(lambda self: self._inner.u_mean)
    u_std = property(lambda self: self._inner.u_std)

    @cached_property
    def spec(self) -> Any:
        """The :class:`~mako_rs.SystemSpec` the file carries (``spec`` metadata), or None."""
        text = self._inner.spec
        return None if text is None else SystemSpec.from_json(text)

    @cached_property
    def metadata(self) -> dict[str, Any]:
        """The file's metadata; JSON-valued entries (config, metrics, ...) are decoded."""
        out: dict[str, Any] = {}
        for k, v in self._inner.metadata.items():
            try:
                out[k] = json.loads(v) if k in _JSON_METADATA else v
            except json.JSONDecodeError:
                out[k] = v
        return out

    def encode(self, x: Any) -> np.ndarray:
        """ψ of physical states: (n,) -> (h,), (k, n) -> (k, h)."""
        arr = f64(x, "x", (1, 2))
        out = self._inner.encode_rows(np.atleast_2d(arr))
        return out[0] if arr.ndim == 1 else out

    def encode_normalized(self, xbar: Any) -> np.ndarray:
        """ψ of normalized states x̄ (see :meth:`normalize_x`): (n,) -> (h,), (k, n) -> (k, h)."""
        arr = f64(xbar, "xbar", (1, 2))
        out = self._inner.encode_normalized_rows(np.atleast_2d(arr))
        return out[0] if arr.ndim == 1 else out

    def mean_operators(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, C) averaged over tasks: the adaptation's starting point."""
        return self._inner.mean_operators()

    def lifted_operators(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The ``rls`` law's lifted model (A_z (p, p), B_z (p, m), the regressors' second
        moment (p+m, p+m)), p = n + h + 1, or None when the file carries none
        (:mod:`mako_rs.lifted`)."""
        return self._inner.lifted_operators()

    def task_operators(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(N, h, h), (N, h, m), (N, n, h)."""
        return self._inner.task_operators()

    def normalize_x(self, x: Any) -> np.ndarray:
        """x̄ = (x − x_mean) / x_std, the model's normalized state."""
        return (np.asarray(x, dtype=float) - self.x_mean) / self.x_std

    def normalize_u(self, u: Any) -> np.ndarray:
        """ū = (u − u_mean) / u_std, the model's normalized input."""
        return (np.asarray(u, dtype=float) - self.u_mean) / self.u_std

    def predict(self, task: int, xbar0: Any, ubar: Any) -> np.ndarray:
        """Normalized predictions x̂_1..x̂_T of task ``task`` from x̄_0 under ū (T, m)."""
        if isinstance(task, bool) or not isinstance(task, (int, np.integer)) or not 0 <= int(task) < self.num_tasks:
            raise InvalidParameterError(f"task must be an integer in [0, {self.num_tasks}), got {task!r}")
        return self._inner.predict(int(task), f64(xbar0, "xbar0", 1), f64(ubar, "ubar", 2))

    def __repr__(self) -> str:
        return (f"KoopmanModel(system={self.system!r}, kind={self.kind!r}, n={self.n}, m={self.m}, "
                f"h={self.h}, num_tasks={self.num_tasks})")


def check_data_range(model: Any) -> dict[str, np.ndarray] | None:
    """The model's ``data_range`` metadata (docs/model_format.md) as arrays, or None when
    the file has none: a JSON object whose ``x_min``, ``x_max`` hold n finite numbers and
    ``u_min``, ``u_max`` m. Anything else is a ModelFormatError naming the file and the
    field (checked when the file is loaded, and again where the range is used)."""
    rng = (getattr(model, "metadata", None) or {}).get("data_range")  # decoded JSON, else the text
    if rng is None:
        return None
    where = f"{getattr(model, 'path', None) or 'the model'}: metadata data_range"
    keys = ("x_min", "x_max", "u_min", "u_max")
    if not isinstance(rng, dict) or any(k not in rng for k in keys):
        raise ModelFormatError(f"{where} must be a JSON object {{{', '.join(keys)}}} (docs/model_format.md)")
    out = {}
    for k in keys:
        size, dim = (model.n, "n") if k.startswith("x") else (model.m, "m")
        try:
            a = np.asarray(rng[k], dtype=float)
        except (TypeError, ValueError):
            a = np.empty(0)
        if a.shape != (size,) or not np.all(np.isfinite(a)):
            raise ModelFormatError(f"{where}.{k} must be a list of {size} finite number(s) ({dim} = {size}), got {rng[k]!r} "
                                   "(docs/model_format.md)")
        out[k] = a
    return out


# The tuning record a model file may carry (docs/model_format.md, ``adaptation_tuning``):
# written by mako_rs.tuning, read here, where the model file's metadata is read, so that the
# controller takes a model's tuned defaults without importing the tuning (which re-exports
# these names).
METADATA_KEY = "adaptation_tuning"
# The options a tuning may set (controller option names).
TUNED_OPTIONS = ("alpha", "input_weight", "terminal")


def tuned_options(model: KoopmanModel) -> dict[str, Any]:
    """The controller options a tuning recorded in ``model`` (empty for an untuned file)."""
    rec = tuning_record(model)
    if not rec:
        return {}
    chosen = rec.get("chosen", {})
    return {k: chosen[k] for k in TUNED_OPTIONS if k in chosen}


def tuning_record(model: KoopmanModel) -> dict[str, Any] | None:
    """The whole tuning record of a model file (chosen values, rule, score table), or None."""
    rec = model.metadata.get(METADATA_KEY)  # decoded by KoopmanModel.metadata
    if rec is not None and not isinstance(rec, dict):
        raise ConfigError(f"{model.path}: metadata {METADATA_KEY} is not a JSON object")
    return rec


# The recommended controller's choice (``adaptation="auto"``, method ``mako_auto``): the law
# and its options that mako_rs._choice picked in closed loop, with its score table. Beside the
# paper's-law tuning above, which the methods MAKO and MAKO-Robust keep using unchanged.
CHOICE_KEY = "controller_choice"
# The options a choice may set, besides ``adaptation`` (controller option names).
CHOICE_OPTIONS = (*TUNED_OPTIONS, "prior_samples", "forgetting", "checkpoint", "region_margin", "q", "r", "input_cost",
                  "terminal_cost", "process_noise_scale")
CHOICE_LAWS = ("none", "robust", "nominal", "rls")


def controller_choice(model: KoopmanModel) -> dict[str, Any] | None:
    """The whole choice record of a model file (``chosen``: the law under ``adaptation`` and
    its options; the rule and the score table), or None when nothing was chosen."""
    rec = model.metadata.get(CHOICE_KEY)
    if rec is None:
        return None
    chosen = rec.get("chosen") if isinstance(rec, dict) else None
    if not isinstance(chosen, dict) or chosen.get("adaptation") not in CHOICE_LAWS or \
            sorted(set(chosen) - {"adaptation", *CHOICE_OPTIONS}):
        raise ConfigError(f"{model.path}: metadata {CHOICE_KEY} must be a JSON object whose 'chosen' names an "
                          f"adaptation ({', '.join(CHOICE_LAWS)}) and options among {', '.join(CHOICE_OPTIONS)}")
    return rec


def pretrained_path(system: str, kind: str = "mako") -> Path:
    """The file of a model shipped inside the package (``kind``: "mako" or "desko").

    Examples:
        ```python
        import mako_rs as mk

        print(mk.pretrained_path("grn", "desko").name)  # grn_desko.safetensors
        ```
    """
    if system not in SYSTEMS:
        raise UnknownSystemError(f"unknown system {system!r}; valid systems are {', '.join(SYSTEMS)}")
    if kind not in KINDS:
        raise ConfigError(f"unknown model kind {kind!r}; valid kinds are {', '.join(KINDS)}")
    path = Path(str(resources.files("mako_rs") / "models" / f"{system}_{kind}.safetensors"))
    if not path.exists():
        raise ConfigError(f"no shipped {kind} model for {system} (looked for {path})")
    return path


def pretrained(system: str, kind: str = "mako") -> KoopmanModel:
    """A model shipped inside the package (``python/mako_rs/models``).

    Examples:
        ```python
        import mako_rs as mk

        mako = mk.pretrained("reactor_separator")
        desko = mk.pretrained("reactor_separator", kind="desko")   # the baseline
        ```
    """
    return KoopmanModel.load(pretrained_path(system, kind))


def read_model_file(path: str | os.PathLike[str]) -> tuple[dict[str, Any], bytes]:
    """A model file's safetensors header (a dict, ``__metadata__`` included) and its tensor
    bytes, for the writers that rewrite a file (:func:`write_model_file`)."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as e:
        raise MakoIOError(f"{p}: cannot read the model file: {e}") from None
    if len(data) < 8:
        raise ConfigError(f"{p}: not a safetensors file")
    (hlen,) = struct.unpack("<Q", data[:8])
    try:
        header = json.loads(data[8:8 + hlen])
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ConfigError(f"{p}: not a safetensors header: {e}") from None
    return header, data[8 + hlen:]


def write_model_file(out: str | os.PathLike[str], payload: bytes) -> None:
    """Write the bytes of a model file to ``out`` atomically (a temporary file unique to
    this process beside it, then a rename), after the engine has loaded them: a file that
    does not load is never put in place."""
    out = Path(out)
    tmp = out.with_name(f"{out.name}.{os.getpid()}.tmp")
    try:
        tmp.write_bytes(payload)
        KoopmanModel.load(tmp)  # the engine must read what was written
        os.replace(tmp, out)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise MakoIOError(f"{out}: cannot write the model file: {e}") from None
    except Exception:
        tmp.unlink(missing_ok=True)
        raise


def rewrite_metadata(path: str | os.PathLike[str], update: Callable[[dict[str, str]], None],
                     dst: str | os.PathLike[str] | None = None) -> None:
    """Apply ``update`` to a model file's metadata (a dict of strings, changed in place) and
    write the file to ``dst`` (default: ``path`` itself): only the safetensors header is
    rewritten, the tensors are copied verbatim, atomically, and the engine must load the result."""
    out = Path(path) if dst is None else Path(dst)
    header, body = read_model_file(path)
    update(header.setdefault("__metadata__", {}))
    text = json.dumps(header, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)  # keep the tensor data 8-byte aligned
    write_model_file(out, struct.pack("<Q", len(text)) + text + body)
