"""Issue 20, a newcomer's first hour: the Python API as careful as the command line (paths
as str or Path, no silent overwrite, plain warnings, the parameter count named), reports
that explain themselves, and command-line usage errors on one line."""

from __future__ import annotations

import re
import subprocess
import sys
import warnings
from pathlib import Path

import mako_rs as mk
import numpy as np
import pytest
from mako_rs.evaluation import OutOfTrainingRangeWarning
from mako_rs.exceptions import ConfigError, MakoError
from mako_rs.report import write_results


@pytest.fixture(scope="module")
def small_ev():
    """A quick shipped evaluation: grn, one method, one setting, one short episode."""
    return mk.run_episodes("grn", settings=[(3.0, 4.0)], methods=("mako_frozen",), episodes=1, steps=5,
                           progress=False)


def cli(args, cwd=None):
    return subprocess.run([sys.executable, "-m", "mako_rs", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=300, check=False)


# ------------------------------------------------------------------ 1. the Python API


def test_write_results_takes_a_str_and_refuses_to_overwrite_without_force(small_ev, tmp_path):
    out = str(tmp_path / "results" / "x")
    report = write_results(small_ev, out, plots=False)
    assert report.is_file() and report.parent == tmp_path / "results" / "x"
    before = report.read_text()
    with pytest.raises(MakoError, match=r"already holds results.*force=True") as e:
        write_results(small_ev, out, plots=False)
    assert "\n" not in str(e.value)
    report.write_text("edited")
    again = write_results(small_ev, tmp_path / "results" / "x", plots=False, force=True).read_text()
    no_id = lambda text: [ln for ln in text.splitlines() if not ln.startswith("Run id")]  # one per run
    assert no_id(again) == no_id(before) and again != before


def test_figures_take_a_str_folder(small_ev, tmp_path):
    pytest.importorskip("matplotlib")
    from mako_rs import plotting
    from mako_rs.evaluation import summarize

    figs = plotting.all_figures(small_ev, summarize(small_ev), str(tmp_path))
    assert figs and all((tmp_path / f).stat().st_size > 0 for _, f in figs)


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


def test_the_out_of_range_warning_uses_plain_numbers():
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        mk.run_episodes("grn", settings=[(np.float64(10.0), 0.01)], methods=("mako_frozen",), episodes=1, steps=5,
                        progress=False)
    msgs = [str(x.message) for x in w if issubclass(x.category, OutOfTrainingRangeWarning)]
    assert msgs == ["grn setting K=10, b1=0.01 lies outside the training range K in [2, 8], b1 in [3, 7]"]


def test_the_cli_prints_a_warning_as_one_plain_line(tmp_path):
    r = cli(["eval", "grn", "--settings", "10,0.01", "--methods", "mako_frozen", "--episodes", "1", "--steps", "5",
             "--no-plots", "--no-progress", "--out", str(tmp_path / "o")])
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if "training range" in ln]
    want = "mako: warning: grn setting K=10, b1=0.01 lies outside the training range K in [2, 8], b1 in [3, 7]"
    assert lines == [want], r.stderr
    assert "np.float64" not in r.stderr and "validate(" not in r.stderr


# ------------------------------------------------------------------ 3. the command line


@pytest.mark.parametrize("args", [["eval", "grn", "--episode", "1"], ["tune", "m.safetensors", "--epis", "1"],
                                  ["sweep", "s.toml", "--work", "2"], ["dataset", "grn", "--out", "x.npz", "--ou", "y"]])
def test_abbreviated_options_are_refused(args, tmp_path):
    """Each would otherwise be taken as --episodes, --episodes, --workers, --out."""
    for f in ("m.safetensors", "s.toml"):
        (tmp_path / f).write_text("")
    r = cli(args, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert f"mako {args[0]}: error: unrecognized arguments: {' '.join(args[-2:])}" in r.stderr, r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.safetensors", "s.toml"]  # nothing ran


@pytest.mark.parametrize("args", [["eval", "grn", "--settings", "abc"], ["eval", "grn", "--episodes", "0"],
                                  ["nosuch"], [], ["simulate", "grn", "--steps", "x"]])
def test_a_usage_error_is_one_line_and_a_pointer_to_help(args, tmp_path):
    r = cli(args, cwd=tmp_path)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 2 and ": error: " in lines[0] and "usage:" not in r.stderr, r.stderr
    prog = "mako" if len(args) < 2 else f"mako {args[0]}"
    assert lines[1] == f"(see '{prog} --help')"


# ------------------------------------------------------------------ 2. reports that explain themselves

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


def test_means_are_over_finite_episodes_and_no_numpy_warning_reaches_the_terminal(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    from mako_rs.cli import _print_summary
    from mako_rs.evaluation import method_summary, summarize

    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        ev = tank_ev()
        ev["results"]["p"][0][2]["total_cost"] = float("inf")  # a cost that overflowed, states finite
        rows = summarize(ev)
        report = write_results(ev, tmp_path / "r").read_text()
        _print_summary(ev)
    ok, bad = rows
    finite = ev["results"]["p"][0][0]["total_cost"]
    assert ok["diverged"] == 2 and ok["cost_mean"] == finite and ok["cost_std"] == 0.0
    assert bad["diverged"] == 3 and np.isnan(bad["cost_mean"])
    assert method_summary(ev, "p")["mean_cost"] == finite and method_summary(ev, "p")["diverged"] == 5
    out = capsys.readouterr().out
    assert not re.search(r"\b(inf|nan)\b", out) and "(diverged 5)" in out
    assert not re.search(r"\b(inf|nan)\b", report)
    assert "(diverged 2)" in report and "(diverged 3)" in report
    assert "on 1 thread." in report


def test_input_and_state_names_of_the_spec_in_report_and_figure(tmp_path, monkeypatch):
    pytest.importorskip("matplotlib")
    from mako_rs import plotting

    ev = tank_ev()
    report = write_results(ev, tmp_path / "r", plots=False).read_text()
    assert "States: `h`; inputs: `V`; parameters: `a`." in report
    figs = []
    monkeypatch.setattr(plotting, "_save", lambda plt, fig, path: figs.append(fig))
    plotting.inputs(ev, tmp_path / "inputs.png", setting=0)
    assert [ax.get_ylabel() for ax in figs[0].axes] == ["V"]
    # a shipped system: its spec's names
    figs.clear()
    plotting.inputs(shipped_default_ev(), tmp_path / "inputs2.png")
    assert [ax.get_ylabel() for ax in figs[0].axes] == list(mk.system_spec("grn").input_names)


_SHIPPED: dict = {}


def shipped_default_ev():
    if not _SHIPPED:
        _SHIPPED["ev"] = mk.run_episodes("grn", methods=("mako_frozen",), episodes=1, steps=5, progress=False)
    return _SHIPPED["ev"]


def test_the_nominal_row_is_labelled_and_a_legend_defines_every_column(tmp_path):
    ev = shipped_default_ev()
    text = write_results(ev, tmp_path / "r", plots=False).read_text()
    nominal = ", ".join(f"{n}={v:g}" for n, v in zip(ev["param_names"], mk.system_info("grn").nominal_params))
    rows = [ln for ln in text.splitlines() if ln.startswith("| K=")]
    assert len(rows) == 3 * len(ev["settings"])  # three tables, one row per setting
    assert [r for r in rows if "(nominal)" in r] == [r for r in rows if r.startswith(f"| {nominal} (nominal) |")]
    assert len([r for r in rows if "(nominal)" in r]) == 3
    legend = text[text.index("### Columns"):text.index("## Models")]
    for term in ("setting", "(nominal)", "cumulative cost", "diverged", "term.", "tail stage cost", "regulated",
                 "collapsed", "hard / soft / fallback steps", "Clarabel fallbacks", "guard fallbacks", "step time"):
        assert f"**{term}**" in legend, term
    # a user's settings are not labelled nominal
    text2 = write_results(tank_ev(), tmp_path / "u", plots=False).read_text()
    assert "(nominal)" not in text2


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


ONE = mk.SystemSpec("one_param", state_dim=1, input_dim=1, u_low=-1.0, u_high=1.0, x_ref=[1.0], q=[1.0], r=0.01,
                    terminal="soft", param_names=["a"])


def test_the_cli_takes_settings_of_a_one_parameter_plant_and_names_a_wrong_count(tmp_path):
    import json

    from model_factory import write_model

    meta = {"task_params": json.dumps([[0.9]]), "spec": ONE.to_json(), "system": ONE.name}
    model = write_model(tmp_path / "one.safetensors", ONE.name, [(np.eye(1), np.zeros(1))], np.array([[[0.9]]]),
                        np.array([[[0.4]]]), np.ones((1, 1, 1)), np.zeros(1), np.ones(1), np.zeros(1), np.ones(1),
                        metadata=meta)
    (tmp_path / "one_plant.py").write_text(
        "import mako_rs as mk\nimport numpy as np\n"
        "from test_newcomer import ONE as SPEC\n"
        "PLANT = mk.System(SPEC, lambda x, u, th, rng: th[0] * x + 0.4 * np.clip(u, -1, 1), "
        "lambda th, rng: np.zeros(1), settings=[(0.9,)])\n")
    base = ["eval", "--plant", f"{tmp_path / 'one_plant.py'}:PLANT", "--mako-model", str(model), "--methods",
            "mako_frozen", "--episodes", "1", "--steps", "5", "--no-plots", "--no-progress"]
    env_cwd = str(Path(__file__).parent)
    r = cli([*base, "--settings", "0.9;0.8", "--out", str(tmp_path / "a")], cwd=env_cwd)
    assert r.returncode == 0, r.stderr
    r = cli([*base, "--settings", "0.9,0.4", "--out", str(tmp_path / "b")], cwd=env_cwd)
    assert r.returncode == 2
    assert r.stderr.strip() == ("mako: error: --settings: a one_param setting needs 1 parameter(s) (a), got 2: "
                                "[0.9, 0.4]")
    assert not (tmp_path / "b").exists()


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


def test_sweep_tables_are_over_the_episodes_that_ended_finite():
    from mako_rs.sweep.report import cell_rows, marginals

    def row(cost, diverged=False):
        return {"cell": "c", "system": "grn", "method": "mako", "alpha": 0.1, "total_cost": cost, "final_cost": 1.0,
                "diverged": diverged, "collapsed": diverged, "regulated": not diverged}

    rows = [row(1.0), row(3.0), row(float("inf")), row(0.5, diverged=True)]
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        (c,) = cell_rows(rows)
        ((_, m),) = marginals(rows, "alpha")[("grn", "mako")]
    assert (c["median_cost"], c["mean_cost"], c["diverged"], c["episodes"]) == (2.0, 2.0, 2, 4)
    assert m["median"] == 2.0 and m["episodes"] == 4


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


def test_mako_demo_runs(tmp_path):
    """The README's first command runs `mako demo` (the main job on the shipped models)."""
    r = subprocess.run([sys.executable, "-m", "mako_rs", "demo", "--episodes", "1", "--steps", "5", "--out",
                        str(tmp_path / "demo"), "--no-plots", "--no-progress"], capture_output=True, text=True,
                       timeout=300, check=False)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "demo" / "report.md").is_file()


def test_submodules_are_attributes_of_the_package():
    # the README's mako_rs.report.write_results / mako_rs.evaluation.summarize after a plain
    # `import mako_rs as mk` (a fresh interpreter: nothing imported them before)
    import subprocess
    import sys

    code = ("import mako_rs as mk, sys; assert 'mako_rs.report' not in sys.modules; "
            "print(mk.report.write_results.__name__, mk.evaluation.summarize.__name__)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["write_results", "summarize"]
    with pytest.raises(AttributeError, match="no attribute 'reprot'"):
        import mako_rs as mk

        mk.reprot  # noqa: B018
