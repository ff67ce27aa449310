"""A sweep's specification (SPEC.toml): a grid over evaluation and controller options,
systems, settings, methods and model files, plus explicit points; resolved into cells.

Each cell is one evaluation (SPEC §7 harness, `EvalConfig`) with one combination of the
swept values. The specification is checked completely (unknown keys, systems, methods,
empty lists, values the controller refuses, missing model files) before any work starts.

    [eval]                    # EvalConfig fields every cell shares (episodes, seed, ...)
    system = "grn"            # unless `system` is swept
    methods = ["mako_robust"] # methods evaluated together in each cell, unless `method` is swept
    episodes = 3
    [eval.controller]         # controller options every cell shares

    [grid]                    # every combination of these lists is a cell
    system = ["grn", "reactor_separator"]
    eps_w = [1e-6, 1e-3]      # a controller option (or "controller.eps_w") or an EvalConfig field
    train_seed = [0, 1, 2]    # model files by training seed (see [models])
    [grid.reactor_separator]  # per-system lists replacing [grid]'s for that system
    eps_w = [1e-8, 1e-3]

    [[points]]                # extra cells: fixes the keys it names, swept over the others
    method = "mako"
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mako_rs._control import controller_options
from mako_rs._plant import SYSTEMS, resolve_system
from mako_rs.evaluation import PLANT_OPTIONS, EvalConfig, parse_config_text
from mako_rs.exceptions import ConfigError, MakoError, MakoIOError

# Dimensions that are not EvalConfig or controller fields.
SPECIAL_KEYS = ("system", "method", "train_seed", "setting")
TOP_KEYS = ("name", "eval", "grid", "points", "models", "train", "backend", "retries")
DEFAULT_MODELS = "runs/seed{train_seed}/{system}_{kind}.safetensors"  # train_seed 0: shipped


class SweepSpecError(ConfigError):
    """A sweep specification that cannot be run (unknown key, bad value, empty grid)."""


@dataclass(frozen=True)
class TrainSpec:
    """`[train]`: mako-train runs that make missing model files before the evaluation."""

    preset: str = "quick"
    kinds: tuple[str, ...] | None = None  # None: the kinds the methods need
    data: str = "data/{system}.npz"
    data_desko: str = "data/{system}_nominal.npz"
    args: tuple[str, ...] = ()
    command: tuple[str, ...] | None = None  # None: mako-train of this Python
    gpus: float | None = None  # per Ray task; None: 1 when the cluster has GPUs


@dataclass(frozen=True)
class SweepSpec:
    name: str = "sweep"
    eval: dict[str, Any] = field(default_factory=dict)
    grid: dict[str, list[Any]] = field(default_factory=dict)
    system_grid: dict[str, dict[str, list[Any]]] = field(default_factory=dict)
    points: tuple[dict[str, Any], ...] = ()
    models: dict[str, str] = field(default_factory=dict)  # kind -> path template
    train: TrainSpec | None = None
    retries: int = 2  # attempts after a lost worker (Ray) before a cell is listed as failed
    base_dir: str = "."  # relative model and data paths are resolved from here

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _eval_fields() -> dict[str, dataclasses.Field]:
    return {f.name: f for f in dataclasses.fields(EvalConfig)}


def controller_keys() -> tuple[str, ...]:
    return controller_options()


def canonical_key(key: str) -> str:
    """'controller.eps_w' -> 'eps_w'; other names as given (checked by `check_key`)."""
    return key.removeprefix("controller.")


def check_key(key: str, where: str) -> str:
    k = canonical_key(key)
    if k in SPECIAL_KEYS or k in controller_keys() or k.startswith("models.") or k in PLANT_OPTIONS:
        return k  # a plant option by its older top-level name: plant_options of the cell's config
    if k in _eval_fields() and k not in ("system", "models", "controller", "threads", "method_options"):
        return k
    valid = sorted({*SPECIAL_KEYS, *controller_keys(), "models.KIND",
                    *(f for f in _eval_fields() if f not in ("system", "models", "controller", "threads",
                                                             "method_options"))})
    raise SweepSpecError(f"{where}: unknown key {key!r}; valid keys are {', '.join(valid)}")


def _as_list(key: str, v: Any, where: str) -> list[Any]:
    if not isinstance(v, list):
        raise SweepSpecError(f"{where}.{key}: expected a list of values, got {v!r}")
    if not v:
        raise SweepSpecError(f"{where}.{key}: empty list (a grid dimension needs at least one value)")
    return v


def parse(d: dict[str, Any], base_dir: str | os.PathLike[str] = ".") -> SweepSpec:
    """A SweepSpec from the plain data of a SPEC.toml (or a dict)."""
    if not isinstance(d, dict):
        raise SweepSpecError("a sweep specification is a table")
    unknown = sorted(set(d) - set(TOP_KEYS))
    if unknown:
        raise SweepSpecError(f"unknown section(s) {unknown}; valid: {', '.join(TOP_KEYS)}")
    ev = dict(d.get("eval", {}))
    if not isinstance(d.get("eval", {}), dict):
        raise SweepSpecError("[eval] must be a table of EvalConfig fields")
    fields = _eval_fields()
    for k in ev:
        if k not in fields and k not in PLANT_OPTIONS:  # the older top-level plant options: still read
            raise SweepSpecError(f"[eval]: unknown field {k!r}; valid: {', '.join(sorted(fields))}")
    if "threads" in ev:
        raise SweepSpecError("[eval]: threads is chosen by the backend (--workers), not the spec")
    grid: dict[str, list[Any]] = {}
    system_grid: dict[str, dict[str, list[Any]]] = {}
    g = d.get("grid", {})
    if not isinstance(g, dict):
        raise SweepSpecError("[grid] must be a table of lists")
    for key, v in g.items():
        if key in SYSTEMS and isinstance(v, dict):
            system_grid[key] = {check_key(k, f"[grid.{key}]"): _as_list(k, vv, f"[grid.{key}]")
                                for k, vv in v.items()}
            continue
        k = check_key(key, "[grid]")
        if k in grid:
            raise SweepSpecError(f"[grid]: {k!r} given twice")
        grid[k] = _as_list(key, v, "[grid]")
    for s, sg in system_grid.items():
        for k in sg:
            if k not in grid:
                raise SweepSpecError(f"[grid.{s}]: {k!r} is not a dimension of [grid] (give it there too)")
    points = []
    for i, p in enumerate(d.get("points", [])):
        if not isinstance(p, dict) or not p:
            raise SweepSpecError(f"[[points]] #{i + 1}: expected a non-empty table of key = value")
        points.append({check_key(k, f"[[points]] #{i + 1}"): v for k, v in p.items()})
    models = d.get("models", {})
    if not isinstance(models, dict) or not all(isinstance(v, str) for v in models.values()):
        raise SweepSpecError("[models]: expected kind = \"path template\" entries")
    for kind in models:
        if kind not in ("mako", "desko"):
            raise SweepSpecError(f"[models]: unknown model kind {kind!r}; valid: mako, desko")
    train = None
    if "train" in d:
        t = d["train"]
        tf = {f.name for f in dataclasses.fields(TrainSpec)}
        if not isinstance(t, dict) or set(t) - tf:
            bad = sorted(set(t) - tf) if isinstance(t, dict) else t
            raise SweepSpecError(f"[train]: unknown key(s) {bad}; valid: {', '.join(sorted(tf))}")
        t = {k: tuple(v) if isinstance(v, list) else v for k, v in t.items()}
        train = TrainSpec(**t)
        if train.preset not in ("full", "quick", "tiny"):
            raise SweepSpecError(f"[train]: unknown preset {train.preset!r}; valid: full, quick, tiny")
    retries = d.get("retries", 2)
    if not isinstance(retries, int) or isinstance(retries, bool) or retries < 0:
        raise SweepSpecError(f"retries must be an integer >= 0, got {retries!r}")
    spec = SweepSpec(name=str(d.get("name", "sweep")), eval=ev, grid=grid, system_grid=system_grid,
                     points=tuple(points), models=dict(models), train=train, retries=retries,
                     base_dir=str(Path(base_dir).resolve()))
    return spec


def load(path: str | os.PathLike[str]) -> SweepSpec:
    """Read SPEC.toml (or .json); relative paths inside are resolved from the current
    directory, as on the command line."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as e:
        raise MakoIOError(f"{p}: cannot read the sweep specification ({e.strerror or e})") from None

    try:
        d = parse_config_text(text, p.suffix)
    except ValueError as e:
        raise SweepSpecError(f"{p}: not a valid {'JSON' if p.suffix == '.json' else 'TOML'} file ({e})") from None
    return parse(d, base_dir=".")


def fmt_value(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, list):
        return "[" + ",".join(fmt_value(x) for x in v) + "]"
    return str(v)


def _number_ok(k: str, v: Any) -> None:
    if isinstance(v, float) and not math.isfinite(v):
        raise SweepSpecError(f"{k} = {v!r}: values must be finite")


def expand(spec: SweepSpec) -> list[dict[str, Any]]:
    """The swept values of every cell: the grid's product (per-system lists where given),
    then each point over the grid dimensions it does not fix; duplicates dropped."""
    dims = list(spec.grid)
    for p in spec.points:
        for k in p:
            if k not in dims:
                dims.append(k)
    out: list[dict[str, Any]] = []
    seen: set[str] = set()

    def add(values: dict[str, Any]) -> None:
        key = json.dumps(values, sort_keys=True)
        if key not in seen:
            seen.add(key)
            out.append(values)

    def product(fixed: dict[str, Any]) -> None:
        free = [k for k in spec.grid if k not in fixed]
        systems = [fixed["system"]] if "system" in fixed else spec.grid.get("system", [spec.eval.get("system")])
        for system in systems:
            if system is None:
                raise SweepSpecError("no system: give [eval] system = \"...\" or sweep `system` in [grid]")
            if system not in SYSTEMS:
                try:  # a user's plant: "module:object" or "file.py:object" (a mako_rs.System)
                    resolve_system(system)
                except MakoError as e:
                    raise SweepSpecError(f"system {system!r}: {e}") from None
            lists = [spec.system_grid.get(system, {}).get(k, spec.grid[k]) if k != "system" else [system]
                     for k in free]
            for combo in itertools.product(*lists):
                values = {**dict(zip(free, combo)), **fixed}
                if "system" not in values and "system" in dims:
                    values["system"] = system
                add({k: values[k] for k in dims if k in values})

    if spec.grid or not spec.points:
        product({})
    for p in spec.points:
        product(dict(p))
    for values in out:
        for k, v in values.items():
            _number_ok(k, v)
    if not out:
        raise SweepSpecError("the sweep has no cells")
    return out


def cell_label(values: dict[str, Any]) -> str:
    return ",".join(f"{k}={fmt_value(v)}" for k, v in values.items())
