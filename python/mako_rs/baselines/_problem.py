"""The MPC problem every built-in baseline shares (SPEC §5): MAKO's resolved controller
options (Q, R, horizon, end weight, first-move flag) and the MAKO model's normalization for a
shipped system under an ``EvalConfig``. numpy and mako_rs only (no casadi), so that the
baselines that need no CasADi (:mod:`.edmdc`) import without it; :mod:`.nmpc` re-exports
:class:`Problem` and :func:`problem`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from mako_rs import _plant
from mako_rs._control import controller_config
from mako_rs._model import KoopmanModel, pretrained
from mako_rs.evaluation import PLANT_OPTIONS

PLANTS = ("cartpole", "grn", "reactor_separator")


@dataclass(frozen=True)
class Problem:
    """One NMPC problem's data (physical box and normalization included)."""

    system: str
    horizon: int
    q: np.ndarray
    r: np.ndarray
    end_weight: float
    first_move: bool
    x_mean: np.ndarray
    x_std: np.ndarray
    u_mean: np.ndarray
    u_std: np.ndarray
    x_ref: np.ndarray
    u_low: np.ndarray
    u_high: np.ndarray
    u_ref: np.ndarray | None = None
    cost: str = "mako"  # "mako": MAKO's MPC cost; "eval": the evaluation's stage cost
    masscart: float = 1.4
    theta_threshold_deg: float = 20.0
    max_iter: int = 200
    carry_over: bool = True  # the controller option: adapted state kept across episodes
    compile: bool = False  # NMPC: the NLP's functions compiled to C (nmpc.compiled_nlpsol)
    # The MPC's limits (physical units, ±inf: none; None: no limits): the NMPC imposes them
    # as path constraints on x̄_1..x̄_H and on the moves (docs/constraints.md)
    x_low: np.ndarray | None = None
    x_high: np.ndarray | None = None
    du_max: np.ndarray | None = None

    @property
    def n(self) -> int:
        return len(self.x_mean)

    @property
    def m(self) -> int:
        return len(self.u_mean)

    def ubar(self, u: Any) -> np.ndarray:
        return (np.asarray(u, dtype=float) - self.u_mean) / self.u_std

    def xbar(self, x: Any) -> np.ndarray:
        return (np.asarray(x, dtype=float) - self.x_mean) / self.x_std

    def episode_ubar_prev(self, last: np.ndarray | None) -> np.ndarray:
        """ū_prev at the start of an episode, as MAKO's controller resets it
        (crates/mako-core/src/control.rs): the spec's ``u_ref`` if it has one, else the last
        applied input ``last`` (0 before the first step)."""
        if self.u_ref is not None:
            return self.ubar(self.u_ref)
        return np.zeros(self.m) if last is None else last


def scenario_items(scenario: Any) -> list[dict[str, Any]]:
    """The entries of an ``EvalConfig.scenario`` (a table, a list of them, or None)."""
    return [] if scenario is None else [scenario] if isinstance(scenario, dict) else list(scenario)


def problem(system: Any, cfg: Any = None, cost: str = "mako", horizon: int | None = None,
            method: str | None = None, own: tuple[str, ...] = ()) -> Problem:
    """The MPC problem of a shipped ``system`` (a name or ``mk.System``) under ``cfg`` (an
    ``EvalConfig`` or None): MAKO's resolved controller options (``cfg.controller``, then
    ``cfg.method_options[method]`` less the baseline's ``own`` option names) and the
    normalization of the MAKO model (``cfg.models["mako"]``'s first file, else the shipped
    one)."""
    sys_ = _plant.system(system) if isinstance(system, str) else system
    name = sys_.shipped or sys_.name
    if name not in PLANTS:
        who = method or "the NMPC baselines"
        raise ValueError(f"{who} needs a shipped plant ({', '.join(PLANTS)}), got {name!r}")
    opts = dict(getattr(cfg, "controller", None) or {})
    given: dict[str, Any] = {}
    if method is not None:
        given = (getattr(cfg, "method_options", None) or {}).get(method, {})
        opts.update({k: v for k, v in given.items() if k not in own})
    resolved = controller_config(sys_.spec, "none", **opts).to_dict()
    files = (getattr(cfg, "models", None) or {}).get("mako")
    if files:
        model = KoopmanModel.load(files if isinstance(files, str) else files[0])
    else:
        model = pretrained(name)
    spec = sys_.spec
    return Problem(
        system=name,
        horizon=int(horizon or resolved["horizon"]),
        q=np.asarray(resolved["q"], dtype=float),
        r=np.asarray(resolved["r"], dtype=float),
        end_weight=float(resolved["end_weight"]),
        first_move=bool(resolved["penalize_first_move"]),
        x_mean=np.asarray(model.x_mean, dtype=float),
        x_std=np.asarray(model.x_std, dtype=float),
        u_mean=np.asarray(model.u_mean, dtype=float),
        u_std=np.asarray(model.u_std, dtype=float),
        x_ref=np.asarray(spec.x_ref, dtype=float),
        u_low=np.asarray(spec.u_low, dtype=float),
        u_high=np.asarray(spec.u_high, dtype=float),
        u_ref=None if spec.u_ref is None else np.asarray(spec.u_ref, dtype=float),
        cost=cost,
        **_plant_kwargs(cfg),
        carry_over=bool(resolved["carry_over"]),
        **_limits(resolved),
        compile=bool(given.get("compile", False)) if method is not None and "compile" in own else False,
    )



def _limits(resolved: dict[str, Any]) -> dict[str, Any]:
    """The resolved options' state bounds and rate limits as arrays (``"inf"`` strings
    read as ±inf), None where the options give none; state bounds only with
    ``state_constraints`` on."""
    def arr(key: str) -> np.ndarray | None:
        v = resolved.get(key) or []
        return np.array([float(x) for x in v], dtype=float) if len(v) else None
    lo, hi = arr("x_low"), arr("x_high")
    if resolved.get("state_constraints") == "off":
        lo = hi = None
    return {"x_low": lo, "x_high": hi, "du_max": arr("du_max")}


def _plant_kwargs(cfg: Any) -> dict[str, float]:
    """The shipped plant's options of an evaluation config (EvalConfig.plant_options over
    the plant's defaults); the defaults for anything else."""
    kwargs = getattr(cfg, "plant_kwargs", None)
    return kwargs() if callable(kwargs) else {k: float(v) for k, v in PLANT_OPTIONS.items()}
