"""Wall time of one sweep on the local backend and on a local Ray instance with the same
number of CPUs (Ray's start-up included), each into a fresh folder, and whether the two
give the same episodes (bit for bit, timing columns aside).

    python benchmarks/sweep_timing.py examples/sweeps/eps_alpha.toml [--seeds 0] [--cpus 2]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

from mako_rs.sweep import load, sweep
from mako_rs.sweep.report import comparable


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("spec")
    ap.add_argument("--seeds", default=None, help="restrict train_seed to these (comma-separated)")
    ap.add_argument("--cpus", type=int, default=os.cpu_count())
    args = ap.parse_args()
    spec = load(args.spec)
    if args.seeds is not None:
        grid = {**spec.grid, "train_seed": [int(s) for s in args.seeds.split(",")]}
        spec = type(spec)(**{**spec.__dict__, "grid": grid})
    res = {}
    with tempfile.TemporaryDirectory() as d:
        for backend in ("local", "ray"):
            t0 = time.perf_counter()
            r = sweep(spec, Path(d) / backend, backend=backend, workers=args.cpus, progress=False, plots=False)
            res[backend] = {"wall_s": time.perf_counter() - t0, "cells": r["ran"]}
            print(f"{backend}: {r['ran']} cells in {res[backend]['wall_s']:.1f} s", flush=True)
        same = comparable(Path(d) / "local") == comparable(Path(d) / "ray")
    print(json.dumps({"machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
                      "cpus": args.cpus, "seeds": args.seeds, **{k: round(v["wall_s"], 1) for k, v in res.items()},
                      "cells": res["local"]["cells"], "identical_episodes": same}))


if __name__ == "__main__":
    main()
