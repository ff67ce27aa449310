"""What the scenario study's run, tables and figures share (scenario_study.py is its command
line): the protocol's constants and scenarios, the seed models, the records' folder and the
readers of a record's episodes."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import mako_rs as mk
import numpy as np
import study_common

DEFAULT_OUT = Path(__file__).resolve().parent.parent / "docs" / "scenarios"
MAKO = ("mako", "mako_robust", "mako_frozen")
RLS = ("mako_rls", "mako_frozen")  # the rls part: the least-squares law and its check
BASE = ("nmpc_oracle", "nmpc_nominal", "nmpc_adaptive", "edmdc_rls")
SCENARIOS = ("none", "param_step", "param_drift", "measurement_noise", "cold_start", "input_disturbance")
SIGMA = 0.05
C = (0.5, 1.0, 2.0)
# the controlled output shown in the figures (index into the state)
OUTPUT = {"cartpole": 2, "grn": 3, "reactor_separator": 7}
SHOWN = 8  # the figures' setting: hi
DRIFT_EVERY = 10


class Records:
    """The study's records, one JSON file per system and part (SYSTEM_PART.json), and its
    figures, in one folder."""

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)

    def path(self, name: str) -> Path:
        return self.folder / name

    def load(self, system: str, part: str) -> dict[str, Any] | None:
        p = self.path(f"{system}_{part}.json")
        return json.loads(p.read_text()) if p.exists() else None

    def save(self, system: str, part: str, rows: list[dict[str, Any]], wall: float,
             extra: dict[str, Any] | None = None) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        rec = {"system": system, "part": part, "wall_seconds": wall, "sigma": SIGMA,
               "command": "python benchmarks/scenario_study.py " + " ".join(sys.argv[1:]), **(extra or {}),
               "rows": rows}
        p = self.path(f"{system}_{part}.json")
        p.write_text(json.dumps(rec))
        print(f"{system} {part}: {len(rows)} rows, wall {wall:.0f} s -> {p}", flush=True)


def grid(system: str) -> tuple[list[tuple[float, ...]], np.ndarray, np.ndarray]:
    settings = [tuple(map(float, s)) for s in mk.system(system).settings]
    g = np.asarray(settings[:-1])
    return settings, g.min(axis=0), g.max(axis=0)


def mirror(system: str, s: tuple[float, ...]) -> list[float]:
    _, lo, hi = grid(system)
    m = lo + hi - np.asarray(s)
    return (hi if np.allclose(m, s) else m).tolist()


def scenario(system: str, name: str, s: tuple[float, ...]) -> Any:
    if name == "none":
        return None
    if name == "param_step":
        return {"name": "param_step", "to": mirror(system, s), "at": 0.5}
    if name == "param_drift":
        return {"name": "param_drift", "to": mirror(system, s)}
    if name == "measurement_noise":
        return {"name": "measurement_noise", "sigma": SIGMA}
    if name == "cold_start":
        return {"name": "cold_start"}
    if name == "input_disturbance":
        sp = mk.system(system).spec
        return {"name": "input_disturbance",
                "offset": [0.05 * (h - lo) for lo, h in zip(sp.u_low, sp.u_high)]}
    raise SystemExit(f"unknown scenario {name!r}")


def seed_models(system: str, seeds: list[int], folder: str | None = None) -> list[str]:
    """study_common.seed_models, checked to exist (seed 0: the shipped model when not in runs/)."""
    paths = [Path(p) for p in study_common.seed_models(system, seeds, folder)]
    if folder is None and seeds and seeds[0] == 0 and not paths[0].exists():
        paths[0] = Path(mk.pretrained_path(system, "mako"))
    missing = [str(p) for p in paths if not p.exists()]
    if missing:
        raise SystemExit(f"missing models {missing}: make seeds SEEDS='1 2' (or --seeds 0)")
    return [str(p) for p in paths]


def _seed0(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The rows with only the seed-0 model's episodes (model index 0)."""
    return [{**r, "episodes": [e for e in r["episodes"] if e["model"] == 0]} for r in rows]


def _costs(rows: list[dict[str, Any]], method: str, scen: str, settings: Any = None, first: int | None = None,
           variant: str | None = None) -> list[float | None]:
    out: list[float | None] = []
    for r in rows:
        if r["method"] != method or r["scenario"] != scen or r.get("variant") != variant:
            continue
        if settings is not None and r["setting"] not in settings:
            continue
        per_model: dict[int, list[dict[str, Any]]] = {}
        for e in r["episodes"]:
            per_model.setdefault(e["model"], []).append(e)
        for es in per_model.values():
            out += [e["cost"] for e in es[:first]]
    return out


def _med(v: list[float | None]) -> float:
    f = [x for x in v if x is not None]
    return float(np.median(f)) if f else float("nan")


def _entries(rows: list[dict[str, Any]], method: str, scen: str, key: str, variant: str | None = None) -> list[Any]:
    return [e[key] for r in rows if r["method"] == method and r["scenario"] == scen and r.get("variant") == variant
            for e in r["episodes"]]


def _per_setting_ratio(rows: list[dict[str, Any]], num: str, den: str, scen: str, n: int) -> list[float]:
    return [_med(_costs(rows, num, scen, [si])) / _med(_costs(rows, den, scen, [si])) for si in range(n)]
