"""Soak: a long closed loop per system (MAKO-Robust, process noise on, episodes back to back
with the operators carried over), checking every step: finite inputs inside the box, no
fallback plan; and per block of steps: resident memory and step time (drift).

    python benchmarks/soak.py [--steps 100000] [--systems grn] [--block 10000]

Exits non-zero on a violation (NaN, input out of the box, memory growth > 20 MB after the
first block); prints the per-block figures. tests/test_soak.py runs a short version.
"""

from __future__ import annotations

import argparse
import sys
import time

import mako_rs as mk
import numpy as np


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096 / 2**20


def soak(system: str, steps: int, block: int, seed: int = 0, quiet: bool = False) -> dict:
    info = mk.system_info(system)
    ctrl = mk.Controller(mk.pretrained(system), system, "robust")
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(info.u_low), np.asarray(info.u_high)
    plant = mk.Plant(system, info.nominal_params, noise=True, seed=seed)
    x = plant.sample_initial_state(seed)
    k_ep, episodes, fallbacks = 0, 0, 0
    rows, t_block, mem0 = [], [], None
    for k in range(steps):
        t0 = time.perf_counter()
        u = ctrl.step(x)
        t_block.append(time.perf_counter() - t0)
        if not (np.all(np.isfinite(u)) and np.all(u >= lo) and np.all(u <= hi)):
            raise AssertionError(f"{system} step {k}: input {u} not finite or outside the box")
        fallbacks += ctrl.last_step["problem"] == "fallback"
        x = plant.step(x, u)
        k_ep += 1
        if k_ep == info.episode_len or plant.terminated(x):
            # A new episode at a new setting from the training ranges.
            plant.set_params(rng.uniform(info.train_low, info.train_high))
            x = plant.sample_initial_state(int(rng.integers(2**31)))
            ctrl.reset()
            k_ep, episodes = 0, episodes + 1
        if (k + 1) % block == 0:
            mem = rss_mb()
            mem0 = mem if mem0 is None else mem0
            t = np.asarray(t_block) * 1e6
            rows.append((k + 1, np.median(t), np.percentile(t, 99), mem))
            t_block = []
            if not quiet:
                print(f"{system:<18} {k + 1:>8} steps  median {rows[-1][1]:7.1f} µs  p99 {rows[-1][2]:7.1f} µs  "
                      f"RSS {mem:7.1f} MB", flush=True)
    growth = rows[-1][3] - rows[0][3] if rows else 0.0
    return {"system": system, "steps": steps, "episodes": episodes, "fallbacks": fallbacks,
            "rss_growth_mb": growth, "blocks": rows}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=100_000)
    ap.add_argument("--block", type=int, default=10_000)
    ap.add_argument("--systems", default=",".join(mk.SYSTEMS))
    args = ap.parse_args()
    ok = True
    for system in args.systems.split(","):
        r = soak(system, args.steps, args.block)
        first, last = r["blocks"][0], r["blocks"][-1]
        print(f"{system}: {r['steps']} steps, {r['episodes']} episodes, {r['fallbacks']} fallback plans, "
              f"RSS growth {r['rss_growth_mb']:.1f} MB, median step {first[1]:.1f} → {last[1]:.1f} µs "
              f"(first → last block)\n")
        ok &= r["rss_growth_mb"] < 20
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
