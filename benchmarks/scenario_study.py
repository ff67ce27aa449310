"""The situations online adaptation exists for (issue 19, docs/scenarios.md): MAKO, MAKO-Robust
and MAKO-frozen on 3 training seeds, and the baselines where they exist, under each scenario
of docs/spec.md §7.2 on the three systems; the robust law's noise sets scaled to the
measurement noise; the operators' drift under noise over a long episode.

    python benchmarks/scenario_study.py run [--parts main,baselines,noise,rls,drift]
        [--systems cartpole,grn,reactor_separator] [--seeds 0,1,2] [--episodes 5]
        [--baseline-episodes 2] [--threads 2]
    python benchmarks/scenario_study.py tables [--doc docs/scenarios.md]   # markdown + figures

Models: runs/seedS/SYSTEM_mako.safetensors (seed 0 = the shipped model; seeds 1-2 from
``make seeds`` with SEEDS="1 2", MAKO kind). Every run is one evaluation per setting
(``settings=[s]``), so a scenario may depend on the setting and every method, seed and
scenario sees the same initial states (evaluation seed 0) and process noise.

Scenarios (per setting s of the 9-point grid plus the nominal one; lo/hi = the grid's
corners; mirror(s) = lo + hi - s, and hi for the nominal setting, the grid's centre):

- ``none``: the plain evaluation (the reference);
- ``param_step``: Θ jumps from s to mirror(s) at half the episode;
- ``param_drift``: Θ moves linearly from s to mirror(s) over the episode;
- ``measurement_noise``: σ = 0.05 (each state's x_std);
- ``cold_start``: operators reset to the meta-model's mean at every episode;
- ``input_disturbance``: a constant offset of 5 % of each input's range.

Parts:

- ``main``: mako, mako_robust, mako_frozen, ``--episodes`` per setting and seed.
- ``baselines``: nmpc_oracle, nmpc_nominal, nmpc_adaptive, edmdc_rls at the settings lo,
  hi and nominal, ``--baseline-episodes`` each (their first episodes: the same initial states
  as MAKO's); under cold_start only the two that adapt (nmpc_adaptive, edmdc_rls).
- ``noise``: measurement_noise σ = 0.05, MAKO-Robust with its noise sets scaled to the noise:
  ε_v = c·σ·√n (the noise's norm in the normalized states) and ε_w = c·δg, δg the median
  ‖ψ(x̄ + v̄) − ψ(x̄)‖ of the model's encoder over dataset states (ball sets), c in C.
- ``rls``: the least-squares law (``mako_rls``) and MAKO-frozen on the seed-0 model under every
  scenario, ``--episodes`` per setting: the same episodes as ``main``'s seed-0 model (MAKO-frozen's
  costs must equal ``main``'s; checked), so its rows compare with MAKO's seed-0 episodes.
- ``drift``: one long episode (4 episode lengths) at the nominal and the hi setting, σ in
  {0, 0.05}, the nominal law, the robust law at its default ε and at c = 1, 2; the relative
  drift ‖Ψ̂_k − Ψ̂_0‖_F / ‖Ψ̂_0‖_F of Ψ̂ = [Â B̂] (and of Ĉ), kept every 10th step.

Each part writes docs/scenarios/SYSTEM_PART.json. Prints wall times; asserts nothing.
The command line only: the runs are in scenario_run.py, the tables in scenario_tables.py,
the figures in scenario_figures.py, what they share in scenario_common.py.
"""

from __future__ import annotations

from pathlib import Path

from scenario_common import DEFAULT_OUT, Records
from scenario_run import run
from scenario_tables import tables, tables_into
from study_common import run_tables_parser


def main() -> None:
    ap = run_tables_parser(__doc__, "main,baselines,noise,rls,drift", 5)
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--baseline-episodes", type=int, default=2)
    ap.add_argument("--doc", default=None, help="tables: write them into this page (docs/scenarios.md) between its markers")
    a = ap.parse_args()
    records = Records(Path(a.out) if a.out else DEFAULT_OUT)
    if a.what == "tables" and a.doc:
        tables_into(a, records, Path(a.doc))
    elif a.what == "tables":
        tables(a, records)
    else:
        run(a, records)


if __name__ == "__main__":
    main()
