"""Two masses in a chain: wall —k,c— mass 1 —k,c— mass 2, a force u on mass 1 (n = 4, m = 1).

Both springs have stiffness k and both dampers damping c; θ = (k, c) are the uncertain
parameters. Mass 2's position is regulated to X_REF = 1 m. At rest the springs carry the
force, so the set point needs u_ss = k·X_REF: a model that does not know k leaves an offset,
and c sets how long the lightly damped modes ring (ζ ≈ c·ω/2k: 0.09 and 0.24 nominally).
Newton's law, integrated with RK4 substeps:

    m1·ẍ1 = u − k·x1 − c·v1 − k·(x1 − x2) − c·(v1 − v2)
    m2·ẍ2 = −k·(x2 − x1) − c·(v2 − v1)

plus a small Gaussian process noise, mostly on the velocities.
"""

from __future__ import annotations

import mako_rs as mk
import numpy as np
from common import advance, near, uniform_tasks

DT = 0.25  # s per control step
SUBSTEPS = 5
STEPS = 300  # per evaluation episode (75 s)
M1 = M2 = 1.0  # kg
U_BOX = (-1.0, 3.0)  # N
X_REF = 1.0  # m, mass 2's set point
NOISE = (5e-4, 2e-3, 5e-4, 2e-3)
NOMINAL = (1.0, 0.3)  # (k N/m, c N·s/m)
TRAIN_RANGE = ((0.6, 1.4), (0.1, 0.5))
# the nominal setting, two inside the training range, two outside
SETTINGS = [NOMINAL, (0.7, 0.45), (1.3, 0.15), (0.4, 0.6), (1.8, 0.06)]
REGULATED = 0.0025  # tail stage cost below which an episode counts as regulated (|x2 − 1| < 5 cm)

SPEC = mk.SystemSpec(
    name="mass_spring",
    state_dim=4,
    input_dim=1,
    u_low=U_BOX[0],
    u_high=U_BOX[1],
    x_ref=[X_REF, 0.0, X_REF, 0.0],  # at rest both springs' extensions match the force
    q=[0.0, 0.0, 1.0, 0.0],  # regulate mass 2's position
    r=0.01,
    state_names=["x1", "v1", "x2", "v2"],
    input_names=["force"],
    param_names=["k", "c"],
)


def _rhs(z: np.ndarray, u: float, th: np.ndarray) -> np.ndarray:
    k, c = th
    x1, v1, x2, v2 = z
    f12 = k * (x1 - x2) + c * (v1 - v2)  # the coupling spring-damper's pull on mass 1
    return np.array([v1, (u - k * x1 - c * v1 - f12) / M1, v2, f12 / M2])


def step(x: np.ndarray, u: np.ndarray, theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One control step (DT seconds) under force u at θ = (k, c)."""
    return advance(_rhs, x, u, theta, rng, dt=DT, substeps=SUBSTEPS, u_box=U_BOX, noise=NOISE)


def u_steady(theta: np.ndarray) -> float:
    """The force that holds mass 2 at the set point."""
    return float(theta[0] * X_REF)


def steady_state(theta: np.ndarray) -> np.ndarray:
    return np.array([X_REF, 0.0, X_REF, 0.0])


def reset(theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Data collection: positions uniform in [−0.5, 2.5] m, velocities in [−1, 1] m/s."""
    return np.array([rng.uniform(-0.5, 2.5), rng.uniform(-1, 1), rng.uniform(-0.5, 2.5), rng.uniform(-1, 1)])


def reset_rest(theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """From rest at zero force (both masses at 0), 1 m from the set point."""
    return near(rng, np.zeros(4), [0.01, 0.0, 0.01, 0.0])


def reset_near(theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Around the set point: positions ± 0.1 m, velocities ± 0.05 m/s (std)."""
    return near(rng, steady_state(theta), [0.1, 0.05, 0.1, 0.05])


def cost(x: np.ndarray, u: np.ndarray) -> float:
    """Stage cost: squared position error of mass 2 (m²)."""
    return float((x[2] - X_REF) ** 2)


def task_params(num_tasks: int, seed: int) -> np.ndarray:
    return uniform_tasks(TRAIN_RANGE, num_tasks, seed)
