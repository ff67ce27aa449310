"""The MAKO controller (Rust), its configuration, and the engine's pure kernels."""

from __future__ import annotations

import functools
from typing import Any

import numpy as np

from mako_rs import _core
from mako_rs._arrays import f64
from mako_rs._diagnose import warn_outside_data
from mako_rs._model import KoopmanModel, check_data_range, controller_choice, tuned_options
from mako_rs._system import SystemSpec, system_spec
from mako_rs.exceptions import ConfigError, ShapeError

ADAPTATIONS = ("nominal", "robust", "none", "rls", "auto")
# The recommended controller: the law (and options) chosen for the model in closed loop
# (mako_rs._choice, `mako tune`), recorded in its file; without a record, DEFAULT_CHOICE.
AUTO = "auto"


def default_choice(model: KoopmanModel) -> dict[str, Any]:
    """The recommended controller of a model file that records no choice: the least-squares
    law on the lifted model where the file has one, else the paper's robust law, both with
    the carry-over checkpoint (docs/adaptation.md, "The recommended controller", has the
    measurements behind it).

    Examples:
        ```python
        import mako_rs as mk

        print(mk.default_choice(mk.pretrained("grn")))  # {'adaptation': 'rls', 'checkpoint': True}
        ```
    """
    law = "rls" if model.lifted_operators() is not None else "robust"
    return {"adaptation": law, "checkpoint": True}


def resolve_adaptation(model: KoopmanModel | None, adaptation: str) -> tuple[str, dict[str, Any]]:
    """The law and the options ``adaptation`` stands for: ``"auto"`` is the model file's
    recorded choice (:func:`mako_rs.tuning.tune_adaptation`), else :func:`default_choice`;
    any other name is itself, with no options."""
    if adaptation != AUTO:
        return adaptation, {}
    if model is None:
        raise ConfigError("adaptation='auto' is chosen per model: give the model (controller_config(system, 'auto', model))")
    rec = controller_choice(model)
    chosen = dict(rec["chosen"]) if rec is not None else default_choice(model)
    return str(chosen.pop("adaptation")), chosen


def fitted_region(model: KoopmanModel | None, options: dict[str, Any]) -> dict[str, Any]:
    """``options`` with the checkpoint's fitted region (``region_low``/``region_high``) taken
    from the model file's ``data_range`` where the checkpoint is on and no region is given."""
    if not options.get("checkpoint") or model is None or options.get("region_low") is not None \
            or options.get("region_high") is not None:
        return options
    rng = check_data_range(model)
    if rng is None:
        return options
    return {**options, "region_low": [float(v) for v in rng["x_min"]], "region_high": [float(v) for v in rng["x_max"]]}


def data_bounds(model: KoopmanModel | None, spec: SystemSpec, options: dict[str, Any]) -> dict[str, Any]:
    """``options`` with ``stay_in_data`` (an option or the spec's) turned into state bounds:
    the model file's ``data_range`` (widened to hold the set point), intersected with the
    bounds already given (``x_low``/``x_high`` in ``options``, else the spec's)."""
    if not options.get("stay_in_data", spec.stay_in_data):
        return options
    rng = check_data_range(model) if model is not None else None
    if rng is None:
        raise ConfigError("stay_in_data bounds the states by the model file's data_range, and "
                          + ("no model was given" if model is None else f"{model.path} has none"))
    ref = np.asarray(spec.x_ref, dtype=float)
    lo = np.minimum(np.asarray(rng["x_min"], dtype=float), ref)
    hi = np.maximum(np.asarray(rng["x_max"], dtype=float), ref)
    for key, side, pick in (("x_low", lo, np.maximum), ("x_high", hi, np.minimum)):
        given = options.get(key)
        if given is None:
            given = getattr(spec, key) or None
        if given is not None and np.size(given):
            side = pick(side, np.broadcast_to(np.asarray(given, dtype=float), side.shape))
        options = {**options, key: [float(v) for v in side]}
    return options


# Weights in physical units: q_physical[i] weighs (x_i − x_ref,i)² and r_physical[j] weighs
# Δu_j² in the plant's own units; the MPC's q, r are on the model's normalized coordinates,
# so q = q_physical · x_std², r = r_physical · u_std² (the data's scales, known once a model
# is trained on them).
PHYSICAL_WEIGHTS = {"q_physical": ("q", "x_std"), "r_physical": ("r", "u_std")}


def physical_weights(model: KoopmanModel | None, options: dict[str, Any]) -> dict[str, Any]:
    """``options`` with ``q_physical`` / ``r_physical`` converted to ``q`` / ``r`` with the
    model's normalization (module comment above)."""
    if not any(k in options for k in PHYSICAL_WEIGHTS):
        return options
    out = dict(options)
    for key, (target, scale) in PHYSICAL_WEIGHTS.items():
        if key not in out:
            continue
        value = out.pop(key)
        if target in out and out[target] is not None:
            raise ConfigError(f"give {target} (normalized) or {key} (physical units), not both")
        if model is None:
            raise ConfigError(f"{key} needs the model's normalization (a Controller of a model file)")
        std = np.asarray(getattr(model, scale), dtype=float)
        try:
            w = np.broadcast_to(np.asarray(value, dtype=float), std.shape)
        except (TypeError, ValueError):
            raise ConfigError(f"{key}: expected a number or {std.size} numbers, got {value!r}") from None
        if not np.all(np.isfinite(w)) or np.any(w < 0):
            raise ConfigError(f"{key}: every weight must be finite and >= 0, got {np.asarray(value).tolist()}")
        out[target] = [float(v) for v in w * std**2]
    return out


def controller_config(system: str | SystemSpec, adaptation: str = "robust", model: KoopmanModel | None = None,
                      **options: Any) -> Any:
    """The resolved configuration: the defaults of ``system`` (a shipped plant's name or a
    :class:`SystemSpec`), then, for the paper's adaptive laws, the values a tuning recorded in
    ``model`` (:mod:`mako_rs.tuning`), then ``options``: any of :func:`controller_options`
    (the core's one table, crates/mako-core/src/options.rs, with its defaults in
    :func:`controller_option_defaults`). With a ``model``, ``q_physical`` and ``r_physical``
    give the weights in the plant's own units instead of ``q``, ``r`` (converted with the
    model's x_std, u_std: q = q_physical · x_std²).

    Examples:
        ```python
        import mako_rs as mk

        cfg = mk.controller_config("grn", "robust", alpha=1.5, horizon=20)
        print(cfg.to_dict()["alpha"], cfg.to_dict()["horizon"])  # 1.5 20
        ```
    """
    valid = controller_options()
    if not isinstance(adaptation, str):
        raise ConfigError(f"adaptation must be a name ({', '.join(ADAPTATIONS)}), got {adaptation!r}")
    options = physical_weights(model, options)
    law, chosen = resolve_adaptation(model, adaptation)
    if model is not None and adaptation in ("nominal", "robust"):  # a tuning is of the paper's laws
        options = {**tuned_options(model), **options}
    options = fitted_region(model, {**chosen, **options})
    adaptation = law
    unknown = sorted(set(options) - set(valid))
    if unknown:
        raise ConfigError(f"unknown controller option(s) {unknown}; valid: {', '.join(valid)}")
    if isinstance(system, SystemSpec):
        options = data_bounds(model, system, options)
    elif isinstance(system, str) and options.get("stay_in_data"):
        options = data_bounds(model, system_spec(system), options)
    spec = None
    if isinstance(system, SystemSpec):
        spec, system = system.to_json(), system.name
    if not isinstance(system, str) or not isinstance(adaptation, str):
        raise ConfigError(f"system must be a name (str) or a SystemSpec and adaptation a name, "
                          f"got {system!r}, {adaptation!r}")
    for key in ("q", "r", "input_cost", "x_low", "x_high", "du_max", "measurement_std"):
        if key in options and options[key] is not None:
            try:
                options[key] = [float(v) for v in np.atleast_1d(options[key])]
            except (TypeError, ValueError) as e:
                raise ConfigError(f"controller option {key}: {e}") from None
    try:
        return _core.ControllerConfig(system, adaptation, spec=spec, **options)
    except (TypeError, ValueError, OverflowError) as e:  # a value of the wrong type (or a negative count)
        raise ConfigError(f"controller options: {e}") from None


@functools.cache
def controller_option_defaults() -> dict[str, Any]:
    """Every controller option with the core's one default (a user's plant; ``q`` and ``r``
    are empty: a spec sets them). A shipped plant's spec overrides some
    (:func:`mako_rs.system_spec`).

    Examples:
        ```python
        import mako_rs as mk

        print(mk.controller_option_defaults()["terminal"])  # 'soft'
        ```
    """
    return dict(_core.controller_option_defaults())


def controller_options() -> tuple[str, ...]:
    """The controller option names, in the core's order (crates/mako-core/src/options.rs).

    Examples:
        ```python
        import mako_rs as mk

        assert "alpha" in mk.controller_options()
        ```
    """
    return tuple(controller_option_defaults())


class Controller:
    """encode → adapt → MPC, one call per control step; physical units in and out.

    ``spec``: the plant (a :class:`SystemSpec`, or a shipped plant's name); ``None`` takes
    the spec the model file carries, or the shipped plant the model was trained on. Input
    bounds and the set point come from the spec. ``adaptation``: ``"auto"`` (default: the
    recommended controller, the law and options recorded in the model file by ``mako tune``,
    else :func:`default_choice`), or one law by name: "nominal" (MAKO), "robust"
    (MAKO-Robust), "rls" (MAKO-RLS) or "none" (MAKO-frozen); ``options`` override the spec's
    controller defaults and the file's choice.
    ``Controller(model, spec, **ctrl.config_dict())`` rebuilds ``ctrl``: the dict's
    ``system`` is accepted when it names the spec's plant.

    A noisy sensor: ``measurement_std`` (physical units, per state) turns on the state
    estimator in the Rust step (options ``estimator``, ``process_noise_scale``, ``adapt_on``;
    :attr:`estimate` is its x̂), or ``estimator=obj`` plugs in your own, any object with
    ``update(y, u_prev) -> x̂`` (docs/constraints.md, "Measurements").

    Examples:
        ```python
        import mako_rs as mk

        model = mk.pretrained("cartpole")
        ctrl = mk.Controller(model, "cartpole", adaptation="robust", horizon=20)
        plant = mk.Plant("cartpole", params=[0.15, 0.75])
        x = plant.sample_initial_state(0)
        for _ in range(20):
            x = plant.step(x, ctrl.step(x))
        print(ctrl.last_step["status"], ctrl.plan().shape)  # solver status, plan (H, m)
        ```
    """

    def __init__(self, model: KoopmanModel, spec: str | SystemSpec | None = None,
                 adaptation: str = AUTO, **options: Any) -> None:
        if not isinstance(model, KoopmanModel):
            raise ConfigError(f"Controller needs a KoopmanModel (mk.pretrained or KoopmanModel.load), got {model!r}")
        self.model = model
        self.spec = resolve_spec(model, spec)
        if (self.spec.state_dim, self.spec.input_dim) != (model.n, model.m):
            raise ShapeError(
                f"system {self.spec.name!r} has state_dim={self.spec.state_dim}, input_dim={self.spec.input_dim} "
                f"but the model {model.path} has n={model.n}, m={model.m}")
        self.system = self.spec.name
        named = options.pop("system", self.system)
        if named != self.system:
            raise ConfigError(f"the options name system {named!r} but the controller is for {self.system!r}")
        self._user_estimator = user_estimator(options)
        self._user_estimate: np.ndarray | None = None
        self._u_prev: np.ndarray | None = None
        if self._user_estimator is not None:  # the object runs here, in front of the core's step
            options = {**options, "estimator": "none"}
        self.config = controller_config(self.spec, adaptation, model, **options)
        warn_outside_data(model, self.spec)
        self._inner = _core.Controller(model._inner, self.config)

    def reset(self, reset_operators: bool = False) -> None:
        """Start an episode. Operators carry over unless ``carry_over=False`` was configured
        or ``reset_operators`` is given. An estimator object's ``reset()`` is called, if it has one."""
        self._inner.reset(reset_operators)
        self._u_prev, self._user_estimate = None, None
        reset = getattr(self._user_estimator, "reset", None)
        if callable(reset):
            reset()

    def step(self, x: Any) -> np.ndarray:
        """One control step at the measured state ``x`` (n,): the input u (m,) to apply. With
        an estimator object (option ``estimator``), ``x`` is its measurement ``y``: the law and
        the plan see ``estimator.update(y, u_prev)`` (``u_prev`` the input applied since the
        last step, None at an episode's first)."""
        y = f64(x, "x", 1)
        if self._user_estimator is not None:
            xhat = f64(self._user_estimator.update(y.copy(), None if self._u_prev is None else self._u_prev.copy()),
                       "the estimator's update(y, u)", 1)
            if xhat.shape != y.shape:
                raise ShapeError(f"the estimator's update(y, u) returned shape {xhat.shape}, expected {y.shape}")
            self._user_estimate, y = xhat, xhat
        u = self._inner.step(y)
        self._u_prev = u
        return u

    @property
    def checkpoint_restores(self) -> int:
        """How many episodes the carry-over checkpoint (option ``checkpoint``) rolled back to
        the operators of the last good episode."""
        return int(self._inner.checkpoint_restores)

    @property
    def riccati_weight(self) -> np.ndarray | None:
        """The Riccati terminal weight W (n×n, normalized coordinates) the plan's terminal cost
        uses with ``terminal_cost="riccati"``, or None (option off, or no converged solution
        on the current model: then the output cost e_w‖e_H‖²_Q)."""
        return self._inner.riccati_weight

    @property
    def riccati_fallbacks(self) -> int:
        """Models (one per adapted step) on which ``terminal_cost="riccati"`` had no converged
        solution, so that the step kept the output terminal cost."""
        return int(self._inner.riccati_fallbacks)

    @property
    def last_step(self) -> dict[str, Any] | None:
        """Problem used, solver status and iterations, and timings (s) of the last step."""
        return self._inner.last_step

    @property
    def estimate(self) -> np.ndarray | None:
        """The state estimate x̂ (physical units) the last step planned from, when a state
        estimator runs (options ``estimator``, ``measurement_std``, or an estimator object);
        else None."""
        if self._user_estimator is not None:
            return None if self._user_estimate is None else self._user_estimate.copy()
        return self._inner.estimate

    def operators(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The current (adapted) operators (A, B, C) in normalized coordinates."""
        return self._inner.operators()

    def plan(self) -> np.ndarray:
        """The last MPC plan in physical units, (H, m)."""
        return self._inner.plan()

    def config_dict(self) -> dict[str, Any]:
        """``system``, ``adaptation`` and every option: ``Controller(model, spec,
        **ctrl.config_dict())`` rebuilds this controller."""
        return self.config.to_dict()


def user_estimator(options: dict[str, Any]) -> Any:
    """The estimator object of ``options["estimator"]`` (anything with ``update(y, u) -> x̂``),
    or None when the option is a name or absent."""
    est = options.get("estimator")
    if est is None or isinstance(est, str):
        return None
    if not callable(getattr(est, "update", None)):
        raise ConfigError(f"estimator must be a name (auto, none, kalman) or an object with update(y, u) -> x_hat, "
                          f"got {est!r}")
    if options.get("measurement_std") is not None:
        raise ConfigError("give measurement_std to the built-in estimator or an estimator object, not both")
    return est


def resolve_spec(model: KoopmanModel, spec: str | SystemSpec | None) -> SystemSpec:
    """The plant a controller for ``model`` is built for (see :class:`Controller`)."""
    if isinstance(spec, SystemSpec):
        return spec
    if isinstance(spec, str):
        return system_spec(spec)
    if spec is not None:
        raise ConfigError(f"spec must be a SystemSpec, a shipped system's name or None, got {spec!r}")
    if model.spec is not None:
        return model.spec
    try:
        return system_spec(model.system)
    except _core.UnknownSystemError:
        raise ConfigError(
            f"{model.path}: the model is for {model.system!r}, which is not a shipped plant, and the file "
            "carries no system spec: pass one (Controller(model, spec))") from None


def adapt(A: Any, B: Any, C: Any, g_prev: Any, u_prev: Any, g_next: Any, x_next: Any,
          alpha: float, noise: tuple[str, float, float] | None = None,
          return_info: bool = False) -> Any:
    """One step of the adaptation law (SPEC §4) in normalized coordinates.

    ``noise=None`` is the nominal law; ``("ball" | "box", eps_w, eps_v)`` the robust law.
    Returns new (A, B, C) (and the step info with ``return_info=True``).

    Examples:
        ```python
        import mako_rs as mk

        model = mk.pretrained("cartpole")
        plant = mk.Plant("cartpole")
        x0 = plant.sample_initial_state(0)
        u = [0.5]
        x1 = plant.step(x0, u)
        A, B, C = model.mean_operators()
        A, B, C = mk.adapt(A, B, C, model.encode(x0), model.normalize_u(u), model.encode(x1),
                           model.normalize_x(x1), alpha=1.5, noise=("ball", 1e-6, 1e-4))
        ```
    """
    if noise is None:
        law, kind, ew, ev = "nominal", "ball", 0.0, 0.0
    else:
        kind, ew, ev = noise
        law = "robust"
    try:  # a value of the wrong type is a ConfigError, as from a Controller or a spec
        alpha, ew, ev = float(alpha), float(ew), float(ev)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"adapt: alpha, eps_w and eps_v must be numbers ({e})") from None
    A2, B2, C2, info = _core.adapt(
        f64(A, "A", 2), f64(B, "B", 2), f64(C, "C", 2), f64(g_prev, "g_prev", 1),
        f64(np.atleast_1d(u_prev), "u_prev", 1), f64(g_next, "g_next", 1), f64(x_next, "x_next", 1),
        alpha, law, kind, ew, ev,
    )
    return (A2, B2, C2, info) if return_info else (A2, B2, C2)


def solve_mpc(A: Any, B: Any, C: Any, g0: Any, ref: Any, Q: Any, R: Any, u_low: Any, u_high: Any,
              u_prev: Any = None, **options: Any) -> tuple[np.ndarray, dict[str, Any]]:
    """Solve the condensed MPC of SPEC §5 once. ``Q``, ``R``: diagonals (or diagonal
    matrices); ``Q`` ≥ 0 per component, ``R`` > 0 (``InvalidParameterError`` naming ``R[i]``
    otherwise: R = 0 can leave the QP's Hessian singular). ``options``: the MPC's controller
    options (``horizon``, ``terminal``, ``terminal_components``, ``end_weight``, ``penalize_first_move``, ``max_iter``,
    ``solver``, ``as_max_iter``, ``infeasibility_shortcut``, ``tol_gap``, ``tol_feas``:
    ``_core.mpc_option_names()``), keyword only; those not given take the core's one default
    (:func:`controller_option_defaults`). Changed when the options got one home: the default
    terminal is now ``"soft"`` (was ``"hard_then_soft"``) and ``penalize_first_move`` is on
    (was off; with ``u_prev=None`` the first move is penalized against zeros), as for a
    user's plant; pass ``terminal="hard_then_soft", penalize_first_move=False`` for the old
    behaviour. Returns the plan U (horizon, m) and the solver report (``kkt_rejections``:
    active-set points refused by the KKT check, solved by Clarabel instead).

    Examples:
        ```python
        import mako_rs as mk

        model, spec = mk.pretrained("cartpole"), mk.system_spec("cartpole")
        A, B, C = model.mean_operators()
        g0 = model.encode([0.0, 0.0, 0.05, 0.0])
        U, report = mk.solve_mpc(A, B, C, g0, model.normalize_x(spec.x_ref), spec.q, spec.r,
                                 model.normalize_u(spec.u_low), model.normalize_u(spec.u_high),
                                 horizon=20)
        print(U.shape, report["status"])
        ```
    """

    def diag(w: Any) -> list[float]:
        a = np.asarray(w, dtype=float)
        return [float(v) for v in (np.diag(a) if a.ndim == 2 else np.atleast_1d(a))]

    m = np.asarray(B).shape[1] if np.ndim(B) == 2 else 1
    a_shape, g0_len = np.shape(A), np.size(g0)
    if len(a_shape) == 2 and a_shape[0] == a_shape[1] and np.ndim(g0) == 1 and g0_len != a_shape[0]:
        raise ShapeError(f"g0 has {g0_len} entries but A is {a_shape[0]}×{a_shape[1]}: expected ({a_shape[0]},)")
    lo = np.broadcast_to(np.asarray(u_low, dtype=float), (m,))
    hi = np.broadcast_to(np.asarray(u_high, dtype=float), (m,))
    up = None if u_prev is None else f64(np.atleast_1d(u_prev), "u_prev", 1)
    return _core.solve_mpc(
        f64(A, "A", 2), f64(B, "B", 2), f64(C, "C", 2), f64(g0, "g0", 1), f64(ref, "ref", 1),
        diag(Q), diag(R), [float(v) for v in lo], [float(v) for v in hi], up, **options,
    )
