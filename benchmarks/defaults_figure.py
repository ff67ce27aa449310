"""Before/after of the two default changes (control-quality issue): the encoder L2 penalty
(per system: GRN 0, reactor 1e-3) and the first-move penalty (on). MAKO-Robust on 3 training
seeds × the 10 settings × 5 episodes, same initial states, for the four combinations of
(old, new) l2 × (off, on) first-move penalty; writes docs/studies/defaults_{system}.png (median
stage cost per step over all episodes, with the 25–75 % band) and prints the table.

    python benchmarks/defaults_figure.py [--systems grn,reactor_separator] [--episodes 5]
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from mako_rs.evaluation import EvalConfig, evaluate_many, method_summary
from study_common import parser, seed_models, seeds_of

# system -> (old l2 folder, new l2 folder) under runs/: the new default is runs/seedS
L2 = {"grn": ("l2_1e-3", None, "1e-3", "0"), "reactor_separator": ("l2_0", None, "0", "1e-3")}


def main() -> None:
    args = parser(__doc__, "grn,reactor_separator", 5).parse_args()
    seeds = seeds_of(args)
    cfgs, keys = [], []
    for system in args.systems.split(","):
        other, _, other_l2, default_l2 = L2[system]
        for label_l2, folder in ((other_l2, other), (default_l2, None)):
            paths = seed_models(system, seeds, folder)
            for fm in (False, True):
                cfgs.append(EvalConfig(system=system, methods=("mako_robust",), episodes=args.episodes,
                                       models={"mako": paths}, controller={"penalize_first_move": fm}))
                keys.append((system, label_l2, fm))
    evs = evaluate_many(cfgs, progress=True)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    print("| system | encoder l2 | first-move penalty | median cumulative cost | mean | grid settings regulated | collapsed |")
    print("|---|---|---|---|---|---|---|")
    figs = {}
    for (system, l2, fm), ev in zip(keys, evs):
        eps = [e for per in ev["results"]["mako_robust"] for e in per]
        r = method_summary(ev, "mako_robust")
        print(f"| {system} | {l2} | {'on' if fm else 'off'} | {r['median_cost']:.4g} | {r['mean_cost']:.4g} | "
              f"{r['settings_regulated']}/9 | {r['collapsed']}/{r['episodes']} |")
        if system not in figs:
            figs[system] = plt.subplots(figsize=(7, 3.6))
        fig, ax = figs[system]
        c = np.stack([e["costs"] for e in eps])
        med, lo, hi = np.median(c, 0), np.percentile(c, 25, 0), np.percentile(c, 75, 0)
        label = f"l2 = {l2}, first-move penalty {'on' if fm else 'off'}"
        line, = ax.semilogy(med, label=label, lw=1.2)
        ax.fill_between(np.arange(len(med)), lo, hi, color=line.get_color(), alpha=0.12)
    for system, (fig, ax) in figs.items():
        ax.set_title(f"{system}: MAKO-Robust stage cost, median over {args.episodes * 10 * len(seeds)} episodes")
        ax.set_xlabel("control step")
        ax.set_ylabel("stage cost")
        ax.legend(fontsize=7)
        fig.tight_layout()
        Path(args.out).mkdir(parents=True, exist_ok=True)
        fig.savefig(Path(args.out) / f"defaults_{system}.png", dpi=110)


if __name__ == "__main__":
    main()
