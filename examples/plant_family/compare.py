"""Two labels of the family's evaluations side by side (e.g. before and after the tuning
work): per plant and start protocol, the largest and the geometric-mean ratio of
MAKO-Robust's median cost to MAKO-frozen's over the five settings, and collapsed episodes.

    python examples/plant_family/compare.py [--out runs/plant_family] [--labels before after]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import PLANTS
from table import load


def ratio_stats(results: list[dict]) -> tuple[float, float]:
    """The largest and the geometric-mean ratio over every setting of ``results``."""
    ratios = [s["ratio"] for r in results for s in r["settings"] if s["ratio"] is not None]
    return max(ratios), math.exp(sum(math.log(x) for x in ratios) / len(ratios))


def summary(res: dict) -> tuple[float, float, int, int]:
    col = [sum(s["methods"][m]["collapsed"] for s in res["settings"]) for m in ("mako_robust", "mako_frozen")]
    return (*ratio_stats([res]), col[0], col[1])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("runs/plant_family"))
    p.add_argument("--labels", nargs=2, default=["before", "after"])
    p.add_argument("--plants", nargs="+", default=list(PLANTS), choices=PLANTS)
    args = p.parse_args(argv)
    a, b = ({(r["plant"], r["protocol"]): r for r in load(args.out, lab, args.plants)} for lab in args.labels)
    la, lb = args.labels
    print(f"| plant | protocol | max ratio {la} | {lb} | geo-mean ratio {la} | {lb} | "
          f"collapsed robust/frozen {la} | {lb} | chosen in {lb} |")
    print("|---|---|---:|---:|---:|---:|---|---|---|")
    for key in a:
        if key not in b:
            continue
        (ma, ga, ca, fa), (mb, gb, cb, fb) = summary(a[key]), summary(b[key])
        chosen = {k: v for k, v in b[key]["resolved_controller"]["mako_robust"].items()
                  if k in ("alpha", "input_weight", "terminal")}
        print(f"| {key[0]} | {key[1]} | {ma:.3g} | {mb:.3g} | {ga:.3g} | {gb:.3g} | {ca}/{fa} | {cb}/{fb} | "
              f"α={chosen['alpha']}, κ={chosen['input_weight']}, {chosen['terminal']} |")
    print()
    print(f"| plant | max ratio {la} | {lb} | geo-mean ratio {la} | {lb} | "
          f"settings where robust collapses more than frozen {la} | {lb} |")
    print("|---|---:|---:|---:|---:|---|---|")
    for plant in dict.fromkeys(k[0] for k in a if k in b):
        cells = [pooled([r for k, r in res.items() if k[0] == plant]) for res in (a, b)]
        print(f"| {plant} | {cells[0][0]:.3g} | {cells[1][0]:.3g} | {cells[0][1]:.3g} | {cells[1][1]:.3g} | "
              f"{cells[0][2]} | {cells[1][2]} |")
    return 0


def pooled(results: list[dict]) -> tuple[float, float, str]:
    """Over every protocol and setting of one plant: the largest and geometric-mean ratio, and
    the (protocol, setting) cells where MAKO-Robust collapsed in more episodes than frozen."""
    worse = [f"{r['protocol']} {tuple(s['params'])}" for r in results for s in r["settings"]
             if s["methods"]["mako_robust"]["collapsed"] > s["methods"]["mako_frozen"]["collapsed"]]
    return (*ratio_stats(results), ", ".join(worse) or "none")


if __name__ == "__main__":
    raise SystemExit(main())
