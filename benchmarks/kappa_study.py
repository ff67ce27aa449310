"""The input weight κ of the adaptation law (X = [g; κū]; κ = 1 is the paper's law) on all
three systems: MAKO-Robust with κ ∈ {3, 1, 1/3} on 3 training seeds, the 10 settings,
against the same seeds and initial states. κ < 1 moves corrections from B̂ to Â (what the
reactor preferred in scale_study.py), κ > 1 the other way.

    python benchmarks/kappa_study.py [--systems cartpole,grn,reactor_separator] [--episodes 3]
"""

from __future__ import annotations

from mako_rs.evaluation import EvalConfig, evaluate_many, method_summary
from study_common import parser, save_rows, seed_models, seeds_of

KAPPAS = (3.0, 1.0, 1 / 3)


def main() -> None:
    args = parser(__doc__, "cartpole,grn,reactor_separator", 3).parse_args()
    seeds = seeds_of(args)
    cfgs, keys = [], []
    for system in args.systems.split(","):
        models = {"mako": seed_models(system, seeds)}
        for k in KAPPAS:
            cfgs.append(EvalConfig(system=system, methods=("mako_robust",), episodes=args.episodes, models=models,
                                   controller={"input_weight": k}))
            keys.append((system, k))
    evs = evaluate_many(cfgs, progress=True)
    rows = []
    for (system, k), ev in zip(keys, evs):
        rows.append({"system": system, "kappa": k, **method_summary(ev, "mako_robust")})
    save_rows(rows, args.out, "kappa_study.json")
    print("\n| system | κ | median cumulative cost | mean | grid settings regulated | collapsed |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['system']} | {r['kappa']:.3g} | {r['median_cost']:.4g} | {r['mean_cost']:.4g} | "
              f"{r['settings_regulated']}/9 | {r['collapsed']}/{r['episodes']} |")


if __name__ == "__main__":
    main()
