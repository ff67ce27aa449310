"""The closed loop from Python: :func:`run_episodes` evaluates any :class:`System` (a shipped
plant or a user's own) with any methods and policies through the evaluation harness, which
runs every episode through the one Rust runner (crates/mako-core/src/closed_loop.rs);
:func:`run_episode` runs one episode of a given controller.

Episodes of one parameter setting share one controller and run in order (operators carry
over unless ``carry_over=False``), as in SPEC §7; every method starts from the same seeded
initial states and sees the same seeded plant noise.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from mako_rs import _core
from mako_rs._collect import state_vector
from mako_rs._control import Controller
from mako_rs._model import KoopmanModel
from mako_rs._plant import System, resolve_system
from mako_rs._system import SystemSpec
from mako_rs.evaluation import EvalConfig, PlantCallbacks, evaluate_many, quadratic_cost
from mako_rs.exceptions import ConfigError

__all__ = ["quadratic_cost", "run_episode", "run_episodes"]


def run_episode(controller: Controller, step: Callable[..., Any], x0: Any, steps: int, *,
                theta: Any = None, cost: Callable[[np.ndarray, np.ndarray], float] | None = None,
                done: Callable[[np.ndarray], bool] | None = None,
                rng: np.random.Generator | None = None) -> dict[str, Any]:
    """One episode from ``x0``: ``u = controller.step(x)``, ``x = step(x, u, theta, rng)``,
    stage cost ``cost(x_next, u)`` (default :func:`quadratic_cost`), until ``steps`` steps,
    ``done(x_next)`` (``terminated``) or a non-finite state (``diverged``). The controller
    starts an episode (``reset()``: operators carry over unless configured otherwise).

    Returns the episode record: ``states``, ``inputs``, ``costs``, ``total_cost``,
    ``terminated``, ``diverged`` and the per-step solver and timing entries.

    Examples:
        ```python
        import mako_rs as mk

        ctrl = mk.Controller(mk.pretrained("cartpole"), "cartpole")
        plant = mk.Plant("cartpole", params=[0.15, 0.75])
        ep = mk.run_episode(ctrl, lambda x, u, theta, rng: plant.step(x, u),
                            plant.sample_initial_state(0), steps=50)
        print(ep["total_cost"], ep["terminated"])
        ```
    """
    if not isinstance(controller, Controller):
        raise ConfigError(f"run_episode needs a mako_rs.Controller, got {type(controller).__name__}")
    spec = controller.spec
    x = state_vector(x0, spec.state_dim, "x0")
    gen = rng if rng is not None else np.random.default_rng(0)
    system = System(spec, lambda x_, u_, th_, _rng: step(x_, u_, th_, gen), done=done,
                    cost=cost or quadratic_cost(spec, controller.model))
    th = np.asarray([] if theta is None else theta, dtype=float).ravel()
    plant = PlantCallbacks(system, system.cost)
    (eps,), cancelled = _core.run_batch(plant, controller._inner, [(th, x[None, :], 1, int(steps), 0)])
    if cancelled:
        raise KeyboardInterrupt
    return eps[0]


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
        if regulation_threshold is not None:
            system.regulation_threshold = float(regulation_threshold)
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
    from mako_rs._plant import settings_array

    return tuple(tuple(float(v) for v in row) for row in settings_array(settings, "settings"))
