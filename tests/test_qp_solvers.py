"""The QP layer (SPEC §5): the active-set solver against Clarabel, and the infeasibility
shortcut of hard-then-soft against always solving the hard problem, on the shipped models
in closed loop (noise on) for every system."""

import mako_rs as mk
import numpy as np
import pytest
from mako_rs import _core
from mako_rs.evaluation import initial_states

STEPS = {"cartpole": 150, "grn": 120, "reactor_separator": 120}


def _run(system, **options):
    model = mk.pretrained(system)
    cfg = mk.controller_config(system, "robust", **options)
    info = mk.system_info(system)
    x0 = initial_states(system, 2, 3)
    jobs = [(np.asarray(p, float), x0, len(x0), STEPS[system], si) for si, p in enumerate(info.eval_grid[::4])]
    eps, cancelled = _core.run_batch(system, (model._inner, cfg), jobs, seed=11, noise=True, threads=1)
    assert not cancelled
    return eps


@pytest.mark.slow
@pytest.mark.parametrize("system", mk.SYSTEMS)
@pytest.mark.parametrize("solver", ["active_set", "clarabel"])
def test_shortcut_never_changes_the_applied_problem(system, solver):
    """With and without the certificate re-check: the same problem at every step and
    bit-identical episodes (the shortcut only skips solves whose outcome it has proven)."""
    on = _run(system, solver=solver, infeasibility_shortcut=True)
    off = _run(system, solver=solver, infeasibility_shortcut=False)
    certified = 0
    for job_on, job_off in zip(on, off):
        for a, b in zip(job_on, job_off):
            assert a["problem"] == b["problem"]
            np.testing.assert_array_equal(a["states"], b["states"])
            np.testing.assert_array_equal(a["inputs"], b["inputs"])
            certified += int(a["hard_certified"].sum())
            assert b["hard_certified"].sum() == 0
    # The check has to have done something for the comparison to mean anything.
    assert certified > 0


@pytest.mark.slow
@pytest.mark.parametrize("system", mk.SYSTEMS)
def test_active_set_matches_clarabel_on_closed_loop_problems(system):
    """Replay states of a closed loop: at every step both solvers get the same QP (same
    model, same state); their first inputs agree to Clarabel's accuracy."""
    model = mk.pretrained(system)
    ep = _run(system)[0][0]
    ctrls = {s: mk.Controller(model, system, adaptation="none", solver=s) for s in ("active_set", "clarabel")}
    worst = 0.0
    width = np.asarray(mk.system_info(system).u_high) - np.asarray(mk.system_info(system).u_low)
    for x in ep["states"][:60]:
        u = {s: c.step(x) for s, c in ctrls.items()}
        assert ctrls["active_set"].last_step["problem"] == ctrls["clarabel"].last_step["problem"]
        worst = max(worst, float(np.max(np.abs(u["active_set"] - u["clarabel"]) / width)))
    assert worst < 1e-3, worst


def test_solver_names_and_report():
    cfg = mk.controller_config("grn", solver="clarabel")
    assert cfg.to_dict()["solver"] == "clarabel"
    assert mk.controller_config("grn").to_dict()["solver"] == "active_set"
    with pytest.raises(mk.exceptions.MakoError, match="active_set, clarabel"):
        mk.controller_config("grn", solver="osqp")
    ctrl = mk.Controller(mk.pretrained("grn"), "grn")
    ctrl.step(np.full(6, 2.0))
    rep = ctrl.last_step
    assert rep["solver"] in ("active_set", "clarabel")
    assert rep["clarabel_fallbacks"] >= 0 and isinstance(rep["hard_certified"], bool)


def test_matrix_arguments_are_checked_as_rows_by_cols():
    """An A of shape (1, 4) for h = 2 is a shape error, not silently reinterpreted."""
    h, m, n = 2, 1, 1
    A, B, C = np.zeros((1, 4)), np.zeros((h, m)), np.zeros((n, h))
    with pytest.raises(mk.exceptions.ShapeError, match="A"):
        mk.adapt(A, B, C, np.ones(h), np.ones(m), np.ones(h), np.ones(n), alpha=1.0)
    with pytest.raises(mk.exceptions.ShapeError, match="A"):
        mk.solve_mpc(A, B, C, np.ones(h), np.zeros(n), [1.0], [0.1], -1.0, 1.0)
    with pytest.raises(mk.exceptions.ShapeError, match="C"):
        mk.solve_mpc(np.eye(h), B, np.zeros((h, n)), np.ones(h), np.zeros(n), [1.0], [0.1], -1.0, 1.0)
    model = mk.pretrained("cartpole")
    cfg = mk.controller_config("cartpole")
    with pytest.raises(mk.exceptions.ShapeError, match="x0s"):
        _core.run_batch("cartpole", (model._inner, cfg), [(np.array([0.1, 0.5]), np.zeros((2, 6)), 2, 5, 0)])


def test_wrong_g0_length_is_blamed_on_g0():
    A, B, C = mk.pretrained("grn").mean_operators()
    with pytest.raises(mk.exceptions.ShapeError, match="g0"):
        mk.solve_mpc(A, B, C, np.ones(5), np.zeros(6), np.ones(6), np.full(3, 0.01), -1.0, 1.0)


def test_solve_mpc_rejects_nonpositive_input_weight():
    """R must be > 0 (R = 0 can leave the condensed Hessian singular); Q may be 0 per
    component. The same rule holds for a Controller's r."""
    A, B, C = mk.pretrained("grn").mean_operators()
    h, n = A.shape[0], C.shape[0]
    args = (A, B, C, np.ones(h), np.zeros(n), np.eye(n)[3])
    for R in ([0.01, 0.0, 0.01], [0.01, 0.01, -1e-3], np.zeros(3), np.diag([0.0, 0.01, 0.01])):
        with pytest.raises(mk.exceptions.InvalidParameterError, match=r"R\[[0-2]\]"):
            mk.solve_mpc(*args, R, -1.0, 1.0)
    U, info = mk.solve_mpc(*args, [0.01] * 3, -1.0, 1.0)
    assert U.shape == (16, 3) and info["problem"] == "soft"
    assert info["kkt_rejections"] == 0 and info["clarabel_fallbacks"] == 0
    with pytest.raises(mk.exceptions.InvalidParameterError, match=r"R\[1\]"):
        mk.Controller(mk.pretrained("grn"), "grn", r=[0.01, 0.0, 0.01])
