"""Per-step time of the MAKO control step (encode, adapt, build, solve; median and p99) for
each system, measured inside the Rust closed loop on the shipped models (release build).

    python benchmarks/bench_step.py [--systems cartpole,grn] [--episodes 3] [--adaptation robust]
        [--option checkpoint=true --option excitation=0.05] [--sigma 0.05 [--estimator]]

``--sigma``: the ``measurement_noise`` scenario (σ of the states' scale); ``--estimator``:
the state estimator on, with ``measurement_std`` = σ × the model's x_std.

Prints figures; asserts nothing about time.
"""

from __future__ import annotations

import argparse
import json
import os
import platform

import mako_rs as mk
import numpy as np
from mako_rs import _core
from mako_rs.evaluation import initial_states


def cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def run_one(system: str, model: mk.KoopmanModel, cfg: object, params: np.ndarray, x0: np.ndarray,
            steps: int, sigma: float = 0.0) -> list[dict]:
    """The episodes of one setting through the one runner (or, on an engine older than it,
    through run_closed_loop, so this script times both sides of a change)."""
    if hasattr(_core, "run_batch"):
        noisy = {"scenario": json.dumps({"name": "measurement_noise", "sigma": sigma}),
                 "scale": [float(v) for v in model.x_std]} if sigma > 0 else {}
        (eps,), _ = _core.run_batch(system, (model._inner, cfg), [(params, x0, len(x0), steps, 0)], seed=0,
                                    noise=True, threads=1, **noisy)
        return eps
    return _core.run_closed_loop(model._inner, cfg, [(params, x0, steps, 0)], noise=True, threads=1)[0]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--systems", default=",".join(mk.SYSTEMS))
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--adaptation", default="robust")
    ap.add_argument("--terminal", help="default: the model file's tuned value, else the system's")
    ap.add_argument("--model", help="model file (single system only)")
    ap.add_argument("--option", action="append", default=[], help="KEY=VALUE, a controller option (JSON value)")
    ap.add_argument("--sigma", type=float, default=0.0, help="measurement noise, a fraction of the states' scale")
    ap.add_argument("--estimator", action="store_true", help="the state estimator with measurement_std = sigma x x_std")
    args = ap.parse_args()
    extra = {k: json.loads(v) for k, _, v in (o.partition("=") for o in args.option)}
    print(f"machine: {cpu_name()}, {os.cpu_count()} cores; one thread per episode run")
    print(f"adaptation={args.adaptation}, terminal={args.terminal or 'the model default'}, options {extra}, "
          f"measurement noise {args.sigma}, estimator {'on' if args.estimator else 'off'}; "
          "times in ms (median / p99)")
    print(f"{'system':<18}{'encode':>16}{'adapt':>16}{'build':>16}{'solve':>16}{'total':>16}"
          f"{'iters':>7}  problems")
    for system in args.systems.split(","):
        model = mk.KoopmanModel.load(args.model) if args.model else mk.pretrained(system)
        # the options a user's controller of this file gets: the file's tuning, then --terminal
        est = {"measurement_std": [args.sigma * float(v) for v in model.x_std]} if args.estimator else {}
        cfg = mk.controller_config(system, args.adaptation, model=model,
                                   **({"terminal": args.terminal} if args.terminal else {}), **est, **extra)
        info = mk.system_info(system)
        x0 = initial_states(system, args.episodes, 0)
        res = run_one(system, model, cfg, info.nominal_params, x0, info.episode_len, args.sigma)
        cols = {k: np.concatenate([e[k] for e in res]) * 1e3
                for k in ("t_encode", "t_adapt", "t_build", "t_solve", "t_total")}
        it = np.concatenate([e["iterations"] for e in res])
        probs = np.concatenate([np.asarray(e["problem"]) for e in res])
        usage = ", ".join(f"{p} {np.mean(probs == p) * 100:.0f}%" for p in ("hard", "soft", "fallback")
                          if np.any(probs == p))
        cells = "".join(f"{np.median(v):>8.3f}/{np.percentile(v, 99):<7.3f}" for v in cols.values())
        d = cfg.to_dict()
        print(f"{system:<18}{cells}{np.median(it):>7.0f}  {usage}  (h={model.h}, {len(probs)} steps; "
              f"alpha={d['alpha']}, input_weight={d['input_weight']}, {d['terminal']})")


if __name__ == "__main__":
    main()
