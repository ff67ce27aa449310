"""The estimator's design against an alternative (docs/constraints.md, "Measurements"): the
shipped steady-state gain per state (Rust, ``measurement_std``) against an extended Kalman
filter on x̄ with its full covariance, plugged in as an estimator object
(``mk.Controller(model, estimator=EKF(...))``), on the same episodes: SPEC §7 grid, the
recommended controller's law and options, ``measurement_noise`` σ, seed 0.

The EKF predicts with the controller's current operators, x̂⁻ = C(A z(x̂) + B ū), linearizes
z(x̄) = [x̄; ψ(x̄); 1] (``rls``) or ψ(x̄) by central differences, P⁻ = F P Fᵀ + Q with
Q = diag(c·s²) (the model file's ``process_noise``, the same c), R = diag((σ/x_std)²).

    python benchmarks/estimator_designs.py [--systems grn,cartpole] [--episodes 10] [--sigma 0.05]

Prints the median cost and the largest episode per design, and the estimator's time per step.
"""

from __future__ import annotations

import argparse
import json
import time
import warnings

import mako_rs as mk
import numpy as np
from mako_rs import lifted
from mako_rs._control import resolve_adaptation
from mako_rs.evaluation import EvalConfig, evaluate

METHOD = "mako_auto"


class EKF:
    """An extended Kalman filter on the normalized state (module docs); ``ctrl`` is set after
    the controller that owns it is built."""

    def __init__(self, model: mk.KoopmanModel, law: str, sigma: float, scale: float) -> None:
        self.model, self.rls = model, law == "rls"
        s = np.asarray(json.loads(model.metadata["process_noise"])["lifted" if self.rls else "mean"])
        self.Q = np.diag(scale * s**2)
        self.R = np.diag(np.full(model.n, sigma**2))
        self.ctrl: mk.Controller | None = None
        self.x: np.ndarray | None = None
        self.P = self.R.copy()
        self.seconds = 0.0
        self.steps = 0

    def reset(self) -> None:
        self.x = None

    def _lift(self, xb: np.ndarray) -> np.ndarray:
        return lifted.features(self.model, xb) if self.rls else self.model.encode_normalized(xb)

    def update(self, y: np.ndarray, u: np.ndarray | None) -> np.ndarray:
        t0 = time.perf_counter()
        m, yb = self.model, self.model.normalize_x(y)
        if self.x is None or u is None:
            self.x, self.P = yb, self.R.copy()
        else:
            A, B, C = (np.asarray(v) for v in self.ctrl.operators())
            n, h = m.n, 1e-5
            pts = np.vstack([self.x, self.x + h * np.eye(n), self.x - h * np.eye(n)])
            z = self._lift(pts)  # (2n + 1, p)
            ub = m.normalize_u(u)
            pred = (z @ A.T + ub @ B.T) @ C.T
            xp = pred[0]
            F = (pred[1:n + 1] - pred[n + 1:]).T / (2 * h)
            Pp = F @ self.P @ F.T + self.Q
            K = np.linalg.solve((Pp + self.R).T, Pp.T).T
            self.x = xp + K @ (yb - xp)
            self.P = (np.eye(n) - K) @ Pp
        self.seconds += time.perf_counter() - t0
        self.steps += 1
        return m.x_mean + m.x_std * self.x


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--systems", default="grn,cartpole")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--sigma", type=float, default=0.05)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    scale = mk.controller_option_defaults()["process_noise_scale"]
    for system in args.systems.split(","):
        model = mk.pretrained(system)
        law, chosen = resolve_adaptation(model, "auto")
        scen = {"name": "measurement_noise", "sigma": args.sigma}
        filters: list[EKF] = []

        def factory(theta, model=model, law=law, chosen=chosen):  # one controller per setting
            ekf = EKF(model, law, args.sigma, scale)
            ctrl = mk.Controller(model, adaptation="auto", estimator=ekf)
            ekf.ctrl = ctrl
            filters.append(ekf)
            return ctrl

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            t0 = time.time()
            shipped = evaluate(EvalConfig(system, methods=(METHOD,), episodes=args.episodes, seed=args.seed,
                                          scenario=scen, controller={"measurement_std": [args.sigma * float(s)
                                                                                         for s in model.x_std]}),
                               progress=False)
            t1 = time.time()
            ekf = evaluate(EvalConfig(system, methods=("ekf",), episodes=args.episodes, seed=args.seed, scenario=scen),
                           progress=False, policies={"ekf": factory})
            t2 = time.time()
        for name, ev, key, secs in (("steady gain (shipped)", shipped, METHOD, t1 - t0), ("EKF on x̄", ekf, "ekf",
                                                                                          t2 - t1)):
            costs = np.array([e["total_cost"] for es in ev["results"][key] for e in es])
            print(f"{system:18s} {name:22s} median {np.median(costs):.4g} mean {costs.mean():.4g} "
                  f"max {costs.max():.4g} ({secs:.0f} s)", flush=True)
        steps = sum(f.steps for f in filters)
        print(f"{system:18s} EKF time per step {1e6 * sum(f.seconds for f in filters) / max(steps, 1):.0f} µs "
              f"(numpy, {steps} steps)", flush=True)


if __name__ == "__main__":
    main()
