"""Nonlinear MPC baselines on the true plant model (CasADi + IPOPT with MUMPS).

- ``nmpc_oracle``: the plant's own equations (:mod:`casadi_plants`) with the setting's true
  Θ, and MAKO's MPC problem otherwise (SPEC §5, ``crates/mako-core/src/mpc/condense.rs``):
  in the MAKO model's normalized coordinates (x̄ = (x − x_mean)/x_std, ū likewise),
  Σ_{t=1}^{H−1} ‖x̄_t − r̄‖²_Q + Σ_{t=1}^{H−1} ‖ū_t − ū_{t−1}‖²_R [+ ‖ū_0 − ū_prev‖²_R,
  the first-move penalty, when the spec has it] + e_w·‖x̄_H − r̄‖²_Q (the soft problem's
  terminal term), ū in the normalized box, H = the spec's horizon (16). Q, R, H, e_w and the
  first-move flag are the resolved controller configuration's (``EvalConfig.controller``
  applies). What it isolates: the cost of MAKO's *model* (lifted linear vs the true plant),
  with the controller's objective held fixed.
- ``nmpc_nominal``: the same with the nominal Θ: a model-exact-but-parameter-wrong NMPC.
- ``nmpc_oracle_h64``: a "best achievable" reference, not MAKO's problem: the true Θ, the
  evaluation's own stage cost Σ_{t=1}^{H} c(x_t) (SPEC §1: cartpole 0.1(x/x_thr)² +
  (θ/θ_thr)², GRN (p1 − 6)², reactor the mass-fraction error norm, smoothed as
  sqrt(‖e‖² + 1e-8)), H = 64, and only a tiny input-move regularizer (1e-6·Σ‖Δū‖²).

Under the ``param_step``/``param_drift`` scenarios (docs/spec.md §7.2) the oracles schedule Θ
by their own step count since ``reset`` as the loop does (``cfg.scenario``, episode length
``cfg.steps`` or the system's) and predict with the Θ in force now (held over the horizon);
the nominal NMPC keeps the nominal Θ. The other scenarios are not known to any of them.

The NLP (multiple shooting over normalized states and inputs, ``expand=True``) is built once
per ``baseline(system, cfg)`` call, with x̄_0, ū_prev and Θ as parameters, and reused by
every setting's policies; each step is warm-started from the previous solution shifted by
one step (a reset starts from ū_prev held and its predicted trajectory). If IPOPT does not
succeed the policy applies the previous plan shifted by one step (or holds the last input),
as MAKO's controller does, and counts it (``policy.failures``). IPOPT with MUMPS is not
thread-safe, so the solves of all policies in the process are serialized by one lock.

Needs the ``baselines`` extra (``pip install mako-rs[baselines]``: casadi).
"""

from __future__ import annotations

import fcntl
import hashlib
import math
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import warnings
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from mako_rs import _plant
from mako_rs._plant import system_info
from mako_rs.baselines import casadi_plants as cp
from mako_rs.baselines._problem import Problem, problem, scenario_items

_IPOPT_LOCK = threading.Lock()
NMPC_OWN = ("compile",)  # method options of the NMPC baselines that are not controller options


def cache_dir() -> Path:
    """Where compiled NLPs are kept: ``$MAKO_CACHE_DIR/nmpc``, else
    ``$XDG_CACHE_HOME/mako/nmpc`` (``~/.cache/mako/nmpc``)."""
    root = os.environ.get("MAKO_CACHE_DIR")
    if root:
        return Path(root) / "nmpc"
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "mako" / "nmpc"


def compiled_nlpsol(nlp: Any, name: str, opts: dict[str, Any], what: str = "") -> Any:
    """IPOPT on the C-compiled functions of ``nlp`` (an ``nlpsol`` built on SX): the NLP's
    functions (objective, constraints, their derivatives, the Lagrangian's Hessian) are
    generated as C, compiled once with ``$CC`` (default ``cc``) at ``$MAKO_NMPC_OPT`` (default
    -O1) and kept in
    :func:`cache_dir` under the hash of the generated code, so another process or a later
    run with the same problem loads the library at once. The problem is the same; the
    arithmetic is compiled instead of interpreted (the reactor's NMPC step: ~3× faster,
    benchmarks/nmpc_compare.py). Without a working compiler: the interpreted ``nlp``, and
    one warning."""
    cc = os.environ.get("CC") or "cc"
    opt = os.environ.get("MAKO_NMPC_OPT") or "-O1"  # -O0 compiles a large NLP several times faster
    if shutil.which(cc) is None:
        warnings.warn(f"no C compiler ({cc}) to compile the NMPC; it runs interpreted", RuntimeWarning, stacklevel=3)
        return nlp
    d = cache_dir()
    d.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=d) as tmp:
        gen = ca.CodeGenerator("nmpc_nlp.c", {"with_header": False})
        gen.add(nlp.oracle())
        for f in nlp.get_function():
            gen.add(nlp.get_function(f))
        gen.generate(tmp + os.sep)
        src = Path(tmp) / "nmpc_nlp.c"
        key = hashlib.sha256(src.read_bytes() + opt.encode()).hexdigest()[:24]
        lib = d / f"nmpc_{key}.so"
        with open(d / f"nmpc_{key}.lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # one process compiles, the others wait for it
            if not lib.exists():
                print(f"mako: compiling the NMPC of {what or name} to C once (a minute or two for the "
                      f"reactor; cached in {d})", file=sys.stderr, flush=True)
                out = Path(tmp) / "nmpc_nlp.so"
                done = subprocess.run([cc, "-fPIC", "-shared", opt, str(src), "-o", str(out)],
                                      capture_output=True, text=True, check=False)
                if done.returncode != 0:
                    warnings.warn(f"compiling the NMPC failed ({cc}: {done.stderr.strip()[-300:]}); it runs "
                                  "interpreted", RuntimeWarning, stacklevel=3)
                    return nlp
                os.replace(out, lib)
    return ca.nlpsol(name, "ipopt", str(lib), {k: v for k, v in opts.items() if k != "expand"})


def _eval_stage_cost(pb: Problem, x: Any) -> Any:
    """The evaluation's stage cost (SPEC §1) of a physical state, smooth."""
    if pb.system == "cartpole":
        th_thr = pb.theta_threshold_deg * math.pi / 180.0
        return 0.1 * (x[0] / 10.0) ** 2 + (x[2] / th_thr) ** 2
    if pb.system == "grn":
        return (x[3] - 6.0) ** 2
    e = [x[d] - pb.x_ref[d] for d in (0, 1, 3, 4, 6, 7)]
    return ca.sqrt(sum(v * v for v in e) + 1e-8)


class Solver:
    """The NLP of one :class:`Problem`, built once: ``solve(x, ubar_prev, theta, guess)``."""

    def __init__(self, pb: Problem) -> None:
        self.pb = pb
        n, m, h = pb.n, pb.m, pb.horizon
        p_dim = cp.DIMS[pb.system][2]
        xb = ca.SX.sym("xb", n, h)  # x̄_1 .. x̄_H
        ub = ca.SX.sym("ub", m, h)  # ū_0 .. ū_{H−1}
        x0b, uprev, th = ca.SX.sym("x0b", n), ca.SX.sym("uprev", m), ca.SX.sym("theta", p_dim)
        xs, us = ca.DM(pb.x_std), ca.DM(pb.u_std)
        xm, um = ca.DM(pb.x_mean), ca.DM(pb.u_mean)
        xu, uu = ca.SX.sym("x", n), ca.SX.sym("u", m)
        step = ca.Function("f", [xu, uu, th],
                           [(cp.step_expr(pb.system, xm + xs * xu, um + us * uu, th, clip=False,
                                          masscart=pb.masscart) - xm) / xs])
        self.step = step
        q, r = ca.DM(pb.q), ca.DM(pb.r)
        rbar = ca.DM(pb.xbar(pb.x_ref))
        g: list[Any] = []
        j: Any = 0
        prev_x = x0b
        for t in range(h):
            g.append(xb[:, t] - step(prev_x, ub[:, t], th))
            prev_x = xb[:, t]
        if pb.cost == "mako":
            for t in range(1, h):
                e = xb[:, t - 1] - rbar
                j += ca.dot(q * e, e)
                du = ub[:, t] - ub[:, t - 1]
                j += ca.dot(r * du, du)
            e = xb[:, h - 1] - rbar
            j += pb.end_weight * ca.dot(q * e, e)
            if pb.first_move:
                du = ub[:, 0] - uprev
                j += ca.dot(r * du, du)
        elif pb.cost == "eval":
            for t in range(h):
                j += _eval_stage_cost(pb, xm + xs * xb[:, t])
            for t in range(1, h):
                du = ub[:, t] - ub[:, t - 1]
                j += 1e-6 * ca.dot(du, du)
            du = ub[:, 0] - uprev
            j += 1e-6 * ca.dot(du, du)
        else:
            raise ValueError(f"unknown NMPC cost {pb.cost!r} (mako, eval)")
        self.ng = n * h
        # Rate limits as rows |ū_t − ū_{t−1}| ≤ Δū (ū_{−1} = ū_prev), as MAKO's MPC has them.
        self.rate_lo = self.rate_hi = np.zeros(0)
        if pb.du_max is not None and np.any(np.isfinite(pb.du_max)):
            dub = np.asarray(pb.du_max, dtype=float) / pb.u_std
            rows, lim = [], []
            for t in range(h):
                for jj in range(m):
                    if np.isfinite(dub[jj]):
                        rows.append(ub[jj, t] - (uprev[jj] if t == 0 else ub[jj, t - 1]))
                        lim.append(dub[jj])
            g.extend(rows)
            self.rate_lo, self.rate_hi = -np.array(lim), np.array(lim)
        w = ca.vertcat(ca.vec(ub), ca.vec(xb))
        nlp = {"x": w, "p": ca.vertcat(x0b, uprev, th), "f": j, "g": ca.vertcat(*g)}
        opts: dict[str, Any] = {"expand": True, "print_time": False, "error_on_fail": False,
                "ipopt": {"print_level": 0, "sb": "yes", "linear_solver": "mumps",
                          "max_iter": pb.max_iter, "tol": 1e-8}}
        self.nlp = ca.nlpsol(f"nmpc_{pb.system}", "ipopt", nlp, opts)
        if pb.compile:
            self.nlp = compiled_nlpsol(self.nlp, f"nmpc_{pb.system}", opts, what=f"{pb.system} H={h} ({pb.cost} cost)")
        lo, hi = pb.ubar(pb.u_low), pb.ubar(pb.u_high)
        # State bounds as path constraints on x̄_1..x̄_H (hard: IPOPT reports a problem they
        # make infeasible, and the policy applies its fallback).
        x_lo = np.full(n, -np.inf) if pb.x_low is None else pb.xbar(pb.x_low)
        x_hi = np.full(n, np.inf) if pb.x_high is None else pb.xbar(pb.x_high)
        self.lbw = np.concatenate([np.tile(lo, h), np.tile(x_lo, h)])
        self.ubw = np.concatenate([np.tile(hi, h), np.tile(x_hi, h)])
        self.lbg = np.concatenate([np.zeros(self.ng), self.rate_lo])
        self.ubg = np.concatenate([np.zeros(self.ng), self.rate_hi])

    def rollout(self, x0b: np.ndarray, ub: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """Normalized states (H, n) under the normalized inputs ``ub`` (H, m)."""
        xs, x = [], x0b
        for u in ub:
            x = np.asarray(self.step(x, u, theta)).ravel()
            xs.append(x)
        return np.array(xs)

    def solve(self, x: Any, ubar_prev: np.ndarray, theta: Any,
              guess: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray, bool, dict[str, Any]]:
        """(ū plan (H, m), x̄ plan (H, n), success, IPOPT stats) from the physical state ``x``."""
        pb = self.pb
        n, m, h = pb.n, pb.m, pb.horizon
        x0b = pb.xbar(x)
        theta = np.asarray(theta, dtype=float)
        if guess is None:
            ug = np.tile(np.clip(ubar_prev, self.lbw[:m], self.ubw[:m]), (h, 1))
            xg = self.rollout(x0b, ug, theta)
        else:
            ug, xg = guess
        if not np.all(np.isfinite(xg)):
            xg = np.tile(x0b, (h, 1))
        w0 = np.concatenate([ug.ravel(), xg.ravel()])  # ca.vec is column-major: column t = step t
        with _IPOPT_LOCK:
            sol = self.nlp(x0=w0, p=np.concatenate([x0b, ubar_prev, theta]), lbx=self.lbw, ubx=self.ubw,
                           lbg=self.lbg, ubg=self.ubg)
            stats = self.nlp.stats()
        wv = np.asarray(sol["x"]).ravel()
        ub = wv[: m * h].reshape(h, m)
        xb = wv[m * h:].reshape(h, n)
        ok = bool(stats.get("success")) and bool(np.all(np.isfinite(wv)))
        return ub, xb, ok, stats


def theta_schedule(scenario: Any, steps: int) -> Any:
    """Θ_k(base, k) of the ``param_step``/``param_drift`` entries of ``scenario`` (docs/spec.md
    §7.2, as ``crates/mako-core/src/scenario.rs`` applies them), or None when Θ does not move."""
    moves = [s for s in scenario_items(scenario) if s.get("name") in ("param_step", "param_drift")]
    if not moves:
        return None

    def theta(base: np.ndarray, k: int) -> np.ndarray:
        out = np.array(base, dtype=float)
        for s in moves:
            to = np.broadcast_to(np.asarray(s["to"], dtype=float), out.shape)
            if s["name"] == "param_step":
                if k >= math.floor(float(s["at"]) * steps):
                    out = to.copy()
            else:
                out = out + (to - out) * (k / max(steps, 1))
        return out

    return theta


def _shifted(plan: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """A plan (ū (H, m), x̄ (H, n)) shifted by one step, its last row held."""
    return tuple(np.vstack([a[1:], a[-1:]]) for a in plan)  # type: ignore[return-value]


class NmpcPolicy:
    """One setting's NMPC: ``step(x) -> u`` (physical), ``reset()``."""

    def __init__(self, solver: Solver, theta: Any, schedule: Any = None) -> None:
        self.solver = solver
        self.theta = np.asarray(theta, dtype=float)
        self.schedule = schedule
        self.failures = 0
        self.iterations: list[int] = []
        self.reset()

    def reset(self) -> None:
        """A new episode: forget the plan; ū_prev goes back to the spec's ``u_ref`` if it
        has one, else it keeps the last applied input (0 before the first step), as MAKO's
        controller does (crates/mako-core/src/control.rs)."""
        self.k = 0
        self.ubar_prev = self.solver.pb.episode_ubar_prev(getattr(self, "ubar_prev", None))
        self.plan: tuple[np.ndarray, np.ndarray] | None = None

    def current_theta(self) -> np.ndarray:
        return self.theta if self.schedule is None else self.schedule(self.theta, self.k)

    def step(self, x: Any) -> np.ndarray:
        pb = self.solver.pb
        guess = None if self.plan is None else _shifted(self.plan)
        ub, xb, ok, stats = self.solver.solve(x, self.ubar_prev, self.current_theta(), guess)
        self.iterations.append(int(stats.get("iter_count", -1)))
        if ok:
            self.plan = (ub, xb)
            u0 = ub[0]
        else:
            self.failures += 1
            if self.plan is not None:
                self.plan = _shifted(self.plan)
                u0 = self.plan[0][0]
            else:
                u0 = self.ubar_prev
        lo, hi = pb.ubar(pb.u_low), pb.ubar(pb.u_high)
        self.ubar_prev = np.clip(u0, lo, hi)
        self.k += 1
        return np.clip(pb.u_mean + pb.u_std * self.ubar_prev, pb.u_low, pb.u_high)


def _factory(system: Any, cfg: Any, method: str, nominal: bool, cost: str = "mako",
             horizon: int | None = None) -> Any:
    sys_ = _plant.system(system) if isinstance(system, str) else system
    solver = Solver(problem(sys_, cfg, cost=cost, horizon=horizon, method=method, own=NMPC_OWN))
    nominal_theta = cp_nominal(solver.pb.system)
    schedule = None
    if not nominal:
        steps = getattr(cfg, "steps", None) or system_info(solver.pb.system).episode_len
        schedule = theta_schedule(getattr(cfg, "scenario", None), steps)

    def factory(theta: Any) -> NmpcPolicy:
        return NmpcPolicy(solver, nominal_theta if nominal else theta, schedule)

    factory.__qualname__ = method
    return factory


def cp_nominal(name: str) -> np.ndarray:
    return np.asarray(system_info(name).nominal_params, dtype=float)


def nmpc_oracle(system: Any, cfg: Any = None) -> Any:
    """BASELINES entry: MAKO's MPC problem on the true plant with the setting's true Θ."""
    return _factory(system, cfg, "nmpc_oracle", nominal=False)


def nmpc_nominal(system: Any, cfg: Any = None) -> Any:
    """BASELINES entry: MAKO's MPC problem on the true plant equations with the nominal Θ."""
    return _factory(system, cfg, "nmpc_nominal", nominal=True)


def nmpc_oracle_h64(system: Any, cfg: Any = None) -> Any:
    """BASELINES entry: best-achievable reference: true Θ, the evaluation's stage cost, H = 64."""
    return _factory(system, cfg, "nmpc_oracle_h64", nominal=False, cost="eval", horizon=64)

