"""State bounds and input-rate limits in the MPC (crates/mako-core/src/mpc/constraints.rs),
from Python: bad specifications refused before any work, the plan within hard bounds,
limits that do not bind changing nothing, rate limits in closed loop, ``stay_in_data`` and
the reports' violation columns."""

from __future__ import annotations

import mako_rs as mk
import numpy as np
import pytest
from mako_rs import exceptions as ex
from mako_rs.evaluation import summarize
from mako_rs.evaluation.metrics import limit_metrics, method_summary

INF = np.inf


def _spec(**kw):
    return mk.SystemSpec("t", state_dim=2, input_dim=1, u_low=-1.0, u_high=1.0, x_ref=[0.0, 0.0],
                         q=[1.0, 1.0], r=0.1, **kw)


@pytest.mark.parametrize("kw, kind, words", [
    ({"x_low": [2.0, 0.0], "x_high": [1.0, 1.0]}, ex.ConfigError, "x_low[0] = 2 > x_high[0] = 1"),
    ({"x_low": [np.nan, 0.0]}, ex.NonFiniteError, "x_low[0] = nan"),
    ({"x_high": [1.0, np.nan]}, ex.NonFiniteError, "x_high[1] = nan"),
    ({"du_max": -1.0}, ex.InvalidParameterError, "du_max[0] = -1"),
    ({"x_low": [0.0, 0.0, 0.0]}, ex.ShapeError, "x_low"),
    ({"du_max": [1.0, 2.0]}, ex.ShapeError, "du_max"),
    ({"x_low": [0.5, -INF]}, ex.ConfigError, "set point x_ref[0] = 0 lies outside the state bounds"),
    ({"x_high": [INF, -0.5]}, ex.ConfigError, "set point x_ref[1] = 0 lies outside"),
    ({"state_constraints": "firm"}, ex.ConfigError, "soft, hard, off"),
    ({"constraint_weight": 0.0}, ex.InvalidParameterError, "constraint_weight"),
])
def test_bad_limits_are_one_clear_error(kw, kind, words):
    with pytest.raises(kind) as e:
        _spec(**kw)
    assert words in str(e.value)
    assert "\n" not in str(e.value)


def test_bad_limits_as_controller_options_are_refused_too():
    model = mk.pretrained("cartpole")
    for kw, words in [({"x_low": [1.0, -INF, -INF, -INF], "x_high": [0.5, INF, INF, INF]}, "x_low[0] = 1 > x_high[0]"),
                      ({"du_max": [-2.0]}, "du_max[0] = -2"),
                      ({"x_low": [0.1, -INF, -INF, -INF]}, "set point x_ref[0] = 0 lies outside"),
                      ({"x_low": [float("nan"), 0, 0, 0]}, "x_low")]:
        with pytest.raises(ex.MakoError) as e:
            mk.Controller(model, adaptation="none", **kw)
        assert words in str(e.value), str(e.value)


def test_spec_json_keeps_infinite_bounds():
    spec = _spec(x_high=[1.0, INF], x_low=[-INF, -2.0], du_max=0.25, state_constraints="hard")
    assert spec.x_high == (1.0, INF) and spec.x_low == (-INF, -2.0) and spec.du_max == (0.25,)
    back = mk.SystemSpec.from_json(spec.to_json())
    assert back == spec
    assert '"inf"' in spec.to_json() and "Infinity" not in spec.to_json()


def _random_model(seed, h=5, m=2, n=3):
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(h, h)))
    return 0.95 * q, rng.normal(size=(h, m)) * 0.5, rng.normal(size=(n, h)) / np.sqrt(h), rng


def _rollout(a, b, c, g0, u):
    g, ys = np.array(g0, dtype=float), []
    for ut in u:
        g = a @ g + b @ ut
        ys.append(c @ g)
    return np.array(ys)


def test_hard_state_bounds_hold_in_the_plan():
    bound = 0
    for seed in range(30):
        a, b, c, rng = _random_model(seed)
        g0, r = rng.normal(size=5) * 1.5, rng.normal(size=3) * 0.3
        q, rw, lo, hi = [1.0, 0.5, 1.0], [0.05, 0.05], [-1.0, -1.0], [1.0, 1.0]
        u, _ = mk.solve_mpc(a, b, c, g0, r, q, rw, lo, hi, horizon=10)
        ys = _rollout(a, b, c, g0, u)
        cap = float(np.max(ys[:, 0])) - 0.3 * float(np.ptp(ys[:, 0]))
        cap = max(cap, float(ys[0, 0]) + 0.01, float(r[0]) + 0.01)
        u2, info = mk.solve_mpc(a, b, c, g0, r, q, rw, lo, hi, horizon=10, x_high=[cap, INF, INF],
                                state_constraints="hard")
        if info["state_softened"]:
            continue
        ys2 = _rollout(a, b, c, g0, u2)
        assert np.max(ys2[:, 0]) <= cap + 1e-6 * (1 + abs(cap)), seed
        assert np.all(u2 >= -1 - 1e-12) and np.all(u2 <= 1 + 1e-12)
        bound += bool(info["constrained"])
    assert bound >= 10, bound


def test_limits_that_do_not_bind_change_nothing_in_closed_loop():
    kw = dict(settings=[[0.1, 0.5]], methods=("mako_auto", "mako_robust"), episodes=2, progress=False)
    ev0 = mk.run_episodes("cartpole", **kw)
    ev1 = mk.run_episodes("cartpole", controller={"x_low": [-1e3] * 4, "x_high": [1e3] * 4, "du_max": [1e3]}, **kw)
    for method in kw["methods"]:
        for e0, e1 in zip(ev0["results"][method][0], ev1["results"][method][0]):
            assert np.array_equal(e0["states"], e1["states"]) and np.array_equal(e0["inputs"], e1["inputs"])
            assert not np.any(e1["constrained"])


def test_rate_limit_holds_in_closed_loop_and_is_reported():
    ev = mk.run_episodes("cartpole", settings=[[0.1, 0.5]], methods=("mako_frozen",), episodes=3,
                         controller={"du_max": [2.0]}, progress=False)
    for e in ev["results"]["mako_frozen"][0]:
        assert np.max(np.abs(np.diff(np.asarray(e["inputs"]), axis=0))) <= 2.0 + 1e-9
    row = summarize(ev)[0]
    assert 0.0 < row["rate_limit_frac"] < 1.0 and row["violation_steps"] == 0
    assert method_summary(ev, "mako_frozen")["rate_limit_frac"] == row["rate_limit_frac"]
    free = mk.run_episodes("cartpole", settings=[[0.1, 0.5]], methods=("mako_frozen",), episodes=1, progress=False)
    assert "rate_limit_frac" not in summarize(free)[0]  # no limits: the old columns only


def test_limit_metrics_by_hand():
    eps = [{"states": [[5.0, 0.0], [1.5, 0.0], [0.5, -3.0], [0.0, 0.0]], "inputs": [[0.0], [1.0], [1.5]]}]
    lim = (np.array([-INF, -2.0]), np.array([1.0, INF]), np.array([1.0]))
    out = limit_metrics(eps, lim)
    # the start (5.0) does not count; 1.5 > 1 by 0.5 (state 0), -3 < -2 by 1 (state 1)
    assert out == {"violation_max": 1.0, "violation_state": 1, "violation_steps": 2, "rate_limit_frac": 0.5}


def test_stay_in_data_bounds_the_states_by_the_data_range():
    model = mk.pretrained("cartpole")
    rng = model.metadata["data_range"]
    cfg = mk.controller_config("cartpole", "none", model, stay_in_data=True).to_dict()
    ref = mk.system_spec("cartpole").x_ref
    assert cfg["x_low"] == [min(a, r) for a, r in zip(rng["x_min"], ref)]
    assert cfg["x_high"] == [max(a, r) for a, r in zip(rng["x_max"], ref)]
    # intersected with bounds given
    cfg = mk.controller_config("cartpole", "none", model, stay_in_data=True, x_high=[0.2, INF, INF, INF]).to_dict()
    assert cfg["x_high"][0] == 0.2 and cfg["x_high"][1] == max(rng["x_max"][1], ref[1])
    with pytest.raises(ex.ConfigError, match="data_range"):
        mk.controller_config("cartpole", "none", None, stay_in_data=True)


def test_the_constrained_episode_figure_picks_the_farthest_crossing(tmp_path):
    pytest.importorskip("matplotlib")
    from mako_rs import plotting

    lim = {"x_low": [-0.2, -INF, -INF, -INF], "x_high": [0.2, INF, INF, INF]}
    kw = dict(settings=[[0.1, 0.5]], methods=("mako_frozen",), episodes=3, progress=False,
              x0s=[[0.1, 0.0, 0.05, 0.0], [0.05, 0.0, 0.0, 0.0], [0.15, 0.0, -0.05, 0.0]])
    evs = {"free": mk.run_episodes("cartpole", controller={**lim, "state_constraints": "off"}, **kw),
           "soft": mk.run_episodes("cartpole", controller=lim, **kw)}
    reach = [np.abs(np.asarray(e["states"])[1:, 0]).max() for e in evs["free"]["results"]["mako_frozen"][0]]
    where = plotting.constrained_episode(evs, "mako_frozen", lim, tmp_path / "c.png")
    assert where == (0, int(np.argmax(reach)))
    assert (tmp_path / "c.png").stat().st_size > 10_000


def _objective(a, b, c, g0, r, q, rw, u_prev, u, x_lo, x_hi, weight, end_weight=1.0):
    """The soft MPC problem's objective (docs/spec.md §5 and the soft rows' penalty) by
    direct rollout: an independent statement of what solve_mpc minimizes."""
    ys = _rollout(a, b, c, g0, u)
    e = ys - r
    j = float(np.sum(q * e[:-1] ** 2)) + end_weight * float(np.sum(q * e[-1] ** 2))
    du = np.diff(np.vstack([u_prev, u]), axis=0)
    j += float(np.sum(rw * du ** 2))
    eps = np.maximum(0.0, np.maximum(ys - x_hi, x_lo - ys)).max(axis=0)
    return j + weight * float(np.sum(eps + eps ** 2))


def test_soft_rows_agree_with_an_independent_nlp_solver():
    # scipy's SLSQP on the same objective with the slacks as variables (rows by rollout):
    # the engine's plan is at least as good, and the same to the NLP solver's accuracy
    optimize = pytest.importorskip("scipy.optimize")
    checked = 0
    for seed in range(12):
        a, b, c, rng = _random_model(seed, h=4, m=1, n=2)
        hz, g0, r = 6, rng.normal(size=4) * 1.5, np.zeros(2)
        q, rw = np.array([1.0, 0.5]), np.array([0.1])
        u_prev = np.array([rng.uniform(-0.5, 0.5)])
        free, _ = mk.solve_mpc(a, b, c, g0, r, q.tolist(), rw.tolist(), [-1.0], [1.0], u_prev, horizon=hz)
        ys = _rollout(a, b, c, g0, free)
        cap = max(float(ys[:, 0].max()) - 0.4 * float(np.ptp(ys[:, 0])), 0.05)
        x_lo, x_hi = np.array([-INF, -INF]), np.array([cap, INF])
        w = 10.0
        u, info = mk.solve_mpc(a, b, c, g0, r, q.tolist(), rw.tolist(), [-1.0], [1.0], u_prev, horizon=hz,
                               x_high=[cap, INF], constraint_weight=w)
        if not info["constrained"]:
            continue

        def f(z):
            return _objective(a, b, c, g0, r, q, rw, u_prev, z[:hz].reshape(hz, 1), x_lo, x_hi, 0.0) \
                + w * (z[hz] + z[hz] ** 2)

        def rows(z):
            return z[hz] + cap - _rollout(a, b, c, g0, z[:hz].reshape(hz, 1))[:, 0]

        z0 = np.concatenate([free.ravel(), [max(0.0, float(ys[:, 0].max()) - cap)]])
        res = optimize.minimize(f, z0, method="SLSQP", bounds=[(-1, 1)] * hz + [(0, None)],
                                constraints=[{"type": "ineq", "fun": rows}], options={"ftol": 1e-12, "maxiter": 500})
        assert res.success, res.message
        j_engine = _objective(a, b, c, g0, r, q, rw, u_prev, u, x_lo, x_hi, w)
        assert j_engine <= res.fun + 1e-7 * max(1.0, abs(res.fun)), (seed, j_engine, res.fun)
        assert np.max(np.abs(u.ravel() - res.x[:hz])) < 1e-3, seed
        checked += 1
    assert checked >= 6, checked


def test_the_report_has_a_limits_table_only_when_there_are_limits(tmp_path):
    from mako_rs import report

    kw = dict(settings=[[0.1, 0.5]], methods=("mako_frozen",), episodes=2, progress=False)
    ev = mk.run_episodes("cartpole", controller={"du_max": [2.0]}, **kw)
    report.write_results(ev, tmp_path / "a", plots=False)
    text = (tmp_path / "a" / "report.md").read_text()
    assert "## Limits" in text and "| MAKO-frozen | 0 | 0 | " in text
    free = mk.run_episodes("cartpole", **kw)
    report.write_results(free, tmp_path / "b", plots=False)
    assert "## Limits" not in (tmp_path / "b" / "report.md").read_text()
