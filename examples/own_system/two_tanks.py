"""A plant mako's code does not know: two tanks in series, written only here, in Python.

A pump fills tank 1 (input u ∈ [0, 1], the pump's fraction of full flow); tank 1 drains
into tank 2 through an orifice, tank 2 drains out through another. The two orifice
coefficients θ = (a1, a2) are the uncertain parameters: they set how much pumping holds
tank 2 at its set point (u_ss = a2·√h2_ref), so a model that does not know them leaves a
steady-state offset. Torricelli's law, integrated with RK4 substeps:

    dh1/dt = (k·u − a1·√h1) / A
    dh2/dt = (a1·√h1 − a2·√h2) / A

plus a small Gaussian process noise on both levels (levels stay ≥ 0).
"""

from __future__ import annotations

import mako_rs as mk
import numpy as np

DT = 0.5  # s per control step
SUBSTEPS = 4
AREA = 1.0
PUMP = 1.0
NOISE = 2e-3  # std of the level noise per step
NOMINAL = (0.5, 0.5)
TRAIN_RANGE = ((0.3, 0.7), (0.3, 0.7))  # (a1, a2) ranges of the meta-training tasks
H2_REF = 1.0

SPEC = mk.SystemSpec(
    name="two_tanks",
    state_dim=2,
    input_dim=1,
    u_low=0.0,
    u_high=1.0,
    x_ref=[H2_REF * (NOMINAL[1] / NOMINAL[0]) ** 2, H2_REF],  # h1 at the nominal steady state
    q=[0.0, 1.0],  # regulate tank 2's level
    r=0.01,
    state_names=["h1", "h2"],
    input_names=["pump"],
    param_names=["a1", "a2"],
)


def _rhs(h: np.ndarray, u: float, a1: float, a2: float) -> np.ndarray:
    s1, s2 = np.sqrt(max(h[0], 0.0)), np.sqrt(max(h[1], 0.0))
    return np.array([(PUMP * u - a1 * s1) / AREA, (a1 * s1 - a2 * s2) / AREA])


def step(x: np.ndarray, u: np.ndarray, theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One control step (DT seconds) from levels x under pump input u at θ = (a1, a2)."""
    a1, a2 = float(theta[0]), float(theta[1])
    uu = float(np.clip(u[0], 0.0, 1.0))
    h = np.asarray(x, dtype=float).copy()
    dt = DT / SUBSTEPS
    for _ in range(SUBSTEPS):
        k1 = _rhs(h, uu, a1, a2)
        k2 = _rhs(h + 0.5 * dt * k1, uu, a1, a2)
        k3 = _rhs(h + 0.5 * dt * k2, uu, a1, a2)
        k4 = _rhs(h + dt * k3, uu, a1, a2)
        h = h + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    h = h + NOISE * rng.standard_normal(2)
    return np.maximum(h, 0.0)


def reset(theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Initial levels: uniform in [0.2, 2] m each."""
    return rng.uniform(0.2, 2.0, size=2)


def cost(x: np.ndarray, u: np.ndarray) -> float:
    """Stage cost: squared level error of tank 2 (m²)."""
    return float((x[1] - H2_REF) ** 2)


def task_params(num_tasks: int, seed: int) -> np.ndarray:
    """θ of the meta-training tasks, uniform in the training ranges."""
    rng = np.random.default_rng(seed)
    lo = np.array([r[0] for r in TRAIN_RANGE])
    hi = np.array([r[1] for r in TRAIN_RANGE])
    return rng.uniform(lo, hi, size=(num_tasks, 2))
