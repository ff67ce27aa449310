"""Bring your own system, end to end: MAKO on two tanks (two_tanks.py) — a plant written
only in this folder, which no code of mako knows.

    python examples/own_system/run.py [--out runs/own_system] [--preset quick]

1. collect multi-task data from the Python simulator (8 tasks, random pump inputs),
2. meta-train a MAKO model on it (mako-train, CPU),
3. control tank 2's level with MAKO-Robust, MAKO (nominal law) and MAKO-frozen at
   parameter settings inside and outside the training range, from the same initial states,
4. print the cost table, write the evaluation's report and a figure.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import mako_rs as mk
import two_tanks as tt
from mako_rs.evaluation import summarize

# (a1, a2): the nominal setting, three inside the training range [0.3, 0.7]², three outside
SETTINGS = [(0.5, 0.5), (0.4, 0.4), (0.65, 0.35), (0.35, 0.6), (0.2, 0.2), (0.8, 0.8), (0.8, 0.25)]
METHODS = ("mako_robust", "mako", "mako_frozen")
REGULATED = 0.01  # tail stage cost below which an episode counts as regulated (|h2 − 1| < 0.1 m)


def inside(theta: tuple[float, float]) -> bool:
    return all(lo <= v <= hi for v, (lo, hi) in zip(theta, tt.TRAIN_RANGE))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("runs/own_system"))
    p.add_argument("--preset", default="quick", choices=("tiny", "quick", "full"))
    p.add_argument("--tasks", type=int, default=8)
    p.add_argument("--train-windows", type=int, default=5000, help="per task")
    p.add_argument("--episodes", type=int, default=5, help="per setting and method")
    p.add_argument("--steps", type=int, default=300, help="per episode (0.5 s each)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()

    # 1. data from the Python simulator
    data = args.out / "two_tanks.npz"
    t0 = time.perf_counter()
    d = mk.collect_dataset(tt.SPEC, tt.step, tt.reset, tt.task_params(args.tasks, args.seed), data,
                           train_windows=args.train_windows, val_windows=args.train_windows // 10,
                           test_windows=args.train_windows // 10, seed=args.seed)
    cfg = __import__("json").loads(str(d["config"]))
    print(f"[1/3] dataset {data}: {args.tasks} tasks, {cfg['steps']} simulator steps in "
          f"{time.perf_counter() - t0:.1f} s ({cfg['steps_per_second']:.0f} steps/s)")

    # 2. meta-training (the training package's CLI: the system comes from the dataset)
    t0 = time.perf_counter()
    cmd = [sys.executable, "-m", "mako_train", "--data", str(data), "--out", str(args.out),
           "--preset", args.preset, "--seed", str(args.seed), "--quiet"]
    subprocess.run(cmd, check=True)
    model = mk.KoopmanModel.load(args.out / "two_tanks_mako.safetensors")
    print(f"[2/3] trained {model.path} (h = {model.h}, {model.num_tasks} tasks) in "
          f"{time.perf_counter() - t0:.1f} s; the file carries the spec: {model.spec is not None}")

    # 3. closed loop: the controller takes bounds and set point from the spec in the file
    t0 = time.perf_counter()
    ev = mk.run_episodes(model, tt.SPEC, tt.step, SETTINGS, reset=tt.reset, methods=METHODS,
                         episodes=args.episodes, steps=args.steps, cost=tt.cost, seed=args.seed,
                         regulation_threshold=REGULATED)
    print(f"[3/3] {len(METHODS)} methods × {len(SETTINGS)} settings × {args.episodes} episodes "
          f"in {time.perf_counter() - t0:.1f} s\n")
    rows = {(r["method"], r["setting"]): r for r in summarize(ev)}
    print(f"{'setting (a1, a2)':<24}" + "".join(f"{m:>14}" for m in METHODS) + "   robust/frozen")
    for si, th in enumerate(SETTINGS):
        where = "nominal" if th == tt.NOMINAL else "inside" if inside(th) else "OUTSIDE"
        costs = [rows[(m, si)]["cost_median"] for m in METHODS]
        print(f"{str(th) + ' ' + where:<24}" + "".join(f"{c:>14.3f}" for c in costs)
              + f"   {costs[0] / costs[2]:.3f}")
    print("(median cumulative cost over episodes: Σ (h2 − 1)² per step)")

    from mako_rs.report import write_results

    report = write_results(ev, args.out / "evaluation", force=True)  # this script reruns into its own folder
    figure(ev, args.out / "two_tanks.png")
    print(f"\nreport: {report}\nfigure: {args.out / 'two_tanks.png'}\n"
          f"total {time.perf_counter() - t_start:.0f} s")
    return 0


def figure(ev: dict, path: Path) -> None:
    """Tank 2's level, episode 0, at every setting away from the nominal one."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    away = [si for si, th in enumerate(SETTINGS) if th != tt.NOMINAL]
    fig, axes = plt.subplots(2, (len(away) + 1) // 2, figsize=(12, 5.5), sharex=True, sharey=True)
    colors = {"mako_robust": "tab:green", "mako": "tab:blue", "mako_frozen": "tab:gray"}
    for ax, si in zip(axes.flat, away):
        for m in ("mako_frozen", "mako_robust"):
            h2 = np.asarray(ev["results"][m][si][0]["states"])[:, 1]
            ax.plot(np.arange(len(h2)) * tt.DT, h2, color=colors[m], lw=1.2, label=m.replace("_", "-"))
        ax.axhline(tt.H2_REF, color="k", ls="--", lw=0.8)
        th = SETTINGS[si]
        ax.set_title(f"a1={th[0]}, a2={th[1]} ({'inside' if inside(th) else 'outside'})", fontsize=9)
    for ax in axes.flat[len(away):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=8)
    fig.supxlabel("time (s)")
    fig.supylabel("tank 2 level h2 (m)")
    fig.suptitle("two tanks: MAKO-Robust vs MAKO-frozen, set point 1 m (dashed)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
