"""Helpers shared by the test files, without touching ``sys.path``.

pytest puts ``tests/`` on ``sys.path`` for the test files (its default ``prepend`` import
mode), which is how they import ``model_factory``, ``test_runner`` and this package. A child
process gets the same through ``child_env()``; a script of ``benchmarks/`` or ``examples/`` is
imported by its file with ``load_script()``."""

from __future__ import annotations

import importlib.util
import os
import sys
from importlib.abc import MetaPathFinder
from importlib.machinery import ModuleSpec, PathFinder
from pathlib import Path
from types import ModuleType

TESTS = Path(__file__).resolve().parents[1]
ROOT = TESTS.parent


def child_env(**extra: str) -> dict[str, str]:
    """``os.environ`` for a child process that imports the test modules (a plant file's
    ``from test_runner import TOY``): ``tests/`` ahead on its PYTHONPATH, plus ``extra``."""
    path = os.pathsep.join(p for p in (str(TESTS), os.environ.get("PYTHONPATH", "")) if p)
    return {**os.environ, "PYTHONPATH": path, **extra}


class _Siblings(MetaPathFinder):
    """Finds a top-level module that no other finder has in one folder (a script's
    ``from common import ...``)."""

    def __init__(self, folder: Path) -> None:
        self.folder = str(folder)

    def find_spec(self, name: str, path=None, target=None) -> ModuleSpec | None:
        if path is not None or "." in name:
            return None
        return PathFinder.find_spec(name, [self.folder])


def load_script(path: str | Path) -> ModuleType:
    """The module of the script at ``path`` (relative to the repository root, e.g.
    ``"benchmarks/soak.py"``), imported under its file's stem; the sibling modules it imports
    are found in its folder while it loads. Both stay in ``sys.modules``."""
    path = (ROOT / path).resolve()
    spec = importlib.util.spec_from_file_location(path.stem, path)
    assert spec is not None and spec.loader is not None, path
    module = importlib.util.module_from_spec(spec)
    finder = _Siblings(path.parent)
    sys.meta_path.append(finder)  # after every other finder: an installed module wins
    sys.modules[path.stem] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[path.stem]
        raise
    finally:
        sys.meta_path.remove(finder)
    return module
