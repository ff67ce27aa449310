"""Reports that explain themselves: results written to a folder given as str or Path, never
over earlier results without force; means over the episodes that ended finite, with no numpy
warning on the terminal; the spec's state, input and parameter names in the report and the
figures; the nominal row labelled and every column defined in a legend; sweep tables over
the episodes that ended finite."""

from __future__ import annotations

import re
import warnings

import mako_rs as mk
import numpy as np
import pytest
from mako_rs.exceptions import MakoError
from mako_rs.report import write_results
from test_warnings import tank_ev


@pytest.fixture(scope="module")
def small_ev():
    """A quick shipped evaluation: grn, one method, one setting, one short episode."""
    return mk.run_episodes("grn", settings=[(3.0, 4.0)], methods=("mako_frozen",), episodes=1, steps=5,
                           progress=False)


def test_write_results_takes_a_str_and_refuses_to_overwrite_without_force(small_ev, tmp_path):
    out = str(tmp_path / "results" / "x")
    report = write_results(small_ev, out, plots=False)
    assert report.is_file() and report.parent == tmp_path / "results" / "x"
    before = report.read_text()
    with pytest.raises(MakoError, match=r"already holds results.*force=True") as e:
        write_results(small_ev, out, plots=False)
    assert "\n" not in str(e.value)
    report.write_text("edited")
    again = write_results(small_ev, tmp_path / "results" / "x", plots=False, force=True).read_text()
    no_id = lambda text: [ln for ln in text.splitlines() if not ln.startswith("Run id")]  # one per run
    assert no_id(again) == no_id(before) and again != before


@pytest.mark.slow
def test_figures_take_a_str_folder(small_ev, tmp_path):
    pytest.importorskip("matplotlib")
    from mako_rs import plotting
    from mako_rs.evaluation import summarize

    figs = plotting.all_figures(small_ev, summarize(small_ev), str(tmp_path))
    assert figs and all((tmp_path / f).stat().st_size > 0 for _, f in figs)


@pytest.mark.slow
def test_means_are_over_finite_episodes_and_no_numpy_warning_reaches_the_terminal(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    from mako_rs.cli import _print_summary
    from mako_rs.evaluation import method_summary, summarize

    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        ev = tank_ev()
        ev["results"]["p"][0][2]["total_cost"] = float("inf")  # a cost that overflowed, states finite
        rows = summarize(ev)
        report = write_results(ev, tmp_path / "r").read_text()
        _print_summary(ev)
    ok, bad = rows
    finite = ev["results"]["p"][0][0]["total_cost"]
    assert ok["diverged"] == 2 and ok["cost_mean"] == finite and ok["cost_std"] == 0.0
    assert bad["diverged"] == 3 and np.isnan(bad["cost_mean"])
    assert method_summary(ev, "p")["mean_cost"] == finite and method_summary(ev, "p")["diverged"] == 5
    out = capsys.readouterr().out
    assert not re.search(r"\b(inf|nan)\b", out) and "(diverged 5)" in out
    assert not re.search(r"\b(inf|nan)\b", report)
    assert "(diverged 2)" in report and "(diverged 3)" in report
    assert "on 1 thread." in report


def test_input_and_state_names_of_the_spec_in_report_and_figure(tmp_path, monkeypatch):
    pytest.importorskip("matplotlib")
    from mako_rs import plotting

    ev = tank_ev()
    report = write_results(ev, tmp_path / "r", plots=False).read_text()
    assert "States: `h`; inputs: `V`; parameters: `a`." in report
    figs = []
    monkeypatch.setattr(plotting, "_save", lambda plt, fig, path: figs.append(fig))
    plotting.inputs(ev, tmp_path / "inputs.png", setting=0)
    assert [ax.get_ylabel() for ax in figs[0].axes] == ["V"]
    # a shipped system: its spec's names
    figs.clear()
    plotting.inputs(shipped_default_ev(), tmp_path / "inputs2.png")
    assert [ax.get_ylabel() for ax in figs[0].axes] == list(mk.system_spec("grn").input_names)


_SHIPPED: dict = {}


def shipped_default_ev():
    if not _SHIPPED:
        _SHIPPED["ev"] = mk.run_episodes("grn", methods=("mako_frozen",), episodes=1, steps=5, progress=False)
    return _SHIPPED["ev"]


def test_the_nominal_row_is_labelled_and_a_legend_defines_every_column(tmp_path):
    ev = shipped_default_ev()
    text = write_results(ev, tmp_path / "r", plots=False).read_text()
    nominal = ", ".join(f"{n}={v:g}" for n, v in zip(ev["param_names"], mk.system_info("grn").nominal_params))
    rows = [ln for ln in text.splitlines() if ln.startswith("| K=")]
    assert len(rows) == 3 * len(ev["settings"])  # three tables, one row per setting
    assert [r for r in rows if "(nominal)" in r] == [r for r in rows if r.startswith(f"| {nominal} (nominal) |")]
    assert len([r for r in rows if "(nominal)" in r]) == 3
    legend = text[text.index("### Columns"):text.index("## Models")]
    for term in ("setting", "(nominal)", "cumulative cost", "diverged", "term.", "tail stage cost", "regulated",
                 "collapsed", "hard / soft / fallback steps", "Clarabel fallbacks", "guard fallbacks", "step time"):
        assert f"**{term}**" in legend, term
    # a user's settings are not labelled nominal
    text2 = write_results(tank_ev(), tmp_path / "u", plots=False).read_text()
    assert "(nominal)" not in text2


def test_sweep_tables_are_over_the_episodes_that_ended_finite():
    from mako_rs.sweep.report import cell_rows, marginals

    def row(cost, diverged=False):
        return {"cell": "c", "system": "grn", "method": "mako", "alpha": 0.1, "total_cost": cost, "final_cost": 1.0,
                "diverged": diverged, "collapsed": diverged, "regulated": not diverged}

    rows = [row(1.0), row(3.0), row(float("inf")), row(0.5, diverged=True)]
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        (c,) = cell_rows(rows)
        ((_, m),) = marginals(rows, "alpha")[("grn", "mako")]
    assert (c["median_cost"], c["mean_cost"], c["diverged"], c["episodes"]) == (2.0, 2.0, 2, 4)
    assert m["median"] == 2.0 and m["episodes"] == 4

