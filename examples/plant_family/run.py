"""A family of five plants nobody tuned mako for (common.PLANTS): for each, collect
multi-task data from its Python simulator, meta-train a MAKO model (quick preset, CPU),
and control it with MAKO-Robust, MAKO (nominal law) and MAKO-frozen at its five parameter
settings from both start protocols (from rest, near the set point).

    python examples/plant_family/run.py [--plants thermal dc_motor] [--out runs/plant_family]
        [--episodes 5] [--steps N] [--label before] [--controller KEY=VALUE ...] [--skip-train]

A plant whose model file exists is not collected nor trained again (delete the folder to
retrain). Writes OUT/<plant>/eval_<label>_<protocol>.json; table.py prints them.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from types import ModuleType
from typing import Any

import mako_rs as mk
import numpy as np
from mako_rs.evaluation import summarize

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import PLANTS, PROTOCOLS, check_reachable, load_plant, reset_for, where

METHODS = ("mako_robust", "mako", "mako_frozen")  # the default --methods
# mako_auto: the recommended controller (the file's choice, else the default: rls with the
# checkpoint, so it lifts the model first, as mako_rls does); lqr, linear_mpc: the nominal
# linear design from the plant's own step (mako_rs.baselines.linear)
CHOICES = (*METHODS, "mako_rls", "mako_auto", "lqr", "linear_mpc")
ROW_KEYS = ("cost_median", "cost_mean", "cost_std", "final_cost_median", "regulated", "regulated_episodes",
            "collapsed", "diverged", "episodes", "fallbacks", "steps_mean")


def option_value(text: str) -> Any:
    """A controller option's value from the command line: JSON (numbers, true/false,
    lists), else the string itself (solver=clarabel)."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def controller_options(pairs: list[str]) -> dict[str, Any]:
    opts = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise SystemExit(f"--controller wants KEY=VALUE, got {pair!r}")
        opts[key.strip()] = option_value(value.strip())
    return opts


def prepare(plant: ModuleType, folder: Path, args: argparse.Namespace) -> tuple[mk.KoopmanModel, dict]:
    """The plant's model: the existing file, else collect + train (timings in timing.json)."""
    name = plant.SPEC.name
    path = folder / f"{name}_mako.safetensors"
    timing_file = folder / "timing.json"
    if path.exists():
        timing = json.loads(timing_file.read_text()) if timing_file.exists() else {}
        print(f"[{name}] reusing {path}")
        return mk.KoopmanModel.load(path), timing
    if args.skip_train:
        raise SystemExit(f"[{name}] --skip-train but no model at {path}")
    folder.mkdir(parents=True, exist_ok=True)
    data = folder / f"{name}.npz"
    t0 = time.perf_counter()
    d = mk.collect_dataset(plant.SPEC, plant.step, plant.reset, plant.task_params(args.tasks, args.seed), data,
                           done=getattr(plant, "done", None), train_windows=args.train_windows,
                           val_windows=args.train_windows // 10, test_windows=args.train_windows // 10,
                           seed=args.seed, progress=False)
    cfg = json.loads(str(d["config"]))
    timing = {"collect_s": time.perf_counter() - t0, "sim_steps": cfg["steps"]}
    print(f"[{name}] dataset: {args.tasks} tasks, {cfg['steps']} simulator steps, {timing['collect_s']:.1f} s")
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "mako_train", "--data", str(data), "--out", str(folder),
                    "--preset", args.preset, "--seed", str(args.seed), "--quiet", "--tune", "none"], check=True)
    timing["train_s"] = time.perf_counter() - t0
    print(f"[{name}] trained in {timing['train_s']:.1f} s")
    timing_file.write_text(json.dumps(timing, indent=1))
    return mk.KoopmanModel.load(path), timing


def lifted(plant: ModuleType, model: mk.KoopmanModel, folder: Path) -> mk.KoopmanModel:
    """The model with the rls law's lifted model (`mako lift` on the plant's own dataset),
    added once to the file."""
    if model.lifted_operators() is not None:
        return model
    data = folder / f"{plant.SPEC.name}.npz"
    if not data.exists():
        raise SystemExit(f"[{plant.SPEC.name}] mako_rls needs {data} to lift the model (delete the folder to retrain)")
    subprocess.run([sys.executable, "-m", "mako_rs", "lift", str(model.path), "--data", str(data)], check=True)
    return mk.KoopmanModel.load(model.path)


def tuned(plant: ModuleType, model: mk.KoopmanModel, folder: Path, retune: bool) -> mk.KoopmanModel:
    """A copy of the model with its adaptation options tuned in closed loop (mk.tune_adaptation:
    both start protocols, at the training tasks, seed 1, held out from the evaluation's 0; like
    the evaluation, without the data-collection stop `done`);
    the score table goes to tuning.md."""
    import shutil

    from mako_rs.tuning import format_table

    path = folder / f"{plant.SPEC.name}_mako_tuned.safetensors"
    if retune or not path.exists():
        shutil.copyfile(model.path, path)
        t0 = time.perf_counter()
        rec = mk.tune_adaptation(mk.KoopmanModel.load(path), plant.SPEC, plant.step,
                                 [reset_for(plant, p) for p in PROTOCOLS], steps=plant.STEPS, cost=plant.cost,
                                 regulation_threshold=plant.REGULATED,
                                 progress=False)
        (folder / "tuning.md").write_text(f"chosen {rec['chosen']} in {time.perf_counter() - t0:.1f} s\n\n"
                                          + format_table(rec) + "\n")
        print(f"[{plant.SPEC.name}] tuned in {time.perf_counter() - t0:.1f} s: {rec['chosen']} "
              f"(geo-mean ratio {rec['ratio_gmean']:.3f}, worst {rec['ratio_max']:.3f})")
    return mk.KoopmanModel.load(path)


def evaluate(plant: ModuleType, model: mk.KoopmanModel, protocol: str, args: argparse.Namespace,
             opts: dict[str, Any]) -> dict[str, Any]:
    """The methods at the plant's settings from one start protocol, summarized; ``ratio`` is
    MAKO-Robust / MAKO-frozen of the medians, ``ratios`` every adaptive method's."""
    methods = tuple(args.methods)
    steps = args.steps or plant.STEPS
    t0 = time.perf_counter()
    # the training range tells the linear baselines the nominal setting (its middle: NOMINAL)
    system = mk.System(plant.SPEC, plant.step, reset_for(plant, protocol), cost=plant.cost, settings=plant.SETTINGS,
                       regulation_threshold=plant.REGULATED, train_low=[r[0] for r in plant.TRAIN_RANGE],
                       train_high=[r[1] for r in plant.TRAIN_RANGE])
    ev = mk.run_episodes(system, model, methods=methods, episodes=args.episodes, steps=steps, seed=args.seed,
                         controller=opts, progress=False)
    seconds = time.perf_counter() - t0
    rows = {(r["method"], r["setting"]): r for r in summarize(ev)}
    settings = []
    for si, th in enumerate(plant.SETTINGS):
        per = {m: {k: rows[(m, si)][k] for k in ROW_KEYS} for m in methods}
        for m in methods:
            per[m]["episode_costs"] = [e["total_cost"] for e in ev["results"][m][si]]
        frozen = per["mako_frozen"]["cost_median"]
        ratios = {m: per[m]["cost_median"] / frozen if frozen > 0 else None for m in methods if m != "mako_frozen"}
        settings.append({"params": list(th), "where": where(th, plant.NOMINAL, plant.TRAIN_RANGE),
                         "methods": per, "ratio": ratios.get("mako_robust"), "ratios": ratios})
    return {"plant": plant.SPEC.name, "protocol": protocol, "label": args.label, "controller": opts,
            "resolved_controller": ev["config"]["controllers"], "episodes": args.episodes, "steps": steps,
            "seed": args.seed, "regulation_threshold": plant.REGULATED, "param_names": list(plant.SPEC.param_names),
            "eval_s": seconds, "settings": settings}


def show(res: dict[str, Any]) -> None:
    methods = list(res["settings"][0]["methods"])
    short = {"mako_robust": "robust", "mako": "mako", "mako_frozen": "frozen", "mako_rls": "rls", "mako_auto": "auto",
             "linear_mpc": "lin_mpc"}
    names = [short.get(m, m) for m in methods]
    adaptive = [m for m in methods if m != "mako_frozen"]
    print(f"  {res['protocol']:<5} {'setting':<18}" + "".join(f"{n:>11}" for n in names)
          + "  " + " ".join(f"{short.get(m, m)}/frozen" for m in adaptive)
          + f"  collapsed {'/'.join(names)}  regulated {'/'.join(names)}")
    for s in res["settings"]:
        m = s["methods"]
        costs = "".join(f"{m[k]['cost_median']:>11.3g}" for k in methods)
        ratios = " ".join("  -  " if s["ratios"][k] is None else f"{s['ratios'][k]:5.2f}" for k in adaptive)
        coll = "/".join(str(m[k]["collapsed"]) for k in methods)
        reg = "/".join(str(m[k]["regulated_episodes"]) for k in methods)
        print(f"        {str(tuple(s['params'])) + ' ' + s['where'][:3]:<18}{costs}  {ratios}  {coll:<15}  {reg}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--plants", nargs="+", default=list(PLANTS), choices=PLANTS)
    p.add_argument("--protocols", nargs="+", default=list(PROTOCOLS), choices=PROTOCOLS)
    p.add_argument("--out", type=Path, default=Path("runs/plant_family"))
    p.add_argument("--episodes", type=int, default=5, help="per setting and method")
    p.add_argument("--steps", type=int, default=None, help="per episode (default: the plant's STEPS)")
    p.add_argument("--label", default="before", help="names the eval files: eval_<label>_<protocol>.json")
    p.add_argument("--controller", action="append", default=[], metavar="KEY=VALUE",
                   help="controller option for every controller (repeatable), e.g. alpha=1.2")
    p.add_argument("--skip-train", action="store_true", help="never train: fail when a model file is missing")
    p.add_argument("--tune", action="store_true", help="evaluate a copy of the model tuned in closed loop "
                   "(mk.tune_adaptation; reused when it exists unless --retune)")
    p.add_argument("--retune", action="store_true")
    p.add_argument("--preset", default="quick", choices=("tiny", "quick", "full"))
    p.add_argument("--tasks", type=int, default=8)
    p.add_argument("--train-windows", type=int, default=5000, help="per task")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=CHOICES,
                   help="mako_frozen among them (the ratios' reference); mako_rls lifts the model first (mako lift)")
    args = p.parse_args(argv)
    if "mako_frozen" not in args.methods:
        p.error("--methods: mako_frozen is the ratios' reference, give it too")
    opts = controller_options(args.controller)
    for name in args.plants:
        plant = load_plant(name)
        for problem in check_reachable(plant):
            print(f"warning: {problem}")
        folder = args.out / name
        model, timing = prepare(plant, folder, args)
        if args.tune or args.retune:
            model = tuned(plant, model, folder, args.retune)
        if "mako_rls" in args.methods or "mako_auto" in args.methods:
            model = lifted(plant, model, folder)
        for protocol in args.protocols:
            res = evaluate(plant, model, protocol, args, opts)
            res["timing"] = {**timing, "eval_s": res["eval_s"]}
            path = folder / f"eval_{args.label}_{protocol}.json"
            path.write_text(json.dumps(res, indent=1, default=_jsonable))
            print(f"[{name}] {protocol}: {res['eval_s']:.1f} s -> {path}")
            show(res)
    return 0


def _jsonable(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    raise TypeError(f"not JSON: {type(v).__name__}")


if __name__ == "__main__":
    raise SystemExit(main())
