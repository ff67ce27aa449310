"""The tables and the heat map of docs/sweeps.md from a finished `mako sweep` of
examples/sweeps/eps_alpha.toml: for each system and α, MAKO-Robust's median cumulative cost
over every episode of the three training seeds relative to MAKO (the nominal law) at the
same α, on an ε_w × ε_v grid, with collapsed episodes; and the per-seed spread.

    python benchmarks/sweep_study.py results/sweeps/eps_alpha [--docs docs/sweeps]

With --docs, the sweep's small files (report, tables, figures, resolved spec) are copied to
DOCS/eps_alpha/ and the heat map is written to DOCS/eps_alpha_heatmap.png.
"""

from __future__ import annotations

import argparse
import csv
import shutil
from pathlib import Path

import numpy as np

KEEP = ("report.md", "sweep.csv", "sweep_cells.csv", "sweep_spec.json")


def load(out: Path) -> list[dict]:
    rows = list(csv.DictReader((out / "sweep.csv").open()))
    for r in rows:
        r["total_cost"] = float(r["total_cost"])
        r["collapsed"] = r["collapsed"] == "True"
    return rows


def grid(rows: list[dict], system: str) -> tuple[list[str], list[str], list[str]]:
    rs = [r for r in rows if r["system"] == system and r["method"] == "mako_robust"]

    def vals(k: str) -> list[str]:
        return sorted({r[k] for r in rs}, key=float)

    return vals("alpha"), vals("eps_w"), vals("eps_v")


def median(rows: list[dict], **where: str) -> tuple[float, int, int]:
    rs = [r for r in rows if all(r[k] == v for k, v in where.items())]
    return float(np.median([r["total_cost"] for r in rs])), sum(r["collapsed"] for r in rs), len(rs)


def tables(rows: list[dict]) -> tuple[str, dict]:
    lines, ratios = [], {}
    for system in sorted({r["system"] for r in rows}):
        alphas, ews, evs = grid(rows, system)
        lines.append(f"### {system}\n")
        for a in alphas:
            nom, ncol, n = median(rows, system=system, method="mako", alpha=a)
            seeds = sorted({r["train_seed"] for r in rows if r["system"] == system})
            per_seed = [median(rows, system=system, method="mako", alpha=a, train_seed=s)[0] for s in seeds]
            lines.append(f"α = {a}: MAKO median {nom:.4g} ({ncol}/{n} collapsed; per seed "
                         + ", ".join(f"{v:.3g}" for v in per_seed) + "). MAKO-Robust relative to it "
                         "[collapsed episodes], rows ε_w, columns ε_v:\n")
            lines.append("| ε_w \\ ε_v | " + " | ".join(evs) + " |")
            lines.append("|---|" + "---|" * len(evs))
            for ew in ews:
                cells = []
                for ev in evs:
                    m, col, _ = median(rows, system=system, method="mako_robust", alpha=a, eps_w=ew, eps_v=ev)
                    ratios[(system, a, ew, ev)] = m / nom
                    cells.append(f"{m / nom:.3f}" + (f" [{col}]" if col else ""))
                lines.append(f"| {ew} | " + " | ".join(cells) + " |")
            lines.append("")
    return "\n".join(lines), ratios


def heatmap(rows: list[dict], ratios: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    systems = sorted({r["system"] for r in rows})
    alphas = grid(rows, systems[0])[0]
    fig, axes = plt.subplots(len(systems), len(alphas), figsize=(3.4 * len(alphas), 3.5 * len(systems)),
                             squeeze=False)
    for i, system in enumerate(systems):
        _a, ews, evs = grid(rows, system)
        for j, a in enumerate(alphas):
            ax = axes[i][j]
            z = np.array([[np.log10(ratios[(system, a, ew, ev)]) for ev in evs] for ew in ews])
            im = ax.imshow(z, cmap="RdBu_r", vmin=-1, vmax=1, origin="lower")
            for (y, x), v in np.ndenumerate(z):
                ax.text(x, y, f"{10 ** v:.2f}", ha="center", va="center", fontsize=7)
            ax.set_xticks(range(len(evs)), evs, fontsize=7)
            ax.set_yticks(range(len(ews)), ews, fontsize=7)
            ax.set_xlabel("ε_v")
            ax.set_ylabel("ε_w")
            ax.set_title(f"{system}, α = {a}", fontsize=9)
    fig.subplots_adjust(hspace=0.45)
    fig.colorbar(im, ax=axes, shrink=0.6, label="log10(median cost / MAKO at the same α)")
    fig.suptitle("MAKO-Robust relative to the nominal law (3 seeds × 10 settings × 2 episodes per cell)")
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=Path, help="the sweep's output folder")
    ap.add_argument("--docs", type=Path, help="copy the sweep's small files and the heat map here")
    args = ap.parse_args()
    rows = load(args.out)
    text, ratios = tables(rows)
    print(text)
    if args.docs:
        dest = args.docs / args.out.name
        dest.mkdir(parents=True, exist_ok=True)
        for f in KEEP:
            shutil.copy(args.out / f, dest / f)
        if (args.out / "figures").is_dir():
            shutil.copytree(args.out / "figures", dest / "figures", dirs_exist_ok=True)
        heatmap(rows, ratios, args.docs / f"{args.out.name}_heatmap.png")
        (dest / "tables.md").write_text(text + "\n")


if __name__ == "__main__":
    main()
