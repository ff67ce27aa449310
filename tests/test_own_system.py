"""Bring your own system (issue 11): SystemSpec as the one code path, data of a Python
plant (collect_dataset, write_dataset, collect_from_env), training from the dataset alone,
control from the spec in the model file, and the bad inputs of each step."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import gymnasium as gym
import mako_rs as mk
import numpy as np
import pytest
from mako_rs.exceptions import (
    ConfigError,
    DatasetError,
    InvalidParameterError,
    MakoError,
    NonFiniteError,
    ShapeError,
)
from model_factory import write_model

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "own_system"
H = 16


@pytest.fixture(scope="module")
def tt():
    """The example's two-tank plant (a plant only the example knows)."""
    spec = importlib.util.spec_from_file_location("two_tanks", EXAMPLE / "two_tanks.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["two_tanks"] = mod
    spec.loader.exec_module(mod)
    return mod


def small_collect(tt, path=None, **kw):
    args = {"train_windows": 300, "val_windows": 40, "test_windows": 40, "progress": False, "episode_len": 60}
    args.update(kw)
    return mk.collect_dataset(tt.SPEC, tt.step, tt.reset, tt.task_params(3, 0), path, **args)


# ------------------------------------------------------------------ the spec


@pytest.mark.parametrize("system", mk.SYSTEMS)
def test_shipped_systems_are_specs(system):
    spec = mk.system_spec(system)
    info = mk.system_info(system)
    assert (spec.state_dim, spec.input_dim) == (info.n, info.m)
    np.testing.assert_array_equal(spec.u_low, info.u_low)
    np.testing.assert_array_equal(spec.x_ref, info.x_s)
    assert mk.SystemSpec.from_json(spec.to_json()) == spec
    # the controller config of a name and of its spec are the same configuration
    by_name = mk.controller_config(system, "robust").to_dict()
    assert mk.controller_config(spec, "robust").to_dict() == by_name
    assert {k: by_name[k] for k in ("alpha", "eps_w", "eps_v", "end_weight")} == {
        k: getattr(spec, k) for k in ("alpha", "eps_w", "eps_v", "end_weight")}


def test_controller_by_name_and_by_spec_agree():
    model = mk.pretrained("grn")
    x = np.array([0.5, 0.3, 0.2, 3.0, 1.0, 2.0])
    runs = []
    for spec in (None, "grn", mk.system_spec("grn")):
        c = mk.Controller(model, spec, "robust")
        xs = x.copy()
        us = []
        for _ in range(5):
            u = c.step(xs)
            us.append(u)
            xs = mk.Plant("grn").step(xs, u)
        runs.append(np.array(us))
    np.testing.assert_array_equal(runs[0], runs[1])
    np.testing.assert_array_equal(runs[0], runs[2])


def test_spec_bounds_and_set_point_reach_the_controller():
    """A spec with another set point and a tighter box: the controller obeys them."""
    model = mk.pretrained("grn")
    base = mk.system_spec("grn").to_dict()
    spec = mk.SystemSpec.from_dict({**base, "u_high": [0.3, 0.3, 0.3], "x_ref": [0, 0, 0, 4.0, 0, 0]})
    c = mk.Controller(model, spec)
    plant = mk.Plant("grn")
    x = np.array([0.5, 0.3, 0.2, 3.0, 1.0, 2.0])
    for _ in range(60):
        u = c.step(x)
        assert np.all(u <= 0.3 + 1e-12) and np.all(u >= 0)
        x = plant.step(x, u)
    ev = c.config_dict()
    assert ev["system"] == "grn"


def test_u_ref_is_the_input_before_each_episode():
    """With a heavy move penalty the first input of every episode stays near u_ref."""
    model = mk.pretrained("grn")
    base = {**mk.system_spec("grn").to_dict(), "r": [100.0] * 3}
    x = np.array([0.5, 0.3, 0.2, 3.0, 1.0, 2.0])
    first = {}
    for ref in (0.0, 1.0):
        c = mk.Controller(model, mk.SystemSpec.from_dict({**base, "u_ref": [ref] * 3}), "none")
        for episode in range(2):
            c.reset()
            u = c.step(x)
            if episode == 1:
                first[ref] = u
            for _ in range(20):
                u = c.step(np.abs(x + 0.1 * episode))
    assert np.all(first[0.0] < 0.2) and np.all(first[1.0] > 0.8)


@pytest.mark.parametrize("kwargs, error, words", [
    ({"u_low": 1.0, "u_high": 0.0}, ConfigError, "u_low[0]"),
    ({"u_low": [0.0, 0.0]}, ShapeError, "u_low"),
    ({"q": [1.0]}, ShapeError, "q"),
    ({"r": -1.0}, InvalidParameterError, "r[0]"),
    ({"x_ref": [0.0, float("nan")]}, NonFiniteError, "x_ref[1]"),
    ({"alpha": 2.5}, InvalidParameterError, "alpha"),
    ({"state_dim": 0}, ConfigError, "state_dim"),
    ({"name": "my tank"}, ConfigError, "name"),
    ({"u_ref": 2.0}, ConfigError, "u_ref"),
    ({"horizon": 0}, ConfigError, "horizon"),
    ({"terminal": "maybe"}, ConfigError, "maybe"),
])
def test_bad_specs(kwargs, error, words):
    args = {"name": "tank", "state_dim": 2, "input_dim": 1, "u_low": 0.0, "u_high": 1.0, "x_ref": [1.0, 1.0], "q": [0, 1], "r": 0.1}
    args.update(kwargs)
    with pytest.raises(error, match=None) as e:
        mk.SystemSpec(**args)
    assert words in str(e.value)


def test_unknown_spec_key():
    d = mk.system_spec("grn").to_dict()
    d["alpah"] = 1.0
    with pytest.raises(ConfigError, match="alpah"):
        mk.SystemSpec.from_dict(d)


def test_spec_dims_disagree_with_model(tt):
    with pytest.raises(ShapeError, match="state_dim=2"):
        mk.Controller(mk.pretrained("grn"), tt.SPEC)


def test_model_of_unknown_system_needs_a_spec(tmp_path):
    n, m, h = 2, 1, 2
    path = write_model(tmp_path / "toy.safetensors", "toy_plant", [(np.eye(h, n), np.zeros(h))],
                       np.eye(h)[None] * 0.9, np.ones((1, h, m)), np.eye(n, h)[None],
                       np.zeros(n), np.ones(n), np.zeros(m), np.ones(m))
    model = mk.KoopmanModel.load(path)
    assert model.spec is None
    with pytest.raises(ConfigError, match="pass one"):
        mk.Controller(model)
    spec = mk.SystemSpec("toy_plant", 2, 1, -1.0, 1.0, [0.0, 0.0], 1.0, 0.1)
    u = mk.Controller(model, spec).step(np.array([0.5, -0.5]))
    assert u.shape == (1,) and -1 <= u[0] <= 1


def test_model_file_spec_is_checked(tmp_path):
    n, m, h = 2, 1, 2
    spec = mk.SystemSpec("toy_plant", 2, 1, -1.0, 1.0, [0.0, 0.0], 1.0, 0.1)
    args = ([(np.eye(h, n), np.zeros(h))], np.eye(h)[None] * 0.9, np.ones((1, h, m)), np.eye(n, h)[None],
            np.zeros(n), np.ones(n), np.zeros(m), np.ones(m))
    good = write_model(tmp_path / "good.safetensors", "toy_plant", *args, metadata={"spec": spec.to_json()})
    assert mk.KoopmanModel.load(good).spec == spec
    assert mk.Controller(mk.KoopmanModel.load(good)).spec == spec
    wrong_dims = json.dumps({**spec.to_dict(), "state_dim": 3, "x_ref": [0, 0, 0], "q": [1, 1, 1],
                             "state_names": ["a", "b", "c"]})
    bad = write_model(tmp_path / "bad.safetensors", "toy_plant", *args, metadata={"spec": wrong_dims})
    with pytest.raises(mk.exceptions.ModelFormatError, match="state_dim=3"):
        mk.KoopmanModel.load(bad)
    renamed = write_model(tmp_path / "renamed.safetensors", "other", *args, metadata={"spec": spec.to_json()})
    with pytest.raises(mk.exceptions.ModelFormatError, match="names system"):
        mk.KoopmanModel.load(renamed)


# ------------------------------------------------------------------ collect_dataset


@pytest.mark.slow
def test_collect_dataset_counts_and_determinism(tt, tmp_path):
    d = small_collect(tt, tmp_path / "a.npz")
    loaded = mk.load_dataset(tmp_path / "a.npz")
    assert mk.SystemSpec.from_json(loaded["spec"]) == tt.SPEC
    assert loaded["system"] == "two_tanks" and int(loaded["format_version"]) == 2
    for split, count in [("train", 300), ("val", 40), ("test", 40)]:
        assert np.bincount(d[f"{split}_task"], minlength=3).tolist() == [count] * 3
    # inputs are draws from the box; the last input row of every episode is 0
    ends = d["episode_start"][1:] - 1
    assert np.all(d["u"][ends] == 0)
    body = np.delete(d["u"], ends, axis=0)
    assert body.min() >= 0 and body.max() <= 1
    again = small_collect(tt)
    for k in ("x", "u", "train_windows", "x_mean", "u_std"):
        np.testing.assert_array_equal(d[k], again[k])
    other = small_collect(tt, seed=1)
    assert not np.array_equal(d["x"], other["x"])
    cfg = json.loads(str(d["config"]))
    assert cfg["steps_per_second"] > 0 and cfg["source"] == "collect_dataset"


def test_collect_normalization_matches_numpy(tt):
    d = small_collect(tt)
    starts = d["train_windows"]
    X = np.concatenate([d["x"][s:s + H] for s in starts])
    U = np.concatenate([d["u"][s:s + H - 1] for s in starts])
    np.testing.assert_allclose(d["x_mean"], X.mean(0), rtol=1e-10)
    np.testing.assert_allclose(d["x_std"], X.std(0), rtol=1e-10)
    np.testing.assert_allclose(d["u_mean"], U.mean(0), rtol=1e-10)
    np.testing.assert_allclose(d["u_std"], U.std(0), rtol=1e-10)


def test_early_stop_drops_short_episodes(tt):
    d = small_collect(tt, done=lambda x: x[1] > 1.5)
    lengths = np.diff(d["episode_start"])
    assert lengths.min() >= H
    # a stopped episode ends at the first state past the threshold
    ends = d["x"][d["episode_start"][1:] - 1]
    stopped = lengths < 61
    assert stopped.any() and np.all(ends[stopped][:, 1] > 1.5)


@pytest.mark.parametrize("which, bad, error", [
    ("reset", lambda th, rng: np.zeros(3), ShapeError),
    ("reset", lambda th, rng: np.array([np.nan, 1.0]), NonFiniteError),
    ("step", lambda x, u, th, rng: np.zeros((2, 2)), ShapeError),
    ("step", lambda x, u, th, rng: "level", ShapeError),
    ("step", lambda x, u, th, rng: np.array([1.0, np.inf]), NonFiniteError),
])
def test_bad_callables_fail_before_work_and_write_nothing(tt, tmp_path, which, bad, error):
    fns = {"step": tt.step, "reset": tt.reset, which: bad}
    out = tmp_path / "bad.npz"
    with pytest.raises(error, match=which):
        mk.collect_dataset(tt.SPEC, fns["step"], fns["reset"], tt.task_params(2, 0), out, progress=False)
    assert list(tmp_path.iterdir()) == []


def test_late_nan_is_reported_with_its_place(tt, tmp_path):
    calls = [0]

    def step(x, u, th, rng):
        calls[0] += 1
        return np.array([np.nan, 0.0]) if calls[0] == 500 else tt.step(x, u, th, rng)

    with pytest.raises(NonFiniteError, match=r"task \d+ episode \d+, step \d+"):
        mk.collect_dataset(tt.SPEC, step, tt.reset, tt.task_params(2, 0), tmp_path / "late.npz",
                           progress=False, train_windows=300, val_windows=0, test_windows=0)
    assert not (tmp_path / "late.npz").exists()
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("kwargs, error", [
    ({"task_params": np.zeros((0, 2))}, ShapeError),
    ({"task_params": [[0.5, np.nan]]}, NonFiniteError),
    ({"episode_len": 10}, ConfigError),
    ({"train_windows": 0}, ConfigError),
    ({"spec": "two_tanks"}, ConfigError),
    ({"step": 3}, ConfigError),
    ({"out": "data.csv"}, DatasetError),
])
def test_bad_collect_arguments(tt, kwargs, error):
    args = {"spec": tt.SPEC, "step": tt.step, "reset": tt.reset, "task_params": tt.task_params(2, 0), "out": None,
                "progress": False}
    args.update(kwargs)
    with pytest.raises(error):
        mk.collect_dataset(**args)


def test_episodes_that_always_end_early(tt):
    with pytest.raises(DatasetError, match="before 16 states"):
        small_collect(tt, done=lambda x: True, max_attempts=50)


def test_collect_from_env_uses_the_task_parameters():
    env = gym.make("mako/GRN-v0").unwrapped
    spec = mk.system_spec("grn")
    seen = []
    orig_step = env.step

    def spy_step(u):
        seen.append(env.params.copy())
        return orig_step(u)

    env.step = spy_step
    tp = np.array([[3.0, 4.0], [6.0, 5.0]])
    d = mk.collect_from_env(spec, env, tp, reset_options=lambda th: {"params": th}, episode_len=40,
                            train_windows=100, val_windows=0, test_windows=0, progress=False)
    assert {tuple(p) for p in seen} >= {(3.0, 4.0), (6.0, 5.0)}
    assert d["x"].shape[1] == 6 and np.bincount(d["train_task"]).tolist() == [100, 100]
    with pytest.raises(ConfigError, match="set_params.*reset_options"):
        mk.collect_from_env(spec, env, tp)


# ------------------------------------------------------------------ write_dataset


def logged_episodes(tt, count=12, length=40, seed=3):
    rng = np.random.default_rng(seed)
    tp = tt.task_params(3, 1)
    eps, tasks = [], []
    for e in range(count):
        t = e % 3
        x = tt.reset(tp[t], rng)
        X, U = [x], []
        for _ in range(length - 1):
            u = rng.uniform(0, 1, size=1)
            x = tt.step(x, u, tp[t], rng)
            X.append(x)
            U.append(u)
        eps.append((np.array(X), np.array(U)))
        tasks.append(t)
    return eps, tasks, tp


def test_write_dataset_round_trip(tt, tmp_path):
    eps, tasks, tp = logged_episodes(tt)
    out = tmp_path / "logs.npz"
    d = mk.write_dataset(tt.SPEC, eps, tasks, tp, out, val_fraction=0.25, test_fraction=0.25, seed=2)
    back = mk.load_dataset(out)
    np.testing.assert_array_equal(back["task_params"], tp)
    starts = back["episode_start"]
    for e, (X, U) in enumerate(eps):
        np.testing.assert_array_equal(back["x"][starts[e]:starts[e + 1]], X)
        np.testing.assert_array_equal(back["u"][starts[e]:starts[e + 1] - 1], U)
        assert back["episode_task"][e] == tasks[e]
    # every window of every episode, each in its episode's split
    windows = sum(len(X) - H + 1 for X, _ in eps)
    assert sum(back[f"{s}_windows"].size for s in ("train", "val", "test")) == windows
    for code, s in enumerate(("train", "val", "test")):
        e_of = np.searchsorted(starts, back[f"{s}_windows"], side="right") - 1
        assert np.all(back["episode_split"][e_of] == code)
    # per task: 4 episodes -> 1 test, 1 val, 2 train
    for t in range(3):
        assert sorted(back["episode_split"][back["episode_task"] == t].tolist()) == [0, 0, 1, 2]
    assert d["x_mean"].shape == (2,)


def test_write_dataset_reproduces_generated_normalization():
    """Episodes of a generated (shipped-plant) dataset written back through write_dataset
    with their splits: same windows of the training split, same normalization."""
    g = mk.generate_dataset("grn", num_tasks=2, train_windows=200, val_windows=30, test_windows=30,
                            seed=4, progress=False)
    s = g["episode_start"]
    eps = [(g["x"][s[e]:s[e + 1]], g["u"][s[e]:s[e + 1] - 1]) for e in range(len(s) - 1)]
    # generation takes fewer windows from the last episode of a split: compare with the
    # normalization over *all* windows of the training episodes, computed independently
    d = mk.write_dataset(mk.system_spec("grn"), eps, g["episode_task"], g["task_params"],
                         episode_split=g["episode_split"])
    train_eps = [X for (X, _), sp in zip(eps, g["episode_split"]) if sp == 0]
    X = np.concatenate([X[j:j + H] for X in train_eps for j in range(len(X) - H + 1)])
    np.testing.assert_allclose(d["x_mean"], X.mean(0), rtol=1e-9)
    np.testing.assert_allclose(d["x_std"], X.std(0), rtol=1e-9)
    assert set(d["train_windows"]) >= set(g["train_windows"])


@pytest.mark.parametrize("mutate, error, words", [
    (lambda e, t, p: ([], t, p), DatasetError, "empty"),
    (lambda e, t, p: ([(e[0][0][:10], e[0][1][:9])] + e[1:], t, p), DatasetError, "episode 0 has 10 states"),
    (lambda e, t, p: ([(e[0][0][:, :1], e[0][1])] + e[1:], t, p), ShapeError, "state_dim"),
    (lambda e, t, p: ([(e[0][0], e[0][1][:5])] + e[1:], t, p), ShapeError, "episode 0: U"),
    (lambda e, t, p: ([(np.where(np.arange(40)[:, None] == 7, np.nan, e[0][0]), e[0][1])] + e[1:], t, p),
     NonFiniteError, "row 7"),
    (lambda e, t, p: (e, t[:-1], p), ShapeError, "episode_task"),
    (lambda e, t, p: (e, [5] + t[1:], p), ConfigError, "episode_task 5"),
    (lambda e, t, p: (e, [0] * len(t), p), DatasetError, "no episode"),
])
def test_bad_logged_episodes(tt, tmp_path, mutate, error, words):
    eps, tasks, tp = logged_episodes(tt)
    eps, tasks, tp = mutate(list(eps), list(tasks), tp)
    with pytest.raises(error) as e:
        mk.write_dataset(tt.SPEC, eps, tasks, tp, tmp_path / "x.npz")
    assert words in str(e.value)
    assert isinstance(e.value, MakoError)
    assert not any(tmp_path.iterdir())


def test_explicit_splits_need_a_training_episode_per_task(tt):
    eps, tasks, tp = logged_episodes(tt)
    split = [1 if t == 2 else 0 for t in tasks]
    with pytest.raises(DatasetError, match=r"tasks \[2\] have no training episode"):
        mk.write_dataset(tt.SPEC, eps, tasks, tp, episode_split=split)


# ------------------------------------------------------------------ end to end


@pytest.mark.slow
def test_collect_train_control(tt, tmp_path):
    """A custom spec through collection → training (tiny) → control, as in the example."""
    cli = pytest.importorskip("mako_train.cli")
    data = tmp_path / "tt.npz"
    small_collect(tt, data, train_windows=600, episode_len=80)
    assert cli.main(["--data", str(data), "--out", str(tmp_path), "--preset", "tiny", "--quiet"]) == 0
    model = mk.KoopmanModel.load(tmp_path / "two_tanks_mako.safetensors")
    assert model.system == "two_tanks" and model.spec == tt.SPEC and (model.n, model.m) == (2, 1)
    assert model.metadata["param_names"] == ["a1", "a2"]
    ev = mk.run_episodes(model, model.spec, tt.step, [(0.5, 0.5), (0.7, 0.4)], reset=tt.reset,
                         methods=("mako_robust", "mako_frozen"), episodes=2, steps=40, cost=tt.cost,
                         regulation_threshold=0.01, progress=False)
    for method in ("mako_robust", "mako_frozen"):
        for eps in ev["results"][method]:
            for ep in eps:
                assert ep["states"].shape == (41, 2) and ep["inputs"].shape == (40, 1)
                assert np.all(ep["inputs"] >= 0) and np.all(ep["inputs"] <= 1)
                assert ep["total_cost"] == pytest.approx(sum(tt.cost(x, None) for x in ep["states"][1:]))
    # same initial states for every method
    x0r = [eps[0]["states"][0] for eps in ev["results"]["mako_robust"]]
    x0f = [eps[0]["states"][0] for eps in ev["results"]["mako_frozen"]]
    np.testing.assert_array_equal(x0r, x0f)
    from mako_rs.evaluation import method_summary, summarize
    from mako_rs.report import write_results

    rows = summarize(ev)
    assert len(rows) == 4 and all(r["regulated"] in (True, False) for r in rows)
    assert method_summary(ev, "mako_robust")["episodes"] == 4
    report = write_results(ev, tmp_path / "eval", plots=False)
    assert "two_tanks" in report.read_text()


# ------------------------------------------------ a plant as it comes (issue 35)
class _AngleEnv:
    """A Gymnasium-like pendulum whose observation is [cos θ, sin θ, θ̇] (as Pendulum-v1's),
    its mass set by an attribute, its start by reset options."""

    action_space = None

    def __init__(self):
        self.mass, self.state, self.rng = 1.0, np.zeros(2), np.random.default_rng(0)

    def _obs(self):
        return np.array([np.cos(self.state[0]), np.sin(self.state[0]), self.state[1]])

    def reset(self, seed=None, options=None):
        self.rng = np.random.default_rng(seed)
        high = (options or {}).get("high", np.pi)
        self.state = self.rng.uniform(-high, high, size=2)
        return self._obs(), {}

    def step(self, u):
        th, om = self.state
        om = om + 0.1 * (2 * np.sin(th) / self.mass + float(np.asarray(u).reshape(-1)[0]))
        self.state = np.array([th + 0.1 * om, om])
        return self._obs(), 0.0, bool(abs(self.state[0]) > 1.0), False, {}


ANGLE_SPEC = mk.SystemSpec("angle", state_dim=2, input_dim=1, u_low=-2.0, u_high=2.0, x_ref=[0.0, 0.0],
                           q=[1.0, 0.1], r=0.01, param_names=["mass"])


def test_collect_from_env_takes_parameters_starts_and_a_state_map_together():
    """Before: 'needs exactly one of' refused set_params with reset_options, and the
    observation [cos, sin, ω] was taken as the state."""
    env = _AngleEnv()
    masses = []

    def set_params(e, theta):
        e.mass = float(theta[0])
        masses.append(e.mass)

    with pytest.warns(mk.DroppedEpisodesWarning, match=r"\d+ of \d+ episodes ended before 16 states"):
        d = mk.collect_from_env(ANGLE_SPEC, env, [[0.8], [1.2]], set_params=set_params,
                                reset_options=lambda th: {"high": 0.3},
                                state_of=lambda obs, e: np.array([np.arctan2(obs[1], obs[0]), obs[2]]),
                                episode_len=40, train_windows=50, val_windows=0, test_windows=0, progress=False)
    assert set(masses) == {0.8, 1.2}
    assert d["x"].shape[1] == 2
    assert np.all(np.abs(d["x"][:, 0]) <= 1.0 + 0.2)  # angles near the chosen starts, not cos/sin
    assert json.loads(str(d["config"]))["dropped_episodes"] > 0
    with pytest.raises(ConfigError, match="set_params.*reset_options"):
        mk.collect_from_env(ANGLE_SPEC, env, [[1.0]])


def test_collect_under_a_policy_records_the_applied_input(tt):
    gain = lambda x, theta: np.array([0.5])  # a constant "policy"
    d = small_collect(tt, policy=gain, excitation=0.1)
    u = d["u"][d["u"] != 0]  # the padding rows after each episode are 0
    lo, hi = float(tt.SPEC.u_low[0]), float(tt.SPEC.u_high[0])
    half = (hi - lo) / 2
    assert np.all(np.abs(u - 0.5) <= 0.1 * half + 1e-12) and np.std(u) > 0.01 * half
    assert json.loads(str(d["config"]))["excitation"] == 0.1
    with pytest.raises(ConfigError, match="excitation"):
        small_collect(tt, policy=gain, excitation=2.0)


def test_periodic_states_are_declared_in_the_spec_and_wrapped_everywhere(tmp_path):
    """Issue 35: no way to say that a state is an angle (θ and θ + 2π the same state)."""
    spec = mk.SystemSpec("angle", state_dim=2, input_dim=1, u_low=-2.0, u_high=2.0, x_ref=[0.0, 0.0],
                         q=[1.0, 0.1], r=0.01, periodic=[0])
    assert spec.periodic == (0,) and mk.SystemSpec.from_json(spec.to_json()).periodic == (0,)
    assert mk.system_spec("grn").periodic == ()
    for bad, match in (([2], "not a state index"), ([0, 0], "twice"), (["theta"], "state indices")):
        with pytest.raises(ConfigError, match=match):
            mk.SystemSpec("angle", 2, 1, u_low=-2.0, u_high=2.0, x_ref=[0.0, 0.0], q=1.0, r=0.01, periodic=bad)
    # collection: an angle that spins through ±π stays continuous along its episode
    def step(x, u, theta, rng):
        th = x[0] + 0.4  # spins
        return np.array([np.arctan2(np.sin(th), np.cos(th)), 0.4])

    def reset(theta, rng):
        return np.array([rng.uniform(-0.5, 0.5), 0.4])

    d = mk.collect_dataset(spec, step, reset, [[1.0]], None, episode_len=40, train_windows=20, val_windows=0,
                           test_windows=0, progress=False)
    theta = d["x"][:, 0]
    starts = set(np.asarray(d["episode_start"]).tolist()) if "episode_start" in d else set()
    jumps = [abs(b - a) for i, (a, b) in enumerate(zip(theta[:-1], theta[1:])) if i + 1 not in starts]
    assert np.percentile(jumps, 90) == pytest.approx(0.4, abs=1e-9)  # steady steps of 0.4, no 2π jumps
    assert theta.max() > np.pi  # unwrapped past π
    # the default stage cost wraps the error; the controller sees θ modulo 2π
    model = mk.pretrained("cartpole")  # any model with n = 4 for the cost helper
    spec4 = mk.SystemSpec("a4", 4, 1, u_low=-1.0, u_high=1.0, x_ref=[0.0] * 4, q=1.0, r=0.01, periodic=[2])
    cost = mk.quadratic_cost(spec4, model)
    x = np.array([0.0, 0.0, 0.1, 0.0])
    assert cost(x + [0, 0, 2 * np.pi, 0], None) == pytest.approx(cost(x, None))
    ctrl_a = mk.Controller(model, mk.SystemSpec(**{**mk.system_spec("cartpole").to_dict(), "periodic": [2]}),
                           adaptation="none")
    ctrl_b = mk.Controller(model, mk.SystemSpec(**{**mk.system_spec("cartpole").to_dict(), "periodic": [2]}),
                           adaptation="none")
    np.testing.assert_allclose(ctrl_a.step([0.1, 0.0, 0.05, 0.0]), ctrl_b.step([0.1, 0.0, 0.05 - 4 * np.pi, 0.0]),
                               rtol=0, atol=1e-9)
