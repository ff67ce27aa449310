"""Table-driven bad input over the public entry points: for every array argument of every
entry point, each fault class — NaN, inf, empty, wrong rank, wrong shape, wrong dtype
(strings, complex, objects) — must raise a MakoError subclass (never a raw TypeError /
ValueError / KeyError, never a crash or a silent result). Out-of-range scalars are listed
per entry point. Then the faults that once passed silently or crashed: an exploding plant, a
horizon too long to allocate, bad seeds, a failed step's stale report, foreign dataset
files, unknown reset options."""

import mako_rs as mk
import numpy as np
import pytest
from mako_rs import exceptions as ex

GRN = mk.pretrained("grn")
CART = mk.pretrained("cartpole")


def _ctrl_step(x):
    return mk.Controller(GRN, "grn").step(x)


def _predict(xbar0, ubar):
    return GRN.predict(0, xbar0, ubar)


h = GRN.h
A0, B0, C0 = GRN.mean_operators()
# entry point -> (callable, good positional arguments)
ENTRY = {
    "Plant.step": (lambda x, u: mk.Plant("grn").step(x, u), [np.ones(6), np.full(3, 0.5)]),
    "Plant.simulate": (lambda x0, U: mk.Plant("grn").simulate(x0, U), [np.ones(6), np.full((5, 3), 0.5)]),
    "Plant.set_params": (lambda p: mk.Plant("grn").set_params(p), [np.array([5.0, 5.0])]),
    "Plant.stage_cost": (lambda x: mk.Plant("grn").stage_cost(x), [np.ones(6)]),
    "Plant(params)": (lambda p: mk.Plant("grn", p), [np.array([5.0, 5.0])]),
    "simulate": (lambda p, x0, U: mk.simulate("grn", p, x0, U), [np.array([5.0, 5.0]), np.ones(6), np.full((5, 3), 0.5)]),
    "KoopmanModel.encode": (lambda x: GRN.encode(x), [np.ones(6)]),
    "KoopmanModel.encode_normalized": (lambda x: GRN.encode_normalized(x), [np.ones(6)]),
    "KoopmanModel.predict": (_predict, [np.zeros(6), np.zeros((15, 3))]),
    "Controller.step": (_ctrl_step, [np.ones(6)]),
    "adapt": (lambda A, B, C, gp, up, gn, xn: mk.adapt(A, B, C, gp, up, gn, xn, alpha=1.1),
              [A0, B0, C0, np.ones(h), np.zeros(3), np.ones(h), np.zeros(6)]),
    "solve_mpc": (lambda A, B, C, g0, r: mk.solve_mpc(A, B, C, g0, r, np.ones(6), np.full(3, 0.01), -1.0, 1.0),
                  [A0, B0, C0, np.ones(h), np.zeros(6)]),
}


def _bad_variants(good):
    a = np.asarray(good, dtype=float)
    nan, inf = a.copy(), a.copy()
    nan.flat[0], inf.flat[-1] = np.nan, -np.inf
    yield "nan", nan
    yield "inf", inf
    yield "empty", np.zeros((0,) * a.ndim)
    yield "rank+1", a[None, ...] if a.ndim > 1 else a.reshape(1, 1, -1)
    yield "rank-1", np.array(1.0) if a.ndim == 1 else a[0]
    yield "shape", np.concatenate([a, a[..., :1]], axis=-1) if a.ndim else np.ones(3)
    yield "strings", np.full(a.shape, "x")
    yield "complex", a.astype(complex) + 1j
    yield "objects", np.array([None] * max(1, a.size), dtype=object).reshape(a.shape if a.size else (1,))


CASES = [(name, i, label, bad) for name, (_f, args) in ENTRY.items() for i, g in enumerate(args)
         for label, bad in _bad_variants(g)]


@pytest.mark.parametrize("name,i,label,bad", CASES, ids=[f"{c[0]}-arg{c[1]}-{c[2]}" for c in CASES])
def test_bad_array_argument(name, i, label, bad):
    f, args = ENTRY[name]
    args = list(args)
    args[i] = bad
    if name in ("Plant.simulate", "simulate") and label == "rank-1" and i == len(args) - 1:
        pytest.skip("U may be given flat, (T·m,), by design")
    with pytest.raises(ex.MakoError):
        f(*args)


def test_good_arguments_work():
    for f, args in ENTRY.values():
        f(*args)  # the table's baseline must be valid, or the bad cases prove nothing


OUT_OF_RANGE = [
    ("Plant params negative", lambda: mk.Plant("grn", [-1.0, 5.0])),
    ("Plant unknown system", lambda: mk.Plant("nosuch")),
    ("Controller horizon 0", lambda: mk.Controller(GRN, "grn", horizon=0)),
    ("Controller horizon huge", lambda: mk.Controller(GRN, "grn", horizon=10**6)),
    ("Controller alpha 2", lambda: mk.Controller(GRN, "grn", alpha=2.0)),
    ("Controller alpha 0", lambda: mk.Controller(GRN, "grn", alpha=0.0)),
    ("Controller negative eps", lambda: mk.Controller(GRN, "grn", eps_w=-1.0)),
    ("Controller bad law", lambda: mk.Controller(GRN, "grn", adaptation="magic")),
    ("Controller bad solver", lambda: mk.Controller(GRN, "grn", solver="osqp")),
    ("Controller negative Q", lambda: mk.Controller(GRN, "grn", q=[-1.0] * 6)),
    ("Controller Q wrong length", lambda: mk.Controller(GRN, "grn", q=[1.0] * 5)),
    ("Controller model for another system", lambda: mk.Controller(CART, "grn")),
    ("Controller as_max_iter 0", lambda: mk.Controller(GRN, "grn", as_max_iter=0)),
    ("Controller without a model", lambda: mk.Controller(None)),
    ("Controller system not a name", lambda: mk.Controller(GRN, 5)),
    ("Controller adaptation None", lambda: mk.Controller(GRN, "grn", adaptation=None)),
    ("Controller horizon a string", lambda: mk.Controller(GRN, "grn", horizon="16")),
    ("Controller unknown option", lambda: mk.Controller(GRN, "grn", bogus=1)),
    ("Controller Q with a string", lambda: mk.Controller(GRN, "grn", q=[1, "a", 0, 0, 0, 0])),
    ("predict task out of range", lambda: GRN.predict(99, np.zeros(6), np.zeros((15, 3)))),
    ("predict negative task", lambda: GRN.predict(-1, np.zeros(6), np.zeros((15, 3)))),
    ("predict float task", lambda: GRN.predict(1.5, np.zeros(6), np.zeros((15, 3)))),
    ("dataset zero tasks", lambda: mk.generate_dataset("grn", None, num_tasks=0, progress=False)),
    ("dataset negative seed", lambda: mk.generate_dataset("grn", None, seed=-1, progress=False)),
    ("dataset task_params outside ranges", lambda: mk.generate_dataset(
        "grn", None, task_params=[[-5.0, 5.0]], train_windows=100, val_windows=10, test_windows=10, progress=False)),
    ("from_bytes garbage", lambda: mk.KoopmanModel.from_bytes(b"not a model")),
    ("load missing", lambda: mk.KoopmanModel.load("/nonexistent/model.safetensors")),
    ("solve_mpc box low > high", lambda: mk.solve_mpc(A0, B0, C0, np.ones(h), np.zeros(6), np.ones(6),
                                                      np.full(3, 0.01), 1.0, -1.0)),
    ("solve_mpc horizon 0", lambda: mk.solve_mpc(A0, B0, C0, np.ones(h), np.zeros(6), np.ones(6),
                                                 np.full(3, 0.01), -1.0, 1.0, horizon=0)),
]


@pytest.mark.parametrize("label,f", OUT_OF_RANGE, ids=[c[0] for c in OUT_OF_RANGE])
def test_out_of_range(label, f):
    with pytest.raises(ex.MakoError):
        f()


# ------------------------------------------------------------------ faults that once passed silently or crashed


def test_exploding_plant_is_an_error_naming_the_step():
    p = mk.Plant("reactor_separator", [450.0, 450.0], noise=False)
    U = np.tile(mk.system_info("reactor_separator").u_high, (300, 1))
    with pytest.raises(ex.NonFiniteError, match="after step"):
        p.simulate(p.sample_initial_state(0), U)


def test_horizon_is_bounded_before_allocating():
    with pytest.raises(ex.ConfigError, match="256"):
        mk.Controller(mk.pretrained("grn"), "grn", horizon=10_000)


@pytest.mark.parametrize("seed", [-1, 2**64, 1.5, "3"])
def test_bad_seeds(seed):
    with pytest.raises(ex.InvalidParameterError, match="seed"):
        mk.Plant("grn", seed=seed)


def test_failed_step_leaves_no_stale_report():
    c = mk.Controller(mk.pretrained("grn"), "grn")
    c.step(np.ones(6))
    assert c.last_step is not None
    with pytest.raises(ex.NonFiniteError):
        c.step(np.full(6, np.nan))
    assert c.last_step is None
    c.step(np.ones(6))  # the controller is not poisoned
    assert c.last_step["status"] in ("Solved", "AlmostSolved")


def test_dataset_paths_and_foreign_files(tmp_path):
    with pytest.raises(ex.DatasetError, match=".npz"):
        mk.generate_dataset("grn", tmp_path / "d.bin", train_windows=100, val_windows=50, test_windows=50)
    with pytest.raises(ex.DatasetError, match="no such"):
        mk.load_dataset(tmp_path / "missing.npz")
    np.savez(tmp_path / "foreign.npz", a=np.zeros(3))
    with pytest.raises(ex.DatasetError, match="not a mako dataset"):
        mk.load_dataset(tmp_path / "foreign.npz")
    with pytest.raises(ex.DatasetError, match="readable"):
        mk.load_dataset(mk.pretrained_path("grn"))  # a model file
    (tmp_path / "trunc.npz").write_bytes(b"PK\x03\x04garbage")
    with pytest.raises(ex.DatasetError):
        mk.load_dataset(tmp_path / "trunc.npz")


def test_env_rejects_unknown_reset_options():
    import gymnasium as gym

    env = gym.make("mako/GRN-v0")
    with pytest.raises(ex.ConfigError, match="paramz"):
        env.reset(options={"paramz": [5, 5]})
