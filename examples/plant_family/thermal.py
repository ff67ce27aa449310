"""A two-zone thermal process: heater → zone 1 → zone 2 → ambient (n = 2, m = 1).

The heater (power P·u, u ∈ [0, 1]) warms zone 1 (capacity C1); zone 1 leaks into zone 2
through the resistance R12, zone 2 (capacity C2) loses heat to the ambient through R2a.
θ = (R2a, C2) are the uncertain parameters: R2a sets how much heating holds zone 2 at its
set point (u_ss = (T2_REF − T_AMB)/(P·R2a)), C2 its slow time constant (≈ C2·(R12 + R2a)).
Time in minutes, power in kW, capacities in kW·min/K, resistances in K/kW:

    C1·dT1/dt = P·u − (T1 − T2)/R12
    C2·dT2/dt = (T1 − T2)/R12 − (T2 − T_AMB)/R2a

integrated with RK4 substeps, plus a small Gaussian process noise on both temperatures.
"""

from __future__ import annotations

import mako_rs as mk
import numpy as np
from common import advance, near, uniform_tasks

DT = 2.0  # min per control step
SUBSTEPS = 4
STEPS = 200  # per evaluation episode (400 min)
POWER = 1.0  # kW at u = 1
C1 = 1.0  # kW·min/K
R12 = 10.0  # K/kW
T_AMB = 20.0  # °C
T2_REF = 30.0  # °C, zone 2's set point
U_BOX = (0.0, 1.0)
NOISE = (0.02, 0.02)  # K per step
NOMINAL = (20.0, 2.0)  # (R2a K/kW, C2 kW·min/K)
TRAIN_RANGE = ((15.0, 25.0), (1.5, 2.5))
SETTINGS = [NOMINAL, (16.0, 2.4), (24.0, 1.6), (12.0, 1.2), (32.0, 3.2)]
REGULATED = 0.25  # tail stage cost below which an episode counts as regulated (|T2 − 30| < 0.5 K)


def u_steady(theta: np.ndarray) -> float:
    """The heater fraction that holds zone 2 at the set point."""
    return float((T2_REF - T_AMB) / (POWER * theta[0]))


def steady_state(theta: np.ndarray) -> np.ndarray:
    """(T1, T2) at the set point: zone 1 warmer by the heat flow times R12."""
    return np.array([T2_REF + POWER * u_steady(theta) * R12, T2_REF])


SPEC = mk.SystemSpec(
    name="thermal",
    state_dim=2,
    input_dim=1,
    u_low=U_BOX[0],
    u_high=U_BOX[1],
    x_ref=list(steady_state(np.asarray(NOMINAL))),  # T1 at the nominal steady state
    q=[0.0, 1.0],  # regulate zone 2's temperature
    r=0.01,
    state_names=["T1", "T2"],
    input_names=["heater"],
    param_names=["R2a", "C2"],
)


def _rhs(z: np.ndarray, u: float, th: np.ndarray) -> np.ndarray:
    r2a, c2 = th
    q12 = (z[0] - z[1]) / R12  # kW from zone 1 to zone 2
    return np.array([(POWER * u - q12) / C1, (q12 - (z[1] - T_AMB) / r2a) / c2])


def step(x: np.ndarray, u: np.ndarray, theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One control step (DT minutes) under heater fraction u at θ = (R2a, C2)."""
    return advance(_rhs, x, u, theta, rng, dt=DT, substeps=SUBSTEPS, u_box=U_BOX, noise=NOISE)


def reset(theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Data collection: T1 uniform in [20, 50] °C, T2 in [20, 40] °C."""
    return np.array([rng.uniform(20.0, 50.0), rng.uniform(20.0, 40.0)])


def reset_rest(theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Cold start: both zones at the ambient (the steady state of u = 0), 10 K below the set point."""
    return near(rng, [T_AMB, T_AMB], [0.1, 0.1])


def reset_near(theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Around the set point's steady state at θ: ± 1 K (std) on both zones."""
    return near(rng, steady_state(theta), [1.0, 1.0])


def cost(x: np.ndarray, u: np.ndarray) -> float:
    """Stage cost: squared temperature error of zone 2 (K²)."""
    return float((x[1] - T2_REF) ** 2)


def task_params(num_tasks: int, seed: int) -> np.ndarray:
    return uniform_tasks(TRAIN_RANGE, num_tasks, seed)
