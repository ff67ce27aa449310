"""The MAKO-Robust control step three ways, on the same model, states and inputs, in one run:

* ``rust``: ``mako_rs.Controller.step`` (the engine; called from Python, so the binding's
  overhead is included);
* ``careful Python``: numpy throughout — encoder, robust adaptation with the closed-form
  ball projection, condensing by propagating B̂'s columns and ĝ0, a persistent Clarabel
  solver (the ``clarabel`` Python package) updated in place every step;
* ``published approach``: the research script's way — a CVXPY problem built anew every step
  (modelling layer, then Clarabel) and the noise estimate of the robust law solved as an NLP
  (scipy SLSQP on min ‖g̃ − w‖² s.t. ‖w‖ ≤ ε, the same for v).

The states come from one closed-loop episode of the Rust controller; every method steps
through the same states in the same order, so each sees the same adaptation history. The
Python implementations solve the soft problem only (the hard terminal problem is infeasible
at almost every step, and Rust proves that with a certificate instead of a solve): that is a
lower bound on their cost. Their first inputs are checked against the Rust controller
configured soft-only. Prints median and p99 per system and the ratios; asserts nothing.

    pip install -e '.[bench]'    # clarabel, cvxpy, scipy
    python benchmarks/bench_python_baselines.py [--systems grn] [--steps 200] [--published-steps 20]
"""

from __future__ import annotations

import os

# One thread for everybody: numpy's BLAS would otherwise use both cores against Rust's one.
for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse
import time

import mako_rs as mk
import numpy as np
from bench_step import cpu_name
from mako_rs import _core
from mako_rs.evaluation import initial_states


class NumpyModel:
    """Everything the step needs, as numpy arrays (normalized coordinates)."""

    def __init__(self, model: mk.KoopmanModel, system: str, cfg: dict) -> None:
        from safetensors.numpy import load_file

        t = load_file(model.path)
        nl = len(model.encoder_widths) - 1
        self.W = [t[f"encoder.{i}.weight"].astype(np.float64) for i in range(nl)]
        self.b = [t[f"encoder.{i}.bias"].astype(np.float64) for i in range(nl)]
        self.x_mean, self.x_std = np.asarray(model.x_mean), np.asarray(model.x_std)
        self.u_mean, self.u_std = np.asarray(model.u_mean), np.asarray(model.u_std)
        A, B, C = model.mean_operators()
        self.A, self.B, self.C = A.copy(), B.copy(), C.copy()
        info = mk.system_info(system)
        self.ref = (np.asarray(info.x_s) - self.x_mean) / self.x_std
        self.lo = (np.asarray(info.u_low) - self.u_mean) / self.u_std
        self.hi = (np.asarray(info.u_high) - self.u_mean) / self.u_std
        self.Q, self.R = np.asarray(cfg["q"]), np.asarray(cfg["r"])
        self.alpha, self.eps_w, self.eps_v = cfg["alpha"], cfg["eps_w"], cfg["eps_v"]
        self.H, self.ew = cfg["horizon"], cfg["end_weight"]
        self.first_move = cfg["penalize_first_move"]
        self.n, self.m, self.h = model.n, model.m, model.h
        self.g_prev: np.ndarray | None = None
        self.u_prev = np.zeros(self.m)

    def encode(self, x: np.ndarray) -> np.ndarray:
        z = (x - self.x_mean) / self.x_std
        for i, (W, b) in enumerate(zip(self.W, self.b)):
            z = W @ z + b
            if i + 1 < len(self.W):
                z = np.maximum(z, 0.0)
        return z

    def adapt(self, g: np.ndarray, xbar: np.ndarray, projection) -> None:
        if self.g_prev is None:
            return
        X = np.concatenate([self.g_prev, self.u_prev])
        gt = g - (self.A @ self.g_prev + self.B @ self.u_prev)
        xt = xbar - self.C @ g
        lam = min((2 - self.alpha) / (X @ X), (2 - self.alpha) / (g @ g))
        gt = gt - projection(gt, self.eps_w)
        xt = xt - projection(xt, self.eps_v)
        h = self.h
        upd = lam * np.outer(gt, X)
        self.A += upd[:, :h]
        self.B += upd[:, h:]
        self.C += lam * np.outer(xt, g)

    def condense(self, g0: np.ndarray):
        """P, q of the soft problem: Ĉĝ_t = f_t + S_t U."""
        n, m, H, h = self.n, self.m, self.H, self.h
        V = np.empty((h, m + 1))
        V[:, :m], V[:, m] = self.B, g0
        markov = np.empty((H, n, m))
        f = np.empty((H, n))
        for t in range(H):
            markov[t] = self.C @ V[:, :m]
            V = self.A @ V
            f[t] = self.C @ V[:, m]
        S = np.zeros((H, n, m * H))  # S[t-1] maps U to y_t
        for t in range(1, H + 1):
            for j in range(t):
                S[t - 1][:, j * m:(j + 1) * m] = markov[t - 1 - j]
        wq = np.ones(H)  # stage weights: t = 1..H−1 weight 1, the terminal e_w
        wq[H - 1] = self.ew
        e = f - self.ref
        P = np.einsum("t,tia,i,tib->ab", wq, S, self.Q, S)
        q = np.einsum("t,tia,i,ti->a", wq, S, self.Q, e)
        D = np.zeros((m * H, m * H))
        for t in range(1, H):
            for p in range(m):
                a, b = t * m + p, (t - 1) * m + p
                D[a, a] += self.R[p]
                D[b, b] += self.R[p]
                D[a, b] -= self.R[p]
                D[b, a] -= self.R[p]
        qd = np.zeros(m * H)
        if self.first_move:
            for p in range(m):
                D[p, p] += self.R[p]
                qd[p] = -self.R[p] * self.u_prev[p]
        return 2 * (P + D), 2 * (q + qd)


def ball(v: np.ndarray, eps: float) -> np.ndarray:
    nv = np.linalg.norm(v)
    return v * min(1.0, eps / nv) if nv > 0 else v


def nlp_ball(v: np.ndarray, eps: float) -> np.ndarray:
    """The published implementation's way: the projection as a constrained NLP."""
    from scipy.optimize import minimize

    res = minimize(lambda w: np.sum((v - w) ** 2), np.zeros_like(v), jac=lambda w: -2 * (v - w),
                   constraints=[{"type": "ineq", "fun": lambda w: eps**2 - w @ w, "jac": lambda w: -2 * w}],
                   method="SLSQP")
    return res.x


class Careful:
    def __init__(self, nm: NumpyModel) -> None:
        import clarabel
        from scipy import sparse

        self.nm, self.sp, self.cl = nm, sparse, clarabel
        self.solver = None
        nu = nm.m * nm.H
        self.A = sparse.vstack([sparse.eye(nu), -sparse.eye(nu)]).tocsc()
        self.b = np.concatenate([np.tile(nm.hi, nm.H), -np.tile(nm.lo, nm.H)])
        iu = np.triu_indices(nu)
        # CSC order of the dense upper triangle: column-major over (row ≤ col).
        order = np.lexsort((iu[0], iu[1]))
        self.rows, self.cols = iu[0][order], iu[1][order]

    def step(self, x: np.ndarray) -> np.ndarray:
        nm = self.nm
        g = nm.encode(x)
        nm.adapt(g, (x - nm.x_mean) / nm.x_std, ball)
        P, q = nm.condense(g)
        pv = P[self.rows, self.cols]
        if self.solver is None:
            Pm = self.sp.csc_matrix((pv, (self.rows, self.cols)), shape=P.shape)
            s = self.cl.DefaultSettings()
            s.verbose, s.presolve_enable, s.input_sparse_dropzeros = False, False, False
            s.tol_gap_abs = s.tol_gap_rel = 1e-10
            self.solver = self.cl.DefaultSolver(Pm, q, self.A, self.b, [self.cl.NonnegativeConeT(len(self.b))], s)
        else:
            self.solver.update(P=pv, q=q)
        U = np.clip(np.asarray(self.solver.solve().x), np.tile(nm.lo, nm.H), np.tile(nm.hi, nm.H))
        nm.g_prev, nm.u_prev = g, U[: nm.m].copy()
        return U[: nm.m] * nm.u_std + nm.u_mean


class Published:
    def __init__(self, nm: NumpyModel) -> None:
        self.nm = nm

    def step(self, x: np.ndarray) -> np.ndarray:
        import cvxpy as cp

        nm = self.nm
        g = nm.encode(x)
        nm.adapt(g, (x - nm.x_mean) / nm.x_std, nlp_ball)
        # The modelling layer rebuilt from the operators every step (no condensing by hand).
        m, H, h = nm.m, nm.H, nm.h
        U = cp.Variable((H, m))
        G = cp.Variable((H + 1, h))
        cons = [G[0] == g, U >= np.tile(nm.lo, (H, 1)), U <= np.tile(nm.hi, (H, 1))]
        cost = 0
        for t in range(H):
            cons.append(G[t + 1] == nm.A @ G[t] + nm.B @ U[t])
        for t in range(1, H + 1):
            w = nm.ew if t == H else 1.0
            cost += w * cp.sum(cp.multiply(nm.Q, cp.square(nm.C @ G[t] - nm.ref)))
        for t in range(1, H):
            cost += cp.sum(cp.multiply(nm.R, cp.square(U[t] - U[t - 1])))
        if nm.first_move:
            cost += cp.sum(cp.multiply(nm.R, cp.square(U[0] - nm.u_prev)))
        cp.Problem(cp.Minimize(cost), cons).solve(solver=cp.CLARABEL)
        u0 = np.clip(U.value[0], nm.lo, nm.hi)
        nm.g_prev, nm.u_prev = g, u0.copy()
        return u0 * nm.u_std + nm.u_mean


def timed(step, states) -> tuple[np.ndarray, np.ndarray]:
    ts, us = [], []
    for x in states:
        t0 = time.perf_counter()
        us.append(np.asarray(step(x), dtype=float).copy())
        ts.append(time.perf_counter() - t0)
    return np.array(ts), np.array(us)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--systems", default=",".join(mk.SYSTEMS))
    ap.add_argument("--steps", type=int, default=200, help="steps for Rust and careful Python")
    ap.add_argument("--published-steps", type=int, default=20)
    args = ap.parse_args()
    print(f"machine: {cpu_name()}, {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}; "
          f"one thread; times in µs (median / p99); MAKO-Robust on the shipped models")
    print(f"{'system':<18}{'Rust step':>18}{'careful Python':>20}{'published':>22}"
          f"{'ratio careful':>15}{'ratio published':>17}  max |Δu|/range (careful vs Rust soft)")
    for system in args.systems.split(","):
        model = mk.pretrained(system)
        info = mk.system_info(system)
        cfg = mk.controller_config(system, "robust")
        x0 = initial_states(system, 1, 0)
        (eps,), _ = _core.run_batch(system, (model._inner, cfg), [(info.nominal_params, x0, 1, args.steps, 0)],
                                    seed=0, noise=True, threads=1)
        ep = eps[0]
        states = ep["states"][: args.steps]
        rust = mk.Controller(model, system, "robust")
        t_rust, _ = timed(rust.step, states)
        soft = mk.Controller(model, system, "robust", terminal="soft")
        _, u_soft = timed(soft.step, states)
        careful = Careful(NumpyModel(model, system, cfg.to_dict()))
        t_car, u_car = timed(careful.step, states)
        pub = Published(NumpyModel(model, system, cfg.to_dict()))
        t_pub, _ = timed(pub.step, states[: args.published_steps])
        width = np.asarray(info.u_high) - np.asarray(info.u_low)
        dev = float(np.max(np.abs(u_car - u_soft) / width))

        def cell(t: np.ndarray) -> str:
            return f"{np.median(t) * 1e6:.0f} / {np.percentile(t, 99) * 1e6:.0f}"

        print(f"{system:<18}{cell(t_rust):>18}{cell(t_car):>20}{cell(t_pub):>22}"
              f"{np.median(t_car) / np.median(t_rust):>14.1f}×{np.median(t_pub) / np.median(t_rust):>16.0f}×  {dev:.1e}")


if __name__ == "__main__":
    main()
