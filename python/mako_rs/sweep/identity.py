"""What a sweep cell is: its evaluation config (resolved from the spec and the swept
values), its identity, and the checks a cell passes before any work.

A cell's identity is the SHA-256 of its resolved evaluation config with every model file
replaced by the SHA-256 of its bytes, plus the engine that computes it: the extension's
version, the SHA-256 of the loaded extension file and the matvec kernel path (AVX2/FMA or
portable: they round differently). The same cell on any machine, from any path, with the
same engine has the same id; a changed model file or a rebuilt engine is a new cell, so a
rerun after an engine change never serves results the old engine computed. Episodes depend
only on that config and engine (seeds are derived in Rust from the evaluation seed), so
where a cell runs does not change them.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import json
import os
import warnings
from dataclasses import dataclass, field
from typing import Any

from mako_rs import _core
from mako_rs._control import Controller
from mako_rs._model import pretrained_path
from mako_rs._plant import resolve_system, split_reference
from mako_rs.evaluation import (
    DEFAULT_METHODS,
    METHODS,
    OutOfTrainingRangeWarning,
    config_from_dict,
    validate,
)
from mako_rs.exceptions import MakoError, MakoIOError
from mako_rs.sweep.spec import (
    DEFAULT_MODELS,
    SweepSpec,
    SweepSpecError,
    cell_label,
    controller_keys,
)


@dataclass(frozen=True)
class Cell:
    id: str
    name: str
    values: dict[str, Any]  # the swept values
    config: dict[str, Any]  # EvalConfig fields (plain data; threads left to the backend)
    model_sha: dict[str, str] = field(default_factory=dict)  # path -> SHA-256 of its bytes
    engine: dict[str, str] = field(default_factory=dict)  # engine_fingerprint() the id was made with

    @property
    def label(self) -> str:
        return cell_label(self.values)

    def model_paths(self) -> list[str]:
        out = []
        for given in self.config["models"].values():
            out += [given] if isinstance(given, str) else list(given)
        return out


def sha256_file(path: str | os.PathLike[str]) -> str:
    """SHA-256 of a file's bytes; MakoIOError naming the file when it cannot be read."""
    h = hashlib.sha256()
    try:
        with open(path, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
    except OSError as e:
        raise MakoIOError(f"{path}: cannot read ({e.strerror or e})") from None
    return h.hexdigest()


@functools.cache
def engine_fingerprint() -> dict[str, str]:
    """What computes a cell's episodes, as part of its id: the extension's version, the
    SHA-256 of the extension file this process loaded (computed once) and the kernel path
    the core chose (``_core.kernel_path()``; ``MAKO_NO_SIMD=1`` selects the portable one)."""
    return {"version": _core.__version__, "build": sha256_file(_core.__file__), "kernel": _core.kernel_path()}


def plant_fingerprint(ref: str) -> str:
    """The SHA-256 of the source file a plant reference ("module:object", "file.py:object")
    loads, so that a changed plant does not serve stale cells."""
    where = split_reference(ref)[0]
    if where.endswith(".py"):
        return sha256_file(where)
    spec = importlib.util.find_spec(where)
    origin = spec.origin if spec is not None else None
    return sha256_file(origin) if origin and origin.endswith(".py") else where


def _model_path(spec: SweepSpec, kind: str, system: str, values: dict[str, Any]) -> str | list[str]:
    if f"models.{kind}" in values:
        return values[f"models.{kind}"]
    if kind in spec.eval.get("models", {}):
        return spec.eval["models"][kind]
    seed = values.get("train_seed", 0)
    sys_ = resolve_system(system)
    if kind not in spec.models and (seed == 0 or "train_seed" not in values) and sys_.shipped:
        return str(pretrained_path(system, kind))  # seed 0 is the shipped model
    return spec.models.get(kind, DEFAULT_MODELS).format(system=sys_.name, kind=kind, train_seed=seed)


def resolve(spec: SweepSpec, values: dict[str, Any]) -> dict[str, Any]:
    """The EvalConfig fields (plain data) of the cell with these swept values."""
    ev = dict(spec.eval)
    system = values.get("system", ev.get("system"))
    if system is None:
        raise SweepSpecError("no system: give [eval] system = \"...\" or sweep `system` in [grid]")
    controller = dict(ev.get("controller", {}))
    cfg: dict[str, Any] = {k: v for k, v in ev.items() if k not in ("controller", "models")}
    for k, v in values.items():
        if k in controller_keys():
            controller[k] = v
        elif k == "method":
            cfg["methods"] = [v]
        elif k == "setting":
            cfg["settings"] = [v]
        elif k not in ("system", "train_seed") and not k.startswith("models."):
            cfg[k] = v
    cfg["system"] = system
    methods = cfg.get("methods") or list(DEFAULT_METHODS)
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
    engine = dict(engine_fingerprint())
    ident = {**cfg, "models": {k: [model_sha[p] for p in ([g] if isinstance(g, str) else g)]
                               for k, g in cfg["models"].items()}, "engine": engine}
    system = resolve_system(cfg["system"])
    if not system.shipped:  # a user's plant: its code is part of what computes the cell
        ident["plant"] = plant_fingerprint(cfg["system"])
    cid = hashlib.sha256(json.dumps(ident, sort_keys=True, default=str).encode()).hexdigest()
    name = f"{system.name}-{'+'.join(cfg['methods'])}-{cid[:12]}"
    return Cell(id=cid, name=name, values=dict(values), config=cfg, model_sha=model_sha, engine=engine)


def check(cells: list[Cell], models: Any) -> None:
    """Every cell's EvalConfig and controller options, before any work: an unknown or bad
    value is a SweepSpecError naming the cell. ``models(path)`` gives the loaded model."""
    tried: set[str] = set()
    reported: set[str] = set()
    for c in cells:
        try:
            cfg = config_from_dict(c.config)  # every field's type and range (EvalConfig)
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                validate(cfg)
            for w in caught:  # out-of-range settings: reported here once each, cells run quiet
                if issubclass(w.category, OutOfTrainingRangeWarning) and str(w.message) not in reported:
                    reported.add(str(w.message))
                    warnings.warn(str(w.message), OutOfTrainingRangeWarning, stacklevel=3)
            for method in cfg.methods:
                kind, law = METHODS[method]
                opts = {**cfg.controller, **cfg.method_options.get(method, {})}
                given = cfg.models[kind]
                path = given if isinstance(given, str) else given[0]
                key = json.dumps([path, law, opts], sort_keys=True, default=str)
                if key not in tried:
                    tried.add(key)
                    model = models(path)
                    system = cfg.resolved_system()
                    if model.system != system.name or model.kind != kind:
                        raise SweepSpecError(f"{path} is a {model.system} {model.kind} model, "
                                             f"given as {system.name} {kind}")
                    Controller(model, system.shipped or system.spec, law, **opts)
        except SweepSpecError as e:
            raise SweepSpecError(f"cell {c.label or c.name}: {e}") from None
        except MakoIOError:
            raise  # a model file that cannot be read: an I/O problem, not a bad spec
        except (MakoError, TypeError, ValueError) as e:
            raise SweepSpecError(f"cell {c.label or c.name}: {e}") from None
