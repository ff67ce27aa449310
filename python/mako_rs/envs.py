"""Gymnasium environments for the three plants, registered when ``mako_rs`` is imported:
``mako/Cartpole-v0``, ``mako/GRN-v0``, ``mako/ReactorSeparator-v0``.

Reward is the negative stage cost; ``info["cost"]`` holds the cost itself. Parameters can be
set per episode with ``reset(options={"params": [...]})``; ``randomize_params=True`` draws
them from the training ranges at every reset.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from mako_rs._plant import Plant, system_info
from mako_rs.exceptions import ConfigError

ENV_IDS = {
    "cartpole": "mako/Cartpole-v0",
    "grn": "mako/GRN-v0",
    "reactor_separator": "mako/ReactorSeparator-v0",
}


class MakoEnv(gym.Env):  # type: ignore[misc]
    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(
        self,
        system: str,
        params: Any = None,
        noise: bool = True,
        randomize_params: bool = False,
        max_episode_steps: int | None = None,
        **plant_options: Any,
    ) -> None:
        self.info_ = system_info(system)
        self.system = system
        self._plant_options = plant_options
        self._plant = Plant(system, params, noise=noise, seed=0, **plant_options)
        self._default_params = self._plant.params.copy()
        self._randomize = randomize_params
        self.max_episode_steps = max_episode_steps or self.info_.episode_len
        n = self.info_.n
        low = np.zeros(n) if system == "grn" else np.full(n, -np.inf)
        self.observation_space = spaces.Box(low=low, high=np.full(n, np.inf), dtype=np.float64)
        self.action_space = spaces.Box(
            low=self.info_.u_low.astype(np.float32), high=self.info_.u_high.astype(np.float32),
            dtype=np.float32,
        )
        self._x = np.zeros(n)
        self._t = 0

    @property
    def params(self) -> np.ndarray:
        return self._plant.params

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = options or {}
        unknown = set(options) - {"params", "x0"}
        if unknown:
            raise ConfigError(f"unknown reset option(s) {sorted(unknown)}; valid: ['params', 'x0']")
        if "params" in options:
            self._plant.set_params(options["params"])
        elif self._randomize:
            lo, hi = self.info_.train_low, self.info_.train_high
            self._plant.set_params(self.np_random.uniform(lo, hi))
        else:
            self._plant.set_params(self._default_params)
        self._plant.reseed(int(self.np_random.integers(2**63 - 1)))
        if "x0" in options:
            self._x = np.asarray(options["x0"], dtype=np.float64).copy()
        else:
            self._x = self._plant.sample_initial_state(int(self.np_random.integers(2**63 - 1)))
        self._t = 0
        return self._x.copy(), {"params": self._plant.params}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        u = np.asarray(action, dtype=np.float64).reshape(self.info_.m)
        self._x = self._plant.step(self._x, u)
        self._t += 1
        terminated = bool(self._plant.terminated(self._x))
        cost = float(self._plant.stage_cost(self._x, terminated))
        truncated = self._t >= self.max_episode_steps and not terminated
        info = {"cost": cost, "params": self._plant.params}
        return self._x.copy(), -cost, terminated, truncated, info


def register_envs() -> None:
    for system, env_id in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point="mako_rs.envs:MakoEnv", kwargs={"system": system})
