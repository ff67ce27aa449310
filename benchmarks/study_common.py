"""What the study scripts (l2, eps, scale, kappa, defaults) share: their command line, the
training-seed model files, and writing their rows."""

from __future__ import annotations

import argparse
import json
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


def seeds_of(args: argparse.Namespace) -> list[int]:
    return [int(v) for v in args.seeds.split(",")]


def seed_models(system: str, seeds: list[int], folder: str | None = None) -> list[str]:
    """runs/[FOLDER/]seedS/SYSTEM_mako.safetensors for each training seed S."""
    root = Path("runs") / folder if folder else Path("runs")
    return [str(root / f"seed{s}" / f"{system}_mako.safetensors") for s in seeds]


def save_rows(rows: list[dict[str, Any]], out: str, name: str) -> None:
    Path(out).mkdir(parents=True, exist_ok=True)
    (Path(out) / name).write_text(json.dumps(rows, indent=1))
