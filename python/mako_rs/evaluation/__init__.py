"""Closed-loop evaluation (SPEC §7): every method on the 9-point grid plus the nominal
setting, the same seeded initial states for every method, episodes run by the Rust engine
in parallel. Results are plain dicts/arrays; `report.py` turns them into files.

The subpackage, in its own order (each module imports only those before it):
``methods`` (the methods and built-in baselines), ``metrics`` (what the episodes say),
``config`` (:class:`EvalConfig`, reading, validation), ``plan`` (one evaluation prepared and
its runs), ``harness`` (scheduling the runs: :func:`evaluate_many`, :func:`run_episodes`).
Every name is re-exported here: ``from mako_rs.evaluation import ...`` is the interface (the
private names too, for the callers that took them from the one module this was)."""

from mako_rs._diagnose import COLLAPSE_FACTOR
from mako_rs._loop import PlantCallbacks, quadratic_cost
from mako_rs._plant import REGULATION_THRESHOLD
from mako_rs.evaluation.config import (
    _RECORDED_ONLY,  # noqa: F401
    _SCENARIO_KEYS,  # noqa: F401
    PLANT_OPTIONS,
    STEP_REPORT_BYTES,
    EvalConfig,
    OutOfTrainingRangeWarning,
    _count_field,  # noqa: F401
    _episode_len,  # noqa: F401
    _settings_field,  # noqa: F401
    available_bytes,
    check_memory,
    check_scenario,
    check_settings,
    config_from_dict,
    load_config_file,
    param_count,
    parse_config_text,
    step_record_bytes,
    validate,
    warn_out_of_range,
)
from mako_rs.evaluation.harness import (
    EvaluationInterrupted,
    _run_in_worker,  # noqa: F401
    evaluate,
    evaluate_many,
    run_episodes,
)
from mako_rs.evaluation.methods import (
    BASELINES,
    DEFAULT_METHODS,
    METHOD_LABELS,
    METHODS,
    RECOMMENDED,
    _baseline,  # noqa: F401
    _policy_factory,  # noqa: F401
    method_label,
)
from mako_rs.evaluation.metrics import (
    _count,  # noqa: F401
    _median_or_none,  # noqa: F401
    collapsed,
    ended_finite,
    episode_rows,
    final_cost,
    finite_stat,
    method_summary,
    param_step_at,
    regulated,
    regulation_threshold,
    reregulation_steps,
    setting_label,
    spec_names,
    summarize,
)
from mako_rs.evaluation.plan import _jsonable, _models_for, _Plan, initial_states  # noqa: F401

__all__ = [
    "BASELINES",
    "COLLAPSE_FACTOR",
    "DEFAULT_METHODS",
    "METHODS",
    "METHOD_LABELS",
    "PLANT_OPTIONS",
    "RECOMMENDED",
    "REGULATION_THRESHOLD",
    "STEP_REPORT_BYTES",
    "EvalConfig",
    "EvaluationInterrupted",
    "OutOfTrainingRangeWarning",
    "PlantCallbacks",
    "available_bytes",
    "check_memory",
    "check_scenario",
    "check_settings",
    "collapsed",
    "config_from_dict",
    "ended_finite",
    "episode_rows",
    "evaluate",
    "evaluate_many",
    "final_cost",
    "finite_stat",
    "initial_states",
    "load_config_file",
    "method_label",
    "method_summary",
    "param_count",
    "param_step_at",
    "parse_config_text",
    "quadratic_cost",
    "regulated",
    "regulation_threshold",
    "reregulation_steps",
    "run_episodes",
    "setting_label",
    "spec_names",
    "step_record_bytes",
    "summarize",
    "validate",
    "warn_out_of_range",
]
