"""The API reference (mkdocs.yml, docs/reference): every public name of ``mako_rs`` has a
docstring with an example, the example runs, and a reference page renders the name.

The docstrings are read as the reference reads them: statically by griffe (mkdocstrings'
Python handler), from python/mako_rs and python/mako_rs/_core.pyi, so that data such as
``SYSTEMS`` and ``__version__`` (whose runtime ``__doc__`` is their type's) count too.
"""

from __future__ import annotations

import logging
import re
import types
import warnings
from pathlib import Path
from typing import Any

import mako_rs as mk
import pytest

try:  # the doc tools are part of the test tools (make setup installs requirements-docs.txt)
    import griffe
except ImportError as e:  # pragma: no cover - a failure, not a skip: the reference is tested
    raise ImportError("tests/test_docs.py needs the doc tools: pip install -r requirements-docs.txt") from e

ROOT = Path(__file__).resolve().parents[1]
SOURCE = ROOT / "python"
REFERENCE = ROOT / "docs" / "reference"
FENCE = re.compile(r"^```(?:python|py)?[ \t]*\n(.*?)^```[ \t]*$", re.DOTALL | re.MULTILINE)


def load_package(name: str, search_path: Path) -> Any:
    return griffe.load(name, search_paths=[str(search_path)], docstring_parser="google",
                       allow_inspection=False, resolve_aliases=True)


@pytest.fixture(scope="module")
def package() -> Any:
    if not (SOURCE / "mako_rs" / "__init__.py").is_file():
        pytest.fail(f"the package source is not at {SOURCE}")
    return load_package("mako_rs", SOURCE)


def griffe_object(package: Any, name: str) -> Any:
    """The documented object behind ``mako_rs.<name>``: where the runtime object is defined
    (``mako_rs.sweep`` is the function, which shadows its package), else the export."""
    obj = getattr(mk, name)
    if isinstance(obj, types.ModuleType):
        path = obj.__name__
    elif getattr(obj, "__module__", "").startswith("mako_rs") and hasattr(obj, "__qualname__"):
        path = f"{obj.__module__}.{obj.__qualname__}"
    else:
        path = f"mako_rs.{name}"
    found = package.modules_collection[path]
    return found.final_target if found.is_alias else found


def examples_of(obj: Any) -> list[str]:
    """The code of the ``Example:`` sections of ``obj``'s docstring (fenced blocks or
    ``>>>`` lines), parsed as the reference parses them; a format warning fails."""
    if obj.docstring is None:
        return []
    logger = logging.getLogger("griffe")
    records: list[logging.LogRecord] = []
    handler = logging.Handler()
    handler.emit = records.append  # type: ignore[method-assign]
    logger.addHandler(handler)
    try:
        sections = obj.docstring.parse("google")
    finally:
        logger.removeHandler(handler)
    bad = [r.getMessage() for r in records if r.levelno >= logging.WARNING]
    assert not bad, f"{obj.path}: docstring format warnings (mkdocs --strict fails on them): {bad}"
    code: list[str] = []
    for section in sections:
        if section.kind.value != "examples":
            continue
        for kind, text in section.value:
            if kind.value == "examples":  # a >>> block
                code.append("\n".join(line[4:] for line in text.splitlines() if line.startswith((">>> ", "... "))))
            else:
                code.extend(FENCE.findall(text))
    return [c for c in code if c.strip()]


PUBLIC = sorted(mk.__all__)


@pytest.mark.parametrize("name", PUBLIC)
def test_public_name_has_docstring_with_example(package: Any, name: str) -> None:
    obj = griffe_object(package, name)
    assert obj.docstring is not None and obj.docstring.value.strip(), f"mako_rs.{name} has no docstring"
    code = examples_of(obj)
    assert code, f"mako_rs.{name} ({obj.path}): the docstring has no Example: section with code"
    for i, block in enumerate(code):
        compile(block, f"<example {i} of mako_rs.{name}>", "exec")


@pytest.mark.parametrize("name", PUBLIC)
def test_example_runs(package: Any, name: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every example runs as written, in an empty folder (the files it writes land there)."""
    monkeypatch.chdir(tmp_path)
    for i, block in enumerate(examples_of(griffe_object(package, name))):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # an example may warn (e.g. a short episode)
            exec(compile(block, f"<example {i} of mako_rs.{name}>", "exec"), {"__name__": "__example__"})  # noqa: S102 - the docs run as written


def test_every_public_name_is_on_a_reference_page(package: Any) -> None:
    text = "\n".join(p.read_text() for p in REFERENCE.glob("*.md"))
    rendered = set(re.findall(r"^::: ([\w.]+)", text, re.MULTILINE))
    missing = [n for n in PUBLIC if f"mako_rs.{n}" not in rendered and griffe_object(package, n).path not in rendered]
    assert not missing, f"public names on no page of docs/reference: {missing}"
    for ident in rendered:  # and every page renders something that exists
        try:
            package[ident.removeprefix("mako_rs.")] if ident != "mako_rs" else package
        except KeyError:
            pytest.fail(f"docs/reference renders {ident}, which does not exist")


def test_check_rejects_a_docstring_without_example(tmp_path: Path) -> None:
    """The checks above can fail: a module whose function has a docstring but no example,
    and one whose example is not Python."""
    pkg = tmp_path / "docless"
    pkg.mkdir()
    (pkg / "__init__.py").write_text(
        'def plain():\n    """Does a thing."""\n\n\n'
        'def broken():\n    """Does a thing.\n\n    Examples:\n        ```python\n        x = (\n        ```\n    """\n\n\n'
        'def good():\n    """Does a thing.\n\n    Examples:\n        ```python\n        x = 1\n        ```\n    """\n')
    mod = load_package("docless", tmp_path)
    assert examples_of(mod["plain"]) == []
    assert examples_of(mod["good"]) == ["x = 1\n"]
    with pytest.raises(SyntaxError):
        compile(examples_of(mod["broken"])[0], "<broken>", "exec")
