"""Adaptive NMPC: the NMPC of :mod:`.nmpc` with Θ estimated online from the measured states.

``nmpc_adaptive`` solves the same problem as ``nmpc_oracle`` (MAKO's MPC cost, H = 16, the
same input box, the soft problem's terminal term, IPOPT through CasADi, warm start from the
shifted previous plan, the same failure fallback) with the estimate Θ̂ in place of the true
Θ. It is told neither the setting's Θ nor a ``param_step``/``param_drift`` schedule: the
estimator has to track them.

Estimator: an extended Kalman filter on the augmented state z = [x; Θ] (:class:`AugmentedEkf`),
with its update iterated (the iterated EKF: the process model re-linearized at the corrected
estimate until it stops moving: at most 5 linearizations, 1–4 on average),

- process model x⁺ = f(x, u, Θ) + w_x, the CasADi plant (:mod:`.casadi_plants`, the same
  explicit-Euler (sub)steps as the Rust plant, ``clip=False``: the applied input is already
  inside the box, and the GRN's clip at 0 is inactive on the noise-free map), and
  Θ⁺ = Θ + w_Θ, a random walk;
- measurement y = x + v (the full state is measured).

Why an EKF and not a moving-horizon estimator: the full state is measured and the plants'
process noise is tiny (GRN σ = 1e-3, reactor ~1e-5 per step, cartpole none), so one
transition's residual x_k − f(x_{k−1}, u_{k−1}, Θ) is already an almost exact system of n
equations in the p = 2 unknowns. In that regime the augmented EKF is a recursive
Gauss–Newton on Θ; iterating its update makes each step the exact Gauss–Newton solution of a
horizon-1 MHE whose arrival cost is the filter's prior, which is what a longer MHE would buy
here (robustness to linearization error; the plain EKF's first steps from the nominal Θ do
leave a bias on the GRN, see :class:`AugmentedEkf`). The parameters enter smoothly and
mildly nonlinearly (b1, T10, T20 affinely within a step, K, m_p, l rationally), the box on
Θ̂ is kept by projection, and the random walk lets the filter follow parameter changes. The
filter costs a few CasADi evaluations of the step and its Jacobian (built once as a
``casadi.Function``) and some (n+p)² products per control step (~1–2 ms in Python), where an
MHE would be a second NLP per step on top of the NMPC's (the reactor's NMPC step alone is
~90 ms), and would share IPOPT's process-wide lock.

Covariances (the filter runs in scaled coordinates, x̄ = x/x_std with the MAKO model's x_std,
Θ̄ = Θ/(the training range's width), so that P stays well conditioned):

- Q_x: the plant's own process noise when the evaluation has ``noise=True`` (SPEC §1: GRN
  U(−σ, σ) per state, variance σ²/3 with σ = 1e-3; reactor 5 substeps of 0.001·N(0, kw²),
  variance 5·(1e-3·kw)², kw = [0.005, 0.005, 0.01] per vessel; cartpole none), plus a floor
  of (1e-7·x_std)² per state (the CasADi-vs-Rust rounding and the GRN's clip at 0 are far
  below it; it keeps S invertible for the noise-free cartpole);
- R: the ``measurement_noise`` scenario's (σ·x_std)² when there is one, else the same floor
  (the measurement is exact);
- Q_Θ: (1e-3·width)² per step: over a 250–500-step episode a random walk of ~1.5–2 % of the
  training range, enough to follow ``param_step``/``param_drift`` (the transition residual
  pins Θ to the noise level in a few steps) and small enough that Θ̂ does not chase noise;
- P_Θ at the start: ((width/2)²), i.e. one standard deviation spans half the training range
  around the nominal Θ, from which Θ̂ starts.

Θ̂ is projected after every update onto the training range widened by 25 % of its width on
each side and kept positive (at least half the range's lower end; every shipped parameter is
a positive physical quantity); P is updated in Joseph form and symmetrized.

Episodes: ``reset()`` keeps Θ̂ and its covariance (MAKO's controller carries its adapted
operators over the episodes of one setting, so carrying Θ̂ is the fair analogue) and resets
the state part of the filter: the first measurement of an episode initializes x̂ (P_x = R,
no cross-covariance) and is not an update (no transition into it). Under the ``cold_start``
scenario Θ̂ goes back to the nominal Θ at every episode, as MAKO's operators go back to
their means. An ``input_disturbance`` is not modeled (Θ̂ absorbs what it can of it). The
NMPC is started from the measured state (as the other NMPC baselines are),
not from the filter's x̂, so that Θ̂ is the only difference to ``nmpc_oracle``.

Identifiability: b1, T10, T20 and (whenever the pole moves) m_p, l are pinned within a few
steps. The GRN's K enters only through c1/(K + p²): once the proteins are regulated (p1 ≈ 6,
the others larger) its effect on a step, ~c1/(K + p²)² per unit K, is of the order of the
noise, so K̂ moves slowly (after a ``param_step`` of K from 3 to 7 halfway through a 200-step
episode, K̂ ≈ 5.3 at the end while b1 is tracked in ~10 steps), which is also why it matters
little to the controller there. Under ``measurement_noise`` the estimates are correspondingly
looser (σ = 0.01: K̂ within ~0.4, the cartpole's m_p̂ within ~0.04).

``policy.theta_hat`` records the Θ̂ each step's NMPC used (all episodes, in order;
``policy.episode_starts`` the indices where episodes begin).

Needs the ``baselines`` extra (``pip install mako-rs[baselines]``: casadi).
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from mako_rs import _plant
from mako_rs._plant import system_info
from mako_rs.baselines import casadi_plants as cp
from mako_rs.baselines import nmpc
from mako_rs.baselines._problem import scenario_items

FLOOR = 1e-7  # noise floor, relative to x_std
THETA_WALK = 1e-3  # random-walk std per step, relative to the training range's width
THETA_P0 = 0.5  # initial std of Θ̂, relative to the width
BOX_MARGIN = 0.25  # Θ̂ box: the training range widened by this fraction of its width
ITERATIONS = 5  # Gauss–Newton re-linearizations of one update (1: the plain EKF)
GRN_SIGMA = 1e-3  # the Rust plant's default (PlantConfig::grn_sigma)
REACTOR_KW = (0.005, 0.005, 0.01)  # per vessel (plant/reactor.rs)


def process_noise_var(system: str, noise: bool = True) -> np.ndarray:
    """Per-state variance of the plant's process noise over one control step (SPEC §1)."""
    n = cp.DIMS[system][0]
    if not noise or system == "cartpole":
        return np.zeros(n)
    if system == "grn":
        return np.full(n, GRN_SIGMA**2 / 3.0)
    kw = np.tile(REACTOR_KW, 3)
    return cp.SUBSTEPS * (cp.SUBSTEP * kw) ** 2


def measurement_sigma(scenario: Any) -> float:
    """The ``measurement_noise`` scenario's σ (relative to x_std), 0 without one."""
    return float(sum(float(s.get("sigma", 0.0)) ** 2 for s in scenario_items(scenario)
                     if s.get("name") == "measurement_noise") ** 0.5)


def has_cold_start(scenario: Any) -> bool:
    """Whether ``scenario`` has a ``cold_start`` entry (docs/spec.md §7.2)."""
    return any(s.get("name") == "cold_start" for s in scenario_items(scenario))


def theta_box(system: str) -> tuple[np.ndarray, np.ndarray]:
    """The box Θ̂ is kept in: the training range ± BOX_MARGIN·width, positive."""
    info = system_info(system)
    lo, hi = np.asarray(info.train_low, dtype=float), np.asarray(info.train_high, dtype=float)
    w = hi - lo
    return np.maximum(lo - BOX_MARGIN * w, 0.5 * lo), hi + BOX_MARGIN * w


class AugmentedEkf:
    """EKF on z = [x; Θ] of one shipped plant (see the module docstring).

    ``start(y)``: a new episode from the measurement y (keeps Θ̂, P_Θ); ``update(u, y)``: the
    transition under the applied input u into the new measurement y. ``theta``: Θ̂ now.

    The update is iterated (the iterated EKF, i.e. a Gauss–Newton solve of the horizon-1
    MHE with the filter's prior as arrival cost): the process model is re-linearized at the
    previous z's smoothed estimate a_{i+1} = ẑ + P F_xᵀ S⁻¹ (y − g_x(a_i) − F_x(ẑ − a_i)) until
    it stops moving (at most ``iterations``; 1 is the plain EKF). The plain EKF linearizes
    at the prior Θ̂ only: from the nominal Θ the first, very informative steps then leave a
    linearization error that the shrunk covariance locks in (GRN K from 5 towards 3: 2.72,
    ~30 posterior standard deviations off, with the plant's noise on)."""

    def __init__(self, system: str, x_std: Any, theta0: Any, q_x: Any = None, r: Any = None,
                 theta_walk: float = THETA_WALK, theta_p0: float = THETA_P0, masscart: float = 1.4,
                 iterations: int = ITERATIONS) -> None:
        n, m, p = cp.DIMS[system]
        self.system, self.n, self.p = system, n, p
        info = system_info(system)
        self.xs = np.asarray(x_std, dtype=float)
        self.ts = np.asarray(info.train_high, dtype=float) - np.asarray(info.train_low, dtype=float)
        self.lo, self.hi = theta_box(system)
        q_x = process_noise_var(system) if q_x is None else np.asarray(q_x, dtype=float)
        r = np.zeros(n) if r is None else np.asarray(r, dtype=float)
        floor = (FLOOR * self.xs) ** 2
        # scaled covariances
        self.q = np.diag(np.concatenate([(q_x + floor) / self.xs**2, np.full(p, theta_walk**2)]))
        self.r = np.diag((r + floor) / self.xs**2)
        self.p_theta0 = np.eye(p) * theta_p0**2
        # z̄ = [x/x_std; Θ/width] -> (z̄⁺ of the process model, its Jacobian)
        zb, u = ca.SX.sym("zb", n + p), ca.SX.sym("u", m)
        xs, ts = ca.DM(self.xs), ca.DM(self.ts)
        x, th = xs * zb[:n], ts * zb[n:]
        xn = cp.step_expr(system, x, u, th, clip=False, masscart=masscart) / xs
        zn = ca.vertcat(xn, zb[n:])
        self.f = ca.Function(f"ekf_{system}", [zb, u], [zn, ca.jacobian(zn, zb)], ["zb", "u"], ["zb_next", "F"])
        self.zb = np.concatenate([np.zeros(n), np.asarray(theta0, dtype=float) / self.ts])
        self.P = np.zeros((n + p, n + p))
        self.P[n:, n:] = self.p_theta0
        self.iterations = max(1, int(iterations))
        self.skipped = 0  # updates skipped (a non-finite prediction)
        self.updates = 0
        self.linearizations = 0  # over all updates (linearizations / updates: the iterations)

    @property
    def theta(self) -> np.ndarray:
        return self.zb[self.n:] * self.ts

    @property
    def x(self) -> np.ndarray:
        return self.zb[: self.n] * self.xs

    def reset_theta(self, theta0: Any) -> None:
        n = self.n
        self.zb[n:] = np.asarray(theta0, dtype=float) / self.ts
        self.P[n:, :] = 0.0
        self.P[:, n:] = 0.0
        self.P[n:, n:] = self.p_theta0

    def start(self, y: Any) -> None:
        """A new episode: x̂ = y, P_x = R, no cross-covariance; Θ̂ and P_Θ kept."""
        n = self.n
        self.zb[:n] = np.asarray(y, dtype=float) / self.xs
        self.P[:n, :] = 0.0
        self.P[:, :n] = 0.0
        self.P[:n, :n] = self.r

    def predict(self, u: Any, at: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(z̄⁻, P⁻, F) of the transition under u, the process model g linearized at ``at``
        (a previous z̄; default the current estimate): z̄⁻ = g(a) + F(a)(ẑ − a) (scaled)."""
        a = self.zb if at is None else at
        zn, F = self.f(a, np.asarray(u, dtype=float))
        zn, F = np.asarray(zn).ravel(), np.asarray(F)
        return zn + F @ (self.zb - a), F @ self.P @ F.T + self.q, F

    def update(self, u: Any, y: Any) -> bool:
        """Predict under the applied input u, then correct with the measurement y, iterated
        (see the class docstring); False (and the state part only re-anchored at y) when a
        prediction is not finite."""
        n, p = self.n, self.p
        yb = np.asarray(y, dtype=float) / self.xs
        lo, hi = self.lo / self.ts, self.hi / self.ts
        a = self.zb.copy()
        self.updates += 1
        for _ in range(self.iterations):
            self.linearizations += 1
            zm, pm, F = self.predict(u, a)
            if not (np.all(np.isfinite(zm)) and np.all(np.isfinite(pm))):
                self.skipped += 1
                self.start(y)
                return False
            s = pm[:n, :n] + self.r
            s = 0.5 * (s + s.T)
            innov = np.linalg.solve(s, yb - zm[:n])
            # the previous z's smoothed estimate (a Gauss–Newton step): the next linearization
            a_next = self.zb + self.P @ F[:n, :].T @ innov
            a_next[n:] = np.clip(a_next[n:], lo, hi)
            step = float(np.max(np.abs(a_next - a)))
            a = a_next
            if step < 1e-10:
                break
        k = np.linalg.solve(s, pm[:n, :]).T  # P⁻Hᵀ S⁻¹, H = [I 0]
        z = zm + k @ (yb - zm[:n])
        ikh = np.eye(n + p)
        ikh[:, :n] -= k
        P = ikh @ pm @ ikh.T + k @ self.r @ k.T  # Joseph form
        self.P = 0.5 * (P + P.T)
        z[n:] = np.clip(z[n:], lo, hi)
        self.zb = z
        return True


class AdaptiveNmpcPolicy(nmpc.NmpcPolicy):
    """``nmpc_oracle``'s policy with Θ̂ from an :class:`AugmentedEkf` in place of Θ."""

    def __init__(self, solver: nmpc.Solver, ekf: AugmentedEkf, theta0: Any, cold_start: bool = False) -> None:
        self.ekf = ekf
        self.theta0 = np.asarray(theta0, dtype=float)
        self.cold_start = cold_start
        self.theta_hat: list[np.ndarray] = []
        self.episode_starts: list[int] = []
        self._u_last: np.ndarray | None = None
        super().__init__(solver, theta0)

    def reset(self) -> None:
        super().reset()
        self._u_last = None  # no transition into the next episode's first state
        if self.cold_start:
            self.ekf.reset_theta(self.theta0)

    def current_theta(self) -> np.ndarray:
        return self.ekf.theta

    def step(self, x: Any) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if self._u_last is None:
            self.episode_starts.append(len(self.theta_hat))
            self.ekf.start(x)
        else:
            self.ekf.update(self._u_last, x)
        self.theta_hat.append(self.ekf.theta.copy())
        u = super().step(x)
        self._u_last = u
        return u


def nmpc_adaptive(system: Any, cfg: Any = None) -> Any:
    """BASELINES entry: MAKO's MPC problem on the true plant equations with Θ estimated
    online by an augmented-state EKF, starting from the nominal Θ."""
    sys_ = _plant.system(system) if isinstance(system, str) else system
    solver = nmpc.Solver(nmpc.problem(sys_, cfg, method="nmpc_adaptive", own=nmpc.NMPC_OWN))
    pb = solver.pb
    theta0 = nmpc.cp_nominal(pb.system)
    scenario = getattr(cfg, "scenario", None)
    q_x = process_noise_var(pb.system, bool(getattr(cfg, "noise", True)))
    r = (measurement_sigma(scenario) * pb.x_std) ** 2

    def factory(theta: Any) -> AdaptiveNmpcPolicy:
        ekf = AugmentedEkf(pb.system, pb.x_std, theta0, q_x=q_x, r=r, masscart=pb.masscart)
        return AdaptiveNmpcPolicy(solver, ekf, theta0, cold_start=has_cold_start(scenario))

    factory.__qualname__ = "nmpc_adaptive"
    return factory
