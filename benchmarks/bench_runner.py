"""Throughput of the one closed-loop runner across the language boundary (issue 17): steps/s
of a trivial Python policy on a Rust plant, of the MAKO controller (Rust) on a Python plant,
and of both in Rust for scale, all through ``_core.run_batch`` on one thread.

    python benchmarks/bench_runner.py [--steps 200000] [--repeats 3]

Prints figures (best of the repeats); asserts nothing about time. Target of the first row:
>= 100 000 steps/s.
"""

from __future__ import annotations

import argparse
import time

import mako_rs as mk
import numpy as np
from mako_rs import _core
from mako_rs.evaluation import PlantCallbacks


class Zero:
    """The trivial policy: u = 0, a preallocated array."""

    def __init__(self, m: int) -> None:
        self.u = np.zeros(m)

    def step(self, x: np.ndarray) -> np.ndarray:
        return self.u


def python_grn_plant() -> mk.System:
    """The GRN as a Python plant (its step calls the Rust plant: the cost measured is the
    boundary, not numpy arithmetic)."""
    return mk.system("grn")


def rate(plant, controller, params, x0, steps: int, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        (eps,), _ = _core.run_batch(plant, controller, [(np.asarray(params, float), x0, 1, steps, 0)], seed=0,
                                    noise=False, threads=1)
        best = min(best, time.perf_counter() - t0)
        assert len(eps[0]["costs"]) == steps, "the episode ran to the end"
    return steps / best


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=200_000)
    ap.add_argument("--mako-steps", type=int, default=4_000)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    grn = mk.system("grn")
    theta = grn.settings[-1]
    x0 = np.array([grn.spec.x_ref])  # at the set point (a long episode stays finite)
    model = mk.pretrained("grn")
    cfg = mk.controller_config("grn", "robust")
    py_plant = PlantCallbacks(python_grn_plant(), lambda x, u: float((x[3] - 6.0) ** 2))
    rows = [
        ("Python policy (u = 0) on the Rust GRN plant", rate("grn", lambda th: Zero(3), theta, x0, args.steps,
                                                               args.repeats)),
        ("MAKO-Robust (Rust) on a Python GRN plant", rate(py_plant, (model._inner, cfg), theta, x0, args.mako_steps,
                                                           args.repeats)),
        ("MAKO-Robust (Rust) on the Rust GRN plant", rate("grn", (model._inner, cfg), theta, x0, args.mako_steps,
                                                           args.repeats)),
        ("Python policy (u = 0) on a Python GRN plant", rate(py_plant, lambda th: Zero(3), theta, x0, args.mako_steps * 5,
                                                              args.repeats)),
    ]
    print("one thread, best of", args.repeats)
    for name, r in rows:
        print(f"{name:<48} {r:>12,.0f} steps/s  ({1e6 / r:8.2f} µs/step)")


if __name__ == "__main__":
    main()
