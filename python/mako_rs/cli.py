"""The `mako` command: eval (the main job), demo, dataset, train, tune, simulate, sweep (the
argument parser: mako_rs._cli_args).

A little over 400 lines on purpose: one short function per command and the helpers they
share (the output checks, the summary), which read best together."""

from __future__ import annotations

import argparse
import contextlib
import inspect
import json
import os
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from mako_rs import lifted
from mako_rs._arrays import ensure_writable_dir
from mako_rs._atomic import atomic_file, output_lock
from mako_rs._cli_args import DEMO_SYSTEM, build_parser
from mako_rs._control import default_choice, resolve_spec
from mako_rs._dataset import generate_dataset
from mako_rs._model import KoopmanModel, controller_choice
from mako_rs._plant import (
    SYSTEMS,
    Plant,
    System,
    load_reference,
    resolve_system,
    split_reference,
    system_info,
)
from mako_rs.evaluation import (
    EvaluationInterrupted,
    check_settings,
    config_from_dict,
    evaluate_many,
    finite_stat,
    load_config_file,
    method_label,
    method_summary,
    summarize,
)
from mako_rs.exceptions import ConfigError, MakoError
from mako_rs.report import write_results
from mako_rs.sweep import SweepInterrupted, sweep
from mako_rs.tuning import (
    TuningInterrupted,
    format_choice_table,
    format_table,
    plain_options,
    tune_adaptation,
    tune_from_replay,
    tuning_record,
    write_choice,
    write_tuning,
)


def _check_settings(system: Any, settings: Any) -> None:
    """--settings against the system's parameter count, before any work."""
    if settings:
        try:
            check_settings(resolve_system(system), settings)
        except MakoError as e:
            raise MakoError(f"--settings: {e}") from None


def _prepare_out(out: Path, force: bool) -> None:
    """Fail before any work if the results cannot be written or would overwrite a run."""
    if out.exists() and not out.is_dir():
        raise MakoError(f"--out {out}: exists and is not a directory")
    if out.is_dir() and any(out.glob("**/report.md")) and not force:
        raise MakoError(f"--out {out}: already holds results (report.md); use --force to overwrite or "
                        "choose another --out")
    try:  # probed beside it: the results folder itself is only ever replaced whole (mako_rs._atomic)
        ensure_writable_dir(out.absolute().parent)
        if out.is_dir() and not os.access(out, os.W_OK | os.X_OK):
            raise PermissionError(13, "Permission denied", str(out))
    except OSError as e:
        raise OSError(e.errno, f"cannot write results: {e.strerror}", str(out)) from None


def _plots_available(wanted: bool) -> bool:
    if not wanted:
        return False
    try:
        # lazy: matplotlib is optional (the plot extra)
        import matplotlib  # noqa: F401
    except ImportError:
        print("mako: matplotlib is not installed: writing tables without figures "
              "(pip install 'mako-rs[plot]' for the figures, or pass --no-plots)", file=sys.stderr)
        return False
    return True


def _eval_config(system: str, args: argparse.Namespace) -> Any:
    """The EvalConfig of ``mako eval``: the --config file's table, the flags layered onto it,
    then one normalization and check (``config_from_dict``, as for a sweep cell or a
    recorded config.json)."""
    opts: dict[str, Any] = {}
    if args.config:
        try:
            loaded = load_config_file(args.config)
        except ValueError as e:  # JSON/TOML syntax
            raise MakoError(f"--config {args.config}: not a valid config file ({e})") from None
        if not isinstance(loaded, dict):
            raise MakoError(f"--config {args.config}: expected a table of evaluation options")
        opts.update(loaded)
    if args.methods:
        opts["methods"] = [m.strip() for m in args.methods.split(",") if m.strip()]
    if args.settings:
        opts["settings"] = args.settings
    for key in ("episodes", "steps", "seed", "threads"):
        if getattr(args, key) is not None:
            opts[key] = getattr(args, key)
    if args.no_noise:
        opts["noise"] = False
    if args.solver and isinstance(opts.get("controller", {}), dict):  # not a table: refused below
        opts["controller"] = {**opts.get("controller", {}), "solver": args.solver}
    models = opts.get("models", {})
    if isinstance(models, dict):  # not a table: refused below
        models = dict(models)
        for kind, given in (("mako", args.mako_model), ("desko", args.desko_model)):
            if given:
                # "{system}" in a path stands for the system being evaluated (for `eval all`).
                paths = [p.replace("{system}", system) for p in given.split(",") if p]
                models[kind] = paths[0] if len(paths) == 1 else paths
        opts["models"] = models
    if "methods" not in opts and system not in SYSTEMS and not (isinstance(models, dict) and models.get("desko")):
        # a user's plant has no shipped DeSKO-style model: the MAKO methods unless one is given
        opts["methods"] = ["mako_auto", "mako", "mako_robust", "mako_frozen"]
    opts["system"] = system  # the command line's (or the one the file names, see cmd_eval)
    try:  # every key, every field's type and range, before any file is written
        return config_from_dict(opts)
    except MakoError as e:
        if not args.config:
            raise
        raise type(e)(f"--config {args.config}: {e}") from None


def cmd_eval(args: argparse.Namespace) -> int:
    if args.config and not args.system and not args.plant:  # the system the config names
        named = load_config_file(args.config).get("system")
        if isinstance(named, str):
            args.system, args.plant = (named, None) if named in SYSTEMS or named == "all" else (None, named)
    if args.plant:
        if args.system:
            raise MakoError(f"give a shipped system ({args.system!r}) or --plant, not both")
        systems = [args.plant]
    elif not args.system:
        raise MakoError(f"give a system ({', '.join(SYSTEMS)} or all) or --plant REF")
    else:
        systems = list(SYSTEMS) if args.system == "all" else [args.system]
    for s in systems:
        if s not in SYSTEMS and not args.plant:
            raise MakoError(f"unknown system {s!r}; valid systems are {', '.join(SYSTEMS)} or all")
    out_root = Path(args.out)
    cfgs = [_eval_config(system, args) for system in systems]
    for c in cfgs:
        c.resolved_system()  # a bad --plant reference: one line, before any file is written
        _check_settings(c.system, args.settings)
    _prepare_out(out_root, args.force)
    per_system = len(systems) > 1 or args.out_per_system
    with contextlib.ExitStack() as locks:
        # one writer at a time, before any work: --out and each system's folder in it
        locks.enter_context(output_lock(out_root, "results folder"))
        if per_system:
            for c in cfgs:
                locks.enter_context(output_lock(out_root / c.system, "results folder"))
        return _run_eval(args, cfgs, out_root, per_system)


def _run_eval(args: argparse.Namespace, cfgs: list[Any], out_root: Path, per_system: bool) -> int:
    plots = _plots_available(not args.no_plots)
    interrupted = None
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        try:
            evs = evaluate_many(cfgs, progress=not args.no_progress)
        except EvaluationInterrupted as e:
            evs, interrupted = e.partial, e
    written = []
    for ev in evs:
        system = ev["config"]["system"]
        out = out_root / system if per_system else out_root
        # each folder replaced as a whole (mako_rs._atomic); an interrupted run's episodes
        # beside the earlier results (OUT.interrupted-<time>) when the folder held some
        report = write_results(ev, out, plots=plots and interrupted is None, force=args.force)
        written.append(report.parent)
        print(f"{system}: report written to {report}")
        _print_summary(ev)
    if interrupted is not None:
        where = ", ".join(str(w) for w in written) if written else str(out_root)
        print(f"mako: interrupted: {interrupted.done} of {interrupted.total} runs finished; "
              f"their episodes are in {where}", file=sys.stderr)
        return 130
    return 0


def _print_summary(ev: dict[str, Any]) -> None:
    """Per method: cumulative cost over the episodes that ended finite (and how many did
    not), settings regulated, collapsed episodes, step time."""
    rows = summarize(ev)
    for m in ev["results"]:
        rs = [r for r in rows if r["method"] == m]
        ms = method_summary(ev, m)
        judged = [r["regulated"] for r in rs if r["regulated"] is not None]
        regulated = f"{sum(judged):2d}/{len(rs)}" if judged else " —"
        print(f"  {method_label(m):<12} cumulative cost median {ms['median_cost']:9.4g} mean {ms['mean_cost']:9.4g}"
              + (f" (diverged {ms['diverged']})" if ms["diverged"] else "")
              + f"   settings regulated {regulated}"
              f"   collapsed {ms['collapsed']}/{ms['episodes']}"
              f"   step time median {finite_stat(np.median, [r['t_median_ms'] for r in rs]):.3f} ms")


def cmd_demo(args: argparse.Namespace) -> int:
    args.system = args.system or DEMO_SYSTEM
    args.plant = None  # the demo runs a shipped system
    return cmd_eval(args)


def cmd_dataset(args: argparse.Namespace) -> int:
    nominal = None
    if args.nominal:
        nominal = [list(system_info(args.system).nominal_params)]
    d = generate_dataset(args.system, args.out, num_tasks=args.tasks, train_windows=args.train_windows,
                         val_windows=args.val_windows, test_windows=args.test_windows, seed=args.seed,
                         task_params=nominal, noise=not args.no_noise)
    cfg = json.loads(str(d["config"]))
    n_windows = sum(len(d[f"{s}_windows"]) for s in ("train", "val", "test"))
    print(f"{args.out}: {cfg['num_tasks']} tasks, {n_windows} windows in {cfg['generation_seconds']:.2f} s "
          f"({n_windows / cfg['generation_seconds']:.3g} windows/s)")
    return 0


def cmd_train(args: argparse.Namespace, rest: list[str]) -> int:
    try:
        # lazy: mako-train (torch) is a separate, optional package
        from mako_train.cli import main as train_main
    except ImportError:
        print("mako: error: training needs the training package mako-train (PyTorch), which is not part "
              "of the mako-rs wheel: from a clone of the repository, pip install ./training", file=sys.stderr)
        return 2
    return int(train_main(rest) or 0)


def cmd_simulate(args: argparse.Namespace) -> int:
    try:
        import matplotlib  # lazy: matplotlib is optional
    except ImportError:
        raise MakoError("mako simulate draws a figure and needs matplotlib: pip install 'mako-rs[plot]'") from None
    p = Plant(args.system, noise=not args.no_noise, seed=args.seed)
    rng = np.random.default_rng(args.seed)
    x0 = p.sample_initial_state(args.seed)
    U = rng.uniform(p.u_low, p.u_high, size=(args.steps, p.m))
    X = p.simulate(x0, U)
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: matplotlib is optional

    fig, axes = plt.subplots(p.n, 1, figsize=(7, 1.3 * p.n + 0.5), sharex=True)
    for i, ax in enumerate(np.atleast_1d(axes)):
        ax.plot(X[:, i])
        ax.set_ylabel(p.info.state_names[i], fontsize=8)
    fig.suptitle(f"{args.system}: random inputs from a reset state")
    fig.tight_layout()
    fig.savefig(args.out, dpi=100)
    print(f"trajectory plot written to {args.out}")
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    try:
        res = sweep(args.spec, out=args.out, backend=args.backend, address=args.address, workers=args.workers,
                    retries=args.retries, progress=not args.no_progress, plots=_plots_available(not args.no_plots))
    except SweepInterrupted as e:
        print(f"mako: interrupted: {len(e.outcome.finished)} cells finished in this run and are kept in "
              f"{args.out}; run the same command again to finish the others", file=sys.stderr)
        return 130
    print(f"sweep: {res['cells']} cells ({res['ran']} run now, {res['skipped']} already finished) in "
          f"{res['wall_seconds']:.1f} s; report written to {res['report']}")
    if res["unfinished"]:
        print(f"mako: {len(res['unfinished'])} cell(s) failed (listed in {Path(args.out) / 'failed.json'}); "
              "run the same command again to retry them", file=sys.stderr)
        for err in list(res["unfinished"].values())[:3]:
            print(f"  {err}", file=sys.stderr)
        return 1
    return 0


def load_plant(text: str, model: KoopmanModel) -> tuple[System, list[Any]]:
    """A user's plant from ``path/to/plant.py`` or ``package.module``, optionally ``:object``
    (an object with the same attributes, a mako_rs.System, or a function returning one;
    a module without ``SPEC``: its ``SYSTEM``), resolved by the one reference loader
    (:func:`mako_rs._plant.load_reference`): ``SPEC`` (a SystemSpec), ``step(x, u, theta, rng)``,
    ``RESETS`` (a list of ``reset(theta, rng)``, one per start protocol), else
    ``reset_rest``/``reset_near``, else ``reset``, and
    optionally ``cost(x, u)``, ``done(x)`` and ``REGULATED`` (the regulation threshold).

    Returns the plant as a :class:`System` for ``model`` (``SPEC`` may also name a shipped
    plant's spec; its ``reset`` the first start protocol) and the start protocols (every one
    is scored)."""
    obj: Any = load_reference(text, "--plant")
    has_spec = lambda o: getattr(o, "SPEC", None) is not None or getattr(o, "spec", None) is not None
    if inspect.ismodule(obj) and not has_spec(obj) and isinstance(getattr(obj, "SYSTEM", None), System):
        obj = obj.SYSTEM
    elif split_reference(text)[1] and callable(obj) and not inspect.ismodule(obj) and not has_spec(obj):
        obj = obj()  # a function returning the plant
    get = lambda *names: next((getattr(obj, n) for n in names if hasattr(obj, n)), None)
    spec, step, resets = get("SPEC", "spec"), get("step"), get("RESETS", "resets")
    if resets is None:  # start protocols reset_rest / reset_near, else the one reset
        protocols = [getattr(obj, f"reset_{p}") for p in ("rest", "near") if hasattr(obj, f"reset_{p}")]
        resets = protocols or ([get("reset")] if get("reset") is not None else None)
    missing = [k for k, v in (("spec", spec), ("step", step), ("resets", resets)) if v is None]
    if missing:
        raise MakoError(f"--plant {text}: needs SPEC, step and RESETS or reset; missing {', '.join(missing)}")
    resets = list(resets)
    if not resets:  # the message of tune_adaptation(reset=[])
        raise ConfigError(f"reset must be reset(theta, rng) or a non-empty list of them, got {resets!r}")
    system = System(resolve_spec(model, spec), step, resets[0], done=get("done"), cost=get("cost"),
                    regulation_threshold=get("REGULATED", "regulation_threshold"))
    return system, resets


def cmd_lift(args: argparse.Namespace) -> int:
    """mako lift MODEL [--data D] [--ridge R] [--out O]: the rls law's lifted model (mako_rs.lifted)."""
    model = KoopmanModel.load(args.model)
    info: dict[str, Any] = {}
    if args.data:
        data: Any = args.data
        info["data"] = os.path.abspath(args.data)
    elif model.system in SYSTEMS:
        print(f"mako lift: generating {model.system} data ({lifted.TRAIN_WINDOWS} training windows per task, "
              "seed 0)", file=sys.stderr)
        data = lifted.default_dataset(model.system)
        info["data"] = {"generated": model.system, "num_tasks": len(data["task_params"]),
                        "train_windows": lifted.TRAIN_WINDOWS, "seed": 0}
    else:
        data = lifted.training_dataset(args.model, model)
        print(f"mako lift: the dataset of {args.model}'s training record: {data}", file=sys.stderr)
        info["data"] = os.path.abspath(data)
    if args.noise_only:
        if args.ridge is not None:
            raise MakoError("--noise-only keeps the file's lifted model: --ridge has nothing to fit")
        noise = lifted.write_process_noise(args.model, data, args.out)
        print(f"{args.out or args.model}: process noise (one-step residual RMS, normalized) mean "
              f"{np.round(noise['mean'], 4).tolist()}" + (f", lifted {np.round(noise['lifted'], 4).tolist()}"
                                                         if "lifted" in noise else ""))
        return 0
    data = lifted.load_arrays(data)  # read once: the fit and the process noise use the same pairs
    fit = lifted.fit(model, data, args.ridge, args.center)
    info["center"] = args.center
    lifted.write(args.model, fit, info, args.out, noise=lifted.process_noise(model, data, (fit.A, fit.B)))
    print(f"{args.out or args.model}: lifted model p = {fit.A.shape[0]} (ridge {fit.ridge:g}, "
          f"validation 15-step error {fit.val_error:.3g}, {fit.pairs} pairs)")
    return 0


def cmd_tune(args: argparse.Namespace) -> int:
    if args.table and Path(args.table).is_dir():
        raise MakoError(f"--table {args.table}: is a directory (give the markdown file to write)")
    with contextlib.ExitStack() as locks:
        # one writer at a time, before any work: the model file (its tuning is rewritten)
        # and the --table file
        if not args.no_write or args.clear:
            locks.enter_context(output_lock(args.model, "model file"))
        if args.table:
            locks.enter_context(output_lock(args.table, "table"))
        return _run_tune(args)


def _run_tune(args: argparse.Namespace) -> int:
    model = KoopmanModel.load(args.model)
    if args.clear:
        if args.no_write or args.plant or args.replay:
            raise MakoError("--clear removes the recorded tuning and tunes nothing: give it alone")
        rec, choice = tuning_record(model), controller_choice(model)
        write_tuning(args.model, None)
        write_choice(args.model, None)
        print(f"{args.model}: " + ("no tuning was recorded" if rec is None else
                                   f"removed the tuning ({plain_options(rec.get('chosen', {}))}, {rec.get('method')})")
              + "; the spec's defaults apply")
        if choice is not None:
            print(f"{args.model}: removed the controller choice ({plain_options(choice['chosen'])}); the recommended "
                  f"controller is the default {plain_options(default_choice(model))} again")
        return 0
    settings = None if args.settings is None else [list(s) for s in args.settings]
    try:
        if args.replay:
            rec = tune_from_replay(model, args.replay, write=not args.no_write, progress=not args.no_progress)
            print("mako: logged data tune the paper's law by its prediction error only; the law itself (none, robust, "
                  "rls) cannot be judged without the plant, so the recommended controller keeps "
                  + ("the file's choice" if controller_choice(model) else
                     f"the default {plain_options(default_choice(model))}")
                  + " (mako tune MODEL --plant P chooses it in closed loop)", file=sys.stderr)
        elif args.plant:
            plant, resets = load_plant(args.plant, model)
            rec = tune_adaptation(model, plant, reset=resets, settings=settings, law=args.law, episodes=args.episodes,
                                  steps=args.steps, seed=args.seed, write=not args.no_write,
                                  progress=not args.no_progress, second_lift=args.second_lift,
                                  prune=not args.full_table)
        else:
            if args.second_lift:
                raise MakoError("--second-lift: only with --plant (a user's plant; the shipped models keep their fit)")
            rec = tune_adaptation(model, args.system, settings=settings, law=args.law, episodes=args.episodes,
                                  steps=args.steps, seed=args.seed, write=not args.no_write,
                                  progress=not args.no_progress, prune=not args.full_table)
    except TuningInterrupted as e:  # the finished candidates' scores, nothing recorded or written
        if e.table:
            print(format_table({"table": e.table, "chosen": None}))
        print(f"mako: {e}; nothing recorded in {args.model}" + (f" nor written to {args.table}" if args.table else ""),
              file=sys.stderr)
        return 130
    auto = rec.get("version") == 2
    table = format_choice_table(rec) if auto else format_table(rec)
    print(table)
    for what in rec.get("not_judged", []):
        print(f"mako: not judged: {what}", file=sys.stderr)
    score = (f"score (geometric mean over {', '.join(rec['scenarios'])}) {rec['score']:.3f}" if auto
             else f"geometric-mean ratio to MAKO-frozen {rec['ratio_gmean']:.3f}")
    print(f"\nchosen {plain_options(rec['chosen'])} ({rec['method']}, {len(rec['table'])} candidates, {rec['seconds']:.1f} s): "
          f"{score}, worst {rec['ratio_max']:.3f}"
          + ("" if rec["eligible"] else " -- NO candidate was as good as frozen everywhere")
          + ("" if args.no_write else f"; recorded in {args.model}"))
    if args.table:
        with atomic_file(args.table, suffix=Path(args.table).suffix) as tmp:  # whole or absent
            tmp.write_text(table + "\n")
    return 0


def _one_line_warning(message: Any, category: type[Warning], filename: str, lineno: int, file: Any = None,
                      line: str | None = None) -> None:
    """Warnings on the command line as one plain line (no source location, no code line)."""
    print(f"mako: warning: {message}", file=sys.stderr if file is None else file)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    warnings.showwarning = _one_line_warning
    if "" not in sys.path and os.getcwd() not in sys.path:
        # a reference 'package.module:object' finds the current folder's packages, as under
        # `python -m mako_rs` (last: it shadows nothing installed)
        sys.path.append(os.getcwd())
    if argv and argv[0] == "train":
        return cmd_train(argparse.Namespace(), argv[1:])
    args = build_parser().parse_args(argv)
    try:
        return {"eval": cmd_eval, "demo": cmd_demo, "dataset": cmd_dataset, "simulate": cmd_simulate,
                "sweep": cmd_sweep, "tune": cmd_tune, "lift": cmd_lift}[args.cmd](args)
    except OSError as e:  # I/O (MakoIOError included, before MakoError): the path and the reason, exit 1
        where = f"{e.filename}: " if e.filename else ""
        print(f"mako: error: {where}{e.strerror or e}", file=sys.stderr)
        return 1
    except MakoError as e:  # bad input: one line, exit 2
        print(f"mako: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("mako: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
