"""Two runs of the scenario study's main part side by side (docs/scenarios.md): per system and
scenario, the pooled median cumulative cost of MAKO-Robust, MAKO and MAKO-frozen in each, and
MAKO-Robust's ratio to frozen. For a page measured under older defaults against a rerun.

    python benchmarks/scenario_study.py run --parts main --out /tmp/scen_now
    python benchmarks/scenario_compare.py docs/scenarios /tmp/scen_now [--systems cartpole,grn,reactor_separator]

Prints a markdown table; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from scenario_common import MAKO, SCENARIOS, _costs, _med


def medians(folder: Path, system: str) -> dict[tuple[str, str], float]:
    """(scenario, method) -> the median J pooled over settings and seeds (the page's "median J")."""
    rows = json.loads((folder / f"{system}_main.json").read_text())["rows"]
    return {(sc, m): _med(_costs(rows, m, sc)) for sc in SCENARIOS for m in MAKO}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("then", type=Path)
    p.add_argument("now", type=Path)
    p.add_argument("--systems", default="cartpole,grn,reactor_separator")
    a = p.parse_args()
    print("| system | scenario | MAKO-Robust then → now | MAKO then → now | MAKO-frozen then → now "
          "| MAKO-Robust / frozen then → now |")
    print("|---|---|---|---|---|---|")
    for system in a.systems.split(","):
        o, n = medians(a.then, system), medians(a.now, system)
        for sc in SCENARIOS:
            cells = " | ".join(f"{o[(sc, m)]:.4g} → {n[(sc, m)]:.4g}" for m in ("mako_robust", "mako", "mako_frozen"))
            ratio = (f"{o[(sc, 'mako_robust')] / o[(sc, 'mako_frozen')]:.3g} → "
                     f"{n[(sc, 'mako_robust')] / n[(sc, 'mako_frozen')]:.3g}")
            print(f"| {system} | {sc} | {cells} | {ratio} |")


if __name__ == "__main__":
    main()
