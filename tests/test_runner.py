"""One closed loop for any plant and any controller (issue 17): a user's System accepted
where a shipped system's name is, Python policies beside the MAKO methods on Rust and
Python plants with the same records, a failing episode that does not lose the batch, and
errors of user callbacks raised as they are (a policy's non-finite input ends its episode as
diverged; a plant's non-numbers are a ShapeError)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import mako_rs as mk
import numpy as np
import pytest
from helpers import child_env
from mako_rs import _core
from mako_rs._diagnose import CollapseWarning
from mako_rs._plant import resolve_system
from mako_rs.evaluation import EvalConfig, evaluate, method_summary, summarize
from mako_rs.exceptions import ConfigError, ShapeError
from mako_rs.report import write_results
from model_factory import linear_cartpole_model, write_model

TASKS = [(0.95, 0.3), (0.7, 0.9)]
SPEC = mk.SystemSpec("scalar_toy", state_dim=1, input_dim=1, u_low=-1.0, u_high=1.0, x_ref=[1.0], q=[1.0],
                     r=0.01, terminal="soft", param_names=["a", "b"])


def step(x, u, theta, rng):
    return np.array([theta[0] * x[0] + theta[1] * np.clip(u[0], -1, 1) + 1e-4 * rng.standard_normal()])


def reset(theta, rng):
    return rng.uniform(-0.2, 0.2, size=1)


TOY = mk.System(SPEC, step, reset, settings=[(0.9, 0.4), (0.75, 0.8)], regulation_threshold=0.01,
                train_low=[0.7, 0.3], train_high=[0.95, 0.9])


def toy_model(tmp_path: Path) -> Path:
    A = np.array([[[a]] for a, _ in TASKS])
    B = np.array([[[b]] for _, b in TASKS])
    meta = {"task_params": json.dumps([list(t) for t in TASKS]), "spec": SPEC.to_json(), "system": SPEC.name}
    return write_model(tmp_path / "toy.safetensors", SPEC.name, [(np.eye(1), np.zeros(1))], A, B, np.ones((2, 1, 1)),
                       np.zeros(1), np.ones(1), np.zeros(1), np.ones(1), metadata=meta)


class Proportional:
    """u = k (r − x): a Python policy (reset counts episodes)."""

    def __init__(self, theta, k=0.8):
        self.k, self.theta, self.episodes = k, np.asarray(theta), 0

    def reset(self):
        self.episodes += 1

    def step(self, x):
        return np.array([self.k * (1.0 - x[0])])


class Constant:
    def __init__(self, value):
        self.value = value

    def step(self, x):
        return self.value


RECORD_KEYS = {"states", "inputs", "costs", "terminated", "diverged", "error", "total_cost", "problem", "status",
               "solver", "iterations", "clarabel_fallbacks", "hard_certified", "constrained", "state_softened", "state_violation", "x_err_norm", "g_err_norm", "lambda",
               "guard_reset", "t_encode", "t_adapt", "t_build", "t_solve", "t_total", "model", "params"}


def test_a_python_policy_and_the_mako_methods_share_records_on_a_python_plant(tmp_path):
    model = mk.KoopmanModel.load(toy_model(tmp_path))
    ev = mk.run_episodes(TOY, model, methods=("mako_robust", "mako_frozen"), policies={"p_control": Proportional},
                         episodes=3, steps=40, progress=False)
    assert list(ev["results"]) == ["mako_robust", "mako_frozen", "p_control"]
    for method, per in ev["results"].items():
        assert len(per) == 2 and all(len(eps) == 3 for eps in per)
        for ep in (e for eps in per for e in eps):
            assert set(ep) == RECORD_KEYS, method
            assert ep["states"].shape == (41, 1) and ep["inputs"].shape == (40, 1) and len(ep["t_total"]) == 40
    pol = ev["results"]["p_control"][0][0]
    assert pol["problem"][0] == "none" and np.isnan(pol["x_err_norm"]).all()
    # same initial states for every method; the policy's inputs are its own
    x0 = [np.array([e["states"][0] for e in per[0]]) for per in ev["results"].values()]
    assert all(np.array_equal(x0[0], x) for x in x0)
    assert np.allclose(pol["inputs"][:, 0], 0.8 * (1.0 - pol["states"][:-1, 0]))
    rows = summarize(ev)
    assert {r["method"] for r in rows} == {"mako_robust", "mako_frozen", "p_control"}
    assert method_summary(ev, "p_control")["episodes"] == 6
    report = write_results(ev, tmp_path / "out", plots=False)
    text = Path(report).read_text()
    assert "p_control" in text
    assert ev["config"]["policies"]["p_control"].endswith("Proportional")


def test_a_python_policy_on_a_rust_plant(tmp_path):
    def pd(theta):  # cart-pole: push the pole back up (a PD law on the angle)
        return _PD()

    class _PD:
        def step(self, x):
            return np.array([40.0 * x[2] + 8.0 * x[3] + 1.0 * x[0] + 2.0 * x[1]])

    path = linear_cartpole_model(tmp_path / "lin.safetensors")
    cfg = EvalConfig("cartpole", methods=("mako_frozen", "pd"), settings=((0.1, 0.5),), episodes=2, steps=50,
                     models={"mako": str(path)})
    ev = evaluate(cfg, progress=False, policies={"pd": pd})
    eps = ev["results"]["pd"][0]
    assert set(eps[0]) == RECORD_KEYS
    assert all(not e["terminated"] and len(e["costs"]) == 50 for e in eps), "the PD law keeps the pole up"
    # the same seeded initial states as the MAKO method
    assert np.array_equal(eps[0]["states"][0], ev["results"]["mako_frozen"][0][0]["states"][0])


def test_python_plant_and_shipped_plant_give_the_old_loop_numbers(tmp_path):
    """The older call form of run_episodes builds the same System and the same episodes."""
    model = mk.KoopmanModel.load(toy_model(tmp_path))
    new = mk.run_episodes(TOY, model, episodes=2, steps=30, progress=False)
    with pytest.warns(DeprecationWarning, match="reset"):
        old = mk.run_episodes(model, SPEC, step, TOY.settings, reset=lambda rng, theta: reset(theta, rng),
                              episodes=2, steps=30, regulation_threshold=0.01, progress=False)
    for m in new["results"]:
        for a, b in zip(new["results"][m], old["results"][m]):
            assert [e["total_cost"] for e in a] == [e["total_cost"] for e in b]


def test_one_failing_episode_is_marked_diverged_and_the_others_complete(tmp_path):
    def fragile(x, u, theta, rng):  # blows up in the second episode of each setting
        return np.array([np.inf]) if x[0] > 5.0 else step(x, u, theta, rng)

    def reset_by_episode(theta, rng):
        reset_by_episode.calls += 1
        return np.array([10.0]) if reset_by_episode.calls % 3 == 2 else np.array([0.0])

    reset_by_episode.calls = 0
    sysm = mk.System(SPEC, fragile, reset_by_episode, settings=[(0.9, 0.4)])
    ev = mk.run_episodes(sysm, mk.KoopmanModel.load(toy_model(tmp_path)), methods=("mako_frozen",), episodes=3,
                         steps=20, progress=False)
    eps = ev["results"]["mako_frozen"][0]
    assert [e["diverged"] for e in eps] == [False, True, False]
    assert [len(e["costs"]) for e in eps] == [20, 0, 20]
    assert summarize(ev)[0]["diverged"] == 1


def test_errors_in_user_callbacks_are_raised_as_they_are(tmp_path):
    model = mk.KoopmanModel.load(toy_model(tmp_path))

    class Broken:
        def step(self, x):
            raise ZeroDivisionError("policy bug")

    with pytest.raises(ZeroDivisionError, match="policy bug"):
        mk.run_episodes(TOY, model, methods=(), policies={"b": lambda th: Broken()}, episodes=1, steps=5,
                        progress=False)
    wrong = mk.System(SPEC, lambda x, u, th, rng: np.zeros(3), reset, settings=[(0.9, 0.4)])
    with pytest.raises(ShapeError, match=r"step\(x, u, theta, rng\) at step 0 returned"):
        mk.run_episodes(wrong, model, methods=("mako_frozen",), episodes=1, steps=5, progress=False)
    with pytest.raises(ConfigError, match="no step"):
        mk.run_episodes(TOY, model, methods=(), policies={"b": lambda th: object()}, episodes=1, steps=5,
                        progress=False)
    with pytest.raises(ConfigError, match="needs 2 parameter"):
        mk.run_episodes(TOY, model, settings=[(0.9,)], episodes=1, steps=5, progress=False)


def test_cancel_token_stops_a_python_batch_and_keeps_finished_episodes(tmp_path):
    token = _core.CancelToken()
    calls = []

    class Canceller:
        def step(self, x):
            calls.append(1)
            if len(calls) == 25:  # inside the third episode of the first setting
                token.cancel()
            return np.array([0.0])

    jobs = [(np.array([0.9, 0.4]), None, 3, 10, 0), (np.array([0.8, 0.4]), None, 3, 10, 1)]
    from mako_rs.evaluation import PlantCallbacks

    (first, second), cancelled = _core.run_batch(PlantCallbacks(TOY, lambda x, u: float(x[0] ** 2)),
                                                 lambda th: Canceller(), jobs, seed=0, cancel=token)
    assert cancelled and len(first) == 2 and second == []


def test_system_objects_and_references(tmp_path):
    grn = mk.system("grn")
    assert grn.shipped == "grn" and grn.settings.shape == (10, 2) and grn.regulation_threshold == 0.25
    x0 = grn.reset(grn.settings[0], np.random.default_rng(0))
    assert x0.shape == (6,) and grn.step(x0, np.zeros(3), grn.settings[0], None).shape == (6,)
    assert mk.run_episodes("cartpole", mk.KoopmanModel.load(linear_cartpole_model(tmp_path / "c.safetensors")),
                           methods=("mako_frozen",), settings=[(0.1, 0.5)], episodes=1, steps=10,
                           progress=False)["config"]["system"] == "cartpole"
    plant = tmp_path / "toy_plant.py"
    plant.write_text("from test_runner import TOY as SYSTEM\n")
    sysr = resolve_system(f"{plant}")
    assert sysr.name == "scalar_toy" and sysr.ref == str(plant)
    with pytest.raises(ConfigError, match="no attribute"):
        resolve_system(f"{plant}:NOPE")
    with pytest.raises(mk.exceptions.UnknownSystemError):
        resolve_system("pendulum")
    with pytest.raises(ConfigError, match="SystemSpec"):
        mk.System("not a spec", step)


@pytest.mark.slow
def test_mako_eval_plant_writes_the_files_of_a_shipped_system(tmp_path):
    model = toy_model(tmp_path)
    plant = tmp_path / "toy_plant.py"
    plant.write_text("from test_runner import TOY\n")
    out = tmp_path / "res"
    cmd = [sys.executable, "-m", "mako_rs", "eval", "--plant", f"{plant}:TOY", "--mako-model", str(model),
           "--methods", "mako_robust,mako_frozen", "--episodes", "2", "--steps", "30", "--out", str(out),
           "--no-plots", "--no-progress"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False, env=child_env())
    assert r.returncode == 0, r.stderr
    shipped = tmp_path / "shipped"
    r2 = subprocess.run([sys.executable, "-m", "mako_rs", "eval", "cartpole", "--mako-model",
                         str(linear_cartpole_model(tmp_path / "c.safetensors")), "--methods", "mako_frozen",
                         "--episodes", "1", "--steps", "10", "--settings", "0.1,0.5", "--out", str(shipped),
                         "--no-plots", "--no-progress"], capture_output=True, text=True, timeout=300, check=False)
    assert r2.returncode == 0, r2.stderr
    assert sorted(p.name for p in out.iterdir()) == sorted(p.name for p in shipped.iterdir())
    cfg = json.loads((out / "config.json").read_text())["config"]
    assert cfg["plant"] == f"{plant}:TOY" and cfg["system"] == "scalar_toy"
    # the recorded config runs again, with the same episodes
    again = tmp_path / "again"
    r3 = subprocess.run([sys.executable, "-m", "mako_rs", "eval", "--config", str(out / "config.json"),
                         "--mako-model", str(model), "--out", str(again), "--no-plots", "--no-progress"],
                        capture_output=True, text=True, timeout=300, check=False, env=child_env())
    assert r3.returncode == 0, r3.stderr
    assert (again / "episodes.csv").read_text() != ""
    a = [line.split(",")[6] for line in (out / "episodes.csv").read_text().splitlines()]
    b = [line.split(",")[6] for line in (again / "episodes.csv").read_text().splitlines()]
    assert a == b


def _files(root: Path) -> list[str]:
    """A sweep folder's file layout: names, with each cell folder's name reduced to its form."""
    out = []
    for p in sorted(root.rglob("*")):
        parts = p.relative_to(root).parts
        if parts and parts[0] == "cells" and len(parts) > 1:
            parts = ("cells", "<cell>", *parts[2:])
        out.append("/".join(parts))
    return sorted(set(out))


def test_a_user_plant_runs_through_a_sweep_with_the_files_of_a_shipped_one(tmp_path):
    from mako_rs.sweep import sweep as run_sweep

    model = toy_model(tmp_path)
    plant = tmp_path / "toy_plant.py"
    plant.write_text("from test_runner import TOY\n")
    user = {"name": "user", "eval": {"system": f"{plant}:TOY", "methods": ["mako_robust"], "episodes": 1,
                                     "steps": 30, "models": {"mako": str(model)}},
            "grid": {"setting": [[0.9, 0.4], [0.75, 0.8]], "alpha": [1.5, 1.9]}}
    res = run_sweep(user, tmp_path / "u", workers=1, progress=False, plots=False)
    assert res["cells"] == 4 and res["ran"] == 4 and not res["unfinished"]
    rows = list(__import__("csv").DictReader((tmp_path / "u" / "sweep.csv").open()))
    assert len(rows) == 4 and {r["alpha"] for r in rows} == {"1.5", "1.9"}
    lin = linear_cartpole_model(tmp_path / "c.safetensors")
    shipped = {"name": "shipped", "eval": {"system": "cartpole", "methods": ["mako_robust"], "episodes": 1,
                                           "steps": 10, "models": {"mako": str(lin)}},
               "grid": {"setting": [[0.1, 0.5], [0.15, 0.5]], "alpha": [1.5, 1.9]}}
    run_sweep(shipped, tmp_path / "s", workers=1, progress=False, plots=False)
    assert _files(tmp_path / "u") == _files(tmp_path / "s")
    again = run_sweep(user, tmp_path / "u", workers=1, progress=False, plots=False)
    assert again["ran"] == 0 and again["skipped"] == 4
    plant.write_text(plant.read_text() + "\n# changed\n")  # a changed plant: its cells run again
    assert run_sweep(user, tmp_path / "u", workers=1, progress=False, plots=False)["ran"] == 4


@pytest.mark.slow
def test_mako_eval_plant_without_methods_runs_the_mako_methods(tmp_path):
    # a user's plant has no DeSKO-style model: the default methods are the MAKO ones (the
    # README's command, without --methods, failed on the missing desko model)
    model = toy_model(tmp_path)
    plant = tmp_path / "toy_plant.py"
    plant.write_text("from test_runner import TOY\n")
    out = tmp_path / "res"
    cmd = [sys.executable, "-m", "mako_rs", "eval", "--plant", f"{plant}:TOY", "--mako-model", str(model),
           "--episodes", "1", "--steps", "20", "--out", str(out), "--no-plots", "--no-progress"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False, env=child_env())
    assert r.returncode == 0, r.stderr
    assert json.loads((out / "config.json").read_text())["config"]["methods"] == ["mako_auto", "mako", "mako_robust", "mako_frozen"]
    no_steps = [*cmd[:8], "--episodes", "1", "--out", str(tmp_path / "r2"), "--no-progress"]
    r = subprocess.run(no_steps, capture_output=True, text=True, timeout=300, check=False, env=child_env())
    assert r.returncode == 2 and "--steps N" in r.stderr  # no episode length: says how to give it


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
