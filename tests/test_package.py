"""The package as the README first meets it: `mako demo` runs, and after a plain `import
mako_rs as mk` the submodules the README names are attributes (mk.report, mk.evaluation)."""

from __future__ import annotations

import subprocess
import sys

import pytest

pytestmark = pytest.mark.slow  # a `mako demo` and a fresh interpreter (make test-fast leaves them out)


def test_mako_demo_runs(tmp_path):
    """The README's first command runs `mako demo` (the main job on the shipped models)."""
    r = subprocess.run([sys.executable, "-m", "mako_rs", "demo", "--episodes", "1", "--steps", "5", "--out",
                        str(tmp_path / "demo"), "--no-plots", "--no-progress"], capture_output=True, text=True,
                       timeout=300, check=False)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "demo" / "report.md").is_file()


def test_submodules_are_attributes_of_the_package():
    # the README's mako_rs.report.write_results / mako_rs.evaluation.summarize after a plain
    # `import mako_rs as mk` (a fresh interpreter: nothing imported them before)
    import subprocess
    import sys

    code = ("import mako_rs as mk, sys; assert 'mako_rs.report' not in sys.modules; "
            "print(mk.report.write_results.__name__, mk.evaluation.summarize.__name__)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["write_results", "summarize"]
    with pytest.raises(AttributeError, match="no attribute 'reprot'"):
        import mako_rs as mk

        mk.reprot  # noqa: B018
