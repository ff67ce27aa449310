"""A sweep's tables and figures, from its finished cells on disk: `sweep.csv` (one row per
cell and episode), `sweep_cells.csv` (one row per cell and method), a sensitivity figure
per swept option (`figures/sensitivity_OPTION.png`: median cumulative cost over the pooled
episodes of every cell with that value, interquartile band, one panel per system) and
`report.md`. Matplotlib is imported only for the figures."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from mako_rs._atomic import atomic_file
from mako_rs.evaluation import finite_stat
from mako_rs.report import write_csv
from mako_rs.sweep.identity import Cell
from mako_rs.sweep.spec import SPECIAL_KEYS, fmt_value
from mako_rs.sweep.store import load_cell

TIMING_COLUMNS = ("t_median_ms", "t_p99_ms")


def table(cells: list[Cell], root: Path) -> list[dict[str, Any]]:
    """One row per finished cell and episode: the cell, its swept values, the episode row."""
    rows = []
    dims: list[str] = []
    for c in cells:
        for k in c.values:
            if k not in dims:
                dims.append(k)
    for c in cells:
        d = root / "cells" / c.name
        if not d.exists():
            continue
        _rec, eps = load_cell(d, c.id)
        for e in eps:
            rows.append({"cell": c.name, "system": c.config["system"],
                         **{k: fmt_value(c.values[k]) if isinstance(c.values.get(k), list) else c.values.get(k, "")
                            for k in dims if k not in ("system", "method")},
                         **e})
    return rows


def cell_rows(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per cell and method: median/mean cumulative cost over the episodes that
    ended finite (``diverged``: how many did not), collapsed and regulated episodes."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["cell"], r["method"]), []).append(r)
    out = []
    for rs in groups.values():
        costs = _finite_costs(rs)
        head = {k: v for k, v in rs[0].items() if k in ("cell", "system", "method") or k not in _EPISODE_KEYS}
        out.append({**head, "episodes": len(rs), "median_cost": finite_stat(np.median, costs),
                    "mean_cost": finite_stat(np.mean, costs), "diverged": len(rs) - len(costs),
                    "median_final_cost": float(np.median([r["final_cost"] for r in rs])),
                    "collapsed": int(sum(bool(r["collapsed"]) for r in rs)),
                    "regulated": int(sum(bool(r["regulated"]) for r in rs))})
    return out


def _finite_costs(rs: list[dict[str, Any]]) -> list[float]:
    """The cumulative costs of the episodes that ended finite."""
    return [float(r["total_cost"]) for r in rs if not r["diverged"] and np.isfinite(float(r["total_cost"]))]


_EPISODE_KEYS = {"setting", "model", "episode", "total_cost", "final_cost", "steps", "terminated", "diverged",
                 "regulated", "collapsed", "clarabel_fallbacks", "hard_steps", "soft_steps", "fallback_count",
                 *TIMING_COLUMNS}


def swept_options(cells: list[Cell]) -> list[str]:
    """Swept keys with more than one value that are options (not system/method/seed/...)."""
    out = []
    for c in cells:
        for k in c.values:
            if k not in out and k not in SPECIAL_KEYS and not k.startswith("models."):
                out.append(k)
    return [k for k in out if len({json.dumps(c.values.get(k)) for c in cells}) > 1]


def _key(v: Any) -> Any:
    return (0, v) if isinstance(v, (int, float)) and not isinstance(v, bool) else (1, str(v))


def marginals(rows: list[dict[str, Any]], option: str) -> dict[tuple[str, str], list[tuple[Any, dict[str, float]]]]:
    """(system, method) -> [(value, {median, q25, q75, collapsed, episodes})] over the
    episodes of every cell with that value of ``option``, the other options pooled (the
    cost quantiles over the episodes that ended finite)."""
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    vals: dict[str, Any] = {}
    for r in rows:
        if r.get(option, "") == "":
            continue
        k = json.dumps(r[option])
        vals[k] = r[option]
        groups.setdefault((r["system"], r["method"], k), []).append(r)
    out: dict[tuple[str, str], list[tuple[Any, dict[str, float]]]] = {}
    for (system, method, k), rs in groups.items():
        c = _finite_costs(rs)
        out.setdefault((system, method), []).append((vals[k], {
            "median": finite_stat(np.median, c), "q25": finite_stat(lambda a: np.percentile(a, 25), c),
            "q75": finite_stat(lambda a: np.percentile(a, 75), c),
            "collapsed": int(sum(bool(r["collapsed"]) for r in rs)), "episodes": len(rs)}))
    for v in out.values():
        v.sort(key=lambda t: _key(t[0]))
    return out


def figure(rows: list[dict[str, Any]], option: str, path: Path) -> None:
    import matplotlib  # lazy: matplotlib is optional (the plot extra)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: matplotlib is optional

    m = marginals(rows, option)
    systems = sorted({s for s, _ in m})
    fig, axes = plt.subplots(1, len(systems), figsize=(4.6 * len(systems), 3.6), squeeze=False)
    for ax, system in zip(axes[0], systems):
        for (s, method), pts in sorted(m.items()):
            if s != system:
                continue
            xs = [p[0] for p in pts]
            numeric = all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in xs)
            pos = np.arange(len(xs)) if not numeric else np.array(xs, dtype=float)
            med = [p[1]["median"] for p in pts]
            ax.plot(pos, med, marker="o", label=method)
            ax.fill_between(pos, [p[1]["q25"] for p in pts], [p[1]["q75"] for p in pts], alpha=0.2)
            if numeric and min(xs) > 0 and max(xs) / min(xs) > 20:
                ax.set_xscale("log")
            if not numeric:
                ax.set_xticks(pos, [str(x) for x in xs])
        ax.set_yscale("log")
        ax.set_title(system)
        ax.set_xlabel(option)
        ax.set_ylabel("cumulative cost (median, IQR)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"sensitivity to {option} (other swept options pooled)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def markdown(name: str, rows: list[dict[str, Any]], cells: list[Cell], options: list[str],
             figures: list[tuple[str, str]], failed: dict[str, str], stats: dict[str, Any]) -> str:
    lines = [f"# mako sweep: {name}", "",
             (f"{len(cells)} cells, {len({r['cell'] for r in rows})} finished, {len(rows)} episodes. "
              f"This run: {stats.get('ran', 0)} cells on the {stats.get('backend')} backend in "
              f"{stats.get('wall_seconds', 0.0):.1f} s, {stats.get('skipped', 0)} already finished. "
              "Resolved specification: `sweep_spec.json`."), ""]
    for opt in options:
        lines += [f"## {opt}", "", "Median cumulative cost [IQR] over the episodes that ended finite (collapsed / episodes), other swept options pooled.", "",
                  "| system | method | " + opt + " | median | IQR | collapsed |", "|---|---|---|---|---|---|"]
        for (system, method), pts in sorted(marginals(rows, opt).items()):
            for v, s in pts:
                lines.append(f"| {system} | {method} | {fmt_value(v)} | {s['median']:.4g} | "
                             f"{s['q25']:.3g}–{s['q75']:.3g} | {s['collapsed']} / {s['episodes']} |")
        lines.append("")
    if figures:
        lines += ["## Figures", ""]
        for title, f in figures:
            lines += [f"![{title}]({f})", ""]
    if failed:
        lines += ["## Failed cells (rerun the sweep to retry them)", ""]
        by = {c.id: c for c in cells}
        for cid, err in failed.items():
            lines.append(f"- `{by[cid].name}` ({by[cid].label}): {err}")
        lines.append("")
    lines += [("Files: `sweep.csv` (one row per cell and episode), `sweep_cells.csv` (per cell and method), "
               "`cells/NAME/` (each cell in the evaluation's format, with `cell.json`), `failed.json`.")]
    return "\n".join(lines) + "\n"


def write_report(out: Path, name: str, cells: list[Cell], failed: dict[str, str], stats: dict[str, Any],
                 plots: bool) -> Path:
    """The tables, the figures and ``report.md`` (last) from the cells on disk (those not in
    ``failed``: the caller's one look at the disk), each file replaced whole (call with the
    sweep's report lock held)."""
    rows = table([c for c in cells if c.id not in failed], out)  # the finished cells the caller found
    if rows:  # write_csv replaces each file whole
        write_csv(out / "sweep.csv", rows)
        write_csv(out / "sweep_cells.csv", cell_rows(rows))
    options = swept_options(cells)
    figures: list[tuple[str, str]] = []
    if plots:
        try:
            # lazy: matplotlib is optional (the plot extra)
            import matplotlib  # noqa: F401
        except ImportError:  # the tables still say everything; pip install 'mako-rs[plot]'
            plots = False
    if plots and rows:
        (out / "figures").mkdir(exist_ok=True)
        for opt in options:
            f = f"figures/sensitivity_{opt}.png"
            with atomic_file(out / f, suffix=".png") as tmp:
                figure(rows, opt, tmp)
            figures.append((f"sensitivity to {opt}", f))
    report = out / "report.md"
    with atomic_file(report, suffix=".md") as tmp:
        tmp.write_text(markdown(name, rows, cells, options, figures, failed, stats))
    return report


def comparable(out: Path) -> dict[str, list[Any]]:
    """Every finished cell of a sweep folder: cell name -> its episode rows without the
    timing columns, then its cost and input trajectories. Two runs of a sweep (another
    backend, another machine) gave the same episodes when these are equal."""
    res: dict[str, list[Any]] = {}
    for d in sorted((Path(out) / "cells").iterdir()):
        if d.name.startswith("."):
            continue
        _rec, rows = load_cell(d)
        with np.load(d / "trajectories.npz") as z:
            traj = {k: z[k].tolist() for k in sorted(z.files) if not k.endswith("t_total")}
        res[d.name] = [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows] + [traj]
    return res
