"""Warnings a user can act on, each one plain line with plain numbers: a setting outside the
training range (on the command line one `mako: warning:` line), a spec that leaves the
model's data, a tuning that kept the least harmful options, a plant that returned a
non-finite state (blamed on the plant, with no advice meant for MAKO); each points at the
caller's line, not the package's."""

from __future__ import annotations

import subprocess
import sys
import warnings

import mako_rs as mk
import numpy as np
import pytest
from mako_rs.evaluation import OutOfTrainingRangeWarning


def cli(args, cwd=None):
    return subprocess.run([sys.executable, "-m", "mako_rs", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=300, check=False)


# a user's plant that blows up (the second episode's start, or a > 1): its own warnings and
# the reports of tests/test_reports.py
SPEC = mk.SystemSpec("tank", 1, 1, [-1.0], [1.0], [0.0], [1.0], [0.1], state_names=["h"], input_names=["V"],
                     param_names=["a"])


def fragile_step(x, u, theta, rng):
    """Blows up from a state above 5 (the second episode's start) or at a > 1."""
    return np.array([np.inf]) if x[0] > 5.0 or theta[0] > 1.0 else np.array([0.9 * x[0] + 0.1 * u[0]])


def every_second_reset():
    calls = []

    def reset(theta, rng):
        calls.append(1)
        return np.array([10.0]) if len(calls) % 3 == 2 else np.array([0.5])

    return reset


class Proportional:
    def step(self, x):
        return np.clip(-x, -1.0, 1.0)


def tank_ev():
    tank = mk.System(SPEC, fragile_step, every_second_reset(), cost=lambda x, u: float(x[0] ** 2),
                     regulation_threshold=0.01)
    return mk.run_episodes(tank, settings=[(0.5,), (2.0,)], methods=(), policies={"p": lambda th: Proportional()},
                           episodes=3, steps=20, progress=False)


def test_the_out_of_range_warning_uses_plain_numbers():
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        mk.run_episodes("grn", settings=[(np.float64(10.0), 0.01)], methods=("mako_frozen",), episodes=1, steps=5,
                        progress=False)
    msgs = [str(x.message) for x in w if issubclass(x.category, OutOfTrainingRangeWarning)]
    assert msgs == ["grn setting K=10, b1=0.01 lies outside the training range K in [2, 8], b1 in [3, 7]"]


@pytest.mark.slow
def test_the_cli_prints_a_warning_as_one_plain_line(tmp_path):
    r = cli(["eval", "grn", "--settings", "10,0.01", "--methods", "mako_frozen", "--episodes", "1", "--steps", "5",
             "--no-plots", "--no-progress", "--out", str(tmp_path / "o")])
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if "training range" in ln]
    want = "mako: warning: grn setting K=10, b1=0.01 lies outside the training range K in [2, 8], b1 in [3, 7]"
    assert lines == [want], r.stderr
    assert "np.float64" not in r.stderr and "validate(" not in r.stderr


def test_the_tuning_warning_names_the_kept_options_plainly():
    from mako_rs import tuning

    record = {"eligible": False, "ratio_max": 1.5, "chosen": {"alpha": 0.3, "input_weight": 1.0, "terminal": "soft"}}
    with pytest.warns(tuning.TuningWarning) as w:
        tuning._conclude(type("M", (), {"path": "m.safetensors"})(), record, write=False)
    assert "kept the least harmful alpha=0.3, input_weight=1, terminal=soft --" in str(w[0].message)
    assert "adaptation='none' for this model" in str(w[0].message)


def test_replay_tuning_does_not_advise_against_adaptation_it_has_not_seen_in_closed_loop():
    from mako_rs import tuning

    record = {"eligible": False, "ratio_max": 1.5, "method": "replay",
              "chosen": {"alpha": 0.3, "input_weight": 1.0}}
    with pytest.warns(tuning.TuningWarning) as w:
        tuning._conclude(type("M", (), {"path": "m.safetensors"})(), record, write=False)
    text = str(w[0].message)
    assert "every task" in text and "replayed prediction error, not control" in text and "closed loop" in text
    assert "consider adaptation='none'" not in text


def test_a_user_policy_that_loses_control_gets_no_advice_meant_for_mako():
    from mako_rs._diagnose import CollapseWarning

    with pytest.warns(CollapseWarning) as w:
        tank_ev()
    msgs = [str(x.message) for x in w if issubclass(x.category, CollapseWarning)]
    # the fragile plant's own inf is blamed on the plant (issue 28, item 7), with no advice for MAKO
    assert msgs == [("tank: the plant's step(x, u, theta, rng) returned a non-finite state in 1 of 3 episodes of p at "
                     "setting 0 (a=0.5), first in episode 1 at step 0 from x = [10]: a fault of the plant's simulation, "
                     "not p losing control"),
                    ("tank: the plant's step(x, u, theta, rng) returned a non-finite state in 3 of 3 episodes of p at "
                     "setting 1 (a=2), first in episode 0 at step 0 from x = [0.5]: a fault of the plant's simulation, "
                     "not p losing control")]


def test_a_plant_that_returns_nan_is_blamed_not_the_model(tmp_path):
    """Issue 28, item 7: when the user's plant returns a non-finite state, the
    CollapseWarning says so and names the episode, the step and the state it came from; it
    does not say the model does not control the setting. A collapse of the controller at
    another setting keeps its advice."""
    from mako_rs._diagnose import _ADVICE_FIXED, CollapseWarning
    from test_runner import SPEC as TOY_SPEC
    from test_runner import toy_model

    def step(x, u, theta, rng):  # a clock: x = k after k steps; breaks at x = 3 when a > 0.8
        return np.array([np.nan]) if theta[0] > 0.8 and x[0] >= 3 else x + 1.0

    clock = mk.System(TOY_SPEC, step, lambda theta, rng: np.zeros(1), cost=lambda x, u: float((x[0] - 1.0) ** 2),
                      regulation_threshold=0.01)
    model = mk.KoopmanModel.load(toy_model(tmp_path))
    with pytest.warns(CollapseWarning) as w:
        ev = mk.run_episodes(clock, model, settings=[(0.7, 0.3), (0.9, 0.4)], methods=("mako_frozen",), episodes=2,
                             steps=6, progress=False)
    msgs = sorted(str(x.message) for x in w if issubclass(x.category, CollapseWarning))
    assert [e["diverged"] for e in ev["results"]["mako_frozen"][1]] == [True, True]
    assert msgs[1] == ("scalar_toy: the plant's step(x, u, theta, rng) returned a non-finite state in 2 of 2 episodes "
                       "of mako_frozen at setting 1 (a=0.9, b=0.4), first in episode 0 at step 3 from x = [3]: a fault "
                       "of the plant's simulation, not mako_frozen losing control")
    assert msgs[0].startswith("scalar_toy: mako_frozen lost control in 2 of 2 episodes at setting 0 (a=0.7, b=0.3)")
    assert _ADVICE_FIXED in msgs[0] and len(msgs) == 2


def test_warnings_point_at_the_callers_line_not_the_packages():
    from mako_rs import tuning
    from mako_rs._diagnose import CollapseWarning

    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        mk.run_episodes("grn", settings=[(10.0, 0.01)], methods=("mako_frozen",), episodes=1, steps=5,
                        progress=False)
        tank_ev()
        tuning._conclude(type("M", (), {"path": "m"})(), {"eligible": False, "ratio_max": 2.0, "chosen": {}},
                         write=False)
    kinds = {OutOfTrainingRangeWarning, CollapseWarning, tuning.TuningWarning}
    assert kinds <= {x.category for x in w}
    for x in w:
        if x.category in kinds:
            assert x.filename == __file__, (x.category.__name__, x.filename, x.lineno)


def test_the_controller_warns_when_the_spec_leaves_the_models_data(tmp_path):
    """The model file records its data's range (mako-train writes `data_range`); a spec
    whose set point or input box leaves it is warned about, in one line; inside, nothing."""
    import json as _json
    import warnings as _warnings

    from mako_rs._diagnose import OutOfDataRangeWarning
    from model_factory import write_model

    spec = mk.SystemSpec("ranged", state_dim=1, input_dim=1, u_low=-1.0, u_high=1.0, x_ref=[0.5], q=[1.0], r=0.1)
    rng = {"x_min": [-1.0], "x_max": [1.0], "u_min": [-1.0], "u_max": [1.0]}
    path = write_model(tmp_path / "r.safetensors", "ranged", [(np.eye(1), np.zeros(1))], np.ones((1, 1, 1)) * 0.9,
                       np.ones((1, 1, 1)) * 0.1, np.ones((1, 1, 1)), np.zeros(1), np.ones(1), np.zeros(1),
                       np.ones(1), metadata={"spec": spec.to_json(), "data_range": _json.dumps(rng)})
    model = mk.KoopmanModel.load(path)
    assert model.metadata["data_range"] == rng
    with _warnings.catch_warnings():
        _warnings.simplefilter("error")
        mk.Controller(model, spec)  # inside: quiet
    far = mk.SystemSpec(**{**spec.to_dict(), "x_ref": [3.0], "u_high": 2.0})
    with pytest.warns(OutOfDataRangeWarning) as w:
        mk.Controller(model, far)
    msg = str(w[0].message)
    assert "set point x0 = 3 lies outside the data's range [-1, 1]" in msg and "input box u0 in [-1, 2]" in msg
    assert "\n" not in msg


def test_a_sweep_reports_a_setting_outside_the_training_range_once(tmp_path):
    from mako_rs.sweep import plan

    spec = {"name": "oor", "eval": {"system": "grn", "methods": ["mako_robust"], "episodes": 1, "steps": 5},
            "grid": {"setting": [[9.0, 5.0], [5.0, 5.0]], "alpha": [1.1, 1.9]}}
    with pytest.warns(OutOfTrainingRangeWarning) as w:
        plan(spec)  # checks every cell before any work
    msgs = [str(x.message) for x in w if issubclass(x.category, OutOfTrainingRangeWarning)]
    assert len(msgs) == 1 and "K=9" in msgs[0], msgs


def test_run_episodes_warns_for_a_setting_outside_the_models_training_tasks(tmp_path):
    """A user's System without a training range: the model file's task_params give it."""
    from test_runner import SPEC, reset, step, toy_model

    model = mk.KoopmanModel.load(toy_model(tmp_path))  # tasks (0.95, 0.3), (0.7, 0.9)
    system = mk.System(SPEC, step, reset)
    with pytest.warns(OutOfTrainingRangeWarning, match=r"a=0.5, b=0.5 lies outside the training range a in \[0.7, 0.95\]"):
        mk.run_episodes(system, model, settings=[(0.5, 0.5)], methods=("mako_frozen",), episodes=1, steps=5,
                        progress=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error", OutOfTrainingRangeWarning)
        mk.run_episodes(system, model, settings=[(0.8, 0.5)], methods=("mako_frozen",), episodes=1, steps=5,
                        progress=False)
