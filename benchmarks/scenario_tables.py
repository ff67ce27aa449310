"""The scenario study's tables (scenario_study.py tables): markdown from the records, and
the figures beside them; optionally written into a page between its markers."""

from __future__ import annotations

import argparse
import contextlib
import io
from pathlib import Path
from typing import Any

import numpy as np
from mako_rs.evaluation import method_label
from scenario_common import (
    BASE,
    DRIFT_EVERY,
    MAKO,
    SCENARIOS,
    SIGMA,
    C,
    Records,
    _costs,
    _entries,
    _med,
    _per_setting_ratio,
    _seed0,
)
from scenario_figures import drift_figure, episodes_figure


def _collapsed_and_rereg(rows: list[dict[str, Any]], m: str, scen: str) -> tuple[int, str]:
    """A method's collapsed episodes under a scenario, and its table cell of the median steps
    to re-regulate (with how many never did) after a param_step ("—" for the others)."""
    col = sum(_entries(rows, m, scen, "collapsed"))
    rr = [x for x in _entries(rows, m, scen, "rereg") if x is not None and np.isfinite(x)]
    nrr = len(_entries(rows, m, scen, "rereg"))
    rer = (f"{np.median(rr):.0f}" if rr else "—") + f" ({nrr - len(rr)} of {nrr} never)" \
        if scen == "param_step" and nrr else "—"
    return col, rer


def tables(a: argparse.Namespace, records: Records) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    for system in a.systems.split(","):
        main = records.load(system, "main")
        if main is None:
            print(f"{system}: no main part yet\n")
            continue
        rows = main["rows"]
        n = len(main["settings"])
        seeds = main["seeds"]
        print(f"### {system}\n")
        print(f"MAKO's methods, {len(seeds)} training seeds × 10 settings × "
              f"{len(rows[0]['episodes']) // len(seeds)} episodes per scenario; J = cumulative cost.\n")
        print("| scenario | method | median J | vs same method, no scenario | vs MAKO-frozen (pooled medians) | "
              "settings better than frozen (of 10) | collapsed | median steps to re-regulate |")
        print("|---|---|---|---|---|---|---|---|")
        for scen in SCENARIOS:
            for m in MAKO:
                c = _costs(rows, m, scen)
                col, rer = _collapsed_and_rereg(rows, m, scen)
                better = "—" if m == "mako_frozen" else str(sum(
                    r < 1 for r in _per_setting_ratio(rows, m, "mako_frozen", scen, n)))
                vs_frozen = "—" if m == "mako_frozen" else f"{_med(c) / _med(_costs(rows, 'mako_frozen', scen)):.3g}"
                print(f"| {scen} | {method_label(m)} | {_med(c):.4g} | {_med(c) / _med(_costs(rows, m, 'none')):.3g} | "
                      f"{vs_frozen} | {better} | {col} / {len(c)} | {rer} |")
        rls = records.load(system, "rls")
        if rls is not None:
            rrows, ref0 = rls["rows"], _seed0(rows)
            e = len(rrows[0]["episodes"])
            print(f"\nThe least-squares law (MAKO-RLS, `mako_rls`), the seed-0 model only, {e} episodes per "
                  "setting: the same episodes as MAKO's seed-0 rows above, against them (pooled medians):\n")
            print("| scenario | MAKO-RLS median J | vs MAKO-RLS, no scenario | vs MAKO-frozen (seed 0) | "
                  "settings worse than frozen (of 10) | vs MAKO-Robust (seed 0) | collapsed | "
                  "median steps to re-regulate |")
            print("|---|---|---|---|---|---|---|---|")
            for scen in SCENARIOS:
                c = _costs(rrows, "mako_rls", scen)
                fz = _med(_costs(ref0, "mako_frozen", scen, first=e))
                rb = _med(_costs(ref0, "mako_robust", scen, first=e))
                worse = sum(_med(_costs(rrows, "mako_rls", scen, [si]))
                            > _med(_costs(ref0, "mako_frozen", scen, [si], first=e)) for si in range(n))
                col, rer = _collapsed_and_rereg(rrows, "mako_rls", scen)
                print(f"| {scen} | {_med(c):.4g} | {_med(c) / _med(_costs(rrows, 'mako_rls', 'none')):.3g} | "
                      f"{_med(c) / fz:.3g} | {worse} | {_med(c) / rb:.3g} | {col} / {len(c)} | {rer} |")
        base = records.load(system, "baselines")
        if base is not None:
            brows = base["rows"]
            sub = sorted({r["setting"] for r in brows})
            e = max(len(r["episodes"]) for r in brows)
            print(f"\nAgainst the baselines at the settings lo, hi and nominal, the first {e} episodes "
                  f"(MAKO's: the same episodes of each of its {len(seeds)} seeds; MAKO-RLS's: the seed-0 model's); median J relative to "
                  "NMPC-oracle's under the same scenario:\n")
            shown = [m for m in (*MAKO, *(("mako_rls",) if rls is not None else ()), *BASE) if m != "nmpc_oracle"]
            print("| scenario | NMPC-oracle median J | " + " | ".join(method_label(m) for m in shown) + " |")
            print("|---|---|" + "---|" * len(shown))
            for scen in SCENARIOS:
                ref = _med(_costs(brows, "nmpc_oracle", scen, sub, e))
                if not np.isfinite(ref):
                    ref = _med(_costs(brows, "nmpc_oracle", "none", sub, e))
                cells = []
                for m in shown:
                    src = rows if m in MAKO else rls["rows"] if m == "mako_rls" and rls is not None else brows
                    v = _med(_costs(src, m, scen, sub, e))
                    cells.append(f"{v / ref:.3g}" if np.isfinite(v) else "—")
                print(f"| {scen} | {ref:.4g} | " + " | ".join(cells) + " |")
        noise = records.load(system, "noise")
        if noise is not None:
            nrows = noise["rows"]
            print(f"\nThe robust law's noise sets scaled to the measurement noise (σ = {SIGMA}): ε_v = c·σ·√n, "
                  "ε_w = c·δg; median J relative to MAKO (nominal law) under the same noise, "
                  "per seed's median then the median over seeds:\n")
            print("| law | ε_v | ε_w (seed 0) | median J / MAKO's | settings better than MAKO (of 10, pooled seeds) | collapsed |")
            print("|---|---|---|---|---|---|")
            nom = _med(_costs(rows, "mako", "measurement_noise"))
            rob = _med(_costs(rows, "mako_robust", "measurement_noise"))
            print(f"| MAKO-Robust, default ε | — | — | {rob / nom:.3g} | "
                  f"{sum(r < 1 for r in _per_setting_ratio(rows, 'mako_robust', 'mako', 'measurement_noise', n))} | "
                  f"{sum(_entries(rows, 'mako_robust', 'measurement_noise', 'collapsed'))} |")
            for c in C:
                lab = f"c={c:g}"
                o = noise["options"][lab][0]
                v = _med(_costs(nrows, "mako_robust", "measurement_noise", variant=lab))
                per_set = [_med(_costs(nrows, "mako_robust", "measurement_noise", [si], variant=lab))
                           / _med(_costs(rows, "mako", "measurement_noise", [si])) for si in range(n)]
                col = sum(_entries(nrows, "mako_robust", "measurement_noise", "collapsed", variant=lab))
                print(f"| MAKO-Robust, c = {c:g} | {o['eps_v']:.3g} | {o['eps_w']:.3g} | {v / nom:.3g} | "
                      f"{sum(r < 1 for r in per_set)} | {col} |")
        drift = records.load(system, "drift")
        if drift is not None:
            drows = drift["rows"]
            T = drift["steps"]
            print(f"\nDrift of the operators over one long episode ({T} steps, 4 episode lengths), "
                  "‖Ψ̂_k − Ψ̂_0‖_F / ‖Ψ̂_0‖_F at the end of the first episode length and at the end "
                  "(median over seeds and the two settings); in brackets the same for Ĉ:\n")
            print("| law | σ = 0: k = T/4 | σ = 0: k = T | σ = 0.05: k = T/4 | σ = 0.05: k = T | "
                  "σ = 0.05: median stage cost over the last quarter |")
            print("|---|---|---|---|---|---|")
            for m in dict.fromkeys(r["method"] for r in drows):
                cells = []
                for sigma in (0.0, SIGMA):
                    rs = [r for r in drows if r["method"] == m and r["sigma"] == sigma]
                    for k in (T // 4 // DRIFT_EVERY, T // DRIFT_EVERY):
                        dp = np.median([r["dpsi"][min(k, len(r["dpsi"])) - 1] for r in rs])
                        dc = np.median([r["dc"][min(k, len(r["dc"])) - 1] for r in rs])
                        cells.append(f"{dp:.3g} [{dc:.3g}]")
                rs = [r for r in drows if r["method"] == m and r["sigma"] == SIGMA]
                cells.append(f"{np.median([np.mean(r['costs'][-T // 4 // DRIFT_EVERY:]) for r in rs]):.3g}")
                print(f"| {m.replace('mako_robust', 'MAKO-Robust').replace('mako', 'MAKO')} | " + " | ".join(cells) + " |")
        print()
        episodes_figure(plt, records, system, main, base)
        if drift is not None:
            drift_figure(plt, records, system, drift)


def tables_into(a: argparse.Namespace, records: Records, doc: Path) -> None:
    """The tables' markdown into ``doc``, between its ``<!-- scenario tables -->`` and
    ``<!-- end scenario tables -->`` lines (the figures as ``tables`` writes them)."""
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        tables(a, records)
    text = doc.read_text()
    start, end = "<!-- scenario tables -->\n", "<!-- end scenario tables -->"
    if start not in text or end not in text:
        raise SystemExit(f"{doc}: no {start.strip()} ... {end} lines")
    head, rest = text.split(start, 1)
    doc.write_text(head + start + buf.getvalue() + rest[rest.index(end):])
    print(f"tables -> {doc}")
