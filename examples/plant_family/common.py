"""What the five plants of the family share: the RK4 step with input clipping and process
noise, the training tasks, where a setting lies, the start around a steady state, and
the registry of plants and start protocols (used by run.py and table.py)."""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from types import ModuleType

import numpy as np

HERE = Path(__file__).resolve().parent
PLANTS = ("mass_spring", "thermal", "chemostat", "dc_motor", "ball_beam", "ball_beam_pos", "quad_tank", "cstr")
PROTOCOLS = ("rest", "near")
Range = Sequence[tuple[float, float]]
Rhs = Callable[[np.ndarray, float, np.ndarray], np.ndarray]


def advance(rhs: Rhs, x: np.ndarray, u: np.ndarray, theta: np.ndarray, rng: np.random.Generator, *,
            dt: float, substeps: int, u_box: tuple[float, float] | tuple[Sequence[float], Sequence[float]],
            noise: Sequence[float]) -> np.ndarray:
    """One control step of ``dt``: the input clipped to its box and held, ``substeps`` RK4
    steps of ``rhs(x, u, theta)``, then Gaussian process noise (std ``noise`` per state).
    A scalar box (low, high) passes ``rhs`` a float (m = 1); a box of vectors (lows, highs)
    passes the input vector of dimension m."""
    if np.ndim(u_box[0]) == 0:
        uu = float(np.clip(np.asarray(u, dtype=float).reshape(-1)[0], *u_box))
    else:
        uu = np.clip(np.asarray(u, dtype=float).reshape(-1), *u_box)
    th = np.asarray(theta, dtype=float)
    z = np.asarray(x, dtype=float).copy()
    h = dt / substeps
    for _ in range(substeps):
        k1 = rhs(z, uu, th)
        k2 = rhs(z + 0.5 * h * k1, uu, th)
        k3 = rhs(z + 0.5 * h * k2, uu, th)
        k4 = rhs(z + h * k3, uu, th)
        z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return z + np.asarray(noise, dtype=float) * rng.standard_normal(z.shape)


def uniform_tasks(train_range: Range, num_tasks: int, seed: int) -> np.ndarray:
    """θ of the meta-training tasks, uniform in the training box."""
    lo = np.array([r[0] for r in train_range])
    hi = np.array([r[1] for r in train_range])
    return np.random.default_rng(seed).uniform(lo, hi, size=(num_tasks, len(train_range)))


def near(rng: np.random.Generator, centre: Sequence[float], std: Sequence[float]) -> np.ndarray:
    """A start at a Gaussian offset (std per state) from ``centre``."""
    c = np.asarray(centre, dtype=float)
    return c + np.asarray(std, dtype=float) * rng.standard_normal(c.shape)


def where(theta: Sequence[float], nominal: Sequence[float], train_range: Range) -> str:
    """"nominal", "inside" (the training box) or "outside"."""
    if np.allclose(theta, nominal):
        return "nominal"
    return "inside" if all(lo <= v <= hi for v, (lo, hi) in zip(theta, train_range)) else "outside"


def load_plant(name: str) -> ModuleType:
    """The plant module of this folder called ``name``."""
    if name not in PLANTS:
        raise SystemExit(f"unknown plant {name!r}; the family: {', '.join(PLANTS)}")
    if str(HERE) not in sys.path:
        sys.path.insert(0, str(HERE))
    return importlib.import_module(name)


def reset_for(plant: ModuleType, protocol: str) -> Callable[[np.ndarray, np.random.Generator], np.ndarray]:
    """The plant's start protocol: ``reset_rest`` or ``reset_near``."""
    if protocol not in PROTOCOLS:
        raise SystemExit(f"unknown protocol {protocol!r}; valid: {', '.join(PROTOCOLS)}")
    return getattr(plant, f"reset_{protocol}")


def check_reachable(plant: ModuleType) -> list[str]:
    """The settings whose set-point input ``plant.u_steady(θ)`` lies outside the input box
    (a float for m = 1, a vector of dimension m otherwise)."""
    if plant.SPEC.input_dim == 1:
        lo, hi = plant.SPEC.u_low[0], plant.SPEC.u_high[0]
        return [f"{plant.SPEC.name} {th}: u_ss = {plant.u_steady(np.asarray(th)):.3f} outside [{lo}, {hi}]"
                for th in plant.SETTINGS if not lo <= plant.u_steady(np.asarray(th)) <= hi]
    lo, hi = np.asarray(plant.SPEC.u_low), np.asarray(plant.SPEC.u_high)
    out = []
    for th in plant.SETTINGS:
        u = np.asarray(plant.u_steady(np.asarray(th)), dtype=float)
        if not np.all((lo <= u) & (u <= hi)):
            out.append(f"{plant.SPEC.name} {th}: u_ss = {np.round(u, 3).tolist()} outside "
                       f"[{lo.tolist()}, {hi.tolist()}]")
    return out
