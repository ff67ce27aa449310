"""Issue 28, the remaining cases: a run too large for memory refused before work, a
policy's non-finite input ends its episode as diverged, a user plant's non-numbers are a
ShapeError, a sweep's scenario checked against the system before work, and Ctrl-C in a
user's blocking Python callback stops run_episodes at once with the finished runs."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import mako_rs as mk
import numpy as np
import pytest
from mako_rs._diagnose import CollapseWarning
from mako_rs.exceptions import ConfigError, ShapeError

ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


def tank(step=None) -> mk.System:
    spec = mk.SystemSpec("tank", state_dim=1, input_dim=1, u_low=0.0, u_high=1.0,
                         x_ref=0.5, q=1.0, r=0.01, param_names=["a"])
    step = step or (lambda x, u, theta, rng: x + 0.1 * (u - theta[0] * np.sqrt(np.maximum(x, 0.0))))
    return mk.System(spec, step, lambda theta, rng: np.array([0.3]), settings=[[0.4]],
                     cost=lambda x, u: float((x[0] - 0.5) ** 2))


class Const:
    def __init__(self, value):
        self.value = value

    def step(self, x):
        return np.array([self.value])


def test_an_eval_too_large_for_memory_is_refused_before_work(tmp_path):
    out = tmp_path / "o"
    p = subprocess.run([sys.executable, "-m", "mako_rs", "eval", "cartpole", "--steps", "100000000000",
                        "--out", str(out)], check=False, capture_output=True, text=True, timeout=120, env=ENV)
    assert p.returncode == 2, p.stderr
    line = p.stderr.strip().splitlines()[-1]
    assert "100000000000 steps" in line and "GiB of memory" in line and "GiB are available" in line, line
    assert "memory allocation" not in p.stderr and not out.exists()
    # the same check for run_episodes (EvalConfig validation), before any episode
    with pytest.raises(ConfigError, match="GiB of memory"):
        mk.run_episodes("cartpole", settings=[[0.15, 0.75]], methods=("mako_frozen",), episodes=1,
                        steps=10 ** 11, progress=False)


@pytest.mark.parametrize("value", [np.inf, np.nan])
def test_a_policy_returning_a_non_finite_input_ends_its_episode_as_diverged(value):
    with pytest.warns(CollapseWarning, match="diverged"):
        ev = mk.run_episodes("cartpole", settings=[[0.15, 0.75]], methods=(),
                             policies={"mine": lambda theta: Const(value)}, episodes=1, steps=20, progress=False)
    (ep,) = ev["results"]["mine"][0]
    assert ep["diverged"]
    assert len(ep["inputs"]) == 0 and ep["total_cost"] == 0.0  # nothing recorded, nothing clipped
    assert "policy step(x) input" in ep["error"]


def test_a_user_plant_returning_non_numbers_is_a_shape_error():
    sys_ = tank(lambda x, u, theta, rng: ["a", "b"])
    with pytest.raises(ShapeError, match=r"step\(x, u, theta, rng\) at step 0 returned list, not a numeric array"):
        mk.run_episodes(sys_, methods=(), policies={"p": lambda theta: Const(0.5)}, episodes=1, steps=5,
                        progress=False)


def test_a_sweep_scenario_of_the_wrong_length_is_refused_before_work(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text(textwrap.dedent("""\
        name = "bad_scenario"
        [eval]
        methods = ["mako_robust"]
        episodes = 1
        steps = 20
        [eval.scenario]
        name = "param_step"
        to = [1.0]
        at = 0.5
        [grid]
        system = ["grn"]
        alpha = [1.1]
        """))
    out = tmp_path / "o"
    p = subprocess.run([sys.executable, "-m", "mako_rs", "sweep", str(spec), "--out", str(out)],
                       check=False, capture_output=True, text=True, timeout=120, env=ENV)
    assert p.returncode == 2, p.stderr
    assert "scenario param_step: `to` has 1 values, the plant (grn) has 2 parameters (K, b1)" in p.stderr
    assert not out.exists()


@pytest.mark.parametrize("scenario, message", [
    ({"name": "param_step", "to": [1.0, 2.0, 3.0], "at": 0.5}, "`to` has 3 values"),
    ({"name": "param_step", "to": [1.0, 2.0]}, "needs `at`"),
    ({"name": "param_step", "to": [1.0, 2.0], "at": 2.0}, "must lie in [0, 1]"),
    ({"name": "input_disturbance", "offset": [0.1, 0.2]}, "`offset` has 2 values"),
    ({"name": "measurement_noise", "sigma": -1.0}, "must be >= 0"),
    ({"name": "param_jump"}, "unknown scenario"),
    ({"name": "cold_start", "at": 0.1}, "unknown key `at`"),
])
def test_scenario_fields_are_checked_in_the_one_validation(scenario, message):
    from mako_rs.evaluation import EvalConfig, validate

    with pytest.raises(ConfigError) as e:
        validate(EvalConfig(system="grn", methods=["mako_robust"], scenario=scenario))
    assert message in str(e.value)


BLOCKING = """
import sys, time
import numpy as np
import mako_rs as mk
from mako_rs.evaluation import EvaluationInterrupted

spec = mk.SystemSpec("tank", state_dim=1, input_dim=1, u_low=0.0, u_high=1.0, x_ref=0.5, q=1.0, r=0.01,
                     param_names=["a"])

def step(x, u, theta, rng):
    if theta[0] > 0.5:  # the second setting blocks (60 s) once the first has finished
        print("blocking", flush=True)
        time.sleep(60)
    return x + 0.1 * (u - theta[0] * np.sqrt(np.maximum(x, 0.0)))

class P:
    def step(self, x):
        return np.array([0.5])

system = mk.System(spec, step, lambda theta, rng: np.array([0.3]), settings=[[0.4], [0.6]],
                   cost=lambda x, u: float((x[0] - 0.5) ** 2))
try:
    mk.run_episodes(system, methods=(), policies={"p": lambda theta: P()}, episodes=2, steps=5, progress=False)
except EvaluationInterrupted as e:
    eps = e.partial[0]["results"]["p"]
    print("interrupted", e.done, len(eps[0]), len(eps[1]), flush=True)
    sys.exit(130)
print("not interrupted", flush=True)
"""


def test_ctrl_c_in_a_blocking_python_plant_step_stops_run_episodes_with_the_finished_runs(tmp_path):
    script = tmp_path / "blocking.py"
    script.write_text(BLOCKING)
    p = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, env=ENV)
    try:
        assert p.stdout is not None
        assert p.stdout.readline().strip() == "blocking"
        t0 = time.monotonic()
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=30)
        took = time.monotonic() - t0
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, err
    assert took < 10, took  # the blocking step alone would take 60 s
    # the first setting's run (2 episodes) is kept; the blocked one has none
    assert out.strip().splitlines()[-1] == "interrupted 1 2 0", out
