"""What an evaluation's episodes say: regulated and collapsed episodes (the shipped plants'
thresholds: :data:`REGULATION_THRESHOLD`), the tail stage cost, the summary rows per setting
and method, one method over all settings, one row per episode; plain functions of the
evaluation record (``{config, settings, results, ...}``)."""

from __future__ import annotations

from typing import Any

import numpy as np

from mako_rs._diagnose import COLLAPSE_FACTOR
from mako_rs._plant import REGULATION_THRESHOLD
from mako_rs._system import system_spec


def regulation_threshold(system: str, config: dict[str, Any] | None = None) -> float | None:
    """The threshold of a shipped system, or the one a user's evaluation records
    (``config["regulation_threshold"]``, None when not given)."""
    if config is not None and config.get("regulation_threshold") is not None:
        return float(config["regulation_threshold"])
    return REGULATION_THRESHOLD.get(system)



def regulated(system: str, tail_cost: float, threshold: float | None = None) -> bool | None:
    """None for a system without a threshold (a user's own, when none was given)."""
    thr = threshold if threshold is not None else regulation_threshold(system)
    return None if thr is None else bool(tail_cost < thr)



def ended_finite(ep: dict[str, Any]) -> bool:
    """An episode whose states stayed finite (not ``diverged``) and whose cumulative cost is
    finite. Means, medians and spreads over episodes are over these; the others are counted
    as diverged."""
    return not ep["diverged"] and bool(np.isfinite(ep["total_cost"]))



def setting_label(ev: dict[str, Any], si: int) -> str:
    """A setting as ``name=value, ...``; the last setting of a default shipped evaluation
    (the nominal parameters, after the 9-point grid) marked ``(nominal)``."""
    label = ", ".join(f"{n}={v:g}" for n, v in zip(ev["param_names"], ev["settings"][si]))
    if ev["config"].get("default_settings") and si == len(ev["settings"]) - 1:
        label += " (nominal)"
    return label



def spec_names(ev: dict[str, Any]) -> tuple[list[str], list[str]]:
    """The state and input names of the evaluated system: a user's from the spec the
    evaluation recorded, a shipped system's from its spec."""
    spec = ev["config"].get("spec")
    if spec is None:
        s = system_spec(ev["config"]["system"])
        return list(s.state_names), list(s.input_names)
    n, m = spec["state_dim"], spec["input_dim"]
    return (list(spec.get("state_names") or [f"x{i}" for i in range(n)]),
            list(spec.get("input_names") or [f"u{i}" for i in range(m)]))



def finite_stat(fn: Any, values: Any) -> float:
    """``fn`` (mean, median, ...) of the finite values; NaN, and no numpy warning, when
    there are none."""
    a = np.asarray(values, dtype=float)
    a = a[np.isfinite(a)]
    return float(fn(a)) if a.size else float("nan")



def collapsed(system: str, ep: dict[str, Any], threshold: float | None = None) -> bool:
    thr = threshold if threshold is not None else regulation_threshold(system)
    return bool(ep["terminated"] or not ended_finite(ep)
                or (thr is not None and final_cost(ep) > COLLAPSE_FACTOR * thr))



def _count(flags: list[bool | None]) -> int | None:
    return None if any(f is None for f in flags) else int(sum(bool(f) for f in flags))



def _limit_vector(value: Any, n: int, fill: float) -> np.ndarray:
    """An option's bound vector (``"inf"`` strings allowed; empty: ``fill`` everywhere)."""
    if value is None or np.size(value) == 0:
        return np.full(n, fill)
    return np.array([float(v) for v in value], dtype=float)


def limits(ev: dict[str, Any], method: str) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The state bounds and input-rate limits a method was run under, physical units:
    (x_low, x_high, du_max), ±inf where none; None when there are none. A MAKO method's are
    its resolved options (``config["controllers"]``); any other method is measured against
    the evaluation's ``controller`` options over the system's spec (the same limits)."""
    cfg = ev["config"]
    opts = (cfg.get("controllers") or {}).get(method)
    if opts is None:
        opts = dict(cfg.get("controller") or {})
        try:
            spec = system_spec(cfg["system"]).to_dict() if isinstance(cfg["system"], str) else {}
        except Exception:  # a user's plant: its spec is not a shipped one
            spec = {}
        opts = {**{k: spec.get(k) for k in ("x_low", "x_high", "du_max")}, **opts}
    first = next((e for eps in ev["results"][method] for e in eps), None)
    if first is None:
        return None
    n = np.asarray(first["states"]).shape[-1]
    u0 = np.asarray(first["inputs"])
    m = u0.shape[1] if u0.ndim == 2 else 1
    lo = _limit_vector(opts.get("x_low"), n, -np.inf)
    hi = _limit_vector(opts.get("x_high"), n, np.inf)
    du = _limit_vector(opts.get("du_max"), m, np.inf)
    if np.all(np.isinf(lo)) and np.all(np.isinf(hi)) and np.all(np.isinf(du)):
        return None
    return lo, hi, du


# A state counts as past a bound when it is by more than this × (1 + |bound|).
VIOLATION_TOL = 1e-6


def limit_metrics(eps: list[dict[str, Any]], lim: tuple[np.ndarray, np.ndarray, np.ndarray] | None) -> dict[str, Any]:
    """Over the episodes: the largest violation of a state bound by a reached state (not
    the start, which the controller did not choose; in that state's units) and which state,
    the steps with a bound violated by more than ``VIOLATION_TOL`` × (1 + |bound|), and the fraction of input moves (between applied
    inputs) at the rate limit (|Δu| within 1e-6 of du_max)."""
    out: dict[str, Any] = {"violation_max": 0.0, "violation_state": None, "violation_steps": 0, "rate_limit_frac": 0.0}
    if lim is None:
        return out
    lo, hi, du = lim
    worst, steps, at_rate, moves = 0.0, 0, 0, 0
    for e in eps:
        x = np.asarray(e["states"], dtype=float)[1:]
        if x.size:
            v = np.maximum(x - hi, lo - x)
            v = np.where(np.isfinite(v), v, 0.0)
            # past a bound by more than a solver's tolerance (IPOPT leaves ~1e-4 K on 482 K)
            tol = VIOLATION_TOL * (1.0 + np.where(v == x - hi, np.abs(hi), np.abs(lo)))
            steps += int(np.sum(np.any(v > np.where(np.isfinite(tol), tol, 0.0), axis=1)))
            if v.size and v.max() > worst:
                worst = float(v.max())
                out["violation_state"] = int(np.unravel_index(np.argmax(v), v.shape)[1])
        u = np.asarray(e["inputs"], dtype=float)
        if u.ndim == 2 and len(u) > 1 and np.any(np.isfinite(du)):
            d = np.abs(np.diff(u, axis=0))
            lim_d = np.broadcast_to(du, d.shape)
            fin = np.isfinite(lim_d)
            at_rate += int(np.sum(d[fin] >= lim_d[fin] * (1 - 1e-6)))
            moves += int(np.sum(fin))
    out.update(violation_max=worst, violation_steps=steps, rate_limit_frac=at_rate / moves if moves else 0.0)
    return out


def summarize(ev: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per (setting, method): cumulative cost mean/std/median (over the episodes
    that ended finite, :func:`ended_finite`; ``diverged`` counts the others), tail stage cost
    (mean and median over episodes), regulated and collapsed episodes, termination rate,
    problem usage, fallback plans, Clarabel fallbacks of the active-set solver, certified
    hard problems, per-step time (median, p99), and the state-bound violations and time at
    the rate limit (:func:`limit_metrics`, against the method's :func:`limits`). NaN where
    no episode gives a value."""
    system = ev["config"]["system"]
    thr = regulation_threshold(system, ev["config"])
    step_at = param_step_at(ev["config"])
    rows = []
    lims = {method: limits(ev, method) for method in ev["results"]}
    with_limits = any(v is not None for v in lims.values())  # else the columns of old reports
    with_estimates = has_estimates(ev)
    for method, per_setting in ev["results"].items():
        lim = lims[method]
        for si, eps in enumerate(per_setting):
            costs = np.array([e["total_cost"] for e in eps if ended_finite(e)])
            tails = np.array([final_cost(e) for e in eps])
            probs = np.concatenate([np.asarray(e["problem"]) for e in eps]) if eps else np.array([])
            t = np.concatenate([np.asarray(e["t_total"], dtype=float) for e in eps]) if eps else np.array([])
            certified = np.concatenate([np.asarray(e.get("hard_certified", []), dtype=float) for e in eps]) \
                if eps else np.array([])
            rows.append({
                "method": method,
                "setting": si,
                "params": list(ev["settings"][si]),
                "cost_mean": finite_stat(np.mean, costs),
                "cost_std": finite_stat(np.std, costs),
                "cost_median": finite_stat(np.median, costs),
                "final_cost": finite_stat(np.mean, tails),
                "final_cost_median": finite_stat(np.median, tails),
                "regulated": regulated(system, finite_stat(np.median, tails), thr) if eps else None,
                "regulated_episodes": _count([regulated(system, v, thr) for v in tails]),
                "collapsed": int(sum(collapsed(system, e, thr) for e in eps)),
                "episodes": len(eps),
                "clarabel_fallbacks": int(sum(np.sum(e.get("clarabel_fallbacks", 0)) for e in eps)),
                "guard_resets": int(sum(np.sum(e.get("guard_reset", 0)) for e in eps)),
                "hard_certified_frac": finite_stat(np.mean, certified) if certified.size else 0.0,
                "termination_rate": finite_stat(np.mean, [e["terminated"] for e in eps]),
                "diverged": int(sum(not ended_finite(e) for e in eps)),
                "steps_mean": finite_stat(np.mean, [len(e["costs"]) for e in eps]),
                "hard_frac": float(np.mean(probs == "hard")) if probs.size else 0.0,
                "soft_frac": float(np.mean(probs == "soft")) if probs.size else 0.0,
                "fallbacks": int(np.sum(probs == "fallback")),
                "t_median_ms": finite_stat(np.median, t) * 1e3,
                "t_p99_ms": finite_stat(lambda a: np.percentile(a, 99), t) * 1e3,
                "reregulate_steps": _median_or_none([reregulation_steps(e, step_at, thr) for e in eps])
                if step_at is not None and thr is not None else None,
                **(limit_metrics(eps, lim) if with_limits else {}),
                **({"estimation_error": estimation_error(eps)} if with_estimates else {}),
            })
    return rows


def estimation_error(eps: list[dict[str, Any]]) -> float:
    """The median over episodes of each episode's mean estimation error (the root mean square
    over the states of x̂ − x at each step, normalized units: ``estimation_error`` in the
    record, present when a state estimator ran; NaN where none did)."""
    per = [float(np.mean(e["estimation_error"])) for e in eps if len(e.get("estimation_error", ()))]
    return float(np.median(per)) if per else float("nan")


def has_estimates(ev: dict[str, Any]) -> bool:
    """Whether any episode of the evaluation ran a state estimator."""
    return any(len(e.get("estimation_error", ())) for per in ev["results"].values() for es in per for e in es)



def param_step_at(config: dict[str, Any]) -> float | None:
    """The fraction of the episode at which a ``param_step`` scenario changes Θ (None: none)."""
    scen = config.get("scenario")
    tables = scen if isinstance(scen, list) else [scen] if isinstance(scen, dict) else []
    return next((float(t["at"]) for t in tables if isinstance(t, dict) and t.get("name") == "param_step"), None)



def reregulation_steps(ep: dict[str, Any], at: float, threshold: float) -> float:
    """Steps after a parameter step (at step ⌊at·T⌋ of the T planned) until the stage cost
    is back below ``threshold`` for the rest of the episode; NaN if it never is (or the
    episode ended early)."""
    c = np.asarray(ep["costs"])
    k0 = int(np.floor(at * len(c)))
    if ep["terminated"] or ep["diverged"] or c.size == 0 or k0 >= c.size:
        return float("nan")
    above = np.flatnonzero(c[k0:] >= threshold)
    if above.size == 0:
        return 0.0
    last = int(above[-1])
    return float(last + 1) if k0 + last + 1 < c.size else float("nan")



def _median_or_none(v: list[float]) -> float | None:
    a = np.asarray(v, dtype=float)
    a = a[np.isfinite(a)]
    return float(np.median(a)) if a.size else None



def method_summary(ev: dict[str, Any], method: str) -> dict[str, Any]:
    """One method over all settings of an evaluation: median and mean cumulative cost over
    every episode that ended finite (``diverged``: how many did not), grid settings regulated (the 9-point grid: every setting but the nominal
    one when the default settings were used), collapsed episodes, episode count; with state
    bounds or rate limits, their :func:`limit_metrics`."""
    system = ev["config"]["system"]
    thr = regulation_threshold(system, ev["config"])
    per = ev["results"][method]
    eps = [e for es in per for e in es]
    grid = per[:-1] if ev["config"].get("default_settings") else per  # the nominal setting is last
    tails = [np.median([final_cost(e) for e in es]) for es in grid if es]
    costs = [e["total_cost"] for e in eps if ended_finite(e)]
    out = {"median_cost": finite_stat(np.median, costs), "mean_cost": finite_stat(np.mean, costs),
           "settings_regulated": _count([regulated(system, t, thr) for t in tails]),
           "collapsed": int(sum(collapsed(system, e, thr) for e in eps)), "episodes": len(eps),
           "diverged": int(sum(not ended_finite(e) for e in eps))}
    if any(limits(ev, m) is not None for m in ev["results"]):
        out.update(limit_metrics(eps, limits(ev, method)))
    if has_estimates(ev):
        out["estimation_error"] = estimation_error(eps)
    return out



def final_cost(ep: dict[str, Any], frac: float = 0.1) -> float:
    """Mean stage cost over the last 10 % of the episode's steps (the steady state); the
    termination cost of 100 when the episode ended early or did not end finite."""
    c = np.asarray(ep["costs"])
    if ep["terminated"] or not ended_finite(ep) or c.size == 0:
        return 100.0
    k = max(1, round(frac * c.size))
    return float(c[-k:].mean())



def episode_rows(ev: dict[str, Any]) -> list[dict[str, Any]]:
    system = ev["config"]["system"]
    thr = regulation_threshold(system, ev["config"])
    rows = []
    for method, per_setting in ev["results"].items():
        for si, eps in enumerate(per_setting):
            for e, ep in enumerate(eps):
                probs = np.asarray(ep["problem"])
                rows.append({
                    "method": method, "setting": si,
                    **{name: v for name, v in zip(ev["param_names"], ev["settings"][si])},
                    "model": ep.get("model", 0), "episode": e, "total_cost": ep["total_cost"], "final_cost": final_cost(ep),
                    "steps": len(ep["costs"]),
                    "terminated": ep["terminated"], "diverged": not ended_finite(ep),
                    "regulated": regulated(system, final_cost(ep), thr), "collapsed": collapsed(system, ep, thr),
                    "clarabel_fallbacks": int(np.sum(ep.get("clarabel_fallbacks", 0))),
                    "hard_steps": int(np.sum(probs == "hard")), "soft_steps": int(np.sum(probs == "soft")),
                    "fallback_count": int(np.sum(probs == "fallback")),
                    "t_median_ms": float(np.median(ep["t_total"]) * 1e3) if len(probs) else float("nan"),
                    "t_p99_ms": float(np.percentile(ep["t_total"], 99) * 1e3) if len(probs) else float("nan"),
                })
    return rows
