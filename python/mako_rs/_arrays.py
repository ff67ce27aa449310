"""Argument conversion for the Rust kernels: float64, C-contiguous, with clear shape errors."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from mako_rs.exceptions import InvalidParameterError, NonFiniteError, ShapeError


def f64(a: object, what: str, ndim: int | tuple[int, ...]) -> np.ndarray:
    if np.iscomplexobj(a):  # numpy would drop the imaginary part with only a warning
        raise ShapeError(f"{what}: expected real numbers, got a complex array")
    try:
        arr = np.ascontiguousarray(np.asarray(a, dtype=np.float64))
    except (TypeError, ValueError) as e:
        raise ShapeError(f"{what}: cannot convert to a float64 array ({e})") from None
    dims = (ndim,) if isinstance(ndim, int) else ndim
    if arr.ndim not in dims:
        raise ShapeError(f"{what}: expected a {' or '.join(f'{d}-D' for d in dims)} array, got shape {arr.shape}")
    return arr


def state_vector(value: Any, n: int, who: str) -> np.ndarray:
    """A state returned by a user's callable: shape (n,), finite; else a clear error."""
    try:
        x = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ShapeError(f"{who} returned {type(value).__name__}, not a numeric array ({e})") from None
    if x.shape != (n,):
        x = x.reshape(-1) if x.size == n and x.ndim == 2 else x
    if x.shape != (n,):
        raise ShapeError(f"{who} returned shape {x.shape}, expected ({n},) (the spec's state_dim)")
    if not np.all(np.isfinite(x)):
        raise NonFiniteError(f"{who} returned a non-finite state {x}")
    return x


def seed_arg(seed: object, what: str = "seed") -> int:
    """A seed: an integer in [0, 2**64)."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise InvalidParameterError(f"{what} must be an integer in [0, 2**64), got {seed!r}")
    if not 0 <= int(seed) < 2**64:
        raise InvalidParameterError(f"{what} must be an integer in [0, 2**64), got {seed}")
    return int(seed)


def ensure_writable_dir(folder: object) -> None:
    """Create `folder` if needed and prove it writable with a probe file; OSError (with the
    path) otherwise. Called before long work, so that nothing is lost at the end."""
    d = Path(folder)  # type: ignore[arg-type]
    d.mkdir(parents=True, exist_ok=True)
    # A probe of its own name: two writers probing one folder at once (two `mako eval` of one
    # --out) shared a fixed name, and the second one's unlink found the file gone (ENOENT).
    fd, probe = tempfile.mkstemp(dir=d, prefix=".mako-write-test-")
    os.close(fd)
    os.unlink(probe)
