"""Adaptation that pays off on any plant (issue 16): the tuned law recorded in the model file,
the closed-loop tuner, the guard against harmful updates, and the collapse warning."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import mako_rs as mk
import numpy as np
import pytest
from mako_rs import tuning
from mako_rs._diagnose import CollapseWarning, collapse_reason, warn_collapses
from mako_rs.exceptions import ConfigError
from model_factory import linear_cartpole_model, write_model

# ---------------------------------------------------------------------------------------
# A constructed system with exact Koopman operators: x⁺ = a·x + b·u (scalar), ψ = identity.
# The two training tasks differ in (a, b); their mean is wrong for both, the law can fix it.
# ---------------------------------------------------------------------------------------
TASKS = [(0.95, 0.3), (0.7, 0.9)]
SPEC = mk.SystemSpec("scalar_toy", state_dim=1, input_dim=1, u_low=-1.0, u_high=1.0, x_ref=[1.0], q=[1.0],
                     r=0.01, terminal="soft", param_names=["a", "b"])


def _scalar_model(tmp_path, name="toy.safetensors"):
    A = np.array([[[a]] for a, _ in TASKS])
    B = np.array([[[b]] for _, b in TASKS])
    C = np.ones((2, 1, 1))
    meta = {"task_params": json.dumps([list(t) for t in TASKS]), "spec": SPEC.to_json(), "system": SPEC.name}
    return mk.KoopmanModel.load(write_model(tmp_path / name, SPEC.name, [(np.eye(1), np.zeros(1))], A, B, C,
                                            np.zeros(1), np.ones(1), np.zeros(1), np.ones(1), metadata=meta))


def _step(x, u, theta, rng):
    return np.array([theta[0] * x[0] + theta[1] * np.clip(u[0], -1, 1) + 1e-4 * rng.standard_normal()])


def _reset(theta, rng):
    return rng.uniform(-0.2, 0.2, size=1)


def test_untuned_model_keeps_todays_defaults(tmp_path):
    model = _scalar_model(tmp_path)
    assert tuning.tuning_record(model) is None and tuning.tuned_options(model) == {}
    spec_default = mk.controller_config(SPEC, "robust").to_dict()
    assert mk.Controller(model, SPEC, "robust").config_dict() == spec_default
    # the shipped cartpole and reactor are untuned (docs/results.md): the paper's alpha
    for system in ("cartpole", "reactor_separator"):
        assert tuning.tuning_record(mk.pretrained(system)) is None
        assert mk.Controller(mk.pretrained(system), system, "robust").config_dict()["alpha"] == mk.system_spec(system).alpha


def test_shipped_tuned_files_drive_the_controller_and_strip_back(tmp_path):
    """The shipped GRN carries a closed-loop tuning (adopted in docs/results.md); the controller
    takes its values, and the same file without the record gets the spec's again."""
    system = "grn"
    shipped = mk.pretrained(system)
    rec = tuning.tuning_record(shipped)
    assert rec is not None and rec["method"] == "closed_loop" and rec["eligible"]
    cfg = mk.Controller(shipped, system, "robust").config_dict()
    assert {k: cfg[k] for k in rec["chosen"]} == rec["chosen"]
    copy = tmp_path / f"{system}_mako.safetensors"
    copy.write_bytes(Path(shipped.path).read_bytes())
    tuning.write_tuning(copy, None)
    spec = mk.system_spec(system)
    plain = mk.Controller(mk.KoopmanModel.load(copy), system, "robust").config_dict()
    assert (plain["alpha"], plain["input_weight"], plain["terminal"]) == (spec.alpha, spec.input_weight,
                                                                          spec.terminal)


def test_tuned_values_round_trip_and_are_the_controllers_defaults(tmp_path):
    model = _scalar_model(tmp_path)
    rec = {"version": 1, "method": "closed_loop", "chosen": {"alpha": 1.9, "input_weight": 0.3, "terminal": "soft"},
           "eligible": True, "table": []}
    tuning.write_tuning(model.path, rec)
    again = mk.KoopmanModel.load(model.path)
    assert tuning.tuning_record(again) == rec
    # the tensors are untouched
    for a, b in zip(model.task_operators(), again.task_operators()):
        np.testing.assert_array_equal(a, b)
    assert mk.Controller(again, SPEC, "robust").config_dict()["alpha"] == 1.9
    assert mk.Controller(again, SPEC, "nominal").config_dict()["input_weight"] == 0.3
    # explicit options win; the frozen reference keeps the spec's defaults
    assert mk.Controller(again, SPEC, "robust", alpha=1.2).config_dict()["alpha"] == 1.2
    assert mk.Controller(again, SPEC, "none").config_dict()["alpha"] == SPEC.alpha
    # from bytes (a sweep worker) the same
    assert tuning.tuned_options(mk.KoopmanModel.from_bytes(Path(model.path).read_bytes())) == rec["chosen"]
    tuning.write_tuning(model.path, None)
    assert tuning.tuning_record(mk.KoopmanModel.load(model.path)) is None


def test_bad_tuning_inputs(tmp_path):
    model = _scalar_model(tmp_path)
    with pytest.raises(ConfigError, match="step"):
        tuning.tune_adaptation(model, SPEC)  # a user's plant needs its simulator
    with pytest.raises(ConfigError, match="cannot be tuned"):
        tuning.tune_adaptation(model, SPEC, _step, _reset, candidates=[{"eps_w": 1.0}], law="robust")
    with pytest.raises(ConfigError, match="law"):
        tuning.tune_adaptation(model, SPEC, _step, _reset, law="frozen")
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"\x01")
    with pytest.raises(ConfigError):
        tuning.write_tuning(bad, {"chosen": {}})


def test_tuner_picks_a_step_that_adapts_on_an_exact_system(tmp_path):
    model = _scalar_model(tmp_path)
    cands = [{"alpha": a, "input_weight": 1.0, "terminal": "soft"} for a in (1.999, 1.0)]
    rec = tuning.tune_adaptation(model, SPEC, _step, _reset, candidates=cands, episodes=2, steps=60, law="robust",
                                 progress=False)
    assert rec["chosen"]["alpha"] == 1.0, tuning.format_table(rec)
    assert rec["eligible"] and rec["ratio_gmean"] < 0.9
    # recorded in the file: a new controller of that file adapts with α = 1
    assert mk.Controller(mk.KoopmanModel.load(model.path), SPEC, "robust").config_dict()["alpha"] == 1.0
    assert "chosen" in tuning.format_table(rec)


def test_selection_rule_guards_the_worst_setting():
    rows = [{"candidate": {"alpha": 1.5}, "ratio_max": 1.3, "ratio_gmean": 0.5, "collapsed": 0, "reference_collapsed": 0},
            {"candidate": {"alpha": 1.98}, "ratio_max": 1.0, "ratio_gmean": 0.8, "collapsed": 0, "reference_collapsed": 0},
            {"candidate": {"alpha": 1.9}, "ratio_max": 0.9, "ratio_gmean": 0.7, "collapsed": 1, "reference_collapsed": 0}]
    chosen, ok = tuning._select(rows, 0.02)
    assert ok and chosen["candidate"]["alpha"] == 1.98  # the best mean is worse somewhere; the next collapses
    for r in rows:
        r["ratio_max"] += 1
    chosen, ok = tuning._select(rows, 0.02)
    assert not ok and chosen["candidate"]["alpha"] == 1.9  # none eligible: the least harmful


def test_the_tie_rule_is_the_documented_one_and_printed_with_the_table():
    """Issue 35: alpha 1.5 was chosen where alpha 1.1 scored slightly better, unexplained."""
    row = lambda a, g: {"candidate": {"alpha": a, "input_weight": 1.0}, "ratio_max": 1.0, "ratio_gmean": g,
                        "collapsed": 0, "reference_collapsed": 0}
    rows = [row(1.1, 0.994), row(1.5, 0.997), row(1.9, 1.002)]
    chosen, ok = tuning._select(rows, 0.02)
    assert ok and chosen["candidate"]["alpha"] == 1.5  # 0.997 <= 1.005 x 0.994: tied; the larger alpha
    rows = [row(1.1, 0.90), row(1.5, 0.997)]
    assert tuning._select(rows, 0.02)[0]["candidate"]["alpha"] == 1.1  # not a tie: the better score
    text = tuning.format_table({"table": rows, "chosen": rows[0]["candidate"]})
    assert "within 0.5 %" in text and "largest alpha" in text
    docs = (Path(__file__).resolve().parents[1] / "docs" / "adaptation.md").read_text()
    assert "within\n0.5 % of the best" in docs or "within 0.5 % of the best" in docs


# ---------------------------------------------------------------------------------------
# The collapse warning
# ---------------------------------------------------------------------------------------
def _ep(costs, inputs, **flags):
    return {"costs": np.asarray(costs, float), "inputs": np.asarray(inputs, float).reshape(-1, 1),
            "terminated": flags.get("terminated", False), "diverged": flags.get("diverged", False)}


def test_collapse_reasons():
    lo, hi = [-1.0], [1.0]
    healthy = _ep(np.linspace(1, 0, 100) ** 4, np.r_[np.ones(30), np.zeros(70)])
    assert collapse_reason(healthy, lo, hi, 0.01) is None and collapse_reason(healthy, lo, hi, None) is None
    pinned = _ep(np.ones(100), -np.ones(100))
    assert "lower bound for 100 %" in collapse_reason(pinned, lo, hi, None)
    assert "lower bound" in collapse_reason(pinned, lo, hi, 0.5)
    assert collapse_reason(pinned, lo, hi, 2.0) is None  # pinned, but regulated
    assert "threshold" in collapse_reason(_ep(np.full(50, 5.0), np.zeros(50)), lo, hi, 0.01)
    assert collapse_reason(_ep([1.0], [0.0], diverged=True), lo, hi, None) == "diverged"
    assert collapse_reason(_ep([1.0], [0.0], terminated=True), lo, hi, None) == "terminated early"


def test_collapse_warning_fires_on_a_collapsed_run_and_not_on_a_healthy_one(tmp_path):
    model = mk.KoopmanModel.load(linear_cartpole_model(tmp_path / "lin.safetensors"))
    spec = mk.system_spec("cartpole")
    p = mk.Plant("cartpole")

    def step(x, u, theta, rng):
        return p.step(x, u)

    def wrong_sign(x, u, theta, rng):  # the actuator is wired the wrong way round
        return p.step(x, -u)

    def reset(theta, rng):
        return np.array([0.0, 0.0, 0.05, 0.0])

    def done(x):
        return abs(x[2]) > np.deg2rad(20) or abs(x[0]) > 10

    kw = {"reset": reset, "methods": ("mako_frozen",), "episodes": 2, "steps": 100, "done": done, "regulation_threshold": 0.01,
              "progress": False}
    with warnings.catch_warnings():
        warnings.simplefilter("error", CollapseWarning)
        mk.run_episodes(model, spec, step, [(0.1, 0.5)], **kw)
    with pytest.warns(CollapseWarning, match=r"mako_frozen lost control in 2 of 2 episodes at setting 0 .*terminated"):
        ev = mk.run_episodes(model, spec, wrong_sign, [(0.1, 0.5)], **kw)
    with pytest.warns(CollapseWarning) as rec:
        assert warn_collapses(ev, spec.u_low, spec.u_high, 0.01) == 1
    assert len(rec) == 1 and "\n" not in str(rec[0].message)


def test_shipped_evaluation_is_quiet_when_healthy():
    from mako_rs.evaluation import EvalConfig, evaluate

    with warnings.catch_warnings():
        warnings.simplefilter("error", CollapseWarning)
        ev = evaluate(EvalConfig(system="grn", methods=("mako_robust",), settings=((5.0, 5.0),), episodes=2),
                      progress=False)
    assert all(np.isfinite(e["total_cost"]) for e in ev["results"]["mako_robust"][0])


def test_tuner_prefers_the_small_step_where_large_steps_predict_better_but_control_worse(tmp_path):
    """x1 (controlled, noisy) has exact operators; x2 (not weighted by Q) decays at a rate c the
    task means get wrong. A large step fixes x2's prediction, so it predicts the closed loop's
    own data better, but it also fits x1's noise into x1's operators and controls worse."""
    spec = mk.SystemSpec("two_mode", state_dim=2, input_dim=1, u_low=-1.0, u_high=1.0, x_ref=[0.5, 0.0],
                         q=[1.0, 0.0], r=0.01, terminal="soft", param_names=["c"])
    cs = (0.3, 0.99)
    A = np.array([[[0.9, 0.0], [0.0, c]] for c in cs])
    meta = {"task_params": json.dumps([[c] for c in cs]), "spec": spec.to_json(), "system": spec.name}
    model = mk.KoopmanModel.load(write_model(tmp_path / "m.safetensors", spec.name, [(np.eye(2), np.zeros(2))], A,
                                             np.array([[[0.5], [0.0]]] * 2), np.array([np.eye(2)] * 2),
                                             np.zeros(2), np.ones(2), np.zeros(1), np.ones(1), metadata=meta))

    def step(x, u, theta, rng):
        return np.array([0.9 * x[0] + 0.5 * np.clip(u[0], -1, 1) + 0.02 * rng.standard_normal(), theta[0] * x[1]])

    def reset(theta, rng):
        return np.array([rng.uniform(-0.2, 0.2), rng.uniform(-2, 2)])

    settings = [[c] for c in cs]
    one_step, cost = {}, {}
    for a in (1.0, 1.999):
        ev = mk.run_episodes(model, spec, step, settings, reset=reset, methods=("mako_robust",), episodes=3,
                             steps=150, controller={"alpha": a}, seed=1, progress=False)
        eps = [e for es in ev["results"]["mako_robust"] for e in es]
        one_step[a] = np.mean([np.mean(e["g_err_norm"][1:]) for e in eps])  # a priori, every state (ψ = id)
        cost[a] = np.median([e["total_cost"] for e in eps])
    assert one_step[1.0] < 0.5 * one_step[1.999] and cost[1.0] > 1.3 * cost[1.999], (one_step, cost)
    cands = [{"alpha": a, "input_weight": 1.0, "terminal": "soft"} for a in (1.0, 1.999)]
    rec = tuning.tune_adaptation(model, spec, step, reset, settings=settings, candidates=cands, episodes=3, steps=150, law="robust",
                                 write=False, progress=False)
    assert rec["chosen"]["alpha"] == 1.999, tuning.format_table(rec)


def toy_plant_file(tmp_path):
    """The scalar toy plant as a `--plant` module file."""
    plant = tmp_path / "toy_plant.py"
    plant.write_text(
        "import numpy as np\nimport mako_rs as mk\n"
        f"SPEC = mk.SystemSpec.from_json({SPEC.to_json()!r})\n"
        "def step(x, u, theta, rng):\n"
        "    return np.array([theta[0] * x[0] + theta[1] * np.clip(u[0], -1, 1)])\n"
        "def reset(theta, rng):\n"
        "    return rng.uniform(-0.2, 0.2, size=1)\n")
    return plant


@pytest.mark.slow
def test_mako_tune_command_line(tmp_path, capsys):
    from mako_rs.cli import main

    model = _scalar_model(tmp_path)
    plant = toy_plant_file(tmp_path)
    before = tuning.tuning_record(model)
    args = ["tune", model.path, "--plant", str(plant), "--episodes", "1", "--steps", "40", "--no-progress", "--law", "robust"]
    assert main([*args, "--no-write"]) == 0
    assert "chosen" in capsys.readouterr().out
    assert tuning.tuning_record(mk.KoopmanModel.load(model.path)) == before is None
    table = tmp_path / "table.md"
    assert main([*args, "--table", str(table)]) == 0
    assert tuning.tuning_record(mk.KoopmanModel.load(model.path))["method"] == "closed_loop"
    assert "| alpha |" in table.read_text()
    assert main(["tune", model.path, "--plant", str(tmp_path / "missing.py")]) == 2
    # --clear takes the record out again (and refuses to be mixed with tuning)
    assert main(["tune", model.path, "--clear", "--plant", str(plant)]) == 2
    assert tuning.tuning_record(mk.KoopmanModel.load(model.path))["method"] == "closed_loop"
    capsys.readouterr()
    assert main(["tune", model.path, "--clear"]) == 0
    assert "removed the tuning" in capsys.readouterr().out
    assert tuning.tuning_record(mk.KoopmanModel.load(model.path)) is None
    assert main(["tune", model.path, "--clear"]) == 0
    assert "no tuning was recorded" in capsys.readouterr().out
    # the default --law auto chooses the law and records the choice; --clear removes it too
    assert main([*args[:-2]]) == 0
    out = capsys.readouterr()
    assert "chosen adaptation=" in out.out and "not judged: rls" in out.err
    assert mk.KoopmanModel.load(model.path).metadata["controller_choice"]["version"] == 2
    assert main(["tune", model.path, "--clear"]) == 0
    assert "removed the controller choice" in capsys.readouterr().out
    assert "controller_choice" not in mk.KoopmanModel.load(model.path).metadata
