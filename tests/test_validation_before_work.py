"""Issue 28, item 3 (part): a bad value is refused before any work, in one line naming the
field and the expected form (exit 2 on the command line, nothing written).

- EvalConfig's fields, checked once in EvalConfig itself (so `EvalConfig(...)`,
  `config_from_dict`, a `--config` file, `run_episodes` and a sweep cell all meet the same
  check): `steps = 0` used to run the default 250 steps, `settings = []` wrote a report with
  no episodes, `episodes = "ten"` and `seed = -1` ended in TypeError / OverflowError
  tracebacks.
- A dataset whose `episode_task` (or a `*_task` array) names a task that `task_params` does
  not have is refused when it is read or replayed (a tuning was chosen from task 99 of a
  two-task file).
- A model whose `data_range` metadata has the wrong length is a ModelFormatError naming the
  field, when the file is loaded (it was an IndexError while building a Controller).
- A setting with the wrong number of parameters names the count and the parameters (a
  user's System without names: the length of its training range), in Python and on the
  command line.
- A run too large for memory is refused before work (`mako eval`, `run_episodes`), and a
  sweep's or an evaluation's scenario is checked against the system in the one validation."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace

import mako_rs as mk
import numpy as np
import pytest
from mako_rs.cli import main
from mako_rs.evaluation import EvalConfig, config_from_dict
from mako_rs.exceptions import (
    ConfigError,
    DatasetError,
    InvalidParameterError,
    ModelFormatError,
)
from model_factory import write_model

ROOT = Path(__file__).resolve().parents[1]

# field value -> (error class, words of the one-line message)
BAD_FIELDS = [
    ({"steps": 0}, ConfigError, "steps must be an integer >= 1 (leave it out for the system's episode length), got 0"),
    ({"steps": 2.5}, ConfigError, "steps must be an integer >= 1"),
    ({"settings": []}, ConfigError, "settings must hold at least one setting [[p0, p1, ...], ...]"),
    ({"settings": 5}, ConfigError, "settings must be a list of settings [[p0, p1, ...], ...]"),
    ({"settings": [[3.0, "a"]]}, ConfigError, "settings[0] must be a non-empty list of finite numbers"),
    ({"settings": [[3.0, float("nan")]]}, ConfigError, "settings[0] must be a non-empty list of finite numbers"),
    ({"episodes": "ten"}, ConfigError, "episodes must be an integer >= 1, got 'ten'"),
    ({"episodes": 0}, ConfigError, "episodes must be an integer >= 1, got 0"),
    ({"episodes": True}, ConfigError, "episodes must be an integer >= 1, got True"),
    ({"seed": -1}, InvalidParameterError, "seed must be an integer in [0, 2**64), got -1"),
    ({"seed": "3"}, InvalidParameterError, "seed must be an integer in [0, 2**64), got '3'"),
    ({"threads": 0}, ConfigError, "threads must be an integer >= 1"),
    ({"noise": "no"}, ConfigError, "noise must be true or false, got 'no'"),
    ({"methods": "mako"}, ConfigError, "methods must be a list of method names"),
    ({"models": "m.safetensors"}, ConfigError, "models must be a table"),
]


@pytest.mark.parametrize("change,error,words", BAD_FIELDS,
                         ids=[f"{k}={v!r}" for c, _, _ in BAD_FIELDS for k, v in c.items()])
def test_evalconfig_refuses_a_bad_field_naming_it(change, error, words):
    with pytest.raises(error) as e:
        EvalConfig(system="grn", **change)
    assert words in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(error, match=next(iter(change))):  # the same check from plain data (a sweep cell, a file)
        config_from_dict({"system": "grn", **change})


def test_a_good_config_is_normalized_once():
    cfg = EvalConfig(system="grn", methods=["mako"], settings=[[3, 4]], episodes=np.int64(2), steps=5, seed=np.uint64(7))
    assert cfg.methods == ("mako",) and cfg.settings == ((3.0, 4.0),) and cfg.episodes == 2 and cfg.seed == 7
    assert config_from_dict({"system": "grn", "settings": [[3, 4]]}).settings == ((3.0, 4.0),)
    assert EvalConfig(system="grn").steps is None  # None: the system's own episode length


def test_config_from_dict_names_an_unknown_or_missing_key():
    with pytest.raises(ConfigError, match=r"unknown evaluation option\(s\) \['episodez'\]"):
        config_from_dict({"system": "grn", "episodez": 2})
    with pytest.raises(ConfigError, match="needs its system"):
        config_from_dict({"episodes": 2})


def test_run_episodes_refuses_zero_steps_instead_of_running_the_default():
    for kw, error, words in (({"steps": 0}, ConfigError, "steps must be an integer >= 1"),
                             ({"episodes": "ten"}, ConfigError, "episodes must be"),
                             ({"seed": -1}, InvalidParameterError, "seed must be")):
        with pytest.raises(error, match=words):
            mk.run_episodes("grn", settings=[(3.0, 4.0)], methods=("mako_frozen",), progress=False,
                            **{"episodes": 1, "steps": 5, **kw})


CLI_CASES = [
    ("steps = 0", "steps must be an integer >= 1 (leave it out for the system's episode length), got 0"),
    ("settings = []", "settings must hold at least one setting"),
    ('episodes = "ten"', "episodes must be an integer >= 1, got 'ten'"),
    ("seed = -1", "seed must be an integer in [0, 2**64), got -1"),
    ("settings = 5", "settings must be a list of settings"),
    ('models = "x.safetensors"', "models must be a table"),
]


@pytest.mark.parametrize("line,words", CLI_CASES, ids=[c[0] for c in CLI_CASES])
def test_mako_eval_refuses_a_bad_config_value_in_one_line_before_any_file(tmp_path, capsys, line, words):
    config = tmp_path / "c.toml"
    config.write_text(line + "\n")
    out = tmp_path / "never"
    assert main(["eval", "grn", "--config", str(config), "--out", str(out), "--no-progress", "--no-plots"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"mako: error: --config {config}: {words}" or (err.startswith(f"mako: error: --config {config}: ")
                                                                and words in err), err
    assert "\n" not in err and not out.exists()


def test_a_sweep_cell_with_zero_steps_is_refused_before_any_work(tmp_path):
    from mako_rs.sweep import SweepSpecError
    from mako_rs.sweep import sweep as run_sweep

    out = tmp_path / "never"
    spec = {"name": "s", "eval": {"system": "grn", "methods": ["mako_robust"], "episodes": 1, "steps": 0},
            "grid": {"alpha": [1.5]}}
    with pytest.raises(SweepSpecError, match="steps must be an integer >= 1"):
        run_sweep(spec, out, progress=False)
    assert not out.exists()


# ------------------------------------------------------------------ datasets


@pytest.fixture(scope="module")
def grn_dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "grn2.npz"
    mk.generate_dataset("grn", path, num_tasks=2, train_windows=100, val_windows=20, test_windows=20, progress=False)
    return path


def _with(path, out, **changes):
    with np.load(path, allow_pickle=False) as z:
        d = {k: z[k] for k in z.files}
    for k, f in changes.items():
        d[k] = f(d[k])
    np.savez(out, **d)
    return out


def _set_first(value):
    def change(a):
        a = a.copy()
        a[0] = value
        return a
    return change


@pytest.mark.parametrize("key,value", [("episode_task", 99), ("episode_task", -1), ("test_task", 2)])
def test_a_dataset_naming_a_task_it_does_not_have_is_refused(grn_dataset, tmp_path, key, value):
    bad = _with(grn_dataset, tmp_path / "bad.npz", **{key: _set_first(value)})
    with pytest.raises(DatasetError) as e:
        mk.load_dataset(bad)
    assert str(e.value) == (f"{bad}: {key} holds task {value}, but task_params has 2 row(s) (tasks 0..1; "
                            "docs/dataset_format.md)")
    assert mk.load_dataset(grn_dataset)["task_params"].shape == (2, 2)  # the good file still reads


def test_a_replay_refuses_a_task_index_outside_the_task_count(grn_dataset, tmp_path, capsys):
    from mako_rs import tuning
    from mako_rs._replay import replay_table

    bad = _with(grn_dataset, tmp_path / "bad.npz", episode_task=lambda a: np.full_like(a, 99))
    model = mk.pretrained("grn")
    with pytest.raises(DatasetError, match="episode_task holds task 99"):
        tuning.tune_from_replay(model, bad, write=False, progress=False)
    data = mk.load_dataset(grn_dataset)
    data["episode_task"] = np.full_like(data["episode_task"], 99)  # a dict, not a file: checked as well
    with pytest.raises(DatasetError, match="episode_task holds task 99"):
        replay_table(model, data, [{"alpha": 1.5, "input_weight": 1.0}], progress=False)
    copy = tmp_path / "grn.safetensors"
    copy.write_bytes(mk.pretrained_path("grn").read_bytes())
    assert main(["tune", str(copy), "--replay", str(bad), "--no-write", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert "episode_task holds task 99" in err and "\n" not in err


# ------------------------------------------------------------------ model metadata

SPEC = mk.SystemSpec("ranged", state_dim=1, input_dim=1, u_low=-1.0, u_high=1.0, x_ref=[0.5], q=[1.0], r=0.1)


def _model(tmp_path, data_range):
    return write_model(tmp_path / "r.safetensors", "ranged", [(np.eye(1), np.zeros(1))], np.ones((1, 1, 1)) * 0.9,
                       np.ones((1, 1, 1)) * 0.1, np.ones((1, 1, 1)), np.zeros(1), np.ones(1), np.zeros(1), np.ones(1),
                       metadata={"spec": SPEC.to_json(), "data_range": json.dumps(data_range)})


GOOD = {"x_min": [-1.0], "x_max": [1.0], "u_min": [-1.0], "u_max": [1.0]}


@pytest.mark.parametrize("data_range,words", [
    ({**GOOD, "x_min": [-1.0, 0.0]}, "metadata data_range.x_min must be a list of 1 finite number(s) (n = 1), got [-1.0, 0.0]"),
    ({**GOOD, "u_max": []}, "metadata data_range.u_max must be a list of 1 finite number(s) (m = 1), got []"),
    ({**GOOD, "x_max": ["a"]}, "metadata data_range.x_max must be a list of 1 finite number(s)"),
    ({"x_min": [-1.0], "x_max": [1.0]}, "metadata data_range must be a JSON object {x_min, x_max, u_min, u_max}"),
    ([1, 2], "metadata data_range must be a JSON object"),
])
def test_a_model_with_a_bad_data_range_is_refused_when_loaded(tmp_path, data_range, words):
    path = _model(tmp_path, data_range)
    with pytest.raises(ModelFormatError) as e:
        mk.KoopmanModel.load(path)
    assert str(e.value).startswith(f"{path}: ") and words in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(ModelFormatError, match="data_range"):
        mk.KoopmanModel.from_bytes(path.read_bytes())


def test_the_data_range_check_itself_refuses_a_wrong_length_instead_of_an_index_error():
    from mako_rs._diagnose import data_range_problems

    fake = SimpleNamespace(metadata={"data_range": {**GOOD, "u_min": []}}, n=1, m=1, path="fake.safetensors")
    with pytest.raises(ModelFormatError, match=r"fake.safetensors: metadata data_range.u_min must be a list of 1"):
        data_range_problems(fake, SPEC)
    good = SimpleNamespace(metadata={"data_range": GOOD}, n=1, m=1, path="ok.safetensors")
    assert data_range_problems(good, SPEC) == []


def test_mako_eval_with_a_bad_data_range_model_is_one_line_exit_2(tmp_path, capsys):
    path = _model(tmp_path, {**GOOD, "x_min": [-1.0, 0.0]})
    plant = tmp_path / "ranged_plant.py"
    plant.write_text("import numpy as np\nimport mako_rs as mk\n"
                     f"SPEC = mk.SystemSpec.from_json({SPEC.to_json()!r})\n"
                     "step = lambda x, u, theta, rng: 0.9 * x + 0.1 * u\n"
                     "reset = lambda theta, rng: np.zeros(1)\nSETTINGS = [(1.0,)]\n")
    assert main(["eval", "--plant", str(plant), "--mako-model", str(path), "--methods", "mako_frozen",
                 "--steps", "5", "--out", str(tmp_path / "o"), "--no-progress", "--no-plots"]) == 2
    err = capsys.readouterr().err.strip()
    assert "data_range.x_min must be a list of 1 finite number(s)" in err and "\n" not in err


# ------------------------------------------------------------------ settings of the wrong length


def test_a_setting_with_too_few_parameters_names_the_count():
    with pytest.raises(ConfigError, match=r"grn setting needs 2 parameter\(s\) \(K, b1\), got 1"):
        mk.run_episodes("grn", settings=[(3.0,)], methods=("mako_frozen",), episodes=1, steps=5, progress=False)
    # a user's System without param_names: the count comes from its training range
    spec = mk.SystemSpec("toy", 1, 1, [-1.0], [1.0], [0.0], [1.0], [0.1])
    toy = mk.System(spec, lambda x, u, th, rng: 0.9 * x + 0.1 * u, lambda th, rng: np.ones(1),
                    train_low=[0.5, 0.5], train_high=[1.5, 1.5])
    with pytest.raises(ConfigError, match=r"toy setting needs 2 parameter\(s\) \(the length of its training "
                                          r"range\), got 1: \[1\]"):
        mk.run_episodes(toy, settings=[(1.0,)], methods=(), policies={"zero": lambda th: Zero()}, episodes=1,
                        steps=5, progress=False)


class Zero:
    def step(self, x):
        return np.zeros(1)


ONE = mk.SystemSpec("one_param", state_dim=1, input_dim=1, u_low=-1.0, u_high=1.0, x_ref=[1.0], q=[1.0], r=0.01,
                    terminal="soft", param_names=["a"])


@pytest.mark.slow
def test_the_cli_takes_settings_of_a_one_parameter_plant_and_names_a_wrong_count(tmp_path):
    meta = {"task_params": json.dumps([[0.9]]), "spec": ONE.to_json(), "system": ONE.name}
    model = write_model(tmp_path / "one.safetensors", ONE.name, [(np.eye(1), np.zeros(1))], np.array([[[0.9]]]),
                        np.array([[[0.4]]]), np.ones((1, 1, 1)), np.zeros(1), np.ones(1), np.zeros(1), np.ones(1),
                        metadata=meta)
    (tmp_path / "one_plant.py").write_text(
        "import mako_rs as mk\nimport numpy as np\n"
        "from test_validation_before_work import ONE as SPEC\n"
        "PLANT = mk.System(SPEC, lambda x, u, th, rng: th[0] * x + 0.4 * np.clip(u, -1, 1), "
        "lambda th, rng: np.zeros(1), settings=[(0.9,)])\n")
    base = ["eval", "--plant", f"{tmp_path / 'one_plant.py'}:PLANT", "--mako-model", str(model), "--methods",
            "mako_frozen", "--episodes", "1", "--steps", "5", "--no-plots", "--no-progress"]
    env_cwd = str(Path(__file__).parent)
    r = _cli([*base, "--settings", "0.9;0.8", "--out", str(tmp_path / "a")], cwd=env_cwd)
    assert r.returncode == 0, r.stderr
    r = _cli([*base, "--settings", "0.9,0.4", "--out", str(tmp_path / "b")], cwd=env_cwd)
    assert r.returncode == 2
    assert r.stderr.strip() == ("mako: error: --settings: a one_param setting needs 1 parameter(s) (a), got 2: "
                                "[0.9, 0.4]")
    assert not (tmp_path / "b").exists()


# ------------------------------------------------------------------ too large, or a bad scenario


ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


def _cli(args, cwd=None, timeout=300):
    return subprocess.run([sys.executable, "-m", "mako_rs", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=timeout, check=False, env=ENV)


@pytest.mark.slow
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


@pytest.mark.slow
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


def test_mako_eval_builds_its_config_through_config_from_dict(tmp_path, monkeypatch, capsys):
    """One normalizer (issue 29): the CLI layers its flags onto the file's table and hands the
    whole to config_from_dict, which checks every key and field once."""
    from mako_rs import cli
    from mako_rs._cli_args import build_parser

    config = tmp_path / "c.toml"
    config.write_text('system = "cartpole"\nepisodes = 3\nsettings = [[3, 4]]\nmethods = ["mako"]\n'
                      "[controller]\nalpha = 1.5\n")
    seen = []
    monkeypatch.setattr(cli, "config_from_dict", lambda d: seen.append(dict(d)) or config_from_dict(d))
    args = build_parser().parse_args(["eval", "grn", "--config", str(config), "--episodes", "2", "--solver",
                                      "clarabel", "--methods", "mako_robust,mako_frozen"])
    cfg = cli._eval_config("grn", args)
    assert len(seen) == 1 and seen[0]["system"] == "grn"  # the command line's system wins
    assert cfg == config_from_dict(seen[0])
    assert (cfg.episodes, cfg.settings, cfg.methods) == (2, ((3.0, 4.0),), ("mako_robust", "mako_frozen"))
    assert cfg.controller == {"alpha": 1.5, "solver": "clarabel"}
    # an unknown key of the file: config_from_dict's error, naming the file, exit 2
    config.write_text("episodez = 2\n")
    out = tmp_path / "never"
    capsys.readouterr()
    assert cli.main(["eval", "grn", "--config", str(config), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"mako: error: --config {config}: unknown evaluation option(s) ['episodez']"), err
    assert not out.exists()


def test_plant_options_one_field_with_the_older_top_level_keys_still_read(tmp_path):
    from mako_rs.evaluation import PLANT_OPTIONS, evaluate, load_config_file, validate

    assert PLANT_OPTIONS == {"masscart": 1.4, "theta_threshold_deg": 20.0}  # mk.Plant's keyword options
    cfg = config_from_dict({"system": "cartpole", "masscart": 1.0})  # the older key
    assert cfg.plant_options == {"masscart": 1.0} and cfg.plant_kwargs() == {"masscart": 1.0, "theta_threshold_deg": 20.0}
    assert config_from_dict({"system": "cartpole", "masscart": 1.0, "plant_options": {"masscart": 1.0}}) == cfg
    with pytest.raises(ConfigError, match="masscart is given twice"):
        config_from_dict({"system": "cartpole", "masscart": 1.0, "plant_options": {"masscart": 2.0}})
    with pytest.raises(ConfigError, match=r"plant_options: unknown option\(s\) \['masspole'\]"):
        EvalConfig(system="cartpole", plant_options={"masspole": 0.1})
    with pytest.raises(ConfigError, match="plant_options.masscart must be a finite number"):
        EvalConfig(system="cartpole", plant_options={"masscart": "heavy"})
    with pytest.raises(ConfigError, match="plant_options must be a table"):
        EvalConfig(system="cartpole", plant_options=1.0)
    toy = mk.System(mk.system_spec("grn"), lambda x, u, th, rng: x, lambda th, rng: np.ones(6), settings=[[5.0, 5.0]])
    with pytest.raises(ConfigError, match="user's System"):
        validate(EvalConfig(system=toy, plant_options={"masscart": 1.0}))
    # a config.json recorded before plant_options (top-level masscart, theta_threshold_deg)
    # still loads: the committed study's, rewritten in the older form
    older = json.loads((ROOT / "docs/results/cartpole/config.json").read_text())
    del older["config"]["plant_options"]
    older["config"].update(masscart=1.4, theta_threshold_deg=20.0)
    (tmp_path / "older.json").write_text(json.dumps(older))
    rec = config_from_dict(load_config_file(tmp_path / "older.json"))
    assert rec.plant_options == {"masscart": 1.4, "theta_threshold_deg": 20.0}
    # the option reaches the plant; the older key and the new field give the same episodes
    run = {"system": "cartpole", "methods": ["mako_frozen"], "settings": [[0.15, 0.75]], "episodes": 1, "steps": 40}
    costs = lambda c: [e["total_cost"] for e in evaluate(config_from_dict(c), progress=False)["results"]["mako_frozen"][0]]
    light = costs({**run, "plant_options": {"masscart": 1.0}})
    assert costs({**run, "masscart": 1.0}) == light != costs(run)
