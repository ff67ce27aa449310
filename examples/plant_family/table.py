"""The plant family's results as markdown: one row per (plant, protocol, setting) with the
median cumulative cost of MAKO-frozen and an adaptive method (MAKO-Robust unless --method),
their ratio, collapsed episodes, then per (plant, protocol) the largest and the
geometric-mean ratio.

    python examples/plant_family/table.py [--out runs/plant_family] [--label before] [--method mako_rls]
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


SHORT = {"mako_robust": "robust", "mako": "mako", "mako_rls": "rls"}


def ratio_of(s: dict, method: str) -> float | None:
    """The method's median over MAKO-frozen's at one setting (files from before --methods
    carry MAKO-Robust's only, as ``ratio``)."""
    return s["ratios"][method] if "ratios" in s else s["ratio"] if method == "mako_robust" else None


def table(results: list[dict], method: str = "mako_robust") -> str:
    a = SHORT.get(method, method)
    lines = [f"| plant | protocol | setting | where | frozen median | {a} median | ratio | "
             f"collapsed {a}/frozen | regulated {a}/frozen |",
             "|---|---|---|---|---:|---:|---:|---|---|"]
    summary = [f"| plant | protocol | max ratio | geo-mean ratio | collapsed {a}/frozen (all settings) |",
               "|---|---|---:|---:|---|"]
    for res in results:
        ratios, coll = [], [0, 0]
        names = res["param_names"]
        for s in res["settings"]:
            if method not in s["methods"]:
                raise SystemExit(f"{res['plant']} {res['protocol']}: no {method} in this run (run.py --methods)")
            rob, fro = s["methods"][method], s["methods"]["mako_frozen"]
            ratio = ratio_of(s, method)
            setting = ", ".join(f"{n}={v:g}" for n, v in zip(names, s["params"]))
            lines.append(f"| {res['plant']} | {res['protocol']} | {setting} | {s['where']} | "
                         f"{fmt(fro['cost_median'])} | {fmt(rob['cost_median'])} | {fmt(ratio)} | "
                         f"{rob['collapsed']}/{fro['collapsed']} | "
                         f"{rob['regulated_episodes']}/{fro['regulated_episodes']} of {rob['episodes']} |")
            if ratio is not None:
                ratios.append(ratio)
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
    p.add_argument("--method", default="mako_robust", choices=list(SHORT), help="the adaptive method against frozen")
    args = p.parse_args(argv)
    results = load(args.out, args.label, args.plants)
    if not results:
        raise SystemExit(f"no eval_{args.label}_*.json under {args.out}")
    print(table(results, args.method))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
