"""Evaluation output: configuration, per-episode CSV/JSON, trajectories, figures and a
Markdown report with the cumulative-cost table (mean ± std per setting and method)."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from mako_rs.evaluation import episode_rows, method_label, regulation_threshold, summarize
from mako_rs.exceptions import ConfigError


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, tuple):
        return list(o)
    return str(o)


def write_csv(path: str | os.PathLike[str], rows: list[dict[str, Any]]) -> None:
    """Rows as CSV, the columns in order of first appearance (a row may lack some); written
    next to the target and renamed, so a file is whole or absent. No rows: no file."""
    if not rows:
        return
    path = Path(path)
    fields: list[str] = []
    for r in rows:
        fields += [k for k in r if k not in fields]
    tmp = path.with_suffix(path.suffix + ".tmp")
    with tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields, restval="")
        w.writeheader()
        w.writerows(rows)
    tmp.replace(path)


def _setting_label(ev: dict[str, Any], si: int) -> str:
    return ", ".join(f"{n}={v:g}" for n, v in zip(ev["param_names"], ev["settings"][si]))


def write_results(ev: dict[str, Any], out: str | os.PathLike[str], plots: bool = True, force: bool = False) -> Path:
    """Write everything into ``out`` (a str or path); returns the report path. A folder that
    already holds results (a ``report.md``) is refused unless ``force=True``, as the CLI
    refuses it without ``--force``."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{out}: exists and is not a directory")
    if (out / "report.md").exists() and not force:
        raise ConfigError(f"{out}: already holds results (report.md); pass force=True to overwrite or choose "
                          "another folder")
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(
        {"config": ev["config"], "x0": ev["x0"], "models": ev["models"]}, indent=2, default=_json_default))
    episodes = episode_rows(ev)
    write_csv(out / "episodes.csv", episodes)
    (out / "episodes.json").write_text(json.dumps(episodes, indent=1, default=_json_default))
    if any(not eps for per in ev["results"].values() for eps in per):
        # An interrupted evaluation: the finished runs' episodes, no tables.
        report = out / "report.md"
        report.write_text(f"# mako evaluation: {ev['config']['system']} (interrupted)\n\n"
                          f"{len(episodes)} finished episodes in `episodes.csv`; rerun for the tables.\n")
        return report
    summary = summarize(ev)
    write_csv(out / "summary.csv", summary)
    arrays: dict[str, np.ndarray] = {}
    for method, per_setting in ev["results"].items():
        for si, eps in enumerate(per_setting):
            for key in ("costs", "inputs", "t_total"):
                arrays[f"{method}/{si}/{key}"] = _stack([np.asarray(e[key]) for e in eps])
    np.savez_compressed(out / "trajectories.npz", **arrays)
    figures: list[tuple[str, str]] = []
    if plots:
        from mako_rs import plotting

        figures = plotting.all_figures(ev, summary, out)
    report = out / "report.md"
    report.write_text(_markdown(ev, summary, figures))
    return report


def _stack(seqs: list[np.ndarray]) -> np.ndarray:
    """Episodes of unequal length (early termination) padded with NaN."""
    T = max((len(s) for s in seqs), default=0)
    shape = (len(seqs), T) + seqs[0].shape[1:] if seqs else (0, 0)
    a = np.full(shape, np.nan)
    for i, s in enumerate(seqs):
        a[i, : len(s)] = s
    return a


def _noise(cfg: dict[str, Any]) -> str:
    """The shipped plants' noise switch; a user's plant (run from Python) has its own."""
    noise = cfg.get("noise")
    return "as the plant's step function has it" if noise is None else "on" if noise else "off"


def _markdown(ev: dict[str, Any], summary: list[dict[str, Any]], figures: list[tuple[str, str]]) -> str:
    cfg = ev["config"]
    methods = list(ev["results"])
    lines = [
        f"# mako evaluation: {cfg['system']}",
        "",
        (f"{len(ev['settings'])} parameter settings × {cfg['episodes']} episodes × {len(methods)} methods, "
        f"{cfg['steps']} steps per episode, process noise {_noise(cfg)}, seed {cfg['seed']}. "
        f"Same initial states for every method (see `config.json`). Wall time {cfg['wall_seconds']:.1f} s "
        f"on {cfg.get('threads', 1)} threads."),
        "",
        "## Cumulative cost (mean ± std over episodes)",
        "",
        "| setting | " + " | ".join(method_label(m) for m in methods) + " |",
        "|---|" + "---|" * len(methods),
    ]
    by = {(r["method"], r["setting"]): r for r in summary}
    for si in range(len(ev["settings"])):
        cells = []
        for m in methods:
            r = by[(m, si)]
            cell = f"{r['cost_mean']:.4g} ± {r['cost_std']:.2g}"
            if r["termination_rate"] > 0:
                cell += f" (term. {100 * r['termination_rate']:.0f} %)"
            if r["diverged"]:
                cell += f" (diverged {r['diverged']})"
            cells.append(cell)
        lines.append(f"| {_setting_label(ev, si)} | " + " | ".join(cells) + " |")
    thr = regulation_threshold(cfg["system"], cfg)
    lines += ["", "## Cumulative cost, median over episodes [collapsed episodes]", "",
              "| setting | " + " | ".join(method_label(m) for m in methods) + " |",
              "|---|" + "---|" * len(methods)]
    for si in range(len(ev["settings"])):
        cells = []
        for m in methods:
            r = by[(m, si)]
            cells.append(f"{r['cost_median']:.4g}" + (f" [{r['collapsed']}]" if r["collapsed"] else ""))
        lines.append(f"| {_setting_label(ev, si)} | " + " | ".join(cells) + " |")
    lines += ["", ("## Tail stage cost (mean over the last 10 % of steps): median over episodes "
              + (f"(mean); regulated below {thr:g}" if thr is not None else "(mean)")), "",
              "| setting | " + " | ".join(method_label(m) for m in methods) + " |",
              "|---|" + "---|" * len(methods)]
    for si in range(len(ev["settings"])):
        cells = [f"{by[(m, si)]['final_cost_median']:.3g} ({by[(m, si)]['final_cost']:.3g})"
                 + (" ✗" if by[(m, si)]["regulated"] is False else "") for m in methods]
        lines.append(f"| {_setting_label(ev, si)} | " + " | ".join(cells) + " |")
    lines += ["", "## Per method, over all settings", "",
              ("| method | mean cost | median of setting medians | settings regulated | collapsed episodes | "
               "early-termination rate | hard / soft / fallback steps | Clarabel fallbacks | guard fallbacks | "
               "step time median / p99 (ms) |"),
              "|---|---|---|---|---|---|---|---|---|---|"]
    for m in methods:
        rs = [r for r in summary if r["method"] == m]
        lines.append(
            f"| {method_label(m)} | {np.mean([r['cost_mean'] for r in rs]):.4g} | "
            f"{np.median([r['cost_median'] for r in rs]):.4g} | "
            f"{sum(r['regulated'] for r in rs)} / {len(rs)} | "
            f"{sum(r['collapsed'] for r in rs)} / {sum(r['episodes'] for r in rs)} | "
            f"{100 * np.mean([r['termination_rate'] for r in rs]):.0f} % | "
            f"{100 * np.mean([r['hard_frac'] for r in rs]):.1f} % / {100 * np.mean([r['soft_frac'] for r in rs]):.1f} % / "
            f"{sum(r['fallbacks'] for r in rs)} | {sum(r['clarabel_fallbacks'] for r in rs)} | "
            f"{sum(r.get('guard_resets', 0) for r in rs)} | "
            f"{np.median([r['t_median_ms'] for r in rs]):.3f} / {np.max([r['t_p99_ms'] for r in rs]):.3f} |")
    lines += ["", "## Models", ""]
    for kind, info in ev["models"].items():
        for mi in info.get("all", [info]):
            met = mi["metadata"].get("metrics", {})
            pe = met.get("best_val_pred", met.get("val_pred"))
            te = met.get("best_test_pred", met.get("test_pred"))
            lines.append(f"- `{kind}` (seed {mi['metadata'].get('seed', '?')}): `{mi['path']}` — "
                         f"validation prediction error {pe}, test {te}")
    if figures:
        lines += ["", "## Figures", ""]
        for title, fname in figures:
            lines += [f"### {title}", "", f"![{title}]({fname})", ""]
    lines += ["", ("Files: `summary.csv` (per setting and method), `episodes.csv`/`episodes.json` "
              "(per episode), `trajectories.npz` (stage costs, inputs, step times), `config.json` "
              "(full configuration, seeds, initial states).")]
    return "\n".join(lines) + "\n"
