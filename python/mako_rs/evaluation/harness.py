"""Running evaluations: :func:`evaluate_many` schedules the runs of several prepared
evaluations (mako_rs.evaluation.plan) on one pool, longest first, built-in Python baselines
in worker processes (mako_rs._worker, handed :func:`_run_in_worker`), with Ctrl-C and
cancel handling; :func:`run_episodes` evaluates any System through it."""

from __future__ import annotations

import os
import pickle
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, wait
from dataclasses import replace
from typing import Any

import numpy as np

from mako_rs import _core
from mako_rs._diagnose import warn_collapses
from mako_rs._model import KoopmanModel
from mako_rs._plant import System, resolve_system, settings_array
from mako_rs._progress import progress_bar
from mako_rs._system import SystemSpec
from mako_rs._threads import DaemonPool, settle
from mako_rs._worker import WorkerPool
from mako_rs.evaluation.config import EvalConfig
from mako_rs.evaluation.metrics import regulation_threshold
from mako_rs.evaluation.plan import _Plan
from mako_rs.exceptions import ConfigError


class EvaluationInterrupted(KeyboardInterrupt):
    """Ctrl-C during `evaluate_many`: `partial` holds the evaluations with the runs that
    finished (unfinished settings have no episodes)."""

    def __init__(self, partial: list[dict[str, Any]], done: int, total: int) -> None:
        super().__init__(f"interrupted after {done} of {total} runs")
        self.partial, self.done, self.total = partial, done, total



def evaluate(cfg: EvalConfig, progress: bool = True, policies: dict[str, Any] | None = None,
             x0s: Any = None) -> dict[str, Any]:
    """Run the evaluation; returns ``{config, settings, x0, models, results[method][setting]}``.
    ``policies``: extra controllers, method name -> ``factory(theta)`` (name them in
    ``cfg.methods``). ``x0s`` (E, n): the initial states of every setting (default: the
    system's reset, seeded)."""
    return evaluate_many([cfg], progress=progress, policies=[policies or {}], x0s=[x0s])[0]



def evaluate_many(cfgs: list[EvalConfig], progress: bool = True, threads: int | None = None,
                  models: list[dict[str, list[KoopmanModel]]] | None = None,
                  cancel: Any = None, policies: list[dict[str, Any]] | None = None,
                  x0s: list[Any] | None = None) -> list[dict[str, Any]]:
    """Several evaluations (e.g. every system) as one parallel job: all their runs go to
    one pool, longest first, so no core idles while one system's last runs finish. Each
    run is seeded by its own job, so results do not depend on the scheduling.

    ``models``: per evaluation, kind -> the models of ``cfg.models`` already loaded (one per
    path, in order; e.g. from bytes on a sweep worker that lacks the files).

    ``cancel``: a ``_core.CancelToken``; cancelling it (from another thread) stops the
    in-flight runs at their next control step, as Ctrl-C does, and raises
    :class:`EvaluationInterrupted` with the finished runs."""
    plans = [_Plan(c, None if models is None else models[i], None if policies is None else policies[i],
                   None if x0s is None else x0s[i]) for i, c in enumerate(cfgs)]
    asked = threads or max((c.threads or 0) for c in cfgs) or None
    # Runs of a built-in Python baseline go to worker processes (mako_rs._worker) when there
    # is more than one worker and the models are the configuration's files (a sweep hands
    # loaded ones: its cells are the unit of parallel work there).
    procs = models is None and (asked or os.cpu_count() or 1) > 1
    remote: dict[tuple[int, str], bytes] = {}  # (plan, method) -> the worker's configuration
    for pi, p in enumerate(plans):
        for m in p.baselines:
            key = p.worker_key(m) if procs else None
            if key is not None:
                remote[(pi, m)] = key
            else:  # built now: a bad baseline fails before any run
                p.policy(m)
    # Runs with a Python part in this process hold the GIL: one worker (more would only
    # contend for it), unless worker processes do the Python runs. (p.policies holds only
    # the factories of this process: a worker's baseline is never built here.)
    local_python = any(not p.system.shipped or p.policies for p in plans)
    threads = asked or (1 if local_python and not remote else (os.cpu_count() or 1))
    tasks = [(pi, t) for pi, p in enumerate(plans) for t in p.tasks]
    tasks.sort(key=lambda pt: -plans[pt[0]].weight())
    label = "+".join(p.system.name for p in plans)
    bar = progress_bar(len(tasks), f"{label} eval", progress)
    t0 = time.perf_counter()
    token = _core.CancelToken()  # this evaluation's runs; ``cancel`` (maybe shared) is polled
    workers = WorkerPool()

    def run(pi: int, task: tuple[str, int, int], tok: Any = token) -> list[dict[str, Any]]:
        if (pi, task[0]) in remote:
            return workers.run(_run_in_worker, (remote[(pi, task[0])], task[0], task[2]), tok)
        return plans[pi].run(task, tok)

    # One worker with a Python part and no worker process: the runs go on the calling
    # thread, where Ctrl-C reaches a user's blocking callback (time.sleep, I/O) at once, as
    # in collect_dataset; a worker thread never sees the signal and would only stop at the
    # next control step. ``cancel`` stops the in-flight run there directly.
    serial = threads == 1 and local_python and not remote
    # Daemon threads (the GIL is released in Rust): after Ctrl-C a run blocked in a user's
    # callback is left behind (mako_rs._threads) instead of holding the process.
    pool = None if serial else DaemonPool(threads)
    futures = {} if pool is None else {pool.submit(run, pi, t): (pi, t) for pi, t in tasks}
    collected: set[Any] = set()

    def collect(fut: Any) -> None:
        pi, (method, _mi, si) = futures[fut]
        collected.add(fut)
        plans[pi].results[method][si].extend(fut.result())
        bar.update(1)

    done = 0
    pending = set(futures)
    try:
        for pi, t in tasks if serial else ():
            if cancel is not None and cancel.cancelled:
                raise KeyboardInterrupt
            plans[pi].results[t[0]][t[2]].extend(run(pi, t, token if cancel is None else cancel))
            done += 1
            bar.update(1)
        while pending:
            finished, pending = wait(pending, timeout=0.1, return_when=FIRST_COMPLETED)
            for fut in finished:
                collect(fut)
            if cancel is not None and cancel.cancelled and pending:
                raise KeyboardInterrupt
    except BaseException as e:
        # Ctrl-C, a cancel or a failed run: drop the queued runs, stop the in-flight ones at
        # their next control step (through the token: worker threads never see the signal; a
        # worker process is killed) and wait for them a moment; an interrupt keeps the
        # finished runs.
        token.cancel()
        if pool is not None:
            pool.shutdown(cancel_futures=True)
        workers.close(kill=True)
        settle(futures)
        bar.close()
        if isinstance(e, KeyboardInterrupt):
            for fut in futures:
                if fut not in collected and fut.done() and not fut.cancelled() and fut.exception() is None:
                    collect(fut)
            raise EvaluationInterrupted([p.result(threads, time.perf_counter() - t0) for p in plans],
                                        done + len(collected), len(tasks)) from None
        raise
    if pool is not None:
        pool.shutdown()
    workers.close()
    bar.close()
    wall = time.perf_counter() - t0
    out = [p.result(threads, wall) for p in plans]
    for p, ev in zip(plans, out):
        spec = p.system.spec
        warn_collapses(ev, spec.u_low, spec.u_high, regulation_threshold(spec.name, ev["config"]),
                       list(spec.input_names), user_plant=not p.system.shipped)
    return out



def _run_in_worker(plans: dict[Any, Any], key: bytes, method: str, si: int) -> list[dict[str, Any]]:
    """One run of a built-in baseline in a worker process (mako_rs._worker): the plan of
    that method alone, built once per configuration and reused for every setting."""
    plan = plans.get((key, method))
    if plan is None:
        cfg = pickle.loads(key)
        plan = plans[(key, method)] = _Plan(replace(cfg, methods=(method,)))
    return plan.run((method, 0, si))



def run_episodes(system: Any, models: Any = None, step: Callable[..., Any] | None = None, settings: Any = None, *,
                 reset: Callable[..., Any] | None = None, x0s: Any = None,
                 methods: Sequence[str] = ("mako_robust", "mako_frozen"), policies: dict[str, Any] | None = None,
                 episodes: int = 5, steps: int | None = None,
                 cost: Callable[[np.ndarray, np.ndarray], float] | None = None,
                 done: Callable[[np.ndarray], bool] | None = None, seed: int = 0,
                 controller: dict[str, Any] | None = None, regulation_threshold: float | None = None,
                 threads: int | None = None, progress: bool = True) -> dict[str, Any]:
    """Every method (and policy) at every parameter setting, ``episodes`` each: an
    evaluation in the harness's format (``summarize``, ``method_summary``,
    ``report.write_results`` take it).

    ``run_episodes(system, models, settings=…, methods=…, policies=…)``: ``system`` a
    :class:`System`, a shipped system's name or ``"module:object"``; ``models`` the MAKO
    model, or ``{"mako": …, "desko": …}`` (default for a shipped system: the shipped models).
    ``policies``: extra controllers, ``{"name": factory(theta)}`` of objects with
    ``step(x) -> u`` and optionally ``reset()``; they run after ``methods``.

    The older form ``run_episodes(models, spec, step, settings, reset=…, cost=…, done=…,
    regulation_threshold=…)`` builds the System from its parts.

    Initial states: ``x0s`` (E, n) for every setting, or the system's ``reset(theta, rng)``
    with the same seeded rng per episode for every method. ``controller``: options for every
    controller. ``steps``: default the shipped system's episode length, else 200.

    Examples:
        ```python
        import mako_rs as mk
        from mako_rs.evaluation import summarize

        ev = mk.run_episodes("cartpole", settings=[[0.15, 0.75]],
                             methods=("mako_robust", "mako_frozen"), episodes=2, steps=50,
                             progress=False)
        for row in summarize(ev):
            print(row)
        ```
    """
    if isinstance(system, (KoopmanModel, dict)):  # the older form: (models, spec, step, settings)
        old_models, spec = system, models
        if not isinstance(spec, SystemSpec):
            raise ConfigError("run_episodes(models, spec, step, settings): spec must be a SystemSpec")
        if step is None:
            raise ConfigError("run_episodes(models, spec, step, settings): give step(x, u, theta, rng)")
        if (x0s is None) == (reset is None):
            raise ConfigError("give exactly one of x0s (E, n) and reset(theta, rng)")
        system = System(spec, step, reset, done=done, cost=cost, regulation_threshold=regulation_threshold)
        models = old_models
    else:
        if step is not None:
            raise ConfigError("run_episodes(system, models, ...): give settings as a keyword (step belongs to the System)")
        system = resolve_system(system)
        if any(v is not None for v in (reset, cost, done)):
            raise ConfigError("reset, cost and done belong to the System (mk.System(spec, step, reset, done, cost))")
        if regulation_threshold is not None:  # a copy: the caller's System is not changed
            system = system.with_threshold(float(regulation_threshold))
    if settings is None and system.settings is None:
        raise ConfigError(f"{system.name}: give settings (S, p) (the System has none)")
    if isinstance(models, KoopmanModel):
        models = {"mako": models}
    models = dict(models or {})
    for kind, mdl in models.items():
        if not isinstance(mdl, KoopmanModel):
            raise ConfigError(f"models[{kind!r}] must be a KoopmanModel, got {type(mdl).__name__}")
    policies = dict(policies or {})
    all_methods = tuple(methods) + tuple(p for p in policies if p not in methods)
    th = None if settings is None else _settings_rows(settings)
    x0 = None if x0s is None else np.asarray(x0s, dtype=float)
    cfg = EvalConfig(system=system, methods=all_methods, settings=th, episodes=int(x0.shape[0]) if x0 is not None and x0.ndim == 2 else episodes,
                     steps=steps if steps is not None else (None if system.shipped else 200), seed=seed,
                     models={k: m.path for k, m in models.items()}, controller=dict(controller or {}))
    return evaluate_many([cfg], progress=progress, threads=threads, models=[{k: [m] for k, m in models.items()}],
                         policies=[policies], x0s=[x0])[0]



def _settings_rows(settings: Any) -> tuple[tuple[float, ...], ...]:
    return tuple(tuple(float(v) for v in row) for row in settings_array(settings, "settings"))
