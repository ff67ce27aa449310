"""The recommended controller: a model's adaptation law and its options, chosen in closed loop.

No law is right on every plant (docs/studies/adaptation_law.md): the least-squares law on the
lifted model wins on the GRN and the reactor, the paper's robust law on some plants of the
family, and on others adaptation is best left off. :func:`choose_controller` (``mako tune``,
``tune_adaptation(law="auto")``) runs every candidate law with its options — none
(MAKO-frozen, the reference), the robust law over α and κ, and ``rls`` over its prior
strength, each with the carry-over checkpoint — against MAKO-frozen on the same seeded
episodes: clean, under measurement noise and after a parameter step, from every start
protocol the plant has, over several carried-over episodes per setting. Each candidate's
score is the geometric mean over the scenarios of each scenario's geometric-mean ratio to
frozen. A candidate is *eligible* when it collapses no more often than frozen and is nowhere
worse than ``WORST`` (1.5) × frozen, and *safe* when it is also nowhere worse than
``1 + tolerance`` (1.05) × frozen. The choice is the safe candidate with the lowest score,
unless an eligible one scores at most ``GAIN`` (0.5) × that: then the eligible one with the
lowest score. Ties (within 0.5 %) go to the earlier candidate in the list (none, then robust
from the larger α, then rls from the larger prior, then the plant-objective ones). For a user's plant with a stage cost,
the candidates include ``none`` and ``rls`` again with the plant's own cost as the MPC's state
weights (:func:`plant_objective`), and those ``rls`` ones with the Riccati terminal cost
(``terminal_cost="riccati"``); then ``rls`` with a weak prior (``CHOICE_SMALL_PRIORS``) and
the plant's *exact* objective (:func:`plant_exact_objective`: its state and input weights
unscaled, a tiny Δu weight) with the Riccati cost, and, where the noise scenario runs the
state estimator, those again with its process-noise scale at ``CHOICE_FILTER_SCALES`` (only
their noise scenario is run: the others run no filter); then, where the file's dataset is found,
every ``rls`` candidate again on a second lifted fit (``lift``: the plain least-squares fit
at ``LIFT_RIDGE``, ``mako_rs.tuning``), whose tensors replace the file's when it is chosen.
``none`` is always safe, so a model where
adaptation hurts everywhere is given no adaptation. Why the second tier: on the reactor
every adaptive candidate loses 10-20 % to frozen at one of the nine tuning settings of three
short episodes while costing a fifth of frozen overall (docs/studies/adaptation_law.md).

The choice goes into the model file (``controller_choice`` metadata, with its score table);
``Controller(model)`` and the method ``mako_auto`` (``RECOMMENDED``) use it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from mako_rs._loop import cost_quadratic_form
from mako_rs._model import CHOICE_OPTIONS, KoopmanModel
from mako_rs._plant import System
from mako_rs.evaluation import METHODS, EvalConfig, EvaluationInterrupted, collapsed, evaluate_many
from mako_rs.exceptions import ConfigError

SCENARIOS = ("clean", "measurement_noise", "param_step")
SIGMA = 0.05  # measurement noise, a fraction of each state's scale (docs/scenarios.md)
# α = 1.5 and 1.1 were candidates too; never chosen on the shipped files, the most harmful
# under noise (cartpole 7.3x frozen), and dropping them keeps the reactor's choice under 5
# minutes on 2 cores (322 s with 1.5): docs/studies/adaptation_law.md
CHOICE_ALPHAS = (1.9,)
CHOICE_INPUT_WEIGHTS = (1.0, 0.3)
CHOICE_PRIOR_SAMPLES = (300.0, 100.0)
# With the plant's exact objective (a user's plant with a cost): a weak prior lets the law
# fit the plant near the set point within an episode (Pendulum-v1: docs/own_system.md)
CHOICE_SMALL_PRIORS = (10.0, 3.0)
# The second lifted fit a user's plant is scored with: the plain fit at a small ridge. The
# lift's own ridge is picked by 15-step open-loop prediction, which on an unstable plant
# with closed-loop data favours a damped model (Pendulum-v1: ρ = 10, A₁₁ 0.80 for 1.04)
LIFT_RIDGE = 1e-4
LIFT_CENTER = "zero"
TIE = 0.005
# Measurement noise's harm builds up over carried-over episodes: at 3 episodes per setting the
# shipped cartpole's robust law looked 1.014x frozen under noise, at 6 1.14x (the SPEC §7
# grid: 1.10x). The noise scenario runs this many times the episodes of the others.
NOISE_EPISODES = 2
# With the state estimator in the noise scenario (a user's plant with process noise), the
# exact-objective candidates are scored again with the filter's process-noise scale at these
# values (the default 10 was measured on the shipped plants). Their other scenarios run no
# filter, so they are not run again: the base candidate's cells are theirs. Thermal: the
# exact objective's worst noisy cell 1.056x frozen at 10, 1.000x at 1 (docs/studies/adaptation_any_plant.md)
CHOICE_FILTER_SCALES = (1.0,)
FILTER_KEY = "process_noise_scale"
# The rule's bounds (module docs): "safe" is nowhere worse than frozen by more than TOLERANCE;
# a candidate worse than WORST x frozen anywhere, or collapsing more often, is never chosen;
# one that is not safe is chosen only when its score is at most GAIN x the best safe one's.
TOLERANCE = 0.05
WORST = 1.5
GAIN = 0.5


def _cost_form(system: Any, model: KoopmanModel) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """A user's System's stage cost as a quadratic form at the set point
    (``mako_rs._loop.cost_quadratic_form``, physical units) with the model's x_std and u_std;
    None for a shipped plant, a System without a cost, or a cost that cannot be evaluated
    off its trajectory."""
    cost = getattr(system, "cost", None)
    if cost is None or getattr(system, "shipped", None):
        return None
    spec = system.spec
    sx, su = np.asarray(model.x_std, dtype=float), np.asarray(model.u_std, dtype=float)
    lo, hi = np.asarray(spec.u_low, dtype=float), np.asarray(spec.u_high, dtype=float)
    u0 = np.asarray(spec.u_ref, dtype=float) if spec.u_ref is not None else (lo + hi) / 2
    try:
        return cost_quadratic_form(cost, np.asarray(spec.x_ref, dtype=float), u0, sx, su), sx, su
    except Exception:  # no such candidate
        return None


def plant_objective(system: Any, model: KoopmanModel) -> dict[str, Any] | None:
    """The MPC weights ``{"q": [...]}`` that make its state cost the plant's own stage cost
    (a user's System with a ``cost``): the diagonal of the cost's quadratic form at the set
    point (``mako_rs._loop.cost_quadratic_form``) in normalized coordinates (× x_std²),
    scaled to the spec's Σq so that the spec's r keeps its balance. None when the System has
    no cost or the form weighs no state."""
    return plant_objectives(system, model)[0]


def plant_exact_objective(system: Any, model: KoopmanModel) -> dict[str, Any] | None:
    """The MPC objective that is the plant's own stage cost (a user's System with a
    ``cost``): the diagonal of its quadratic form at the set point in normalized coordinates,
    unscaled, as the state weights ``q`` and the input's own weights ``input_cost``, and a
    Δu weight ``r`` a thousandth of the smallest of them (the MPC needs R > 0). None when
    the System has no cost or the form weighs no state."""
    return plant_objectives(system, model)[1]


def plant_objectives(system: Any, model: KoopmanModel) -> tuple[dict[str, Any] | None, dict[str, Any] | None]:
    """Both of :func:`plant_objective` and :func:`plant_exact_objective` from one evaluation
    of the cost's quadratic form (a few dozen cost calls): ``(scaled, exact)``."""
    got = _cost_form(system, model)
    if got is None:
        return None, None
    form, sx, su = got
    spec = system.spec
    n = spec.state_dim
    q, c = np.diag(form)[:n] * sx**2, np.diag(form)[n:] * su**2
    if not np.all(np.isfinite(q)) or q.sum() <= 0:
        return None, None
    scaled = {"q": [float(f"{v:.6g}") for v in q * ((sum(spec.q) or 1.0) / q.sum())]}
    if not np.all(np.isfinite(c)):
        return scaled, None
    w = np.concatenate([q, c])
    r = 1e-3 * float(w[w > 0].min())
    exact: dict[str, Any] = {"q": [float(f"{v:.6g}") for v in q], "r": [float(f"{r:.3g}")] * spec.input_dim}
    if np.any(c > 0):
        exact["input_cost"] = [float(f"{v:.6g}") for v in c]
    return scaled, exact


def choice_candidates(spec: Any, model: KoopmanModel, laws: Sequence[str] = ("none", "robust", "rls"),
                      alphas: Sequence[float] = CHOICE_ALPHAS,
                      input_weights: Sequence[float] = CHOICE_INPUT_WEIGHTS,
                      prior_samples: Sequence[float] = CHOICE_PRIOR_SAMPLES,
                      objective: dict[str, Any] | None = None,
                      exact: dict[str, Any] | None = None,
                      filter_scales: Sequence[float] = ()) -> tuple[list[dict[str, Any]], list[str]]:
    """The candidates of ``laws`` in their tie order, and the laws that could not be judged
    (``rls`` without a lifted model in the file). The robust law's α include the spec's own.
    ``objective`` (:func:`plant_objective`): the none and rls candidates again with those MPC
    weights, then the rls ones with them and ``terminal_cost="riccati"``, after all the others
    (so a tie keeps the spec's objective and the output terminal cost). ``exact``
    (:func:`plant_exact_objective`): then rls with ``CHOICE_SMALL_PRIORS`` and that objective
    with the Riccati cost, then those again with each of ``filter_scales`` as the state
    estimator's ``process_noise_scale`` (the noise scenario's filter; ``CHOICE_FILTER_SCALES``
    where the tuner runs it)."""
    cands: list[dict[str, Any]] = []
    not_judged: list[str] = []
    for law in laws:
        if law == "none":
            cands.append({"adaptation": "none"})
        elif law in ("robust", "nominal"):
            al = sorted({float(a) for a in alphas} | {float(spec.alpha)}, reverse=True)  # the smaller step first
            cands += [{"adaptation": law, "alpha": a, "input_weight": float(k), "terminal": spec.terminal,
                       "checkpoint": True} for k in input_weights for a in al]
        elif law == "rls":
            if model.lifted_operators() is None:
                not_judged.append("rls (the file has no lifted model: mako lift MODEL --data DATASET)")
                continue
            cands += [{"adaptation": "rls", "prior_samples": float(n0), "checkpoint": True} for n0 in prior_samples]
        else:
            raise ConfigError(f"laws: unknown law {law!r}; valid: none, robust, nominal, rls")
    if objective:
        with_objective = [{**c, **objective} for c in list(cands) if c["adaptation"] in ("none", "rls")]
        # and the rls ones with the Riccati terminal cost (the objective's exact cost-to-go
        # under the adapted model's linearization: Pendulum-v1 1.13 → 1.09-1.10 x the LQR)
        cands += with_objective + [{**c, "terminal_cost": "riccati"} for c in with_objective if c["adaptation"] == "rls"]
    if exact and "rls" in laws and model.lifted_operators() is not None:
        weak = [{"adaptation": "rls", "prior_samples": float(n0), "checkpoint": True, **exact,
                 "terminal_cost": "riccati"} for n0 in CHOICE_SMALL_PRIORS]
        cands += weak + [{**c, FILTER_KEY: float(k)} for k in filter_scales for c in weak]
    return cands, not_judged


def _mirror(s: tuple[float, ...], lo: np.ndarray, hi: np.ndarray) -> list[float]:
    """The parameter-step target of setting ``s``: mirrored through the middle of the box."""
    m = lo + hi - np.asarray(s)
    return (hi if np.allclose(m, s) else m).tolist()


def _scenario(name: str, s: tuple[float, ...], lo: np.ndarray, hi: np.ndarray) -> Any:
    if name == "clean":
        return None
    if name == "measurement_noise":
        return {"name": "measurement_noise", "sigma": SIGMA}
    if name == "param_step":
        return {"name": "param_step", "to": _mirror(s, lo, hi), "at": 0.5}
    raise ConfigError(f"scenarios: unknown scenario {name!r}; valid: {', '.join(SCENARIOS)}")


def _method(options: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    law = options.get("adaptation", "none")
    name = next(n for n, (kind, lw) in METHODS.items() if kind == "mako" and lw == law)
    return name, {k: v for k, v in options.items() if k not in ("adaptation", "lift")}


def gmean(v: Sequence[float]) -> float:
    """The geometric mean of positive ratios (the tuners' score)."""
    return float(math.exp(np.mean(np.log(np.maximum(np.asarray(v, dtype=float), 1e-300)))))


def ratios(cand: Sequence[float], ref: Sequence[float], floor_of: Sequence[float] | None = None) -> list[float]:
    """Cost ratios candidate / reference; a small floor (of ``floor_of``'s largest cost,
    default ``ref``'s) keeps cells where both costs are ~0 from dominating."""
    floor = 1e-9 * max(max(ref if floor_of is None else floor_of), 1e-300)
    return [(c + floor) / (f + floor) for c, f in zip(cand, ref)]


def choose_controller(model: KoopmanModel, system: str | System, settings: list[tuple[float, ...]],
                      resets: list[Any] | None, *, candidates: list[dict[str, Any]], not_judged: list[str],
                      scenarios: Sequence[str] = SCENARIOS, episodes: int = 3, steps: int | None = None,
                      seed: int = 1, tolerance: float = TOLERANCE, threshold: float | None = None,
                      progress: bool = True, lifts: dict[str, KoopmanModel] | None = None,
                      noise_filter: bool = False, prune: bool = True) -> dict[str, Any]:
    """Score ``candidates`` against MAKO-frozen and choose (module docs); returns the record
    (``chosen``, ``eligible``, ``rule``, ``table``, ...). ``system``: a shipped plant's name
    or a :class:`System` (``resets``: its start protocols, every one scored). ``lifts``: other
    lifted fits of the model by name; a candidate's ``lift`` names the one it runs on (the
    chosen one's name stays in ``chosen`` for the caller to write and remove). ``noise_filter``:
    every run of the measurement-noise scenario (the reference's too) has the state estimator
    on, ``measurement_std`` = σ × the model's x_std (what a user with noisy sensors runs).
    ``prune`` (where ``none`` is a candidate): the scenarios run one after another, the noise
    scenario first, and a candidate that can no longer be chosen (a cell worse than ``WORST``
    × frozen, or more collapses than frozen's in all) is not run further; its row says after
    which scenario (``pruned_after``) and has no score. The choice is the same as without."""
    lifts = lifts or {}
    filt = {"measurement_std": [float(SIGMA * v) for v in np.asarray(model.x_std, dtype=float)]} if noise_filter else {}
    for c in candidates:
        if "lift" in c and c["lift"] not in lifts:
            raise ConfigError(f"candidate {c!r}: its lift {c['lift']!r} is not among {sorted(lifts)}")
        bad = sorted(set(c) - {"adaptation", "lift", *CHOICE_OPTIONS})
        if bad or c.get("adaptation") not in ("none", "robust", "nominal", "rls"):
            raise ConfigError(f"candidate {c!r}: needs 'adaptation' (none, robust, nominal, rls) and options among "
                              f"{', '.join(CHOICE_OPTIONS)}")
    tasks = np.asarray(model.metadata.get("task_params") or settings, dtype=float)
    box = np.asarray(settings, dtype=float) if tasks.ndim != 2 or tasks.shape[1] != len(settings[0]) else tasks
    lo, hi = box.min(axis=0), box.max(axis=0)
    shipped = isinstance(system, str)
    name = system if isinstance(system, str) else system.name
    protocols: list[Any] = [system] if shipped else [
        system if r is system.reset else system.replace(reset=r) for r in (resets or [system.reset])]  # type: ignore[union-attr]
    frozen = {"adaptation": "none"}  # the reference's own candidate (another objective is a run of its own)
    runs = [{}] + [c for c in candidates if c != frozen]  # {}: the frozen reference
    cells = [(sc, pi, s) for sc in scenarios for pi in range(len(protocols)) for s in settings]
    cfgs = []
    run_models = []
    # where[i][j]: the run whose cell j is run i's (its own, or, for a candidate that differs
    # from an earlier one by the filter's scale only, that one's outside the noise scenario,
    # where no filter runs), and that cell's index into cfgs
    where: list[list[int]] = []
    for i, opts in enumerate(runs):
        method, mopts = _method(opts)
        mdl = lifts[opts["lift"]] if "lift" in opts else model
        base = {k: v for k, v in opts.items() if k != FILTER_KEY}
        b = runs.index(base) if FILTER_KEY in opts and base in runs else None
        row = []
        for j, (sc, pi, s) in enumerate(cells):
            if b is not None and (sc != "measurement_noise" or not filt):
                row.append(where[b][j])
                continue
            mo = {**mopts, **filt} if sc == "measurement_noise" else mopts
            row.append(len(cfgs))
            cfgs.append(EvalConfig(system=protocols[pi], methods=(method,), settings=(s,), steps=steps,
                                   episodes=episodes * (NOISE_EPISODES if sc == "measurement_noise" else 1),
                                   seed=seed, method_options={method: mo} if mo else {},
                                   models={"mako": str(mdl.path)}, scenario=_scenario(sc, s, lo, hi)))
            run_models.append(mdl)
        where.append(row)
    t0 = time.perf_counter()

    def cell(ev: dict[str, Any]) -> tuple[float, int]:
        ((eps,),) = ev["results"].values()
        return float(np.median([e["total_cost"] for e in eps])), int(sum(collapsed(name, e, threshold) for e in eps))

    # By scenario, the noise scenario first (where candidates fail most, and the dearest), the
    # reference's runs all in the first batch: after each batch a candidate that can no longer
    # be chosen (worse than WORST x frozen at a cell run, or more collapses than the reference
    # has in all) is pruned, its other cells not run. Only where "none" is a candidate: then
    # an ineligible candidate is never chosen, so pruning leaves the choice as it was.
    prune = prune and frozen in candidates
    order = [sc for sc in ("measurement_noise", "param_step", "clean") if sc in scenarios]
    order += [sc for sc in scenarios if sc not in order]
    batches = [[sc] for sc in order] if prune else [order]
    results: dict[int, tuple[float, int]] = {}
    alive = set(range(1, len(runs)))
    pruned: dict[int, str] = {}
    ref_cost: list[float] = []
    ref_col = 0
    for bi, scs in enumerate(batches):
        need = sorted({where[i][j] for i in alive for j, (sc, _, _) in enumerate(cells) if sc in scs}
                      | ({*where[0]} if bi == 0 else set()))
        need = [k for k in need if k not in results]
        try:
            evs = evaluate_many([cfgs[k] for k in need], progress=progress,
                                models=[{"mako": [run_models[k]]} for k in need]) if need else []
        except EvaluationInterrupted:
            raise KeyboardInterrupt from None
        results.update(zip(need, (cell(ev) for ev in evs)))
        if bi == 0:
            ref_cost = [results[k][0] for k in where[0]]
            ref_col = sum(results[k][1] for k in where[0])
        if not prune or bi == len(batches) - 1:
            continue
        run_so_far = [j for j, (sc, _, _) in enumerate(cells) if sc in order[:bi + 1]]
        for i in sorted(alive):
            got = [results[where[i][j]] for j in run_so_far]
            worst = max(ratios([c for c, _ in got], [ref_cost[j] for j in run_so_far], floor_of=ref_cost))
            if worst > WORST or sum(n for _, n in got) > ref_col:
                alive.discard(i)
                pruned[i] = scs[0]
    scored = [[results.get(k, (math.nan, 0)) for k in row] for row in where]
    rows = []
    for cand in candidates:
        i = 0 if cand == frozen else runs.index(cand)
        res = scored[i]
        per: dict[str, list[float]] = {sc: [] for sc in scenarios}
        for (sc, _, _), r in zip(cells, ratios([c for c, _ in res], ref_cost)):
            per[sc].append(r)
        flat = [r for sc in scenarios for r in per[sc]]
        col = sum(c for _, c in res)
        ran = [r for r in flat if not math.isnan(r)]  # a pruned row's scenarios not run have no figures
        whole = {sc: not any(map(math.isnan, per[sc])) for sc in scenarios}
        ok = i not in pruned and col <= ref_col
        entry: dict[str, Any] = {
            "candidate": dict(cand), "median_cost": [None if math.isnan(c) else c for c, _ in res],
            "ratios": [None if math.isnan(r) else r for r in flat],
            "scenario_gmean": {sc: gmean(per[sc]) if whole[sc] else None for sc in scenarios},
            "scenario_max": {sc: float(max(per[sc])) if whole[sc] else None for sc in scenarios},
            "score": None if i in pruned else gmean([gmean(per[sc]) for sc in scenarios]),
            "ratio_max": float(max(ran)), "collapsed": col, "reference_collapsed": ref_col,
            "eligible": bool(ok and max(ran) <= WORST), "safe": bool(ok and max(ran) <= 1.0 + tolerance)}
        if i in pruned:
            entry["pruned_after"] = pruned[i]
        rows.append(entry)
    first = lambda rs: next(r for r in rs if r["score"] <= min(x["score"] for x in rs) * (1.0 + TIE))
    ok, safe = [r for r in rows if r["eligible"]], [r for r in rows if r["safe"]]
    if safe:
        chosen = first(safe)
        if ok and first(ok)["score"] <= GAIN * chosen["score"]:
            chosen = first(ok)
    elif ok:
        chosen = first(ok)
    else:  # only when "none" was not a candidate
        chosen = min(rows, key=lambda r: (r["ratio_max"], r["score"]))
    return {
        "version": 2, "method": "closed_loop", "reference": "mako_frozen",
        "rule": (f"score: the geometric mean over the scenarios of each one's geometric-mean ratio to MAKO-frozen; "
                 f"eligible: no more collapsed episodes and median cost <= {WORST} x frozen's at every setting, "
                 f"scenario and start protocol; safe: also <= (1 + {tolerance}) x; chosen: the safe candidate with "
                 f"the lowest score, unless an eligible one scores <= {GAIN} x that (then the lowest eligible); "
                 "ties within 0.5 % to the earlier candidate (none, then robust from the larger alpha, then rls "
                 "from the larger prior_samples, then the plant-objective ones, then those with the Riccati "
                 "terminal cost, then the weak-prior ones with the exact objective, then those with the "
                 "filter's process-noise scale, then those on the second lifted fit)"),
        "chosen": dict(chosen["candidate"]), "eligible": bool(chosen["eligible"]), "safe": bool(chosen["safe"]),
        "score": chosen["score"],
        "ratio_max": chosen["ratio_max"], "scenarios": list(scenarios), "sigma": SIGMA,
        "settings": [list(s) for s in settings], "episodes": episodes,
        "noise_episodes": episodes * NOISE_EPISODES, "steps": steps, "seed": seed,
        "protocols": len(protocols), "not_judged": not_judged, "reference_median_cost": ref_cost,
        "reference_collapsed": ref_col, "table": rows, "pruned": len(pruned), "seconds": time.perf_counter() - t0,
    }


def format_choice_table(record: dict[str, Any]) -> str:
    """The choice's score table as markdown (chosen row marked)."""
    scen = record.get("scenarios", list(SCENARIOS))
    head = " | ".join(f"{s} (geo / worst)" for s in scen)
    lines = [f"| law | options | {head} | score | collapsed | eligible (safe) |", "|---" * (len(scen) + 5) + "|"]
    for r in record["table"]:
        c = dict(r["candidate"])
        law = c.pop("adaptation")
        opts = ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in c.items()) or "-"
        cells = " | ".join("not run" if r["scenario_gmean"][s] is None else
                           f"{r['scenario_gmean'][s]:.3f} / {r['scenario_max'][s]:.3f}" for s in scen)
        mark = " **chosen**" if r["candidate"] == record.get("chosen") else ""
        score = "-" if r["score"] is None else f"{r['score']:.3f}"
        why = f" (pruned after {r['pruned_after']})" if r.get("pruned_after") else ""
        lines.append(f"| {law} | {opts} | {cells} | {score} | {r['collapsed']} (frozen "
                     f"{r['reference_collapsed']}) | {'yes' if r['eligible'] else 'no'}"
                     f"{' (safe)' if r.get('safe') else ''}{why}{mark} |")
    return "\n".join(lines)
