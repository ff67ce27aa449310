"""The closed loop from Python: :func:`run_episode` runs one episode of a given controller
through the one Rust runner (crates/mako-core/src/closed_loop.rs); :class:`PlantCallbacks`
is a user's :class:`System` as that runner's Python plant and :func:`quadratic_cost` the
MPC's own stage cost, for the episodes of the evaluation harness too
(:func:`mako_rs.evaluation.run_episodes` evaluates any System with any methods and
policies, above this layer: docs/architecture.md).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from mako_rs import _core
from mako_rs._arrays import state_vector
from mako_rs._control import Controller
from mako_rs._model import KoopmanModel
from mako_rs._plant import System
from mako_rs._system import periodic_states, wrap_states
from mako_rs.exceptions import ConfigError

__all__ = ["PlantCallbacks", "cost_quadratic_form", "quadratic_cost", "run_episode"]


def run_episode(controller: Controller, step: Callable[..., Any], x0: Any, steps: int, *,
                theta: Any = None, cost: Callable[[np.ndarray, np.ndarray], float] | None = None,
                done: Callable[[np.ndarray], bool] | None = None,
                rng: np.random.Generator | None = None) -> dict[str, Any]:
    """One episode from ``x0``: ``u = controller.step(x)``, ``x = step(x, u, theta, rng)``,
    stage cost ``cost(x_next, u)`` (default :func:`quadratic_cost`), until ``steps`` steps,
    ``done(x_next)`` (``terminated``) or a non-finite state (``diverged``). The controller
    starts an episode (``reset()``: operators carry over unless configured otherwise).

    Returns the episode record: ``states``, ``inputs``, ``costs``, ``total_cost``,
    ``terminated``, ``diverged`` and the per-step solver and timing entries.

    Examples:
        ```python
        import mako_rs as mk

        ctrl = mk.Controller(mk.pretrained("cartpole"), "cartpole")
        plant = mk.Plant("cartpole", params=[0.15, 0.75])
        ep = mk.run_episode(ctrl, lambda x, u, theta, rng: plant.step(x, u),
                            plant.sample_initial_state(0), steps=50)
        print(ep["total_cost"], ep["terminated"])
        ```
    """
    if not isinstance(controller, Controller):
        raise ConfigError(f"run_episode needs a mako_rs.Controller, got {type(controller).__name__}")
    spec = controller.spec
    x = state_vector(x0, spec.state_dim, "x0")
    gen = rng if rng is not None else np.random.default_rng(0)
    system = System(spec, lambda x_, u_, th_, _rng: step(x_, u_, th_, gen), done=done,
                    cost=cost or quadratic_cost(spec, controller.model))
    th = np.asarray([] if theta is None else theta, dtype=float).ravel()
    plant = PlantCallbacks(system, system.cost)
    (eps,), cancelled = _core.run_batch(plant, controller._inner, [(th, x[None, :], 1, int(steps), 0)])
    if cancelled:
        raise KeyboardInterrupt
    return eps[0]


def quadratic_cost(spec: Any, model: KoopmanModel) -> Any:
    """The MPC's own stage cost on a reached state: Σ_i q_i ((x_i − x_ref,i)/x_std,i)².

    Examples:
        ```python
        import mako_rs as mk

        cost = mk.quadratic_cost(mk.system_spec("cartpole"), mk.pretrained("cartpole"))
        print(cost([0.0, 0.0, 0.05, 0.0], [0.0]))   # cost(x, u) -> float
        ```
    """
    q = np.asarray(spec.q)
    ref = np.asarray(spec.x_ref)
    std = np.asarray(model.x_std)
    if periodic_states(spec):  # an angle's error modulo 2π (SystemSpec.periodic)
        return lambda x, u: float(np.sum(q * ((wrap_states(spec, x) - ref) / std) ** 2))
    return lambda x, u: float(np.sum(q * ((x - ref) / std) ** 2))


class PlantCallbacks:
    """A user's System as the core's Python plant: n, m, step, reset, done, cost."""

    def __init__(self, system: System, cost: Any) -> None:
        self.n, self.m = system.n, system.m
        self.step = system.step
        self.reset = system.reset if system.reset is not None else self._no_reset
        self.done = system.done if system.done is not None else (lambda x: False)
        self.cost = cost
        self._name = system.name

    def _no_reset(self, theta: Any, rng: Any) -> Any:
        raise ConfigError(f"{self._name}: the System has no reset(theta, rng); give initial states (x0s)")


def _hessian(f: Any, z: np.ndarray, h: np.ndarray) -> np.ndarray:
    d = z.size
    H = np.empty((d, d))
    f0 = f(z)
    for i in range(d):
        ei = np.zeros(d)
        ei[i] = h[i]
        H[i, i] = (f(z + ei) - 2 * f0 + f(z - ei)) / h[i] ** 2
        for j in range(i):
            ej = np.zeros(d)
            ej[j] = h[j]
            H[i, j] = H[j, i] = (f(z + ei + ej) - f(z + ei - ej) - f(z - ei + ej) + f(z - ei - ej)) / (4 * h[i] * h[j])
    return H


def cost_quadratic_form(cost: Any, x: np.ndarray, u: np.ndarray, sx: np.ndarray, su: np.ndarray) -> np.ndarray:
    """A stage cost ``cost(x, u)`` as a quadratic form around (x, u): ½ × its finite-difference
    Hessian over (x, u) ((n+m)², physical units; steps 1e-3 × the scales ``sx``, ``su``),
    symmetrized and clipped to positive semidefinite. A cost that is a norm rather than a
    square (its second difference grows as the step shrinks) is squared first (½c²). Used by
    the linear baselines' weights and the tuner's plant-objective candidates."""
    n = x.size
    f = lambda z: float(cost(z[:n].copy(), z[n:].copy()))
    z = np.concatenate([x, u])
    s = np.concatenate([sx, su])
    H1, H2 = _hessian(f, z, 1e-3 * s), _hessian(f, z, 0.5e-3 * s)
    d1, d2 = np.abs(np.diag(H1)), np.abs(np.diag(H2))
    big = d1 > 1e-9 * max(1.0, d1.max())
    # a square: the second difference does not depend on the step; a norm: it doubles
    if np.any(big) and np.median(d2[big] / d1[big]) > 1.5:
        c0 = f(z)
        H1 = _hessian(lambda w: 0.5 * (f(w) - c0) ** 2 if c0 > 0 else 0.5 * f(w) ** 2, z, 1e-3 * s)
    H = (H1 + H1.T) / 4  # ½ × the symmetrized Hessian
    w, V = np.linalg.eigh(H)
    return (V * np.maximum(w, 0.0)) @ V.T
