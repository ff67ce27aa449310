"""Argument conversion for the Rust kernels: float64, C-contiguous, with clear shape errors."""

from __future__ import annotations

import numpy as np

from mako_rs.exceptions import ShapeError


def f64(a: object, what: str, ndim: int | tuple[int, ...]) -> np.ndarray:
    try:
        arr = np.ascontiguousarray(np.asarray(a, dtype=np.float64))
    except (TypeError, ValueError) as e:
        raise ShapeError(f"{what}: cannot convert to a float64 array ({e})") from None
    dims = (ndim,) if isinstance(ndim, int) else ndim
    if arr.ndim not in dims:
        raise ShapeError(f"{what}: expected a {' or '.join(f'{d}-D' for d in dims)} array, got shape {arr.shape}")
    return arr
