"""Ball and beam, open-loop unstable (n = 4, m = 1): a motor's torque τ tilts a beam about
its centre, a solid ball rolls on it.

State (r, ṙ, α, α̇): the ball's position along the beam (0 at the pivot), the beam angle.
θ = (m, J), the ball's mass and the beam's inertia, are the uncertain parameters. The ball
off-centre tilts the beam its way and then rolls further out (an unstable pole ≈ (m·g·g'/J)^¼
≈ 2.4 /s nominally); holding it at R_REF takes the torque τ_ss = m·g·R_REF, so a model that
does not know m is wrong exactly where it must balance. Lagrange's equations (rolling
without slip, ball inertia ρ·m·r_b² with ρ = 2/5, ball radius neglected in the beam's
inertia), pivot friction c_p, integrated with RK4 substeps:

    (1 + ρ)·r̈ = r·α̇² − g·sin α
    (J + m·r²)·α̈ = τ − m·g·r·cos α − 2·m·r·ṙ·α̇ − c_p·α̇

The ball stays on the beam (|r| ≤ HALF_LENGTH) and the beam between its stops
(|α| ≤ ALPHA_MAX): at a limit the ball or the beam stops there (velocity zeroed). Data
collection ends an episode there (`done`), so random torques give short, usable episodes;
an evaluation episode goes on, the ball held at the end stop at a large cost.
"""

from __future__ import annotations

import mako_rs as mk
import numpy as np
from common import advance, near, uniform_tasks

DT = 0.05  # s per control step
SUBSTEPS = 5
STEPS = 200  # per evaluation episode (10 s)
G = 9.81
RHO = 0.4  # solid ball: J_ball = ρ·m·r_b²
C_PIVOT = 0.5  # N·m·s
HALF_LENGTH = 0.5  # m, the ball is on the beam for |r| ≤ 0.5
ALPHA_MAX = 0.35  # rad, the beam's stops
R_REF = 0.25  # m, the ball's set point
U_BOX = (-4.0, 4.0)  # N·m
NOISE = (1e-4, 1e-3, 1e-4, 1e-3)
NOMINAL = (0.5, 1.0)  # (m kg, J kg·m²)
TRAIN_RANGE = ((0.35, 0.65), (0.7, 1.3))
SETTINGS = [NOMINAL, (0.4, 1.2), (0.6, 0.8), (0.25, 1.6), (0.8, 0.6)]
REGULATED = 0.0025  # tail stage cost below which an episode counts as regulated (|r − 0.25| < 5 cm)

SPEC = mk.SystemSpec(
    name="ball_beam",
    state_dim=4,
    input_dim=1,
    u_low=U_BOX[0],
    u_high=U_BOX[1],
    x_ref=[R_REF, 0.0, 0.0, 0.0],  # the ball still, the beam level
    # the ball's position; the small weights on its speed and the beam's angle and rate give
    # the unstable plant's plan some damping (with q = [1, 0, 0, 0] no method regulates from rest)
    q=[1.0, 0.1, 0.1, 0.1],
    r=0.01,
    state_names=["r", "r_dot", "alpha", "alpha_dot"],
    input_names=["torque"],
    param_names=["m", "J"],
)


def _rhs(z: np.ndarray, u: float, th: np.ndarray) -> np.ndarray:
    m, j = th
    r, rd, a, ad = z
    rdd = (r * ad**2 - G * np.sin(a)) / (1.0 + RHO)
    add = (u - m * G * r * np.cos(a) - 2 * m * r * rd * ad - C_PIVOT * ad) / (j + m * r**2)
    return np.array([rd, rdd, ad, add])


def _stops(z: np.ndarray) -> np.ndarray:
    for i, lim in ((0, HALF_LENGTH), (2, ALPHA_MAX)):
        if abs(z[i]) > lim:
            z[i], z[i + 1] = np.sign(z[i]) * lim, 0.0
    return z


def step(x: np.ndarray, u: np.ndarray, theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One control step (DT seconds) under torque u at θ = (m, J), then the stops."""
    return _stops(advance(_rhs, x, u, theta, rng, dt=DT, substeps=SUBSTEPS, u_box=U_BOX, noise=NOISE))


def done(x: np.ndarray) -> bool:
    """At a physical limit: the ball at the beam's end or the beam on a stop."""
    return bool(abs(x[0]) >= HALF_LENGTH or abs(x[2]) >= ALPHA_MAX)


def u_steady(theta: np.ndarray) -> float:
    """The torque that balances the ball at the set point with the beam level."""
    return float(theta[0] * G * R_REF)


def steady_state(theta: np.ndarray) -> np.ndarray:
    return np.array([R_REF, 0.0, 0.0, 0.0])


def reset(theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Data collection: the ball anywhere on the inner 90 % of the beam, slow; the beam nearly level."""
    return np.array([rng.uniform(-0.45, 0.45), 0.1 * rng.standard_normal(),
                     rng.uniform(-0.1, 0.1), 0.1 * rng.standard_normal()])


def reset_rest(theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """At rest at the pivot (the equilibrium of τ = 0), 0.25 m from the set point."""
    return near(rng, np.zeros(4), [0.005, 0.0, 0.002, 0.0])


def reset_near(theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Around the set point: ball ± 3 cm, beam ± 0.01 rad (std), at rest."""
    return near(rng, steady_state(theta), [0.03, 0.0, 0.01, 0.0])


def cost(x: np.ndarray, u: np.ndarray) -> float:
    """Stage cost: squared position error of the ball (m²)."""
    return float((x[0] - R_REF) ** 2)


def task_params(num_tasks: int, seed: int) -> np.ndarray:
    return uniform_tasks(TRAIN_RANGE, num_tasks, seed)
