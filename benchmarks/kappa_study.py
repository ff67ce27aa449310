"""The input weight κ of the adaptation law (X = [g; κū]; κ = 1 is the paper's law) on all
three systems: MAKO-Robust with κ ∈ {3, 1, 1/3} on 3 training seeds, the 10 settings,
against the same seeds and initial states. κ < 1 moves corrections from B̂ to Â (what the
reactor preferred in scale_study.py), κ > 1 the other way.

    python benchmarks/kappa_study.py [--systems cartpole,grn,reactor_separator] [--episodes 3]
"""

from __future__ import annotations

from mako_rs.evaluation import EvalConfig
from study_common import parser, print_table, save_rows, seed_models, seeds_of, summary_rows

KAPPAS = (3.0, 1.0, 1 / 3)


def main() -> None:
    args = parser(__doc__, "cartpole,grn,reactor_separator", 3).parse_args()
    seeds = seeds_of(args)
    labelled = []
    for system in args.systems.split(","):
        models = {"mako": seed_models(system, seeds)}
        for k in KAPPAS:
            labelled.append(({"system": system, "kappa": k},
                             EvalConfig(system=system, methods=("mako_robust",), episodes=args.episodes,
                                        models=models, controller={"input_weight": k})))
    rows = summary_rows(labelled)
    save_rows(rows, args.out, "kappa_study.json")
    print_table(rows, [("system", lambda r: r["system"]), ("κ", lambda r: f"{r['kappa']:.3g}"),
                       ("median cumulative cost", lambda r: f"{r['median_cost']:.4g}"),
                       ("mean", lambda r: f"{r['mean_cost']:.4g}"),
                       ("grid settings regulated", lambda r: f"{r['settings_regulated']}/9"),
                       ("collapsed", lambda r: f"{r['collapsed']}/{r['episodes']}")])

if __name__ == "__main__":
    main()
