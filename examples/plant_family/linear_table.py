"""The recommended controller against the nominal LQR on the family (issue 35): reads
OUT/<plant>/eval_<label>_<protocol>.json written by

    python examples/plant_family/run.py --methods mako_auto mako_frozen lqr --label linear

and prints, per plant and start protocol, the median cost of MAKO-auto, MAKO-frozen and the
LQR at every setting with MAKO-auto / LQR, and the plants where MAKO-auto is at or below the
LQR at every setting. With --mpc-label, the linear MPC's rows from a second run
(`run.py --methods mako_frozen lqr linear_mpc --label linmpc --skip-train`) join as a column,
with the same count against it.

    python examples/plant_family/linear_table.py [--out runs/plant_family] [--label linear]
        [--mpc-label linmpc]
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
    ap.add_argument("--mpc-label", default=None, help="a run's label whose files hold linear_mpc rows")
    a = ap.parse_args()
    with_mpc = a.mpc_label is not None
    for protocol in PROTOCOLS:
        print(f"\n### start protocol: {protocol}\n")
        extra = (" Linear-MPC | auto / Linear-MPC |", "---|---|") if with_mpc else ("", "")
        print(f"| plant | setting | MAKO-auto | MAKO-frozen | LQR | auto / LQR | auto / frozen |{extra[0]}")
        print(f"|---|---|---|---|---|---|---|{extra[1]}")
        wins, wins_mpc, seen = [], [], []
        for plant in PLANTS:
            f = a.out / plant / f"eval_{a.label}_{protocol}.json"
            if not f.exists():
                continue
            mpc_rows = None
            if with_mpc:
                g = a.out / plant / f"eval_{a.mpc_label}_{protocol}.json"
                if not g.exists():
                    raise SystemExit(f"--mpc-label {a.mpc_label}: {g} is missing")
                mpc_rows = json.loads(g.read_text())["settings"]
            seen.append(plant)
            res = json.loads(f.read_text())
            every = every_mpc = True
            for i, s in enumerate(res["settings"]):
                m = s["methods"]
                auto, frozen, lqr = (m[k]["cost_median"] for k in ("mako_auto", "mako_frozen", "lqr"))
                every &= auto <= lqr
                col = "/".join(str(m[k]["collapsed"]) for k in ("mako_auto", "mako_frozen", "lqr"))
                row = (f"| {plant} | {tuple(s['params'])} {s['where']} | {auto:.4g} | {frozen:.4g} | {lqr:.4g} | "
                       f"{auto / lqr:.3g} | {auto / frozen:.3g} |")
                if mpc_rows is not None:
                    other = mpc_rows[i]
                    if other["params"] != s["params"]:
                        raise SystemExit(f"{plant}: the two runs' settings differ ({other['params']} vs {s['params']})")
                    lin = other["methods"]["linear_mpc"]
                    every_mpc &= auto <= lin["cost_median"]
                    row += f" {lin['cost_median']:.4g} | {auto / lin['cost_median']:.3g} |"
                    col += f"/{lin['collapsed']}"
                clean = "0/0/0/0" if with_mpc else "0/0/0"
                print(row + (f" collapsed {col}" if col != clean else ""))
            if every:
                wins.append(plant)
            if with_mpc and every_mpc:
                wins_mpc.append(plant)
        print(f"\nMAKO-auto <= LQR at every setting: {len(wins)} of {len(seen)} plants ({', '.join(wins) or 'none'})")
        if with_mpc:
            print(f"MAKO-auto <= Linear-MPC at every setting: {len(wins_mpc)} of {len(seen)} plants "
                  f"({', '.join(wins_mpc) or 'none'})")


if __name__ == "__main__":
    main()
