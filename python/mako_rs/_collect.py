"""Meta-training data of a user's own plant (SPEC §2 with the user's simulator or logs), in
the dataset format of docs/dataset_format.md.

* :func:`collect_dataset` runs a Python simulator: per task, episodes from ``reset`` under a
  fresh uniform random input from the spec's box at every step, until ``episode_len`` steps
  or ``done(x)``; episodes shorter than a window are dropped; each task gives exactly the
  requested windows per split, the splits from separate episodes (as the shipped data).
* :func:`write_dataset` indexes logged trajectories: whole episodes go to one split each.
* :func:`collect_from_env` adapts a Gymnasium environment whose parameters can be set per
  episode (and its starts chosen), with a map from its observation to the state.
* Under a user's ``policy`` plus a dither instead of random inputs (data near the set point
  of an unstable plant).

The episodes run in the core (``closed_loop::collect_episode``, the episode loop of the
shipped plants' data, driving the Python plant as the closed loop does); windows and
normalization are computed by the core too (``dataset::index_episodes``), the same code as
for the shipped plants. Everything the user passes is checked before the long work
starts, and the file is written atomically: an error or Ctrl-C leaves no file behind.
"""

from __future__ import annotations

import os
import time
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from mako_rs import _core
from mako_rs._arrays import f64, seed_arg, state_vector
from mako_rs._dataset import dataset_lock, finish_dataset, writable_npz
from mako_rs._loop import PlantCallbacks
from mako_rs._plant import System, reset_caller, resolve_system
from mako_rs._progress import progress_bar
from mako_rs._system import SystemSpec, periodic_states, wrap_states
from mako_rs.exceptions import ConfigError, DatasetError, NonFiniteError, ShapeError


class DroppedEpisodesWarning(UserWarning):
    """Episodes of a collection ended (``done``) before one window of 16 states and were
    dropped: warned once per call, with the count (also ``config["dropped_episodes"]``).

    Examples:
        ```python
        import warnings
        import mako_rs as mk

        with warnings.catch_warnings():
            warnings.simplefilter("error", mk.DroppedEpisodesWarning)  # make every drop an error
            ...
        ```
    """

WINDOW: int = _core.WINDOW

StepFn = Callable[[np.ndarray, np.ndarray, np.ndarray, np.random.Generator], Any]
ResetFn = Callable[[np.ndarray, np.random.Generator], Any]


def _check_spec(spec: Any) -> SystemSpec:
    if not isinstance(spec, SystemSpec):
        raise ConfigError(f"spec must be a mako_rs.SystemSpec, got {type(spec).__name__}")
    return spec


def _task_params(task_params: Any) -> np.ndarray:
    tp = f64(task_params, "task_params", (1, 2))
    if tp.ndim == 1:
        tp = tp[:, None]
    if tp.shape[0] == 0 or tp.shape[1] == 0:
        raise ShapeError(f"task_params: expected (N, p) with N, p >= 1, got shape {tp.shape}")
    if not np.all(np.isfinite(tp)):
        raise NonFiniteError(f"task_params: task {int(np.flatnonzero(~np.isfinite(tp).all(1))[0])} is not finite")
    return tp


def collect_dataset(
    spec: SystemSpec | System | str,
    step: StepFn | Any = None,
    reset: ResetFn | Any = None,
    task_params: Any = None,
    out: str | os.PathLike[str] | None = None,
    *,
    done: Callable[[np.ndarray], bool] | None = None,
    episode_len: int = 200,
    train_windows: int = 50_000,
    val_windows: int = 5_000,
    test_windows: int = 5_000,
    seed: int = 0,
    progress: bool = True,
    max_attempts: int | None = None,
    policy: Callable[[np.ndarray, np.ndarray], Any] | None = None,
    excitation: float = 0.1,
) -> dict[str, Any]:
    """Collect a multi-task dataset from a Python simulator; write it to ``out`` (.npz).

    ``collect_dataset(system, task_params, out, ...)``: ``system`` a :class:`System` (its
    ``step``, ``reset`` and ``done``), a shipped system's name or ``"module:object"``. The
    older form ``collect_dataset(spec, step, reset, task_params, out, ...)`` gives the parts.

    ``step(x, u, theta, rng) -> x_next`` advances one control step from state ``x`` under
    input ``u`` at parameters ``theta`` (its noise, if any, from ``rng``);
    ``reset(theta, rng) -> x0`` draws an initial state (the older order ``reset(rng, theta)``
    still works, with a DeprecationWarning). ``task_params`` (N, p): one row per
    task. Inputs are uniform draws from ``[spec.u_low, spec.u_high]``, or, with
    ``policy(x, theta) -> u`` (for example a stabilizing controller, so that an unstable
    plant's data lie near its set point), the policy's input plus a dither: ``excitation``
    × the input box's half width × a uniform draw in [−1, 1], clipped to the box (the
    applied input is what the dataset records). Each task gives
    ``train_windows``/``val_windows``/``test_windows`` windows of 16 states; an episode
    that ends (``done``) before 16 states is dropped, and the drops are counted
    (``config["dropped_episodes"]``) and warned about once. Seeded: the same arguments give
    the same file. Returns the arrays.

    Examples:
        ```python
        import numpy as np
        import mako_rs as mk

        spec = mk.SystemSpec("tank", state_dim=1, input_dim=1, u_low=0.0, u_high=1.0,
                             x_ref=0.5, q=1.0, r=0.01, param_names=["a"])

        def step(x, u, theta, rng):
            return x + 0.1 * (u - theta[0] * np.sqrt(np.maximum(x, 0.0)))

        def reset(theta, rng):
            return rng.uniform(0.2, 0.8, size=1)

        tank = mk.System(spec, step, reset)
        data = mk.collect_dataset(tank, [[0.4], [0.6]], "data/tank.npz",
                                  train_windows=200, val_windows=20, test_windows=20,
                                  progress=False)
        print(data["task_params"].shape)  # (2, 1)
        ```
    """
    if not isinstance(spec, SystemSpec):  # collect_dataset(system, task_params, out, ...)
        spec, step, reset, task_params, out, done = _system_form(spec, step, reset, task_params, out, done)
    elif step is None or reset is None or task_params is None:
        raise ConfigError("collect_dataset(spec, step, reset, task_params): give step(x, u, theta, rng), "
                          "reset(theta, rng) and task_params (or collect_dataset(system, task_params))")
    spec = _check_spec(spec)
    tp = _task_params(task_params)
    seed = seed_arg(seed)
    for name, v in (("episode_len", episode_len), ("train_windows", train_windows)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ConfigError(f"{name} must be a positive integer, got {v!r}")
    for name, v in (("val_windows", val_windows), ("test_windows", test_windows)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
            raise ConfigError(f"{name} must be a non-negative integer, got {v!r}")
    if episode_len + 1 < WINDOW:
        raise ConfigError(f"episode_len {episode_len} gives episodes shorter than a window ({WINDOW} states)")
    for name, fn in (("step", step), ("reset", reset), ("done", done), ("policy", policy)):
        if fn is not None and not callable(fn):
            raise ConfigError(f"{name} must be callable, got {fn!r}")
    if isinstance(excitation, bool) or not isinstance(excitation, (int, float, np.floating)) \
            or not 0.0 <= float(excitation) <= 1.0:
        raise ConfigError(f"excitation must be a number in [0, 1] (a fraction of the input box), got {excitation!r}")
    reset = reset_caller(reset)  # reset(theta, rng); the older reset(rng, theta) warns
    path = None if out is None else writable_npz(out)
    with dataset_lock(path):  # before any work: a second writer of `out` fails at once
        n, m = spec.state_dim, spec.input_dim
        lo, hi = np.asarray(spec.u_low), np.asarray(spec.u_high)
        # One probe call of each callable before the long work: a wrong shape or a NaN is
        # reported now, not after minutes.
        probe = np.random.default_rng([seed, 2**32])
        x = state_vector(reset(tp[0].copy(), probe), n, "reset(theta, rng)")
        state_vector(step(x, (lo + hi) / 2, tp[0].copy(), probe), n, "step(x, u, theta, rng)")
        applied: list[np.ndarray] = []  # under a policy: the inputs of the current episode
        plant_step = step
        if policy is not None:
            state_vector(policy(x, tp[0].copy()), m, "policy(x, theta)")  # one probe: (m,), finite
            half = np.where(np.isfinite(hi - lo), (hi - lo) / 2, 1.0)

            def plant_step(x: np.ndarray, u: np.ndarray, theta: np.ndarray, rng: np.random.Generator) -> Any:
                # u: the episode's uniform draw, used as the dither's source
                dither = float(excitation) * half * (2 * (u - lo) / np.where(hi > lo, hi - lo, 1.0) - 1)
                ua = np.clip(state_vector(policy(x, theta), m, "policy(x, theta)") + dither, lo, hi)
                applied.append(ua)
                return step(x, ua, theta, rng)

        plant, stop = PlantCallbacks(System(spec, plant_step, reset, done), None), done is not None
        targets = (int(train_windows), int(val_windows), int(test_windows))
        limit = max_attempts or 1000 + 10 * sum(targets)
        xs_all: list[np.ndarray] = []
        us_all: list[np.ndarray] = []
        ep_task: list[int] = []
        ep_split: list[int] = []
        ep_take: list[int] = []
        bar = progress_bar(sum(targets) * len(tp), f"{spec.name} dataset", progress, unit="window")
        t0 = time.perf_counter()
        steps = dropped = episodes = 0
        try:
            for task, theta in enumerate(tp):
                input_rng = np.random.default_rng([seed, task, 0])
                plant_rng = np.random.default_rng([seed, task, 1])
                attempts = 0
                for split, target in enumerate(targets):
                    have = 0
                    while have < target:
                        attempts += 1
                        if attempts > limit:
                            raise DatasetError(
                                f"task {task}: {attempts - 1} episodes and still short of windows; episodes keep "
                                f"ending (done) before {WINDOW} states")
                        who = f"task {task} episode {len(ep_task)}"
                        U = input_rng.uniform(lo, hi, size=(episode_len, m))
                        applied.clear()
                        # reset, then the steps under U until done(x): in the core (the
                        # plant's generator passed to both, every state checked)
                        X = unwrap_episode(spec, _core.collect_episode(plant, theta, U, plant_rng, who, state_vector,
                                                                       stop))
                        length = len(X)
                        steps += length - 1
                        episodes += 1
                        if policy is not None:
                            U = np.asarray(applied, dtype=float).reshape(-1, m)
                        if length < WINDOW:
                            dropped += 1
                            continue
                        take = min(length - WINDOW + 1, target - have)
                        xs_all.append(X)
                        us_all.append(np.vstack([U[: length - 1], np.zeros((1, m))]))
                        ep_task.append(task)
                        ep_split.append(split)
                        ep_take.append(take)
                        have += take
                        bar.update(take)
        finally:
            bar.close()
        elapsed = time.perf_counter() - t0
        if dropped:
            warnings.warn(f"{spec.name}: {dropped} of {episodes} episodes ended before {WINDOW} states (done) and "
                          f"were dropped", DroppedEpisodesWarning, stacklevel=2)
        d = _core.index_episodes(np.concatenate(xs_all), np.concatenate(us_all), _starts(xs_all), ep_task,
                                 ep_split, ep_take)
        d["task_params"] = tp
        config = {
            "source": "collect_dataset", "system": spec.name, "num_tasks": len(tp),
            "train_windows": targets[0], "val_windows": targets[1], "test_windows": targets[2],
            "episode_len": int(episode_len), "seed": seed, "early_stop": done is not None,
            "n": n, "m": m, "steps": steps, "generation_seconds": elapsed, "episodes": episodes,
            "dropped_episodes": dropped, "policy": None if policy is None else getattr(policy, "__qualname__", "policy"),
            "excitation": None if policy is None else float(excitation),
            "steps_per_second": steps / elapsed if elapsed > 0 else None,
        }
        return finish_dataset(d, spec, config, path)


def unwrap_episode(spec: SystemSpec, X: np.ndarray) -> np.ndarray:
    """An episode's periodic states made continuous (no jump of 2π between steps) and
    shifted by whole turns so that the first lies within π of the set point: the windows of
    an angle that crosses ±π are then smooth, as the model must predict them."""
    idx = periodic_states(spec)
    if not idx or len(X) == 0:
        return X
    X = np.array(X, dtype=float, copy=True)
    X[:, idx] = np.unwrap(X[:, idx], axis=0)
    first = wrap_states(spec, X[0])
    X[:, idx] += (first[idx] - X[0, idx])
    return X


def _system_form(system: Any, step: Any, reset: Any, task_params: Any, out: Any,
                 done: Any) -> tuple[SystemSpec, Any, Any, Any, Any, Any]:
    """``collect_dataset(system, task_params, out)``'s arguments in the older form's order:
    positionally, ``task_params`` and ``out`` arrive where the older form has step and reset."""
    if not isinstance(system, (System, str)):
        raise ConfigError(f"collect_dataset needs a System, a shipped system's name, 'module:object' or a "
                          f"SystemSpec with step and reset, got {type(system).__name__}")
    if callable(step) or callable(reset):  # the older form with something else than a SystemSpec
        if isinstance(system, System):
            raise ConfigError("collect_dataset(system, task_params, out, ...): step and reset belong to the System")
        _check_spec(system)
    sys_ = resolve_system(system)
    for name, positional, keyword in (("task_params", step, task_params), ("out", reset, out)):
        if positional is not None and keyword is not None:
            raise ConfigError(f"collect_dataset(system, task_params, out): {name} given twice")
    task_params = step if step is not None else task_params
    out = reset if reset is not None else out
    if task_params is None:
        raise ConfigError(f"collect_dataset({sys_.name!r}, task_params): give the tasks' parameters (N, p)")
    if sys_.reset is None:
        raise ConfigError(f"System {sys_.name!r} has no reset(theta, rng): collect_dataset needs one")
    if done is not None and sys_.done is not None:
        raise ConfigError("done belongs to the System (mk.System(spec, step, reset, done)); give it there")
    return sys_.spec, sys_.step, sys_.reset, task_params, out, done if done is not None else sys_.done


def _starts(xs: Sequence[np.ndarray]) -> list[int]:
    return [0, *np.cumsum([len(x) for x in xs]).tolist()]


def write_dataset(
    spec: SystemSpec,
    episodes: Sequence[tuple[Any, Any]],
    episode_task: Sequence[int],
    task_params: Any,
    out: str | os.PathLike[str] | None = None,
    *,
    val_fraction: float = 0.1,
    test_fraction: float = 0.1,
    episode_split: Sequence[int] | None = None,
    seed: int = 0,
) -> dict[str, Any]:
    """A dataset from logged trajectories: ``episodes`` is a list of ``(X, U)`` with X of
    (T+1, n) states and U of (T, m) inputs (U[k] applied at X[k]; a (T+1, m) U's last row
    is ignored), ``episode_task`` the task of each, ``task_params`` (N, p).

    Splits are by episode: per task, a seeded shuffle puts ``test_fraction`` and
    ``val_fraction`` of its episodes (rounded, keeping at least one for training) into the
    test and validation splits, or ``episode_split`` (0 train, 1 val, 2 test) gives them.
    Every window of every episode is used. Normalization as for the shipped data.

    Examples:
        ```python
        import numpy as np
        import mako_rs as mk

        spec = mk.SystemSpec("tank", state_dim=1, input_dim=1, u_low=0.0, u_high=1.0,
                             x_ref=0.5, q=1.0, r=0.01, param_names=["a"])

        def step(x, u, theta, rng):
            return x + 0.1 * (u - theta[0] * np.sqrt(np.maximum(x, 0.0)))

        rng = np.random.default_rng(0)
        episodes, episode_task = [], []
        for task, a in enumerate([0.4, 0.6]):
            for _ in range(5):                           # five logged episodes per task
                U = rng.uniform(0.0, 1.0, size=(40, 1))
                X = [np.array([0.5])]
                for u in U:
                    X.append(step(X[-1], u, [a], rng))
                episodes.append((np.array(X), U))
                episode_task.append(task)
        data = mk.write_dataset(spec, episodes, episode_task, [[0.4], [0.6]], "data/logs.npz",
                                val_fraction=0.2, test_fraction=0.2)
        ```
    """
    spec = _check_spec(spec)
    tp = _task_params(task_params)
    seed = seed_arg(seed)
    if not isinstance(episodes, (list, tuple)) or len(episodes) == 0:
        raise DatasetError("episodes: an empty list (need at least one (X, U) episode per task)")
    tasks = [int(t) for t in np.asarray(episode_task).reshape(-1)]
    if len(tasks) != len(episodes):
        raise ShapeError(f"episode_task has {len(tasks)} entries for {len(episodes)} episodes")
    bad = [t for t in tasks if not 0 <= t < len(tp)]
    if bad:
        raise ConfigError(f"episode_task {bad[0]} is not a task of task_params (0..{len(tp) - 1})")
    missing = sorted(set(range(len(tp))) - set(tasks))
    if missing:
        raise DatasetError(f"tasks {missing} of task_params have no episode")
    for name, v in (("val_fraction", val_fraction), ("test_fraction", test_fraction)):
        if not 0.0 <= float(v) < 1.0:
            raise ConfigError(f"{name} must lie in [0, 1), got {v}")
    n, m = spec.state_dim, spec.input_dim
    xs, us = [], []
    for e, ep in enumerate(episodes):
        if not isinstance(ep, (tuple, list)) or len(ep) != 2:
            raise ShapeError(f"episode {e}: expected an (X, U) pair")
        X = f64(ep[0], f"episode {e} X", 2)
        U = f64(ep[1], f"episode {e} U", 2)
        if X.shape[1] != n:
            raise ShapeError(f"episode {e}: X has shape {X.shape}, expected (T+1, {n}) (the spec's state_dim)")
        if U.shape[1:] != (m,) or U.shape[0] not in (X.shape[0] - 1, X.shape[0]):
            raise ShapeError(f"episode {e}: U has shape {U.shape}, expected ({X.shape[0] - 1}, {m}) for X of {X.shape}")
        if X.shape[0] < WINDOW:
            raise DatasetError(f"episode {e} has {X.shape[0]} states, fewer than one window ({WINDOW})")
        for what, a in (("X", X), ("U", U[: X.shape[0] - 1])):
            if not np.all(np.isfinite(a)):
                r = int(np.flatnonzero(~np.isfinite(a).all(1))[0])
                raise NonFiniteError(f"episode {e}: {what} row {r} is not finite")
        xs.append(unwrap_episode(spec, X))
        us.append(np.vstack([U[: X.shape[0] - 1], np.zeros((1, m))]))
    if episode_split is None:
        splits = _split_episodes(tasks, len(tp), float(val_fraction), float(test_fraction), seed)
    else:
        splits = [int(s) for s in np.asarray(episode_split).reshape(-1)]
        if len(splits) != len(episodes) or any(s not in (0, 1, 2) for s in splits):
            raise ConfigError("episode_split: one of 0 (train), 1 (val), 2 (test) per episode")
    no_train = sorted(set(range(len(tp))) - {t for t, s in zip(tasks, splits) if s == 0})
    if no_train:
        raise DatasetError(f"tasks {no_train} have no training episode")
    d = _core.index_episodes(np.concatenate(xs), np.concatenate(us), _starts(xs), tasks, splits, None)
    d["task_params"] = tp
    config = {"source": "write_dataset", "system": spec.name, "num_tasks": len(tp), "episodes": len(xs),
              "val_fraction": float(val_fraction), "test_fraction": float(test_fraction),
              "explicit_splits": episode_split is not None, "seed": seed, "n": n, "m": m}
    return finish_dataset(d, spec, config, None if out is None else writable_npz(out))


def _split_episodes(tasks: list[int], num_tasks: int, val: float, test: float, seed: int) -> list[int]:
    splits = [0] * len(tasks)
    rng = np.random.default_rng(seed)
    for t in range(num_tasks):
        idx = [i for i, ti in enumerate(tasks) if ti == t]
        order = rng.permutation(len(idx))
        k_test = min(round(test * len(idx)), len(idx) - 1)
        k_val = min(round(val * len(idx)), len(idx) - 1 - k_test)
        for j, o in enumerate(order):
            splits[idx[o]] = 2 if j < k_test else 1 if j < k_test + k_val else 0
    return splits


def collect_from_env(
    spec: SystemSpec,
    env: Any,
    task_params: Any,
    out: str | os.PathLike[str] | None = None,
    *,
    set_params: Callable[[Any, np.ndarray], None] | None = None,
    reset_options: Callable[[np.ndarray], dict[str, Any]] | None = None,
    state_of: Callable[[Any, Any], Any] | None = None,
    **kwargs: Any,
) -> dict[str, Any]:
    """:func:`collect_dataset` on a Gymnasium environment whose parameters can be set per
    episode: ``set_params(env, theta)`` before each ``env.reset``, and/or
    ``reset_options(theta)`` giving the ``options`` of ``env.reset`` (mako's own envs:
    ``lambda th: {"params": th}``; a start distribution, e.g. near upright). At least one of
    the two is needed (else every task would be the same plant). An episode ends at
    ``terminated``/``truncated`` or ``episode_len`` steps. The environment holds its own
    state: ``step`` ignores the ``x`` it is given and steps the env.

    ``state_of(obs, env) -> x``: the state the controller sees, from the observation (and
    the env, for what the observation lacks). Default: the observation is the state. For
    Gymnasium's ``Pendulum-v1``, whose observation is [cos θ, sin θ, θ̇]:
    ``state_of=lambda obs, env: np.array([np.arctan2(obs[1], obs[0]), obs[2]])`` (an angle:
    declare it periodic in the spec). Every keyword of :func:`collect_dataset` passes
    through (``policy``, ``excitation``, ``episode_len``, windows, ``seed``, ...).

    Examples:
        ```python
        import gymnasium as gym
        import mako_rs as mk

        env = gym.make("mako/GRN-v0")
        data = mk.collect_from_env(mk.system_spec("grn"), env, [[4.0, 4.0], [6.0, 6.0]],
                                   reset_options=lambda theta: {"params": theta},
                                   episode_len=50, train_windows=100, val_windows=10,
                                   test_windows=10, progress=False)
        ```
    """
    if set_params is None and reset_options is None:
        raise ConfigError("collect_from_env needs set_params(env, theta) or reset_options(theta) (or both): "
                          "without them every task is the same plant")
    for name, fn in (("set_params", set_params), ("reset_options", reset_options), ("state_of", state_of)):
        if fn is not None and not callable(fn):
            raise ConfigError(f"{name} must be callable, got {fn!r}")
    for name in ("reset", "step"):
        if not callable(getattr(env, name, None)):
            raise ConfigError(f"env has no {name}() method: not a Gymnasium environment ({type(env).__name__})")
    ended = [False]
    observe = (lambda obs: obs) if state_of is None else (lambda obs: state_of(obs, env))

    def reset(theta: np.ndarray, rng: np.random.Generator) -> Any:
        if set_params is not None:
            set_params(env, theta)
        options = reset_options(theta) if reset_options is not None else None
        obs, _info = env.reset(seed=int(rng.integers(2**31)), options=options)
        ended[0] = False
        return observe(obs)

    def step(x: np.ndarray, u: np.ndarray, theta: np.ndarray, rng: np.random.Generator) -> Any:
        obs, _r, terminated, truncated, _info = env.step(u.astype(np.float32) if _float32(env) else u)
        ended[0] = bool(terminated or truncated)
        return observe(obs)

    user_done = kwargs.pop("done", None)

    def done(x: np.ndarray) -> bool:
        return ended[0] or bool(user_done and user_done(x))

    return collect_dataset(spec, step, reset, task_params, out, done=done, **kwargs)


def _float32(env: Any) -> bool:
    space = getattr(env, "action_space", None)
    return getattr(space, "dtype", None) == np.float32
