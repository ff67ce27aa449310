"""Closed-loop evaluation (SPEC §7): every method on the 9-point grid plus the nominal
setting, the same seeded initial states for every method, episodes run by the Rust engine
in parallel. Results are plain dicts/arrays; `report.py` turns them into files."""

from __future__ import annotations

import inspect
import json
import numbers
import os
import pickle
import time
import warnings
from concurrent.futures import FIRST_COMPLETED, wait
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from mako_rs import _core
from mako_rs._arrays import seed_arg
from mako_rs._control import controller_config
from mako_rs._diagnose import COLLAPSE_FACTOR, user_stacklevel, warn_collapses, warn_outside_data
from mako_rs._model import KoopmanModel, pretrained_path
from mako_rs._plant import System, load_reference, resolve_system
from mako_rs._progress import progress_bar
from mako_rs._threads import DaemonPool, settle
from mako_rs._worker import WorkerPool
from mako_rs.exceptions import ConfigError, ShapeError, UnknownMethodError

# method name -> (model kind, adaptation law)
METHODS: dict[str, tuple[str, str]] = {
    "mako": ("mako", "nominal"),
    "mako_robust": ("mako", "robust"),
    "mako_frozen": ("mako", "none"),
    "desko": ("desko", "none"),
    # recursive least squares on the state-inclusive lifted model (mako_rs.lifted): needs a
    # model file with lifted operators
    "mako_rls": ("mako", "rls"),
}
# what an evaluation runs when no method is named (the SPEC §7 four)
DEFAULT_METHODS = ("mako", "mako_robust", "mako_frozen", "desko")
METHOD_LABELS = {"mako": "MAKO", "mako_robust": "MAKO-Robust", "mako_frozen": "MAKO-frozen", "mako_rls": "MAKO-RLS",
                 "desko": "DeSKO-style", "nmpc_oracle": "NMPC-oracle", "nmpc_nominal": "NMPC-nominal",
                 "nmpc_oracle_h64": "NMPC-oracle-H64", "nmpc_adaptive": "NMPC-adaptive",
                 "edmdc_rls": "EDMDc-RLS"}


# Built-in baselines: method name -> "module:function"; function(system, cfg) gives the
# factory(theta) of the method's policies (python/mako_rs/baselines; the nmpc_* need the
# `baselines` extra, casadi; edmdc_rls needs nothing more).
BASELINES: dict[str, str] = {
    "nmpc_oracle": "mako_rs.baselines.nmpc:nmpc_oracle",
    "nmpc_nominal": "mako_rs.baselines.nmpc:nmpc_nominal",
    "nmpc_oracle_h64": "mako_rs.baselines.nmpc:nmpc_oracle_h64",
    "nmpc_adaptive": "mako_rs.baselines.estimation:nmpc_adaptive",
    "edmdc_rls": "mako_rs.baselines.edmdc:edmdc_rls",
}


def method_label(method: str) -> str:
    """A method's label in tables and figures (a policy's: its name)."""
    return METHOD_LABELS.get(method, method)


# Steady state: the mean stage cost over the last 10 % of an episode ("tail stage cost").
# An episode is *regulated* when its tail cost is below the system's threshold (cartpole
# 0.01; GRN 0.25, i.e. |p1 − 6| < 0.5; reactor 0.02 on the mass-fraction error norm), a
# setting when its median episode is; an episode has *collapsed* when it terminated early,
# diverged, or its tail cost exceeds COLLAPSE_FACTOR × the threshold (GRN: |p1 − 6| > 5,
# e.g. p1 sent to 0).
REGULATION_THRESHOLD = {"cartpole": 0.01, "grn": 0.25, "reactor_separator": 0.02}


def regulation_threshold(system: str, config: dict[str, Any] | None = None) -> float | None:
    """The threshold of a shipped system, or the one a user's evaluation records
    (``config["regulation_threshold"]``, None when not given)."""
    if config is not None and config.get("regulation_threshold") is not None:
        return float(config["regulation_threshold"])
    return REGULATION_THRESHOLD.get(system)


def regulated(system: str, tail_cost: float, threshold: float | None = None) -> bool | None:
    """None for a system without a threshold (a user's own, when none was given)."""
    thr = threshold if threshold is not None else regulation_threshold(system)
    return None if thr is None else bool(tail_cost < thr)


def ended_finite(ep: dict[str, Any]) -> bool:
    """An episode whose states stayed finite (not ``diverged``) and whose cumulative cost is
    finite. Means, medians and spreads over episodes are over these; the others are counted
    as diverged."""
    return not ep["diverged"] and bool(np.isfinite(ep["total_cost"]))


def setting_label(ev: dict[str, Any], si: int) -> str:
    """A setting as ``name=value, ...``; the last setting of a default shipped evaluation
    (the nominal parameters, after the 9-point grid) marked ``(nominal)``."""
    label = ", ".join(f"{n}={v:g}" for n, v in zip(ev["param_names"], ev["settings"][si]))
    if ev["config"].get("default_settings") and si == len(ev["settings"]) - 1:
        label += " (nominal)"
    return label


def finite_stat(fn: Any, values: Any) -> float:
    """``fn`` (mean, median, ...) of the finite values; NaN, and no numpy warning, when
    there are none."""
    a = np.asarray(values, dtype=float)
    a = a[np.isfinite(a)]
    return float(fn(a)) if a.size else float("nan")


def collapsed(system: str, ep: dict[str, Any], threshold: float | None = None) -> bool:
    thr = threshold if threshold is not None else regulation_threshold(system)
    return bool(ep["terminated"] or not ended_finite(ep)
                or (thr is not None and final_cost(ep) > COLLAPSE_FACTOR * thr))


def _count(flags: list[bool | None]) -> int | None:
    return None if any(f is None for f in flags) else int(sum(bool(f) for f in flags))


class EvaluationInterrupted(KeyboardInterrupt):
    """Ctrl-C during `evaluate_many`: `partial` holds the evaluations with the runs that
    finished (unfinished settings have no episodes)."""

    def __init__(self, partial: list[dict[str, Any]], done: int, total: int) -> None:
        super().__init__(f"interrupted after {done} of {total} runs")
        self.partial, self.done, self.total = partial, done, total


class OutOfTrainingRangeWarning(UserWarning):
    """A parameter setting outside the range the models were trained on."""


@dataclass(frozen=True)
class EvalConfig:
    # a shipped system's name, a System, or a reference "module:object" / "file.py:object"
    # to one (mako_rs.System)
    system: Any
    methods: tuple[str, ...] = DEFAULT_METHODS
    # None: the system's settings (shipped: the 9-point grid plus the nominal setting)
    settings: tuple[tuple[float, ...], ...] | None = None
    episodes: int = 10
    steps: int | None = None  # None: the system's episode length
    seed: int = 0
    noise: bool = True  # the shipped plants' process noise (a user's plant draws its own)
    threads: int | None = None  # None: all cores
    # kind -> model file, or a list of files (e.g. one per training seed: every one is
    # evaluated and its episodes pooled); default: the shipped model
    models: dict[str, str | list[str]] = field(default_factory=dict)
    controller: dict[str, Any] = field(default_factory=dict)  # options for every method
    method_options: dict[str, dict[str, Any]] = field(default_factory=dict)
    masscart: float = 1.4
    theta_threshold_deg: float = 20.0
    # extra controllers: method name -> "module:object" of a factory(theta) of policies
    # (objects with step(x) -> u and optionally reset()); callables via evaluate(policies=)
    policies: dict[str, str] = field(default_factory=dict)
    # None: the system's (shipped: REGULATION_THRESHOLD)
    regulation_threshold: float | None = None
    # what changes while the episodes run (docs/spec.md §7.2): a table {"name": ..., ...}
    # or a list of them; None: nothing (the plain loop)
    scenario: Any = None

    def __post_init__(self) -> None:
        """Every field's type and range, checked here, once, whoever builds the config
        (``EvalConfig(...)``, ``config_from_dict``, a config file, a sweep cell): a bad
        value is one error naming the field and the expected form, before any work.
        ``methods`` and ``settings`` are stored as tuples."""
        set_ = lambda name, value: object.__setattr__(self, name, value)
        methods = self.methods
        if isinstance(methods, str) or not isinstance(methods, (list, tuple)) or \
                not all(isinstance(m, str) for m in methods):
            raise ConfigError(f"methods must be a list of method names [\"mako_robust\", ...], got {methods!r}")
        set_("methods", tuple(methods))
        if self.settings is not None:
            set_("settings", _settings_field(self.settings))
        set_("episodes", _count_field("episodes", self.episodes))
        if self.steps is not None:
            set_("steps", _count_field("steps", self.steps, " (leave it out for the system's episode length)"))
        if self.threads is not None:
            set_("threads", _count_field("threads", self.threads, " (leave it out for all cores)"))
        set_("seed", seed_arg(self.seed, "seed"))
        if not isinstance(self.noise, (bool, np.bool_)):
            raise ConfigError(f"noise must be true or false, got {self.noise!r}")
        for name in ("models", "controller", "method_options", "policies"):
            if not isinstance(getattr(self, name), dict):
                raise ConfigError(f"{name} must be a table {{name: value, ...}}, got {getattr(self, name)!r}")
        for name in ("masscart", "theta_threshold_deg", "regulation_threshold"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, numbers.Real) or not np.isfinite(v)):
                raise ConfigError(f"{name} must be a finite number, got {v!r}")

    def resolved_system(self) -> System:
        return resolve_system(self.system)

    def system_name(self) -> str:
        return self.system if isinstance(self.system, str) and ":" not in self.system else self.resolved_system().name

    def resolved_settings(self, system: System | None = None) -> list[tuple[float, ...]]:
        if self.settings is not None:
            return [tuple(map(float, s)) for s in self.settings]
        sys_ = system or self.resolved_system()
        if sys_.settings is None:
            raise ConfigError(f"{sys_.name}: no settings given and the System has none")
        return [tuple(map(float, p)) for p in sys_.settings]


def _count_field(name: str, value: Any, default: str = "") -> int:
    """An integer >= 1 (a bool is not one): a ConfigError naming the field otherwise."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
        raise ConfigError(f"{name} must be an integer >= 1{default}, got {value!r}")
    return int(value)


def _settings_field(value: Any) -> tuple[tuple[float, ...], ...]:
    """``settings``: at least one setting, each a non-empty list of finite numbers."""
    form = "[[p0, p1, ...], ...], one list of parameter values per setting"
    if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple, np.ndarray)):
        raise ConfigError(f"settings must be a list of settings {form}, got {value!r}")
    if len(value) == 0:
        raise ConfigError(f"settings must hold at least one setting {form} (leave it out for the system's own "
                          f"settings), got {value!r}")
    rows = []
    for i, row in enumerate(value):
        ok = isinstance(row, (list, tuple, np.ndarray)) and len(row) > 0 and all(
            isinstance(v, numbers.Real) and not isinstance(v, bool) and np.isfinite(v) for v in row)
        if not ok:
            raise ConfigError(f"settings[{i}] must be a non-empty list of finite numbers [p0, p1, ...], got {row!r}")
        rows.append(tuple(float(v) for v in row))
    return tuple(rows)


def _policy_factory(ref: Any, method: str) -> Any:
    """A policy factory from a callable or a reference ``"module:object"`` /
    ``"path/to/file.py:object"`` (:func:`mako_rs._plant.load_reference`)."""
    if callable(ref):
        return ref
    what = f"policy {method!r}"
    if not isinstance(ref, str):
        raise ConfigError(f"{what}: expected a factory(theta) or 'module:object', got {ref!r}")
    obj = load_reference(ref, what)
    if inspect.ismodule(obj):
        raise ConfigError(f"{what} {ref!r} names a module: give its factory(theta) as 'module:object'")
    if not callable(obj):
        raise ConfigError(f"{what} {ref!r} is not callable (expected a factory(theta) of policies)")
    return obj


def _baseline(method: str, system: System, cfg: EvalConfig) -> Any:
    """The policy factory of a built-in baseline (BASELINES) for this system and evaluation."""
    return _policy_factory(BASELINES[method], method)(system, cfg)


def param_count(system: System) -> int | None:
    """The system's number of parameters: its ``param_names``, else the length of its
    training range; None when neither is known."""
    return len(system.param_names) or (len(system.train_low) if system.train_low is not None else None)


def check_settings(system: System, settings: Any) -> None:
    """Every setting has the system's number of parameters (its ``param_names``, else the
    length of its training range; not checked when neither is known): a ConfigError
    naming the count otherwise."""
    p = param_count(system)
    for s in settings:
        if p is not None and len(s) != p:
            known = f" ({', '.join(system.param_names)})" if system.param_names else " (the length of its training range)"
            raise ConfigError(f"a {system.name} setting needs {p} parameter(s){known}, got {len(s)}: "
                              f"[{', '.join(f'{v:g}' for v in s)}]")


def validate(cfg: EvalConfig, policies: dict[str, Any] | None = None) -> None:
    system = cfg.resolved_system()
    names = [*METHODS, *BASELINES, *cfg.policies, *(p for p in (policies or {}) if p not in cfg.policies)]
    clash = sorted((set(cfg.policies) | set(policies or {})) & set(METHODS))
    if clash:
        raise ConfigError(f"policy name(s) {clash} are method names; pick others")
    bad = [m for m in cfg.methods if m not in names]
    if bad:
        raise UnknownMethodError(f"unknown method(s) {', '.join(bad)}; valid methods are {', '.join(names)}")
    if not cfg.methods:
        raise ConfigError("no method selected")
    settings = cfg.resolved_settings(system)  # the fields' own types and ranges: EvalConfig.__post_init__
    check_settings(system, settings)
    check_scenario(system, cfg.scenario)
    check_memory(cfg, system, len(settings))
    warn_out_of_range(system.name, system.param_names, system.train_low, system.train_high, settings)


_SCENARIO_KEYS = {"param_step": ("to", "at"), "param_drift": ("to",), "measurement_noise": ("sigma",),
                  "cold_start": (), "input_disturbance": ("offset", "at")}


def check_scenario(system: System, scenario: Any) -> None:
    """The scenario's fields (docs/spec.md §7.2) against the system, before any work: names,
    keys, numbers, ``at`` in [0, 1], ``to`` of the system's parameter count, ``offset`` of
    its input count (or one value); the core checks the same again when it runs."""
    if scenario is None:
        return
    tables = scenario if isinstance(scenario, (list, tuple)) else [scenario]
    p = param_count(system)
    for t in tables:
        if not isinstance(t, dict) or not isinstance(t.get("name"), str):
            raise ConfigError(f"scenario: each scenario is a table {{name = \"param_step\", ...}}, got {t!r}")
        name = t["name"]
        if name not in _SCENARIO_KEYS:
            raise ConfigError(f"scenario {name}: unknown scenario; valid: {', '.join(_SCENARIO_KEYS)}")
        allowed = _SCENARIO_KEYS[name]
        extra = [k for k in t if k != "name" and k not in allowed]
        if extra:
            raise ConfigError(f"scenario {name}: unknown key `{extra[0]}`; valid: {', '.join(allowed)}")
        for key in allowed:
            if key not in t:
                if key == "at" and name == "input_disturbance":
                    continue
                raise ConfigError(f"scenario {name}: needs `{key}`")
            v = t[key]
            vals = list(v) if isinstance(v, (list, tuple)) and key in ("to", "offset") else [v]
            if not vals or not all(isinstance(x, numbers.Real) and not isinstance(x, bool) and np.isfinite(x)
                                   for x in vals):
                form = "a number or a list of finite numbers" if key in ("to", "offset") else "a finite number"
                raise ConfigError(f"scenario {name}: `{key}` must be {form}, got {v!r}")
            if key == "at" and not 0.0 <= float(v) <= 1.0:
                raise ConfigError(f"scenario {name}: `at` = {v} must lie in [0, 1] (a fraction of the episode)")
            if key == "sigma" and float(v) < 0.0:
                raise ConfigError(f"scenario {name}: `sigma` = {v} must be >= 0")
            if key == "to" and p is not None and len(vals) != p:
                known = f" ({', '.join(system.param_names)})" if system.param_names else ""
                raise ConfigError(f"scenario {name}: `to` has {len(vals)} values, the plant ({system.name}) has {p} "
                                  f"parameters{known}")
            if key == "offset" and len(vals) not in (1, system.m):
                raise ConfigError(f"scenario {name}: `offset` has {len(vals)} values, the plant ({system.name}) has "
                                  f"{system.m} inputs (or give one value for all)")


# what one step of one episode keeps until the results are written: the state, input,
# cost, time and parameter rows (f64 each) and the controller's step report (about 160
# bytes: solver statuses, iterations, the adaptation's and guard's values, five timings)
STEP_REPORT_BYTES = 160


def step_record_bytes(system: System) -> int:
    return 8 * (system.n + system.m + 2 + (param_count(system) or 0)) + STEP_REPORT_BYTES


def available_bytes() -> float | None:
    """MemAvailable from /proc/meminfo (the dataset generator's figure); None where unknown."""
    try:
        with open("/proc/meminfo") as f:
            line = next(ln for ln in f if ln.startswith("MemAvailable:"))
        return float(line.split()[1]) * 1024.0
    except (OSError, StopIteration, ValueError, IndexError):
        return None


def check_memory(cfg: EvalConfig, system: System, n_settings: int) -> None:
    """Refuse, before any work, a run whose episodes would not fit in the available memory
    (steps × episodes × settings × methods × the per-step record), with the figure, as the
    dataset generator does."""
    steps = cfg.steps if cfg.steps is not None else (_episode_len(system.shipped) if system.shipped else None)
    avail = available_bytes()
    if steps is None or avail is None:
        return
    need = float(steps) * cfg.episodes * n_settings * len(cfg.methods) * step_record_bytes(system)
    if need > avail:
        gib = 1024.0 ** 3
        raise ConfigError(f"evaluation: {steps} steps × {cfg.episodes} episodes × {n_settings} settings × "
                          f"{len(cfg.methods)} methods would need about {need / gib:.1f} GiB of memory, "
                          f"{avail / gib:.1f} GiB are available (lower steps or episodes)")


def warn_out_of_range(name: str, param_names: Any, low: Any, high: Any, settings: Any) -> None:
    """One OutOfTrainingRangeWarning per setting outside [low, high] (None: not known)."""
    if low is None or high is None:
        return
    low, high = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
    for s in settings:
        names_ = list(param_names) or [f"theta{i}" for i in range(len(s))]
        p = np.asarray(s, dtype=float)
        if p.shape == low.shape and not (np.all(p >= low) and np.all(p <= high)):
            at = ", ".join(f"{n}={v:g}" for n, v in zip(names_, s))
            box = ", ".join(f"{n} in [{lo:g}, {hi:g}]" for n, lo, hi in zip(names_, low, high))
            warnings.warn(f"{name} setting {at} lies outside the training range {box}",
                          OutOfTrainingRangeWarning, stacklevel=user_stacklevel())


def initial_states(system: str, episodes: int, seed: int) -> np.ndarray:
    """The seeded initial states every method and setting starts from, (E, n)."""
    return np.stack([_core.sample_initial_state(system, _core.derive_seed(seed, "initial_state", e))
                     for e in range(episodes)])


def _models_for(cfg: EvalConfig, system: System, kind: str,
                loaded: list[KoopmanModel] | None = None) -> list[KoopmanModel]:
    given = cfg.models.get(kind)
    if not given:
        if system.shipped is None:
            raise ConfigError(f"{system.name} is not a shipped system: give its {kind} model (models={{'{kind}': path}})")
        given = pretrained_path(system.shipped, kind)
    paths = [given] if isinstance(given, (str, os.PathLike)) else list(given)
    if not paths:
        raise ConfigError(f"no {kind} model given")
    out = []
    for i, path in enumerate(paths):
        model = KoopmanModel.load(path) if loaded is None else loaded[i]
        if model.system != system.name:
            raise ConfigError(f"{path} is a {model.system} model, not {system.name}")
        if model.kind != kind:
            raise ConfigError(f"{path} is a {model.kind} model, given as {kind}")
        if (model.n, model.m) != (system.n, system.m):
            raise ShapeError(f"{path} has n={model.n}, m={model.m} but {system.name} has "
                             f"state_dim={system.n}, input_dim={system.m}")
        out.append(model)
    return out


def quadratic_cost(spec: Any, model: KoopmanModel) -> Any:
    """The MPC's own stage cost on a reached state: Σ_i q_i ((x_i − x_ref,i)/x_std,i)².

    Examples:
        ```python
        import mako_rs as mk

        cost = mk.quadratic_cost(mk.system_spec("cartpole"), mk.pretrained("cartpole"))
        print(cost([0.0, 0.0, 0.05, 0.0], [0.0]))   # cost(x, u) -> float
        ```
    """
    q = np.asarray(spec.q)
    ref = np.asarray(spec.x_ref)
    std = np.asarray(model.x_std)
    return lambda x, u: float(np.sum(q * ((x - ref) / std) ** 2))


class PlantCallbacks:
    """A user's System as the core's Python plant: n, m, step, reset, done, cost."""

    def __init__(self, system: System, cost: Any) -> None:
        self.n, self.m = system.n, system.m
        self.step = system.step
        self.reset = system.reset if system.reset is not None else self._no_reset
        self.done = system.done if system.done is not None else (lambda x: False)
        self.cost = cost
        self._name = system.name

    def _no_reset(self, theta: Any, rng: Any) -> Any:
        raise ConfigError(f"{self._name}: the System has no reset(theta, rng); give initial states (x0s)")


class _Plan:
    """One evaluation, prepared: the system, models, controller configs, runs."""

    def __init__(self, cfg: EvalConfig, loaded: dict[str, list[KoopmanModel]] | None = None,
                 policies: dict[str, Any] | None = None, x0s: Any = None) -> None:
        validate(cfg, policies)
        self.cfg = cfg
        self.system = sys_ = cfg.resolved_system()
        self.steps = cfg.steps if cfg.steps is not None else (_episode_len(sys_.shipped) if sys_.shipped else None)
        if self.steps is None:
            raise ConfigError(f"{sys_.name}: give the episode length: steps=N (EvalConfig, run_episodes), --steps N (mako eval)")
        self.settings = cfg.resolved_settings(sys_)
        given = {**cfg.policies, **(policies or {})}
        # the built-in baselines' factories are built on first use (a run of one that goes
        # to a worker process is built there); the user's are loaded now
        self.baselines = [m for m in cfg.methods if m not in METHODS and m not in given]
        self.policies = {m: _policy_factory(given[m], m) for m in cfg.methods if m in given}
        if x0s is not None:
            X0 = np.asarray(x0s, dtype=float)
            if X0.ndim != 2 or X0.shape[1] != sys_.n or X0.shape[0] != cfg.episodes:
                raise ShapeError(f"x0s: expected ({cfg.episodes}, {sys_.n}), got shape {X0.shape}")
            self.x0: np.ndarray | None = X0
        elif sys_.shipped:
            self.x0 = initial_states(sys_.shipped, cfg.episodes, cfg.seed)
        else:
            self.x0 = None  # drawn per setting by the System's reset (recorded from the runs)
        kinds = sorted({METHODS[m][0] for m in cfg.methods if m in METHODS})
        needs_cost = sys_.cost is None and not sys_.shipped
        needs_scale = "measurement_noise" in json.dumps(cfg.scenario)  # σ is relative to x_std
        if not kinds and (needs_cost or needs_scale):
            if not cfg.models.get("mako") and not sys_.shipped:  # a shipped system has its shipped model
                why = "no cost(x, u)" if needs_cost else "measurement noise relative to the states' scales"
                raise ConfigError(f"{sys_.name}: {why} needs a MAKO model (models={{'mako': path}})")
            kinds = ["mako"]
        self.models = {kind: _models_for(cfg, sys_, kind, (loaded or {}).get(kind)) for kind in kinds}
        for ms in self.models.values():
            for mdl in ms:
                warn_outside_data(mdl, sys_.spec, stacklevel=4)
        if sys_.train_low is None and self.models.get("mako"):
            # a user's System without a training range: the model's training tasks give it
            tp = np.asarray(self.models["mako"][0].metadata.get("task_params") or [], dtype=float)
            if tp.ndim == 2 and tp.shape[0] > 0 and all(len(s) == tp.shape[1] for s in self.settings):
                warn_out_of_range(sys_.name, sys_.param_names, tp.min(axis=0), tp.max(axis=0), self.settings)
        # One configuration per method and model: a model file's tuned law is its default.
        target: Any = sys_.shipped or sys_.spec
        self.ctrl_cfgs = {}
        for method in cfg.methods:
            if method in METHODS:
                kind, law = METHODS[method]
                opts = {**cfg.controller, **cfg.method_options.get(method, {})}
                self.ctrl_cfgs[method] = [controller_config(target, law, mdl, **opts) for mdl in self.models[kind]]
        # One run = one method × model × setting (its episodes in order, one controller).
        self.tasks = [(method, mi, si) for method in cfg.methods
                      for mi in range(len(self.models[METHODS[method][0]]) if method in METHODS else 1)
                      for si in range(len(self.settings))]
        self.results: dict[str, list[list[dict[str, Any]]]] = {
            m: [[] for _ in self.settings] for m in cfg.methods}

    def policy(self, method: str) -> Any:
        """The policy factory of a Python method (a built-in baseline's built once)."""
        if method not in self.policies:
            self.policies[method] = _baseline(method, self.system, self.cfg)
        return self.policies[method]

    def worker_key(self, method: str) -> bytes | None:
        """The pickled configuration a worker process (mako_rs._worker) runs ``method`` from,
        or None when it cannot go there: only a built-in baseline on a shipped system whose
        configuration pickles does."""
        if method not in self.baselines or not self.system.shipped or not isinstance(self.cfg.system, str):
            return None
        if not hasattr(self, "_key"):
            try:
                self._key: bytes | None = pickle.dumps(self.cfg)
            except (pickle.PicklingError, TypeError, AttributeError):
                self._key = None
        return self._key

    def weight(self) -> float:
        """Relative cost of one run (for longest-first scheduling): steps × h²."""
        h = max((ms[0].h for ms in self.models.values()), default=1)
        return float(self.steps * self.cfg.episodes * h * h)

    def _plant(self, model: KoopmanModel | None) -> Any:
        sys_ = self.system
        if sys_.shipped:
            return sys_.shipped
        cost = sys_.cost
        if cost is None:  # the MPC's quadratic cost in the model's normalized coordinates
            cost = quadratic_cost(sys_.spec, model if model is not None else next(iter(self.models.values()))[0])
        return PlantCallbacks(sys_, cost)

    def run(self, task: tuple[str, int, int], cancel: Any = None) -> list[dict[str, Any]]:
        method, mi, si = task
        cfg = self.cfg
        if method in METHODS:
            model: KoopmanModel | None = self.models[METHODS[method][0]][mi]
            assert model is not None
            controller: Any = (model._inner, self.ctrl_cfgs[method][mi])
        else:
            model, controller = None, self.policy(method)
        job = (np.asarray(self.settings[si], dtype=float), self.x0, cfg.episodes, self.steps, si)
        scenario, scale = None, None
        if cfg.scenario:
            scenario = json.dumps(cfg.scenario)
            scaled = model if model is not None else next(iter(self.models.get("mako", [])), None)
            scale = None if scaled is None else [float(v) for v in scaled.x_std]
        (eps,), cancelled = _core.run_batch(self._plant(model), controller, [job], seed=cfg.seed, noise=cfg.noise,
                                            masscart=cfg.masscart, theta_threshold_deg=cfg.theta_threshold_deg,
                                            threads=1, cancel=cancel, scenario=scenario, scale=scale)
        if cancelled:
            raise KeyboardInterrupt
        for e in eps:
            e["model"] = mi
        return eps

    def result(self, threads: int, wall: float) -> dict[str, Any]:
        cfg, sys_ = self.cfg, self.system
        for per_setting in self.results.values():  # model order within a setting, whatever
            for eps in per_setting:  # the schedule (a stable sort keeps episode order)
                eps.sort(key=lambda e: e["model"])
        recorded = {f.name: getattr(cfg, f.name) for f in fields(cfg)}
        recorded = json.loads(json.dumps({**recorded, "system": None}, default=_jsonable))
        if self.x0 is not None:
            x0: Any = self.x0
        else:  # a user's reset: per setting, from the first method that ran there
            x0 = [next((np.array([e["states"][0] for e in eps]) for per in self.results.values()
                        for eps in [per[si]] if eps), None) for si in range(len(self.settings))]
        config = {**recorded, "system": sys_.name, "settings": self.settings,
                  "default_settings": cfg.settings is None and bool(sys_.shipped),
                  "steps": self.steps, "threads": threads,
                  "controllers": {m: cs[0].to_dict() for m, cs in self.ctrl_cfgs.items()},
                  "controllers_per_model": {m: [c.to_dict() for c in cs] for m, cs in self.ctrl_cfgs.items()
                                            if len(cs) > 1 and any(c.to_dict() != cs[0].to_dict() for c in cs)},
                  "wall_seconds": wall}
        if not sys_.shipped:
            config["plant"] = sys_.ref
            config["spec"] = sys_.spec.to_dict()
            config["regulation_threshold"] = (cfg.regulation_threshold if cfg.regulation_threshold is not None
                                              else sys_.regulation_threshold)
            config["policies"] = {m: (cfg.policies.get(m) or getattr(f, "__qualname__", repr(f)))
                                  for m, f in self.policies.items() if m not in self.baselines}
        return {
            "config": config,
            "settings": self.settings,
            "param_names": list(sys_.param_names) or [f"theta{i}" for i in range(len(self.settings[0]))],
            "x0": x0,
            "models": {k: {"path": ms[0].path, "metadata": ms[0].metadata,
                           "all": [{"path": m.path, "metadata": m.metadata} for m in ms]}
                       for k, ms in self.models.items()},
            "results": self.results,
        }


def _episode_len(name: str) -> int:
    from mako_rs._plant import system_info

    return system_info(name).episode_len


def _jsonable(v: Any) -> Any:
    if isinstance(v, os.PathLike):
        return os.fspath(v)
    if callable(v):
        return getattr(v, "__qualname__", repr(v))
    if isinstance(v, np.ndarray):
        return v.tolist()
    return repr(v)


def evaluate(cfg: EvalConfig, progress: bool = True, policies: dict[str, Any] | None = None,
             x0s: Any = None) -> dict[str, Any]:
    """Run the evaluation; returns ``{config, settings, x0, models, results[method][setting]}``.
    ``policies``: extra controllers, method name -> ``factory(theta)`` (name them in
    ``cfg.methods``). ``x0s`` (E, n): the initial states of every setting (default: the
    system's reset, seeded)."""
    return evaluate_many([cfg], progress=progress, policies=[policies or {}], x0s=[x0s])[0]


def evaluate_many(cfgs: list[EvalConfig], progress: bool = True, threads: int | None = None,
                  models: list[dict[str, list[KoopmanModel]]] | None = None,
                  cancel: Any = None, policies: list[dict[str, Any]] | None = None,
                  x0s: list[Any] | None = None) -> list[dict[str, Any]]:
    """Several evaluations (e.g. every system) as one parallel job: all their runs go to
    one pool, longest first, so no core idles while one system's last runs finish. Each
    run is seeded by its own job, so results do not depend on the scheduling.

    ``models``: per evaluation, kind -> the models of ``cfg.models`` already loaded (one per
    path, in order; e.g. from bytes on a sweep worker that lacks the files).

    ``cancel``: a ``_core.CancelToken``; cancelling it (from another thread) stops the
    in-flight runs at their next control step, as Ctrl-C does, and raises
    :class:`EvaluationInterrupted` with the finished runs."""
    plans = [_Plan(c, None if models is None else models[i], None if policies is None else policies[i],
                   None if x0s is None else x0s[i]) for i, c in enumerate(cfgs)]
    asked = threads or max((c.threads or 0) for c in cfgs) or None
    # Runs of a built-in Python baseline go to worker processes (mako_rs._worker) when there
    # is more than one worker and the models are the configuration's files (a sweep hands
    # loaded ones: its cells are the unit of parallel work there).
    procs = models is None and (asked or os.cpu_count() or 1) > 1
    remote: dict[tuple[int, str], bytes] = {}  # (plan, method) -> the worker's configuration
    for pi, p in enumerate(plans):
        for m in p.baselines:
            key = p.worker_key(m) if procs else None
            if key is not None:
                remote[(pi, m)] = key
            else:  # built now: a bad baseline fails before any run
                p.policy(m)
    # Runs with a Python part in this process hold the GIL: one worker (more would only
    # contend for it), unless worker processes do the Python runs. (p.policies holds only
    # the factories of this process: a worker's baseline is never built here.)
    local_python = any(not p.system.shipped or p.policies for p in plans)
    threads = asked or (1 if local_python and not remote else (os.cpu_count() or 1))
    tasks = [(pi, t) for pi, p in enumerate(plans) for t in p.tasks]
    tasks.sort(key=lambda pt: -plans[pt[0]].weight())
    label = "+".join(p.system.name for p in plans)
    bar = progress_bar(len(tasks), f"{label} eval", progress)
    t0 = time.perf_counter()
    token = _core.CancelToken()  # this evaluation's runs; ``cancel`` (maybe shared) is polled
    workers = WorkerPool()

    def run(pi: int, task: tuple[str, int, int], tok: Any = token) -> list[dict[str, Any]]:
        if (pi, task[0]) in remote:
            return workers.run((remote[(pi, task[0])], task[0], task[2]), tok)
        return plans[pi].run(task, tok)

    # One worker with a Python part and no worker process: the runs go on the calling
    # thread, where Ctrl-C reaches a user's blocking callback (time.sleep, I/O) at once, as
    # in collect_dataset; a worker thread never sees the signal and would only stop at the
    # next control step. ``cancel`` stops the in-flight run there directly.
    serial = threads == 1 and local_python and not remote
    # Daemon threads (the GIL is released in Rust): after Ctrl-C a run blocked in a user's
    # callback is left behind (mako_rs._threads) instead of holding the process.
    pool = None if serial else DaemonPool(threads)
    futures = {} if pool is None else {pool.submit(run, pi, t): (pi, t) for pi, t in tasks}
    collected: set[Any] = set()

    def collect(fut: Any) -> None:
        pi, (method, _mi, si) = futures[fut]
        collected.add(fut)
        plans[pi].results[method][si].extend(fut.result())
        bar.update(1)

    done = 0
    pending = set(futures)
    try:
        for pi, t in tasks if serial else ():
            if cancel is not None and cancel.cancelled:
                raise KeyboardInterrupt
            plans[pi].results[t[0]][t[2]].extend(run(pi, t, token if cancel is None else cancel))
            done += 1
            bar.update(1)
        while pending:
            finished, pending = wait(pending, timeout=0.1, return_when=FIRST_COMPLETED)
            for fut in finished:
                collect(fut)
            if cancel is not None and cancel.cancelled and pending:
                raise KeyboardInterrupt
    except BaseException as e:
        # Ctrl-C, a cancel or a failed run: drop the queued runs, stop the in-flight ones at
        # their next control step (through the token: worker threads never see the signal; a
        # worker process is killed) and wait for them a moment; an interrupt keeps the
        # finished runs.
        token.cancel()
        if pool is not None:
            pool.shutdown(cancel_futures=True)
        workers.close(kill=True)
        settle(futures)
        bar.close()
        if isinstance(e, KeyboardInterrupt):
            for fut in futures:
                if fut not in collected and fut.done() and not fut.cancelled() and fut.exception() is None:
                    collect(fut)
            raise EvaluationInterrupted([p.result(threads, time.perf_counter() - t0) for p in plans],
                                        done + len(collected), len(tasks)) from None
        raise
    if pool is not None:
        pool.shutdown()
    workers.close()
    bar.close()
    wall = time.perf_counter() - t0
    out = [p.result(threads, wall) for p in plans]
    for p, ev in zip(plans, out):
        spec = p.system.spec
        warn_collapses(ev, spec.u_low, spec.u_high, regulation_threshold(spec.name, ev["config"]),
                       list(spec.input_names), user_plant=not p.system.shipped)
    return out


def _run_in_worker(plans: dict[Any, Any], key: bytes, method: str, si: int) -> list[dict[str, Any]]:
    """One run of a built-in baseline in a worker process (mako_rs._worker): the plan of
    that method alone, built once per configuration and reused for every setting."""
    plan = plans.get((key, method))
    if plan is None:
        cfg = pickle.loads(key)
        plan = plans[(key, method)] = _Plan(replace(cfg, methods=(method,)))
    return plan.run((method, 0, si))


def summarize(ev: dict[str, Any]) -> list[dict[str, Any]]:
    """One row per (setting, method): cumulative cost mean/std/median (over the episodes
    that ended finite, :func:`ended_finite`; ``diverged`` counts the others), tail stage cost
    (mean and median over episodes), regulated and collapsed episodes, termination rate,
    problem usage, fallback plans, Clarabel fallbacks of the active-set solver, certified
    hard problems and per-step time (median, p99). NaN where no episode gives a value."""
    system = ev["config"]["system"]
    thr = regulation_threshold(system, ev["config"])
    step_at = param_step_at(ev["config"])
    rows = []
    for method, per_setting in ev["results"].items():
        for si, eps in enumerate(per_setting):
            costs = np.array([e["total_cost"] for e in eps if ended_finite(e)])
            tails = np.array([final_cost(e) for e in eps])
            probs = np.concatenate([np.asarray(e["problem"]) for e in eps]) if eps else np.array([])
            t = np.concatenate([np.asarray(e["t_total"], dtype=float) for e in eps]) if eps else np.array([])
            certified = np.concatenate([np.asarray(e.get("hard_certified", []), dtype=float) for e in eps]) \
                if eps else np.array([])
            rows.append({
                "method": method,
                "setting": si,
                "params": list(ev["settings"][si]),
                "cost_mean": finite_stat(np.mean, costs),
                "cost_std": finite_stat(np.std, costs),
                "cost_median": finite_stat(np.median, costs),
                "final_cost": finite_stat(np.mean, tails),
                "final_cost_median": finite_stat(np.median, tails),
                "regulated": regulated(system, finite_stat(np.median, tails), thr) if eps else None,
                "regulated_episodes": _count([regulated(system, v, thr) for v in tails]),
                "collapsed": int(sum(collapsed(system, e, thr) for e in eps)),
                "episodes": len(eps),
                "clarabel_fallbacks": int(sum(np.sum(e.get("clarabel_fallbacks", 0)) for e in eps)),
                "guard_resets": int(sum(np.sum(e.get("guard_reset", 0)) for e in eps)),
                "hard_certified_frac": finite_stat(np.mean, certified) if certified.size else 0.0,
                "termination_rate": finite_stat(np.mean, [e["terminated"] for e in eps]),
                "diverged": int(sum(not ended_finite(e) for e in eps)),
                "steps_mean": finite_stat(np.mean, [len(e["costs"]) for e in eps]),
                "hard_frac": float(np.mean(probs == "hard")) if probs.size else 0.0,
                "soft_frac": float(np.mean(probs == "soft")) if probs.size else 0.0,
                "fallbacks": int(np.sum(probs == "fallback")),
                "t_median_ms": finite_stat(np.median, t) * 1e3,
                "t_p99_ms": finite_stat(lambda a: np.percentile(a, 99), t) * 1e3,
                "reregulate_steps": _median_or_none([reregulation_steps(e, step_at, thr) for e in eps])
                if step_at is not None and thr is not None else None,
            })
    return rows


def param_step_at(config: dict[str, Any]) -> float | None:
    """The fraction of the episode at which a ``param_step`` scenario changes Θ (None: none)."""
    scen = config.get("scenario")
    tables = scen if isinstance(scen, list) else [scen] if isinstance(scen, dict) else []
    return next((float(t["at"]) for t in tables if isinstance(t, dict) and t.get("name") == "param_step"), None)


def reregulation_steps(ep: dict[str, Any], at: float, threshold: float) -> float:
    """Steps after a parameter step (at step ⌊at·T⌋ of the T planned) until the stage cost
    is back below ``threshold`` for the rest of the episode; NaN if it never is (or the
    episode ended early)."""
    c = np.asarray(ep["costs"])
    k0 = int(np.floor(at * len(c)))
    if ep["terminated"] or ep["diverged"] or c.size == 0 or k0 >= c.size:
        return float("nan")
    above = np.flatnonzero(c[k0:] >= threshold)
    if above.size == 0:
        return 0.0
    last = int(above[-1])
    return float(last + 1) if k0 + last + 1 < c.size else float("nan")


def _median_or_none(v: list[float]) -> float | None:
    a = np.asarray(v, dtype=float)
    a = a[np.isfinite(a)]
    return float(np.median(a)) if a.size else None


def method_summary(ev: dict[str, Any], method: str) -> dict[str, Any]:
    """One method over all settings of an evaluation: median and mean cumulative cost over
    every episode that ended finite (``diverged``: how many did not), grid settings regulated (the 9-point grid: every setting but the nominal
    one when the default settings were used), collapsed episodes, episode count."""
    system = ev["config"]["system"]
    thr = regulation_threshold(system, ev["config"])
    per = ev["results"][method]
    eps = [e for es in per for e in es]
    grid = per[:-1] if ev["config"].get("default_settings") else per  # the nominal setting is last
    tails = [np.median([final_cost(e) for e in es]) for es in grid if es]
    costs = [e["total_cost"] for e in eps if ended_finite(e)]
    return {"median_cost": finite_stat(np.median, costs), "mean_cost": finite_stat(np.mean, costs),
            "settings_regulated": _count([regulated(system, t, thr) for t in tails]),
            "collapsed": int(sum(collapsed(system, e, thr) for e in eps)), "episodes": len(eps),
            "diverged": int(sum(not ended_finite(e) for e in eps))}


def final_cost(ep: dict[str, Any], frac: float = 0.1) -> float:
    """Mean stage cost over the last 10 % of the episode's steps (the steady state); the
    termination cost of 100 when the episode ended early or did not end finite."""
    c = np.asarray(ep["costs"])
    if ep["terminated"] or not ended_finite(ep) or c.size == 0:
        return 100.0
    k = max(1, round(frac * c.size))
    return float(c[-k:].mean())


def episode_rows(ev: dict[str, Any]) -> list[dict[str, Any]]:
    system = ev["config"]["system"]
    thr = regulation_threshold(system, ev["config"])
    rows = []
    for method, per_setting in ev["results"].items():
        for si, eps in enumerate(per_setting):
            for e, ep in enumerate(eps):
                probs = np.asarray(ep["problem"])
                rows.append({
                    "method": method, "setting": si,
                    **{name: v for name, v in zip(ev["param_names"], ev["settings"][si])},
                    "model": ep.get("model", 0), "episode": e, "total_cost": ep["total_cost"], "final_cost": final_cost(ep),
                    "steps": len(ep["costs"]),
                    "terminated": ep["terminated"], "diverged": not ended_finite(ep),
                    "regulated": regulated(system, final_cost(ep), thr), "collapsed": collapsed(system, ep, thr),
                    "clarabel_fallbacks": int(np.sum(ep.get("clarabel_fallbacks", 0))),
                    "hard_steps": int(np.sum(probs == "hard")), "soft_steps": int(np.sum(probs == "soft")),
                    "fallback_count": int(np.sum(probs == "fallback")),
                    "t_median_ms": float(np.median(ep["t_total"]) * 1e3) if len(probs) else float("nan"),
                    "t_p99_ms": float(np.percentile(ep["t_total"], 99) * 1e3) if len(probs) else float("nan"),
                })
    return rows


# Keys a recorded run's config.json adds to the EvalConfig fields (derived, not options).
_RECORDED_ONLY = ("controllers", "controllers_per_model", "wall_seconds", "default_settings", "plant", "spec")


def parse_config_text(text: str, suffix: str) -> Any:
    """The data of a configuration file: JSON for a ``.json`` suffix, TOML otherwise
    (decoding errors are ValueErrors)."""
    if suffix == ".json":
        return json.loads(text)
    try:
        import tomllib  # type: ignore[import-not-found]
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib  # type: ignore[no-redef]
    return tomllib.loads(text)


def load_config_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Evaluation options from a .toml or .json file (keys as EvalConfig fields), or the
    `config.json` an evaluation wrote (its "config" section: running it again gives the
    same episodes)."""
    p = Path(path)
    d = parse_config_text(p.read_text(), p.suffix)
    if p.suffix == ".json" and isinstance(d, dict) and isinstance(d.get("config"), dict) and "x0" in d:
        rec = d["config"]
        d = {k: v for k, v in rec.items() if k not in _RECORDED_ONLY}
        if rec.get("plant"):  # a user's plant, recorded by its reference
            d["system"] = rec["plant"]
    return d


def config_from_dict(d: dict[str, Any]) -> EvalConfig:
    """An EvalConfig from plain data (lists where the dataclass has tuples): an unknown or
    missing key, or a bad value, is a ConfigError naming it (EvalConfig checks the values)."""
    if not isinstance(d, dict):
        raise ConfigError(f"an evaluation config is a table of EvalConfig fields, got {type(d).__name__}")
    known = {f.name for f in fields(EvalConfig)}
    unknown = sorted(set(d) - known)
    if unknown:
        raise ConfigError(f"unknown evaluation option(s) {unknown}; valid: {sorted(known)}")
    if "system" not in d:
        raise ConfigError("an evaluation config needs its system (a shipped system's name or 'module:object')")
    return EvalConfig(**d)
