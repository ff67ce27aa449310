"""docs/numbers.md, the one page of figures: what the README and the guides quote, computed
from the committed study outputs (docs/results/baselines/*.json, docs/results/SYSTEM/) and
read from the record of hand-measured wall times (docs/results/measured.json).

    python benchmarks/numbers_page.py            # write docs/numbers.md
    python benchmarks/numbers_page.py --check    # exit 1 when docs/numbers.md is not what it writes

Every figure has a key, the anchor of its row; a page quotes a figure as a link whose text is
the figure, ``[1.16×](numbers.md#key)``, and tests/test_doc_pages.py fails when a quoted
figure differs from this page or this page from what the script writes now. Needs numpy only
(no build of the engine).
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
PAGE = DOCS / "numbers.md"
MEASURED = DOCS / "results" / "measured.json"
BASELINES = DOCS / "results" / "baselines"
SYSTEMS = ("cartpole", "grn", "reactor_separator")
SHORT = {"cartpole": "cartpole", "grn": "GRN", "reactor_separator": "reactor"}
# The parts of benchmarks/baselines_study.py in its order: a later part's rows replace an
# earlier one's (the `mako` part reran MAKO's methods with today's defaults).
PARTS = ("main", "mako", "h64", "h32", "task")


def _methods(system: str) -> dict[str, Any]:
    methods: dict[str, Any] = {}
    for part in PARTS:
        p = BASELINES / f"{system}_{part}.json"
        if p.exists():
            rec = json.loads(p.read_text())
            for m, v in rec["methods"].items():
                methods[m] = {**v, "episodes": rec["episodes"]}
    return methods


def _pooled(costs: list[list[float | None]], e: int | None = None) -> list[float]:
    return [c for cs in costs for c in cs[:e] if c is not None]


def j_oracle(system: str, method: str) -> float:
    """Median cumulative cost over all episodes of the 10 settings / the same-cost NMPC
    oracle's over the same episodes (the baselines table's "J / J_oracle: median")."""
    ms = _methods(system)
    v, e = ms[method], ms[method]["episodes"]
    return float(np.median(_pooled(v["cost"])) / np.median(_pooled(ms["nmpc_oracle"]["cost"], e)))


def step_ms(system: str, method: str) -> float:
    return float(_methods(system)[method]["t_median_ms"])


def study_costs(system: str) -> dict[str, list[float]]:
    """Cumulative costs of every episode of the 5-seed study, per method."""
    out: dict[str, list[float]] = {}
    with (DOCS / "results" / system / "episodes.csv").open() as f:
        for r in csv.DictReader(f):
            if r["diverged"] != "True":
                out.setdefault(r["method"], []).append(float(r["total_cost"]))
    return out


def test_prediction_error(system: str) -> float:
    cfg = json.loads((DOCS / "results" / system / "config.json").read_text())
    return float(cfg["models"]["mako"]["all"][0]["metadata"]["metrics"]["best_test_pred"])


def _g(x: float) -> str:
    return f"{x:.3g}"


def _sci(x: float) -> str:
    m, e = f"{x:.1e}".split("e")
    return f"{m}e{int(e)}"


def _per_system(f: Any, unit: str = "") -> str:
    return " / ".join(f"{f(s)}{unit}" for s in SYSTEMS)


def computed() -> list[dict[str, str]]:
    """The figures computed from the study outputs, in the page's order."""
    rows: list[dict[str, str]] = []

    def add(key: str, group: str, what: str, value: str, source: str) -> None:
        rows.append({"key": key, "group": group, "what": what, "value": value, "source": source})

    src_b = "results.md#against-what-you-would-use-instead"
    for key, m, label in (("j-oracle-mako-robust", "mako_robust", "MAKO-Robust"),
                          ("j-oracle-mako", "mako", "MAKO (nominal law)"),
                          ("j-oracle-edmdc", "edmdc_rls", "EDMDc-RLS in MAKO's MPC"),
                          ("j-oracle-nmpc-nominal", "nmpc_nominal", "NMPC with the nominal Θ"),
                          ("j-oracle-nmpc-adaptive", "nmpc_adaptive", "NMPC with Θ estimated online (EKF)")):
        add(key, "quality", f"{label}: median cumulative cost / the NMPC oracle's (true Θ, MAKO's own MPC "
            "cost), cartpole / GRN / reactor", _per_system(lambda s, m=m: _g(j_oracle(s, m)), "×"), src_b)
    add("step-mako-robust-ms", "quality", "MAKO-Robust's step in that run (median, both cores busy)",
        _per_system(lambda s: _g(step_ms(s, "mako_robust"))) + " ms", src_b)
    nmpc = [step_ms(s, m) for s in SYSTEMS for m in ("nmpc_oracle", "nmpc_nominal", "nmpc_adaptive")]
    add("step-nmpc-ms", "quality", "the NMPC baselines' step in that run (median; the reactor's NLP compiled)",
        f"{min(nmpc):.1f}–{max(nmpc):.1f} ms", src_b)
    add("step-edmdc-ms", "quality", "EDMDc-RLS's step in that run (median)",
        _per_system(lambda s: _g(step_ms(s, "edmdc_rls"))) + " ms", src_b)

    src_s = "results.md#tables"
    costs = {s: study_costs(s) for s in SYSTEMS}
    for key, m, label in (("study-mako-robust", "mako_robust", "MAKO-Robust"),
                          ("study-mako-rls", "mako_rls", "MAKO-RLS (the least-squares law, an option)"),
                          ("study-mako-frozen", "mako_frozen", "MAKO-frozen (no adaptation)"),
                          ("study-desko", "desko", "DeSKO-style")):
        add(key, "study", f"{label}: median cumulative cost over the 5-seed study's episodes (10 settings × 10 "
            "episodes × 5 training seeds), cartpole / GRN / reactor",
            _per_system(lambda s, m=m: f"{np.median(costs[s][m]):.4g}"), src_s)
    add("study-robust-over-frozen", "study", "MAKO-Robust's median over MAKO-frozen's, same study",
        _per_system(lambda s: f"{np.median(costs[s]['mako_robust']) / np.median(costs[s]['mako_frozen']):.2g}", "×"),
        src_s)
    add("test-prediction-error", "study", "the shipped MAKO models' test prediction error (normalized MSE over "
        "the 15 predicted steps, best-validation checkpoint)", _per_system(lambda s: _sci(test_prediction_error(s))),
        "results.md#tables")
    return rows


def measured() -> list[dict[str, str]]:
    rec = json.loads(MEASURED.read_text())
    return [{**f, "source": f.get("source", "")} for f in rec["figures"]]


GROUPS = (
    ("quality", "Control quality against the alternatives",
     ("The SPEC §7 episodes of the shipped seed-0 models (10 settings × 10 episodes, the same states "
      "and noise for every method), from `docs/results/baselines/*.json` "
      "(`python benchmarks/baselines_study.py`).")),
    ("study", "The five-seed study",
     "From `docs/results/SYSTEM/` (`make study`): every method on 10 settings × 10 episodes × 5 training seeds."),
    ("commands", "Wall time of the commands",
     ("Measured by hand on this project's machine (2-core AMD EPYC VM, no GPU), recorded in "
      "`docs/results/measured.json`.")),
    ("step", "The control step", "As above, recorded in `docs/results/measured.json`."),
    ("data", "Data", "As above."),
    ("training", "Training (CPU)", "As above."),
)


def render() -> str:
    rows = computed() + measured()
    keys = [r["key"] for r in rows]
    dup = {k for k in keys if keys.count(k) > 1}
    if dup:
        raise SystemExit(f"numbers: keys used twice: {sorted(dup)}")
    out = ["<!-- Generated by benchmarks/numbers_page.py from the committed study outputs; do not edit. -->",
           "# Numbers", "",
           ("Every figure the README and the guides quote, in one place: a page links a figure to its "
            "row here (the row's key is its anchor), and `tests/test_doc_pages.py` fails when a quoted "
            "figure differs from this page, or this page from what `python benchmarks/numbers_page.py` "
            "writes from the records now. To change a figure, change its record and rerun the script."),
           ""]
    for group, title, about in GROUPS:
        out += [f"## {title}", "", about, "", "| figure | value | from |", "|---|---|---|"]
        for r in rows:
            if r["group"] != group:
                continue
            src = r.get("command", "")
            if r["source"]:
                src = f"{src}, [{r['source'].split('#')[0]}]({r['source']})" if src else f"[{r['source']}]({r['source']})"
            out.append(f"| <span id=\"{r['key']}\"></span>{r['what']} | {r['value']} | {src} |")
        out.append("")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="exit 1 when docs/numbers.md differs")
    a = ap.parse_args()
    text = render()
    if a.check:
        if PAGE.read_text() != text:
            print("docs/numbers.md differs from what benchmarks/numbers_page.py writes: run it", file=sys.stderr)
            sys.exit(1)
        return
    PAGE.write_text(text)
    print(f"wrote {PAGE.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
