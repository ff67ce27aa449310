"""Loading a user's object by reference: ``"module:object"`` or ``"path/to/file.py:object"``
(:func:`load_reference`), the one loader of every place that takes one (a plant or System, a
policy factory). Knows nothing of plants: the layer of the generic helpers
(docs/architecture.md)."""

from __future__ import annotations

import difflib
import importlib
import importlib.util
import os
import sys
import traceback
from pathlib import Path
from typing import Any

from mako_rs.exceptions import ConfigError


def split_reference(ref: str) -> tuple[str, str]:
    """``(where, object)`` of a reference: ``"path/to/file.py:object"`` and
    ``"package.module:object"`` split at the last colon; ``"file.py"`` and
    ``"package.module"`` alone have no object (``""``). A Windows drive (``C:\\...``) is not
    a separator."""
    i = ref.rfind(":")
    if i < 0 or (i == 1 and ref[0].isalpha() and ref[2:3] in ("\\", "/")):
        return ref, ""
    return ref[:i], ref[i + 1:]


def load_reference(ref: str, what: str, defaults: tuple[str, ...] = ()) -> Any:
    """The object a reference names, for every place that takes one (a plant or System in
    ``mako eval --plant``, ``mako tune --plant``, a sweep's ``system``, ``run_episodes``,
    ``EvalConfig.system``; a policy factory in ``EvalConfig.policies``):

    - ``"path/to/file.py:object"``: the file is run as a module (once per path; its folder
      goes on ``sys.path`` for its own helper modules), ``object`` taken from it;
    - ``"package.module:object"``: the module imported from ``sys.path``;
    - ``"path/to/file.py"`` or ``"package.module"`` alone: the first of ``defaults`` the
      module has (a plant's: ``SYSTEM``), else the module itself.

    Every failure is one ConfigError naming ``what`` and the reference: no such file or
    module, no such object, or an error raised while importing the user's module (its
    type, message and line; the original exception is its ``__cause__``)."""
    if not isinstance(ref, str) or not ref.strip():
        raise ConfigError(f"{what} reference must be 'module:object' or 'file.py:object', got {ref!r}")
    where, attr = split_reference(ref)
    label = f"{what} {ref!r}"
    if not where or ref.endswith(":") or (attr and not attr.isidentifier()):
        raise ConfigError(f"{label}: expected 'package.module:object', 'path/to/file.py:object' or the module alone")
    mod = _import_module(where, label)
    if not attr:
        return next((getattr(mod, d) for d in defaults if getattr(mod, d, None) is not None), mod)
    if not hasattr(mod, attr):
        names = [n for n in dir(mod) if not n.startswith("_")]
        near = difflib.get_close_matches(attr, names, n=3)
        hint = f" (did you mean {', '.join(near)}?)" if near else ""
        raise ConfigError(f"{label}: {where} has no attribute {attr!r}{hint}")
    return getattr(mod, attr)


def _import_module(where: str, label: str) -> Any:
    """The module of :func:`load_reference`: a ``.py`` file or an importable module."""
    if where.endswith(".py"):
        path = Path(where)
        if not path.is_file():
            raise ConfigError(f"{label}: no such file {where}")
        mod_name = f"_mako_plant_{path.stem}_{abs(hash(str(path.resolve())))}"
        mod = sys.modules.get(mod_name)
        if mod is not None:
            return mod
        folder = str(path.resolve().parent)
        if folder not in sys.path:
            sys.path.insert(0, folder)  # the plant's own helper modules
        spec = importlib.util.spec_from_file_location(mod_name, path)
        if spec is None or spec.loader is None:
            raise ConfigError(f"{label}: cannot load {where} as a Python module")
        mod = importlib.util.module_from_spec(spec)
        sys.modules[mod_name] = mod
        try:
            spec.loader.exec_module(mod)
        except Exception as e:
            del sys.modules[mod_name]  # a failed import leaves no half-run module behind
            raise ConfigError(f"{label}: importing {where} failed: {_where_raised(e)}") from e
        return mod
    try:
        return importlib.import_module(where)
    except ModuleNotFoundError as e:
        if e.name is not None and (where == e.name or where.startswith(e.name + ".")):
            raise ConfigError(f"{label}: no module named {e.name!r} on sys.path (give 'package.module:object' "
                              "importable from here, or 'path/to/file.py:object')") from None
        raise ConfigError(f"{label}: importing {where} failed: {_where_raised(e)}") from e
    except Exception as e:  # raised by the user's module (or a relative/empty name)
        raise ConfigError(f"{label}: importing {where} failed: {_where_raised(e)}") from e


def _where_raised(e: BaseException) -> str:
    """``Type: message (file, line N)``: the exception and the innermost line of user code
    (not the import machinery) that raised it, on one line."""
    text = " ".join(str(e).split()) or "(no message)"
    if isinstance(e, SyntaxError) and e.filename:
        fname, line = e.filename, e.lineno
        text = " ".join((e.msg or "").split())
    else:
        frames = [f for f in traceback.extract_tb(e.__traceback__) if not f.filename.startswith("<")]
        fname, line = (frames[-1].filename, frames[-1].lineno) if frames else (None, None)
    place = ""
    if fname:
        try:
            rel = os.path.relpath(fname)
        except ValueError:  # another drive
            rel = fname
        place = f" ({fname if rel.startswith('..') else rel}, line {line})"
    return f"{type(e).__name__}: {text}{place}"
