"""Meta-training loop (SPEC §3): seeded, per-task batches, step-decayed Adam, per-epoch
validation/test prediction error, best-validation checkpoint.

The prediction error logged per epoch is the first loss term alone — mean (x̄_t − x̂_t)²
over t = 1..15, windows, tasks and state dimensions, in normalized coordinates — computed
with the deterministic encoding (the SPEC §7 modeling metric, paper Fig. 2).
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from ._output import atomic_file
from .config import TrainConfig
from .data import (
    MakoDataset,
    TaskBatchSampler,
    WindowGatherer,
    eval_batches,
    eval_subset,
    per_task_batch,
)
from .model import DeskoModel, KoopmanBase, build_model


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


@dataclass
class TrainResult:
    """Outcome of :func:`train`; ``model`` holds the best-validation weights, on the CPU."""

    model: KoopmanBase
    config: TrainConfig
    history: dict[str, list[float]]
    metrics: dict[str, Any]
    dataset: dict[str, Any]
    task_params: np.ndarray
    norm: dict[str, np.ndarray]
    final_state: dict[str, torch.Tensor] = field(repr=False, default_factory=dict)
    spec_json: str | None = None  # the dataset's system description, verbatim (version 2)
    param_names: list[str] | None = None  # names of the task parameters, from that spec
    data_range: dict[str, list[float]] | None = None  # per-dimension min/max of x and u in the data


@torch.no_grad()
def prediction_error(
    model: KoopmanBase, gatherer: WindowGatherer, by_task: list[np.ndarray], chunk: int
) -> float:
    """Mean squared prediction error over the given windows (normalized coordinates)."""
    was_training = model.training
    model.eval()
    sse, count = 0.0, 0
    for batch in eval_batches(gatherer, by_task, chunk):
        s, c = model.prediction_sse(batch)
        sse += s
        count += c
    model.train(was_training)
    return sse / count if count else float("nan")


def _adam(params: list[Any], fast: bool, **kwargs: Any) -> torch.optim.Adam:
    """Adam; ``fast``: torch's fused implementation where it supports the parameters'
    device, else the foreach one (bitwise the default's on the CPU). Fused is the same
    update up to float rounding: measured on the reactor model over 20 steps, it is
    ~2e-7 of the update's norm from the default, against ~1e-5 between either and a
    float64 Adam; on the CPU its step is 2-10x cheaper (GRN, reactor models).
    """
    if not fast:
        return torch.optim.Adam(params, **kwargs)
    try:
        return torch.optim.Adam(params, fused=True, **kwargs)
    except (RuntimeError, TypeError, ValueError):  # no fused kernel for this device/dtype
        return torch.optim.Adam(params, foreach=True, **kwargs)


def _make_optimizer(
    model: KoopmanBase, cfg: TrainConfig, fast: bool = True
) -> tuple[torch.optim.Optimizer, torch.optim.lr_scheduler.LambdaLR]:
    o = cfg.optim

    def decay(epoch: int) -> float:
        return o.lr_decay ** (epoch // o.lr_decay_every)

    if isinstance(model, DeskoModel):
        groups = [
            {"params": model.model_parameters(), "lr": o.lr},
            {"params": [model.log_alpha], "lr": cfg.desko.alpha_lr},
        ]
        opt = _adam(groups, fast)
        sched = torch.optim.lr_scheduler.LambdaLR(opt, [decay, lambda e: 1.0])
    else:
        opt = _adam(list(model.parameters()), fast, lr=o.lr)
        sched = torch.optim.lr_scheduler.LambdaLR(opt, decay)
    return opt, sched


def train(
    cfg: TrainConfig,
    dataset: MakoDataset,
    on_epoch: Callable[[dict[str, Any]], None] | None = None,
    checkpoint_path: str | Path | None = None,
    *,
    fast: bool = True,
) -> TrainResult:
    """Train a model of ``cfg.kind`` on ``dataset``; returns the best-validation model.

    ``checkpoint_path``: if given, the best-validation state is also saved there
    (``torch.save``) whenever it improves, so a long run that dies keeps its best model.
    ``fast``: the fast training step (``model.loss(batch, fast=True)``, fused Adam; same
    loss, gradients and updates up to float rounding); ``False`` runs the reference step
    (reference loss, torch's default Adam), for comparisons.
    """
    if dataset.system != cfg.system:
        raise ValueError(
            f"dataset {dataset.path} is for {dataset.system!r}, config is for {cfg.system!r}"
        )
    if dataset.splits["val"].size == 0:
        raise ValueError(f"dataset {dataset.path} has no validation windows")
    if cfg.num_threads > 0:
        torch.set_num_threads(cfg.num_threads)
    if cfg.deterministic:
        torch.use_deterministic_algorithms(True)
    device = resolve_device(cfg.device)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)

    model = build_model(cfg.kind, dataset.n, dataset.m, dataset.num_tasks, cfg.mako, cfg.desko)
    model.to(device)
    gatherer = WindowGatherer(dataset, device)
    b = per_task_batch(cfg.optim.batch_size, dataset.num_tasks)
    sampler = TaskBatchSampler(
        dataset.splits["train"].by_task, b, rng, cfg.optim.max_steps_per_epoch
    )
    eval_seed = np.random.SeedSequence([cfg.seed, 7]).generate_state(1)[0]
    per_task_eval = (
        None
        if cfg.eval_max_windows is None
        else max(1, math.ceil(cfg.eval_max_windows / dataset.num_tasks))
    )
    val_set = eval_subset(dataset.splits["val"], per_task_eval, int(eval_seed))
    test_set = eval_subset(dataset.splits["test"], per_task_eval, int(eval_seed) + 1)
    opt, sched = _make_optimizer(model, cfg, fast)
    params = [p for g in opt.param_groups for p in g["params"]]

    def evaluate() -> tuple[float, float]:
        v = prediction_error(model, gatherer, val_set, cfg.eval_batch)
        t = (
            prediction_error(model, gatherer, test_set, cfg.eval_batch)
            if any(w.size for w in test_set)
            else float("nan")
        )
        return v, t

    init_val, init_test = evaluate()
    history: dict[str, list[float]] = {
        "epoch": [],
        "train_loss": [],
        "train_pred": [],
        "val_pred": [],
        "test_pred": [],
        "lr": [],
        "epoch_seconds": [],
    }
    best_val, best_epoch, best_test = math.inf, 0, math.nan
    best_state = copy.deepcopy(model.state_dict())
    stopped_early = ""
    t_start = time.perf_counter()
    total_steps = cfg.epochs * sampler.steps_per_epoch
    bar = tqdm(
        total=total_steps,
        disable=not cfg.progress,
        unit="step",
        dynamic_ncols=True,
        desc=f"{cfg.system}/{cfg.kind}",
    )
    model.train()
    epoch = 0
    for epoch in range(1, cfg.epochs + 1):
        t0 = time.perf_counter()
        lr = opt.param_groups[0]["lr"]
        plan = torch.as_tensor(sampler.epoch_plan(), device=device)
        sums: dict[str, torch.Tensor] = {}
        for s in range(sampler.steps_per_epoch):
            batch = gatherer.gather(plan[s])
            loss, parts = model.loss(batch, fast=fast)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.optim.grad_clip:
                torch.nn.utils.clip_grad_norm_(params, cfg.optim.grad_clip)
            opt.step()
            for k, v in parts.items():
                sums[k] = sums[k] + v if k in sums else v.clone()
            bar.update(1)
        sched.step()
        means = {k: float(v) / sampler.steps_per_epoch for k, v in sums.items()}
        val, test = evaluate()
        dt = time.perf_counter() - t0
        history["epoch"].append(epoch)
        history["train_loss"].append(means["loss"])
        history["train_pred"].append(means["pred"])
        history["val_pred"].append(val)
        history["test_pred"].append(test)
        history["lr"].append(lr)
        history["epoch_seconds"].append(dt)
        for k, v in means.items():
            if k not in ("loss", "pred"):
                history.setdefault(f"train_{k}", []).append(v)
        improved = math.isfinite(val) and val < best_val
        if improved:
            best_val, best_epoch, best_test = val, epoch, test
            best_state = copy.deepcopy(model.state_dict())
            if checkpoint_path is not None:
                with atomic_file(checkpoint_path, suffix=".pt") as tmp:  # whole or the previous one
                    torch.save({"state_dict": best_state, "epoch": epoch, "val_pred": val}, tmp)
        record = {
            "epoch": epoch,
            "train_loss": means["loss"],
            "val_pred": val,
            "test_pred": test,
            "lr": lr,
            "seconds": dt,
            "best": improved,
        }
        bar.set_postfix(loss=f"{means['loss']:.3e}", val=f"{val:.3e}", test=f"{test:.3e}")
        if cfg.log_every and (epoch % cfg.log_every == 0 or epoch == cfg.epochs):
            bar.write(
                f"epoch {epoch:4d}  loss {means['loss']:.4e}  val_pred {val:.4e}  "
                f"test_pred {test:.4e}  lr {lr:.2e}  {dt:.1f}s" + ("  *" if improved else "")
            )
        if on_epoch is not None:
            on_epoch(record)
        if not math.isfinite(means["loss"]):
            stopped_early = f"non-finite training loss at epoch {epoch}"
            bar.write(f"stopping: {stopped_early}")
            break
    bar.close()
    wall = time.perf_counter() - t_start

    final_state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
    model.load_state_dict(best_state)
    model.cpu().eval()
    epochs_done = len(history["epoch"])
    metrics: dict[str, Any] = {
        "initial_val_pred": init_val,
        "initial_test_pred": init_test,
        "final_val_pred": history["val_pred"][-1] if epochs_done else math.nan,
        "final_test_pred": history["test_pred"][-1] if epochs_done else math.nan,
        "final_train_loss": history["train_loss"][-1] if epochs_done else math.nan,
        "best_val_pred": best_val if best_epoch else math.nan,
        "best_test_pred": best_test,
        "best_epoch": best_epoch,
        "epochs": epochs_done,
        "steps_per_epoch": sampler.steps_per_epoch,
        "per_task_batch": b,
        "wall_time_s": wall,
        "seconds_per_epoch": wall / epochs_done if epochs_done else math.nan,
        "device": str(device),
        "torch_version": torch.__version__,
        "num_threads": torch.get_num_threads(),
        "eval_windows_val": int(sum(w.size for w in val_set)),
        "eval_windows_test": int(sum(w.size for w in test_set)),
    }
    if stopped_early:
        metrics["stopped_early"] = stopped_early
    norm = {
        "x_mean": dataset.x_mean,
        "x_std": dataset.x_std,
        "u_mean": dataset.u_mean,
        "u_std": dataset.u_std,
    }
    return TrainResult(
        model=model,
        config=cfg,
        history=history,
        metrics=metrics,
        dataset=dataset.summary(),
        task_params=dataset.task_params.copy(),
        norm=norm,
        final_state=final_state,
        spec_json=dataset.spec_json,
        param_names=dataset.param_names,
        data_range=dataset.data_range(),
    )
