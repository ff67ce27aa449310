"""mako: meta-adaptive Koopman operators for learning-based adaptive MPC.

The engine (plants, model, adaptation, MPC, closed loop) is Rust (``mako_rs._core``); this
package is its Python face. The README has the API in brief; docs/spec.md what the engine
computes ("SPEC §n" in docstrings), docs/glossary.md the names (r vs R, out vs path, run,
cell, the error classes), docs/sweeps.md, docs/model_format.md and docs/dataset_format.md
the sweep and file formats.
"""

import importlib

from mako_rs import exceptions
from mako_rs._collect import (
    DroppedEpisodesWarning,
    collect_dataset,
    collect_from_env,
    write_dataset,
)
from mako_rs._control import (
    Controller,
    adapt,
    controller_config,
    controller_option_defaults,
    controller_options,
    default_choice,
    solve_mpc,
)
from mako_rs._core import __version__
from mako_rs._dataset import generate_dataset, load_dataset
from mako_rs._loop import quadratic_cost, run_episode
from mako_rs._model import KoopmanModel, pretrained, pretrained_path
from mako_rs._plant import SYSTEMS, Plant, System, SystemInfo, simulate, system, system_info
from mako_rs._system import SystemSpec, system_spec
from mako_rs.evaluation import run_episodes
from mako_rs.sweep import sweep
from mako_rs.tuning import tune_adaptation, tune_from_replay

__all__ = [
    "SYSTEMS",
    "Controller",
    "KoopmanModel",
    "Plant",
    "System",
    "SystemInfo",
    "SystemSpec",
    "__version__",
    "adapt",
    "DroppedEpisodesWarning",
    "collect_dataset",
    "collect_from_env",
    "controller_config",
    "default_choice",
    "controller_option_defaults",
    "controller_options",
    "exceptions",
    "generate_dataset",
    "load_dataset",
    "pretrained",
    "pretrained_path",
    "quadratic_cost",
    "run_episode",
    "run_episodes",
    "simulate",
    "solve_mpc",
    "sweep",
    "system",
    "system_info",
    "system_spec",
    "tune_adaptation",
    "tune_from_replay",
    "write_dataset",
]

try:  # Gymnasium is a runtime dependency; registering is cheap and idempotent.
    from mako_rs.envs import register_envs as _register_envs

    _register_envs()
except ImportError:  # pragma: no cover - gymnasium missing in a stripped install
    pass

# Submodules reached as attributes (``mk.report.write_results(ev, out)``,
# ``mk.evaluation.summarize(ev)``), imported on first use so that ``import mako_rs`` does not
# load matplotlib.
_SUBMODULES = ("baselines", "envs", "evaluation", "plotting", "report")


def __getattr__(name: str) -> object:
    if name in _SUBMODULES:
        return importlib.import_module(f"mako_rs.{name}")
    raise AttributeError(f"module 'mako_rs' has no attribute {name!r}")
