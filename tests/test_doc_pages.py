"""The guides as a newcomer meets them: a README that fits on two screens, every page reachable
from the index, headings by topic, and one numbers page (docs/numbers.md) that every quoted
figure comes from: the page is what benchmarks/numbers_page.py computes from the committed
records now, and a figure a page links to it (``[1.16×](numbers.md#key)``) is the figure there.

The test suite's own files follow two rules checked here: no test edits the import path (the
shared helpers in tests/helpers import a script by its file and give a child process its
PYTHONPATH), and a test file is named by what it proves, not by the review that asked for it.

These read the repository's files only (no build of the engine; numpy for the script)."""

from __future__ import annotations

import re
import runpy
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
NUMBERS = DOCS / "numbers.md"
# A figure quoted from the numbers page: [figure](numbers.md#key), from any folder depth.
QUOTE = re.compile(r"\[([^\]]+)\]\((?:\.\./)*(?:docs/)?numbers\.md#([a-z0-9-]+)\)")
# Pages a tool writes whole (evaluation and sweep reports): they quote nothing.
GENERATED = {"results/cartpole/report.md", "results/grn/report.md", "results/reactor_separator/report.md",
             "sweeps/eps_alpha/report.md", "sweeps/eps_alpha/tables.md", "numbers.md"}


def _pages() -> dict[str, str]:
    pages = {"README.md": (ROOT / "README.md").read_text()}
    for p in sorted(DOCS.rglob("*.md")):
        rel = p.relative_to(DOCS).as_posix()
        if rel not in GENERATED:
            pages[rel] = p.read_text()
    return pages


def _figures(text: str) -> dict[str, str]:
    """key -> value of every row of a numbers page."""
    out = {}
    for line in text.splitlines():
        m = re.match(r'\| <span id="([a-z0-9-]+)"></span>', line)
        if m:
            out[m.group(1)] = line.split(" | ")[1]
    return out


def test_the_numbers_page_is_what_the_script_writes_from_the_records():
    script = runpy.run_path(str(ROOT / "benchmarks" / "numbers_page.py"))
    assert NUMBERS.read_text() == script["render"](), \
        "docs/numbers.md is not what the records give now: run python benchmarks/numbers_page.py"


def _sections(text: str) -> set[str]:
    """The anchors of a page's headings (Python-Markdown's slugs): a link to a section of the
    numbers page is not a quoted figure."""
    return {re.sub(r"[-\s]+", "-", re.sub(r"[^\w\s-]", "", h).strip().lower())
            for h in re.findall(r"^#+ (.+)$", text, re.MULTILINE)}


def test_a_quoted_figure_is_the_figure_on_the_numbers_page():
    text = NUMBERS.read_text()
    figures, sections = _figures(text), _sections(text)
    quotes = [(page, text, key) for page, body in _pages().items() for text, key in QUOTE.findall(body)
              if key not in sections]
    assert len(quotes) >= 20 and len({p for p, _, _ in quotes}) >= 6  # the pages do quote it
    wrong = [f"{page}: [{text}] -> #{key}: " + (f"the numbers page says {figures[key]!r}" if key in figures
                                                   else "no such figure")
             for page, text, key in quotes if figures.get(key) != text]
    assert not wrong, "figures that differ from docs/numbers.md:\n" + "\n".join(wrong)


def test_no_page_copies_a_figure_of_the_numbers_page_without_quoting_it():
    figures = _figures(NUMBERS.read_text())
    copies = []
    for page, body in _pages().items():
        bare = QUOTE.sub("", body)
        copies += [f"{page}: {value!r} (#{key})" for key, value in figures.items()
                   if re.search(rf"(?<![\w.])(?<!min ){re.escape(value)}(?!\w)", bare)]
    assert not copies, "link these to docs/numbers.md instead of copying them:\n" + "\n".join(copies)


def test_the_readme_fits_on_two_screens():
    assert len((ROOT / "README.md").read_text().splitlines()) < 120


def _links(page: Path) -> set[Path]:
    out = set()
    for target in re.findall(r"\]\(([^)#\s]+\.md)(?:#[^)]*)?\)", page.read_text()):
        if "://" not in target:
            out.add((page.parent / target).resolve())
    return out


def test_every_page_is_reachable_from_the_index_and_in_the_site_nav():
    root = DOCS.resolve()
    seen: set[Path] = set()
    todo = [root / "index.md"]
    while todo:
        p = todo.pop()
        if p in seen or not p.is_file() or root not in p.parents:
            continue
        seen.add(p)
        todo += sorted(_links(p) - seen)
    pages = sorted(p.relative_to(root).as_posix() for p in root.rglob("*.md"))
    assert [p for p in pages if root / p not in seen] == [], "pages the index does not reach"
    nav = set(re.findall(r"([\w/.-]+\.md)\s*$", (ROOT / "mkdocs.yml").read_text(), re.MULTILINE))
    assert [p for p in pages if p not in nav] == [], "pages missing from the nav of mkdocs.yml"


@pytest.mark.parametrize("page", ["README.md", "CHANGELOG.md"])
def test_readme_and_changelog_links_resolve(page):
    dead = [t for t in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", (ROOT / page).read_text())
            if "://" not in t and not (ROOT / t).exists()]
    assert not dead, f"{page} links to files that do not exist: {dead}"


def test_headings_name_topics_not_issues():
    bad = [f"{page}: {line}" for page, body in _pages().items() for line in body.splitlines()
           if line.startswith("#") and (re.search(r"\bissue\s+\d+", line, re.IGNORECASE) or "{'" in line)]
    assert not bad, "headings that name an issue or print a Python value:\n" + "\n".join(bad)


TEST_DIRS = [ROOT / "tests", ROOT / "training" / "tests"]
# an edit of the import path: a call of its insert, append, extend or remove, or an assignment
SYS_PATH_EDIT = re.compile(r"\bsys\.path\s*(\.\s*(insert|append|extend|remove)\b|\[[^\]]*\]\s*=(?!=)|\+?=(?!=))")


def test_no_test_edits_sys_path():
    """pytest puts tests/ on the path for the test files; a script of benchmarks/ or examples/
    is loaded by helpers.load_script, a child process gets helpers.child_env()."""
    bad = [f"{p.relative_to(ROOT)}:{i}: {line.strip()}" for d in TEST_DIRS for p in sorted(d.rglob("*.py"))
           for i, line in enumerate(p.read_text().splitlines(), 1) if SYS_PATH_EDIT.search(line)]
    assert not bad, "sys.path edited in the tests (use tests/helpers):\n" + "\n".join(bad)


def test_test_files_are_named_by_behaviour():
    rounds = re.compile(r"newcomer|hardening|remaining|issue_?\d|round_?\d|review|misc|fixes")
    bad = [p.name for d in TEST_DIRS for p in sorted(d.glob("test_*.py")) if rounds.search(p.stem)]
    assert not bad, f"test files named after a review round or an issue, not a behaviour: {bad}"
