"""examples/pendulum: Gymnasium's Pendulum-v1 as a System (the env's own simulator, the
observation mapped to (θ, θ̇), its cost), and its linear baseline holding it upright."""

from __future__ import annotations

import mako_rs as mk
import numpy as np
import pytest
from helpers import load_script
from mako_rs.evaluation import summarize

pytest.importorskip("gymnasium.envs.classic_control")


@pytest.fixture(scope="module")
def pd():
    return load_script("examples/pendulum/plant.py")


def test_the_system_is_the_envs_simulator(pd):
    env = pd.make_env()
    env.reset(seed=0)
    env.m, env.l = 1.2, 0.8
    env.state = np.array([0.1, -0.2])
    obs, reward, *_ = env.step(np.array([0.5], dtype=np.float32))
    x = pd.step(np.array([0.1, -0.2]), np.array([0.5]), np.array([1.2, 0.8]), np.random.default_rng(0))
    np.testing.assert_allclose(x, [np.arctan2(obs[1], obs[0]), obs[2]], rtol=1e-6)
    assert pd.cost(np.array([0.1, -0.2]), np.array([0.5])) == pytest.approx(-reward, rel=1e-6)
    assert pd.wrap(np.pi + 0.1) == pytest.approx(-np.pi + 0.1)


def test_lqr_holds_it_upright_at_every_setting(pd):
    ev = mk.run_episodes(pd.SYSTEM, {}, methods=("lqr",), episodes=2, steps=100, progress=False, threads=1)
    for row in summarize(ev):
        assert row["regulated"] and row["collapsed"] == 0
