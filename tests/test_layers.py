"""Issue 29: the layers of the Python package (docs/architecture.md) as a contract.

Every module of python/mako_rs is parsed (``ast``, nothing imported); every import of a
mako_rs module, at module level or inside a function, is an edge of the import graph. The
graph has no cycle, and every edge goes to the same or a lower layer of LAYERS (the order of
docs/architecture.md). A new module needs a row here; a module that is gone, its row removed.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "python" / "mako_rs"

# Lowest first; a name covers a module, or a package and every module below it.
LAYERS: list[tuple[str, tuple[str, ...]]] = [
    ("core and exceptions", ("mako_rs._core", "mako_rs.exceptions")),
    ("generic helpers", ("mako_rs._arrays", "mako_rs._atomic", "mako_rs._progress", "mako_rs._reference",
                         "mako_rs._threads", "mako_rs._worker")),
    ("system spec", ("mako_rs._system",)),
    ("plants", ("mako_rs._plant", "mako_rs.envs")),
    ("model", ("mako_rs._model", "mako_rs._diagnose")),
    ("controller", ("mako_rs._control",)),
    ("closed loop", ("mako_rs._loop",)),
    ("data", ("mako_rs._dataset", "mako_rs._collect", "mako_rs._replay", "mako_rs.lifted")),
    ("evaluation", ("mako_rs.evaluation",)),
    ("tuning and report", ("mako_rs._choice", "mako_rs.tuning", "mako_rs.plotting", "mako_rs.report")),
    ("sweep and baselines", ("mako_rs.sweep", "mako_rs.baselines")),
    ("CLI and the package's face", ("mako_rs.cli", "mako_rs._cli_args", "mako_rs.__main__", "mako_rs")),
]


def module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def layer_of(name: str) -> int:
    """The layer of a module: its own row, else the row of the nearest package above it."""
    best, best_len = -1, -1
    for i, (_, names) in enumerate(LAYERS):
        for n in names:
            if (name == n or name.startswith(n + ".")) and len(n) > best_len:
                best, best_len = i, len(n)
    if best < 0:
        raise KeyError(name)
    return best


def imports(name: str, path: Path, known: set[str]) -> list[tuple[str, int, bool]]:
    """(imported mako_rs module, line, inside a function) of every import in the file."""
    tree = ast.parse(path.read_text(), filename=str(path))
    is_pkg = path.name == "__init__.py"
    func_lines: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            func_lines.update(range(node.lineno, (node.end_lineno or node.lineno) + 1))

    def resolve(mod: str) -> str | None:
        """The known module a dotted name is or lies in (``mako_rs.x.obj`` -> ``mako_rs.x``)."""
        while mod and mod not in known:
            mod = mod.rpartition(".")[0]
        return mod or None

    out = []
    for node in ast.walk(tree):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names if a.name.split(".")[0] == "mako_rs"]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from the module's package
                pkg = name if is_pkg else name.rpartition(".")[0]
                for _ in range(node.level - 1):
                    pkg = pkg.rpartition(".")[0]
                base = f"{pkg}.{base}" if base else pkg
            if base.split(".")[0] == "mako_rs":
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
        for t in targets:
            r = resolve(t)
            if r is not None and r != name:
                out.append((r, node.lineno, node.lineno in func_lines))
    return out


def graph() -> dict[str, list[tuple[str, int, bool]]]:
    mods = modules()
    known = set(mods) | {"mako_rs._core"}
    return {name: imports(name, path, known) for name, path in mods.items()}


def test_every_module_has_a_layer_and_every_row_a_module() -> None:
    mods = set(modules()) | {"mako_rs._core"}
    missing = sorted(m for m in mods if not any(m == n or m.startswith(n + ".") for _, ns in LAYERS for n in ns))
    assert not missing, f"modules without a layer in LAYERS (and docs/architecture.md): {missing}"
    stale = sorted(n for _, ns in LAYERS for n in ns if n not in mods)
    assert not stale, f"rows of LAYERS naming no module: {stale}"


def test_imports_go_to_the_same_or_a_lower_layer() -> None:
    bad = []
    for name, edges in graph().items():
        for target, line, in_func in edges:
            if layer_of(target) > layer_of(name):
                where = "in a function" if in_func else "at module level"
                bad.append(f"{name} (layer {LAYERS[layer_of(name)][0]!r}) imports {target} "
                           f"(layer {LAYERS[layer_of(target)][0]!r}) on line {line}, {where}")
    assert not bad, "imports pointing up the layers (docs/architecture.md):\n" + "\n".join(bad)


def test_the_import_graph_has_no_cycle() -> None:
    g = {m: sorted({t for t, _, _ in edges}) for m, edges in graph().items()}
    state: dict[str, int] = {}  # 1: on the stack, 2: done
    stack: list[str] = []
    cycles: list[list[str]] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for t in g.get(m, []):
            if state.get(t) == 1:
                cycles.append(stack[stack.index(t):] + [t])
            elif t not in state:
                visit(t)
        stack.pop()
        state[m] = 2

    for m in sorted(g):
        if m not in state:
            visit(m)
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


@pytest.mark.parametrize("name", ["mako_rs._plant", "mako_rs.evaluation.harness", "mako_rs.cli"])
def test_the_check_sees_the_imports(name: str) -> None:
    """The parser finds real edges (a check that found none would pass anything)."""
    edges = dict(graph())[name]
    assert edges and all(t.startswith("mako_rs") for t, _, _ in edges)
