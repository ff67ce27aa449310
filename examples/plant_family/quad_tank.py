"""Johansson's quadruple-tank process, a coupled multivariable plant (n = 4, m = 2).

Two pumps (voltages v1, v2 ∈ [0, 6] V) feed four tanks: pump 1 sends the share γ1 of its
flow k1·v1 into the lower tank 1 and the rest into the upper tank 4, pump 2 sends γ2 of
k2·v2 into the lower tank 2 and the rest into the upper tank 3; tank 3 drains into tank 1,
tank 4 into tank 2 (Torricelli outflows a_i·√(2·g·h_i)). θ = (γ1, γ2), the valve splits,
are the uncertain parameters: they set how strongly each pump drives the far lower tank
through the upper one (γ1 + γ2 > 1 everywhere here: the minimum-phase configuration) and
the pump voltages that hold the lower levels at the set point — at γ1 + γ2 near 1 the
steady-state gain matrix is nearly singular. Lab parameters of Johansson (2000), levels in
cm, time in s:

    A1·dh1/dt = −a1·√(2·g·h1) + a3·√(2·g·h3) + γ1·k1·v1
    A2·dh2/dt = −a2·√(2·g·h2) + a4·√(2·g·h4) + γ2·k2·v2
    A3·dh3/dt = −a3·√(2·g·h3) + (1 − γ2)·k2·v2
    A4·dh4/dt = −a4·√(2·g·h4) + (1 − γ1)·k1·v1

integrated with RK4 substeps (levels clipped at 0, an empty tank does not drain), plus a
small Gaussian process noise on every level. The two lower levels (h1, h2) are regulated.
"""

from __future__ import annotations

import mako_rs as mk
import numpy as np
from common import advance, near, uniform_tasks

DT = 5.0  # s per control step
SUBSTEPS = 5
STEPS = 120  # per evaluation episode (600 s)
G = 981.0  # cm/s²
AREA = np.array([28.0, 32.0, 28.0, 32.0])  # cm², tank cross-sections A1..A4
OUTLET = np.array([0.071, 0.057, 0.071, 0.057])  # cm², outlet holes a1..a4
K_PUMP = np.array([3.33, 3.35])  # cm³/(V·s), pump gains k1, k2
U_BOX = ((0.0, 0.0), (6.0, 6.0))  # V, (low, high) per pump
H_REF = (10.0, 13.0)  # cm, the set point of the lower tanks (h1, h2)
NOISE = (0.02, 0.02, 0.02, 0.02)  # cm per step
NOMINAL = (0.7, 0.7)  # (γ1, γ2)
TRAIN_RANGE = ((0.6, 0.8), (0.6, 0.8))
# outside: strong coupling near the singular gain (γ1 + γ2 = 1.15) and nearly decoupled tanks
SETTINGS = [NOMINAL, (0.63, 0.77), (0.77, 0.63), (0.55, 0.6), (0.9, 0.85)]
REGULATED = 0.25  # tail stage cost below which an episode counts as regulated (≈ 0.35 cm per lower level)


def _flow(h: np.ndarray) -> np.ndarray:
    """Torricelli outflows (cm³/s) of the four tanks at levels h (cm)."""
    return OUTLET * np.sqrt(2.0 * G * np.maximum(h, 0.0))


def u_steady(theta: np.ndarray) -> np.ndarray:
    """The pump voltages (v1, v2) that hold the lower levels at H_REF: the lower tanks'
    steady outflows are γ1·k1·v1 + (1 − γ2)·k2·v2 and (1 − γ1)·k1·v1 + γ2·k2·v2."""
    g1, g2 = np.asarray(theta, dtype=float)
    q = _flow(np.array([H_REF[0], H_REF[1], 0.0, 0.0]))[:2]
    gain = np.array([[g1 * K_PUMP[0], (1.0 - g2) * K_PUMP[1]], [(1.0 - g1) * K_PUMP[0], g2 * K_PUMP[1]]])
    return np.linalg.solve(gain, q)


def steady_state(theta: np.ndarray) -> np.ndarray:
    """(h1, h2, h3, h4) at the set point: the upper tanks pass their pump's share."""
    g1, g2 = np.asarray(theta, dtype=float)
    v = u_steady(theta)
    upper = np.array([(1.0 - g2) * K_PUMP[1] * v[1], (1.0 - g1) * K_PUMP[0] * v[0]]) / OUTLET[2:]
    return np.array([H_REF[0], H_REF[1], *(upper**2 / (2.0 * G))])


SPEC = mk.SystemSpec(
    name="quad_tank",
    state_dim=4,
    input_dim=2,
    u_low=list(U_BOX[0]),
    u_high=list(U_BOX[1]),
    x_ref=list(steady_state(np.asarray(NOMINAL))),  # the upper levels carry no weight
    q=[1.0, 1.0, 0.0, 0.0],  # regulate the two lower levels
    r=0.01,
    state_names=["h1", "h2", "h3", "h4"],
    input_names=["v1", "v2"],
    param_names=["gamma1", "gamma2"],
)


def _rhs(z: np.ndarray, u: np.ndarray, th: np.ndarray) -> np.ndarray:
    g1, g2 = th
    q = _flow(z)
    pump = K_PUMP * u
    inflow = np.array([q[2] + g1 * pump[0], q[3] + g2 * pump[1], (1.0 - g2) * pump[1], (1.0 - g1) * pump[0]])
    return (inflow - q) / AREA


def step(x: np.ndarray, u: np.ndarray, theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One control step (DT seconds) under pump voltages u = (v1, v2) at θ = (γ1, γ2)."""
    z = advance(_rhs, x, u, theta, rng, dt=DT, substeps=SUBSTEPS, u_box=U_BOX, noise=NOISE)
    return np.maximum(z, 0.0)


def reset(theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Data collection: lower levels uniform in [0, 20] cm, upper in [0, 8] cm. Random
    voltages average 3 V, which holds the lower levels near (10, 16) cm: the set point's region."""
    return np.concatenate([rng.uniform(0.0, 20.0, 2), rng.uniform(0.0, 8.0, 2)])


def reset_rest(theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Start-up: all four tanks (nearly) empty, both pumps saturate at first."""
    return np.abs(near(rng, np.zeros(4), [0.05, 0.05, 0.05, 0.05]))


def reset_near(theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Around the set point: lower levels ± 0.5 cm, upper ± 0.2 cm (std)."""
    return np.abs(near(rng, steady_state(theta), [0.5, 0.5, 0.2, 0.2]))


def cost(x: np.ndarray, u: np.ndarray) -> float:
    """Stage cost: squared errors of the two lower levels (cm²)."""
    return float((x[0] - H_REF[0]) ** 2 + (x[1] - H_REF[1]) ** 2)


def task_params(num_tasks: int, seed: int) -> np.ndarray:
    return uniform_tasks(TRAIN_RANGE, num_tasks, seed)
