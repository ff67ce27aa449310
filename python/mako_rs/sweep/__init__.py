"""Sweeps: a grid of evaluations (controller and evaluation options × systems × settings ×
methods × model files), each cell one run of the SPEC §7 harness, on this machine or on
Ray. Finished cells are kept on disk as they arrive; a rerun does only what is missing.

    import mako_rs as mk
    res = mk.sweep("examples/sweeps/eps_alpha.toml", out="results/sweep")   # local
    res = mk.sweep(spec, out, backend="ray", address="auto")              # a Ray cluster

See docs/sweeps.md for the SPEC.toml format.
"""

from __future__ import annotations

import functools
import json
import os
import time
from pathlib import Path
from typing import Any

from mako_rs._arrays import ensure_writable_dir
from mako_rs._atomic import atomic_file, discard_leftovers, output_lock
from mako_rs._core import __version__
from mako_rs._model import KoopmanModel, pretrained_path
from mako_rs.exceptions import MakoError
from mako_rs.sweep import train
from mako_rs.sweep.backends import (
    BACKENDS,
    Outcome,
    Progress,
    SweepInterrupted,
    import_ray,
    init_ray,
    run_local,
    run_ray,
)
from mako_rs.sweep.identity import Cell, check, engine_fingerprint, make_cell, resolve, sha256_file
from mako_rs.sweep.run import weight
from mako_rs.sweep.spec import SweepSpec, SweepSpecError, expand, load, parse
from mako_rs.sweep.store import CellStore, SweepFileError, io_error, load_cell
from mako_rs.sweep.train import TrainingError, TrainJob, job_for

__all__ = [
    "Cell",
    "SweepFileError",
    "SweepInterrupted",
    "SweepSpec",
    "SweepSpecError",
    "TrainingError",
    "engine_fingerprint",
    "load",
    "load_cell",
    "parse",
    "plan",
    "sweep",
]


def _spec(spec: SweepSpec | dict[str, Any] | str | os.PathLike[str]) -> SweepSpec:
    if isinstance(spec, SweepSpec):
        return spec
    if isinstance(spec, dict):
        return parse(spec)
    return load(spec)


def _train_jobs(spec: SweepSpec, values_list: list[dict[str, Any]]) -> list[TrainJob]:
    """Model files the cells need that do not exist: training jobs if [train] is given,
    else an error naming them."""
    jobs: dict[str, TrainJob] = {}
    missing: list[str] = []
    for values in values_list:
        cfg = resolve(spec, values)
        for kind, given in cfg["models"].items():
            for p in [given] if isinstance(given, str) else given:
                if Path(p).is_file() or p in jobs:
                    continue
                if spec.train is not None and "train_seed" in values and (
                        spec.train.kinds is None or kind in spec.train.kinds):
                    jobs[p] = job_for(spec.train, cfg["system"], kind, values["train_seed"], p)
                elif p not in missing:
                    missing.append(p)
    if missing:
        hint = " (add a [train] section to train them)" if spec.train is None else ""
        raise SweepSpecError(f"model file(s) missing: {', '.join(missing[:5])}"
                             f"{' …' if len(missing) > 5 else ''}{hint}")
    return list(jobs.values())


def plan(spec: SweepSpec | dict[str, Any] | str | os.PathLike[str]) -> tuple[SweepSpec, list[Cell], list[TrainJob]]:
    """The checked sweep: its cells (ids from the model files' bytes; cells whose models are
    still to be trained get their ids after training) and the training runs it needs.
    Everything a SPEC.toml can get wrong is raised here, before any work."""
    spec = _spec(spec)
    values_list = expand(spec)
    jobs = _train_jobs(spec, values_list)
    pending = {j.path: j for j in jobs}
    def stand_in(p: str) -> Any:
        # A model still to be trained is checked with its shipped model (same shapes), so
        # every option is checked now; the real ids are made after training.
        j = pending.get(p)
        return pretrained_path(j.system, j.kind) if j else p

    load_model = functools.cache(lambda p: KoopmanModel.load(stand_in(p)))
    sha = functools.cache(lambda p: sha256_file(stand_in(p)))
    cells = [make_cell(spec, v, sha) for v in values_list]
    if len({c.id for c in cells}) < len(cells):  # two spellings of one config
        seen: dict[str, Cell] = {}
        cells = [seen.setdefault(c.id, c) for c in cells if c.id not in seen]
    check(cells, load_model)
    return spec, cells, jobs


def sweep(spec: SweepSpec | dict[str, Any] | str | os.PathLike[str], out: str | os.PathLike[str] = "results/sweep",
          backend: str = "local", address: str | None = None, workers: int | None = None,
          retries: int | None = None, progress: bool = True, plots: bool = True) -> dict[str, Any]:
    """Run (or finish) a sweep into ``out``; returns {out, report, cells, ran, skipped,
    failed (id -> error), lost, wall_seconds}. ``workers``: local threads or the CPUs of a
    local Ray (default: all cores). Ctrl-C stops the in-flight cells within a control step
    and raises SweepInterrupted after writing the report of what finished (every finished
    cell is kept). An I/O problem is a MakoIOError naming the path.

    ``spec``: a SPEC.toml file (docs/sweeps.md), its dict, or a parsed ``SweepSpec``.

    Examples:
        ```python
        import mako_rs as mk

        spec = {"name": "alpha", "eval": {"methods": ["mako_robust"], "episodes": 1,
                                          "steps": 30, "settings": [[0.15, 0.75]]},
                "grid": {"system": ["cartpole"], "alpha": [1.5, 1.9]}}
        res = mk.sweep(spec, out="results/sweep_alpha", progress=False, plots=False)
        print(res["cells"], res["ran"], res["report"])
        # a rerun finds every cell done: res["skipped"] == 2
        ```
    """
    try:
        return _sweep(spec, Path(out), backend, address, workers, retries, progress, plots)
    except OSError as e:
        raise io_error(out, "I/O error in the sweep", e) from None


def _sweep(spec: SweepSpec | dict[str, Any] | str | os.PathLike[str], out: Path, backend: str, address: str | None,
           workers: int | None, retries: int | None, progress: bool, plots: bool) -> dict[str, Any]:
    if backend not in BACKENDS:
        raise MakoError(f"unknown backend {backend!r}; valid: {', '.join(BACKENDS)}")
    if address and backend != "ray":
        raise MakoError("--address joins a Ray cluster: it needs --backend ray")
    if backend == "ray":
        import_ray()  # fail now, not after training
    spec, cells, jobs = plan(spec)
    if out.exists() and not out.is_dir():
        raise MakoError(f"{out}: exists and is not a directory")
    ensure_writable_dir(out)
    retries = spec.retries if retries is None else retries
    t0 = time.perf_counter()
    started_ray = False
    try:
        if backend == "ray":
            started_ray = init_ray(address, workers)
        if jobs:
            train.check_data(jobs)
            (train.run_ray if backend == "ray" else train.run_local)(jobs, spec.train, progress)  # type: ignore[arg-type]
            spec, cells, jobs = plan(spec)  # ids from the trained files' bytes
        _write_spec(out, spec, cells)
        store = CellStore(out)
        model = _model_cache()
        todo = sorted((c for c in cells if not store.done(c)), key=lambda c: -weight(c, model))
        bar = Progress(len(cells), len(cells) - len(todo), f"sweep {spec.name} ({backend})", progress)
        outcome = Outcome()
        try:
            if todo:
                if backend == "ray":
                    outcome = run_ray(todo, store, bar, address=address, num_cpus=workers, retries=retries)
                else:
                    outcome = run_local(todo, store, model, bar, workers=workers)
        except SweepInterrupted as e:
            outcome = e.outcome
            _finish(out, spec, cells, todo, outcome, backend, t0, plots=False)
            raise
        finally:
            bar.close()
        return _finish(out, spec, cells, todo, outcome, backend, t0, plots)
    finally:
        if started_ray:
            import ray  # lazy: ray is optional (the ray backend)

            ray.shutdown()


def _model_cache() -> Any:
    return functools.cache(KoopmanModel.load)


def _write_spec(out: Path, spec: SweepSpec, cells: list[Cell]) -> None:
    data = {"format": "mako-sweep", "version": 1, "mako_rs": __version__, "engine": engine_fingerprint(),
            "spec": spec.to_dict(),
            "cells": [{"id": c.id, "name": c.name, "values": c.values, "config": c.config,
                       "model_sha": c.model_sha} for c in cells]}
    path = out / "sweep_spec.json"
    with report_lock(out):
        if _cell_ids(path) != [c.id for c in cells]:
            # another grid: the report of the last one goes first (report.md first), so that a
            # report found beside sweep_spec.json is always that specification's
            for f in ("report.md", "failed.json", "sweep.csv", "sweep_cells.csv"):
                (out / f).unlink(missing_ok=True)
            for f in (out / "figures").glob("sensitivity_*.png"):
                f.unlink(missing_ok=True)
        with atomic_file(path, suffix=".json") as tmp:
            tmp.write_text(json.dumps(data, indent=1, default=str))


def _cell_ids(path: Path) -> list[str] | None:
    """The cell ids a sweep_spec.json lists (None: none there, or not readable)."""
    try:
        return [c["id"] for c in json.loads(path.read_text())["cells"]]
    except (OSError, ValueError, KeyError, TypeError):
        return None


def report_lock(out: Path) -> Any:
    """The lock of a sweep's shared files (``sweep_spec.json``, the report, its tables and
    ``failed.json``): several sweeps may fill one OUT's cells at once, so a second writer
    waits for the first (a short write) instead of failing."""
    return output_lock(out / "report", "sweep report", wait=True)


def _finish(out: Path, spec: SweepSpec, cells: list[Cell], todo: list[Cell], outcome: Outcome, backend: str,
            t0: float, plots: bool) -> dict[str, Any]:
    """The report, its tables and ``failed.json``, built under the report lock from the
    cells on disk: a cell that is there (written by this run, an earlier one or another
    sweep filling the same OUT) is never listed as not run; a missing one is listed with
    this run's error for it, else as "not run (interrupted)"."""
    # lazy: `import mako_rs` leaves mako_rs.report unloaded (mk.report on first use)
    from mako_rs.sweep import report

    finished = set(outcome.finished)
    wall = time.perf_counter() - t0
    stats = {"ran": len(finished), "skipped": len(cells) - len(todo), "backend": backend, "wall_seconds": wall}
    with report_lock(out):
        store = CellStore(out)
        unfinished = {c.id: outcome.failed.get(c.id, "not run (interrupted)") for c in cells if not store.done(c)}
        failed = {cid: err for cid, err in unfinished.items() if cid in outcome.failed}
        # report.md goes first and comes back last: where it is, the tables and failed.json
        # beside it were built with it (each file replaced whole)
        (out / "report.md").unlink(missing_ok=True)
        path = out / "failed.json"
        if unfinished:
            by = {c.id: c for c in cells}
            with atomic_file(path, suffix=".json") as tmp:
                tmp.write_text(json.dumps([{"id": cid, "name": by[cid].name, "values": by[cid].values, "error": err,
                                            "attempts": outcome.attempts.get(cid, 0)}
                                           for cid, err in unfinished.items()], indent=1, default=str))
        else:
            path.unlink(missing_ok=True)
            discard_leftovers(path)
        rep = report.write_report(out, spec.name, cells, unfinished, stats, plots)
    return {"out": out, "report": rep, "cells": len(cells), "ran": len(finished), "skipped": stats["skipped"],
            "failed": failed, "unfinished": unfinished, "lost": outcome.lost, "attempts": dict(outcome.attempts),
            "wall_seconds": wall}
