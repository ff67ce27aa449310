"""Where do the robust law's noise sets matter? A sweep of ε_w × ε_v (ball, and the box at
the same values) for MAKO-Robust on the GRN and the reactor, 3 training seeds, the 10
settings, against MAKO (the nominal law) on the same seeds and initial states.

The law removes the projection of the residuals onto the noise sets before the update: it
changes nothing while ε is far below the residuals it sees. Those residuals are measured
here too (median ‖g̃‖ = ‖g_k − Ψ̂X‖ and ‖x̃‖ over the closed loop), so the grid can be read
against the scale of g.

    python benchmarks/eps_study.py [--systems grn,reactor_separator] [--episodes 3] [--out docs/studies]
"""

from __future__ import annotations

import numpy as np
from mako_rs.evaluation import EvalConfig, collapsed, evaluate_many, final_cost
from study_common import parser, save_rows, seed_models, seeds_of

# ε_w, ε_v values: the defaults (first) and values spanning the residuals the law sees
# (median ‖g̃‖ ≈ 8e-4 GRN / 1e-2 reactor, ‖x̃‖ ≈ 1e-4 / 5e-2 on the shipped models).
GRID = {
    "grn": ([1e-6, 1e-3, 1e-2, 1e-1], [1e-4, 1e-3, 1e-2]),
    "reactor_separator": ([1e-8, 1e-3, 1e-2, 1e-1], [1e-8, 1e-3, 1e-2, 1e-1]),
}


def stats(system: str, eps: list[dict]) -> dict:
    T = len(eps[0]["costs"])
    k = max(1, T // 4)
    return {
        "median_cost": float(np.median([e["total_cost"] for e in eps])),
        "mean_cost": float(np.mean([e["total_cost"] for e in eps])),
        "median_transient": float(np.median([np.sum(e["costs"][:k]) for e in eps])),
        "median_tail": float(np.median([final_cost(e) for e in eps])),
        "collapsed": int(sum(collapsed(system, e) for e in eps)),
        "g_err": float(np.median(np.concatenate([e["g_err_norm"][1:] for e in eps]))),
        "x_err": float(np.median(np.concatenate([e["x_err_norm"][1:] for e in eps]))),
    }


def main() -> None:
    ap = parser(__doc__, "grn,reactor_separator", 2)
    ap.add_argument("--sets", default="ball,box")
    args = ap.parse_args()
    seeds = seeds_of(args)
    cfgs, keys = [], []
    for system in args.systems.split(","):
        models = {"mako": seed_models(system, seeds)}
        opts: dict = {}
        for ns in args.sets.split(","):
            for ew in GRID[system][0]:
                for ev in GRID[system][1]:
                    opts[f"robust_{ns}_{ew:g}_{ev:g}"] = {"noise_set": ns, "eps_w": ew, "eps_v": ev}
        # One EvalConfig per option set (methods share the model list and initial states).
        cfgs.append(EvalConfig(system=system, methods=("mako",), episodes=args.episodes, models=models))
        keys.append((system, "nominal", None))
        for name, o in opts.items():
            cfgs.append(EvalConfig(system=system, methods=("mako_robust",), episodes=args.episodes,
                                   models=models, controller=o))
            keys.append((system, name, o))
    evs = evaluate_many(cfgs, progress=True)
    rows = []
    for (system, name, o), ev in zip(keys, evs):
        method = "mako" if o is None else "mako_robust"
        eps = [e for per in ev["results"][method] for e in per]
        rows.append({"system": system, "name": name, **(o or {"noise_set": "-", "eps_w": 0.0, "eps_v": 0.0}),
                     **stats(system, eps)})
    save_rows(rows, args.out, "eps_study.json")
    for system in args.systems.split(","):
        rs = [r for r in rows if r["system"] == system]
        nom = rs[0]
        print(f"\n### {system}: MAKO (nominal law) median cost {nom['median_cost']:.4g}, transient "
              f"{nom['median_transient']:.4g}, tail {nom['median_tail']:.3g}; residuals median "
              f"‖g̃‖ {nom['g_err']:.2e}, ‖x̃‖ {nom['x_err']:.2e}\n")
        for ns in args.sets.split(","):
            ews, evs_ = GRID[system]
            print(f"{ns}: median cumulative cost relative to MAKO [collapsed episodes]; rows ε_w, columns ε_v\n")
            print("| ε_w \\ ε_v | " + " | ".join(f"{v:g}" for v in evs_) + " |")
            print("|---|" + "---|" * len(evs_))
            for ew in ews:
                cells = []
                for ev in evs_:
                    r = next(r for r in rs if r["noise_set"] == ns and r["eps_w"] == ew and r["eps_v"] == ev)
                    c = f"{r['median_cost'] / nom['median_cost']:.3f}"
                    if r["collapsed"]:
                        c += f" [{r['collapsed']}]"
                    cells.append(c)
                print(f"| {ew:g} | " + " | ".join(cells) + " |")
            print()


if __name__ == "__main__":
    main()
