"""Limits that bind (docs/constraints.md): a reactor temperature ceiling and a cartpole track
shorter than the free closed loop uses, each with starts inside the limits (SPEC §7's starts
with the limited states clipped inside by a margin), the recommended controller and the
NMPC oracle with the same limits (path constraints), in three conditions:

- ``free``: no limits in the controllers (``state_constraints="off"``), violations measured
  against them;
- ``soft`` / ``hard``: the limits as the MPC's rows (the NMPC's path constraints are hard).

An episode counts as violating when a reached state passes a bound by more than
``VIOLATION_TOL`` × (1 + |bound|) (a solver's tolerance is not a violation).

    python benchmarks/limits_study.py [--systems reactor_separator,cartpole] [--episodes 3]
        [--methods mako_auto,nmpc_oracle] [--sigma 0.05 [--estimator]] [--out runs/limits]

Prints one row per (system, condition, method) and writes them to OUT/limits.json.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import mako_rs as mk
import numpy as np
from mako_rs import plotting
from mako_rs.evaluation import EvalConfig, evaluate, initial_states
from mako_rs.evaluation.metrics import limit_metrics, method_summary
from mako_rs.evaluation.metrics import limits as method_limits

INF = float("inf")

# name: (limits as controller options, the limited states, the start margin inside them)
SCENARIOS = {
    # 64 % of the free loop's episodes pass 482 K from starts clipped to 479 K (measured)
    "reactor_separator": ({"x_high": [INF, INF, 482.0, INF, INF, 482.0, INF, INF, 482.0]}, [2, 5, 8], 3.0),
    # 59 % of the free loop's episodes leave |x| <= 0.3 m from starts clipped to 0.25 m
    "cartpole": ({"x_low": [-0.3, -INF, -INF, -INF], "x_high": [0.3, INF, INF, INF]}, [0], 0.05),
}


def starts(system: str, episodes: int, seed: int) -> np.ndarray:
    """SPEC §7's starts with the limited states clipped inside the limits by the margin."""
    limits, idx, margin = SCENARIOS[system]
    x0 = initial_states(system, episodes, seed).copy()
    lo = np.asarray(limits.get("x_low", [-INF] * x0.shape[1]), dtype=float)
    hi = np.asarray(limits.get("x_high", [INF] * x0.shape[1]), dtype=float)
    for i in idx:
        x0[:, i] = np.clip(x0[:, i], lo[i] + margin, hi[i] - margin)
    return x0


def run(system: str, condition: str, methods: list[str], episodes: int, seed: int, sigma: float = 0.0,
        estimator: bool = False) -> tuple[list[dict], dict]:
    limits = dict(SCENARIOS[system][0])
    mode = {"free": "off", "soft": "soft", "hard": "hard"}[condition]
    t0 = time.time()
    controller = {**limits, "state_constraints": mode}
    if estimator:
        controller["measurement_std"] = [sigma * float(v) for v in mk.pretrained(system).x_std]
    if sigma > 0:  # the measurement_noise scenario (the violations are the true states')
        ev = evaluate(EvalConfig(system, methods=tuple(methods), episodes=episodes, seed=seed, controller=controller,
                                 scenario={"name": "measurement_noise", "sigma": sigma}),
                      x0s=starts(system, episodes, seed), progress=True)
    else:
        ev = mk.run_episodes(system, methods=tuple(methods), x0s=starts(system, episodes, seed), seed=seed,
                             controller=controller, progress=True)
    rows = []
    for method in methods:
        s = method_summary(ev, method)
        eps = [e for es in ev["results"][method] for e in es]
        lim = method_limits(ev, method)  # the same rule as the reports' violation_steps
        over = [limit_metrics([e], lim)["violation_steps"] > 0 for e in eps]
        per_setting = [float(np.median([e["total_cost"] for e in es])) for es in ev["results"][method] if es]
        constrained = [float(np.mean(e.get("constrained", [0.0]))) for e in eps]
        # the plan's own predicted violation on the steps whose (hard) problem was feasible
        plan_viol = max((float(np.max(np.asarray(e["state_violation"])[np.asarray(e["state_softened"]) == 0], initial=0.0))
                         for e in eps if "state_violation" in e), default=0.0)
        softened = sum(float(np.sum(e.get("state_softened", [0.0]))) for e in eps)
        rows.append({"system": system, "condition": condition + (f"+noise{sigma:g}" if sigma > 0 else "")
                     + ("+kalman" if estimator else ""), "method": method, "episodes": len(eps),
                     "median_cost": s["median_cost"], "worst_setting_median": max(per_setting),
                     "collapsed": s["collapsed"], "episodes_violating": int(sum(over)),
                     "violation_max": s.get("violation_max", 0.0), "violation_steps": s.get("violation_steps", 0),
                     "constrained_frac": float(np.mean(constrained)), "plan_violation_feasible": plan_viol,
                     "softened_steps": int(softened), "seconds": round(time.time() - t0, 1)})
    return rows, ev


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--systems", default="reactor_separator,cartpole")
    ap.add_argument("--methods", default="mako_auto,nmpc_oracle")
    ap.add_argument("--conditions", default="free,soft,hard")
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="runs/limits")
    ap.add_argument("--sigma", type=float, default=0.0, help="measurement noise (the measurement_noise scenario)")
    ap.add_argument("--estimator", action="store_true", help="the state estimator, measurement_std = sigma x x_std")
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for system in a.systems.split(","):
        evs = {}
        for cond in a.conditions.split(","):
            got, evs[cond] = run(system, cond, a.methods.split(","), a.episodes, a.seed, a.sigma, a.estimator)
            for r in got:
                rows.append(r)
                print(f"{r['system']:18s} {r['condition']:5s} {r['method']:12s} median {r['median_cost']:.4g} "
                      f"worst setting {r['worst_setting_median']:.4g} collapsed {r['collapsed']}/{r['episodes']} "
                      f"violating {r['episodes_violating']}/{r['episodes']} largest {r['violation_max']:.3g} "
                      f"steps {r['violation_steps']} constrained {r['constrained_frac']:.2f} softened steps {r['softened_steps']} "
                      f"plan violation (feasible steps) {r['plan_violation_feasible']:.2g} ({r['seconds']} s)", flush=True)
                (out / "limits.json").write_text(json.dumps(rows, indent=1))
        method = a.methods.split(",")[0]
        where = plotting.constrained_episode(evs, method, SCENARIOS[system][0], out / f"{system}_limits.png")
        print(f"figure: {out / f'{system}_limits.png'} (setting {where[0]}, episode {where[1]})")


if __name__ == "__main__":
    main()
