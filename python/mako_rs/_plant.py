"""Plants of SPEC §1 (simulated in Rust), helpers on system facts, and :class:`System`:
a plant in the form every closed-loop tool accepts (a shipped one or a user's own).

A little over 400 lines on purpose: most of it is :class:`System` (its checks, its immutable
copies, the facts of a shipped plant it carries), built on the plant facts above it; a split
would put one layer (plants, docs/architecture.md) in two files that only each other use."""

from __future__ import annotations

import inspect
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from mako_rs import _core
from mako_rs._arrays import f64, seed_arg
from mako_rs._reference import load_reference, split_reference
from mako_rs._system import SystemSpec, system_spec
from mako_rs.exceptions import ConfigError, ShapeError, UnknownSystemError

SYSTEMS: tuple[str, ...] = tuple(_core.SYSTEMS)  # from the core (one home per constant)
"""The names of the shipped plants of SPEC §1, in the core's order.

Examples:
    ```python
    import mako_rs as mk

    print(mk.SYSTEMS)  # ('cartpole', 'grn', 'reactor_separator')
    ```
"""

# Steady state: the mean stage cost over the last 10 % of an episode ("tail stage cost").
# An episode is *regulated* when its tail cost is below the system's threshold (cartpole
# 0.01; GRN 0.25, i.e. |p1 − 6| < 0.5; reactor 0.02 on the mass-fraction error norm), a
# setting when its median episode is; an episode has *collapsed* when it terminated early,
# diverged, or its tail cost exceeds COLLAPSE_FACTOR × the threshold (GRN: |p1 − 6| > 5,
# e.g. p1 sent to 0). A fact of the shipped plants (here, below the evaluation that judges
# by it; mako_rs.evaluation re-exports it).
REGULATION_THRESHOLD = {"cartpole": 0.01, "grn": 0.25, "reactor_separator": 0.02}


@dataclass(frozen=True)
class SystemInfo:
    """Static facts of a system: dimensions, input box, parameter ranges, set point.

    Examples:
        ```python
        import mako_rs as mk

        info = mk.system_info("grn")
        print(info.n, info.m, info.param_names)
        print(info.in_training_range(info.nominal_params))  # True
        ```
    """

    name: str
    n: int
    m: int
    state_names: tuple[str, ...]
    param_names: tuple[str, ...]
    u_low: np.ndarray
    u_high: np.ndarray
    nominal_params: np.ndarray
    train_low: np.ndarray
    train_high: np.ndarray
    eval_grid: np.ndarray
    x_s: np.ndarray
    episode_len: int
    num_tasks: int

    def in_training_range(self, params: Any) -> bool:
        """Whether ``params`` lies inside ``[train_low, train_high]``."""
        p = np.asarray(params, dtype=float)
        return bool(np.all(p >= self.train_low) and np.all(p <= self.train_high))


def system_info(system: str) -> SystemInfo:
    """The :class:`SystemInfo` of a shipped plant (a name of :data:`SYSTEMS`).

    Examples:
        ```python
        import mako_rs as mk

        info = mk.system_info("cartpole")
        print(info.u_low, info.u_high, info.episode_len)
        ```
    """
    d = _core.system_info(system)
    d["state_names"] = tuple(d["state_names"])
    d["param_names"] = tuple(d["param_names"])
    return SystemInfo(**d)


class Plant:
    """A plant at one parameter setting. ``params=None`` is the nominal setting.

    ``step(x, u)`` advances one control step from a given state (inputs are clipped to the
    box); noise, when on, comes from the plant's own RNG seeded by ``seed``.

    Examples:
        ```python
        import mako_rs as mk

        plant = mk.Plant("cartpole", params=[0.15, 0.75], noise=True, seed=0)
        x = plant.sample_initial_state(0)
        x = plant.step(x, [1.0])            # one control step, the input clipped to the box
        print(plant.stage_cost(x), plant.terminated(x))
        ```
    """

    def __init__(
        self,
        system: str,
        params: Any = None,
        noise: bool = False,
        seed: int = 0,
        *,
        masscart: float = 1.4,
        theta_threshold_deg: float = 20.0,
    ) -> None:
        p = None if params is None else f64(params, "params", 1)
        self._inner = _core.Plant(system, p, noise, seed_arg(seed), masscart, theta_threshold_deg)
        self.info = system_info(system)

    system = property(lambda self: self._inner.system)
    n = property(lambda self: self._inner.n)
    m = property(lambda self: self._inner.m)
    params = property(lambda self: self._inner.params)
    noise = property(lambda self: self._inner.noise)
    u_low = property(lambda self: self.info.u_low.copy())
    u_high = property(lambda self: self.info.u_high.copy())
    param_names = property(lambda self: self.info.param_names)
    nominal_params = property(lambda self: self.info.nominal_params.copy())
    x_s = property(lambda self: self.info.x_s.copy())

    def set_params(self, params: Any) -> None:
        """Move the plant to another parameter setting."""
        self._inner.set_params(f64(params, "params", 1))

    def reseed(self, seed: int) -> None:
        """Restart the plant's noise RNG from ``seed``."""
        self._inner.reseed(seed_arg(seed))

    def step(self, x: Any, u: Any) -> np.ndarray:
        """The state one control step after ``x`` (n,) under ``u`` (m,), clipped to the box."""
        return self._inner.step(f64(x, "x", 1), f64(np.atleast_1d(u), "u", 1))

    def simulate(self, x0: Any, U: Any) -> np.ndarray:
        """States (T+1, n) from ``x0`` under the inputs ``U`` (T, m)."""
        U = f64(U, "U", (1, 2))
        if U.ndim == 1:
            U = U.reshape(-1, self.m)
        return self._inner.simulate(f64(x0, "x0", 1), U)

    def stage_cost(self, x: Any, terminating: bool = False) -> float:
        """The plant's stage cost at ``x`` (SPEC §7)."""
        return self._inner.stage_cost(f64(x, "x", 1), terminating)

    def terminated(self, x: Any) -> bool:
        """Whether an episode ends at ``x`` (the cart-pole's angle limit; never for the others)."""
        return self._inner.terminated(f64(x, "x", 1))

    def sample_initial_state(self, seed: int) -> np.ndarray:
        """A seeded initial state of SPEC §7."""
        return _core.sample_initial_state(self.system, seed_arg(seed))

    def __repr__(self) -> str:
        return f"Plant({self.system!r}, params={self.params.tolist()}, noise={self.noise})"


def simulate(
    system: str, params: Any, x0: Any, U: Any, noise: bool = False, seed: int = 0, **options: Any
) -> np.ndarray:
    """States (T+1, n) from ``x0`` under the inputs ``U`` of shape (T, m).

    ``options``: the :class:`Plant`'s keyword options (``masscart``, ``theta_threshold_deg``).

    Examples:
        ```python
        import numpy as np
        import mako_rs as mk

        X = mk.simulate("grn", [5.0, 5.0], np.full(6, 1.0), np.full((50, 3), 0.5))
        print(X.shape)  # (51, 6)
        ```
    """
    return Plant(system, params, noise=noise, seed=seed, **options).simulate(x0, U)


# --------------------------------------------------------------------- systems
def _never(x: np.ndarray) -> bool:
    return False


def reset_caller(reset: Callable[..., Any]) -> Callable[[np.ndarray, np.random.Generator], Any]:
    """``reset`` as ``reset(theta, rng)``: the order of every user callback (θ, then the
    generator last, as in ``step(x, u, theta, rng)``). The old order ``reset(rng, theta)``,
    recognized by its first parameter's name (``rng``, ``generator``, ``gen``), still works
    and warns (DeprecationWarning)."""
    try:
        first = next(iter(inspect.signature(reset).parameters), "")
    except (TypeError, ValueError):  # a builtin without a signature
        return reset
    if first.lower() in ("rng", "generator", "gen", "random", "random_state"):
        warnings.warn(f"{getattr(reset, '__qualname__', reset)!s}: reset(rng, theta) is deprecated; "
                      "write reset(theta, rng) (the argument order of step(x, u, theta, rng))",
                      DeprecationWarning, stacklevel=3)
        return lambda theta, rng: reset(rng, theta)
    return reset


class System:
    """A plant the closed-loop tools can run: what the controller needs of it (``spec``)
    and how it moves. Accepted wherever a shipped system's name is (``mk.run_episodes``,
    the evaluation harness, ``mako eval --plant module:object``, a sweep's
    ``system = "module:object"``).

    - ``step(x, u, theta, rng) -> x_next``: one control step at parameters ``theta``;
      ``rng`` (a numpy Generator) is the episode's own, seeded from the evaluation's seed,
      the setting and the episode, for process noise.
    - ``reset(theta, rng) -> x0``: an initial state (``reset(rng, theta)`` still works,
      with a DeprecationWarning).
    - ``done(x) -> bool``: the episode ends at ``x`` (default: never).
    - ``cost(x, u) -> float``: the stage cost of reaching ``x`` (default: the MPC's own
      quadratic cost in the model's normalized coordinates, ``mk.quadratic_cost``).
    - ``settings`` (S, p): the parameter settings evaluated by default.
    - ``regulation_threshold``: the tail stage cost below which an episode counts as
      regulated (None: not reported).
    - ``train_low``, ``train_high``: the parameter range the models were trained on, if
      known (settings outside it are warned about).

    A System is immutable: built once, it can be handed to any tool without being changed
    by it. Setting an attribute raises AttributeError; :meth:`replace` (or
    :meth:`with_threshold`) gives a modified copy.

    :func:`system` gives a shipped plant in the same form (simulated by the Rust plants).

    Examples:
        ```python
        import numpy as np
        import mako_rs as mk

        spec = mk.SystemSpec("tank", state_dim=1, input_dim=1, u_low=0.0, u_high=1.0,
                             x_ref=0.5, q=1.0, r=0.01, param_names=["a"])

        def step(x, u, theta, rng):          # one control step (any Python)
            return x + 0.1 * (u - theta[0] * np.sqrt(np.maximum(x, 0.0)))

        def reset(theta, rng):               # an initial state
            return rng.uniform(0.2, 0.8, size=1)

        tank = mk.System(spec, step, reset, settings=[[0.4], [0.6]])
        print(tank.name, tank.n, tank.m)
        strict = tank.with_threshold(0.001)  # a copy; tank itself is unchanged
        print(tank.regulation_threshold, strict.regulation_threshold)  # None 0.001
        ```
    """

    spec: SystemSpec
    step: Callable[..., Any]
    reset: Callable[..., Any] | None
    done: Callable[[np.ndarray], bool] | None
    cost: Callable[[np.ndarray, np.ndarray], float] | None
    settings: np.ndarray | None
    regulation_threshold: float | None
    train_low: np.ndarray | None
    train_high: np.ndarray | None
    shipped: str | None  # the Rust plant of that name runs it
    ref: str | None  # "module:object" when loaded by reference

    _FIELDS = ("spec", "step", "reset", "done", "cost", "settings", "regulation_threshold",
               "train_low", "train_high", "shipped", "ref")

    def __init__(self, spec: Any, step: Callable[..., Any], reset: Callable[..., Any] | None = None,
                 done: Callable[[np.ndarray], bool] | None = None,
                 cost: Callable[[np.ndarray, np.ndarray], float] | None = None, settings: Any = None,
                 regulation_threshold: float | None = None, *, train_low: Any = None, train_high: Any = None) -> None:
        if not isinstance(spec, SystemSpec):
            raise ConfigError(f"System needs a SystemSpec, got {type(spec).__name__}")
        for name, fn in (("step", step), ("reset", reset), ("done", done), ("cost", cost)):
            if fn is not None and not callable(fn):
                raise ConfigError(f"System {name} must be callable, got {type(fn).__name__}")
        if step is None:
            raise ConfigError("System needs step(x, u, theta, rng)")
        set_ = lambda name, value: object.__setattr__(self, name, value)
        set_("spec", spec)
        set_("step", step)
        set_("reset", None if reset is None else reset_caller(reset))
        set_("done", done)
        set_("cost", cost)
        set_("settings", None if settings is None else _read_only(settings_array(settings, "settings")))
        set_("regulation_threshold", None if regulation_threshold is None else float(regulation_threshold))
        set_("train_low", None if train_low is None else _read_only(f64(np.atleast_1d(train_low), "train_low", 1)))
        set_("train_high", None if train_high is None else _read_only(f64(np.atleast_1d(train_high), "train_high", 1)))
        set_("shipped", None)  # str: the Rust plant of that name runs it
        set_("ref", None)  # "module:object" when loaded by reference

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError(f"System is immutable: cannot set {name!r}; "
                             f"use system.replace({name}=...) for a modified copy")

    def __delattr__(self, name: str) -> None:
        raise AttributeError(f"System is immutable: cannot delete {name!r}")

    def replace(self, **changes: Any) -> System:
        """A copy with the given fields changed (checked as the constructor checks them):
        ``spec``, ``step``, ``reset``, ``done``, ``cost``, ``settings``,
        ``regulation_threshold``, ``train_low``, ``train_high``; ``shipped``, ``ref``."""
        unknown = sorted(set(changes) - set(self._FIELDS))
        if unknown:
            raise ConfigError(f"System.replace: unknown field(s) {', '.join(unknown)}; "
                              f"the fields are {', '.join(self._FIELDS)}")
        kw = {k: changes.get(k, getattr(self, k)) for k in self._FIELDS}
        shipped, ref = kw.pop("shipped"), kw.pop("ref")
        new = type(self)(kw.pop("spec"), kw.pop("step"), **kw)
        object.__setattr__(new, "shipped", shipped)
        object.__setattr__(new, "ref", ref)
        return new

    def with_threshold(self, regulation_threshold: float | None) -> System:
        """A copy with another ``regulation_threshold`` (None: not reported)."""
        return self.replace(regulation_threshold=regulation_threshold)

    name = property(lambda self: self.spec.name)
    n = property(lambda self: self.spec.state_dim)
    m = property(lambda self: self.spec.input_dim)

    @property
    def param_names(self) -> tuple[str, ...]:
        return tuple(self.spec.param_names)

    def in_training_range(self, params: Any) -> bool | None:
        """Whether ``params`` lies inside the training range; None when it is not known."""
        if self.train_low is None or self.train_high is None:
            return None
        p = np.asarray(params, dtype=float)
        return bool(p.shape == self.train_low.shape and np.all(p >= self.train_low) and np.all(p <= self.train_high))

    def __repr__(self) -> str:
        return f"System({self.name!r}{', shipped' if self.shipped else ''})"


def _read_only(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)  # an own copy, so the caller's array stays writable
    a.setflags(write=False)
    return a


def settings_array(value: Any, what: str) -> np.ndarray:
    try:
        th = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as e:
        raise ShapeError(f"{what}: cannot convert to numbers ({e})") from None
    th = th.reshape(-1, 1) if th.ndim == 1 else th
    if th.ndim != 2 or th.shape[0] == 0:
        raise ShapeError(f"{what}: expected (S, p), got shape {np.shape(value)}")
    if not np.all(np.isfinite(th)):
        raise ShapeError(f"{what}: every parameter must be finite")
    return th


def system(name: str) -> System:
    """A shipped plant as a :class:`System`: its spec, its Rust plant (``step``, ``reset``,
    ``done``, ``cost`` call it, noise off), the evaluation grid plus the nominal setting,
    its regulation threshold and training range.

    Examples:
        ```python
        import mako_rs as mk

        grn = mk.system("grn")
        print(grn.settings.shape, grn.regulation_threshold)
        ```
    """
    if name not in SYSTEMS:
        raise UnknownSystemError(f"unknown system {name!r}; valid systems are {', '.join(SYSTEMS)}")
    info = system_info(name)
    plants: dict[tuple[float, ...], Plant] = {}

    def plant(theta: Any) -> Plant:
        key = tuple(float(v) for v in np.atleast_1d(theta))
        if key not in plants:
            plants[key] = Plant(name, key)
        return plants[key]

    def step(x: Any, u: Any, theta: Any, rng: Any = None) -> np.ndarray:
        return plant(theta).step(x, u)

    def reset(theta: Any, rng: np.random.Generator) -> np.ndarray:
        return _core.sample_initial_state(name, int(rng.integers(2**63)))

    s = System(system_spec(name), step, reset, done=lambda x: plant(info.nominal_params).terminated(x),
               cost=lambda x, u: plant(info.nominal_params).stage_cost(x),
               settings=np.vstack([info.eval_grid, info.nominal_params]),
               regulation_threshold=REGULATION_THRESHOLD[name], train_low=info.train_low, train_high=info.train_high)
    object.__setattr__(s, "shipped", name)
    return s


def resolve_system(obj: Any) -> System:
    """A :class:`System` from a System, a shipped plant's name, or a reference to one
    (:func:`load_reference`): ``"module:object"``, ``"path/to/file.py:object"`` (a System,
    or a function returning one), or ``"module"`` / ``"path/to/file.py"`` alone (its
    ``SYSTEM``, else a System built from its ``SPEC``, ``step``, ``reset`` and optional
    ``done``, ``cost``, ``SETTINGS``, ``REGULATED``)."""
    if isinstance(obj, System):
        return obj
    if not isinstance(obj, str):
        raise ConfigError(f"system must be a System, a shipped system's name or 'module:object', got {obj!r}")
    if obj in SYSTEMS:
        return system(obj)
    where, attr = split_reference(obj)
    if not attr and not where.endswith(".py") and "." not in where:
        raise UnknownSystemError(f"unknown system {obj!r}; valid systems are {', '.join(SYSTEMS)}, "
                                 "or a System given as 'module:object' or 'file.py:object'")
    target = load_reference(obj, "system", defaults=("SYSTEM",))
    if attr and not isinstance(target, System) and callable(target) and not inspect.ismodule(target):
        target = target()
    if not isinstance(target, System):
        target = _system_from_module(target, obj)
    return target.replace(ref=obj)  # a copy: the user's System object stays as it was


def _system_from_module(obj: Any, ref: str) -> System:
    """A System from an object with SPEC, step, reset (or RESETS: the first), done, cost,
    SETTINGS, REGULATED (the attributes `mako tune --plant` reads)."""
    get = lambda *names: next((getattr(obj, n) for n in names if getattr(obj, n, None) is not None), None)
    spec, step = get("SPEC", "spec"), get("step")
    resets = get("RESETS", "resets")
    reset = get("reset", "reset_rest") or (resets[0] if resets else None)
    missing = [k for k, v in (("SPEC", spec), ("step", step), ("reset", reset)) if v is None]
    if missing:
        raise ConfigError(f"system {ref!r} is neither a mako_rs.System nor a plant module "
                          f"(SPEC, step, reset): missing {', '.join(missing)}")
    return System(spec, step, reset, done=get("done"), cost=get("cost"), settings=get("SETTINGS", "settings"),
                  regulation_threshold=get("REGULATED", "regulation_threshold"))
