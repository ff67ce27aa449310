"""Issue 20, a newcomer's first hour: the Python API as careful as the command line (paths
as str or Path, no silent overwrite, plain warnings, the parameter count named), reports
that explain themselves, and command-line usage errors on one line."""

from __future__ import annotations

import subprocess
import sys
import warnings

import mako_rs as mk
import numpy as np
import pytest
from mako_rs.evaluation import OutOfTrainingRangeWarning
from mako_rs.exceptions import ConfigError, MakoError
from mako_rs.report import write_results


@pytest.fixture(scope="module")
def small_ev():
    """A quick shipped evaluation: grn, one method, one setting, one short episode."""
    return mk.run_episodes("grn", settings=[(3.0, 4.0)], methods=("mako_frozen",), episodes=1, steps=5,
                           progress=False)


def cli(args, cwd=None):
    return subprocess.run([sys.executable, "-m", "mako_rs", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=300, check=False)


# ------------------------------------------------------------------ 1. the Python API


def test_write_results_takes_a_str_and_refuses_to_overwrite_without_force(small_ev, tmp_path):
    out = str(tmp_path / "results" / "x")
    report = write_results(small_ev, out, plots=False)
    assert report.is_file() and report.parent == tmp_path / "results" / "x"
    before = report.read_text()
    with pytest.raises(MakoError, match=r"already holds results.*force=True") as e:
        write_results(small_ev, out, plots=False)
    assert "\n" not in str(e.value)
    report.write_text("edited")
    assert write_results(small_ev, tmp_path / "results" / "x", plots=False, force=True).read_text() == before


def test_figures_take_a_str_folder(small_ev, tmp_path):
    pytest.importorskip("matplotlib")
    from mako_rs import plotting
    from mako_rs.evaluation import summarize

    figs = plotting.all_figures(small_ev, summarize(small_ev), str(tmp_path))
    assert figs and all((tmp_path / f).stat().st_size > 0 for _, f in figs)


def test_a_setting_with_too_few_parameters_names_the_count():
    with pytest.raises(ConfigError, match=r"grn setting needs 2 parameter\(s\) \(K, b1\), got 1"):
        mk.run_episodes("grn", settings=[(3.0,)], methods=("mako_frozen",), episodes=1, steps=5, progress=False)
    # a user's System without param_names: the count comes from its training range
    spec = mk.SystemSpec("toy", 1, 1, [-1.0], [1.0], [0.0], [1.0], [0.1])
    toy = mk.System(spec, lambda x, u, th, rng: 0.9 * x + 0.1 * u, lambda th, rng: np.ones(1),
                    train_low=[0.5, 0.5], train_high=[1.5, 1.5])
    with pytest.raises(ConfigError, match=r"toy setting needs 2 parameter\(s\) \(the length of its training "
                                          r"range\), got 1: \[1\]"):
        mk.run_episodes(toy, settings=[(1.0,)], methods=(), policies={"zero": lambda th: Zero()}, episodes=1,
                        steps=5, progress=False)


class Zero:
    def step(self, x):
        return np.zeros(1)


def test_the_out_of_range_warning_uses_plain_numbers():
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        mk.run_episodes("grn", settings=[(np.float64(10.0), 0.01)], methods=("mako_frozen",), episodes=1, steps=5,
                        progress=False)
    msgs = [str(x.message) for x in w if issubclass(x.category, OutOfTrainingRangeWarning)]
    assert msgs == ["grn setting K=10, b1=0.01 lies outside the training range K in [2, 8], b1 in [3, 7]"]


def test_the_cli_prints_a_warning_as_one_plain_line(tmp_path):
    r = cli(["eval", "grn", "--settings", "10,0.01", "--methods", "mako_frozen", "--episodes", "1", "--steps", "5",
             "--no-plots", "--no-progress", "--out", str(tmp_path / "o")])
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if "training range" in ln]
    want = "mako: warning: grn setting K=10, b1=0.01 lies outside the training range K in [2, 8], b1 in [3, 7]"
    assert lines == [want], r.stderr
    assert "np.float64" not in r.stderr and "validate(" not in r.stderr


# ------------------------------------------------------------------ 3. the command line


@pytest.mark.parametrize("args", [["eval", "grn", "--episode", "1"], ["tune", "m.safetensors", "--epis", "1"],
                                  ["sweep", "s.toml", "--work", "2"], ["dataset", "grn", "--out", "x.npz", "--ou", "y"]])
def test_abbreviated_options_are_refused(args, tmp_path):
    """Each would otherwise be taken as --episodes, --episodes, --workers, --out."""
    for f in ("m.safetensors", "s.toml"):
        (tmp_path / f).write_text("")
    r = cli(args, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    assert f"mako {args[0]}: error: unrecognized arguments: {' '.join(args[-2:])}" in r.stderr, r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.safetensors", "s.toml"]  # nothing ran


@pytest.mark.parametrize("args", [["eval", "grn", "--settings", "abc"], ["eval", "grn", "--episodes", "0"],
                                  ["nosuch"], [], ["simulate", "grn", "--steps", "x"]])
def test_a_usage_error_is_one_line_and_a_pointer_to_help(args, tmp_path):
    r = cli(args, cwd=tmp_path)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 2 and ": error: " in lines[0] and "usage:" not in r.stderr, r.stderr
    prog = "mako" if len(args) < 2 else f"mako {args[0]}"
    assert lines[1] == f"(see '{prog} --help')"
