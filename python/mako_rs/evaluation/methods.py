"""The evaluation's methods: the MAKO methods (model kind and adaptation law), the built-in
baselines (a policy factory each, loaded by reference), their labels in tables and figures."""

from __future__ import annotations

import inspect
from typing import Any

from mako_rs._plant import System
from mako_rs._reference import load_reference
from mako_rs.exceptions import ConfigError

# method name -> (model kind, adaptation law)
METHODS: dict[str, tuple[str, str]] = {
    "mako": ("mako", "nominal"),
    "mako_robust": ("mako", "robust"),
    "mako_frozen": ("mako", "none"),
    "desko": ("desko", "none"),
    # recursive least squares on the state-inclusive lifted model (mako_rs.lifted): needs a
    # model file with lifted operators
    "mako_rls": ("mako", "rls"),
    # the recommended controller: the law and options chosen for the model file in closed
    # loop (mako tune; docs/adaptation.md), else the documented default (_control.default_choice)
    "mako_auto": ("mako", "auto"),
}

# the one MAKO controller to run: what the README, the demo and `mako eval` lead with
RECOMMENDED = "mako_auto"



# what an evaluation runs when no method is named: the recommended controller, then the SPEC §7 four
DEFAULT_METHODS = ("mako_auto", "mako", "mako_robust", "mako_frozen", "desko")



METHOD_LABELS = {"mako": "MAKO", "mako_robust": "MAKO-Robust", "mako_frozen": "MAKO-frozen", "mako_rls": "MAKO-RLS", "mako_auto": "MAKO-auto",
                 "desko": "DeSKO-style", "nmpc_oracle": "NMPC-oracle", "nmpc_nominal": "NMPC-nominal",
                 "nmpc_oracle_h64": "NMPC-oracle-H64", "nmpc_adaptive": "NMPC-adaptive",
                 "edmdc_rls": "EDMDc-RLS", "lqr": "LQR", "linear_mpc": "Linear-MPC"}



# Built-in baselines: method name -> "module:function"; function(system, cfg) gives the
# factory(theta) of the method's policies (python/mako_rs/baselines; the nmpc_* need the
# `baselines` extra, casadi; edmdc_rls, lqr and linear_mpc need nothing more).
BASELINES: dict[str, str] = {
    "nmpc_oracle": "mako_rs.baselines.nmpc:nmpc_oracle",
    "nmpc_nominal": "mako_rs.baselines.nmpc:nmpc_nominal",
    "nmpc_oracle_h64": "mako_rs.baselines.nmpc:nmpc_oracle_h64",
    "nmpc_adaptive": "mako_rs.baselines.estimation:nmpc_adaptive",
    "edmdc_rls": "mako_rs.baselines.edmdc:edmdc_rls",
    # the nominal linear design from the plant's own simulator, for any System
    "lqr": "mako_rs.baselines.linear:lqr",
    "linear_mpc": "mako_rs.baselines.linear:linear_mpc",
}



def method_label(method: str) -> str:
    """A method's label in tables and figures (a policy's: its name)."""
    return METHOD_LABELS.get(method, method)



def _policy_factory(ref: Any, method: str) -> Any:
    """A policy factory from a callable or a reference ``"module:object"`` /
    ``"path/to/file.py:object"`` (:func:`mako_rs._plant.load_reference`)."""
    if callable(ref):
        return ref
    what = f"policy {method!r}"
    if not isinstance(ref, str):
        raise ConfigError(f"{what}: expected a factory(theta) or 'module:object', got {ref!r}")
    obj = load_reference(ref, what)
    if inspect.ismodule(obj):
        raise ConfigError(f"{what} {ref!r} names a module: give its factory(theta) as 'module:object'")
    if not callable(obj):
        raise ConfigError(f"{what} {ref!r} is not callable (expected a factory(theta) of policies)")
    return obj



def _baseline(method: str, system: System, cfg: Any) -> Any:
    """The policy factory of a built-in baseline (BASELINES) for this system and evaluation."""
    return _policy_factory(BASELINES[method], method)(system, cfg)
