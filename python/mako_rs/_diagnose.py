"""Saying when control fails: one plain warning per method and setting whose episodes
collapsed, naming what happened and what to try (README, "When adaptation hurts").

An episode counts here when it diverged, terminated early, its tail stage cost exceeds
COLLAPSE_FACTOR × the regulation threshold, or an input sat at one bound for most of the
episode (PINNED_FRACTION of the steps) while the plant was not regulated (tail cost above
the threshold; without a threshold: the tail cost is above half the cost of the first 10 %
of the episode, i.e. the loop did not converge)."""

from __future__ import annotations

import os
import sys
import warnings
from typing import Any

import numpy as np

from mako_rs._model import check_data_range

PINNED_FRACTION = 0.8
COLLAPSE_FACTOR = 100.0
_ADVICE_ADAPTIVE = ("try `mako tune MODEL` / mk.tune_adaptation (chooses alpha, input_weight, terminal in closed loop), "
                    "or by hand a larger alpha (a smaller step), input_weight=0.3, terminal='soft'; "
                    "compare with mako_frozen (README: When adaptation hurts)")
_ADVICE_FIXED = ("the model itself does not control this setting: terminal='soft', more training tasks or data near "
                 "the set point, or a setting inside the training range")


_PACKAGE = os.path.dirname(os.path.abspath(__file__)) + os.sep


def user_stacklevel() -> int:
    """The ``stacklevel`` for a ``warnings.warn`` in the function that calls this one that
    names the first caller outside mako_rs: a warning points at the user's line, not at the
    package's own (``validate(cfg)``)."""
    level, frame = 2, sys._getframe(2)
    while frame.f_back is not None and os.path.abspath(frame.f_code.co_filename).startswith(_PACKAGE):
        level, frame = level + 1, frame.f_back
    return level


class CollapseWarning(UserWarning):
    """Episodes of a method at a setting collapsed (diverged, terminated, far from the set
    point, or with an input pinned at a bound)."""


def pinned(inputs: Any, u_low: Any, u_high: Any) -> tuple[float, int, str]:
    """The largest fraction of steps one input component spent at one bound, with that
    component and the bound's name."""
    u = np.asarray(inputs, dtype=float)
    if u.size == 0:
        return 0.0, 0, "lower"
    u = u.reshape(len(u), -1)
    lo, hi = np.asarray(u_low, dtype=float), np.asarray(u_high, dtype=float)
    tol = 1e-6 * (hi - lo)
    at_lo = np.mean(u <= lo + tol, axis=0)
    at_hi = np.mean(u >= hi - tol, axis=0)
    i_lo, i_hi = int(np.argmax(at_lo)), int(np.argmax(at_hi))
    if at_lo[i_lo] >= at_hi[i_hi]:
        return float(at_lo[i_lo]), i_lo, "lower"
    return float(at_hi[i_hi]), i_hi, "upper"


def collapse_reason(ep: dict[str, Any], u_low: Any, u_high: Any, threshold: float | None,
                    input_names: list[str] | None = None) -> str | None:
    """Why the episode collapsed, in a few words, or None when it did not."""
    if ep.get("diverged"):
        return "diverged"
    if ep.get("terminated"):
        return "terminated early"
    c = np.asarray(ep["costs"], dtype=float)
    if c.size == 0:
        return None
    k = max(1, round(0.1 * c.size))
    tail, head = float(c[-k:].mean()), float(c[:k].mean())
    if threshold is not None and tail > COLLAPSE_FACTOR * threshold:
        return f"tail cost {tail:.3g} > {COLLAPSE_FACTOR:g}x the threshold {threshold:g}"
    frac, i, bound = pinned(ep["inputs"], u_low, u_high)
    unsettled = tail >= threshold if threshold is not None else tail >= 0.5 * head and tail > 0
    if frac >= PINNED_FRACTION and unsettled:
        name = input_names[i] if input_names and i < len(input_names) else f"u{i}"
        return f"input {name} at its {bound} bound for {100 * frac:.0f} % of steps"
    return None


def plant_fault(ep: dict[str, Any]) -> tuple[int, np.ndarray] | None:
    """``(step, x)`` when the episode ended because the plant's step returned a non-finite
    state (``diverged`` with no ``error``: no step raised), from state ``x`` at ``step``
    (0-based, as the runner's messages count); None otherwise."""
    if not ep.get("diverged") or ep.get("error"):
        return None
    states = np.asarray(ep.get("states", []), dtype=float)
    return len(ep["costs"]), (states[-1] if states.ndim == 2 and len(states) else states)


def warn_collapses(ev: dict[str, Any], u_low: Any, u_high: Any, threshold: float | None,
                   input_names: list[str] | None = None, user_plant: bool = False) -> int:
    """One warning per (method, setting) of an evaluation with collapsed episodes; returns
    how many were issued. With ``user_plant`` (a user's Python plant), episodes that ended
    because the plant returned a non-finite state get their own warning, which names the
    step and the state and blames the plant, not the model; the other collapses are
    reported as before."""
    issued = 0
    names = ev.get("param_names") or []
    for method, per_setting in ev["results"].items():
        for si, eps in enumerate(per_setting):
            setting = ", ".join(f"{n}={v:g}" for n, v in zip(names, ev["settings"][si])) or str(ev["settings"][si])
            faults = [(ei, f) for ei, f in ((ei, plant_fault(e) if user_plant else None) for ei, e in enumerate(eps)) if f]
            if faults:
                ei, (step, x) = faults[0]
                at = ", ".join(f"{v:.4g}" for v in np.atleast_1d(x))
                warnings.warn(f"{ev['config']['system']}: the plant's step(x, u, theta, rng) returned a non-finite state "
                              f"in {len(faults)} of {len(eps)} episodes of {method} at setting {si} ({setting}), first "
                              f"in episode {ei} at step {step} from x = [{at}]: a fault of the plant's simulation, not "
                              f"{method} losing control", CollapseWarning, stacklevel=user_stacklevel())
                issued += 1
            faulted = {ei for ei, _ in faults}
            reasons = [r for r in (collapse_reason(e, u_low, u_high, threshold, input_names)
                                   for ei, e in enumerate(eps) if ei not in faulted) if r]
            if not reasons:
                continue
            common = max(set(reasons), key=reasons.count)
            # advice for the MAKO methods; a user's policy is the user's to fix
            advice = {"mako_frozen": _ADVICE_FIXED, "desko": _ADVICE_FIXED, "mako": _ADVICE_ADAPTIVE,
                      "mako_robust": _ADVICE_ADAPTIVE}.get(method)
            warnings.warn(f"{ev['config']['system']}: {method} lost control in {len(reasons)} of {len(eps)} episodes at "
                          f"setting {si} ({setting}), e.g. {common}" + (f"; {advice}" if advice else ""),
                          CollapseWarning, stacklevel=user_stacklevel())
            issued += 1
    return issued


class OutOfDataRangeWarning(UserWarning):
    """A spec's set point or input box outside the range of the model's training data."""


def data_range_problems(model: Any, spec: Any) -> list[str]:
    """Where ``spec``'s set point or input box leaves the per-dimension range of the data
    ``model`` was trained on (its ``data_range`` metadata; none: nothing to say). A margin
    of 1 % of the data's span on each side is allowed. A ``data_range`` of the wrong form or
    length is a ModelFormatError naming the field (:func:`mako_rs._model.check_data_range`)."""
    rng = check_data_range(model)
    if rng is None:
        return []
    out = []
    names_x = list(spec.state_names or [f"x{i}" for i in range(spec.state_dim)])
    names_u = list(spec.input_names or [f"u{i}" for i in range(spec.input_dim)])
    x_lo, x_hi, u_lo, u_hi = rng["x_min"], rng["x_max"], rng["u_min"], rng["u_max"]
    for i, r in enumerate(np.asarray(spec.x_ref, dtype=float)):
        tol = 0.01 * (x_hi[i] - x_lo[i])
        if r < x_lo[i] - tol or r > x_hi[i] + tol:
            out.append(f"set point {names_x[i]} = {r:g} lies outside the data's range [{x_lo[i]:g}, {x_hi[i]:g}]")
    for i, (lo, hi) in enumerate(zip(np.asarray(spec.u_low, dtype=float), np.asarray(spec.u_high, dtype=float))):
        tol = 0.01 * (u_hi[i] - u_lo[i])
        if lo < u_lo[i] - tol or hi > u_hi[i] + tol:
            out.append(f"input box {names_u[i]} in [{lo:g}, {hi:g}] leaves the data's range [{u_lo[i]:g}, {u_hi[i]:g}]")
    return out


def warn_outside_data(model: Any, spec: Any, stacklevel: int = 3) -> None:
    """One plain-line OutOfDataRangeWarning when the spec leaves the model's data."""
    problems = data_range_problems(model, spec)
    if problems:
        warnings.warn(f"{spec.name}: the model {model.path} was trained on other data: {'; '.join(problems)} "
                      "(the lifted model extrapolates there)", OutOfDataRangeWarning, stacklevel=stacklevel)
