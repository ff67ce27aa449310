"""The Riccati terminal cost (``terminal_cost="riccati"``) in closed loop, against the output
terminal cost (issue 35; docs/own_system.md, "The LQR still wins near upright").

    python benchmarks/riccati_terminal_study.py pendulum MODEL.safetensors [--episodes 10]
    python benchmarks/riccati_terminal_study.py shipped [--systems cartpole,grn] [--episodes 5]

``pendulum``: Gymnasium's Pendulum-v1 (examples/pendulum) with a model its route trained,
MAKO-auto (the file's choice) with several MPC variants, median cost per setting over the
LQR's (the same seeded starts). ``shipped``: MAKO-auto with and without the Riccati cost
on the SPEC §7 grid, cost ratio per setting. Prints the tables; asserts nothing.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
ENV_W = {"q_physical": [1.0, 0.1], "r": [1e-4]}
PENDULUM_VARIANTS = {
    "output": {"terminal_cost": "output"},
    "riccati": {"terminal_cost": "riccati"},
    "riccati, env weights": {"terminal_cost": "riccati", **ENV_W},
    "riccati, env weights, H 8": {"terminal_cost": "riccati", **ENV_W, "horizon": 8},
    "riccati, env weights + input cost": {"terminal_cost": "riccati", **ENV_W, "input_cost": [0.00098]},
    "output, env weights, H 32": {**ENV_W, "horizon": 32},
    "riccati, env weights, H 32": {"terminal_cost": "riccati", **ENV_W, "horizon": 32},
}


def pendulum(model_path: str, episodes: int) -> None:
    sys.path.insert(0, str(ROOT / "examples" / "pendulum"))
    import mako_rs as mk
    import plant as pd
    from mako_rs.evaluation import summarize

    model = mk.KoopmanModel.load(model_path)
    print("the file's choice:", (model.metadata.get("controller_choice") or {}).get("chosen"))
    kw = dict(episodes=episodes, steps=200, seed=0, progress=False)
    lqr = {r["setting"]: r["cost_median"] for r in summarize(mk.run_episodes(pd.SYSTEM, model, methods=("lqr",), **kw))}
    print(f"{'MAKO-auto variant':<36}" + "".join(f"{str(s):>14}" for s in pd.SETTINGS) + "   (median cost / LQR's)")
    for name, opts in PENDULUM_VARIANTS.items():
        t = time.perf_counter()
        ev = mk.run_episodes(pd.SYSTEM, model, methods=("mako_auto",), controller=opts or None, **kw)
        cost = {r["setting"]: r["cost_median"] for r in summarize(ev)}
        print(f"{name:<36}" + "".join(f"{cost[i] / lqr[i]:>14.3f}" for i in range(len(pd.SETTINGS)))
              + f"   {time.perf_counter() - t:.1f} s")
    print("LQR median cost:", [round(lqr[i], 4) for i in range(len(pd.SETTINGS))])


def shipped(systems: list[str], episodes: int) -> None:
    import mako_rs as mk
    from mako_rs.evaluation import summarize

    for system in systems:
        model = mk.pretrained(system)
        out = {}
        for name, opts in (("output", None), ("riccati", {"terminal_cost": "riccati"})):
            t = time.perf_counter()
            ev = mk.run_episodes(system, model, methods=("mako_auto",), episodes=episodes, seed=0, progress=False,
                                 controller=opts)
            out[name] = np.array([r["cost_median"] for r in summarize(ev)])
            print(f"{system} {name}: {time.perf_counter() - t:.1f} s", flush=True)
        r = out["riccati"] / out["output"]
        print(f"{system}: riccati / output per setting {np.round(r, 3).tolist()}; geometric mean "
              f"{float(np.exp(np.mean(np.log(r)))):.3f}", flush=True)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("what", choices=("pendulum", "shipped"))
    p.add_argument("model", nargs="?")
    p.add_argument("--systems", default="cartpole,grn,reactor_separator")
    p.add_argument("--episodes", type=int, default=None)
    a = p.parse_args()
    warnings.simplefilter("ignore")  # the outside settings' OutOfTrainingRangeWarning
    if a.what == "pendulum":
        if not a.model:
            p.error("pendulum needs the MODEL the example's route trained (runs/pendulum/pendulum_mako.safetensors)")
        pendulum(a.model, a.episodes or 10)
    else:
        shipped(a.systems.split(","), a.episodes or 5)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
