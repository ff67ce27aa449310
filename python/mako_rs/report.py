"""Evaluation output: configuration, per-episode CSV/JSON, trajectories, figures and a
Markdown report with the cumulative-cost table (mean ± std per setting and method)."""

from __future__ import annotations

import contextlib
import csv
import json
import os
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np

from mako_rs import plotting  # matplotlib only when a figure is drawn
from mako_rs._atomic import (
    atomic_file,
    atomic_target_of,
    discard_leftovers,
    output_lock,
    staged_folder,
)
from mako_rs.evaluation import (
    COLLAPSE_FACTOR,
    METHODS,
    ended_finite,
    episode_rows,
    finite_stat,
    method_label,
    regulation_threshold,
    setting_label,
    spec_names,
    summarize,
)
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
    to a hidden temporary file beside the target and renamed (mako_rs._atomic.atomic_file),
    so a file is whole or absent and a killed writer leaves no visible leftover (the next
    writer removes it). No rows: no file. Call with the folder's lock held."""
    path = Path(path)
    if not rows:
        discard_leftovers(path)
        return
    fields: list[str] = []
    for r in rows:
        fields += [k for k in r if k not in fields]
    with atomic_file(path, suffix=".csv") as tmp, tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields, restval="")
        w.writeheader()
        w.writerows(rows)


# The entries an evaluation writes into its folder: on a rerun these are replaced as a whole;
# anything else in the folder (another command's subfolder) is carried over (mako_rs._atomic).
RESULT_FILES = frozenset({"config.json", "episodes.csv", "episodes.json", "summary.csv", "trajectories.npz",
                          "report.md", "stage_costs.png", "cumulative_costs.png", "inputs.png",
                          "prediction_error.png", ".mako-write-test"})


def is_result_file(name: str) -> bool:
    """A result file, or a temporary one of its writer (``NAME.tmp``, or atomic_file's hidden
    ``.NAME.tmp-XXXX``): a killed writer's leftover is replaced with the results, never kept
    as the user's own entry."""
    return ((atomic_target_of(name) or name) in RESULT_FILES or name.endswith(".tmp")
            or name.startswith(".mako-write-test"))  # a writable-folder probe (mako_rs._arrays)


def new_run_id() -> str:
    """A run's id, in config.json and report.md: files that belong together carry the same."""
    return time.strftime("%Y%m%dT%H%M%SZ", time.gmtime()) + "-" + uuid.uuid4().hex[:8]


def interrupted_folder(out: Path) -> Path:
    """Where an interrupted run's partial results go when ``out`` holds a finished run's:
    ``OUT.interrupted-<UTC time>`` beside it (never mixed with the earlier run's files)."""
    base = out.absolute().with_name(f"{out.name}.interrupted-{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}")
    p, k = base, 1
    while p.exists():
        p, k = base.with_name(f"{base.name}-{k}"), k + 1
    return p


def _limits_table(ev: dict[str, Any], summary: list[dict[str, Any]], methods: list[str]) -> list[str]:
    """The state bounds and rate limits per method over all settings (nothing when the
    evaluation has none: the summary rows then lack their columns)."""
    if not summary or "violation_max" not in summary[0]:
        return []
    names = spec_names(ev)[0]
    lines = ["", "## Limits (state bounds, input-rate limits; docs/constraints.md)", "",
             "| method | steps past a bound | largest violation (state) | moves at the rate limit |", "|---|---|---|---|"]
    for m in methods:
        rs = [r for r in summary if r["method"] == m]
        worst = max(rs, key=lambda r: r["violation_max"])
        state = "" if worst["violation_state"] is None else f" ({names[worst['violation_state']]})"
        lines.append(f"| {method_label(m)} | {sum(r['violation_steps'] for r in rs)} | "
                     f"{worst['violation_max']:.4g}{state} | {100 * np.mean([r['rate_limit_frac'] for r in rs]):.1f} % |")
    lines += ["", ("Reached states only (the start is not the controller's doing), in the violated state's own "
                   "units; a baseline is measured against the evaluation's limits.")]
    return lines


def _estimation_table(summary: list[dict[str, Any]], methods: list[str]) -> list[str]:
    """The state estimator's error per method (nothing when no estimator ran)."""
    if not summary or "estimation_error" not in summary[0]:
        return []
    lines = ["", "## State estimation (docs/constraints.md, \"Measurements\")", "",
             "| method | estimation error (median setting) | worst setting |", "|---|---|---|"]
    for m in methods:
        v = np.array([r["estimation_error"] for r in summary if r["method"] == m], dtype=float)
        if np.isfinite(v).any():
            lines.append(f"| {method_label(m)} | {np.nanmedian(v):.4g} | {np.nanmax(v):.4g} |")
        else:
            lines.append(f"| {method_label(m)} | no estimator | |")
    lines += ["", "The root mean square over the states of x̂ − x at each step, normalized units (the model's "
              "x_std; measurement noise σ = 0.05 of the scale is 0.05), each episode's mean, the median over a "
              "setting's episodes."]
    return lines


def write_results(ev: dict[str, Any], out: str | os.PathLike[str], plots: bool = True, force: bool = False,
                  lock: bool = True) -> Path:
    """Write everything into ``out`` (a str or path); returns the report path. A folder that
    already holds results (a ``report.md``) is refused unless ``force=True``, as the CLI
    refuses it without ``--force``.

    The folder is replaced as a whole (written into a hidden staging folder beside it and
    swapped into place at the end, under a lock that keeps a second writer out): whatever
    stops the process, a reader finds the complete earlier results or the complete new ones.
    An interrupted evaluation's finished episodes go into ``out`` when it held no results,
    else into ``OUT.interrupted-<time>`` beside it, leaving the earlier results as they are.
    ``lock=False`` for a caller that owns the folder's name already (a sweep's private
    temporary cell folder): no lock file beside it."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{out}: exists and is not a directory")
    interrupted = any(not eps for per in ev["results"].values() for eps in per)
    if interrupted and (out / "report.md").exists():
        out, lock = interrupted_folder(out), False  # a fresh name, found under the lock of `out`
    elif (out / "report.md").exists() and not force:
        raise ConfigError(f"{out}: already holds results (report.md); pass force=True to overwrite or choose "
                          "another folder")
    with (output_lock(out, "results folder") if lock else contextlib.nullcontext()), \
            staged_folder(out, is_result_file) as stage:
        name = _write_into(ev, stage, plots and not interrupted, interrupted)
    return out / name


def _write_into(ev: dict[str, Any], out: Path, plots: bool, interrupted: bool) -> str:
    """Every result file into the (staging) folder ``out``; the report's file name."""
    run_id = new_run_id()
    (out / "config.json").write_text(json.dumps(
        {"run_id": run_id, "config": ev["config"], "x0": ev["x0"], "models": ev["models"]}, indent=2,
        default=_json_default))
    episodes = episode_rows(ev)
    write_csv(out / "episodes.csv", episodes)
    (out / "episodes.json").write_text(json.dumps(episodes, indent=1, default=_json_default))
    if interrupted:
        # An interrupted evaluation: the finished runs' episodes, no tables.
        (out / "report.md").write_text(f"# mako evaluation: {ev['config']['system']} (interrupted)\n\n"
                                       f"{len(episodes)} finished episodes in `episodes.csv`; rerun for the "
                                       f"tables.\n\nRun id `{run_id}`.\n")
        return "report.md"
    summary = summarize(ev)
    write_csv(out / "summary.csv", summary)
    arrays: dict[str, np.ndarray] = {}
    for method, per_setting in ev["results"].items():
        for si, eps in enumerate(per_setting):
            # under a scenario also what the plant saw and did (Θ(t), the states)
            for key in ("costs", "inputs", "t_total") + (("params", "states") if ev["config"].get("scenario") else ()):
                arrays[f"{method}/{si}/{key}"] = _stack([np.asarray(e[key]) for e in eps])
    np.savez_compressed(out / "trajectories.npz", **arrays)
    figures: list[tuple[str, str]] = []
    if plots:
        figures = plotting.all_figures(ev, summary, out)
    (out / "report.md").write_text(_markdown(ev, summary, figures, run_id))
    return "report.md"


def _stack(seqs: list[np.ndarray]) -> np.ndarray:
    """Episodes of unequal length (early termination) padded with NaN."""
    T = max((len(s) for s in seqs), default=0)
    shape = (len(seqs), T) + seqs[0].shape[1:] if seqs else (0, 0)
    a = np.full(shape, np.nan)
    for i, s in enumerate(seqs):
        a[i, : len(s)] = s
    return a


def _g(v: float, fmt: str) -> str:
    """A number in the tables; a dash where no episode gave one (NaN)."""
    return "—" if v is None or not np.isfinite(v) else format(v, fmt)


def _threads(k: int) -> str:
    return f"{k} thread" if k == 1 else f"{k} threads"


def _regulated_count(rs: list[dict[str, Any]]) -> str:
    """Settings regulated out of those judged ("—" for a system without a threshold)."""
    judged = [r["regulated"] for r in rs if r["regulated"] is not None]
    return f"{sum(judged)} / {len(rs)}" if judged else "—"


def _names_line(ev: dict[str, Any]) -> str:
    states, inputs = spec_names(ev)
    return (f"States: {', '.join(f'`{s}`' for s in states)}; inputs: {', '.join(f'`{u}`' for u in inputs)}; "
            f"parameters: {', '.join(f'`{p}`' for p in ev['param_names'])}.")


def _legend(cfg: dict[str, Any], thr: float | None) -> list[str]:
    """What every column of the tables above means (mako_rs.evaluation.metrics, docs/glossary.md)."""
    judged = (f"below the regulation threshold {thr:g}" if thr is not None
              else "below the regulation threshold (none given for this system: not judged)")
    nominal = (" **(nominal)** marks the nominal parameters, evaluated after the 9-point grid (they may repeat a "
               "grid point).") if cfg.get("default_settings") else ""
    return [
        "### Columns",
        "",
        f"- **setting**: the plant's parameter values.{nominal}",
        ("- **cumulative cost**: the sum of the stage costs over an episode; mean, std and median over the "
        "episodes that ended finite. **diverged**: episodes whose state or cumulative cost became non-finite "
        "(left out of the means). **term.**: episodes that ended early (the plant's done condition)."),
        (f"- **tail stage cost**: the mean stage cost over the last 10 % of an episode's steps (100 for an episode "
        f"that terminated or diverged); median over episodes, the mean in parentheses. **regulated**: an episode "
        f"whose tail cost is {judged}; a setting is regulated when its median episode is (✗: not regulated)."),
        (f"- **collapsed**: an episode that terminated early, diverged, or whose tail cost exceeds "
        f"{COLLAPSE_FACTOR:g} × the threshold: the controller lost the plant, not merely regulated it poorly."),
        ("- **hard / soft / fallback steps**: the share of control steps solved as the hard problem (terminal "
        "equality), as the soft problem (terminal cost instead), and the number of fallback steps (no problem "
        "gave a plan: the rest of the previous plan, or the last input, was applied)."),
        ("- **Clarabel fallbacks**: QPs the active-set solver handed to Clarabel. **guard fallbacks**: steps at "
        "which the guard dropped the adapted operators for the model's mean operators. These three are '—' for a "
        "controller that is not MAKO's MPC (a baseline or your own policy)."),
        ("- **step time**: the controller's time per control step (adaptation and MPC), median and 99th "
        "percentile."),
    ]


def _noise(cfg: dict[str, Any]) -> str:
    """The shipped plants' noise switch; a user's plant (run from Python) has its own."""
    noise = cfg.get("noise")
    return "as the plant's step function has it" if noise is None else "on" if noise else "off"


def _markdown(ev: dict[str, Any], summary: list[dict[str, Any]], figures: list[tuple[str, str]],
              run_id: str = "") -> str:
    cfg = ev["config"]
    methods = list(ev["results"])
    lines = [
        f"# mako evaluation: {cfg['system']}",
        "",
        (f"{len(ev['settings'])} parameter settings × {cfg['episodes']} episodes × {len(methods)} methods, "
        f"{cfg['steps']} steps per episode, process noise {_noise(cfg)}, seed {cfg['seed']}. "
        f"Same initial states for every method (see `config.json`). Wall time {cfg['wall_seconds']:.1f} s "
        f"on {_threads(cfg.get('threads', 1))}."),
        "",
        _names_line(ev),
        "",
        "## Cumulative cost (mean ± std over the episodes that ended finite)",
        "",
        "| setting | " + " | ".join(method_label(m) for m in methods) + " |",
        "|---|" + "---|" * len(methods),
    ]
    by = {(r["method"], r["setting"]): r for r in summary}
    for si in range(len(ev["settings"])):
        cells = []
        for m in methods:
            r = by[(m, si)]
            cell = f"{_g(r['cost_mean'], '.4g')} ± {_g(r['cost_std'], '.2g')}"
            if r["termination_rate"] > 0:
                cell += f" (term. {100 * r['termination_rate']:.0f} %)"
            if r["diverged"]:
                cell += f" (diverged {r['diverged']})"
            cells.append(cell)
        lines.append(f"| {setting_label(ev, si)} | " + " | ".join(cells) + " |")
    thr = regulation_threshold(cfg["system"], cfg)
    lines += ["", "## Cumulative cost, median over the episodes that ended finite [collapsed episodes]", "",
              "| setting | " + " | ".join(method_label(m) for m in methods) + " |",
              "|---|" + "---|" * len(methods)]
    for si in range(len(ev["settings"])):
        cells = []
        for m in methods:
            r = by[(m, si)]
            cells.append(_g(r["cost_median"], ".4g") + (f" [{r['collapsed']}]" if r["collapsed"] else ""))
        lines.append(f"| {setting_label(ev, si)} | " + " | ".join(cells) + " |")
    lines += ["", ("## Tail stage cost (mean over the last 10 % of steps): median over episodes "
              + (f"(mean); regulated below {thr:g}" if thr is not None else "(mean)")), "",
              "| setting | " + " | ".join(method_label(m) for m in methods) + " |",
              "|---|" + "---|" * len(methods)]
    for si in range(len(ev["settings"])):
        cells = [f"{_g(by[(m, si)]['final_cost_median'], '.3g')} ({_g(by[(m, si)]['final_cost'], '.3g')})"
                 + (" ✗" if by[(m, si)]["regulated"] is False else "") for m in methods]
        lines.append(f"| {setting_label(ev, si)} | " + " | ".join(cells) + " |")
    lines += ["", "## Per method, over all settings", "",
              ("| method | mean cost | median of setting medians | settings regulated | collapsed episodes | "
               "diverged episodes | early-termination rate | hard / soft / fallback steps | Clarabel fallbacks | "
               "guard fallbacks | step time median / p99 (ms) |"),
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for m in methods:
        rs = [r for r in summary if r["method"] == m]
        finite = [e["total_cost"] for per in ev["results"][m] for e in per if ended_finite(e)]
        lines.append(
            f"| {method_label(m)} | {_g(finite_stat(np.mean, finite), '.4g')} | "
            f"{_g(finite_stat(np.median, [r['cost_median'] for r in rs]), '.4g')} | "
            f"{_regulated_count(rs)} | "
            f"{sum(r['collapsed'] for r in rs)} / {sum(r['episodes'] for r in rs)} | "
            f"{sum(r['diverged'] for r in rs)} | "
            f"{100 * np.mean([r['termination_rate'] for r in rs]):.0f} % | "
            + (f"{100 * np.mean([r['hard_frac'] for r in rs]):.1f} % / {100 * np.mean([r['soft_frac'] for r in rs]):.1f} % / "
               f"{sum(r['fallbacks'] for r in rs)} | {sum(r['clarabel_fallbacks'] for r in rs)} | "
               f"{sum(r.get('guard_resets', 0) for r in rs)} | " if m in METHODS else "— | — | — | ")  # MAKO's MPC only
            + f"{_g(finite_stat(np.median, [r['t_median_ms'] for r in rs]), '.3f')} / "
            f"{_g(finite_stat(np.max, [r['t_p99_ms'] for r in rs]), '.3f')} |")
    lines += _limits_table(ev, summary, methods)
    lines += _estimation_table(summary, methods)
    lines += ["", *_legend(cfg, thr), "", "## Models", ""]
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
    if run_id:
        lines += ["", f"Run id `{run_id}` (the same in `config.json`: these files belong together)."]
    return "\n".join(lines) + "\n"
