"""Controller, the pure kernels and the parallel closed loop, on a linearized cartpole model
(an exact-width Koopman model written without the training package); noisy episodes of the
shipped models identical across runs and thread counts."""

import mako_rs as mk
import numpy as np
import pytest
from mako_rs import _core
from mako_rs import exceptions as ex
from model_factory import linear_cartpole_model


@pytest.fixture(scope="module")
def lin_model(tmp_path_factory):
    return mk.KoopmanModel.load(linear_cartpole_model(tmp_path_factory.mktemp("m") / "lin.safetensors"))


@pytest.mark.parametrize("adaptation", ["none", "nominal", "robust"])
def test_linear_model_keeps_cartpole_up(lin_model, adaptation):
    ctrl = mk.Controller(lin_model, "cartpole", adaptation=adaptation)
    plant = mk.Plant("cartpole", [0.1, 0.5])
    x = np.array([0.5, 0.0, 0.05, 0.0])
    for _ in range(250):
        u = ctrl.step(x)
        assert -20.0 <= u[0] <= 20.0
        x = plant.step(x, u)
        assert not plant.terminated(x)
    assert abs(x[2]) < 0.01
    rep = ctrl.last_step
    assert rep["problem"] in ("hard", "soft") and rep["status"] in ("Solved", "AlmostSolved")
    for key in ("t_encode", "t_adapt", "t_build", "t_solve", "iterations"):
        assert rep[key] >= 0


def test_adaptation_changes_operators_and_reset(lin_model):
    ctrl = mk.Controller(lin_model, "cartpole", adaptation="nominal", carry_over=False)
    A0, _B0, _C0 = lin_model.mean_operators()
    plant = mk.Plant("cartpole", [0.2, 1.0])  # far from the linearization point's params
    x = np.array([0.2, 0.0, 0.05, 0.0])
    for _ in range(20):
        x = plant.step(x, ctrl.step(x))
    A, _B, _C = ctrl.operators()
    assert not np.allclose(A, A0)
    ctrl.reset()
    np.testing.assert_allclose(ctrl.operators()[0], A0)
    frozen = mk.Controller(lin_model, "cartpole", adaptation="none")
    frozen.step(x)
    frozen.step(x)
    np.testing.assert_array_equal(frozen.operators()[0], A0)


def test_controller_bad_input(lin_model):
    ctrl = mk.Controller(lin_model, "cartpole")
    with pytest.raises(ex.NonFiniteError):
        ctrl.step([0.0, np.nan, 0.0, 0.0])
    with pytest.raises(ex.ShapeError):
        ctrl.step([0.0, 0.0])
    with pytest.raises(ex.ShapeError):
        mk.Controller(lin_model, "grn")
    with pytest.raises(ex.ConfigError):
        mk.Controller(lin_model, "cartpole", adaptation="magic")
    with pytest.raises(ex.InvalidParameterError):
        mk.Controller(lin_model, "cartpole", alpha=2.5)
    with pytest.raises(ex.ShapeError):
        mk.Controller(lin_model, "cartpole", q=[1.0, 2.0])


def test_adapt_kernel_matches_equations():
    rng = np.random.default_rng(0)
    h, m, n = 5, 2, 3
    A, B, C = rng.normal(size=(h, h)), rng.normal(size=(h, m)), rng.normal(size=(n, h))
    g0, u0, g1, x1 = rng.normal(size=h), rng.normal(size=m), rng.normal(size=h), rng.normal(size=n)
    alpha = 1.5
    X = np.concatenate([g0, u0])
    gt = g1 - (A @ g0 + B @ u0)
    xt = x1 - C @ g1
    lam = min((2 - alpha) / (X @ X), (2 - alpha) / (g1 @ g1))
    A2, B2, C2 = mk.adapt(A, B, C, g0, u0, g1, x1, alpha)
    np.testing.assert_allclose(A2, A + lam * np.outer(gt, g0), rtol=1e-12)
    np.testing.assert_allclose(B2, B + lam * np.outer(gt, u0), rtol=1e-12)
    np.testing.assert_allclose(C2, C + lam * np.outer(xt, g1), rtol=1e-12)
    # robust law with a ball bigger than the residuals: nothing changes
    A3, _B3, C3 = mk.adapt(A, B, C, g0, u0, g1, x1, alpha, noise=("ball", 1e6, 1e6))
    np.testing.assert_array_equal(A3, A)
    np.testing.assert_array_equal(C3, C)
    # degenerate data stays finite
    A4, _B4, C4 = mk.adapt(A, B, C, np.zeros(h), np.zeros(m), np.zeros(h), x1, alpha)
    assert np.all(np.isfinite(A4)) and np.all(np.isfinite(C4))


def test_solve_mpc_respects_bounds_and_reports():
    rng = np.random.default_rng(1)
    h, m, n = 6, 2, 3
    A = 0.9 * np.eye(h) + 0.05 * rng.normal(size=(h, h))
    B, C = rng.normal(size=(h, m)), rng.normal(size=(n, h))
    U, info = mk.solve_mpc(A, B, C, rng.normal(size=h), 5 * np.ones(n), np.ones(n), 0.01 * np.ones(m),
                           -0.3, 0.3, horizon=8, terminal="hard_then_soft")
    assert U.shape == (8, m)
    assert np.all(U <= 0.3 + 1e-7) and np.all(U >= -0.3 - 1e-7)
    assert info["problem"] == "soft" and info["hard_status"] is not None
    U2, info2 = mk.solve_mpc(A, B, C, np.zeros(h), np.zeros(n), np.ones(n), np.ones(m), -1, 1,
                             terminal="soft")
    np.testing.assert_allclose(U2, 0.0, atol=1e-6)
    assert info2["hard_status"] is None


def _jobs(n_jobs=3, episodes=2, steps=60):
    jobs = []
    for j in range(n_jobs):
        x0s = np.stack([mk.Plant("cartpole").sample_initial_state(100 * j + e) for e in range(episodes)])
        jobs.append((np.array([0.05 + 0.05 * j, 0.5]), x0s, episodes, steps, j))
    return jobs


def _run(model, cfg, jobs, **kw):
    eps, cancelled = _core.run_batch("cartpole", (model._inner, cfg), jobs, seed=7, **kw)
    assert not cancelled
    return eps


def test_closed_loop_deterministic_across_threads(lin_model):
    cfg = mk.controller_config("cartpole", "robust")
    a = _run(lin_model, cfg, _jobs(), noise=True, threads=1)
    b = _run(lin_model, cfg, _jobs(), noise=True, threads=2)
    assert len(a) == 3 and all(len(r) == 2 for r in a)
    for ra, rb in zip(a, b):
        for ea, eb in zip(ra, rb):
            np.testing.assert_array_equal(ea["states"], eb["states"])
            np.testing.assert_array_equal(ea["inputs"], eb["inputs"])
            assert ea["total_cost"] == eb["total_cost"]
    ep = a[0][0]
    assert ep["states"].shape == (61, 4) and ep["inputs"].shape == (60, 1) and ep["costs"].shape == (60,)
    assert not ep["terminated"] and len(ep["problem"]) == 60


def test_closed_loop_matches_python_loop(lin_model):
    """The Rust loop does what a Python loop over Controller.step and Plant.step does."""
    cfg = mk.controller_config("cartpole", "nominal")
    x0 = mk.Plant("cartpole").sample_initial_state(3)
    res = _run(lin_model, cfg, [(np.array([0.1, 0.5]), x0[None], 1, 40, 0)], noise=False)
    ctrl = mk.Controller(lin_model, "cartpole", adaptation="nominal")
    plant = mk.Plant("cartpole", [0.1, 0.5])
    x = x0
    for k in range(40):
        x = plant.step(x, ctrl.step(x))
    np.testing.assert_allclose(res[0][0]["states"][-1], x, rtol=1e-12, atol=1e-12)


def test_early_termination(lin_model):
    cfg = mk.controller_config("cartpole", "none", q=[0.0, 0.0, 0.0, 0.0], r=[1.0])
    x0 = np.array([[0.0, 0.0, 0.3, 0.0]])
    res = _run(lin_model, cfg, [(np.array([0.1, 0.5]), x0, 1, 250, 0)], noise=False)
    ep = res[0][0]
    assert ep["terminated"] and ep["costs"][-1] == 100.0 and len(ep["costs"]) < 250


@pytest.mark.slow
@pytest.mark.parametrize("system", ["grn", "reactor_separator"])
def test_noisy_episodes_identical_across_runs_and_thread_counts(system):
    from mako_rs import _core
    from mako_rs.evaluation import initial_states

    model = mk.pretrained(system)
    cfg = mk.controller_config(system, "robust")
    info = mk.system_info(system)
    jobs = [(np.asarray(p, float), initial_states(system, 2, 1), 2, 60, i) for i, p in enumerate(info.eval_grid[:4])]

    def run(jobs, threads, seed=7):
        return _core.run_batch(system, (model._inner, cfg), jobs, seed=seed, noise=True, threads=threads)[0]

    runs = [run(jobs, t) for t in (1, 2, 2)]
    for other in runs[1:]:
        for ja, jb in zip(runs[0], other):
            for a, b in zip(ja, jb):
                np.testing.assert_array_equal(a["states"], b["states"])
                np.testing.assert_array_equal(a["inputs"], b["inputs"])
    # and the noise is really on: two seeds differ
    other_seed = run(jobs[:1], 1, seed=99)
    assert not np.array_equal(other_seed[0][0]["states"], runs[0][0][0]["states"])


def test_weights_in_physical_units_convert_with_the_models_scales():
    """Issue 35: q and r are on normalized coordinates, known only after collection."""
    model = mk.pretrained("grn")
    qp = [0.0, 0.0, 0.0, 2.0, 0.0, 0.0]
    a = mk.Controller(model, adaptation="none", q_physical=qp, r_physical=0.5)
    b = mk.Controller(model, adaptation="none", q=list(np.array(qp) * np.asarray(model.x_std) ** 2),
                      r=list(0.5 * np.asarray(model.u_std) ** 2))
    assert a.config_dict()["q"] == b.config_dict()["q"] and a.config_dict()["r"] == b.config_dict()["r"]
    x = np.full(6, 2.0)
    np.testing.assert_array_equal(a.step(x), b.step(x))
    with pytest.raises(ex.ConfigError, match="not both"):
        mk.Controller(model, adaptation="none", q=[1.0] * 6, q_physical=qp)
    with pytest.raises(ex.ConfigError, match="q_physical"):
        mk.Controller(model, adaptation="none", q_physical=[-1.0] * 6)
    with pytest.raises(ex.ConfigError, match="normalization"):
        mk.controller_config("grn", "none", q_physical=qp)


def test_input_cost_adds_the_inputs_own_weight_to_the_mpc_objective():
    """Issue 35: the MPC penalized input changes only, so its objective could not be a
    plant's own quadratic cost with an input term (an LQR's)."""
    rng = np.random.default_rng(3)
    h, n, m, H = 4, 2, 2, 3
    A = 0.5 * rng.normal(size=(h, h))
    B = rng.normal(size=(h, m))
    C = rng.normal(size=(n, h))
    g0, r = rng.normal(size=h), rng.normal(size=n)
    q, R, c, up, ew = np.array([1.0, 0.5]), np.array([0.2, 0.1]), np.array([0.3, 0.7]), rng.normal(size=m), 2.0

    def dense(cost):  # the documented objective, minimized without the (wide) box
        def J(U):
            U = U.reshape(H, m)
            g, total, prev = g0.copy(), 0.0, up
            for t in range(H):
                total += np.sum(R * (U[t] - prev) ** 2) + (np.sum(cost * U[t] ** 2) if cost is not None else 0.0)
                prev = U[t]
                g = A @ g + B @ U[t]
                e = C @ g - r
                total += (ew if t == H - 1 else 1.0) * np.sum(q * e**2)
            return total
        # J is quadratic: its minimizer from the gradient and Hessian by differences
        d = H * m
        E = np.eye(d)
        Hm = np.array([[J(E[i] + E[j]) - J(E[i]) - J(E[j]) + J(np.zeros(d)) for j in range(d)] for i in range(d)])
        gr = np.array([J(E[i]) - J(-E[i]) for i in range(d)]) / 2
        return np.linalg.solve(Hm, -gr).reshape(H, m)

    for cost in (None, c):
        opts = {} if cost is None else {"input_cost": list(cost)}
        U, rep = mk.solve_mpc(A, B, C, g0, r, q, R, [-1e3] * m, [1e3] * m, up, horizon=H, terminal="soft",
                              end_weight=ew, **opts)
        np.testing.assert_allclose(U, dense(cost), rtol=1e-6, atol=1e-8)
    with pytest.raises(ex.MakoError, match="input_cost"):
        mk.solve_mpc(A, B, C, g0, r, q, R, [-1.0] * m, [1.0] * m, horizon=H, input_cost=[-1.0, 0.0])
