"""Model files for tests, written with safetensors' numpy API per docs/model_format.md
(independent of the training package): a linearized plant as an exact-width Koopman model."""

from __future__ import annotations

import json
from pathlib import Path

import mako_rs as mk
import numpy as np
from safetensors.numpy import save_file


def write_model(path: Path, system: str, layers: list[tuple[np.ndarray, np.ndarray]],
                A: np.ndarray, B: np.ndarray, C: np.ndarray, x_mean, x_std, u_mean, u_std,
                kind: str = "mako", metadata: dict | None = None) -> Path:
    """A, B, C of shape (N, h, h), (N, h, m), (N, n, h)."""
    n, h = C.shape[1], C.shape[2]
    m = B.shape[2]
    t = {}
    for i, (W, b) in enumerate(layers):
        t[f"encoder.{i}.weight"] = np.ascontiguousarray(W, dtype=np.float32)
        t[f"encoder.{i}.bias"] = np.ascontiguousarray(b, dtype=np.float32)
    t["operators.A"] = np.ascontiguousarray(A, dtype=np.float32)
    t["operators.B"] = np.ascontiguousarray(B, dtype=np.float32)
    t["operators.C"] = np.ascontiguousarray(C, dtype=np.float32)
    for k, v in {"x_mean": x_mean, "x_std": x_std, "u_mean": u_mean, "u_std": u_std}.items():
        t[f"norm.{k}"] = np.ascontiguousarray(v, dtype=np.float64)
    widths = [n] + [W.shape[0] for W, _ in layers]
    meta = {
        "format": "mako-koopman", "format_version": "1", "system": system, "kind": kind,
        "n": str(n), "m": str(m), "h": str(h), "num_tasks": str(A.shape[0]),
        "encoder_widths": json.dumps(widths), "activation": "relu",
        "task_params": json.dumps([[0.0, 0.0]] * A.shape[0]), "config": "{}", "seed": "0",
        "metrics": "{}",
    }
    meta.update(metadata or {})
    save_file(t, str(path), metadata=meta)
    return path


def linearization(system: str, params=None, x0=None, u0=None, eps: float = 1e-6):
    p = mk.Plant(system, params)
    x0 = np.asarray(p.x_s if x0 is None else x0, dtype=float)
    u0 = np.asarray(np.zeros(p.m) if u0 is None else u0, dtype=float)
    f0 = p.step(x0, u0)
    Ax = np.zeros((p.n, p.n))
    Bu = np.zeros((p.n, p.m))
    for i in range(p.n):
        d = np.zeros(p.n)
        d[i] = eps * max(1.0, abs(x0[i]))
        Ax[:, i] = (p.step(x0 + d, u0) - f0) / d[i]
    for j in range(p.m):
        d = np.zeros(p.m)
        d[j] = eps * max(1.0, abs(u0[j]))
        Bu[:, j] = (p.step(x0, u0 + d) - f0) / d[j]
    return Ax, Bu, f0


def linear_cartpole_model(path: Path, params=None, num_tasks: int = 1, kind: str = "mako") -> Path:
    """Cartpole linearized at the upright rest state, as a model with ψ = identity (h = n)."""
    Ax, Bu, _ = linearization("cartpole", params)
    sx = np.array([1.0, 1.0, 0.2, 1.0])
    su = np.array([10.0])
    S, Si = np.diag(sx), np.diag(1.0 / sx)
    A = Si @ Ax @ S
    B = Si @ Bu * su
    C = np.eye(4)
    layers = [(np.eye(4), np.zeros(4))]
    return write_model(path, "cartpole", layers, np.repeat(A[None], num_tasks, 0),
                       np.repeat(B[None], num_tasks, 0), np.repeat(C[None], num_tasks, 0),
                       np.zeros(4), sx, np.zeros(1), su, kind=kind)
