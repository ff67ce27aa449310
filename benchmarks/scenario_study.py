"""The situations online adaptation exists for (issue 19, docs/scenarios.md): MAKO, MAKO-Robust
and MAKO-frozen on 3 training seeds, and the baselines where they exist, under each scenario
of docs/spec.md §7.2 on the three systems; the robust law's noise sets scaled to the
measurement noise; the operators' drift under noise over a long episode.

    python benchmarks/scenario_study.py run [--parts main,baselines,noise,rls,drift]
        [--systems cartpole,grn,reactor_separator] [--seeds 0,1,2] [--episodes 5]
        [--baseline-episodes 2] [--threads 2]
    python benchmarks/scenario_study.py tables [--doc docs/scenarios.md]   # markdown + figures

Models: runs/seedS/SYSTEM_mako.safetensors (seed 0 = the shipped model; seeds 1-2 from
``make seeds`` with SEEDS="1 2", MAKO kind). Every run is one evaluation per setting
(``settings=[s]``), so a scenario may depend on the setting and every method, seed and
scenario sees the same initial states (evaluation seed 0) and process noise.

Scenarios (per setting s of the 9-point grid plus the nominal one; lo/hi = the grid's
corners; mirror(s) = lo + hi - s, and hi for the nominal setting, the grid's centre):

- ``none``: the plain evaluation (the reference);
- ``param_step``: Θ jumps from s to mirror(s) at half the episode;
- ``param_drift``: Θ moves linearly from s to mirror(s) over the episode;
- ``measurement_noise``: σ = 0.05 (each state's x_std);
- ``cold_start``: operators reset to the meta-model's mean at every episode;
- ``input_disturbance``: a constant offset of 5 % of each input's range.

Parts:

- ``main``: mako, mako_robust, mako_frozen, ``--episodes`` per setting and seed.
- ``baselines``: nmpc_oracle, nmpc_nominal, nmpc_adaptive, edmdc_rls at the settings lo,
  hi and nominal, ``--baseline-episodes`` each (their first episodes: the same initial states
  as MAKO's); under cold_start only the two that adapt (nmpc_adaptive, edmdc_rls).
- ``noise``: measurement_noise σ = 0.05, MAKO-Robust with its noise sets scaled to the noise:
  ε_v = c·σ·√n (the noise's norm in the normalized states) and ε_w = c·δg, δg the median
  ‖ψ(x̄ + v̄) − ψ(x̄)‖ of the model's encoder over dataset states (ball sets), c in C.
- ``rls``: the least-squares law (``mako_rls``) and MAKO-frozen on the seed-0 model under every
  scenario, ``--episodes`` per setting: the same episodes as ``main``'s seed-0 model (MAKO-frozen's
  costs must equal ``main``'s; checked), so its rows compare with MAKO's seed-0 episodes.
- ``drift``: one long episode (4 episode lengths) at the nominal and the hi setting, σ in
  {0, 0.05}, the nominal law, the robust law at its default ε and at c = 1, 2; the relative
  drift ‖Ψ̂_k − Ψ̂_0‖_F / ‖Ψ̂_0‖_F of Ψ̂ = [Â B̂] (and of Ĉ), kept every 10th step.

Each part writes docs/scenarios/SYSTEM_PART.json. Prints wall times; asserts nothing.
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
import time
from pathlib import Path
from typing import Any

import mako_rs as mk
import numpy as np
import study_common
from mako_rs.evaluation import (
    EvalConfig,
    collapsed,
    ended_finite,
    evaluate_many,
    final_cost,
    method_label,
    regulation_threshold,
    reregulation_steps,
)
from study_common import run_tables_parser

OUT = Path(__file__).resolve().parent.parent / "docs" / "scenarios"
MAKO = ("mako", "mako_robust", "mako_frozen")
RLS = ("mako_rls", "mako_frozen")  # the rls part: the least-squares law and its check
BASE = ("nmpc_oracle", "nmpc_nominal", "nmpc_adaptive", "edmdc_rls")
SCENARIOS = ("none", "param_step", "param_drift", "measurement_noise", "cold_start", "input_disturbance")
SIGMA = 0.05
C = (0.5, 1.0, 2.0)
# the controlled output shown in the figures (index into the state)
OUTPUT = {"cartpole": 2, "grn": 3, "reactor_separator": 7}
SHOWN = 8  # the figures' setting: hi
DRIFT_EVERY = 10


def grid(system: str) -> tuple[list[tuple[float, ...]], np.ndarray, np.ndarray]:
    settings = [tuple(map(float, s)) for s in mk.system(system).settings]
    g = np.asarray(settings[:-1])
    return settings, g.min(axis=0), g.max(axis=0)


def mirror(system: str, s: tuple[float, ...]) -> list[float]:
    _, lo, hi = grid(system)
    m = lo + hi - np.asarray(s)
    return (hi if np.allclose(m, s) else m).tolist()


def scenario(system: str, name: str, s: tuple[float, ...]) -> Any:
    if name == "none":
        return None
    if name == "param_step":
        return {"name": "param_step", "to": mirror(system, s), "at": 0.5}
    if name == "param_drift":
        return {"name": "param_drift", "to": mirror(system, s)}
    if name == "measurement_noise":
        return {"name": "measurement_noise", "sigma": SIGMA}
    if name == "cold_start":
        return {"name": "cold_start"}
    if name == "input_disturbance":
        sp = mk.system(system).spec
        return {"name": "input_disturbance",
                "offset": [0.05 * (h - lo) for lo, h in zip(sp.u_low, sp.u_high)]}
    raise SystemExit(f"unknown scenario {name!r}")


def seed_models(system: str, seeds: list[int], folder: str | None = None) -> list[str]:
    """study_common.seed_models, checked to exist (seed 0: the shipped model when not in runs/)."""
    paths = [Path(p) for p in study_common.seed_models(system, seeds, folder)]
    if folder is None and seeds and seeds[0] == 0 and not paths[0].exists():
        paths[0] = Path(mk.pretrained_path(system, "mako"))
    missing = [str(p) for p in paths if not p.exists()]
    if missing:
        raise SystemExit(f"missing models {missing}: make seeds SEEDS='1 2' (or --seeds 0)")
    return [str(p) for p in paths]


def _episode_entry(system: str, e: dict[str, Any], at: float | None) -> dict[str, Any]:
    thr = regulation_threshold(system)
    fin = ended_finite(e)
    return {"model": int(e.get("model", 0)), "cost": float(f"{e['total_cost']:.6g}") if fin else None,
            "tail": float(f"{final_cost(e):.4g}"), "collapsed": bool(collapsed(system, e, thr)),
            "rereg": None if at is None else float(reregulation_steps(e, at, thr))}


def _round(a: Any) -> Any:
    """Nested lists of 5 significant digits (what a figure needs; keeps the records small)."""
    return np.vectorize(lambda v: float(f"{v:.5g}"), otypes=[float])(np.asarray(a, dtype=float)).tolist()


def _trace(system: str, e: dict[str, Any]) -> dict[str, Any]:
    """What a figure shows of one episode: Θ(t), the controlled output, the inputs, the cost."""
    return {"model": int(e.get("model", 0)), "params": _round(e["params"]),
            "output": _round(np.asarray(e["states"])[:, OUTPUT[system]]),
            "inputs": _round(e["inputs"]), "costs": _round(e["costs"])}


def _collect(system: str, labelled: list[tuple[dict[str, Any], EvalConfig]], threads: int) -> list[dict[str, Any]]:
    evs = evaluate_many([c for _, c in labelled], progress=True, threads=threads)
    rows = []
    for (lab, cfg), ev in zip(labelled, evs):
        at = 0.5 if lab["scenario"] == "param_step" else None
        for m, per in ev["results"].items():
            eps = per[0]
            row = {**lab, "method": m, "episodes": [_episode_entry(system, e, at) for e in eps]}
            if lab["setting"] == SHOWN:
                # the figures' episode: the first one of the seed-0 model (from the mean operators)
                row["traces"] = [_trace(system, e) for e in eps if int(e.get("model", 0)) == 0][:1]
            rows.append(row)
    return rows


def _save(system: str, part: str, rows: list[dict[str, Any]], wall: float, extra: dict[str, Any] | None = None) -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    rec = {"system": system, "part": part, "wall_seconds": wall, "sigma": SIGMA,
           "command": "python benchmarks/scenario_study.py " + " ".join(sys.argv[1:]), **(extra or {}), "rows": rows}
    (OUT / f"{system}_{part}.json").write_text(json.dumps(rec))
    print(f"{system} {part}: {len(rows)} rows, wall {wall:.0f} s -> {OUT / f'{system}_{part}.json'}", flush=True)


@functools.cache
def lifted_noise(model_path: str, system: str, sigma: float, n_states: int = 2000) -> float:
    """Median ‖ψ(x̄ + v̄) − ψ(x̄)‖ over dataset states x̄ (normalized), v̄ ~ N(0, σ² I); once
    per model (it does not depend on c)."""
    model = mk.KoopmanModel.load(model_path)
    data = Path("data") / f"{system}.npz"
    rng = np.random.default_rng(0)
    if data.exists():
        xs = np.load(data)["x"]  # every episode's states (docs/dataset_format.md)
        xs = xs[rng.choice(len(xs), size=min(n_states, len(xs)), replace=False)]
    else:  # the evaluation's initial states (less representative)
        xs = np.asarray(mk.evaluation.initial_states(system, n_states, 0))
    xb = (xs - model.x_mean) / model.x_std
    g0 = model.encode_normalized(xb)
    g1 = model.encode_normalized(xb + sigma * rng.standard_normal(xb.shape))
    return float(np.median(np.linalg.norm(g1 - g0, axis=1)))


def robust_options(system: str, model_path: str, c: float) -> dict[str, Any]:
    n = mk.system(system).spec.n
    return {"noise_set": "ball", "eps_v": float(c * SIGMA * np.sqrt(n)), "eps_w": c * lifted_noise(model_path, system, SIGMA)}


def drift_episode(system: str, model_path: str, theta: list[float], steps: int, sigma: float,
                  adaptation: str, options: dict[str, Any], seed: int = 0) -> dict[str, Any]:
    """One long episode driven from Python: the controller sees x + v; Ψ̂ = [Â B̂] and Ĉ
    read after every step."""
    model = mk.KoopmanModel.load(model_path)
    ctrl = mk.Controller(model, system, adaptation=adaptation, **options)
    plant = mk.Plant(system, params=theta, noise=True, seed=seed)
    rng = np.random.default_rng(seed)
    x = np.asarray(mk.evaluation.initial_states(system, 1, seed)[0], dtype=float)
    a0, b0, c0 = ctrl.operators()
    p0 = np.hstack([a0, b0])
    dpsi, dc, costs = [], [], []
    for _ in range(steps):
        u = ctrl.step(x + sigma * model.x_std * rng.standard_normal(x.shape))
        x = plant.step(x, u)
        a, b, c = ctrl.operators()
        dpsi.append(float(np.linalg.norm(np.hstack([a, b]) - p0) / np.linalg.norm(p0)))
        dc.append(float(np.linalg.norm(c - c0) / np.linalg.norm(c0)))
        costs.append(float(plant.stage_cost(x)))
        if not np.all(np.isfinite(x)) or plant.terminated(x):
            break
    # every DRIFT_EVERY-th step (steps DRIFT_EVERY, 2·DRIFT_EVERY, ...): the records stay small
    return {k: _round(v[DRIFT_EVERY - 1::DRIFT_EVERY]) for k, v in (("dpsi", dpsi), ("dc", dc), ("costs", costs))}


def _seed0(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The rows with only the seed-0 model's episodes (model index 0)."""
    return [{**r, "episodes": [e for e in r["episodes"] if e["model"] == 0]} for r in rows]


def _check_same_episodes(system: str, rows: list[dict[str, Any]]) -> None:
    """The rls part's MAKO-frozen must cost exactly what ``main``'s seed-0 MAKO-frozen cost:
    otherwise its episodes are not ``main``'s."""
    main = _load(system, "main")
    if main is None:
        raise SystemExit(f"{system}: run --parts main first (the rls part is compared with it)")
    ref = _seed0(main["rows"])
    for scen in SCENARIOS:
        for si in range(len(main["settings"])):
            new = _costs(rows, "mako_frozen", scen, [si])
            old = _costs(ref, "mako_frozen", scen, [si])[:len(new)]
            if new != old:
                raise SystemExit(f"{system} {scen} setting {si}: MAKO-frozen's costs differ from main's seed-0 "
                                 f"episodes ({new[:3]} vs {old[:3]}): not the same episodes")
    print(f"{system} rls: MAKO-frozen identical to main's seed-0 episodes under every scenario", flush=True)


def run(a: argparse.Namespace) -> None:
    seeds = [int(s) for s in a.seeds.split(",")]
    for part in a.parts.split(","):
        for system in a.systems.split(","):
            t0 = time.perf_counter()
            settings, _, _ = grid(system)
            models = seed_models(system, seeds)
            labelled: list[tuple[dict[str, Any], EvalConfig]] = []
            extra: dict[str, Any] = {"seeds": seeds, "settings": settings}
            if part == "main":
                for name in SCENARIOS:
                    for si, s in enumerate(settings):
                        labelled.append(({"scenario": name, "setting": si}, EvalConfig(
                            system, methods=MAKO, settings=[s], episodes=a.episodes, threads=1,
                            models={"mako": models}, scenario=scenario(system, name, s))))
            elif part == "baselines":
                opts = {m: {"compile": True} for m in BASE if m.startswith("nmpc")} if system == "reactor_separator" else {}
                for name in SCENARIOS:
                    methods = ("nmpc_adaptive", "edmdc_rls") if name == "cold_start" else BASE
                    for si in (0, len(settings) - 2, len(settings) - 1):
                        s = settings[si]
                        labelled.append(({"scenario": name, "setting": si}, EvalConfig(
                            system, methods=methods, settings=[s], episodes=a.baseline_episodes, threads=1,
                            models={"mako": models[:1]}, method_options=opts, scenario=scenario(system, name, s))))
            elif part == "noise":
                eps = {f"c={c:g}": [robust_options(system, m, c) for m in models] for c in C}
                extra["options"] = eps
                for label, per_model in eps.items():
                    for mi, o in enumerate(per_model):
                        for si, s in enumerate(settings):
                            labelled.append(({"scenario": "measurement_noise", "setting": si, "variant": label,
                                              "seed": seeds[mi]}, EvalConfig(
                                system, methods=("mako_robust",), settings=[s], episodes=a.episodes, threads=1,
                                models={"mako": [models[mi]]}, controller=o,
                                scenario=scenario(system, "measurement_noise", s))))
            elif part == "rls":
                for name in SCENARIOS:
                    for si, s in enumerate(settings):
                        labelled.append(({"scenario": name, "setting": si}, EvalConfig(
                            system, methods=RLS, settings=[s], episodes=a.episodes, threads=1,
                            models={"mako": models[:1]}, scenario=scenario(system, name, s))))
                rows = _collect(system, labelled, a.threads)
                _check_same_episodes(system, rows)
                _save(system, part, rows, time.perf_counter() - t0, {**extra, "seeds": seeds[:1]})
                continue
            elif part == "drift":
                steps = 4 * mk.system_info(system).episode_len
                rows = []
                for si in (len(settings) - 1, SHOWN):
                    for sigma in (0.0, SIGMA):
                        for mi, path in enumerate(models):
                            laws = {"mako": ("nominal", {}), "mako_robust": ("robust", {}),
                                    **{f"mako_robust c={c:g}": ("robust", robust_options(system, path, c)) for c in (1.0, 2.0)}}
                            for label, (law, o) in laws.items():
                                r = drift_episode(system, path, list(settings[si]), steps, sigma, law, o)
                                rows.append({"setting": si, "sigma": sigma, "seed": seeds[mi], "method": label, **r})
                                print(f"{system} drift setting {si} σ {sigma} seed {seeds[mi]} {label}: "
                                      f"‖ΔΨ̂‖ {r['dpsi'][-1]:.3g}, steps {len(r['costs'])}", flush=True)
                _save(system, part, rows, time.perf_counter() - t0, {**extra, "steps": steps})
                continue
            else:
                raise SystemExit(f"unknown part {part!r} (main, baselines, noise, rls, drift)")
            rows = _collect(system, labelled, a.threads)
            _save(system, part, rows, time.perf_counter() - t0, extra)


# ---------------------------------------------------------------------------------------- tables


def _load(system: str, part: str) -> dict[str, Any] | None:
    p = OUT / f"{system}_{part}.json"
    return json.loads(p.read_text()) if p.exists() else None


def _costs(rows: list[dict[str, Any]], method: str, scen: str, settings: Any = None, first: int | None = None,
           variant: str | None = None) -> list[float | None]:
    out: list[float | None] = []
    for r in rows:
        if r["method"] != method or r["scenario"] != scen or r.get("variant") != variant:
            continue
        if settings is not None and r["setting"] not in settings:
            continue
        per_model: dict[int, list[dict[str, Any]]] = {}
        for e in r["episodes"]:
            per_model.setdefault(e["model"], []).append(e)
        for es in per_model.values():
            out += [e["cost"] for e in es[:first]]
    return out


def _med(v: list[float | None]) -> float:
    f = [x for x in v if x is not None]
    return float(np.median(f)) if f else float("nan")


def _entries(rows: list[dict[str, Any]], method: str, scen: str, key: str, variant: str | None = None) -> list[Any]:
    return [e[key] for r in rows if r["method"] == method and r["scenario"] == scen and r.get("variant") == variant
            for e in r["episodes"]]


def _per_setting_ratio(rows: list[dict[str, Any]], num: str, den: str, scen: str, n: int) -> list[float]:
    return [_med(_costs(rows, num, scen, [si])) / _med(_costs(rows, den, scen, [si])) for si in range(n)]


def tables(a: argparse.Namespace) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    for system in a.systems.split(","):
        main = _load(system, "main")
        if main is None:
            print(f"{system}: no main part yet\n")
            continue
        rows = main["rows"]
        n = len(main["settings"])
        seeds = main["seeds"]
        print(f"### {system}\n")
        print(f"MAKO's methods, {len(seeds)} training seeds × 10 settings × "
              f"{len(rows[0]['episodes']) // len(seeds)} episodes per scenario; J = cumulative cost.\n")
        print("| scenario | method | median J | vs same method, no scenario | vs MAKO-frozen (pooled medians) | "
              "settings better than frozen (of 10) | collapsed | median steps to re-regulate |")
        print("|---|---|---|---|---|---|---|---|")
        for scen in SCENARIOS:
            for m in MAKO:
                c = _costs(rows, m, scen)
                col = sum(_entries(rows, m, scen, "collapsed"))
                rr = [x for x in _entries(rows, m, scen, "rereg") if x is not None and np.isfinite(x)]
                nrr = len(_entries(rows, m, scen, "rereg"))
                better = "—" if m == "mako_frozen" else str(sum(
                    r < 1 for r in _per_setting_ratio(rows, m, "mako_frozen", scen, n)))
                vs_frozen = "—" if m == "mako_frozen" else f"{_med(c) / _med(_costs(rows, 'mako_frozen', scen)):.3g}"
                rer = (f"{np.median(rr):.0f}" if rr else "—") + f" ({nrr - len(rr)} of {nrr} never)" \
                    if scen == "param_step" and nrr else "—"
                print(f"| {scen} | {method_label(m)} | {_med(c):.4g} | {_med(c) / _med(_costs(rows, m, 'none')):.3g} | "
                      f"{vs_frozen} | {better} | {col} / {len(c)} | {rer} |")
        rls = _load(system, "rls")
        if rls is not None:
            rrows, ref0 = rls["rows"], _seed0(rows)
            e = len(rrows[0]["episodes"])
            print(f"\nThe least-squares law (MAKO-RLS, `mako_rls`), the seed-0 model only, {e} episodes per "
                  "setting: the same episodes as MAKO's seed-0 rows above, against them (pooled medians):\n")
            print("| scenario | MAKO-RLS median J | vs MAKO-RLS, no scenario | vs MAKO-frozen (seed 0) | "
                  "settings worse than frozen (of 10) | vs MAKO-Robust (seed 0) | collapsed | "
                  "median steps to re-regulate |")
            print("|---|---|---|---|---|---|---|---|")
            for scen in SCENARIOS:
                c = _costs(rrows, "mako_rls", scen)
                fz = _med(_costs(ref0, "mako_frozen", scen, first=e))
                rb = _med(_costs(ref0, "mako_robust", scen, first=e))
                worse = sum(_med(_costs(rrows, "mako_rls", scen, [si]))
                            > _med(_costs(ref0, "mako_frozen", scen, [si], first=e)) for si in range(n))
                col = sum(_entries(rrows, "mako_rls", scen, "collapsed"))
                rr = [x for x in _entries(rrows, "mako_rls", scen, "rereg") if x is not None and np.isfinite(x)]
                nrr = len(_entries(rrows, "mako_rls", scen, "rereg"))
                rer = (f"{np.median(rr):.0f}" if rr else "—") + f" ({nrr - len(rr)} of {nrr} never)" \
                    if scen == "param_step" and nrr else "—"
                print(f"| {scen} | {_med(c):.4g} | {_med(c) / _med(_costs(rrows, 'mako_rls', 'none')):.3g} | "
                      f"{_med(c) / fz:.3g} | {worse} | {_med(c) / rb:.3g} | {col} / {len(c)} | {rer} |")
        base = _load(system, "baselines")
        if base is not None:
            brows = base["rows"]
            sub = sorted({r["setting"] for r in brows})
            e = max(len(r["episodes"]) for r in brows)
            print(f"\nAgainst the baselines at the settings lo, hi and nominal, the first {e} episodes "
                  f"(MAKO's: the same episodes of each of its {len(seeds)} seeds; MAKO-RLS's: the seed-0 model's); median J relative to "
                  "NMPC-oracle's under the same scenario:\n")
            shown = [m for m in (*MAKO, *(("mako_rls",) if rls is not None else ()), *BASE) if m != "nmpc_oracle"]
            print("| scenario | NMPC-oracle median J | " + " | ".join(method_label(m) for m in shown) + " |")
            print("|---|---|" + "---|" * len(shown))
            for scen in SCENARIOS:
                ref = _med(_costs(brows, "nmpc_oracle", scen, sub, e))
                if not np.isfinite(ref):
                    ref = _med(_costs(brows, "nmpc_oracle", "none", sub, e))
                cells = []
                for m in shown:
                    src = rows if m in MAKO else rls["rows"] if m == "mako_rls" and rls is not None else brows
                    v = _med(_costs(src, m, scen, sub, e))
                    cells.append(f"{v / ref:.3g}" if np.isfinite(v) else "—")
                print(f"| {scen} | {ref:.4g} | " + " | ".join(cells) + " |")
        noise = _load(system, "noise")
        if noise is not None:
            nrows = noise["rows"]
            print(f"\nThe robust law's noise sets scaled to the measurement noise (σ = {SIGMA}): ε_v = c·σ·√n, "
                  "ε_w = c·δg; median J relative to MAKO (nominal law) under the same noise, "
                  "per seed's median then the median over seeds:\n")
            print("| law | ε_v | ε_w (seed 0) | median J / MAKO's | settings better than MAKO (of 10, pooled seeds) | collapsed |")
            print("|---|---|---|---|---|---|")
            nom = _med(_costs(rows, "mako", "measurement_noise"))
            rob = _med(_costs(rows, "mako_robust", "measurement_noise"))
            print(f"| MAKO-Robust, default ε | — | — | {rob / nom:.3g} | "
                  f"{sum(r < 1 for r in _per_setting_ratio(rows, 'mako_robust', 'mako', 'measurement_noise', n))} | "
                  f"{sum(_entries(rows, 'mako_robust', 'measurement_noise', 'collapsed'))} |")
            for c in C:
                lab = f"c={c:g}"
                o = noise["options"][lab][0]
                v = _med(_costs(nrows, "mako_robust", "measurement_noise", variant=lab))
                per_set = [_med(_costs(nrows, "mako_robust", "measurement_noise", [si], variant=lab))
                           / _med(_costs(rows, "mako", "measurement_noise", [si])) for si in range(n)]
                col = sum(_entries(nrows, "mako_robust", "measurement_noise", "collapsed", variant=lab))
                print(f"| MAKO-Robust, c = {c:g} | {o['eps_v']:.3g} | {o['eps_w']:.3g} | {v / nom:.3g} | "
                      f"{sum(r < 1 for r in per_set)} | {col} |")
        drift = _load(system, "drift")
        if drift is not None:
            drows = drift["rows"]
            T = drift["steps"]
            print(f"\nDrift of the operators over one long episode ({T} steps, 4 episode lengths), "
                  "‖Ψ̂_k − Ψ̂_0‖_F / ‖Ψ̂_0‖_F at the end of the first episode length and at the end "
                  "(median over seeds and the two settings); in brackets the same for Ĉ:\n")
            print("| law | σ = 0: k = T/4 | σ = 0: k = T | σ = 0.05: k = T/4 | σ = 0.05: k = T | "
                  "σ = 0.05: median stage cost over the last quarter |")
            print("|---|---|---|---|---|---|")
            for m in dict.fromkeys(r["method"] for r in drows):
                cells = []
                for sigma in (0.0, SIGMA):
                    rs = [r for r in drows if r["method"] == m and r["sigma"] == sigma]
                    for k in (T // 4 // DRIFT_EVERY, T // DRIFT_EVERY):
                        dp = np.median([r["dpsi"][min(k, len(r["dpsi"])) - 1] for r in rs])
                        dc = np.median([r["dc"][min(k, len(r["dc"])) - 1] for r in rs])
                        cells.append(f"{dp:.3g} [{dc:.3g}]")
                rs = [r for r in drows if r["method"] == m and r["sigma"] == SIGMA]
                cells.append(f"{np.median([np.mean(r['costs'][-T // 4 // DRIFT_EVERY:]) for r in rs]):.3g}")
                print(f"| {m.replace('mako_robust', 'MAKO-Robust').replace('mako', 'MAKO')} | " + " | ".join(cells) + " |")
        print()
        _figure(plt, system, main, base)
        if drift is not None:
            _drift_figure(plt, system, drift)


def _figure(plt: Any, system: str, main: dict[str, Any], base: dict[str, Any] | None) -> None:
    """One column per scenario: Θ(t), the controlled output and the (normalized) input of the
    first episode of the seed-0 model at the hi setting (it starts from the mean operators)
    for MAKO's methods and the oracle NMPC (the same initial state and noise)."""
    sp = mk.system(system).spec
    scen = [s for s in SCENARIOS if s != "none"]
    fig, axes = plt.subplots(3, len(scen), figsize=(3.2 * len(scen), 6.4), sharex="col")
    for j, name in enumerate(scen):
        tr = {r["method"]: r["traces"] for r in main["rows"] if r["scenario"] == name and r.get("traces")}
        if base is not None:
            tr.update({r["method"]: r["traces"] for r in base["rows"] if r["scenario"] == name
                       and r.get("traces") and r["method"] == "nmpc_oracle"})
        e = 0
        th = np.asarray(tr["mako"][e]["params"])
        axes[0, j].plot(th / th[0], lw=1)
        axes[0, j].set_title(name, fontsize=9)
        for m, ts in tr.items():
            if e >= len(ts):
                continue
            y = np.asarray(ts[e]["output"])
            u = (np.asarray(ts[e]["inputs"]) - np.asarray(sp.u_low)) / (np.asarray(sp.u_high) - np.asarray(sp.u_low))
            axes[1, j].plot(y, lw=1, label=method_label(m))
            axes[2, j].plot(u[:, 0], lw=1, label=method_label(m))
        axes[1, j].axhline(sp.x_ref[OUTPUT[system]], color="k", lw=0.6, ls=":")
        axes[2, j].set_xlabel("step")
    axes[0, 0].set_ylabel("Θ_k / Θ_0 (each parameter)")
    axes[1, 0].set_ylabel(sp.state_names[OUTPUT[system]])
    axes[2, 0].set_ylabel("u_0 (fraction of its range)")
    axes[1, 0].legend(fontsize=6)
    fig.suptitle(f"{system}: one representative episode per scenario (setting "
                 f"{', '.join(f'{v:g}' for v in main['settings'][SHOWN])}, seed-0 model)", fontsize=10)
    fig.tight_layout()
    fig.savefig(OUT / f"{system}_episodes.png", dpi=110)
    plt.close(fig)


def _drift_figure(plt: Any, system: str, drift: dict[str, Any]) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2), sharey=True)
    for ax, sigma in zip(axes, (0.0, SIGMA)):
        for m in dict.fromkeys(r["method"] for r in drift["rows"]):
            rs = [r for r in drift["rows"] if r["method"] == m and r["sigma"] == sigma and r["seed"] == 0
                  and r["setting"] == SHOWN]
            for i, r in enumerate(rs):
                ax.plot(DRIFT_EVERY * np.arange(1, len(r["dpsi"]) + 1), r["dpsi"], lw=1, label=m if i == 0 else None)
        ax.set_title(f"σ = {sigma:g}", fontsize=9)
        ax.set_xlabel("step")
        ax.set_yscale("log")
    axes[0].set_ylabel("‖Ψ̂_k − Ψ̂_0‖_F / ‖Ψ̂_0‖_F")
    axes[0].legend(fontsize=7)
    fig.suptitle(f"{system}: the operators' drift over a long episode (hi setting, seed-0 model)", fontsize=10)
    fig.tight_layout()
    fig.savefig(OUT / f"{system}_drift.png", dpi=110)
    plt.close(fig)


def main() -> None:
    global OUT
    ap = run_tables_parser(__doc__, "main,baselines,noise,rls,drift", 5)
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--baseline-episodes", type=int, default=2)
    ap.add_argument("--doc", default=None, help="tables: write them into this page (docs/scenarios.md) between its markers")
    a = ap.parse_args()
    if a.out:
        OUT = Path(a.out)
    if a.what == "tables" and a.doc:
        _tables_into(a, Path(a.doc))
    else:
        (run if a.what == "run" else tables)(a)


def _tables_into(a: argparse.Namespace, doc: Path) -> None:
    """The tables' markdown into ``doc``, between its ``<!-- scenario tables -->`` and
    ``<!-- end scenario tables -->`` lines (the figures as ``tables`` writes them)."""
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        tables(a)
    text = doc.read_text()
    start, end = "<!-- scenario tables -->\n", "<!-- end scenario tables -->"
    if start not in text or end not in text:
        raise SystemExit(f"{doc}: no {start.strip()} ... {end} lines")
    head, rest = text.split(start, 1)
    doc.write_text(head + start + buf.getvalue() + rest[rest.index(end):])
    print(f"tables -> {doc}")


if __name__ == "__main__":
    main()
