"""Prototype (numpy, not the engine): would a Riccati terminal cost and an input-magnitude
weight let MAKO's lifted MPC match the LQR near a set point? Issue 35's lead, measured before
building it in the Rust step.

    python benchmarks/riccati_terminal_prototype.py MODEL.safetensors [--plant examples/pendulum/plant.py] [--lifted]

The MPC here: the model's mean operators (MAKO-frozen's), stage cost ‖Ĉĝ_t − r̄‖²_Q +
‖ū_t − ū_ref‖²_{R_u} for t = 0..H−1 (+ optionally r_Δ‖ū_t − ū_{t−1}‖²), terminal cost
(ĝ_H − ψ(x̄_ref))ᵀ P (ĝ_H − ψ(x̄_ref)) with P the Riccati solution of (Â, B̂, ĈᵀQĈ, R_u)
(``mako_rs.baselines.linear.dare``), Q and R_u the plant's cost converted to normalized
coordinates (q = w·x_std², R_u = w_u·u_std²), the input box, solved by the linear baseline's
box QP. Against the plant's LQR (``lqr``) and MAKO-frozen on the same starts. Prints the
table; asserts nothing.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from pathlib import Path

import mako_rs as mk
import numpy as np
from mako_rs.baselines import linear as L
from mako_rs.evaluation import summarize


class RiccatiMpc:
    def __init__(self, model: mk.KoopmanModel, spec: mk.SystemSpec, q_phys: np.ndarray, r_phys: np.ndarray,
                 horizon: int, terminal: str, r_delta: float) -> None:
        A, B, C = (np.asarray(v, dtype=float) for v in model.mean_operators())
        self.model = model
        sx, su = np.asarray(model.x_std), np.asarray(model.u_std)
        Q = np.diag(q_phys * sx**2)
        Ru = np.diag(r_phys * su**2)
        h, m, H = A.shape[0], B.shape[1], horizon
        x_ref = np.asarray(spec.x_ref, dtype=float)
        rbar = model.normalize_x(x_ref)
        self.gref = model.encode(x_ref)
        u_ref = np.zeros(m) if spec.u_ref is None else np.asarray(spec.u_ref, dtype=float)
        uref = model.normalize_u(u_ref)
        self.lo = np.tile(model.normalize_u(spec.u_low), H)
        self.hi = np.tile(model.normalize_u(spec.u_high), H)
        Qg = C.T @ Q @ C
        t0 = time.perf_counter()
        P = L.dare(A, B, Qg + 1e-9 * np.eye(h), Ru) if terminal == "riccati" else Qg
        self.riccati_seconds = time.perf_counter() - t0
        pw = [np.eye(h)]
        for _ in range(H):
            pw.append(A @ pw[-1])
        G = np.zeros(((H + 1) * h, H * m))  # g_t = A^t g0 + G_t U, t = 0..H
        for t in range(H + 1):
            for j in range(t):
                G[t * h:(t + 1) * h, j * m:(j + 1) * m] = pw[t - 1 - j] @ B
        Sy = np.vstack([C @ G[t * h:(t + 1) * h] for t in range(H)])  # outputs t = 0..H−1
        self.Fy = np.vstack([C @ pw[t] for t in range(H)])
        self.GH, self.FH = G[H * h:], pw[H]
        Qb = np.kron(np.eye(H), Q)
        Rb = np.kron(np.eye(H), Ru)
        D = np.zeros((H * m, H * m))  # r_delta Σ ‖ū_t − ū_{t−1}‖² between consecutive moves
        for t in range(1, H):
            for p in range(m):
                i, k = t * m + p, (t - 1) * m + p
                D[i, i] += r_delta
                D[k, k] += r_delta
                D[i, k] -= r_delta
                D[k, i] -= r_delta
        self.Hq = Sy.T @ Qb @ Sy + self.GH.T @ P @ self.GH + Rb + D
        self.Hq = (self.Hq + self.Hq.T) / 2
        self.SyQ, self.GHP = Sy.T @ Qb, self.GH.T @ P
        self.Rbar = np.tile(rbar, H)
        self.lin_u = -Rb @ np.tile(uref, H)
        self.h, self.m = h, m
        self.active = np.zeros(H * m, dtype=np.int8)

    def reset(self) -> None:
        pass

    def step(self, x: np.ndarray) -> np.ndarray:
        g0 = self.model.encode(np.asarray(x, dtype=float))
        grad = self.SyQ @ (self.Fy @ g0 - self.Rbar) + self.GHP @ (self.FH @ g0 - self.gref) + self.lin_u
        U, self.active, _ = L.box_qp(self.Hq, grad, self.lo, self.hi, self.active)
        return np.asarray(self.model.u_mean) + np.asarray(self.model.u_std) * U[: self.m]


class LiftedView:
    """The model as the prototype reads it, with the rls law's state-inclusive lifted fit
    (``mako lift``) instead of the mean operators: z = [x̄; ψ(x̄); 1], x̄ = [I 0] z."""

    def __init__(self, model: mk.KoopmanModel) -> None:
        from mako_rs import lifted

        ops = model.lifted_operators()
        if ops is None:
            raise SystemExit(f"{model.path} has no lifted model: mako lift it first")
        self.A, self.B = ops[0], ops[1]
        self.C = np.eye(model.n, self.A.shape[0])
        self.m, self._features = model, lifted.features
        self.x_std, self.u_std, self.x_mean, self.u_mean = model.x_std, model.u_std, model.x_mean, model.u_mean

    def normalize_x(self, x):
        return self.m.normalize_x(x)

    def normalize_u(self, u):
        return self.m.normalize_u(u)

    def encode(self, x):
        return self._features(self.m, self.m.normalize_x(x))

    def mean_operators(self):
        return self.A, self.B, self.C


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("model")
    ap.add_argument("--plant", default=str(Path(__file__).resolve().parents[1] / "examples" / "pendulum" / "plant.py"))
    ap.add_argument("--q", default="1,0.1", help="the plant's state weights, physical units")
    ap.add_argument("--r", default="0.001", help="the plant's input weights, physical units")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--lifted", action="store_true", help="the rls law's lifted fit instead of the mean operators")
    a = ap.parse_args()
    spec_ = importlib.util.spec_from_file_location("proto_plant", a.plant)
    pd = importlib.util.module_from_spec(spec_)
    sys.modules["proto_plant"] = pd
    spec_.loader.exec_module(pd)
    model = mk.KoopmanModel.load(a.model)
    q, r = np.array([float(v) for v in a.q.split(",")]), np.array([float(v) for v in a.r.split(",")])
    view = LiftedView(model) if a.lifted else model
    variants = {
        "riccati H16": dict(horizon=16, terminal="riccati", r_delta=0.0),
        "riccati H4": dict(horizon=4, terminal="riccati", r_delta=0.0),
        "output H16": dict(horizon=16, terminal="output", r_delta=0.0),
        "output H32": dict(horizon=32, terminal="output", r_delta=0.0),
    }
    policies = {}
    for name, kw in variants.items():
        try:
            proto = RiccatiMpc(view, pd.SPEC, q, r, **kw)
        except mk.exceptions.MakoError as e:  # no stabilizing Riccati solution for this model
            print(f"{name}: {e}")
            continue
        print(f"{name}: Riccati {proto.riccati_seconds * 1e3:.1f} ms (h = {proto.h})")
        policies[name] = (lambda p: (lambda theta: p))(proto)
    t0 = time.perf_counter()
    ev = mk.run_episodes(pd.SYSTEM, model, methods=("mako_frozen", "lqr"), policies=policies, episodes=a.episodes,
                         steps=a.steps, progress=False, threads=1)
    rows = summarize(ev)
    names = ["mako_frozen", "lqr", *policies]
    print(f"\n{'setting':<14}" + "".join(f"{n:>14}" for n in names) + f"   ({time.perf_counter() - t0:.0f} s)")
    for si, th in enumerate(ev["settings"]):
        cells = {r_["method"]: r_["cost_median"] for r_ in rows if r_["setting"] == si}
        print(f"{str(tuple(th)):<14}" + "".join(f"{cells[n]:>14.4f}" for n in names))


if __name__ == "__main__":
    main()
