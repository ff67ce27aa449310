"""Closed loop with a plant written in Python (a user's own system): controller (Rust) →
``step`` (Python) → controller, recording what the Rust closed loop records for the
shipped plants (states, inputs, stage costs, step reports), so the evaluation's tables,
report and figures (`evaluation.summarize`, `report.write_results`) work on it too.

Episodes of one parameter setting share one controller and run in order (operators carry
over unless ``carry_over=False``), as in SPEC §7; every method starts from the same seeded
initial states and sees the same seeded plant noise.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from mako_rs._collect import _state
from mako_rs._control import Controller
from mako_rs._diagnose import warn_collapses
from mako_rs._model import KoopmanModel
from mako_rs._system import SystemSpec
from mako_rs.evaluation import METHODS, _progress
from mako_rs.exceptions import ConfigError, ShapeError, UnknownMethodError

_REPORT_KEYS = ("iterations", "x_err_norm", "g_err_norm", "lambda", "t_encode", "t_adapt", "t_build",
                "t_solve", "t_total")


def quadratic_cost(spec: SystemSpec, model: KoopmanModel) -> Callable[[np.ndarray, np.ndarray], float]:
    """The MPC's own stage cost on a reached state: Σ_i q_i ((x_i − x_ref,i)/x_std,i)²."""
    q = np.asarray(spec.q)
    ref = np.asarray(spec.x_ref)
    std = np.asarray(model.x_std)
    return lambda x, u: float(np.sum(q * ((x - ref) / std) ** 2))


def run_episode(controller: Controller, step: Callable[..., Any], x0: Any, steps: int, *,
                theta: Any = None, cost: Callable[[np.ndarray, np.ndarray], float] | None = None,
                done: Callable[[np.ndarray], bool] | None = None,
                rng: np.random.Generator | None = None) -> dict[str, Any]:
    """One episode from ``x0``: ``u = controller.step(x)``, ``x = step(x, u, theta, rng)``,
    stage cost ``cost(x_next, u)`` (default :func:`quadratic_cost`), until ``steps`` steps,
    ``done(x_next)`` (``terminated``) or a non-finite state (``diverged``). The controller is
    not reset here (see :func:`run_episodes`)."""
    spec = controller.spec
    n = spec.state_dim
    cost = cost or quadratic_cost(spec, controller.model)
    rng = rng if rng is not None else np.random.default_rng(0)
    th = np.asarray([] if theta is None else theta, dtype=float)
    x = _state(x0, n, "x0")
    states, inputs, costs = [x], [], []
    reports: list[dict[str, Any]] = []
    terminated = diverged = False
    for k in range(int(steps)):
        u = controller.step(x)
        xn = np.asarray(step(x, u.copy(), th.copy(), rng), dtype=float)
        if xn.shape != (n,):
            raise ShapeError(f"step(x, u, theta, rng) returned shape {xn.shape} at step {k}, expected ({n},)")
        if not np.all(np.isfinite(xn)):
            diverged = True
            break
        c = float(cost(xn, u))
        if not np.isfinite(c):
            raise ShapeError(f"cost(x, u) returned {c} at step {k}: a stage cost must be a finite number")
        states.append(xn)
        inputs.append(u)
        costs.append(c)
        report = controller.last_step
        assert report is not None  # a step that returned an input has its report
        reports.append(report)
        x = xn
        if done is not None and done(xn):
            terminated = True
            break
    ep: dict[str, Any] = {
        "states": np.array(states), "inputs": np.array(inputs).reshape(len(inputs), spec.input_dim),
        "costs": np.array(costs), "terminated": terminated, "diverged": diverged,
        "total_cost": float(np.sum(costs)),
        "problem": [r["problem"] for r in reports], "status": [r["status"] for r in reports],
        "solver": [r["solver"] for r in reports],
        "clarabel_fallbacks": np.array([r["clarabel_fallbacks"] for r in reports], dtype=float),
        "hard_certified": np.array([float(r["hard_certified"]) for r in reports]),
        "guard_reset": np.array([float(r.get("guard_reset", False)) for r in reports]),
    }
    for key in _REPORT_KEYS:
        ep[key] = np.array([float(r[key]) for r in reports])
    return ep


def run_episodes(models: KoopmanModel | dict[str, KoopmanModel], spec: SystemSpec, step: Callable[..., Any],
                 settings: Any, *, reset: Callable[..., Any] | None = None, x0s: Any = None,
                 methods: Sequence[str] = ("mako_robust", "mako_frozen"), episodes: int = 5,
                 steps: int = 200, cost: Callable[[np.ndarray, np.ndarray], float] | None = None,
                 done: Callable[[np.ndarray], bool] | None = None, seed: int = 0,
                 controller: dict[str, Any] | None = None, regulation_threshold: float | None = None,
                 progress: bool = True) -> dict[str, Any]:
    """Every method at every parameter setting (rows of ``settings``), ``episodes`` each:
    an evaluation of a user's own plant in the harness's format (``summarize``,
    ``method_summary``, ``report.write_results`` take it).

    ``models``: the MAKO model, or ``{"mako": …, "desko": …}``. Initial states: ``x0s``
    (E, n), or ``reset(rng, theta)`` with the same seeded rng per episode for every method.
    ``controller``: options for every controller. ``regulation_threshold``: the tail stage
    cost below which an episode counts as regulated (None: not reported).
    """
    if isinstance(models, KoopmanModel):
        models = {"mako": models}
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise UnknownMethodError(f"unknown method(s) {bad}; valid: {', '.join(METHODS)}")
    missing = sorted({METHODS[m][0] for m in methods} - set(models))
    if missing:
        raise ConfigError(f"methods {list(methods)} need a {' and a '.join(missing)} model")
    th = np.asarray(settings, dtype=float)
    th = th.reshape(-1, 1) if th.ndim == 1 else th
    if th.ndim != 2 or th.shape[0] == 0:
        raise ShapeError(f"settings: expected (S, p), got shape {np.shape(settings)}")
    if (x0s is None) == (reset is None):
        raise ConfigError("give exactly one of x0s (E, n) and reset(rng, theta)")
    n = spec.state_dim
    if x0s is not None:
        X0 = np.asarray(x0s, dtype=float)
        if X0.ndim != 2 or X0.shape[1] != n:
            raise ShapeError(f"x0s: expected (E, {n}), got shape {X0.shape}")
        x0 = np.broadcast_to(X0, (len(th), *X0.shape))
    else:
        assert reset is not None
        x0 = np.array([[_state(reset(np.random.default_rng([seed, e]), t.copy()), n, "reset(rng, theta)")
                        for e in range(int(episodes))] for t in th])
    opts = dict(controller or {})
    results: dict[str, list[list[dict[str, Any]]]] = {m: [] for m in methods}
    configs = {}
    bar = _progress(len(methods) * len(th), f"{spec.name} closed loop", progress)
    t0 = time.perf_counter()
    try:
        for method in methods:
            kind, law = METHODS[method]
            for si, theta in enumerate(th):
                ctrl = Controller(models[kind], spec, law, **opts)
                configs[method] = ctrl.config_dict()
                eps = []
                for e, xe in enumerate(x0[si]):
                    ctrl.reset()
                    eps.append(run_episode(ctrl, step, xe, steps, theta=theta, cost=cost, done=done,
                                           rng=np.random.default_rng([seed, si, e, 1])))
                results[method].append(eps)
                bar.update(1)
    finally:
        bar.close()
    ev = {
        "config": {"system": spec.name, "methods": list(methods), "settings": th.tolist(),
                   "episodes": int(x0.shape[1]), "steps": int(steps), "seed": seed,
                   "regulation_threshold": regulation_threshold, "spec": spec.to_dict(),
                   "default_settings": False, "controller": opts, "controllers": configs,
                   "wall_seconds": time.perf_counter() - t0},
        "settings": [tuple(t) for t in th.tolist()],
        "param_names": list(spec.param_names) or [f"theta{i}" for i in range(th.shape[1])],
        "x0": x0,
        "models": {k: {"path": mdl.path, "metadata": mdl.metadata,
                       "all": [{"path": mdl.path, "metadata": mdl.metadata}]} for k, mdl in models.items()},
        "results": results,
    }
    warn_collapses(ev, spec.u_low, spec.u_high, regulation_threshold, list(spec.input_names))
    return ev
