"""Gymnasium environments: registration, check_env, seeding, per-episode parameters."""

import gymnasium as gym
import mako_rs as mk
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from mako_rs.envs import ENV_IDS


@pytest.mark.parametrize("system", mk.SYSTEMS)
def test_check_env(system):
    env = gym.make(ENV_IDS[system])
    check_env(env.unwrapped, skip_render_check=True)


@pytest.mark.parametrize("system", mk.SYSTEMS)
def test_episode_and_seeding(system):
    env = gym.make(ENV_IDS[system])
    obs1, _ = env.reset(seed=11)
    obs2, _ = env.reset(seed=11)
    np.testing.assert_array_equal(obs1, obs2)
    a = env.action_space.sample()
    obs, reward, terminated, truncated, info = env.step(a)
    assert obs.shape == (mk.system_info(system).n,)
    assert reward == -info["cost"]
    assert isinstance(terminated, bool) and isinstance(truncated, bool)


def test_params_per_episode_and_truncation():
    env = gym.make(ENV_IDS["grn"]).unwrapped
    env.reset(seed=0, options={"params": [3.0, 7.0]})
    np.testing.assert_array_equal(env.params, [3.0, 7.0])
    env.reset(seed=0)
    np.testing.assert_array_equal(env.params, [5.0, 5.0])
    steps = 0
    while True:
        _, _, term, trunc, _ = env.step(np.zeros(3, dtype=np.float32))
        steps += 1
        if term or trunc:
            break
    assert steps == 400 and trunc


def test_cartpole_terminates():
    env = gym.make(ENV_IDS["cartpole"]).unwrapped
    env.reset(seed=0, options={"x0": [0.0, 0.0, 0.3, 0.0]})
    done = False
    for _ in range(100):
        _, _r, done, _, info = env.step(np.array([20.0], dtype=np.float32))
        if done:
            assert info["cost"] == 100.0
            break
    assert done


def test_randomized_params_in_training_range():
    env = mk.envs.MakoEnv("cartpole", randomize_params=True)
    info = mk.system_info("cartpole")
    for s in range(5):
        env.reset(seed=s)
        assert info.in_training_range(env.params)
