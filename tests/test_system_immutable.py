"""A System is built once and never changed by the tools it is handed to (issue 29):
assignment raises, ``replace``/``with_threshold`` give modified copies, and
``run_episodes(..., regulation_threshold=...)`` leaves the caller's System as it was."""

from __future__ import annotations

import mako_rs as mk
import numpy as np
import pytest
from mako_rs._plant import resolve_system
from mako_rs.exceptions import ConfigError
from test_runner import TOY, toy_model


def test_assignment_and_deletion_raise():
    for name, value in (("regulation_threshold", 0.5), ("settings", [[0.9, 0.4]]), ("step", print),
                        ("shipped", "cartpole"), ("something_new", 1)):
        with pytest.raises(AttributeError, match="System is immutable.*replace"):
            setattr(TOY, name, value)
    with pytest.raises(AttributeError, match="immutable"):
        del TOY.reset
    assert TOY.regulation_threshold == 0.01 and TOY.shipped is None


def test_the_arrays_are_read_only_copies():
    given = np.array([[0.9, 0.4]])
    sys_ = mk.System(TOY.spec, TOY.step, TOY.reset, settings=given, train_low=[0.7, 0.3], train_high=[0.95, 0.9])
    given[0, 0] = 0.1  # the caller's array stays the caller's
    assert sys_.settings[0, 0] == 0.9
    for arr in (sys_.settings, sys_.train_low, sys_.train_high):
        with pytest.raises(ValueError, match="read-only"):
            arr[0] = 0.0


def test_replace_and_with_threshold_give_copies():
    strict = TOY.with_threshold(0.001)
    assert strict is not TOY and strict.regulation_threshold == 0.001 and TOY.regulation_threshold == 0.01
    assert strict.step is TOY.step and np.array_equal(strict.settings, TOY.settings)
    assert np.array_equal(strict.train_low, TOY.train_low)
    other = TOY.replace(settings=[[0.8, 0.5]], regulation_threshold=None)
    assert other.settings.tolist() == [[0.8, 0.5]] and other.regulation_threshold is None
    assert TOY.settings.shape == (2, 2)
    with pytest.raises(ConfigError, match="unknown field"):
        TOY.replace(threshold=0.1)
    with pytest.raises(ConfigError, match="callable"):
        TOY.replace(step=3)
    grn = mk.system("grn").with_threshold(1.0)
    assert grn.shipped == "grn" and grn.regulation_threshold == 1.0


def test_resolving_a_reference_does_not_change_the_referenced_system():
    resolved = resolve_system("test_runner:TOY")
    assert resolved.ref == "test_runner:TOY" and TOY.ref is None
    assert resolve_system(TOY) is TOY


def test_run_episodes_leaves_the_callers_system_unchanged(tmp_path):
    model = mk.KoopmanModel.load(toy_model(tmp_path))
    before = {k: getattr(TOY, k) for k in TOY._FIELDS}
    ev = mk.run_episodes(TOY, model, methods=("mako_frozen",), episodes=1, steps=20, regulation_threshold=0.5,
                         progress=False)
    assert ev["config"]["regulation_threshold"] == 0.5  # the copy ran
    assert TOY.regulation_threshold == 0.01
    for k, v in before.items():
        now = getattr(TOY, k)
        assert (np.array_equal(now, v) if isinstance(v, np.ndarray) else now is v or now == v), k
