"""Plant API and the errors bad input must raise."""

import mako_rs as mk
import numpy as np
import pytest
from mako_rs import exceptions as ex


def test_systems_and_facts():
    assert mk.SYSTEMS == ("cartpole", "grn", "reactor_separator")
    dims = {"cartpole": (4, 1), "grn": (6, 3), "reactor_separator": (9, 3)}
    for s in mk.SYSTEMS:
        p = mk.Plant(s)
        assert (p.n, p.m) == dims[s]
        assert np.all(p.u_low < p.u_high)
        np.testing.assert_array_equal(p.params, p.nominal_params)
        assert len(p.param_names) == 2
        assert p.x_s.shape == (p.n,)
        assert mk.system_info(s).eval_grid.shape == (9, 2)
    np.testing.assert_allclose(mk.Plant("reactor_separator").u_high, [4.872e9, 1.68e9, 4.872e9])


def test_step_clips_input():
    p = mk.Plant("grn")
    x = np.ones(6)
    np.testing.assert_array_equal(p.step(x, [5.0, -1.0, 0.5]), p.step(x, [1.0, 0.0, 0.5]))


def test_noise_seeded():
    x = mk.Plant("grn").x_s + 1.0
    u = [0.3, 0.3, 0.3]
    a = mk.Plant("grn", noise=True, seed=3).step(x, u)
    b = mk.Plant("grn", noise=True, seed=3).step(x, u)
    c = mk.Plant("grn", noise=True, seed=4).step(x, u)
    d = mk.Plant("grn", noise=False).step(x, u)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.max(np.abs(a - d)) <= 0.001 + 1e-15


def test_cost_and_termination():
    p = mk.Plant("cartpole")
    assert p.stage_cost([0, 0, 0, 0]) == 0.0
    assert p.stage_cost([10, 0, 0, 0]) == pytest.approx(0.1)
    assert p.stage_cost([0, 0, np.deg2rad(20), 0]) == pytest.approx(1.0)
    assert p.stage_cost([0, 0, 0, 0], terminating=True) == 100.0
    assert p.terminated([0, 0, np.deg2rad(21), 0]) and not p.terminated([9.9, 0, 0.3, 0])
    assert mk.Plant("cartpole", theta_threshold_deg=40).terminated([0, 0, 0.5, 0]) is False
    g = mk.Plant("grn")
    assert g.stage_cost([0, 0, 0, 6, 0, 0]) == 0.0 and not g.terminated(np.ones(6))
    r = mk.Plant("reactor_separator")
    assert r.stage_cost(r.x_s) == 0.0


def test_unknown_system():
    with pytest.raises(ex.UnknownSystemError, match="cartpole, grn, reactor_separator"):
        mk.Plant("pendulum")
    with pytest.raises(ex.MakoError):
        mk.simulate("nope", None, [0.0], [[0.0]])


@pytest.mark.parametrize(
    "system,params",
    [("cartpole", [-0.1, 0.5]), ("cartpole", [0.1, 0.0]), ("grn", [0.0, 5.0]),
     ("grn", [5.0, -1.0]), ("reactor_separator", [-300.0, 300.0])],
)
def test_bad_params(system, params):
    with pytest.raises(ex.InvalidParameterError):
        mk.Plant(system, params)


def test_bad_shapes_and_values():
    p = mk.Plant("cartpole")
    with pytest.raises(ex.ShapeError):
        p.step([0.0, 0.0, 0.0], [0.0])
    with pytest.raises(ex.ShapeError):
        p.step([0.0, 0.0, 0.0, 0.0], [0.0, 1.0])
    with pytest.raises(ex.ShapeError):
        mk.Plant("cartpole", params=[0.1, 0.5, 3.0])
    with pytest.raises(ex.ShapeError):
        mk.simulate("grn", None, np.ones(6), np.ones((5, 2)))
    with pytest.raises(ex.NonFiniteError):
        p.step([0.0, np.nan, 0.0, 0.0], [0.0])
    with pytest.raises(ex.NonFiniteError):
        p.step([0.0, 0.0, 0.0, 0.0], [np.inf])
    with pytest.raises(ex.NonFiniteError):
        mk.Plant("grn", params=[np.nan, 5.0])
    with pytest.raises(ex.ShapeError):
        p.step("not a state", [0.0])
    with pytest.raises(ex.InvalidParameterError):
        mk.Plant("cartpole", masscart=0.0)


def test_float32_and_lists_accepted():
    p = mk.Plant("cartpole")
    a = p.step(np.array([0, 0, 0.05, 0], dtype=np.float32), np.float32(1.0))
    b = p.step([0, 0, 0.05, 0], [1.0])
    np.testing.assert_allclose(a, b, rtol=1e-7)


def test_simulate_matches_steps():
    p = mk.Plant("reactor_separator")
    U = np.tile(p.u_high * 0.6, (5, 1))
    X = mk.simulate("reactor_separator", None, p.x_s, U)
    x = p.x_s
    for k in range(5):
        x = p.step(x, U[k])
        np.testing.assert_array_equal(X[k + 1], x)
