"""What the study scripts (l2, eps, scale, kappa, defaults) share: their command line, the
training-seed model files, evaluating labelled configurations, and writing and printing
their rows."""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any


def parser(doc: str | None, systems: str, episodes: int) -> argparse.ArgumentParser:
    """--systems, --seeds (0,1,2), --episodes (per setting and seed), --out (docs/studies)."""
    ap = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--systems", default=systems)
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--episodes", type=int, default=episodes)
    ap.add_argument("--out", default="docs/studies")
    return ap


def run_tables_parser(doc: str | None, parts: str, episodes: int) -> argparse.ArgumentParser:
    """The command line of a two-step study (baselines, scenarios): ``run`` or ``tables``,
    --systems (all three), --parts, --episodes, --threads (2), --out (its JSON folder)."""
    ap = argparse.ArgumentParser(description=(doc or "").split("\n\n")[0])
    ap.add_argument("what", choices=("run", "tables"))
    ap.add_argument("--systems", default="cartpole,grn,reactor_separator")
    ap.add_argument("--parts", default=parts)
    ap.add_argument("--episodes", type=int, default=episodes)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default=None, help="folder of the JSON records and figures (default: the study's)")
    return ap


def seeds_of(args: argparse.Namespace) -> list[int]:
    return [int(v) for v in args.seeds.split(",")]


def paper_options(system: str) -> dict[str, Any]:
    """The spec's values of the options a tuning records (mako_rs.tuning.TUNED_OPTIONS), to pass
    explicitly: explicit options win over a model file's tuning."""
    import mako_rs as mk
    from mako_rs.tuning import TUNED_OPTIONS

    spec = mk.system_spec(system)
    return {k: getattr(spec, k) for k in TUNED_OPTIONS}


def seed_models(system: str, seeds: list[int], folder: str | None = None) -> list[str]:
    """runs/[FOLDER/]seedS/SYSTEM_mako.safetensors for each training seed S."""
    root = Path("runs") / folder if folder else Path("runs")
    return [str(root / f"seed{s}" / f"{system}_mako.safetensors") for s in seeds]


def save_rows(rows: list[dict[str, Any]], out: str, name: str) -> None:
    Path(out).mkdir(parents=True, exist_ok=True)
    (Path(out) / name).write_text(json.dumps(rows, indent=1))


def summary_rows(labelled: list[tuple[dict[str, Any], Any]]) -> list[dict[str, Any]]:
    """Evaluate every (labels, EvalConfig) as one job; one row per config: its labels and
    `method_summary` of its (single) method."""
    from mako_rs.evaluation import evaluate_many, method_summary

    evs = evaluate_many([cfg for _, cfg in labelled], progress=True)
    return [{**labels, **method_summary(ev, cfg.methods[0])} for (labels, cfg), ev in zip(labelled, evs)]


def print_table(rows: list[dict[str, Any]], columns: list[tuple[str, Callable[[dict[str, Any]], str]]]) -> None:
    """A markdown table: one column per (header, cell of a row)."""
    print("\n| " + " | ".join(h for h, _ in columns) + " |")
    print("|" + "---|" * len(columns))
    for r in rows:
        print("| " + " | ".join(cell(r) for _, cell in columns) + " |")
