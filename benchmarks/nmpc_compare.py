"""The NMPC baselines against MAKO (issue 18): per system, the median per-step time of each
method (inside the Rust closed loop, ``t_total``) and the median cumulative cost per method
over three settings (the low grid corner, the nominal Θ, the high grid corner), the same
seeded initial states and noise for every method; for ``nmpc_adaptive`` also Θ̂ at the end
of every episode against the true Θ.

    python benchmarks/nmpc_compare.py [--systems cartpole,grn,reactor_separator] [--episodes 3]
        [--methods mako_robust,mako_frozen,nmpc_oracle,nmpc_nominal,nmpc_adaptive] [--steps N]
        [--settings first]   # only the low grid corner

Needs the ``baselines`` extra (casadi). Prints figures; asserts nothing. The whole study
(every setting, 10 episodes, the ablations) is benchmarks/baselines_study.py.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import mako_rs as mk
import numpy as np
from mako_rs.evaluation import EvalConfig, evaluate, method_summary


def _recording_adaptive(name: str, cfg: EvalConfig, made: list[Any]) -> Any:
    """nmpc_adaptive's factory, keeping the policies it makes (for their Θ̂ history)."""
    from mako_rs.baselines import estimation

    inner = estimation.nmpc_adaptive(name, cfg)

    def factory(theta: Any) -> Any:
        made.append((np.asarray(theta, dtype=float), inner(theta)))
        return made[-1][1]

    return factory


def _print_theta_hat(made: list[Any]) -> None:
    for theta, pol in made:
        ends = [i - 1 for i in pol.episode_starts[1:]] + [len(pol.theta_hat) - 1]
        for e, i in enumerate(ends):
            hat = pol.theta_hat[i]
            print(f"  theta_hat at {theta.tolist()}, end of episode {e}: {np.array2string(hat, precision=4)} "
                  f"(|err|/|nominal - true| {np.linalg.norm(hat - theta) / np.linalg.norm(pol.theta0 - theta):.2e}); "
                  f"after 10 steps {np.array2string(pol.theta_hat[min(10, len(pol.theta_hat) - 1)], precision=4)}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--systems", default="cartpole,grn,reactor_separator")
    ap.add_argument("--methods", default="mako_robust,mako_frozen,nmpc_oracle,nmpc_nominal,nmpc_adaptive")
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--settings", choices=("corners", "first"), default="corners")
    a = ap.parse_args()
    methods = tuple(a.methods.split(","))
    for name in a.systems.split(","):
        sys_ = mk.system(name)
        grid = np.asarray(sys_.settings)
        settings = ((tuple(grid[0]),) if a.settings == "first"
                    else (tuple(grid[0]), tuple(grid[-1]), tuple(grid[-2])))  # low corner, nominal, high corner
        cfg = EvalConfig(name, methods=methods, settings=settings, episodes=a.episodes, steps=a.steps,
                         threads=a.threads)
        made: list[Any] = []
        policies = {"nmpc_adaptive": _recording_adaptive(name, cfg, made)} if "nmpc_adaptive" in methods else {}
        t0 = time.perf_counter()
        ev = evaluate(cfg, progress=False, policies=policies)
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
        _print_theta_hat(made)


if __name__ == "__main__":
    main()
