"""Scenarios (issue 19, the engine part): the plant sees the scheduled Θ and the records say
so, measurement noise reaches only the policy, a cold start resets the operators, input
offsets reach the plant, and scenario configs round-trip through config.json."""

from __future__ import annotations

import json

import mako_rs as mk
import numpy as np
import pytest
from mako_rs.evaluation import EvalConfig, evaluate, load_config_file
from mako_rs.exceptions import ConfigError
from mako_rs.report import write_results
from test_runner import SPEC, TOY, reset, toy_model


class Recorder:
    """A Python plant that records what it is given."""

    def __init__(self):
        self.thetas, self.xs, self.us = [], [], []

    def step(self, x, u, theta, rng):
        self.thetas.append(np.array(theta))
        self.xs.append(np.array(x))
        self.us.append(np.array(u))
        return np.array([0.9 * x[0] + 0.4 * np.clip(u[0], -1, 1)])


def recording_system(rec):
    return mk.System(SPEC, rec.step, reset, cost=lambda x, u: float((x[0] - 1.0) ** 2), settings=[(0.9, 0.4)])


def run(tmp_path, scenario, methods=("mako_frozen",), system=None, policies=None, episodes=1, steps=20):
    model = toy_model(tmp_path)
    cfg = EvalConfig(system=system or TOY, methods=tuple(methods) + tuple(policies or {}), episodes=episodes,
                     steps=steps, models={"mako": str(model)}, scenario=scenario)
    return evaluate(cfg, progress=False, policies=policies)


def test_the_plant_sees_the_scheduled_parameters_and_the_records_say_so(tmp_path):
    rec = Recorder()
    ev = run(tmp_path, [{"name": "param_step", "to": [0.5, 0.8], "at": 0.5}], system=recording_system(rec))
    ep = ev["results"]["mako_frozen"][0][0]
    seen = np.array(rec.thetas)
    np.testing.assert_array_equal(seen, ep["params"])
    np.testing.assert_array_equal(seen[:10], [[0.9, 0.4]] * 10)
    np.testing.assert_array_equal(seen[10:], [[0.5, 0.8]] * 10)
    rec2 = Recorder()
    drift = run(tmp_path, {"name": "param_drift", "to": [0.5, 0.4]}, system=recording_system(rec2))
    th = drift["results"]["mako_frozen"][0][0]["params"][:, 0]
    np.testing.assert_allclose(th, 0.9 + (0.5 - 0.9) * np.arange(20) / 20)
    plain = run(tmp_path, None)["results"]["mako_frozen"][0][0]["params"]
    np.testing.assert_array_equal(plain, [[0.9, 0.4]] * 20)


def test_measurement_noise_reaches_only_the_policy(tmp_path):
    seen = []

    class Probe:
        def step(self, x):
            seen.append(np.array(x))
            return np.array([0.0])

    rec = Recorder()
    ev = run(tmp_path, {"name": "measurement_noise", "sigma": 0.1}, methods=(), system=recording_system(rec),
             policies={"probe": lambda th: Probe()})
    ep = ev["results"]["probe"][0][0]
    true_x = ep["states"][:-1, 0]
    np.testing.assert_array_equal(np.array(rec.xs)[:, 0], true_x)  # the plant got the true state
    np.testing.assert_allclose(ep["costs"], (ep["states"][1:, 0] - 1.0) ** 2)  # the cost too
    noise = np.array(seen)[:, 0] - true_x
    assert np.all(noise != 0.0) and 0.03 < noise.std() < 0.3  # σ = 0.1 × x_std (1)
    # the same draws for every method: a second run sees the same noise
    seen.clear()
    run(tmp_path, {"name": "measurement_noise", "sigma": 0.1}, methods=(), system=recording_system(Recorder()),
        policies={"probe": lambda th: Probe()})
    np.testing.assert_array_equal(np.array(seen)[:, 0] - true_x, noise)


def test_a_cold_start_resets_the_operators(tmp_path):
    x0s = np.zeros((2, 1))
    model = mk.KoopmanModel.load(toy_model(tmp_path))
    # noise-free, and every episode starts from the same held input (u_ref): with the mean
    # operators again, the second episode repeats the first
    spec = mk.SystemSpec(**{**SPEC.to_dict(), "u_ref": [0.0]})
    quiet = mk.System(spec, lambda x, u, th, rng: np.array([th[0] * x[0] + th[1] * np.clip(u[0], -1, 1)]), reset)

    def first_inputs(scenario):
        cfg = EvalConfig(system=quiet, methods=("mako",), settings=((0.75, 0.8),), episodes=2, steps=15,
                         models={"mako": model.path}, scenario=scenario)
        eps = evaluate(cfg, progress=False, x0s=x0s)["results"]["mako"][0]
        return eps[0]["inputs"], eps[1]["inputs"]

    a0, a1 = first_inputs({"name": "cold_start"})
    np.testing.assert_array_equal(a0, a1)  # the second episode starts from the means again
    b0, b1 = first_inputs(None)
    np.testing.assert_array_equal(a0, b0)
    assert not np.array_equal(b0, b1)  # carried-over operators change the second episode


def test_an_input_disturbance_reaches_the_plant(tmp_path):
    rec = Recorder()

    class Zero:
        def step(self, x):
            return np.array([0.0])

    ev = run(tmp_path, {"name": "input_disturbance", "offset": [0.25], "at": 0.5}, methods=(),
             system=recording_system(rec), policies={"zero": lambda th: Zero()})
    us = np.array(rec.us)[:, 0]
    np.testing.assert_array_equal(us, [0.0] * 10 + [0.25] * 10)
    np.testing.assert_array_equal(ev["results"]["zero"][0][0]["inputs"][:, 0], us)  # records: the applied input


def test_scenario_configs_round_trip_and_bad_ones_are_refused(tmp_path):
    scen = [{"name": "param_step", "to": [0.5, 0.8], "at": 0.25}, {"name": "cold_start"}]
    ev = run(tmp_path, scen)
    out = tmp_path / "res"
    write_results(ev, out, plots=False)
    cfg = load_config_file(out / "config.json")
    assert cfg["scenario"] == scen
    assert json.loads(json.dumps(cfg["scenario"])) == scen
    for bad, match in [({"name": "param_jump"}, "unknown scenario"), ({"name": "param_step", "to": [1.0], "at": 0.5},
                                                                      "2 parameters"),
                       ({"name": "measurement_noise"}, "sigma"), ({"name": "cold_start", "x": 1}, "unknown key")]:
        with pytest.raises(ConfigError, match=match):
            run(tmp_path, bad)


def test_time_to_reregulate_after_a_parameter_step():
    from mako_rs.evaluation import reregulation_steps

    ep = {"costs": np.r_[np.full(10, 0.001), [1.0, 0.5, 0.2, 0.005, 0.02], np.full(5, 0.001)], "terminated": False,
          "diverged": False}
    assert reregulation_steps(ep, 0.5, 0.01) == 5.0  # steps 10..14 above at least once, settled from 15
    assert np.isnan(reregulation_steps({**ep, "costs": np.full(20, 1.0)}, 0.5, 0.01))
    assert reregulation_steps({**ep, "costs": np.full(20, 0.001)}, 0.5, 0.01) == 0.0


def test_summary_reports_reregulation_under_a_step(tmp_path):
    from mako_rs.evaluation import summarize

    ev = run(tmp_path, {"name": "param_step", "to": [0.75, 0.8], "at": 0.5}, steps=60)
    row = summarize(ev)[0]
    assert "reregulate_steps" in row
    assert summarize(run(tmp_path, None))[0]["reregulate_steps"] is None


SCENARIO_TARGETS = {"cartpole": [0.15, 0.75], "grn": [7.0, 7.0], "reactor_separator": [400.0, 400.0]}


def every_scenario(system: str) -> list[dict]:
    to = SCENARIO_TARGETS[system]
    return [{"name": "param_step", "to": to, "at": 0.5}, {"name": "param_drift", "to": to},
            {"name": "measurement_noise", "sigma": 0.01}, {"name": "cold_start"},
            {"name": "input_disturbance", "offset": [0.0] * mk.system(system).m, "at": 0.5}]


@pytest.mark.parametrize("system", list(SCENARIO_TARGETS))
def test_every_scenario_runs_on_every_system_from_a_config_file(system, tmp_path):
    from mako_rs.cli import main

    for i, scen in enumerate(every_scenario(system)):
        body = "\n".join(f"{k} = {json.dumps(v)}" for k, v in scen.items())
        cfg = tmp_path / f"s{i}.toml"
        cfg.write_text(f'methods = ["mako_robust"]\nepisodes = 1\nsteps = 12\nsettings = [{json.dumps(to_setting(system))}]\n'
                       f"\n[scenario]\n{body}\n")
        out = tmp_path / f"out{i}"
        assert main(["eval", system, "--config", str(cfg), "--out", str(out), "--no-plots", "--no-progress"]) == 0
        recorded = json.loads((out / "config.json").read_text())["config"]["scenario"]
        assert recorded == scen


def to_setting(system: str) -> list[float]:
    return [float(v) for v in mk.system(system).settings[0]]


def test_every_scenario_runs_on_every_system_from_a_sweep(tmp_path):
    lines = ['name = "scenarios"', "[eval]", 'methods = ["mako_robust"]', "episodes = 1", "steps = 12", "[grid]",
             f"system = {json.dumps(list(SCENARIO_TARGETS))}",
             # the dimensions per system below replace these for every system
             f"setting = [{json.dumps(to_setting('cartpole'))}]",
             f"scenario = {json.dumps(every_scenario('cartpole'))}".replace('": ', '" = ').replace("{", "{ ")]
    for system in SCENARIO_TARGETS:
        lines += [f"[grid.{system}]", f"setting = [{json.dumps(to_setting(system))}]",
                  f"scenario = {json.dumps(every_scenario(system))}".replace('": ', '" = ').replace("{", "{ ")]
    spec = tmp_path / "scenarios.toml"
    spec.write_text("\n".join(lines) + "\n")
    import tomllib

    parsed = tomllib.loads(spec.read_text())
    assert len(parsed["grid"]["grn"]["scenario"]) == 5
    res = mk.sweep(spec, out=tmp_path / "sweep", workers=2, progress=False, plots=False)
    assert res["failed"] == {} and res["ran"] == 15
