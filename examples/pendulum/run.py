"""Gymnasium's Pendulum-v1 held upright, uncertain mass and length (plant.py), end to end:

    python examples/pendulum/run.py [--out runs/pendulum] [--preset quick]

1. collect through the Gymnasium path (``mk.collect_from_env``: the env's parameters and its
   start options together, the observation mapped to (θ, θ̇)), under the nominal LQR plus a
   dither (``policy=``, ``excitation=``), so that the data lie near upright where the plant
   is controlled,
2. meta-train a MAKO model (mako-train, CPU),
3. fit the state-inclusive lifted model (``mako lift``, which finds the dataset from the
   file's training record) and choose the controller in closed loop (``mako tune --plant``:
   the recommended one),
4. evaluate MAKO-auto, MAKO-frozen and the LQR (``lqr``: the env linearized at upright with
   the nominal m, l and its own cost) from the same starts |θ|, |θ̇| ≤ 0.15 at five settings
   (two outside the training range), print the table, write the report and a figure.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import mako_rs as mk
import plant as pd
from mako_rs.baselines.linear import LqrPolicy, design
from mako_rs.evaluation import summarize

METHODS = ("mako_auto", "mako_frozen", "lqr")
# the recommended controller again with the env's own cost as its objective: q in physical
# units (mk.Controller(..., q_physical=...)), a small input-change weight, a longer horizon
ENV_WEIGHTS = {"q_physical": [1.0, 0.1], "r": [1e-4], "horizon": 32}


def inside(theta: tuple[float, float]) -> bool:
    return all(lo <= v <= hi for v, (lo, hi) in zip(theta, pd.TRAIN_RANGE))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("runs/pendulum"))
    p.add_argument("--preset", default="quick", choices=("tiny", "quick", "full"))
    p.add_argument("--tasks", type=int, default=8)
    p.add_argument("--train-windows", type=int, default=3000, help="per task")
    p.add_argument("--excitation", type=float, default=0.5, help="the dither, a fraction of the torque bound")
    p.add_argument("--episodes", type=int, default=10, help="per setting and method")
    p.add_argument("--steps", type=int, default=200, help="per episode (0.05 s each)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()

    # 1. data through the Gymnasium path, under the nominal LQR plus a dither
    t0 = time.perf_counter()
    lqr = LqrPolicy(design(pd.SYSTEM))
    data = args.out / "pendulum.npz"
    d = mk.collect_from_env(pd.SPEC, pd.make_env(), pd.task_params(args.tasks, args.seed), data,
                            set_params=pd.set_params,
                            reset_options=lambda th: {"x_init": pd.DATA_START, "y_init": pd.DATA_START},
                            state_of=pd.state_of, done=pd.done, policy=lambda x, th: lqr.step(x),
                            excitation=args.excitation, episode_len=200, train_windows=args.train_windows,
                            val_windows=args.train_windows // 10, test_windows=args.train_windows // 10,
                            seed=args.seed, progress=False)
    cfg = json.loads(str(d["config"]))
    print(f"[1/4] dataset {data}: {args.tasks} tasks, {cfg['steps']} env steps, {cfg['dropped_episodes']} of "
          f"{cfg['episodes']} episodes dropped (fell before a window), {time.perf_counter() - t0:.1f} s")

    # 2. meta-training
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "mako_train", "--data", str(data), "--out", str(args.out), "--preset",
                    args.preset, "--seed", str(args.seed), "--quiet", "--tune", "none", "--choose", "none"],
                   check=True)
    path = args.out / "pendulum_mako.safetensors"
    print(f"[2/4] trained {path} in {time.perf_counter() - t0:.1f} s")

    # 3. the state-inclusive lifted fit (the rls law's model; the dataset is found from the
    # file's training record), then the recommended controller, chosen in closed loop on the env
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "mako_rs", "lift", str(path)], check=True, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL)
    subprocess.run([sys.executable, "-m", "mako_rs", "tune", str(path), "--plant", str(HERE / "plant.py"),
                    "--no-progress"], check=True, stdout=subprocess.DEVNULL)
    model = mk.KoopmanModel.load(path)
    choice = model.metadata.get("controller_choice") or {}
    print(f"[3/4] mako lift + mako tune: {choice.get('chosen')} in {time.perf_counter() - t0:.1f} s")

    # 4. the same starts for every method
    t0 = time.perf_counter()
    ev = mk.run_episodes(pd.SYSTEM, model, methods=METHODS, episodes=args.episodes, steps=args.steps,
                         seed=args.seed, progress=False)
    print(f"[4/4] {len(METHODS)} methods × {len(pd.SETTINGS)} settings × {args.episodes} episodes in "
          f"{time.perf_counter() - t0:.1f} s\n")
    env_w = mk.run_episodes(pd.SYSTEM, model, methods=("mako_auto",), episodes=args.episodes, steps=args.steps,
                            seed=args.seed, progress=False, controller=ENV_WEIGHTS)
    rows = {(r["method"], r["setting"]): r for r in summarize(ev)}
    rows.update({("env_weights", r["setting"]): r for r in summarize(env_w)})
    cols = (*METHODS, "env_weights")
    print(f"{'setting (m, l)':<22}" + "".join(f"{m:>13}" for m in cols) + "   auto/LQR  auto/frozen  env_w/LQR")
    for si, th in enumerate(pd.SETTINGS):
        where = "nominal" if th == pd.NOMINAL else "inside" if inside(th) else "OUTSIDE"
        c = [rows[(m, si)]["cost_median"] for m in cols]
        print(f"{str(th) + ' ' + where:<22}" + "".join(f"{v:>13.4f}" for v in c) + f"   {c[0] / c[2]:8.3f}"
              f"  {c[0] / c[1]:10.3f}  {c[3] / c[2]:9.3f}")
    print("(median cumulative cost over episodes: the env's θ² + 0.1 θ̇² + 0.001 u² per step; env_weights: "
          f"mako_auto with {ENV_WEIGHTS})")

    from mako_rs.report import write_results

    report = write_results(ev, args.out / "evaluation", force=True)  # reruns replace their own folder
    figure(ev, args.out / "pendulum.png")
    print(f"\nreport: {report}\nfigure: {args.out / 'pendulum.png'}\ntotal {time.perf_counter() - t_start:.0f} s")
    return 0


def figure(ev: dict, path: Path) -> None:
    """θ of episode 0 at every setting, per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(pd.SETTINGS), figsize=(14, 3.2), sharey=True)
    colors = {"mako_auto": "tab:green", "mako_frozen": "tab:gray", "lqr": "tab:red"}
    for si, ax in enumerate(axes):
        for m in METHODS:
            th = np.asarray(ev["results"][m][si][0]["states"])[:, 0]
            ax.plot(np.arange(len(th)) * 0.05, th, color=colors[m], lw=1.2, label=m)
        ax.axhline(0.0, color="k", ls="--", lw=0.6)
        s = pd.SETTINGS[si]
        ax.set_title(f"m={s[0]}, l={s[1]} ({'inside' if inside(s) else 'outside'})", fontsize=9)
        ax.set_xlim(0, 3)
    axes[0].set_ylabel("θ (rad, 0 = upright)")
    axes[0].legend(fontsize=7)
    fig.supxlabel("time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
