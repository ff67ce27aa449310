"""EDMD-with-control baseline with online recursive least squares: ``edmdc_rls``.

A fixed-basis lifted linear model (Korda–Mezić EDMDc) fitted offline on the same
multi-task data MAKO meta-trains on (SPEC §2), adapted online by recursive least squares
(RLS) with forgetting, and controlled by MAKO's own condensed MPC (``mk.solve_mpc``, SPEC
§5) with MAKO's objective. What it isolates: a learned encoder with meta-learned operators
and MAKO's adaptation law against a hand-chosen dictionary with a textbook adaptive
estimator, under the same controller.

Coordinates: the MAKO model's normalization (x̄ = (x − x_mean)/x_std, ū likewise;
:func:`mako_rs.baselines._problem.problem`), so that Q, R, the set point and the input box
are exactly MAKO's.

Dictionary: ψ(x̄) = [x̄; x̄_i x̄_j for i ≤ j; 1], all monomials of degree ≤ 2, the state
first. Lifted dimension h = n + n(n+1)/2 + 1: cartpole (n = 4) 15, GRN (n = 6) 28, reactor
(n = 9) 55. The state itself is in the dictionary, so C (ψ → x̄, fitted by least squares)
is the selector [I 0] to rounding and is not adapted. The constant's row of [A B] is fixed
(1 → 1, no input) and never adapted.

Offline fit: one-step pairs (ψ(x̄_t), ū_t) → ψ(x̄_{t+1}) over every training episode of
every task (the dataset's train split), [A B] by ridge-regularized least squares
(min (1/N)‖Y − [A B]Z‖² + ρ‖[A B]‖²). ρ is picked from {1e-8, 1e-6, 1e-4, 1e-2} by the
validation split's 15-step prediction error (SPEC §3's error: the lifted model rolled out
open loop over each 16-state window, mean squared x̄ error), unless given. The data are
generated with ``mk.generate_dataset(system, num_tasks=<SPEC §2: 10 / 10 / 20>, seed=0,
train_windows=5000)`` (a tenth of SPEC's 5e4 per task: 5e4–1e5 pairs for at most 58
regressors, a few seconds), or read from ``method_options["edmdc_rls"]["data"]`` (a dataset
.npz, docs/dataset_format.md). One fit per (system, normalization, data, ridge) per
process: every setting's policies share it.

Online: each policy (one per setting) keeps its own [A B] and one RLS covariance P over
the regressor z = [ψ(x̄_{k−1}); ū_{k−1}] (shared by all rows). At each step k ≥ 1 of an
episode, before the MPC solve (as MAKO adapts): e = ψ(x̄_k) − [A B] z,
κ = P z / (λ + zᵀ P z), [A B] ← [A B] + e κᵀ, P ← (P − κ zᵀ P)/λ. λ = 0.995 (a memory of
about 200 steps, under one episode). P_0 = (ZᵀZ/N + ρI)⁻¹ / n_0 with n_0 = 10: the offline
fit counts as 10 samples with the offline regressors' second moments. The offline data
(random inputs over the whole box) spread far wider than a closed loop near the set point,
so a prior worth a forgetting window (n_0 = 200) left the local dynamics nearly unlearnt
(cartpole: one-step error −13 % after two episodes at a grid corner, against −80 % with
n_0 = 20); measured in closed loop (default grid × 2 episodes, median cumulative cost,
n_0 = 200 / 50 / 20 / 10 / 5): cartpole 0.231 / 0.231 / 0.227 / 0.222 / 0.215, GRN
15.3 / 14.0 / 13.7 / 13.6 / 13.6, reactor 10.4 / 9.6 / 8.6 / 8.6 / 8.3. Against
covariance wind-up (the closed loop sits near the set point, so
most regressor directions are not excited), the division by λ is skipped whenever it would
take trace(P) above trace(P_0). A transition with a non-finite value, or an update that
would make [A B] non-finite, is skipped. Before the first transition of an episode the
current estimate is used. Carry-over: as MAKO's controller does (its ``carry_over``
option, on by default), ``reset()`` keeps the adapted [A B] and P across the episodes of
one setting (``carry_over=False`` in the controller options goes back to the offline fit);
the last transition is always forgotten, so no update spans two episodes.

Control: ``mk.solve_mpc(A, B, C, ψ(x̄), r̄, Q, R, ū_lo, ū_hi, ū_prev, horizon=H,
terminal="soft", end_weight=e_w, penalize_first_move=...)`` with MAKO's resolved Q, R, H
(16), e_w and first-move flag; the first input, clipped to the box, is applied. If the QP
is not solved (``report["problem"] == "fallback"``, an error or a non-finite plan) the
policy applies its previous plan shifted by one step (or holds the last input) and counts
it (``policy.failures``), as MAKO's controller and the NMPC baselines do. ``reset()``
treats ū_prev like :class:`mako_rs.baselines.nmpc.NmpcPolicy` does (the spec's ``u_ref``
if it has one, else the last applied input).

Options (``EvalConfig.method_options["edmdc_rls"]``, besides the controller options):
``data`` (a dataset path), ``train_windows`` (5000), ``num_tasks`` (SPEC §2's count),
``seed`` (0), ``ridge`` (None: picked on validation), ``forgetting`` (λ, 0.995),
``prior_samples`` (n_0, 10).

Needs numpy and mako_rs only (no casadi).
"""

from __future__ import annotations

import functools
import os
import threading
from dataclasses import dataclass
from typing import Any

import numpy as np

from mako_rs import _plant
from mako_rs._control import solve_mpc
from mako_rs._model import KoopmanModel, pretrained
from mako_rs._plant import system_info
from mako_rs.baselines._problem import Problem, problem
from mako_rs.exceptions import MakoError
from mako_rs.lifted import RIDGES, TRAIN_WINDOWS, default_dataset, features, ridge_fit

METHOD = "edmdc_rls"
__all__ = ["RIDGES", "edmdc_rls", "fit", "fitted", "lift", "lift_dim"]
OWN_OPTIONS = ("data", "train_windows", "num_tasks", "seed", "ridge", "forgetting", "prior_samples",
               "dictionary", "prior_ridge")
DICTIONARIES = ("monomials", "mako")
FORGETTING = 0.995
PRIOR_SAMPLES = 10.0

_FITS: dict[Any, Fit] = {}
_FITS_LOCK = threading.Lock()


def lift_dim(n: int) -> int:
    """h = n + n(n+1)/2 + 1."""
    return n + n * (n + 1) // 2 + 1


def lift(xbar: Any) -> np.ndarray:
    """ψ(x̄) = [x̄; x̄_i x̄_j (i ≤ j, row-major); 1] of one state (n,) or of rows (N, n)."""
    x = np.asarray(xbar, dtype=float)
    one = x.ndim == 1
    x = np.atleast_2d(x)
    i, j = np.triu_indices(x.shape[1])
    out = np.concatenate([x, x[:, i] * x[:, j], np.ones((x.shape[0], 1))], axis=1)
    return out[0] if one else out


@dataclass(frozen=True)
class Fit:
    """The offline EDMDc model in normalized coordinates."""

    A: np.ndarray  # (h, h)
    B: np.ndarray  # (h, m)
    C: np.ndarray  # (n, h)
    P0: np.ndarray  # (h + m, h + m), the RLS covariance to start from
    ridge: float
    val_error: float  # the validation windows' 15-step prediction error (mean squared x̄)
    pairs: int  # training pairs
    lift: Any = lift  # the dictionary ψ(x̄) (rows or one state)


def fit(d: Any, pb: Problem, ridge: float | None = None, prior_samples: float = PRIOR_SAMPLES,
        lifter: Any = lift, prior_ridge: float | None = None) -> Fit:
    """The offline EDMDc fit of the dataset ``d`` (the arrays of docs/dataset_format.md) in
    ``pb``'s normalization; ``ridge`` None: picked from RIDGES on validation. ``lifter``: the
    dictionary (:func:`lift`, or :func:`mako_rs.lifted.features` of a model); ``prior_ridge``: the ridge of the RLS
    prior P_0 = (ZᵀZ/N + ρ_P I)⁻¹/n_0 alone (None: the fit's)."""
    r = ridge_fit(d, pb.xbar, pb.ubar, lifter, ridge)
    rho_p = r.ridge if prior_ridge is None else float(prior_ridge)
    P0 = np.linalg.inv(r.moment + rho_p * np.eye(len(r.moment))) / float(prior_samples)
    return Fit(A=r.A, B=r.B, C=r.C, P0=0.5 * (P0 + P0.T), ridge=r.ridge, val_error=r.val_error, pairs=r.pairs,
               lift=lifter)


def _options(cfg: Any) -> dict[str, Any]:
    return dict((getattr(cfg, "method_options", None) or {}).get(METHOD, {}))


def fitted(pb: Problem, cfg: Any = None) -> Fit:
    """The offline fit for ``pb`` under ``cfg``'s options, cached per process."""
    opts = _options(cfg)
    prior_samples = float(opts.get("prior_samples", PRIOR_SAMPLES))
    if not prior_samples > 0:
        raise ValueError(f"{METHOD}: prior_samples must be > 0, got {prior_samples}")
    data = opts.get("data")
    info = system_info(pb.system)
    num_tasks = int(opts.get("num_tasks") or info.num_tasks)
    train_windows = int(opts.get("train_windows") or TRAIN_WINDOWS)
    seed = int(opts.get("seed", 0))
    source: Any = (os.path.abspath(os.fspath(data)),) if data is not None else (
        num_tasks, train_windows, seed, pb.masscart, pb.theta_threshold_deg)
    dictionary = str(opts.get("dictionary", "monomials"))
    if dictionary not in DICTIONARIES:
        raise ValueError(f"{METHOD}: dictionary must be one of {', '.join(DICTIONARIES)}, got {dictionary!r}")
    lifter: Any = lift
    if dictionary == "mako":  # [x̄; ψ(x̄); 1], ψ the MAKO model's encoder (mako_rs.lifted)
        files = (getattr(cfg, "models", None) or {}).get("mako")

        mpath = (files if isinstance(files, str) else files[0]) if files else None
        mako_model = KoopmanModel.load(mpath) if mpath else pretrained(pb.system)
        lifter = functools.partial(features, mako_model)
        dictionary = f"mako:{mako_model.path}"
    prior_ridge = opts.get("prior_ridge")
    key = (pb.system, pb.x_mean.tobytes(), pb.x_std.tobytes(), pb.u_mean.tobytes(), pb.u_std.tobytes(),
           source, opts.get("ridge"), prior_samples, dictionary, prior_ridge)
    with _FITS_LOCK:
        if key not in _FITS:
            if data is not None:
                with np.load(os.fspath(data)) as f:
                    d: Any = {k: f[k] for k in f.files}
                got = str(d.get("system", pb.system))
                if got != pb.system:
                    raise ValueError(f"{METHOD}: {data} is a {got} dataset, not {pb.system}")
            else:
                d = default_dataset(pb.system, train_windows, num_tasks, seed, masscart=pb.masscart,
                                    theta_threshold_deg=pb.theta_threshold_deg)
            _FITS[key] = fit(d, pb, opts.get("ridge"), prior_samples, lifter,
                             None if prior_ridge is None else float(prior_ridge))
        return _FITS[key]


class EdmdcRlsPolicy:
    """One setting's EDMDc-RLS controller: ``step(x) -> u`` (physical), ``reset()``."""

    def __init__(self, pb: Problem, model: Fit, forgetting: float = FORGETTING) -> None:
        self.pb = pb
        self.fit = model
        self.forgetting = float(forgetting)
        if not 0.0 < self.forgetting <= 1.0:
            raise ValueError(f"{METHOD}: forgetting must lie in (0, 1], got {forgetting}")
        self.failures = 0
        self.updates = 0
        self.rbar = pb.xbar(pb.x_ref)
        self.lo, self.hi = pb.ubar(pb.u_low), pb.ubar(pb.u_high)
        self.restart()
        self.reset()

    def restart(self) -> None:
        """Back to the offline fit (operators and covariance)."""
        self.A, self.B = self.fit.A.copy(), self.fit.B.copy()
        self.P = self.fit.P0.copy()
        self.p_cap = float(np.trace(self.fit.P0))

    def reset(self) -> None:
        """A new episode: forget the plan and the last transition; ū_prev as
        :meth:`mako_rs.baselines.nmpc.NmpcPolicy.reset`; the adapted [A B] and P are kept
        (``carry_over``, the default) or go back to the offline fit."""
        pb = self.pb
        self.ubar_prev = pb.episode_ubar_prev(getattr(self, "ubar_prev", None))
        if not pb.carry_over and hasattr(self, "last"):
            self.restart()
        self.plan: np.ndarray | None = None
        self.last: np.ndarray | None = None  # z = [ψ(x̄_{k−1}); ū_{k−1}]

    def predict(self, xbar: Any, ubar: Any) -> np.ndarray:
        """The current model's one-step prediction of x̄' (n,) from x̄ (n,), ū (m,)."""
        g = self.A @ self.fit.lift(xbar) + self.B @ np.atleast_1d(np.asarray(ubar, dtype=float))
        return np.asarray(self.fit.C @ g)

    def update(self, z: np.ndarray, g: np.ndarray) -> bool:
        """One RLS step of [A B] (all rows but the constant's) on z → g. False: skipped."""
        if not (np.all(np.isfinite(z)) and np.all(np.isfinite(g))):
            return False
        h = len(g)
        theta = np.concatenate([self.A[:-1], self.B[:-1]], axis=1)  # (h − 1, h + m)
        pz = self.P @ z
        denom = self.forgetting + float(z @ pz)
        if not np.isfinite(denom) or denom <= 0.0:
            return False
        k = pz / denom
        e = g[:-1] - theta @ z
        new = theta + np.outer(e, k)
        p = self.P - np.outer(k, pz)
        p = 0.5 * (p + p.T)
        if np.trace(p) / self.forgetting <= self.p_cap:
            p /= self.forgetting
        if not (np.all(np.isfinite(new)) and np.all(np.isfinite(p))):
            return False
        self.A[:-1], self.B[:-1] = new[:, :h], new[:, h:]
        self.P = p
        self.updates += 1
        return True

    def step(self, x: Any) -> np.ndarray:
        pb = self.pb
        g = self.fit.lift(pb.xbar(x))
        if self.last is not None:
            self.update(self.last, g)
        plan = None
        if np.all(np.isfinite(g)):
            try:
                U, report = solve_mpc(self.A, self.B, self.fit.C, g, self.rbar, pb.q, pb.r, self.lo, self.hi,
                                         u_prev=self.ubar_prev, horizon=pb.horizon, terminal="soft",
                                         end_weight=pb.end_weight, penalize_first_move=pb.first_move)
                if report["problem"] != "fallback" and np.all(np.isfinite(U)):
                    plan = np.clip(np.asarray(U, dtype=float), self.lo, self.hi)
            except MakoError:
                plan = None
        if plan is None:
            self.failures += 1
            if self.plan is not None:
                plan = np.vstack([self.plan[1:], self.plan[-1:]])
            else:
                plan = np.tile(np.clip(self.ubar_prev, self.lo, self.hi), (pb.horizon, 1))
        self.plan = plan
        self.ubar_prev = plan[0].copy()
        self.last = np.concatenate([g, self.ubar_prev])
        return np.clip(pb.u_mean + pb.u_std * self.ubar_prev, pb.u_low, pb.u_high)


def edmdc_rls(system: Any, cfg: Any = None) -> Any:
    """BASELINES entry: EDMDc (degree-2 monomials) fitted on the multi-task data, RLS with
    forgetting online, MAKO's condensed MPC with the soft terminal cost."""
    sys_ = _plant.system(system) if isinstance(system, str) else system
    pb = problem(sys_, cfg, method=METHOD, own=OWN_OPTIONS)
    model = fitted(pb, cfg)
    forgetting = float(_options(cfg).get("forgetting", FORGETTING))

    def factory(theta: Any) -> EdmdcRlsPolicy:
        return EdmdcRlsPolicy(pb, model, forgetting)

    factory.__qualname__ = METHOD
    return factory
