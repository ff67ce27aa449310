"""The family's evaluations over training seeds: one output folder per training seed (the same
dataset, `mako_train --seed S`, evaluation seed 0), one label. Per plant and seed, over both
start protocols and the five settings: the largest and the geometric-mean ratio of
MAKO-Robust's median cost to MAKO-frozen's, the cells where MAKO-Robust collapsed more often
than frozen, and the tuned values; then per plant over the seeds, against issue 16's bar
(largest ratio <= 1.05, geometric mean <= 0.95 where the dynamics move, no extra collapses).

    python examples/plant_family/seeds.py runs/plant_family runs/pf_ts1 runs/pf_ts2 [--label after]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import PLANTS
from compare import pooled
from table import load

BAR_MAX = 1.05


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("outs", nargs="+", type=Path, help="one folder per training seed, in seed order")
    p.add_argument("--label", default="after")
    p.add_argument("--plants", nargs="+", default=list(PLANTS), choices=PLANTS)
    args = p.parse_args(argv)
    rows: dict[str, list[tuple[float, float, str]]] = {}  # plant -> (max, geo-mean, worse cells) per seed
    print("| plant | seed folder | max ratio | geo-mean ratio | cells where robust collapses more than frozen "
          "| chosen (α, κ, terminal) |")
    print("|---|---|---:|---:|---|---|")
    for plant in args.plants:
        for out in args.outs:
            res = load(out, args.label, [plant])
            if not res:
                continue
            mx, gm, worse = pooled(res)
            c = res[0]["resolved_controller"]["mako_robust"]
            chosen = f"{c['alpha']}, {c['input_weight']}, {c['terminal']}"
            rows.setdefault(plant, []).append((mx, gm, worse))
            print(f"| {plant} | {out} | {mx:.3g} | {gm:.3g} | {worse} | {chosen} |")
    print()
    print(f"| plant | seeds | largest max ratio | geo-mean ratios | seeds above {BAR_MAX} | seeds with extra collapses |")
    print("|---|---:|---:|---|---:|---:|")
    for plant, rs in rows.items():
        print(f"| {plant} | {len(rs)} | {max(mx for mx, _, _ in rs):.3g} | {', '.join(f'{gm:.3g}' for _, gm, _ in rs)} | "
              f"{sum(mx > BAR_MAX for mx, _, _ in rs)} | {sum(w != 'none' for _, _, w in rs)} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
