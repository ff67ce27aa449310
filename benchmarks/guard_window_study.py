"""The guard's window and margin on the SPEC §7 protocol (docs/spec.md §4): MAKO-Robust on the
five training seeds (runs/seedS, `make seeds`), one line per guard setting and system with the
median, mean and largest cumulative cost, the fallbacks, and the per-seed means.

    python benchmarks/guard_window_study.py [--systems grn cartpole] [--windows 20 100]
        [--margins 9] [--off] [--seeds 0 1 2 3 4] [--paper-options]

The table of docs/spec.md §4 was measured before the cartpole's and the GRN's files carried
tuned adaptation options; ``--paper-options`` passes the spec's α, κ and terminal mode
explicitly (explicit options win over a file's tuning) and reproduces it.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from mako_rs.evaluation import EvalConfig, evaluate_many
from study_common import paper_options, seed_models


def run(system: str, opts: dict, seeds: list[int]) -> str:
    cfg = EvalConfig(system=system, methods=("mako_robust",), episodes=10, models={"mako": seed_models(system, seeds)},
                     controller=opts)
    t0 = time.perf_counter()
    res = evaluate_many([cfg], progress=False)[0]["results"]["mako_robust"]
    c = np.array([[e["total_cost"] for e in eps] for eps in res])  # settings x (models * episodes)
    resets = sum(int(np.sum(e.get("guard_reset", 0))) for eps in res for e in eps)
    per_seed = c.reshape(c.shape[0], len(seeds), -1).transpose(1, 0, 2).reshape(len(seeds), -1)
    return (f"{system} {json.dumps(opts)}: median {np.median(c):.4g} mean {c.mean():.4g} max {c.max():.4g} "
            f"fallbacks {resets}; per-seed means {[float(f'{v:.4g}') for v in per_seed.mean(axis=1)]} "
            f"({time.perf_counter() - t0:.0f} s)")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--systems", nargs="+", default=["cartpole", "grn", "reactor_separator"])
    p.add_argument("--windows", nargs="+", type=float, default=[20.0, 100.0])
    p.add_argument("--margins", nargs="+", type=float, default=[9.0])
    p.add_argument("--off", action="store_true", help="also the guard switched off")
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    p.add_argument("--paper-options", action="store_true",
                   help="the spec's alpha, input_weight and terminal, not the files' tuned ones")
    a = p.parse_args()
    variants = ([{"guard": False}] if a.off else []) + [
        {"guard_window": w, "guard_margin": m} for m in a.margins for w in a.windows]
    for system in a.systems:
        paper = paper_options(system) if a.paper_options else {}
        for opts in variants:
            print(run(system, {**opts, **paper}, a.seeds), flush=True)


if __name__ == "__main__":
    main()
