"""The scenario study's runs (scenario_study.py run): the evaluations of each part, their
episodes reduced to what the tables and figures read, and the operators' drift episodes."""

from __future__ import annotations

import argparse
import functools
import time
from pathlib import Path
from typing import Any

import mako_rs as mk
import numpy as np
from mako_rs.evaluation import (
    EvalConfig,
    collapsed,
    ended_finite,
    evaluate_many,
    final_cost,
    regulation_threshold,
    reregulation_steps,
)
from scenario_common import (
    BASE,
    DRIFT_EVERY,
    MAKO,
    OUTPUT,
    RLS,
    SCENARIOS,
    SHOWN,
    SIGMA,
    C,
    Records,
    _costs,
    _seed0,
    grid,
    scenario,
    seed_models,
)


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


def _check_same_episodes(records: Records, system: str, rows: list[dict[str, Any]]) -> None:
    """The rls part's MAKO-frozen must cost exactly what ``main``'s seed-0 MAKO-frozen cost:
    otherwise its episodes are not ``main``'s."""
    main = records.load(system, "main")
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


def run(a: argparse.Namespace, records: Records) -> None:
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
                _check_same_episodes(records, system, rows)
                records.save(system, part, rows, time.perf_counter() - t0, {**extra, "seeds": seeds[:1]})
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
                records.save(system, part, rows, time.perf_counter() - t0, {**extra, "steps": steps})
                continue
            else:
                raise SystemExit(f"unknown part {part!r} (main, baselines, noise, rls, drift)")
            rows = _collect(system, labelled, a.threads)
            records.save(system, part, rows, time.perf_counter() - t0, extra)
