"""The plant family's results as markdown: one row per (plant, protocol, setting) with the
median cumulative cost of MAKO-frozen and MAKO-Robust, their ratio, collapsed episodes,
then per (plant, protocol) the largest and the geometric-mean ratio.

    python examples/plant_family/table.py [--out runs/plant_family] [--label before]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import PLANTS, PROTOCOLS


def load(out: Path, label: str, plants: list[str]) -> list[dict]:
    found = []
    for plant in plants:
        for protocol in PROTOCOLS:
            path = out / plant / f"eval_{label}_{protocol}.json"
            if path.exists():
                found.append(json.loads(path.read_text()))
    return found


def fmt(v: float | None) -> str:
    return "–" if v is None else f"{v:.3g}"


def table(results: list[dict]) -> str:
    lines = ["| plant | protocol | setting | where | frozen median | robust median | ratio | "
             "collapsed robust/frozen | regulated robust/frozen |",
             "|---|---|---|---|---:|---:|---:|---|---|"]
    summary = ["| plant | protocol | max ratio | geo-mean ratio | collapsed robust/frozen (all settings) |",
               "|---|---|---:|---:|---|"]
    for res in results:
        ratios, coll = [], [0, 0]
        names = res["param_names"]
        for s in res["settings"]:
            rob, fro = s["methods"]["mako_robust"], s["methods"]["mako_frozen"]
            setting = ", ".join(f"{n}={v:g}" for n, v in zip(names, s["params"]))
            lines.append(f"| {res['plant']} | {res['protocol']} | {setting} | {s['where']} | "
                         f"{fmt(fro['cost_median'])} | {fmt(rob['cost_median'])} | {fmt(s['ratio'])} | "
                         f"{rob['collapsed']}/{fro['collapsed']} | "
                         f"{rob['regulated_episodes']}/{fro['regulated_episodes']} of {rob['episodes']} |")
            if s["ratio"] is not None:
                ratios.append(s["ratio"])
            coll[0] += rob["collapsed"]
            coll[1] += fro["collapsed"]
        geo = math.exp(sum(math.log(r) for r in ratios) / len(ratios)) if ratios else None
        summary.append(f"| {res['plant']} | {res['protocol']} | {fmt(max(ratios) if ratios else None)} | "
                       f"{fmt(geo)} | {coll[0]}/{coll[1]} |")
    return "\n".join(lines) + "\n\n" + "\n".join(summary)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("runs/plant_family"))
    p.add_argument("--label", default="before")
    p.add_argument("--plants", nargs="+", default=list(PLANTS), choices=PLANTS)
    args = p.parse_args(argv)
    results = load(args.out, args.label, args.plants)
    if not results:
        raise SystemExit(f"no eval_{args.label}_*.json under {args.out}")
    print(table(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
