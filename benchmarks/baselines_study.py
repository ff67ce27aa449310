"""Against what a control engineer would use instead (issue 18): MAKO's methods and the
built-in baselines on the SPEC §7 protocol, and the ablations that locate MAKO's gap.

    python benchmarks/baselines_study.py run [--systems cartpole,grn,reactor_separator]
        [--parts main,mako,h64,h32,task] [--episodes 10] [--long-episodes cartpole=10,grn=10,reactor_separator=3]
        [--threads 2]
    python benchmarks/baselines_study.py tables   # markdown for docs/results.md + figures

Parts (every one with the evaluation's seeded initial states and noise, seed 0, the shipped
seed-0 models, process noise on):

- ``main``: mako_robust, mako, mako_frozen, mako_rls, nmpc_oracle, nmpc_nominal, nmpc_adaptive,
  edmdc_rls on the 9-point grid plus the nominal setting, ``--episodes`` each.
- ``h64``: nmpc_oracle_h64 (the best-achievable reference: the evaluation's own stage cost,
  H = 64), ``--long-episodes`` per setting.
- ``h32``: nmpc_oracle with H = 32 (the horizon check against the H = 16 oracle of ``main``).
- ``mako``: MAKO's methods of ``main`` again (and ``mako_rls``, the least-squares law) on its episodes (after a change of the
  engine's defaults or of the shipped models), the baselines' rows kept: its records replace
  ``main``'s for those methods, and MAKO-frozen's costs must equal ``main``'s (checked; the
  run stops otherwise, since then the episodes are not the same).
- ``linear``: ``lqr`` and ``linear_mpc`` (the nominal linear design from the plant's own
  simulator, mako_rs.baselines.linear) and ``mako_auto`` (the recommended controller), with
  ``mako_frozen`` to check that the episodes are ``main``'s.
- ``task``: ``mako_task``, MAKO's MPC with the operators of the training task nearest to the
  setting (in parameters scaled by the training range) and no adaptation: MAKO-frozen on a
  copy of the model whose every task carries that task's operators (so their mean is it).
  Its episodes are the same-index episodes of ``main`` (same initial states and noise).

The NMPC baselines run in worker processes (mako_rs._worker); the reactor's NLPs are
compiled to C once (``method_options {"compile": true}``, cached in ``$MAKO_CACHE_DIR``).
Each part writes ``docs/results/baselines/SYSTEM_PART.json`` (per method and setting: the
episodes' cumulative costs, tail costs, collapsed flags, and the step-time median/p99), so an
interrupted study keeps its finished parts. Prints wall times; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import mako_rs as mk
import numpy as np
from mako_rs.evaluation import (
    EvalConfig,
    collapsed,
    ended_finite,
    evaluate,
    final_cost,
    method_label,
    regulation_threshold,
)
from study_common import run_tables_parser

OUT = Path(__file__).resolve().parent.parent / "docs" / "results" / "baselines"
MAKO_METHODS = ("mako_robust", "mako", "mako_frozen", "mako_rls")
MAIN = (*MAKO_METHODS, "nmpc_oracle", "nmpc_nominal", "nmpc_adaptive", "edmdc_rls")
# in the order their records are read: a later part's method replaces an earlier one's
PARTS = ("main", "mako", "h64", "h32", "task", "linear")
# the linear designs of any plant (mako_rs.baselines.linear) and the recommended controller,
# with MAKO-frozen again to check that they ran main's episodes
LINEAR = ("lqr", "linear_mpc", "mako_auto", "mako_frozen")
NMPC = ("nmpc_oracle", "nmpc_nominal", "nmpc_adaptive", "nmpc_oracle_h64")
# where compiling the NLP pays (cartpole, GRN: IPOPT's own time dominates), H = 16 only: the
# reactor's H = 32/64 NLPs take gcc over 10 minutes and 5 GB at -O1, so they run interpreted
COMPILE = {"reactor_separator"}


def _compact(ev: dict[str, Any], rename: dict[str, str] | None = None,
             pick: Any = None) -> dict[str, Any]:
    """Per method and setting: cumulative costs, tail costs, collapsed flags; step times."""
    system = ev["config"]["system"]
    thr = regulation_threshold(system, ev["config"])
    out: dict[str, Any] = {}
    for m, per in ev["results"].items():
        per = per if pick is None else pick(per)
        eps = [e for es in per for e in es]
        t = np.concatenate([np.asarray(e["t_total"], dtype=float) for e in eps]) * 1e3
        out[(rename or {}).get(m, m)] = {
            "cost": [[float(e["total_cost"]) if ended_finite(e) else None for e in es] for es in per],
            "tail": [[float(final_cost(e)) for e in es] for es in per],
            "collapsed": [[bool(collapsed(system, e, thr)) for e in es] for es in per],
            "t_median_ms": float(np.median(t)), "t_p99_ms": float(np.quantile(t, 0.99)),
        }
    return out


def _save(system: str, part: str, ev: dict[str, Any], methods: dict[str, Any], wall: float) -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    cfg = ev["config"]
    record = {"system": system, "part": part, "settings": ev["settings"], "param_names": ev["param_names"],
              "episodes": cfg["episodes"], "steps": cfg["steps"], "seed": cfg["seed"], "wall_seconds": wall,
              "method_options": cfg.get("method_options", {}), "methods": methods,
              "command": "python benchmarks/baselines_study.py " + " ".join(sys.argv[1:])}
    (OUT / f"{system}_{part}.json").write_text(json.dumps(record, indent=1))
    print(f"{system} {part}: {len(methods)} method(s), {cfg['episodes']} episodes × {len(ev['settings'])} "
          f"settings, wall {wall:.0f} s -> {OUT / f'{system}_{part}.json'}", flush=True)


def _nmpc_options(system: str, methods: tuple[str, ...], extra: dict[str, Any] | None = None) -> dict[str, Any]:
    opts: dict[str, Any] = {}
    for m in methods:
        if m in NMPC:
            opts[m] = {**({"compile": True} if system in COMPILE else {}), **(extra or {})}
    return opts


def nearest_task_models(system: str, folder: Path) -> tuple[list[str], list[int]]:
    """One model file per training task (every task slot holding that task's operators), and
    per default setting the index of the nearest training task."""
    from safetensors import safe_open
    from safetensors.numpy import save_file

    src = mk.pretrained_path(system, "mako")
    with safe_open(src, "np") as f:
        meta = f.metadata()
        tensors = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118 - safe_open has no __iter__
    tasks = np.asarray(json.loads(meta["task_params"]), dtype=float)
    info = mk.system_info(system)
    width = np.asarray(info.train_high, dtype=float) - np.asarray(info.train_low, dtype=float)
    paths = []
    for i in range(len(tasks)):
        t = dict(tensors)
        for k in ("operators.A", "operators.B", "operators.C"):
            t[k] = np.repeat(tensors[k][i:i + 1], len(tasks), axis=0)
        p = folder / f"{system}_task{i}_mako.safetensors"
        save_file(t, str(p), metadata=meta)
        paths.append(str(p))
    settings = np.asarray(mk.system(system).settings, dtype=float)
    nearest = [int(np.argmin(np.linalg.norm((tasks - s) / width, axis=1))) for s in settings]
    return paths, nearest


def _check_same_episodes(system: str, methods: dict[str, Any]) -> None:
    """The ``mako`` part reruns ``main``'s episodes: MAKO-frozen (no adaptation, no option the
    tuning or the guard touches) must cost exactly what it cost there."""
    p = OUT / f"{system}_main.json"
    if not p.exists():
        raise SystemExit(f"{p}: run --parts main first (the mako part replaces its MAKO rows)")
    main = json.loads(p.read_text())["methods"]["mako_frozen"]["cost"]
    new = methods["mako_frozen"]["cost"]
    if len(main) != len(new) or [c[:len(n)] for c, n in zip(main, new)] != new:
        raise SystemExit(f"{system}: MAKO-frozen's costs differ from {p.name}'s: not the same episodes")
    print(f"{system}: MAKO-frozen's {sum(map(len, new))} episodes identical to the main part's")


def run(a: argparse.Namespace) -> None:
    long_eps = dict(kv.split("=") for kv in a.long_episodes.split(",")) if a.long_episodes else {}
    for part in a.parts.split(","):
        for system in a.systems.split(","):
            t0 = time.perf_counter()
            if part == "main":
                cfg = EvalConfig(system, methods=MAIN, episodes=a.episodes, threads=a.threads, steps=a.steps,
                                 method_options=_nmpc_options(system, MAIN))
                ev = evaluate(cfg, progress=True)
                _save(system, part, ev, _compact(ev), time.perf_counter() - t0)
            elif part in ("mako", "linear"):
                cfg = EvalConfig(system, methods=MAKO_METHODS if part == "mako" else LINEAR, episodes=a.episodes, threads=a.threads, steps=a.steps)
                ev = evaluate(cfg, progress=True)
                methods = _compact(ev)
                _check_same_episodes(system, methods)
                if part == "linear":  # run for the check only: main's (or mako's) row stays
                    methods.pop("mako_frozen")
                _save(system, part, ev, methods, time.perf_counter() - t0)
            elif part in ("h64", "h32"):
                method = "nmpc_oracle_h64" if part == "h64" else "nmpc_oracle"
                extra = {"horizon": 32} if part == "h32" else None
                cfg = EvalConfig(system, methods=(method,), episodes=int(long_eps.get(system, a.episodes)), steps=a.steps,
                                 threads=a.threads,
                                 method_options={method: {**(extra or {}), **({"compile": True} if a.compile_long else {})}})
                ev = evaluate(cfg, progress=True)
                _save(system, part, ev, _compact(ev, {"nmpc_oracle": "nmpc_oracle_h32"}), time.perf_counter() - t0)
            elif part == "task":
                with tempfile.TemporaryDirectory() as tmp:
                    paths, nearest = nearest_task_models(system, Path(tmp))
                    used = sorted(set(nearest))
                    cfg = EvalConfig(system, methods=("mako_frozen",), episodes=a.episodes, threads=a.threads, steps=a.steps,
                                     models={"mako": [paths[i] for i in used]})
                    ev = evaluate(cfg, progress=True)

                def pick(per: list[list[dict[str, Any]]], used: list[int] = used,
                         nearest: list[int] = nearest) -> list[list[dict[str, Any]]]:
                    # per setting: the episodes of the model of its nearest task
                    return [[e for e in es if used[e["model"]] == nearest[si]] for si, es in enumerate(per)]

                _save(system, part, ev, _compact(ev, {"mako_frozen": "mako_task"}, pick), time.perf_counter() - t0)
            else:
                raise SystemExit(f"unknown part {part!r} (main, mako, h64, h32, task, linear)")


# ---------------------------------------------------------------------------------------- tables


def _load(system: str) -> tuple[dict[str, Any], dict[str, Any]]:
    methods: dict[str, Any] = {}
    first: dict[str, Any] = {}
    for part in PARTS:
        p = OUT / f"{system}_{part}.json"
        if p.exists():
            rec = json.loads(p.read_text())
            first = first or rec
            for m, v in rec["methods"].items():
                methods[m] = {**v, "episodes": rec["episodes"], "part": part}
    return first, methods


def _label(m: str) -> str:
    return {"nmpc_oracle_h32": "NMPC-oracle-H32", "mako_task": "mako_task (ablation)"}.get(m, method_label(m))


def _medians(v: dict[str, Any]) -> np.ndarray:
    return np.array([np.median([c for c in cs if c is not None]) if any(c is not None for c in cs) else np.nan
                     for cs in v["cost"]])


NEEDS = {
    "mako_robust": "data from many Θ (no equations)", "mako": "data from many Θ", "mako_frozen": "data from many Θ",
    "mako_task": "data from many Θ + the nearest task (an ablation)",
    "nmpc_oracle": "equations + the true Θ", "nmpc_oracle_h32": "equations + the true Θ",
    "nmpc_oracle_h64": "equations + the true Θ (and the evaluation's cost)",
    "nmpc_nominal": "equations + the nominal Θ", "nmpc_adaptive": "equations + the nominal Θ (estimates Θ online)",
    "edmdc_rls": "data from many Θ (fixed dictionary)",
    "mako_rls": "data from many Θ (MAKO's encoder as the dictionary, least squares)",
    "mako_auto": "data from many Θ (the law chosen in closed loop: mako tune)",
    "lqr": "the simulator at the nominal Θ (linearized)", "linear_mpc": "the simulator at the nominal Θ (linearized)",
}
ORDER = ("nmpc_oracle_h64", "nmpc_oracle_h32", "nmpc_oracle", "nmpc_adaptive", "nmpc_nominal", "edmdc_rls",
         "lqr", "linear_mpc", "mako_auto", "mako_rls", "mako_robust", "mako", "mako_frozen", "mako_task")


def tables(a: argparse.Namespace) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    for system in a.systems.split(","):
        rec, methods = _load(system)
        if "nmpc_oracle" not in methods:
            print(f"{system}: no main part yet\n")
            continue
        ref = _medians(methods["nmpc_oracle"])
        grid = slice(0, len(ref) - 1)  # the 9-point grid (the nominal setting is last)
        print(f"### {system}\n")
        print("| method | episodes per setting | J / J_oracle: median | mean | worst setting (medians) | "
              "settings regulated (of 9) | collapsed episodes | step median / p99 (ms) | needs |")
        print("|---|---|---|---|---|---|---|---|---|")
        thr = regulation_threshold(system)

        def pooled(v: dict[str, Any], e: int | None = None) -> list[float]:
            return [c for cs in v["cost"] for c in cs[:e] if c is not None]

        for m in [m for m in ORDER if m in methods]:
            v = methods[m]
            # against the oracle's episodes of the same indices (a part with fewer episodes
            # runs the first ones: the same initial states and noise)
            e = v["episodes"]
            same = {"cost": [cs[:e] for cs in methods["nmpc_oracle"]["cost"]]}
            oracle = pooled(same)
            ratio = _medians(v) / _medians(same)
            tails = [np.median(t) for t in v["tail"][grid]]
            reg = sum(t < thr for t in tails)
            col = sum(sum(c) for c in v["collapsed"])
            n = sum(len(c) for c in v["collapsed"])
            diverged = sum(c is None for cs in v["cost"] for c in cs)
            print(f"| {_label(m)} | {v['episodes']} | "
                  f"{np.median(pooled(v)) / np.median(oracle):.3g} | {np.mean(pooled(v)) / np.mean(oracle):.3g}"
                  f"{f' ({diverged} diverged)' if diverged else ''} | {np.nanmax(ratio):.3g} | {reg} | {col} / {n} | "
                  f"{v['t_median_ms']:.3g} / {v['t_p99_ms']:.3g} | {NEEDS.get(m, '')} |")
        if "nmpc_oracle_h64" in methods:
            best = _medians(methods["nmpc_oracle_h64"])
            e64 = methods["nmpc_oracle_h64"]["episodes"]
            counts = []
            for m in [m for m in ORDER if m in methods and m != "nmpc_oracle_h64"]:
                same = {"cost": [cs[:e64] for cs in methods[m]["cost"]]}  # the same episodes
                counts.append(f"{_label(m)} {int(np.sum(_medians(same)[grid] < best[grid]))}")
            print(f"\nBest-achievable check (settings of 9 where a method's median, over the same {e64} "
                  f"episodes, is below NMPC-oracle-H64's): {', '.join(counts)}.")
        print()
        fig, ax = plt.subplots(figsize=(8, 3.6))
        labels = [", ".join(f"{x:g}" for x in s) for s in rec["settings"]]
        shown = [m for m in ORDER if m in methods]
        w = 0.8 / len(shown)
        for i, m in enumerate(shown):
            e = methods[m]["episodes"]  # against the oracle's same episodes
            ref_m = _medians({"cost": [cs[:e] for cs in methods["nmpc_oracle"]["cost"]]})
            ax.bar(np.arange(len(ref)) + (i - len(shown) / 2) * w + w / 2, _medians(methods[m]) / ref_m, w,
                   label=_label(m))
        ax.axhline(1.0, color="k", lw=0.8)
        ax.set_yscale("log")
        ax.set_xticks(np.arange(len(ref)), labels, rotation=30, fontsize=7)
        ax.set_ylabel("median J / J_oracle (H16, same episodes)")
        ax.set_title(f"{system}: cumulative cost relative to the same-cost oracle NMPC, per setting "
                     f"({', '.join(rec['param_names'])})", fontsize=9)
        ax.legend(fontsize=6, ncol=3)
        fig.tight_layout()
        fig.savefig(OUT / f"{system}_ratio.png", dpi=120)
        plt.close(fig)


def main() -> None:
    global OUT
    ap = run_tables_parser(__doc__, "main,h64,h32,task", 10)
    ap.add_argument("--long-episodes", default="reactor_separator=3")
    ap.add_argument("--steps", type=int, default=None, help="shorter episodes (a smoke test)")
    ap.add_argument("--compile-long", action="store_true",
                    help="compile the H32/H64 NLPs too (with MAKO_NMPC_OPT=-O0: gcc -O1 is too slow on the reactor's)")
    a = ap.parse_args()
    if a.out:
        OUT = Path(a.out)
    (run if a.what == "run" else tables)(a)


if __name__ == "__main__":
    main()
