"""A DC motor's shaft angle, an integrating plant (n = 2, m = 1).

The armature voltage V ∈ [−12, 12] V drives the shaft (inductance neglected: the current
is (V − K·ω)/R). θ = (J, b), the inertia of motor and load and the viscous friction, are the
uncertain parameters: they set the speed per volt K/(R·b + K²) and the mechanical time
constant J·R/(R·b + K²). The angle integrates the speed, so any θ holds the set point with
V = 0 — the parameters move the transient (gain, lag, overshoot), not the steady input:

    dφ/dt = ω
    J·dω/dt = K·(V − K·ω)/R − b·ω

integrated with RK4 substeps, plus a small Gaussian process noise (a torque disturbance).
"""

from __future__ import annotations

import mako_rs as mk
import numpy as np
from common import advance, near, uniform_tasks

DT = 0.05  # s per control step
SUBSTEPS = 4
STEPS = 150  # per evaluation episode (7.5 s)
K_MOTOR = 0.5  # N·m/A = V·s/rad
R_ARM = 2.0  # Ω
U_BOX = (-12.0, 12.0)  # V
PHI_REF = 1.0  # rad
NOISE = (1e-4, 0.01)
NOMINAL = (0.15, 0.5)  # (J kg·m², b N·m·s)
TRAIN_RANGE = ((0.1, 0.2), (0.3, 0.7))
SETTINGS = [NOMINAL, (0.11, 0.65), (0.19, 0.35), (0.3, 0.15), (0.06, 1.0)]
REGULATED = 0.0025  # tail stage cost below which an episode counts as regulated (|φ − 1| < 0.05 rad)

SPEC = mk.SystemSpec(
    name="dc_motor",
    state_dim=2,
    input_dim=1,
    u_low=U_BOX[0],
    u_high=U_BOX[1],
    x_ref=[PHI_REF, 0.0],
    q=[1.0, 0.0],  # regulate the angle
    r=0.01,
    state_names=["phi", "omega"],
    input_names=["voltage"],
    param_names=["J", "b"],
)


def _rhs(z: np.ndarray, u: float, th: np.ndarray) -> np.ndarray:
    j, b = th
    torque = K_MOTOR * (u - K_MOTOR * z[1]) / R_ARM - b * z[1]
    return np.array([z[1], torque / j])


def step(x: np.ndarray, u: np.ndarray, theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One control step (DT seconds) under voltage u at θ = (J, b)."""
    return advance(_rhs, x, u, theta, rng, dt=DT, substeps=SUBSTEPS, u_box=U_BOX, noise=NOISE)


def u_steady(theta: np.ndarray) -> float:
    """Any angle is held at zero voltage."""
    return 0.0


def steady_state(theta: np.ndarray) -> np.ndarray:
    return np.array([PHI_REF, 0.0])


def reset(theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Data collection: angle uniform in [−1, 3] rad, speed in [−3, 3] rad/s."""
    return np.array([rng.uniform(-1.0, 3.0), rng.uniform(-3.0, 3.0)])


def reset_rest(theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """At rest at angle 0 (± 0.01 rad), 1 rad from the set point."""
    return near(rng, [0.0, 0.0], [0.01, 0.0])


def reset_near(theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Around the set point: angle ± 0.1 rad, speed ± 0.2 rad/s (std)."""
    return near(rng, steady_state(theta), [0.1, 0.2])


def cost(x: np.ndarray, u: np.ndarray) -> float:
    """Stage cost: squared angle error (rad²)."""
    return float((x[0] - PHI_REF) ** 2)


def task_params(num_tasks: int, seed: int) -> np.ndarray:
    return uniform_tasks(TRAIN_RANGE, num_tasks, seed)
