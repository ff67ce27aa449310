"""The scenario study's figures: one representative episode per scenario, and the
operators' drift over a long episode."""

from __future__ import annotations

from typing import Any

import mako_rs as mk
import numpy as np
from mako_rs.evaluation import method_label
from scenario_common import DRIFT_EVERY, OUTPUT, SCENARIOS, SHOWN, SIGMA, Records


def episodes_figure(plt: Any, records: Records, system: str, main: dict[str, Any],
                    base: dict[str, Any] | None) -> None:
    """One column per scenario: Θ(t), the controlled output and the (normalized) input of the
    first episode of the seed-0 model at the hi setting (it starts from the mean operators)
    for MAKO's methods and the oracle NMPC (the same initial state and noise)."""
    sp = mk.system(system).spec
    scen = [s for s in SCENARIOS if s != "none"]
    fig, axes = plt.subplots(3, len(scen), figsize=(3.2 * len(scen), 6.4), sharex="col")
    for j, name in enumerate(scen):
        tr = {r["method"]: r["traces"] for r in main["rows"] if r["scenario"] == name and r.get("traces")}
        if base is not None:
            tr.update({r["method"]: r["traces"] for r in base["rows"] if r["scenario"] == name
                       and r.get("traces") and r["method"] == "nmpc_oracle"})
        e = 0
        th = np.asarray(tr["mako"][e]["params"])
        axes[0, j].plot(th / th[0], lw=1)
        axes[0, j].set_title(name, fontsize=9)
        for m, ts in tr.items():
            if e >= len(ts):
                continue
            y = np.asarray(ts[e]["output"])
            u = (np.asarray(ts[e]["inputs"]) - np.asarray(sp.u_low)) / (np.asarray(sp.u_high) - np.asarray(sp.u_low))
            axes[1, j].plot(y, lw=1, label=method_label(m))
            axes[2, j].plot(u[:, 0], lw=1, label=method_label(m))
        axes[1, j].axhline(sp.x_ref[OUTPUT[system]], color="k", lw=0.6, ls=":")
        axes[2, j].set_xlabel("step")
    axes[0, 0].set_ylabel("Θ_k / Θ_0 (each parameter)")
    axes[1, 0].set_ylabel(sp.state_names[OUTPUT[system]])
    axes[2, 0].set_ylabel("u_0 (fraction of its range)")
    axes[1, 0].legend(fontsize=6)
    fig.suptitle(f"{system}: one representative episode per scenario (setting "
                 f"{', '.join(f'{v:g}' for v in main['settings'][SHOWN])}, seed-0 model)", fontsize=10)
    fig.tight_layout()
    fig.savefig(records.path(f"{system}_episodes.png"), dpi=110)
    plt.close(fig)


def drift_figure(plt: Any, records: Records, system: str, drift: dict[str, Any]) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2), sharey=True)
    for ax, sigma in zip(axes, (0.0, SIGMA)):
        for m in dict.fromkeys(r["method"] for r in drift["rows"]):
            rs = [r for r in drift["rows"] if r["method"] == m and r["sigma"] == sigma and r["seed"] == 0
                  and r["setting"] == SHOWN]
            for i, r in enumerate(rs):
                ax.plot(DRIFT_EVERY * np.arange(1, len(r["dpsi"]) + 1), r["dpsi"], lw=1, label=m if i == 0 else None)
        ax.set_title(f"σ = {sigma:g}", fontsize=9)
        ax.set_xlabel("step")
        ax.set_yscale("log")
    axes[0].set_ylabel("‖Ψ̂_k − Ψ̂_0‖_F / ‖Ψ̂_0‖_F")
    axes[0].legend(fontsize=7)
    fig.suptitle(f"{system}: the operators' drift over a long episode (hi setting, seed-0 model)", fontsize=10)
    fig.tight_layout()
    fig.savefig(records.path(f"{system}_drift.png"), dpi=110)
    plt.close(fig)
