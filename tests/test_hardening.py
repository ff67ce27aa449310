"""Faults that used to pass silently or crash: each is a clear MakoError now."""

import mako_rs as mk
import numpy as np
import pytest
from mako_rs import exceptions as ex


def test_exploding_plant_is_an_error_naming_the_step():
    p = mk.Plant("reactor_separator", [450.0, 450.0], noise=False)
    U = np.tile(mk.system_info("reactor_separator").u_high, (300, 1))
    with pytest.raises(ex.NonFiniteError, match="after step"):
        p.simulate(p.sample_initial_state(0), U)


def test_horizon_is_bounded_before_allocating():
    with pytest.raises(ex.ConfigError, match="limit 256"):
        mk.Controller(mk.pretrained("grn"), "grn", horizon=10_000)


@pytest.mark.parametrize("seed", [-1, 2**64, 1.5, "3"])
def test_bad_seeds(seed):
    with pytest.raises(ex.InvalidParameterError, match="seed"):
        mk.Plant("grn", seed=seed)


def test_failed_step_leaves_no_stale_report():
    c = mk.Controller(mk.pretrained("grn"), "grn")
    c.step(np.ones(6))
    assert c.last_step is not None
    with pytest.raises(ex.NonFiniteError):
        c.step(np.full(6, np.nan))
    assert c.last_step is None
    c.step(np.ones(6))  # the controller is not poisoned
    assert c.last_step["status"] in ("Solved", "AlmostSolved")
