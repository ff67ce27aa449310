"""Plants of SPEC §1 (simulated in Rust) and helpers on system facts."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from mako_rs import _core
from mako_rs._arrays import f64, seed_arg

SYSTEMS: tuple[str, ...] = tuple(_core.SYSTEMS)  # from the core (one home per constant)


@dataclass(frozen=True)
class SystemInfo:
    """Static facts of a system: dimensions, input box, parameter ranges, set point."""

    name: str
    n: int
    m: int
    state_names: tuple[str, ...]
    param_names: tuple[str, ...]
    u_low: np.ndarray
    u_high: np.ndarray
    nominal_params: np.ndarray
    train_low: np.ndarray
    train_high: np.ndarray
    eval_grid: np.ndarray
    x_s: np.ndarray
    episode_len: int
    num_tasks: int

    def in_training_range(self, params: Any) -> bool:
        p = np.asarray(params, dtype=float)
        return bool(np.all(p >= self.train_low) and np.all(p <= self.train_high))


def system_info(system: str) -> SystemInfo:
    d = _core.system_info(system)
    d["state_names"] = tuple(d["state_names"])
    d["param_names"] = tuple(d["param_names"])
    return SystemInfo(**d)


class Plant:
    """A plant at one parameter setting. ``params=None`` is the nominal setting.

    ``step(x, u)`` advances one control step from a given state (inputs are clipped to the
    box); noise, when on, comes from the plant's own RNG seeded by ``seed``.
    """

    def __init__(
        self,
        system: str,
        params: Any = None,
        noise: bool = False,
        seed: int = 0,
        *,
        masscart: float = 1.4,
        theta_threshold_deg: float = 20.0,
    ) -> None:
        p = None if params is None else f64(params, "params", 1)
        self._inner = _core.Plant(system, p, noise, seed_arg(seed), masscart, theta_threshold_deg)
        self.info = system_info(system)

    system = property(lambda self: self._inner.system)
    n = property(lambda self: self._inner.n)
    m = property(lambda self: self._inner.m)
    params = property(lambda self: self._inner.params)
    noise = property(lambda self: self._inner.noise)
    u_low = property(lambda self: self.info.u_low.copy())
    u_high = property(lambda self: self.info.u_high.copy())
    param_names = property(lambda self: self.info.param_names)
    nominal_params = property(lambda self: self.info.nominal_params.copy())
    x_s = property(lambda self: self.info.x_s.copy())

    def set_params(self, params: Any) -> None:
        self._inner.set_params(f64(params, "params", 1))

    def reseed(self, seed: int) -> None:
        self._inner.reseed(seed_arg(seed))

    def step(self, x: Any, u: Any) -> np.ndarray:
        return self._inner.step(f64(x, "x", 1), f64(np.atleast_1d(u), "u", 1))

    def simulate(self, x0: Any, U: Any) -> np.ndarray:
        U = f64(U, "U", (1, 2))
        if U.ndim == 1:
            U = U.reshape(-1, self.m)
        return self._inner.simulate(f64(x0, "x0", 1), U)

    def stage_cost(self, x: Any, terminating: bool = False) -> float:
        return self._inner.stage_cost(f64(x, "x", 1), terminating)

    def terminated(self, x: Any) -> bool:
        return self._inner.terminated(f64(x, "x", 1))

    def sample_initial_state(self, seed: int) -> np.ndarray:
        return _core.sample_initial_state(self.system, seed_arg(seed))

    def __repr__(self) -> str:
        return f"Plant({self.system!r}, params={self.params.tolist()}, noise={self.noise})"


def simulate(
    system: str, params: Any, x0: Any, U: Any, noise: bool = False, seed: int = 0, **options: Any
) -> np.ndarray:
    """States (T+1, n) from ``x0`` under the inputs ``U`` of shape (T, m)."""
    return Plant(system, params, noise=noise, seed=seed, **options).simulate(x0, U)
