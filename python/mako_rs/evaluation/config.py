"""An evaluation's configuration: :class:`EvalConfig` (every field checked once, when it is
built), reading it from a file or plain data (a recorded run's ``config.json`` included),
and the checks before any work (methods, settings, scenario, memory, the training range)."""

from __future__ import annotations

import inspect
import json
import numbers
import os
import warnings
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from mako_rs._arrays import seed_arg
from mako_rs._diagnose import user_stacklevel
from mako_rs._plant import Plant, System, resolve_system, system_info
from mako_rs.evaluation.methods import BASELINES, DEFAULT_METHODS, METHODS
from mako_rs.exceptions import ConfigError, UnknownMethodError

# The keyword options of mk.Plant (the shipped plants' own options) and their defaults:
# what EvalConfig.plant_options may hold.
PLANT_OPTIONS: dict[str, float] = {
    name: p.default for name, p in inspect.signature(Plant.__init__).parameters.items()
    if p.kind is inspect.Parameter.KEYWORD_ONLY}
# Older configs (and recorded config.json files) gave them as top-level keys.
_LEGACY_PLANT_KEYS = tuple(PLANT_OPTIONS)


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
    # the shipped plant's keyword options (mk.Plant's: masscart, theta_threshold_deg, the
    # cart-pole's); {}: the plant's defaults. A user's System takes none (its step has its own).
    plant_options: dict[str, Any] = field(default_factory=dict)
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
        for name in ("models", "controller", "method_options", "policies", "plant_options"):
            if not isinstance(getattr(self, name), dict):
                raise ConfigError(f"{name} must be a table {{name: value, ...}}, got {getattr(self, name)!r}")
        unknown = sorted(set(self.plant_options) - set(PLANT_OPTIONS))
        if unknown:
            raise ConfigError(f"plant_options: unknown option(s) {unknown}; the plants take {', '.join(PLANT_OPTIONS)}")
        set_("plant_options", dict(self.plant_options))
        checked = [(f"plant_options.{k}", v) for k, v in self.plant_options.items()]
        for name, v in [*checked, ("regulation_threshold", self.regulation_threshold)]:
            if v is not None and (isinstance(v, bool) or not isinstance(v, numbers.Real) or not np.isfinite(v)):
                raise ConfigError(f"{name} must be a finite number, got {v!r}")

    def plant_kwargs(self) -> dict[str, float]:
        """Every keyword option of the shipped plant: ``plant_options`` over the defaults."""
        return {k: float(self.plant_options.get(k, d)) for k, d in PLANT_OPTIONS.items()}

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
    if cfg.plant_options and not system.shipped:
        raise ConfigError(f"plant_options {sorted(cfg.plant_options)} are the shipped plants'; {system.name} is a "
                          "user's System (its step takes its own options)")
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



def _episode_len(name: str) -> int:
    return system_info(name).episode_len



# Keys a recorded run's config.json adds to the EvalConfig fields (derived, not options).
_RECORDED_ONLY = ("controllers", "controllers_per_model", "wall_seconds", "default_settings", "plant", "spec")



def parse_config_text(text: str, suffix: str) -> Any:
    """The data of a configuration file: JSON for a ``.json`` suffix, TOML otherwise
    (decoding errors are ValueErrors)."""
    if suffix == ".json":
        return json.loads(text)
    try:  # lazy: tomllib is Python >= 3.11's, tomli the 3.10 fallback; a JSON file needs neither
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
    d = _legacy_plant_keys(d)
    known = {f.name for f in fields(EvalConfig)}
    unknown = sorted(set(d) - known)
    if unknown:
        raise ConfigError(f"unknown evaluation option(s) {unknown}; valid: {sorted(known)}")
    if "system" not in d:
        raise ConfigError("an evaluation config needs its system (a shipped system's name or 'module:object')")
    return EvalConfig(**d)



def _legacy_plant_keys(d: dict[str, Any]) -> dict[str, Any]:
    """The older top-level ``masscart`` and ``theta_threshold_deg`` (a recorded config.json
    has them) moved into ``plant_options``; the same key in both places must agree."""
    legacy = {k: d[k] for k in _LEGACY_PLANT_KEYS if k in d}
    if not legacy:
        return d
    given = d.get("plant_options", {})
    if not isinstance(given, dict):
        return d  # EvalConfig refuses it, naming the field
    clash = sorted(k for k, v in legacy.items() if k in given and given[k] != v)
    if clash:
        raise ConfigError(f"{clash[0]} is given twice, at the top level and in plant_options, with different values")
    rest = {k: v for k, v in d.items() if k not in legacy}
    return {**rest, "plant_options": {**legacy, **given}}
