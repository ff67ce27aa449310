"""Time of one MAKO meta-training step (forward + backward + Adam step), reference vs fast.

    python benchmarks/bench_training.py [--systems grn,reactor_separator] [--steps 60]
                                        [--threads 2] [--adam default|foreach|fused]

Per system, the preset model (``full``: encoder (128, 128), h and the encoder L2 per
system, w_g = 1) and random batches with the real shapes of a training step: N tasks,
⌈128/N⌉ windows per task, H = 16. The reference step is ``model.loss(batch, fast=False)``
with torch's default Adam (what training ran before); the fast step is the trainer's
(``_make_optimizer``: ``model.loss(batch)`` and its Adam). The two are timed interleaved,
step by step, on two copies of the same initial model; printed are median and p90 per
system, the ratio old/new of the medians, and the largest gradient difference between the
two paths on the first batch (relative to the largest gradient of that parameter).
Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import copy
import math
import os
import statistics
import time

import torch
from bench_step import cpu_name  # the same machine line as the step benchmark
from mako_train import config as mcfg
from mako_train import trainer as mtrainer
from mako_train.data import Batch, per_task_batch
from mako_train.model import MakoModel

SHAPES = {  # n, m, N (SPEC §1, §2)
    "cartpole": (4, 1, 10),
    "grn": (6, 3, 10),
    "reactor_separator": (9, 3, 20),
}
H_WINDOW = 16


def batches(n: int, m: int, num_tasks: int, b: int, count: int, seed: int) -> list[Batch]:
    gen = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(count):
        x = torch.randn(num_tasks, b, H_WINDOW, n, generator=gen)
        u = torch.randn(num_tasks, b, H_WINDOW - 1, m, generator=gen)
        out.append(Batch(x=x, u=u, task=torch.arange(num_tasks), all_tasks=True))
    return out


def grad_diff(model: MakoModel, batch: Batch) -> tuple[float, float, str]:
    """Largest relative and absolute gradient difference fast vs reference, and where."""
    grads = []
    for fast in (False, True):
        model.zero_grad(set_to_none=True)
        model.loss(batch, fast=fast)[0].backward()
        grads.append({k: p.grad.clone() for k, p in model.named_parameters()})
    model.zero_grad(set_to_none=True)
    rel, ab, where = 0.0, 0.0, ""
    for k, g in grads[0].items():
        d = (grads[1][k] - g).abs().max().item()
        r = d / max(g.abs().max().item(), 1e-30)
        ab = max(ab, d)
        if r > rel:
            rel, where = r, k
    return rel, ab, where


def make_adam(model: MakoModel, cfg: mcfg.TrainConfig, kind: str) -> torch.optim.Optimizer:
    if kind == "trainer":
        return mtrainer._make_optimizer(model, cfg)[0]
    kw = {"default": {}, "foreach": {"foreach": True}, "fused": {"fused": True}}[kind]
    return torch.optim.Adam(model.parameters(), lr=cfg.optim.lr, **kw)


def bench(system: str, steps: int, warmup: int, adam: str) -> None:
    n, m, num_tasks = SHAPES[system]
    cfg = mcfg.preset(system, "full")
    b = per_task_batch(cfg.optim.batch_size, num_tasks)
    torch.manual_seed(0)
    ref_model = MakoModel(n, m, num_tasks, cfg.mako)
    fast_model = copy.deepcopy(ref_model)
    data = batches(n, m, num_tasks, b, 8, seed=1)
    rel, ab, where = grad_diff(ref_model, data[0])
    opt_ref = torch.optim.Adam(ref_model.parameters(), lr=cfg.optim.lr)
    opt_fast = make_adam(fast_model, cfg, adam)

    def step(model: MakoModel, opt: torch.optim.Optimizer, batch: Batch, fast: bool) -> float:
        t0 = time.perf_counter()
        loss, _ = model.loss(batch, fast=fast)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        return time.perf_counter() - t0

    times: dict[bool, list[float]] = {False: [], True: []}
    for i in range(warmup + steps):
        batch = data[i % len(data)]
        order = (False, True) if i % 2 == 0 else (True, False)
        for fast in order:
            model, opt = (fast_model, opt_fast) if fast else (ref_model, opt_ref)
            dt = step(model, opt, batch, fast)
            if i >= warmup:
                times[fast].append(dt * 1e3)

    def stats(v: list[float]) -> tuple[float, float]:
        s = sorted(v)
        return statistics.median(s), s[min(len(s) - 1, math.ceil(0.9 * len(s)) - 1)]

    (m_old, p_old), (m_new, p_new) = stats(times[False]), stats(times[True])
    print(
        f"{system:<18} h={cfg.mako.h:<4} N={num_tasks:<3} b={b:<3} "
        f"states={num_tasks * b * H_WINDOW:<5}"
        f"  old {m_old:7.2f} / {p_old:7.2f}   new {m_new:7.2f} / {p_new:7.2f}"
        f"   old/new {m_old / m_new:5.2f}x   max grad diff {rel:.1e} rel ({ab:.1e} abs, {where})"
    )


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    ap.add_argument("--systems", default="grn,reactor_separator")
    ap.add_argument("--steps", type=int, default=60, help="timed steps per path and system")
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument(
        "--adam",
        default="trainer",
        choices=("trainer", "default", "foreach", "fused"),
        help="the fast step's Adam: the trainer's (default) or a given implementation",
    )
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(
        f"machine: {cpu_name()}, {os.cpu_count()} cores; torch {torch.__version__}, "
        f"{torch.get_num_threads()} threads, float32, CPU"
    )
    print(
        f"training step (loss + backward + Adam), ms median / p90 over {args.steps} steps; "
        f"old = reference loss + default Adam, new = fast loss + {args.adam} Adam"
    )
    for system in args.systems.split(","):
        bench(system, args.steps, args.warmup, args.adam)


if __name__ == "__main__":
    main()
