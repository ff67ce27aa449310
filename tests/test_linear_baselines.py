"""The linear baselines (mako_rs.baselines.linear): the Riccati solution and gain against
scipy's, the finite-difference design on a plant that is exactly linear, the steady state
where the set point needs an input, the box-constrained MPC's QP, and the two methods in the
harness on a user's System."""

from __future__ import annotations

import mako_rs as mk
import numpy as np
import pytest
from mako_rs.baselines import linear as L
from mako_rs.evaluation import BASELINES, METHOD_LABELS, summarize
from mako_rs.exceptions import ConfigError, MakoError

scipy_linalg = pytest.importorskip("scipy.linalg")


def _plant(seed: int, n: int = 4, m: int = 2) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n)) * 0.6  # some unstable modes
    B = rng.normal(size=(n, m))
    G = rng.normal(size=(n, n))
    Q = G @ G.T + 0.1 * np.eye(n)
    H = rng.normal(size=(m, m))
    R = H @ H.T + 0.5 * np.eye(m)
    N = 0.1 * rng.normal(size=(n, m))
    return A, B, Q, R, N


@pytest.mark.parametrize("seed", range(6))
def test_riccati_and_gain_match_scipy(seed: int) -> None:
    A, B, Q, R, N = _plant(seed)
    for cross in (None, N):
        P = L.dare(A, B, Q, R, cross)
        ref = scipy_linalg.solve_discrete_are(A, B, Q, R, s=cross)
        assert np.max(np.abs(P - ref)) <= 1e-8 * max(1.0, np.max(np.abs(ref)))
        K, _ = L.dlqr(A, B, Q, R, cross)
        Nm = np.zeros_like(B) if cross is None else cross
        K_ref = np.linalg.solve(R + B.T @ ref @ B, B.T @ ref @ A + Nm.T)
        assert np.max(np.abs(K - K_ref)) <= 1e-8 * max(1.0, np.max(np.abs(K_ref)))
        assert np.max(np.abs(np.linalg.eigvals(A - B @ K))) < 1.0


def test_riccati_refuses_an_unstabilizable_pair() -> None:
    A = np.diag([1.5, 0.5])
    B = np.array([[0.0], [1.0]])  # the unstable mode is not reachable
    with pytest.raises(MakoError, match="stabilizable"):
        L.dare(A, B, np.eye(2), np.eye(1))


def _linear_system(A: np.ndarray, B: np.ndarray, x_ref: np.ndarray, noise: float = 0.0,
                   cost: object = None) -> mk.System:
    n, m = B.shape
    spec = mk.SystemSpec("lin", state_dim=n, input_dim=m, u_low=-50.0, u_high=50.0, x_ref=x_ref,
                         q=1.0, r=0.1, param_names=["a"])

    def step(x, u, theta, rng):
        return A @ x + B @ np.asarray(u).reshape(-1) + theta[0] + noise * rng.standard_normal(n)

    def reset(theta, rng):
        return x_ref + 0.1 * rng.standard_normal(n)

    return mk.System(spec, step, reset, cost=cost, settings=[[0.0]], train_low=[0.0], train_high=[0.0])


def test_design_of_an_exactly_linear_plant_is_its_lqr() -> None:
    A, B, _, _, _ = _plant(1, 3, 1)
    Qc = np.diag([1.0, 0.5, 2.0])
    Rc = np.array([[0.3]])
    x_ref = np.array([0.5, -0.2, 0.1])
    cost = lambda x, u: float((x - x_ref) @ Qc @ (x - x_ref) + np.asarray(u) @ Rc @ np.asarray(u))
    # process noise: the same generator per call cancels it in the differences
    d = L.design(_linear_system(A, B, x_ref, noise=0.01, cost=cost))
    assert np.allclose(d.A, A, atol=1e-7) and np.allclose(d.B, B, atol=1e-7)
    assert np.allclose(d.Q, Qc, rtol=1e-5, atol=1e-8) and np.allclose(d.R, Rc, rtol=1e-5)
    # the set point needs an input: (I − A) x_ref = B u_ss has a solution only in B's range,
    # so x_ss is the closest rest point; at a reachable set point it is the set point
    ref = scipy_linalg.solve_discrete_are(A, B, d.Q, d.R)
    K_ref = np.linalg.solve(d.R + B.T @ ref @ B, B.T @ ref @ A)
    assert np.allclose(d.K, K_ref, rtol=1e-5, atol=1e-7)
    # x_ref is no rest point here (3 states, 1 input): the design rests at the closest one
    clean = L.design(_linear_system(A, B, x_ref, cost=cost))
    assert np.allclose(A @ clean.x_ss + B @ clean.u_ss, clean.x_ss, atol=1e-5) and clean.residual < 1e-5
    assert np.allclose(d.x_ss, clean.x_ss, atol=0.02)


def test_steady_state_input_holds_a_reachable_set_point() -> None:
    A = np.array([[0.9, 0.1], [0.0, 0.8]])
    B = np.array([[0.0], [0.5]])
    u_ss = 0.7
    # a set point that is a rest point under u_ss (x = (I − A)⁻¹ B u_ss)
    x_ref = np.linalg.solve(np.eye(2) - A, B[:, 0] * u_ss)
    d = L.design(_linear_system(A, B, x_ref))
    assert d.u_ss == pytest.approx([u_ss], abs=1e-6)
    assert np.allclose(d.x_ss, x_ref, atol=1e-6) and d.residual < 1e-8


def test_a_norm_cost_is_squared() -> None:
    A = np.array([[0.9, 0.1], [0.0, 0.8]])
    B = np.array([[0.0], [0.5]])
    d = L.design(_linear_system(A, B, np.zeros(2), cost=lambda x, u: float(np.linalg.norm(x))))
    # ½‖x‖² → Q = ½ I; no input term → R from MAKO's r
    assert np.allclose(d.Q, 0.5 * np.eye(2), atol=1e-4)
    assert d.R[0, 0] > 0


def _kkt_ok(H: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray, u: np.ndarray) -> bool:
    grad = H @ u + g
    tol = 1e-8 * max(1.0, np.abs(g).max())
    inside = (u > lo + 1e-12) & (u < hi - 1e-12)
    return bool(np.all(u >= lo - 1e-12) and np.all(u <= hi + 1e-12) and np.all(np.abs(grad[inside]) <= tol)
                and np.all(grad[u <= lo + 1e-12] >= -tol) and np.all(grad[u >= hi - 1e-12] <= tol))


@pytest.mark.parametrize("seed", range(40))
def test_box_qp_meets_the_kkt_conditions(seed: int) -> None:
    rng = np.random.default_rng(seed)
    d = int(rng.integers(1, 30))
    G = rng.normal(size=(d, d))
    H = G @ G.T + 0.01 * np.eye(d)
    g = rng.normal(size=d) * 10
    lo, hi = -rng.uniform(0.1, 1, d), rng.uniform(0.1, 1, d)
    warm = rng.integers(-1, 2, d).astype(np.int8)
    u, act, ok = L.box_qp(H, g, lo, hi, warm)
    assert ok and _kkt_ok(H, g, lo, hi, u)
    # from its own active set it is already at the solution
    u2, _, ok2 = L.box_qp(H, g, lo, hi, act)
    assert ok2 and np.allclose(u, u2, atol=1e-9)


def test_linear_mpc_with_an_inactive_box_applies_the_lqr_input() -> None:
    A, B, _, _, _ = _plant(2, 3, 1)
    d = L.design(_linear_system(A, B, np.zeros(3)))
    lqr, mpc = L.LqrPolicy(d), L.LinearMpcPolicy(d)
    x = d.x_ss + 1e-3 * np.array([1.0, -2.0, 0.5])
    # the Riccati terminal cost makes the finite horizon exact
    assert np.allclose(mpc.step(x), lqr.step(x), rtol=1e-7, atol=1e-10)


def test_both_run_in_the_harness_on_a_users_system() -> None:
    assert {"lqr", "linear_mpc"} <= set(BASELINES) and METHOD_LABELS["lqr"] == "LQR"
    A = np.array([[1.05, 0.1], [0.0, 0.95]])  # unstable open loop
    B = np.array([[0.0], [0.2]])
    system = _linear_system(A, B, np.zeros(2), noise=0.001, cost=lambda x, u: float(x @ x))
    ev = mk.run_episodes(system, {}, methods=("lqr", "linear_mpc"), episodes=2, steps=60, progress=False,
                         controller={}, threads=1)
    rows = {r["method"]: r for r in summarize(ev)}
    for method in ("lqr", "linear_mpc"):
        ep = ev["results"][method][0][0]
        assert np.linalg.norm(ep["states"][-1]) < 0.05  # regulated from the start
        assert rows[method]["collapsed"] == 0


def test_unknown_option_is_one_clear_error() -> None:
    from mako_rs.evaluation import EvalConfig

    system = _linear_system(np.eye(2) * 0.5, np.ones((2, 1)), np.zeros(2))
    cfg = EvalConfig(system=system, methods=("lqr",), settings=((0.0,),), method_options={"lqr": {"gain": 1}})
    with pytest.raises(ConfigError, match="unknown option"):
        L.design(system, cfg)
