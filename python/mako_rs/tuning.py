"""Choosing the adaptation law's options for a model from data, judged in closed loop.

The law's step margin α, the input weight κ (``input_weight``) and the MPC's terminal mode
decide whether online adaptation helps or hurts, and the right values depend on the plant
and its model (docs/studies/adaptation_any_plant.md). :func:`tune_adaptation` runs short
closed-loop episodes for a grid of candidates at the model's training tasks and a few
interpolated settings, scores each candidate by its median cost relative to MAKO-frozen's
per setting, and picks, among the candidates that are nowhere worse than frozen and collapse
no more often, the one with the lowest geometric mean ratio. Where only logged data exists,
:func:`tune_from_replay` scores candidates by their replayed prediction error instead (a
weaker criterion: prediction error alone does not choose a law, see the docs).

The choice is written into the model file (``adaptation_tuning`` metadata, with the whole
score table), and every controller built for that model uses it as its default for the
adaptive laws; explicit options still win. MAKO-frozen, the reference, keeps the spec's
defaults.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import numpy as np

from mako_rs import lifted
from mako_rs._choice import (
    CHOICE_FILTER_SCALES,
    LIFT_CENTER,
    LIFT_RIDGE,
    SCENARIOS,
    choice_candidates,
    choose_controller,
    format_choice_table,
    gmean,
    plant_objectives,
    ratios,
)
from mako_rs._choice import TOLERANCE as CHOICE_TOLERANCE
from mako_rs._control import resolve_spec
from mako_rs._diagnose import CollapseWarning, user_stacklevel
from mako_rs._model import (  # the tuning record's names live with the model file; re-exported here
    CHOICE_KEY,
    METADATA_KEY,
    TUNED_OPTIONS,
    KoopmanModel,
    rewrite_metadata,
    tuned_options,
    tuning_record,
)
from mako_rs._plant import SYSTEMS, System, resolve_system
from mako_rs._progress import progress_bar
from mako_rs._replay import replay_table
from mako_rs._system import SystemSpec
from mako_rs.evaluation import (
    METHODS,
    EvalConfig,
    EvaluationInterrupted,
    OutOfTrainingRangeWarning,
    collapsed,
    evaluate_many,
    run_episodes,
)
from mako_rs.exceptions import ConfigError

__all__ = [  # the public names, with the model file's tuning-record readers it re-exports
    "DEFAULT_ALPHAS", "DEFAULT_INPUT_WEIGHTS", "format_choice_table", "write_choice", "METADATA_KEY", "TUNED_OPTIONS", "TuningInterrupted",
    "TuningWarning", "candidate_grid", "format_table", "plain_options", "rewrite_metadata", "tune_adaptation",
    "tune_from_replay", "tuned_options", "tuning_record", "tuning_settings", "write_tuning",
]

DEFAULT_ALPHAS = (1.1, 1.5, 1.9, 1.98, 1.995)
DEFAULT_INPUT_WEIGHTS = (1.0, 0.3)
# A candidate may be at most this much worse than frozen at any setting and stay eligible
# (the episodes are short and few: ratios move by a few per cent between seeds).
TOLERANCE = 0.02


class TuningWarning(UserWarning):
    """No candidate was as good as MAKO-frozen everywhere: adaptation hurts on this model."""


class TuningInterrupted(KeyboardInterrupt):
    """Ctrl-C during :func:`tune_adaptation`: nothing was recorded. ``finished``: candidate
    index (0 the MAKO-frozen reference) -> (median cost per setting, collapsed episodes) of
    the candidates whose episodes all finished, of ``total``; ``table``: their score rows
    (empty unless the reference finished)."""

    def __init__(self, finished: dict[int, tuple[list[float], int]], total: int) -> None:
        super().__init__(f"interrupted: {max(len(finished) - 1, 0)} of {total - 1} candidates scored")
        self.finished, self.total = finished, total
        self.table: list[dict[str, Any]] = []


def candidate_grid(spec: SystemSpec, alphas: Sequence[float] = DEFAULT_ALPHAS,
                   input_weights: Sequence[float] = DEFAULT_INPUT_WEIGHTS,
                   terminals: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """α × κ × terminal mode (the spec's, soft and hard-then-soft), the spec's own α always
    included."""
    modes = list(dict.fromkeys(terminals if terminals is not None else (spec.terminal, "soft", "hard_then_soft")))
    al = sorted({float(a) for a in alphas} | {float(spec.alpha)})
    return [{"alpha": a, "input_weight": float(k), "terminal": t} for t in modes for k in input_weights for a in al]


def tuning_settings(model: KoopmanModel, max_tasks: int = 6, extra: int = 2) -> list[tuple[float, ...]]:
    """Up to ``max_tasks`` of the model's training tasks (spread over the list), their mean
    and ``extra`` midpoints between tasks: settings the model was built for."""
    tasks = np.asarray(model.metadata.get("task_params") or [], dtype=float)
    if tasks.ndim != 2 or len(tasks) == 0:
        raise ConfigError(f"{model.path}: the model records no task_params; pass settings=[...]")
    idx = np.unique(np.linspace(0, len(tasks) - 1, min(max_tasks, len(tasks))).round().astype(int))
    out = [tuple(map(float, tasks[i])) for i in idx] + [tuple(map(float, tasks.mean(axis=0)))]
    for j in range(min(extra, len(idx) - 1)):
        out.append(tuple(map(float, (tasks[idx[j]] + tasks[idx[-1 - j]]) / 2)))
    return out


def _select(rows: list[dict[str, Any]], tol: float) -> tuple[dict[str, Any], bool]:
    """Eligible: no setting worse than the reference by more than ``tol`` and no more
    collapses; best geometric mean ratio among them, ties (within 0.5 %) to the larger α
    (the smaller step). None eligible: the least harmful (smallest worst ratio)."""
    for r in rows:
        r["eligible"] = bool(r["ratio_max"] <= 1.0 + tol and r["collapsed"] <= r["reference_collapsed"])
    ok = [r for r in rows if r["eligible"]]
    if not ok:
        return min(rows, key=lambda r: (r["ratio_max"], r["ratio_gmean"])), False
    best = min(r["ratio_gmean"] for r in ok)
    close = [r for r in ok if r["ratio_gmean"] <= best * 1.005]
    return max(close, key=lambda r: (r["candidate"]["alpha"], -r["ratio_gmean"])), True


def _row(cand: dict[str, Any], ratios: list[float], collapsed: int, reference_collapsed: int,
         **extra: Any) -> dict[str, Any]:
    """One candidate's line of the score table (closed loop or replay)."""
    return {"candidate": cand, **extra, "ratios": ratios, "ratio_max": float(max(ratios)),
            "ratio_gmean": gmean(ratios),
            "collapsed": int(collapsed), "reference_collapsed": int(reference_collapsed)}


def _score(cands: list[dict[str, Any]], costs: list[list[float]], collapses: list[int],
           ref_costs: list[float], ref_collapses: int, tol: float) -> tuple[list[dict[str, Any]], dict[str, Any], bool]:
    rows = [_row(cand, ratios(med, ref_costs), col, ref_collapses, median_cost=med)
            for cand, med, col in zip(cands, costs, collapses)]
    chosen, ok = _select(rows, tol)
    return rows, chosen, ok


def _method(law: str, options: dict[str, Any]) -> str:
    """The harness method of a candidate (its options) or of the frozen reference ({})."""
    if not options:
        return "mako_frozen"
    return next(name for name, (kind, lw) in METHODS.items() if kind == "mako" and lw == law)


def _medians_shipped(model: KoopmanModel, system: str, settings: list[tuple[float, ...]], opts: list[dict[str, Any]],
                     law: str, episodes: int, steps: int | None, seed: int, progress: bool) -> list[tuple[list[float], int]]:
    cfgs = [EvalConfig(system=system, methods=(_method(law, o),), settings=tuple(settings), episodes=episodes,
                       steps=steps, seed=seed, method_options={_method(law, o): o} if o else {})
            for o in opts]
    def medians(ev: dict[str, Any]) -> tuple[list[float], int]:
        (per,) = ev["results"].values()
        return ([float(np.median([e["total_cost"] for e in eps])) for eps in per],
                int(sum(collapsed(system, e) for eps in per for e in eps)))

    try:
        evs = evaluate_many(cfgs, progress=progress, models=[{"mako": [model]} for _ in cfgs])
    except EvaluationInterrupted as e:  # the candidates whose every run finished are kept
        raise TuningInterrupted({i: medians(ev) for i, ev in enumerate(e.partial)
                                 if all(eps for per in ev["results"].values() for eps in per)}, len(cfgs)) from None
    return [medians(ev) for ev in evs]


def _medians_python(model: KoopmanModel, system: System, resets: list[Callable[..., Any]],
                    settings: list[tuple[float, ...]], opts: list[dict[str, Any]], law: str, episodes: int, steps: int,
                    seed: int, progress: bool) -> list[tuple[list[float], int]]:
    spec, threshold = system.spec, system.regulation_threshold
    protocols = [system if r is system.reset else system.replace(reset=r) for r in resets]
    bar = progress_bar(len(opts), f"{spec.name} tuning", progress, unit="candidate")
    out: list[tuple[list[float], int]] = []
    try:
        for o in opts:
            meds, col = [], 0
            for plant in protocols:
                ev = run_episodes(plant, model, settings=settings, methods=(_method(law, o),), episodes=episodes,
                                  steps=steps, seed=seed, controller=o or None, progress=False)
                (per,) = ev["results"].values()
                meds += [float(np.median([e["total_cost"] for e in eps])) for eps in per]
                col += int(sum(collapsed(spec.name, e, threshold) for eps in per for e in eps))
            out.append((meds, col))
            bar.update(1)
    except KeyboardInterrupt:  # Ctrl-C (EvaluationInterrupted in a run): the candidates scored so far
        raise TuningInterrupted(dict(enumerate(out)), len(opts)) from None
    finally:
        bar.close()
    return out


def tune_adaptation(model: KoopmanModel, system: str | System | SystemSpec | None = None,
                    step: Callable[..., Any] | None = None,
                    reset: Callable[..., Any] | Sequence[Callable[..., Any]] | None = None, *,
                    settings: Any = None, candidates: list[dict[str, Any]] | None = None, law: str = "auto",
                    episodes: int | None = None, steps: int | None = None, cost: Any = None, done: Any = None,
                    regulation_threshold: float | None = None, seed: int = 1, tolerance: float | None = None,
                    write: bool = True, progress: bool = True, laws: Sequence[str] = ("none", "robust", "rls"),
                    scenarios: Sequence[str] = SCENARIOS, second_lift: bool = False,
                    prune: bool = True) -> dict[str, Any]:
    """Choose ``model``'s controller in closed loop: with ``law="auto"`` (default) the law
    itself among ``laws`` and its options (:mod:`mako_rs._choice`: every candidate scored
    against MAKO-frozen under ``scenarios``, clean, measurement noise and a parameter step;
    the choice is what ``Controller(model)`` and the method ``mako_auto`` run); with
    ``law="robust"`` or ``"nominal"`` the paper's law's α, κ and terminal mode only (the
    tuning the methods MAKO and MAKO-Robust use).

    ``system``: a shipped plant's name (simulated by the Rust plants; ``step``/``reset`` not
    needed), a :class:`System` (or a ``"module:object"`` reference to one: its ``step``,
    ``reset``, ``done``, ``cost`` and ``regulation_threshold``; ``reset`` may still give a
    list of start protocols), or the :class:`SystemSpec` of a user's plant with its
    ``step(x, u, θ, rng)`` and ``reset(θ, rng)`` (a list of resets: several start
    protocols, every one scored); None: the spec the model file carries, or its shipped
    plant. ``settings``: parameter
    settings (default: :func:`tuning_settings`). ``seed``: of the initial states and noise
    (default 1, so that an evaluation with its default seed 0 is held out). ``write``:
    record the choice in the model file, so that controllers of that file default to it.
    ``second_lift`` (a user's plant, ``law="auto"``): also score every ``rls`` candidate on a
    second lifted fit (``mako_rs._choice.LIFT_RIDGE`` on the file's training dataset); if one
    of those wins, its tensors replace the file's lifted model (``lifted_refit`` in the
    record). Off by default: about 1.5× the tuning time, and never chosen on the plants
    measured (Pendulum-v1, mass_spring, ball_beam: docs/adaptation.md). ``prune``
    (``law="auto"``, default on): stop running a candidate once it can no longer be chosen
    (``mako_rs._choice.choose_controller``; the same choice, its row marked
    ``pruned_after``); off, every row has every scenario's figures.

    Returns the record: ``chosen`` options (with ``law="auto"`` the law under
    ``adaptation``), ``eligible`` (False when adaptation was worse than frozen somewhere for
    every candidate), the rule and the score table. ``episodes`` per setting, scenario and
    start protocol: default 3 with ``law="auto"`` (carried over, so a bad episode's effect on
    the next is scored), else 2. ``candidates`` with ``law="auto"``: dicts with
    ``adaptation`` and options among :data:`mako_rs._model.CHOICE_OPTIONS`.

    Examples:
        ```python
        import mako_rs as mk

        model = mk.pretrained("cartpole")
        record = mk.tune_adaptation(model, candidates=[{"adaptation": "none"},
                                                       {"adaptation": "rls", "checkpoint": True}],
                                    settings=[[0.15, 0.75]], episodes=1, steps=50,
                                    write=False, progress=False)
        print(record["chosen"], record["score"])   # the law and its options; vs frozen
        paper = mk.tune_adaptation(model, law="robust", candidates=[{"alpha": 1.5}, {"alpha": 1.9}],
                                   settings=[[0.15, 0.75]], episodes=1, steps=50,
                                   write=False, progress=False)
        ```
    """
    if not isinstance(model, KoopmanModel):
        raise ConfigError(f"tune_adaptation needs a KoopmanModel, got {model!r}")
    if law not in ("auto", "robust", "nominal"):
        raise ConfigError(f"law must be 'auto', 'robust' or 'nominal', got {law!r}")
    if second_lift and law != "auto":
        raise ConfigError("second_lift needs law='auto' (it scores rls candidates)")
    if episodes is None:
        episodes = 3 if law == "auto" else 2
    if tolerance is None:  # a choice's "safe" bar (mako_rs._choice), the paper's law's eligibility
        tolerance = CHOICE_TOLERANCE if law == "auto" else TOLERANCE

    plant: System | None = None
    if isinstance(system, str) and (":" in system or system.endswith(".py")):
        system = resolve_system(system)  # a reference "module:object" / "file.py:object"
    if isinstance(system, System):
        if step is not None or cost is not None or done is not None:
            raise ConfigError("tune_adaptation(model, system): step, cost and done belong to the System "
                              "(mk.System(spec, step, reset, done, cost))")
        plant = system
        system = system.shipped or system.spec
    spec = resolve_spec(model, system)
    shipped = (plant.shipped is not None and reset is None) if plant is not None else (step is None and spec.name in SYSTEMS)
    if not shipped:
        if plant is None:
            if step is None or reset is None:
                raise ConfigError(f"{spec.name!r} is not a shipped plant: pass its step(x, u, theta, rng) and "
                                  "reset(theta, rng), or a mk.System")
            plant = System(spec, step, reset if callable(reset) else _first(reset), done=done, cost=cost)
        elif plant.reset is None and reset is None:
            raise ConfigError(f"System {plant.name!r} has no reset(theta, rng): give one (System(..., reset) or reset=)")
        if regulation_threshold is not None:
            plant = plant.with_threshold(regulation_threshold)
    th = [tuple(map(float, np.atleast_1d(s))) for s in (settings if settings is not None else tuning_settings(model))]
    resets = (list(reset) if isinstance(reset, (list, tuple)) else [reset] if reset is not None
              else [plant.reset] if plant is not None else [])
    if law == "auto":
        return _choose(model, spec, plant, shipped, resets, th, candidates, laws, scenarios, episodes, steps, seed,
                       tolerance, write, progress, second_lift, prune)
    cands = candidates if candidates is not None else candidate_grid(spec)
    for c in cands:
        bad = sorted(set(c) - set(TUNED_OPTIONS))
        if bad:
            raise ConfigError(f"candidate options {bad} cannot be tuned; valid: {', '.join(TUNED_OPTIONS)}")
    t0 = time.perf_counter()
    opts: list[dict[str, Any]] = [{}] + [dict(c) for c in cands]  # {} = the frozen reference

    with _quiet_candidates():
        try:
            if shipped:
                res = _medians_shipped(model, spec.name, th, opts, law, episodes, steps, seed, progress)
            else:
                res = _medians_python(model, plant, resets, th, opts, law, episodes, steps or 200,  # type: ignore[arg-type]
                                      seed, progress)
        except TuningInterrupted as e:
            if 0 in e.finished:
                done_ = sorted(i for i in e.finished if i > 0)
                e.table = _score([cands[i - 1] for i in done_], [e.finished[i][0] for i in done_],
                                 [e.finished[i][1] for i in done_], *e.finished[0], tolerance)[0] if done_ else []
            raise
    (ref, ref_col), rest = res[0], res[1:]
    rows, chosen, ok = _score(cands, [r[0] for r in rest], [r[1] for r in rest], ref, ref_col, tolerance)
    record = {
        "version": 1, "method": "closed_loop", "law": law, "reference": "mako_frozen",
        "rule": (f"eligible: median cost <= (1 + {tolerance}) x MAKO-frozen's at every setting and no more collapsed "
                 "episodes; chosen: the lowest geometric-mean ratio among them (ties within 0.5 % to the larger "
                 "alpha); none eligible: the smallest worst-setting ratio"),
        "chosen": dict(chosen["candidate"]), "eligible": ok, "ratio_gmean": chosen["ratio_gmean"],
        "ratio_max": chosen["ratio_max"], "settings": [list(s) for s in th], "episodes": episodes,
        "steps": steps, "seed": seed, "protocols": 1 if shipped else len(resets),
        "reference_median_cost": ref, "reference_collapsed": ref_col, "table": rows,
        "seconds": time.perf_counter() - t0,
    }
    _conclude(model, record, write)
    return record


@contextlib.contextmanager
def _quiet_candidates() -> Iterator[None]:
    """Candidates that collapse are what the score table reports; one warning per bad
    candidate would bury the result."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CollapseWarning)
        warnings.simplefilter("ignore", OutOfTrainingRangeWarning)
        yield


def _choose(model: KoopmanModel, spec: SystemSpec, plant: System | None, shipped: bool, resets: list[Any],
            settings: list[tuple[float, ...]], candidates: list[dict[str, Any]] | None, laws: Sequence[str],
            scenarios: Sequence[str], episodes: int, steps: int | None, seed: int, tolerance: float, write: bool,
            progress: bool, second_lift: bool = False, prune: bool = True) -> dict[str, Any]:
    """tune_adaptation(law="auto"): the law and its options (mako_rs._choice), recorded."""
    second = None
    not_judged: list[str] = []
    if candidates is not None:
        if any("adaptation" not in c for c in candidates):
            raise ConfigError("law='auto' chooses the law too: give each candidate its 'adaptation' "
                              "({'adaptation': 'robust', 'alpha': 1.5}, ...), or tune the paper's law alone "
                              "with law='robust'")
    # A user's plant: the noise scenario runs with the state estimator on where the file can run
    # it (its process noise), as a user with noisy sensors would (measurement_std); the shipped
    # models' choices were made and measured without it
    noise_filter = not shipped and "measurement_noise" in scenarios and bool(model.metadata.get("process_noise"))
    if candidates is None:
        objective, exact = (None, None) if shipped else plant_objectives(plant, model)
        candidates, not_judged = choice_candidates(spec, model, laws, objective=objective, exact=exact,
                                                   filter_scales=CHOICE_FILTER_SCALES if noise_filter else ())
        if second_lift and shipped:
            raise ConfigError("second_lift: only for a user's plant (the shipped models keep their fit)")
        if second_lift:
            second = _second_lift(model, not_judged)
    if not shipped and "measurement_noise" in scenarios and not noise_filter:
        not_judged.append("measurement noise with the state estimator (the file has no process_noise: "
                          "mako lift MODEL --noise-only); scored without it")
    with contextlib.ExitStack() as stack:
        lifts: dict[str, KoopmanModel] = {}
        if second is not None:  # the rls candidates again on the second lifted fit, last in the tie order
            folder = stack.enter_context(tempfile.TemporaryDirectory(prefix="mako-lift-"))
            path = os.path.join(folder, os.path.basename(str(model.path)))
            fit, info, noise = second
            lifted.write(model.path, fit, info, path, noise=noise)
            name = f"ridge {LIFT_RIDGE:g} toward {LIFT_CENTER}"
            lifts[name] = KoopmanModel.load(path)
            candidates = candidates + [{**c, "lift": name} for c in candidates if c["adaptation"] == "rls"]
        with _quiet_candidates():
            try:
                record = choose_controller(model, spec.name if shipped else plant, settings,  # type: ignore[arg-type]
                                           None if shipped else resets, candidates=candidates, not_judged=not_judged,
                                           scenarios=scenarios, episodes=episodes,
                                           steps=steps if shipped else (steps or 200), seed=seed, tolerance=tolerance,
                                           threshold=None if shipped else plant.regulation_threshold,  # type: ignore[union-attr]
                                           progress=progress, lifts=lifts, noise_filter=noise_filter,
                                           prune=prune)
            except KeyboardInterrupt:
                raise TuningInterrupted({}, len(candidates) + 1) from None
    record["noise_filter"] = noise_filter
    chosen_lift = record["chosen"].pop("lift", None)
    if chosen_lift is not None and second is not None:
        fit, info, noise = second
        record["lifted_refit"] = {"ridge": fit.ridge, "center": LIFT_CENTER, "validation_error": fit.val_error,
                                  "data": info.get("data")}
        if write:  # the chosen candidate runs on this fit: it replaces the file's
            lifted.write(model.path, fit, info, None, noise=noise)
    if write:
        write_choice(model.path, record)
    return record


def _second_lift(model: KoopmanModel, not_judged: list[str]) -> tuple[Any, dict[str, Any], dict[str, Any]] | None:
    """The second lifted fit a user's model is scored with (``LIFT_RIDGE`` toward
    ``LIFT_CENTER``, on the file's training dataset), with its write info and process noise;
    None (and a note in ``not_judged``) where the file has no lifted model, its lift is that
    fit already, or its dataset is not found."""
    if model.lifted_operators() is None:
        return None
    rec = model.metadata.get("lifted")
    try:
        rec = json.loads(rec) if isinstance(rec, str) else (rec or {})
    except ValueError:
        rec = {}
    if rec.get("ridge") == LIFT_RIDGE and rec.get("center", "mean") == LIFT_CENTER:
        return None
    data = rec.get("data")
    if not (isinstance(data, str) and os.path.isfile(data)):
        try:
            data = lifted.training_dataset(str(model.path), model)
        except ConfigError as e:
            not_judged.append(f"rls on a second lifted fit ({e})")
            return None
    arrays = lifted.load_arrays(data)
    fit = lifted.fit(model, arrays, LIFT_RIDGE, LIFT_CENTER)
    info = {"data": os.path.abspath(data), "center": LIFT_CENTER, "chosen_by": "mako tune (closed loop)"}
    return fit, info, lifted.process_noise(model, arrays, (fit.A, fit.B))


def _first(resets: Any) -> Any:
    """The first of a list of start protocols (the System's own reset; every one is scored)."""
    if not isinstance(resets, (list, tuple)) or not resets:
        raise ConfigError(f"reset must be reset(theta, rng) or a non-empty list of them, got {resets!r}")
    return resets[0]


def tune_from_replay(model: KoopmanModel, dataset: Any, *, candidates: list[dict[str, Any]] | None = None,
                     split: str = "test", tolerance: float = TOLERANCE, write: bool = True,
                     progress: bool = True) -> dict[str, Any]:
    """Tune α and κ from logged data only: the law replayed along held-out episodes from the
    mean operators, scored by the ratio of adapted to frozen 15-step prediction error per
    task, with the same rule as :func:`tune_adaptation` (no task worse than frozen). Weaker
    than closed loop: a law that predicts better can still control worse.

    ``dataset``: a dataset file (docs/dataset_format.md) or the dict
    :func:`mako_rs.load_dataset` returns.

    Examples:
        ```python
        import mako_rs as mk

        model = mk.pretrained("grn")
        data = mk.generate_dataset("grn", num_tasks=2, train_windows=100, val_windows=50,
                                   test_windows=200, progress=False)
        record = mk.tune_from_replay(model, data, write=False, progress=False,
                                     candidates=[{"alpha": 1.1, "input_weight": 1.0},
                                                 {"alpha": 1.9, "input_weight": 1.0}])
        print(record["chosen"])
        ```
    """
    spec = resolve_spec(model, None)
    cands = candidates if candidates is not None else [
        {"alpha": c["alpha"], "input_weight": c["input_weight"]} for c in candidate_grid(spec, terminals=[spec.terminal])]
    t0 = time.perf_counter()
    table = replay_table(model, dataset, cands, split=split, progress=progress)
    rows = [_row(cand, [float(v) for v in r["ratio_per_task"]], 0, 0) for cand, r in zip(cands, table)]
    chosen, ok = _select(rows, tolerance)
    record = {
        "version": 1, "method": "replay", "law": "robust", "reference": "mako_frozen",
        "rule": (f"eligible: replayed 15-step prediction error <= (1 + {tolerance}) x the mean operators' on every "
                 "task; chosen: the lowest geometric-mean ratio (ties within 0.5 % to the larger alpha)"),
        "chosen": dict(chosen["candidate"]), "eligible": ok, "ratio_gmean": chosen["ratio_gmean"],
        "ratio_max": chosen["ratio_max"], "split": split, "table": rows, "seconds": time.perf_counter() - t0,
    }
    _conclude(model, record, write)
    return record


def _conclude(model: KoopmanModel, record: dict[str, Any], write: bool) -> None:
    if not record["eligible"]:
        if record.get("method") == "replay":
            # A replayed prediction error is not closed-loop cost: on an unseen magnetic-levitation
            # plant no candidate passed here while adaptation cut the closed-loop cost ~25x.
            advice = ("this is the replayed prediction error, not control: check the law in closed loop "
                      "(mako tune MODEL --plant ..., or mako eval) before choosing adaptation='none'")
            what = "task"
        else:
            advice = "consider adaptation='none' for this model, or a better model (more tasks, data near the set point)"
            what = "setting"
        warnings.warn(
            f"{model.path}: no candidate was as good as MAKO-frozen at every {what} (best worst-{what} ratio "
            f"{record['ratio_max']:.2f}); kept the least harmful {plain_options(record['chosen'])} -- {advice}",
            TuningWarning, stacklevel=user_stacklevel())
    if write:
        write_tuning(model.path, record)


def plain_options(options: dict[str, Any]) -> str:
    """``alpha=0.3, input_weight=1, terminal=soft``: options as a message shows them."""
    return ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in options.items())


def format_table(record: dict[str, Any]) -> str:
    """The score table as markdown (chosen row marked)."""
    lines = ["| alpha | input_weight | terminal | geo-mean ratio | worst ratio | collapsed | eligible |",
             "|---|---|---|---|---|---|---|"]
    for r in record["table"]:
        c = r["candidate"]
        mark = " **chosen**" if c == record["chosen"] else ""
        lines.append(f"| {c['alpha']} | {c['input_weight']} | {c.get('terminal', '-')} | {r['ratio_gmean']:.3f} | "
                     f"{r['ratio_max']:.3f} | {r['collapsed']} (frozen {r['reference_collapsed']}) | "
                     f"{'yes' if r['eligible'] else 'no'}{mark} |")
    lines.append("\nTies: eligible rows within 0.5 % of the best geometric-mean ratio count as tied; of those the "
                 "largest alpha (the smallest step) is chosen.")
    return "\n".join(lines)


def write_tuning(path: str | os.PathLike[str], record: dict[str, Any] | None) -> None:
    """Set (or with None remove) the ``adaptation_tuning`` metadata of a model file in place:
    the safetensors header is rewritten, the tensors are copied verbatim, atomically."""
    _write_record(path, METADATA_KEY, record)


def write_choice(path: str | os.PathLike[str], record: dict[str, Any] | None) -> None:
    """Set (or with None remove) the ``controller_choice`` metadata of a model file in place
    (the recommended controller's choice; only the header is rewritten, atomically)."""
    _write_record(path, CHOICE_KEY, record)


def _write_record(path: str | os.PathLike[str], key: str, record: dict[str, Any] | None) -> None:
    def update(meta: dict[str, str]) -> None:
        if record is None:
            meta.pop(key, None)
        else:
            meta[key] = json.dumps(record, sort_keys=True, allow_nan=False)

    rewrite_metadata(path, update)

