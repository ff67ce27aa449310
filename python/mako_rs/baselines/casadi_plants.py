"""The three shipped plants (SPEC §1, ``crates/mako-core/src/plant/*.rs``) as CasADi
expressions, noise off: the same explicit-Euler steps, constants and input clipping as the
Rust plants, so that ``step(system)`` reproduces ``mk.Plant(system, theta).step`` to
rounding error (tests/test_baselines.py checks 1e-10).

``step(name, clip=True)`` is a ``casadi.Function`` ``(x, u, theta) -> x_next`` on SX.
``clip=False`` leaves out the nonsmooth parts that an NMPC does not need:

- the input clip, which is the identity on inputs inside the box (the NLP bounds them);
- the GRN's clip of the states at 0, which is inactive on the noise-free map: with u ≥ 0
  and x ≥ 0 every Euler component is ≥ 0 (m ↦ 0.84·m + positive terms, p ↦ 0.94·p + 0.16·m),
  so the positive orthant maps into itself.

Needs the ``baselines`` extra (``pip install mako-rs[baselines]``: casadi).
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from mako_rs.baselines._problem import PLANTS

# cartpole (plant/cartpole.rs)
FORCE_MAG = 20.0
GRAVITY = 10.0
TAU = 0.02

# GRN (plant/grn.rs)
C1, C2, C3, C4, B2, B3, DT = 1.6, 0.16, 0.16, 0.06, 5.0, 5.0, 1.0

# reactor-separator (plant/reactor.rs)
F10 = F20 = 5.04
FR, FP = 50.4, 0.504
V1, V2, V3 = 1.0, 0.5, 1.0
E1, E2 = 5e4, 6e4
K1, K2 = 2.77e3 * 3600.0, 2.6e3 * 3600.0
DH1, DH2 = -6e4 / 0.25, -7e4 / 0.25
ALPHA_A, ALPHA_B, ALPHA_C = 3.5, 1.0, 0.5
CP, R_GAS, RHO = 4.2e3, 8.314, 1000.0
XA10 = XA20 = 1.0
XB10 = XB20 = 0.0
HVAP1, HVAP2, HVAP3 = -35.3e3 * 2e3, -15.7e3 * 2e3, -40.68e3 * 2e3
SUBSTEP, SUBSTEPS = 0.001, 5
Q_STEADY = (2.9e9, 1.0e9, 2.9e9)
U_HIGH_REACTOR = tuple(1.5 * 1.12 * q for q in Q_STEADY)

DIMS = {"cartpole": (4, 1, 2), "grn": (6, 3, 2), "reactor_separator": (9, 3, 2)}  # n, m, p
U_BOX = {
    "cartpole": ((-FORCE_MAG,), (FORCE_MAG,)),
    "grn": ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0)),
    "reactor_separator": ((0.0, 0.0, 0.0), U_HIGH_REACTOR),
}


def cartpole_step(x: Any, u: Any, theta: Any, masscart: float = 1.4) -> Any:
    """One control step of the cart-pole: one Euler step of τ, positions from the old
    velocities (SPEC §1.1)."""
    masspole, length = theta[0], theta[1]
    total_mass = masspole + masscart
    polemass_length = masspole * length
    pos, vel, th, th_dot = x[0], x[1], x[2], x[3]
    sin, cos = ca.sin(th), ca.cos(th)
    temp = (u[0] + polemass_length * th_dot * th_dot * sin) / total_mass
    thetaacc = (GRAVITY * sin - cos * temp) / (length * (4.0 / 3.0 - masspole * cos * cos / total_mass))
    xacc = temp - polemass_length * thetaacc * cos / total_mass
    return ca.vertcat(pos + TAU * vel, vel + TAU * xacc, th + TAU * th_dot, th_dot + TAU * thetaacc)


def grn_step(x: Any, u: Any, theta: Any, clip_state: bool = True) -> Any:
    """One control step of the GRN: one Euler step of dt, then the clip at 0 (SPEC §1.2)."""
    k, b1 = theta[0], theta[1]
    m1, m2, m3, p1, p2, p3 = (x[i] for i in range(6))
    dx = [
        C1 / (k + p3 * p3) - C2 * m1 + b1 * u[0],
        C1 / (k + p1 * p1) - C2 * m2 + B2 * u[1],
        C1 / (k + p2 * p2) - C2 * m3 + B3 * u[2],
        C3 * m1 - C4 * p1,
        C3 * m2 - C4 * p2,
        C3 * m3 - C4 * p3,
    ]
    nxt = [x[i] + DT * dx[i] for i in range(6)]
    return ca.vertcat(*[ca.fmax(v, 0.0) for v in nxt] if clip_state else nxt)


def _reactor_derivative(s: list[Any], q: Any, t10: Any, t20: Any) -> list[Any]:
    xa1, xb1, t1, xa2, xb2, t2, xa3, xb3, t3 = s

    def r1(t: Any) -> Any:
        return K1 * ca.exp(-E1 / (R_GAS * t))

    def r2(t: Any) -> Any:
        return K2 * ca.exp(-E2 / (R_GAS * t))

    xc3 = 1.0 - xa3 - xb3
    sm = ALPHA_A * xa3 + ALPHA_B * xb3 + ALPHA_C * xc3
    xar, xbr, xcr = ALPHA_A * xa3 / sm, ALPHA_B * xb3 / sm, ALPHA_C * xc3 / sm
    f1 = F10 + FR
    f2 = f1 + F20
    r1t1, r2t1, r1t2, r2t2 = r1(t1), r2(t1), r1(t2), r2(t2)
    return [
        F10 * (XA10 - xa1) / V1 + FR * (xar - xa1) / V1 - r1t1 * xa1,
        F10 * (XB10 - xb1) / V1 + FR * (xbr - xb1) / V1 + r1t1 * xa1 - r2t1 * xb1,
        F10 * (t10 - t1) / V1 + FR * (t3 - t1) / V1 - DH1 * r1t1 * xa1 / CP - DH2 * r2t1 * xb1 / CP
        + q[0] / (RHO * CP * V1),
        f1 * (xa1 - xa2) / V2 + F20 * (XA20 - xa2) / V2 - r1t2 * xa2,
        f1 * (xb1 - xb2) / V2 + F20 * (XB20 - xb2) / V2 + r1t2 * xa2 - r2t2 * xb2,
        f1 * (t1 - t2) / V2 + F20 * (t20 - t2) / V2 - DH1 * r1t2 * xa2 / CP - DH2 * r2t2 * xb2 / CP
        + q[1] / (RHO * CP * V2),
        f2 * (xa2 - xa3) / V3 - (FR + FP) * (xar - xa3) / V3,
        f2 * (xb2 - xb3) / V3 - (FR + FP) * (xbr - xb3) / V3,
        f2 * (t2 - t3) / V3 + q[2] / (RHO * CP * V3)
        + (FR + FP) * (xar * HVAP1 + xbr * HVAP2 + xcr * HVAP3) / (RHO * CP * V3),
    ]


def reactor_step(x: Any, u: Any, theta: Any) -> Any:
    """One control step of the reactor-separator: 5 explicit Euler substeps of 0.001 h
    (SPEC §1.3)."""
    s = [x[i] for i in range(9)]
    for _ in range(SUBSTEPS):
        d = _reactor_derivative(s, u, theta[0], theta[1])
        s = [s[i] + SUBSTEP * d[i] for i in range(9)]
    return ca.vertcat(*s)


def step_expr(name: str, x: Any, u: Any, theta: Any, clip: bool = True, masscart: float = 1.4) -> Any:
    """x_next as an expression of ``x``, ``u``, ``theta`` (any CasADi symbols or numbers)."""
    if name not in PLANTS:
        raise ValueError(f"no CasADi model of plant {name!r}; have {', '.join(PLANTS)}")
    if clip:
        lo, hi = U_BOX[name]
        u = ca.vertcat(*[ca.fmin(ca.fmax(u[i], lo[i]), hi[i]) for i in range(len(lo))])
    if name == "cartpole":
        return cartpole_step(x, u, theta, masscart)
    if name == "grn":
        return grn_step(x, u, theta, clip_state=clip)
    return reactor_step(x, u, theta)


def step(name: str, clip: bool = True, masscart: float = 1.4) -> ca.Function:
    """The plant's step as a ``casadi.Function`` ``(x, u, theta) -> x_next`` (SX)."""
    n, m, p = DIMS[name]
    x, u, th = ca.SX.sym("x", n), ca.SX.sym("u", m), ca.SX.sym("theta", p)
    return ca.Function(f"{name}_step", [x, u, th], [step_expr(name, x, u, th, clip, masscart)],
                       ["x", "u", "theta"], ["x_next"])


def simulate(name: str, x0: Any, us: Any, theta: Any, masscart: float = 1.4) -> Any:
    """States (T+1, n) from ``x0`` under the inputs ``us`` (T, m), numerically (numpy)."""
    f = step(name, masscart=masscart)
    xs = [np.asarray(x0, dtype=float)]
    for u in np.asarray(us, dtype=float).reshape(-1, DIMS[name][1]):
        xs.append(np.asarray(f(xs[-1], u, theta)).ravel())
    return np.array(xs)


__all__ = [
    "DIMS",
    "PLANTS",
    "U_BOX",
    "cartpole_step",
    "grn_step",
    "reactor_step",
    "simulate",
    "step",
    "step_expr",
]
