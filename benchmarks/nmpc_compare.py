"""The NMPC baselines against MAKO (issue 18): per system, the median per-step time of
``nmpc_oracle`` (inside the Rust closed loop, ``t_total``) and the median cumulative cost per
method over three settings (the low grid corner, the nominal Θ, the high grid corner),
the same seeded initial states and noise for every method.

    python benchmarks/nmpc_compare.py [--systems cartpole,grn,reactor_separator] [--episodes 3]
        [--methods mako_robust,mako_frozen,nmpc_oracle,nmpc_nominal] [--steps N]

Needs the ``baselines`` extra (casadi). Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import time

import mako_rs as mk
import numpy as np
from mako_rs.evaluation import EvalConfig, evaluate, method_summary


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--systems", default="cartpole,grn,reactor_separator")
    ap.add_argument("--methods", default="mako_robust,mako_frozen,nmpc_oracle,nmpc_nominal")
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    methods = tuple(a.methods.split(","))
    for name in a.systems.split(","):
        sys_ = mk.system(name)
        grid = np.asarray(sys_.settings)
        settings = (tuple(grid[0]), tuple(grid[-1]), tuple(grid[-2]))  # low corner, nominal, high corner
        cfg = EvalConfig(name, methods=methods, settings=settings, episodes=a.episodes, steps=a.steps,
                         threads=a.threads)
        t0 = time.perf_counter()
        ev = evaluate(cfg, progress=False)
        wall = time.perf_counter() - t0
        print(f"{name}: settings {[list(map(float, s)) for s in settings]}, {a.episodes} episodes each, "
              f"wall {wall:.0f} s")
        for m in methods:
            s = method_summary(ev, m)
            eps = [e for es in ev["results"][m] for e in es]
            t = np.concatenate([np.asarray(e["t_total"]) for e in eps])
            per_setting = [float(np.median([e["total_cost"] for e in es])) for es in ev["results"][m]]
            print(f"  {m:16s} median cost {s['median_cost']:10.4f}  per setting "
                  f"{', '.join(f'{c:.4f}' for c in per_setting)}  collapsed {s['collapsed']}/{s['episodes']}  "
                  f"step median {1e3 * np.median(t):.2f} ms  p99 {1e3 * np.quantile(t, 0.99):.2f} ms")


if __name__ == "__main__":
    main()
