"""The recommended controller (``adaptation="auto"``, method ``mako_auto``): the law chosen per
model file in closed loop, the documented default without a choice, and the carry-over
checkpoint that keeps one unrecoverable episode from poisoning the next."""

from __future__ import annotations

import json
from pathlib import Path

import mako_rs as mk
import numpy as np
import pytest
from mako_rs import tuning
from mako_rs.evaluation import METHODS, RECOMMENDED
from mako_rs.exceptions import ConfigError
from mako_rs.tuning import write_choice
from model_factory import write_model

DT, G = 0.05, 10.0
PEND = mk.SystemSpec("pendulum", 2, 1, u_low=-2.0, u_high=2.0, x_ref=[0.0, 0.0], q=[1.0, 0.1], r=0.01)


def pendulum(x, u, m=1.25, length=1.25):
    """Gymnasium's Pendulum-v1 step (θ = 0 upright, torque bound 2, θ̇ clipped to ±8)."""
    th, thd = x
    thd = np.clip(thd + (3 * G / (2 * length) * np.sin(th) + 3.0 / (m * length**2) * float(np.clip(u[0], -2, 2))) * DT,
                  -8, 8)
    return np.array([th + thd * DT, thd])


def pendulum_model(path: Path) -> mk.KoopmanModel:
    """The nominal (m = l = 1) pendulum linearized at upright, ψ = identity, fitted on
    |θ| ≤ 0.6 (its ``data_range``)."""
    f0, eps = pendulum(np.zeros(2), [0.0], 1.0, 1.0), 1e-6
    A = np.column_stack([(pendulum(eps * np.eye(2)[i], [0.0], 1.0, 1.0) - f0) / eps for i in range(2)])
    B = ((pendulum(np.zeros(2), [eps], 1.0, 1.0) - f0) / eps)[:, None]
    sx = np.array([0.3, 1.0])
    An, Bn = np.diag(1 / sx) @ A @ np.diag(sx), np.diag(1 / sx) @ B
    rng = {"x_min": [-0.6, -2.0], "x_max": [0.6, 2.0], "u_min": [-2.0], "u_max": [2.0]}
    write_model(path, "pendulum", [(np.eye(2), np.zeros(2))], An[None], Bn[None], np.eye(2)[None], np.zeros(2), sx,
                np.zeros(1), np.ones(1), metadata={"data_range": json.dumps(rng), "spec": PEND.to_json()})
    return mk.KoopmanModel.load(path)


def _episode(ctrl: mk.Controller, x0, steps: int = 200) -> np.ndarray:
    ctrl.reset()
    x = np.asarray(x0, dtype=float)
    for _ in range(steps):
        x = pendulum(x, ctrl.step(x))
    return x


def test_a_fall_does_not_make_the_next_feasible_start_fall(tmp_path):
    """The poisoning sequence: a feasible start, one the torque bound cannot recover (the
    pendulum falls), the same feasible start again. Carried over as the paper's evaluation
    does, what the law learnt while falling makes the third episode fall too; the recommended
    controller (the same law and options, recorded as the file's choice, with the checkpoint)
    balances it, as a fresh controller does."""
    model = pendulum_model(tmp_path / "pendulum_mako.safetensors")
    tuned = {"adaptation": "robust", "alpha": 1.9, "input_weight": 0.3, "checkpoint": True}
    write_choice(model.path, {"version": 2, "chosen": tuned})
    model = mk.KoopmanModel.load(model.path)
    easy, hard = [0.25, 0.3], [3.0, 0.0]
    assert abs(_episode(mk.Controller(model), easy)[0]) < 1e-3  # a fresh controller balances it

    plain = mk.Controller(model, adaptation="robust", alpha=1.9, input_weight=0.3)  # carry-over, no checkpoint
    assert plain.config_dict()["checkpoint"] is False
    assert abs(_episode(plain, easy)[0]) < 1e-3
    assert abs(_episode(plain, hard)[0]) > 1.0  # the fall
    assert abs(_episode(plain, easy)[0]) > 0.1, "the poisoning no longer reproduces: the test shows nothing"

    ctrl = mk.Controller(model)  # the file's choice
    cfg = ctrl.config_dict()
    assert (cfg["adaptation"], cfg["alpha"], cfg["checkpoint"]) == ("robust", 1.9, True)
    assert (cfg["region_low"], cfg["region_high"]) == ([-0.6, -2.0], [0.6, 2.0])  # from data_range
    assert abs(_episode(ctrl, easy)[0]) < 1e-3
    assert abs(_episode(ctrl, hard)[0]) > 1.0
    assert abs(_episode(ctrl, easy)[0]) < 1e-3, "the fall poisoned the next episode"
    assert ctrl.checkpoint_restores >= 1


def test_auto_uses_the_files_choice_else_the_documented_default(tmp_path):
    assert RECOMMENDED in METHODS and METHODS[RECOMMENDED] == ("mako", "auto")
    model = pendulum_model(tmp_path / "p.safetensors")
    # no choice recorded, no lifted model: the robust law with the checkpoint
    assert mk.default_choice(model) == {"adaptation": "robust", "checkpoint": True}
    cfg = mk.Controller(model).config_dict()
    assert (cfg["adaptation"], cfg["checkpoint"]) == ("robust", True)
    # the shipped files carry a lifted model: without a recorded choice, rls
    grn = mk.pretrained("grn")
    assert mk.default_choice(grn) == {"adaptation": "rls", "checkpoint": True}
    # an explicit law wins and takes no choice's options; explicit options win over the choice
    write_choice(model.path, {"version": 2, "chosen": {"adaptation": "none"}})
    model = mk.KoopmanModel.load(model.path)
    assert mk.Controller(model).config_dict()["adaptation"] == "none"
    assert mk.Controller(model, adaptation="robust").config_dict()["checkpoint"] is False
    write_choice(model.path, {"version": 2, "chosen": {"adaptation": "robust", "alpha": 1.1, "checkpoint": True}})
    model = mk.KoopmanModel.load(model.path)
    assert mk.Controller(model, alpha=1.3).config_dict()["alpha"] == 1.3
    # a harness run of the recommended method records the law it resolved to
    assert mk.controller_config(PEND, "auto", model).to_dict()["adaptation"] == "robust"
    with pytest.raises(ConfigError, match="per model"):
        mk.controller_config(PEND, "auto")
    # a record the engine cannot read is one clear error
    write_choice(model.path, {"version": 2, "chosen": {"adaptation": "lms"}})
    with pytest.raises(ConfigError, match="controller_choice"):
        mk.Controller(mk.KoopmanModel.load(model.path))


def _step(x, u, theta, rng):
    return np.array([theta[0] * x[0] + theta[1] * np.clip(u[0], -1, 1) + 1e-4 * rng.standard_normal()])


def _reset(theta, rng):
    return rng.uniform(-0.5, 0.5, size=1)


def test_the_tuner_chooses_the_law_reproducibly_and_records_it(tmp_path):
    """tune_adaptation(law="auto") scores none / robust / rls against frozen under the three
    scenarios; the choice is in the file, the same seed gives the same choice, and a
    candidate without its law is refused."""
    spec = mk.SystemSpec("scalar", 1, 1, u_low=-1.0, u_high=1.0, x_ref=[0.3], q=[1.0], r=0.01)
    # the model's B is half the plant's: adapting helps
    path = write_model(tmp_path / "s.safetensors", "scalar", [(np.eye(1), np.zeros(1))], np.array([[[0.9]]]),
                       np.array([[[0.25]]]), np.array([[[1.0]]]), [0.0], [1.0], [0.0], [1.0],
                       metadata={"spec": spec.to_json(), "task_params": json.dumps([[0.9, 0.5], [0.9, 0.5]])})
    model = mk.KoopmanModel.load(path)
    kw = dict(settings=[[0.9, 0.5]], episodes=2, steps=40, progress=False)
    rec = mk.tune_adaptation(model, spec, _step, _reset, **kw)
    assert rec["version"] == 2 and rec["scenarios"] == ["clean", "measurement_noise", "param_step"]
    laws = [r["candidate"]["adaptation"] for r in rec["table"]]
    assert laws[0] == "none" and "robust" in laws and "rls" not in laws  # no lifted model
    assert any("rls" in w for w in rec["not_judged"])
    assert rec["table"][0]["score"] == 1.0 and rec["table"][0]["eligible"]
    assert rec["chosen"]["adaptation"] == "robust", tuning.format_choice_table(rec)
    again = mk.KoopmanModel.load(path)
    assert mk.Controller(again).config_dict()["adaptation"] == rec["chosen"]["adaptation"]
    rec2 = mk.tune_adaptation(again, spec, _step, _reset, write=False, **kw)
    assert rec2["chosen"] == rec["chosen"] and [r["score"] for r in rec2["table"]] == [r["score"] for r in rec["table"]]
    with pytest.raises(ConfigError, match="its 'adaptation'"):
        mk.tune_adaptation(again, spec, _step, _reset, candidates=[{"alpha": 1.5}], **kw)
    with pytest.raises(ConfigError, match="unknown scenario"):
        mk.tune_adaptation(again, spec, _step, _reset, scenarios=["storm"], **kw)


def test_a_users_plant_with_a_cost_gets_plant_objective_candidates():
    """Issue 35: the MPC's objective was never the plant's own; the tuner now also scores
    none and rls with the plant's stage cost as the MPC's state weights."""
    from mako_rs._choice import choice_candidates, plant_objective

    model = mk.pretrained("cartpole")
    spec = mk.system_spec("cartpole")
    sx = np.asarray(model.x_std)
    w = np.array([2.0, 0.0, 1.0, 0.5])
    system = mk.System(spec, lambda x, u, th, rng: x, lambda th, rng: np.zeros(4),
                       cost=lambda x, u: float(np.sum(w * (np.asarray(x) - spec.x_ref) ** 2)))
    obj = plant_objective(system, model)
    q = np.asarray(obj["q"])
    expected = w * sx**2 * sum(spec.q) / np.sum(w * sx**2)  # the cost's weights, normalized, Σq kept
    np.testing.assert_allclose(q, expected, rtol=1e-5)
    assert plant_objective(mk.system("cartpole"), model) is None  # shipped: not offered
    assert plant_objective(system.replace(cost=None), model) is None
    cands, _ = choice_candidates(spec, model, ("none", "robust", "rls"), objective=obj)
    extra = [c for c in cands if "q" in c]
    assert [c["adaptation"] for c in extra] == ["none", "rls", "rls", "rls", "rls"] and cands.index(extra[0]) > 0
    assert all(c["q"] == obj["q"] for c in extra)
    # the rls ones again with the Riccati terminal cost, last (a tie keeps the output cost)
    assert [c.get("terminal_cost") for c in extra] == [None, None, None, "riccati", "riccati"]


def test_the_exact_objective_is_the_plants_own_cost():
    """Issue 35: the plant-objective candidates rescaled the cost's state weights to the spec's
    Σq and kept the spec's Δu weight, so the MPC's objective was still not the plant's. The
    exact objective is the cost's quadratic form unscaled (q, input_cost) with a tiny r, and
    the tuner offers rls with it, a weak prior and the Riccati terminal cost, last."""
    from mako_rs._choice import CHOICE_SMALL_PRIORS, choice_candidates, plant_exact_objective

    model = mk.pretrained("cartpole")
    spec = mk.system_spec("cartpole")
    sx, su = np.asarray(model.x_std), np.asarray(model.u_std)
    w, c = np.array([2.0, 0.0, 1.0, 0.5]), 0.3
    system = mk.System(spec, lambda x, u, th, rng: x, lambda th, rng: np.zeros(4),
                       cost=lambda x, u: float(np.sum(w * (np.asarray(x) - spec.x_ref) ** 2) + c * float(u[0]) ** 2))
    ex = plant_exact_objective(system, model)
    np.testing.assert_allclose(ex["q"], w * sx**2, rtol=1e-5)
    np.testing.assert_allclose(ex["input_cost"], c * su**2, rtol=1e-5)
    weights = np.concatenate([w * sx**2, c * su**2])
    np.testing.assert_allclose(ex["r"], [1e-3 * weights[weights > 0].min()], rtol=1e-2)
    assert plant_exact_objective(mk.system("cartpole"), model) is None  # shipped: not offered
    assert plant_exact_objective(system.replace(cost=None), model) is None
    cands, _ = choice_candidates(spec, model, ("none", "robust", "rls"), exact=ex)
    tail = cands[-len(CHOICE_SMALL_PRIORS):]
    assert [t["prior_samples"] for t in tail] == list(CHOICE_SMALL_PRIORS)
    assert all(t["adaptation"] == "rls" and t["terminal_cost"] == "riccati" and t["q"] == ex["q"] for t in tail)
    assert not any("input_cost" in k for k in cands[:-len(CHOICE_SMALL_PRIORS)])
    # and a Controller takes the candidate as the file's choice would give it
    mk.Controller(model, **{k: v for k, v in tail[0].items()})


def _scalar_with_lift(tmp_path: Path, name: str, b: float) -> tuple[Path, "object"]:
    """The scalar plant's model (B half the plant's) with a lifted fit x̄⁺ = 0.9 x̄ + b ū (the
    ψ rows zero, so the lifted prediction is exactly that line)."""
    from mako_rs import lifted

    spec = mk.SystemSpec("scalar", 1, 1, u_low=-1.0, u_high=1.0, x_ref=[0.3], q=[1.0], r=0.01)
    path = write_model(tmp_path / f"{name}.safetensors", "scalar", [(np.eye(1), np.zeros(1))], np.array([[[0.9]]]),
                       np.array([[[0.25]]]), np.array([[[1.0]]]), [0.0], [1.0], [0.0], [1.0],
                       metadata={"spec": spec.to_json(), "task_params": json.dumps([[0.9, 0.5], [0.9, 0.5]])})
    A = np.zeros((3, 3))
    A[0, 0], A[2, 2] = 0.9, 1.0
    B = np.array([[b], [0.0], [0.0]])
    fit = lifted.RidgeFit(A=A, B=B, C=np.array([[1.0, 0.0, 0.0]]), moment=np.eye(4), ridge=1.0, val_error=0.0, pairs=1)
    lifted.write(path, fit, {"data": "test"})
    return path, fit


def test_a_second_lifted_fit_is_scored_and_replaces_the_files_when_chosen(tmp_path, monkeypatch):
    """Issue 35: the lift's ridge is picked by open-loop prediction, not in closed loop
    (Pendulum-v1: a damped fit). The tuner scores the rls candidates again on a second fit;
    when one of those wins, its tensors replace the file's and the recorded choice holds
    controller options only."""
    from mako_rs import lifted

    bad_path, _ = _scalar_with_lift(tmp_path, "bad", 0.05)  # the file's fit: B a tenth of the plant's
    _, good = _scalar_with_lift(tmp_path, "good", 0.5)
    monkeypatch.setattr(tuning, "_second_lift", lambda model, notes: (good, {"data": "test"}, None))
    spec = mk.KoopmanModel.load(bad_path).spec
    system = mk.System(spec, _step, _reset)
    model = mk.KoopmanModel.load(bad_path)
    kw = dict(laws=("none", "rls"), settings=[[0.9, 0.5]], episodes=2, steps=40, progress=False,
              prune=False)  # every row's score (the file's fit is ineligible)
    plain = mk.tune_adaptation(model, system, write=False, **kw)  # off by default
    assert not any("lift" in r["candidate"] for r in plain["table"])
    with pytest.raises(ConfigError, match="second_lift needs law='auto'"):
        mk.tune_adaptation(model, system, law="robust", second_lift=True, **kw)
    rec = mk.tune_adaptation(model, system, second_lift=True, **kw)
    rows = {json.dumps(r["candidate"], sort_keys=True): r for r in rec["table"]}
    on_file = rows[json.dumps({"adaptation": "rls", "checkpoint": True, "prior_samples": 300.0}, sort_keys=True)]
    on_second = rows[json.dumps({"adaptation": "rls", "checkpoint": True, "prior_samples": 300.0,
                                 "lift": "ridge 0.0001 toward zero"}, sort_keys=True)]
    assert on_second["score"] < on_file["score"], tuning.format_choice_table(rec)
    assert "lift" not in rec["chosen"] and rec["lifted_refit"]["ridge"] == good.ridge
    again = mk.KoopmanModel.load(bad_path)
    np.testing.assert_array_equal(np.asarray(again.lifted_operators()[1]), good.B)
    assert mk.Controller(again).config_dict()["adaptation"] == "rls"
    # a candidate naming a lift that is not there is refused
    from mako_rs._choice import choose_controller

    with pytest.raises(ConfigError, match="its lift"):
        choose_controller(again, system, [(0.9, 0.5)], [_reset], candidates=[{"adaptation": "rls", "lift": "x"}],
                          not_judged=[], progress=False)
    assert lifted.training_dataset  # the dataset lookup lives with the lift (the CLI uses it)


def test_no_second_lift_without_a_dataset(tmp_path):
    """Where the file's lift records no dataset it can find, the tuner says so and scores the
    file's fit alone."""
    path, _ = _scalar_with_lift(tmp_path, "m", 0.05)
    notes: list[str] = []
    assert tuning._second_lift(mk.KoopmanModel.load(path), notes) is None
    assert len(notes) == 1 and "second lifted fit" in notes[0]


def test_a_users_plant_is_scored_under_noise_with_the_filter_on(tmp_path):
    """Issue 35: the exact-objective candidates were 3x better than frozen clean on the family
    but judged on measurement noise no user would leave unfiltered (2.5-64x frozen). For a
    user's plant the noise scenario now runs with the state estimator (measurement_std = σ ×
    x_std) where the file has its process noise; without it the record says so."""
    from mako_rs._model import rewrite_metadata

    path, _ = _scalar_with_lift(tmp_path, "f", 0.5)
    system = mk.System(mk.KoopmanModel.load(path).spec, _step, _reset)
    kw = dict(laws=("none",), settings=[[0.9, 0.5]], episodes=2, steps=40, progress=False, write=False)
    bare = mk.tune_adaptation(mk.KoopmanModel.load(path), system, **kw)
    assert bare["noise_filter"] is False and any("process_noise" in w for w in bare["not_judged"])
    rewrite_metadata(path, lambda meta: meta.update(
        process_noise=json.dumps({"units": "normalized", "pairs": 1, "mean": [0.01], "lifted": [0.01]})))
    filtered = mk.tune_adaptation(mk.KoopmanModel.load(path), system, **kw)
    assert filtered["noise_filter"] is True and not any("process_noise" in w for w in filtered["not_judged"])
    cells = [sc for sc in filtered["scenarios"] for _ in filtered["settings"]]
    for sc, a, b in zip(cells, bare["reference_median_cost"], filtered["reference_median_cost"]):
        assert (a == b) == (sc != "measurement_noise"), (sc, a, b)  # only the noisy runs change


def test_the_exact_objective_is_scored_again_with_the_filters_process_noise_scale(tmp_path, monkeypatch):
    """Issue 35: on the family's thermal plant the exact-objective candidate was 0.6x frozen
    clean but one filtered noisy cell was 1.056x frozen (safe needs <= 1.05) at the filter's
    default process-noise scale (10, measured on the shipped plants); at 1 it is 1.000x. The
    tuner scores those candidates again with CHOICE_FILTER_SCALES, running only their noise
    scenario: the other scenarios run no filter, so their cells are the base candidate's."""
    from mako_rs import _choice
    from mako_rs._model import rewrite_metadata

    path, _ = _scalar_with_lift(tmp_path, "k", 0.5)
    rewrite_metadata(path, lambda meta: meta.update(
        process_noise=json.dumps({"units": "normalized", "pairs": 1, "mean": [0.05], "lifted": [0.05]})))
    system = mk.System(mk.KoopmanModel.load(path).spec, _step, _reset, cost=lambda x, u: float((x[0] - 0.3) ** 2))
    runs: list[int] = []
    many = _choice.evaluate_many
    monkeypatch.setattr(_choice, "evaluate_many", lambda cfgs, **kw: runs.append(len(cfgs)) or many(cfgs, **kw))
    kw = dict(laws=("none", "rls"), settings=[[0.9, 0.5]], episodes=2, steps=40, progress=False, write=False,
              prune=False)  # one batch of runs, every row complete
    rec = mk.tune_adaptation(mk.KoopmanModel.load(path), system, **kw)
    rows = [r["candidate"] for r in rec["table"]]
    scaled = [r for r in rec["table"] if _choice.FILTER_KEY in r["candidate"]]
    assert len(scaled) == len(_choice.CHOICE_SMALL_PRIORS) * len(_choice.CHOICE_FILTER_SCALES)
    noisy = [i for i, sc in enumerate(sc for sc in rec["scenarios"] for _ in rec["settings"]) if sc == "measurement_noise"]
    for r in scaled:
        base = next(b for b in rec["table"] if b["candidate"] == {k: v for k, v in r["candidate"].items()
                                                                  if k != _choice.FILTER_KEY})
        assert rows.index(base["candidate"]) < rows.index(r["candidate"])  # ties keep the default scale
        for i, (a, b) in enumerate(zip(r["median_cost"], base["median_cost"])):
            assert (a == b) == (i not in noisy), (i, a, b)  # only the noisy cells are its own
    cells = len(rec["reference_median_cost"])
    assert runs == [(len(rows) - len(scaled)) * cells + len(scaled) * len(noisy)]  # the rest is not run again
    # without the filter (the file has no process noise) there is nothing to vary
    rewrite_metadata(path, lambda meta: meta.pop("process_noise"))
    bare = mk.tune_adaptation(mk.KoopmanModel.load(path), system, **kw)
    assert not any(_choice.FILTER_KEY in r["candidate"] for r in bare["table"])


def test_a_candidate_that_can_no_longer_be_chosen_is_not_run_further(tmp_path, monkeypatch):
    """The tuner's time goes on candidates it cannot choose (the family's ball_beam: 13 of 14
    ineligible). It runs the scenarios one after another, the noise scenario first, and stops
    a candidate once it is worse than WORST x frozen at a cell run: the choice and every other
    row are those of the full run, and the stopped one's other cells are not run."""
    from mako_rs import _choice

    path, _ = _scalar_with_lift(tmp_path, "p", 0.5)
    system = mk.System(mk.KoopmanModel.load(path).spec, _step, _reset)
    cands = [{"adaptation": "none"}, {"adaptation": "rls", "prior_samples": 300.0, "checkpoint": True},
             {"adaptation": "none", "r": [1e4]}]  # barely moves: far worse than frozen
    runs: list[int] = []
    many = _choice.evaluate_many
    monkeypatch.setattr(_choice, "evaluate_many", lambda cfgs, **kw: runs.append(len(cfgs)) or many(cfgs, **kw))
    kw = dict(candidates=cands, settings=[[0.9, 0.5], [0.8, 0.6]], episodes=2, steps=40, progress=False, write=False)
    full = mk.tune_adaptation(mk.KoopmanModel.load(path), system, prune=False, **kw)
    n_full, runs[:] = sum(runs), []
    fast = mk.tune_adaptation(mk.KoopmanModel.load(path), system, **kw)
    assert fast["chosen"] == full["chosen"] and fast["pruned"] == 1 and full["pruned"] == 0
    slow_full, slow = full["table"][2], fast["table"][2]
    assert slow_full["ratio_max"] > _choice.WORST and not slow_full["eligible"]
    assert slow["pruned_after"] == "measurement_noise" and slow["score"] is None and not slow["eligible"]
    noisy = [sc == "measurement_noise" for sc in fast["scenarios"] for _ in fast["settings"]]
    assert [c is not None for c in slow["median_cost"]] == noisy
    assert [c for c, n in zip(slow["median_cost"], noisy) if n] == [c for c, n in zip(slow_full["median_cost"], noisy) if n]
    for a, b in zip(fast["table"][:2], full["table"][:2]):
        assert a == b
    assert len(runs) == len(fast["scenarios"]) and sum(runs) == n_full - noisy.count(False)
    assert "pruned after measurement_noise" in tuning.format_choice_table(fast)
    # without "none" among the candidates nothing is pruned (the fallback ranks every row)
    no_none = mk.tune_adaptation(mk.KoopmanModel.load(path), system, **{**kw, "candidates": cands[1:]})
    assert no_none["pruned"] == 0
