"""The argument parser of the `mako` command (mako_rs.cli runs the commands): every
subcommand, its options and their argparse types (a bad value is a usage error, exit 2, one
line)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from mako_rs._plant import SYSTEMS

DEMO_SYSTEM = "cartpole"


def _settings(text: str | None) -> tuple[tuple[float, ...], ...] | None:
    """"0.1,0.5;0.15,0.75" -> ((0.1, 0.5), (0.15, 0.75)); an argparse type (bad text is a
    usage error, exit 2, one line). The count per setting is the system's (checked by
    :func:`mako_rs.cli._check_settings` once the system is known)."""
    if not text:
        return None
    out = []
    for part in text.split(";"):
        try:
            vals = [float(v) for v in part.replace(" ", "").split(",") if v]
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"bad setting {part!r}: expected numbers 'p0,p1,...', settings separated by ';'") from None
        if not vals or not all(np.isfinite(vals)):
            raise argparse.ArgumentTypeError(f"bad setting {part!r}: expected finite numbers 'p0,p1,...'")
        out.append(tuple(vals))
    if len({len(s) for s in out}) > 1:
        raise argparse.ArgumentTypeError(f"settings of different lengths {[len(s) for s in out]}: every setting "
                                         "gives every parameter")
    return tuple(out)


def _int_at_least(lo: int):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"must be >= {lo}, got {v}")
        return v

    parse.__name__ = f"integer >= {lo}"
    return parse


_POSITIVE = _int_at_least(1)
_NONNEG = _int_at_least(0)


def _existing_file(text: str) -> Path:
    p = Path(text)
    if not p.is_file():
        raise argparse.ArgumentTypeError(f"{text}: no such file")
    return p


class _Parser(argparse.ArgumentParser):
    """No abbreviated options (``--episode`` is not ``--episodes``), and a usage error as one
    line plus a pointer to ``--help`` (not the whole usage block); exit 2. The subcommands'
    parsers are of this class too (argparse builds them with the parent's class)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs["allow_abbrev"] = False
        super().__init__(*args, **kwargs)
        self.subcommands: dict[str, Any] = {}  # name -> its parser (build_parser)

    def parse_args(self, args: Any = None, namespace: Any = None) -> Any:
        """An unknown option is reported by the subcommand that was given it."""
        ns, extra = self.parse_known_args(args, namespace)
        if extra:
            self.subcommands.get(getattr(ns, "cmd", None) or "", self).error(
                f"unrecognized arguments: {' '.join(extra)}")
        return ns

    def error(self, message: str) -> Any:
        self.exit(2, f"{self.prog}: error: {message}\n(see '{self.prog} --help')\n")


def _eval_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--methods", help="comma-separated: mako_auto (the recommended controller: the model file's chosen law, mako tune), mako,mako_robust,mako_frozen,desko, mako_rls (the rls law; needs a lifted model: mako lift), a baseline (nmpc_oracle, nmpc_nominal, nmpc_adaptive, nmpc_oracle_h64, edmdc_rls) or a policy (default: the five MAKO-model methods; with --plant, desko only when --desko-model is given)")
    p.add_argument("--settings", type=_settings,
                   help='parameter settings "p0,p1;p0,p1;...", one value per parameter (default: 9-point grid + nominal)')
    p.add_argument("--episodes", type=_POSITIVE, help="episodes per setting (default 10)")
    p.add_argument("--steps", type=_POSITIVE, help="steps per episode (default: the system's episode length)")
    p.add_argument("--seed", type=_NONNEG)
    p.add_argument("--threads", type=_POSITIVE, help="parallel runs (default: all cores)")
    p.add_argument("--config", type=_existing_file,
                   help="a .toml or .json file of evaluation options, or a recorded run's config.json")
    p.add_argument("--force", action="store_true", help="overwrite results already in --out")
    p.add_argument("--mako-model", help="MAKO model file, or several comma-separated (one per seed; default: the "
                   "shipped one); {system} in a path is replaced by the system's name")
    p.add_argument("--desko-model", help="DeSKO-style model file(s), as --mako-model")
    p.add_argument("--out", default="results", help="output directory (default results/)")
    p.add_argument("--out-per-system", action="store_true", help="write into OUT/SYSTEM even for one system")
    p.add_argument("--no-noise", action="store_true", help="switch off process noise")
    p.add_argument("--solver", choices=("active_set", "clarabel"),
                   help="QP solver of every method (default active_set, Clarabel as its fallback)")
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--no-progress", action="store_true")


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="mako", description="meta-adaptive Koopman MPC")
    sub = ap.add_subparsers(dest="cmd", required=True)
    ap.subcommands = sub.choices
    pe = sub.add_parser("eval", help="closed-loop evaluation against baselines (SPEC §7)")
    pe.add_argument("system", nargs="?", help=f"{', '.join(SYSTEMS)} or all (or --plant)")
    pe.add_argument("--plant", metavar="REF",
                    help="a user's plant instead of a shipped system: 'module:object' or 'file.py:object' "
                         "(a mako_rs.System), or a plant file with SPEC, step, reset (give --mako-model)")
    _eval_args(pe)
    pd = sub.add_parser("demo", help=f"the main job on the shipped models (default system {DEMO_SYSTEM})")
    pd.add_argument("--system", default=DEMO_SYSTEM)
    _eval_args(pd)
    pg = sub.add_parser("dataset", help="generate a meta-training dataset (.npz)")
    pg.add_argument("system", choices=SYSTEMS)
    pg.add_argument("--out", required=True)
    pg.add_argument("--tasks", type=_POSITIVE)
    pg.add_argument("--train-windows", type=_POSITIVE, default=50_000)
    pg.add_argument("--val-windows", type=_POSITIVE, default=5_000)
    pg.add_argument("--test-windows", type=_POSITIVE, default=5_000)
    pg.add_argument("--seed", type=_NONNEG, default=0)
    pg.add_argument("--nominal", action="store_true", help="one task at the nominal parameters (DeSKO data)")
    pg.add_argument("--no-noise", action="store_true")
    sub.add_parser("train", help="train a model (delegates to mako-train; see mako train --help)",
                   add_help=False)
    pw = sub.add_parser("sweep", help="a grid of evaluations from SPEC.toml, locally or on Ray (docs/sweeps.md)")
    pw.add_argument("spec", type=_existing_file, help="the sweep specification (.toml or .json)")
    pw.add_argument("--out", default="results/sweep", help="output directory; a rerun finishes what is missing")
    pw.add_argument("--backend", choices=("local", "ray"), default="local")
    pw.add_argument("--address", help="Ray cluster to join (e.g. auto or ray://host:10001); default: a local Ray")
    pw.add_argument("--workers", type=_POSITIVE, help="cells at a time (local) or CPUs of a local Ray "
                    "(default: all cores)")
    pw.add_argument("--retries", type=_NONNEG, help="resubmissions of a cell lost with its worker (default 2)")
    pw.add_argument("--no-plots", action="store_true")
    pw.add_argument("--no-progress", action="store_true")
    pt = sub.add_parser("tune", help="choose a model's adaptation options in closed loop (README: When adaptation hurts)")
    pt.add_argument("model", type=_existing_file, help="the MAKO model file (.safetensors); the choice is recorded in it")
    pt.add_argument("--system", help="a shipped plant (default: the model's)")
    pt.add_argument("--plant", help="a user's plant: path/to/plant.py or package.module[:object] with SPEC, step, "
                    "RESETS or reset (and optionally cost, done, REGULATED); a done(x) there ends each tuning "
                    "episode (docs/reference/tuning.md: not the data-collection stop of the plant-family examples)")
    pt.add_argument("--replay", type=_existing_file, help="no simulator: score by the replayed prediction error on "
                    "this dataset's test episodes (weaker than closed loop)")
    pt.add_argument("--settings", type=_settings,
                    help='parameter settings "p0,p1;p0,p1" (default: training tasks and midpoints)')
    pt.add_argument("--episodes", type=_POSITIVE, help="episodes per setting, scenario and start protocol (default 3 "
                    "with --law auto, else 2)")
    pt.add_argument("--steps", type=_POSITIVE, help="steps per episode (default: shipped episode length; 200)")
    pt.add_argument("--law", choices=("auto", "robust", "nominal"), default="auto",
                    help="auto (default): choose the law itself (none, robust, rls) and its options, scored clean, "
                    "under measurement noise and after a parameter step: the recommended controller (mako_auto); "
                    "robust / nominal: the paper's law's alpha, kappa and terminal mode only")
    pt.add_argument("--seed", type=_NONNEG, default=1, help="of the episodes (default 1: held out from eval's 0)")
    pt.add_argument("--second-lift", action="store_true",
                    help="with --plant: also score every rls candidate on a second lifted fit (ridge 1e-4, on the "
                    "file's training dataset; if one wins, its fit replaces the file's): about 1.5x the time, never "
                    "chosen on the plants measured (docs/adaptation.md)")
    pt.add_argument("--full-table", action="store_true",
                    help="with --law auto: run every candidate in every scenario (default: a candidate that can no "
                    "longer be chosen, worse than 1.5x frozen somewhere or collapsing more often, is not run "
                    "further; the choice is the same)")
    pt.add_argument("--no-write", action="store_true", help="print the table only; leave the model file as it is")
    pt.add_argument("--clear", action="store_true", help="remove the file's recorded tuning (the spec's defaults "
                    "apply again) and tune nothing")
    pt.add_argument("--table", help="also write the score table (markdown) to this file")
    pt.add_argument("--no-progress", action="store_true")
    pl = sub.add_parser("lift", help="fit the rls law's lifted model [x̄; ψ(x̄); 1] into a MAKO model file")
    pl.add_argument("model", type=_existing_file, help="the MAKO model file (.safetensors); the lifted model is added to it")
    pl.add_argument("--data", type=_existing_file, help="a dataset of the model's system (.npz, docs/dataset_format.md); "
                    "default for a shipped system: SPEC §2's tasks, 5000 training windows per task, seed 0")
    pl.add_argument("--ridge", type=float, help="the fit's ridge (default: picked on the validation split)")
    pl.add_argument("--center", choices=("mean", "zero"), default="mean",
                    help="the fit's ridge pulls toward the meta-model's mean operators (default) or 0")
    pl.add_argument("--out", help="write a copy here instead of changing MODEL")
    pl.add_argument("--noise-only", action="store_true",
                    help="keep the file's lifted model and (re)measure only the estimator's process noise on the data")
    ps = sub.add_parser("simulate", help="simulate a plant under random inputs and plot it")
    ps.add_argument("system", choices=SYSTEMS)
    ps.add_argument("--steps", type=_POSITIVE, default=200)
    ps.add_argument("--seed", type=_NONNEG, default=0)
    ps.add_argument("--no-noise", action="store_true")
    ps.add_argument("--out", default="trajectory.png")
    return ap
