"""The state estimator in front of the plan (crates/mako-core/src/estimator.rs): bad options
refused before any work, the filter's update equal to its documented formula, off by
default and bit for bit, the estimation error it reports in closed loop, an estimator object
of the user's, and the process noise ``mako lift`` writes."""

from __future__ import annotations

import json
import math

import mako_rs as mk
import numpy as np
import pytest
from mako_rs import exceptions as ex
from mako_rs import lifted
from mako_rs.evaluation import EvalConfig, evaluate, summarize
from mako_rs.evaluation.metrics import method_summary


def _gain(q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """The steady-state gain of a scalar random walk's Kalman filter (the docs' formula)."""
    p = 0.5 * (q + np.sqrt(q * q + 4 * q * r))
    return p / (p + r)


def _std(model: mk.KoopmanModel, sigma: float = 0.05) -> list[float]:
    return [sigma * float(s) for s in model.x_std]


@pytest.mark.parametrize("kw, kind, words", [
    ({"measurement_std": [0.1, 0.1]}, ex.ShapeError, "measurement_std"),
    ({"measurement_std": [0.1, -0.1, 0.1, 0.1]}, ex.MakoError, "measurement_std"),
    ({"measurement_std": [0.1, math.nan, 0.1, 0.1]}, ex.MakoError, "measurement_std"),
    ({"estimator": "kalman"}, ex.ConfigError, "kalman needs the measurement noise"),
    ({"estimator": "ekf", "measurement_std": [0.1] * 4}, ex.ConfigError, "auto, none, kalman"),
    ({"measurement_std": [0.1] * 4, "process_noise_scale": 0.0}, ex.MakoError, "process_noise_scale"),
    ({"measurement_std": [0.1] * 4, "adapt_on": "both"}, ex.ConfigError, "measurement, estimate"),
    ({"estimator": object()}, ex.ConfigError, "update(y, u)"),
])
def test_bad_estimator_options_are_one_clear_error(kw, kind, words):
    with pytest.raises(kind) as e:
        mk.Controller(mk.pretrained("cartpole"), adaptation="none", **kw)
    assert words in str(e.value), str(e.value)
    assert "\n" not in str(e.value)


def test_a_spec_with_measurement_std_of_the_wrong_length_is_refused():
    with pytest.raises(ex.ShapeError, match="measurement_std"):
        mk.SystemSpec("t", state_dim=2, input_dim=1, u_low=-1.0, u_high=1.0, x_ref=[0.0, 0.0], q=[1.0, 1.0],
                      r=0.1, measurement_std=[0.1, 0.1, 0.1])


def test_a_model_without_process_noise_says_what_to_run(tmp_path):
    src = mk.pretrained_path("grn")
    path = tmp_path / "bare.safetensors"
    from mako_rs.tuning import rewrite_metadata
    rewrite_metadata(src, lambda meta: meta.pop("process_noise", None), path)
    model = mk.KoopmanModel.load(path)
    mk.Controller(model, adaptation="rls")  # no estimator asked for: nothing missing
    with pytest.raises(ex.ConfigError) as e:
        mk.Controller(model, adaptation="rls", measurement_std=_std(model))
    assert "process_noise" in str(e.value) and "mako lift" in str(e.value)


def test_off_by_default_and_none_is_bit_for_bit():
    model = mk.pretrained("grn")
    plant = mk.Plant("grn", params=[4.0, 7.0])
    a = mk.Controller(model, adaptation="rls")
    b = mk.Controller(model, adaptation="rls", estimator="none", measurement_std=_std(model))
    assert a.estimate is None and b.estimate is None
    x = plant.sample_initial_state(1)
    rng = np.random.default_rng(0)
    for _ in range(30):
        y = x + 0.05 * model.x_std * rng.standard_normal(model.n)
        ua, ub = a.step(y), b.step(y)
        assert np.array_equal(ua, ub)
        x = plant.step(x, ua)


@pytest.mark.parametrize("law, adapt_on", [("rls", "estimate"), ("rls", "measurement"), ("robust", "estimate"),
                                           ("none", "estimate")])
def test_the_update_is_the_documented_formula(law, adapt_on):
    """x̂_k = x̂⁻ + L ⊙ (ȳ_k − x̂⁻), x̂⁻ = C(A g(x̂_{k−1}) + B ū_{k−1}) with the operators the
    law held before step k, L the steady gain of c·s² against (σ/x_std)²."""
    model = mk.pretrained("grn")
    meas = _std(model, 0.05)
    scale = 3.0
    ctrl = mk.Controller(model, adaptation=law, measurement_std=meas, process_noise_scale=scale, adapt_on=adapt_on)
    key = "lifted" if law == "rls" else "mean"
    s = np.asarray(json.loads(model.metadata["process_noise"])[key])
    gain = _gain(scale * s**2, (np.asarray(meas) / model.x_std) ** 2)
    lift = (lambda xb: lifted.features(model, xb)) if law == "rls" else (lambda xb: model.encode_normalized(xb))
    plant = mk.Plant("grn", params=[3.0, 8.0])
    rng = np.random.default_rng(1)
    x = plant.sample_initial_state(2)
    y = x + np.asarray(meas) * rng.standard_normal(model.n)
    u = ctrl.step(y)
    assert np.allclose(ctrl.estimate, y, rtol=0, atol=1e-12), "the first step takes the measurement"
    for _ in range(25):
        A, B, C = (np.array(v) for v in ctrl.operators())
        xhat_prev = model.normalize_x(ctrl.estimate)
        pred = C @ (A @ lift(xhat_prev) + B @ model.normalize_u(u))
        x = plant.step(x, u)
        y = x + np.asarray(meas) * rng.standard_normal(model.n)
        u = ctrl.step(y)
        want = pred + gain * (model.normalize_x(y) - pred)
        assert np.allclose(model.normalize_x(ctrl.estimate), want, rtol=0, atol=1e-9)


def test_a_periodic_state_is_estimated_modulo_two_pi():
    model = mk.pretrained("cartpole")
    spec = mk.SystemSpec(**{**json.loads(mk.system_spec("cartpole").to_json()), "periodic": [2]})
    meas = _std(model)
    a = mk.Controller(model, spec, adaptation="none", measurement_std=meas)
    b = mk.Controller(model, spec, adaptation="none", measurement_std=meas)
    plant = mk.Plant("cartpole", params=[0.15, 0.75])
    x = plant.sample_initial_state(0)
    for k in range(20):
        ua = a.step(x)
        ub = b.step(x + np.array([0.0, 0.0, 2 * np.pi * (k % 3 - 1), 0.0]))
        assert np.allclose(ua, ub, atol=1e-7), k
        x = plant.step(x, ua)


def test_closed_loop_estimation_error_is_reported_and_below_the_noise():
    """Under σ = 0.05 measurement noise the GRN's estimate is closer to the true state than
    the measurement is (RMS 0.05 in normalized units), and the reports carry it."""
    cfg = EvalConfig("grn", methods=("mako_auto",), settings=((3.0, 6.0), (5.0, 5.0)), episodes=2,
                     scenario={"name": "measurement_noise", "sigma": 0.05},
                     controller={"measurement_std": _std(mk.pretrained("grn"))})
    ev = evaluate(cfg, progress=False)
    for es in ev["results"]["mako_auto"]:
        for e in es:
            assert len(e["estimation_error"]) == len(e["costs"])
    err = method_summary(ev, "mako_auto")["estimation_error"]
    assert 0 < err < 0.05, err
    rows = summarize(ev)
    assert all(0 < r["estimation_error"] < 0.05 for r in rows)


def test_without_an_estimator_the_reports_are_unchanged():
    ev = evaluate(EvalConfig("grn", methods=("mako_frozen",), settings=((4.0, 7.0),), episodes=1), progress=False)
    assert "estimation_error" not in ev["results"]["mako_frozen"][0][0]
    assert "estimation_error" not in method_summary(ev, "mako_frozen")
    assert "estimation_error" not in summarize(ev)[0]


class _Average:
    """A user's estimator: the mean of the last two measurements."""

    def __init__(self) -> None:
        self.last = None
        self.calls: list[tuple[np.ndarray, np.ndarray | None]] = []
        self.resets = 0

    def update(self, y, u):
        self.calls.append((y, u))
        out = y if self.last is None else 0.5 * (y + self.last)
        self.last = y
        return out

    def reset(self):
        self.resets += 1
        self.last = None


def test_a_users_estimator_object_feeds_the_law_and_the_plan():
    model = mk.pretrained("grn")
    est = _Average()
    ctrl = mk.Controller(model, adaptation="rls", estimator=est)
    ref = mk.Controller(model, adaptation="rls")
    plant = mk.Plant("grn", params=[4.0, 7.0])
    x = plant.sample_initial_state(0)
    prev = None
    for k in range(10):
        u = ctrl.step(x)
        want = x if prev is None else 0.5 * (x + prev)
        assert np.array_equal(ctrl.estimate, want)
        assert np.array_equal(u, ref.step(want)), k  # the same as the plain controller fed x̂
        assert (est.calls[-1][1] is None) == (k == 0)
        prev = x
        x = plant.step(x, u)
    ctrl.reset()
    assert est.resets == 1 and ctrl.estimate is None
    ctrl.step(x)
    assert est.calls[-1][1] is None, "an episode's first step has no previous input"


def test_process_noise_is_the_one_step_residual(tmp_path):
    """``mako lift --noise-only``'s record: the residual RMS of the mean operators and of the
    lifted model, recomputed here from the same pairs."""
    model = mk.pretrained("grn")
    data = lifted.default_dataset("grn", train_windows=200, num_tasks=3)
    path = tmp_path / "m.safetensors"
    rec = lifted.write_process_noise(mk.pretrained_path("grn"), data, path)
    again = mk.KoopmanModel.load(path)
    assert json.loads(again.metadata["process_noise"]) == rec
    x0, u0, x1 = lifted.pairs(data, model.normalize_x, model.normalize_u, 0)
    A, B, C = model.mean_operators()
    res = x1 - (model.encode_normalized(x0) @ A.T + u0 @ B.T) @ C.T
    assert np.allclose(rec["mean"], np.sqrt(np.mean(res**2, axis=0)), rtol=1e-12)
    Az, Bz, _ = model.lifted_operators()
    res_l = x1 - (lifted.features(model, x0) @ Az.T + u0 @ Bz.T)[:, :model.n]
    assert np.allclose(rec["lifted"], np.sqrt(np.mean(res_l**2, axis=0)), rtol=1e-12)
    assert np.all(np.asarray(rec["lifted"]) < np.asarray(rec["mean"])), "the lifted fit predicts one step better"


def test_the_estimator_figure_is_drawn(tmp_path):
    from mako_rs import plotting
    rng = np.random.default_rng(0)
    x = np.cumsum(rng.standard_normal((40, 3)), axis=0)
    y = x + 0.3 * rng.standard_normal(x.shape)
    path = tmp_path / "est.png"
    plotting.estimated_episode(x, y, 0.5 * (x + y), {"no filter": np.ones(40), "filter": 0.5 * np.ones(40)},
                               ["a", "b", "c"], path, states=[0, 2], title="t")
    assert path.stat().st_size > 5000
