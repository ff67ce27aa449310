"""The Riccati terminal cost (option ``terminal_cost="riccati"``, crates/mako-core/src/mpc/riccati.rs):
on a linear model whose input bound does not bind, the MPC's first move is the infinite-horizon
LQR's of its own stage cost at any horizon, and its weight is scipy's solution; off by default
(the output cost), refused where it cannot be built."""

from __future__ import annotations

import mako_rs as mk
import numpy as np
import pytest
from mako_rs.exceptions import ConfigError
from model_factory import write_model

scipy_linalg = pytest.importorskip("scipy.linalg")

DT, G = 0.05, 10.0
SPEC = mk.SystemSpec("pendulum", 2, 1, u_low=-2.0, u_high=2.0, x_ref=[0.0, 0.0], q=[1.0, 0.1], r=0.01)
SX = np.array([0.3, 1.0])


def _step(x, u, m=1.0, length=1.0):
    th, thd = x
    thd = thd + (3 * G / (2 * length) * np.sin(th) + 3.0 / (m * length**2) * float(u[0])) * DT
    return np.array([th + thd * DT, thd])


def _linear_model(tmp_path):
    """The pendulum linearized at upright, ψ = identity, normalized by SX (u_std 1)."""
    f0, eps = _step(np.zeros(2), [0.0]), 1e-6
    A = np.column_stack([(_step(eps * np.eye(2)[i], [0.0]) - f0) / eps for i in range(2)])
    B = ((_step(np.zeros(2), [eps]) - f0) / eps)[:, None]
    An, Bn = np.diag(1 / SX) @ A @ np.diag(SX), np.diag(1 / SX) @ B
    path = write_model(tmp_path / "lin.safetensors", "pendulum", [(np.eye(2), np.zeros(2))], An[None], Bn[None],
                       np.eye(2)[None], np.zeros(2), SX, np.zeros(1), np.ones(1), metadata={"spec": SPEC.to_json()})
    model = mk.KoopmanModel.load(path)
    # the operators as the engine holds them (float32 in the file)
    a, b, _ = (np.asarray(v, dtype=float) for v in model.mean_operators())
    return model, a, b


def _augmented_lqr(a, b, q, r):
    """State [e; ū_prev − ū_ss], input Δū (the MPC's stage cost penalizes input changes)."""
    n, m = b.shape
    Aa = np.block([[a, b], [np.zeros((m, n)), np.eye(m)]])
    Ba = np.vstack([b, np.eye(m)])
    Qa = np.diag(np.r_[q, np.zeros(m)])
    P = scipy_linalg.solve_discrete_are(Aa, Ba, Qa, np.diag(r))
    K = np.linalg.solve(np.diag(r) + Ba.T @ P @ Ba, Ba.T @ P @ Aa)
    return P, K


@pytest.mark.parametrize("horizon", [2, 5, 16])
def test_the_first_move_is_the_lqr_at_any_horizon(tmp_path, horizon):
    model, a, b = _linear_model(tmp_path)
    q, r = np.array(SPEC.q, dtype=float), np.array(SPEC.r, dtype=float)
    P, K = _augmented_lqr(a, b, q, r)
    x0 = np.array([0.02, -0.03])  # small: the torque bound does not bind
    s0 = np.r_[x0 / SX, 0.0]  # ū_prev = 0 (no u_ref; the data's mean input), ū_ss = 0
    u_lqr = float(-(K @ s0)[0])
    ric = mk.Controller(model, adaptation="none", horizon=horizon, terminal="soft", terminal_cost="riccati")
    u = ric.step(x0)
    assert ric.riccati_weight is not None and ric.riccati_fallbacks == 0
    np.testing.assert_allclose(ric.riccati_weight, P[:2, :2], rtol=1e-8, atol=1e-10)
    assert abs(u[0]) < 1.0
    assert u[0] == pytest.approx(u_lqr, rel=1e-6, abs=1e-9)
    # the output terminal cost at the same horizon is not the LQR (what the test could miss)
    out = mk.Controller(model, adaptation="none", horizon=horizon, terminal="soft")
    assert out.riccati_weight is None
    if horizon < 16:
        assert abs(out.step(x0)[0] - u_lqr) > 1e-3 * abs(u_lqr)


def test_a_closed_loop_follows_the_lqr(tmp_path):
    """On the model itself, 40 steps: the MPC at H = 3 with the Riccati cost is the LQR's loop."""
    model, a, b = _linear_model(tmp_path)
    q, r = np.array(SPEC.q, dtype=float), np.array(SPEC.r, dtype=float)
    _, K = _augmented_lqr(a, b, q, r)
    ctrl = mk.Controller(model, adaptation="none", horizon=3, terminal="soft", terminal_cost="riccati")
    x, s = np.array([0.05, 0.1]) / SX, None
    s = np.r_[x, 0.0]
    for _ in range(40):
        u = ctrl.step(x * SX)[0]
        du = float(-(K @ s)[0])
        assert u == pytest.approx(s[2] + du, rel=1e-6, abs=1e-9)
        x = a @ x + b[:, 0] * u
        s = np.r_[x, u]
    assert np.abs(x).max() < 1e-3


def test_off_by_default_and_bad_values_refused(tmp_path):
    model, _, _ = _linear_model(tmp_path)
    assert mk.controller_option_defaults()["terminal_cost"] == "output"
    assert mk.Controller(model).riccati_weight is None
    with pytest.raises(ConfigError, match="terminal_cost"):
        mk.Controller(model, terminal_cost="lqr")
    with pytest.raises(ConfigError, match="Jacobian"):
        mk.solve_mpc(np.eye(2), np.ones((2, 1)), np.eye(2), np.zeros(2), np.zeros(2), [1.0, 1.0], [1.0], [-1.0], [1.0],
                     terminal_cost="riccati")
