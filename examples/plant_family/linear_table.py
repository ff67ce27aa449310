"""The recommended controller against the nominal LQR on the family (issue 35): reads
OUT/<plant>/eval_<label>_<protocol>.json written by

    python examples/plant_family/run.py --methods mako_auto mako_frozen lqr --label linear

and prints, per plant and start protocol, the median cost of MAKO-auto, MAKO-frozen and the
LQR at every setting with MAKO-auto / LQR, and the plants where MAKO-auto is at or below the
LQR at every setting.

    python examples/plant_family/linear_table.py [--out runs/plant_family] [--label linear]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from common import PLANTS, PROTOCOLS


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("runs/plant_family"))
    ap.add_argument("--label", default="linear")
    a = ap.parse_args()
    for protocol in PROTOCOLS:
        print(f"\n### start protocol: {protocol}\n")
        print("| plant | setting | MAKO-auto | MAKO-frozen | LQR | auto / LQR | auto / frozen |")
        print("|---|---|---|---|---|---|---|")
        wins, seen = [], []
        for plant in PLANTS:
            f = a.out / plant / f"eval_{a.label}_{protocol}.json"
            if not f.exists():
                continue
            seen.append(plant)
            res = json.loads(f.read_text())
            every = True
            for s in res["settings"]:
                m = s["methods"]
                auto, frozen, lqr = (m[k]["cost_median"] for k in ("mako_auto", "mako_frozen", "lqr"))
                every &= auto <= lqr
                col = "/".join(str(m[k]["collapsed"]) for k in ("mako_auto", "mako_frozen", "lqr"))
                print(f"| {plant} | {tuple(s['params'])} {s['where']} | {auto:.4g} | {frozen:.4g} | {lqr:.4g} | "
                      f"{auto / lqr:.3g} | {auto / frozen:.3g} |" + (f" collapsed {col}" if col != "0/0/0" else ""))
            if every:
                wins.append(plant)
        print(f"\nMAKO-auto <= LQR at every setting: {len(wins)} of {len(seen)} plants ({', '.join(wins) or 'none'})")


if __name__ == "__main__":
    main()
