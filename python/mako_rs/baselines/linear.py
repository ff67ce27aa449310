"""Linear baselines for any plant: ``lqr`` and ``linear_mpc``, the controllers an engineer
writes first, designed from the plant's own simulator.

Design (once per system and evaluation, :func:`design`):

* **Nominal parameters** Θ₀: ``method_options[m]["theta"]`` if given, else a shipped plant's
  nominal setting, else the middle of the System's training range, else the median of its
  settings.
* **Operating point** (x_ss, u_ss): the set point where the plant can rest there, found
  numerically (damped Gauss–Newton, the inputs kept in their box) as the point closest to
  ``x_ref`` on the states the cost weighs at which f(x_ss, u_ss, Θ₀) = x_ss (a noisy step
  averaged over eight fixed noise draws). States the cost
  does not weigh are free (the GRN's mRNAs and proteins other than p₁ settle where p₁ = 6
  needs them).
* **Linear model**: central finite differences of ``System.step`` at (x_ss, u_ss, Θ₀), every
  call with the same fresh generator (``default_rng(0)``), so that additive process noise
  cancels in the differences. Steps: 1e-5 × the model's x_std / u_std (else the state's
  magnitude, the input box's half width).
* **Weights**: the evaluation's stage cost, ``System.cost(x, u)``, as a quadratic form:
  ½ × its finite-difference Hessian at the operating point, over (x, u) (Q, R and the cross
  term N). A cost that is a norm rather than a square (the reactor's ‖x[d] − x_s[d]‖₂,
  recognized by its second difference growing as the step shrinks) is squared first (½c²).
  A System without a cost is scored with MAKO's quadratic cost (``mk.quadratic_cost``), and
  so weighted with it (without a model file: on the design's scales). Where the cost has no input term (the shipped plants), R is MAKO's
  ``r`` on the normalized input, rescaled by the ratio of the evaluation's Q to MAKO's
  ``q`` (traces), so that the state-to-input balance is MAKO's own.
  ``method_options[m]["weights"] = "mpc"`` uses MAKO's q, r instead.
* **Gain**: K = (R + BᵀPB)⁻¹(BᵀPA + Nᵀ) with P the stabilizing solution of the discrete
  algebraic Riccati equation (:func:`dare`, a structure-preserving doubling algorithm in
  numpy; checked against scipy's ``solve_discrete_are`` in the tests).

Policies: ``lqr`` applies u = clip(u_ss − K(x − x_ss)) to the input box. ``linear_mpc``
solves, at every step, min Σₖ₌₀^{H−1} (δxₖᵀQδxₖ + δuₖᵀRδuₖ + 2δxₖᵀNδuₖ) + δx_HᵀPδx_H over the
linear model, with the input box as the only constraint (H: MAKO's horizon, or
``method_options["linear_mpc"]["horizon"]``; the Riccati P as terminal cost, so an inactive
box gives the LQR's input), and applies the first input. The condensed box-constrained QP
is solved by a primal active-set method, warm-started from the previous active set.

Neither adapts: they are the nominal linear design, the obvious alternative to measure MAKO
against on a user's plant. numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from mako_rs._control import controller_config
from mako_rs._loop import cost_quadratic_form, quadratic_cost
from mako_rs._model import KoopmanModel, pretrained
from mako_rs._plant import System, system_info
from mako_rs.exceptions import ConfigError, MakoError

__all__ = ["Design", "LinearMpcPolicy", "LqrPolicy", "dare", "design", "dlqr", "linear_mpc", "linearize", "lqr"]
OWN_OPTIONS = ("theta", "weights", "horizon")


# ----------------------------------------------------------------------------- Riccati
def dare(A: Any, B: Any, Q: Any, R: Any, N: Any = None, *, tol: float = 1e-13, max_iter: int = 200) -> np.ndarray:
    """The stabilizing solution P of the discrete algebraic Riccati equation
    AᵀPA − P − (AᵀPB + N)(R + BᵀPB)⁻¹(BᵀPA + Nᵀ) + Q = 0, by the structure-preserving
    doubling algorithm (quadratic convergence). ``N`` (n, m): the cross weight (default 0).
    Raises MakoError when it does not converge ((A, B) not stabilizable, or a mode on the
    unit circle that Q does not see)."""
    A, B = np.atleast_2d(np.asarray(A, float)), np.atleast_2d(np.asarray(B, float))
    Q, R = np.atleast_2d(np.asarray(Q, float)), np.atleast_2d(np.asarray(R, float))
    n = A.shape[0]
    N = np.zeros((n, B.shape[1])) if N is None else np.atleast_2d(np.asarray(N, float))
    Ri = np.linalg.inv(R)
    Ak = A - B @ Ri @ N.T
    Gk = B @ Ri @ B.T
    Hk = Q - N @ Ri @ N.T
    Hk = (Hk + Hk.T) / 2
    eye = np.eye(n)
    for _ in range(max_iter):
        with np.errstate(over="ignore", invalid="ignore"):
            Ak, Gk, Hk, change = _doubling(Ak, Gk, Hk, eye)
        if not np.all(np.isfinite(Hk)):
            break
        if change < tol:
            return Hk
    raise MakoError("the Riccati equation did not converge: (A, B) is not stabilizable, or an unstable "
                    "mode is not seen by the cost")


def _doubling(Ak: np.ndarray, Gk: np.ndarray, Hk: np.ndarray, eye: np.ndarray) -> tuple[Any, ...]:
    """One step of the doubling algorithm; the relative change of H."""
    n = eye.shape[0]
    W = np.linalg.solve(eye + Gk @ Hk, np.hstack([Ak, Gk]))  # (I + G H)⁻¹ [A G]
    WA, WG = W[:, :n], W[:, n:]
    A1 = Ak @ WA
    G1 = Gk + Ak @ WG @ Ak.T
    H1 = Hk + Ak.T @ Hk @ WA
    H1 = (H1 + H1.T) / 2
    G1 = (G1 + G1.T) / 2
    change = np.linalg.norm(H1 - Hk, 1) / max(1.0, np.linalg.norm(H1, 1))
    return A1, G1, H1, change


def dlqr(A: Any, B: Any, Q: Any, R: Any, N: Any = None) -> tuple[np.ndarray, np.ndarray]:
    """The infinite-horizon discrete LQR gain K (u = −Kx) and the Riccati P (:func:`dare`)."""
    A, B = np.atleast_2d(np.asarray(A, float)), np.atleast_2d(np.asarray(B, float))
    P = dare(A, B, Q, R, N)
    Nm = np.zeros((A.shape[0], B.shape[1])) if N is None else np.atleast_2d(np.asarray(N, float))
    K = np.linalg.solve(np.atleast_2d(R) + B.T @ P @ B, B.T @ P @ A + Nm.T)
    return K, P


# ----------------------------------------------------------------------------- design
def _call(step: Any, x: np.ndarray, u: np.ndarray, theta: np.ndarray) -> np.ndarray:
    # one generator per call, the same seed: additive noise cancels in the differences
    return np.asarray(step(x.copy(), u.copy(), theta.copy(), np.random.default_rng(0)), dtype=float).reshape(-1)


def _mean_step(step: Any, x: np.ndarray, u: np.ndarray, theta: np.ndarray, seeds: int = 8) -> np.ndarray:
    # the rest condition on a noisy plant: the step averaged over a few fixed noise draws
    return np.mean([np.asarray(step(x.copy(), u.copy(), theta.copy(), np.random.default_rng(s)), dtype=float)
                    .reshape(-1) for s in range(seeds)], axis=0)


def linearize(step: Any, x: Any, u: Any, theta: Any, hx: Any, hu: Any) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of ``step(x, u, theta, rng)`` at (x, u) by central differences with steps
    ``hx`` (n,) and ``hu`` (m,)."""
    x, u, th = (np.asarray(v, dtype=float).reshape(-1) for v in (x, u, theta))
    hx, hu = np.broadcast_to(np.asarray(hx, float), x.shape), np.broadcast_to(np.asarray(hu, float), u.shape)
    A = np.empty((x.size, x.size))
    B = np.empty((x.size, u.size))
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = hx[i]
        A[:, i] = (_call(step, x + e, u, th) - _call(step, x - e, u, th)) / (2 * hx[i])
    for j in range(u.size):
        e = np.zeros_like(u)
        e[j] = hu[j]
        B[:, j] = (_call(step, x, u + e, th) - _call(step, x, u - e, th)) / (2 * hu[j])
    return A, B


def _steady_state(step: Any, x_ref: np.ndarray, pinned: np.ndarray, theta: np.ndarray, lo: np.ndarray,
                  hi: np.ndarray, u0: np.ndarray, sx: np.ndarray, su: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(x, u) with f(x, u) = x closest to x_ref on the pinned states (damped Gauss–Newton in
    scaled coordinates: the rest condition weighted 1e3 against the pinned states' distance,
    a small pull to x_ref, u0 keeps it well posed); u in its box."""
    n, m = x_ref.size, u0.size
    w_rest, w_reg = 1e3, 1e-4

    def residual(z: np.ndarray) -> np.ndarray:
        x, u = x_ref + sx * z[:n], u0 + su * z[n:]
        fx = _mean_step(step, x, u, theta)
        return np.concatenate([w_rest * (fx - x) / sx, pinned * z[:n], w_reg * z])

    z = np.zeros(n + m)
    zlo, zhi = np.concatenate([np.full(n, -np.inf), (lo - u0) / su]), np.concatenate([np.full(n, np.inf), (hi - u0) / su])
    r = residual(z)
    lam = 1e-3
    for _ in range(100):
        J = np.empty((r.size, z.size))
        for i in range(z.size):
            e = np.zeros_like(z)
            e[i] = 1e-6
            J[:, i] = (residual(z + e) - residual(z - e)) / 2e-6
        improved = False
        for _ in range(20):
            dz = np.linalg.solve(J.T @ J + lam * np.eye(z.size), -J.T @ r)
            zn = np.clip(z + dz, zlo, zhi)
            rn = residual(zn)
            if np.all(np.isfinite(rn)) and rn @ rn < r @ r:
                z, r, lam, improved = zn, rn, max(lam / 3, 1e-12), True
                break
            lam *= 10
        if not improved or np.linalg.norm(dz) < 1e-12:
            break
    return x_ref + sx * z[:n], u0 + su * z[n:]


@dataclass(frozen=True)
class Design:
    """A linear design at the nominal parameters (physical units, deviation coordinates)."""

    theta: np.ndarray
    x_ss: np.ndarray
    u_ss: np.ndarray
    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    N: np.ndarray
    K: np.ndarray
    P: np.ndarray
    u_low: np.ndarray
    u_high: np.ndarray
    horizon: int
    x_scale: np.ndarray  # the scales of the design's coordinates (the model's x_std, u_std)
    u_scale: np.ndarray
    residual: float  # ‖f(x_ss, u_ss) − x_ss‖ relative to the state scale: 0 at a true equilibrium


def _model_of(system: System, cfg: Any) -> KoopmanModel | None:
    files = (getattr(cfg, "models", None) or {}).get("mako")
    if files:
        path = files if isinstance(files, str) else files[0]
        if path:
            return KoopmanModel.load(path)
    return pretrained(system.shipped) if system.shipped else None


def _nominal(system: System, given: Any) -> np.ndarray:
    if given is not None:
        return np.atleast_1d(np.asarray(given, dtype=float))
    if system.shipped:
        return system_info(system.shipped).nominal_params
    if system.train_low is not None and system.train_high is not None:
        return (np.asarray(system.train_low) + np.asarray(system.train_high)) / 2
    if system.settings is not None:
        return np.median(np.asarray(system.settings), axis=0)
    raise ConfigError(f"{system.name}: the linear baselines need nominal parameters: give "
                      "method_options['lqr']['theta'] (or the System's train_low/train_high or settings)")


def design(system: System, cfg: Any = None, method: str = "lqr") -> Design:
    """The linear design of ``system`` for an evaluation ``cfg`` (module docstring)."""
    opts = dict((getattr(cfg, "method_options", None) or {}).get(method, {}))
    unknown = sorted(set(opts) - set(OWN_OPTIONS))
    if unknown:
        raise ConfigError(f"{method}: unknown option(s) {unknown}; valid: {', '.join(OWN_OPTIONS)}")
    weights = opts.get("weights", "eval")
    if weights not in ("eval", "mpc"):
        raise ConfigError(f"{method}: weights must be 'eval' or 'mpc', got {weights!r}")
    spec = system.spec
    model = _model_of(system, cfg)
    resolved = controller_config(spec, "none", model, **dict(getattr(cfg, "controller", None) or {})).to_dict()
    lo, hi = np.asarray(spec.u_low, float), np.asarray(spec.u_high, float)
    x_ref = np.asarray(spec.x_ref, float)
    if model is not None:
        sx, su = np.asarray(model.x_std, float), np.asarray(model.u_std, float)
    else:
        sx = np.maximum(np.abs(x_ref), 1.0)
        su = np.where(np.isfinite(hi - lo), (hi - lo) / 2, 1.0)
    theta = _nominal(system, opts.get("theta"))
    q, r = np.asarray(resolved["q"], float), np.asarray(resolved["r"], float)
    mpc_Q, mpc_R = np.diag(q / sx**2), np.diag(r / su**2)
    cost = system.cost
    if cost is None:
        # the harness scores it with MAKO's quadratic cost on the model's normalization
        # (without a model: on the design's scales)
        cost = quadratic_cost(spec, model) if model is not None else (
            lambda x, u: float(np.sum(q * ((np.asarray(x) - x_ref) / sx) ** 2)))
    u0 = np.clip(np.asarray(spec.u_ref, float) if spec.u_ref is not None else (lo + hi) / 2, lo, hi)
    u0 = np.where(np.isfinite(u0), u0, 0.0)
    n, m = spec.state_dim, spec.input_dim
    if weights == "mpc":
        form = np.zeros((n + m, n + m))
        form[:n, :n], form[n:, n:] = mpc_Q, mpc_R
    else:
        form = cost_quadratic_form(cost, x_ref, u0, sx, su)
    pinned = (np.diag(form)[:n] > 1e-12 * max(1e-300, np.abs(np.diag(form)[:n]).max())).astype(float)
    x_ss, u_ss = _steady_state(system.step, x_ref, pinned, theta, lo, hi, u0, sx, su)
    if weights == "eval":
        form = cost_quadratic_form(cost, x_ss, u_ss, sx, su)
    Q, R, N = form[:n, :n], form[n:, n:], form[:n, n:]
    if np.linalg.eigvalsh(R).min() <= 1e-12 * max(1.0, np.trace(Q)):
        scale = np.trace(Q) / np.trace(mpc_Q) if np.trace(mpc_Q) > 0 else 1.0
        R, N = mpc_R * scale, np.zeros((n, m))
    A, B = linearize(system.step, x_ss, u_ss, theta, 1e-5 * sx, 1e-5 * su)
    # the Riccati equation in scaled coordinates (δx/sx, δu/su): the reactor's inputs are
    # ~1e9 and its mass fractions ~0.1, which would leave P and K badly conditioned
    As, Bs = A * sx[None, :] / sx[:, None], B * su[None, :] / sx[:, None]
    Ks, Ps = dlqr(As, Bs, Q * np.outer(sx, sx), R * np.outer(su, su), N * np.outer(sx, su))
    K, P = Ks * su[:, None] / sx[None, :], Ps / np.outer(sx, sx)
    res = float(np.linalg.norm((_mean_step(system.step, x_ss, u_ss, theta) - x_ss) / sx))
    horizon = int(opts.get("horizon", resolved["horizon"]))
    return Design(theta, x_ss, u_ss, A, B, Q, R, N, K, P, lo, hi, horizon, sx, su, res)


# ----------------------------------------------------------------------------- policies
class LqrPolicy:
    """u = clip(u_ss − K(x − x_ss)) to the input box."""

    def __init__(self, d: Design) -> None:
        self.d = d

    def reset(self) -> None:
        pass

    def step(self, x: Any) -> np.ndarray:
        d = self.d
        return np.clip(d.u_ss - d.K @ (np.asarray(x, float) - d.x_ss), d.u_low, d.u_high)


class LinearMpcPolicy:
    """The box-constrained linear MPC with the Riccati terminal cost (module docstring)."""

    def __init__(self, d: Design) -> None:
        self.d = d
        n, m, H = d.A.shape[0], d.B.shape[1], d.horizon
        sx, su = d.x_scale, d.u_scale
        # scaled coordinates δx/sx, δu/su (conditioning, as for the design)
        A, B = d.A * sx[None, :] / sx[:, None], d.B * su[None, :] / sx[:, None]
        Q, R, N, P = (d.Q * np.outer(sx, sx), d.R * np.outer(su, su), d.N * np.outer(sx, su), d.P * np.outer(sx, sx))
        # δx_k = A^k δx_0 + Σ_j A^{k-1-j} B δu_j, k = 0..H
        Phi = np.zeros(((H + 1) * n, n))
        Gam = np.zeros(((H + 1) * n, H * m))
        Ak = np.eye(n)
        for k in range(H + 1):
            Phi[k * n:(k + 1) * n] = Ak
            Ak = A @ Ak
        AkB = [np.linalg.matrix_power(A, k) @ B for k in range(H)]  # A^k B, each once
        for k in range(1, H + 1):
            for j in range(k):
                Gam[k * n:(k + 1) * n, j * m:(j + 1) * m] = AkB[k - 1 - j]
        Qb = np.zeros(((H + 1) * n, (H + 1) * n))
        Nb = np.zeros(((H + 1) * n, H * m))
        for k in range(H):
            Qb[k * n:(k + 1) * n, k * n:(k + 1) * n] = Q
            Nb[k * n:(k + 1) * n, k * m:(k + 1) * m] = N
        Qb[H * n:, H * n:] = P
        Rb = np.kron(np.eye(H), R)
        self.Hq = Gam.T @ Qb @ Gam + Rb + Gam.T @ Nb + Nb.T @ Gam
        self.Hq = (self.Hq + self.Hq.T) / 2
        self.Fq = Gam.T @ Qb @ Phi + Nb.T @ Phi  # gradient = Fq δx0
        self.lo = np.tile((d.u_low - d.u_ss) / su, H)
        self.hi = np.tile((d.u_high - d.u_ss) / su, H)
        self.active = np.zeros(H * m, dtype=np.int8)  # -1 at the lower bound, +1 at the upper
        self.m = m
        self.failures = 0

    def reset(self) -> None:
        pass

    def step(self, x: Any) -> np.ndarray:
        d = self.d
        g = self.Fq @ ((np.asarray(x, float) - d.x_ss) / d.x_scale)
        U, self.active, ok = box_qp(self.Hq, g, self.lo, self.hi, self.active)
        if not ok:
            self.failures += 1
        return np.clip(d.u_ss + d.u_scale * U[: self.m], d.u_low, d.u_high)


def box_qp(H: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray, active: np.ndarray | None = None,
           max_iter: int = 200) -> tuple[np.ndarray, np.ndarray, bool]:
    """min ½uᵀHu + gᵀu s.t. lo ≤ u ≤ hi (H positive definite) by a primal active-set method
    from the warm start ``active`` (−1 lower, +1 upper, 0 free). Returns (u, active, converged)."""
    d = g.size
    act = np.zeros(d, dtype=np.int8) if active is None else active.copy()
    act[(act == -1) & ~np.isfinite(lo)] = 0
    act[(act == 1) & ~np.isfinite(hi)] = 0
    u = np.where(act == -1, lo, np.where(act == 1, hi, 0.0))
    # a feasible start: the free variables at the unconstrained optimum, clipped
    free = act == 0
    if free.any():
        rhs = -(g[free] + H[np.ix_(free, ~free)] @ u[~free])
        u[free] = np.linalg.solve(H[np.ix_(free, free)], rhs)
    u = np.clip(u, lo, hi)
    act = np.where(u <= lo, -1, np.where(u >= hi, 1, 0)).astype(np.int8)
    for _ in range(max_iter):
        free = act == 0
        target = u.copy()
        if free.any():
            target[free] = np.linalg.solve(H[np.ix_(free, free)], -(g[free] + H[np.ix_(free, ~free)] @ u[~free]))
        step = target - u
        # the longest step along which the free variables stay in the box
        t, block = 1.0, -1
        for i in np.flatnonzero(free & (step != 0)):
            bound = hi[i] if step[i] > 0 else lo[i]
            ti = (bound - u[i]) / step[i]
            if ti < t:
                t, block = ti, i
        u = u + t * step
        if block >= 0:
            u[block] = hi[block] if step[block] > 0 else lo[block]
            act[block] = 1 if step[block] > 0 else -1
            continue
        # at the free optimum: drop a bound whose multiplier has the wrong sign
        grad = H @ u + g
        wrong = np.where(act == -1, -grad, np.where(act == 1, grad, 0.0))  # > 0: the bound pushes the wrong way
        i = int(np.argmax(wrong))
        if wrong[i] <= 1e-12 * max(1.0, np.abs(g).max()):
            return u, act, True
        act[i] = 0
    return u, act, False


def lqr(system: System, cfg: Any = None) -> Any:
    """The ``lqr`` baseline's policy factory (one design for every setting)."""
    d = design(system, cfg, "lqr")
    return lambda theta: LqrPolicy(d)


def linear_mpc(system: System, cfg: Any = None) -> Any:
    """The ``linear_mpc`` baseline's policy factory (one design for every setting)."""
    d = design(system, cfg, "linear_mpc")
    return lambda theta: LinearMpcPolicy(d)
