"""Cells of a sweep: their evaluation config, identity, validation, the run itself, and the
store that keeps each finished cell as one folder written atomically.

A cell's identity is the SHA-256 of its resolved evaluation config with every model file
replaced by the SHA-256 of its bytes: the same cell on any machine, from any path, has the
same id, and a changed model file is a new cell. Episodes depend only on that config (seeds
are derived in Rust from the evaluation seed), so where a cell runs does not change them.

Layout of OUT/cells/NAME/ (NAME = SYSTEM-METHODS-ID12): the evaluation's own files
(`config.json`, `episodes.csv`/`.json`, `summary.csv`, `trajectories.npz`, `report.md`) and
`cell.json` (format tag, id, swept values, SHA-256 of the episode, trajectory and config
files and of the record itself, attempts, where and how long it ran). The folder is written as OUT/cells/.tmp-NAME-PID and
renamed into place, so a cell is either there whole or not at all.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import socket
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mako_rs.exceptions import MakoError
from mako_rs.sweep.spec import (
    DEFAULT_MODELS,
    SweepSpec,
    SweepSpecError,
    _controller_keys,
    cell_label,
)

CELL_FORMAT = "mako-sweep-cell"
CELL_VERSION = 1
CHECKED_FILES = ("episodes.json", "trajectories.npz", "config.json")


class SweepFileError(MakoError):
    """A cell folder that is not a complete, intact sweep cell."""


@dataclass(frozen=True)
class Cell:
    id: str
    name: str
    values: dict[str, Any]  # the swept values
    config: dict[str, Any]  # EvalConfig fields (plain data; threads left to the backend)
    model_sha: dict[str, str] = field(default_factory=dict)  # path -> SHA-256 of its bytes

    @property
    def label(self) -> str:
        return cell_label(self.values)

    def model_paths(self) -> list[str]:
        out = []
        for given in self.config["models"].values():
            out += [given] if isinstance(given, str) else list(given)
        return out


def sha256_file(path: str | os.PathLike[str]) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _model_path(spec: SweepSpec, kind: str, system: str, values: dict[str, Any]) -> str | list[str]:
    from mako_rs._model import pretrained_path

    if f"models.{kind}" in values:
        return values[f"models.{kind}"]
    if kind in spec.eval.get("models", {}):
        return spec.eval["models"][kind]
    seed = values.get("train_seed", 0)
    if kind not in spec.models and (seed == 0 or "train_seed" not in values):
        return str(pretrained_path(system, kind))  # seed 0 is the shipped model
    return spec.models.get(kind, DEFAULT_MODELS).format(system=system, kind=kind, train_seed=seed)


def resolve(spec: SweepSpec, values: dict[str, Any]) -> dict[str, Any]:
    """The EvalConfig fields (plain data) of the cell with these swept values."""
    from mako_rs.evaluation import METHODS

    ev = dict(spec.eval)
    system = values.get("system", ev.get("system"))
    if system is None:
        raise SweepSpecError("no system: give [eval] system = \"...\" or sweep `system` in [grid]")
    controller = dict(ev.get("controller", {}))
    cfg: dict[str, Any] = {k: v for k, v in ev.items() if k not in ("controller", "models")}
    for k, v in values.items():
        if k in _controller_keys():
            controller[k] = v
        elif k == "method":
            cfg["methods"] = [v]
        elif k == "setting":
            cfg["settings"] = [v]
        elif k not in ("system", "train_seed") and not k.startswith("models."):
            cfg[k] = v
    cfg["system"] = system
    methods = cfg.get("methods") or list(METHODS)
    if isinstance(methods, str):
        methods = [methods]
    cfg["methods"] = list(methods)
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise SweepSpecError(f"unknown method(s) {bad}; valid methods are {', '.join(METHODS)}")
    kinds = sorted({METHODS[m][0] for m in methods})
    cfg["models"] = {k: _model_path(spec, k, system, values) for k in kinds}
    cfg["controller"] = controller
    return cfg


def make_cell(spec: SweepSpec, values: dict[str, Any], sha_of: Any) -> Cell:
    cfg = resolve(spec, values)
    paths = []
    for given in cfg["models"].values():
        paths += [given] if isinstance(given, str) else list(given)
    model_sha = {p: sha_of(p) for p in paths}
    ident = {**cfg, "models": {k: [model_sha[p] for p in ([g] if isinstance(g, str) else g)]
                               for k, g in cfg["models"].items()}}
    cid = hashlib.sha256(json.dumps(ident, sort_keys=True, default=str).encode()).hexdigest()
    name = f"{cfg['system']}-{'+'.join(cfg['methods'])}-{cid[:12]}"
    return Cell(id=cid, name=name, values=dict(values), config=cfg, model_sha=model_sha)


def check(cells: list[Cell], models: Any) -> None:
    """Every cell's EvalConfig and controller options, before any work: an unknown or bad
    value is a SweepSpecError naming the cell. ``models(path)`` gives the loaded model."""
    from mako_rs._control import Controller
    from mako_rs.evaluation import METHODS, config_from_dict, validate

    tried: set[str] = set()
    for c in cells:
        try:
            cfg = config_from_dict(c.config)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                validate(cfg)
            if cfg.settings is not None and not cfg.settings:
                raise SweepSpecError("settings is empty (leave it out for the 9-point grid plus the nominal setting)")
            for v in ("episodes", "seed", "steps"):
                x = getattr(cfg, v)
                if x is not None and (not isinstance(x, int) or isinstance(x, bool) or x < 0):
                    raise SweepSpecError(f"{v} must be a non-negative integer, got {x!r}")
            for method in cfg.methods:
                kind, law = METHODS[method]
                opts = {**cfg.controller, **cfg.method_options.get(method, {})}
                given = cfg.models[kind]
                path = given if isinstance(given, str) else given[0]
                key = json.dumps([path, law, opts], sort_keys=True, default=str)
                if key not in tried:
                    tried.add(key)
                    model = models(path)
                    if model.system != cfg.system or model.kind != kind:
                        raise SweepSpecError(f"{path} is a {model.system} {model.kind} model, "
                                             f"given as {cfg.system} {kind}")
                    Controller(model, cfg.system, law, **opts)
        except SweepSpecError as e:
            raise SweepSpecError(f"cell {c.label or c.name}: {e}") from None
        except (MakoError, TypeError, ValueError) as e:
            raise SweepSpecError(f"cell {c.label or c.name}: {e}") from None


def weight(cell: Cell, model: Any) -> float:
    """Relative cost of a cell (to start the longest first): steps × episodes × settings ×
    methods × models × h²."""
    from mako_rs._plant import system_info

    cfg = cell.config
    info = system_info(cfg["system"])
    settings = len(cfg["settings"]) if cfg.get("settings") is not None else len(info.eval_grid) + 1
    h = max(model(p).h for p in cell.model_paths())
    return float((cfg.get("steps") or info.episode_len) * cfg.get("episodes", 10) * settings
                 * len(cfg["methods"]) * len(cell.model_paths()) * h * h)


def run_cell(config: dict[str, Any], loaded: dict[str, list[Any]], threads: int = 1) -> dict[str, Any]:
    """One cell: the evaluation of ``config`` with its models already loaded (kind -> one
    KoopmanModel per path). What a local worker thread and a Ray task both call."""
    from mako_rs.evaluation import config_from_dict, evaluate_many

    cfg = config_from_dict(config)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # out-of-range settings were reported up front
        return evaluate_many([cfg], progress=False, threads=threads, models=[loaded])[0]


def loaded_models(config: dict[str, Any], get: Any) -> dict[str, list[Any]]:
    return {kind: [get(p) for p in ([g] if isinstance(g, str) else g)] for kind, g in config["models"].items()}


class CellStore:
    """OUT/cells: finished cells, one folder each, written atomically."""

    def __init__(self, out: Path) -> None:
        self.root = Path(out) / "cells"
        self.root.mkdir(parents=True, exist_ok=True)
        for stale in self.root.glob(".tmp-*"):  # a writer killed mid-write
            shutil.rmtree(stale, ignore_errors=True)

    def folder(self, cell: Cell) -> Path:
        return self.root / cell.name

    def done(self, cell: Cell) -> bool:
        """Finished and intact; a damaged folder is moved aside (the cell runs again)."""
        d = self.folder(cell)
        if not d.exists():
            return False
        try:
            load_cell(d, cell.id)
            return True
        except SweepFileError as e:
            aside = self.root / f".corrupt-{cell.name}-{int(time.time())}"
            d.rename(aside)
            warnings.warn(f"{e}; moved to {aside.name}, the cell runs again", stacklevel=2)
            return False

    def write(self, cell: Cell, ev: dict[str, Any], info: dict[str, Any]) -> bool:
        """Write a finished cell; False (and nothing written) when it is already there."""
        from mako_rs.report import write_results

        final = self.folder(cell)
        if final.exists():
            return False
        tmp = self.root / f".tmp-{cell.name}-{os.getpid()}"
        shutil.rmtree(tmp, ignore_errors=True)
        write_results(ev, tmp, plots=False)
        record = {"format": CELL_FORMAT, "version": CELL_VERSION, "id": cell.id, "name": cell.name,
                  "values": cell.values, "config": cell.config, "model_sha": cell.model_sha,
                  "files": {f: sha256_file(tmp / f) for f in CHECKED_FILES},
                  "episodes": sum(len(eps) for per in ev["results"].values() for eps in per),
                  "written_by": socket.gethostname(), "wall_seconds": ev["config"]["wall_seconds"], **info}
        record = json.loads(json.dumps(record, default=str))
        record["record_sha256"] = _record_sha(record)
        (tmp / "cell.json").write_text(json.dumps(record, indent=1))
        try:
            os.rename(tmp, final)  # atomic; fails if another writer got there first
        except OSError:
            shutil.rmtree(tmp, ignore_errors=True)
            return False
        return True


def _record_sha(record: dict[str, Any]) -> str:
    body = {k: v for k, v in record.items() if k != "record_sha256"}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def load_cell(folder: Path, expect_id: str | None = None) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """(cell.json record, episode rows) of a finished cell; SweepFileError naming the file
    for anything missing, truncated, altered or foreign."""
    path = folder / "cell.json"
    try:
        rec = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise SweepFileError(f"{path}: not a readable sweep cell record ({e})") from None
    if not isinstance(rec, dict) or rec.get("format") != CELL_FORMAT:
        raise SweepFileError(f"{path}: not a sweep cell record (format {rec.get('format') if isinstance(rec, dict) else None!r})")
    if rec.get("version") != CELL_VERSION:
        raise SweepFileError(f"{path}: cell format version {rec.get('version')!r}, this mako reads {CELL_VERSION}")
    if rec.get("record_sha256") != _record_sha(rec):
        raise SweepFileError(f"{path}: checksum mismatch (altered or truncated)")
    if expect_id is not None and rec.get("id") != expect_id:
        raise SweepFileError(f"{path}: holds cell {rec.get('id')!r}, expected {expect_id}")
    files = rec.get("files")
    if not isinstance(files, dict) or set(files) != set(CHECKED_FILES):
        raise SweepFileError(f"{path}: no checksums of {', '.join(CHECKED_FILES)}")
    for f, want in files.items():
        try:
            got = sha256_file(folder / f)
        except OSError as e:
            raise SweepFileError(f"{folder / f}: missing or unreadable ({e.strerror})") from None
        if got != want:
            raise SweepFileError(f"{folder / f}: checksum mismatch (altered or truncated)")
    rows = json.loads((folder / "episodes.json").read_text())
    if not isinstance(rows, list) or len(rows) != rec.get("episodes"):
        raise SweepFileError(f"{folder / 'episodes.json'}: {len(rows)} episodes, the record says {rec.get('episodes')}")
    return rec, rows
