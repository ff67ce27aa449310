"""Running one sweep cell: its models, its relative cost (to start the longest first) and
the evaluation itself, stoppable through a shared cancel token. What a local worker thread
and a Ray task both call."""

from __future__ import annotations

import warnings
from typing import Any

from mako_rs._plant import resolve_system, system_info
from mako_rs.evaluation import config_from_dict, evaluate_many
from mako_rs.sweep.identity import Cell


def weight(cell: Cell, model: Any) -> float:
    """Relative cost of a cell (to start the longest first): steps × episodes × settings ×
    methods × models × h²."""
    cfg = cell.config
    system = resolve_system(cfg["system"])
    default_settings = len(system.settings) if system.settings is not None else 1
    settings = len(cfg["settings"]) if cfg.get("settings") is not None else default_settings
    h = max(model(p).h for p in cell.model_paths())
    steps = cfg.get("steps") or (system_info(system.shipped).episode_len if system.shipped else 200)
    return float(steps * cfg.get("episodes", 10) * settings
                 * len(cfg["methods"]) * len(cell.model_paths()) * h * h)


def run_cell(config: dict[str, Any], loaded: dict[str, list[Any]], threads: int = 1,
             cancel: Any = None) -> dict[str, Any]:
    """One cell: the evaluation of ``config`` with its models already loaded (kind -> one
    KoopmanModel per path). ``cancel``: a ``_core.CancelToken`` shared by the sweep's
    in-flight cells; cancelling it stops this cell within one control step
    (``EvaluationInterrupted``: the cell is then not finished and nothing of it is kept)."""
    cfg = config_from_dict(config)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # out-of-range settings were reported up front
        return evaluate_many([cfg], progress=False, threads=threads, models=[loaded], cancel=cancel)[0]


def loaded_models(config: dict[str, Any], get: Any) -> dict[str, list[Any]]:
    return {kind: [get(p) for p in ([g] if isinstance(g, str) else g)] for kind, g in config["models"].items()}
