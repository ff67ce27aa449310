"""A plant as the controller sees it (the core's ``SystemSpec``, crates/mako-core/src/system.rs):
dimensions, input box, set point, weights, and the adaptation/MPC defaults for it. The three
shipped plants are instances (:func:`system_spec`); a user's own plant is one more."""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from mako_rs import _core
from mako_rs.exceptions import ConfigError, InvalidParameterError, NonFiniteError, ShapeError

_VECTORS = {"u_low": "input_dim", "u_high": "input_dim", "x_ref": "state_dim", "q": "state_dim",
            "r": "input_dim", "u_ref": "input_dim", "rls_q": "state_dim", "region_low": "state_dim",
            "region_high": "state_dim", "input_cost": "input_dim", "x_low": "state_dim", "x_high": "state_dim",
            "du_max": "input_dim", "measurement_std": "state_dim"}
# Vectors whose components may be ±inf (a bound or a rate limit that is none); the core's
# JSON spells them "inf" / "-inf".
_INFINITE_OK = ("x_low", "x_high", "du_max")


@dataclass(frozen=True)
class SystemSpec:
    """What the controller needs of a plant. Vectors are physical units except ``q``, ``r``
    (diagonal weights on normalized coordinates, SPEC §5); a scalar is broadcast to the
    dimension. ``q``, ``r`` and the fields after ``u_ref`` (but the three name lists) are the
    controller options, one field per option of the core's table
    (crates/mako-core/src/options.rs; tests/test_options_layers.py keeps the two equal).
    Options left ``None`` take the core's defaults (``mk.controller_option_defaults()``:
    e.g. the soft terminal problem, docs/spec.md §5, where the shipped plants keep the
    paper's hard-then-soft); the resolved values are what the fields then hold.

    ``u_ref``: the input held before an episode's first step (the first move is penalized
    against it); ``None`` keeps the previous episode's last input.

    ``x_low``, ``x_high`` (per state, ±inf: none; either side alone) and ``du_max`` (per
    input and step, ≥ 0) are the plant's limits, in physical units: rows of the MPC's QP
    (``state_constraints`` soft, hard or off; docs/constraints.md). The set point must lie
    within the state bounds. ``measurement_std`` (per state, physical units) is the sensor's
    noise: it turns on the state estimator (``estimator``, ``process_noise_scale``,
    ``adapt_on``; docs/constraints.md, "Measurements").

    ``periodic``: the indices of states that are angles in radians (a fact of the plant, not
    an option): the controller takes each modulo 2π, within π of its set point, before it
    encodes, adapts or plans, so θ and θ + 2π are the same state; ``collect_dataset``
    unwraps them along each episode (no jump of 2π inside a window), and the default stage
    cost wraps the error.

    Examples:
        ```python
        import mako_rs as mk

        spec = mk.SystemSpec("two_tanks", state_dim=2, input_dim=1, u_low=0.0, u_high=1.0,
                             x_ref=[1.0, 1.0], q=[0.0, 1.0], r=0.01,  # Q, R: normalized
                             param_names=["a1", "a2"], alpha=1.5)      # + controller options
        print(spec.horizon, spec.terminal)         # the core's defaults, resolved
        same = mk.SystemSpec.from_json(spec.to_json())
        ```
    """

    name: str
    state_dim: int
    input_dim: int
    u_low: Any
    u_high: Any
    x_ref: Any
    q: Any
    r: Any
    u_ref: Any = None
    alpha: float | None = None
    noise_set: str | None = None
    eps_w: float | None = None
    eps_v: float | None = None
    horizon: int | None = None
    terminal: str | None = None
    terminal_components: str | None = None
    end_weight: float | None = None
    penalize_first_move: bool | None = None
    state_names: Any = None
    input_names: Any = None
    param_names: Any = None
    # The solver and guard options (after the names, so that positional calls keep working).
    max_iter: int | None = None
    carry_over: bool | None = None
    solver: str | None = None
    as_max_iter: int | None = None
    infeasibility_shortcut: bool | None = None
    input_weight: float | None = None
    guard: bool | None = None
    guard_margin: float | None = None
    guard_window: float | None = None
    tol_gap: float | None = None
    tol_feas: float | None = None
    # the rls law's (crates/mako-core/src/rls.rs)
    forgetting: float | None = None
    prior_samples: float | None = None
    prior_ridge: float | None = None
    covariance_reset: float | None = None
    leakage: float | None = None
    rls_q: Any = None
    # the carry-over checkpoint and the fitted region (crates/mako-core/src/guard.rs)
    checkpoint: bool | None = None
    region_low: Any = None
    region_high: Any = None
    region_margin: float | None = None
    # the excitation for identification (crates/mako-core/src/excite.rs)
    excitation: float | None = None
    # the MPC's weight on the input itself, beside r on its changes (crates/mako-core/src/mpc)
    input_cost: Any = None
    # state bounds and input-rate limits: rows of the MPC's QP (crates/mako-core/src/mpc/constraints.rs)
    x_low: Any = None
    x_high: Any = None
    du_max: Any = None
    state_constraints: str | None = None
    constraint_weight: float | None = None
    stay_in_data: bool | None = None
    # the state estimator in front of the plan (crates/mako-core/src/estimator.rs)
    estimator: str | None = None
    measurement_std: Any = None
    process_noise_scale: float | None = None
    adapt_on: str | None = None
    # the soft problem's terminal cost: output or riccati (crates/mako-core/src/mpc/riccati.rs)
    terminal_cost: str | None = None
    # A fact of the plant (not an option): the states that are angles in radians, by index.
    # The controller takes each modulo 2π within π of its set point before it encodes,
    # adapts or plans; collect_dataset unwraps them along each episode; quadratic_cost wraps
    # the error.
    periodic: Any = None

    def __post_init__(self) -> None:
        raw: dict[str, Any] = {}
        for f in fields(self):
            raw[f.name] = getattr(self, f.name)
        for key in ("state_dim", "input_dim"):
            v = raw[key]
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ConfigError(f"SystemSpec {key} must be a positive integer, got {v!r}")
            raw[key] = int(v)
        if not isinstance(raw["name"], str):
            raise ConfigError(f"SystemSpec name must be a str, got {raw['name']!r}")
        for key in ("rls_q", "region_low", "region_high", "input_cost", "x_low", "x_high", "du_max", "measurement_std"):
            if raw[key] is not None and np.size(raw[key]) == 0:
                raw[key] = None  # empty: the rls law's MPC uses q; no fitted region
        for key, dim_key in _VECTORS.items():
            if raw[key] is not None:
                raw[key] = _vector(raw[key], key, raw[dim_key], infinite_ok=key in _INFINITE_OK)
        if raw["periodic"] is not None:
            raw["periodic"] = _indices(raw["periodic"], raw["state_dim"])
        for key in ("state_names", "input_names", "param_names"):
            if raw[key] is not None:
                if isinstance(raw[key], str):
                    raise ConfigError(f"SystemSpec {key} must be a list of names, got a str")
                raw[key] = [str(s) for s in raw[key]]
        for key in ("alpha", "eps_w", "eps_v", "end_weight", "input_weight", "guard_margin", "guard_window",
                    "tol_gap", "tol_feas", "forgetting", "prior_samples", "prior_ridge", "covariance_reset",
                    "leakage", "region_margin", "excitation", "constraint_weight", "process_noise_scale"):
            if raw[key] is not None:
                try:
                    raw[key] = float(raw[key])
                except (TypeError, ValueError):
                    raise ConfigError(f"SystemSpec {key} must be a number, got {raw[key]!r}") from None
                if not math.isfinite(raw[key]):
                    # out of range, as for mk.adapt and mk.Controller (one class per kind)
                    raise InvalidParameterError(f"SystemSpec {key} = {raw[key]} is not finite")
        for key in _INFINITE_OK:
            if raw[key] is not None:
                raw[key] = [_inf_to_json(v) for v in raw[key]]
        resolved = json.loads(_core.resolve_system_spec(json.dumps(raw)))
        for key in _INFINITE_OK:
            resolved[key] = [float(v) for v in resolved[key]]  # "inf" / "-inf" back to floats
        for key, value in resolved.items():
            object.__setattr__(self, key, tuple(value) if isinstance(value, list) else value)

    # -------------------------------------------------------------- views
    @property
    def n(self) -> int:
        return self.state_dim

    @property
    def m(self) -> int:
        return self.input_dim

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (the keys of the constructor; a bound that is none is ``±inf``)."""
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v) for f in fields(self)}

    def to_json(self) -> str:
        """:meth:`to_dict` as JSON (what a model file's ``spec`` metadata holds; ±inf
        spelled ``"inf"`` / ``"-inf"``, as the core reads them)."""
        d = self.to_dict()
        for key in _INFINITE_OK:
            d[key] = [_inf_to_json(v) for v in d[key]]
        return json.dumps(d)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SystemSpec:
        """The spec of a :meth:`to_dict` dict; unknown keys are a ConfigError."""
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ConfigError(f"unknown SystemSpec key(s) {unknown}; valid: {', '.join(sorted(names))}")
        return cls(**d)

    @classmethod
    def from_json(cls, text: str) -> SystemSpec:
        """The spec of a :meth:`to_json` text."""
        try:
            d = json.loads(text)
        except json.JSONDecodeError as e:
            raise ConfigError(f"SystemSpec JSON: {e}") from None
        if not isinstance(d, dict):
            raise ConfigError("SystemSpec JSON must be an object")
        return cls.from_dict(d)


def _checked_init(init: Any) -> Any:
    """The dataclass's __init__, with an unknown keyword a ConfigError naming the valid
    ones (as from SystemSpec.from_dict, a Controller or controller_config)."""
    names = None

    @functools.wraps(init)
    def wrapped(self: Any, *args: Any, **kwargs: Any) -> None:
        nonlocal names
        names = names or [f.name for f in fields(SystemSpec)]
        unknown = sorted(set(kwargs) - set(names))
        if unknown:
            raise ConfigError(f"unknown SystemSpec key(s) {unknown}; valid: {', '.join(names)}")
        init(self, *args, **kwargs)

    return wrapped


SystemSpec.__init__ = _checked_init(SystemSpec.__init__)  # type: ignore[method-assign]


def _indices(value: Any, n: int) -> list[int]:
    """``periodic``: state indices (not names), each once; returned ascending."""
    try:
        arr = np.atleast_1d(np.asarray(value))
    except (TypeError, ValueError):
        raise ConfigError(f"SystemSpec periodic: expected state indices, got {value!r}") from None
    if arr.size and (arr.dtype.kind not in "iu" or arr.ndim != 1):
        raise ConfigError(f"SystemSpec periodic: expected a list of state indices, got {value!r}")
    out = sorted(int(i) for i in arr)
    bad = [i for i in out if not 0 <= i < n]
    if bad:
        raise ConfigError(f"SystemSpec periodic: {bad[0]} is not a state index (state_dim {n})")
    if len(set(out)) != len(out):
        raise ConfigError(f"SystemSpec periodic: {value!r} names a state twice")
    return out


def periodic_states(spec: Any) -> list[int]:
    """The spec's periodic state indices (empty for a spec without any)."""
    return list(getattr(spec, "periodic", None) or ())


def wrap_states(spec: Any, x: Any) -> np.ndarray:
    """``x`` (n,) or (k, n) with each periodic state taken modulo 2π within π of its set
    point, as the controller sees it (crates/mako-core/src/system.rs ``wrap_periodic``)."""
    out = np.array(x, dtype=float, copy=True)
    idx = periodic_states(spec)
    if idx:
        ref = np.asarray(spec.x_ref, dtype=float)[idx]
        d = out[..., idx] - ref
        w = np.mod(d + np.pi, 2 * np.pi) - np.pi
        w = np.where(w == -np.pi, np.pi, w)
        out[..., idx] = np.where((d > np.pi) | (d <= -np.pi), ref + w, out[..., idx])
    return out


def _inf_to_json(v: float) -> float | str:
    """±inf as the core's JSON strings; a finite number as itself."""
    return v if math.isfinite(v) else ("inf" if v > 0 else "-inf")


def _vector(value: Any, what: str, dim: int, infinite_ok: bool = False) -> list[float]:
    if np.iscomplexobj(value):
        raise ShapeError(f"SystemSpec {what}: expected real numbers, got a complex value")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ShapeError(f"SystemSpec {what}: cannot convert to numbers ({e})") from None
    if arr.ndim == 0:
        arr = np.full(dim, float(arr))
    if arr.shape != (dim,):
        raise ShapeError(f"SystemSpec {what}: expected a scalar or shape ({dim},), got shape {arr.shape}")
    bad = np.isnan(arr) if infinite_ok else ~np.isfinite(arr)
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise NonFiniteError(f"SystemSpec {what}[{i}] = {arr[i]} is not " + ("a number (inf: none)" if infinite_ok else "finite"))
    return [float(v) for v in arr]


def system_spec(system: str) -> SystemSpec:
    """The spec of a shipped plant (``"cartpole"``, ``"grn"``, ``"reactor_separator"``).

    Examples:
        ```python
        import mako_rs as mk

        spec = mk.system_spec("cartpole")
        print(spec.x_ref, spec.q, spec.horizon)
        ```
    """
    if not isinstance(system, str):
        raise ConfigError(f"system must be a name (str), got {system!r}")
    return SystemSpec.from_json(_core.system_spec(system))
