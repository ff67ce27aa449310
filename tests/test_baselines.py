"""The NMPC baselines (python/mako_rs/baselines, issue 18): the CasADi plants against the
Rust plants, the NMPC policies against an independent IPOPT solve of the same problem, and
short closed loops through the evaluation harness (CI: 20-step episodes)."""

from __future__ import annotations

import numpy as np
import pytest

ca = pytest.importorskip("casadi", reason="casadi is not installed (pip install 'mako-rs[baselines]')")

import mako_rs as mk
from mako_rs.baselines import casadi_plants as cp
from mako_rs.baselines import estimation as es
from mako_rs.baselines import nmpc
from mako_rs.evaluation import BASELINES, EvalConfig, evaluate, method_summary

pytestmark = pytest.mark.slow  # CasADi NMPC episodes (make test-fast leaves them out)

SYSTEMS = cp.PLANTS


def _random_case(name: str, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A state near the plant's reset distribution, an input partly outside the box (the
    clip is exercised) and parameters over the training range."""
    info = mk.Plant(name).info
    theta = rng.uniform(info.train_low, info.train_high)
    x = mk.Plant(name).sample_initial_state(int(rng.integers(2**31)))
    x = x * rng.uniform(0.7, 1.3, size=x.shape) + (rng.normal(0, 0.2, x.shape) if name == "cartpole" else 0.0)
    lo, hi = info.u_low, info.u_high
    u = rng.uniform(lo - 0.25 * (hi - lo), hi + 0.25 * (hi - lo))
    return x, u, theta


def _rel_err(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b) / np.maximum(1.0, np.abs(b))))


@pytest.mark.parametrize("name", SYSTEMS)
def test_casadi_plant_one_step_matches_rust(name: str) -> None:
    rng = np.random.default_rng(18)
    f = cp.step(name)
    worst = 0.0
    clipped = 0
    for _ in range(200):
        x, u, theta = _random_case(name, rng)
        info = mk.Plant(name).info
        clipped += bool(np.any((u < info.u_low) | (u > info.u_high)))
        want = mk.Plant(name, theta).step(x, u)
        got = np.asarray(f(x, u, theta)).ravel()
        worst = max(worst, _rel_err(got, want))
    assert clipped > 50  # the clip was exercised
    assert worst < 1e-10, worst


@pytest.mark.parametrize("name", SYSTEMS)
def test_casadi_plant_trajectory_matches_rust(name: str) -> None:
    rng = np.random.default_rng(7)
    info = mk.Plant(name).info
    for _ in range(3):
        x0, _, theta = _random_case(name, rng)
        lo, hi = info.u_low, info.u_high
        us = rng.uniform(lo - 0.1 * (hi - lo), hi + 0.1 * (hi - lo), size=(100, len(lo)))
        if name == "cartpole":  # keep the pole from spinning: small forces around 0
            us = rng.uniform(-3.0, 3.0, size=(100, 1))
        want = mk.Plant(name, theta).simulate(x0, us)
        got = cp.simulate(name, x0, us, theta)
        assert got.shape == want.shape == (101, info.n)
        assert _rel_err(got, want) < 1e-10


def test_grn_state_clip_matches_rust() -> None:
    # a state that the Euler step takes below 0 (m1 large decay is impossible, so start
    # negative): both clip at 0
    x = np.array([-1.0, 0.5, 0.2, -0.3, 1.0, 2.0])
    u = np.array([0.0, 0.5, 0.5])
    want = mk.Plant("grn", [5.0, 5.0]).step(x, u)
    got = np.asarray(cp.step("grn")(x, u, [5.0, 5.0])).ravel()
    assert want[0] == 0.0 and want[3] == 0.0
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


def _independent_first_input(name: str, x: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """MAKO's soft MPC problem (SPEC §5) on the CasADi plant, written out again here:
    single shooting with casadi.Opti, physical inputs scaled inside the cost."""
    sys_ = mk.system(name)
    spec, model = sys_.spec, mk.pretrained(name)
    cfg = mk.controller_config(name, "none").to_dict()
    h, q, r, ew = cfg["horizon"], np.array(cfg["q"]), np.array(cfg["r"]), cfg["end_weight"]
    xm, xs = np.asarray(model.x_mean), np.asarray(model.x_std)
    um, us = np.asarray(model.u_mean), np.asarray(model.u_std)
    rbar = (np.asarray(spec.x_ref) - xm) / xs
    lo, hi = (np.asarray(spec.u_low) - um) / us, (np.asarray(spec.u_high) - um) / us
    opti = ca.Opti()
    ub = opti.variable(sys_.m, h)
    xk = ca.DM(x)
    cost = 0
    uprev = np.zeros(sys_.m)  # a fresh episode: ū_prev = 0 (the spec has no u_ref)
    for t in range(h):
        xk = cp.step_expr(name, xk, um + us * ub[:, t], theta, clip=False)
        e = (xk - xm) / xs - rbar
        w = ew if t == h - 1 else 1.0
        cost += w * ca.sumsqr(ca.sqrt(q) * e)
        prev = uprev if t == 0 else ub[:, t - 1]
        cost += ca.sumsqr(ca.sqrt(r) * (ub[:, t] - prev))
    opti.minimize(cost)
    opti.subject_to(opti.bounded(np.tile(lo[:, None], (1, h)), ub, np.tile(hi[:, None], (1, h))))
    opti.set_initial(ub, np.zeros((sys_.m, h)))
    opti.solver("ipopt", {"print_time": False, "expand": True},
                {"print_level": 0, "sb": "yes", "tol": 1e-10, "max_iter": 500})
    sol = opti.solve()
    return um + us * np.atleast_1d(np.asarray(sol.value(ub[:, 0])).ravel())


FIXED_STATE = {
    "cartpole": np.array([0.4, 0.0, 0.05, 0.0]),
    "grn": np.array([2.0, 1.0, 3.0, 1.5, 4.0, 0.5]),
    # 5 K above the set point's temperatures: the first inputs lie inside the box
    "reactor_separator": mk.Plant("reactor_separator").x_s + np.array([0, 0, 5.0, 0, 0, 5.0, 0, 0, 5.0]),
}


@pytest.mark.parametrize("name", SYSTEMS)
def test_nmpc_first_input_matches_independent_solve(name: str) -> None:
    sys_ = mk.system(name)
    setting = np.asarray(sys_.settings[0])  # a grid corner, not the nominal Θ
    nominal = mk.Plant(name).info.nominal_params
    assert not np.allclose(setting, nominal)
    x = FIXED_STATE[name]
    width = np.asarray(sys_.spec.u_high) - np.asarray(sys_.spec.u_low)
    u_oracle = nmpc.nmpc_oracle(sys_)(setting).step(x)
    u_nominal = nmpc.nmpc_nominal(sys_)(setting).step(x)
    want_oracle = _independent_first_input(name, x, setting)
    want_nominal = _independent_first_input(name, x, nominal)
    assert np.all(np.abs(u_oracle - want_oracle) <= 1e-4 * width), (u_oracle, want_oracle)
    assert np.all(np.abs(u_nominal - want_nominal) <= 1e-4 * width), (u_nominal, want_nominal)
    # the two problems differ (Θ matters at this state), so the comparison tells them apart
    assert np.any(np.abs(want_oracle - want_nominal) > 1e-2 * width)


def test_theta_schedule_matches_the_loop() -> None:
    """The oracle's Θ schedule equals the one the Rust loop applies (recorded `params`)."""
    scenario = [{"name": "param_step", "to": [7.0, 3.0], "at": 0.5}, {"name": "param_drift", "to": [5.0, 5.0]}]
    cfg = EvalConfig("grn", methods=("mako_frozen",), settings=((3.0, 7.0),), episodes=1, steps=20,
                     scenario=scenario)
    ep = evaluate(cfg, progress=False)["results"]["mako_frozen"][0][0]
    sched = nmpc.theta_schedule(scenario, 20)
    got = np.array([sched(np.array([3.0, 7.0]), k) for k in range(20)])
    np.testing.assert_allclose(got, np.asarray(ep["params"]), rtol=0, atol=1e-12)
    assert nmpc.theta_schedule({"name": "measurement_noise", "sigma": 0.1}, 20) is None


# 20 steps are too short for the reactor to settle: the collapse diagnosis (tail cost) is
# about full episodes, not this smoke run
@pytest.mark.filterwarnings("ignore::mako_rs._diagnose.CollapseWarning")
@pytest.mark.parametrize("name", SYSTEMS)
def test_baselines_control_a_short_episode(name: str) -> None:
    methods = ("nmpc_oracle", "nmpc_nominal", "nmpc_oracle_h64")
    assert set(methods) <= set(BASELINES)
    sys_ = mk.system(name)
    cfg = EvalConfig(name, methods=methods, settings=(tuple(sys_.settings[0]),), episodes=1, steps=20,
                     noise=False)
    ev = evaluate(cfg, progress=False)
    lo, hi = np.asarray(sys_.spec.u_low), np.asarray(sys_.spec.u_high)
    costs = {}
    for method in methods:
        (ep,) = ev["results"][method][0]
        assert ep["error"] is None and not ep["terminated"] and not ep["diverged"]
        u = np.asarray(ep["inputs"])
        assert u.shape == (20, sys_.m) and np.all(u >= lo) and np.all(u <= hi)
        assert np.isfinite(ep["total_cost"])
        costs[method] = method_summary(ev, method)["median_cost"]
    print(name, costs)


def test_policy_falls_back_and_carries_the_last_input() -> None:
    import dataclasses

    sys_ = mk.system("cartpole")
    pb = nmpc.problem(sys_)
    x = FIXED_STATE["cartpole"]
    # IPOPT stopped after one iteration does not succeed: with no plan yet the policy holds
    # the last input (ū_prev = 0 at the start, i.e. the model's u_mean), and counts it
    starved = nmpc.NmpcPolicy(nmpc.Solver(dataclasses.replace(pb, max_iter=1)), [0.1, 0.5])
    u = starved.step(x)
    assert starved.failures == 1
    np.testing.assert_allclose(u, pb.u_mean, rtol=0, atol=1e-12)
    # a solved step, then reset(): the plan is forgotten, ū_prev is the applied input (the
    # spec has no u_ref), so the first-move penalty starts from it as MAKO's controller does
    pol = nmpc.NmpcPolicy(nmpc.Solver(pb), [0.1, 0.5])
    u = pol.step(x)
    assert pol.failures == 0 and pol.plan is not None
    pol.reset()
    assert pol.plan is None and pol.k == 0
    np.testing.assert_allclose(pb.u_mean + pb.u_std * pol.ubar_prev, u, rtol=1e-12)


def test_compiled_nlp_is_the_same_problem_and_cached(tmp_path, monkeypatch: pytest.MonkeyPatch) -> None:
    """method_options {"compile": true}: the NLP's functions compiled to C give the plan of
    the interpreted NLP; a second build loads the cached library without compiling."""
    import dataclasses
    import subprocess

    monkeypatch.setenv("MAKO_CACHE_DIR", str(tmp_path))
    cfg = EvalConfig("cartpole", method_options={"nmpc_oracle": {"compile": True}})
    solver = nmpc.nmpc_oracle("cartpole", cfg)((0.1, 0.5)).solver
    assert solver.pb.compile and list(tmp_path.glob("nmpc/*.so"))
    plain = nmpc.Solver(dataclasses.replace(solver.pb, compile=False))
    x, theta = FIXED_STATE["cartpole"], np.array([0.15, 0.75])
    got, want = solver.solve(x, np.zeros(1), theta), plain.solve(x, np.zeros(1), theta)
    assert got[2] and want[2]
    np.testing.assert_allclose(got[0], want[0], rtol=0, atol=1e-9)
    calls = []
    real_run = subprocess.run
    monkeypatch.setattr(subprocess, "run", lambda *a, **k: calls.append(a) or real_run(*a, **k))
    nmpc.Solver(solver.pb)
    assert calls == []  # the cached library
    # no compiler: a warning, and the interpreted NLP
    monkeypatch.setenv("CC", "no-such-compiler-here")
    with pytest.warns(RuntimeWarning, match="no C compiler"):
        fallback = nmpc.Solver(dataclasses.replace(solver.pb, horizon=8))
    assert fallback.solve(x, np.zeros(1), theta)[2]


# nmpc_adaptive (python/mako_rs/baselines/estimation.py): the NMPC with Θ from an EKF


@pytest.mark.filterwarnings("ignore::mako_rs._diagnose.CollapseWarning")
@pytest.mark.parametrize("name", SYSTEMS)
def test_nmpc_adaptive_controls_a_short_episode(name: str) -> None:
    assert BASELINES["nmpc_adaptive"] == "mako_rs.baselines.estimation:nmpc_adaptive"
    sys_ = mk.system(name)
    cfg = EvalConfig(name, methods=("nmpc_adaptive",), settings=(tuple(_corner(name)),), episodes=1, steps=20)
    ev = evaluate(cfg, progress=False)
    (ep,) = ev["results"]["nmpc_adaptive"][0]
    assert ep["error"] is None and not ep["terminated"] and not ep["diverged"]
    u = np.asarray(ep["inputs"])
    lo, hi = np.asarray(sys_.spec.u_low), np.asarray(sys_.spec.u_high)
    assert u.shape == (20, sys_.m) and np.all(u >= lo) and np.all(u <= hi)
    assert np.isfinite(ep["total_cost"]) and np.all(np.isfinite(ep["costs"]))


def _corner(name: str) -> np.ndarray:
    """The grid's first corner (a setting away from the nominal Θ)."""
    settings = mk.system(name).settings
    assert settings is not None
    return np.asarray(settings[0], dtype=float)


def _ekf(name: str, **kw: object) -> es.AugmentedEkf:
    return es.AugmentedEkf(name, mk.pretrained(name).x_std, nmpc.cp_nominal(name), **kw)  # type: ignore[arg-type]


@pytest.mark.parametrize("name", SYSTEMS)
def test_ekf_prediction_matches_the_plant(name: str) -> None:
    """The filter's process model (state part, and its Jacobian) is the Rust plant's step."""
    rng = np.random.default_rng(3)
    ekf = _ekf(name)
    info = mk.Plant(name).info
    for _ in range(20):
        x, u, theta = _random_case(name, rng)
        u = np.clip(u, info.u_low, info.u_high)  # the policy applies inputs inside the box
        ekf.reset_theta(theta)
        ekf.start(x)
        zm, pm, F = ekf.predict(u)
        np.testing.assert_allclose(ekf.theta, theta, rtol=1e-14)
        assert _rel_err(zm[: info.n] * ekf.xs, mk.Plant(name, theta).step(x, u)) < 1e-10
        np.testing.assert_allclose(zm[info.n:] * ekf.ts, theta, rtol=1e-14)  # Θ⁺ = Θ (+ w)
        # the Jacobian against central differences of the scaled map
        z0, eps = ekf.zb.copy(), 1e-6
        fd = np.column_stack([(np.asarray(ekf.f(z0 + eps * e, u)[0]).ravel()
                               - np.asarray(ekf.f(z0 - eps * e, u)[0]).ravel()) / (2 * eps)
                              for e in np.eye(len(z0))])
        np.testing.assert_allclose(F, fd, rtol=1e-5, atol=1e-6)
        assert np.allclose(pm, pm.T)


@pytest.mark.parametrize("name", ["grn", "reactor_separator"])
def test_ekf_estimate_converges_off_nominal(name: str) -> None:
    """From the nominal Θ, with the plant's process noise and random inputs, Θ̂ ends up
    much closer to a grid corner's Θ than the nominal Θ is; P stays symmetric PD."""
    theta, nominal = _corner(name), nmpc.cp_nominal(name)
    info = mk.Plant(name).info
    width = np.asarray(info.train_high) - np.asarray(info.train_low)
    rng = np.random.default_rng(11)

    def run(iterations: int) -> float:
        ekf = _ekf(name, iterations=iterations)
        plant = mk.Plant(name, theta, noise=True, seed=5)
        x = plant.sample_initial_state(2)
        ekf.start(x)
        for _ in range(30):
            u = rng.uniform(info.u_low, info.u_high) if name == "grn" else info.u_high / 1.5 * rng.uniform(0.9, 1.1, 3)
            x = plant.step(x, u)
            assert ekf.update(u, x)
            assert np.allclose(ekf.P, ekf.P.T, rtol=0, atol=0)
            assert np.min(np.linalg.eigvalsh(ekf.P)) > 0
            assert np.all(ekf.theta >= ekf.lo) and np.all(ekf.theta <= ekf.hi)
        return float(np.linalg.norm((ekf.theta - theta) / width) / np.linalg.norm((nominal - theta) / width))

    assert run(es.ITERATIONS) < 0.01
    if name == "grn":  # the plain EKF: the first steps' linearization error stays (docstring)
        assert run(1) > 0.02


def test_nmpc_adaptive_estimates_in_closed_loop_and_carries_theta_over() -> None:
    """The cartpole in closed loop under the policy (noise-free: the cartpole has none):
    Θ̂ reaches the true Θ; reset() keeps Θ̂ (the cold_start scenario does not); a setting far
    outside the training range leaves Θ̂ on the box's edge."""
    name, theta = "cartpole", np.array([0.05, 0.25])
    factory = es.nmpc_adaptive(name)
    pol = factory(tuple(theta))
    plant = mk.Plant(name, theta)
    x = FIXED_STATE[name]
    for _ in range(15):
        x = plant.step(x, pol.step(x))
    np.testing.assert_allclose(pol.theta_hat[0], nmpc.cp_nominal(name))
    assert np.max(np.abs(pol.theta_hat[-1] - theta) / theta) < 1e-3, pol.theta_hat[-1]
    last = pol.ekf.theta.copy()
    pol.reset()
    pol.step(FIXED_STATE[name])
    assert pol.episode_starts == [0, 15]
    np.testing.assert_array_equal(pol.theta_hat[15], last)
    cold = es.nmpc_adaptive(name, EvalConfig(name, scenario={"name": "cold_start"}))(tuple(theta))
    cold.ekf.reset_theta(theta)
    cold.reset()
    np.testing.assert_allclose(cold.ekf.theta, nmpc.cp_nominal(name))
    # GRN with K = 20 (box: K ≤ 9.5): Θ̂ pinned at the box's edge, not beyond
    ekf = _ekf("grn")
    plant = mk.Plant("grn", [20.0, 5.0])
    x = np.array([2.0, 1.0, 3.0, 0.5, 0.5, 0.5])
    ekf.start(x)
    for _ in range(5):
        u = np.array([0.3, 0.6, 0.2])
        x = plant.step(x, u)
        ekf.update(u, x)
    assert ekf.theta[0] == pytest.approx(ekf.hi[0])


def test_nmpc_imposes_the_mpcs_limits_as_path_constraints() -> None:
    # the cartpole at 0.4 m heading out, a track of 0.45 m and a rate limit: the plan keeps
    # both (the free plan passes the track), and the first move is limited against ū_prev
    from mako_rs.baselines._problem import problem
    from mako_rs.evaluation import EvalConfig

    x = np.array([0.4, 0.3, 0.05, 0.0])
    setting = np.asarray(mk.system("cartpole").settings[0])
    free = nmpc.Solver(problem("cartpole", None))
    _, xb_free, ok, _ = free.solve(x, np.zeros(1), setting)
    pb_free = free.pb
    assert ok and np.max(pb_free.x_mean[0] + pb_free.x_std[0] * xb_free[:, 0]) > 0.45
    inf = float("inf")
    cfg = EvalConfig(system="cartpole", controller={"x_low": [-0.45, -inf, -inf, -inf], "x_high": [0.45, inf, inf, inf],
                                                    "du_max": [3.0]})
    lim = nmpc.Solver(problem("cartpole", cfg))
    ub, xb, ok, _ = lim.solve(x, np.zeros(1), setting)
    pb = lim.pb
    assert ok
    assert np.max(pb.x_mean[0] + pb.x_std[0] * xb[:, 0]) <= 0.45 + 1e-6
    u = pb.u_mean + pb.u_std * ub[:, 0]
    u_prev = pb.u_mean[0]  # ū_prev = 0
    assert np.max(np.abs(np.diff(np.concatenate([[u_prev], u])))) <= 3.0 + 1e-6
    # off: the bounds are not imposed
    off = nmpc.Solver(problem("cartpole", EvalConfig(system="cartpole", controller={**cfg.controller, "state_constraints": "off", "du_max": []})))
    assert off.pb.x_high is None and off.pb.du_max is None
