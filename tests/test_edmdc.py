"""The EDMDc-RLS baseline (python/mako_rs/baselines/edmdc.py): the offline fit's structure,
online RLS lowering the one-step prediction error at a setting away from nominal, the
fallback and the episode reset, and short closed loops of the three shipped systems
through the evaluation harness. Needs no casadi; small datasets (1000 training windows
per task) and short episodes keep it to seconds."""

from __future__ import annotations

import subprocess
import sys

import mako_rs as mk
import numpy as np
import pytest
from mako_rs.baselines import edmdc
from mako_rs.baselines._problem import PLANTS
from mako_rs.evaluation import BASELINES, METHOD_LABELS, EvalConfig, evaluate, method_summary

SMALL = {"train_windows": 1000}  # the fit of every test (cached per process)


def _cfg(name: str, **kw: object) -> EvalConfig:
    return EvalConfig(name, methods=("edmdc_rls",), method_options={"edmdc_rls": dict(SMALL)}, **kw)  # type: ignore[arg-type]


def _policy(name: str, setting: object, cfg: EvalConfig | None = None) -> edmdc.EdmdcRlsPolicy:
    return edmdc.edmdc_rls(name, cfg or _cfg(name))(setting)


@pytest.mark.slow
def test_registered_and_imports_without_casadi() -> None:
    assert BASELINES["edmdc_rls"] == "mako_rs.baselines.edmdc:edmdc_rls"
    assert METHOD_LABELS["edmdc_rls"] == "EDMDc-RLS"
    code = ("import sys, mako_rs.baselines.edmdc, mako_rs.evaluation as e; "
            "e._policy_factory(e.BASELINES['edmdc_rls'], 'edmdc_rls'); "
            "assert 'casadi' not in sys.modules, 'casadi imported'")
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.slow
@pytest.mark.parametrize("name", PLANTS)
def test_fit_structure(name: str) -> None:
    pol = _policy(name, mk.Plant(name).info.nominal_params)
    fit, n, m = pol.fit, mk.system(name).n, mk.system(name).m
    h = edmdc.lift_dim(n)
    assert h == {"cartpole": 15, "grn": 28, "reactor_separator": 55}[name]
    assert fit.A.shape == (h, h) and fit.B.shape == (h, m) and fit.C.shape == (n, h)
    # the state is in the dictionary: C (least squares) is the selector [I 0]
    np.testing.assert_allclose(fit.C, np.eye(n, h), rtol=0, atol=1e-9)
    # the constant's row is fixed: 1 -> 1, no input
    np.testing.assert_array_equal(fit.A[-1], np.eye(h)[-1])
    np.testing.assert_array_equal(fit.B[-1], np.zeros(m))
    assert fit.ridge in edmdc.RIDGES and np.isfinite(fit.val_error)
    assert np.all(np.linalg.eigvalsh(fit.P0) > 0)
    x = mk.Plant(name).sample_initial_state(0)
    g = edmdc.lift(pol.pb.xbar(x))
    np.testing.assert_allclose(g[:n], pol.pb.xbar(x))
    assert g[-1] == 1.0
    # every setting's policy shares the one cached fit
    assert _policy(name, mk.Plant(name).info.eval_grid[0]).fit is fit


def _closed_loop(pol: edmdc.EdmdcRlsPolicy, plant: mk.Plant, seed: int, steps: int) -> list[tuple]:
    x = plant.sample_initial_state(seed)
    pol.reset()
    out = []
    for _ in range(steps):
        u = pol.step(x)
        x1 = plant.step(x, u)
        out.append((x, u, x1))
        x = x1
    return out


def _one_step_error(pol: edmdc.EdmdcRlsPolicy, A: np.ndarray, B: np.ndarray, data: list[tuple]) -> float:
    pb, C = pol.pb, pol.fit.C
    return float(np.mean([np.sum((C @ (A @ edmdc.lift(pb.xbar(x)) + B @ pb.ubar(u)) - pb.xbar(x1)) ** 2)
                          for x, u, x1 in data]))


# Grid corners away from the nominal Θ (cartpole (0.1, 0.5), GRN (5, 5)); measured here:
# GRN 0.071 -> 0.00016, cartpole 0.0064 -> 0.00057. The reactor is left out: its one-step
# error on a fresh episode, dominated by the transient from the new initial state, goes
# either way (corner (400, 400): 0.0032 -> 0.0048; (200, 400): 0.0014 -> 0.0010), though RLS
# lowers its closed-loop cost several-fold against the offline fit held fixed.
@pytest.mark.parametrize("name, setting", [("grn", (7.0, 3.0)), ("cartpole", (0.15, 0.75))])
def test_rls_lowers_one_step_error_online(name: str, setting: tuple[float, float]) -> None:
    pol = _policy(name, setting)
    assert not np.allclose(setting, mk.Plant(name).info.nominal_params)
    plant = mk.Plant(name, params=setting, noise=True, seed=5)
    _closed_loop(pol, plant, seed=11, steps=80)
    _closed_loop(pol, plant, seed=13, steps=80)  # carried over: two episodes of adaptation
    assert pol.updates == 2 * 79  # no update spans the reset
    A, B = pol.A.copy(), pol.B.copy()
    held_out = _closed_loop(pol, plant, seed=17, steps=80)  # another initial state
    offline = _one_step_error(pol, pol.fit.A, pol.fit.B, held_out)
    adapted = _one_step_error(pol, A, B, held_out)
    print(name, setting, "one-step error offline", offline, "adapted", adapted)
    assert adapted < 0.5 * offline, (offline, adapted)


def test_fallback_and_reset() -> None:
    name = "cartpole"
    pol = _policy(name, (0.1, 0.5))
    x = np.array([0.4, 0.0, 0.05, 0.0])
    u0 = pol.step(x)
    assert pol.failures == 0 and pol.plan is not None and pol.last is not None
    plan = pol.plan.copy()
    # a non-finite model: the QP is not solved, the previous plan shifted by one is applied
    a00 = pol.A[0, 0]
    pol.A[0, 0] = np.nan
    pol.last = None  # no update this step (it would skip anyway: the update is non-finite)
    u1 = pol.step(x)
    assert pol.failures == 1
    np.testing.assert_allclose(pol.ubar_prev, plan[1])
    np.testing.assert_allclose(u1, _physical(pol, plan[1]))
    # reset: plan and last transition forgotten, ū_prev kept (the spec has no u_ref), the
    # adapted operators carried over (carry_over, the controller's default)
    pol.A[0, 0] = a00
    pol.update(np.concatenate([edmdc.lift(pol.pb.xbar(x)), pol.pb.ubar(u0)]), edmdc.lift(pol.pb.xbar(x * 0.9)))
    adapted = pol.A.copy()
    pol.reset()
    assert pol.plan is None and pol.last is None
    np.testing.assert_array_equal(pol.A, adapted)
    np.testing.assert_allclose(pol.ubar_prev, plan[1])
    # carry_over=False: each episode starts from the offline fit
    fresh = _policy(name, (0.1, 0.5), EvalConfig(name, methods=("edmdc_rls",), controller={"carry_over": False},
                                                 method_options={"edmdc_rls": dict(SMALL)}))
    fresh.step(x)
    fresh.step(x * 0.9)
    assert fresh.updates == 1 and not np.array_equal(fresh.A, fresh.fit.A)
    fresh.reset()
    np.testing.assert_array_equal(fresh.A, fresh.fit.A)
    np.testing.assert_array_equal(fresh.P, fresh.fit.P0)


def _physical(pol: edmdc.EdmdcRlsPolicy, ubar: np.ndarray) -> np.ndarray:
    pb = pol.pb
    return np.clip(pb.u_mean + pb.u_std * ubar, pb.u_low, pb.u_high)


def test_dataset_file_option(tmp_path: object) -> None:
    path = f"{tmp_path}/grn_small.npz"
    mk.generate_dataset("grn", path, num_tasks=3, train_windows=500, val_windows=50, test_windows=50,
                        progress=False)
    cfg = EvalConfig("grn", methods=("edmdc_rls",), method_options={"edmdc_rls": {"data": path, "ridge": 1e-6}})
    pol = _policy("grn", (5.0, 5.0), cfg)
    assert pol.fit.ridge == 1e-6
    with np.load(path) as d:  # the file's train split, not a generated dataset
        starts, split = d["episode_start"], d["episode_split"]
    assert pol.fit.pairs == sum(int(starts[e + 1] - starts[e] - 1) for e in np.flatnonzero(split == 0))
    with pytest.raises(ValueError, match="grn dataset, not cartpole"):
        edmdc.edmdc_rls("cartpole", EvalConfig("cartpole", method_options={"edmdc_rls": {"data": path}}))


# 20 steps are too short for the reactor to settle: the collapse diagnosis is about full
# episodes, not this smoke run
@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::mako_rs._diagnose.CollapseWarning")
@pytest.mark.parametrize("name", PLANTS)
def test_controls_a_short_episode(name: str) -> None:
    sys_ = mk.system(name)
    cfg = _cfg(name, settings=(tuple(mk.Plant(name).info.eval_grid[0]),), episodes=2, steps=20)
    ev = evaluate(cfg, progress=False)
    lo, hi = np.asarray(sys_.spec.u_low), np.asarray(sys_.spec.u_high)
    for ep in ev["results"]["edmdc_rls"][0]:
        assert ep["error"] is None and not ep["terminated"] and not ep["diverged"]
        u = np.asarray(ep["inputs"])
        assert u.shape == (20, sys_.m) and np.all(u >= lo) and np.all(u <= hi)
        assert np.isfinite(ep["total_cost"])
    assert np.isfinite(method_summary(ev, "edmdc_rls")["median_cost"])
