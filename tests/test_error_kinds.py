"""One exception class per kind of bad input, whichever entry point meets it: the pure
kernels (mk.adapt, mk.solve_mpc), the controller (mk.Controller, mk.controller_config) and a
user's spec (mk.SystemSpec). The rule (mako_rs.exceptions): a number outside its range is
InvalidParameterError; a bad name, choice, size or type is ConfigError; an array of the
wrong length is ShapeError; an unknown system is UnknownSystemError."""

import mako_rs as mk
import numpy as np
import pytest
from mako_rs import exceptions as ex

MODEL = mk.pretrained("cartpole")
A, B, C = MODEL.mean_operators()
H, N, M = MODEL.h, MODEL.n, MODEL.m
G, U, X = np.zeros(H), np.zeros(M), np.zeros(N)
SPEC = {"name": "mine", "state_dim": 2, "input_dim": 1, "u_low": [-1.0], "u_high": [1.0], "x_ref": [0.0, 0.0],
        "q": [1.0, 1.0], "r": [0.1]}


def adapt(alpha=1.5, eps_w=1e-6, g_prev=G):
    return mk.adapt(A, B, C, g_prev, U, G, X, alpha, noise=("ball", eps_w, 1e-4))


def solve(q=None, horizon=16, terminal="hard_then_soft", end_weight=1.0, g0=G):
    q = np.ones(N) if q is None else q
    return mk.solve_mpc(A, B, C, g0, np.zeros(N), q, np.ones(M), -np.ones(M), np.ones(M), horizon=horizon,
                        terminal=terminal, end_weight=end_weight)


def controller(**opts):
    return mk.Controller(MODEL, **opts)


def controller_step_x(x):
    return mk.Controller(MODEL).step(x)


def spec(**changes):
    return mk.SystemSpec(**{**SPEC, **changes})


# kind, expected class, the entry points that meet it
TABLE = [
    ("alpha out of (0, 2)", ex.InvalidParameterError, [
        lambda: adapt(alpha=3.0), lambda: controller(alpha=3.0), lambda: spec(alpha=3.0),
        lambda: mk.controller_config("cartpole", alpha=3.0), lambda: mk.controller_config("grn", guard_margin=-1.0)]),
    ("alpha NaN", ex.InvalidParameterError, [
        lambda: adapt(alpha=float("nan")), lambda: controller(alpha=float("nan")), lambda: spec(alpha=float("nan"))]),
    ("eps_w negative", ex.InvalidParameterError, [
        lambda: adapt(eps_w=-1.0), lambda: controller(eps_w=-1.0), lambda: spec(eps_w=-1.0)]),
    ("end_weight negative", ex.InvalidParameterError, [
        lambda: solve(end_weight=-1.0), lambda: controller(end_weight=-1.0), lambda: spec(end_weight=-1.0)]),
    ("state weight negative", ex.InvalidParameterError, [
        lambda: solve(q=-np.ones(N)), lambda: controller(q=[-1.0] * N), lambda: spec(q=[-1.0, 1.0])]),
    ("horizon 0", ex.ConfigError, [
        lambda: solve(horizon=0), lambda: controller(horizon=0), lambda: spec(horizon=0)]),
    ("horizon past MAX_HORIZON", ex.ConfigError, [
        lambda: solve(horizon=10_000), lambda: controller(horizon=10_000), lambda: spec(horizon=10_000)]),
    ("horizon negative", ex.ConfigError, [
        lambda: controller(horizon=-1), lambda: mk.controller_config("cartpole", horizon=-1)]),
    ("unknown terminal problem", ex.ConfigError, [
        lambda: solve(terminal="maybe"), lambda: controller(terminal="maybe"), lambda: spec(terminal="maybe"),
        lambda: mk.controller_config("cartpole", terminal="maybe")]),
    ("unknown controller option", ex.ConfigError, [
        lambda: controller(alpah=1.0), lambda: mk.controller_config("cartpole", alpah=1.0),
        lambda: mk.SystemSpec.from_dict({**mk.system_spec("grn").to_dict(), "alpah": 1.0}),
        lambda: mk.SystemSpec(**SPEC, alpah=1.0),
        lambda: mk.solve_mpc(A, B, C, G, np.zeros(N), np.ones(N), np.ones(M), -1.0, 1.0, horizn=3)]),
    ("option of the wrong type", ex.ConfigError, [
        lambda: adapt(alpha="big"), lambda: controller(alpha="big"), lambda: mk.controller_config("cartpole", alpha="big"),
        lambda: spec(alpha="big")]),
    ("array of the wrong length", ex.ShapeError, [
        lambda: adapt(g_prev=G[:-1]), lambda: solve(g0=G[:-1]), lambda: controller(q=[1.0, 1.0]),
        lambda: controller_step_x(np.zeros(N + 1)), lambda: spec(x_ref=[0.0])]),
    ("unknown system", ex.UnknownSystemError, [
        lambda: mk.Controller(MODEL, "pendulum"), lambda: mk.controller_config("pendulum"),
        lambda: mk.system_spec("pendulum"), lambda: mk.Plant("pendulum"), lambda: mk.pretrained("pendulum")]),
]


@pytest.mark.parametrize("kind, error, calls", TABLE, ids=[row[0] for row in TABLE])
def test_one_exception_class_per_kind(kind, error, calls):
    for i, call in enumerate(calls):
        with pytest.raises(ex.MakoError) as e:
            call()
        assert type(e.value) is error, f"{kind}, entry point {i}: {type(e.value).__name__}: {e.value}"


def test_io_errors_are_one_class_and_also_os_errors(tmp_path):
    with pytest.raises(OSError) as rust:
        mk.KoopmanModel.load(tmp_path / "missing.safetensors")
    (tmp_path / "afile").write_text("")
    with pytest.raises(OSError) as python:  # raised in Python: the same class
        mk.generate_dataset("grn", tmp_path / "afile" / "d.npz", num_tasks=1, train_windows=10, val_windows=10,
                            test_windows=10, progress=False)
    for e in (rust.value, python.value):
        assert type(e) is ex.MakoIOError and isinstance(e, ex.MakoError), repr(e)
    assert "missing.safetensors" in str(rust.value)
