"""The controller options have one home (crates/mako-core/src/options.rs): every layer that
names them — the spec's JSON keys, the Python option list, ControllerConfig.to_dict, the
SystemSpec dataclass, the _core.pyi stub and the docs — names the same set, and a
controller rebuilt from its own config_dict is the same controller."""

import ast
import dataclasses
import pathlib

import mako_rs as mk
import numpy as np
import pytest
from mako_rs import _core
from mako_rs.exceptions import ConfigError

ROOT = pathlib.Path(__file__).resolve().parents[1]
PLANT_FIELDS = {"name", "state_dim", "input_dim", "u_low", "u_high", "x_ref", "u_ref", "state_names",
                "input_names", "param_names", "periodic"}


def _stub_kwonly(func_name, cls_name=None):
    tree = ast.parse((ROOT / "python" / "mako_rs" / "_core.pyi").read_text())
    nodes = tree.body
    if cls_name is not None:
        nodes = next(n for n in nodes if isinstance(n, ast.ClassDef) and n.name == cls_name).body
    fn = next(n for n in nodes if isinstance(n, ast.FunctionDef) and n.name == func_name)
    return [a.arg for a in fn.args.kwonlyargs]


def test_every_layer_names_the_same_options():
    core = mk.controller_options()
    assert len(core) == len(set(core)) and {"tol_gap", "tol_feas", "terminal", "terminal_components"} <= set(core)
    # ControllerConfig.to_dict: system, adaptation, then every option in the core's order.
    d = mk.controller_config("grn", "robust").to_dict()
    assert list(d) == ["system", "adaptation", *core]
    # The spec's JSON keys: the plant's and every option.
    spec_keys = set(mk.system_spec("grn").to_dict())
    assert spec_keys - PLANT_FIELDS == set(core)
    # The SystemSpec dataclass fields.
    fields = {f.name for f in dataclasses.fields(mk.SystemSpec)}
    assert fields - PLANT_FIELDS == set(core) and PLANT_FIELDS <= fields
    # The stub.
    assert _stub_kwonly("__new__", "ControllerConfig") == ["spec", *core]
    mpc = _core.mpc_option_names()
    assert set(mpc) < set(core)
    assert _stub_kwonly("solve_mpc") == list(mpc)
    # The docs' list of the spec's option keys.
    doc = (ROOT / "docs" / "model_format.md").read_text()
    line = next(ln for ln in doc.splitlines() if ln.startswith("Controller options (the spec's option keys"))
    listed = [w.strip("`") for w in line.split(":", 1)[1].strip().rstrip(".").split(", ")]
    assert listed == list(core)


def test_defaults_come_from_the_core():
    defaults = mk.controller_option_defaults()
    assert list(defaults) == list(mk.controller_options())
    # A user's plant gets exactly the core's defaults (its own q, r).
    spec = mk.SystemSpec("tank", 2, 1, u_low=[0.0], u_high=[1.0], x_ref=[0.5, 0.5], q=[1.0, 0.0], r=[0.1])
    cfg = mk.controller_config(spec, "robust").to_dict()
    assert {k: v for k, v in cfg.items() if k not in ("system", "adaptation", "q", "r")} == \
        {k: v for k, v in defaults.items() if k not in ("q", "r")}
    assert defaults["terminal"] == "soft" and defaults["penalize_first_move"] is True
    # solve_mpc: the same defaults (soft problem only, first move penalized against zeros).
    h, m, n = 4, 1, 2
    A, B, C = 0.9 * np.eye(h), np.ones((h, m)), np.ones((n, h)) / h
    g0, ref = np.ones(h), np.zeros(n)
    U, info = mk.solve_mpc(A, B, C, g0, ref, [1.0, 1.0], [0.1], -1.0, 1.0)
    assert info["hard_status"] is None and U.shape == (defaults["horizon"], m)
    U2, _ = mk.solve_mpc(A, B, C, g0, ref, [1.0, 1.0], [0.1], -1.0, 1.0, u_prev=np.zeros(m),
                         **{k: defaults[k] for k in _core.mpc_option_names()})
    np.testing.assert_array_equal(U, U2)
    with pytest.raises(ConfigError, match="alpha"):
        mk.solve_mpc(A, B, C, g0, ref, [1.0, 1.0], [0.1], -1.0, 1.0, alpha=1.0)


def test_tolerances_are_controller_options():
    cfg = mk.controller_config("cartpole", "robust", tol_gap=1e-9, tol_feas=1e-7, solver="clarabel")
    assert (cfg.to_dict()["tol_gap"], cfg.to_dict()["tol_feas"]) == (1e-9, 1e-7)
    model = mk.pretrained("cartpole")
    x = mk.Plant("cartpole").sample_initial_state(0)
    # Loose tolerances change Clarabel's plans; the default ones are the recorded default.
    a = mk.Controller(model, "cartpole", "robust", solver="clarabel").step(x)
    b = mk.Controller(model, "cartpole", "robust", solver="clarabel", tol_gap=1e-3, tol_feas=1e-3).step(x)
    assert not np.array_equal(a, b)
    with pytest.raises(mk.exceptions.MakoError, match="tol_gap"):
        mk.Controller(model, "cartpole", "robust", tol_gap=0.0)


def test_bad_options_are_refused_by_name():
    with pytest.raises(ConfigError, match="alpah"):
        mk.controller_config("grn", "robust", alpah=1.0)
    with pytest.raises(ConfigError, match="horizon"):
        _core.ControllerConfig("grn", "robust", horizon=1.5)
    with pytest.raises(ConfigError, match="guard"):
        _core.ControllerConfig("grn", "robust", guard=1)
    with pytest.raises(ConfigError, match="valid keys: .*tol_feas"):
        _core.ControllerConfig("grn", "robust", alpah=1.0)
    with pytest.raises(ConfigError, match="system 'cartpole'"):
        mk.Controller(mk.pretrained("grn"), "grn", system="cartpole")
    with pytest.raises(mk.exceptions.InvalidParameterError, match="alpha"):
        mk.controller_config("grn", "robust", alpha=float("nan"))
    with pytest.raises(ConfigError, match="tol_gapp"):
        mk.SystemSpec.from_dict({**mk.system_spec("grn").to_dict(), "tol_gapp": 1.0})


@pytest.mark.parametrize("system", mk.SYSTEMS)
@pytest.mark.parametrize("adaptation", ["nominal", "robust", "none"])
def test_config_dict_rebuilds_the_same_controller(system, adaptation):
    model = mk.pretrained(system)
    spec = mk.system_spec(system)
    ctrl = mk.Controller(model, spec, adaptation)
    again = mk.Controller(model, spec, **ctrl.config_dict())
    assert again.config_dict() == ctrl.config_dict()
    # A recorded dict with a changed option rebuilds with that option.
    changed = mk.Controller(model, spec, **{**ctrl.config_dict(), "horizon": 8})
    assert changed.config_dict()["horizon"] == 8
    plant = mk.Plant(system, noise=True, seed=3)
    x = plant.sample_initial_state(1)
    for _ in range(5):
        u, u2 = ctrl.step(x), again.step(x)
        np.testing.assert_array_equal(u, u2)
        x = plant.step(x, u)
