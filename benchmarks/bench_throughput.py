"""Closed-loop throughput (episodes per second) of the evaluation against the thread count:
the same runs (every method on the 10 settings, shipped models) with 1, 2, … threads.

    python benchmarks/bench_throughput.py [--systems grn] [--episodes 2] [--threads 1,2,4]

Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import os
import time

import mako_rs as mk
from mako_rs.evaluation import EvalConfig, evaluate_many


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--systems", default=",".join(mk.SYSTEMS))
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--threads", default=f"1,{os.cpu_count()}")
    args = ap.parse_args()
    systems = args.systems.split(",")
    print(f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}; systems {systems}, "
          f"{args.episodes} episodes per setting and method")
    print(f"{'threads':>8}{'episodes':>10}{'steps':>10}{'wall s':>9}{'episodes/s':>12}{'steps/s':>11}{'speed-up':>10}")
    base = None
    for t in [int(v) for v in args.threads.split(",")]:
        cfgs = [EvalConfig(system=s, episodes=args.episodes, threads=t) for s in systems]
        t0 = time.perf_counter()
        evs = evaluate_many(cfgs, progress=False, threads=t)
        wall = time.perf_counter() - t0
        eps = [e for ev in evs for per in ev["results"].values() for es in per for e in es]
        steps = sum(len(e["costs"]) for e in eps)
        base = base or wall
        print(f"{t:>8}{len(eps):>10}{steps:>10}{wall:>9.2f}{len(eps) / wall:>12.1f}{steps / wall:>11.0f}{base / wall:>9.2f}×")


if __name__ == "__main__":
    main()
