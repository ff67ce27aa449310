"""Markdown tables for docs/results.md from the evaluation outputs (docs/results/SYSTEM/)
and the shipped models' training records.

    python benchmarks/results_tables.py [docs/results]
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import mako_rs as mk
import numpy as np
from mako_rs.evaluation import METHOD_LABELS, REGULATION_THRESHOLD

KIND_LABELS = {"mako": "MAKO", "desko": "DeSKO-style"}


def main() -> None:
    root = Path(sys.argv[1] if len(sys.argv) > 1 else "docs/results")
    print("### Prediction error (normalized MSE over the 15 predicted steps, best-validation "
          "checkpoint; one value per training seed, the shipped model first)\n")
    print("| system | MAKO validation | MAKO test | DeSKO-style validation | DeSKO-style test | MAKO training time |")
    print("|---|---|---|---|---|---|")
    for s in mk.SYSTEMS:
        cfgp = root / s / "config.json"
        models = json.loads(cfgp.read_text())["models"] if cfgp.exists() else {
            k: {"all": [{"metadata": mk.pretrained(s, k).metadata}]} for k in ("mako", "desko")}
        met = {k: [m["metadata"]["metrics"] for m in v.get("all", [v])] for k, v in models.items()}
        def col(k: str, key: str, met: dict = met) -> str:
            return ", ".join(f"{m[key]:.1e}" for m in met.get(k, []))
        times = ", ".join(f"{m['wall_time_s']:.0f}" for m in met["mako"])
        print(f"| {s} | {col('mako', 'best_val_pred')} | {col('mako', 'best_test_pred')} | "
              f"{col('desko', 'best_val_pred')} | {col('desko', 'best_test_pred')} | {times} s |")
    print()
    for path in sorted(root.glob("*/summary.csv")):
        system_table(path)


def system_table(path: Path) -> None:
    rows = list(csv.DictReader(path.open()))
    eps = list(csv.DictReader((path.parent / "episodes.csv").open()))
    full = json.loads((path.parent / "config.json").read_text())
    cfg = full["config"]
    seeds = {k: [m["metadata"].get("seed") for m in v.get("all", [v])] for k, v in full["models"].items()}
    s = cfg["system"]
    if cfg.get("controller"):
        print(f"({path.parent.name}: controller options {cfg['controller']})\n")
    methods = list(dict.fromkeys(r["method"] for r in rows))
    names = mk.system_info(s).param_names
    k = max(len(v) for v in seeds.values())
    thr = REGULATION_THRESHOLD[s]
    kinds = "; ".join(f"{KIND_LABELS.get(kind, kind)} {', '.join(str(x) for x in v)}" for kind, v in seeds.items())
    print(f"### {path.parent.name}: cumulative cost per setting\n")
    print(f"Median [mean] over {cfg['episodes']} episodes × {k} models (training seeds: {kinds}); tail stage "
          f"cost median; ✗ = not regulated (median tail ≥ {thr:g}); (c: collapsed episodes)\n")
    print("| setting | " + " | ".join(METHOD_LABELS[m] for m in methods) + " |")
    print("|---|" + "---|" * len(methods))
    by = {(r["method"], int(r["setting"])): r for r in rows}
    for si, p in enumerate(cfg["settings"]):
        label = ", ".join(f"{n}={v:g}" for n, v in zip(names, p))
        if si == 9:
            label += " (nominal)"
        cells = []
        for m in methods:
            r = by[(m, si)]
            c = (f"{float(r['cost_median']):.4g} [{float(r['cost_mean']):.4g}] "
                 f"{float(r['final_cost_median']):.2g}{'' if r['regulated'] == 'True' else ' ✗'}")
            if int(r["collapsed"]):
                c += f" (c {r['collapsed']})"
            cells.append(c)
        print(f"| {label} | " + " | ".join(cells) + " |")
    print()
    print("| method | median cumulative cost (all episodes) | mean | grid settings regulated | collapsed episodes | "
          "early terminations | hard / soft / fallback | Clarabel fallbacks | step time median / p99 (ms) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for m in methods:
        rs = [by[(m, si)] for si in range(len(cfg["settings"]) - 1)]  # the 9-point grid
        allr = [by[(m, si)] for si in range(len(cfg["settings"]))]
        costs = [float(e["total_cost"]) for e in eps if e["method"] == m]
        ok = sum(r["regulated"] == "True" for r in rs)
        print(f"| {METHOD_LABELS[m]} | {np.median(costs):.4g} | {np.mean(costs):.4g} | {ok} / 9 | "
              f"{sum(int(r['collapsed']) for r in allr)} / {len(costs)} | "
              f"{100 * np.mean([float(r['termination_rate']) for r in allr]):.0f} % | "
              f"{100 * np.mean([float(r['hard_frac']) for r in allr]):.0f} / "
              f"{100 * np.mean([float(r['soft_frac']) for r in allr]):.0f} / "
              f"{sum(int(r['fallbacks']) for r in allr)} | {sum(int(r['clarabel_fallbacks']) for r in allr)} | "
              f"{np.median([float(r['t_median_ms']) for r in allr]):.3f} / "
              f"{np.max([float(r['t_p99_ms']) for r in allr]):.3f} |")
    print()


if __name__ == "__main__":
    main()
