"""A chemostat: biomass X growing on a substrate S with Monod kinetics (n = 2, m = 1).

Fresh medium (substrate concentration S_IN) flows in at the dilution rate D (the input,
1/h), culture flows out at the same rate. θ = (μ_max, K_s) are the uncertain parameters of
the growth rate μ(S) = μ_max·S/(K_s + S). At the biomass set point X_REF the substrate must
sit at S* = S_IN − X_REF/Y for any θ, so the set point needs D_ss = μ(S*): a model that does
not know θ leaves an offset, and too large a D washes the culture out (X → 0). Time in
hours, concentrations in g/L:

    dX/dt = (μ(S) − D)·X
    dS/dt = D·(S_IN − S) − μ(S)·X/Y

integrated with RK4 substeps, plus a small Gaussian process noise (relative on X).
"""

from __future__ import annotations

import mako_rs as mk
import numpy as np
from common import advance, near, uniform_tasks

DT = 0.5  # h per control step
SUBSTEPS = 5
STEPS = 200  # per evaluation episode (100 h)
S_IN = 10.0  # g/L of substrate in the feed
YIELD = 0.5  # g biomass per g substrate
X_REF = 4.0  # g/L, the biomass set point
S_REF = S_IN - X_REF / YIELD  # the substrate at the set point, whatever θ
U_BOX = (0.0, 0.6)  # 1/h
NOISE = (0.0, 0.01)  # absolute noise on S; X gets REL_NOISE relative noise
REL_NOISE = 0.003
NOMINAL = (0.5, 1.0)  # (μ_max 1/h, K_s g/L)
TRAIN_RANGE = ((0.4, 0.6), (0.5, 1.5))
SETTINGS = [NOMINAL, (0.42, 1.3), (0.58, 0.7), (0.3, 2.0), (0.7, 0.4)]
REGULATED = 0.04  # tail stage cost below which an episode counts as regulated (|X − 4| < 0.2 g/L)

SPEC = mk.SystemSpec(
    name="chemostat",
    state_dim=2,
    input_dim=1,
    u_low=U_BOX[0],
    u_high=U_BOX[1],
    x_ref=[X_REF, S_REF],
    q=[1.0, 0.0],  # regulate the biomass
    r=0.01,
    state_names=["X", "S"],
    input_names=["dilution"],
    param_names=["mu_max", "K_s"],
)


def _mu(s: float, th: np.ndarray) -> float:
    return float(th[0] * s / (th[1] + s))


def _rhs(z: np.ndarray, u: float, th: np.ndarray) -> np.ndarray:
    x, s = z[0], max(z[1], 0.0)
    mu = _mu(s, th)
    return np.array([(mu - u) * x, u * (S_IN - s) - mu * x / YIELD])


def step(x: np.ndarray, u: np.ndarray, theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One control step (DT hours) under dilution rate u at θ = (μ_max, K_s)."""
    z = advance(_rhs, x, u, theta, rng, dt=DT, substeps=SUBSTEPS, u_box=U_BOX, noise=NOISE)
    z[0] *= 1.0 + REL_NOISE * rng.standard_normal()
    return np.maximum(z, [1e-6, 0.0])


def u_steady(theta: np.ndarray) -> float:
    """The dilution rate that holds the biomass at the set point."""
    return _mu(S_REF, theta)


def steady_state(theta: np.ndarray) -> np.ndarray:
    return np.array([X_REF, S_REF])


def reset(theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Data collection: X uniform in [0.2, 5] g/L, S in [0.5, 10] g/L."""
    return np.array([rng.uniform(0.2, 5.0), rng.uniform(0.5, S_IN)])


def reset_rest(theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Start-up: a freshly inoculated reactor (X ≈ 0.2 g/L in fresh medium), far below the set point."""
    return np.abs(near(rng, [0.2, S_IN], [0.02, 0.1]))


def reset_near(theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Around the set point: ± 0.2 g/L (std) on X and on S."""
    return np.abs(near(rng, steady_state(theta), [0.2, 0.2]))


def cost(x: np.ndarray, u: np.ndarray) -> float:
    """Stage cost: squared biomass error ((g/L)²)."""
    return float((x[0] - X_REF) ** 2)


def task_params(num_tasks: int, seed: int) -> np.ndarray:
    return uniform_tasks(TRAIN_RANGE, num_tasks, seed)
