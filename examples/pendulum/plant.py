"""Gymnasium's own ``Pendulum-v1``, held upright, with an uncertain mass and length: a plant
nobody in mako wrote, taken as it comes.

- The env's observation is [cos θ, sin θ, θ̇]; the controller's state is x = (θ, θ̇), with θ
  wrapped to (−π, π] (``state_of``; θ = 0 is upright).
- The parameters are the env's attributes ``m`` and ``l`` (``set_params``); the start is the
  env's own reset option ``{"x_init": ..., "y_init": ...}`` (``reset_options``): both at once.
- The stage cost is the env's: θ² + 0.1 θ̇² + 0.001 u² (its reward, negated).
- ``step`` drives the env itself (its ``state`` set to x, one ``env.step(u)``), so the
  evaluation runs Gymnasium's simulator, not a copy of it.
"""

from __future__ import annotations

import gymnasium as gym
import mako_rs as mk
import numpy as np

NOMINAL = (1.0, 1.0)  # (m, l): the env's defaults
TRAIN_RANGE = ((0.7, 1.3), (0.7, 1.3))
# the nominal setting, two inside the training range, two outside
SETTINGS = [(1.0, 1.0), (0.8, 1.2), (1.25, 0.75), (0.6, 1.4), (1.4, 0.6)]
START = 0.15  # the evaluation's starts: |θ|, |θ̇| ≤ START
DATA_START = 0.5  # the collection's starts
REGULATED = 1e-3  # tail stage cost below which an episode counts as regulated (|θ| ≲ 0.03 rad)

SPEC = mk.SystemSpec(
    name="pendulum",
    state_dim=2,
    input_dim=1,
    u_low=-2.0,
    u_high=2.0,
    x_ref=[0.0, 0.0],
    q=[1.0, 0.1],
    r=0.01,
    state_names=["theta", "theta_dot"],
    input_names=["torque"],
    param_names=["m", "l"],
    periodic=[0],  # θ is an angle: θ and θ + 2π are the same state
)


def make_env() -> gym.Env:
    return gym.make("Pendulum-v1").unwrapped  # no time limit: the episode length is ours


def wrap(angle: float) -> float:
    return float((angle + np.pi) % (2 * np.pi) - np.pi)


def state_of(obs: np.ndarray, env: object = None) -> np.ndarray:
    """x = (θ, θ̇) from the observation [cos θ, sin θ, θ̇]."""
    return np.array([np.arctan2(obs[1], obs[0]), obs[2]], dtype=float)


def set_params(env: gym.Env, theta: np.ndarray) -> None:
    env.m, env.l = float(theta[0]), float(theta[1])


_ENV = make_env()


def step(x: np.ndarray, u: np.ndarray, theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One step of Gymnasium's pendulum from x at θ = (m, l)."""
    set_params(_ENV, theta)
    _ENV.state = np.array([x[0], x[1]], dtype=float)
    obs, *_ = _ENV.step(np.asarray(u, dtype=np.float32).reshape(1))
    return state_of(obs)


def reset(theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A start near upright: |θ|, |θ̇| ≤ START."""
    return rng.uniform(-START, START, size=2)


def cost(x: np.ndarray, u: np.ndarray) -> float:
    """The env's stage cost."""
    uu = float(np.clip(np.asarray(u).reshape(-1)[0], -2.0, 2.0))
    return float(wrap(x[0]) ** 2 + 0.1 * x[1] ** 2 + 0.001 * uu**2)


def done(x: np.ndarray) -> bool:
    """Fallen: past 1 rad from upright (the torque bound cannot bring most such states back)."""
    return abs(wrap(x[0])) > 1.0


SYSTEM = mk.System(SPEC, step, reset, done=done, cost=cost, settings=SETTINGS, regulation_threshold=REGULATED,
                   train_low=[r[0] for r in TRAIN_RANGE], train_high=[r[1] for r in TRAIN_RANGE])


def task_params(num_tasks: int, seed: int) -> np.ndarray:
    lo, hi = np.array(TRAIN_RANGE).T
    return np.random.default_rng(seed).uniform(lo, hi, size=(num_tasks, 2))
