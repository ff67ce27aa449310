"""``mako-train [SYSTEM] --data DATA.npz --out DIR [--kind mako|desko] [--preset …] …``

Trains any system from its dataset alone: SYSTEM defaults to the dataset's ``system``
(given, it must equal it). Writes DIR/{SYSTEM}_{kind}.safetensors, .json (training record)
and .png (curves). The shipped systems (cartpole, grn, reactor_separator) have fixed
presets; any other system's architecture scales with the dataset's dimensions
(mako_train.config), so ``--print-config`` needs ``--data`` for it. Any configuration value can be changed with ``--set key=value`` (dotted, e.g.
``optim.lr=1e-3``, or a bare unambiguous name, e.g. ``lr=1e-3``; ``h``/``hidden`` go to
the section of ``--kind``). ``--print-config`` shows the resolved configuration and exits.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from .config import KINDS, PRESETS, SYSTEMS, override, preset, to_dict


class _Parser(argparse.ArgumentParser):
    """As the mako command's: no abbreviated options, a usage error on one line and a
    pointer to --help (exit 2)."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n(see '{self.prog} --help')\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="mako-train",
        allow_abbrev=False,
        description="Train a MAKO (or DeSKO-style) Koopman model on a mako dataset and "
        "export it (docs/model_format.md).",
        epilog=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "system",
        nargs="?",
        default=None,
        help=f"system name (default: the dataset's); shipped: {', '.join(SYSTEMS)}",
    )
    p.add_argument("--data", type=Path, help="dataset .npz (docs/dataset_format.md)")
    p.add_argument("--out", type=Path, help="output directory")
    p.add_argument("--kind", choices=KINDS, default="mako")
    p.add_argument("--preset", choices=PRESETS, default="quick")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--epochs", type=int, default=None)
    p.add_argument("--lr", type=float, default=None, help="shorthand for --set optim.lr=…")
    p.add_argument("--device", default=None, help="auto (default), cpu, cuda, cuda:N")
    p.add_argument(
        "--set",
        dest="assignments",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config value (repeatable)",
    )
    p.add_argument("--stem", default=None, help="output file stem (default SYSTEM_KIND)")
    p.add_argument(
        "--checkpoint",
        action="store_true",
        help="also keep DIR/STEM.best.pt, updated whenever validation improves",
    )
    p.add_argument(
        "--tune",
        choices=("auto", "replay", "closed-loop", "none"),
        default="auto",
        help="after training a MAKO model, choose its adaptation options (alpha, input_weight, terminal) and "
        "record them in the file: closed loop on the Rust plant for a shipped system, else by replaying the law "
        "along the dataset's test episodes (auto, the default); none: keep the spec's defaults. Needs mako_rs",
    )
    p.add_argument(
        "--choose",
        choices=("auto", "none"),
        default="auto",
        help="after the tuning, choose the recommended controller (the law itself: none, robust or rls, and its "
        "options) in closed loop and record it in the file (auto, the default; for a shipped system: the lifted "
        "model is fitted on --data first, the rls law needs it); a dataset alone cannot judge a law, so a user's "
        "plant keeps the documented default (mako tune MODEL --plant P chooses later); none: skip",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar or epoch lines")
    p.add_argument("--print-config", action="store_true", help="print the config and exit")
    return p


def _fail(message: str, code: int) -> int:
    print(f"mako-train: {message}", file=sys.stderr)
    return code


def _one_line_warning(message: Any, category: type[Warning], filename: str, lineno: int, file: Any = None,
                      line: str | None = None) -> None:
    """Warnings on the command line as one plain line (no source location, no code line)."""
    print(f"mako-train: warning: {message}", file=sys.stderr if file is None else file)


def main(argv: list[str] | None = None) -> int:
    import warnings

    warnings.showwarning = _one_line_warning
    args = build_parser().parse_args(argv)
    if not args.print_config and (args.data is None or args.out is None):
        return _fail("--data and --out are required", 2)
    dataset = None
    if args.data is not None:
        # heavy imports after argument checking, so --help is fast
        from .data import DatasetFormatError, MakoDataset

        try:
            dataset = MakoDataset.load(args.data)
        except (OSError, DatasetFormatError) as e:
            return _fail(f"cannot read dataset: {e}", 1)
        if args.system is not None and args.system != dataset.system:
            return _fail(
                f"dataset {args.data} is for system {dataset.system!r}, not {args.system!r} "
                "(leave SYSTEM out to take the dataset's)",
                2,
            )
    system = args.system if args.system is not None else dataset.system if dataset else None
    if system is None:
        return _fail("give SYSTEM or --data DATA.npz (whose system is then used)", 2)
    if dataset is None and system not in SYSTEMS:
        return _fail(
            f"{system!r} is not a shipped system ({', '.join(SYSTEMS)}): its preset scales "
            "with its dimensions, so --print-config needs --data DATA.npz",
            2,
        )
    dims = {"n": dataset.n, "m": dataset.m} if dataset is not None else {}
    try:
        cfg = preset(system, args.preset, kind=args.kind, **dims)
    except ValueError as e:
        return _fail(str(e), 2)
    sets: dict[str, object] = {}
    if args.seed is not None:
        sets["seed"] = args.seed
    if args.epochs is not None:
        sets["epochs"] = args.epochs
    if args.lr is not None:
        sets["optim.lr"] = args.lr
    if args.device is not None:
        sets["device"] = args.device
    if args.quiet:
        sets["progress"] = False
        sets["log_every"] = 0
    try:
        cfg = override(cfg, sets)
        cfg = override(cfg, args.assignments)
    except ValueError as e:
        return _fail(str(e), 2)
    if args.print_config:
        print(json.dumps(to_dict(cfg), indent=2))
        return 0
    assert dataset is not None and args.out is not None

    stem = args.stem or f"{cfg.system}_{cfg.kind}"
    from ._output import output_lock

    try:
        # one writer of OUT/STEM.* at a time, from before the training to the last file
        with output_lock(args.out / stem, "training output"):
            return _train_and_export(args, cfg, dataset, stem)
    except OSError as e:  # busy (another mako-train writes these files) or not writable
        where = f"{e.filename}: " if e.filename else ""
        return _fail(f"{where}{e.strerror or e}", 1)


def _train_and_export(args: argparse.Namespace, cfg: Any, dataset: Any, stem: str) -> int:
    from .export import export_all
    from .trainer import train

    args.out.mkdir(parents=True, exist_ok=True)
    ckpt = args.out / f"{stem}.best.pt" if args.checkpoint else None
    if not args.quiet:
        s = dataset.summary()
        print(
            f"dataset {args.data}: {s['system']} n={s['n']} m={s['m']} N={s['num_tasks']} "
            f"train/val/test windows {s['train_windows']}/{s['val_windows']}/{s['test_windows']}"
        )
    try:
        result = train(cfg, dataset, checkpoint_path=ckpt)
    except ValueError as e:
        return _fail(str(e), 1)
    paths = export_all(result, args.out, stem)
    mt = result.metrics
    print(
        f"best epoch {mt['best_epoch']}: val_pred {mt['best_val_pred']:.4e}  "
        f"test_pred {mt['best_test_pred']:.4e}  ({mt['epochs']} epochs, "
        f"{mt['seconds_per_epoch']:.1f} s/epoch on {mt['device']})"
    )
    for kind, path in paths.items():
        print(f"wrote {kind}: {path}")
    if cfg.kind == "mako" and args.tune != "none":
        _tune(paths["model"], args.data, args.tune, args.quiet)
    if cfg.kind == "mako" and args.choose != "none":
        _choose(paths["model"], args.data, args.quiet)
    return 0


def _choose(model_path: Path, data: Path, quiet: bool) -> None:
    """The recommended controller for the new model (mako_rs tune_adaptation(law="auto")),
    recorded in the file, where a simulator exists (a shipped system); else say what could
    not be judged."""
    try:
        import mako_rs as mk
        from mako_rs import lifted
    except ImportError:
        print("note: mako_rs is not installed, so no controller was chosen (mako tune MODEL later)")
        return
    model = mk.KoopmanModel.load(model_path)
    if model.system not in mk.SYSTEMS:
        print(f"note: {model.system} has no simulator here: from logged data alone none of the laws (none, robust, "
              f"rls) can be judged in closed loop, so the recommended controller is the documented default "
              f"{mk.default_choice(model)} (mako tune {model_path} --plant PLANT chooses it in closed loop)")
        return
    try:
        if model.lifted_operators() is None:
            arrays = lifted.load_arrays(data)  # read once for the fit and the process noise
            fit = lifted.fit(model, arrays)
            lifted.write(model_path, fit, {"data": str(data)}, noise=lifted.process_noise(model, arrays, (fit.A, fit.B)))
            model = mk.KoopmanModel.load(model_path)
        rec = mk.tune_adaptation(model, progress=not quiet)
    except (mk.exceptions.MakoError, AttributeError) as e:  # the model is written: keep it
        print(f"note: no controller was chosen ({e}); the documented default applies (mako tune MODEL later)")
        return
    print(f"controller chosen (closed loop, {len(rec['table'])} candidates, {rec['seconds']:.1f} s): {rec['chosen']}, "
          f"score {rec['score']:.3f} against frozen, worst {rec['ratio_max']:.3f}; recorded in {model_path}")


def _tune(model_path: Path, data: Path, how: str, quiet: bool) -> None:
    """The adaptation law's options for the new model (mako_rs.tuning), recorded in the file."""
    try:
        import warnings

        import mako_rs as mk
        from mako_rs.tuning import TuningWarning, tune_adaptation, tune_from_replay, write_tuning
    except ImportError:
        print("note: mako_rs is not installed, so the adaptation options were not tuned (mako tune MODEL later)")
        return
    model = mk.KoopmanModel.load(model_path)
    try:
        # the record is written below, and only for a candidate the tuning judged eligible
        # (its own "kept the least harmful" warning would say the opposite of what happens)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", TuningWarning)
            if how == "closed-loop" or (how == "auto" and model.system in mk.SYSTEMS):
                rec = tune_adaptation(model, law="robust", progress=not quiet, write=False)
            else:
                rec = tune_from_replay(model, data, progress=not quiet, write=False)
    except (mk.exceptions.MakoError, AttributeError) as e:  # the model is written: keep it
        print(f"note: the adaptation options were not tuned ({e}); the spec's defaults apply (mako tune MODEL later)")
        return
    summary = (f"({rec['method']}, {len(rec['table'])} candidates, {rec['seconds']:.1f} s): best {rec['chosen']}, "
               f"geometric-mean ratio to frozen {rec['ratio_gmean']:.3f}, worst {rec['ratio_max']:.3f}")
    if not rec["eligible"]:
        print(f"adaptation not tuned {summary}: no candidate was as good as frozen everywhere, so nothing is "
              f"recorded and the spec's defaults apply; check the law in closed loop (mako tune {model_path} "
              "--plant ...)")
        return
    write_tuning(model_path, rec)
    print(f"adaptation tuned {summary}; recorded in {model_path}")


if __name__ == "__main__":
    raise SystemExit(main())
