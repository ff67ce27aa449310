"""A tuned model file against the paper's options in the situations of docs/scenarios.md (the
scenario study's protocol: seeds 0-2 from runs/seedS, the 10 settings, 5 episodes each,
evaluation seed 0): MAKO-Robust's median and mean cumulative cost and the per-seed medians,
with the files' options (their recorded tuning) and with the spec's α, κ and terminal mode
passed explicitly; ``--windows`` adds guard windows. The check behind docs/results.md's
"tuned adaptation options" (a tuner without measurement noise cannot see a step that follows
it). Prints figures; asserts nothing.

    python benchmarks/tuning_scenarios.py grn [--scenarios measurement_noise,input_disturbance,cold_start]
        [--seeds 0,1,2] [--windows 20] [--models-from tuned]

``--models-from F`` reads runs/F/seedS (e.g. copies tuned with ``mako tune``) instead of runs/seedS.
"""

from __future__ import annotations

import argparse

import mako_rs as mk
import numpy as np
import scenario_common as ss
from mako_rs.evaluation import EvalConfig, evaluate_many
from study_common import paper_options


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("system", choices=mk.SYSTEMS)
    p.add_argument("--scenarios", default="measurement_noise,input_disturbance,cold_start")
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--windows", nargs="*", type=float, default=[], help="extra guard windows to run")
    p.add_argument("--models-from", help="runs/FOLDER/seedS instead of runs/seedS")
    a = p.parse_args()
    seeds = [int(s) for s in a.seeds.split(",")]
    settings, _, _ = ss.grid(a.system)
    models = ss.seed_models(a.system, seeds, a.models_from)
    paper = paper_options(a.system)
    variants = {"the files' options": {}, "the paper's options": paper}
    for w in a.windows:
        variants[f"the files' options, window {w:g}"] = {"guard_window": w}
        variants[f"the paper's options, window {w:g}"] = {**paper, "guard_window": w}
    for scen in a.scenarios.split(","):
        for label, opts in variants.items():
            cfgs = [EvalConfig(a.system, methods=("mako_robust",), settings=[s], episodes=5, threads=1,
                               models={"mako": models}, controller=opts, scenario=ss.scenario(a.system, scen, s))
                    for s in settings]
            eps = [e for ev in evaluate_many(cfgs, progress=False, threads=2) for e in ev["results"]["mako_robust"][0]]
            c = np.array([e["total_cost"] for e in eps])
            per_seed = [float(np.median([e["total_cost"] for e in eps if e["model"] == k])) for k in range(len(seeds))]
            print(f"{a.system} {scen} {label}: median {np.median(c):.4g} mean {c.mean():.4g} "
                  f"per-seed medians {[float(f'{v:.4g}') for v in per_seed]}", flush=True)


if __name__ == "__main__":
    main()
