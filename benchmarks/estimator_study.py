"""The state estimator under measurement noise (docs/constraints.md, "Measurements"): the
recommended controller (``mako_auto``) on SPEC §7's grid, seed 0, with and without the
steady-state Kalman filter (``measurement_std`` = σ × the model's x_std), clean and under
``measurement_noise`` σ:

- ``clean`` / ``clean+kalman``: no noise, the filter on anyway (it must cost nothing);
- ``noisy`` / ``noisy+kalman``: σ = 0.05, the law learning from the estimate (default);
- ``noisy+kalman(measurement)``: the law learning from the raw measurement, the plan from x̂;
- ``noisy+kalman(c=…)``: other process-noise scales (``--scales``).

    python benchmarks/estimator_study.py [--systems grn,reactor_separator,cartpole]
        [--episodes 10] [--sigma 0.05] [--scales 0.3,3] [--only noisy+kalman] [--seed 0] [--out runs/estimator]

Prints one row per (system, condition): median, mean, worst setting's median, the largest
episode, collapsed episodes, episodes costing > 2x the same episode without the filter, and
the estimation error; writes them to OUT/estimator.json.
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import mako_rs as mk
import numpy as np
from mako_rs import plotting
from mako_rs.evaluation import EvalConfig, evaluate
from mako_rs.evaluation.metrics import collapsed, method_summary

METHOD = "mako_auto"


def conditions(sigma: float, scales: list[float]) -> list[tuple[str, float, dict]]:
    """(label, noise σ, extra options besides measurement_std; None: no filter)."""
    out = [("clean", 0.0, None), ("clean+kalman", 0.0, {}), ("noisy", sigma, None), ("noisy+kalman", sigma, {}),
           ("noisy+kalman(measurement)", sigma, {"adapt_on": "measurement"})]
    out += [(f"noisy+kalman(c={c:g})", sigma, {"process_noise_scale": c}) for c in scales]
    return out


def run(system: str, label: str, noise: float, extra: dict | None, sigma: float, episodes: int,
        seed: int) -> dict:
    model = mk.pretrained(system)
    opts = {} if extra is None else {"measurement_std": [sigma * float(s) for s in model.x_std], **extra}
    scenario = {"name": "measurement_noise", "sigma": noise} if noise > 0 else None
    t0 = time.time()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a collapse is counted below, not warned
        ev = evaluate(EvalConfig(system, methods=(METHOD,), episodes=episodes, seed=seed, scenario=scenario,
                                 controller=opts), progress=False)
    per = ev["results"][METHOD]
    costs = [[float(e["total_cost"]) for e in es] for es in per]
    s = method_summary(ev, METHOD)
    flat = np.array([c for cs in costs for c in cs])
    return {"system": system, "condition": label, "sigma": noise, "options": opts, "costs": costs,
            "median_cost": s["median_cost"], "mean_cost": s["mean_cost"],
            "worst_setting_median": max(float(np.median(cs)) for cs in costs if cs), "max_episode": float(flat.max()),
            "collapsed": sum(collapsed(system, e) for es in per for e in es), "episodes": len(flat),
            "estimation_error": s.get("estimation_error"), "seconds": time.time() - t0}


def figure(system: str, sigma: float, out: Path, seed: int = 0) -> None:
    """One episode at the nominal setting, the same noise draws with and without the filter:
    the true state, the measurements and the estimate, and both cumulative costs."""
    model = mk.pretrained(system)
    info = mk.system_info(system)
    std = np.asarray(model.x_std, dtype=float)
    runs = {}
    for label, opts in (("no filter", {}), ("filter", {"measurement_std": list(sigma * std)})):
        plant = mk.Plant(system, params=info.nominal_params, seed=seed)
        ctrl = mk.Controller(model, **opts)
        rng = np.random.default_rng(seed)
        x = plant.sample_initial_state(seed)
        xs, ys, xh, cs = [], [], [], []
        for _ in range(info.episode_len):
            y = x + sigma * std * rng.standard_normal(model.n)
            u = ctrl.step(y)
            xs.append(x)
            ys.append(y)
            xh.append(ctrl.estimate if ctrl.estimate is not None else y)
            x = plant.step(x, u)
            cs.append(plant.stage_cost(x))
        runs[label] = (np.array(xs), np.array(ys), np.array(xh), np.array(cs))
    x, y, xh, _ = runs["filter"]
    names = list(mk.system_spec(system).state_names or [f"x{i}" for i in range(model.n)])
    # the three states the filter cleans most (the measurement's error over the estimate's)
    gain = np.sqrt(np.mean((y - x) ** 2, axis=0)) / np.maximum(np.sqrt(np.mean((xh - x) ** 2, axis=0)), 1e-300)
    shown = sorted(np.argsort(-gain)[:min(3, model.n)].tolist())
    plotting.estimated_episode(x, y, xh, {k: v[3] for k, v in runs.items()}, names, out / f"{system}_estimator.png",
                               states=shown,
                               title=f"{system}: MAKO-auto, measurement noise σ = {sigma} (nominal setting)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--systems", default="grn,reactor_separator,cartpole")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--sigma", type=float, default=0.05)
    ap.add_argument("--scales", default="", help="extra process_noise_scale values, comma-separated")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--figure", action="store_true", help="also draw one episode per system (OUT/SYSTEM_estimator.png)")
    ap.add_argument("--only", default="", help="run only these conditions (comma-separated labels)")
    ap.add_argument("--out", default="runs/estimator")
    args = ap.parse_args()
    scales = [float(c) for c in args.scales.split(",") if c]
    rows = []
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for system in args.systems.split(","):
        if args.figure:
            figure(system, args.sigma, out, args.seed)
        base: dict[str, dict] = {}
        for label, noise, extra in conditions(args.sigma, scales):
            if args.only and label not in args.only.split(",") and label not in ("clean", "noisy"):
                continue
            r = run(system, label, noise, extra, args.sigma, args.episodes, args.seed)
            ref = base.get("noisy" if noise > 0 else "clean")
            if extra is None:
                base[label] = r
            if ref is not None:
                a, b = np.concatenate(r["costs"]), np.concatenate(ref["costs"])
                r["ratio_median"] = r["median_cost"] / ref["median_cost"]
                r["worse_2x"] = int(np.sum(a > 2 * b))
            rows.append(r)
            est = "-" if r["estimation_error"] is None else f"{r['estimation_error']:.4f}"
            ratio = f" ({r['ratio_median']:.3f}x, {r['worse_2x']} episodes > 2x)" if "ratio_median" in r else ""
            print(f"{system:18s} {label:28s} median {r['median_cost']:.4g}{ratio} mean {r['mean_cost']:.4g} "
                  f"worst setting {r['worst_setting_median']:.4g} max {r['max_episode']:.4g} "
                  f"collapsed {r['collapsed']}/{r['episodes']} est.err {est} ({r['seconds']:.0f} s)", flush=True)
            (out / "estimator.json").write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
