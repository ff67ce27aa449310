"""Closed-loop study of the encoder L2 coefficient (SPEC §3): l2 ∈ {0, 1e-4, 1e-3} × 3
training seeds per system, same datasets and quick preset, evaluated with MAKO-Robust and
MAKO-frozen on the 10 settings (5 episodes each, noise on). Also measures the scale of the
lifted state on the visited states — median ‖g‖ = ‖ψ(x̄)‖ against ‖ū‖ — because the
adaptation law's step λ = (2−α)/max(‖[g; ū]‖², ‖g‖²) and its split between Â and B̂ depend
on it (the law is not invariant to the scale of g).

Models: runs/seed{S}/{system}_mako.safetensors for the system's default l2 and
runs/l2_{value}/seed{S}/… for the others (see `make l2-study`).

    python benchmarks/l2_study.py [--systems grn,reactor_separator] [--episodes 5] [--out docs/studies]
"""

from __future__ import annotations

from pathlib import Path

import mako_rs as mk
import numpy as np
from mako_rs.evaluation import EvalConfig, evaluate_many, final_cost, method_summary
from study_common import parser, save_rows, seed_models, seeds_of

DEFAULT_L2 = {"cartpole": "1e-3", "grn": "0", "reactor_separator": "1e-3"}
VALUES = ("0", "1e-4", "1e-3")


def g_scale(model: mk.KoopmanModel, states: np.ndarray, inputs: np.ndarray) -> tuple[float, float]:
    g = model.encode(states)
    ub = (inputs - model.u_mean) / model.u_std
    return float(np.median(np.linalg.norm(g, axis=1))), float(np.median(np.linalg.norm(ub, axis=1)))


def main() -> None:
    args = parser(__doc__, "grn,reactor_separator,cartpole", 5).parse_args()
    seeds = seeds_of(args)
    cfgs, keys = [], []
    for system in args.systems.split(","):
        for l2 in VALUES:
            paths = seed_models(system, seeds, None if l2 == DEFAULT_L2[system] else f"l2_{l2}")
            missing = [p for p in paths if not Path(p).exists()]
            if missing:
                print(f"skipping {system} l2={l2}: missing {missing}")
                continue
            cfgs.append(EvalConfig(system=system, methods=("mako_robust", "mako_frozen"), episodes=args.episodes,
                                   models={"mako": paths}))
            keys.append((system, l2))
    evs = evaluate_many(cfgs, progress=True)
    rows = []
    for (system, l2), ev in zip(keys, evs):
        models = [mk.KoopmanModel.load(p) for p in ev["config"]["models"]["mako"]]
        for method in ("mako_robust", "mako_frozen"):
            eps = [e for per in ev["results"][method] for e in per]
            row = {
                "system": system, "l2": l2, "method": method, **method_summary(ev, method),
                "median_tail": float(np.median([final_cost(e) for e in eps])),
                "per_seed_median": [float(np.median([e["total_cost"] for e in eps if e["model"] == k]))
                                    for k in range(len(models))],
            }
            if method == "mako_robust":
                sc = [g_scale(models[e["model"]], e["states"][:-1], e["inputs"]) for e in eps]
                row["median_g_norm"] = float(np.median([s[0] for s in sc]))
                row["median_u_norm"] = float(np.median([s[1] for s in sc]))
                row["test_pred"] = [float(m.metadata["metrics"]["best_test_pred"]) for m in models]
            rows.append(row)
    save_rows(rows, args.out, "l2_study.json")
    print("\n| system | l2 | method | median cum. cost (per seed) | mean | median tail | settings regulated | collapsed | median ‖g‖ / ‖ū‖ | test pred. error |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        scale = f"{r['median_g_norm']:.2f} / {r['median_u_norm']:.2f}" if "median_g_norm" in r else ""
        pred = ", ".join(f"{v:.1e}" for v in r.get("test_pred", []))
        print(f"| {r['system']} | {r['l2']} | {r['method']} | {r['median_cost']:.4g} "
              f"({', '.join(f'{v:.3g}' for v in r['per_seed_median'])}) | {r['mean_cost']:.4g} | {r['median_tail']:.3g} | "
              f"{r['settings_regulated']}/9 | {r['collapsed']}/{r['episodes']} | {scale} | {pred} |")


if __name__ == "__main__":
    main()
