"""``nmpc_adaptive`` (Θ̂ from an EKF) against ``nmpc_oracle`` (true Θ), ``nmpc_nominal`` and
MAKO-Robust at one off-nominal setting (the grid's first corner): per system, the median
per-step time (inside the Rust closed loop, ``t_total``), the median cumulative cost, and
Θ̂ at the end of every episode against the true Θ.

    python benchmarks/nmpc_adaptive.py [--systems cartpole,grn,reactor_separator] [--episodes 3]
        [--steps N] [--methods nmpc_adaptive,nmpc_oracle,nmpc_nominal,mako_robust]

Needs the ``baselines`` extra (casadi). Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import mako_rs as mk
import numpy as np
from mako_rs.baselines import estimation
from mako_rs.evaluation import EvalConfig, evaluate, method_summary


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--systems", default="cartpole,grn,reactor_separator")
    ap.add_argument("--methods", default="nmpc_adaptive,nmpc_oracle,nmpc_nominal,mako_robust")
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    methods = tuple(a.methods.split(","))
    for name in a.systems.split(","):
        sys_ = mk.system(name)
        assert sys_.settings is not None
        setting = tuple(map(float, sys_.settings[0]))
        cfg = EvalConfig(name, methods=methods, settings=(setting,), episodes=a.episodes, steps=a.steps,
                         threads=a.threads)
        made: list[Any] = []
        inner = estimation.nmpc_adaptive(name, cfg)

        def recording(theta: Any, inner: Any = inner, made: list[Any] = made) -> Any:
            made.append(inner(theta))
            return made[-1]

        policies = {"nmpc_adaptive": recording} if "nmpc_adaptive" in methods else {}
        t0 = time.perf_counter()
        ev = evaluate(cfg, progress=False, policies=policies)
        print(f"{name}: setting {list(setting)}, {a.episodes} episodes of {ev['config']['steps']} steps, "
              f"wall {time.perf_counter() - t0:.0f} s")
        for m in methods:
            s = method_summary(ev, m)
            eps = ev["results"][m][0]
            t = np.concatenate([np.asarray(e["t_total"]) for e in eps])
            costs = ", ".join(f"{e['total_cost']:.4f}" for e in eps)
            print(f"  {m:14s} median cost {s['median_cost']:10.4f} ({costs})  collapsed {s['collapsed']}/{s['episodes']}"
                  f"  step median {1e3 * np.median(t):.2f} ms  p99 {1e3 * np.quantile(t, 0.99):.2f} ms")
        for pol in made:
            ends = [i - 1 for i in pol.episode_starts[1:]] + [len(pol.theta_hat) - 1]
            th = np.asarray(setting)
            for e, i in enumerate(ends):
                hat = pol.theta_hat[i]
                print(f"  theta_hat end of episode {e}: {np.array2string(hat, precision=4)} "
                      f"(true {list(setting)}, |err|/|nominal - true| "
                      f"{np.linalg.norm(hat - th) / np.linalg.norm(pol.theta0 - th):.2e}); "
                      f"after 10 steps {np.array2string(pol.theta_hat[min(10, len(pol.theta_hat) - 1)], precision=4)}")


if __name__ == "__main__":
    main()
