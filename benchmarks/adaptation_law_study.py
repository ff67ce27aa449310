"""The adaptation-law study (docs/studies/adaptation_law.md): candidate adaptive controllers
against MAKO-Robust, MAKO-frozen and EDMDc-RLS on a reduced SPEC §7 protocol, clean and under
the scenarios, with the oracle NMPC's same-index episodes as the clean reference.

    python benchmarks/adaptation_law_study.py run --systems grn,reactor_separator \\
        --variants mako_robust,mako_frozen,edmdc_rls,lifted --episodes 2 \\
        [--scenario none|measurement_noise|param_step] [--models runs/seed1/{system}_mako.safetensors] \\
        [--tag T] [--out runs/adaptation_law]
    python benchmarks/adaptation_law_study.py tables [--out runs/adaptation_law]

A variant is ``name`` or ``name:key=value+key=value``: a method of the evaluation
(``mako_robust``, ``mako_frozen``, ``edmdc_rls``, ``mako_rls`` ...) with ``method_options``,
or one of the shorthands of VARIANTS. Every variant of a run sees the same episodes
(evaluation seed 0: initial states and process noise per episode index), so a clean run's
episode e can be divided by the oracle's episode e of docs/results/baselines/SYSTEM_main.json.
Each (system, scenario, models, variant) writes one record OUT/SYSTEM/SCENARIO[_TAG]/VARIANT.json
(per setting: the episodes' cumulative costs, tail costs, collapsed flags and step times);
``tables`` prints, per system and scenario, J / J_ref (pooled median, the oracle when clean,
else MAKO-frozen of the same run), the worst setting's median ratio, settings worse than the
reference, collapsed episodes and the step time. Prints; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
BASELINES = ROOT / "docs" / "results" / "baselines"
# shorthands: label -> (method, method_options)
VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    # the lead of issue 27: EDMDc-RLS with the dictionary [x̄; g(x̄); 1], prior ridge 1e-2
    "lifted": ("edmdc_rls", {"dictionary": "mako", "prior_ridge": 1e-2}),
    "lifted_p0": ("edmdc_rls", {"dictionary": "mako"}),
    # the reactor's MPC with a weight w on the (unweighted) temperatures: keeps the plan out
    # of the hot region the lifted model extrapolates into (runaway episodes)
    "mako_rls_noq": ("mako_rls", {"q": [1.0, 1.0, 0.0] * 3}),  # the reactor before rls_q
    **{f"rls_qT{w}": ("mako_rls", {"q": [1.0, 1.0, float(w)] * 3}) for w in ("0.01", "0.1", "1", "3", "10")},
    # the reactor's transient (its first episodes, from the fit): the input weight, the horizon,
    # the soft terminal's weight
    **{f"rls_r{w}": ("mako_rls", {"r": [float(w)] * 3}) for w in ("0.0001", "0.01")},
    "rls_h24": ("mako_rls", {"horizon": 24}),
    **{f"rls_end{w}": ("mako_rls", {"end_weight": float(w)}) for w in ("0.3", "3")},
}


def parse_variant(v: str) -> tuple[str, str, dict[str, Any]]:
    """label, method, method_options of ``name`` or ``name:key=value+...``."""
    name, _, rest = v.partition(":")
    method, opts = VARIANTS.get(name, (name, {}))
    opts = dict(opts)
    for kv in filter(None, rest.split("+")):
        k, _, val = kv.partition("=")
        try:
            opts[k] = json.loads(val)
        except json.JSONDecodeError:
            opts[k] = val
    return v.replace(":", "_").replace("+", "_").replace("=", ""), method, opts


def scenario_of(system: str, name: str, setting: Any) -> Any:
    if name == "none":
        return None
    from scenario_common import scenario  # this script's folder is on sys.path

    return scenario(system, name, setting)


def run(a: argparse.Namespace) -> None:
    import mako_rs as mk
    from mako_rs.evaluation import (
        EvalConfig,
        collapsed,
        ended_finite,
        evaluate,
        final_cost,
        regulation_threshold,
    )

    for system in a.systems.split(","):
        models = [m.format(system=system) for m in a.models.split(",")] if a.models else [
            str(mk.pretrained_path(system, "mako"))]
        every = [tuple(float(v) for v in s) for s in mk.system(system).settings]
        index = [int(i) for i in a.settings.split(",")] if a.settings else list(range(len(every)))
        settings = [every[i] for i in index]
        folder = Path(a.out) / system / (a.scenario + (f"_{a.tag}" if a.tag else ""))
        folder.mkdir(parents=True, exist_ok=True)
        thr = regulation_threshold(system)
        for v in a.variants.split(","):
            label, method, opts = parse_variant(v)
            t0 = time.perf_counter()
            # one evaluation per setting: a scenario (param_step's target) depends on it
            per: list[list[dict[str, Any]]] = []
            for s in settings:
                cfg = EvalConfig(system, methods=(method,), settings=[s], episodes=a.episodes,
                                 threads=a.threads, models={"mako": models},
                                 method_options={method: opts} if opts else {},
                                 scenario=scenario_of(system, a.scenario, s))
                ev = evaluate(cfg, progress=False)
                per.append(ev["results"][method][0])
            t = np.concatenate([np.asarray(e["t_total"], dtype=float) for es in per for e in es]) * 1e3
            rec = {"system": system, "scenario": a.scenario, "variant": v, "method": method, "options": opts,
                   "models": models, "episodes": a.episodes, "settings": [list(s) for s in settings],
                   "setting_index": index,
                   "cost": [[float(e["total_cost"]) if ended_finite(e) else None for e in es] for es in per],
                   "tail": [[float(final_cost(e)) for e in es] for es in per],
                   "collapsed": [[bool(collapsed(system, e, thr)) for e in es] for es in per],
                   "t_median_ms": float(np.median(t)), "t_p99_ms": float(np.quantile(t, 0.99)),
                   "wall_s": time.perf_counter() - t0,
                   "command": "python benchmarks/adaptation_law_study.py " + " ".join(sys.argv[1:])}
            (folder / f"{label}.json").write_text(json.dumps(rec))
            pooled = [c for cs in rec["cost"] for c in cs if c is not None]
            print(f"{system} {a.scenario} {v}: median {np.median(pooled):.4g} mean {np.mean(pooled):.4g} "
                  f"({rec['wall_s']:.0f} s, step {rec['t_median_ms']:.2f} ms)", flush=True)


def _oracle(system: str) -> list[list[float | None]] | None:
    f = BASELINES / f"{system}_main.json"
    if not f.exists():
        return None
    return json.loads(f.read_text())["methods"]["nmpc_oracle"]["cost"]


def _published(system: str, episodes: int) -> dict[str, dict[str, Any]]:
    """The main baseline study's records (docs/results/baselines/SYSTEM_main.json, MAKO's rows
    from SYSTEM_mako.json where rerun) of the
    same evaluation seed, cut to the first ``episodes`` episodes of every setting, as
    variants ``METHOD (published)`` (the same initial states and noise as a run here)."""
    f = BASELINES / f"{system}_main.json"
    if not f.exists():
        return {}
    methods = json.loads(f.read_text())["methods"]
    rerun = BASELINES / f"{system}_mako.json"  # MAKO's rows rerun with today's defaults
    if rerun.exists():
        methods.update(json.loads(rerun.read_text())["methods"])
    out = {}
    for m, v in methods.items():
        if m == "nmpc_oracle":
            continue
        out[f"{m} (published)"] = {"variant": f"{m} (published)", "episodes": episodes,
                                   "setting_index": list(range(len(v["cost"]))),
                                   "cost": [cs[:episodes] for cs in v["cost"]],
                                   "collapsed": [cs[:episodes] for cs in v["collapsed"]],
                                   "t_median_ms": v["t_median_ms"], "t_p99_ms": v["t_p99_ms"]}
    return out


def _ratio_row(rec: dict[str, Any], ref: list[list[float | None]]) -> dict[str, Any]:
    """Pooled median ratio over the same (setting, episode) cells, worst setting, settings worse."""
    num, den, per = [], [], []
    for cs, rs in zip(rec["cost"], ref):
        pairs = [(c, r) for c, r in zip(cs, rs) if r is not None]
        cs_ = [np.inf if c is None else c for c, _ in pairs]
        rs_ = [r for _, r in pairs]
        num += cs_
        den += rs_
        per.append(np.median(cs_) / np.median(rs_) if pairs else np.nan)
    return {"median": np.median(num) / np.median(den), "mean": np.mean(num) / np.mean(den),
            "worst": float(np.nanmax(per)), "worse": int(sum(p > 1.0 for p in per)), "settings": len(per)}


def _table_row(label: str, rec: dict[str, Any], ref: list[list[float | None]]) -> str:
    """``| label | median | mean | worst | worse / settings | collapsed / episodes |``."""
    r = _ratio_row(rec, ref)
    col = sum(sum(c) for c in rec["collapsed"])
    n = sum(len(c) for c in rec["collapsed"])
    return (f"| {label} | {r['median']:.3f} | {r['mean']:.3f} | {r['worst']:.3f} | {r['worse']} / {r['settings']} | "
            f"{col} / {n} |")


def tables(a: argparse.Namespace) -> None:
    out = Path(a.out)
    for sysdir in sorted(p for p in out.iterdir() if p.is_dir()):
        system = sysdir.name
        oracle = _oracle(system)
        for scen in sorted(p for p in sysdir.iterdir() if p.is_dir()):
            recs = {p.stem: json.loads(p.read_text()) for p in sorted(scen.glob("*.json"))}
            if not recs:
                continue
            clean = scen.name.split("_")[0] == "none"
            if clean and getattr(a, "published", False):
                e = next(iter(recs.values()))["episodes"]
                recs = {**_published(system, e), **recs}
            frozen = recs.get("mako_frozen")
            print(f"\n### {system}, {scen.name}\n")
            ref_name = "the oracle NMPC (same episodes)" if clean and oracle else "MAKO-frozen (same run)"
            print(f"| variant | J / J_ref median | mean | worst setting | settings worse than ref | collapsed | "
                  f"step median / p99 (ms) |   (ref: {ref_name})")
            print("|---|---|---|---|---|---|---|")
            for rec in recs.values():
                if clean and oracle:
                    ref = [oracle[i][:rec["episodes"]] for i in rec["setting_index"]]
                elif frozen is not None:
                    ref = frozen["cost"]
                else:
                    continue
                print(f"{_table_row(rec['variant'], rec, ref)} {rec['t_median_ms']:.2f} / {rec['t_p99_ms']:.2f} |")


def pool(a: argparse.Namespace) -> None:
    """One table over several training seeds: per method (a variant's name before ':'), the
    episodes of every given scenario folder pooled setting by setting; clean folders are
    divided by the oracle's same episodes (repeated per seed), others by the pooled
    MAKO-frozen of the same folders."""
    folders = [Path(f) for f in a.folders.split(",")]
    system = folders[0].parent.name
    clean = folders[0].name.split("_")[0] == "none"
    pooled: dict[str, dict[str, Any]] = {}
    oracle = _oracle(system)
    ref_cost: list[list[float | None]] | None = None
    for f in folders:
        recs = {p.stem: json.loads(p.read_text()) for p in sorted(f.glob("*.json"))}
        e = next(iter(recs.values()))["episodes"]
        # runs here first; a published record only for a method not run here (same episodes),
        # and MAKO's published rows only where this folder ran the shipped models
        shipped = all("mako_rs/models/" in m for r in recs.values() for m in r.get("models", []))
        published = [r for r in (_published(system, e).values() if clean else [])
                     if shipped or not r["variant"].startswith("mako")]
        ordered = [*recs.values(), *published]
        for rec in ordered:
            name = rec["variant"].split(":")[0].replace(" (published)", "")
            if name in pooled and pooled[name]["_from"] == str(f):
                continue  # one record per method and folder
            dst = pooled.setdefault(name, {"variant": f"{name} ({len(folders)} seeds)", "episodes": e,
                                           "setting_index": rec["setting_index"], "cost": None,
                                           "collapsed": None, "t_median_ms": rec["t_median_ms"],
                                           "t_p99_ms": rec["t_p99_ms"], "_from": ""})
            dst["_from"] = str(f)
            dst["cost"] = rec["cost"] if dst["cost"] is None else [x + y for x, y in zip(dst["cost"], rec["cost"])]
            dst["collapsed"] = rec["collapsed"] if dst["collapsed"] is None else [
                x + y for x, y in zip(dst["collapsed"], rec["collapsed"])]
    if clean and oracle is not None:
        first = next(iter(pooled.values()))
        ref_cost = [oracle[i][:first["episodes"]] * len(folders) for i in first["setting_index"]]
    elif "mako_frozen" in pooled:
        ref_cost = pooled["mako_frozen"]["cost"]
    if ref_cost is None:
        raise SystemExit("no reference (oracle or mako_frozen) for these folders")
    print(f"\n### {system}, {folders[0].name.split('_')[0]}, {len(folders)} training seeds "
          f"({'J / J_oracle' if clean else 'J / J_frozen'})\n")
    print("| method | median | mean | worst setting | settings worse than ref | collapsed |")
    print("|---|---|---|---|---|---|")
    for name, rec in sorted(pooled.items()):
        if name.startswith("nmpc"):
            continue
        print(_table_row(name, rec, ref_cost))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--systems", default="grn,reactor_separator")
    r.add_argument("--variants", default="mako_robust,mako_frozen,edmdc_rls,lifted")
    r.add_argument("--episodes", type=int, default=2)
    r.add_argument("--settings", default=None, help="comma-separated indices into the system's settings")
    r.add_argument("--scenario", default="none")
    r.add_argument("--models", default=None, help="MAKO model files, {system} expanded (default: shipped)")
    r.add_argument("--tag", default="")
    r.add_argument("--threads", type=int, default=2)
    r.add_argument("--out", default=str(ROOT / "runs" / "adaptation_law"))
    t = sub.add_parser("tables")
    t.add_argument("--out", default=str(ROOT / "runs" / "adaptation_law"))
    t.add_argument("--published", action="store_true",
                   help="clean tables: add the baseline study's methods (docs/results/baselines), same episodes")
    pl = sub.add_parser("pool")
    pl.add_argument("folders", help="comma-separated scenario folders of one system and scenario (one per seed)")
    a = p.parse_args()
    {"run": run, "tables": tables, "pool": pool}[a.cmd](a)


if __name__ == "__main__":
    main()
